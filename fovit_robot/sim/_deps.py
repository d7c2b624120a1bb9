"""Lazy imports of the optional simulation dependencies, with install hints.

Importing :mod:`fovit_robot` or :mod:`fovit_robot.sim` never imports MuJoCo; the first environment
that is built calls :func:`import_mujoco`.
"""

from __future__ import annotations

import importlib
import importlib.util
import os
import sys
import warnings
from types import ModuleType

INSTALL_HINT = "pip install 'fovit[robot]'"
GL_BACKENDS = ("egl", "osmesa", "glfw")


def import_mujoco() -> ModuleType:
    """Import ``mujoco`` with ``MUJOCO_GL`` defaulting to ``egl``.

    Returns:
        The ``mujoco`` module.

    Raises:
        ImportError: mujoco is not installed (the message says how to install it).
        RuntimeError: mujoco is installed but its OpenGL backend could not be loaded.
    """
    os.environ.setdefault("MUJOCO_GL", "egl")
    try:
        return importlib.import_module("mujoco")
    except ModuleNotFoundError as err:
        if err.name == "mujoco":
            raise ImportError(
                f"fovit_robot.sim needs MuJoCo, which is not installed: {INSTALL_HINT}"
            ) from err
        raise RuntimeError(gl_help(f"importing mujoco failed ({err})")) from err
    except Exception as err:  # mujoco sets up GL at import time; failures surface as anything
        raise RuntimeError(
            gl_help(f"importing mujoco failed ({type(err).__name__}: {err})")
        ) from err


def load_triton_before_gl() -> None:
    """Load Triton's LLVM before the first offscreen GL context, when Triton is installed.

    Why: Mesa's CPU renderer (llvmpipe, used by ``MUJOCO_GL=egl`` without a GPU) loads the system
    libLLVM into the process's global symbol scope. If Triton (which PyTorch imports for
    ``torch.compile``, dynamo and even ``torch.device("meta")`` contexts) is loaded after that, the
    static initialisers of its own bundled LLVM bind to the system copy's symbols and the process
    dies with a segmentation fault. Loaded first, Triton's LLVM resolves to itself and Mesa's
    loads beside it. Costs about 0.1 s once; does nothing when Triton is absent or already loaded.
    """
    global _TRITON_CHECKED
    if _TRITON_CHECKED:
        return
    _TRITON_CHECKED = True
    if "triton" in sys.modules or importlib.util.find_spec("triton") is None:
        return
    try:
        importlib.import_module("triton")
    except Exception as err:  # a broken Triton must not stop rendering; compile will say more
        warnings.warn(f"importing triton before the GL context failed: {err}", stacklevel=2)


_TRITON_CHECKED = False


def gl_help(what: str) -> str:
    """Explain which offscreen GL backends exist and how to pick one."""
    backend = os.environ.get("MUJOCO_GL", "egl")
    return (
        f"{what} with MUJOCO_GL={backend!r}. MuJoCo renders offscreen through one of "
        f"{GL_BACKENDS}: 'egl' needs libEGL (Mesa on CPU: apt install libegl1 libgl1-mesa-dri), "
        "'osmesa' needs libOSMesa and PyOpenGL, 'glfw' needs a display. Set MUJOCO_GL before "
        "importing fovit_robot; to simulate without rendering, set MUJOCO_GL=disable and build "
        "the environment with cameras=()."
    )


def import_gymnasium() -> ModuleType:
    """Import ``gymnasium`` or explain how to install it."""
    try:
        return importlib.import_module("gymnasium")
    except ModuleNotFoundError as err:
        raise ImportError(
            f"fovit_robot.sim needs gymnasium, which is not installed: {INSTALL_HINT}"
        ) from err

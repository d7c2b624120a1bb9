"""fovit_robot: foveated vision transformers wired into robot learning (AV-ALOHA tasks).

``fovit_robot.make(task, ...)`` builds a simulated task (see ``fovit_robot.sim``);
``fovit_robot.list_tasks()`` names them; every entry point takes a task's name (``"CubeTransfer"``)
or its snake-case form (``"cube_transfer"``), read by ``fovit_robot.resolve_task_name``. When
gymnasium is installed, importing this package registers the gymnasium ids
``fovit_robot/<Task>-v0``. MuJoCo is imported only when an environment is built; without it that
raises an ImportError saying ``pip install 'fovit[robot]'``.
"""

from __future__ import annotations

import importlib.util
import os
from typing import Any

from fovit_robot.vocab import TASK_NAMES, resolve_task_name

os.environ.setdefault("MUJOCO_GL", "egl")


def make(task: str, **kwargs: Any) -> Any:
    """Build the gymnasium environment of one AV-ALOHA task; see ``fovit_robot.sim.make``."""
    from fovit_robot.sim.registry import make as _make

    return _make(task, **kwargs)


def list_tasks() -> list[str]:
    """Names of the simulated tasks, e.g. ``["CubeTransfer", "PegInsertion", ...]``."""
    return list(TASK_NAMES)


if importlib.util.find_spec("gymnasium") is not None:
    from fovit_robot.sim.registry import register_envs as _register_envs

    _register_envs()

__all__ = ["list_tasks", "make", "resolve_task_name"]

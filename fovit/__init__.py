"""fovit: foveated vision transformer components.

Patterns say where tokens come from, the Foveator cuts them out of a batch of images around
per-sample gaze, and the ViT encodes them. Nothing runs at import time: ``import fovit`` loads no
torch; each public name below imports its module on first use (``fovit.Foveator`` loads torch,
``fovit.registry`` and ``fovit.utils`` stay light), so code that only needs a light helper (the
simulator's task registry, the data path's vocabulary) does not pay for torch. Pretrained timm
ViTs come in through :func:`from_timm` (timm itself is imported only by the calls that need it).
Pictures and image files import opencv lazily in :mod:`fovit.viz`.
"""

from __future__ import annotations

import importlib
from typing import Any

__version__ = "0.1.0"

#: Public name -> the module that defines it.
_EXPORTS = {
    "Foveator": "fovit.foveate",
    "Tokens": "fovit.foveate",
    "Pattern": "fovit.patterns",
    "get_pattern": "fovit.patterns",
    "list_patterns": "fovit.patterns",
    "register_pattern": "fovit.patterns",
    "VIT_SIZES": "fovit.vit",
    "FoveatedViT": "fovit.vit",
    "ViTConfig": "fovit.vit",
    "ViTOutput": "fovit.vit",
    "create_vit": "fovit.factory",
    "list_vit_sizes": "fovit.vit",
    "load_vit": "fovit.factory",
    "from_timm": "fovit.timm",
    "to_timm": "fovit.timm",
    "to_timm_state_dict": "fovit.timm",
}
_SUBMODULES = ("checkpoint", "layers", "patterns", "registry", "utils")

__all__ = [*_EXPORTS, *_SUBMODULES, "__version__"]


def __getattr__(name: str) -> Any:
    if name in _EXPORTS:
        value = getattr(importlib.import_module(_EXPORTS[name]), name)
    elif name in _SUBMODULES:
        value = importlib.import_module(f"{__name__}.{name}")
    else:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    globals()[name] = value  # looked up once
    return value


def __dir__() -> list[str]:
    return sorted({*globals(), *__all__})

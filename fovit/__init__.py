"""fovit: foveated vision transformer components.

Patterns say where tokens come from, the Foveator cuts them out of a batch of images around
per-sample gaze, and the ViT encodes them. Pretrained timm ViTs come in through :func:`from_timm`
(timm itself is never imported here). Nothing heavy runs at import time (torch and numpy only;
pictures and image files import opencv lazily in :mod:`fovit.viz`).
"""

from fovit import checkpoint, layers, patterns, utils
from fovit.foveate import Foveator, Tokens
from fovit.patterns import Pattern, get_pattern, list_patterns, register_pattern
from fovit.timm import from_timm, to_timm, to_timm_state_dict
from fovit.vit import (
    VIT_SIZES,
    FoveatedViT,
    ViTConfig,
    ViTOutput,
    create_vit,
    list_vit_sizes,
    load_vit,
)

__version__ = "0.1.0"

__all__ = [
    "Foveator",
    "Tokens",
    "Pattern",
    "get_pattern",
    "list_patterns",
    "register_pattern",
    "VIT_SIZES",
    "FoveatedViT",
    "ViTConfig",
    "ViTOutput",
    "create_vit",
    "list_vit_sizes",
    "load_vit",
    "from_timm",
    "to_timm",
    "to_timm_state_dict",
    "checkpoint",
    "layers",
    "patterns",
    "utils",
    "__version__",
]

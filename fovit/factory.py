"""Building ViTs: :func:`create_vit` by size name, :func:`load_vit` from a file.

Both read either kind of weights file: fovit's own (:meth:`fovit.vit.FoveatedViT.save`, ``python
-m fovit.mae export``) or a timm VisionTransformer checkpoint, which :func:`fovit.from_timm` maps.
They live here, above :mod:`fovit.vit` and :mod:`fovit.timm`, because they need both: the model
module knows nothing of timm, and the timm module builds on the model.
"""

from __future__ import annotations

import os
from dataclasses import fields
from typing import Any

from fovit.patterns import Pattern
from fovit.timm import from_timm, is_timm_checkpoint
from fovit.vit import VIT_SIZES, FoveatedViT, ViTConfig, read_checkpoint

__all__ = ["create_vit", "load_vit"]


def _check_path(path: Any, name: str) -> None:
    """A file name (str or os.PathLike), not an int: ``os.path.isfile(3)`` asks about fd 3."""
    if not isinstance(path, (str, os.PathLike)):
        raise TypeError(f"{name} must be a path (str or os.PathLike), got {path!r}")


def _is_timm_file(path: str | os.PathLike) -> bool:
    """Whether ``path`` is a timm checkpoint (not a fovit file); reads only its header/keys."""
    return os.path.isfile(path) and is_timm_checkpoint(path)


def create_vit(
    size: str = "vit_base",
    pattern: Pattern | str = "foveated",
    weights: str | os.PathLike | None = None,
    **overrides: Any,
) -> FoveatedViT:
    """Build a :class:`FoveatedViT`.

    Args:
        size: ``"vit_tiny"`` (192/12/3), ``"vit_small"`` (384/12/6) or ``"vit_base"`` (768/12/12).
        pattern: pattern or registered name.
        weights: optional ViT file written by :meth:`FoveatedViT.save` (or ``python -m fovit.mae
            export``), whose architecture must match (a clear error otherwise); or a timm
            VisionTransformer checkpoint (``.safetensors``, ``.pth``; see :func:`fovit.from_timm`,
            which then builds the model: the size and overrides must agree with the checkpoint,
            what they leave unsaid comes from it).
        **overrides: :class:`ViTConfig` fields, e.g. ``num_registers=1, pos_embed="geometry",
            drop_path=0.1, final_norm=False``.

    Returns:
        The model (in train mode, on CPU).
    """
    size_fields = VIT_SIZES.get(size)  # ValueError naming the known sizes
    if weights is not None:
        _check_path(weights, "weights")
    known = {f.name for f in fields(ViTConfig)}
    unknown = set(overrides) - known
    if unknown:
        raise TypeError(f"create_vit got unknown options {sorted(unknown)}; known: {sorted(known)}")
    if weights is not None and _is_timm_file(weights):
        return from_timm(weights, pattern, **{**size_fields, **overrides})
    config = ViTConfig(**{**size_fields, **overrides})
    model = FoveatedViT(pattern, config)
    if weights is not None:
        model.load_checkpoint(read_checkpoint(weights), os.fspath(weights))
    return model


def load_vit(
    path: str | os.PathLike, pattern: Pattern | str | None = None, **overrides: Any
) -> FoveatedViT:
    """Rebuild a saved ViT from its checkpoint.

    Args:
        path: file written by :meth:`FoveatedViT.save`, or a timm checkpoint (then the same as
            ``fovit.from_timm(path, pattern, **overrides)``).
        pattern: use another pattern than the saved one (with ``pos_embed="geometry"``, or from a
            uniform grid, whose per-slot embedding is resampled).
        **overrides: non-structural config changes, e.g. ``drop_path``, ``scale``, ``subpixel``.

    Raises:
        ValueError: if ``pattern`` differs from the saved one and the embedding is per slot and
            not on a uniform grid.
    """
    _check_path(path, "path")
    if _is_timm_file(path):
        return from_timm(path, pattern, **overrides)
    checkpoint = read_checkpoint(path)
    config = ViTConfig.from_dict({**checkpoint["config"], **overrides})
    model = FoveatedViT(
        Pattern.from_dict(checkpoint["pattern"]) if pattern is None else pattern, config
    )
    model.load_checkpoint(checkpoint, os.fspath(path))
    return model

"""Pretrained timm ViTs on any pattern: :func:`from_timm` and back with :func:`to_timm`.

Every fovit token is a ``p x p`` patch whatever the size of its source box, so a pretrained patch
embedding applies as it is; only the positional embedding has to know where each box lies. It is
resampled from the pretrained grid at each box's position and extent in the canvas
(:func:`fovit.vit.resample_pos_embed`; the grid spans the canvas). On the checkpoint's own uniform
grid the result computes what timm's ``forward_features`` computes (tested to 1e-4).

How timm's pieces map onto :class:`~fovit.vit.FoveatedViT`:

* ``patch_embed.proj`` (a conv with kernel = stride = p) is a linear map of each patch's
  ``C * p * p`` pixels in (channel, row, column) order, which is how the Foveator lays them out.
  A missing bias (CLIP) is a zero bias.
* Pixel normalisation. fovit feeds the ViT images normalised with the ImageNet mean and std
  (:mod:`fovit.images`; 0 is the mean colour and the padding value). A checkpoint trained on
  another normalisation (``pixel_mean`` / ``pixel_std``, e.g. 0.5 / 0.5 for timm's augreg ViTs)
  gets it folded into the patch embedding, which is linear: ``W' = W * a``,
  ``b' = b + W @ c`` with ``a = std_fovit / std_ckpt`` and ``c = (mean_fovit - mean_ckpt) /
  std_ckpt`` per channel. Exact for pixels inside the image.
* Prefix tokens (timm's ``num_prefix_tokens``: the class token, then the registers) become fovit
  registers, in that order (``config.class_token`` marks the first as the class token). Where
  timm adds a positional embedding to them (``no_embed_class=False``), it is a constant added to a
  constant and is folded into the token.
* Blocks keep timm's names (``norm1``, ``attn.qkv``, ``attn.proj``, ``ls1.gamma``, ``norm2``,
  ``mlp.fc1``, ``mlp.fc2``, ``ls2.gamma``); ``norm_pre`` (CLIP) and ``norm`` too. The classifier
  (``head``, ``fc_norm``, ``attn_pool``) is not part of ``forward_features`` and is dropped.

A state dict does not say everything: the number of heads comes from the width (timm's widths:
192 -> 3, 384 -> 6, 768 -> 12, 1024 -> 16, 1280 -> 16, ...) unless ``num_heads`` is given, the
LayerNorm epsilon is timm's 1e-6 unless ``norm_eps`` is given (CLIP: 1e-5), the activation must
be exact GELU, and the pixel normalisation is ImageNet's unless ``pixel_mean`` / ``pixel_std``
are given. A timm model object says all of that, so pass the model where you can.

Not supported (a clear error, never a silent mismatch on model objects): qk-norm, scale-norm,
SwiGLU / gated MLPs, non-GELU activations, models without a learned positional embedding, and
NaFlex / dynamic patch models. Nothing here imports timm except :func:`to_timm` building a model;
files are read with safetensors or ``torch.load(weights_only=True)``.
"""

from __future__ import annotations

import math
import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, fields, replace
from pathlib import Path
from typing import Any

import torch
from torch import Tensor, nn

from fovit import checkpoint as checkpoint_format
from fovit.patterns import Pattern, get_pattern, grid, grid_shape
from fovit.vit import NON_STRUCTURAL_FIELDS, FoveatedViT, ViTConfig, resample_pos_embed

__all__ = [
    "TimmLayout",
    "from_timm",
    "to_timm",
    "to_timm_state_dict",
    "read_timm_checkpoint",
    "is_timm_checkpoint",
    "timm_layout",
]

PATCH_KEY = "patch_embed.proj.weight"
_EXPECTED_FILE = "a timm VisionTransformer checkpoint (.safetensors, or .pth of tensors)"
# Classifier parts: not in forward_features, dropped by from_timm.
HEAD_PREFIXES = ("head.", "fc_norm.", "attn_pool.")
# timm's ViT widths and their heads (head width 64, except huge 80, giant 88, gigantic 104).
HEADS_BY_WIDTH = {
    192: 3, 384: 6, 512: 8, 640: 10, 768: 12, 1024: 16, 1280: 16, 1408: 16, 1536: 24, 1664: 16,
}  # fmt: skip
_BLOCK_LEAVES = (
    "norm1.weight", "norm1.bias", "attn.qkv.weight", "attn.qkv.bias", "attn.proj.weight",
    "attn.proj.bias", "ls1.gamma", "norm2.weight", "norm2.bias", "mlp.fc1.weight", "mlp.fc1.bias",
    "mlp.fc2.weight", "mlp.fc2.bias", "ls2.gamma",
)  # fmt: skip
# Biases timm can leave out (proj_bias=False; pre_norm drops the patch embedding's): zeros here.
_OPTIONAL_BIASES = ("attn.proj.bias", "mlp.fc1.bias", "mlp.fc2.bias")


#: Fields that a :class:`TimmLayout` and a :class:`~fovit.vit.ViTConfig` share, by the same name.
SHARED_FIELDS = ("embed_dim", "depth", "num_heads", "mlp_ratio", "in_chans", "class_token",
                 "layer_scale", "qkv_bias", "final_norm", "pre_norm", "norm_eps")  # fmt: skip


@dataclass(frozen=True)
class TimmLayout:
    """The architecture of a timm VisionTransformer, as far as fovit needs it.

    Attributes:
        embed_dim, depth, num_heads, mlp_ratio, in_chans: as in timm.
        patch_size: p, square.
        grid: (rows, cols) of the positional-embedding grid.
        class_token: whether there is a ``cls_token``.
        reg_tokens: number of register tokens.
        no_embed_class: prefix tokens get no positional embedding (DeiT-3, DINOv2).
        layer_scale: LayerScale initial value, or None without LayerScale.
        qkv_bias, final_norm, pre_norm: as in timm.
        norm_eps: LayerNorm epsilon.
    """

    embed_dim: int
    depth: int
    num_heads: int
    mlp_ratio: float
    in_chans: int
    patch_size: int
    grid: tuple[int, int]
    class_token: bool
    reg_tokens: int
    no_embed_class: bool
    layer_scale: float | None
    qkv_bias: bool
    final_norm: bool
    pre_norm: bool
    norm_eps: float

    @property
    def num_prefix_tokens(self) -> int:
        return int(self.class_token) + self.reg_tokens

    def vit_config(self) -> ViTConfig:
        """The matching :class:`~fovit.vit.ViTConfig` (prefix tokens as registers)."""
        shared = {name: getattr(self, name) for name in SHARED_FIELDS}
        return ViTConfig(num_registers=self.num_prefix_tokens, pos_embed="slot", **shared)


# -- reading ------------------------------------------------------------------------------------
def _unwrap(obj: Any) -> dict[str, Tensor] | None:
    """The timm state dict inside a loaded checkpoint, or None if there is none."""
    if not isinstance(obj, Mapping):
        return None
    for candidate in (obj, obj.get("model"), obj.get("state_dict")):
        if not isinstance(candidate, Mapping):
            continue
        keys = list(candidate)
        if keys and all(isinstance(k, str) and k.startswith("module.") for k in keys):
            candidate = {k[len("module.") :]: v for k, v in candidate.items()}
        if PATCH_KEY in candidate and all(torch.is_tensor(v) for v in candidate.values()):
            return dict(candidate)
    return None


def _is_torch_file(path: Path) -> bool:
    """A ``torch.save`` file (zip or bare pickle) rather than safetensors, by its first bytes."""
    with open(path, "rb") as handle:
        return checkpoint_format._is_legacy(handle.read(10))


def _peek(path: Path) -> Any:
    """The checkpoint's structure with empty tensors: the key list of a safetensors file, or a
    ``torch.load(weights_only=True, mmap=True)`` of a torch file (nothing read into memory)."""
    if not _is_torch_file(path):
        from safetensors import safe_open

        with safe_open(str(path), framework="pt") as handle:
            return {key: torch.empty(0) for key in handle.keys()}  # noqa: SIM118
    if not checkpoint_format._legacy_torch_ok():  # its weights_only loader is not safe
        return None
    try:
        return torch.load(path, map_location="cpu", weights_only=True, mmap=True)
    except RuntimeError:  # mmap needs the zip format; old pickles load whole
        return torch.load(path, map_location="cpu", weights_only=True)


def is_timm_checkpoint(path: str | os.PathLike) -> bool:
    """Whether ``path`` holds a timm VisionTransformer state dict (timm's key names).

    fovit's own files (:mod:`fovit.checkpoint`) are never timm checkpoints; other safetensors
    files are recognised by their key list alone, torch files (``.pth``, ``.pt``, ``.bin``) are
    opened with ``torch.load(weights_only=True, mmap=True)``. A file that is not a loadable
    checkpoint gives False.
    """
    path = Path(path)
    try:
        if checkpoint_format.file_kind(path) is not None:
            return False
        return _unwrap(_peek(path)) is not None
    except Exception:  # noqa: BLE001 - any unreadable file is simply "not a timm checkpoint"
        return False


def read_timm_checkpoint(path: str | os.PathLike) -> dict[str, Tensor]:
    """The timm state dict in a ``.safetensors`` / ``.pth`` / ``.pt`` / ``.bin`` file.

    A dict wrapping it under ``"model"`` or ``"state_dict"`` (DeiT, MAE and timm training
    checkpoints) is unwrapped and a DDP ``module.`` prefix dropped. Safetensors files are read by
    safetensors, torch files with ``torch.load(weights_only=True)`` only
    (:func:`fovit.checkpoint.read_state_dict`): a file that holds more than tensors and plain data
    (e.g. a pickled ``argparse.Namespace``) is refused, never unpickled with code.

    Raises:
        FileNotFoundError: no such file.
        fovit.checkpoint.CheckpointError: the file cannot be read safely, or is damaged.
        ValueError: the file holds no timm ViT state dict (e.g. it is a fovit file).
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"no timm checkpoint at {str(path)!r}")
    kind = checkpoint_format.file_kind(path)
    if kind is not None:
        raise ValueError(
            f"{str(path)!r} is a fovit {kind!r} file, not a timm checkpoint (load a ViT file "
            "with fovit.load_vit or create_vit(weights=...))"
        )
    loaded = checkpoint_format.read_state_dict(path, expected=_EXPECTED_FILE)
    state_dict = _unwrap(loaded)
    if state_dict is None:
        raise ValueError(
            f"{str(path)!r} holds no timm VisionTransformer state dict (no {PATCH_KEY!r} key, "
            f"also not under 'model' or 'state_dict'); found {sorted(loaded)[:8]}"
        )
    return state_dict


# -- layouts ------------------------------------------------------------------------------------
def _grid_from_length(
    length: int, prefix: int, grid_size: Sequence[int] | None
) -> tuple[tuple[int, int], bool]:
    """((rows, cols), no_embed_class) from a pos_embed of ``length`` rows."""
    if grid_size is not None:
        rows, cols = (int(v) for v in grid_size)
        if rows * cols == length:
            return (rows, cols), True
        if rows * cols + prefix == length:
            return (rows, cols), False
        raise ValueError(
            f"grid_size {tuple(grid_size)} does not fit a pos_embed of {length} rows "
            f"({prefix} prefix tokens)"
        )
    candidates = []
    for no_embed_class, cells in ((True, length), (False, length - prefix)):
        side = math.isqrt(max(cells, 0))
        if cells > 0 and side * side == cells and (no_embed_class or prefix):
            candidates.append(((side, side), no_embed_class))
    if len(candidates) != 1:
        raise ValueError(
            f"cannot tell the grid of a pos_embed of {length} rows with {prefix} prefix tokens "
            "(not square, or ambiguous); pass grid_size=(rows, cols)"
        )
    return candidates[0]


def timm_layout(
    state_dict: Mapping[str, Tensor],
    num_heads: int | None = None,
    norm_eps: float | None = None,
    grid_size: Sequence[int] | None = None,
    layer_scale: float | None = None,
) -> TimmLayout:
    """Infer a timm VisionTransformer's architecture from its state dict.

    Args:
        state_dict: in timm's key names.
        num_heads: attention heads (default: from the width, :data:`HEADS_BY_WIDTH`).
        norm_eps: LayerNorm epsilon (default timm's 1e-6).
        grid_size: (rows, cols) of the pos-embed grid (default: the square that fits).
        layer_scale: LayerScale initial value recorded in the config (default 1e-5 when the
            blocks have LayerScale; it only matters for re-initialisation).

    Raises:
        ValueError: keys of an unsupported variant, or a missing piece, naming it.
    """
    if PATCH_KEY not in state_dict:
        raise ValueError(f"not a timm ViT state dict: no {PATCH_KEY!r}")
    proj = state_dict[PATCH_KEY]
    if proj.ndim != 4 or proj.shape[2] != proj.shape[3]:
        raise ValueError(f"{PATCH_KEY} must be (D, C, p, p), got {tuple(proj.shape)}")
    embed_dim, in_chans, patch_size = int(proj.shape[0]), int(proj.shape[1]), int(proj.shape[2])
    if "pos_embed" not in state_dict:
        raise ValueError("the checkpoint has no learned pos_embed; fovit needs one to resample")
    depth = 0
    while f"blocks.{depth}.attn.qkv.weight" in state_dict:
        depth += 1
    if depth == 0:
        raise ValueError("the checkpoint has no blocks.0.attn.qkv.weight: not a timm ViT")
    if num_heads is None:
        if embed_dim not in HEADS_BY_WIDTH:
            raise ValueError(
                f"cannot tell the number of heads of width {embed_dim}; pass num_heads"
            )
        num_heads = HEADS_BY_WIDTH[embed_dim]
    class_token = "cls_token" in state_dict
    reg_tokens = int(state_dict["reg_token"].shape[1]) if "reg_token" in state_dict else 0
    grid_hw, no_embed_class = _grid_from_length(
        int(state_dict["pos_embed"].shape[1]), int(class_token) + reg_tokens, grid_size
    )
    has_layer_scale = "blocks.0.ls1.gamma" in state_dict
    layout = TimmLayout(
        embed_dim=embed_dim,
        depth=depth,
        num_heads=int(num_heads),
        mlp_ratio=state_dict["blocks.0.mlp.fc1.weight"].shape[0] / embed_dim,
        in_chans=in_chans,
        patch_size=patch_size,
        grid=grid_hw,
        class_token=class_token,
        reg_tokens=reg_tokens,
        no_embed_class=no_embed_class,
        layer_scale=(1e-5 if layer_scale is None else float(layer_scale))
        if has_layer_scale
        else None,
        qkv_bias="blocks.0.attn.qkv.bias" in state_dict,
        final_norm="norm.weight" in state_dict,
        pre_norm="norm_pre.weight" in state_dict,
        norm_eps=1e-6 if norm_eps is None else float(norm_eps),
    )
    unexpected = sorted(set(state_dict) - set(_expected_keys(layout, optional=True)))
    unexpected = [k for k in unexpected if not k.startswith(HEAD_PREFIXES)]
    if unexpected:
        raise ValueError(
            f"the checkpoint has keys fovit does not map ({len(unexpected)}, e.g. "
            f"{unexpected[:6]}): an unsupported timm variant (qk-norm, scale-norm, gated MLP, "
            "patch-embed norm, ...) or another model's keys"
        )
    missing = sorted(set(_expected_keys(layout, optional=False)) - set(state_dict))
    if missing:
        raise ValueError(f"the checkpoint lacks keys {missing[:6]} (of {len(missing)} missing)")
    return layout


def _expected_keys(layout: TimmLayout, optional: bool) -> list[str]:
    """timm keys of ``layout``; with ``optional`` also the biases timm may leave out."""
    keys = [PATCH_KEY, "pos_embed"]
    if optional or not layout.pre_norm:
        keys.append("patch_embed.proj.bias")
    if layout.class_token:
        keys.append("cls_token")
    if layout.reg_tokens:
        keys.append("reg_token")
    if layout.pre_norm:
        keys += ["norm_pre.weight", "norm_pre.bias"]
    if layout.final_norm:
        keys += ["norm.weight", "norm.bias"]
    for index in range(layout.depth):
        for leaf in _BLOCK_LEAVES:
            if leaf.startswith("ls") and layout.layer_scale is None:
                continue
            if leaf == "attn.qkv.bias" and not layout.qkv_bias:
                continue
            if leaf in _OPTIONAL_BIASES and not optional:
                continue
            keys.append(f"blocks.{index}.{leaf}")
    return keys


def _is_identity(module: Any) -> bool:
    return module is None or isinstance(module, nn.Identity)


def _model_layout(model: nn.Module) -> TimmLayout:
    """The layout of a timm VisionTransformer object, refusing what fovit cannot represent."""
    name = type(model).__name__
    if name != "VisionTransformer" or not hasattr(model, "patch_embed"):
        raise TypeError(
            f"from_timm supports timm's VisionTransformer, got {name} (NaFlexVit, hybrid and "
            "other families have no fovit equivalent)"
        )
    if getattr(model, "pos_embed", None) is None:
        raise ValueError("the timm model has no learned pos_embed; fovit needs one to resample")
    proj = model.patch_embed.proj
    if (
        not isinstance(proj, nn.Conv2d)
        or proj.kernel_size != proj.stride
        or proj.kernel_size[0] != proj.kernel_size[1]
        or not _is_identity(getattr(model.patch_embed, "norm", None))
    ):
        raise ValueError(
            "the timm model's patch embedding is not a plain square conv with stride = kernel"
        )
    norms = [m for m in model.modules() if isinstance(m, nn.LayerNorm)]
    eps = {m.eps for m in norms}
    if len(eps) > 1 or any(not m.elementwise_affine for m in norms):
        raise ValueError(f"the timm model mixes LayerNorm settings (eps {sorted(eps)})")
    layer_scales = set()
    for index, block in enumerate(model.blocks):
        where = f"timm block {index}"
        if type(block).__name__ != "Block":
            raise ValueError(f"{where} is a {type(block).__name__}; fovit maps timm's Block only")
        attn, mlp = block.attn, block.mlp
        if type(attn).__name__ != "Attention" or not all(
            _is_identity(getattr(attn, part, None)) for part in ("q_norm", "k_norm", "norm")
        ):
            raise ValueError(f"{where}: qk-norm / scale-norm attention is not supported")
        if not hasattr(mlp, "fc1") or not _is_identity(getattr(mlp, "norm", None)):
            raise ValueError(f"{where}: only timm's plain Mlp (fc1, GELU, fc2) is supported")
        if not isinstance(mlp.act, nn.GELU) or mlp.act.approximate != "none":
            raise ValueError(f"{where}: activation {mlp.act!r} is not exact GELU")
        for scale in (block.ls1, block.ls2):
            if not _is_identity(scale):
                layer_scales.add(float(getattr(scale, "init_values", 1e-5)))
    if len(layer_scales) > 1:
        raise ValueError(f"the timm model mixes LayerScale settings {sorted(layer_scales)}")
    if not model.blocks:
        raise ValueError("the timm model has no blocks")
    first = model.blocks[0]
    return TimmLayout(
        embed_dim=int(model.embed_dim),
        depth=len(model.blocks),
        num_heads=int(first.attn.num_heads),
        mlp_ratio=first.mlp.fc1.out_features / model.embed_dim,
        in_chans=int(proj.in_channels),
        patch_size=int(proj.kernel_size[0]),
        grid=tuple(int(v) for v in model.patch_embed.grid_size),
        class_token=model.cls_token is not None,
        reg_tokens=int(getattr(model, "num_reg_tokens", 0)),
        no_embed_class=bool(model.no_embed_class),
        layer_scale=layer_scales.pop() if layer_scales else None,
        qkv_bias=first.attn.qkv.bias is not None,
        final_norm=not _is_identity(model.norm),
        pre_norm=not _is_identity(model.norm_pre),
        norm_eps=float(eps.pop()) if eps else 1e-6,
    )


# -- pixel normalisation --------------------------------------------------------------------------
def _normalisation(mean: Sequence[float] | None, std: Sequence[float] | None, channels: int):
    """(mean, std) float64 tensors, ImageNet's where None."""
    from fovit.images import IMAGENET_MEAN, IMAGENET_STD

    values = []
    for name, given, default in (
        ("pixel_mean", mean, IMAGENET_MEAN),
        ("pixel_std", std, IMAGENET_STD),
    ):
        chosen = torch.tensor(default if given is None else list(given), dtype=torch.float64)
        if chosen.shape != (channels,):
            raise ValueError(f"{name} must have {channels} values, got {given!r}")
        values.append(chosen)
    if (values[1] <= 0).any():
        raise ValueError(f"pixel_std must be positive, got {std!r}")
    return values[0], values[1]


def _pixel_map(mean: Tensor, std: Tensor) -> tuple[Tensor, Tensor] | None:
    """``(a, c)`` with checkpoint input = fovit input * a + c per channel; None if identical."""
    fovit_mean, fovit_std = _normalisation(None, None, len(mean))
    if torch.equal(mean, fovit_mean) and torch.equal(std, fovit_std):
        return None
    return fovit_std / std, (fovit_mean - mean) / std


# -- from timm ------------------------------------------------------------------------------------
def _source_state(
    source: Any, num_heads: int | None, norm_eps: float | None, grid_size: Any, layer_scale: Any
) -> tuple[dict[str, Tensor], TimmLayout, dict[str, Any]]:
    """(state dict, layout, pretrained_cfg) of a model, a state dict or a file."""
    if isinstance(source, nn.Module):
        layout = _model_layout(source)
        return dict(source.state_dict()), layout, dict(getattr(source, "pretrained_cfg", {}) or {})
    if isinstance(source, (str, os.PathLike)):
        source = read_timm_checkpoint(source)
    if not isinstance(source, Mapping):
        raise TypeError(
            "from_timm expects a timm VisionTransformer, its state dict or a checkpoint path, got "
            f"{type(source).__name__}"
        )
    state_dict = _unwrap(source)
    if state_dict is None:
        raise ValueError(f"the state dict has no {PATCH_KEY!r}: not in timm's key names")
    return state_dict, timm_layout(state_dict, num_heads, norm_eps, grid_size, layer_scale), {}


def from_timm(
    source: nn.Module | Mapping[str, Tensor] | str | os.PathLike,
    pattern: Pattern | str | None = None,
    *,
    resample: str = "area",
    pixel_mean: Sequence[float] | None = None,
    pixel_std: Sequence[float] | None = None,
    grid_size: Sequence[int] | None = None,
    **config: Any,
) -> FoveatedViT:
    """A :class:`~fovit.vit.FoveatedViT` with a pretrained timm ViT's weights, on any pattern.

    Args:
        source: a timm ``VisionTransformer``, its state dict, or a ``.safetensors`` / ``.pth``
            file of one (timm's key names).
        pattern: the token pattern (its token size must be the checkpoint's patch size); None
            takes the checkpoint's own grid (``patterns.grid((rows * p, cols * p), p)``), on which
            the model computes timm's ``forward_features``.
        resample: ``"area"`` or ``"bilinear"``, see :func:`fovit.vit.resample_pos_embed`.
        pixel_mean, pixel_std: the normalisation the checkpoint was trained with; each defaults
            to the model's ``pretrained_cfg`` value, else ImageNet's (fovit's own: nothing to
            fold).
        grid_size: (rows, cols) of the pos-embed grid when a state dict's is not square.
        **config: :class:`~fovit.vit.ViTConfig` fields. Architecture fields must agree with the
            checkpoint (a ValueError lists what differs); ``num_heads`` and ``norm_eps`` say what
            a state dict cannot (see the module docstring); ``drop_path``, ``scale`` and
            ``subpixel`` are free.

    Returns:
        The model in train mode on CPU, ``config.pos_embed == "slot"``, prefix tokens as
        registers.

    Raises:
        ValueError: unsupported variant, disagreeing settings, or a pattern of another token size.
    """
    known = {f.name for f in fields(ViTConfig)}
    unknown = sorted(set(config) - known)
    if unknown:
        raise TypeError(f"from_timm got unknown options {unknown}; known: {sorted(known)}")
    state, layout, pretrained_cfg = _source_state(
        source,
        config.get("num_heads"),
        config.get("norm_eps"),
        grid_size,
        config.get("layer_scale"),
    )
    vit_config = layout.vit_config()
    mismatched = []
    for name, value in config.items():
        have = getattr(vit_config, name)
        # LayerScale: presence is architecture, the value only an initialisation
        same = (value is None) == (have is None) if name == "layer_scale" else value == have
        if name not in NON_STRUCTURAL_FIELDS and not same:
            mismatched.append(f"{name}={value!r} asked, the checkpoint has {have!r}")
    if mismatched:
        raise ValueError(
            f"the timm checkpoint does not match the requested ViT: {'; '.join(mismatched)} "
            "(fovit.from_timm(path) takes the architecture from the checkpoint)"
        )
    free = {k: config[k] for k in (*NON_STRUCTURAL_FIELDS, "layer_scale") if k in config}
    vit_config = replace(vit_config, **free)
    p = layout.patch_size
    rows, cols = layout.grid
    target = grid((rows * p, cols * p), p) if pattern is None else get_pattern(pattern)
    if target.token_size != p:
        raise ValueError(
            f"pattern {target.name or target!r} has token size {target.token_size} but the "
            f"checkpoint's patches are {p} px; use a pattern with token_size={p} (e.g. "
            f"fovit.patterns.rings({p}, ...) or patterns.grid(canvas, {p}))"
        )
    mean, std = _normalisation(
        pretrained_cfg.get("mean") if pixel_mean is None else pixel_mean,
        pretrained_cfg.get("std") if pixel_std is None else pixel_std,
        layout.in_chans,
    )
    vit = FoveatedViT(target, vit_config)
    vit.load_state_dict(_fovit_state(state, layout, target, resample, _pixel_map(mean, std)))
    return vit


def _fovit_state(
    state: Mapping[str, Tensor],
    layout: TimmLayout,
    pattern: Pattern,
    resample: str,
    pixel_map: tuple[Tensor, Tensor] | None,
) -> dict[str, Tensor]:
    dim, prefix = layout.embed_dim, layout.num_prefix_tokens
    weight = state[PATCH_KEY]
    bias = state.get("patch_embed.proj.bias", torch.zeros(dim, dtype=weight.dtype))
    if pixel_map is not None:
        scale, shift = (v.view(1, -1, 1, 1) for v in pixel_map)
        wide = weight.double()
        bias = (bias.double() + (wide * shift).sum((1, 2, 3))).to(bias.dtype)
        weight = (wide * scale).to(weight.dtype)
    pos = state["pos_embed"][0]
    prefix_pos = None if layout.no_embed_class else pos[:prefix]
    grid_pos = pos if layout.no_embed_class else pos[prefix:]
    tokens = [state[k][0] for k in ("cls_token", "reg_token") if k in state]
    registers = torch.cat(tokens) if tokens else weight.new_zeros(0, dim)
    if prefix_pos is not None and prefix:
        registers = registers + prefix_pos
    out = {
        "patch_embed.weight": weight.reshape(dim, -1),
        "patch_embed.bias": bias,
        "pos_embed": resample_pos_embed(grid_pos.reshape(*layout.grid, dim), pattern, resample)[
            None
        ],
        "registers": registers[None],
    }
    for name in ("norm_pre", "norm"):
        for leaf in ("weight", "bias"):
            if f"{name}.{leaf}" in state:
                out[f"{name}.{leaf}"] = state[f"{name}.{leaf}"]
    for index in range(layout.depth):
        for leaf in _BLOCK_LEAVES:
            key = f"blocks.{index}.{leaf}"
            if key in state:
                out[key] = state[key]
            elif leaf in _OPTIONAL_BIASES:
                width = state[key.replace(".bias", ".weight")].shape[0]
                out[key] = torch.zeros(width, dtype=weight.dtype)
    return {k: v.detach().clone() for k, v in out.items()}


# -- to timm --------------------------------------------------------------------------------------
def _export_grid(vit: FoveatedViT) -> tuple[int, int]:
    rows_cols = grid_shape(vit.pattern)
    box = int(vit.pattern.numpy_boxes()[0, 2])
    if rows_cols is None or box != vit.pattern.token_size:
        raise ValueError(
            f"to_timm needs a uniform grid of full-resolution patches "
            f"(fovit.patterns.grid(canvas, p)); this ViT's pattern is "
            f"{vit.pattern.name or vit.pattern!r}, which a timm ViT cannot represent (tokens "
            "from boxes of several sizes or at several positions have no timm equivalent)"
        )
    return rows_cols


def to_timm_state_dict(
    vit: FoveatedViT,
    *,
    no_embed_class: bool = True,
    pixel_mean: Sequence[float] | None = None,
    pixel_std: Sequence[float] | None = None,
) -> dict[str, Tensor]:
    """A uniform-grid FoveatedViT's weights in timm's VisionTransformer key names.

    Args:
        vit: a model on ``patterns.grid(canvas, p)`` (full-resolution patches).
        no_embed_class: the layout of the target model; with False, the prefix tokens' rows of
            ``pos_embed`` are zeros (fovit folds them into the tokens).
        pixel_mean, pixel_std: the normalisation the timm model will be fed (default ImageNet's,
            fovit's own); the patch embedding is unfolded accordingly.

    Returns:
        ``{key: tensor}`` for ``VisionTransformer(img_size=canvas, patch_size=p, ...)``; the
        registers are ``cls_token`` (when ``config.class_token``) then ``reg_token``.

    Raises:
        ValueError: the pattern is not such a grid.
    """
    rows, cols = _export_grid(vit)
    config = vit.config
    p, dim, prefix = vit.pattern.token_size, config.embed_dim, config.num_registers
    state = {k: v.detach().clone() for k, v in vit.state_dict().items()}
    weight = state.pop("patch_embed.weight").reshape(dim, config.in_chans, p, p)
    bias = state.pop("patch_embed.bias")
    mean, std = _normalisation(pixel_mean, pixel_std, config.in_chans)
    pixel_map = _pixel_map(mean, std)
    if pixel_map is not None:
        scale, shift = (v.view(1, -1, 1, 1) for v in pixel_map)
        wide = weight.double() / scale
        bias = (bias.double() - (wide * shift).sum((1, 2, 3))).to(bias.dtype)
        weight = wide.to(weight.dtype)
    state.pop("pos_embed", None)
    state.pop("pos_proj.weight", None)
    state.pop("pos_proj.bias", None)
    pos = vit.position_embedding().detach()[0].clone()
    registers = state.pop("registers")[0]
    out = {PATCH_KEY: weight, "patch_embed.proj.bias": bias}
    if not no_embed_class:
        pos = torch.cat([pos.new_zeros(prefix, dim), pos])
    out["pos_embed"] = pos[None]
    first_register = 0
    if config.class_token:
        out["cls_token"] = registers[None, :1]
        first_register = 1
    if prefix > first_register:
        out["reg_token"] = registers[None, first_register:]
    out.update(state)
    return out


def to_timm(
    vit: FoveatedViT,
    model: nn.Module | None = None,
    *,
    pixel_mean: Sequence[float] | None = None,
    pixel_std: Sequence[float] | None = None,
) -> nn.Module:
    """The timm VisionTransformer that computes what a uniform-grid FoveatedViT computes.

    Args:
        vit: a model on ``patterns.grid(canvas, p)`` (full-resolution patches).
        model: a timm VisionTransformer of the same architecture to load the weights into (e.g.
            ``timm.create_model("vit_small_patch16_224", num_classes=0)``); its classifier is kept
            as it is. None builds one: ``img_size`` = the canvas, ``no_embed_class=True``,
            no classifier (``num_classes=0``).
        pixel_mean, pixel_std: the normalisation the timm model will be fed; default ``model``'s
            ``pretrained_cfg`` mean/std, else ImageNet's. A built model records them in its
            ``pretrained_cfg``.

    Returns:
        The timm model (eval mode when built here); ``forward_features`` on the normalised image
        equals ``vit`` on the same pixels at centred gaze (prefix tokens first).

    Raises:
        ImportError: timm is not installed.
        ValueError: the pattern is not a uniform grid, or ``model`` does not match.
    """
    rows, cols = _export_grid(vit)
    try:
        from timm.layers import LayerNorm
        from timm.models.vision_transformer import VisionTransformer
    except ImportError as error:
        raise ImportError("fovit.to_timm needs timm: pip install 'fovit[timm]'") from error
    config = vit.config
    p = vit.pattern.token_size
    if model is None:
        from functools import partial

        model = VisionTransformer(
            img_size=vit.pattern.canvas,
            patch_size=p,
            in_chans=config.in_chans,
            num_classes=0,
            global_pool="token" if config.class_token else "",
            embed_dim=config.embed_dim,
            depth=config.depth,
            num_heads=config.num_heads,
            mlp_ratio=config.mlp_ratio,
            qkv_bias=config.qkv_bias,
            init_values=config.layer_scale,
            class_token=config.class_token,
            no_embed_class=True,
            reg_tokens=config.num_registers - int(config.class_token),
            pre_norm=config.pre_norm,
            final_norm=config.final_norm,
            fc_norm=False,
            norm_layer=partial(LayerNorm, eps=config.norm_eps),
        ).eval()
        mean, std = _normalisation(pixel_mean, pixel_std, config.in_chans)
        model.pretrained_cfg = {
            "mean": tuple(mean.tolist()),
            "std": tuple(std.tolist()),
            "input_size": (config.in_chans, *vit.pattern.canvas),
        }
    else:
        layout = _model_layout(model)
        wanted = replace(
            _vit_layout(vit, rows, cols),
            no_embed_class=layout.no_embed_class,
            layer_scale=layout.layer_scale if config.layer_scale is not None else None,
        )
        if layout != wanted:
            differing = [
                f"{f.name}: {getattr(layout, f.name)!r} in the model vs {getattr(wanted, f.name)!r}"
                for f in fields(TimmLayout)
                if getattr(layout, f.name) != getattr(wanted, f.name)
            ]
            raise ValueError(f"the timm model does not match the ViT: {'; '.join(differing)}")
        cfg = dict(getattr(model, "pretrained_cfg", {}) or {})
        pixel_mean = cfg.get("mean") if pixel_mean is None else pixel_mean
        pixel_std = cfg.get("std") if pixel_std is None else pixel_std
    state = to_timm_state_dict(
        vit, no_embed_class=model.no_embed_class, pixel_mean=pixel_mean, pixel_std=pixel_std
    )
    if model.patch_embed.proj.bias is None:
        bias = state.pop("patch_embed.proj.bias")
        if bias.abs().max() > 0:
            raise ValueError(
                "the timm model's patch embedding has no bias but the exported one is nonzero "
                "(pass the checkpoint's pixel_mean / pixel_std, which fold into that bias)"
            )
    missing, unexpected = model.load_state_dict(state, strict=False)
    missing = [k for k in missing if not k.startswith(HEAD_PREFIXES)]
    if missing or unexpected:
        raise ValueError(f"to_timm: keys missing {missing}, unexpected {unexpected}")
    return model


def _vit_layout(vit: FoveatedViT, rows: int, cols: int) -> TimmLayout:
    config = vit.config
    return TimmLayout(
        patch_size=vit.pattern.token_size,
        grid=(rows, cols),
        reg_tokens=config.num_registers - int(config.class_token),
        no_embed_class=True,
        **{name: getattr(config, name) for name in SHARED_FIELDS},
    )

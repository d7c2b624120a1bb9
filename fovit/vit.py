"""A ViT over foveated tokens.

``FoveatedViT`` = :class:`~fovit.foveate.Foveator` + a linear patch embedding on ``C * p * p`` + a
positional embedding per token slot + register tokens + pre-norm blocks (SDPA with a key mask from
token validity, optional LayerScale) + an optional final LayerNorm. Uniform patterns (``fine``,
``coarse``) are patterns too, so the same class serves every tokenization.

Register tokens are learned vectors prepended to the sequence; their outputs are not features. A
timm class token is one of them (the first, ``config.class_token``): :func:`fovit.from_timm` maps
timm's ``num_prefix_tokens`` (class token, then registers) onto them, with any positional embedding
timm adds to prefix tokens folded into their values (a constant plus a constant).

Positional embedding:

* ``"slot"`` (default, as GIAVA): one learned vector per token slot (trunc-normal 0.02). Weights
  only fit the pattern they were trained with.
* ``"geometry"``: a learned linear map of fixed sinusoidal features of each token's box centre
  (relative to the canvas centre, in canvas pixels) and log2 box size, so weights transfer between
  patterns.

Masking: ``forward``/``forward_tokens`` pass ``valid > 0`` as the key mask (register tokens are
always attendable, so no query sees an empty key set). When the caller knows every token is inside
the image (e.g. profiling, or a pattern smaller than the frame with central gaze)
``mask_invalid=False`` skips the mask, which is faster in SDPA. That is a static argument, never a
branch on tensor values, so the forward pass runs on meta tensors and under ``torch.compile``.
"""

from __future__ import annotations

import math
import os
from dataclasses import asdict, dataclass, fields
from typing import Any, NamedTuple

import numpy as np
import torch
from torch import Tensor, nn

from fovit import checkpoint as checkpoint_format
from fovit.foveate import Foveator, Tokens
from fovit.layers import Block, LayerScale, trunc_normal_
from fovit.patterns import Pattern, get_pattern, grid_shape
from fovit.registry import Registry

__all__ = [
    "VIT_SIZES",
    "ViTConfig",
    "ViTOutput",
    "FoveatedViT",
    "read_checkpoint",
    "list_vit_sizes",
    "geometry_features",
    "resample_pos_embed",
]

CHECKPOINT_FORMAT = (
    "fovit.vit/1"  # the in-memory dict of FoveatedViT.checkpoint() (and old .pt files)
)

# Config fields that may differ between a checkpoint and the model it is loaded into.
NON_STRUCTURAL_FIELDS = ("drop_path", "scale", "subpixel")
POS_RESAMPLE_METHODS = ("area", "bilinear")

#: Named ViT sizes (:class:`ViTConfig` fields); ``VIT_SIZES.register("vit_large", {...})`` adds
#: one for :func:`fovit.create_vit`.
VIT_SIZES: Registry[dict[str, int]] = Registry("ViT size", value_type=dict)
VIT_SIZES.register("vit_tiny", {"embed_dim": 192, "depth": 12, "num_heads": 3})
VIT_SIZES.register("vit_small", {"embed_dim": 384, "depth": 12, "num_heads": 6})
VIT_SIZES.register("vit_base", {"embed_dim": 768, "depth": 12, "num_heads": 12})


def list_vit_sizes() -> list[str]:
    """Names accepted by :func:`fovit.create_vit`."""
    return VIT_SIZES.names()


MAX_CONFIG_INT = 1 << 16
"""Upper bound of ViTConfig's integer fields (width, depth, heads, channels, registers): beyond
it a configuration is a typo, refused with a message instead of an allocation failure."""
MAX_MLP_RATIO = 64.0


@dataclass(frozen=True)
class ViTConfig:
    """Architecture of a :class:`FoveatedViT` (everything but the pattern).

    Attributes:
        embed_dim: token width D.
        depth: number of blocks.
        num_heads: attention heads.
        mlp_ratio: MLP hidden width / D.
        in_chans: image channels C.
        num_registers: register tokens R prepended to the sequence (output discarded from features).
        pos_embed: ``"slot"`` or ``"geometry"`` (see module docstring).
        drop_path: stochastic depth of the last block; earlier blocks rise linearly from 0.
        final_norm: LayerNorm after the last block.
        qkv_bias: bias on the qkv projections.
        scale: foveator canvas pixels per image pixel.
        subpixel: foveator sub-pixel mode (differentiable in the gaze).
        layer_scale: initial value of a LayerScale on every residual branch (CaiT, DINOv2: 1e-5);
            None: no LayerScale.
        norm_eps: epsilon of every LayerNorm (timm's ViTs 1e-6, CLIP 1e-5).
        pre_norm: LayerNorm on the embedded sequence before the first block (CLIP).
        class_token: the first register is a class token (timm's ``cls_token``); it is encoded
            like any register, the flag tells :func:`fovit.to_timm` what to export it as.
    """

    embed_dim: int = 768
    depth: int = 12
    num_heads: int = 12
    mlp_ratio: float = 4.0
    in_chans: int = 3
    num_registers: int = 1
    pos_embed: str = "slot"
    drop_path: float = 0.0
    final_norm: bool = True
    qkv_bias: bool = True
    scale: float = 1.0
    subpixel: bool = False
    layer_scale: float | None = None
    norm_eps: float = 1e-6
    pre_norm: bool = False
    class_token: bool = False

    def __post_init__(self) -> None:
        for name in ("embed_dim", "depth", "num_heads", "in_chans", "num_registers"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int):
                raise TypeError(f"ViTConfig.{name} must be an int, got {value!r}")
            low = 0 if name == "num_registers" else 1
            if not low <= value <= MAX_CONFIG_INT:
                raise ValueError(
                    f"ViTConfig.{name} must be an int in [{low}, {MAX_CONFIG_INT}], got {value!r}"
                )
        if self.embed_dim % self.num_heads:
            raise ValueError(
                f"ViTConfig.embed_dim {self.embed_dim} must be a multiple of num_heads "
                f"{self.num_heads}"
            )
        for name in ("mlp_ratio", "drop_path", "scale"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, float)):
                raise TypeError(f"ViTConfig.{name} must be a float, got {value!r}")
            if not math.isfinite(value):
                raise ValueError(f"ViTConfig.{name} must be finite, got {value!r}")
        for name in ("final_norm", "qkv_bias", "subpixel", "pre_norm", "class_token"):
            if not isinstance(getattr(self, name), bool):
                raise TypeError(f"ViTConfig.{name} must be a bool, got {getattr(self, name)!r}")
        if not isinstance(self.pos_embed, str) or self.pos_embed not in ("slot", "geometry"):
            raise ValueError(
                f"ViTConfig.pos_embed must be 'slot' or 'geometry', got {self.pos_embed!r}"
            )
        if not 0.0 <= self.drop_path < 1.0:
            raise ValueError(f"ViTConfig.drop_path must be in [0, 1), got {self.drop_path!r}")
        if not 0 < self.mlp_ratio <= MAX_MLP_RATIO or int(self.embed_dim * self.mlp_ratio) < 1:
            raise ValueError(
                f"ViTConfig.mlp_ratio must be in (0, {MAX_MLP_RATIO}] and leave the MLP at least "
                f"one unit wide, got {self.mlp_ratio!r}"
            )
        if self.layer_scale is not None:
            if isinstance(self.layer_scale, bool) or not isinstance(self.layer_scale, (int, float)):
                raise TypeError(
                    f"ViTConfig.layer_scale must be None or a float, got {self.layer_scale!r}"
                )
            if not math.isfinite(self.layer_scale):
                raise ValueError(f"ViTConfig.layer_scale must be finite, got {self.layer_scale!r}")
        if isinstance(self.norm_eps, bool) or not isinstance(self.norm_eps, (int, float)):
            raise TypeError(f"ViTConfig.norm_eps must be a float, got {self.norm_eps!r}")
        if not (math.isfinite(self.norm_eps) and self.norm_eps > 0):
            raise ValueError(
                f"ViTConfig.norm_eps must be positive and finite, got {self.norm_eps!r}"
            )
        if self.class_token and self.num_registers < 1:
            raise ValueError(
                "ViTConfig.class_token needs a register to be the class token, got "
                f"num_registers={self.num_registers}"
            )

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> ViTConfig:
        known = {f.name for f in fields(cls)}
        unknown = set(data) - known
        if unknown:
            raise ValueError(f"unknown ViT config keys {sorted(unknown)}; known: {sorted(known)}")
        return cls(**data)


class ViTOutput(NamedTuple):
    """Encoder output.

    Attributes:
        features: (B, N, D) token features (registers dropped).
        valid: (B, N) bool, the key mask used (True = token inside the image).
        registers: (B, R, D) register token outputs (``registers[:, 0]`` is the class token's when
            ``config.class_token``).
    """

    features: Tensor
    valid: Tensor
    registers: Tensor


def geometry_features(pattern: Pattern, num_frequencies: int = 16) -> Tensor:
    """Fixed sinusoidal features of each token's box centre and size.

    Centres are measured from the canvas centre in canvas pixels (wavelengths 4 to 4096 px), the
    size as log2(size / 16) (wavelengths 1 to 64), so the same box means the same feature in every
    pattern.

    Returns:
        (N, 6 * num_frequencies) float32.
    """
    canvas_h, canvas_w = pattern.canvas
    boxes = pattern.numpy_boxes().astype(np.float64)
    size = boxes[:, 2:3]
    centre_y = boxes[:, 0:1] + size / 2 - canvas_h / 2
    centre_x = boxes[:, 1:2] + size / 2 - canvas_w / 2
    position_waves = np.geomspace(4.0, 4096.0, num_frequencies)
    size_waves = np.geomspace(1.0, 64.0, num_frequencies)
    angles = (
        2
        * np.pi
        * np.concatenate(
            [centre_y / position_waves, centre_x / position_waves, np.log2(size / 16) / size_waves],
            1,
        )
    )
    # torch.tensor (not from_numpy) follows a torch.device(...) context, e.g. meta
    return torch.tensor(np.concatenate([np.sin(angles), np.cos(angles)], 1), dtype=torch.float32)


def _window_weights(start: np.ndarray, stop: np.ndarray, cells: int, method: str) -> np.ndarray:
    """(N, cells) weight of each pretrained cell in each box's window, along one axis.

    ``start``/``stop`` are the box edges in cell units. The window is centred on the box and
    ``max(box extent, 1)`` cells wide for "area", one cell wide for "bilinear", clipped to the
    grid; a cell's weight is its overlap with the window over the window's length.
    """
    centre = (start + stop) / 2
    width = np.maximum(stop - start, 1.0) if method == "area" else np.ones_like(start)
    low = np.clip(centre - width / 2, 0, cells)
    high = np.clip(centre + width / 2, 0, cells)
    edges = np.arange(cells, dtype=np.float64)
    overlap = np.minimum(high[:, None], edges + 1) - np.maximum(low[:, None], edges)
    overlap = np.clip(overlap, 0.0, None)
    return overlap / overlap.sum(1, keepdims=True)


def resample_pos_embed(grid_embed: Tensor, pattern: Pattern, method: str = "area") -> Tensor:
    """Positional embedding of every box of ``pattern`` from a pretrained uniform grid.

    The pretrained grid spans the pattern's canvas (as timm stretches it over a new image size):
    grid cell ``(i, j)`` covers canvas rows ``[i, i + 1) * H / rows`` and columns
    ``[j, j + 1) * W / cols`` and its embedding is taken as constant there. A box's embedding is
    the average of that piecewise-constant map over a window centred on the box:

    * ``"area"`` (default): the window is the box itself, or one cell wide where the box is smaller
      than a cell. A large peripheral box averages every cell it covers.
    * ``"bilinear"``: the window is always one cell wide, which is exactly bilinear interpolation
      between cell centres at the box centre (border cells clamp), whatever the box's size.

    The two agree for boxes up to one cell and both return the grid itself for the grid's own
    boxes (weights exactly 0 or 1). "area" is the default because it transferred better: the
    held-out masked-token loss of vit_tiny MAEs moved from the ``fine`` grid onto ``foveated`` and
    onto 16/32/64-px rings, untrained, was lower with "area" in every case measured (by 0.001 to
    0.022; ``benchmarks/mae_transfer.py``, README section "Pretrained ViTs (timm)").

    Args:
        grid_embed: (rows, cols, D) pretrained embedding of each grid cell, row-major.
        pattern: the target pattern.
        method: ``"area"`` or ``"bilinear"``.

    Returns:
        (N, D) in ``grid_embed``'s dtype (computed in float64).
    """
    if method not in POS_RESAMPLE_METHODS:
        raise ValueError(
            f"pos-embed resampling method must be one of {POS_RESAMPLE_METHODS}, got {method!r}"
        )
    if grid_embed.ndim != 3:
        raise ValueError(
            f"grid_embed must have shape (rows, cols, D), got {tuple(grid_embed.shape)}"
        )
    rows, cols = grid_embed.shape[:2]
    boxes = pattern.numpy_boxes().astype(np.float64)
    height, width = pattern.canvas
    y0, x0, size = boxes[:, 0], boxes[:, 1], boxes[:, 2]
    # multiply before dividing: a box on the grid's own lines lands on whole cell numbers exactly
    weight_y = _window_weights(y0 * rows / height, (y0 + size) * rows / height, rows, method)
    weight_x = _window_weights(x0 * cols / width, (x0 + size) * cols / width, cols, method)
    embed = grid_embed.detach().to(torch.float64)
    resampled = torch.einsum(
        "ni,nj,ijd->nd",
        torch.tensor(weight_y, device=embed.device),
        torch.tensor(weight_x, device=embed.device),
        embed,
    )
    return resampled.to(grid_embed.dtype)


class FoveatedViT(nn.Module):
    """Vision transformer over a pattern's tokens.

    Args:
        pattern: a :class:`~fovit.patterns.Pattern` or registered name.
        config: the architecture.

    Attributes:
        pattern: the :class:`~fovit.patterns.Pattern` its tokens come from.
        foveator: the :class:`~fovit.foveate.Foveator` that cuts them (with ``config.scale`` and
            ``config.subpixel``).
        config: the :class:`ViTConfig`.
        embed_dim: token width D.
        num_registers: register tokens R prepended to the sequence.
        num_tokens: pattern tokens N.
    """

    def __init__(self, pattern: Pattern | str, config: ViTConfig | None = None) -> None:
        super().__init__()
        config = ViTConfig() if config is None else config
        self.config = config
        self.pattern = get_pattern(pattern)
        self.foveator = Foveator(self.pattern, scale=config.scale, subpixel=config.subpixel)
        self.embed_dim = config.embed_dim
        self.num_registers = config.num_registers
        self.num_tokens = self.pattern.num_tokens
        p = self.pattern.token_size
        self.patch_embed = nn.Linear(config.in_chans * p * p, config.embed_dim)
        if config.pos_embed == "slot":
            self.pos_embed = nn.Parameter(torch.zeros(1, self.num_tokens, config.embed_dim))
        else:
            features = geometry_features(self.pattern)
            self.register_buffer("geometry", features, persistent=False)
            self.pos_proj = nn.Linear(features.shape[1], config.embed_dim)
        self.registers = nn.Parameter(torch.zeros(1, config.num_registers, config.embed_dim))
        rates = [config.drop_path * i / max(config.depth - 1, 1) for i in range(config.depth)]
        self.blocks = nn.ModuleList(
            Block(
                config.embed_dim,
                config.num_heads,
                mlp_ratio=config.mlp_ratio,
                drop_path=rate,
                qkv_bias=config.qkv_bias,
                norm_eps=config.norm_eps,
                layer_scale=config.layer_scale,
            )
            for rate in rates
        )
        dim, eps = config.embed_dim, config.norm_eps
        self.norm_pre = nn.LayerNorm(dim, eps=eps) if config.pre_norm else nn.Identity()
        self.norm = nn.LayerNorm(dim, eps=eps) if config.final_norm else nn.Identity()
        self.reset_parameters()

    def no_weight_decay(self) -> set[str]:
        """Parameters exempt from weight decay (:func:`fovit.training.param_groups`): the
        positional embedding and the registers."""
        return {"pos_embed", "registers"} if self.config.pos_embed == "slot" else {"registers"}

    def reset_parameters(self) -> None:
        """Trunc-normal(0.02) linears, positional embedding and registers; LayerNorm at 1/0;
        LayerScale at its initial value."""
        for module in self.modules():
            if isinstance(module, nn.Linear):
                trunc_normal_(module.weight, std=0.02)
                if module.bias is not None:
                    nn.init.zeros_(module.bias)
            elif isinstance(module, nn.LayerNorm):
                nn.init.ones_(module.weight)
                nn.init.zeros_(module.bias)
            elif isinstance(module, LayerScale):
                module.reset_parameters()
        if self.config.pos_embed == "slot":
            trunc_normal_(self.pos_embed, std=0.02)
        trunc_normal_(self.registers, std=0.02)

    # -- pieces ------------------------------------------------------------------------------------
    def position_embedding(self) -> Tensor:
        """(1, N, D) positional embedding of every slot."""
        if self.config.pos_embed == "slot":
            return self.pos_embed
        return self.pos_proj(self.geometry.to(self.pos_proj.weight.dtype))[None]

    def embed_tokens(self, patches: Tensor) -> Tensor:
        """Patch embedding plus positional embedding.

        Args:
            patches: (B, N, C, p, p) float, N and p as the pattern's, C = ``config.in_chans``.

        Returns:
            (B, N, D).
        """
        p = self.pattern.token_size
        expected = (self.num_tokens, self.config.in_chans, p, p)
        if patches.ndim != 5 or tuple(patches.shape[1:]) != expected:
            raise ValueError(
                f"patches must have shape (B, N, C, p, p) = (B, {', '.join(map(str, expected))}) "
                f"for pattern {self.pattern.name or self.pattern!r}, got {tuple(patches.shape)}"
            )
        x = self.patch_embed(patches.flatten(2))
        return x + self.position_embedding()

    def encode(self, x: Tensor, key_valid: Tensor | None = None) -> tuple[Tensor, Tensor]:
        """Run the blocks on any subset of embedded tokens.

        Args:
            x: (B, M, D) embedded tokens (e.g. MAE's visible subset).
            key_valid: (B, M) bool, True where a token may be attended to; None = all.

        Returns:
            ``(features, registers)``: (B, M, D) and (B, R, D).
        """
        if x.ndim != 3 or x.shape[2] != self.embed_dim:
            raise ValueError(f"x must have shape (B, M, {self.embed_dim}), got {tuple(x.shape)}")
        batch, tokens = x.shape[:2]
        registers = self.registers.expand(batch, -1, -1).to(x.dtype)
        x = torch.cat([registers, x], 1)
        key_mask = None
        if key_valid is not None:
            if key_valid.dtype != torch.bool or tuple(key_valid.shape) != (batch, tokens):
                raise ValueError(
                    f"key_valid must be a bool tensor of shape (B, M) = ({batch}, {tokens}), got "
                    f"{key_valid.dtype} {tuple(key_valid.shape)}"
                )
            always = key_valid.new_ones(batch, self.num_registers)
            key_mask = torch.cat([always, key_valid], 1)
        x = self.norm_pre(x)
        for block in self.blocks:
            x = block(x, key_mask)
        x = self.norm(x)
        return x[:, self.num_registers :], x[:, : self.num_registers]

    def forward_tokens(self, tokens: Tokens, mask_invalid: bool = True) -> ViTOutput:
        """Encode given tokens.

        Args:
            tokens: :class:`~fovit.foveate.Tokens` with patches (B, N, C, p, p) and valid (B, N).
            mask_invalid: pass ``valid > 0`` as the key mask; False attends to every token.

        Returns:
            :class:`ViTOutput`.
        """
        valid = tokens.valid > 0
        x = self.embed_tokens(tokens.patches)
        features, registers = self.encode(x, valid if mask_invalid else None)
        return ViTOutput(features, valid, registers)

    def forward(
        self, images: Tensor, gaze: Tensor | None = None, mask_invalid: bool = True
    ) -> ViTOutput:
        """Foveate and encode.

        Args:
            images: (B, C, H, W) float.
            gaze: (B, 2) float in ``[-1, 1]`` or None (image centre).
            mask_invalid: see :meth:`forward_tokens`.

        Returns:
            :class:`ViTOutput` with features (B, N, D), valid (B, N) bool, registers (B, R, D).
        """
        return self.forward_tokens(self.foveator(images, gaze), mask_invalid=mask_invalid)

    # -- persistence -----------------------------------------------------------------------------
    def checkpoint(self) -> dict[str, Any]:
        """The dict :meth:`save` writes: format tag, config, pattern and state dict."""
        return {
            "format": CHECKPOINT_FORMAT,
            "config": asdict(self.config),
            "pattern": self.pattern.to_dict(),
            "state_dict": self.state_dict(),
        }

    def save(self, path: str | os.PathLike) -> None:
        """Write weights with config and pattern, atomically, in fovit's checkpoint format.

        A safetensors file (``.safetensors`` is the usual suffix) with the state dict's tensors
        under their own names and the config and pattern as JSON metadata, checksummed (see
        :mod:`fovit.checkpoint`).
        """
        meta = {"config": asdict(self.config), "pattern": self.pattern.to_dict()}
        VIT_CHECKPOINT.save(path, self.state_dict(), meta)

    def load_checkpoint(self, checkpoint: dict[str, Any], source: str = "checkpoint") -> None:
        """Load a :meth:`checkpoint` dict into this model, checking architecture and pattern.

        A checkpoint of a uniform grid (:func:`fovit.patterns.grid`) with per-slot positional
        embeddings loads into any other pattern: its embedding is resampled with
        :func:`resample_pos_embed` ("area").

        Raises:
            ValueError: if the architecture differs, or the pattern differs, the positional
                embedding is per slot and the saved pattern is not a uniform grid.
        """
        _check_checkpoint(checkpoint, source)
        saved_config = ViTConfig.from_dict(checkpoint["config"])
        saved_pattern = Pattern.from_dict(checkpoint["pattern"])
        mismatched = [
            f"{f.name}: {getattr(saved_config, f.name)!r} saved vs "
            f"{getattr(self.config, f.name)!r} here"
            for f in fields(ViTConfig)
            if f.name not in NON_STRUCTURAL_FIELDS
            and getattr(saved_config, f.name) != getattr(self.config, f.name)
        ]
        if mismatched:
            raise ValueError(f"{source} has a different architecture: {'; '.join(mismatched)}")
        if saved_pattern.token_size != self.pattern.token_size:
            raise ValueError(
                f"{source} was trained with token size {saved_pattern.token_size}, this model uses "
                f"{self.pattern.token_size}; the patch embedding cannot be reused"
            )
        state_dict = checkpoint["state_dict"]
        if saved_pattern != self.pattern and self.config.pos_embed == "slot":
            saved_grid = grid_shape(saved_pattern)
            if saved_grid is None:
                raise ValueError(
                    f"{source} was trained with pattern {saved_pattern!r} but this model uses "
                    f"{self.pattern!r}; per-slot positional embeddings do not transfer between "
                    "patterns (load it with its own pattern, train with pos_embed='geometry', or "
                    "pretrain on a uniform grid, whose embedding is resampled)"
                )
            grid_embed = state_dict["pos_embed"][0].reshape(*saved_grid, -1)
            state_dict = {
                **state_dict,
                "pos_embed": resample_pos_embed(grid_embed, self.pattern)[None],
            }
        self.load_state_dict(state_dict)


def _check_checkpoint(checkpoint: Any, source: str) -> None:
    if not isinstance(checkpoint, dict) or checkpoint.get("format") != CHECKPOINT_FORMAT:
        found = checkpoint.get("format") if isinstance(checkpoint, dict) else type(checkpoint)
        raise ValueError(
            f"{source} is not a fovit ViT checkpoint (format {CHECKPOINT_FORMAT!r}), "
            f"found {found!r}"
        )


def _from_legacy(content: Any) -> tuple[dict[str, Any], dict[str, Tensor]]:
    """An old ``.pt`` ViT file (read with weights_only=True) as (meta, tensors)."""
    _check_checkpoint(content, "the file")
    meta = {"config": content["config"], "pattern": content["pattern"]}
    return meta, content["state_dict"]


#: ViT files in fovit's checkpoint format (:mod:`fovit.checkpoint`).
VIT_CHECKPOINT = checkpoint_format.FileKind(
    kind="vit",
    expected="a ViT written by FoveatedViT.save() or `python -m fovit.mae export`",
    recreate="Re-create it with this fovit: FoveatedViT.save(path) or `python -m fovit.mae export "
    "RUN --out encoder.safetensors` write the current format.",
    legacy=_from_legacy,
    what="ViT",
)
FILE_KIND = VIT_CHECKPOINT.kind


def read_checkpoint(path: str | os.PathLike) -> dict[str, Any]:
    """The :meth:`FoveatedViT.checkpoint` dict stored in a ViT file (never runs code from it).

    :func:`fovit.load_vit` builds the model from it; this reads the file, and checks the saved
    config and pattern against the file's tensors before anything is built from them
    (:meth:`fovit.checkpoint.FileKind.check`, on the meta device): a config that disagrees with
    the tensors, or asks for more memory than they hold, is a CheckpointError.
    """
    stored = VIT_CHECKPOINT.load(path)
    config = VIT_CHECKPOINT.meta_dict(stored, "config")
    pattern = VIT_CHECKPOINT.meta_dict(stored, "pattern")

    def saved_model() -> FoveatedViT:
        return FoveatedViT(Pattern.from_dict(pattern), ViTConfig.from_dict(config))

    VIT_CHECKPOINT.check(stored, saved_model)  # callers build their own model (pattern, overrides)
    return {
        "format": CHECKPOINT_FORMAT,
        "config": config,
        "pattern": pattern,
        "state_dict": stored.tensors,
    }

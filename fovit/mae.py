"""Masked-autoencoder pretraining for a ViT over any token pattern, and its command line.

The encoder sees a random subset of each image's foveated tokens; a light decoder predicts the
pixels of the others. Differences from the reference MAE (facebookresearch/mae) and from GIAVA's
upstream code:

- Validity. With gaze-centred foveation some tokens come (partly or wholly) from outside the image
  and are zero padding. Only tokens with some pixels inside the image can be kept visible, only
  such tokens enter the loss, and inside a token the loss and the per-token normalisation weigh
  each pixel by its in-image fraction, so padding never enters the loss (upstream trains on
  padding).
- Keep count. A sample keeps ``round((1 - mask_ratio) * n_valid)`` of its ``n_valid`` tokens, at
  least 1 and at most ``n_valid - 1`` (so something is left to predict); with every token valid
  that is the usual ``round((1 - mask_ratio) * N)``: 5 of 20 for the foveated pattern, 81 of 324
  for fine. Batches keep a fixed width ``K = round((1 - mask_ratio) * N)``; slots beyond a sample's
  own keep count are masked out of attention. A sample with a single valid token keeps it and adds
  nothing to the loss; a sample with none keeps nothing (the encoder attends only to its registers).
- Gaze jitter. In training each sample is foveated at a gaze drawn from N(0, gaze_std^2) (clipped to
  [-1, 1]), so the encoder learns shifted, padded inputs before a policy moves the gaze.
- Targets are each token's ``p x p`` area-resampled pixels as the Foveator cuts them (normalised
  per token when ``norm_pix_loss``); masking and jitter draw from the device's generator, with no
  host round trip.

Command line (``python -m fovit.mae --help``): ``train`` (single process or torchrun), ``export``
(the encoder for ``fovit.create_vit(..., weights=...)``) and ``show`` (input | visible tokens |
reconstruction | all tokens).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import os
import sys
import time
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any, NamedTuple

import torch
from torch import Tensor, nn

from fovit import training
from fovit.checkpoint import CheckpointError
from fovit.foveate import Tokens
from fovit.layers import Block
from fovit.patterns import Pattern, get_pattern

__all__ = [
    "MAE",
    "MAEOutput",
    "TrainConfig",
    "train",
    "evaluate",
    "load_mae",
    "export_encoder",
    "transfer_mae",
    "reconstruction_figure",
    "resolve_pattern",
    "main",
]


class MAEOutput(NamedTuple):
    """What one MAE forward pass returns.

    Attributes:
        loss: () mean squared error over the masked, valid tokens (pixel-weighted inside a token).
        baseline: () the same loss for predicting each token's own mean (0 in the normalised target
            space of ``norm_pix_loss``): what the model must beat.
        pred: (B, N, C * p * p) predicted token pixels, in the target space.
        target: (B, N, C * p * p) target token pixels (normalised per token when ``norm_pix_loss``).
        pixel_weight: (B, N, p * p) in-image fraction of each token pixel.
        visible: (B, N) bool, tokens the encoder saw.
        loss_mask: (B, N) bool, masked tokens with pixels inside the image (the loss's tokens).
        tokens: the foveated :class:`~fovit.foveate.Tokens`.
        gaze: (B, 2) gaze used for foveation.
    """

    loss: Tensor
    baseline: Tensor
    pred: Tensor
    target: Tensor
    pixel_weight: Tensor
    visible: Tensor
    loss_mask: Tensor
    tokens: Tokens
    gaze: Tensor


def resolve_pattern(pattern: str | os.PathLike | Pattern | Mapping[str, Any]) -> Pattern:
    """A Pattern from a registered name, a JSON file of ``Pattern.to_dict()``, or a dict."""
    if isinstance(pattern, Pattern):
        return pattern
    if isinstance(pattern, Mapping):
        return Pattern.from_dict(pattern)
    text = os.fspath(pattern)
    if text.endswith(".json"):
        path = Path(text)
        if not path.is_file():
            raise FileNotFoundError(f"pattern file {text!r} does not exist")
        return Pattern.from_dict(json.loads(path.read_text(encoding="utf-8")))
    return get_pattern(text)


def _weighted_mean(values: Tensor, weight: Tensor) -> Tensor:
    """Weighted mean over the last dim; weight broadcasts against values; 0 where weights are 0."""
    total = weight.expand_as(values).sum(-1)
    return (values * weight).sum(-1) / total.clamp_min(1e-12)


class MAE(nn.Module):
    """Masked autoencoder with a foveated-ViT encoder.

    Args:
        encoder_or_config: a ViT from :func:`fovit.create_vit`, a size name ("vit_tiny",
            "vit_small", "vit_base") or a dict of ``create_vit`` keyword arguments.
        pattern: token pattern (name, Pattern, dict or JSON path); None takes the encoder's, or
            "foveated" for a new encoder. Must equal an existing encoder's pattern.
        mask_ratio: fraction of (valid) tokens hidden from the encoder, in (0, 1).
        decoder_width, decoder_depth, decoder_heads: decoder transformer size (MAE: 512, 8, 16).
        norm_pix_loss: normalise each target token by its own mean and standard deviation.
        gaze_std: standard deviation of the training gaze jitter in [-1, 1] units (0: always
            centred).
        mlp_ratio: decoder MLP ratio.
        **encoder_kwargs: more ``create_vit`` arguments when the encoder is built here.

    Forward:
        images: (B, C, H, W) float, normalised (0 = the mean colour, the padding value).
        gaze: (B, 2) float in [-1, 1], or None: random (jittered) in training mode, centred in eval
            mode.
        generator: a torch.Generator on the images' device for masking and jitter (default: global).

    Returns:
        :class:`MAEOutput`.
    """

    def __init__(
        self,
        encoder_or_config: nn.Module | str | Mapping[str, Any] = "vit_base",
        pattern: str | Pattern | Mapping[str, Any] | None = None,
        mask_ratio: float = 0.75,
        decoder_width: int = 512,
        decoder_depth: int = 8,
        decoder_heads: int = 16,
        norm_pix_loss: bool = True,
        gaze_std: float = 0.25,
        mlp_ratio: float = 4.0,
        **encoder_kwargs: Any,
    ) -> None:
        super().__init__()
        if isinstance(mask_ratio, bool) or not isinstance(mask_ratio, (int, float)):
            raise TypeError(f"mask_ratio must be a float in (0, 1), got {mask_ratio!r}")
        if not 0.0 < mask_ratio < 1.0:
            raise ValueError(f"mask_ratio must be in (0, 1), got {mask_ratio}")
        if not (isinstance(gaze_std, (int, float)) and math.isfinite(gaze_std) and gaze_std >= 0):
            raise ValueError(f"gaze_std must be a finite float >= 0, got {gaze_std!r}")
        for name, value in (("decoder_width", decoder_width), ("decoder_depth", decoder_depth)):
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise ValueError(f"{name} must be a positive int, got {value!r}")
        if decoder_width % decoder_heads:
            raise ValueError(
                f"decoder_width {decoder_width} must be divisible by decoder_heads {decoder_heads}"
            )

        self.encoder = self._build_encoder(encoder_or_config, pattern, encoder_kwargs)
        self.pattern: Pattern = self.encoder.pattern
        num_tokens = self.pattern.num_tokens
        self.num_keep = int(math.floor((1.0 - mask_ratio) * num_tokens + 0.5))
        if not 1 <= self.num_keep < num_tokens:
            raise ValueError(
                f"mask_ratio {mask_ratio} keeps {self.num_keep} of the pattern's {num_tokens} "
                "tokens; "
                f"it must keep between 1 and {num_tokens - 1}"
            )
        self.mask_ratio = float(mask_ratio)
        self.norm_pix_loss = bool(norm_pix_loss)
        self.gaze_std = float(gaze_std)
        self.decoder_width, self.decoder_depth = decoder_width, decoder_depth
        self.decoder_heads, self.mlp_ratio = decoder_heads, float(mlp_ratio)

        channels = 3
        token_pixels = self.pattern.token_size**2
        self.num_registers = int(getattr(self.encoder, "num_registers", 0))
        embed_dim = self.encoder.embed_dim
        self.decoder_embed = nn.Linear(embed_dim, decoder_width)
        self.mask_token = nn.Parameter(torch.zeros(1, 1, decoder_width))
        self.decoder_pos = nn.Parameter(torch.zeros(1, num_tokens, decoder_width))
        self.decoder_register_pos = nn.Parameter(torch.zeros(1, self.num_registers, decoder_width))
        self.decoder_blocks = nn.ModuleList(
            Block(decoder_width, decoder_heads, mlp_ratio=mlp_ratio) for _ in range(decoder_depth)
        )
        self.decoder_norm = nn.LayerNorm(decoder_width)
        self.decoder_pred = nn.Linear(decoder_width, channels * token_pixels)
        self._init_decoder()

    # -- construction ------------------------------------------------------------------------------
    @staticmethod
    def _build_encoder(
        encoder_or_config: nn.Module | str | Mapping[str, Any],
        pattern: str | Pattern | Mapping[str, Any] | None,
        encoder_kwargs: dict[str, Any],
    ) -> nn.Module:
        from fovit.vit import FoveatedViT, ViTConfig, create_vit

        if isinstance(encoder_or_config, nn.Module):
            if encoder_kwargs:
                raise TypeError(
                    f"encoder options {sorted(encoder_kwargs)} need a size name or a config, not a "
                    "built encoder"
                )
            encoder = encoder_or_config
            for name in ("pattern", "foveator", "embed_tokens", "encode", "config"):
                if not hasattr(encoder, name):
                    raise TypeError(
                        f"encoder {type(encoder).__name__} is not a fovit ViT (no {name!r}); "
                        "build one with fovit.create_vit"
                    )
            if pattern is not None and resolve_pattern(pattern) != encoder.pattern:
                raise ValueError(
                    f"pattern {resolve_pattern(pattern)!r} differs from the encoder's pattern "
                    f"{encoder.pattern!r}"
                )
            return encoder
        if isinstance(encoder_or_config, str):
            if pattern is None:
                pattern = "foveated"
            overrides = {"final_norm": True, **encoder_kwargs}  # MAE normalises the encoder output
            return create_vit(encoder_or_config, resolve_pattern(pattern), **overrides)
        if isinstance(encoder_or_config, Mapping):
            # {"config": ViTConfig fields, "pattern": Pattern dict}, as MAE.config() writes it
            data = dict(encoder_or_config)
            if set(data) - {"config", "pattern"} or "config" not in data:
                raise ValueError(
                    "an encoder config must be {'config': ViTConfig fields, 'pattern': pattern}, "
                    f"got keys {sorted(data)}"
                )
            config = ViTConfig.from_dict({**data["config"], **encoder_kwargs})
            chosen = pattern if pattern is not None else data.get("pattern", "foveated")
            return FoveatedViT(resolve_pattern(chosen), config)
        raise TypeError(
            "encoder_or_config must be a fovit ViT, a size name or an encoder config dict, got "
            f"{type(encoder_or_config).__name__}"
        )

    def _init_decoder(self) -> None:
        nn.init.normal_(self.mask_token, std=0.02)
        nn.init.trunc_normal_(self.decoder_pos, std=0.02)
        nn.init.trunc_normal_(self.decoder_register_pos, std=0.02)
        for module in [self.decoder_embed, self.decoder_pred, *self.decoder_blocks.modules()]:
            if isinstance(module, nn.Linear):
                nn.init.xavier_uniform_(module.weight)
                if module.bias is not None:
                    nn.init.zeros_(module.bias)

    def config(self) -> dict[str, Any]:
        """Everything needed to rebuild this MAE with :meth:`from_config` (JSON-serialisable)."""
        return {
            "encoder": {
                "config": dataclasses.asdict(self.encoder.config),
                "pattern": self.pattern.to_dict(),
            },
            "mask_ratio": self.mask_ratio,
            "decoder_width": self.decoder_width,
            "decoder_depth": self.decoder_depth,
            "decoder_heads": self.decoder_heads,
            "norm_pix_loss": self.norm_pix_loss,
            "gaze_std": self.gaze_std,
            "mlp_ratio": self.mlp_ratio,
        }

    @classmethod
    def from_config(cls, config: Mapping[str, Any]) -> MAE:
        """Rebuild from :meth:`config` (weights are not included)."""
        config = dict(config)
        encoder = dict(config.pop("encoder"))
        return cls(encoder, **config)

    # -- masking -----------------------------------------------------------------------------------
    def random_masking(
        self, token_valid: Tensor, generator: torch.Generator | None = None
    ) -> tuple[Tensor, Tensor, Tensor]:
        """Choose the visible tokens of each sample (on the device, by sorting random noise).

        Args:
            token_valid: (B, N) bool, tokens with pixels inside the image.
            generator: optional generator on token_valid's device.

        Returns:
            keep_index: (B, K) int64 token indices of the visible slots (K = ``self.num_keep``).
            keep_valid: (B, K) bool, which of those slots are really visible (a sample with few
                valid tokens fills fewer slots).
            visible: (B, N) bool, visible tokens in pattern order.
        """
        batch, num_tokens = token_valid.shape
        noise = torch.rand(
            batch, num_tokens, device=token_valid.device, generator=generator, dtype=torch.float32
        )
        noise = noise + (~token_valid).float() * 2.0  # invalid tokens sort after every valid one
        order = torch.argsort(noise, dim=1)
        n_valid = token_valid.sum(1)
        keep = torch.floor((1.0 - self.mask_ratio) * n_valid.float() + 0.5).long()
        keep = torch.minimum(keep, n_valid - 1)
        keep = torch.maximum(keep, n_valid.clamp(max=1))
        slot = torch.arange(self.num_keep, device=token_valid.device)
        keep_index = order[:, : self.num_keep]
        keep_valid = slot[None, :] < keep[:, None]
        visible = torch.zeros_like(token_valid)
        visible.scatter_(1, keep_index, keep_valid)
        return keep_index, keep_valid, visible

    def sample_gaze(
        self, batch: int, device: torch.device, generator: torch.Generator | None = None
    ) -> Tensor:
        """(B, 2) gaze drawn from N(0, gaze_std^2), clipped to [-1, 1] (zeros when gaze_std is
        0)."""
        if self.gaze_std == 0:
            return torch.zeros(batch, 2, device=device)
        gaze = torch.randn(batch, 2, device=device, generator=generator) * self.gaze_std
        return gaze.clamp(-1.0, 1.0)

    # -- forward -----------------------------------------------------------------------------------
    @staticmethod
    def token_content(tokens: Tokens, pixel_weight: Tensor) -> Tensor:
        """(B, N, C * p * p) the image content of each token pixel, padding removed.

        A token pixel averages its source block including any zero padding, so a pixel whose block
        is a fraction ``w`` inside the image holds ``w`` times the in-image mean; dividing by ``w``
        recovers that mean. Pixels wholly outside the image (``w = 0``) are 0 and carry no weight.
        """
        values = tokens.patches.flatten(2).float()
        weight = pixel_weight.repeat(1, 1, tokens.patches.shape[2])  # channel-major, like values
        return torch.where(weight > 0, values / weight.clamp_min(1e-12), torch.zeros_like(values))

    def targets(self, tokens: Tokens, pixel_weight: Tensor) -> Tensor:
        """(B, N, C * p * p) regression targets.

        :meth:`token_content`, normalised per token over its in-image pixels when ``norm_pix_loss``.
        """
        target = self.token_content(tokens, pixel_weight)
        if not self.norm_pix_loss:
            return target
        weight = pixel_weight.repeat(1, 1, tokens.patches.shape[2])
        mean = _weighted_mean(target, weight)[..., None]
        var = _weighted_mean((target - mean) ** 2, weight)[..., None]
        return (target - mean) / torch.sqrt(var + 1e-6)

    def forward(
        self,
        images: Tensor,
        gaze: Tensor | None = None,
        generator: torch.Generator | None = None,
    ) -> MAEOutput:
        if not isinstance(images, Tensor) or images.ndim != 4 or images.shape[1] != 3:
            raise ValueError(
                "images must be a (B, 3, H, W) float tensor, got "
                f"{getattr(images, 'shape', type(images).__name__)}"
            )
        batch = images.shape[0]
        if gaze is None:
            gaze = (
                self.sample_gaze(batch, images.device, generator)
                if self.training
                else torch.zeros(batch, 2, device=images.device)
            )
        # One foveation of [image, ones]: the last channel is each token pixel's in-image fraction.
        ones = torch.ones_like(images[:, :1])
        both = self.encoder.foveator(torch.cat([images, ones], 1), gaze)
        tokens = Tokens(both.patches[:, :, :3], both.valid)
        pixel_weight = both.patches[:, :, 3].flatten(2).float()  # (B, N, p*p)
        token_valid = tokens.valid > 0

        keep_index, keep_valid, visible = self.random_masking(token_valid, generator)
        embedded = self.encoder.embed_tokens(tokens.patches)  # (B, N, D)
        dim = embedded.shape[-1]
        kept = embedded.gather(1, keep_index[..., None].expand(-1, -1, dim))
        if self.num_registers == 0:
            # attention needs one key per sample; slot 0 of an all-padding sample is finite padding
            keep_valid = keep_valid.clone()
            keep_valid[:, 0] = True
        features, registers = self.encoder.encode(kept, keep_valid)

        pred = self.decode(features, registers, keep_index, keep_valid, token_valid)
        target = self.targets(tokens, pixel_weight)
        loss_mask = token_valid & ~visible
        weight = pixel_weight.repeat(1, 1, 3)  # (B, N, C * p * p), matches the flattened channels
        per_token = _weighted_mean((pred.float() - target) ** 2, weight)
        baseline_token = _weighted_mean(
            (target - _weighted_mean(target, weight)[..., None]) ** 2, weight
        )
        count = loss_mask.sum().clamp_min(1)
        loss = (per_token * loss_mask).sum() / count
        baseline = (baseline_token * loss_mask).sum().detach() / count
        return MAEOutput(
            loss, baseline, pred, target, pixel_weight, visible, loss_mask, tokens, gaze
        )

    def decode(
        self,
        features: Tensor,
        registers: Tensor,
        keep_index: Tensor,
        keep_valid: Tensor,
        token_valid: Tensor,
    ) -> Tensor:
        """Predict every token's pixels from the visible tokens' features.

        Args:
            features: (B, K, D) encoder output of the kept slots.
            registers: (B, R, D) encoder register outputs.
            keep_index: (B, K) token index of each kept slot.
            keep_valid: (B, K) bool, slots that were really visible.
            token_valid: (B, N) bool, tokens with pixels inside the image (attention keys).

        Returns:
            (B, N, C * p * p) predictions.
        """
        batch, num_tokens = token_valid.shape
        width = self.decoder_width
        visible_embed = self.decoder_embed(features)
        mask_token = self.mask_token.to(visible_embed.dtype)
        visible_embed = torch.where(keep_valid[..., None], visible_embed, mask_token)
        sequence = mask_token.expand(batch, num_tokens, width).scatter(
            1, keep_index[..., None].expand(-1, -1, width), visible_embed
        )
        sequence = sequence + self.decoder_pos
        key_mask = token_valid
        if self.num_registers:
            register_embed = self.decoder_embed(registers) + self.decoder_register_pos
            sequence = torch.cat([register_embed, sequence], 1)
            key_mask = torch.cat([token_valid.new_ones(batch, self.num_registers), token_valid], 1)
        else:
            key_mask = key_mask.clone()
            key_mask[:, 0] = True  # never an all-masked attention row
        for block in self.decoder_blocks:
            sequence = block(sequence, key_mask)
        sequence = self.decoder_norm(sequence[:, self.num_registers :])
        return self.decoder_pred(sequence)

    def reconstruct(self, output: MAEOutput) -> Tensor:
        """Predicted token pixels in image units, (B, N, C, p, p), padded as the encoder's input.

        With ``norm_pix_loss`` the prediction is de-normalised with each target token's own mean and
        standard deviation (as in the MAE paper's figures). Predictions are multiplied by the pixel
        weights (padding shows as 0, like the input tokens); visible tokens keep their true pixels.
        """
        patches = output.tokens.patches.float()
        batch, num_tokens, channels, p, _ = patches.shape
        weight = output.pixel_weight.repeat(1, 1, channels)
        pred = output.pred.float()
        if self.norm_pix_loss:
            content = self.token_content(output.tokens, output.pixel_weight)
            mean = _weighted_mean(content, weight)[..., None]
            std = torch.sqrt(_weighted_mean((content - mean) ** 2, weight)[..., None] + 1e-6)
            pred = pred * std + mean
        pred = (pred * weight).view(batch, num_tokens, channels, p, p)
        return torch.where(output.visible[..., None, None, None], patches, pred)


# --------------------------------------------------------------------------------------------------
# Saving, loading, export
# --------------------------------------------------------------------------------------------------


def _check_pattern(config: Mapping[str, Any], pattern: Pattern | None, source: str) -> None:
    if pattern is None:
        return
    saved = Pattern.from_dict(config["encoder"]["pattern"])
    if saved != pattern:
        raise ValueError(
            f"{source} was trained on pattern {saved.name or 'custom'!r} ({saved.num_tokens} "
            f"tokens, canvas {saved.canvas}) but pattern {pattern.name or 'custom'!r} "
            f"({pattern.num_tokens} tokens, canvas {pattern.canvas}) was asked for"
        )


def _load_run_checkpoint(
    run_or_file: str | os.PathLike, map_location: Any = "cpu"
) -> tuple[Path, dict[str, Any]]:
    """A run folder's newest intact checkpoint (damaged newer ones skipped with a warning), or a
    checkpoint file, loaded and verified."""
    path = Path(run_or_file)
    if path.is_file():
        return path, training.load_checkpoint(path, map_location=map_location)
    if not path.exists():
        raise FileNotFoundError(f"{str(path)!r} is neither a checkpoint file nor a run folder")
    found = training.CheckpointManager(path / "checkpoints").load_latest(map_location)
    if found is None:
        raise FileNotFoundError(
            f"run folder {str(path)!r} holds no checkpoints (checkpoints/step_*.safetensors)"
        )
    return found


def _run_config(run_or_file: str | os.PathLike) -> TrainConfig:
    """The TrainConfig a run was trained with (from its checkpoint, else its config.json)."""
    path, checkpoint = _load_run_checkpoint(run_or_file)
    saved = checkpoint["extra"].get("train")
    if saved is None:
        config_file = path.parent.parent / "config.json"
        if not config_file.is_file():
            raise ValueError(f"{str(path)!r} does not record its training settings")
        saved = json.loads(config_file.read_text(encoding="utf-8"))["train"]
    known = {field.name for field in dataclasses.fields(TrainConfig)}
    return TrainConfig(**{key: value for key, value in saved.items() if key in known})


def load_mae(
    run_or_file: str | os.PathLike,
    pattern: str | Pattern | None = None,
    map_location: Any = "cpu",
) -> MAE:
    """An MAE from a run folder (its newest intact checkpoint) or a checkpoint file, in eval mode.

    Args:
        run_or_file: ``RUN`` (as given to ``train --out``) or a checkpoint file in
            ``RUN/checkpoints/``.
        pattern: when given, the checkpoint's pattern must equal it (a clear error otherwise).
        map_location: where to load the tensors.

    Raises:
        FileNotFoundError: no such file or no checkpoint in the folder.
        fovit.checkpoint.CheckpointError: not an intact MAE training checkpoint.
    """
    path, ckpt = _load_run_checkpoint(run_or_file, map_location)
    config = ckpt["extra"].get("mae")
    if config is None or "model" not in ckpt["state"]:
        raise CheckpointError(f"{str(path)!r} is a training checkpoint but not an MAE one")
    _check_pattern(config, None if pattern is None else resolve_pattern(pattern), str(path))
    mae = MAE.from_config(config)
    mae.load_state_dict(ckpt["state"]["model"])
    return mae.eval()


def transfer_mae(
    mae: MAE,
    pattern: str | Pattern | Mapping[str, Any],
    resample: str = "area",
    **changes: Any,
) -> MAE:
    """The MAE moved from its uniform grid onto another pattern, as :func:`fovit.from_timm` moves a
    timm ViT: the encoder's and the decoder's per-slot positional embeddings are resampled
    (:func:`fovit.vit.resample_pos_embed`), every other weight is kept. On its own pattern the MAE
    is copied (with ``changes``).

    Args:
        mae: an MAE on a uniform grid (:func:`fovit.patterns.grid`), or on ``pattern`` itself.
        pattern: the new pattern (same token size).
        resample: ``"area"`` or ``"bilinear"``.
        **changes: other values of ``mask_ratio``, ``gaze_std`` or the encoder's ``drop_path``.

    Returns:
        The new MAE (in the mode ``mae`` was in).

    Raises:
        ValueError: ``mae`` is not on a uniform grid, or the token size differs.
    """
    from fovit.patterns import grid_shape
    from fovit.vit import resample_pos_embed

    target = resolve_pattern(pattern)
    rows_cols = grid_shape(mae.pattern)
    if rows_cols is None and target != mae.pattern:
        raise ValueError(
            f"transfer_mae needs an MAE on a uniform grid (patterns.grid), got pattern "
            f"{mae.pattern.name or mae.pattern!r}"
        )
    if target.token_size != mae.pattern.token_size:
        raise ValueError(
            f"pattern {target.name or 'custom'!r} has token size {target.token_size}, the MAE "
            f"{mae.pattern.token_size}: the patch embedding and the pixel head cannot be reused"
        )
    allowed = {"mask_ratio", "gaze_std", "drop_path"}
    if set(changes) - allowed:
        raise TypeError(f"transfer_mae can change {sorted(allowed)}, got {sorted(changes)}")
    config = mae.config()
    encoder = dict(config.pop("encoder"))
    encoder["config"] = {
        **encoder["config"],
        **{k: v for k, v in changes.items() if k == "drop_path"},
    }
    encoder["pattern"] = target.to_dict()
    config.update({k: v for k, v in changes.items() if k != "drop_path"})
    moved = MAE(encoder, **config)
    state = mae.state_dict()
    for key in ("encoder.pos_embed", "decoder_pos"):
        if key in state and target != mae.pattern:
            grid_embed = state[key][0].reshape(*rows_cols, -1)
            state[key] = resample_pos_embed(grid_embed, target, resample)[None]
    moved.load_state_dict(state)
    return moved.train(mae.training)


def export_encoder(
    run_or_file: str | os.PathLike,
    out: str | os.PathLike,
    pattern: str | Pattern | None = None,
) -> Path:
    """Write the encoder alone (a ViT file, see :meth:`fovit.vit.FoveatedViT.save`), loadable
    with ``fovit.create_vit(..., weights=out)`` / ``load_vit``; with ``pattern``, an MAE on a
    uniform grid is first moved onto it (:func:`transfer_mae`)."""
    mae = load_mae(run_or_file)
    if pattern is not None and resolve_pattern(pattern) != mae.pattern:
        mae = transfer_mae(mae, pattern)
    out = Path(out)
    mae.encoder.save(out)
    return out


def initial_mae(cfg: TrainConfig, pattern: Pattern) -> MAE:
    """The MAE a run starts from: fresh, or from ``cfg.init``.

    ``cfg.init`` may be an MAE run folder or training checkpoint (encoder and decoder; moved onto
    ``pattern`` with :func:`transfer_mae` when that differs), a fovit ViT checkpoint
    (``python -m fovit.mae export``) or a timm ViT checkpoint (``.safetensors`` / ``.pth`` in
    timm's key names): then only the encoder starts pretrained, resampled onto ``pattern`` where
    needed. The architecture must agree with ``cfg`` (``--size``, ``--depth``, decoder options).
    """
    settings = dict(
        mask_ratio=cfg.mask_ratio,
        decoder_width=cfg.decoder_width,
        decoder_depth=cfg.decoder_depth,
        decoder_heads=cfg.decoder_heads,
        norm_pix_loss=cfg.norm_pix_loss,
        gaze_std=cfg.gaze_std,
    )
    depth = {} if cfg.depth is None else {"depth": cfg.depth}
    if cfg.init is None:
        return MAE(cfg.size, pattern, drop_path=cfg.drop_path, **depth, **settings)
    from fovit.vit import VIT_SIZES, create_vit

    init = Path(cfg.init)
    if not init.exists():
        raise FileNotFoundError(f"--init {str(init)!r} does not exist")
    saved_mae = _read_mae(init)
    if saved_mae is None:  # an encoder: fovit or timm
        encoder = create_vit(cfg.size, pattern, weights=init, drop_path=cfg.drop_path, **depth)
        return MAE(encoder, **settings)
    wanted = {**VIT_SIZES[cfg.size], **depth}
    differing = [
        f"{name} {getattr(saved_mae.encoder.config, name)} in --init vs {value} asked"
        for name, value in wanted.items()
        if getattr(saved_mae.encoder.config, name) != value
    ]
    differing += [
        f"{name} {getattr(saved_mae, name)!r} in --init vs {settings[name]!r} asked"
        for name in ("decoder_width", "decoder_depth", "decoder_heads", "norm_pix_loss")
        if getattr(saved_mae, name) != settings[name]
    ]
    if differing:
        raise ValueError(f"--init {str(init)!r} has another architecture: {'; '.join(differing)}")
    changes = dict(mask_ratio=cfg.mask_ratio, gaze_std=cfg.gaze_std, drop_path=cfg.drop_path)
    return transfer_mae(saved_mae, pattern, **changes).train()


def _read_mae(path: Path) -> MAE | None:
    """The MAE in a run folder or training checkpoint, None for any other (encoder) file."""
    from fovit import checkpoint as checkpoint_format
    from fovit.timm import is_timm_checkpoint

    if path.is_dir():
        return load_mae(path)
    kind = checkpoint_format.file_kind(path)
    if kind == training.CHECKPOINT_KIND:
        return load_mae(path)  # CheckpointError if it is not an MAE's
    if kind is not None or is_timm_checkpoint(path):
        return None  # a ViT file or a timm checkpoint
    try:  # an old .pt file: a training checkpoint, or else an encoder
        training.load_checkpoint(path)
    except (checkpoint_format.CorruptCheckpointError, checkpoint_format.UnsafeCheckpointError):
        raise
    except CheckpointError:
        return None
    return load_mae(path)


# --------------------------------------------------------------------------------------------------
# Training
# --------------------------------------------------------------------------------------------------


@dataclasses.dataclass
class TrainConfig:
    """Settings of an MAE pretraining run (the ``train`` command's options).

    ``batch`` is per process; the effective batch is ``batch * world_size`` and, unless ``lr`` is
    given, the learning rate is ``blr * effective_batch / 256`` (MAE's rule).
    """

    out: str
    pattern: str = "foveated"
    data: str = "synthetic"
    size: str = "vit_base"
    depth: int | None = None
    epochs: int = 10
    steps: int | None = None
    batch: int = 64
    blr: float = 1.5e-4
    lr: float | None = None
    min_lr_ratio: float = 0.0
    warmup_epochs: float | None = None
    weight_decay: float = 0.05
    clip_grad: float | None = None
    mask_ratio: float = 0.75
    gaze_std: float = 0.25
    norm_pix_loss: bool = True
    decoder_width: int = 512
    decoder_depth: int = 8
    decoder_heads: int = 16
    drop_path: float = 0.0
    image_size: int | None = None
    synthetic_images: int = 5000
    workers: int = 2
    save_every: int = 500
    keep: int = 2
    log_every: int = 10
    eval_images: int = 0
    seed: int = 0
    device: str | None = None
    threads: int | None = None
    amp: bool = True
    resume: bool = False
    init: str | None = None

    def __post_init__(self) -> None:
        positive = {
            "epochs": self.epochs,
            "batch": self.batch,
            "log_every": self.log_every,
            "synthetic_images": self.synthetic_images,
        }
        for name, value in positive.items():
            if value < 1:
                raise ValueError(f"{name} must be >= 1, got {value}")
        if self.steps is not None and self.steps < 1:
            raise ValueError(f"steps must be >= 1, got {self.steps}")
        if self.save_every < 0 or self.workers < 0 or self.eval_images < 0:
            raise ValueError("save_every, workers and eval_images must be >= 0")
        if not 0.0 < self.mask_ratio < 1.0:
            raise ValueError(f"mask_ratio must be in (0, 1), got {self.mask_ratio}")


_NO_WEIGHT_DECAY = {"pos_embed", "registers", "mask_token", "decoder_pos", "decoder_register_pos"}


def _param_groups(model: nn.Module, weight_decay: float) -> list[dict[str, Any]]:
    """AdamW groups: no weight decay for biases, norms, positional embeddings and special tokens."""
    decay, no_decay = [], []
    for name, param in model.named_parameters():
        if not param.requires_grad:
            continue
        leaf = name.rsplit(".", 1)[-1]
        skip = param.ndim <= 1 or leaf in _NO_WEIGHT_DECAY
        (no_decay if skip else decay).append(param)
    return [
        {"params": decay, "weight_decay": weight_decay},
        {"params": no_decay, "weight_decay": 0.0},
    ]


def _image_size(cfg: TrainConfig, pattern: Pattern) -> tuple[int, int]:
    if cfg.image_size is None:
        return pattern.canvas
    return (cfg.image_size, cfg.image_size)


def build_dataset(cfg: TrainConfig, pattern: Pattern) -> Any:
    """The training set: an image folder or ``synthetic`` images, with MAE augmentation."""
    from fovit import images

    size = _image_size(cfg, pattern)
    transform = images.TrainTransform(size)
    if cfg.data == "synthetic":
        return images.SyntheticImages(
            cfg.synthetic_images, size, transform=transform, seed=cfg.seed
        )
    return images.ImageFolder(cfg.data, transform, seed=cfg.seed)


@torch.no_grad()
def evaluate(
    mae: MAE,
    dataset: Any,
    batch_size: int = 32,
    seed: int = 0,
    jitter: bool = False,
    device: torch.device | str | None = None,
) -> dict[str, float]:
    """Masked-token loss against two context-free baselines over a dataset, with fixed masks.

    - ``baseline``: predict each masked token's own mean (the zero prediction with
      ``norm_pix_loss``, loss ~1 per token). It even knows the true mean, but nothing else.
    - ``slot_baseline``: predict, for each token slot, the average target of that slot over this
      very dataset (fitted on the evaluation data, so optimistic): the best a model can do that
      ignores the visible tokens.

    Uses its own generator (seeded by ``seed``), so it neither depends on nor disturbs the global
    RNG.

    Args:
        mae: the model (evaluated in eval mode, then put back).
        dataset: items (3, H, W) float.
        batch_size: images per forward pass.
        seed: masking (and jitter) seed.
        jitter: foveate at jittered gaze as in training (else centred).
        device: default: the model's device.

    Returns:
        {"loss", "baseline", "slot_baseline", "ratio" (loss / baseline), "tokens"}: means over all
        masked valid tokens of the dataset.
    """
    device = torch.device(device) if device is not None else next(mae.parameters()).device
    generator = torch.Generator(device=device).manual_seed(seed)
    was_training = mae.training
    mae.eval()
    losses, baselines, targets, weights, masks = [], [], [], [], []
    for start in range(0, len(dataset), batch_size):
        items = [dataset[i] for i in range(start, min(len(dataset), start + batch_size))]
        batch = torch.stack(items).to(device)
        gaze = mae.sample_gaze(batch.shape[0], device, generator) if jitter else None
        out = mae(batch, gaze=gaze, generator=generator)
        weight = out.pixel_weight.repeat(1, 1, 3)
        per_token = _weighted_mean((out.pred.float() - out.target) ** 2, weight)
        token_mean = _weighted_mean(out.target, weight)[..., None]
        losses.append(per_token[out.loss_mask].cpu())
        baselines.append(
            _weighted_mean((out.target - token_mean) ** 2, weight)[out.loss_mask].cpu()
        )
        targets.append(out.target.cpu())
        weights.append(weight.cpu())
        masks.append(out.loss_mask.cpu())
    mae.train(was_training)
    target, weight, mask = torch.cat(targets), torch.cat(weights), torch.cat(masks)
    # The constant per slot that minimises the loss: a per-pixel mean of the target over the loss
    # tokens, each token's pixels weighted as in its own loss (w / sum of its w).
    slot_weight = weight / weight.sum(-1, keepdim=True).clamp_min(1e-12) * mask[..., None]
    slot_mean = (target * slot_weight).sum(0) / slot_weight.sum(0).clamp_min(1e-12)
    slot_loss = _weighted_mean((slot_mean[None] - target) ** 2, weight)[mask]
    loss = torch.cat(losses).mean().item() if mask.any() else float("nan")
    baseline = torch.cat(baselines).mean().item() if mask.any() else float("nan")
    return {
        "loss": loss,
        "baseline": baseline,
        "slot_baseline": slot_loss.mean().item() if mask.any() else float("nan"),
        "ratio": loss / max(baseline, 1e-12),
        "tokens": int(mask.sum()),
    }


def _eval_dataset(cfg: TrainConfig, pattern: Pattern, num_images: int) -> Any:
    """Held-out images: generated with another seed, or the data folder centre-cropped."""
    from fovit import images

    size = _image_size(cfg, pattern)
    if cfg.data == "synthetic":
        return images.SyntheticImages(
            num_images, size, transform=images.EvalTransform(size), seed=cfg.seed + 1_000_003
        )
    folder = images.ImageFolder(cfg.data, images.EvalTransform(size), seed=cfg.seed)
    return torch.utils.data.Subset(folder, range(min(num_images, len(folder))))


def _evaluate_both(mae: MAE, dataset: Any, seed: int) -> dict[str, dict[str, float]]:
    return {
        "centred": evaluate(mae, dataset, seed=seed),
        "jittered": evaluate(mae, dataset, seed=seed, jitter=True),
    }


def _describe_eval(result: Mapping[str, Mapping[str, float]], num_images: int) -> str:
    lines = [f"held-out evaluation on {num_images} images (masked valid tokens only):"]
    for name, row in result.items():
        lines.append(
            f"  {name:9s} gaze: loss {row['loss']:.4f} | per-token-mean baseline "
            f"{row['baseline']:.4f} | best per-slot constant {row['slot_baseline']:.4f} "
            f"| {row['tokens']} tokens"
        )
    return "\n".join(lines)


# What may change when a run is resumed (python -m fovit.mae train ... --resume), by config.json
# name: the total steps (from --steps or --epochs; the cosine is re-planned), the lr (from --lr or
# --blr) and the options below; options that shape the model are compared through "mae" (the
# MAE's config), everything else is fixed. See training.ResumeRules.
RESUME_RULES = training.ResumeRules(
    steps="total_steps",
    lrs=("lr",),
    free=(
        *(
            f"train.{name}"
            for name in (
                "out", "resume", "epochs", "steps", "blr", "lr", "warmup_epochs", "workers",
                "save_every", "keep", "log_every", "eval_images", "device", "threads",
                # these reach the model only through "mae", compared there:
                "pattern", "size", "depth", "mask_ratio", "gaze_std", "norm_pix_loss",
                "decoder_width", "decoder_depth", "decoder_heads", "drop_path",
            )
        ),
        "world_size",  # CheckpointManager warns: random streams do not continue exactly
        "steps_per_epoch",
    ),
    model=("mae.encoder", "mae.decoder_width", "mae.decoder_depth", "mae.decoder_heads",
           "mae.mlp_ratio"),
)  # fmt: skip


def train(
    cfg: TrainConfig, callback: Callable[[int, MAEOutput], None] | None = None
) -> dict[str, Any]:
    """Pretrain an MAE as ``cfg`` says; single process, or one of torchrun's processes.

    Writes ``cfg.out/config.json``, ``cfg.out/log.jsonl`` (rank 0) and ``cfg.out/checkpoints/``.
    With ``cfg.resume`` the newest intact checkpoint is continued exactly (weights, optimizer,
    schedule, scaler, data position, every rank's RNG); settings may change on resume only as
    :data:`RESUME_RULES` says. Without it, a folder that holds a run is refused
    (:class:`fovit.training.RunFolder`).

    Args:
        cfg: the run's settings.
        callback: called as ``callback(step, output)`` after every optimizer step (all ranks).

    Returns:
        {"step", "loss", "model" (the unwrapped MAE), "checkpoint" (last path or None), "eval"}.
    """
    if cfg.threads is not None:
        torch.set_num_threads(cfg.threads)
    info = training.init_distributed(cfg.device)
    try:
        return _train(cfg, info, callback)
    finally:
        training.cleanup_distributed()


def _train(
    cfg: TrainConfig,
    info: training.DistInfo,
    callback: Callable[[int, MAEOutput], None] | None,
) -> dict[str, Any]:
    run = training.RunFolder(cfg.out, resume=cfg.resume, settings_file="config.json")
    pattern = resolve_pattern(cfg.pattern)
    if run.checkpoint is not None:
        saved_mae = run.checkpoint["extra"].get("mae")
        if not isinstance(saved_mae, dict):
            raise training.RunError(
                f"cannot resume {cfg.out!r}: {str(run.checkpoint_path)!r} is not an MAE checkpoint"
            )
        try:
            _check_pattern(saved_mae, pattern, str(run.checkpoint_path))
        except ValueError as error:
            raise training.RunError(f"cannot resume {cfg.out!r}: {error}") from None
    training.seed_everything(cfg.seed)  # identical initial weights for any world size
    mae = initial_mae(cfg, pattern).to(info.device)
    training.seed_everything(cfg.seed + info.rank)  # but a different random stream per rank

    dataset = build_dataset(cfg, pattern)
    loader = training.ResumableLoader(
        dataset,
        cfg.batch,
        seed=cfg.seed,
        num_workers=cfg.workers,
        pin_memory=info.device.type == "cuda",
    )
    total_steps = cfg.steps if cfg.steps is not None else cfg.epochs * loader.steps_per_epoch
    if cfg.warmup_epochs is None:  # MAE: 40 of 800 epochs; a resumed run keeps its warm-up
        warmup_steps = run.saved("warmup_steps", max(1, round(0.05 * total_steps)))
    else:
        warmup_steps = round(cfg.warmup_epochs * loader.steps_per_epoch)
    warmup_steps = min(warmup_steps, total_steps)
    effective_batch = cfg.batch * info.world_size
    lr = cfg.lr if cfg.lr is not None else cfg.blr * effective_batch / 256
    settings = {
        "train": dataclasses.asdict(cfg),
        "mae": mae.config(),
        "world_size": info.world_size,
        "effective_batch": effective_batch,
        "lr": lr,
        "total_steps": total_steps,
        "warmup_steps": warmup_steps,
        "steps_per_epoch": loader.steps_per_epoch,
        "images": len(dataset),
    }
    run.check_settings(settings, RESUME_RULES)

    optimizer = torch.optim.AdamW(_param_groups(mae, cfg.weight_decay), lr=lr, betas=(0.9, 0.95))
    scheduler = training.cosine_schedule(optimizer, warmup_steps, total_steps, cfg.min_lr_ratio)
    scaler = training.grad_scaler(info.device, enabled=cfg.amp)
    model = training.wrap_ddp(mae, info)
    ckpt = training.CheckpointManager(
        run.checkpoint_dir,
        every=cfg.save_every,
        keep=cfg.keep,
        model=mae,
        optimizer=optimizer,
        scheduler=scheduler,
        scaler=scaler,
        loader=loader,
    )
    step = run.restore(ckpt)
    run.write_settings(settings)
    logger = training.JsonlLogger(run.directory / "log.jsonl")
    if step == 0:
        logger.log(event="start", **{k: v for k, v in settings.items() if k != "train"})

    bar = training.ProgressBar(
        total_steps,
        initial=step,
        desc=f"mae {pattern.name or 'custom'}",
        unit="step",
        item_unit="img",
    )
    batches = iter(loader)
    model.train()
    last_path = None
    loss_value = float("nan")
    window_start, window_images = time.monotonic(), 0
    while step < total_steps:
        images = next(batches).to(info.device, non_blocking=True)
        with training.autocast(info.device, enabled=cfg.amp):
            output = model(images)
        training.optimizer_step(
            output.loss,
            optimizer,
            scaler,
            parameters=mae.parameters(),
            clip_grad_norm=cfg.clip_grad,
            scheduler=scheduler,
        )
        step += 1
        window_images += images.shape[0] * info.world_size
        stats = training.all_reduce_mean(torch.stack([output.loss.detach(), output.baseline]))
        loss_value, baseline_value = stats.tolist()
        bar.update(1, items=images.shape[0] * info.world_size, loss=loss_value, base=baseline_value)
        if step % cfg.log_every == 0 or step == total_steps:
            now = time.monotonic()
            logger.log(
                step=step,
                epoch=loader.epoch,
                loss=loss_value,
                baseline=baseline_value,
                lr=optimizer.param_groups[0]["lr"],
                images_per_s=window_images / max(now - window_start, 1e-9),
            )
            window_start, window_images = now, 0
        path = ckpt.maybe_save(
            step,
            final=step == total_steps,
            mae=mae.config(),
            train=dataclasses.asdict(cfg),
            **run.checkpoint_extra(),
        )
        last_path = path or last_path
        if callback is not None:
            callback(step, output)
    bar.close()
    result: dict[str, Any] = {
        "step": step,
        "loss": loss_value,
        "model": mae,
        "checkpoint": last_path,
    }
    if info.is_distributed:
        result["ranks_agree"] = _check_ranks_agree(mae, logger, step)
    if cfg.eval_images and info.is_main:
        eval_set = _eval_dataset(cfg, pattern, cfg.eval_images)
        result["eval"] = _evaluate_both(mae, eval_set, cfg.seed)
        logger.log(event="eval", step=step, images=len(eval_set), **result["eval"])
        bar.write(_describe_eval(result["eval"], len(eval_set)))
    logger.close()
    return result


def _check_ranks_agree(model: nn.Module, logger: training.JsonlLogger, step: int) -> bool:
    """Compare every rank's weights (per-tensor float64 sums); a mismatch means DDP lost sync."""
    sums = torch.stack([value.detach().double().sum() for value in model.state_dict().values()])
    gathered = training.all_gather_objects(sums.cpu())
    agree = all(torch.equal(gathered[0], other) for other in gathered[1:])
    logger.log(
        event="ranks",
        step=step,
        world_size=len(gathered),
        agree=agree,
        checksums=[float(g.sum()) for g in gathered],
    )
    if not agree:
        raise RuntimeError(f"ranks ended with different weights after {step} steps (DDP desync)")
    return agree


# --------------------------------------------------------------------------------------------------
# Reconstruction figure
# --------------------------------------------------------------------------------------------------


def reconstruction_figure(
    mae: MAE,
    image: Tensor,
    gaze: Sequence[float] | None = None,
    seed: int = 0,
) -> Any:
    """The MAE figure for one image: input | visible tokens | reconstruction | all tokens.

    Every panel is the gaze-centred canvas: the input with the pattern drawn over it, the visible
    tokens (masked ones grey), the visible tokens plus the predicted ones (:meth:`MAE.reconstruct`)
    and every token as the encoder would see it (the best reconstruction at token resolution).

    Args:
        mae: a trained model.
        image: (3, H, W) float, normalised.
        gaze: (x, y) in [-1, 1]; default centred.
        seed: seed of the random mask.

    Returns:
        (H_c + label strip, 4 * W_c + 3 gaps, 3) uint8 RGB numpy array.
    """
    from fovit import viz
    from fovit.images import IMAGENET_MEAN, IMAGENET_STD

    device = next(mae.parameters()).device
    images = image[None].to(device)
    gaze_t = torch.tensor([list(gaze) if gaze is not None else [0.0, 0.0]], device=device)
    generator = torch.Generator(device=device).manual_seed(seed)
    was_training = mae.training
    mae.eval()
    with torch.no_grad():
        out = mae(images, gaze=gaze_t, generator=generator)
        recon = mae.reconstruct(out)[0]
        canvas = mae.encoder.foveator.canvas(images, gaze_t)[0]
    mae.train(was_training)
    pattern = mae.pattern
    patches = out.tokens.patches[0]
    valid = out.tokens.valid[0] > 0
    visible = out.visible[0]

    def picture(values: Tensor) -> Any:  # normalised (3, H, W), NaN = grey
        return viz.to_rgb_uint8(values, IMAGENET_MEAN, IMAGENET_STD)

    grey = float("nan")
    panels = [
        viz.draw_pattern(picture(canvas), pattern),
        picture(viz.paint_tokens(pattern, patches, visible, fill=grey)),
        picture(viz.paint_tokens(pattern, recon, valid, fill=grey)),
        picture(viz.paint_tokens(pattern, patches, valid, fill=grey)),
    ]
    labels = [
        "input",
        f"visible ({int(visible.sum())}/{pattern.num_tokens})",
        "reconstruction",
        "all tokens",
    ]
    return viz.side_by_side(panels, labels)


# --------------------------------------------------------------------------------------------------
# Command line
# --------------------------------------------------------------------------------------------------


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="python -m fovit.mae",
        description="MAE pretraining of foveated ViTs: train, export the encoder, show "
        "reconstructions.",
    )
    commands = parser.add_subparsers(dest="command", required=True)
    defaults = TrainConfig(out="")

    t = commands.add_parser(
        "train",
        help="pretrain (single process, or under torchrun for several GPUs/nodes)",
        description="Pretrain an MAE. Multi-GPU/multi-node: torchrun --nproc-per-node N -m "
        "fovit.mae train ... (--batch is per process; lr = blr * batch * world_size / 256).",
    )
    t.add_argument("--out", required=True, help="run folder: config.json, log.jsonl, checkpoints/")
    t.add_argument("--pattern", default=defaults.pattern, help="pattern name or .json file")
    t.add_argument("--data", default=defaults.data, help="image folder, or 'synthetic'")
    t.add_argument("--size", default=defaults.size, help="vit_tiny | vit_small | vit_base")
    t.add_argument("--depth", type=int, default=None, help="encoder blocks (default: the size's)")
    t.add_argument("--epochs", type=int, default=defaults.epochs)
    t.add_argument(
        "--steps", type=int, default=None, help="total optimizer steps (overrides --epochs)"
    )
    t.add_argument("--batch", type=int, default=defaults.batch, help="images per process per step")
    t.add_argument("--blr", type=float, default=defaults.blr, help="base lr for batch 256")
    t.add_argument("--lr", type=float, default=None, help="absolute lr (overrides --blr)")
    t.add_argument("--min-lr-ratio", type=float, default=defaults.min_lr_ratio)
    t.add_argument(
        "--warmup-epochs", type=float, default=None, help="default: 5%% of the steps (MAE 40/800)"
    )
    t.add_argument("--weight-decay", type=float, default=defaults.weight_decay)
    t.add_argument("--clip-grad", type=float, default=None)
    t.add_argument("--mask-ratio", type=float, default=defaults.mask_ratio)
    t.add_argument("--gaze-std", type=float, default=defaults.gaze_std)
    t.add_argument(
        "--norm-pix-loss", action=argparse.BooleanOptionalAction, default=defaults.norm_pix_loss
    )
    t.add_argument("--decoder-width", type=int, default=defaults.decoder_width)
    t.add_argument("--decoder-depth", type=int, default=defaults.decoder_depth)
    t.add_argument("--decoder-heads", type=int, default=defaults.decoder_heads)
    t.add_argument("--drop-path", type=float, default=defaults.drop_path)
    t.add_argument("--image-size", type=int, default=None, help="square crops; default: canvas")
    t.add_argument("--synthetic-images", type=int, default=defaults.synthetic_images)
    t.add_argument("--workers", type=int, default=defaults.workers, help="data loader processes")
    t.add_argument(
        "--save-every", type=int, default=defaults.save_every, help="steps (0: end only)"
    )
    t.add_argument("--keep", type=int, default=defaults.keep, help="checkpoints to keep")
    t.add_argument("--log-every", type=int, default=defaults.log_every, help="steps per log line")
    t.add_argument(
        "--eval-images",
        type=int,
        default=defaults.eval_images,
        help="held-out images for a final loss-vs-baseline evaluation (0: none)",
    )
    t.add_argument("--seed", type=int, default=defaults.seed)
    t.add_argument("--device", default=None, help="cpu | cuda (default: cuda when available)")
    t.add_argument("--threads", type=int, default=None, help="torch CPU threads per process")
    t.add_argument("--amp", action=argparse.BooleanOptionalAction, default=defaults.amp)
    t.add_argument("--resume", action="store_true", help="continue the run's newest checkpoint")
    t.add_argument(
        "--init",
        default=None,
        metavar="PATH",
        help="start from pretrained weights: an MAE run or checkpoint (encoder and decoder), an "
        "encoder (fovit.mae export) or a timm ViT checkpoint (.safetensors/.pth); weights on a "
        "uniform grid are resampled onto --pattern",
    )

    v = commands.add_parser(
        "eval", help="masked-token loss vs context-free baselines on held-out images"
    )
    v.add_argument("run", help="run folder or checkpoint file")
    v.add_argument("--data", default=None, help="image folder (default: the run's own data)")
    v.add_argument("--images", type=int, default=256, help="how many images")
    v.add_argument("--seed", type=int, default=0, help="mask seed")

    e = commands.add_parser("export", help="write the encoder alone (for create_vit(weights=...))")
    e.add_argument("run", help="run folder or checkpoint file")
    e.add_argument("--out", required=True, help="encoder file, e.g. encoder.safetensors")
    e.add_argument(
        "--pattern",
        default=None,
        help="move an MAE trained on a uniform grid onto this pattern first (name or .json)",
    )

    s = commands.add_parser("show", help="PNG: input | visible tokens | reconstruction | tokens")
    s.add_argument("run", help="run folder or checkpoint file")
    s.add_argument("--image", default=None, help="input image (default: a synthetic one)")
    s.add_argument("--out", required=True, help="output PNG")
    s.add_argument("--gaze", type=float, nargs=2, default=(0.0, 0.0), metavar=("X", "Y"))
    s.add_argument("--seed", type=int, default=0, help="mask seed")
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of ``python -m fovit.mae`` (bad files and run folders: one line, exit 2)."""
    from fovit.cli import run_command

    args = _parser().parse_args(argv)
    return run_command("python -m fovit.mae", lambda: _run(args))


def _run(args: argparse.Namespace) -> int:
    if args.command == "train":
        options = {k: v for k, v in vars(args).items() if k != "command"}
        result = train(TrainConfig(**options))
        if training.is_main_process():
            print(
                f"done: {result['step']} steps, loss {result['loss']:.4f}; checkpoint "
                f"{result['checkpoint']}"
            )
        return 0
    if args.command == "eval":
        model = load_mae(args.run)
        run_config = _run_config(args.run)
        if args.data is not None:
            run_config = dataclasses.replace(run_config, data=args.data)
        dataset = _eval_dataset(run_config, model.pattern, args.images)
        result = _evaluate_both(model, dataset, args.seed)
        print(_describe_eval(result, len(dataset)))
        print(json.dumps(result))
        return 0
    if args.command == "export":
        path = export_encoder(args.run, args.out, pattern=args.pattern)
        print(f"wrote encoder {path}")
        return 0
    # show
    from fovit import images

    mae = load_mae(args.run)
    size = mae.pattern.canvas
    if args.image is None:
        picture = images.SyntheticImages(1, size, seed=12345).image(0)
    else:
        picture = images.read_image(args.image)
    figure = reconstruction_figure(
        mae, images.EvalTransform(size)(picture), gaze=args.gaze, seed=args.seed
    )
    images.write_image(args.out, figure)
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())

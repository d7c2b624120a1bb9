"""The masked autoencoder: a foveated-ViT encoder, random masking of valid tokens, a light decoder.

See :mod:`fovit.mae` for how it differs from the reference MAE.
"""

from __future__ import annotations

import dataclasses
import math
import os
from collections.abc import Mapping
from pathlib import Path
from typing import Any, NamedTuple

import torch
from torch import Tensor, nn

from fovit.files import read_json
from fovit.foveate import Tokens
from fovit.layers import Block
from fovit.patterns import Pattern, get_pattern

__all__ = ["MAE", "MAEOutput", "resolve_pattern"]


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
        return Pattern.from_dict(read_json(path, "a pattern file (Pattern.to_dict() as JSON)"))
    return get_pattern(text)


def weighted_mean(values: Tensor, weight: Tensor) -> Tensor:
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
        from fovit.factory import create_vit
        from fovit.vit import FoveatedViT, ViTConfig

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

    def no_weight_decay(self) -> set[str]:
        """The decoder's parameters exempt from weight decay (the encoder declares its own,
        :func:`fovit.training.param_groups`): the mask token and the positional embeddings."""
        return {"mask_token", "decoder_pos", "decoder_register_pos"}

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
            ``(keep_index, keep_valid, visible)``:

            - keep_index: (B, K) int64 token indices of the visible slots (K = ``self.num_keep``).
            - keep_valid: (B, K) bool, which of those slots are really visible (a sample with few
              valid tokens fills fewer slots).
            - visible: (B, N) bool, visible tokens in pattern order.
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
        mean = weighted_mean(target, weight)[..., None]
        var = weighted_mean((target - mean) ** 2, weight)[..., None]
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
        per_token = weighted_mean((pred.float() - target) ** 2, weight)
        baseline_token = weighted_mean(
            (target - weighted_mean(target, weight)[..., None]) ** 2, weight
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
            mean = weighted_mean(content, weight)[..., None]
            std = torch.sqrt(weighted_mean((content - mean) ** 2, weight)[..., None] + 1e-6)
            pred = pred * std + mean
        pred = (pred * weight).view(batch, num_tokens, channels, p, p)
        return torch.where(output.visible[..., None, None, None], patches, pred)

"""GazePolicy: look (gaze), focus (foveated ViT), act (conditional flow matching).

::

    image (B,3,H,W) --resize, ImageNet norm--> ViT(pattern)(image, gaze) --> features (B,N,Dv)
      + valid --Q-Former (16 queries, masked)--> image tokens (B,16,D)
    state (B,S) [+ gaze (B,2)] --min-max--> proprio MLP --> proprio token (B,1,D)
    FlowTransformer(x_t (B,K,A), t | proprio token, image tokens) --8 Euler steps--> chunk (B,K,A)

Where the gaze comes from depends on the variant (see ``config.py``). Batches use LeRobot key
names (:mod:`fovit_robot.vocab`); the inputs are the config's (``PolicyConfig.input_features``):
``config.image_key`` (``observation.images.left_eye``) (B, 3, H, W) uint8 or float in [0, 1] and
``config.state_key`` (``observation.state``) (B, S), S = ``config.state_dim`` (21); for training
also ``observation.gaze`` (B, 2), ``action`` (B, K, A), A = ``config.action_dim`` (21),
``action_is_pad`` (B, K) bool and, for fov-act, ``action.gaze`` (B, K, 2) (the gaze over the chunk).
"""

from __future__ import annotations

import dataclasses
import os
from collections.abc import Mapping
from typing import Any

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

import fovit_robot.vocab as vocab
from fovit import checkpoint
from fovit_robot.policy.config import VIT_OPTION_FIELDS, PolicyConfig
from fovit_robot.policy.flow import FlowTransformer, euler_sample, flow_matching_loss
from fovit_robot.policy.qformer import QFormer

#: The smallest half range MinMaxNormalizer divides by: a dim whose [min, max] is narrower is scaled
#: as if it spanned its centre +- this (a joint that never moves maps to 0).
MIN_HALF_RANGE = 1e-4


class MinMaxNormalizer(nn.Module):
    """Maps each dim's [min, max] to [-1, 1] (constant dims to 0); the stats are buffers.

    Args:
        dim: feature size.
    """

    def __init__(self, dim: int) -> None:
        super().__init__()
        self.register_buffer("low", -torch.ones(dim))
        self.register_buffer("high", torch.ones(dim))

    def set_stats(self, low: Any, high: Any, name: str = "stats") -> None:
        low = torch.as_tensor(np.asarray(low, dtype=np.float32)).reshape(-1)
        high = torch.as_tensor(np.asarray(high, dtype=np.float32)).reshape(-1)
        if low.shape != self.low.shape or high.shape != self.high.shape:
            raise ValueError(
                f"MinMaxNormalizer: {name} min/max must have {self.low.numel()} values, "
                f"got {low.numel()} and {high.numel()}"
            )
        if not (torch.isfinite(low).all() and torch.isfinite(high).all()) or (high < low).any():
            raise ValueError(f"MinMaxNormalizer: {name} min/max must be finite with min <= max")
        self.low.copy_(low)
        self.high.copy_(high)

    def _centre_half(self) -> tuple[torch.Tensor, torch.Tensor]:
        return (self.high + self.low) / 2, ((self.high - self.low) / 2).clamp_min(MIN_HALF_RANGE)

    def normalize(self, x: torch.Tensor) -> torch.Tensor:
        centre, half = self._centre_half()
        return (x - centre) / half

    def unnormalize(self, x: torch.Tensor) -> torch.Tensor:
        centre, half = self._centre_half()
        return x * half + centre


def _stat_range(stats: Mapping[str, Any], key: str) -> tuple[Any, Any]:
    if key not in stats:
        raise KeyError(f"GazePolicy: dataset stats lack {key!r} (have {sorted(stats)})")
    entry = stats[key]
    for low_name, high_name in (("min", "max"), ("low", "high")):
        if low_name in entry and high_name in entry:
            return entry[low_name], entry[high_name]
    raise KeyError(f"GazePolicy: stats[{key!r}] needs 'min' and 'max', has {sorted(entry)}")


class GazePolicy(nn.Module):
    """The flow matching policy in any of its four variants.

    Args:
        config: a validated PolicyConfig.
        stats: dataset statistics, ``{config.state_key: {"min", "max"}, "action": {...}}``
            (arrays of state_dim / action_dim values); None keeps [-1, 1] ranges (set them later
            with ``set_stats``).
        gaze_model: for fov-unet, a trained GazeUNet (frozen here); None builds one from
            ``config.gaze_unet`` whose weights are expected to come from a checkpoint.
        load_vit_weights: read ``config.vit_weights`` (False when a checkpoint brings the weights).
    """

    def __init__(
        self,
        config: PolicyConfig,
        stats: Mapping[str, Any] | None = None,
        gaze_model: nn.Module | None = None,
        load_vit_weights: bool = True,
    ) -> None:
        super().__init__()
        if not isinstance(config, PolicyConfig):
            raise TypeError(
                f"GazePolicy: config must be a PolicyConfig, got {type(config).__name__}"
            )
        import fovit

        vit_options = {} if config.vit_depth is None else {"depth": config.vit_depth}
        weights = config.vit_weights if load_vit_weights else None
        if weights is None:
            vit_options = {"final_norm": False, **vit_options, **config.vit_options}
        else:  # the checkpoint fills in what the config leaves out
            vit_options.update(config.vit_options)
        self.vit = fovit.create_vit(
            config.vit,
            pattern=config.pattern,
            num_registers=config.num_registers,
            pos_embed=config.vit_pos_embed,
            drop_path=config.vit_drop_path,
            weights=weights,
            **vit_options,
        )
        resolved_vit_options = dict(config.vit_options)
        if weights is not None:  # what the checkpoint filled in, so a saved policy rebuilds it
            resolved_vit_options = {
                name: getattr(self.vit.config, name) for name in VIT_OPTION_FIELDS
            }
        num_tokens = self.vit.pattern.num_tokens
        self.qformer = QFormer(
            self.vit.embed_dim,
            config.width,
            num_tokens,
            num_queries=config.num_queries,
            num_layers=config.qformer_layers,
            num_heads=config.num_heads,
            mlp_ratio=config.mlp_ratio,
            dropout=config.dropout,
        )
        self.proprio_mlp = nn.Sequential(
            nn.Linear(config.proprio_dim, config.width),
            nn.GELU(),
            nn.Linear(config.width, config.width),
        )
        self.flow = FlowTransformer(
            config.output_dim,
            config.chunk_size,
            config.width,
            config.depth,
            config.num_heads,
            mlp_ratio=config.mlp_ratio,
            dropout=config.dropout,
            timestep_dim=config.timestep_dim,
            timestep_hidden=config.timestep_hidden,
            timestep_scale=config.timestep_scale,
        )
        self.gaze_model: nn.Module | None = None
        resolved_gaze_unet: dict[str, Any]
        if config.gaze_source == "unet":
            from fovit_robot.gaze import GazeUNet

            if gaze_model is None:
                gaze_model = GazeUNet.from_config(config.gaze_unet)
            elif not isinstance(gaze_model, GazeUNet):
                raise TypeError(
                    f"GazePolicy: gaze_model must be a GazeUNet, got {type(gaze_model)}"
                )
            resolved_gaze_unet = gaze_model.config()
            self.gaze_model = gaze_model.freeze()
        elif gaze_model is not None:
            raise ValueError(f"GazePolicy: variant {config.variant!r} takes no gaze_model")
        else:
            resolved_gaze_unet = dict(config.gaze_unet)
        # The caller's config is left as it was; this one records what was resolved (the ViT
        # options a checkpoint filled in, the gaze UNet's architecture), so a saved policy
        # rebuilds the same network.
        self.config = dataclasses.replace(
            config, vit_options=resolved_vit_options, gaze_unet=resolved_gaze_unet
        )
        self.state_norm = MinMaxNormalizer(config.state_dim)
        self.action_norm = MinMaxNormalizer(config.action_dim)
        if stats is not None:
            self.set_stats(stats)
        weights = torch.ones(config.output_dim)
        weights[config.action_dim :] = config.gaze_loss_weight
        self.register_buffer("loss_dim_weights", weights, persistent=False)
        # ImageNet normalisation as one multiply-add: (x - mean) / std = x * scale + shift.
        mean = torch.tensor(vocab.IMAGENET_MEAN).view(1, 3, 1, 1)
        std = torch.tensor(vocab.IMAGENET_STD).view(1, 3, 1, 1)
        self.register_buffer("image_scale", 1.0 / std, persistent=False)
        self.register_buffer("image_shift", -mean / std, persistent=False)

    # ---------------------------------------------------------------------------------- setup
    def set_stats(self, stats: Mapping[str, Any]) -> None:
        """Min-max stats from ``{config.state_key: {"min", "max"}, "action": {...}}``."""
        key = self.config.state_key
        self.state_norm.set_stats(*_stat_range(stats, key), name=key)
        self.action_norm.set_stats(*_stat_range(stats, vocab.ACTION_KEY), name=vocab.ACTION_KEY)

    def trainable_parameter_groups(self) -> dict[str, list[nn.Parameter]]:
        """Trainable parameters as ``vit`` and ``head`` (the rest; the frozen UNet has none)."""
        vit = [p for p in self.vit.parameters() if p.requires_grad]
        vit_ids = {id(p) for p in vit}
        head = [p for p in self.parameters() if p.requires_grad and id(p) not in vit_ids]
        return {"vit": vit, "head": head}

    # ------------------------------------------------------------------------------------ inputs
    def _image(self, batch: Mapping[str, torch.Tensor]) -> torch.Tensor:
        key = self.config.image_key
        if key not in batch:
            raise KeyError(f"GazePolicy: batch lacks the image {key!r} (has {sorted(batch)})")
        images = batch[key]
        if images.dim() != 4 or images.shape[1] != 3:
            raise ValueError(f"GazePolicy: {key} must be (B, 3, H, W), got {tuple(images.shape)}")
        return images

    def _raw_images(self, batch: Mapping[str, torch.Tensor]) -> torch.Tensor:
        """The batch's images as (B, 3, H, W) floats in [0, 1] at ``config.image_size``."""
        images = self._image(batch)
        images = images.float() / 255.0 if images.dtype == torch.uint8 else images.float()
        if tuple(images.shape[-2:]) != self.config.image_size:
            images = F.interpolate(
                images,
                size=self.config.image_size,
                mode="bilinear",
                antialias=True,
                align_corners=False,
            )
        return images

    def _normalized_images(self, batch: Mapping[str, torch.Tensor]) -> torch.Tensor:
        """ImageNet-normalised (B, 3, H, W) floats at ``config.image_size`` from the batch's
        uint8 (0..255) or float ([0, 1]) images: one new tensor, scaled and shifted in place (no
        [0, 1] copy of the frame in between unless it has to be resized first)."""
        images = self._image(batch)
        if tuple(images.shape[-2:]) != self.config.image_size:
            return self._raw_images(batch).mul_(self.image_scale).add_(self.image_shift)
        if images.dtype == torch.uint8:
            return images.float().mul_(self.image_scale / 255.0).add_(self.image_shift)
        return images.float().mul(self.image_scale).add_(self.image_shift)

    def _unet_gaze(self, batch: Mapping[str, torch.Tensor]) -> torch.Tensor:
        if vocab.UNET_GAZE_KEY in batch:
            return batch[vocab.UNET_GAZE_KEY].float()
        assert self.gaze_model is not None
        with torch.no_grad():
            return self.gaze_model(self._raw_images(batch)).float()

    def _current_gaze(
        self, batch: Mapping[str, torch.Tensor], gaze: torch.Tensor | None
    ) -> torch.Tensor | None:
        """(B, 2) foveation centre for this step, or None for uniform variants."""
        source = self.config.gaze_source
        if source == "none":
            return None
        if gaze is not None:
            return gaze.float()
        if source == "unet":
            gaze = self._unet_gaze(batch)
        elif self.training:
            if vocab.GAZE_KEY not in batch:
                raise KeyError(
                    f"GazePolicy: fov-act training needs the recorded gaze {vocab.GAZE_KEY!r}"
                )
            gaze = batch[vocab.GAZE_KEY].float()  # teacher forcing
        else:
            images = self._image(batch)
            gaze = torch.zeros(images.shape[0], 2, device=images.device)  # image centre
        if self.training and self.config.gaze_noise_std > 0:
            gaze = gaze + self.config.gaze_noise_std * torch.randn_like(gaze)
        return gaze.clamp(-1.0, 1.0)

    def encode(
        self, batch: Mapping[str, torch.Tensor], gaze: torch.Tensor | None = None
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor | None]:
        """Conditioning for the flow transformer.

        Args:
            batch: observation batch (image and state).
            gaze: (B, 2) foveation centre to use; None picks it per variant (UNet, recorded gaze in
                training, image centre at inference for fov-act).

        Returns:
            proprio_token (B, 1, D), image_tokens (B, Q, D), gaze (B, 2) or None (uniform variants).
        """
        gaze = self._current_gaze(batch, gaze)
        out = self.vit(self._normalized_images(batch), gaze)
        image_tokens = self.qformer(out.features, out.valid)
        key = self.config.state_key
        if key not in batch:
            raise KeyError(f"GazePolicy: batch lacks the state {key!r} (has {sorted(batch)})")
        state = batch[key].float()
        if state.shape[-1] != self.config.state_dim:
            raise ValueError(
                f"GazePolicy: {key} must have {self.config.state_dim} dims (config.state_dim), "
                f"got {tuple(state.shape)}"
            )
        proprio = self.state_norm.normalize(state)
        if gaze is not None:
            proprio = torch.cat([proprio, gaze], dim=-1)
        return self.proprio_mlp(proprio).unsqueeze(1), image_tokens, gaze

    def _target(self, batch: Mapping[str, torch.Tensor]) -> torch.Tensor:
        actions = batch[vocab.ACTION_KEY].float()
        if actions.dim() != 3 or actions.shape[1:] != (
            self.config.chunk_size,
            self.config.action_dim,
        ):
            raise ValueError(
                f"GazePolicy: {vocab.ACTION_KEY} must be (B, {self.config.chunk_size}, "
                f"{self.config.action_dim}), got {tuple(actions.shape)}"
            )
        target = self.action_norm.normalize(actions)
        if self.config.gaze_source == "policy":
            if vocab.ACTION_GAZE_KEY not in batch:
                raise KeyError(
                    f"GazePolicy: fov-act training needs the gaze chunk {vocab.ACTION_GAZE_KEY!r}"
                )
            target = torch.cat([target, batch[vocab.ACTION_GAZE_KEY].float()], dim=-1)
        return target

    # ---------------------------------------------------------------------------------- training
    def compute_loss(
        self, batch: Mapping[str, torch.Tensor], generator: torch.Generator | None = None
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Flow matching loss as tensors (no host synchronisation).

        Returns:
            loss: scalar tensor; per_dim: (A,) detached squared error per output dim.
        """
        target = self._target(batch)
        proprio_token, image_tokens, _ = self.encode(batch)

        def velocity(x_t: torch.Tensor, t: torch.Tensor) -> torch.Tensor:
            return self.flow(x_t, t, proprio_token, image_tokens)

        pad = batch.get(vocab.ACTION_IS_PAD_KEY)
        return flow_matching_loss(velocity, target, pad, self.loss_dim_weights, generator=generator)

    def forward(
        self, batch: Mapping[str, torch.Tensor], generator: torch.Generator | None = None
    ) -> tuple[torch.Tensor, dict[str, float]]:
        """Flow matching loss on one batch.

        Args:
            batch: a training batch (see the module docstring for keys and shapes).
            generator: optional RNG for the flow noise and times (default: torch's global one).

        Returns:
            ``(loss, metrics)``:

            - loss: scalar tensor.
            - metrics: ``loss``, ``action_loss`` and, for fov-act, ``gaze_loss`` (floats).
        """
        loss, per_dim = self.compute_loss(batch, generator)
        metrics = {
            "loss": float(loss.detach()),
            "action_loss": float(per_dim[: self.config.action_dim].mean()),
        }
        if self.config.gaze_source == "policy":
            metrics["gaze_loss"] = float(per_dim[self.config.action_dim :].mean())
        return loss, metrics

    # --------------------------------------------------------------------------------- inference
    @torch.no_grad()
    def sample_chunk(
        self,
        batch: Mapping[str, torch.Tensor],
        gaze: torch.Tensor | None = None,
        steps: int | None = None,
        generator: torch.Generator | None = None,
    ) -> tuple[torch.Tensor, torch.Tensor | None]:
        """Sample an action chunk and say where the policy looked.

        Args:
            batch: observation batch (image, state).
            gaze: (B, 2) foveation centre (fov-act: the previous plan's gaze); None = per variant.
            steps: Euler steps (default ``config.flow_steps``).
            generator: optional RNG for the initial noise.

        Returns:
            (chunk, gaze): the (B, K, A) chunk in robot units (in normalised units when the stats
            are the identity [-1, 1] ranges), for fov-act A = action_dim + 2 with the gaze (in
            [-1, 1]) last; the (B, 2) foveation centre used, or None for the uniform variants.
        """
        proprio_token, image_tokens, used_gaze = self.encode(batch, gaze)
        image_kv = self.flow.project_image_tokens(image_tokens)  # the same at every Euler step

        def velocity(x_t: torch.Tensor, t: torch.Tensor) -> torch.Tensor:
            return self.flow(x_t, t, proprio_token, image_tokens, image_kv=image_kv)

        shape = (proprio_token.shape[0], self.config.chunk_size, self.config.output_dim)
        sample = euler_sample(
            velocity,
            shape,
            steps or self.config.flow_steps,
            proprio_token.device,
            generator=generator,
        ).clamp(-1.0, 1.0)
        actions = self.action_norm.unnormalize(sample[..., : self.config.action_dim])
        return torch.cat([actions, sample[..., self.config.action_dim :]], dim=-1), used_gaze

    def predict_chunk(
        self,
        batch: Mapping[str, torch.Tensor],
        gaze: torch.Tensor | None = None,
        steps: int | None = None,
        generator: torch.Generator | None = None,
    ) -> torch.Tensor:
        """(B, K, A) action chunk of :meth:`sample_chunk` (the gaze it used left out).

        Episodes (replanning, temporal ensembling, fov-act's gaze) are run by
        :class:`fovit_robot.policy.PolicyRollout`.
        """
        return self.sample_chunk(batch, gaze, steps, generator)[0]

    # ---------------------------------------------------------------------------- checkpoints
    def save(self, path: str | os.PathLike, extra: Mapping[str, Any] | None = None) -> None:
        """Write config + weights atomically, in fovit's checkpoint format.

        A safetensors file (:mod:`fovit.checkpoint`): the state dict's tensors (normalisation
        stats and the frozen UNet included) and, as JSON, the config and ``extra`` (e.g. the step
        and evaluation results), checksummed.
        """
        meta = {**dict(extra or {}), "config": self.config.to_dict()}
        POLICY_CHECKPOINT.save(path, self.state_dict(), meta)

    @classmethod
    def load(cls, path: str | os.PathLike, map_location: str | torch.device = "cpu") -> GazePolicy:
        """Rebuild a policy written by ``save`` (or a training run directory: its
        ``policy.safetensors``). Nothing in the file is executed: old ``.pt`` files are read with
        ``torch.load(weights_only=True)``.

        Raises:
            FileNotFoundError: no such file.
            fovit.checkpoint.CheckpointError: not an intact policy file (the message names the
                file and what it is).
        """
        path = policy_file(path)
        stored = POLICY_CHECKPOINT.load(path)
        config = POLICY_CHECKPOINT.meta_dict(stored, "config")

        def saved_policy() -> GazePolicy:
            return cls(PolicyConfig.from_dict(config), load_vit_weights=False)

        return POLICY_CHECKPOINT.build(stored, saved_policy).to(map_location).eval()


POLICY_FILE = "policy.safetensors"  # a training run's export (EMA weights)
LEGACY_POLICY_FILE = "policy.pt"  # what older fovit versions wrote


#: Policy files in fovit's checkpoint format (:mod:`fovit.checkpoint`).
POLICY_CHECKPOINT = checkpoint.FileKind(
    kind="gaze_policy",
    expected="a policy written by GazePolicy.save() or `python -m fovit_robot.train`",
    recreate="Re-create it with this fovit: `python -m fovit_robot.train ... --resume` on its run "
    f"exports {POLICY_FILE} again from the run's checkpoints.",
    legacy=checkpoint.tagged_legacy("gaze_policy"),
    what="policy",
)
FILE_KIND = POLICY_CHECKPOINT.kind


def policy_file(path: str | os.PathLike) -> str:
    """The policy file of ``path``: itself, or a training run directory's export (its old
    ``policy.pt`` when it has no ``policy.safetensors``).

    Raises:
        FileNotFoundError: a directory without a policy export, or no such path.
    """
    from fovit.training import exported_file

    return exported_file(
        path,
        (POLICY_FILE, LEGACY_POLICY_FILE),
        f"expected {POLICY_CHECKPOINT.expected}; a training run folder gets {POLICY_FILE} when it "
        "ends",
    )


def observation_to_batch(
    observation: Mapping[str, Any],
    image_key: str,
    device: torch.device | str = "cpu",
    state_key: str = vocab.STATE_KEY,
) -> dict[str, torch.Tensor]:
    """One observation (env-style or LeRobot-style) -> a batch of one.

    Env style: ``{"agent_pos": (S,), "pixels": {"left_eye": (H, W, 3) uint8}}`` (the camera is
    the part of ``image_key`` after its last dot). LeRobot style: ``{state_key: (S,) or (1, S),
    image_key: (3, H, W) / (1, 3, H, W) / (H, W, 3)}``.

    Returns:
        ``{image_key: (1, 3, H, W), state_key: (1, S)}`` tensors on ``device``.
    """
    if vocab.AGENT_POS_KEY in observation:
        state = observation[vocab.AGENT_POS_KEY]
        pixels = observation.get(vocab.PIXELS_KEY)
        camera = image_key.rsplit(".", 1)[-1]
        if isinstance(pixels, Mapping):
            if camera not in pixels:
                raise KeyError(
                    f"observation_to_batch: pixels lack camera {camera!r} (have {sorted(pixels)})"
                )
            image = pixels[camera]
        elif pixels is not None:
            image = pixels
        else:
            raise KeyError(f"observation_to_batch: env observation has no {vocab.PIXELS_KEY!r}")
    else:
        if state_key not in observation or image_key not in observation:
            raise KeyError(
                f"observation_to_batch: need {vocab.AGENT_POS_KEY!r}+{vocab.PIXELS_KEY!r} or "
                f"{state_key!r}+{image_key!r}, got {sorted(observation)}"
            )
        state, image = observation[state_key], observation[image_key]
    state = torch.as_tensor(np.asarray(state, dtype=np.float32)).reshape(1, -1)
    image = torch.as_tensor(np.asarray(image)) if not isinstance(image, torch.Tensor) else image
    if image.dim() == 4:
        if image.shape[0] != 1:
            raise ValueError(f"observation_to_batch: expected one image, got {tuple(image.shape)}")
        image = image[0]
    if image.dim() != 3:
        raise ValueError(
            f"observation_to_batch: image must be (H, W, 3) or (3, H, W), got {tuple(image.shape)}"
        )
    if image.shape[-1] == 3 and image.shape[0] != 3:
        image = image.permute(2, 0, 1)
    return {image_key: image.unsqueeze(0).contiguous().to(device), state_key: state.to(device)}

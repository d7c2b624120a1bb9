"""Policy configuration: one validated dataclass, variants and sizes as presets.

Variants differ only in the token pattern and where the gaze comes from:

==========  ==========  ==========================================================
variant     pattern     gaze source
==========  ==========  ==========================================================
fine        fine        none (uniform grid, image centred)
coarse      coarse      none
fov-unet    foveated    a frozen GazeUNet; its gaze is also appended to proprio
fov-act     foveated    the policy itself: 2 extra action dims, previous plan's
==========  ==========  ==========================================================

Sizes: ``paper`` (ViT-B, width 512, 8 blocks, ~150 M parameters) and ``cpu`` (vit_tiny and a small
flow transformer that trains on a 2-core CPU).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Any

from fovit.registry import Registry
from fovit_robot import vocab

GAZE_SOURCE_NAMES = ("none", "unet", "policy")


@dataclass(frozen=True)
class PolicyVariant:
    """What sets a policy variant apart: its default token pattern and where its gaze comes from.

    Attributes:
        pattern: the registered fovit pattern a config of this variant uses unless it names one.
        gaze_source: ``none`` (uniform, image centred), ``unet`` (a frozen GazeUNet) or
            ``policy`` (fov-act: the policy's own previous plan).
    """

    pattern: str
    gaze_source: str

    def __post_init__(self) -> None:
        if not isinstance(self.pattern, str) or not self.pattern:
            raise TypeError(f"PolicyVariant: pattern must be a pattern name, got {self.pattern!r}")
        if self.gaze_source not in GAZE_SOURCE_NAMES:
            raise ValueError(
                f"PolicyVariant: gaze_source must be one of {GAZE_SOURCE_NAMES}, "
                f"got {self.gaze_source!r}"
            )


POLICY_VARIANTS: Registry[PolicyVariant] = Registry("policy variant", value_type=PolicyVariant)
"""The policy variants by name; ``POLICY_VARIANTS.register("stt-act", PolicyVariant("stt",
"policy"))`` adds one."""
POLICY_VARIANTS.register("fine", PolicyVariant("fine", "none"))
POLICY_VARIANTS.register("coarse", PolicyVariant("coarse", "none"))
POLICY_VARIANTS.register("fov-unet", PolicyVariant("foveated", "unet"))
POLICY_VARIANTS.register("fov-act", PolicyVariant("foveated", "policy"))
VARIANTS = tuple(POLICY_VARIANTS)  # the four of the paper
GAZE_SOURCES = {name: POLICY_VARIANTS.get(name).gaze_source for name in VARIANTS}
DEFAULT_PATTERNS = {name: POLICY_VARIANTS.get(name).pattern for name in VARIANTS}
# fovit ViTConfig fields without a PolicyConfig field of their own; see PolicyConfig.vit_options.
VIT_OPTION_FIELDS = (
    "mlp_ratio", "in_chans", "qkv_bias", "final_norm", "layer_scale", "norm_eps", "pre_norm",
    "class_token",
)  # fmt: skip


@dataclass
class PolicyConfig:
    """Everything that defines a GazePolicy's architecture and its training-time behaviour.

    Attributes:
        variant: one of ``fine``, ``coarse``, ``fov-unet``, ``fov-act``.
        pattern: a registered fovit pattern name; None picks the variant's default.
        vit: fovit ViT size name (``vit_tiny``, ``vit_small``, ``vit_base``).
        vit_depth: number of ViT blocks if not the size's own (12); None keeps it.
        vit_weights: optional encoder file: a fovit ViT (``python -m fovit.mae export``) or a timm
            ViT checkpoint (``.safetensors`` / ``.pth``); one on a uniform grid is resampled onto
            ``pattern``. Read only when the policy is first built, the weights then live in the
            policy checkpoint.
        vit_options: further fovit ``ViTConfig`` fields (:data:`VIT_OPTION_FIELDS`, e.g.
            ``final_norm``, ``layer_scale``). Without ``vit_weights`` the ViT has no final norm
            unless this says so; with them, what this leaves out comes from the checkpoint and
            the policy records the result here, so a saved policy rebuilds the same ViT.
        vit_drop_path: stochastic depth rate of the ViT during policy training.
        vit_pos_embed: ``slot`` or ``geometry`` positional embedding of the ViT.
        num_registers: ViT register tokens (their output is discarded).
        image_key: batch key of the camera image the ViT reads (``observation.images.<camera>``;
            the camera is the part after the last dot).
        state_key: batch key of the proprioception vector.
        image_size: (H, W) frames are resized to before the ViT (240x320 as in the paper).
        state_dim: proprioception size (the workcell's 21 joint positions).
        action_dim: robot action size (21 absolute joint targets); fov-act adds ``gaze_dim``.
            :attr:`input_features` and :attr:`output_features` give keys and shapes together.
        gaze_dim: 2 (x, y) in [-1, 1].
        chunk_size: K, actions per plan.
        width: model width of the Q-Former, proprio token and flow transformer.
        depth: number of AdaLN-Zero flow transformer blocks.
        num_heads: attention heads in the Q-Former and flow transformer.
        mlp_ratio: MLP hidden size / width.
        dropout: dropout in attention projections and MLPs of the flow transformer and Q-Former.
        num_queries: learned Q-Former queries (= conditioning image tokens).
        qformer_layers: Q-Former layers; the first is cross-attention only.
        timestep_dim: sinusoidal timestep features.
        timestep_hidden: hidden size of the timestep MLP.
        timestep_scale: t in [0, 1] is multiplied by this before the sinusoid (so it varies with t).
        flow_steps: Euler steps at inference.
        gaze_loss_weight: weight of the gaze dims in the flow loss (fov-act).
        gaze_noise_std: std of the Gaussian noise added in training to the input gaze (foveation
            centre and proprio input): the UNet's (fov-unet) or the recorded one (fov-act).
        gaze_unet: GazeUNet constructor arguments (fov-unet); weights live in the policy checkpoint.
        replan_every: environment steps between two plans (2 upstream).
        temporal_ensemble: average overlapping chunks ACT-style at inference.
        ensemble_decay: k in the ensembling weights exp(-k i), i = 0 for the oldest plan.
    """

    variant: str = "fov-unet"
    pattern: str | None = None
    vit: str = "vit_base"
    vit_depth: int | None = None
    vit_weights: str | None = None
    vit_options: dict[str, Any] = field(default_factory=dict)
    vit_drop_path: float = 0.1
    vit_pos_embed: str = "slot"
    num_registers: int = 1
    image_key: str = vocab.IMAGE_KEY
    state_key: str = vocab.STATE_KEY
    image_size: tuple[int, int] = (240, 320)
    state_dim: int = vocab.STATE_DIM
    action_dim: int = vocab.ACTION_DIM
    gaze_dim: int = vocab.GAZE_DIM
    chunk_size: int = 16
    width: int = 512
    depth: int = 8
    num_heads: int = 8
    mlp_ratio: float = 4.0
    dropout: float = 0.1
    num_queries: int = 16
    qformer_layers: int = 4
    timestep_dim: int = 256
    timestep_hidden: int = 1024
    timestep_scale: float = 1000.0
    flow_steps: int = 8
    gaze_loss_weight: float = 1.0
    gaze_noise_std: float = 0.01
    gaze_unet: dict[str, Any] = field(default_factory=dict)
    replan_every: int = 2
    temporal_ensemble: bool = True
    ensemble_decay: float = 0.01

    def __post_init__(self) -> None:
        try:
            variant = POLICY_VARIANTS.get(self.variant)
        except (TypeError, ValueError) as error:
            raise type(error)(f"PolicyConfig: {error}") from None
        if self.pattern is None:
            self.pattern = variant.pattern
        if not isinstance(self.pattern, str) or not self.pattern:
            raise TypeError(f"PolicyConfig: pattern must be a pattern name, got {self.pattern!r}")
        from fovit.vit import list_vit_sizes  # the ViT sizes are fovit's

        if self.vit not in list_vit_sizes():
            raise ValueError(
                f"PolicyConfig: unknown ViT size {self.vit!r}; expected one of: "
                f"{', '.join(list_vit_sizes())}"
            )
        if self.vit_pos_embed not in ("slot", "geometry"):
            raise ValueError(
                "PolicyConfig: vit_pos_embed must be 'slot' or 'geometry', "
                f"got {self.vit_pos_embed!r}"
            )
        self.image_size = tuple(int(s) for s in self.image_size)  # type: ignore[assignment]
        if len(self.image_size) != 2 or min(self.image_size) < 16:
            raise ValueError(
                f"PolicyConfig: image_size must be (H, W) >= 16, got {self.image_size}"
            )
        for name in ("image_key", "state_key"):
            key = getattr(self, name)
            if not isinstance(key, str) or not key:
                raise TypeError(f"PolicyConfig: {name} must be a non-empty batch key, got {key!r}")
        positive = (
            "state_dim", "action_dim", "gaze_dim", "chunk_size", "width", "depth", "num_heads",
            "num_queries", "qformer_layers", "timestep_dim", "timestep_hidden", "flow_steps",
            "replan_every",
        )  # fmt: skip
        for name in positive:
            value = getattr(self, name)
            if not isinstance(value, int) or isinstance(value, bool) or value < 1:
                raise ValueError(f"PolicyConfig: {name} must be a positive int, got {value!r}")
        if self.vit_depth is not None and (
            not isinstance(self.vit_depth, int)
            or isinstance(self.vit_depth, bool)
            or self.vit_depth < 1
        ):
            raise ValueError(
                f"PolicyConfig: vit_depth must be None or a positive int, got {self.vit_depth!r}"
            )
        if self.num_registers < 0:
            raise ValueError(f"PolicyConfig: num_registers must be >= 0, got {self.num_registers}")
        if self.width % self.num_heads:
            raise ValueError(
                f"PolicyConfig: width {self.width} must be divisible by num_heads {self.num_heads}"
            )
        if self.timestep_dim % 2:
            raise ValueError(f"PolicyConfig: timestep_dim must be even, got {self.timestep_dim}")
        if self.replan_every > self.chunk_size:
            raise ValueError(
                f"PolicyConfig: replan_every ({self.replan_every}) must be <= chunk_size "
                f"({self.chunk_size}): a plan cannot be executed beyond its end"
            )
        for name in ("dropout", "vit_drop_path"):
            value = getattr(self, name)
            if not 0.0 <= value < 1.0:
                raise ValueError(f"PolicyConfig: {name} must be in [0, 1), got {value}")
        for name in ("mlp_ratio", "timestep_scale"):
            if not getattr(self, name) > 0:
                raise ValueError(f"PolicyConfig: {name} must be > 0, got {getattr(self, name)}")
        for name in ("gaze_loss_weight", "gaze_noise_std", "ensemble_decay"):
            if not getattr(self, name) >= 0:
                raise ValueError(f"PolicyConfig: {name} must be >= 0, got {getattr(self, name)}")
        if not isinstance(self.vit_options, dict) or set(self.vit_options) - set(VIT_OPTION_FIELDS):
            raise ValueError(
                f"PolicyConfig: vit_options must be a dict with keys from {VIT_OPTION_FIELDS}, "
                f"got {self.vit_options!r}"
            )
        if not isinstance(self.gaze_unet, dict):
            raise TypeError(f"PolicyConfig: gaze_unet must be a dict, got {type(self.gaze_unet)}")

    @property
    def gaze_source(self) -> str:
        """``none`` (uniform, centred), ``unet`` (frozen GazeUNet) or ``policy`` (fov-act)."""
        return POLICY_VARIANTS.get(self.variant).gaze_source

    @property
    def uses_gaze(self) -> bool:
        return self.gaze_source != "none"

    @property
    def proprio_dim(self) -> int:
        """State size fed to the proprio MLP (state, plus the gaze for foveated variants)."""
        return self.state_dim + (self.gaze_dim if self.uses_gaze else 0)

    @property
    def output_dim(self) -> int:
        """Per-step size of the flow target: actions, plus the gaze for fov-act."""
        return self.action_dim + (self.gaze_dim if self.gaze_source == "policy" else 0)

    @property
    def input_features(self) -> dict[str, tuple[int, ...]]:
        """What the policy reads from a batch (LeRobot's ``input_features``): key -> per-sample
        shape, ``{image_key: (3, H, W), state_key: (state_dim,)}`` (H, W: ``image_size``; images
        of another size are resized)."""
        return {self.image_key: (3, *self.image_size), self.state_key: (self.state_dim,)}

    @property
    def output_features(self) -> dict[str, tuple[int, ...]]:
        """What the policy predicts per chunk step: ``{"action": (action_dim,)}``, and for fov-act
        ``"action.gaze": (gaze_dim,)`` too."""
        features = {vocab.ACTION_KEY: (self.action_dim,)}
        if self.gaze_source == "policy":
            features[vocab.ACTION_GAZE_KEY] = (self.gaze_dim,)
        return features

    def to_dict(self) -> dict[str, Any]:
        d = dataclasses.asdict(self)
        d["image_size"] = list(self.image_size)
        return d

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> PolicyConfig:
        """The config of :meth:`to_dict`; fields a dict from an older fovit lacks (``state_key``)
        take their defaults.

        Raises:
            ValueError: a field this PolicyConfig does not have, or an invalid value.
        """
        known = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(d) - known)
        if unknown:
            raise ValueError(f"PolicyConfig.from_dict: unknown fields {unknown}")
        return cls(**d)


SIZE_PRESETS: Registry[dict[str, Any]] = Registry("size preset", value_type=dict)
"""Model sizes by name: PolicyConfig fields that :func:`make_config` sets before overrides."""
# Paper: ViT-B encoder, width 512, 8 AdaLN-Zero blocks, 8 heads, ~150 M parameters.
SIZE_PRESETS.register("paper", dict(
    vit="vit_base", width=512, depth=8, num_heads=8, num_queries=16, qformer_layers=4,
    timestep_dim=256, timestep_hidden=1024, dropout=0.1, vit_drop_path=0.1,
))  # fmt: skip
# CPU: vit_tiny and a small flow transformer, trains in minutes on 2 cores.
SIZE_PRESETS.register("cpu", dict(
    vit="vit_tiny", width=192, depth=4, num_heads=4, num_queries=16, qformer_layers=4,
    timestep_dim=128, timestep_hidden=384, dropout=0.0, vit_drop_path=0.0,
))  # fmt: skip


def make_config(variant: str = "fov-unet", preset: str = "paper", **overrides: Any) -> PolicyConfig:
    """A validated config for a variant at a size preset, with any field overridden.

    Raises:
        ValueError: unknown preset or variant, or an invalid override.
    """
    try:
        sizes = SIZE_PRESETS.get(preset)
    except (TypeError, ValueError) as error:
        raise type(error)(f"make_config: {error}") from None
    fields = {f.name for f in dataclasses.fields(PolicyConfig)}
    unknown = sorted(set(overrides) - fields)
    if unknown:
        raise ValueError(f"make_config: unknown PolicyConfig fields {unknown}")
    return PolicyConfig(variant=variant, **{**sizes, **overrides})

"""``--policy.type=fovit``: the LeRobot config of fovit's four policy variants.

Every field is a plain typed value that LeRobot's command line parses (``--policy.variant=fov-unet
--policy.preset=cpu --policy.width=128``). The fields map one to one onto
:class:`fovit_robot.policy.PolicyConfig` (:meth:`FovitConfig.policy_config`); what PolicyConfig
keeps in dicts is spread over typed fields here (``vit_final_norm``, ``gaze_unet_input_size``, ...).
The state, action and image sizes are not fields: they come from the dataset's features (LeRobot's
``input_features`` / ``output_features``), the camera is ``image_key`` (default: the dataset's only
camera).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from typing import Any

from lerobot.configs import FeatureType, NormalizationMode, PolicyFeature, PreTrainedConfig
from lerobot.optim import AdamWConfig, LRSchedulerConfig

from fovit_robot import vocab
from fovit_robot.policy.config import (
    POLICY_VARIANTS,
    SIZE_PRESETS,
    VIT_OPTION_FIELDS,
    PolicyConfig,
    make_config,
)

__all__ = ["FovitConfig", "FovitCosineSchedulerConfig", "PRESET_FIELDS"]

#: The size fields a ``--policy.preset`` fills in unless given on the command line.
PRESET_FIELDS = (
    "vit", "width", "depth", "num_heads", "num_queries", "qformer_layers", "timestep_dim",
    "timestep_hidden", "dropout", "vit_drop_path",
)  # fmt: skip
STATE_KEY = vocab.STATE_KEY  # LeRobot's robot state key, "observation.state"
ACTION_KEY = vocab.ACTION_KEY
DEFAULT_WARMUP = 500  # as python -m fovit_robot.train: min(500, steps // 10)


@LRSchedulerConfig.register_subclass("fovit_cosine")
@dataclass
class FovitCosineSchedulerConfig(LRSchedulerConfig):
    """fovit's schedule (:class:`fovit.training.WarmupCosine`): linear warm-up, the first step
    already at lr / warm-up, then a cosine to ``min_lr_ratio`` at the last step.

    Attributes:
        num_warmup_steps: warm-up steps; None takes min(500, steps // 10).
        min_lr_ratio: the learning rate at the end, as a fraction of the peak.
    """

    num_warmup_steps: int | None = None
    min_lr_ratio: float = 0.0

    def build(self, optimizer: Any, num_training_steps: int) -> Any:
        from fovit.training import cosine_schedule

        warmup = self.num_warmup_steps
        if warmup is None:
            warmup = min(DEFAULT_WARMUP, num_training_steps // 10)
        return cosine_schedule(optimizer, warmup, num_training_steps, self.min_lr_ratio)


@PreTrainedConfig.register_subclass("fovit")
@dataclass
class FovitConfig(PreTrainedConfig):
    """fovit's flow matching policy (fine, coarse, fov-unet, fov-act) as a LeRobot policy type.

    Attributes (those of :class:`~fovit_robot.policy.PolicyConfig` keep their meaning there):
        variant: ``fine``, ``coarse``, ``fov-unet`` or ``fov-act``.
        preset: ``paper`` (ViT-B, width 512) or ``cpu`` (vit_tiny, width 192): fills the size
            fields (:data:`PRESET_FIELDS`) left at None.
        image_key: the camera the ViT reads; None: the dataset's (or env's) only camera.
        vit_mlp_ratio ... vit_class_token: fovit ``ViTConfig`` options; None leaves them to the
            ViT size (or to ``vit_weights``' checkpoint, whose values are then recorded here).
        gaze_model_path: fov-unet: a trained gaze UNet (``python -m fovit_robot.gaze train`` run
            folder or its ``gaze.safetensors``), read when the policy is first built; its weights
            then live in the policy folder and ``gaze_unet_input_size`` /
            ``gaze_unet_decoder_channels`` record its architecture.
        gaze_key: fov-act: the dataset's gaze observation (``(2,)`` in [-1, 1]). LeRobot loads
            it over the action chunk (``observation_delta_indices`` = 0 .. K-1, the camera and
            the state at 0 only), which gives the policy both the current gaze (teacher forcing)
            and its chunk target. Needs a LeRobot whose ``resolve_delta_timestamps`` reads
            ``image_observation_delta_indices`` (0.7 and later).
        optimizer_lr, optimizer_vit_lr, optimizer_betas, optimizer_weight_decay,
            optimizer_grad_clip_norm, scheduler_warmup_steps: the paper's recipe as LeRobot's
            presets (AdamW 0.95/0.999, weight decay 1e-6, lr 1e-4, the ViT at 1e-5 when
            ``vit_weights`` are given, clipping at 1.0, warm-up then cosine). The EMA of the
            weights is LeRobot's trainer option (``--ema.type=constant --ema.decay=0.99``).
    """

    variant: str = "fov-unet"
    preset: str = "paper"
    image_key: str | None = None
    image_size: tuple[int, int] = (240, 320)
    pattern: str | None = None

    vit: str | None = None
    vit_depth: int | None = None
    vit_weights: str | None = None
    vit_drop_path: float | None = None
    vit_pos_embed: str = "slot"
    num_registers: int = 1
    vit_mlp_ratio: float | None = None
    vit_in_chans: int | None = None
    vit_qkv_bias: bool | None = None
    vit_final_norm: bool | None = None
    vit_layer_scale: float | None = None
    vit_norm_eps: float | None = None
    vit_pre_norm: bool | None = None
    vit_class_token: bool | None = None

    chunk_size: int = 16
    width: int | None = None
    depth: int | None = None
    num_heads: int | None = None
    mlp_ratio: float = 4.0
    dropout: float | None = None
    num_queries: int | None = None
    qformer_layers: int | None = None
    timestep_dim: int | None = None
    timestep_hidden: int | None = None
    timestep_scale: float = 1000.0
    flow_steps: int = 8
    gaze_loss_weight: float = 1.0
    gaze_noise_std: float = 0.01

    gaze_model_path: str | None = None
    gaze_unet_input_size: tuple[int, int] | None = None
    gaze_unet_decoder_channels: tuple[int, int, int, int, int] | None = None
    gaze_key: str = vocab.GAZE_KEY

    replan_every: int = 2
    temporal_ensemble: bool = True
    ensemble_decay: float = 0.01

    optimizer_lr: float = 1e-4
    optimizer_vit_lr: float | None = None
    optimizer_betas: tuple[float, float] = (0.95, 0.999)
    optimizer_weight_decay: float = 1e-6
    optimizer_grad_clip_norm: float = 1.0
    scheduler_warmup_steps: int | None = None

    # Images reach the network in [0, 1]: the gaze UNet reads them so, and the ViT applies the
    # ImageNet statistics of its (pretrained) weights itself. State and action are min-max
    # scaled to [-1, 1] as in the paper, with fovit's rule for narrow ranges (processor_fovit).
    normalization_mapping: dict[str, NormalizationMode] = field(
        default_factory=lambda: {
            "VISUAL": NormalizationMode.IDENTITY,
            "STATE": NormalizationMode.MIN_MAX,
            "ACTION": NormalizationMode.MIN_MAX,
        }
    )
    push_to_hub: bool = False  # nothing leaves the machine unless asked for

    def __post_init__(self) -> None:
        super().__post_init__()
        try:
            POLICY_VARIANTS.get(self.variant)
            sizes = SIZE_PRESETS.get(self.preset)
        except (TypeError, ValueError) as error:
            raise ValueError(f"FovitConfig: {error}") from None
        for name in PRESET_FIELDS:
            if getattr(self, name) is None:
                setattr(self, name, sizes[name])
        self.image_size = tuple(int(s) for s in self.image_size)  # type: ignore[assignment]
        if self.gaze_unet_input_size is not None:
            self.gaze_unet_input_size = tuple(self.gaze_unet_input_size)  # type: ignore[assignment]
        if self.gaze_unet_decoder_channels is not None:
            self.gaze_unet_decoder_channels = tuple(self.gaze_unet_decoder_channels)  # type: ignore
        if self.gaze_model_path is not None and self.gaze_source != "unet":
            raise ValueError(
                f"FovitConfig: gaze_model_path is only for fov-unet, not {self.variant!r}"
            )
        if self.n_obs_steps != 1:
            raise ValueError(f"FovitConfig: n_obs_steps must be 1, got {self.n_obs_steps}")
        # Everything PolicyConfig checks (sizes, ranges, names) is checked now, with stand-in
        # state and action sizes until the features are known.
        self.policy_config(vocab.STATE_DIM, vocab.ACTION_DIM)

    # -------------------------------------------------------------------------------- fovit
    @property
    def gaze_source(self) -> str:
        """``none``, ``unet`` (fov-unet) or ``policy`` (fov-act)."""
        return POLICY_VARIANTS.get(self.variant).gaze_source

    def policy_config(self, state_dim: int | None = None, action_dim: int | None = None):
        """The :class:`~fovit_robot.policy.PolicyConfig` these fields describe.

        Args:
            state_dim, action_dim: sizes; None reads them from ``input_features`` /
                ``output_features``.
        """
        if state_dim is None or action_dim is None:
            state_dim, action_dim = self.state_action_dims()
        vit_options = {
            name: getattr(self, f"vit_{name}")
            for name in VIT_OPTION_FIELDS
            if getattr(self, f"vit_{name}") is not None
        }
        gaze_unet = {}
        if self.gaze_unet_input_size is not None:
            gaze_unet["input_size"] = list(self.gaze_unet_input_size)
        if self.gaze_unet_decoder_channels is not None:
            gaze_unet["decoder_channels"] = list(self.gaze_unet_decoder_channels)
        own = {f.name for f in dataclasses.fields(self)} - {"variant", "image_key"}
        shared = {
            f.name: getattr(self, f.name) for f in dataclasses.fields(PolicyConfig) if f.name in own
        }
        try:
            return make_config(
                self.variant,
                self.preset,
                **shared,
                vit_options=vit_options,
                gaze_unet=gaze_unet,
                image_key=self.image_key or vocab.IMAGE_KEY,
                state_key=STATE_KEY,
                state_dim=state_dim,
                action_dim=action_dim,
            )
        except (TypeError, ValueError) as error:
            raise ValueError(f"FovitConfig: {error}") from None

    @classmethod
    def from_policy_config(cls, config: PolicyConfig, **lerobot_fields: Any) -> FovitConfig:
        """The LeRobot config of a fovit PolicyConfig (the converter's direction), with its
        features: the camera ``(3, H, W)`` at ``config.image_size``, the state and the action."""
        if config.state_key != STATE_KEY:
            raise ValueError(
                f"FovitConfig: LeRobot policies read the state from {STATE_KEY!r}; this policy "
                f"reads {config.state_key!r}"
            )
        fields = {name: getattr(config, name) for name in PRESET_FIELDS}
        own = {f.name for f in dataclasses.fields(cls)}
        for f in dataclasses.fields(PolicyConfig):
            if f.name in own and f.name not in ("image_key",):
                fields[f.name] = getattr(config, f.name)
        for name in VIT_OPTION_FIELDS:
            fields[f"vit_{name}"] = config.vit_options.get(name)
        if config.gaze_unet:
            fields["gaze_unet_input_size"] = tuple(config.gaze_unet.get("input_size", ()))
            fields["gaze_unet_decoder_channels"] = tuple(
                config.gaze_unet.get("decoder_channels", ())
            )
        fields.update(
            image_key=config.image_key,
            input_features={
                config.image_key: PolicyFeature(FeatureType.VISUAL, (3, *config.image_size)),
                STATE_KEY: PolicyFeature(FeatureType.STATE, (config.state_dim,)),
            },
            output_features={ACTION_KEY: PolicyFeature(FeatureType.ACTION, (config.action_dim,))},
        )
        fields.update(lerobot_fields)
        return cls(**fields)

    def resolve_features(self) -> None:
        """Keep the features the policy reads (its camera and ``observation.state``) and
        writes (``action``), as LeRobot's ``make_policy`` left them from the dataset or env.

        The other observations a dataset holds (a gaze, a second camera) are not inputs: they
        are not normalised, and an environment need not provide them.

        Raises:
            ValueError: no camera, several and no ``image_key``, or no state / action feature.
        """
        inputs = dict(self.input_features or {})
        cameras = sorted(k for k, f in inputs.items() if f.type is FeatureType.VISUAL)
        if self.image_key is None:
            if len(cameras) != 1:
                raise ValueError(
                    f"FovitConfig: the policy reads one camera; the features hold {cameras}: "
                    "choose one with --policy.image_key=KEY"
                )
            self.image_key = cameras[0]
        if self.image_key not in inputs or inputs[self.image_key].type is not FeatureType.VISUAL:
            raise ValueError(
                f"FovitConfig: image_key {self.image_key!r} is not a camera of the features; "
                f"cameras: {cameras}"
            )
        if STATE_KEY not in inputs:
            raise ValueError(
                f"FovitConfig: the policy reads {STATE_KEY!r}, which the features lack (have "
                f"{sorted(inputs)})"
            )
        outputs = dict(self.output_features or {})
        if ACTION_KEY not in outputs:
            raise ValueError(f"FovitConfig: no {ACTION_KEY!r} among the output features")
        self.input_features = {key: inputs[key] for key in (self.image_key, STATE_KEY)}
        self.output_features = {ACTION_KEY: outputs[ACTION_KEY]}

    def state_action_dims(self) -> tuple[int, int]:
        """(S, A) from ``observation.state`` and ``action`` in the features."""
        inputs, outputs = self.input_features or {}, self.output_features or {}
        if STATE_KEY not in inputs or ACTION_KEY not in outputs:
            raise ValueError(
                "FovitConfig: the state and action sizes come from the features, which are not "
                "resolved yet (LeRobot's make_policy sets them from the dataset or env)"
            )
        return math.prod(inputs[STATE_KEY].shape), math.prod(outputs[ACTION_KEY].shape)

    # ---------------------------------------------------------------------- LeRobot's hooks
    def validate_features(self) -> None:
        self.resolve_features()

    @property
    def observation_delta_indices(self) -> list[int] | None:
        # fov-act: the gaze observation over the action chunk (its target), see ``gaze_key``.
        return list(range(self.chunk_size)) if self.gaze_source == "policy" else None

    @property
    def image_observation_delta_indices(self) -> list[int] | None:
        return [0] if self.gaze_source == "policy" else None

    @property
    def state_observation_delta_indices(self) -> list[int] | None:
        return [0] if self.gaze_source == "policy" else None

    @property
    def action_delta_indices(self) -> list[int]:
        return list(range(self.chunk_size))

    @property
    def reward_delta_indices(self) -> None:
        return None

    def vit_lr(self) -> float:
        """The ViT's learning rate: ``optimizer_vit_lr``, else 1e-5 with ``vit_weights``, else
        ``optimizer_lr``."""
        if self.optimizer_vit_lr is not None:
            return self.optimizer_vit_lr
        return 1e-5 if self.vit_weights else self.optimizer_lr

    def get_optimizer_preset(self) -> AdamWConfig:
        return AdamWConfig(
            lr=self.optimizer_lr,
            betas=tuple(self.optimizer_betas),
            weight_decay=self.optimizer_weight_decay,
            grad_clip_norm=self.optimizer_grad_clip_norm,
        )

    def get_scheduler_preset(self) -> FovitCosineSchedulerConfig:
        return FovitCosineSchedulerConfig(num_warmup_steps=self.scheduler_warmup_steps)

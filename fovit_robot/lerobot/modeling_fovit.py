"""``FovitPolicy``: fovit's GazePolicy inside LeRobot (``lerobot-train``, ``lerobot-eval``).

The network is :class:`fovit_robot.policy.GazePolicy` (``self.model``) with its own min-max
normalisers left at the identity: LeRobot's processors (``processor_fovit``) scale the state and
the action, so the network reads and writes [-1, 1] units. The episode state (replanning, temporal
ensembling, fov-act's gaze) is :class:`fovit_robot.policy.PolicyRollout` over LeRobot's batch of
environments, the same wrapper ``python -m fovit_robot.eval`` uses.
"""

from __future__ import annotations

from typing import Any

import torch
from lerobot.policies.pretrained import PreTrainedPolicy
from torch import Tensor

from fovit_robot import vocab
from fovit_robot.lerobot.configuration_fovit import ACTION_KEY, STATE_KEY, FovitConfig
from fovit_robot.policy import GazePolicy, PolicyRollout

__all__ = ["FovitPolicy"]


class FovitPolicy(PreTrainedPolicy):
    """fovit's policy (fine, coarse, fov-unet, fov-act) as a LeRobot ``PreTrainedPolicy``.

    Built fresh (``lerobot-train``), it reads ``config.gaze_model_path`` (fov-unet) and
    ``config.vit_weights`` and records in ``config`` what they resolved (the UNet's architecture,
    the ViT options), so that the saved folder rebuilds the same network; built from a saved
    folder (``config.pretrained_path`` set) it reads neither, the weights come from the folder.

    Args:
        config: the policy's config; its features are narrowed to the camera, the state and the
            action (:meth:`FovitConfig.resolve_features`).
        network: an existing GazePolicy to wrap (the converter's use), instead of building one.
    """

    config_class = FovitConfig
    name = "fovit"

    def __init__(
        self,
        config: FovitConfig,
        dataset_stats: dict[str, Any] | None = None,
        dataset_meta: Any = None,
        network: GazePolicy | None = None,
        **kwargs: Any,
    ) -> None:
        super().__init__(config)
        config.resolve_features()
        self.config = config
        if network is None:
            network = self._build_network(config)
        self.model = network
        self.rollout = PolicyRollout(self.model)

    @staticmethod
    def _build_network(config: FovitConfig) -> GazePolicy:
        from_folder = config.pretrained_path is not None  # the weights come from there
        gaze_model = None
        if config.gaze_source == "unet" and not from_folder:
            if config.gaze_model_path is None:
                raise ValueError(
                    "FovitPolicy: fov-unet needs its gaze model: --policy.gaze_model_path=RUN (a "
                    "`python -m fovit_robot.gaze train` run folder or its gaze.safetensors)"
                )
            from fovit_robot.gaze import load_gaze_model

            gaze_model = load_gaze_model(config.gaze_model_path)
        network = GazePolicy(
            config.policy_config(), gaze_model=gaze_model, load_vit_weights=not from_folder
        )
        # What the gaze file and the ViT checkpoint resolved, kept in the saved config.
        resolved = network.config
        if resolved.gaze_unet:
            config.gaze_unet_input_size = tuple(resolved.gaze_unet["input_size"])
            config.gaze_unet_decoder_channels = tuple(resolved.gaze_unet["decoder_channels"])
        for name, value in resolved.vit_options.items():
            setattr(config, f"vit_{name}", value)
        return network

    # ---------------------------------------------------------------------------- training
    def get_optim_params(self) -> list[dict[str, Any]]:
        """The head at ``optimizer_lr`` and the ViT at :meth:`FovitConfig.vit_lr`."""
        groups = self.model.trainable_parameter_groups()
        return [
            {"params": groups["head"]},
            {"params": groups["vit"], "lr": self.config.vit_lr()},
        ]

    def network_batch(self, batch: dict[str, Any], targets: bool = False) -> dict[str, Tensor]:
        """LeRobot's (processed) batch under the keys GazePolicy reads; with ``targets`` (training)
        also the action chunk, its padding mask and, for fov-act, the gaze.

        The camera and the state arrive with a time axis of one when fov-act asks for the gaze
        over the chunk (``observation_delta_indices``); that axis is dropped. fov-act's gaze
        ``(B, K, 2)`` becomes the current gaze ``observation.gaze`` (B, 2) and the chunk target
        ``action.gaze``.
        """
        config = self.config
        image, state = batch[config.image_key], batch[STATE_KEY]
        out = {
            config.image_key: image[:, 0] if image.dim() == 5 else image,
            STATE_KEY: state[:, 0] if state.dim() == 3 else state,
        }
        if vocab.UNET_GAZE_KEY in batch:
            out[vocab.UNET_GAZE_KEY] = batch[vocab.UNET_GAZE_KEY]
        if not targets:
            return out
        for key in (ACTION_KEY, vocab.ACTION_IS_PAD_KEY):
            if batch.get(key) is not None:
                out[key] = batch[key]
        if config.gaze_source == "policy":
            if config.gaze_key not in batch:
                raise KeyError(
                    f"FovitPolicy: fov-act trains on the gaze {config.gaze_key!r}, which the "
                    f"batch lacks (has {sorted(batch)}); name it with --policy.gaze_key=KEY"
                )
            gaze = batch[config.gaze_key]
            if gaze.dim() != 3 or gaze.shape[1] != config.chunk_size:
                raise ValueError(
                    f"FovitPolicy: fov-act needs {config.gaze_key!r} over the action chunk, "
                    f"(B, {config.chunk_size}, 2), got {tuple(gaze.shape)}: LeRobot loads it so "
                    "for observation.* keys when its resolve_delta_timestamps reads "
                    "image_observation_delta_indices (LeRobot 0.7 and later)"
                )
            out[vocab.GAZE_KEY] = gaze[:, 0]
            out[vocab.ACTION_GAZE_KEY] = gaze
        return out

    def forward(self, batch: dict[str, Tensor]) -> tuple[Tensor, dict[str, float]]:
        """Flow matching loss of a processed batch and its ``loss``, ``action_loss`` (and for
        fov-act ``gaze_loss``) as floats."""
        return self.model(self.network_batch(batch, targets=True))

    # --------------------------------------------------------------------------- inference
    @torch.no_grad()
    def predict_action_chunk(self, batch: dict[str, Tensor], **kwargs: Any) -> Tensor:
        """(B, K, A) normalised action chunk for the current observations."""
        self.eval()
        chunk = self.model.predict_chunk(self.network_batch(batch))
        return chunk[..., : self.model.config.action_dim]

    @torch.no_grad()
    def select_action(self, batch: dict[str, Tensor], **kwargs: Any) -> Tensor:
        """(B, A) normalised action of this step for each environment (replanning every
        ``replan_every`` steps, temporal ensembling, fov-act's gaze: :class:`PolicyRollout`)."""
        self.eval()
        return self.rollout.select_action(self.network_batch(batch))

    def reset(self) -> None:
        """New episodes in every environment of the batch."""
        self.rollout.reset()

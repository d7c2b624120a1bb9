"""The GIAVA flow matching policy in four variants (fine, coarse, fov-unet, fov-act).

The network (:class:`GazePolicy`: encode, sample a chunk) is apart from the episode state
(:class:`PolicyRollout`: replanning, temporal ensembling, fov-act's gaze), batched over B envs.

Example:
    >>> from fovit_robot.policy import GazePolicy, PolicyRollout, make_config, observation_to_batch
    >>> policy = GazePolicy(make_config("fov-act", preset="cpu")).eval()  # doctest: +SKIP
    >>> rollout = PolicyRollout(policy); rollout.reset(seed=0)          # doctest: +SKIP
    >>> batch = observation_to_batch(observation, policy.config.image_key)  # doctest: +SKIP
    >>> action = rollout.select_action(batch)                  # doctest: +SKIP  (1, 21) tensor
"""

from fovit_robot.policy.config import SIZE_PRESETS, VARIANTS, PolicyConfig, make_config
from fovit_robot.policy.ensemble import TemporalEnsembler
from fovit_robot.policy.flow import (
    AdaLNZeroBlock,
    FlowTransformer,
    TimestepEmbedding,
    euler_sample,
    flow_matching_loss,
    modulate,
)
from fovit_robot.policy.modeling import GazePolicy, MinMaxNormalizer, observation_to_batch
from fovit_robot.policy.qformer import QFormer
from fovit_robot.policy.rollout import PolicyRollout

__all__ = [
    "SIZE_PRESETS",
    "VARIANTS",
    "AdaLNZeroBlock",
    "FlowTransformer",
    "GazePolicy",
    "MinMaxNormalizer",
    "PolicyConfig",
    "PolicyRollout",
    "QFormer",
    "TemporalEnsembler",
    "TimestepEmbedding",
    "euler_sample",
    "flow_matching_loss",
    "make_config",
    "modulate",
    "observation_to_batch",
]

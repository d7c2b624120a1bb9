"""The GIAVA flow matching policy in four variants (fine, coarse, fov-unet, fov-act).

Example:
    >>> from fovit_robot.policy import GazePolicy, make_config
    >>> policy = GazePolicy(make_config("fov-act", preset="cpu"))  # doctest: +SKIP
    >>> policy.eval(); policy.reset()                               # doctest: +SKIP
    >>> action = policy.select_action(observation)                  # doctest: +SKIP  (21,) float32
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

__all__ = [
    "SIZE_PRESETS",
    "VARIANTS",
    "AdaLNZeroBlock",
    "FlowTransformer",
    "GazePolicy",
    "MinMaxNormalizer",
    "PolicyConfig",
    "QFormer",
    "TemporalEnsembler",
    "TimestepEmbedding",
    "euler_sample",
    "flow_matching_loss",
    "make_config",
    "modulate",
    "observation_to_batch",
]

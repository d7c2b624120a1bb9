"""The processors of ``--policy.type=fovit``: LeRobot's own steps, with fovit's min-max rule.

Pre: rename -> add batch dim -> device -> normalise; post: unnormalise -> cpu (LeRobot's default
pipeline). The state and the action are min-max scaled to [-1, 1] as fovit's
:class:`~fovit_robot.policy.modeling.MinMaxNormalizer` does, which keeps every half range at least
:data:`~fovit_robot.policy.modeling.MIN_HALF_RANGE` (a joint that never moves maps to 0, where
LeRobot's MIN_MAX would divide by 1e-8): the stats handed to LeRobot's normaliser are widened to
that rule first (:func:`fovit_min_max_stats`), so both trainers, both evaluators and the converter
compute the same numbers.
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
import torch
from lerobot.processor import load_pretrained_policy_processors, make_default_pre_post_processors

from fovit_robot.lerobot.configuration_fovit import ACTION_KEY, STATE_KEY, FovitConfig
from fovit_robot.policy.modeling import MIN_HALF_RANGE

__all__ = [
    "fovit_min_max_stats",
    "make_fovit_pre_post_processors",
    "make_fovit_pre_post_processors_from_pretrained",
]

MIN_MAX_KEYS = (STATE_KEY, ACTION_KEY)


def fovit_min_max_stats(
    stats: Mapping[str, Mapping[str, Any]] | None, keys: tuple[str, ...] = MIN_MAX_KEYS
) -> dict[str, dict[str, Any]] | None:
    """A copy of ``stats`` whose ``min`` / ``max`` of ``keys`` follow fovit's rule: centre
    (max + min) / 2 and half range max((max - min) / 2, MIN_HALF_RANGE), as float32 tensors.

    Widening is idempotent, so stats that already follow the rule (a saved processor's) are
    kept as they are.
    """
    if stats is None:
        return None
    widened = {key: dict(value) for key, value in stats.items()}
    for key in keys:
        entry = widened.get(key)
        if entry is None or "min" not in entry or "max" not in entry:
            continue
        low = torch.as_tensor(np.asarray(entry["min"], dtype=np.float32))
        high = torch.as_tensor(np.asarray(entry["max"], dtype=np.float32))
        centre, half = (high + low) / 2, ((high - low) / 2).clamp_min(MIN_HALF_RANGE)
        entry["min"], entry["max"] = centre - half, centre + half
    return widened


def make_fovit_pre_post_processors(
    config: FovitConfig, dataset_stats: Mapping[str, Mapping[str, Any]] | None = None
) -> tuple[Any, Any]:
    """LeRobot's default policy pipelines over the policy's features, with fovit's min-max
    stats (:func:`fovit_min_max_stats`)."""
    return make_default_pre_post_processors(
        config, fovit_min_max_stats(dataset_stats), normalizer_device=config.device
    )


def make_fovit_pre_post_processors_from_pretrained(
    config: FovitConfig,
    pretrained_path: str | Path,
    *,
    revision: str | None = None,
    dataset_stats: Mapping[str, Any] | None = None,
    dataset_meta: Any = None,
    preprocessor_overrides: dict[str, Any] | None = None,
    postprocessor_overrides: dict[str, Any] | None = None,
    preprocessor_config_filename: str = "policy_preprocessor.json",
    postprocessor_config_filename: str = "policy_postprocessor.json",
) -> tuple[Any, Any]:
    """A saved folder's pipelines; stats passed as overrides (``lerobot-train --policy.path``
    fine-tuning on a new dataset) follow fovit's rule too."""

    def widened(overrides: dict[str, Any] | None, step: str) -> dict[str, Any] | None:
        if not overrides or "stats" not in overrides.get(step, {}):
            return overrides
        return {**overrides, step: {**overrides[step], "stats": fovit_min_max_stats(
            overrides[step]["stats"])}}  # fmt: skip

    return load_pretrained_policy_processors(
        pretrained_path,
        revision=revision,
        preprocessor_overrides=widened(preprocessor_overrides, "normalizer_processor"),
        postprocessor_overrides=widened(postprocessor_overrides, "unnormalizer_processor"),
        preprocessor_config_filename=preprocessor_config_filename,
        postprocessor_config_filename=postprocessor_config_filename,
    )

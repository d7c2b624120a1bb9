"""Roll a scripted expert out in an environment."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

__all__ = ["EpisodeResult", "run_episode"]

#: on_step(observation, info, action, gaze_left, gaze_right): called before each env step
StepCallback = Callable[[dict[str, Any], dict[str, Any], np.ndarray, np.ndarray, np.ndarray], None]


@dataclass
class EpisodeResult:
    """Outcome of one expert episode.

    Attributes:
        seed: the env seed.
        success: the task's final stage was reached.
        steps: env steps taken.
        max_stage: highest stage reached.
        stages: stage after each step.
        phases: the expert's phase at each step.
    """

    seed: int | None
    success: bool
    steps: int
    max_stage: int
    stages: list[int] = field(default_factory=list)
    phases: list[str] = field(default_factory=list)


def run_episode(
    env: Any,
    expert: Any,
    seed: int | None,
    *,
    options: dict[str, Any] | None = None,
    on_step: StepCallback | None = None,
) -> EpisodeResult:
    """Reset ``env`` and ``expert`` with ``seed`` and act until success or the episode limit.

    Args:
        env: an ``AlohaEnv`` of the expert's task.
        expert: from ``fovit_robot.experts.get``.
        seed: seeds the env reset and the expert's gaze noise.
        options: reset options, e.g. ``{"distractors": True}``.
        on_step: called with (observation, info, action, gaze, gaze_right) before every step,
            i.e. once per recorded frame.

    Returns:
        An ``EpisodeResult``.
    """
    observation, info = env.reset(seed=seed, options=options)
    expert.reset(seed=seed)
    stages: list[int] = []
    phases: list[str] = []
    success = False
    while True:
        action, gaze = expert.act(observation, info)
        if on_step is not None:
            on_step(observation, info, action, gaze, expert.gaze_right)
        phases.append(expert.phase)
        observation, reward, terminated, truncated, info = env.step(action)
        stages.append(int(reward))
        if terminated or truncated:
            success = bool(info.get("is_success", False))
            break
    return EpisodeResult(seed, success, len(stages), max(stages, default=0), stages, phases)

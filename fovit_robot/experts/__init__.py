"""Scripted experts for the six AV-ALOHA tasks, with human-like gaze and an active head.

>>> import fovit_robot, fovit_robot.experts
>>> env = fovit_robot.make("CubeTransfer")  # doctest: +SKIP
>>> expert = fovit_robot.experts.get("CubeTransfer")  # doctest: +SKIP
>>> obs, info = env.reset(seed=0); expert.reset(seed=0)  # doctest: +SKIP
>>> action, gaze = expert.act(obs, info)  # doctest: +SKIP

``get(task)`` accepts the task's name (``"CubeTransfer"``) or its snake-case form
(``"cube_transfer"``). ``run_episode`` rolls an expert out in an env. Importing this package is
cheap; torch, MuJoCo and pytorch-kinematics load when an expert is built.
"""

from __future__ import annotations

import importlib
import importlib.util
from typing import Any

from fovit_robot.vocab import TASK_NAMES, resolve_task_name, snake_case

__all__ = ["EpisodeResult", "get", "list_experts", "resolve_task_name", "run_episode"]


def _expert_location(name: str) -> tuple[str, str]:
    """(module, class) of a task's expert: ``experts/<snake_case>.py``, ``<Task>Expert``."""
    return snake_case(name), f"{name}Expert"


def list_experts() -> list[str]:
    """Task names that have a scripted expert whose module exists."""
    available = []
    for name in TASK_NAMES:
        module, _ = _expert_location(name)
        if importlib.util.find_spec(f"{__name__}.{module}") is not None:
            available.append(name)
    return available


def get(task: str, **options: Any) -> Any:
    """The scripted expert of a task.

    Args:
        task: task name, e.g. ``"CubeTransfer"`` or ``"cube_transfer"``.
        **options: ``Expert`` options: ``fps`` (the env's rate, default 8.33),
            ``gaze`` (``GazeParams``), ``head_distance``, ``head_lag``, ``image_size``.

    Returns:
        An expert with ``reset(seed=None)`` and ``act(observation, info) -> (action (21,),
        gaze (2,))``; the right eye's gaze of the last step is ``expert.gaze_right``.
    """
    name = resolve_task_name(task)
    module, cls = _expert_location(name)
    if name not in list_experts():
        raise NotImplementedError(f"no scripted expert for {name} yet")
    return getattr(importlib.import_module(f"{__name__}.{module}"), cls)(**options)


def __getattr__(name: str) -> Any:
    if name in ("EpisodeResult", "run_episode"):
        return getattr(importlib.import_module(f"{__name__}.rollout"), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")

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
from typing import Any

from fovit.registry import Registry
from fovit_robot.vocab import TASK_NAMES, resolve_task_name, snake_case

__all__ = ["EXPERTS", "EpisodeResult", "get", "list_experts", "resolve_task_name", "run_episode"]


def _expert_class(task: str) -> Any:
    """A task's expert class: ``<Task>Expert`` in ``experts/<snake_case>.py`` (imported now)."""
    return getattr(importlib.import_module(f"{__name__}.{snake_case(task)}"), f"{task}Expert")


EXPERTS: Registry[type] = Registry("scripted expert", value_type=type)
"""The expert class of each task, by task name; its module is imported on first :meth:`get`."""
for _task in TASK_NAMES:
    EXPERTS.register(_task, factory=lambda task=_task: _expert_class(task))


def list_experts() -> list[str]:
    """Task names that have a scripted expert, in the simulator's order."""
    return EXPERTS.names()


def get(task: str, **options: Any) -> Any:
    """The scripted expert of a task.

    Args:
        task: task name, e.g. ``"CubeTransfer"`` or ``"cube_transfer"``.
        **options: ``Expert`` options: ``fps`` (the env's rate, default 8.33),
            ``gaze`` (``GazeParams``), ``head_distance``, ``head_lag``, ``image_size``.

    Returns:
        An expert with ``reset(seed=None)`` and ``act(observation, info) -> (action (21,),
        gaze (2,))``; the right eye's gaze of the last step is ``expert.gaze_right``.

    Raises:
        ValueError: an unknown task (the message lists the known ones in both spellings).
    """
    return EXPERTS.get(resolve_task_name(task))(**options)


def __getattr__(name: str) -> Any:
    if name in ("EpisodeResult", "run_episode"):
        return getattr(importlib.import_module(f"{__name__}.rollout"), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")

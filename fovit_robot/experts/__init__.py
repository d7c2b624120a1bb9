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
import re
from typing import Any

__all__ = ["EpisodeResult", "get", "list_experts", "resolve_task_name", "run_episode"]

_EXPERTS = {
    "CubeTransfer": ("cube_transfer", "CubeTransferExpert"),
    "PegInsertion": ("peg_insertion", "PegInsertionExpert"),
    "SlotInsertion": ("slot_insertion", "SlotInsertionExpert"),
    "HookPackage": ("hook_package", "HookPackageExpert"),
    "PourTestTube": ("pour_test_tube", "PourTestTubeExpert"),
    "ThreadNeedle": ("thread_needle", "ThreadNeedleExpert"),
}


def _snake(name: str) -> str:
    return re.sub(r"(?<!^)(?=[A-Z])", "_", name).lower()


def resolve_task_name(task: str) -> str:
    """``"cube_transfer"`` / ``"CubeTransfer"`` -> ``"CubeTransfer"``.

    Raises:
        ValueError: not one of the six tasks (the message lists them).
    """
    if isinstance(task, str):
        for name in _EXPERTS:
            if task in (name, _snake(name)):
                return name
    known = ", ".join(f"{n} ({_snake(n)})" for n in _EXPERTS)
    raise ValueError(f"unknown task {task!r}; known tasks: {known}")


def list_experts() -> list[str]:
    """Task names that have a scripted expert whose module exists."""
    available = []
    for name, (module, _) in _EXPERTS.items():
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
    module, cls = _EXPERTS[name]
    if name not in list_experts():
        raise NotImplementedError(f"no scripted expert for {name} yet")
    return getattr(importlib.import_module(f"{__name__}.{module}"), cls)(**options)


def __getattr__(name: str) -> Any:
    if name in ("EpisodeResult", "run_episode"):
        return getattr(importlib.import_module(f"{__name__}.rollout"), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")

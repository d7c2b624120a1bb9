"""Task names (:func:`resolve_task_name`), ``make``, gymnasium ids ``fovit_robot/<Task>-v0``."""

from __future__ import annotations

import re
from typing import Any

ENV_ENTRY_POINT = "fovit_robot.sim.env:AlohaEnv"
GYM_NAMESPACE = "fovit_robot"


def list_tasks() -> list[str]:
    """Names of the six AV-ALOHA tasks, e.g. ``["CubeTransfer", ...]``."""
    from fovit_robot.sim.tasks import TASKS

    return list(TASKS)


def snake_case(task: str) -> str:
    """``"CubeTransfer"`` -> ``"cube_transfer"`` (the other accepted spelling of a task name)."""
    return re.sub(r"(?<!^)(?=[A-Z])", "_", task).lower()


def resolve_task_name(task: str) -> str:
    """The one place task names are read: ``"CubeTransfer"`` or ``"cube_transfer"`` ->
    ``"CubeTransfer"``.

    Every entry point that takes a task (``make``, ``AlohaEnv``, ``experts.get``, the record, train
    and eval CLIs, the benchmarks) goes through here, so all accept both spellings.

    Raises:
        TypeError: ``task`` is not a str.
        ValueError: not one of the six tasks (the message lists both spellings of each).
    """
    if not isinstance(task, str):
        raise TypeError(f"task must be a task name (str), got {type(task).__name__} {task!r}")
    tasks = list_tasks()
    for name in tasks:
        if task in (name, snake_case(name)):
            return name
    known = ", ".join(f"{name} ({snake_case(name)})" for name in tasks)
    raise ValueError(f"unknown task {task!r}; known tasks: {known}")


def gym_id(task: str) -> str:
    """The gymnasium id of a task, e.g. ``"fovit_robot/CubeTransfer-v0"``."""
    return f"{GYM_NAMESPACE}/{task}-v0"


def make(task: str, **kwargs: Any) -> Any:
    """Build the environment of one task (imports MuJoCo on first use).

    Args:
        task: a name from ``list_tasks()`` or its snake-case form (``"cube_transfer"``).
        **kwargs: ``AlohaEnv`` options: ``distractors=False``, ``lighting="default"``,
            ``cameras=("left_eye",)``, ``image_size=(240, 320)``, ``fps=8.33``, ``shadows=False``,
            ``antialias=False``, ``max_episode_steps=None``, ``render_mode=None``.

    Returns:
        A ``fovit_robot.sim.env.AlohaEnv`` (a ``gymnasium.Env``).

    Raises:
        ValueError: unknown task (the message lists the known ones) or a bad option.
        ImportError: mujoco / gymnasium are missing (``pip install 'fovit[robot]'``).
    """
    task = resolve_task_name(task)
    from fovit_robot.sim.env import AlohaEnv

    return AlohaEnv(task, **kwargs)


def register_envs() -> None:
    """Register ``fovit_robot/<Task>-v0`` with gymnasium (idempotent)."""
    import gymnasium

    for task in list_tasks():
        env_id = gym_id(task)
        if env_id not in gymnasium.registry:
            gymnasium.register(id=env_id, entry_point=ENV_ENTRY_POINT, kwargs={"task": task})

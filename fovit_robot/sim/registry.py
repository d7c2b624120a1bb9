"""``make``, gymnasium ids ``fovit_robot/<Task>-v0``, and the task names (``list_tasks``;
:func:`resolve_task_name` and :func:`snake_case` are ``fovit_robot.vocab``'s)."""

from __future__ import annotations

from typing import Any

from fovit_robot.vocab import TASK_NAMES, resolve_task_name, snake_case

__all__ = ["gym_id", "list_tasks", "make", "register_envs", "resolve_task_name", "snake_case"]

ENV_ENTRY_POINT = "fovit_robot.sim.env:AlohaEnv"
GYM_NAMESPACE = "fovit_robot"


def list_tasks() -> list[str]:
    """Names of the six AV-ALOHA tasks, e.g. ``["CubeTransfer", ...]``."""
    return list(TASK_NAMES)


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

"""fovit_robot.sim: the AV-ALOHA workcell, its six tasks and a seeded gymnasium environment.

Importing this package does not import MuJoCo; building an environment does.

>>> import fovit_robot
>>> env = fovit_robot.make("CubeTransfer", distractors=True)  # doctest: +SKIP
>>> obs, info = env.reset(seed=0)  # doctest: +SKIP
"""

from __future__ import annotations

from fovit_robot.sim.registry import (
    gym_id,
    list_tasks,
    make,
    register_envs,
    resolve_task_name,
    snake_case,
)

__all__ = ["gym_id", "list_tasks", "make", "register_envs", "resolve_task_name", "snake_case"]

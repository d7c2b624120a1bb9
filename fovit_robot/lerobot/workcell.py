"""``--env.type=fovit_workcell``: the AV-ALOHA workcell's six tasks for ``lerobot-eval``.

``lerobot-eval --env.type=fovit_workcell --env.task=CubeTransfer [--env.distractors=true]`` builds
the gymnasium env ``fovit_robot/<Task>-v0`` (importing ``fovit_robot`` registers the six) through
LeRobot's plain-gymnasium simulator integration: observations ``pixels`` {camera: (H, W, 3)
uint8} and ``agent_pos`` (21,) become ``observation.images.<camera>`` and ``observation.state``,
actions are the 21 absolute joint targets, an episode ends at success (``terminated``,
``info["is_success"]``) or at the task's step limit. Episode ``i`` of ``lerobot-eval --seed=S``
resets with seed ``S + i``: ``--seed=100000`` meets the start states of
``python -m fovit_robot.eval``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from lerobot.envs.configs import EnvConfig

from fovit_robot.sim.layout import ACTUATOR_NAMES
from fovit_robot.sim.registry import GYM_NAMESPACE, gym_id
from fovit_robot.vocab import UPSTREAM_FPS, resolve_task_name

__all__ = ["FovitWorkcellEnv"]


@EnvConfig.register_subclass("fovit_workcell")
@dataclass
class FovitWorkcellEnv(EnvConfig):
    """The workcell as a LeRobot env config.

    Attributes:
        task: one of the six tasks (``CubeTransfer`` or ``cube_transfer``, ...).
        fps: the frame rate LeRobot writes its evaluation videos at (an int for its encoder);
            the workcell itself always steps at the recordings' 25/3 Hz.
        distractors: place the three distractor objects at every reset.
        lighting: ``default`` or ``random``.
        camera: the rendered camera (``left_eye``; ``right_eye``, ...), seen by the policy as
            ``observation.images.<camera>``.
        image_size: (H, W) rendered.
        episode_length: step limit; None: the task's own.
    """

    task: str | None = "CubeTransfer"
    fps: int = round(UPSTREAM_FPS)
    distractors: bool = False
    lighting: str = "default"
    camera: str = "left_eye"
    image_size: tuple[int, int] = (240, 320)
    episode_length: int | None = None

    def __post_init__(self) -> None:
        if self.task is None:
            raise ValueError("FovitWorkcellEnv: name a task with --env.task=TASK")
        self.task = resolve_task_name(self.task)
        self.image_size = tuple(int(s) for s in self.image_size)  # type: ignore[assignment]

    @property
    def package_name(self) -> str:
        return GYM_NAMESPACE  # importing fovit_robot registers the gymnasium ids

    @property
    def gym_id(self) -> str:
        return gym_id(self.task)

    @property
    def gym_kwargs(self) -> dict[str, Any]:
        kwargs: dict[str, Any] = {
            "distractors": self.distractors,
            "lighting": self.lighting,
            "cameras": (self.camera,),
            "image_size": self.image_size,
        }
        if self.episode_length is not None:
            kwargs["max_episode_steps"] = self.episode_length  # gymnasium's TimeLimit
        return kwargs

    def sim_settings(self) -> dict[str, Any]:
        """LeRobot's gymnasium integration with the workcell's names and control mode."""
        return {
            "type": "gym",
            "task": self.task,
            "fps": self.fps,
            "control_mode": "position",  # absolute joint targets
            "state_names": ACTUATOR_NAMES,
            "action_names": ACTUATOR_NAMES,
            "robot_type": "av_aloha",
            "kwargs": {
                "gym_id": self.gym_id,
                "gym_kwargs": self.gym_kwargs,
                "disable_env_checker": self.disable_env_checker,
            },
        }

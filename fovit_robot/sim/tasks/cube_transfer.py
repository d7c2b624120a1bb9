"""CubeTransfer: the right arm picks up a red cube and hands it over to the left arm."""

from __future__ import annotations

from typing import Any

import numpy as np

import fovit_robot.sim.tasks.base as base

CUBE_HALF = 0.015  # 3 cm cube


class CubeTransfer(base.Task):
    """Stages: 1 right gripper touches the cube; 2 only the right gripper holds it off the table;
    3 both grippers hold it in the air (after 2); 4 only the left gripper holds it (after 2).

    The cube body's origin is its centre; at reset x ~ U[-0.05, 0.05], y ~ U[0.05, 0.15].
    """

    name = "CubeTransfer"
    max_reward = 4
    episode_steps = 50
    objects = (base.ObjectSpec("cube", footprint=(CUBE_HALF, CUBE_HALF)),)
    distractor_region = ((-0.1, 0.1), (0.0, 0.2))
    description = "pick up the red cube with the right arm and hand it over to the left arm"

    def add_objects(self, worldbody: Any) -> None:
        body = base.add_free_body(worldbody, "cube", (0, 0, CUBE_HALF))
        base.add_object_geom(body, "cube", (CUBE_HALF,) * 3, (1, 0, 0, 1), mass=0.03)

    def sample_layout(self, rng: np.random.Generator) -> dict[str, base.Pose]:
        position = base.uniform_position(rng, (-0.05, 0.05), (0.05, 0.15), CUBE_HALF)
        return base.upright(cube=position)

    def reset_flags(self) -> None:
        self.flags = {"right_grasped": False}

    def stage(self, contacts: base.ContactQuery) -> int:
        right = contacts.touching("cube", "right_gripper")
        left = contacts.touching("cube", "left_gripper")
        lifted = contacts.lifted("cube")
        stage = 0
        if right:
            stage = 1
        if right and not left and lifted:
            stage = 2
            self.flags["right_grasped"] = True
        if right and left and lifted and self.flags["right_grasped"]:
            stage = 3
        if left and not right and lifted and self.flags["right_grasped"]:
            stage = 4
        return stage

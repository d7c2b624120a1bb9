"""CubeTransfer expert: the right gripper picks the cube from above, the left takes it over.

The right gripper comes down vertically with its fingers closing along y, so its pads hold the
cube's +-y faces. It carries the cube to a hand-over point in front of the head, where the left
gripper arrives horizontally (along +x), rolled 90 degrees so its fingers close vertically: its
pads take the top and bottom faces, which the right gripper leaves free. The right gripper then
opens and withdraws upwards.
"""

from __future__ import annotations

import numpy as np

from fovit_robot.experts.base import Context, Expert, Phase, top_down
from fovit_robot.kinematics import gripper_rotation
from fovit_robot.sim.tasks.cube_transfer import CUBE_HALF

#: Right grip: pointing down, fingers closing along y (the right arm's natural wrist roll).
RIGHT_GRASP = top_down((0.0, -1.0, 0.0))
#: Left grip: pointing along +x, fingers closing vertically.
LEFT_GRASP = gripper_rotation((1.0, 0.0, 0.0), (0.0, 0.0, 1.0))


class CubeTransferExpert(Expert):
    """Scripted CubeTransfer (see the module docstring)."""

    task = "CubeTransfer"

    def plan(self, ctx: Context) -> list[Phase]:
        cube = ctx.pos("cube")
        rng = self.rng
        # a little human variability in where the hand-over happens
        handover = np.array([0.02, 0.06, 0.20]) + rng.uniform(-0.01, 0.01, size=3)
        self.points = {"handover": handover}
        grasp_height = CUBE_HALF + 0.0  # site height above the cube centre
        above = cube + [0.0, 0.0, 0.08]

        def right_above(c: Context) -> tuple[np.ndarray, np.ndarray]:
            return above, RIGHT_GRASP

        def right_grasp(c: Context) -> tuple[np.ndarray, np.ndarray]:
            target = c.pos("cube")
            target[2] = CUBE_HALF + grasp_height
            return target, RIGHT_GRASP

        def right_handover(c: Context) -> tuple[np.ndarray, np.ndarray]:
            return handover + [0.0, 0.0, grasp_height], RIGHT_GRASP

        def right_retreat(c: Context) -> tuple[np.ndarray, np.ndarray]:
            return handover + [0.03, 0.0, grasp_height + 0.08], RIGHT_GRASP

        def left_ready(c: Context) -> tuple[np.ndarray, np.ndarray]:
            return handover + [-0.10, 0.0, 0.0], LEFT_GRASP

        def left_grasp(c: Context) -> tuple[np.ndarray, np.ndarray]:
            return c.pos("cube") + [-0.006, 0.0, 0.0], LEFT_GRASP

        def left_hold(c: Context) -> tuple[np.ndarray, np.ndarray]:
            return handover + [-0.05, 0.0, 0.02], LEFT_GRASP

        return [
            Phase("reach", 1.3, left_ready, right_above, 1.0, 1.0, look="cube", joint_space=True),
            Phase("descend", 0.6, None, right_grasp, None, None, look="cube"),
            Phase("grasp", 0.36, None, None, None, 0.0, look="cube"),
            Phase("carry", 1.2, None, right_handover, None, None, look="handover"),
            Phase("meet", 0.6, left_grasp, None, None, None, look="cube"),
            Phase("take", 0.36, None, None, 0.0, None, look="cube"),
            Phase("release", 0.36, None, None, None, 1.0, look="cube"),
            Phase("withdraw", 0.8, left_hold, right_retreat, None, None, look="left_gripper"),
        ]

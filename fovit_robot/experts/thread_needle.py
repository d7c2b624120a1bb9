"""ThreadNeedle expert: the right hand pushes the needle through the hole, the left pulls it out.

The right gripper takes the needle from above near its +x end (fingers closing along y), lifts it
to the hole's height in line with the hole, 2 cm before the wall, and pushes it through along -x
until 4.8 cm stick out of the far side (its fingers stay 1 cm clear of the wall). Meanwhile the
left gripper waits on the far side, pointing along +x; it slides its fingers over the protruding
tip and closes, the right hand opens and withdraws upwards, and the left pulls the needle out
along -x and lifts it clear of the wall. The needle's targets follow the wall's measured pose
and the needle's measured in-hand offset.
"""

from __future__ import annotations

import numpy as np

from fovit_robot.experts.base import Context, Expert, Phase, top_down
from fovit_robot.kinematics import gripper_rotation
from fovit_robot.sim.tasks.thread_needle import HOLE_Z, NEEDLE_HALF, WALL_HALF

RIGHT_GRASP = top_down((0.0, -1.0, 0.0))
LEFT_GRASP = gripper_rotation((1.0, 0.0, 0.0), (0.0, 1.0, 0.0))
RIGHT_GRIP_X = 0.04  # right grasp point from the needle's centre (towards +x)
GRIP_HEIGHT = 0.028  # right grip-site height above the table when grasping
HOLE_CENTRE_Z = sum(HOLE_Z) / 2  # above the table
STANDOFF = 0.02  # needle tip to the wall's near face before the push
PROTRUDE = 0.048  # needle length pushed out of the far face
LEFT_TIP_CLEARANCE = 0.008  # left pad tips to the wall's far face


class ThreadNeedleExpert(Expert):
    """Scripted ThreadNeedle (see the module docstring)."""

    task = "ThreadNeedle"
    focus_offsets = {"needle": (0.0, 0.0, 0.0), "wall": (0.0, 0.0, HOLE_CENTRE_Z - WALL_HALF[2])}

    def plan(self, ctx: Context) -> list[Phase]:
        needle = ctx.pos("needle")
        grip = needle + [RIGHT_GRIP_X, 0.0, 0.0]
        grip[2] = GRIP_HEIGHT
        face = WALL_HALF[0]  # wall faces at +-face from its centre along x

        def hole(c: Context) -> np.ndarray:
            wall = c.pos("wall")
            return np.array([wall[0], wall[1], HOLE_CENTRE_Z])

        def needle_tip_at(x_from_wall: float):
            """Right grip target with the needle's -x tip ``x_from_wall`` m from the wall centre."""

            def target(c: Context) -> tuple[np.ndarray, np.ndarray]:
                desired = hole(c) + [x_from_wall + NEEDLE_HALF[0], 0.0, 0.0]
                return self.holding("right", "needle", c, desired), RIGHT_GRASP

            return target

        def left_at(x_from_wall: float, lift: float = 0.0):
            """Left grip target with its pad tips ``x_from_wall`` m from the wall centre (-x)."""

            def target(c: Context) -> tuple[np.ndarray, np.ndarray]:
                point = hole(c) + [x_from_wall - 0.025, 0.0, lift]
                return point, LEFT_GRASP

            return target

        def pull_out(c: Context) -> tuple[np.ndarray, np.ndarray]:
            desired = hole(c) + [-face - 0.16, 0.0, 0.05]
            return self.holding("left", "needle", c, desired), LEFT_GRASP

        def right_away(c: Context) -> tuple[np.ndarray, np.ndarray]:
            return self.commanded_pose("right")[0] + [0.02, 0.0, 0.08], RIGHT_GRASP

        self.points = {"hole": hole, "far_side": lambda c: hole(c) - [face + 0.03, 0.0, 0.0]}
        left_wait = -face - 0.09
        left_grasp = -face - LEFT_TIP_CLEARANCE
        return [
            Phase("reach", 1.3, left_at(left_wait, 0.06), None, 1.0, 1.0, look="needle",
                  joint_space=True),
            Phase("above", 0.8, None, lambda c: (grip + [0.0, 0.0, 0.07], RIGHT_GRASP),
                  None, 0.7, look="needle", joint_space=True),
            Phase("descend", 0.7, left_at(left_wait), lambda c: (grip, RIGHT_GRASP),
                  look="needle"),
            Phase("grasp", 0.4, None, None, None, 0.0, look="needle"),
            Phase("lift", 1.4, None, needle_tip_at(face + STANDOFF), look="hole"),
            Phase("thread", 1.4, None, needle_tip_at(-face - PROTRUDE), look="hole"),
            Phase("meet", 0.9, left_at(left_grasp), None, look="far_side"),
            Phase("take", 0.4, None, None, 0.0, None, look="far_side"),
            Phase("release", 0.4, None, None, None, 1.0, look="far_side"),
            Phase("withdraw", 0.6, None, right_away, look="far_side"),
            Phase("pull", 1.5, pull_out, None, look="needle"),
            Phase("hold", 1.0, None, None, look="needle"),
        ]  # fmt: skip

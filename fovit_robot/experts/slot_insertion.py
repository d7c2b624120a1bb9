"""SlotInsertion expert: both grippers lift the stick by its ends and lower it into the slot.

The grippers take the stick from above, 3 cm from each end, fingers closing along y. The stick is
carried as one object: both grip targets are "the stick's desired pose plus that gripper's
measured in-hand offset", so the two hands never fight. It is lined up 3 cm above the slot, from
the slot's measured pose, then lowered until its bottom is 2 mm above the slot floor (the pins
register below 1 cm). The grasp points lie outside the 20 cm blocks, so the fingers pass beside
them.
"""

from __future__ import annotations

import numpy as np

from fovit_robot.experts.base import Context, Expert, Phase, top_down
from fovit_robot.sim.tasks.slot_insertion import BLOCK_HALF, STICK_HALF

LEFT_GRASP = top_down((0.0, 1.0, 0.0))
RIGHT_GRASP = top_down((0.0, -1.0, 0.0))
GRIP_X = STICK_HALF[0] - 0.03  # grasp points from the stick's centre
GRIP_HEIGHT = 0.03  # grip-site height above the table (stick top at 4 cm, pad tips at 5 mm)
FINAL_BOTTOM = 0.002  # stick bottom above the slot floor at the end


class SlotInsertionExpert(Expert):
    """Scripted SlotInsertion (see the module docstring)."""

    task = "SlotInsertion"
    focus_offsets = {"stick": (0.0, 0.0, STICK_HALF[2]), "slot": (0.0, 0.0, BLOCK_HALF[2])}

    def plan(self, ctx: Context) -> list[Phase]:
        stick = ctx.pos("stick")
        grips = {
            side: np.array([stick[0] + sign * GRIP_X, stick[1], GRIP_HEIGHT])
            for side, sign in (("left", -1.0), ("right", 1.0))
        }
        rotations = {"left": LEFT_GRASP, "right": RIGHT_GRASP}

        def fixed(side: str, lift: float):
            return lambda c: (grips[side] + [0.0, 0.0, lift], rotations[side])

        def stick_over_slot(side: str, height: float):
            """Target of one gripper with the stick's bottom ``height`` above the slot floor."""

            def target(c: Context) -> tuple[np.ndarray, np.ndarray]:
                slot = c.pos("slot")
                desired = slot + [0.0, 0.0, -BLOCK_HALF[2] + STICK_HALF[2] + height]
                return self.holding(side, "stick", c, desired), rotations[side]

            return target

        return [
            Phase(
                "reach",
                1.4,
                fixed("left", 0.07),
                fixed("right", 0.07),
                0.8,
                0.8,
                look="stick",
                joint_space=True,
            ),  # fmt: skip
            Phase("descend", 0.7, fixed("left", 0.0), fixed("right", 0.0), look="stick"),
            Phase("grasp", 0.4, None, None, 0.0, 0.0, look="stick"),
            Phase(
                "lift",
                1.0,
                stick_over_slot("left", 0.1),
                stick_over_slot("right", 0.1),
                look="slot",
            ),  # fmt: skip
            Phase(
                "align",
                0.9,
                stick_over_slot("left", 0.055),
                stick_over_slot("right", 0.055),
                look="slot",
            ),  # fmt: skip
            Phase(
                "lower",
                1.2,
                stick_over_slot("left", FINAL_BOTTOM),
                stick_over_slot("right", FINAL_BOTTOM),
                look="slot",
            ),  # fmt: skip
            Phase("hold", 1.0, None, None, look="slot"),
        ]

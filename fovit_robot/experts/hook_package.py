"""HookPackage expert: both grippers take the package by its sides and thread its loop on the hook.

The grippers hold the package horizontally from its -x and +x ends (pointing inwards, fingers
closing on the 3 cm thickness), 2 cm above its centre. The package is carried as one object
(each grip target is the package's desired pose plus that gripper's measured in-hand offset): up
in front of the hook's tip with the loop's opening on the rod's axis, then along the rod towards
the wall until the loop is over the hook's base, where the sensor pins meet. The hook's pose comes
from the observation at every step.
"""

from __future__ import annotations

import numpy as np

from fovit_robot.experts.base import Context, Expert, Phase
from fovit_robot.kinematics import gripper_rotation
from fovit_robot.sim.tasks.hook_package import (
    HOOK_LENGTH,
    HOOK_PIN_HALF_LENGTH,
    LOOP_OPENING,
    PACKAGE_HALF,
    _rod_axis,
)

LEFT_GRASP = gripper_rotation((1.0, 0.0, 0.0), (0.0, 1.0, 0.0))
RIGHT_GRASP = gripper_rotation((-1.0, 0.0, 0.0), (0.0, -1.0, 0.0))
GRIP_INSET = 0.02  # grip site inside the package's side face (pads reach 2.5 cm further)
GRIP_Z = 0.02  # grip height above the package centre
LOOP_CENTRE = np.array([0.0, 0.0, PACKAGE_HALF[2] + LOOP_OPENING / 2])  # package frame
PRE_S = HOOK_LENGTH + 0.05  # loop centre along the rod before threading (past the tip)
FINAL_S = HOOK_PIN_HALF_LENGTH  # ... and at the end (middle of the hook's pin)


class HookPackageExpert(Expert):
    """Scripted HookPackage (see the module docstring)."""

    task = "HookPackage"
    focus_offsets = {"package": tuple(LOOP_CENTRE), "hook": (0.0, 0.0, 0.0)}

    def plan(self, ctx: Context) -> list[Phase]:
        package = ctx.pos("package")
        axis = _rod_axis()
        side_x = PACKAGE_HALF[0] - GRIP_INSET
        grips = {
            "left": package + [-side_x, 0.0, GRIP_Z],
            "right": package + [side_x, 0.0, GRIP_Z],
        }
        rotations = {"left": LEFT_GRASP, "right": RIGHT_GRASP}
        outward = {"left": np.array([-1.0, 0.0, 0.0]), "right": np.array([1.0, 0.0, 0.0])}

        def fixed(side: str, offset: tuple[float, float]):
            """Grip target ``offset`` = (outwards, upwards) metres from the grasp point."""
            point = grips[side] + offset[0] * outward[side] + [0.0, 0.0, offset[1]]
            return lambda c: (point, rotations[side])

        def loop_at(side: str, s: float, lift: float = 0.0):
            """Grip target putting the loop's centre at ``s`` m along the rod from its base."""

            def target(c: Context) -> tuple[np.ndarray, np.ndarray]:
                point = c.pos("hook") + s * axis + [0.0, 0.0, lift]
                desired = point - c.rot("package") @ LOOP_CENTRE
                return self.holding(side, "package", c, desired), rotations[side]

            return target

        def rod_point(s: float):
            return lambda c: c.pos("hook") + s * axis

        self.points = {"hook_tip": rod_point(HOOK_LENGTH), "hook_base": rod_point(FINAL_S)}

        def both(make, *args):
            return make("left", *args), make("right", *args)

        still, outside = (0.0, 0.0), (0.07, 0.0)
        return [
            Phase("reach", 1.3, *both(fixed, (0.07, 0.08)), 1.0, 1.0, look="package",
                  joint_space=True),
            Phase("lower", 0.5, *both(fixed, outside), look="package"),
            Phase("approach", 0.6, *both(fixed, still), look="package"),
            Phase("grasp", 0.4, None, None, 0.0, 0.0, look="package"),
            Phase("lift", 1.6, *both(loop_at, PRE_S, 0.0), look="hook_tip"),
            Phase("align", 0.8, *both(loop_at, PRE_S), look="hook_tip"),
            Phase("thread", 2.2, *both(loop_at, FINAL_S), look="hook_base"),
            Phase("hold", 1.0, None, None, look="hook_base"),
        ]  # fmt: skip

"""PegInsertion expert: right gripper takes the peg, left the socket; the peg goes in along -x.

Both grippers grasp from above with the fingers closing along y: the right one near the peg's +x
end (so 9 cm of peg stick out towards the socket), the left one near the socket's -x end (its +x
mouth stays free). Both lift to a meeting point in front of the head; the right arm lines the peg
up with the bore 2.5 cm before the mouth and pushes it in until its tip is past the sensor pin's
near end. The alignment is closed-loop: the peg target follows the socket's measured pose and the
measured in-hand offset of the peg.
"""

from __future__ import annotations

import numpy as np

from fovit_robot.experts.base import Context, Expert, Phase, top_down
from fovit_robot.sim.tasks.peg_insertion import PEG_HALF, SOCKET_HALF_LENGTH

RIGHT_GRASP = top_down((0.0, -1.0, 0.0))
LEFT_GRASP = top_down((0.0, 1.0, 0.0))
GRIP_HEIGHT = 0.03  # grip-site height above the table when grasping (pad tips 5 mm above it)
PEG_GRIP_X = 0.03  # grasp point on the peg, from its centre towards +x
SOCKET_GRIP_X = -0.03  # grasp point on the socket, from its centre
STANDOFF = 0.025  # gap between the peg tip and the socket mouth before the push
DEPTH = 0.06  # how far the tip goes past the mouth (pin: 3 to 7 cm inside)


class PegInsertionExpert(Expert):
    """Scripted PegInsertion (see the module docstring)."""

    task = "PegInsertion"
    focus_offsets = {"peg": (0.0, 0.0, 0.0), "socket": (SOCKET_HALF_LENGTH, 0.0, 0.0)}

    def plan(self, ctx: Context) -> list[Phase]:
        peg, socket = ctx.pos("peg"), ctx.pos("socket")
        meet = np.array([-0.06, 0.02, 0.16]) + self.rng.uniform(-0.01, 0.01, size=3)
        axis = np.array([1.0, 0.0, 0.0])
        pre = SOCKET_HALF_LENGTH + STANDOFF + PEG_HALF[0]  # peg centre before the push
        deep = SOCKET_HALF_LENGTH - DEPTH + PEG_HALF[0]  # ... and at the end

        def mouth(c: Context) -> np.ndarray:
            return c.pos("socket") + c.rot("socket") @ (SOCKET_HALF_LENGTH * axis)

        self.points = {"meet": meet + [SOCKET_HALF_LENGTH, 0.0, 0.0], "mouth": mouth}
        peg_grip = peg + [PEG_GRIP_X, 0.0, 0.0]
        peg_grip[2] = GRIP_HEIGHT
        socket_grip = socket + [SOCKET_GRIP_X, 0.0, 0.0]
        socket_grip[2] = GRIP_HEIGHT

        def peg_at(offset: float, lift: float = 0.0):
            def target(c: Context) -> tuple[np.ndarray, np.ndarray]:
                bore = c.pos("socket") + c.rot("socket") @ (offset * axis)
                return self.holding("right", "peg", c, bore + [0.0, 0.0, lift]), RIGHT_GRASP

            return target

        def fixed(point: np.ndarray, rotation: np.ndarray):
            return lambda c: (point, rotation)

        def socket_to_meet(c: Context) -> tuple[np.ndarray, np.ndarray]:
            return self.holding("left", "socket", c, meet), LEFT_GRASP

        def peg_to_meet(c: Context) -> tuple[np.ndarray, np.ndarray]:
            return self.holding("right", "peg", c, meet + [pre, 0.0, 0.03]), RIGHT_GRASP

        up = np.array([0.0, 0.0, 0.07])
        return [
            Phase(
                "reach",
                1.4,
                fixed(socket_grip + up, LEFT_GRASP),
                fixed(peg_grip + up, RIGHT_GRASP),
                0.8,
                0.7,
                look="peg",
                joint_space=True,
            ),
            Phase(
                "descend",
                0.7,
                fixed(socket_grip, LEFT_GRASP),
                fixed(peg_grip, RIGHT_GRASP),
                look="socket",
            ),
            Phase("grasp", 0.4, None, None, 0.0, 0.0, look="socket"),
            Phase("lift", 1.4, socket_to_meet, peg_to_meet, look="meet"),
            Phase("align", 0.9, socket_to_meet, peg_at(pre), look="mouth"),
            Phase("insert", 1.2, None, peg_at(deep), look="mouth"),
            Phase("hold", 1.0, None, None, look="mouth"),
        ]

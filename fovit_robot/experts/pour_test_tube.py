"""PourTestTube expert: lift both tubes, tip tube 1's ball into tube 2.

Each gripper takes its tube from the outside, horizontally (right along -x, left along +x),
fingers closing on the y walls 1.5 cm above the tube's centre, after coming down beside it. The
left hand lifts tube 2 to a station in front of the head and holds it upright; the right lifts
tube 1 straight up, high enough to pass over tube 2, and brings it above tube 2 (mouth 12 cm
higher, 4.5 cm towards +y). It then rolls its wrist so tube 1 tips over towards -y: quickly to 80
degrees (the ball stays at the bottom), then slowly to 115 degrees with tube 1's mouth 2.5 cm
above and 2 cm behind tube 2's mouth, so the ball rolls out at low speed and drops in, and finally
to 150 degrees. Tube 1's targets are poses of the *tube* (mouth position and tilt), turned into
grip poses through the measured in-hand pose, and follow tube 2's measured pose.
"""

from __future__ import annotations

import math

import numpy as np

from fovit_robot.experts.base import Context, Expert, Phase, matrix_from_rotvec
from fovit_robot.kinematics import gripper_rotation
from fovit_robot.sim.tasks.pour_test_tube import TUBE_HALF_HEIGHT

LEFT_GRASP = gripper_rotation((1.0, 0.0, 0.0), (0.0, 1.0, 0.0))
RIGHT_GRASP = gripper_rotation((-1.0, 0.0, 0.0), (0.0, -1.0, 0.0))
GRIP_Z = 0.015  # grip height above the tube centre
MOUTH = np.array([0.0, 0.0, TUBE_HALF_HEIGHT])  # tube frame


class PourTestTubeExpert(Expert):
    """Scripted PourTestTube (see the module docstring)."""

    task = "PourTestTube"
    focus_offsets = {"tube1": tuple(MOUTH), "tube2": tuple(MOUTH), "ball": (0.0, 0.0, 0.0)}
    pour_dy = 0.02  # tube 1's mouth from tube 2's, towards +y (the ball flies towards -y)
    pour_dz = 0.025  # ... and above it
    pour_tilt = 115.0  # degrees past upright at the end of the slow pour
    pour_time = 1.5

    def plan(self, ctx: Context) -> list[Phase]:
        tubes = {"left": ctx.pos("tube2"), "right": ctx.pos("tube1")}
        rotations = {"left": LEFT_GRASP, "right": RIGHT_GRASP}
        outward = {"left": np.array([-1.0, 0.0, 0.0]), "right": np.array([1.0, 0.0, 0.0])}
        station = np.array([-0.03, 0.03, 0.13]) + self.rng.uniform(-0.01, 0.01, size=3)

        def fixed(side: str, out: float, up: float):
            point = tubes[side] + out * outward[side] + [0.0, 0.0, GRIP_Z + up]
            return lambda c: (point, rotations[side])

        def both(make, *args):
            return make("left", *args), make("right", *args)

        def tube2_at(c: Context) -> tuple[np.ndarray, np.ndarray]:
            return self.holding_pose("left", "tube2", c, station, np.eye(3))

        def mouth2(c: Context) -> np.ndarray:
            return c.pos("tube2") + c.rot("tube2") @ MOUTH

        def tube1(mouth_offset: tuple[float, float, float], tilt_deg: float):
            """Tube 1 with its mouth at tube 2's mouth + offset, tipped about +x by tilt."""
            rotation = matrix_from_rotvec([math.radians(tilt_deg), 0.0, 0.0])

            def target(c: Context) -> tuple[np.ndarray, np.ndarray]:
                mouth = mouth2(c) + np.asarray(mouth_offset)
                return self.holding_pose("right", "tube1", c, mouth - rotation @ MOUTH, rotation)

            return target

        def raise_tube1(c: Context) -> tuple[np.ndarray, np.ndarray]:
            high = tubes["right"] + [0.0, 0.0, station[2] + 0.14 - tubes["right"][2]]
            return self.holding("right", "tube1", c, high), RIGHT_GRASP

        self.points = {"mouth2": mouth2}
        return [
            Phase("reach", 1.3, *both(fixed, 0.07, 0.08), 1.0, 1.0, look="tube1",
                  joint_space=True),
            Phase("lower", 0.5, *both(fixed, 0.07, 0.0), look="tube2"),
            Phase("approach", 0.6, *both(fixed, 0.0, 0.0), look="tube2"),
            Phase("grasp", 0.4, None, None, 0.0, 0.0, look="tube2"),
            Phase("lift", 1.2, tube2_at, raise_tube1, look="mouth2"),
            Phase("over", 1.0, tube2_at, tube1((0.0, 0.045, 0.12), 0.0), look="mouth2"),
            Phase("tip", 1.0, tube2_at, tube1((0.0, self.pour_dy, self.pour_dz + 0.02), 80.0),
                  look="mouth2"),
            Phase("pour", self.pour_time, tube2_at,
                  tube1((0.0, self.pour_dy, self.pour_dz), self.pour_tilt), look="mouth2"),
            Phase("empty", 0.8, tube2_at, tube1((0.0, self.pour_dy, self.pour_dz), 150.0),
                  look="mouth2"),
            Phase("hold", 1.5, tube2_at, None, look="mouth2"),
        ]  # fmt: skip

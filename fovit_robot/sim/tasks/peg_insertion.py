"""PegInsertion: the right arm lifts a peg, the left arm a socket; the peg goes into the socket."""

from __future__ import annotations

from typing import Any

import numpy as np

import fovit_robot.sim.tasks.base as base

PEG_HALF = (0.06, 0.01, 0.01)  # 12 x 2 x 2 cm, long axis x
BORE_HALF = 0.018  # 3.6 cm square bore along x
PLATE_HALF_THICKNESS = 0.002
SOCKET_HALF_LENGTH = 0.05
SOCKET_OUTER_HALF = BORE_HALF + 2 * PLATE_HALF_THICKNESS
PIN_HALF = (0.02, 0.008, 0.008)  # 4 cm sensor pin centred in the bore


class PegInsertion(base.Task):
    """Stages: 1 left gripper on the socket and right gripper on the peg; 2 both lifted off the
    table; 3 peg touches the socket in the air; 4 peg overlaps the pin at the bore centre (the peg
    is at least 3 cm inside the 10 cm socket).

    Body origins: the peg's centre, and the centre of the socket's bore. At reset the peg is at
    x ~ U[0.1, 0.2], y ~ U[-0.1, 0.1]; the socket at x ~ U[-0.2, -0.1], y ~ U[-0.1, 0.1].
    """

    name = "PegInsertion"
    max_reward = 4
    episode_steps = 100
    objects = (
        base.ObjectSpec("peg", footprint=PEG_HALF[:2]),
        base.ObjectSpec("socket", footprint=(SOCKET_HALF_LENGTH, SOCKET_OUTER_HALF)),
    )
    distractor_region = ((-0.2, 0.2), (-0.1, 0.1))
    description = "lift the peg (right) and the socket (left) and insert the peg into the socket"
    stages = base.TwoHandedStages(
        left="socket", right="peg", target=("peg", "socket"), done=("peg", "socket_pin")
    )

    def add_objects(self, worldbody: Any) -> None:
        peg = base.add_free_body(worldbody, "peg", (0.15, 0, PEG_HALF[2]))
        base.add_object_geom(peg, "peg", PEG_HALF, (1, 0, 0, 1), mass=0.05)

        socket = base.add_free_body(worldbody, "socket", (-0.15, 0, SOCKET_OUTER_HALF))
        offset = BORE_HALF + PLATE_HALF_THICKNESS
        horizontal = (SOCKET_HALF_LENGTH, SOCKET_OUTER_HALF, PLATE_HALF_THICKNESS)
        vertical = (SOCKET_HALF_LENGTH, PLATE_HALF_THICKNESS, BORE_HALF)
        plates = (
            ("socket_top", (0, 0, offset), horizontal),
            ("socket_bottom", (0, 0, -offset), horizontal),
            ("socket_left", (0, offset, 0), vertical),
            ("socket_right", (0, -offset, 0), vertical),
        )
        for name, pos, size in plates:
            base.add_object_geom(socket, name, size, (0, 0, 1, 1), mass=0.025, pos=pos)
        base.add_pin(socket, "socket_pin", PIN_HALF)

    def sample_layout(self, rng: np.random.Generator) -> dict[str, base.Pose]:
        peg = base.uniform_position(rng, (0.1, 0.2), (-0.1, 0.1), PEG_HALF[2])
        socket = base.uniform_position(rng, (-0.2, -0.1), (-0.1, 0.1), SOCKET_OUTER_HALF)
        return base.upright(peg=peg, socket=socket)

"""ThreadNeedle: the right arm pushes a needle through a hole in a wall, the left pulls it out."""

from __future__ import annotations

from typing import Any

import numpy as np

import fovit_robot.sim.tasks.base as base

NEEDLE_HALF = (0.05, 0.01, 0.01)  # 10 x 2 x 2 cm, long axis x
NEEDLE_PIN_HALF = (0.005, 0.008, 0.008)  # the last centimetre of the needle's -x tip
WALL_HALF = (0.01, 0.075, 0.06)  # 2 cm thick (x), 15 cm wide, 12 cm tall
HOLE_Z = (0.035, 0.065)  # 3 x 3 cm hole, centred in y
HOLE_HALF_WIDTH = 0.015
WALL_MASS = 100.0


class ThreadNeedle(base.Task):
    """Stages: 1 right gripper touches the needle; 2 the right gripper holds it off the table;
    3 the needle touches the wall in the air; 4 the needle's tip has passed into the hole (sticky);
    5 only the left gripper holds it, off the table and clear of the hole, after 4.

    Body origins: the needle's centre; the wall's centre (the hole's centre is 1 cm below it). At
    reset the wall is at x ~ U[-0.025, 0.025], y ~ U[-0.025, 0.1]; the needle at
    x ~ U[0.15, 0.2], y ~ U[-0.025, 0.1].
    """

    name = "ThreadNeedle"
    max_reward = 5
    episode_steps = 100
    objects = (
        base.ObjectSpec("needle", footprint=NEEDLE_HALF[:2]),
        base.ObjectSpec("wall", footprint=WALL_HALF[:2]),
    )
    distractor_region = ((0.15, 0.3), (-0.075, 0.15))
    distractor_min_distance = 0.1
    description = "thread the needle through the hole in the wall and take it with the left arm"

    def add_objects(self, worldbody: Any) -> None:
        needle = base.add_free_body(worldbody, "needle", (0.175, 0, NEEDLE_HALF[2]))
        base.add_object_geom(needle, "needle", NEEDLE_HALF, (0.4, 0.8, 0.4, 1), mass=0.03)
        base.add_pin(
            needle, "needle_pin", NEEDLE_PIN_HALF, pos=(-NEEDLE_HALF[0] + NEEDLE_PIN_HALF[0], 0, 0)
        )

        wall = base.add_free_body(worldbody, "wall", (0, 0.03, WALL_HALF[2]))
        bottom = -WALL_HALF[2]  # table level in the wall frame
        low, high = HOLE_Z[0] + bottom, HOLE_Z[1] + bottom
        top = WALL_HALF[2]
        side_half = (WALL_HALF[1] - HOLE_HALF_WIDTH) / 2
        pieces = (
            (
                "wall_bottom",
                (0, 0, (bottom + low) / 2),
                (WALL_HALF[0], WALL_HALF[1], (low - bottom) / 2),
            ),
            ("wall_top", (0, 0, (high + top) / 2), (WALL_HALF[0], WALL_HALF[1], (top - high) / 2)),
            (
                "wall_left",
                (0, HOLE_HALF_WIDTH + side_half, (low + high) / 2),
                (WALL_HALF[0], side_half, (high - low) / 2),
            ),
            (
                "wall_right",
                (0, -HOLE_HALF_WIDTH - side_half, (low + high) / 2),
                (WALL_HALF[0], side_half, (high - low) / 2),
            ),
        )
        for name, pos, size in pieces:
            mass = WALL_MASS / len(pieces)
            base.add_object_geom(wall, name, size, (0.8, 0.4, 0.4, 1), mass=mass, pos=pos)
        base.add_pin(
            wall,
            "wall_pin",
            (WALL_HALF[0], HOLE_HALF_WIDTH, (high - low) / 2),
            pos=(0, 0, (low + high) / 2),
        )

    def sample_layout(self, rng: np.random.Generator) -> dict[str, base.Pose]:
        needle = base.uniform_position(rng, (0.15, 0.2), (-0.025, 0.1), NEEDLE_HALF[2])
        wall = base.uniform_position(rng, (-0.025, 0.025), (-0.025, 0.1), WALL_HALF[2])
        return base.upright(needle=needle, wall=wall)

    def reset_flags(self) -> None:
        self.flags = {"threaded": False}

    def stage(self, contacts: base.ContactQuery) -> int:
        right = contacts.touching("needle", "right_gripper")
        left = contacts.touching("needle", "left_gripper")
        lifted = contacts.lifted("needle")
        if contacts.overlap("needle_pin", "wall_pin"):
            self.flags["threaded"] = True
        in_hole = contacts.overlap("needle", "wall_pin")
        stage = 0
        if right:
            stage = 1
        if right and lifted:
            stage = 2
        if contacts.touching("needle", "wall") and lifted:
            stage = 3
        if self.flags["threaded"]:
            stage = 4
        if left and not right and lifted and not in_hole and self.flags["threaded"]:
            stage = 5
        return stage

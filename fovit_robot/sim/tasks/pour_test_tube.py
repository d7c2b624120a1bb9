"""PourTestTube: lift two test tubes, pour the ball from tube 1 (right arm) into tube 2 (left)."""

from __future__ import annotations

from typing import Any

import numpy as np

import fovit_robot.sim.tasks.base as base

TUBE_HALF_HEIGHT = 0.05  # 10 cm tall
TUBE_INNER_HALF = 0.0115  # 2.3 cm square bore
TUBE_WALL_HALF = 0.0015  # 3 mm walls
TUBE_OUTER_HALF = TUBE_INNER_HALF + 2 * TUBE_WALL_HALF
TUBE_FLOOR_HALF = 0.002
BALL_RADIUS = 0.005  # 1 cm ball
FLOOR_TOP = -TUBE_HALF_HEIGHT + 2 * TUBE_FLOOR_HALF  # in the tube frame


def _add_tube(worldbody: Any, name: str, rgba: tuple[float, ...], x: float) -> Any:
    tube = base.add_free_body(worldbody, name, (x, 0, TUBE_HALF_HEIGHT))
    # The walls stand on the floor plate, so only the plate touches the table (fewer contacts).
    offset = TUBE_INNER_HALF + TUBE_WALL_HALF
    wall_half_height = TUBE_HALF_HEIGHT - TUBE_FLOOR_HALF
    z = TUBE_FLOOR_HALF
    walls = (
        (f"{name}_wall_py", (0, offset, z), (TUBE_OUTER_HALF, TUBE_WALL_HALF, wall_half_height)),
        (f"{name}_wall_ny", (0, -offset, z), (TUBE_OUTER_HALF, TUBE_WALL_HALF, wall_half_height)),
        (f"{name}_wall_px", (offset, 0, z), (TUBE_WALL_HALF, TUBE_INNER_HALF, wall_half_height)),
        (f"{name}_wall_nx", (-offset, 0, z), (TUBE_WALL_HALF, TUBE_INNER_HALF, wall_half_height)),
    )
    for geom, pos, size in walls:
        base.add_object_geom(tube, geom, size, rgba, mass=0.01, pos=pos)
    floor_half = (TUBE_OUTER_HALF, TUBE_OUTER_HALF, TUBE_FLOOR_HALF)
    floor_pos = (0, 0, -TUBE_HALF_HEIGHT + TUBE_FLOOR_HALF)
    base.add_object_geom(tube, f"{name}_floor", floor_half, rgba, mass=0.01, pos=floor_pos)
    return tube


class PourTestTube(base.Task):
    """Stages: 1 right gripper on tube 1 and left gripper on tube 2; 2 both tubes off the table;
    3 the ball overlaps the pin that fills tube 2's bore (the ball is inside tube 2).

    Body origins: each tube's centre (5 cm above its bottom); the ball's centre. At reset tube 1
    (with the ball on its floor) is at x ~ U[0.05, 0.1], tube 2 at x ~ U[-0.1, -0.05], both
    y ~ U[-0.05, 0.05].
    """

    name = "PourTestTube"
    max_reward = 3
    episode_steps = 125
    objects = (
        base.ObjectSpec("ball"),
        base.ObjectSpec("tube1", footprint=(TUBE_OUTER_HALF, TUBE_OUTER_HALF)),
        base.ObjectSpec("tube2", footprint=(TUBE_OUTER_HALF, TUBE_OUTER_HALF)),
    )
    distractor_region = ((-0.15, 0.15), (-0.1, 0.1))
    description = "lift both test tubes and pour the ball from tube 1 into tube 2"
    stages = base.TwoHandedStages(
        left="tube2", right="tube1", done=("ball", "tube2_pin"), done_stage=3
    )

    def add_objects(self, worldbody: Any) -> None:
        _add_tube(worldbody, "tube1", (1, 1, 1, 0.5), 0.075)
        tube2 = _add_tube(worldbody, "tube2", (1, 1, 1, 0.5), -0.075)
        pin_half_height = (2 * TUBE_HALF_HEIGHT - 2 * TUBE_FLOOR_HALF) / 2 - 0.001
        base.add_pin(
            tube2,
            "tube2_pin",
            (TUBE_INNER_HALF - 0.0005, TUBE_INNER_HALF - 0.0005, pin_half_height),
            pos=(0, 0, FLOOR_TOP + pin_half_height),
        )
        ball = base.add_free_body(worldbody, "ball", (0.075, 0, 2 * TUBE_FLOOR_HALF + BALL_RADIUS))
        ball_rgba = (1, 0, 0, 1)
        base.add_object_geom(ball, "ball", (BALL_RADIUS,), ball_rgba, mass=0.005, type="sphere")

    def sample_layout(self, rng: np.random.Generator) -> dict[str, base.Pose]:
        tube1 = base.uniform_position(rng, (0.05, 0.1), (-0.05, 0.05), TUBE_HALF_HEIGHT)
        tube2 = base.uniform_position(rng, (-0.1, -0.05), (-0.05, 0.05), TUBE_HALF_HEIGHT)
        ball = tube1.copy()
        ball[2] = 2 * TUBE_FLOOR_HALF + BALL_RADIUS
        return base.upright(ball=ball, tube1=tube1, tube2=tube2)

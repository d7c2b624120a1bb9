"""HookPackage: both arms lift a package and hang it by its loop on a hook on a wall."""

from __future__ import annotations

import math
from typing import Any

import numpy as np

import fovit_robot.sim.tasks.base as base
from fovit_robot.sim.mjcf import sub

HOOK_RADIUS = 0.006
HOOK_LENGTH = 0.2
HOOK_TILT = 1.3  # rad about +x: the rod points towards -y (the robots) and 15 deg upwards
HOOK_Y = 0.3
WALL_Y = 0.31  # front face of the wall the hook is mounted on
PACKAGE_HALF = (0.05, 0.015, 0.05)  # 10 x 3 x 10 cm
LOOP_OPENING = 0.02  # 2 x 2 cm loop on top, opening facing +-y
LOOP_BAR = 0.003  # half thickness of the loop's bars
LOOP_HALF_DEPTH = 0.004
HOOK_PIN_HALF_LENGTH = 0.03  # sensor along the first 6 cm of the rod


def _rod_axis() -> np.ndarray:
    return np.array([0.0, -math.sin(HOOK_TILT), math.cos(HOOK_TILT)])


class HookPackage(base.Task):
    """Stages: 1 both grippers touch the package; 2 both hold it off the table; 3 the hook touches
    the package in the air; 4 the package's loop pin overlaps the hook's base pin (it hangs).

    The hook is a fixed mocap body (it never moves during an episode); its origin is the rod's base
    at the wall, placed at x ~ U[-0.1, 0.1], y = 0.3, z ~ U[0.2, 0.3]. The package body's origin is
    the centre of its 10x3x10 cm box; at reset x ~ U[-0.1, 0.1], y ~ U[0, 0.15].
    """

    name = "HookPackage"
    max_reward = 4
    episode_steps = 100
    objects = (
        base.ObjectSpec("package", footprint=PACKAGE_HALF[:2]),
        base.ObjectSpec("hook", mocap=True),
    )
    distractor_region = ((-0.15, 0.15), (-0.05, 0.2))
    description = "lift the package with both arms and hang its loop on the hook"
    stages = base.TwoHandedStages(
        left="package",
        right="package",
        target=("package", "hook"),
        done=("package_pin", "hook_pin"),
    )

    def add_objects(self, worldbody: Any) -> None:
        wall_rgba = (0.4, 0.4, 0.4, 1)
        wall_pos = (0, WALL_Y + 0.01, 0.3)
        base.add_object_geom(worldbody, "hook_wall", (0.4, 0.01, 0.3), wall_rgba, pos=wall_pos)
        hook = sub(worldbody, "body", name="hook", mocap=True, pos=(0, HOOK_Y, 0.25))
        mount_half = (WALL_Y - HOOK_Y) / 2
        mount_rgba = (0.35, 0.35, 0.35, 1)
        base.add_object_geom(
            hook, "hook_mount", (0.02, mount_half, 0.02), mount_rgba, pos=(0, mount_half, 0)
        )
        axis = _rod_axis()
        quat = (math.cos(HOOK_TILT / 2), math.sin(HOOK_TILT / 2), 0, 0)
        sub(
            hook,
            "geom",
            name="hook_rod",
            class_="object",
            type="cylinder",
            pos=tuple(axis * HOOK_LENGTH / 2),
            quat=quat,
            size=(HOOK_RADIUS, HOOK_LENGTH / 2),
            rgba=(0, 0, 1, 1),
        )
        base.add_pin(
            hook,
            "hook_pin",
            (2 * HOOK_RADIUS, HOOK_PIN_HALF_LENGTH),
            type="cylinder",
            pos=tuple(axis * HOOK_PIN_HALF_LENGTH),
            quat=quat,
        )

        package = base.add_free_body(worldbody, "package", (0, 0.07, PACKAGE_HALF[2]))
        base.add_object_geom(package, "package", PACKAGE_HALF, (1, 0, 0, 1), mass=0.2)
        top = PACKAGE_HALF[2]
        post_half_height = (LOOP_OPENING + 2 * LOOP_BAR) / 2
        post_x = LOOP_OPENING / 2 + LOOP_BAR
        loop_rgba = (1, 0, 0, 1)
        for name, x in (("package_loop_left", -post_x), ("package_loop_right", post_x)):
            post_half = (LOOP_BAR, LOOP_HALF_DEPTH, post_half_height)
            post_pos = (x, 0, top + post_half_height)
            base.add_object_geom(package, name, post_half, loop_rgba, mass=0.005, pos=post_pos)
        base.add_object_geom(
            package,
            "package_loop_top",
            (post_x + LOOP_BAR, LOOP_HALF_DEPTH, LOOP_BAR),
            loop_rgba,
            mass=0.005,
            pos=(0, 0, top + LOOP_OPENING + LOOP_BAR),
        )
        base.add_pin(
            package,
            "package_pin",
            (LOOP_OPENING / 2 - 0.002, LOOP_HALF_DEPTH, LOOP_OPENING / 2 - 0.002),
            pos=(0, 0, top + LOOP_OPENING / 2),
        )

    def sample_layout(self, rng: np.random.Generator) -> dict[str, base.Pose]:
        hook = np.array([rng.uniform(-0.1, 0.1), HOOK_Y, rng.uniform(0.2, 0.3)])
        package = base.uniform_position(rng, (-0.1, 0.1), (0.0, 0.15), PACKAGE_HALF[2])
        return base.upright(package=package, hook=hook)

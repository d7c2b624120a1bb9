"""SlotInsertion: both arms lift a long stick and lower it into a slot between two blocks."""

from __future__ import annotations

from typing import Any

import numpy as np

import fovit_robot.sim.tasks.base as base

BLOCK_HALF = (0.1, 0.015, 0.02)  # two 20 x 3 x 4 cm blocks
SLOT_HALF_WIDTH = 0.017  # 3.4 cm slot between them
STICK_HALF = (0.17, 0.013, 0.02)  # 34 x 2.6 x 4 cm, long axis x
# Sensor pins: the slot's fills the slot from 1 mm to 1 cm above its floor (the table); the stick's
# is a 6 mm slab on its underside. They overlap once the stick's bottom is < 1 cm above the floor.
SLOT_PIN_HALF = (0.09, 0.012, 0.0045)
SLOT_PIN_Z = 0.0055
STICK_PIN_HALF = (0.1, 0.01, 0.003)


class SlotInsertion(base.Task):
    """Stages: 1 both grippers touch the stick; 2 both hold it off the table; 3 the stick touches
    the slot blocks in the air; 4 the stick's pin overlaps the slot's pin (inserted to < 1 cm above
    the slot floor).

    Body origins: the stick's centre, and the centre of the slot (between the blocks, at block
    mid-height). At reset the slot is at x ~ U[-0.05, 0.05], y ~ U[0.1, 0.15]; the stick at
    x ~ U[-0.08, 0.08], y ~ U[-0.1, 0].
    """

    name = "SlotInsertion"
    max_reward = 4
    episode_steps = 100
    objects = (
        base.ObjectSpec("stick", footprint=STICK_HALF[:2]),
        base.ObjectSpec("slot", footprint=(BLOCK_HALF[0], SLOT_HALF_WIDTH + 2 * BLOCK_HALF[1])),
    )
    distractor_region = ((-0.2, 0.2), (-0.2, 0.05))
    description = "lift the stick with both arms and insert it into the slot"
    stages = base.TwoHandedStages(
        left="stick", right="stick", target=("stick", "slot"), done=("stick_pin", "slot_pin")
    )

    def add_objects(self, worldbody: Any) -> None:
        stick = base.add_free_body(worldbody, "stick", (0, -0.05, STICK_HALF[2]))
        base.add_object_geom(stick, "stick", STICK_HALF, (0.4, 0.8, 0.4, 1), mass=0.1)
        base.add_pin(
            stick, "stick_pin", STICK_PIN_HALF, pos=(0, 0, -STICK_HALF[2] + STICK_PIN_HALF[2])
        )

        slot = base.add_free_body(worldbody, "slot", (0, 0.12, BLOCK_HALF[2]))
        offset = SLOT_HALF_WIDTH + BLOCK_HALF[1]
        for name, y in (("slot_block_near", -offset), ("slot_block_far", offset)):
            rgba = (0.8, 0.4, 0.4, 1)
            base.add_object_geom(slot, name, BLOCK_HALF, rgba, mass=0.3, pos=(0, y, 0))
        base.add_pin(slot, "slot_pin", SLOT_PIN_HALF, pos=(0, 0, SLOT_PIN_Z - BLOCK_HALF[2]))

    def sample_layout(self, rng: np.random.Generator) -> dict[str, base.Pose]:
        slot = base.uniform_position(rng, (-0.05, 0.05), (0.1, 0.15), BLOCK_HALF[2])
        stick = base.uniform_position(rng, (-0.08, 0.08), (-0.1, 0.0), STICK_HALF[2])
        return base.upright(stick=stick, slot=slot)

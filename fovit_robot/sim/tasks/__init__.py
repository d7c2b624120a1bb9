"""The six AV-ALOHA tasks, one module each; ``TASKS`` maps task names to their classes."""

from __future__ import annotations

from fovit_robot.sim.tasks.base import ContactQuery, ObjectSpec, Task
from fovit_robot.sim.tasks.cube_transfer import CubeTransfer
from fovit_robot.sim.tasks.hook_package import HookPackage
from fovit_robot.sim.tasks.peg_insertion import PegInsertion
from fovit_robot.sim.tasks.pour_test_tube import PourTestTube
from fovit_robot.sim.tasks.slot_insertion import SlotInsertion
from fovit_robot.sim.tasks.thread_needle import ThreadNeedle

TASKS: dict[str, type[Task]] = {
    cls.name: cls
    for cls in (CubeTransfer, PegInsertion, SlotInsertion, HookPackage, PourTestTube, ThreadNeedle)
}

__all__ = [
    "TASKS",
    "ContactQuery",
    "CubeTransfer",
    "HookPackage",
    "ObjectSpec",
    "PegInsertion",
    "PourTestTube",
    "SlotInsertion",
    "Task",
    "ThreadNeedle",
]

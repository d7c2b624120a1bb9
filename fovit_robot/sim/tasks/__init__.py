"""The six AV-ALOHA tasks, one module each; ``TASKS`` registers their classes by task name
(``TASKS.get("CubeTransfer")``; an unknown name's error lists the known ones)."""

from __future__ import annotations

from fovit.registry import Registry
from fovit_robot.sim.tasks.base import ContactQuery, ObjectSpec, Task
from fovit_robot.sim.tasks.cube_transfer import CubeTransfer
from fovit_robot.sim.tasks.hook_package import HookPackage
from fovit_robot.sim.tasks.peg_insertion import PegInsertion
from fovit_robot.sim.tasks.pour_test_tube import PourTestTube
from fovit_robot.sim.tasks.slot_insertion import SlotInsertion
from fovit_robot.sim.tasks.thread_needle import ThreadNeedle

TASKS: Registry[type[Task]] = Registry("task", value_type=type)
for _cls in (CubeTransfer, PegInsertion, SlotInsertion, HookPackage, PourTestTube, ThreadNeedle):
    TASKS.register(_cls.name, _cls)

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

"""The three arms as MJCF, each from a table of links: two ViperX 300s arms with slide-finger
grippers and the active-vision arm with the stereo head. Part of the workcell builder
(``fovit_robot.sim.workcell``); names come from ``fovit_robot.sim.layout``.
"""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET
from collections.abc import Sequence
from dataclasses import dataclass, replace
from typing import Any

from fovit_robot.sim.layout import (
    ARM_BASES,
    ARM_JOINT_SUFFIXES,
    AV_BASE,
    AV_CAMERA_SITE,
    AV_JOINT_SUFFIXES,
    BASE_BODIES,
    EYE_BASELINE,
    EYE_FOVY,
    EYE_MOUNT_PITCH,
    FINGER_CLOSED,
    FINGER_JOINTS,
    FINGER_OPEN,
    FINGER_TRAVEL,
    GRIP_SITES,
    GRIPPER_ACTUATORS,
)
from fovit_robot.sim.mjcf import sub

__all__ = ["ARM_JOINT_RANGES", "AV_JOINT_RANGES", "add_av_arm", "add_viperx"]

_JOINT_RGBA = (0.18, 0.18, 0.18, 1.0)  # the joint housings, a shade lighter than the black arm


# --------------------------------------------------------------------------------------------------
# The arms, one table row per moving link.
@dataclass(frozen=True)
class _Drive:
    """A hinge's dynamics and its position servo: gain (N m / rad), damping, armature, force limit.

    Arm links are gravity compensated (body gravcomp) so position targets are tracked without
    steady-state droop.
    """

    kp: float
    damping: float
    armature: float
    force: float


@dataclass(frozen=True)
class _Link:
    """One moving body of an arm and the hinge joint that moves it.

    Attributes:
        name: body name after the arm's prefix, e.g. ``"shoulder_link"`` -> ``left_shoulder_link``.
        offset: position of the body (and its joint) in the parent body's frame (m).
        axis: the hinge axis in the body frame.
        range: the joint range (rad); also the actuator's control range.
        drive: the joint's dynamics and servo.
        geoms: MJCF attributes of each geom, in writing order (a ``name`` gets the arm's prefix).
    """

    name: str
    offset: tuple[float, float, float]
    axis: tuple[int, int, int]
    range: tuple[float, float]
    drive: _Drive
    geoms: tuple[dict[str, Any], ...]


def _arm_geom(geom_type: str, **attrs: Any) -> dict[str, Any]:
    """A collision geom of a left / right arm (class ``arm``)."""
    return {"class_": "arm", "type": geom_type, **attrs}


def _look_geom(geom_type: str, **attrs: Any) -> dict[str, Any]:
    """A geom that only gives the robot its look (class ``visual``)."""
    return {"class_": "visual", "type": geom_type, **attrs}


_X, _Y, _Z = (1, 0, 0), (0, 1, 0), (0, 0, 1)
_BIG_DRIVE = _Drive(800.0, 25.0, 0.1, 60.0)
_SMALL_DRIVE = _Drive(150.0, 3.0, 0.02, 10.0)

#: The ViperX 300s chain from the base to the gripper link (joints ``ARM_JOINT_SUFFIXES``).
_VIPERX_LINKS = (
    _Link(
        "shoulder_link",
        (0, 0, 0.079),
        _Z,
        (-math.pi, math.pi),
        _BIG_DRIVE,
        (_arm_geom("cylinder", pos=(0, 0, 0.022), size=(0.04, 0.022), mass=0.8, rgba=_JOINT_RGBA),),
    ),
    _Link(
        "upper_arm_link",
        (0, 0, 0.04805),
        _Y,
        (-1.5, 1.257),
        _BIG_DRIVE,
        (_arm_geom("capsule", fromto=(0, 0, 0, 0.05955, 0, 0.3), size=0.025, mass=0.8),),
    ),
    _Link(
        "upper_forearm_link",
        (0.05955, 0, 0.3),
        _Y,
        (-1.763, 1.606),
        _Drive(600.0, 15.0, 0.08, 40.0),
        (
            _arm_geom("capsule", fromto=(0, 0, 0, 0.2, 0, 0), size=0.022, mass=0.5),
            _look_geom("box", pos=(0.1, 0, 0), size=(0.085, 0.027, 0.024)),  # forearm beam
        ),
    ),
    _Link(
        "lower_forearm_link",
        (0.2, 0, 0),
        _X,
        (-1.57, 1.57),
        _Drive(200.0, 4.0, 0.03, 15.0),
        (
            _arm_geom(
                "capsule", fromto=(0.01, 0, 0, 0.1, 0, 0), size=0.02, mass=0.3, rgba=_JOINT_RGBA
            ),
            _look_geom("box", pos=(0.075, 0, 0), size=(0.025, 0.024, 0.021)),  # wrist-angle servo
        ),
    ),
    _Link(
        "wrist_link",
        (0.1, 0, 0),
        _Y,
        (-1.87, 2.23),
        _Drive(300.0, 6.0, 0.03, 15.0),
        (
            _arm_geom("capsule", fromto=(0, 0, 0, 0.04, 0, 0), size=0.02, mass=0.2),
            _look_geom("box", pos=(0.026, 0, 0), size=(0.026, 0.024, 0.021)),  # wrist-rotate servo
        ),
    ),
    _Link(
        "gripper_link",
        (0.069744, 0, 0),
        _X,
        (-math.pi, math.pi),
        _SMALL_DRIVE,
        (
            {
                "name": "palm",
                **_arm_geom("box", pos=(0.0475, 0, 0), size=(0.0275, 0.056, 0.018), mass=0.3),
            },
            _arm_geom(
                "cylinder",
                pos=(0.0, 0, 0),
                euler=(0, math.pi / 2, 0),
                size=(0.022, 0.02),
                mass=0.05,
                rgba=_JOINT_RGBA,
            ),
        ),
    ),
)


def _on_av_arm(link: _Link, **changes: Any) -> _Link:
    """A ViperX link as the AV arm carries it: its collision geoms in the purely visual ``av``
    class and colour, without the parts that only give the ViperX its look."""
    geoms = tuple(
        {**{k: v for k, v in geom.items() if k != "rgba"}, "class_": "av"}
        for geom in link.geoms
        if geom["class_"] == "arm"
    )
    return replace(link, geoms=geoms, **changes)


def _av_geom(geom_type: str, **attrs: Any) -> dict[str, Any]:
    return {"class_": "av", "type": geom_type, **attrs}


#: The AV arm: a ViperX up to the forearm, whose forearm rolls all the way round, then a three-joint
#: wrist carrying the stereo head (joints ``AV_JOINT_SUFFIXES``; the ranges of the first five are
#: the ViperX's, the roll excepted).
_AV_LINKS = (
    *(_on_av_arm(link) for link in _VIPERX_LINKS[:3]),
    _on_av_arm(_VIPERX_LINKS[3], range=(-math.pi, math.pi)),
    replace(
        _VIPERX_LINKS[4],
        name="wrist_1_link",
        geoms=(_av_geom("capsule", fromto=(0, 0, 0, 0.05, 0, 0), size=0.018, mass=0.15),),
    ),
    _Link(
        "wrist_2_link",
        (0.05, 0, 0),
        _Z,
        (-math.pi / 2, math.pi / 2),
        _SMALL_DRIVE,
        (_av_geom("capsule", fromto=(0, 0, 0, 0.04, 0, 0), size=0.016, mass=0.1),),
    ),
    _Link(
        "wrist_3_link",
        (0.04, 0, 0),
        _X,
        (-math.pi, math.pi),
        _SMALL_DRIVE,
        (_av_geom("capsule", fromto=(0, 0, 0, 0.02, 0, 0.05), size=0.01, mass=0.05),),
    ),
)
ARM_JOINT_RANGES = tuple(link.range for link in _VIPERX_LINKS)
AV_JOINT_RANGES = tuple(link.range for link in _AV_LINKS)

_WRIST_CAMERA_POS = (0.07, 0.0, 0.04)  # on the gripper link
_WRIST_CAMERA_PITCH = 0.6
_GRIPPER_KP = 1000.0  # N/m on the finger travel
_GRIPPER_KV = 8.0
_GRIPPER_FORCE = 40.0


def _add_chain(
    base: ET.Element, prefix: str, links: Sequence[_Link], joints: Sequence[str]
) -> ET.Element:
    """Nest one body per link under ``base``, each with its hinge ``<prefix>_<joint>`` and geoms.

    Returns:
        The last link's body.
    """
    body = base
    for link, joint in zip(links, joints, strict=True):
        body = sub(body, "body", name=f"{prefix}_{link.name}", pos=link.offset, gravcomp=1)
        sub(
            body,
            "joint",
            name=f"{prefix}_{joint}",
            type="hinge",
            axis=link.axis,
            range=link.range,
            damping=link.drive.damping,
            armature=link.drive.armature,
        )
        for geom in link.geoms:
            if "name" in geom:
                geom = {**geom, "name": f"{prefix}_{geom['name']}"}
            sub(body, "geom", **geom)
    return body


def _add_servos(
    actuator: ET.Element, prefix: str, links: Sequence[_Link], joints: Sequence[str]
) -> None:
    """One position actuator per joint, named like the joint, over the joint's range."""
    for link, joint in zip(links, joints, strict=True):
        name = f"{prefix}_{joint}"
        force = link.drive.force
        sub(
            actuator,
            "position",
            name=name,
            joint=name,
            kp=link.drive.kp,
            ctrlrange=link.range,
            forcerange=(-force, force),
        )


def add_viperx(
    worldbody: ET.Element, equality: ET.Element, actuator: ET.Element, side: str
) -> None:
    """Add the ``"left"`` or ``"right"`` ViperX: its chain, gripper and wrist camera under
    ``worldbody``, the finger coupling to ``equality``, its seven servos to ``actuator``."""
    pos, yaw = ARM_BASES[side]
    base = sub(worldbody, "body", name=BASE_BODIES[side], pos=pos, euler=(0, 0, yaw))
    sub(base, "geom", class_="arm", type="box", pos=(0, 0, 0.02), size=(0.06, 0.06, 0.04))
    _visual(base, type="cylinder", pos=(0, 0, 0.025), size=(0.072, 0.035))  # round housing
    grip = _add_chain(base, side, _VIPERX_LINKS, ARM_JOINT_SUFFIXES)
    sub(grip, "site", name=GRIP_SITES[side], pos=(0.105, 0, 0), size=(0.005,))
    sub(
        grip,
        "camera",
        name=f"{side}_wrist",
        pos=_WRIST_CAMERA_POS,
        xyaxes=_pitched_camera_axes(_WRIST_CAMERA_PITCH),
        fovy=75,
    )
    _add_gripper_look(grip, side)

    left_finger, right_finger = FINGER_JOINTS[side]
    for finger, sign in ((left_finger, 1), (right_finger, -1)):
        body = sub(grip, "body", name=f"{finger}_link", gravcomp=1)
        sub(
            body,
            "joint",
            name=finger,
            type="slide",
            axis=(0, sign, 0),
            range=(0, FINGER_TRAVEL),
            damping=2.0,
            armature=0.01,
        )
        sub(
            body,
            "geom",
            name=f"{finger}_pad",
            class_="pad",
            type="box",
            pos=(0.1025, sign * 0.006, 0),
            size=(0.0275, 0.006, 0.012),
            mass=0.03,
        )
        sub(
            body,
            "geom",
            class_="arm",
            type="box",
            pos=(0.08, sign * 0.012, 0),
            size=(0.006, 0.008, 0.014),
            mass=0.01,
        )
        _add_finger_look(body, finger, sign)
    sub(
        equality,
        "joint",
        joint1=right_finger,
        joint2=left_finger,
        polycoef=(0, 1, 0, 0, 0),
        solref=(0.005, 1),
    )

    _add_servos(actuator, side, _VIPERX_LINKS, ARM_JOINT_SUFFIXES)
    # Normalised position servo: force = K * (closed + g * (open - closed) - q) - kv * qdot.
    span = FINGER_OPEN - FINGER_CLOSED
    sub(
        actuator,
        "general",
        name=GRIPPER_ACTUATORS[side],
        joint=left_finger,
        gaintype="fixed",
        biastype="affine",
        gainprm=(_GRIPPER_KP * span,),
        biasprm=(_GRIPPER_KP * FINGER_CLOSED, -_GRIPPER_KP, -_GRIPPER_KV),
        ctrlrange=(0, 1),
        forcerange=(-_GRIPPER_FORCE, _GRIPPER_FORCE),
    )


def add_av_arm(worldbody: ET.Element, actuator: ET.Element) -> None:
    """Add the active-vision arm with the stereo head under ``worldbody``, its servos to
    ``actuator``."""
    pos, yaw = AV_BASE
    base = sub(worldbody, "body", name=BASE_BODIES["av"], pos=pos, euler=(0, 0, yaw))
    sub(base, "geom", class_="av", type="box", pos=(0, 0, 0.02), size=(0.06, 0.06, 0.04))
    last = _add_chain(base, "av", _AV_LINKS, AV_JOINT_SUFFIXES)
    # Stereo head: the eyes look along the head body's +x, which is pitched down from the last link.
    head = sub(
        last, "body", name="av_camera", pos=(0.0221, 0, 0.0679), euler=(0, EYE_MOUNT_PITCH, 0)
    )
    sub(
        head,
        "geom",
        class_="av",
        type="box",
        pos=(-0.016, 0, 0),
        size=(0.015, 0.06, 0.014),
        mass=0.15,
        rgba=(0.12, 0.12, 0.13, 1),
    )
    sub(head, "site", name=AV_CAMERA_SITE, size=(0.004,))
    half = EYE_BASELINE / 2
    for name, y in (("left_eye", half), ("right_eye", -half)):
        sub(head, "camera", name=name, pos=(0, y, 0), xyaxes=(0, -1, 0, 0, 0, 1), fovy=EYE_FOVY)
    _add_servos(actuator, "av", _AV_LINKS, AV_JOINT_SUFFIXES)


# --------------------------------------------------------------------------------------------------
# Parts that only give the ViperX its look, and the wrist camera's mount
def _pitched_camera_axes(pitch: float) -> tuple[float, ...]:
    """xyaxes of a camera looking along a link's +x pitched down by ``pitch`` (link y = left)."""
    return (0, -1, 0, math.sin(pitch), 0, math.cos(pitch))


def _visual(parent: ET.Element, **attrs: Any) -> ET.Element:
    """A geom of the ``visual`` class: seen in renders, no collisions, no mass."""
    return sub(parent, "geom", class_="visual", **attrs)


def _add_gripper_look(grip: ET.Element, side: str) -> None:
    """ViperX-like details on a gripper link (x approach, y closing, z the back of the palm).

    The palm box is the gripper's housing; on its front run the two rods of the 12 cm finger
    rail, and above it sits the wrist camera (a RealSense D405-sized box behind the lens of the
    ``<side>_wrist`` camera).
    """
    for name, z in (("top", 0.012), ("bottom", -0.012)):
        _visual(
            grip,
            name=f"{side}_rail_{name}",
            type="box",
            pos=(0.0755, 0, z),
            size=(0.0025, 0.06, 0.003),
            rgba=_JOINT_RGBA,
        )
    pitch = _WRIST_CAMERA_PITCH
    lens = _WRIST_CAMERA_POS
    half_depth = 0.0115
    centre = (lens[0] - half_depth * math.cos(pitch), 0, lens[2] + half_depth * math.sin(pitch))
    _visual(
        grip,
        name=f"{side}_wrist_camera",
        type="box",
        pos=centre,
        euler=(0, pitch, 0),
        size=(half_depth, 0.021, 0.021),
    )


def _add_finger_look(finger: ET.Element, name: str, sign: int) -> None:
    """A triangular ViperX-like finger plate around the finger's pad (finger body frame).

    The plate stands in the finger's outer half (it never reaches between the fingers): a base
    5.6 cm tall at the rail and two struts from its ends to the pad's tip, around the pad (the
    collision geom), leaving the real finger's triangular cut-outs.
    """
    y = sign * 0.008
    _visual(finger, name=f"{name}_plate", type="box", pos=(0.081, y, 0), size=(0.006, 0.004, 0.03))
    for strut, side in (("upper", 1), ("lower", -1)):
        start, end = (0.081, side * 0.025), (0.128, side * 0.008)
        dx, dz = end[0] - start[0], end[1] - start[1]
        _visual(
            finger,
            name=f"{name}_{strut}_strut",
            type="box",
            pos=((start[0] + end[0]) / 2, y, (start[1] + end[1]) / 2),
            euler=(0, math.atan2(-dz, dx), 0),
            size=(math.hypot(dx, dz) / 2, 0.004, 0.006),
        )

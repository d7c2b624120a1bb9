"""The AV-ALOHA workcell, generated as MJCF in code from primitive geoms (no meshes).

Table top at z = 0, two 6-DoF ViperX-300s-like arms ("left", "right") with parallel slide-finger
grippers, and a 7-DoF active-vision arm ("av") carrying a stereo camera (``left_eye``,
``right_eye``, 6 cm baseline, fovy 95 deg). Base poses, link offsets, joint ranges and home poses
are the ones in REFERENCE.md section 6; the AV arm's wrist offsets and the camera mount are chosen
here so that at its home pose the left eye has the upstream simulator's pose: position
(-0.030, -0.205, 0.477) m, looking along +y pitched 22.9 deg below the horizontal (the eyes look
along the last link, ``EYE_MOUNT_PITCH`` = 0).

The look follows the upstream AV-ALOHA simulator (``WORKCELL_VERSION`` 2): a 1.21 x 0.76 m
wood-grain table top (a numpy-generated texture, ``fovit_robot.sim.textures``) with a black
aluminium frame, in front of a dark blue gradient sky box (MuJoCo's builtin gradient), black arms
whose grippers have a 12 cm rail, triangular fingers and a wrist camera, and the upstream object
colours. Every shape is a primitive geom; parts that only give the robot its look are in the
``visual`` class: no collisions, no mass, so they do not change the physics.

Names the rest of fovit_robot relies on (joint / actuator / site / camera / body names) are module
constants below. The MJCF is plain XML text (``build_mjcf``) so it can be compiled by MuJoCo,
inspected, or handed to ``pytorch_kinematics.build_chain_from_mjcf(xml, body="left_base_link")``.

Collision classes (``contype`` / ``conaffinity``):

* table, task objects, distractors, hook and walls: 1 / 1 (collide with everything physical);
* left and right arm links, palms and finger pads: 2 / 1 (hit the table and objects, never each
  other or themselves);
* the AV arm and its camera housing, the frame and every ``visual`` geom: 0 / 0 (purely visual,
  massless where they sit on a moving body);
* sensor "pin" geoms: 0 / 0, geom group 4 (hidden in renders), density 0: they exert no force and
  add no mass; tasks test them for overlap geometrically with ``mujoco.mj_geomDistance``.
"""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET
from typing import TYPE_CHECKING, Any

from fovit_robot.sim.textures import TABLE_TEXTURE

if TYPE_CHECKING:
    from fovit_robot.sim.tasks.base import Task

#: Version of the workcell's look and geometry, stored in every recorded dataset's metadata
#: (``fovit_robot.data``; datasets without it were recorded with version 1).
#:
#: 1: grey table on black, eyes pitched 45.8 deg down at home, thin light-grey finger pads.
#: 2: the upstream look: eyes 22.9 deg down at home, the upstream's 1.21 x 0.76 m table with a
#:    wood-grain top, blue gradient sky box, aluminium frame, ViperX-like grippers and wrists
#:    (visual parts only: the robot's collision geoms, and so the grasps, are those of version 1),
#:    upstream object colours.
WORKCELL_VERSION = 2

# --------------------------------------------------------------------------------------------------
# Timing
PHYSICS_DT = 0.002  # s per mj_step
CONTROL_DT = 0.04  # s per control tick (20 physics steps)
TICK_PHYSICS_STEPS = round(CONTROL_DT / PHYSICS_DT)

# --------------------------------------------------------------------------------------------------
# Robot layout (REFERENCE.md section 6): base position (m) and yaw (rad)
ARM_BASES: dict[str, tuple[tuple[float, float, float], float]] = {
    "left": ((-0.469, 0.032, 0.02), 0.0),
    "right": ((0.469, 0.032, 0.02), math.pi),
}
AV_BASE: tuple[tuple[float, float, float], float] = ((0.0, -0.513, 0.02), math.pi / 2)

ARM_JOINT_SUFFIXES = ("waist", "shoulder", "elbow", "forearm_roll", "wrist_angle", "wrist_rotate")
AV_JOINT_SUFFIXES = ("waist", "shoulder", "elbow", "forearm_roll", "wrist_1", "wrist_2", "wrist_3")
ARM_JOINT_RANGES = (
    (-math.pi, math.pi),
    (-1.5, 1.257),
    (-1.763, 1.606),
    (-1.57, 1.57),
    (-1.87, 2.23),
    (-math.pi, math.pi),
)
# Not in REFERENCE: the AV arm reuses the ViperX ranges for its first five joints.
AV_JOINT_RANGES = (
    (-math.pi, math.pi),
    (-1.5, 1.257),
    (-1.763, 1.606),
    (-math.pi, math.pi),
    (-1.87, 2.23),
    (-math.pi / 2, math.pi / 2),
    (-math.pi, math.pi),
)
ARM_HOME = (0.0, -0.082, 1.06, 0.0, -0.953, 0.0)
GRIPPER_HOME = 1.0  # open
AV_HOME = (0.0, -0.6, 0.5, 0.0, 0.5, 0.0, 0.0)

# Gripper: two slide fingers 0..0.041 m, coupled by an equality constraint; the actuator target is
# normalised: 0 -> FINGER_CLOSED, 1 -> FINGER_OPEN (metres of travel of each finger).
FINGER_TRAVEL = 0.041
FINGER_CLOSED = 0.002
FINGER_OPEN = 0.037

LEFT_ARM_JOINTS = tuple(f"left_{s}" for s in ARM_JOINT_SUFFIXES)
RIGHT_ARM_JOINTS = tuple(f"right_{s}" for s in ARM_JOINT_SUFFIXES)
AV_JOINTS = tuple(f"av_{s}" for s in AV_JOINT_SUFFIXES)
FINGER_JOINTS = {
    "left": ("left_left_finger", "left_right_finger"),
    "right": ("right_left_finger", "right_right_finger"),
}
GRIPPER_ACTUATORS = {"left": "left_gripper", "right": "right_gripper"}
#: The 21 actuators in action order: [left arm 6, left gripper, right arm 6, right gripper, AV 7].
ACTUATOR_NAMES = (
    *LEFT_ARM_JOINTS,
    "left_gripper",
    *RIGHT_ARM_JOINTS,
    "right_gripper",
    *AV_JOINTS,
)
ACTION_DIM = len(ACTUATOR_NAMES)
#: Where each part of the robot lives in an action / ``agent_pos`` vector.
ACTION_SLICES = {
    "left_arm": slice(0, 6),
    "left_gripper": slice(6, 7),
    "right_arm": slice(7, 13),
    "right_gripper": slice(13, 14),
    "av": slice(14, 21),
}
HOME_ACTION = (*ARM_HOME, GRIPPER_HOME, *ARM_HOME, GRIPPER_HOME, *AV_HOME)

#: Site midway between the finger pads of each gripper (the point to bring to a grasp target).
GRIP_SITES = {"left": "left_grip_site", "right": "right_grip_site"}
#: Bodies whose geoms count as "the gripper" for contact stages (palm and both fingers).
GRIPPER_BODIES = {
    side: (f"{side}_gripper_link", f"{side}_left_finger_link", f"{side}_right_finger_link")
    for side in ("left", "right")
}
BASE_BODIES = {"left": "left_base_link", "right": "right_base_link", "av": "av_base_link"}
#: Site midway between the two eyes on the AV arm's last link.
AV_CAMERA_SITE = "av_camera_center"
EYE_FOVY = 95.0
EYE_BASELINE = 0.06
#: Downward pitch (rad) of the stereo camera relative to the AV arm's last link. With ``AV_HOME``
#: the last link already points 22.9 deg below the horizontal, the upstream eye pitch.
EYE_MOUNT_PITCH = 0.0
CAMERA_NAMES = ("left_eye", "right_eye", "overhead", "left_wrist", "right_wrist", "worms_eye")

TABLE_GEOM = "table"
#: Half sizes (m) of the table top, whose upper face is z = 0: the upstream 1.21 x 0.76 m table.
TABLE_HALF = (0.605, 0.38, 0.02)
MAIN_LIGHT = "main_light"

# Colours: the arms are the upstream's black, the sky box its blue-to-black gradient.
_ARM_RGBA = (0.15, 0.15, 0.15, 1.0)
_JOINT_RGBA = (0.18, 0.18, 0.18, 1.0)
_PAD_RGBA = (0.11, 0.11, 0.11, 1.0)
_FRAME_RGBA = (0.13, 0.13, 0.14, 1.0)
_AV_RGBA = _ARM_RGBA
_SKY_TOP_RGB = (0.3, 0.5, 0.7)
_SKY_BOTTOM_RGB = (0.0, 0.0, 0.0)


# --------------------------------------------------------------------------------------------------
# A tiny MJCF builder over ElementTree.
def _fmt(value: Any) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        text = f"{value:.6g}"
        return "0" if text == "-0" else text
    if isinstance(value, (tuple, list)):
        return " ".join(_fmt(v) for v in value)
    return str(value)


def sub(parent: ET.Element, tag: str, **attrs: Any) -> ET.Element:
    """Append an MJCF element; keyword ``class_`` becomes ``class``, ``None`` values are dropped."""
    element = ET.SubElement(parent, tag)
    for key, value in attrs.items():
        if value is not None:
            element.set(key.rstrip("_"), _fmt(value))
    return element


# --------------------------------------------------------------------------------------------------
def build_mjcf(
    task: Task,
    image_size: tuple[int, int] = (240, 320),
    shadow_size: int = 2048,
    antialias: bool = False,
) -> str:
    """Build the complete MJCF of the workcell with ``task``'s objects and the three distractors.

    Args:
        task: the task whose objects are added (``task.add_objects``).
        image_size: (H, W) of the largest image that will be rendered (sets the offscreen buffer).
        shadow_size: shadow map size, used only when shadows are switched on at render time.
        antialias: 4x multisampling for offscreen rendering.

    Returns:
        The MJCF document as a string.
    """
    height, width = image_size
    root = ET.Element("mujoco", model=f"av_aloha_{task.name}")
    sub(root, "compiler", angle="radian", autolimits=True)
    sub(
        root,
        "option",
        timestep=PHYSICS_DT,
        integrator="implicitfast",
        cone="elliptic",
        impratio=10,
    )
    visual = sub(root, "visual")
    sub(visual, "global", offwidth=max(640, width), offheight=max(480, height))
    # offsamples: multisample anti-aliasing; costs ~3x render time on CPU (Mesa llvmpipe), so off
    # by default and switched on by the env's ``antialias`` option. Coarser tessellation than
    # MuJoCo's defaults (round geoms 28 x 16 facets, box faces 4 x 4 quads) saves a third of the
    # CPU time per 240 x 320 frame here and looks the same (box quads only shape spot lights).
    sub(
        visual,
        "quality",
        shadowsize=shadow_size,
        offsamples=4 if antialias else 0,
        numslices=16,
        numstacks=8,
        numquads=2,
    )
    sub(visual, "headlight", ambient=(0.3, 0.3, 0.3), diffuse=(0.6, 0.6, 0.6), specular=(0, 0, 0))
    sub(visual, "map", znear=0.01, zfar=20)
    sub(root, "statistic", center=(0, 0, 0.2), extent=1.0)

    _add_assets(root)
    _add_defaults(root)
    worldbody = sub(root, "worldbody")
    sub(
        worldbody,
        "light",
        name=MAIN_LIGHT,
        type="directional",
        pos=(0, 1, 1.5),
        dir=(0, 0, -1),
        diffuse=(0.7, 0.7, 0.7),
        ambient=(0, 0, 0),
        specular=(0.3, 0.3, 0.3),
        castshadow=True,
    )
    sub(
        worldbody,
        "geom",
        name=TABLE_GEOM,
        class_="object",
        type="box",
        pos=(0, 0, -TABLE_HALF[2]),
        size=TABLE_HALF,
        material=TABLE_TEXTURE.name,
    )
    _add_frame(worldbody)
    _add_fixed_cameras(worldbody)
    equality = ET.Element("equality")
    actuator = ET.Element("actuator")
    for side in ("left", "right"):
        _add_viperx(worldbody, equality, actuator, side)
    _add_av_arm(worldbody, actuator)
    task.add_objects(worldbody)
    from fovit_robot.sim.distractors import add_distractors  # local: avoids an import cycle

    add_distractors(worldbody)
    root.append(equality)
    root.append(actuator)
    ET.indent(root)
    return ET.tostring(root, encoding="unicode")


def _add_assets(root: ET.Element) -> None:
    asset = sub(root, "asset")
    # The sky box: MuJoCo's builtin gradient, light blue at the zenith to black at the nadir (the
    # dark blue backdrop behind the table). Height = 6 x width: the six faces of the cube map.
    sub(
        asset,
        "texture",
        name="sky",
        type="skybox",
        builtin="gradient",
        rgb1=_SKY_TOP_RGB,
        rgb2=_SKY_BOTTOM_RGB,
        width=128,
        height=768,
    )
    # The wood grain: declared flat here, painted by fovit_robot.sim.textures.paint_textures.
    wood = TABLE_TEXTURE
    sub(
        asset,
        "texture",
        name=wood.name,
        type="2d",
        builtin="flat",
        width=wood.width,
        height=wood.height,
        rgb1=wood.base_rgb,
    )
    sub(asset, "material", name=wood.name, texture=wood.name, specular=0.15, shininess=0.2)


def _add_frame(worldbody: ET.Element) -> None:
    """Black 2 x 2 cm aluminium extrusions: along the table's back and sides, and the two beams
    (on two rails from the table's front edge) that the AV arm's base stands on."""
    half = 0.01
    x_edge, y_edge = TABLE_HALF[0], TABLE_HALF[1]
    av_y = AV_BASE[0][1]
    beams = (
        ("frame_back", (0, y_edge - half, half), (x_edge, half, half)),
        ("frame_left", (-x_edge + half, -half, half), (half, y_edge - half, half)),
        ("frame_right", (x_edge - half, -half, half), (half, y_edge - half, half)),
        ("frame_front", (0, -y_edge - half, -half), (x_edge, half, half)),
        ("frame_av_near", (0, av_y + 0.095, half), (0.42, half, half)),
        ("frame_av_far", (0, av_y - 0.087, half), (0.42, half, half)),
    )
    for name, pos, size in beams:
        sub(worldbody, "geom", name=name, class_="frame", type="box", pos=pos, size=size)
    rail_start, rail_end = av_y - 0.13, -y_edge - 2 * half
    for name, x in (("frame_av_left", -0.43), ("frame_av_right", 0.43)):
        sub(
            worldbody,
            "geom",
            name=name,
            class_="frame",
            type="box",
            pos=(x, (rail_start + rail_end) / 2, -half),
            size=(half, (rail_end - rail_start) / 2, half),
        )


def _add_defaults(root: ET.Element) -> None:
    default = sub(root, "default")
    sub(default, "geom", solref=(0.01, 1), solimp=(0.95, 0.99, 0.001), friction=(1, 0.005, 0.0001))
    sub(default, "site", group=5, rgba=(1, 0, 0, 0.5))
    arm = sub(default, "default", class_="arm")
    sub(arm, "geom", contype=2, conaffinity=1, group=1, rgba=_ARM_RGBA)
    pad = sub(default, "default", class_="pad")
    sub(
        pad,
        "geom",
        contype=2,
        conaffinity=1,
        group=1,
        condim=4,
        friction=(1.5, 0.02, 0.001),
        rgba=_PAD_RGBA,
    )
    # Parts that only give the robot its look: no collisions, no mass.
    visual = sub(default, "default", class_="visual")
    sub(visual, "geom", contype=0, conaffinity=0, group=1, density=0, rgba=_ARM_RGBA)
    frame = sub(default, "default", class_="frame")
    sub(frame, "geom", contype=0, conaffinity=0, group=1, rgba=_FRAME_RGBA)
    av = sub(default, "default", class_="av")
    sub(av, "geom", contype=0, conaffinity=0, group=1, rgba=_AV_RGBA)
    obj = sub(default, "default", class_="object")
    sub(obj, "geom", contype=1, conaffinity=1, group=0, condim=4)
    sensor = sub(default, "default", class_="sensor")
    sub(sensor, "geom", contype=0, conaffinity=0, group=4, density=0, rgba=(0.1, 1, 0.2, 0.35))


def _add_fixed_cameras(worldbody: ET.Element) -> None:
    sub(
        worldbody, "camera", name="overhead", pos=(0, 0.05, 1.1), xyaxes=(1, 0, 0, 0, 1, 0), fovy=60
    )
    tilt = 0.14  # worm's-eye camera looks slightly up
    sub(
        worldbody,
        "camera",
        name="worms_eye",
        pos=(0, -0.42, 0.06),
        xyaxes=(1, 0, 0, 0, -math.sin(tilt), math.cos(tilt)),
        fovy=58,
    )


def _pitched_camera_axes(pitch: float) -> tuple[float, ...]:
    """xyaxes of a camera looking along a link's +x pitched down by ``pitch`` (link y = left)."""
    return (0, -1, 0, math.sin(pitch), 0, math.cos(pitch))


def _hinge(body: ET.Element, name: str, axis: tuple[int, int, int], rng, damping, armature) -> None:
    sub(
        body,
        "joint",
        name=name,
        type="hinge",
        axis=axis,
        range=rng,
        damping=damping,
        armature=armature,
    )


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


# Joint dynamics: (kp, damping, armature, force limit) per ViperX joint. Arm links are gravity
# compensated (body gravcomp) so position targets are tracked without steady-state droop.
_ARM_DRIVE = (
    (800.0, 25.0, 0.1, 60.0),
    (800.0, 25.0, 0.1, 60.0),
    (600.0, 15.0, 0.08, 40.0),
    (200.0, 4.0, 0.03, 15.0),
    (300.0, 6.0, 0.03, 15.0),
    (150.0, 3.0, 0.02, 10.0),
)
_AV_DRIVE = (*_ARM_DRIVE[:5], (150.0, 3.0, 0.02, 10.0), (150.0, 3.0, 0.02, 10.0))
_WRIST_CAMERA_POS = (0.07, 0.0, 0.04)  # on the gripper link
_WRIST_CAMERA_PITCH = 0.6
_GRIPPER_KP = 1000.0  # N/m on the finger travel
_GRIPPER_KV = 8.0
_GRIPPER_FORCE = 40.0


def _add_viperx(
    worldbody: ET.Element, equality: ET.Element, actuator: ET.Element, side: str
) -> None:
    pos, yaw = ARM_BASES[side]
    names = [f"{side}_{s}" for s in ARM_JOINT_SUFFIXES]
    axes = ((0, 0, 1), (0, 1, 0), (0, 1, 0), (1, 0, 0), (0, 1, 0), (1, 0, 0))
    base = sub(worldbody, "body", name=f"{side}_base_link", pos=pos, euler=(0, 0, yaw))
    sub(base, "geom", class_="arm", type="box", pos=(0, 0, 0.02), size=(0.06, 0.06, 0.04))
    _visual(base, type="cylinder", pos=(0, 0, 0.025), size=(0.072, 0.035))  # round housing

    link = sub(base, "body", name=f"{side}_shoulder_link", pos=(0, 0, 0.079), gravcomp=1)
    _hinge(link, names[0], axes[0], ARM_JOINT_RANGES[0], *_ARM_DRIVE[0][1:3])
    sub(
        link,
        "geom",
        class_="arm",
        type="cylinder",
        pos=(0, 0, 0.022),
        size=(0.04, 0.022),
        mass=0.8,
        rgba=_JOINT_RGBA,
    )

    link = sub(link, "body", name=f"{side}_upper_arm_link", pos=(0, 0, 0.04805), gravcomp=1)
    _hinge(link, names[1], axes[1], ARM_JOINT_RANGES[1], *_ARM_DRIVE[1][1:3])
    sub(
        link,
        "geom",
        class_="arm",
        type="capsule",
        fromto=(0, 0, 0, 0.05955, 0, 0.3),
        size=0.025,
        mass=0.8,
    )

    link = sub(link, "body", name=f"{side}_upper_forearm_link", pos=(0.05955, 0, 0.3), gravcomp=1)
    _hinge(link, names[2], axes[2], ARM_JOINT_RANGES[2], *_ARM_DRIVE[2][1:3])
    sub(
        link,
        "geom",
        class_="arm",
        type="capsule",
        fromto=(0, 0, 0, 0.2, 0, 0),
        size=0.022,
        mass=0.5,
    )
    _visual(link, type="box", pos=(0.1, 0, 0), size=(0.085, 0.027, 0.024))  # forearm beam

    link = sub(link, "body", name=f"{side}_lower_forearm_link", pos=(0.2, 0, 0), gravcomp=1)
    _hinge(link, names[3], axes[3], ARM_JOINT_RANGES[3], *_ARM_DRIVE[3][1:3])
    sub(
        link,
        "geom",
        class_="arm",
        type="capsule",
        fromto=(0.01, 0, 0, 0.1, 0, 0),
        size=0.02,
        mass=0.3,
        rgba=_JOINT_RGBA,
    )
    _visual(link, type="box", pos=(0.075, 0, 0), size=(0.025, 0.024, 0.021))  # wrist-angle servo

    link = sub(link, "body", name=f"{side}_wrist_link", pos=(0.1, 0, 0), gravcomp=1)
    _hinge(link, names[4], axes[4], ARM_JOINT_RANGES[4], *_ARM_DRIVE[4][1:3])
    sub(
        link,
        "geom",
        class_="arm",
        type="capsule",
        fromto=(0, 0, 0, 0.04, 0, 0),
        size=0.02,
        mass=0.2,
    )
    _visual(link, type="box", pos=(0.026, 0, 0), size=(0.026, 0.024, 0.021))  # wrist-rotate servo

    grip = sub(link, "body", name=f"{side}_gripper_link", pos=(0.069744, 0, 0), gravcomp=1)
    _hinge(grip, names[5], axes[5], ARM_JOINT_RANGES[5], *_ARM_DRIVE[5][1:3])
    sub(
        grip,
        "geom",
        name=f"{side}_palm",
        class_="arm",
        type="box",
        pos=(0.0475, 0, 0),
        size=(0.0275, 0.056, 0.018),
        mass=0.3,
    )
    sub(
        grip,
        "geom",
        class_="arm",
        type="cylinder",
        pos=(0.0, 0, 0),
        euler=(0, math.pi / 2, 0),
        size=(0.022, 0.02),
        mass=0.05,
        rgba=_JOINT_RGBA,
    )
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

    for name, (kp, _damping, _armature, force) in zip(names, _ARM_DRIVE, strict=True):
        rng = ARM_JOINT_RANGES[names.index(name)]
        sub(
            actuator,
            "position",
            name=name,
            joint=name,
            kp=kp,
            ctrlrange=rng,
            forcerange=(-force, force),
        )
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


def _add_av_arm(worldbody: ET.Element, actuator: ET.Element) -> None:
    pos, yaw = AV_BASE
    axes = ((0, 0, 1), (0, 1, 0), (0, 1, 0), (1, 0, 0), (0, 1, 0), (0, 0, 1), (1, 0, 0))
    offsets = (
        (0, 0, 0.079),
        (0, 0, 0.04805),
        (0.05955, 0, 0.3),
        (0.2, 0, 0),
        (0.1, 0, 0),
        (0.05, 0, 0),
        (0.04, 0, 0),
    )
    link_names = (
        "shoulder_link",
        "upper_arm_link",
        "upper_forearm_link",
        "lower_forearm_link",
        "wrist_1_link",
        "wrist_2_link",
        "wrist_3_link",
    )
    link_geoms = (
        dict(type="cylinder", pos=(0, 0, 0.022), size=(0.04, 0.022), mass=0.8),
        dict(type="capsule", fromto=(0, 0, 0, 0.05955, 0, 0.3), size=0.025, mass=0.8),
        dict(type="capsule", fromto=(0, 0, 0, 0.2, 0, 0), size=0.022, mass=0.5),
        dict(type="capsule", fromto=(0.01, 0, 0, 0.1, 0, 0), size=0.02, mass=0.3),
        dict(type="capsule", fromto=(0, 0, 0, 0.05, 0, 0), size=0.018, mass=0.15),
        dict(type="capsule", fromto=(0, 0, 0, 0.04, 0, 0), size=0.016, mass=0.1),
        dict(type="capsule", fromto=(0, 0, 0, 0.02, 0, 0.05), size=0.01, mass=0.05),
    )
    body = sub(worldbody, "body", name=BASE_BODIES["av"], pos=pos, euler=(0, 0, yaw))
    sub(body, "geom", class_="av", type="box", pos=(0, 0, 0.02), size=(0.06, 0.06, 0.04))
    for i, suffix in enumerate(AV_JOINT_SUFFIXES):
        body = sub(body, "body", name=f"av_{link_names[i]}", pos=offsets[i], gravcomp=1)
        _hinge(body, f"av_{suffix}", axes[i], AV_JOINT_RANGES[i], *_AV_DRIVE[i][1:3])
        sub(body, "geom", class_="av", **link_geoms[i])
    # Stereo head: the eyes look along the head body's +x, which is pitched down from the last link.
    head = sub(
        body, "body", name="av_camera", pos=(0.0221, 0, 0.0679), euler=(0, EYE_MOUNT_PITCH, 0)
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
    for i, suffix in enumerate(AV_JOINT_SUFFIXES):
        kp, _damping, _armature, force = _AV_DRIVE[i]
        sub(
            actuator,
            "position",
            name=f"av_{suffix}",
            joint=f"av_{suffix}",
            kp=kp,
            ctrlrange=AV_JOINT_RANGES[i],
            forcerange=(-force, force),
        )

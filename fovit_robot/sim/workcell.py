"""The AV-ALOHA workcell, generated as MJCF in code from primitive geoms (no meshes).

Table top at z = 0, two 6-DoF ViperX-300s-like arms ("left", "right") with parallel slide-finger
grippers, and a 7-DoF active-vision arm ("av") carrying a stereo camera (``left_eye``,
``right_eye``, 6 cm baseline, fovy 95 deg). Base poses, link offsets, joint ranges and home poses
follow the upstream AV-ALOHA simulator (``docs/workcell.md``); the AV arm's wrist offsets and the
camera mount are chosen here so that at its home pose the left eye has the upstream simulator's
pose: position (-0.030, -0.205, 0.477) m, looking along +y pitched 22.9 deg below the horizontal
(the eyes look along the last link, ``EYE_MOUNT_PITCH`` = 0).

The look follows the upstream AV-ALOHA simulator (``WORKCELL_VERSION`` 2): a 1.21 x 0.76 m
wood-grain table top (a numpy-generated texture, ``fovit_robot.sim.textures``) with a black
aluminium frame, in front of a dark blue gradient sky box (MuJoCo's builtin gradient), black arms
whose grippers have a 12 cm rail, triangular fingers and a wrist camera, and the upstream object
colours. Every shape is a primitive geom; parts that only give the robot its look are in the
``visual`` class: no collisions, no mass, so they do not change the physics.

The names the rest of fovit_robot relies on (joint / actuator / site / camera / body names) live
in ``fovit_robot.sim.layout``; the XML writer is ``fovit_robot.sim.mjcf``; this module assembles
the document from the room (``fovit_robot.sim.scene``), the arms (``fovit_robot.sim.arms``, each
from a table of links: body, offset, joint axis, range, drive, geoms), the task's objects and the
distractors. The MJCF is plain XML text (``build_mjcf``) so it can be compiled by MuJoCo,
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

import xml.etree.ElementTree as ET
from typing import TYPE_CHECKING

from fovit_robot.sim.arms import add_av_arm, add_viperx
from fovit_robot.sim.distractors import add_distractors
from fovit_robot.sim.layout import PHYSICS_DT
from fovit_robot.sim.mjcf import sub, to_xml
from fovit_robot.sim.scene import add_assets, add_defaults, add_room

if TYPE_CHECKING:
    from fovit_robot.sim.tasks.base import Task

__all__ = ["build_mjcf"]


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

    add_assets(root)
    add_defaults(root)
    worldbody = sub(root, "worldbody")
    add_room(worldbody)
    equality = ET.Element("equality")
    actuator = ET.Element("actuator")
    for side in ("left", "right"):
        add_viperx(worldbody, equality, actuator, side)
    add_av_arm(worldbody, actuator)
    task.add_objects(worldbody)
    add_distractors(worldbody)
    root.append(equality)
    root.append(actuator)
    return to_xml(root)

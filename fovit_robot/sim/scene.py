"""The room around the robot: assets (sky box, wood texture), default classes, light, table, frame,
fixed cameras. Part of the workcell builder (``fovit_robot.sim.workcell``), whose docstring
describes the look and the collision classes.
"""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET

from fovit_robot.sim.layout import AV_BASE, MAIN_LIGHT, TABLE_GEOM, TABLE_HALF
from fovit_robot.sim.mjcf import sub
from fovit_robot.sim.textures import TABLE_TEXTURE

__all__ = ["add_assets", "add_defaults", "add_room"]

# Colours: the arms are the upstream's black, the sky box its blue-to-black gradient.
_ARM_RGBA = (0.15, 0.15, 0.15, 1.0)
_PAD_RGBA = (0.11, 0.11, 0.11, 1.0)
_FRAME_RGBA = (0.13, 0.13, 0.14, 1.0)
_AV_RGBA = _ARM_RGBA
_SKY_TOP_RGB = (0.3, 0.5, 0.7)
_SKY_BOTTOM_RGB = (0.0, 0.0, 0.0)


def add_room(worldbody: ET.Element) -> None:
    """The main light, the table, its frame and the fixed cameras (overhead, worm's eye)."""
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


def add_assets(root: ET.Element) -> None:
    """The ``<asset>`` section: the sky box and the table's wood texture and material."""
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


def add_defaults(root: ET.Element) -> None:
    """The ``<default>`` section: contact parameters and the geom classes (see the collision
    classes in ``fovit_robot.sim.workcell``)."""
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

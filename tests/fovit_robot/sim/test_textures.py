"""Workcell look (version 2): procedural textures, massless visual parts, renders fixed by seed."""

from __future__ import annotations

import xml.etree.ElementTree as ET

import numpy as np
import pytest

import fovit_robot
from fovit_robot.sim import workcell
from fovit_robot.sim.tasks import TASKS
from fovit_robot.sim.textures import TABLE_TEXTURE, paint_textures, wood_grain

pytestmark = pytest.mark.sim
mujoco = pytest.importorskip("mujoco")


def test_wood_grain_is_tan_runs_along_x_and_is_fixed_by_its_seed() -> None:
    wood = wood_grain(128, 256, seed=3)
    assert wood.shape == (128, 256, 3) and wood.dtype == np.uint8
    np.testing.assert_array_equal(wood, wood_grain(128, 256, seed=3))
    assert not np.array_equal(wood, wood_grain(128, 256, seed=4))
    r, g, b = wood.reshape(-1, 3).mean(0)
    assert r > g > b and r > 120  # light brown
    assert wood.reshape(-1, 3).std(0).min() > 3  # a grain, not a flat colour
    luminance = wood.astype(float).mean(-1)
    along_x = np.abs(np.diff(luminance, axis=1)).mean()
    across = np.abs(np.diff(luminance, axis=0)).mean()
    assert along_x < 0.5 * across  # streaks run along the boards (image x)
    with pytest.raises(ValueError, match="must be >= 1"):
        wood_grain(0, 8)


def test_the_env_paints_the_table_and_checks_the_model() -> None:
    env = fovit_robot.make("CubeTransfer", cameras=())
    texture = mujoco.mj_name2id(env.model, mujoco.mjtObj.mjOBJ_TEXTURE, TABLE_TEXTURE.name)
    start = env.model.tex_adr[texture]
    painted = env.model.tex_data[start : start + TABLE_TEXTURE.pixels().size]
    np.testing.assert_array_equal(painted, TABLE_TEXTURE.pixels().reshape(-1))
    bare = mujoco.MjModel.from_xml_string("<mujoco/>")
    with pytest.raises(ValueError, match="no texture named 'table_wood'"):
        paint_textures(mujoco, bare)


def test_visual_parts_do_not_change_the_physics() -> None:
    """Dropping every ``visual`` geom leaves masses, inertias and collision geoms unchanged."""
    xml = workcell.build_mjcf(TASKS.get("HookPackage")())
    root = ET.fromstring(xml)
    visuals = 0
    for parent in root.iter():
        for geom in list(parent):
            if geom.tag == "geom" and geom.get("class") in ("visual", "frame"):
                parent.remove(geom)
                visuals += 1
    assert visuals > 20
    full = mujoco.MjModel.from_xml_string(xml)
    stripped = mujoco.MjModel.from_xml_string(ET.tostring(root, encoding="unicode"))
    np.testing.assert_array_equal(full.body_mass, stripped.body_mass)
    np.testing.assert_allclose(full.body_inertia, stripped.body_inertia, rtol=1e-12, atol=0)
    np.testing.assert_allclose(full.body_ipos, stripped.body_ipos, rtol=1e-12, atol=1e-15)
    collides = (full.geom_contype != 0) | (full.geom_conaffinity != 0)
    assert collides.sum() == ((stripped.geom_contype != 0) | (stripped.geom_conaffinity != 0)).sum()


def test_two_envs_render_identical_frames_for_the_same_seed() -> None:
    options = {"distractors": True, "lighting": "random"}
    cameras = ("left_eye", "overhead")
    first = fovit_robot.make("PegInsertion", cameras=cameras, image_size=(60, 80))
    second = fovit_robot.make("PegInsertion", cameras=cameras, image_size=(60, 80))
    a, _ = first.reset(seed=7, options=options)
    b, _ = second.reset(seed=7, options=options)
    for camera in cameras:
        np.testing.assert_array_equal(a["pixels"][camera], b["pixels"][camera])
    start = a["pixels"]["left_eye"]
    action = first.home_action() + 0.05
    a, *_ = first.step(action)
    b, *_ = second.step(action)
    for camera in cameras:
        np.testing.assert_array_equal(a["pixels"][camera], b["pixels"][camera])
    c, _ = second.reset(seed=8, options=options)
    assert not np.array_equal(start, c["pixels"]["left_eye"])
    first.close()
    second.close()

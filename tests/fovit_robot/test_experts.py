"""Scripted experts: API, camera projection, human-like gaze, one full CubeTransfer episode."""

from __future__ import annotations

import numpy as np
import pytest

mujoco = pytest.importorskip("mujoco")
pytest.importorskip("pytorch_kinematics")

import fovit_robot  # noqa: E402
from fovit_robot import experts  # noqa: E402
from fovit_robot.experts.gaze import GazeParams, HumanGaze, eye_camera, project  # noqa: E402


def _segmentation(env, camera: str, hide_robot: bool = False) -> np.ndarray:
    """(H, W) geom id seen at each pixel of ``camera`` (-1 for none).

    ``hide_robot`` leaves out geom group 1 (arms, grippers, head), so that objects held in or
    approached by a gripper are not occluded by its fingers.
    """
    height, width = env.image_size
    renderer = getattr(env, "_test_seg_renderer", None)
    if renderer is None:
        renderer = mujoco.Renderer(env.model, height=height, width=width)
        renderer.enable_segmentation_rendering()
        env._test_seg_renderer = renderer
    option = mujoco.MjvOption()
    option.geomgroup[1] = not hide_robot
    renderer.update_scene(env.data, camera=camera, scene_option=option)
    seg = renderer.render()
    return np.where(seg[..., 1] == int(mujoco.mjtObj.mjOBJ_GEOM), seg[..., 0], -1)


def _pixel(gaze: np.ndarray, height: int, width: int) -> tuple[int, int]:
    u = int(np.clip((gaze[0] + 1) / 2 * width, 0, width - 1))
    v = int(np.clip((gaze[1] + 1) / 2 * height, 0, height - 1))
    return v, u


def test_get_resolves_task_names():
    assert set(experts.list_experts()) == set(fovit_robot.list_tasks())
    assert type(experts.get("cube_transfer")) is type(experts.get("CubeTransfer"))
    with pytest.raises(ValueError, match="known tasks: CubeTransfer"):
        experts.get("juggling")


def test_projection_and_fk_cameras_match_the_renderer():
    env = fovit_robot.make("CubeTransfer", cameras=("left_eye", "right_eye"))
    observation, info = env.reset(seed=3)
    cube_geom = mujoco.mj_name2id(env.model, mujoco.mjtObj.mjOBJ_GEOM, "cube")
    cube = env.object_pose("cube")[0]
    expert = experts.get("CubeTransfer")
    head_pos, head_rot = expert.av.forward(observation["agent_pos"][14:21])
    for eye in ("left_eye", "right_eye"):
        camera = info["cameras"][eye]
        from_fk = eye_camera(head_pos[0].numpy(), head_rot[0].numpy(), eye, env.image_size)
        np.testing.assert_allclose(from_fk["position"], camera["position"], atol=1e-6)
        np.testing.assert_allclose(from_fk["rotation"], camera["rotation"], atol=1e-6)
        assert from_fk["f"] == pytest.approx(camera["f"])
        gaze = project(cube, camera)
        assert np.all(np.abs(gaze) < 1)
        v, u = _pixel(gaze, *env.image_size)
        assert _segmentation(env, eye)[v, u] == cube_geom
    # the two eyes see the cube with a horizontal disparity only
    left, right = (project(cube, info["cameras"][e]) for e in ("left_eye", "right_eye"))
    assert left[0] > right[0] and abs(left[1] - right[1]) < 1e-6
    assert np.all(np.isnan(project(cube + [0, -2.0, 0.5], info["cameras"]["left_eye"])))
    env.close()


def test_human_gaze_fixations_saccades_and_jitter():
    camera = {
        "position": np.zeros(3),
        "rotation": np.array([[1.0, 0, 0], [0, 0, -1], [0, 1, 0]]),  # looks along +y, z up
        "f": 110.0,
        "width": 320,
        "height": 240,
    }
    params = GazeParams(fixation=(0.2, 0.4), saccade=0.05, offset=0.015, tremor=0.004)
    model = HumanGaze(params)
    model.reset(np.random.default_rng(0))
    assert 0.3 <= model.lead <= 0.5
    dt = 0.005
    a, b = np.array([0.0, 1.0, 0.0]), np.array([0.2, 1.0, 0.1])
    samples, offsets = [], []
    for step in range(int(4.0 / dt)):
        t = step * dt
        key, point = ("a", a) if t < 2.0 else ("b", b)
        samples.append(model.update(t, key, point, {"eye": camera})["eye"])
        offsets.append(model.offset.copy())
    samples, offsets = np.array(samples), np.array(offsets)
    # fixations: the offset changes every 200-400 ms
    changes = np.flatnonzero(np.any(np.diff(offsets, axis=0) != 0, axis=1)) + 1
    switch = int(2.0 / dt)
    assert switch in changes  # a new target starts a new fixation at once
    ends = changes[1:]
    durations = (np.diff(changes) * dt)[ends != switch]  # (the fixation cut short by the switch)
    assert len(durations) >= 8
    assert durations.min() >= 0.2 - 1e-9 and durations.max() <= 0.4 + dt
    # jitter: sample-to-sample noise inside a fixation ~ tremor, fixation offsets ~ offset
    steady = np.ones(len(samples) - 1, dtype=bool)
    steady[changes - 1] = False
    steady[int(2.0 / dt) - 1 : int(2.1 / dt)] = False
    jitter = np.diff(samples, axis=0)[steady].std(axis=0) / np.sqrt(2)
    assert np.all((jitter > 0.5 * params.tremor) & (jitter < 2 * params.tremor))
    target_a = project(a, camera)
    spread = np.abs(samples[: int(2.0 / dt)] - target_a).max()
    assert 0.005 < spread < 0.1
    # saccade: mid-way 25 ms after the switch, on the new target once it is over
    target_b = project(b, camera)
    middle = samples[switch + 5]
    assert np.linalg.norm(middle - target_a) > 0.2 * np.linalg.norm(target_b - target_a)
    assert np.linalg.norm(middle - target_b) > 0.2 * np.linalg.norm(target_b - target_a)
    assert np.abs(samples[switch + 12] - target_b).max() < 0.1


def test_cube_transfer_expert_succeeds_with_gaze_on_the_target():
    env = fovit_robot.make("CubeTransfer", cameras=())  # the expert computes the eye cameras
    # Fixation offsets and tremor off, so every steady sample must hit the 3 cm cube exactly
    # (their size is checked in the HumanGaze test); lead, fixations and saccades stay on.
    expert = experts.get("CubeTransfer", gaze=GazeParams(offset=0.0, tremor=0.0))
    cube_geom = mujoco.mj_name2id(env.model, mujoco.mjtObj.mjOBJ_GEOM, "cube")
    height, width = env.image_size
    looks, phases, hits = [], [], []

    def check(observation, info, action, gaze, gaze_right):
        assert action.shape == (21,) and np.all(np.isfinite(action))
        assert np.all(action >= env.action_space.low - 1e-9)
        assert np.all(action <= env.action_space.high + 1e-9)
        assert gaze.shape == (2,) and np.all(np.abs(gaze) <= 1)
        assert gaze_right.shape == (2,) and gaze_right[0] < gaze[0]  # the eyes converge
        steady = len(looks) > 0 and looks[-1] == expert.look
        looks.append(expert.look)
        phases.append(expert.phase)
        if expert.look == "cube" and steady:
            seg = _segmentation(env, "left_eye", hide_robot=True)
            v, u = _pixel(gaze, height, width)
            hits.append(
                bool(np.any(seg[max(0, v - 1) : v + 2, max(0, u - 1) : u + 2] == cube_geom))
            )

    result = experts.run_episode(env, expert, seed=11, on_step=check)
    assert result.success and result.max_stage == 4
    assert result.steps <= env.max_episode_steps
    assert len(hits) >= 10 and all(hits), hits
    # the eyes lead the hand: they move to the hand-over point 0.3-0.5 s before the carry starts
    lead_steps = phases.index("carry") - looks.index("handover")
    assert 0.3 - expert.dt <= lead_steps * expert.dt <= 0.5 + expert.dt
    env.close()


@pytest.mark.parametrize(
    "task", ["PegInsertion", "SlotInsertion", "HookPackage", "PourTestTube", "ThreadNeedle"]
)
def test_every_expert_plans_and_acts(task):
    env = fovit_robot.make(task, cameras=(), distractors=True)
    expert = experts.get(task, fps=env.fps)
    observation, info = env.reset(seed=0)
    expert.reset(seed=0)
    for _ in range(3):
        action, gaze = expert.act(observation, info)
        assert action.shape == (21,) and np.all(np.isfinite(action))
        assert np.all(np.abs(gaze) <= 1)
        observation, _, _, _, info = env.step(action)
    assert expert.total_duration <= env.max_episode_steps * expert.dt
    assert expert.phase == expert.phases[0].name


def test_expert_is_deterministic_per_seed_and_checks_its_input():
    env = fovit_robot.make("CubeTransfer", cameras=())
    expert = experts.get("CubeTransfer")

    def rollout(seed):
        observation, info = env.reset(seed=seed)
        expert.reset(seed=seed)
        out = []
        for _ in range(6):
            action, gaze = expert.act(observation, info)
            out.append(np.concatenate([action, gaze, expert.gaze_right]))
            observation, _, _, _, info = env.step(action)
        return np.array(out)

    np.testing.assert_array_equal(rollout(4), rollout(4))
    assert not np.array_equal(rollout(4), rollout(5))
    observation, info = env.reset(seed=0)
    with pytest.raises(ValueError, match="environment_state"):
        expert.act({**observation, "environment_state": np.zeros(3)}, info)

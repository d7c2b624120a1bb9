"""fovit_robot.sim: every task builds, resets by seed, steps and renders; the API and its errors."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest

import fovit_robot
from fovit_robot.sim import layout
from fovit_robot.sim.env import AlohaEnv

pytestmark = pytest.mark.sim

TASKS = fovit_robot.list_tasks()
SMALL = (48, 64)  # resolution does not matter for these checks


def _obs_equal(a: dict, b: dict) -> bool:
    same = all(np.array_equal(a[k], b[k]) for k in ("agent_pos", "environment_state"))
    if "pixels" in a:
        same &= all(np.array_equal(a["pixels"][c], b["pixels"][c]) for c in a["pixels"])
    return same


def test_import_does_not_import_mujoco() -> None:
    code = "import sys, fovit_robot; fovit_robot.list_tasks(); assert 'mujoco' not in sys.modules"
    subprocess.run([sys.executable, "-c", code], check=True)


def test_list_tasks() -> None:
    expected = "CubeTransfer PegInsertion SlotInsertion HookPackage PourTestTube ThreadNeedle"
    assert expected.split() == TASKS


@pytest.mark.parametrize("task", TASKS)
def test_task_builds_resets_by_seed_steps_and_renders(task: str) -> None:
    env = fovit_robot.make(task, image_size=SMALL)
    options = {"distractors": True, "lighting": "random"}
    first, info = env.reset(seed=3, options=options)
    state = env.get_state().physics
    assert env.observation_space.contains(first)
    assert first["pixels"]["left_eye"].shape == (*SMALL, 3)
    assert first["pixels"]["left_eye"].dtype == np.uint8
    assert first["pixels"]["left_eye"].std() > 5  # a real picture, not a blank frame
    assert info["stage"] == 0 and not info["is_success"]
    assert set(info["cameras"]) == {"left_eye"}

    env.action_space.seed(0)
    for _ in range(20):
        obs, reward, terminated, truncated, info = env.step(env.action_space.sample())
        assert env.observation_space.contains(obs)
        assert 0 <= reward <= env.task.max_reward
    assert env.data.warning[env._mj.mjtWarning.mjWARN_BADQACC].number == 0
    assert not _obs_equal(obs, first)

    again, _ = env.reset(seed=3, options=options)  # after stepping: bit-identical start
    assert _obs_equal(first, again)
    assert np.array_equal(env.get_state().physics, state)
    other, _ = env.reset(seed=4, options=options)
    assert not np.array_equal(other["environment_state"], first["environment_state"])
    assert not np.array_equal(other["pixels"]["left_eye"], first["pixels"]["left_eye"])
    env.close()


def test_layout_for_a_seed_does_not_depend_on_options() -> None:
    env = fovit_robot.make("PegInsertion", cameras=())
    plain, _ = env.reset(seed=11)
    cluttered, _ = env.reset(seed=11, options={"distractors": True, "lighting": "random"})
    assert np.array_equal(plain["environment_state"], cluttered["environment_state"])
    assert env.object_pose("distractor_box")[0][2] > 0  # on the table, not parked
    plain_again, _ = env.reset(seed=11)
    assert env.object_pose("distractor_box")[0][2] < 0  # parked again
    assert _obs_equal(plain, plain_again)


def test_observation_layout_and_home_pose() -> None:
    env = fovit_robot.make("PourTestTube", cameras=("left_eye", "overhead"), image_size=SMALL)
    obs, info = env.reset(seed=0)
    assert obs["agent_pos"].shape == (21,)
    np.testing.assert_allclose(obs["agent_pos"], env.home_action(), atol=1e-9)
    assert obs["environment_state"].shape == (21,)  # ball, tube1, tube2 poses
    np.testing.assert_allclose(obs["environment_state"][7:10], env.object_pose("tube1")[0])
    assert set(obs["pixels"]) == {"left_eye", "overhead"}
    assert layout.ACTUATOR_NAMES[6] == "left_gripper" and len(layout.ACTUATOR_NAMES) == 21
    # Holding the home action keeps the robot at home.
    for _ in range(5):
        obs, *_ = env.step(env.home_action())
    np.testing.assert_allclose(obs["agent_pos"], env.home_action(), atol=2e-3)


#: The upstream AV-ALOHA simulator's left eye at the AV arm's home pose: position (m) and
#: rotation (MuJoCo's cam_xmat, rows), i.e. looking along +y pitched 22.9 deg down.
UPSTREAM_LEFT_EYE_POSITION = (-0.030, -0.205, 0.477)
UPSTREAM_LEFT_EYE_ROTATION = ((1, 0, 0), (0, 0.389, -0.921), (0, 0.921, 0.389))


@pytest.mark.parametrize("task", ["CubeTransfer", "HookPackage"])
def test_left_eye_has_the_upstream_pose_at_home(task: str) -> None:
    env = fovit_robot.make(task, image_size=SMALL)
    _, info = env.reset(seed=0)
    cam = info["cameras"]["left_eye"]
    assert np.linalg.norm(cam["position"] - UPSTREAM_LEFT_EYE_POSITION) < 0.01
    relative = np.asarray(UPSTREAM_LEFT_EYE_ROTATION) @ cam["rotation"].T
    angle = np.degrees(np.arccos(np.clip((np.trace(relative) - 1) / 2, -1, 1)))
    assert angle < 2.0, angle
    look = -cam["rotation"][:, 2]  # MuJoCo cameras look along -z
    assert np.degrees(np.arcsin(-look[2])) == pytest.approx(22.9, abs=1.0)
    # The kinematic model the experts use gives the same head pose (no renderer involved).
    from fovit_robot.experts.gaze import eye_camera
    from fovit_robot.kinematics import av_kinematics

    head_position, head_rotation = av_kinematics().forward(env.home_action()[14:21])
    fk = eye_camera(head_position[0].numpy(), head_rotation[0].numpy(), "left_eye", SMALL)
    np.testing.assert_allclose(fk["position"], cam["position"], atol=1e-6)
    np.testing.assert_allclose(fk["rotation"], cam["rotation"], atol=1e-6)


def test_left_eye_projection_matches_the_render() -> None:
    """info's intrinsics project into the image: grippers, table and backdrop where expected."""
    env = fovit_robot.make("CubeTransfer", image_size=(120, 160))
    obs, info = env.reset(seed=5)
    cam = info["cameras"]["left_eye"]
    assert cam["fovy"] == pytest.approx(95.0)
    assert cam["f"] == pytest.approx(60 / np.tan(np.radians(47.5)))

    def project(point: np.ndarray) -> tuple[float, float]:
        x, y, z = cam["rotation"].T @ (point - cam["position"])
        return cam["cx"] + cam["f"] * x / -z, cam["cy"] - cam["f"] * y / -z

    # Both grippers, the table from in front of the grippers to its far edge, are in view.
    for side in ("left", "right"):
        u, v = project(env.site_pose(layout.GRIP_SITES[side])[0])
        assert 0 < u < 160 and 0 < v < 120
    for x in (-0.25, 0.25):
        for y in (0.0, layout.TABLE_HALF[1]):
            u, v = project(np.array([x, y, 0.0]))
            assert 0 < u < 160 and 0 < v < 120, (x, y)
    image = obs["pixels"]["left_eye"].astype(int)
    # The cube's projected centre is rendered red.
    u, v = project(env.object_pose("cube")[0])
    r, g, b = image[int(v), int(u)]
    assert r > 120 and g < 80 and b < 80
    # Above the table's far edge: the blue backdrop; just in front of it: the (brown) table top.
    _, far_edge = project(np.array([0.0, layout.TABLE_HALF[1], 0.0]))
    r, g, b = image[: int(far_edge) - 10].reshape(-1, 3).mean(0)
    assert b > g > r and b > 60
    r, g, b = image[int(far_edge) + 3, 70:90].mean(0)
    assert r > g > b and r > 100


def test_fps_sets_ticks_and_episode_limit() -> None:
    slow = fovit_robot.make("CubeTransfer", cameras=())
    fast = fovit_robot.make("CubeTransfer", cameras=(), fps=25)
    assert (slow.ticks_per_step, fast.ticks_per_step) == (3, 1)
    assert (slow.max_episode_steps, fast.max_episode_steps) == (50, 150)
    slow.reset(seed=0)
    for _ in range(49):
        *_, terminated, truncated, _ = slow.step(slow.home_action())
        assert not truncated
    *_, truncated, _ = slow.step(slow.home_action())
    assert truncated
    assert slow.data.time == pytest.approx(50 * 0.12)


def test_steps_interpolate_targets_linearly() -> None:
    """At 8.33 Hz a step is 3 ticks whose targets go linearly from the old to the new target."""
    env = fovit_robot.make("CubeTransfer", cameras=())
    env.reset(seed=0)
    target = env.home_action()
    target[0] += 0.3  # left waist
    ticks: list[float] = []

    class RecordingMujoco:
        def __init__(self, mujoco) -> None:
            self._mujoco = mujoco

        def __getattr__(self, name: str):
            return getattr(self._mujoco, name)

        def mj_step(self, model, data, nstep: int = 1) -> None:
            ticks.append(float(data.ctrl[0]))
            self._mujoco.mj_step(model, data, nstep=nstep)

    env._mj = RecordingMujoco(env._mj)
    env.step(target)
    np.testing.assert_allclose(ticks, [0.1, 0.2, 0.3], atol=1e-12)
    assert env.data.time == pytest.approx(0.12)


def test_get_and_set_state_round_trip() -> None:
    env = fovit_robot.make("ThreadNeedle", cameras=())
    env.reset(seed=2, options={"distractors": True, "lighting": "random"})
    action = env.home_action()
    action[7] -= 0.2
    env.step(action)
    saved = env.get_state()
    after = [env.step(action)[0] for _ in range(3)]
    env.reset(seed=9)
    env.set_state(saved)
    replay = [env.step(action)[0] for _ in range(3)]
    assert all(_obs_equal(a, b) for a, b in zip(after, replay, strict=True))


# Absolute joint targets and unbounded poses are the design; the checker's advice does not apply.
@pytest.mark.filterwarnings("ignore:.*(symmetric and normalized|infinity):UserWarning")
def test_gymnasium_ids_and_env_checker() -> None:
    import gymnasium
    from gymnasium.utils.env_checker import check_env

    env = gymnasium.make(fovit_robot.sim.gym_id("HookPackage"), cameras=(), distractors=True)
    assert isinstance(env.unwrapped, AlohaEnv) and env.unwrapped.task.name == "HookPackage"
    obs, _ = env.reset(seed=0)
    obs, *_ = env.step(env.unwrapped.home_action())
    assert obs["agent_pos"].shape == (21,)
    env.close()
    check_env(fovit_robot.make("CubeTransfer", image_size=SMALL).unwrapped, skip_render_check=True)


def test_render_mode_rgb_array() -> None:
    env = fovit_robot.make("SlotInsertion", image_size=SMALL, render_mode="rgb_array")
    obs, _ = env.reset(seed=0)
    assert np.array_equal(env.render(), obs["pixels"]["left_eye"])


# ----------------------------------------------------------------------------------- bad input
@pytest.fixture(scope="module")
def cube_env() -> AlohaEnv:
    return fovit_robot.make("CubeTransfer", cameras=())


@pytest.mark.parametrize(
    "action",
    [np.zeros(20), np.zeros((21, 1)), np.zeros(22), [0.0] * 14, "home"],
    ids=["short", "column", "long", "list14", "string"],
)
def test_wrong_action_shape_is_rejected(cube_env: AlohaEnv, action) -> None:
    cube_env.reset(seed=0)
    before = cube_env.get_state().physics
    with pytest.raises(ValueError, match=r"shape \(21,\)"):
        cube_env.step(action)
    assert np.array_equal(cube_env.get_state().physics, before)


@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
def test_non_finite_action_is_rejected_and_state_untouched(cube_env: AlohaEnv, bad: float) -> None:
    cube_env.reset(seed=0)
    cube_env.step(cube_env.home_action())
    before = cube_env.get_state()
    action = cube_env.home_action()
    action[13] = bad
    with pytest.raises(ValueError, match="right_gripper"):
        cube_env.step(action)
    after = cube_env.get_state()
    assert np.array_equal(after.physics, before.physics) and after.step_count == before.step_count


def test_out_of_range_targets_are_clipped(cube_env: AlohaEnv) -> None:
    cube_env.reset(seed=0)
    action = cube_env.home_action()
    action[6] = 7.0  # gripper beyond fully open
    cube_env.step(action)
    assert cube_env.data.ctrl[6] == 1.0


def test_unknown_task_lists_known_ones() -> None:
    with pytest.raises(ValueError, match="CubeTransfer.*ThreadNeedle"):
        fovit_robot.make("CubeTransfr")


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"cameras": ("left_eye", "nose")}, "unknown camera 'nose'.*left_eye"),
        ({"fps": 10}, "fps"),
        ({"image_size": (240,)}, "image_size"),
        ({"image_size": (0, 320)}, "image_size"),
        ({"lighting": "dark"}, "lighting"),
        ({"render_mode": "human"}, "render_mode"),
        ({"max_episode_steps": 0}, "max_episode_steps"),
    ],
)
def test_bad_options_are_rejected(kwargs: dict, message: str) -> None:
    with pytest.raises(ValueError, match=message):
        fovit_robot.make("CubeTransfer", **kwargs)


def test_bad_reset_option_and_camera_name(cube_env: AlohaEnv) -> None:
    with pytest.raises(ValueError, match="distractors"):
        cube_env.reset(seed=0, options={"distracters": True})
    with pytest.raises(ValueError, match="unknown camera"):
        cube_env.render_camera("top")
    with pytest.raises(ValueError, match="no body named"):
        cube_env.object_pose("sphere")


def _run(code: str, **env: str) -> subprocess.CompletedProcess:
    import os

    return subprocess.run(
        [sys.executable, "-c", code], env={**os.environ, **env}, capture_output=True, text=True
    )


def test_unusable_gl_backend_gives_a_clear_error() -> None:
    build = "import fovit_robot; fovit_robot.make('CubeTransfer', cameras=())"
    result = _run(build, MUJOCO_GL="no-such-backend")
    assert result.returncode != 0
    assert "RuntimeError" in result.stderr and "MUJOCO_GL=disable" in result.stderr
    # Without GL, physics still runs and rendering says why it cannot.
    code = (
        "import fovit_robot; env = fovit_robot.make('CubeTransfer', cameras=()); "
        "env.reset(seed=0); env.step(env.home_action()); env.render_camera('left_eye')"
    )
    result = _run(code, MUJOCO_GL="disable")
    assert "creating the offscreen renderer failed" in result.stderr, result.stderr


def test_missing_mujoco_says_how_to_install(monkeypatch: pytest.MonkeyPatch) -> None:
    from fovit_robot.sim import _deps

    monkeypatch.setitem(sys.modules, "mujoco", None)
    with pytest.raises(ImportError, match=r"pip install 'fovit\[robot\]'"):
        _deps.import_mujoco()


# -- API misuse: order and option types -------------------------------------------------------
def test_step_before_reset_is_an_error() -> None:
    import gymnasium

    env = fovit_robot.make("CubeTransfer", cameras=())
    qpos = env.data.qpos.copy()
    with pytest.raises(gymnasium.error.ResetNeeded, match=r"step\(\) before reset\(\)"):
        env.step(env.home_action())
    np.testing.assert_array_equal(env.data.qpos, qpos)  # nothing ran
    env.reset(seed=0)
    state = env.get_state()
    env.step(env.home_action())
    fresh = fovit_robot.make("CubeTransfer", cameras=())
    fresh.set_state(state)  # a restored snapshot may be stepped from
    fresh.step(fresh.home_action())


def test_reset_seed_accepts_numpy_integers_and_refuses_the_rest() -> None:
    env = fovit_robot.make("CubeTransfer", cameras=())
    reference, _ = env.reset(seed=3)
    for seed in (np.int64(3), np.uint8(3), np.int32(3)):
        observation, _ = env.reset(seed=seed)
        assert _obs_equal(observation, reference)
    for seed, error, message in (
        (True, TypeError, "seed must be an int, got bool"),
        (3.0, TypeError, "seed must be an int, got float"),
        ("3", TypeError, "seed must be an int, got str"),
        (-1, ValueError, "seed must be >= 0, got -1"),
        (np.int64(-5), ValueError, "seed must be >= 0, got -5"),
    ):
        with pytest.raises(error, match=message):
            env.reset(seed=seed)


def test_reset_options_are_type_checked() -> None:
    env = fovit_robot.make("CubeTransfer", cameras=())
    for value in ("no", 0, 1, None, "False"):
        with pytest.raises(TypeError, match=r"distractors must be a bool, got"):
            env.reset(seed=0, options={"distractors": value})
    with pytest.raises(TypeError, match="options must be a dict or None, got list"):
        env.reset(seed=0, options=[("distractors", True)])
    with pytest.raises(ValueError, match=r"unknown reset options \['distracters'\]"):
        env.reset(seed=0, options={"distracters": True})
    with pytest.raises(ValueError, match="lighting must be one of"):
        env.reset(seed=0, options={"lighting": ["random"]})
    env.reset(seed=0, options={"distractors": np.bool_(True)})
    assert env._distractors_active


def test_constructor_options_are_type_checked() -> None:
    for kwargs, error, message in (
        ({"distractors": "yes"}, TypeError, "distractors must be a bool"),
        ({"shadows": 1}, TypeError, "shadows must be a bool"),
        ({"image_size": (48.5, 64)}, TypeError, "image_size must be an int, got float"),
        ({"image_size": (0, 0)}, ValueError, r"between 8 and 4096 pixels per side, got \(0, 0\)"),
        ({"image_size": 48}, TypeError, "image_size must be"),
        ({"max_episode_steps": 2.5}, TypeError, "max_episode_steps must be an int"),
        ({"max_episode_steps": 0}, ValueError, "max_episode_steps must be >= 1"),
        ({"cameras": 3}, TypeError, "cameras must be a tuple of camera names"),
    ):
        with pytest.raises(error, match=message):
            fovit_robot.make("CubeTransfer", **{"cameras": (), **kwargs})

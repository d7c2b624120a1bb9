"""fovit_robot.vocab: the data path's names are spelt once, and importing them is free."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from fovit_robot import vocab


def test_one_definition_of_the_normalisation_constants() -> None:
    """The gaze UNet used to define its own copy of the ImageNet mean and std."""
    import fovit.images
    from fovit_robot.gaze import unet

    assert vocab.IMAGENET_MEAN is fovit.images.IMAGENET_MEAN is unet.IMAGENET_MEAN
    assert vocab.IMAGENET_STD is fovit.images.IMAGENET_STD is unet.IMAGENET_STD
    with pytest.raises(AttributeError, match="no attribute 'IMAGENET_VAR'"):
        vocab.IMAGENET_VAR  # noqa: B018


def test_a_sample_speaks_only_the_vocabulary(tmp_path: Path) -> None:
    """Every key of a training sample is a vocabulary name, and the pad key is spelt once."""
    from fovit_robot.data import dataset
    from fovit_robot.data.synthetic import make_synthetic_dataset

    root = make_synthetic_dataset(tmp_path / "d", episodes=1, frames=4, image_size=(16, 24))
    sample = dataset.EpisodeDataset(root, chunk_size=3)[0]
    assert set(sample) == {
        vocab.IMAGE_KEY,
        vocab.STATE_KEY,
        vocab.GAZE_KEY,
        vocab.GAZE_RIGHT_KEY,
        vocab.ACTION_KEY,
        vocab.ACTION_GAZE_KEY,
        vocab.ACTION_IS_PAD_KEY,
        vocab.STAGE_KEY,
        vocab.EPISODE_INDEX_KEY,
        vocab.FRAME_INDEX_KEY,
        vocab.INDEX_KEY,
        vocab.TIMESTAMP_KEY,
    }
    assert dataset.ACTION_IS_PAD_KEY is vocab.ACTION_IS_PAD_KEY == "action_is_pad"
    assert sample[vocab.ACTION_IS_PAD_KEY].tolist() == [False, False, False]


def test_frame_fields_name_the_writers_arguments_and_the_episode_arrays(tmp_path: Path) -> None:
    from fovit_robot.data.format import load_episode
    from fovit_robot.data.recorder import DatasetWriter

    rng = np.random.default_rng(0)
    frame = {
        "image": rng.integers(0, 256, (8, 8, 3), dtype=np.uint8),
        "state": rng.normal(size=21).astype(np.float32),
        "action": rng.normal(size=21).astype(np.float32),
        "gaze": np.array([0.25, -0.5], np.float32),
        "gaze_right": np.array([0.2, -0.5], np.float32),
        "stage": 3,
    }
    assert set(frame) == set(vocab.FRAME_FIELDS)
    with DatasetWriter(tmp_path, task="t", fps=vocab.UPSTREAM_FPS, workcell_version=None) as w:
        w.start_episode(seed=0)
        w.add_frame(**frame)
        w.end_episode(success=True)
    episode = load_episode(tmp_path, 0)
    for field, key in vocab.FRAME_KEYS.items():
        np.testing.assert_array_equal(episode[key][0], frame[field])


def test_pinhole_intrinsics_and_the_env_camera_agree() -> None:
    intrinsics = vocab.pinhole_intrinsics(90.0, (240, 320))
    assert intrinsics == pytest.approx((120.0, 120.0, 160.0, 120.0))
    eye = vocab.pinhole_intrinsics(95.0, (240, 320))
    assert eye.fx == pytest.approx(120 / math.tan(math.radians(47.5)))
    described = vocab.camera_description(95.0, (240, 320), np.zeros(3), np.eye(3))
    assert described["f"] == eye.fy and (described["cx"], described["cy"]) == (160.0, 120.0)
    assert (described["height"], described["width"]) == (240, 320)


@pytest.mark.sim
def test_projection_with_the_camera_model_hits_the_rendered_pixel() -> None:
    """A red marker at a projected point is where the pinhole model says it is in the render."""
    pytest.importorskip("mujoco")
    import fovit_robot
    from fovit_robot.experts.gaze import project

    env = fovit_robot.make("CubeTransfer", cameras=("left_eye",), image_size=(60, 80))
    try:
        obs, info = env.reset(seed=0)
        cube, _ = env.object_pose("cube")
        x, y = project(cube, info["cameras"]["left_eye"])
        image = obs["pixels"]["left_eye"].astype(int)
        red = (image[..., 0] > 120) & (image[..., 1] < 60) & (image[..., 2] < 60)
        rows, cols = np.nonzero(red)
        assert len(rows) > 0
        u, v = (x + 1) / 2 * 80, (y + 1) / 2 * 60
        assert abs(cols.mean() + 0.5 - u) < 2.5 and abs(rows.mean() + 0.5 - v) < 2.5
    finally:
        env.close()


def test_the_joint_vector_size_is_the_workcells_actuator_count() -> None:
    from fovit_robot.policy.config import PolicyConfig
    from fovit_robot.sim.layout import ACTION_SLICES, ACTUATOR_NAMES

    assert vocab.ACTION_DIM == vocab.STATE_DIM == len(ACTUATOR_NAMES) == 21
    assert max(part.stop for part in ACTION_SLICES.values()) == vocab.ACTION_DIM
    config = PolicyConfig()
    assert (config.state_dim, config.action_dim, config.gaze_dim) == (21, 21, vocab.GAZE_DIM)
    assert (config.state_key, config.image_key) == (vocab.STATE_KEY, vocab.IMAGE_KEY)


def test_task_names_are_the_simulators_and_read_in_both_spellings() -> None:
    from fovit_robot.sim.tasks import TASKS

    assert tuple(TASKS) == vocab.TASK_NAMES
    assert [TASKS.get(name).name for name in TASKS] == list(vocab.TASK_NAMES)
    assert vocab.resolve_task_name("pour_test_tube") == "PourTestTube"
    assert pytest.approx(8.333, abs=1e-3) == vocab.UPSTREAM_FPS

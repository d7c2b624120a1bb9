"""The simulator workcell version a dataset was recorded with: stored, read, checked on resume."""

from __future__ import annotations

import json

import numpy as np
import pytest

from fovit_robot import vocab
from fovit_robot.data import format as fmt
from fovit_robot.data.dataset import EpisodeDataset
from fovit_robot.data.recorder import DatasetWriter
from fovit_robot.data.synthetic import make_synthetic_dataset
from fovit_robot.sim.layout import WORKCELL_VERSION

FPS = 25 / 3


def _record(root, frames: int = 4, seed: int = 0, **kwargs) -> None:
    with DatasetWriter(root, task="t", fps=FPS, resume=kwargs.pop("resume", False), **kwargs) as w:
        w.start_episode(seed=seed)
        for t in range(frames):
            w.add_frame(
                image=np.full((8, 8, 3), t, np.uint8),
                state=np.zeros(21),
                action=np.zeros(21),
                gaze=(0.0, 0.0),
                gaze_right=(0.0, 0.0),
                stage=0,
            )
        w.end_episode(success=True)


def test_the_current_version_is_stored_in_meta_and_every_episode(tmp_path):
    assert WORKCELL_VERSION == 2
    _record(tmp_path)
    _record(tmp_path, seed=1, resume=True)
    meta = fmt.read_meta(tmp_path)
    assert meta.info["workcell_version"] == WORKCELL_VERSION
    assert meta.workcell_version == WORKCELL_VERSION
    assert [fmt.workcell_version(e) for e in meta.episodes] == [WORKCELL_VERSION] * 2
    # the episode file describes itself too
    _, entry = fmt.decode_episode((tmp_path / meta.episodes[0]["file"]).read_bytes())
    assert entry["workcell_version"] == WORKCELL_VERSION


def test_a_dataset_without_a_version_loads_and_reads_as_version_1(tmp_path):
    _record(tmp_path)
    # What a dataset recorded before the version was stored looks like: no key anywhere.
    meta_path = tmp_path / fmt.META_FILE
    data = json.loads(meta_path.read_text())
    del data["info"]["workcell_version"]
    for episode in data["episodes"]:
        del episode["workcell_version"]
    meta_path.write_text(json.dumps(data))

    meta = fmt.read_meta(tmp_path)
    assert meta.workcell_version == 1 and fmt.workcell_version(meta.episodes[0]) == 1
    assert len(fmt.load_episode(tmp_path, 0)[vocab.STATE_KEY]) == 4
    assert len(EpisodeDataset(tmp_path, chunk_size=2, progress=False)) == 4
    # appending images of another workcell to it is refused, not silently mixed
    with pytest.raises(ValueError, match="workcell version 1.*renders version 2"):
        DatasetWriter(tmp_path, task="t", fps=FPS, resume=True)
    DatasetWriter(tmp_path, task="t", fps=FPS, resume=True, workcell_version=1).close()


def test_data_not_from_the_simulator_stores_no_version(tmp_path):
    root = make_synthetic_dataset(tmp_path / "synthetic", episodes=1, frames=3)
    meta = fmt.read_meta(root)
    assert "workcell_version" not in meta.info and "workcell_version" not in meta.episodes[0]


@pytest.mark.parametrize("bad", [0, -1, 1.5, "2", True])
def test_bad_versions_are_rejected(tmp_path, bad):
    with pytest.raises(ValueError, match="workcell_version must be an int >= 1"):
        DatasetWriter(tmp_path, task="t", fps=FPS, workcell_version=bad)
    with pytest.raises(ValueError, match="workcell_version must be an int >= 1"):
        fmt.workcell_version({"workcell_version": bad})

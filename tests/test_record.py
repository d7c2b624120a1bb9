"""python -m fovit_robot.record: successful episodes only, resume, frame export."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("mujoco")
pytest.importorskip("pytorch_kinematics")

from fovit_robot import record  # noqa: E402
from fovit_robot.data import format as fmt  # noqa: E402
from fovit_robot.data import load_episode, read_meta, verify_dataset  # noqa: E402


def test_record_resume_and_export(tmp_path, capsys):
    out = tmp_path / "cube"
    args = ["--task", "cube_transfer", "--out", str(out), "--image-size", "48", "64"]
    assert record.main([*args, "--episodes", "2", "--seed", "5", "--no-progress"]) == 0
    printed = capsys.readouterr().out
    assert "kept 2/2 episodes (expert success rate 100.0%)" in printed and "frames/s" in printed
    meta = read_meta(out)
    assert meta.task == "CubeTransfer" and meta.seeds == [5, 6]
    assert meta.fps == pytest.approx(25 / 3)
    assert verify_dataset(out) == []

    frames = load_episode(out, 0)
    count = len(frames[fmt.STATE_KEY])
    assert frames[fmt.IMAGE_KEY].shape == (count, 48, 64, 3)
    assert frames[fmt.ACTION_KEY].shape == (count, 21)
    for key in (fmt.GAZE_KEY, fmt.GAZE_RIGHT_KEY):
        assert frames[key].shape == (count, 2) and np.all(np.abs(frames[key]) <= 1)
    stages = frames[fmt.STAGE_KEY]
    assert stages[0] == 0 and np.all(np.diff(stages) >= -1) and stages.max() == 3
    # the state is the observation the action was computed from: the arm follows the targets
    np.testing.assert_allclose(
        frames[fmt.STATE_KEY][1:, :6], frames[fmt.ACTION_KEY][:-1, :6], atol=0.1
    )

    # without --resume an existing dataset is never overwritten
    assert record.main([*args, "--episodes", "3", "--no-progress"]) == 2
    assert "already holds a dataset" in capsys.readouterr().err
    # --resume continues after the last attempted seed up to the requested count
    assert record.main([*args, "--episodes", "3", "--resume", "--no-progress"]) == 0
    assert read_meta(out).seeds == [5, 6, 7]

    export = tmp_path / "frames"
    assert record.main(["--out", str(out), "--export-frames", str(export), "--no-progress"]) == 0
    assert len(list(export.glob("*.png"))) == read_meta(out).num_frames


def test_record_rejects_bad_arguments(tmp_path):
    with pytest.raises(ValueError, match="known tasks"):
        record.record("juggling", 1, tmp_path / "x", progress=False)
    with pytest.raises(ValueError, match="episodes"):
        record.record("cube_transfer", -1, tmp_path / "x", progress=False)
    with pytest.raises(ValueError, match="workers"):
        record.record("cube_transfer", 1, tmp_path / "x", workers=0, progress=False)

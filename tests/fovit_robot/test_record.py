"""python -m fovit_robot.record: successful episodes only, resume, frame export."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("mujoco")
pytest.importorskip("pytorch_kinematics")

from fovit_robot import (
    record,  # noqa: E402
    vocab,  # noqa: E402
)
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
    count = len(frames[vocab.STATE_KEY])
    assert frames[vocab.IMAGE_KEY].shape == (count, 48, 64, 3)
    assert frames[vocab.ACTION_KEY].shape == (count, 21)
    for key in (vocab.GAZE_KEY, vocab.GAZE_RIGHT_KEY):
        assert frames[key].shape == (count, 2) and np.all(np.abs(frames[key]) <= 1)
    stages = frames[vocab.STAGE_KEY]
    assert stages[0] == 0 and np.all(np.diff(stages) >= -1) and stages.max() == 3
    # the state is the observation the action was computed from: the arm follows the targets
    np.testing.assert_allclose(
        frames[vocab.STATE_KEY][1:, :6], frames[vocab.ACTION_KEY][:-1, :6], atol=0.1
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


def _snapshot(root):
    return {p.relative_to(root): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()}


def test_record_resume_keeps_the_dataset_what_it_is(tmp_path, capsys):
    """--resume with other conditions used to append and relabel; with meta.json lost it used to
    overwrite episode 0 and orphan the rest."""
    out = tmp_path / "cube"
    args = [
        "--task",
        "CubeTransfer",
        "--out",
        str(out),
        "--image-size",
        "48",
        "64",
        "--no-progress",
    ]
    assert record.main([*args, "--episodes", "1"]) == 0
    capsys.readouterr()
    before = _snapshot(out)
    resume = [*args, "--episodes", "2", "--resume"]
    assert record.main([*resume, "--distractors", "--lighting", "random"]) == 2
    error = capsys.readouterr().err.strip()
    assert "distractors False -> True" in error and "lighting 'default' -> 'random'" in error
    assert error.startswith("error: cannot resume") and "\n" not in error
    assert record.main([*resume, "--image-size", "24", "32"]) == 2  # another image size
    assert "image_size (48, 64) -> (24, 32)" in capsys.readouterr().err
    assert _snapshot(out) == before

    episode_0 = (out / fmt.episode_file_name(0)).read_bytes()
    (out / "meta.json").unlink()
    assert record.main([*args, "--episodes", "2"]) == 2  # not a fresh dataset
    assert "1 episode files and no meta.json" in capsys.readouterr().err
    with pytest.warns(UserWarning, match="rebuilt the index from 1 verified episode files"):
        assert record.main(resume) == 0
    meta = read_meta(out)
    assert meta.num_episodes == 2 and meta.seeds[0] == 0 and meta.info["distractors"] is False
    assert (out / fmt.episode_file_name(0)).read_bytes() == episode_0
    assert verify_dataset(out) == []


@pytest.mark.parametrize(
    ("extra", "message"),
    [
        (["--image-size", "0", "0"], "image_size must be between 8 and 4096"),
        (["--episodes", "-1"], "--episodes must be >= 0, got -1"),
        (["--episodes", "0"], "--episodes 0 records nothing"),
        (["--seed", "-3"], "seed must be an int >= 0, got -3"),
        (["--workers", "0"], "workers must be an int >= 1"),
        (["--max-attempts", "0"], "max_attempts must be an int >= 1"),
        (["--export-frames", "FRAMES"], "--export-frames: no dataset at"),
        (["--export-frames", "FRAMES", "--export-stride", "0"], "--export-stride must be >= 1"),
        (["--task", "juggling"], "unknown task 'juggling'"),
        (["--lighting", "dim"], "argument --lighting: invalid choice: 'dim'"),
        (["--image-size", "240"], "argument --image-size: expected 2 arguments"),
    ],
)
def test_record_validates_arguments_before_writing(tmp_path, capsys, extra, message):
    """`--image-size 0 0` used to end in KeyError: 'env' and leave a meta.json that blocked the
    rerun; `--episodes -1` exited 0; `--export-frames` without a dataset recorded 100 episodes."""
    out = tmp_path / "d"
    extra = [str(tmp_path / "frames") if a == "FRAMES" else a for a in extra]
    try:
        status = record.main(["--out", str(out), "--no-progress", *extra])
    except SystemExit as exit_:  # argparse's own checks
        status = exit_.code
    assert status == 2
    error = capsys.readouterr().err.strip()
    assert error.startswith("error: ") and "\n" not in error and message in error
    assert not out.exists() and not (tmp_path / "frames").exists()

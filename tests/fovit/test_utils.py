"""fovit.utils: atomic writes are durable (file and folder flushed) and never share a temp name."""

import os
import stat

import numpy as np
import pytest

from fovit import utils


@pytest.fixture
def fsynced(monkeypatch):
    """What os.fsync was called on: "dir" or "file" per call."""
    kinds = []
    real_fsync = os.fsync

    def recording_fsync(fd):
        kinds.append("dir" if stat.S_ISDIR(os.fstat(fd).st_mode) else "file")
        return real_fsync(fd)

    monkeypatch.setattr(os, "fsync", recording_fsync)
    return kinds


def test_atomic_writes_flush_the_file_then_the_folder(tmp_path, fsynced):
    utils.atomic_write_text("hello", tmp_path / "a.txt")
    assert fsynced == ["file", "dir"]  # the rename is only durable once the folder is flushed
    fsynced.clear()
    with utils.atomic_path(tmp_path / "b.bin") as temporary:
        temporary.write_bytes(b"data")
    assert fsynced == ["file", "dir"]
    assert (tmp_path / "b.bin").read_bytes() == b"data"


def test_atomic_path_is_unique_keeps_the_suffix_and_cleans_up(tmp_path):
    target = tmp_path / "sub" / "video.mp4"
    with utils.atomic_path(target) as first, utils.atomic_path(target) as second:
        assert first != second and first.parent == second.parent == target.parent
        assert first.name.startswith(".video.") and first.name.endswith(".tmp.mp4")
        first.write_bytes(b"one")
        second.write_bytes(b"two")
    assert target.read_bytes() == b"one"  # the outer one finished last
    assert sorted(p.name for p in target.parent.iterdir()) == ["video.mp4"]
    with pytest.raises(RuntimeError), utils.atomic_path(target) as temporary:
        temporary.write_bytes(b"partial")
        raise RuntimeError("the writer failed")
    assert target.read_bytes() == b"one"
    assert sorted(p.name for p in target.parent.iterdir()) == ["video.mp4"]


def test_two_videos_to_one_target_do_not_share_a_temporary(tmp_path):
    """``eval --video`` used the fixed name ``.NAME.tmp.mp4``: a second evaluation overwrote the
    first one's half-written file, and its rename took the other's data."""
    pytest.importorskip("cv2")
    from fovit_robot.eval import write_video

    target = tmp_path / "eval.mp4"
    in_progress = tmp_path / ".eval.tmp.mp4"  # another evaluation's file under the old fixed name
    in_progress.write_bytes(b"another evaluation is writing this")
    frames = [np.full((32, 48, 3), i * 20, dtype=np.uint8) for i in range(5)]
    assert write_video(frames, target) == target
    assert in_progress.read_bytes() == b"another evaluation is writing this"
    assert target.stat().st_size > 0
    import cv2

    capture = cv2.VideoCapture(str(target))
    count = 0
    while capture.read()[0]:
        count += 1
    capture.release()
    assert count == 5
    assert sorted(p.name for p in tmp_path.iterdir()) == [".eval.tmp.mp4", "eval.mp4"]


def test_code_writes_files_only_through_the_atomic_helpers():
    """No ``open(..., "w")``, ``write_text``, ``np.save`` or ``torch.save`` to a path outside
    fovit/utils.py (append-only logs are the exception: they are opened with "a")."""
    import re
    from pathlib import Path

    root = Path(__file__).resolve().parents[2]
    plain_write = re.compile(
        r"open\([^)]*['\"][wx]b?\+?['\"]|\.write_text\(|\.write_bytes\(|np\.save\(|imwrite\("
        r"|torch\.save\((?![^)]*stream)"
    )
    offenders = [
        f"{path.relative_to(root)}:{number}: {line.strip()}"
        for folder in ("fovit", "fovit_robot", "benchmarks", "examples")
        for path in sorted((root / folder).rglob("*.py"))
        if path.name != "utils.py" or path.parent.name != "fovit"
        for number, line in enumerate(path.read_text(encoding="utf-8").splitlines(), 1)
        if plain_write.search(line) and not line.lstrip().startswith(("#", "saved with"))
    ]
    assert not offenders, "\n".join(offenders)

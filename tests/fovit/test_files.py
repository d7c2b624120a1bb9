"""fovit.files: the bounded JSON reader, regular files only, paths inside their root, one writer
per folder (other processes, this process, killed holders and their forked workers)."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from fovit.files import (
    LOCK_FILE,
    MAX_JSON_DEPTH,
    FolderInUseError,
    FolderLock,
    UntrustedFileError,
    image_header_size,
    inside_root,
    open_regular,
    parse_json,
    read_json,
    regular_file,
)

ROOT = Path(__file__).resolve().parents[2]


def nested(depth: int) -> str:
    return "[" * depth + "]" * depth


# -- bounded JSON ----------------------------------------------------------------------------------


def test_deep_nesting_is_an_error_naming_the_file_not_a_recursion_error(tmp_path):
    path = tmp_path / "run.json"
    path.write_text(nested(100_000))
    with pytest.raises(UntrustedFileError, match=r"run\.json.*deeper than 64 levels"):
        read_json(path)
    assert parse_json(nested(MAX_JSON_DEPTH), "x") is not None
    with pytest.raises(UntrustedFileError, match="deeper than"):
        parse_json(nested(MAX_JSON_DEPTH + 1), "x")
    deep_object = '{"a":' * 200 + "1" + "}" * 200
    with pytest.raises(UntrustedFileError, match="deeper than"):
        parse_json(deep_object, "x")


def test_numbers_sizes_and_text_are_bounded():
    started = time.monotonic()
    with pytest.raises(UntrustedFileError, match="number of 10000000 characters"):
        parse_json("[" + "9" * 10_000_000 + "]", "big.json")
    with pytest.raises(UntrustedFileError, match="number of"):
        parse_json("1." + "5" * 100, "x")
    assert time.monotonic() - started < 5  # never minutes of int parsing
    with pytest.raises(UntrustedFileError, match="holds 21 bytes of JSON; at most 10"):
        parse_json(b"[" + b"1," * 9 + b"1]", "x", max_bytes=10)
    with pytest.raises(UntrustedFileError, match="not UTF-8"):
        parse_json(b'{"a": "\xff"}', "x")
    with pytest.raises(UntrustedFileError, match="not valid JSON"):
        parse_json('{"a": ', "x")
    assert parse_json('{"a": [1, 2.5, "s", null, true]}', "x") == {"a": [1, 2.5, "s", None, True]}
    assert parse_json("[NaN, Infinity]", "x")[1] == float("inf")
    with pytest.raises(UntrustedFileError, match="NaN, which is not a JSON number"):
        parse_json("[NaN]", "x", allow_nan=False)


# -- regular files only ------------------------------------------------------------------------


@pytest.mark.skipif(not hasattr(os, "mkfifo"), reason="no FIFOs here")
def test_special_files_are_refused_without_blocking(tmp_path):
    fifo = tmp_path / "step_00000009.safetensors"
    os.mkfifo(fifo)
    started = time.monotonic()
    for check in (regular_file, open_regular, read_json):
        with pytest.raises(UntrustedFileError, match=r"is a FIFO \(named pipe\), not a regular"):
            check(fifo)
    with pytest.raises(UntrustedFileError, match="is a character device"):
        open_regular("/dev/zero")
    with pytest.raises(UntrustedFileError, match="is a folder"):
        open_regular(tmp_path)
    assert time.monotonic() - started < 5
    link = tmp_path / "link.json"
    link.symlink_to(fifo)  # a link is followed and its target checked
    with pytest.raises(UntrustedFileError, match="FIFO"):
        read_json(link)
    (tmp_path / "real.json").write_text('{"ok": 1}')
    (tmp_path / "good.json").symlink_to(tmp_path / "real.json")
    assert read_json(tmp_path / "good.json") == {"ok": 1}
    with pytest.raises(FileNotFoundError, match="does not exist"):
        read_json(tmp_path / "missing.json")


# -- image headers ---------------------------------------------------------------------------


def test_image_headers_are_read_without_decoding(tmp_path, bounded_memory):
    import cv2
    import numpy as np

    from fovit.images import read_image

    image = np.zeros((37, 53, 3), np.uint8)
    for suffix in (".png", ".jpg"):
        assert image_header_size(cv2.imencode(suffix, image)[1]) == (37, 53)
    assert image_header_size(b"not an image") is None
    png = bytearray(cv2.imencode(".png", image)[1].tobytes())
    png[16:24] = (100_000).to_bytes(4, "big") * 2  # IHDR now claims 100000 x 100000
    (tmp_path / "huge.png").write_bytes(bytes(png))
    with bounded_memory(2**28), pytest.raises(ValueError, match="declares a 100000x100000 image"):
        read_image(tmp_path / "huge.png")


# -- paths inside their root ---------------------------------------------------------------------


def test_paths_from_files_stay_inside_their_root(tmp_path):
    root = tmp_path / "data"
    (root / "episodes").mkdir(parents=True)
    assert inside_root(root, "episodes/a.npz", "x") == (root / "episodes" / "a.npz").resolve()
    for bad, reason in (
        ("/dev/zero", "absolute path"),
        (str(tmp_path / "other" / "a.npz"), "absolute path"),
        ("../other/a.npz", "leads outside"),
        ("episodes/../../x", "leads outside"),
        ("", "expected a path inside"),
    ):
        with pytest.raises(UntrustedFileError, match=reason):
            inside_root(root, bad, "episode 0's file")
    (root / "episodes" / "escape.npz").symlink_to(tmp_path / "elsewhere.npz")
    with pytest.raises(UntrustedFileError, match="leads outside"):
        inside_root(root, "episodes/escape.npz", "episode 0's file")


# -- one writer per folder -----------------------------------------------------------------------

HOLD = """
import os, sys, time
from fovit.files import FolderLock
lock = FolderLock(sys.argv[1], "a test holder").acquire()  # held while referenced
if len(sys.argv) > 2 and os.fork() == 0:  # a forked worker that outlives its parent
    time.sleep(60)
    os._exit(0)
print("held", flush=True)
time.sleep(60)
"""


def hold(folder: Path, fork: bool = False) -> subprocess.Popen:
    """Another process that holds ``folder``'s lock until killed."""
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    argv = [sys.executable, "-c", HOLD, str(folder)] + (["fork"] if fork else [])
    process = subprocess.Popen(argv, stdout=subprocess.PIPE, text=True, env=env)
    assert process.stdout.readline().strip() == "held"
    return process


def test_a_second_writer_is_refused_naming_the_holder(tmp_path):
    folder = tmp_path / "run"
    holder = hold(folder)
    try:
        with pytest.raises(FolderInUseError) as caught:
            FolderLock(folder, "a training run").acquire()
        message = str(caught.value)
        assert f"pid {holder.pid}" in message and f"host {os.uname().nodename}" in message
        assert "a test holder" in message and "one writer at a time" in message
        assert caught.value.holder["pid"] == holder.pid
    finally:
        holder.kill()
        holder.wait()
    lock = FolderLock(folder).acquire()  # the killed holder's lock went with it
    assert lock.held and json.loads((folder / LOCK_FILE).read_text())["pid"] == os.getpid()
    lock.release()
    assert not (folder / LOCK_FILE).exists()  # released: nothing left in the folder


def test_in_process_writers_and_forked_workers(tmp_path):
    first = FolderLock(tmp_path / "a").acquire()
    with pytest.raises(FolderInUseError, match="this process already holds it"):
        FolderLock(tmp_path / "a").acquire()
    assert first.held  # the refused attempt did not drop the first lock
    del first  # an unreferenced holder releases the folder
    with FolderLock(tmp_path / "a") as again:
        assert again.held
    # a writer killed while its forked worker lives on: the worker does not hold the lock
    holder = hold(tmp_path / "b", fork=True)
    holder.send_signal(signal.SIGKILL)
    holder.wait()
    FolderLock(tmp_path / "b").acquire().release()

"""Hostile files and concurrent runs, tried as an attacker or a careless user would.

Each test hands a real loader or command line a file someone edited (checksums recomputed, as
anyone can: a checksum is no signature), a special file, a path leading out of its folder or a
folder another process writes, and asserts a clear error naming the file (one line, status 2 for
the command lines), a correct fallback, or a refusal before anything is allocated or written.
Memory is bounded with ``RLIMIT_DATA`` where a hostile file asks for gigabytes.
"""

from __future__ import annotations

import io
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import torch
from torch import nn

import fovit
from fovit import checkpoint, mae, training
from fovit.checkpoint import CheckpointError, CorruptCheckpointError
from fovit.files import FolderInUseError, FolderLock, UntrustedFileError
from fovit_robot.data import DatasetWriter, EpisodeDataset, make_synthetic_dataset
from fovit_robot.data import format as fmt
from fovit_robot.gaze import GazeUNet, load_gaze_model, save_gaze_model
from fovit_robot.policy import GazePolicy, make_config

ROOT = Path(__file__).resolve().parents[1]
GIB = 2**30
DEEP = 100_000
SIZE = (24, 32)


@pytest.fixture
def no_hang():
    """Fail (instead of hanging the suite) when the block takes over a minute."""

    def expired(*_):
        raise TimeoutError("hung for 60 s")

    previous = signal.signal(signal.SIGALRM, expired)
    signal.alarm(60)
    yield
    signal.alarm(0)
    signal.signal(signal.SIGALRM, previous)


def one_line_error(capsys) -> str:
    """The single stderr line of a command that failed, checked for no traceback."""
    err = capsys.readouterr().err.strip()
    assert "Traceback" not in err, err
    lines = [line for line in err.splitlines() if not line.startswith(("mae ", "gaze:", "  "))]
    assert len(lines) == 1, err
    return lines[0]


def deep_header(source: Path, target: Path, depth: int = DEEP) -> Path:
    """A copy of a checkpoint whose safetensors header also holds a ``depth``-deep array (the
    checksum, which covers metadata and tensors, is untouched)."""
    data = source.read_bytes()
    length = int.from_bytes(data[:8], "little")
    header = data[8 : 8 + length].rstrip(b" ")
    grown = header[:-1] + b',"__deep__":' + b"[" * depth + b"]" * depth + b"}"
    grown += b" " * (-len(grown) % 8)
    target.write_bytes(len(grown).to_bytes(8, "little") + grown + data[8 + length :])
    return target


def resaved(source: Path, target: Path, change) -> Path:
    """A copy of a fovit file with ``change(meta)`` applied and a valid checksum (what anyone can
    do with ``fovit.checkpoint.save``)."""
    stored = checkpoint.load(source, checkpoint.file_kind(source), expected="a test file")
    meta = json.loads(json.dumps(stored.meta))
    change(meta)
    checkpoint.save(target, stored.kind, stored.tensors, meta)
    return target


def tiny_policy() -> GazePolicy:
    return GazePolicy(
        make_config(
            "fov-act", "cpu", vit_depth=1, width=32, depth=1, num_heads=2, num_queries=4,
            qformer_layers=2, timestep_dim=16, timestep_hidden=32,
        )
    )  # fmt: skip


@pytest.fixture(scope="module")
def files(tmp_path_factory) -> dict[str, Path]:
    """One genuine file of each kind."""
    root = tmp_path_factory.mktemp("genuine")
    torch.manual_seed(0)
    fovit.create_vit("vit_tiny", "foveated", depth=1).save(root / "vit.safetensors")
    save_gaze_model(GazeUNet((48, 64), (8, 8, 8, 8, 8)), root / "gaze.safetensors")
    tiny_policy().save(root / "policy.safetensors")
    model = nn.Linear(3, 2)
    manager = training.CheckpointManager(root / "checkpoints", model=model)
    return {
        "vit": root / "vit.safetensors",
        "gaze": root / "gaze.safetensors",
        "policy": root / "policy.safetensors",
        "training": manager.save(1),
    }


# --------------------------------------------------------------------------------------------------
# Unbounded JSON in checkpoint headers
# --------------------------------------------------------------------------------------------------


def linear_run(directory: Path, steps: int, *, resume: bool) -> int:
    """A tiny run through RunFolder + CheckpointManager (a checkpoint every step, two kept);
    returns the step it resumed at."""
    run = training.RunFolder(directory, resume=resume)
    run.check_settings({"steps": steps}, training.ResumeRules(steps="steps"))
    model = nn.Linear(2, 1)
    optimizer = torch.optim.SGD(model.parameters(), lr=0.1)
    manager = training.CheckpointManager(
        run.checkpoint_dir, every=1, model=model, optimizer=optimizer
    )
    start = run.restore(manager)
    for step in range(start + 1, steps + 1):
        model(torch.ones(1, 2)).sum().backward()
        optimizer.step()
        manager.maybe_save(step, **run.checkpoint_extra())
    run.release()
    return start


@pytest.mark.parametrize("damage", ["deep header", "deep metadata, re-saved", "fifo"])
def test_resume_falls_back_past_a_hostile_newest_checkpoint(tmp_path, damage, no_hang):
    out = tmp_path / "run"
    linear_run(out, 4, resume=False)
    newest = out / "checkpoints" / "step_00000004.safetensors"
    if damage == "deep header":
        deep_header(newest, newest)
    elif damage == "deep metadata, re-saved":
        stored = checkpoint.load(newest, "training", expected="x")
        deep = json.loads("[" * 200 + "]" * 200)  # fine for JSON, beyond fovit's 64 levels
        checkpoint.save(newest, "training", stored.tensors, {**stored.meta, "deep": deep})
    else:
        newest = out / "checkpoints" / "step_00000009.safetensors"
        os.mkfifo(newest)
    with pytest.warns(UserWarning, match=f"skipping checkpoint {newest.name}") as caught:
        assert linear_run(out, 6, resume=True) == (3 if damage != "fifo" else 4)
    reasons = " ".join(str(w.message) for w in caught)
    assert ("deeper than 64 levels" in reasons) or ("FIFO" in reasons)


@pytest.mark.parametrize("command", ["eval", "mae export", "mae eval", "GazePolicy.load"])
def test_loaders_and_commands_refuse_a_deep_header_in_one_line(files, tmp_path, capsys, command):
    from fovit_robot.eval import main as eval_main

    policy = deep_header(files["policy"], tmp_path / "policy.safetensors")
    trained = deep_header(files["training"], tmp_path / "step_00000001.safetensors")
    if command == "GazePolicy.load":
        with pytest.raises(CorruptCheckpointError, match="policy.safetensors' is damaged.*deeper"):
            GazePolicy.load(policy)
        return
    argv = {
        "eval": [str(policy), "--task", "cube_transfer"],
        "mae export": ["export", str(trained), "--out", str(tmp_path / "encoder.safetensors")],
        "mae eval": ["eval", str(trained)],
    }[command]
    status = eval_main(argv) if command == "eval" else mae.main(argv)
    line = one_line_error(capsys)
    assert status == 2 and "is damaged" in line and "deeper than 64 levels" in line
    assert str(policy if command == "eval" else trained) in line


def test_a_fifo_named_like_a_policy_is_refused_without_hanging(tmp_path, capsys, no_hang):
    from fovit_robot.eval import main as eval_main

    run = tmp_path / "run"
    run.mkdir()
    os.mkfifo(run / "policy.safetensors")
    assert eval_main([str(run), "--task", "cube_transfer"]) == 2
    assert "is a FIFO (named pipe), not a regular file" in one_line_error(capsys)


# --------------------------------------------------------------------------------------------------
# Configs that disagree with their tensors, or ask for more memory than the file holds
# --------------------------------------------------------------------------------------------------


def config(**changes):
    """A change of a file's ``config`` metadata."""
    return lambda meta: meta["config"].update(**changes)


BIGGER = "larger than its tensors"
ATTACKS = {  # name: (file, change, what the error says)
    "vit 16384 x 4096": ("vit", config(embed_dim=16384, depth=4096, num_heads=16), BIGGER),
    "vit depth 65536": ("vit", config(depth=65536), BIGGER),
    "vit other width": ("vit", config(embed_dim=96, num_heads=3), "tensors do not fit"),
    "vit unknown key": ("vit", config(bogus=1), r"unknown ViT config keys \['bogus'\]"),
    "policy width 1e7": ("policy", config(width=1e7), "width must be a positive int"),
    "policy width 10**7": ("policy", config(width=10**7), BIGGER),
    "unet [1e6]*5": ("gaze", config(decoder_channels=[1e6] * 5), "must be 5 ints"),
    "unet [10**6]*5": ("gaze", config(decoder_channels=[10**6] * 5), r"ints in \[1, 65536\]"),
    "unet [60000]*5": ("gaze", config(decoder_channels=[60000] * 5), BIGGER),
    "unet unknown key": ("gaze", config(bogus=1), r"unknown GazeUNet config keys \['bogus'\]"),
    "unet pretrained": ("gaze", config(pretrained="/etc/passwd"), r"keys \['pretrained'\]"),
    "unet wider": ("gaze", config(decoder_channels=[16] * 5), "tensors do not fit.*decoder"),
}
LOAD = {"vit": fovit.load_vit, "policy": GazePolicy.load, "gaze": load_gaze_model}


@pytest.mark.parametrize("attack", list(ATTACKS))
def test_configs_are_checked_against_the_tensors_before_anything_is_built(
    files, tmp_path, attack, bounded_memory
):
    kind, change, reason = ATTACKS[attack]
    hostile = resaved(files[kind], tmp_path / f"{kind}.safetensors", change)
    started = time.monotonic()
    with bounded_memory(GIB), pytest.raises(CheckpointError, match=reason) as caught:
        LOAD[kind](hostile)
    assert str(hostile) in str(caught.value)
    assert time.monotonic() - started < 30  # a 4096-block config is never built block by block


def test_eval_names_a_policy_whose_config_was_inflated(files, tmp_path, capsys, bounded_memory):
    from fovit_robot.eval import main as eval_main

    hostile = resaved(
        files["policy"], tmp_path / "policy.safetensors", lambda m: m["config"].update(width=10**7)
    )
    with bounded_memory(GIB):
        assert eval_main([str(hostile), "--task", "cube_transfer"]) == 2
    line = one_line_error(capsys)
    assert str(hostile) in line and "describes a policy larger than its tensors" in line


def test_genuine_files_still_load_exactly(files):
    vit = fovit.load_vit(files["vit"])
    saved = checkpoint.load(files["vit"], "vit", expected="x").tensors
    assert all(torch.equal(vit.state_dict()[k], v) for k, v in saved.items())
    assert load_gaze_model(files["gaze"]).config()["decoder_channels"] == [8] * 5
    assert GazePolicy.load(files["policy"]).config.width == 32


# --------------------------------------------------------------------------------------------------
# Datasets: paths inside episodes/, bounded counts and shapes, verified before appending
# --------------------------------------------------------------------------------------------------


@pytest.fixture
def dataset(tmp_path) -> Path:
    return make_synthetic_dataset(tmp_path / "data", episodes=2, frames=5, image_size=SIZE)


def edit_meta(root: Path, change) -> None:
    data = json.loads((root / "meta.json").read_text())
    change(data)
    (root / "meta.json").write_text(json.dumps(data))


def test_episode_files_are_plain_names_inside_episodes(dataset, tmp_path, no_hang):
    other = make_synthetic_dataset(tmp_path / "other", episodes=1, frames=4, image_size=SIZE)
    original = (dataset / "meta.json").read_text()
    for file in (
        "/dev/zero",
        str(other / "episodes" / "episode_000000.npz"),
        "../other/episodes/episode_000000.npz",
        "episodes/../../other/episodes/episode_000000.npz",
        "episodes/sub/episode_000000.npz",
    ):
        (dataset / "meta.json").write_text(original)
        edit_meta(dataset, lambda d, file=file: d["episodes"][0].update(file=file))
        with pytest.raises(UntrustedFileError, match="expected a plain file name inside episodes/"):
            fmt.read_meta(dataset)
    (dataset / "meta.json").write_text(original)
    episode = dataset / "episodes" / "episode_000000.npz"
    episode.unlink()
    episode.symlink_to("/dev/zero")  # a link inside episodes/ that leads elsewhere
    with pytest.raises(fmt.CorruptEpisodeError, match="leads outside"):
        EpisodeDataset(dataset, chunk_size=2, progress=False)
    episode.unlink()
    episode.symlink_to(other / "episodes" / "episode_000000.npz")
    with pytest.raises(fmt.CorruptEpisodeError, match="leads outside"):
        fmt.load_episode(dataset, 0)


@pytest.mark.parametrize(
    ("change", "reason"),
    [
        (lambda d: d["episodes"][0].update(num_frames=10**12), "num_frames \\(<= its bytes\\)"),
        (lambda d: d["features"][fmt.IMAGE_KEY].update(shape=[10**5] * 2 + [3]), r"in \[1, 8192\]"),
        (lambda d: d.update(fps=1e308), "fps must be a number in \\(0, 1000\\]"),
        (lambda d: d.update(fps="fast"), "fps must be a number"),
        (lambda d: d.update(surprise=1), "unknown fields \\['surprise'\\]"),
        (lambda d: d["stats"]["action"].update(mean="x"), r"stats\['action'\].mean must be"),
        (lambda d: d["episodes"][1].update(episode_index=7), r"episodes\[1\].episode_index must"),
    ],
)  # fmt: skip
def test_the_index_is_bounded_before_anything_is_allocated(dataset, change, reason, bounded_memory):
    edit_meta(dataset, change)
    with bounded_memory(GIB), pytest.raises(UntrustedFileError, match=reason) as caught:
        EpisodeDataset(dataset, chunk_size=2, progress=False)
    assert str(dataset / "meta.json") in str(caught.value)


def test_frame_counts_are_backed_by_the_files_before_allocating(dataset, bounded_memory):
    # a consistent lie: 10**11 frames in a "10**12-byte" file; the file on disk is small
    edit_meta(dataset, lambda d: d["episodes"][0].update(num_frames=10**11, bytes=10**12))
    with bounded_memory(GIB), pytest.raises(fmt.CorruptEpisodeError, match="the index says 10000"):
        EpisodeDataset(dataset, chunk_size=2, progress=False)


def test_an_image_header_larger_than_the_index_is_not_decoded(tmp_path, bounded_memory):
    """A PNG frame that declares 4000 x 4000 pixels is refused from its header, undecoded."""
    import cv2

    root = make_synthetic_dataset(tmp_path / "d", episodes=1, frames=2, image_size=SIZE)
    path = root / "episodes" / "episode_000000.npz"
    with np.load(path) as archive:
        arrays = {k: archive[k] for k in archive.files}
    big = cv2.imencode(".png", np.zeros((4000, 4000, 3), np.uint8))[1].tobytes()
    small = arrays["observation.images.left_eye.encoded"].tobytes()
    first = int(arrays["observation.images.left_eye.offsets"][1])
    encoded = np.frombuffer(big + small[first:], np.uint8)
    arrays["observation.images.left_eye.encoded"] = encoded
    arrays["observation.images.left_eye.offsets"] = np.array([0, len(big), encoded.size])
    buffer = io.BytesIO()
    np.savez(buffer, **arrays)
    features = fmt.read_meta(root).features
    with (
        bounded_memory(GIB // 4),
        pytest.raises(fmt.CorruptEpisodeError, match="declares 4000x4000 pixels, expected 24x32"),
    ):
        fmt.decode_episode(buffer.getvalue(), path, features=features)


def test_nested_or_folder_meta_json_is_one_line_for_train_and_record(dataset, tmp_path, capsys):
    from fovit_robot.record import main as record_main
    from fovit_robot.train import main as train_main

    (dataset / "meta.json").write_text("[" * DEEP + "]" * DEEP)
    train = ["--data", str(dataset), "--policy", "fine", "--steps", "1", "--out"]
    assert train_main([*train, str(tmp_path / "run")]) == 2
    assert "meta.json' nests JSON arrays or objects deeper than 64 levels" in one_line_error(capsys)
    assert record_main(["--out", str(dataset), "--episodes", "3", "--resume"]) == 2
    assert "deeper than 64 levels" in one_line_error(capsys)
    (dataset / "meta.json").unlink()
    (dataset / "meta.json").mkdir()
    assert train_main([*train, str(tmp_path / "run2")]) == 2
    assert "meta.json' is a folder, not a regular file" in one_line_error(capsys)
    assert record_main(["--out", str(dataset), "--episodes", "3", "--resume"]) == 2
    assert "meta.json is not a file" in one_line_error(capsys)


def test_record_resume_verifies_the_listed_episodes_before_appending(dataset, capsys):
    from fovit_robot.record import main as record_main

    episode = dataset / "episodes" / "episode_000001.npz"
    data = bytearray(episode.read_bytes())
    data[len(data) // 2] ^= 0xFF
    episode.write_bytes(bytes(data))
    before = {p.name: p.stat().st_mtime_ns for p in dataset.rglob("*")}
    with pytest.raises(ValueError, match="1 of its 2 episodes are damaged.*episode_000001.npz"):
        DatasetWriter(dataset, task="synthetic", fps=25 / 3, resume=True, workcell_version=None)
    assert record_main(["--out", str(dataset), "--episodes", "5", "--resume"]) == 2
    line = one_line_error(capsys)
    assert "episode_000001.npz: SHA-256 differs from the index" in line
    assert {p.name: p.stat().st_mtime_ns for p in dataset.rglob("*")} == before  # nothing touched


# --------------------------------------------------------------------------------------------------
# LeRobot: paths and templates inside the root, bounded shapes and rates
# --------------------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def lerobot_root(tmp_path_factory) -> Path:
    pytest.importorskip("pyarrow")
    pytest.importorskip("av")
    from fovit_robot.data.lerobot import export_lerobot

    source = make_synthetic_dataset(
        tmp_path_factory.mktemp("src") / "data", episodes=2, frames=4, image_size=(16, 16)
    )
    return export_lerobot(
        source, tmp_path_factory.mktemp("lr") / "lerobot", codec="lossless", progress=False
    )


IMAGE_SHAPE = ("features", "observation.images.left_eye", "shape")
LEROBOT_ATTACKS = {  # name: (where in info.json, the value, what the error says)
    "absolute video_path": (("video_path",), "/etc/{video_key}.mp4", "absolute path"),
    "../.. video_path": (("video_path",), "../../{video_key}/{chunk_index}{file_index}", "outside"),
    "absolute data_path": (("data_path",), "/tmp/{chunk_index}{file_index}.parquet", "absolute"),
    "huge width": (("data_path",), "{chunk_index:>200000000}{file_index}", "'>200000000'"),
    "attribute": (("data_path",), "{chunk_index.__class__}{file_index}", "uses {chunk_index._"),
    "conversion": (("data_path",), "{chunk_index!r}/{file_index}", "only a zero-padded width"),
    "image 100000x100000": (IMAGE_SHAPE, [100000, 100000, 3], "expected ints in [1, 8192]"),
    "fps 1e308": (("fps",), 1e308, "fps is 1e+308; expected a rate in (0, 1000]"),
    "deep": (("deep",), json.loads("[" * 200 + "]" * 200), "deeper than 64 levels"),
}


@pytest.mark.parametrize("attack", list(LEROBOT_ATTACKS))
def test_lerobot_info_json_is_bounded_and_confined(
    lerobot_root, tmp_path, attack, capsys, bounded_memory
):
    import shutil

    from fovit_robot.data.lerobot import LeRobotFormatError, LeRobotReader
    from fovit_robot.data.lerobot.cli import main as lerobot_main

    root = Path(shutil.copytree(lerobot_root, tmp_path / "copy"))
    info = root / "meta" / "info.json"
    data = json.loads(info.read_text())
    where, value, reason = LEROBOT_ATTACKS[attack]
    parent = data
    for key in where[:-1]:
        parent = parent[key]
    parent[where[-1]] = value
    info.write_text(json.dumps(data))
    with bounded_memory(GIB), pytest.raises(LeRobotFormatError) as caught:
        reader = LeRobotReader(root)
        reader.read_episode(0)
    assert reason in str(caught.value) and str(info) in str(caught.value)
    assert lerobot_main(["import", str(root), str(tmp_path / "out"), "--no-progress"]) == 2
    assert not (tmp_path / "out").exists()
    capsys.readouterr()


# --------------------------------------------------------------------------------------------------
# One writer per folder: trainers, record, DatasetWriter
# --------------------------------------------------------------------------------------------------

HOLD = """
import sys, time
from fovit.files import FolderLock
lock = FolderLock(sys.argv[1], "the other run").acquire()  # held while referenced
print("held", flush=True)
time.sleep(120)
"""


def hold(folder: Path) -> subprocess.Popen:
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    process = subprocess.Popen(
        [sys.executable, "-c", HOLD, str(folder)], stdout=subprocess.PIPE, text=True, env=env
    )
    assert process.stdout.readline().strip() == "held"
    return process


@pytest.mark.parametrize("writer", ["train", "gaze", "mae", "record", "DatasetWriter"])
def test_a_folder_another_process_writes_is_refused(
    writer, dataset, tmp_path, capsys, tiny_mae_flags
):
    from fovit_robot.gaze.__main__ import main as gaze_main
    from fovit_robot.record import main as record_main
    from fovit_robot.train import main as train_main

    folder = dataset if writer in ("record", "DatasetWriter") else tmp_path / "run"
    holder = hold(folder)
    before = sorted(p.name for p in folder.rglob("*"))
    try:
        if writer == "DatasetWriter":
            with pytest.raises(FolderInUseError, match=f"pid {holder.pid} on host"):
                DatasetWriter(folder, task="synthetic", fps=25 / 3, resume=True)
        else:
            data, out = ["--data", str(dataset)], ["--out", str(folder), "--steps", "1"]
            status = {
                "train": lambda: train_main([*data, "--policy", "fine", *out]),
                "gaze": lambda: gaze_main(["train", *data, *out]),
                "mae": lambda: mae.main(["train", *out, *tiny_mae_flags]),
                "record": lambda: record_main(
                    ["--out", str(folder), "--episodes", "3", "--resume"]
                ),
            }[writer]()
            line = one_line_error(capsys)
            assert status == 2 and f"pid {holder.pid} on host {os.uname().nodename}" in line
            assert "the other run" in line and "one writer at a time" in line
        assert sorted(p.name for p in folder.rglob("*")) == before  # nothing written
    finally:
        holder.kill()
        holder.wait()


def test_a_killed_run_does_not_block_its_resume(tmp_path, tiny_mae_flags):
    """A real MAE run holds its folder while it trains; SIGKILLed, it leaves its lock file but no
    lock, and ``--resume`` continues it at once."""
    out = tmp_path / "run"
    flags = [
        *tiny_mae_flags,
        "--save-every",
        "1",
        "--synthetic-images",
        "8",
        "--warmup-epochs",
        "1",
    ]
    env = {**os.environ, "PYTHONPATH": str(ROOT), "OMP_NUM_THREADS": "1"}
    victim = subprocess.Popen(
        [sys.executable, "-m", "fovit.mae", "train", "--out", str(out), *flags, "--steps", "400"],
        env=env,
        stderr=subprocess.DEVNULL,
        stdout=subprocess.DEVNULL,
    )
    try:
        deadline = time.monotonic() + 240
        while not list((out / "checkpoints").glob("step_*.safetensors")):
            assert victim.poll() is None and time.monotonic() < deadline, "the run did not start"
            time.sleep(0.1)
        with pytest.raises(FolderInUseError, match=f"pid {victim.pid}"):  # while it trains
            FolderLock(out).acquire()
    finally:
        victim.send_signal(signal.SIGKILL)
        victim.wait()
    assert (out / ".writer.lock").exists()  # left behind by the kill, and harmless
    written = training.CheckpointManager(out / "checkpoints").checkpoints()  # not a .tmp left
    done = max(training.CheckpointManager.step_of(path) for path in written)
    argv = ["train", "--out", str(out), *flags, "--steps", str(done + 1), "--resume"]
    assert mae.main(argv) == 0
    assert max(r["step"] for r in training.read_jsonl(out / "log.jsonl") if "step" in r) == done + 1


def test_two_dataset_writers_never_drop_each_others_episodes(dataset):
    first = DatasetWriter(dataset, task="synthetic", fps=25 / 3, resume=True, workcell_version=None)
    with pytest.raises(FolderInUseError, match="this process already holds it"):
        DatasetWriter(dataset, task="synthetic", fps=25 / 3, resume=True, workcell_version=None)
    frames = fmt.load_episode(dataset, 0)
    first.start_episode(1234)
    for t in range(len(frames["observation.state"])):
        first.add_frame(
            image=frames["observation.images.left_eye"][t], state=frames["observation.state"][t],
            action=frames["action"][t], gaze=frames["observation.gaze"][t],
            gaze_right=frames["observation.gaze_right"][t],
        )  # fmt: skip
    first.end_episode(success=True)
    first.close()
    second = DatasetWriter(
        dataset, task="synthetic", fps=25 / 3, resume=True, workcell_version=None
    )
    assert second.num_episodes == 3 and second.seeds[-1] == 1234
    second.close()
    assert fmt.verify_dataset(dataset) == []


# --------------------------------------------------------------------------------------------------
# Command lines: every value checked before any work, one line, status 2
# --------------------------------------------------------------------------------------------------


# (command, argv, the line's expected words); DATA is a dataset, FILE a file, DIR a folder,
# POLICY a file that must never be read; RUN and NEW must not be created.
TRAIN = ["--data", "DATA", "--policy", "fine"]
GAZE = ["train", "--data", "DATA"]
A_FILE, A_FOLDER = "is a file; expected a folder", "is a folder; expected a file name"
CLI_CASES = {
    "train --steps 0": (
        "train",
        [*TRAIN, "--out", "RUN", "--steps", "0"],
        "--steps must be an int >= 1, got 0",
    ),
    "train --batch 0": (
        "train",
        [*TRAIN, "--out", "RUN", "--steps", "1", "--batch", "0"],
        "--batch must be an int >= 1, got 0",
    ),
    "train --lr nan": (
        "train",
        [*TRAIN, "--out", "RUN", "--steps", "1", "--lr", "nan"],
        "--lr must be a number > 0.0, got nan",
    ),
    "train --out FILE": (
        "train",
        [*TRAIN, "--out", "FILE", "--steps", "1"],
        f"--out 'FILE' {A_FILE}",
    ),
    "gaze --steps 0": (
        "gaze",
        [*GAZE, "--out", "RUN", "--steps", "0"],
        "--steps must be an int >= 1, got 0",
    ),
    "gaze --out FILE": ("gaze", [*GAZE, "--out", "FILE", "--steps", "1"], f"--out 'FILE' {A_FILE}"),
    "mae --batch 0": (
        "mae",
        ["train", "--out", "RUN", "--batch", "0"],
        "--batch must be an int >= 1, got 0",
    ),
    "mae --out FILE": ("mae", ["train", "--out", "FILE", "--steps", "1"], f"--out 'FILE' {A_FILE}"),
    "mae export --out DIR": (
        "mae",
        ["export", "POLICY", "--out", "DIR"],
        f"--out 'DIR' {A_FOLDER}",
    ),
    "eval --episodes 0": (
        "eval",
        ["POLICY", "--episodes", "0"],
        "--episodes must be an int >= 1, got 0",
    ),
    "eval --task nope": ("eval", ["POLICY", "--task", "nope"], "--task: unknown task 'nope'"),
    "eval --max-steps -1": (
        "eval",
        ["POLICY", "--max-steps", "-1"],
        "--max-steps must be an int >= 1, got -1",
    ),
    "eval --json DIR": ("eval", ["POLICY", "--json", "DIR"], f"--json 'DIR' {A_FOLDER}"),
    "record --out FILE": ("record", ["--out", "FILE", "--episodes", "1"], f"--out 'FILE' {A_FILE}"),
    "record --export-frames FILE": (
        "record",
        ["--out", "NEW", "--episodes", "1", "--export-frames", "FILE"],
        f"--export-frames 'FILE' {A_FILE}",
    ),
}


@pytest.mark.parametrize("case", list(CLI_CASES))
def test_bad_command_line_values_are_one_line_before_any_work(
    case, dataset, tmp_path, capsys, monkeypatch
):
    from fovit_robot.eval import main as eval_main
    from fovit_robot.gaze.__main__ import main as gaze_main
    from fovit_robot.record import main as record_main
    from fovit_robot.train import main as train_main

    command, argv, expected = CLI_CASES[case]
    monkeypatch.chdir(tmp_path)
    (tmp_path / "FILE").write_text("x")
    (tmp_path / "DIR").mkdir()
    (tmp_path / "POLICY").write_text("never read")
    argv = [str(dataset) if arg == "DATA" else arg for arg in argv]
    main = {"train": train_main, "gaze": gaze_main, "mae": mae.main, "eval": eval_main,
            "record": record_main}[command]  # fmt: skip
    assert main(argv) == 2
    assert expected in one_line_error(capsys)
    assert not (tmp_path / "RUN").exists() and not (tmp_path / "NEW").exists()
    assert (tmp_path / "FILE").read_text() == "x" and not list((tmp_path / "DIR").iterdir())


def test_the_foveator_bounds_its_resized_image(bounded_memory):
    foveator = fovit.Foveator("foveated", scale=64)
    with (
        bounded_memory(GIB // 2),
        pytest.raises(ValueError, match="resizes 200x200 images to 12800x12800"),
    ):
        foveator(torch.rand(1, 3, 200, 200))
    tokens = fovit.Foveator("foveated", scale=2)(torch.rand(1, 3, 120, 160))  # within the bound
    assert tokens.patches.shape[:2] == (1, fovit.get_pattern("foveated").num_tokens)

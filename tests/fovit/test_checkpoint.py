"""fovit's one checkpoint format: exact round trips, checksums, clear errors, no code execution.

Every loader (ViT, MAE, gaze UNet, policy, training checkpoints and resume) is handed crafted
pickles, damaged and foreign files: none may run code, each error names the file and what was
expected.
"""

from __future__ import annotations

import math
import os
import pickle
import random
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from torch import nn

import fovit
from fovit import checkpoint, mae, training
from fovit.checkpoint import CheckpointError, CorruptCheckpointError, UnsafeCheckpointError
from fovit_robot.gaze import GazeUNet, load_gaze_model, save_gaze_model
from fovit_robot.policy import GazePolicy, make_config

ROOT = Path(__file__).resolve().parents[2]


def _tiny_policy() -> GazePolicy:
    config = make_config(
        "fov-act", "cpu", vit_depth=1, width=32, depth=1, num_heads=2, num_queries=4,
        qformer_layers=2, timestep_dim=16, timestep_hidden=32,
    )  # fmt: skip
    return GazePolicy(config)


def _training_file(directory: Path) -> Path:
    model = nn.Linear(3, 2)
    optimizer = torch.optim.AdamW(model.parameters(), lr=0.1)
    model(torch.ones(1, 3)).sum().backward()
    optimizer.step()
    manager = training.CheckpointManager(directory, model=model, optimizer=optimizer)
    return manager.save(1, note="tiny")


@pytest.fixture(scope="module")
def real_files(tmp_path_factory) -> dict[str, Path]:
    """One genuine file of every kind fovit writes."""
    root = tmp_path_factory.mktemp("real")
    torch.manual_seed(0)
    fovit.create_vit("vit_tiny", "foveated", depth=1).save(root / "vit.safetensors")
    save_gaze_model(GazeUNet((48, 64), (8, 8, 8, 8, 8)), root / "gaze.safetensors")
    _tiny_policy().save(root / "policy.safetensors")
    return {
        "vit": root / "vit.safetensors",
        "gaze": root / "gaze.safetensors",
        "policy": root / "policy.safetensors",
        "training": _training_file(root / "checkpoints"),
    }


# Every loader, by name: (call, the kind of file it reads).
LOADERS = {
    "load_vit": (lambda path: fovit.load_vit(path), "vit"),
    "create_vit_weights": (lambda path: fovit.create_vit("vit_tiny", depth=1, weights=path), "vit"),
    "load_mae": (lambda path: mae.load_mae(path), "training"),
    "load_gaze_model": (lambda path: load_gaze_model(path), "gaze"),
    "GazePolicy.load": (lambda path: GazePolicy.load(path), "policy"),
    "load_checkpoint": (lambda path: training.load_checkpoint(path), "training"),
}


# --------------------------------------------------------------------------------------------------
# Exact round trips
# --------------------------------------------------------------------------------------------------


def test_nested_state_round_trips_exactly(tmp_path):
    weight = torch.randn(4, 4)
    state = {
        "floats": [0.1, -0.0, math.inf, -math.inf, 1e-310, 2.0**-1074, 1 / 3],
        "ints": [0, -1, 2**70, True, False, None],
        "tuple": (0.9, 0.95),
        "int_keys": {0: {"step": torch.tensor(3.0)}, 7: {"x": "y"}},
        "tuple_key": {(1, "a"): 2},
        "marker_lookalike": {"__tensor__": "not a tensor name", "other": 1},
        "dtypes": {
            str(dtype): torch.arange(6).to(dtype)
            for dtype in (
                torch.float32,
                torch.float64,
                torch.float16,
                torch.bfloat16,
                torch.int64,
                torch.int32,
                torch.uint8,
                torch.bool,
            )
        },  # fmt: skip
        "scalar": torch.tensor(2.5),
        "empty": torch.zeros(1, 0, 4),
        "shared": [weight, weight[0], weight.t()],  # views and a non-contiguous tensor
        "nan": float("nan"),
    }
    tree, tensors = checkpoint.flatten(state)
    path = checkpoint.save(tmp_path / "state.safetensors", "test", tensors, {"tree": tree})
    stored = checkpoint.load(path, "test", expected="a test file")
    again = checkpoint.unflatten(stored.meta["tree"], stored.tensors)

    assert again["floats"][:6] == state["floats"][:6] and again["floats"][6] == 1 / 3
    assert math.copysign(1.0, again["floats"][1]) == -1.0  # -0.0 stays negative
    assert again["ints"] == [0, -1, 2**70, True, False, None]
    assert type(again["ints"][3]) is bool
    assert again["tuple"] == (0.9, 0.95) and isinstance(again["tuple"], tuple)
    assert list(again["int_keys"]) == [0, 7] and torch.equal(
        again["int_keys"][0]["step"], state["int_keys"][0]["step"]
    )
    assert again["tuple_key"] == {(1, "a"): 2}
    assert again["marker_lookalike"] == state["marker_lookalike"]
    for key, value in state["dtypes"].items():
        assert again["dtypes"][key].dtype == value.dtype and torch.equal(
            again["dtypes"][key], value
        )
    assert again["scalar"].shape == () and again["empty"].shape == (1, 0, 4)
    for a, b in zip(again["shared"], state["shared"], strict=True):
        assert torch.equal(a, b)
    assert math.isnan(again["nan"])


def test_rng_states_round_trip_exactly(tmp_path):
    training.seed_everything(5)
    random.random(), np.random.normal(), torch.rand(3)  # noqa: B018 (move every generator)
    state = training.get_rng_state()
    expected = (random.random(), np.random.normal(size=3).tolist(), torch.rand(3).tolist())
    tree, tensors = checkpoint.flatten(state)
    checkpoint.save(tmp_path / "rng.safetensors", "test", tensors, {"tree": tree})
    stored = checkpoint.load(tmp_path / "rng.safetensors", "test", expected="a test file")
    training.seed_everything(99)
    training.set_rng_state(checkpoint.unflatten(stored.meta["tree"], stored.tensors))
    assert (random.random(), np.random.normal(size=3).tolist(), torch.rand(3).tolist()) == expected


def test_files_are_plain_safetensors_with_named_tensors(real_files):
    from safetensors import safe_open

    vit = fovit.load_vit(real_files["vit"])
    with safe_open(str(real_files["vit"]), framework="pt") as reader:
        assert set(reader.keys()) == set(vit.state_dict())
        metadata = reader.metadata()
    assert metadata["format"] == "fovit" and metadata["kind"] == "vit"
    assert len(metadata["sha256"]) == 64


def test_every_header_length_reads_as_safetensors(tmp_path):
    """The first byte is the header length's low byte: 0x80 must not be mistaken for a pickle."""
    for pad in range(300):
        meta = {"pad": "x" * pad}
        path = checkpoint.save(tmp_path / "x.safetensors", "test", {"w": torch.ones(2)}, meta)
        if path.read_bytes()[:1] == b"\x80":
            break
    else:
        pytest.fail("no header length with the low byte 0x80 was produced")
    assert checkpoint.load(path, "test", expected="a test file").meta == meta


# --------------------------------------------------------------------------------------------------
# Checksums
# --------------------------------------------------------------------------------------------------


def test_every_changed_byte_is_an_error_naming_the_file(tmp_path):
    tensors = {"weight": torch.randn(3, 4), "count": torch.arange(5), "flag": torch.ones(3).bool()}
    path = checkpoint.save(
        tmp_path / "small.safetensors", "test", tensors, {"lr": 0.5, "n": [1, 2]}
    )
    original = path.read_bytes()
    assert checkpoint.load(path, "test", expected="x").meta == {"lr": 0.5, "n": [1, 2]}
    for position in range(len(original)):
        # the lowest bit, every bit, and a byte JSON would read as the same whitespace
        for flip in (0x01, 0xFF, original[position] ^ ord("\t")):
            damaged = bytearray(original)
            damaged[position] ^= flip or 0x02
            path.write_bytes(bytes(damaged))
            with pytest.raises(CheckpointError, match="small.safetensors"):
                checkpoint.load(path, "test", expected="x")


@pytest.mark.parametrize("where", ["header", "middle", "last"])
def test_a_flipped_byte_in_a_vit_file_is_refused(real_files, tmp_path, where):
    data = bytearray(real_files["vit"].read_bytes())
    header_len = int.from_bytes(data[:8], "little")
    position = {"header": 8 + header_len // 2, "middle": len(data) // 2, "last": len(data) - 1}
    data[position[where]] ^= 0x01
    path = tmp_path / "flipped.safetensors"
    path.write_bytes(bytes(data))
    with pytest.raises(CheckpointError, match="flipped.safetensors' is damaged"):
        fovit.load_vit(path)
    with pytest.raises(CheckpointError, match="flipped.safetensors' is damaged"):
        fovit.create_vit("vit_tiny", depth=1, weights=path)


def test_a_flipped_byte_in_a_training_checkpoint_falls_back_with_a_warning(tmp_path):
    model = nn.Linear(3, 2)
    manager = training.CheckpointManager(tmp_path, keep=3, model=model)
    for step in (2, 4):
        with torch.no_grad():
            model.weight.fill_(step)
        manager.save(step)
    newest = tmp_path / "step_00000004.safetensors"
    data = bytearray(newest.read_bytes())
    data[-3] ^= 0x10  # inside a weight
    newest.write_bytes(bytes(data))
    with pytest.raises(CorruptCheckpointError, match="step_00000004.safetensors' is damaged"):
        training.load_checkpoint(newest)
    with pytest.warns(UserWarning) as warned:
        restored = manager.restore()
    (message,) = [str(w.message) for w in warned]
    assert message.startswith("skipping checkpoint step_00000004.safetensors: '")
    assert (
        "is damaged" in message and "using step_00000002.safetensors, the newest intact" in message
    )
    assert restored["step"] == 2 and restored["path"].name == "step_00000002.safetensors"
    assert torch.equal(model.weight, torch.full((2, 3), 2.0))
    (tmp_path / "step_00000002.safetensors").write_bytes(b"")
    with pytest.raises(
        CorruptCheckpointError,
        match="no intact checkpoint.*4.safetensors. is damaged.*2.safetensors. is empty",
    ):
        manager.restore()


# --------------------------------------------------------------------------------------------------
# Damaged and foreign files
# --------------------------------------------------------------------------------------------------


def _bad_file(kind: str, real: Path, directory: Path) -> tuple[Path, str]:
    path = directory / f"bad_{kind}.safetensors"
    if kind == "empty":
        path.write_bytes(b"")
        return path, "is empty \\(0 bytes\\): expected"
    if kind == "truncated":
        path.write_bytes(real.read_bytes()[: real.stat().st_size // 2])
        return path, "is truncated"
    if kind == "truncated_header":
        path.write_bytes(real.read_bytes()[:40])
        return path, "is truncated"
    if kind == "random":
        path.write_bytes(np.random.default_rng(1).integers(1, 127, 4096, dtype=np.uint8).tobytes())
        return (
            path,
            "is not a fovit checkpoint \\(expected .*: a safetensors file written by fovit\\)",
        )
    path.write_text("model weights go here\n" * 20)
    return path, "is not a fovit checkpoint .* it is a text file"


@pytest.mark.parametrize("bad", ["empty", "truncated", "truncated_header", "random", "text"])
@pytest.mark.parametrize("loader", sorted(LOADERS))
def test_bad_files_say_which_file_and_what_was_expected(real_files, tmp_path, loader, bad):
    load, kind = LOADERS[loader]
    path, message = _bad_file(bad, real_files[kind], tmp_path)
    with pytest.raises(CheckpointError, match=f"{path.name}' {message}"):
        load(path)


@pytest.mark.parametrize("loader", sorted(LOADERS))
def test_a_file_of_another_kind_is_named_as_such(real_files, loader):
    load, kind = LOADERS[loader]
    other = "gaze" if kind != "gaze" else "vit"
    with pytest.raises(CheckpointError, match="is a fovit '.*' checkpoint, expected"):
        load(real_files[other])


def test_a_foreign_safetensors_file_is_named_as_such(tmp_path):
    from safetensors.torch import save_file

    save_file({"weight": torch.ones(2)}, tmp_path / "hub.safetensors")
    with pytest.raises(CheckpointError, match="safetensors file but not a fovit checkpoint"):
        fovit.load_vit(tmp_path / "hub.safetensors")
    assert torch.equal(
        checkpoint.read_state_dict(tmp_path / "hub.safetensors")["weight"], torch.ones(2)
    )


# --------------------------------------------------------------------------------------------------
# No code execution
# --------------------------------------------------------------------------------------------------


class _RunsCommand:
    """Unpickling this runs a shell command (what a malicious checkpoint does)."""

    def __init__(self, command: str) -> None:
        self.command = command

    def __reduce__(self):
        return (os.system, (self.command,))


def _crafted(path: Path, marker: Path, container: str) -> Path:
    payload = {"format": "fovit.vit/1", "kind": "gaze_policy", "x": _RunsCommand(f"touch {marker}")}
    path.parent.mkdir(parents=True, exist_ok=True)
    if container == "zip":
        torch.save(payload, path)  # torch.save's zip container, as old fovit files
    else:
        path.write_bytes(pickle.dumps(payload, protocol=2))  # a bare pickle
    return path


@pytest.mark.parametrize("container", ["zip", "pickle"])
@pytest.mark.parametrize("loader", sorted(LOADERS))
def test_a_crafted_pickle_runs_nothing_in_any_loader(tmp_path, loader, container):
    marker = tmp_path / "marker"
    path = _crafted(tmp_path / "evil.pt", marker, container)
    with pytest.raises(
        UnsafeCheckpointError,
        match="evil.pt' is an old pickle-based .pt checkpoint that cannot be loaded safely"
        ".*posix.system.*Re-create it",
    ):
        LOADERS[loader][0](path)
    assert not marker.exists()


def test_a_crafted_pickle_in_a_run_folder_runs_nothing(tmp_path):
    marker = tmp_path / "marker"
    _crafted(tmp_path / "policy_run" / "policy.pt", marker, "zip")
    _crafted(tmp_path / "gaze_run" / "gaze.pt", marker, "zip")
    _crafted(tmp_path / "mae_run" / "checkpoints" / "step_00000001.pt", marker, "zip")
    with pytest.raises(UnsafeCheckpointError, match="policy.pt"):
        GazePolicy.load(tmp_path / "policy_run")
    with pytest.raises(UnsafeCheckpointError, match="gaze.pt"):
        load_gaze_model(tmp_path / "gaze_run")
    with pytest.raises(CorruptCheckpointError, match="no intact.*step_00000001.pt' is an old pick"):
        mae.load_mae(tmp_path / "mae_run")
    with pytest.raises(training.RunError, match="cannot resume.*cannot be loaded safely"):
        training.RunFolder(tmp_path / "mae_run", resume=True)
    assert not marker.exists()


def test_the_eval_command_refuses_a_crafted_pickle_in_one_line(tmp_path):
    marker = tmp_path / "marker"
    run = tmp_path / "evil"
    _crafted(run / "policy.pt", marker, "zip")
    env = {**os.environ, "PYTHONPATH": str(ROOT), "OMP_NUM_THREADS": "1", "MUJOCO_GL": "egl"}
    result = subprocess.run(
        [sys.executable, "-m", "fovit_robot.eval", str(run)],
        env=env, capture_output=True, text=True, timeout=300,
    )  # fmt: skip
    assert result.returncode == 2, result.stderr[-2000:]
    assert "Traceback" not in result.stderr and not marker.exists()
    errors = [line for line in result.stderr.splitlines() if "error:" in line]
    assert len(errors) == 1 and errors[0].startswith("python -m fovit_robot.eval: error: ")
    assert (
        "policy.pt' is an old pickle-based .pt checkpoint that cannot be loaded safely" in errors[0]
    )


@pytest.mark.parametrize("bad", ["empty", "truncated", "random", "text", "missing"])
def test_the_eval_command_names_a_bad_policy_file_in_one_line(real_files, tmp_path, capsys, bad):
    from fovit_robot.eval import main

    run = tmp_path / "run"
    run.mkdir()
    if bad != "missing":
        path, message = _bad_file(bad, real_files["policy"], tmp_path)
        os.replace(path, run / "policy.safetensors")
    assert main([str(run), "--task", "CubeTransfer"]) == 2
    error = capsys.readouterr().err.strip().splitlines()[-1]
    assert error.startswith("python -m fovit_robot.eval: error: ")
    assert "policy.safetensors" in error and ("expected" in error or "truncated" in error)


def test_old_weights_only_files_still_load_with_a_warning(tmp_path):
    torch.manual_seed(0)
    vit = fovit.create_vit("vit_tiny", "foveated", depth=1).eval()
    torch.save(vit.checkpoint(), tmp_path / "vit.pt")  # what FoveatedViT.save wrote before
    unet = GazeUNet((48, 64), (8, 8, 8, 8, 8)).eval()
    torch.save({"kind": "gaze_unet", "config": unet.config(), "model": unet.state_dict()},
               tmp_path / "gaze.pt")  # fmt: skip
    policy = _tiny_policy().eval()
    (tmp_path / "run").mkdir()
    old_policy = {"kind": "gaze_policy", "config": policy.config.to_dict(), "step": 3}
    torch.save({**old_policy, "model": policy.state_dict()}, tmp_path / "run" / "policy.pt")
    with pytest.warns(UserWarning, match="old .pt format"):
        again = fovit.load_vit(tmp_path / "vit.pt").eval()
    images = torch.rand(2, 3, 64, 64)
    torch.testing.assert_close(again(images).features, vit(images).features, rtol=0, atol=0)
    with pytest.warns(UserWarning, match="old .pt format"):
        assert torch.equal(load_gaze_model(tmp_path / "gaze.pt").head.weight, unet.head.weight)
    with pytest.warns(UserWarning, match="old .pt format"):
        loaded = GazePolicy.load(tmp_path / "run")  # a run folder with only the old policy.pt
    for key, value in policy.state_dict().items():
        assert torch.equal(loaded.state_dict()[key], value), key


def test_old_files_are_refused_where_weights_only_is_not_safe(tmp_path, monkeypatch):
    torch.save(fovit.create_vit("vit_tiny", depth=1).checkpoint(), tmp_path / "vit.pt")
    monkeypatch.setattr(checkpoint, "_legacy_torch_ok", lambda: False)
    with pytest.raises(UnsafeCheckpointError, match="vit.pt'.*CVE-2025-32434"):
        fovit.load_vit(tmp_path / "vit.pt")


@pytest.mark.parametrize("command", ["mae export", "mae eval", "mae show", "gaze eval"])
def test_the_other_commands_name_a_bad_file_in_one_line(tmp_path, capsys, command):
    from fovit_robot.gaze.__main__ import main as gaze_main

    bad = tmp_path / "run" / "gaze.safetensors"
    bad.parent.mkdir()
    bad.write_text("not weights\n")
    (tmp_path / "run" / "run.json").write_text("{}")
    out = str(tmp_path / "out.png")
    argv = {
        "mae export": ["export", str(bad), "--out", str(tmp_path / "encoder.safetensors")],
        "mae eval": ["eval", str(bad)],
        "mae show": ["show", str(bad), "--out", out],
        "gaze eval": ["eval", str(tmp_path / "run")],
    }[command]
    status = gaze_main(argv) if command.startswith("gaze") else mae.main(argv)
    assert status == 2
    (error,) = capsys.readouterr().err.strip().splitlines()
    assert "error: " in error and "gaze.safetensors' is not a fovit checkpoint" in error
    assert "text file" in error


# --------------------------------------------------------------------------------------------------
# Any bytes at all: a CheckpointError or a missing file, never another exception
# --------------------------------------------------------------------------------------------------

_FUZZ = settings(max_examples=100, deadline=None, suppress_health_check=[HealthCheck.too_slow])


@_FUZZ
@given(data=st.binary(max_size=512))
def test_arbitrary_bytes_give_a_checkpoint_error(tmp_path_factory, data):
    path = tmp_path_factory.mktemp("fuzz") / "file.safetensors"
    path.write_bytes(data)
    with pytest.raises(CheckpointError, match="file.safetensors"):
        training.load_checkpoint(path)


@_FUZZ
@given(draw=st.data())
def test_damaged_real_files_give_a_checkpoint_error(real_files, tmp_path_factory, draw):
    kind = draw.draw(st.sampled_from(["vit", "gaze", "policy", "training"]))
    original = real_files[kind].read_bytes()
    damaged = bytearray(original)
    header_end = 8 + int.from_bytes(original[:8], "little")
    for _ in range(draw.draw(st.integers(1, 4))):
        # mostly in the header, where the structure is
        position = draw.draw(st.integers(0, header_end - 1) | st.integers(0, len(original) - 1))
        damaged[position] = draw.draw(st.integers(0, 255))
    cut = draw.draw(st.none() | st.integers(0, len(original)))
    damaged = bytes(damaged[:cut] if cut is not None else damaged)
    path = tmp_path_factory.mktemp("fuzz") / "file.safetensors"
    path.write_bytes(damaged)
    load = {
        "vit": fovit.load_vit,
        "gaze": load_gaze_model,
        "policy": GazePolicy.load,
        "training": training.load_checkpoint,
    }[kind]
    if damaged == original:
        load(path)  # an unchanged file loads
        return
    with pytest.raises(CheckpointError, match="file.safetensors"):
        load(path)


# --------------------------------------------------------------------------------------------------
# One checkpoint-kind helper for every saved object
# --------------------------------------------------------------------------------------------------


def test_every_saved_object_is_one_file_kind(real_files, tmp_path):
    """ViT, gaze UNet, policy and training checkpoints are each one ``FileKind``, and no module
    saves or loads fovit files around it (its kind, words and legacy reader live in one place)."""
    from fovit.vit import VIT_CHECKPOINT
    from fovit_robot.gaze.unet import GAZE_UNET_CHECKPOINT
    from fovit_robot.policy.modeling import POLICY_CHECKPOINT

    kinds = {
        "vit": VIT_CHECKPOINT,
        "gaze": GAZE_UNET_CHECKPOINT,
        "policy": POLICY_CHECKPOINT,
        "training": training.TRAINING_CHECKPOINT,
    }
    for name, kind in kinds.items():
        assert isinstance(kind, checkpoint.FileKind) and kind.legacy is not None
        stored = kind.load(real_files[name])
        assert stored.kind == kind.kind == checkpoint.file_kind(real_files[name])
        copy = kind.save(tmp_path / f"{name}.safetensors", stored.tensors, stored.meta)
        again = kind.load(copy)
        assert again.meta == stored.meta and again.tensors.keys() == stored.tensors.keys()
        for other in kinds.values():
            if other is not kind:
                with pytest.raises(CheckpointError, match=f"is a fovit {kind.kind!r} checkpoint"):
                    other.load(real_files[name])
        with pytest.raises(CheckpointError, match=f"fovit {kind.name} file without its 'nope'"):
            kind.meta_dict(stored, "nope")
    pattern = r"\bcheckpoint(_format)?\.(save|load)\("
    offenders = [
        str(path.relative_to(ROOT))
        for package in ("fovit", "fovit_robot")
        for path in (ROOT / package).rglob("*.py")
        if path.name != "checkpoint.py" and re.search(pattern, path.read_text())
    ]
    assert offenders == [], f"fovit files saved or loaded around a FileKind in {offenders}"


def test_a_file_kind_builds_only_what_its_tensors_account_for(real_files):
    from fovit.vit import VIT_CHECKPOINT, FoveatedViT, ViTConfig

    stored = VIT_CHECKPOINT.load(real_files["vit"])
    pattern = fovit.patterns.Pattern.from_dict(stored.meta["pattern"])
    built = VIT_CHECKPOINT.build(
        stored, lambda: FoveatedViT(pattern, ViTConfig.from_dict(stored.meta["config"]))
    )
    assert all(torch.equal(built.state_dict()[k], v) for k, v in stored.tensors.items())
    huge = {**stored.meta["config"], "embed_dim": 4096, "num_heads": 16}
    with pytest.raises(CheckpointError, match="describes a ViT larger than its tensors"):
        VIT_CHECKPOINT.build(stored, lambda: FoveatedViT(pattern, ViTConfig.from_dict(huge)))
    with pytest.raises(CheckpointError, match="holds an invalid ViT config: unknown ViT config"):
        VIT_CHECKPOINT.check(stored, lambda: FoveatedViT(pattern, ViTConfig.from_dict({"x": 1})))

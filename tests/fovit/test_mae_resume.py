"""MAE training as real processes: SIGKILL mid-run then --resume gives the uninterrupted loss curve;
torchrun with 2 CPU processes (gloo) keeps the ranks in agreement."""

from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
import torch

from fovit import mae, training

STEPS = 16


def _command(flags: list[str], out: Path, *extra: str) -> list[str]:
    """``python -m fovit.mae train`` of the tiny MAE (``flags``) on 40 synthetic images: 10 steps
    per epoch, so the runs cross an epoch boundary."""
    return ["train", "--out", str(out), *flags, "--pattern", "foveated", "--image-size", "64",
            "--synthetic-images", "40", "--threads", "1", "--device", "cpu", *extra]  # fmt: skip


def _env() -> dict[str, str]:
    root = str(Path(__file__).resolve().parents[2])
    return {**os.environ, "OMP_NUM_THREADS": "1", "PYTHONPATH": root}


def _steps(run: Path) -> dict[int, tuple[float, float]]:
    records = training.read_jsonl(run / "log.jsonl")
    return {r["step"]: (r["loss"], r["lr"]) for r in records if "loss" in r and "event" not in r}


def _kill_at(process: subprocess.Popen, run: Path, step: int, outcome: dict) -> None:
    """SIGKILL ``process`` as soon as its log shows ``step`` (runs in a thread)."""
    deadline = time.monotonic() + 240
    while process.poll() is None and time.monotonic() < deadline:
        if (run / "log.jsonl").exists() and max(_steps(run), default=0) >= step:
            process.send_signal(signal.SIGKILL)
            break
        time.sleep(0.01)
    outcome["returncode"] = process.wait()


def test_killed_run_resumes_with_the_same_loss_curve(tmp_path, tiny_mae_flags):
    """A training process is SIGKILLed after step 7 (checkpoints at 3 and 6); ``--resume`` redoes
    step 7 on. Its loss curve must equal, float for float, an uninterrupted run's (this process)."""
    args = ["--steps", str(STEPS), "--save-every", "3", "--workers", "1"]
    victim = subprocess.Popen(
        [sys.executable, "-m", "fovit.mae", *_command(tiny_mae_flags, tmp_path / "b", *args)],
        env=_env(),
        stderr=subprocess.DEVNULL,
    )
    outcome: dict = {}
    watcher = threading.Thread(target=_kill_at, args=(victim, tmp_path / "b", 7, outcome))
    watcher.start()
    threads = torch.get_num_threads()
    try:
        # the uninterrupted reference
        assert mae.main(_command(tiny_mae_flags, tmp_path / "a", *args)) == 0
        watcher.join()
        assert outcome["returncode"] == -signal.SIGKILL, "the run was not killed mid-way"
        killed_at = max(_steps(tmp_path / "b"))
        assert 7 <= killed_at < STEPS
        assert mae.main(_command(tiny_mae_flags, tmp_path / "b", *args, "--resume")) == 0
    finally:
        torch.set_num_threads(threads)
        if victim.poll() is None:
            victim.kill()

    reference, continued = _steps(tmp_path / "a"), _steps(tmp_path / "b")
    assert sorted(reference) == sorted(continued) == list(range(1, STEPS + 1))
    assert continued == reference  # the same floats at every step, before and after the kill
    final_a = training.load_checkpoint(
        tmp_path / "a" / "checkpoints" / f"step_{STEPS:08d}.safetensors"
    )
    final_b = training.load_checkpoint(
        tmp_path / "b" / "checkpoints" / f"step_{STEPS:08d}.safetensors"
    )
    for key, value in final_a["state"]["model"].items():
        assert torch.equal(value, final_b["state"]["model"][key]), key
    assert final_a["state"]["loader"] == final_b["state"]["loader"]


def test_torchrun_two_cpu_processes_agree(tmp_path, tiny_mae_flags):
    run = tmp_path / "ddp"
    command = [
        sys.executable,
        "-m",
        "torch.distributed.run",
        "--standalone",
        "--nproc-per-node",
        "2",
        "-m",
        "fovit.mae",
        *_command(tiny_mae_flags, run, "--steps", "3", "--workers", "0", "--save-every", "0"),
    ]
    result = subprocess.run(command, env=_env(), capture_output=True, text=True, timeout=300)
    assert result.returncode == 0, result.stderr[-3000:]
    records = training.read_jsonl(run / "log.jsonl")
    ranks = [r for r in records if r.get("event") == "ranks"]
    assert len(ranks) == 1 and ranks[0]["world_size"] == 2 and ranks[0]["agree"] is True
    assert ranks[0]["checksums"][0] == ranks[0]["checksums"][1]
    config = json.loads((run / "config.json").read_text())
    assert config["world_size"] == 2 and config["effective_batch"] == 8
    assert config["lr"] == 1.5e-4 * 8 / 256
    assert [r["step"] for r in records if "loss" in r and "event" not in r] == [1, 2, 3]
    final = training.load_checkpoint(run / "checkpoints" / "step_00000003.safetensors")
    assert final["world_size"] == 2 and len(final["rng"]) == 2
    assert not torch.equal(final["rng"][0]["torch"], final["rng"][1]["torch"])  # per-rank streams


def test_a_time_budget_ends_the_run_and_its_schedule(tmp_path, tiny_mae_flags):
    """--time-limit stops on the CPU clock before --steps; with --schedule time the cosine spans
    the budget (the lr has reached 0 at the end); a resume after the budget adds no step."""
    run = tmp_path / "run"
    args = ["--steps", "100000", "--save-every", "0", "--workers", "0", "--time-limit", "0.02",
            "--time-clock", "cpu", "--schedule", "time"]  # fmt: skip
    assert mae.main(_command(tiny_mae_flags, run, *args)) == 0
    rows = [r for r in training.read_jsonl(run / "log.jsonl") if "loss" in r]
    steps = rows[-1]["step"]
    assert 1 <= steps < 100000
    # The budget ends the run at the first step that crosses it, and the lr follows the cosine
    # over the budget: a step's lr is set from the seconds spent before it (the previous row's
    # train_s), so two consecutive steps after the warm-up give the same base lr, and the next
    # step's factor would be 0. Exact on the logged times, whatever this machine's load.
    budget_s = 0.02 * 60
    assert rows[-2]["train_s"] < budget_s <= rows[-1]["train_s"] and len(rows) >= 4

    def factor(seconds: float) -> float:
        return 0.5 * (1 + math.cos(math.pi * min(1.0, seconds / budget_s)))

    base = rows[-2]["lr"] / factor(rows[-3]["train_s"])
    assert rows[-1]["lr"] == pytest.approx(base * factor(rows[-2]["train_s"]), rel=1e-6)
    assert max(r["lr"] for r in rows) <= base * (1 + 1e-6) and factor(rows[-1]["train_s"]) == 0
    assert mae.main(_command(tiny_mae_flags, run, *args, "--resume")) == 0
    again = [r for r in training.read_jsonl(run / "log.jsonl") if "loss" in r]
    assert again[-1]["step"] == steps

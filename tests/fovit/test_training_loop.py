"""fovit.training.TrainLoop on a toy model: the steps, log rows and checkpoint cadence, the time
limit on a clock, an exact resume mid-run, and the hook between a step's log and its checkpoint."""

from __future__ import annotations

import math
from pathlib import Path

import pytest
import torch
from torch import nn
from torch.utils.data import Dataset

from fovit import training
from fovit.training import CheckpointManager, TimeBudget, TrainLoop, load_checkpoint, read_jsonl

RULES = training.ResumeRules(steps="steps", lrs=("lr",), free=("log_every",))


class Points(Dataset):
    """y = 3 x - 1 with noise drawn per sample from (epoch, index): 24 samples of (x, y)."""

    def __init__(self) -> None:
        self.epoch = 0

    def set_epoch(self, epoch: int) -> None:
        self.epoch = epoch

    def __len__(self) -> int:
        return 24

    def __getitem__(self, index: int) -> torch.Tensor:
        noise = training.sample_rng(0, self.epoch, index).normal(scale=0.1)
        x = index / 24
        return torch.tensor([x, 3 * x - 1 + noise], dtype=torch.float32)


class FakeClock:
    """A clock that advances ``tick`` seconds each time a step runs."""

    def __init__(self, tick: float) -> None:
        self.now, self.tick = 0.0, tick

    def __call__(self) -> float:
        return self.now


def _train(
    directory: Path,
    steps: int,
    *,
    resume: bool = False,
    every: int = 3,
    budget: TimeBudget | None = None,
    schedule: str = "steps",
    fail_at: int | None = None,
    hook: list | None = None,
    log_every: int = 2,
) -> TrainLoop:
    """A linear fit of :class:`Points` with dropout noise (so the global RNG matters), AdamW and a
    warm-up + cosine, run by a TrainLoop; ``fail_at`` raises inside that step (a killed run)."""
    run = training.RunFolder(directory, resume=resume)
    run.check_settings({"steps": steps, "lr": 0.05, "log_every": log_every}, RULES)
    torch.manual_seed(0)
    model = nn.Sequential(nn.Linear(1, 8), nn.Dropout(0.2), nn.Linear(8, 1))
    optimizer = torch.optim.AdamW(training.param_groups(model, 0.01), lr=0.05)
    budget = budget or TimeBudget()
    scheduler = training.lr_schedule(
        optimizer, schedule, warmup_steps=2, total_steps=steps, budget=budget
    )
    loader = training.ResumableLoader(Points(), 4, seed=0)
    loop = TrainLoop(
        run, total_steps=steps, budget=budget, log_every=log_every, checkpoint_every=every, keep=10,
        name="toy", model=model, optimizer=optimizer, scheduler=scheduler, loader=loader,
    )  # fmt: skip
    run.write_settings(run.settings)

    def step(batch: torch.Tensor, number: int) -> dict[str, float]:
        if number == fail_at:
            raise KeyboardInterrupt("killed")
        if isinstance(budget.timer, FakeClock):
            budget.timer.now += budget.timer.tick
        loss = (model(batch[:, :1]).squeeze(1) - batch[:, 1]).square().mean()
        lr = optimizer.param_groups[0]["lr"]
        training.optimizer_step(loss, optimizer, training.grad_scaler("cpu"), scheduler=scheduler)
        return {"loss": loss.item(), "lr": lr}

    def after_step(number: int, last: bool) -> None:
        hook.append((number, last))

    loop.run(
        step, loader, items=4, show=("loss",), after_step=None if hook is None else after_step,
        extra=None if hook is None else lambda: {"hooked": list(hook[-1])},
    )  # fmt: skip
    loop.close()
    return loop


def _losses(directory: Path) -> dict[int, float]:
    return {r["step"]: r["loss"] for r in read_jsonl(directory / "log.jsonl")}


def test_the_loop_runs_its_steps_logs_and_checkpoints_on_cadence(tmp_path, capsys):
    loop = _train(tmp_path, 7, every=3)
    assert loop.start == 0 and loop.step == 7
    rows = read_jsonl(tmp_path / "log.jsonl")
    assert [r["step"] for r in rows] == [2, 4, 6, 7]  # every 2 steps and the last
    assert set(rows[0]) == {"step", "loss", "lr"}
    steps = [CheckpointManager.step_of(p) for p in CheckpointManager(tmp_path / "checkpoints")
             .checkpoints()]  # fmt: skip
    assert steps == [3, 6, 7]  # every 3 steps and the last
    assert loop.last_checkpoint == tmp_path / "checkpoints" / "step_00000007.safetensors"
    extra = load_checkpoint(loop.last_checkpoint)["extra"]
    assert extra["run"] == {"steps": 7, "lr": 0.05, "log_every": 2}
    assert extra["train_seconds"] > 0 and extra["wall_seconds"] > 0
    assert "toy: process:" in capsys.readouterr().err
    assert _train(tmp_path, 7, resume=True).step == 7  # finished: no step more


def test_a_resume_mid_run_gives_the_uninterrupted_losses(tmp_path):
    reference = _train(tmp_path / "a", 10, every=3)
    with pytest.raises(KeyboardInterrupt):
        _train(tmp_path / "b", 10, every=3, fail_at=8)  # killed in step 8: checkpoint 6 stands
    resumed = _train(tmp_path / "b", 10, every=3, resume=True)
    assert resumed.start == 6 and resumed.step == 10
    assert _losses(tmp_path / "b") == _losses(tmp_path / "a")  # step 8's row is redone, once
    final = [load_checkpoint(t / "checkpoints" / "step_00000010.safetensors") for t in
             (tmp_path / "a", tmp_path / "b")]  # fmt: skip
    for name, value in final[0]["state"]["model"].items():
        assert torch.equal(value, final[1]["state"]["model"][name]), name
    assert reference.metrics == resumed.metrics


def test_a_time_limit_ends_the_run_and_a_resume_after_it_adds_no_step(tmp_path, capsys):
    budget = TimeBudget("cpu", limit_min=0.1, timer=FakeClock(tick=1.0))  # 6 s, 1 s a step
    loop = _train(tmp_path, 100, budget=budget, every=0)
    assert loop.step == 6 and budget.train_s == pytest.approx(6.0) and budget.spent
    assert "toy: time limit reached after 0.1 min (cpu) at step 6" in capsys.readouterr().err
    assert [r["step"] for r in read_jsonl(tmp_path / "log.jsonl")] == [2, 4, 6]
    checkpoint = load_checkpoint(tmp_path / "checkpoints" / "step_00000006.safetensors")
    assert checkpoint["extra"]["train_seconds"] == pytest.approx(6.0)
    again = _train(tmp_path, 100, resume=True, budget=TimeBudget("cpu", 0.1, timer=FakeClock(1)))
    assert again.start == again.step == 6  # the budget was spent: nothing more
    longer = TimeBudget("cpu", limit_min=0.15, timer=FakeClock(tick=1.0))  # 9 s
    assert _train(tmp_path, 100, resume=True, budget=longer).step == 9
    with pytest.raises(ValueError, match="clock must be one of"):
        TimeBudget("gpu")


def test_the_hook_runs_after_each_step_before_its_checkpoint(tmp_path):
    calls: list = []
    _train(tmp_path, 5, every=2, hook=calls)
    assert calls == [(1, False), (2, False), (3, False), (4, False), (5, True)]
    for step in (2, 4, 5):  # each checkpoint holds what the hook had set at its step
        path = tmp_path / "checkpoints" / f"step_{step:08d}.safetensors"
        assert load_checkpoint(path)["extra"]["hooked"] == [step, step == 5]


def test_a_time_schedule_resumes_at_the_lr_of_the_time_spent_not_at_its_peak(tmp_path):
    """BudgetCosine reads the budget when its state is restored: the first step after a resume
    runs at the lr of the seconds already spent (not, as with the budget restored after the
    schedule, at the lr of 0 seconds, its peak); from the next step on the lrs are the
    uninterrupted run's."""

    def budget() -> TimeBudget:
        return TimeBudget("cpu", limit_min=0.2, timer=FakeClock(tick=1.0))  # 12 s, 1 s a step

    def lrs(directory: Path) -> dict[int, float]:
        return {r["step"]: r["lr"] for r in read_jsonl(directory / "log.jsonl")}

    common = {"budget": None, "schedule": "time", "every": 3, "log_every": 1}
    _train(tmp_path / "a", 100, **{**common, "budget": budget()})
    with pytest.raises(KeyboardInterrupt):
        _train(tmp_path / "b", 100, **{**common, "budget": budget()}, fail_at=8)
    _train(tmp_path / "b", 100, **{**common, "budget": budget()}, resume=True)
    uninterrupted, resumed = lrs(tmp_path / "a"), lrs(tmp_path / "b")
    assert sorted(resumed) == sorted(uninterrupted) == list(range(1, 13))
    peak = 0.05
    cosine = 0.5 * (1 + math.cos(math.pi * 6 / 12))  # 6 of 12 s spent when step 7 starts
    assert resumed[7] == pytest.approx(peak * cosine) and resumed[7] < 0.9 * peak
    for step in (*range(1, 7), *range(8, 13)):
        assert resumed[step] == pytest.approx(uninterrupted[step], rel=1e-12), step

"""Shared training machinery: schedule, data order, checkpoints, logs, progress, EMA, AMP."""

from __future__ import annotations

import dataclasses
import io
import json
import math
import random
import re
from typing import Any

import numpy as np
import pytest
import torch
from torch import nn
from torch.utils.data import Dataset

from fovit import training
from fovit.training import (
    EMA,
    CheckpointManager,
    JsonlLogger,
    ProgressBar,
    ResumableLoader,
    WarmupCosine,
    cosine_schedule,
    get_rng_state,
    grad_scaler,
    load_checkpoint,
    optimizer_step,
    read_jsonl,
    sample_rng,
    seed_everything,
    set_rng_state,
)


class NoisyRange(Dataset):
    """Item i in epoch e: [i, 4 values from sample_rng(seed, e, i)] (an 'augmentation')."""

    def __init__(self, n: int, seed: int = 0) -> None:
        self.n, self.seed, self.epoch = n, seed, 0

    def __len__(self) -> int:
        return self.n

    def set_epoch(self, epoch: int) -> None:
        self.epoch = epoch

    def __getitem__(self, index: int) -> torch.Tensor:
        rng = sample_rng(self.seed, self.epoch, index)
        noise = torch.from_numpy(rng.normal(size=4).astype(np.float32))
        return torch.cat([torch.tensor([float(index)]), noise])


# -- schedule --------------------------------------------------------------------------------------


def test_warmup_cosine_shape():
    f = WarmupCosine(warmup_steps=4, total_steps=14, min_ratio=0.1)
    assert f(0) == pytest.approx(0.25)
    assert f(3) == pytest.approx(1.0)
    assert f(4) == pytest.approx(1.0)
    assert f(9) == pytest.approx(0.1 + 0.9 * 0.5)  # halfway through the cosine
    assert f(14) == pytest.approx(0.1)
    assert f(100) == pytest.approx(0.1)
    after = [f(s) for s in range(4, 15)]
    assert all(a >= b for a, b in zip(after, after[1:], strict=False))
    assert WarmupCosine(0, 10)(0) == pytest.approx(1.0)


def test_cosine_schedule_drives_lr_and_checks_args():
    param = nn.Parameter(torch.zeros(1))
    opt = torch.optim.SGD([param], lr=2.0)
    sched = cosine_schedule(opt, warmup_steps=2, total_steps=6)
    lrs = []
    for _ in range(6):
        lrs.append(opt.param_groups[0]["lr"])
        opt.step()
        sched.step()
    assert lrs[:2] == pytest.approx([1.0, 2.0])
    assert lrs[-1] < lrs[2]
    with pytest.raises(ValueError, match="warmup_steps"):
        WarmupCosine(11, 10)
    with pytest.raises(ValueError, match="total_steps"):
        WarmupCosine(0, 0)
    with pytest.raises(ValueError, match="min_ratio"):
        WarmupCosine(1, 10, min_ratio=2.0)


# -- RNG -------------------------------------------------------------------------------------------


def test_budget_cosine_spans_the_time_budget_not_steps():
    param = nn.Parameter(torch.zeros(1))
    optimizer = torch.optim.SGD([param], lr=0.2)
    elapsed = {"s": 0.0}
    schedule = training.BudgetCosine(optimizer, 4, budget_s=100.0, elapsed=lambda: elapsed["s"])
    assert optimizer.param_groups[0]["lr"] == pytest.approx(0.2 / 4)  # warm-up step 1 of 4
    lrs = []
    for seconds in (1.0, 2.0, 3.0, 50.0, 99.0, 100.0, 150.0):
        elapsed["s"] = seconds
        schedule.step()
        lrs.append(optimizer.param_groups[0]["lr"])
    warm = [min(1.0, (n + 1) / 4) for n in range(1, 8)]
    expected = [0.2 * w * 0.5 * (1 + math.cos(math.pi * min(1.0, t / 100))) for w, t in
                zip(warm, (1.0, 2.0, 3.0, 50.0, 99.0, 100.0, 150.0), strict=True)]  # fmt: skip
    assert lrs == pytest.approx(expected)
    assert lrs[3] == pytest.approx(0.1) and lrs[-1] == 0.0  # half-way: half; past the end: 0
    state = schedule.state_dict()
    fresh = torch.optim.SGD([param], lr=0.2)
    resumed = training.BudgetCosine(fresh, 4, budget_s=100.0, elapsed=lambda: 50.0)
    resumed.load_state_dict(state)
    assert resumed.steps == 7 and fresh.param_groups[0]["lr"] == pytest.approx(0.1)
    for bad in (dict(warmup_steps=-1), dict(budget_s=0.0), dict(budget_s=float("inf"))):
        args = {"warmup_steps": 1, "budget_s": 1.0, **bad}
        with pytest.raises(ValueError, match="BudgetCosine"):
            training.BudgetCosine(fresh, elapsed=lambda: 0.0, **args)


def test_budget_cosine_warms_up_over_seconds():
    param = nn.Parameter(torch.zeros(1))
    optimizer = torch.optim.SGD([param], lr=1.0)
    elapsed = {"s": 0.0}
    schedule = training.BudgetCosine(
        optimizer, 0, budget_s=100.0, elapsed=lambda: elapsed["s"], warmup_s=10.0
    )
    assert 0.0 < optimizer.param_groups[0]["lr"] <= 1e-3  # a first step, not a zero lr
    for seconds, warm in ((2.5, 0.25), (5.0, 0.5), (10.0, 1.0), (20.0, 1.0)):
        elapsed["s"] = seconds
        schedule.step()
        cosine = 0.5 * (1 + math.cos(math.pi * seconds / 100))
        assert optimizer.param_groups[0]["lr"] == pytest.approx(warm * cosine)
    with pytest.raises(ValueError, match="not both"):
        training.BudgetCosine(optimizer, 2, 1.0, lambda: 0.0, warmup_s=1.0)
    with pytest.raises(ValueError, match="warmup_s"):
        training.BudgetCosine(optimizer, 0, 1.0, lambda: 0.0, warmup_s=-1.0)


def test_rng_state_round_trip_all_generators():
    seed_everything(3)
    state = get_rng_state()
    first = (random.random(), np.random.rand(), torch.rand(1).item())
    set_rng_state(state)
    assert (random.random(), np.random.rand(), torch.rand(1).item()) == first
    assert sample_rng(1, 2, 3).integers(1 << 30) == sample_rng(1, 2, 3).integers(1 << 30)
    assert sample_rng(1, 2, 3).integers(1 << 30) != sample_rng(1, 2, 4).integers(1 << 30)
    with pytest.raises(ValueError, match="seed"):
        seed_everything(-1)
    with pytest.raises(TypeError, match="seed"):
        seed_everything(1.5)


# -- data order ------------------------------------------------------------------------------------


def _take(iterator, n):
    return [next(iterator) for _ in range(n)]


@pytest.mark.parametrize("num_workers", [0, 2])
def test_resumable_loader_continues_exactly_across_epochs(num_workers):
    data = NoisyRange(10)
    loader = ResumableLoader(data, 3, seed=5, num_workers=num_workers)
    assert loader.steps_per_epoch == 3  # drop_last
    reference = _take(iter(loader), 8)  # crosses two epoch boundaries

    first = ResumableLoader(NoisyRange(10), 3, seed=5, num_workers=num_workers)
    head = _take(iter(first), 4)
    saved = first.state_dict()
    assert saved["epoch"] == 1 and saved["batch_in_epoch"] == 1
    resumed = ResumableLoader(NoisyRange(10), 3, seed=5, num_workers=num_workers)
    resumed.load_state_dict(saved)
    tail = _take(iter(resumed), 4)
    for a, b in zip(reference, head + tail, strict=True):
        assert torch.equal(a, b)
    # different epochs: different order and different augmentation
    assert not torch.equal(reference[0], reference[3])


def test_resumable_loader_leaves_global_rng_alone_and_checks_size():
    torch.manual_seed(0)
    expected = torch.rand(3)
    torch.manual_seed(0)
    _take(iter(ResumableLoader(NoisyRange(10), 2)), 3)
    assert torch.equal(torch.rand(3), expected)
    with pytest.raises(ValueError, match="no full batch"):
        ResumableLoader(NoisyRange(3), 4)
    with pytest.raises(ValueError, match="batch_size"):
        ResumableLoader(NoisyRange(3), 0)


def test_resumable_loader_splits_ranks_disjointly():
    shares = []
    for rank in range(2):
        loader = ResumableLoader(NoisyRange(8), 2, num_replicas=2, rank=rank, seed=1)
        batches = _take(iter(loader), loader.steps_per_epoch)
        shares.append({int(v) for b in batches for v in b[:, 0]})
    assert len(shares[0]) == len(shares[1]) == 4 and not shares[0] & shares[1]


# -- checkpoints and exact resume ------------------------------------------------------------------


class TinyNet(nn.Module):
    def __init__(self) -> None:
        super().__init__()
        self.net = nn.Sequential(nn.Linear(5, 16), nn.GELU(), nn.Dropout(0.3), nn.Linear(16, 1))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.net(x + 0.1 * torch.randn_like(x)).square().mean()  # global-RNG noise + dropout


def _run(directory, total_steps, stop_after=None, resume=False):
    """Train TinyNet; returns the per-step losses (of this process's steps)."""
    seed_everything(0)
    model = TinyNet()
    opt = torch.optim.AdamW(model.parameters(), lr=1e-2)
    sched = cosine_schedule(opt, 2, total_steps)
    scaler = grad_scaler("cpu")
    ema = EMA(model, 0.9)
    loader = ResumableLoader(NoisyRange(10), 3, seed=1)
    ckpt = CheckpointManager(
        directory,
        every=2,
        keep=2,
        model=model,
        optimizer=opt,
        scheduler=sched,
        scaler=scaler,
        ema=ema,
        loader=loader,
    )
    step = 0
    if resume:
        step = ckpt.restore()["step"]
    losses = {}
    batches = iter(loader)
    while step < total_steps:
        loss = model(next(batches))
        optimizer_step(
            loss, opt, scaler, parameters=model.parameters(), clip_grad_norm=1.0, scheduler=sched
        )
        ema.update(model)
        step += 1
        losses[step] = loss.item()
        ckpt.maybe_save(step, final=step == total_steps, note="tiny")
        if stop_after is not None and step == stop_after:
            break
    return losses, model, ema


def test_checkpoint_resume_is_bit_exact(tmp_path):
    straight, model_a, ema_a = _run(tmp_path / "a", 9)
    partial, _, _ = _run(tmp_path / "b", 9, stop_after=5)  # last checkpoint at step 4
    resumed, model_b, ema_b = _run(tmp_path / "b", 9, resume=True)
    assert min(resumed) == 5  # step 5 is redone
    combined = {**partial, **resumed}
    assert combined == straight  # exact float equality, every step
    for a, b in zip(model_a.state_dict().values(), model_b.state_dict().values(), strict=True):
        assert torch.equal(a, b)
    for key in ema_a.shadow:
        assert torch.equal(ema_a.shadow[key], ema_b.shadow[key])
    names = [p.name for p in CheckpointManager(tmp_path / "b").checkpoints()]
    assert names == ["step_00000008.safetensors", "step_00000009.safetensors"]  # keep=2, final 9
    assert not [p for p in (tmp_path / "b").iterdir() if p.suffix == ".tmp"]


def test_a_run_in_the_old_pt_format_resumes_exactly(tmp_path):
    """Runs started before the safetensors format resume from their step_*.pt files, exactly."""
    straight, _, _ = _run(tmp_path / "a", 9)
    partial, _, _ = _run(tmp_path / "b", 9, stop_after=5)  # checkpoints at 2 and 4
    for path in CheckpointManager(tmp_path / "b").checkpoints():
        torch.save(load_checkpoint(path), path.with_suffix(".pt"))  # the old file, same content
        path.unlink()
    with pytest.warns(UserWarning, match="step_00000004.pt' in the old .pt format"):
        resumed, _, _ = _run(tmp_path / "b", 9, resume=True)
    assert {**partial, **resumed} == straight
    names = [p.name for p in CheckpointManager(tmp_path / "b").checkpoints()]
    assert names == ["step_00000008.safetensors", "step_00000009.safetensors"]


def test_checkpoint_errors(tmp_path):
    assert CheckpointManager(tmp_path / "none").restore() is None
    with pytest.raises(FileNotFoundError, match="does not exist"):
        load_checkpoint(tmp_path / "missing.safetensors")
    torch.save({"weights": torch.zeros(1)}, tmp_path / "other.pt")
    with pytest.raises(ValueError, match="other.pt' is a .pt file but not an old fovit checkpoint"):
        load_checkpoint(tmp_path / "other.pt")
    (tmp_path / "junk.pt").write_bytes(b"not a zip")
    with pytest.raises(ValueError, match="junk.pt' is not a fovit checkpoint.*text file"):
        load_checkpoint(tmp_path / "junk.pt")
    model = nn.Linear(2, 2)
    path = CheckpointManager(tmp_path / "c", model=model).save(1)
    opt = torch.optim.SGD(model.parameters(), lr=0.1)
    with pytest.raises(ValueError, match="no state for \\['optimizer'\\]"):
        CheckpointManager(tmp_path / "c", model=model, optimizer=opt).restore(path)
    with pytest.raises(
        ValueError, match="a model of another architecture.*weight \\(2, 2\\) saved"
    ):
        CheckpointManager(tmp_path / "c", model=nn.Linear(2, 3)).restore(path)
    with pytest.raises(TypeError, match="has no state_dict"):
        CheckpointManager(tmp_path, thing=object())
    with pytest.raises(ValueError, match="keep"):
        CheckpointManager(tmp_path, keep=0)


# -- trainer configs -------------------------------------------------------------------------------


@dataclasses.dataclass
class _Shape:
    height: int
    width: int

    def to_dict(self) -> dict[str, int]:
        return {"height": self.height, "width": self.width}


@dataclasses.dataclass
class _TinyConfig(training.RunConfig):
    out: str
    steps: int
    lr: float = 1e-3
    sizes: tuple[int, ...] = (8, 8)
    shape: Any = None
    device: str | None = None
    resume: bool = False

    def __post_init__(self) -> None:
        self.check_path("out")
        self.check_int("steps", minimum=1)
        self.check_number("lr", above=0.0, below=2.0)
        self.check_ints("sizes", 2, minimum=1)
        self.check_instance("shape", _Shape, optional=True)
        self.check_device("device")
        self.check_bool("resume")


def test_run_config_round_trips_and_gives_the_run_settings(tmp_path):
    config = _TinyConfig(out=tmp_path / "run", steps=3, lr=1, sizes=[4, 5], shape=_Shape(2, 3))
    assert config.out == str(tmp_path / "run") and config.sizes == (4, 5)
    assert isinstance(config.lr, float)  # an int lr is stored as the float it stands for
    values = config.to_dict()
    assert values["sizes"] == [4, 5] and values["shape"] == {"height": 2, "width": 3}
    assert json.loads(json.dumps(values)) == values  # JSON data
    assert _TinyConfig.from_dict(values) == config
    settings = config.settings(steps=6, samples=10)
    assert "out" not in settings and "resume" not in settings  # where and how, not what
    assert settings["steps"] == 6 and settings["samples"] == 10 and settings["lr"] == 1.0


@pytest.mark.parametrize(
    ("changes", "error", "message"),
    [
        ({"steps": 0}, ValueError, "_TinyConfig: steps must be an int >= 1, got 0"),
        ({"steps": True}, TypeError, "steps must be an int >= 1, got True"),
        ({"lr": 2.5}, ValueError, "lr must be a number > 0.0 and < 2.0, got 2.5"),
        ({"lr": float("nan")}, ValueError, "lr must be a number"),
        ({"lr": "0.1"}, TypeError, "lr must be a number"),
        ({"sizes": (1, 2, 3)}, ValueError, "sizes must be 2 ints >= 1, got \\(1, 2, 3\\)"),
        ({"sizes": "ab"}, TypeError, "sizes must be 2 ints"),
        ({"shape": {"height": 1}}, TypeError, "shape: .*width"),
        ({"shape": 3}, TypeError, "shape must be a _Shape, got 3"),
        ({"device": "gpu0"}, ValueError, "device must be None or a device name"),
        ({"resume": 1}, TypeError, "resume must be True or False"),
        ({"out": ""}, TypeError, "out must be a path"),
    ],
)
def test_run_config_validation_names_the_field(changes, error, message):
    with pytest.raises(error, match=message):
        _TinyConfig(**{"out": "run", "steps": 1, **changes})


def test_run_config_from_dict_refuses_unknown_and_missing_fields():
    with pytest.raises(ValueError, match="unknown fields \\['step'\\]"):
        _TinyConfig.from_dict({"out": "run", "step": 1})
    with pytest.raises(TypeError, match="missing required fields \\['steps'\\]"):
        _TinyConfig.from_dict({"out": "run"})
    with pytest.raises(TypeError, match="expected a mapping"):
        _TinyConfig.from_dict([("out", "run")])


# -- logs and progress -----------------------------------------------------------------------------


def test_jsonl_logger_appends_and_truncates(tmp_path):
    path = tmp_path / "run" / "log.jsonl"
    with JsonlLogger(path) as log:
        for step in range(1, 6):
            log.log(step=step, loss=torch.tensor(1.0 / step), lr=np.float32(0.5))
        log.log(event="done")
    with open(path, "a") as handle:
        handle.write('{"step": 6, "lo')  # a writer killed mid-line
    records = read_jsonl(path)
    assert [r.get("step") for r in records] == [1, 2, 3, 4, 5, None]
    assert records[1]["loss"] == pytest.approx(0.5)
    log = JsonlLogger(path)
    log.truncate_after(3)
    log.log(step=4, loss=0.0)
    assert [r.get("step") for r in read_jsonl(path)] == [1, 2, 3, None, 4]
    silent = JsonlLogger(tmp_path / "silent.jsonl", enabled=False)
    silent.log(step=1)
    assert not (tmp_path / "silent.jsonl").exists()


def test_progress_bar_lines_when_not_a_terminal():
    stream = io.StringIO()
    bar = ProgressBar(
        10, desc="mae", item_unit="img", stream=stream, enabled=True, line_interval_s=0
    )
    for _ in range(10):
        bar.update(1, items=32, loss=0.123456)
    bar.close()
    assert "\r" not in stream.getvalue()  # full lines for a log, never carriage-return redraws
    lines = stream.getvalue().strip().splitlines()
    assert len(lines) == 11  # a line per update (interval 0) and the final one
    assert lines[-1].startswith("mae") and "10/10" in lines[-1] and "loss=0.1235" in lines[-1]
    assert "img/s" in lines[-1] and "it/s" in lines[-1]
    assert re.search(r"\[\d\d:\d\d<\d\d:\d\d", lines[-1])  # [elapsed<remaining
    quiet = io.StringIO()
    bar = ProgressBar(10, stream=quiet, enabled=True, line_interval_s=3600)
    bar.update(5)
    assert quiet.getvalue() == ""  # no terminal: only periodic lines
    bar.close()
    assert len(quiet.getvalue().splitlines()) == 1 and "5/10" in quiet.getvalue()
    silent = io.StringIO()
    with ProgressBar(4, stream=silent, enabled=False, line_interval_s=0) as bar:
        bar.update(3, items=6, loss=1.0)
        bar.write("not shown")
    assert silent.getvalue() == "" and bar.count == 3


def test_progress_bar_redraws_on_a_terminal():
    class Terminal(io.StringIO):
        def isatty(self) -> bool:
            return True

    stream = Terminal()
    bar = ProgressBar(3, initial=1, stream=stream, enabled=True, min_interval_s=0)
    bar.update(1, items=4, loss=1.0)
    bar.write("a message")
    bar.update(1, items=4, loss=0.5)
    bar.close()
    text = stream.getvalue()
    assert text.count("\r") >= 3 and "a message\n" in text and text.endswith("\n")
    assert "3/3" in text and "loss=0.5" in text


# -- EMA and AMP -----------------------------------------------------------------------------------


def test_ema_average_swap_and_state():
    model = nn.Linear(1, 1, bias=False)
    with torch.no_grad():
        model.weight.fill_(0.0)
    ema = EMA(model, decay=0.5)
    with torch.no_grad():
        model.weight.fill_(1.0)
    ema.update(model)
    ema.update(model)
    assert ema.shadow["weight"].item() == pytest.approx(0.75)
    with ema.swapped_in(model):
        assert model.weight.item() == pytest.approx(0.75)
    assert model.weight.item() == 1.0
    other = EMA(nn.Linear(1, 1, bias=False), decay=0.9)
    other.load_state_dict(ema.state_dict())
    assert other.decay == 0.5 and other.shadow["weight"].item() == pytest.approx(0.75)
    with pytest.raises(ValueError, match="decay"):
        EMA(model, decay=1.0)
    with pytest.raises(ValueError, match="does not match"):
        EMA(nn.Linear(1, 1)).load_state_dict(ema.state_dict())


class _EmaModel(nn.Module):
    """Trainable and frozen parameters, a float buffer, an int buffer, a non-persistent one."""

    def __init__(self) -> None:
        super().__init__()
        self.trained = nn.Linear(3, 2)
        self.frozen = nn.Linear(2, 2).requires_grad_(False)
        self.register_buffer("running", torch.zeros(2))
        self.register_buffer("count", torch.zeros((), dtype=torch.long))
        self.register_buffer("scratch", torch.zeros(2), persistent=False)


def test_ema_fused_update_equals_the_formula_tensor_by_tensor():
    torch.manual_seed(0)
    model = _EmaModel()
    ema = EMA(model, decay=0.9)
    assert set(ema.shadow) == set(model.state_dict())  # non-persistent buffers are not averaged
    expected = {k: v.clone() for k, v in model.state_dict().items()}
    for step in range(5):
        with torch.no_grad():
            model.trained.weight.add_(torch.randn(2, 3))
            model.trained.bias.add_(1.0)
            model.running.add_(float(step))
            model.count.add_(1)
        ema.update(model)
        for name, value in model.state_dict().items():
            if value.is_floating_point() and not name.startswith("frozen."):
                expected[name] = 0.9 * expected[name] + 0.1 * value
            else:
                expected[name] = value.clone()
    for name, value in expected.items():
        torch.testing.assert_close(ema.shadow[name], value, rtol=1e-6, atol=1e-6, msg=name)
    # A frozen part is not averaged: its shadow is the live tensor, and swapping leaves it alone.
    assert ema.shadow["frozen.weight"].data_ptr() == model.frozen.weight.data_ptr()
    trained = model.trained.weight.detach().clone()
    with ema.swapped_in(model):
        torch.testing.assert_close(model.trained.weight, expected["trained.weight"])
    torch.testing.assert_close(model.trained.weight, trained)
    # Buffers replaced by .to() are followed (looked up by name on every update).
    model.to(torch.float64)
    with torch.no_grad():
        model.running.fill_(100.0)
    ema.update(model)
    torch.testing.assert_close(
        ema.shadow["running"], 0.9 * expected["running"] + 0.1 * torch.full((2,), 100.0)
    )
    # State round trip.
    other = EMA(_EmaModel(), decay=0.5)
    other.load_state_dict(ema.state_dict())
    assert other.num_updates == 6
    torch.testing.assert_close(other.shadow["trained.weight"], ema.shadow["trained.weight"])


def test_make_optimizer_is_fused_on_cpu_and_steps_like_the_unfused_one():
    torch.manual_seed(0)
    params = [nn.Parameter(torch.randn(64, 32)), nn.Parameter(torch.randn(32))]
    twins = [nn.Parameter(p.detach().clone()) for p in params]
    fused = training.make_optimizer(torch.optim.AdamW, params, "cpu", lr=1e-2, betas=(0.95, 0.999))
    plain = torch.optim.AdamW(twins, lr=1e-2, betas=(0.95, 0.999), fused=False, foreach=False)
    assert fused.param_groups[0]["fused"] is training.fused_supported(torch.optim.AdamW, "cpu")
    for _ in range(5):
        for a, b in zip(params, twins, strict=True):
            a.grad = torch.randn_like(a)
            b.grad = a.grad.clone()
        fused.step()
        plain.step()
    for a, b in zip(params, twins, strict=True):
        torch.testing.assert_close(a, b, rtol=1e-5, atol=1e-6)


def test_an_unfused_optimizer_checkpoint_resumes_into_a_fused_optimizer(tmp_path):
    torch.manual_seed(0)
    model = nn.Linear(4, 2)
    plain = torch.optim.AdamW(model.parameters(), lr=1e-2, fused=False)
    model(torch.randn(3, 4)).sum().backward()
    plain.step()
    CheckpointManager(tmp_path, model=model, optimizer=plain).save(1)
    fused = training.make_optimizer(torch.optim.AdamW, model.parameters(), "cpu", lr=1e-2)
    CheckpointManager(tmp_path, model=model, optimizer=fused).restore()
    # How it computes stays as built; what it holds (moments, step count) comes from the file.
    assert fused.param_groups[0]["fused"] is training.fused_supported(torch.optim.AdamW, "cpu")
    torch.testing.assert_close(
        fused.state[model.weight]["exp_avg"], plain.state[model.weight]["exp_avg"]
    )
    model(torch.randn(3, 4)).sum().backward()
    fused.step()  # the restored state works with the fused kernel
    assert float(fused.state[model.weight]["step"]) == 2.0


@pytest.mark.parametrize("pos_embed", ["slot", "geometry"])
def test_mae_weight_decay_groups_are_those_of_its_old_rule(pos_embed):
    """The MAE's groups from the models' no_weight_decay() are the ones the MAE trainer built
    from its own list before (no decay for 1-D parameters and these leaf names), in order."""
    from fovit.mae import MAE

    mae = MAE("vit_tiny", "foveated", decoder_width=32, decoder_depth=1, decoder_heads=2,
              depth=1, pos_embed=pos_embed)  # fmt: skip
    leaves = {"pos_embed", "registers", "mask_token", "decoder_pos", "decoder_register_pos"}
    named = list(mae.named_parameters())
    old_skip = [p for n, p in named if p.ndim <= 1 or n.rsplit(".", 1)[-1] in leaves]
    old_decay = [p for n, p in named if not (p.ndim <= 1 or n.rsplit(".", 1)[-1] in leaves)]
    groups = training.param_groups(mae, 0.05)
    assert [g["weight_decay"] for g in groups] == [0.05, 0.0]
    assert all("name" not in g for g in groups)
    assert [id(p) for p in groups[0]["params"]] == [id(p) for p in old_decay]
    assert [id(p) for p in groups[1]["params"]] == [id(p) for p in old_skip]
    declared = training.no_weight_decay_names(mae)
    expected = {"encoder.registers", "mask_token", "decoder_pos", "decoder_register_pos"}
    assert declared == expected | ({"encoder.pos_embed"} if pos_embed == "slot" else set())
    assert declared <= dict(named).keys()  # every declared name is a parameter


def test_param_groups_parts_frozen_parameters_and_no_decay():
    class Net(nn.Module):
        def __init__(self) -> None:
            super().__init__()
            self.body = nn.Linear(3, 4)
            self.token = nn.Parameter(torch.zeros(1, 4))
            self.head = nn.Sequential(nn.Linear(4, 4), nn.LayerNorm(4))
            self.frozen = nn.Linear(4, 4).requires_grad_(False)

        def no_weight_decay(self) -> set[str]:
            return {"token"}

    net = Net()
    parts = training.param_groups(net, 0.1, parts={"body": {"lr": 1e-5}}, rest="rest")
    assert [(g["name"], g["weight_decay"], g.get("lr")) for g in parts] == [
        ("body", 0.1, 1e-5), ("body.no_decay", 0.0, 1e-5), ("rest", 0.1, None),
        ("rest.no_decay", 0.0, None),
    ]  # fmt: skip
    assert parts[0]["params"] == [net.body.weight] and parts[1]["params"] == [net.body.bias]
    assert parts[2]["params"] == [net.head[0].weight]
    assert parts[3]["params"] == [net.token, net.head[0].bias, *net.head[1].parameters()]
    # Nothing to exempt (no weight decay, or exempt=False): one group per part, nothing frozen.
    trainable = [p for p in net.parameters() if p.requires_grad]
    for groups in (training.param_groups(net, 0.0), training.param_groups(net, 0.1, exempt=False)):
        assert len(groups) == 1 and groups[0]["params"] == trainable


def test_resolve_precision_picks_by_device_and_measurement(monkeypatch):
    from fovit.training import precision

    assert training.resolve_precision("auto", "cuda") == "fp16"
    assert training.resolve_precision("auto", "cuda", amp=False) == "fp32"
    assert training.resolve_precision("bf16", "cpu") == "bf16"  # asked for: as asked
    monkeypatch.setattr(precision, "cpu_has_native_bf16", lambda: False)
    monkeypatch.setattr(precision, "_bf16_pays", lambda shape: pytest.fail("probed without bf16"))
    assert training.resolve_precision("auto", "cpu") == "fp32"
    monkeypatch.setattr(precision, "cpu_has_native_bf16", lambda: True)
    for pays, expected in ((True, "bf16"), (False, "fp32")):
        monkeypatch.setattr(precision, "_bf16_pays", lambda shape, pays=pays: pays)
        assert training.resolve_precision("auto", "cpu") == expected
    with pytest.raises(ValueError, match="'fp8'"):
        training.resolve_precision("fp8", "cpu")
    with pytest.raises(ValueError, match="'fp16' needs CUDA"):
        training.resolve_precision("fp16", "cpu")
    assert precision.measure_matmul(32, 16, 8, torch.float32, seconds=0.01) > 0


def test_cpu_bf16_autocast_keeps_attention_in_fp32(monkeypatch):
    import fovit.layers as layers

    seen = []
    sdpa = layers.F.scaled_dot_product_attention

    def spy(q, k, v, **kwargs):
        seen.append((q.dtype, k.dtype, v.dtype))
        return sdpa(q, k, v, **kwargs)

    monkeypatch.setattr(layers.F, "scaled_dot_product_attention", spy)
    torch.manual_seed(0)
    block = layers.Block(16, 2)
    x = torch.randn(2, 5, 16)
    reference = block(x)
    with training.precision_autocast("cpu", "bf16"):
        out = block(x)
    assert seen == [(torch.float32,) * 3] * 2
    assert out.dtype == torch.float32  # the residual stream; the projections ran in bf16
    torch.testing.assert_close(out, reference, rtol=0.05, atol=0.05)
    out.sum().backward()
    assert block.attn.qkv.weight.grad.dtype == torch.float32
    with training.precision_autocast("cpu", "fp32"):
        assert block(x).dtype == torch.float32
    with pytest.raises(ValueError, match="precision"):
        training.precision_autocast("cpu", "half")
    assert not training.precision_scaler("cpu", "bf16").is_enabled()


def test_amp_helpers_are_inactive_on_cpu():
    assert not grad_scaler("cpu").is_enabled()
    with training.autocast("cpu"):
        assert torch.ones(2, 2).matmul(torch.ones(2, 2)).dtype == torch.float32


def test_init_distributed_single_process_and_bad_env(monkeypatch):
    for name in ("RANK", "WORLD_SIZE", "LOCAL_RANK"):
        monkeypatch.delenv(name, raising=False)
    info = training.init_distributed("cpu")
    assert (info.rank, info.world_size, info.is_main, info.backend) == (0, 1, True, None)
    model = nn.Linear(1, 1)
    assert training.wrap_ddp(model, info) is model
    assert training.all_reduce_mean(torch.tensor([2.0])).item() == 2.0
    monkeypatch.setenv("WORLD_SIZE", "2")
    monkeypatch.setenv("RANK", "2")
    with pytest.raises(ValueError, match="RANK must be in"):
        training.init_distributed("cpu")
    monkeypatch.setenv("RANK", "x")
    with pytest.raises(ValueError, match="integer"):
        training.init_distributed("cpu")
    assert math.isfinite(training.WarmupCosine(1, 2)(1))


def test_atomic_writes_get_the_umask_mode_and_leave_no_temporary(tmp_path):
    import os
    import stat

    from fovit.utils import atomic_write_text

    old = os.umask(0o022)
    try:
        path = atomic_write_text("hello", tmp_path / "sub" / "a.txt")
    finally:
        os.umask(old)
    assert path.read_text() == "hello"
    assert stat.S_IMODE(path.stat().st_mode) == 0o644  # not mkstemp's 0600
    assert sorted(p.name for p in path.parent.iterdir()) == ["a.txt"]


def test_progress_bar_with_unknown_total_shows_count_and_rate_but_no_eta():
    stream = io.StringIO()
    bar = ProgressBar(None, initial=2, desc="train", unit="step", stream=stream, enabled=True)
    for _ in range(3):
        bar.update(1, items=8, loss=0.5, budget="0.1/30 min")
    bar.close()
    line = stream.getvalue().strip().splitlines()[-1]
    assert line.startswith("train") and "5step" in line.replace(" ", "")
    assert "budget=0.1/30 min" in line and "step/s" in line and "%" not in line
    assert not re.search(r"<\d\d:\d\d", line)  # no remaining time for an unknown total
    with pytest.raises(ValueError, match="total and initial"):
        ProgressBar(-1)

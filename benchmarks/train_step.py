"""A policy training step on one CPU thread: where its time goes and how close it is to the matmuls.

    python benchmarks/train_step.py                          # fine, coarse, fov-act, fov-unet
    python benchmarks/train_step.py --variants fov-act --steps 6
    python benchmarks/train_step.py --precision bf16         # the optimised step in bf16 autocast
    python benchmarks/train_step.py --compile                # also torch.compile of the loss
    python benchmarks/train_step.py --json step.json

For each variant (``cpu`` preset, batch 32, 240x320 frames from a synthetic dataset), in one
process, steps alternate between two trainers built with the same weights and data:

- **baseline**: the policy trainer's step as it was before its throughput work (fovit 41404b9),
  reproduced here: unfused AdamW, an EMA that builds ``state_dict()`` and lerps tensor by tensor
  every step, the DataLoader's default collate re-stacking the dataset's already gathered batch,
  ImageNet normalisation in two passes over the frame (a [0, 1] copy, then ``(x - mean) / std``),
  and fov-unet's cached gaze served sample by sample;
- **optimised**: the trainer's own pieces (:class:`fovit_robot.train.PolicyStep`, its loader,
  optimizer, EMA and gaze cache).

Time is this process's CPU time (``time.process_time``), so other jobs on the machine change the
figures less than wall time would; alternating the two steps keeps what remains from favouring
either. Printed per variant and trainer: ms per step (median), samples/s, GFLOP per step (counted by
:func:`fovit.profile.count_flops`: matmuls, attention, LayerNorm), GFLOP/s, and the **matmul
ceiling**: the time the step's own matmuls (every mm/addmm/bmm of one step, recorded with their
shapes) take alone at the speed this CPU reaches on each shape, fp32 and bf16, and the step's share
of it. Then a breakdown of both steps (data, normalisation, foveation, ViT, Q-Former, flow and
loss, backward, clipping, optimizer, EMA) from hooks on the real modules.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import statistics
import tempfile
import time
from collections import defaultdict
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import torch
from torch.utils._python_dispatch import TorchDispatchMode
from torch.utils.data import DataLoader

from fovit import training
from fovit.profile import count_flops
from fovit.training.precision import measure_matmul
from fovit_robot.data import EpisodeDataset
from fovit_robot.data.synthetic import make_synthetic_dataset
from fovit_robot.policy import GazePolicy, make_config
from fovit_robot.train import GazeCacheDataset, PolicyStep, build_optimizer

VARIANTS = ("fine", "coarse", "fov-act", "fov-unet")
CLOCK = time.process_time
aten = torch.ops.aten


# ------------------------------------------------------------------------------------- baseline
class StateDictEMA:
    """The EMA as the trainer had it: ``state_dict()`` and one lerp per tensor, every update."""

    def __init__(self, model: torch.nn.Module, decay: float) -> None:
        self.decay = decay
        self.shadow = {k: v.detach().clone() for k, v in model.state_dict().items()}

    @torch.no_grad()
    def update(self, model: torch.nn.Module) -> None:
        for name, value in model.state_dict().items():
            shadow = self.shadow[name]
            if shadow.is_floating_point():
                shadow.lerp_(value.detach().to(shadow.dtype), 1.0 - self.decay)
            else:
                shadow.copy_(value)


class SampleBySampleGaze(torch.utils.data.Dataset):
    """The gaze cache as it was: no batched path, so the DataLoader gathers sample by sample."""

    def __init__(self, cached: GazeCacheDataset) -> None:
        self.cached = cached

    def __len__(self) -> int:
        return len(self.cached)

    def __getitem__(self, index: int) -> dict[str, Any]:
        return self.cached[index]


def _two_pass_normalisation(policy: GazePolicy) -> None:
    """Give ``policy`` the old normalisation: a [0, 1] copy of the frame, then (x - mean) / std."""
    mean = -policy.image_shift / policy.image_scale
    std = 1.0 / policy.image_scale

    def normalized(batch: dict[str, torch.Tensor]) -> torch.Tensor:
        return (policy._raw_images(batch) - mean) / std

    policy._normalized_images = normalized


class BaselineLoader:
    """Endless batches from a DataLoader with the default collate (what ResumableLoader did)."""

    def __init__(self, dataset: torch.utils.data.Dataset, batch_size: int, seed: int) -> None:
        self.loader = DataLoader(
            dataset,
            batch_size=batch_size,
            shuffle=True,
            drop_last=True,
            generator=torch.Generator().manual_seed(seed),
        )

    def __iter__(self) -> Iterator[dict[str, torch.Tensor]]:
        while True:
            yield from self.loader


# -------------------------------------------------------------------------------------- trainers
class Trainer:
    """A policy, its optimizer/schedule/EMA, a loader and one ``step()``."""

    def __init__(
        self,
        variant: str,
        dataset: EpisodeDataset,
        gaze: torch.Tensor | None,
        batch_size: int,
        baseline: bool,
        precision: str,
        compile_loss: bool = False,
    ) -> None:
        config = make_config(variant, "cpu")
        torch.manual_seed(0)
        unet = None
        if config.gaze_source == "unet":
            from fovit_robot.gaze import GazeUNet

            unet = GazeUNet(decoder_channels=(64, 32, 16, 16, 8))
        self.policy = GazePolicy(config, stats=dataset.stats, gaze_model=unet).train()
        data: torch.utils.data.Dataset = dataset
        if gaze is not None:
            data = GazeCacheDataset(dataset, gaze)
        self.optimizer = build_optimizer(self.policy, 3e-4, 3e-4, 1e-6)
        scheduler = training.cosine_schedule(self.optimizer, 100, 100_000)
        if baseline:
            _two_pass_normalisation(self.policy)
            groups = self.policy.trainable_parameter_groups()
            self.optimizer = torch.optim.AdamW(
                [{"params": groups["vit"]}, {"params": groups["head"]}],
                lr=3e-4, betas=(0.95, 0.999), weight_decay=1e-6, fused=False, foreach=False,
            )  # fmt: skip
            scheduler = training.cosine_schedule(self.optimizer, 100, 100_000)
            self.ema: Any = StateDictEMA(self.policy, 0.99)
            if gaze is not None:
                data = SampleBySampleGaze(data)
            self.batches = iter(BaselineLoader(data, batch_size, seed=0))
        else:
            self.ema = training.EMA(self.policy, 0.99)
            loader = training.ResumableLoader(
                data, batch_size, seed=0, collate_fn=EpisodeDataset.collate
            )
            self.batches = iter(loader)
        if compile_loss:  # forward() calls self.compute_loss: the compiled one from here on
            self.policy.compute_loss = torch.compile(self.policy.compute_loss)  # type: ignore
        self.step_fn = PolicyStep(
            self.policy, self.optimizer, scheduler, training.precision_scaler("cpu", precision),
            self.ema, precision, grad_clip=1.0,
        )  # fmt: skip
        self.precision = precision

    def step(self) -> None:
        self.step_fn(next(self.batches))


# ---------------------------------------------------------------------------- matmul ceiling
class MatmulShapes(TorchDispatchMode):
    """Records (batch, rows, inner, cols) of every mm / addmm / bmm / baddbmm dispatched."""

    def __init__(self) -> None:
        super().__init__()
        self.counts: dict[tuple[int, int, int, int], int] = defaultdict(int)

    def __torch_dispatch__(self, func, types, args=(), kwargs=None):
        packet = getattr(func, "overloadpacket", None)
        if packet in (aten.mm, aten.addmm, aten.bmm, aten.baddbmm):
            a, b = (args[1], args[2]) if packet in (aten.addmm, aten.baddbmm) else args[:2]
            if a.dim() == 2:
                self.counts[(1, a.shape[0], a.shape[1], b.shape[1])] += 1
            else:
                self.counts[(a.shape[0], a.shape[1], a.shape[2], b.shape[2])] += 1
        return func(*args, **(kwargs or {}))


def _bmm_gflops(batch: int, rows: int, inner: int, cols: int, dtype: torch.dtype) -> float:
    if batch == 1:
        return measure_matmul(rows, inner, cols, dtype, seconds=0.05)
    a, b = torch.randn(batch, rows, inner).to(dtype), torch.randn(batch, inner, cols).to(dtype)
    torch.bmm(a, b)
    count, start = 0, CLOCK()
    while count < 3 or CLOCK() - start < 0.05:
        torch.bmm(a, b)
        count += 1
    return 2.0 * batch * rows * inner * cols * count / (CLOCK() - start) / 1e9


def matmul_ceiling(shapes: dict[tuple[int, int, int, int], int], bf16: bool) -> dict[str, float]:
    """Seconds the recorded matmuls take alone, fp32 (and bf16), at speeds measured per shape."""
    result = {"matmul_gflop": 0.0, "fp32_s": 0.0}
    if bf16:
        result["bf16_s"] = 0.0
    for (batch, rows, inner, cols), count in shapes.items():
        gflop = 2.0 * batch * rows * inner * cols * count / 1e9
        result["matmul_gflop"] += gflop
        result["fp32_s"] += gflop / _bmm_gflops(batch, rows, inner, cols, torch.float32)
        if bf16:
            result["bf16_s"] += gflop / _bmm_gflops(batch, rows, inner, cols, torch.bfloat16)
    return result


# --------------------------------------------------------------------------------- breakdown
@contextlib.contextmanager
def _phase_hooks(trainer: Trainer, marks: dict[str, float]) -> Iterator[None]:
    """Record the CPU time at the start (``name<``) and end (``name>``) of the modules, the
    backward pass, the optimizer step and the EMA update of one step."""
    policy = trainer.policy
    handles = []

    def mark(label: str) -> Callable[..., None]:
        def record(*_: Any) -> None:  # returns None: a pre-hook's return value replaces inputs
            marks.setdefault(label, CLOCK())

        return record

    for label, module in (
        ("foveation", policy.vit.foveator),
        ("vit", policy.vit),
        ("qformer", policy.qformer),
        ("flow", policy.flow),
    ):
        handles.append(module.register_forward_pre_hook(mark(label + "<")))
        handles.append(module.register_forward_hook(mark(label + ">")))
    handles.append(trainer.optimizer.register_step_pre_hook(mark("opt<")))
    handles.append(trainer.optimizer.register_step_post_hook(mark("opt>")))
    update, backward = trainer.ema.update, torch.Tensor.backward

    def timed_update(model: torch.nn.Module) -> None:
        mark("ema<")()
        update(model)
        mark("ema>")()

    def timed_backward(self: torch.Tensor, *args: Any, **kwargs: Any) -> None:
        mark("backward<")()
        backward(self, *args, **kwargs)
        mark("backward>")()

    trainer.ema.update = timed_update
    torch.Tensor.backward = timed_backward  # type: ignore[method-assign]
    try:
        yield
    finally:
        trainer.ema.update = update
        torch.Tensor.backward = backward  # type: ignore[method-assign]
        for handle in handles:
            handle.remove()


def breakdown(trainer: Trainer, steps: int) -> dict[str, float]:
    """Mean ms per phase of the trainer's real step over ``steps`` steps."""
    totals: dict[str, float] = defaultdict(float)
    for _ in range(steps):
        marks: dict[str, float] = {}
        with _phase_hooks(trainer, marks):
            start = CLOCK()
            batch = next(trainer.batches)
            marks["data>"] = CLOCK()
            trainer.step_fn(batch)
            end = CLOCK()
        phases = {
            "data": marks["data>"] - start,
            "normalise + gaze": marks["foveation<"] - marks["data>"],
            "foveation": marks["foveation>"] - marks["foveation<"],
            "ViT": marks["vit>"] - marks["foveation>"],
            "Q-Former + proprio": marks["flow<"] - marks["vit>"],
            "flow + loss": marks["backward<"] - marks["flow<"],
            "backward": marks["backward>"] - marks["backward<"],
            "clip": marks["opt<"] - marks["backward>"],
            "optimizer": marks["opt>"] - marks["opt<"],
            "EMA": marks["ema>"] - marks["ema<"],
        }
        phases["other"] = (end - start) - sum(phases.values())
        for name, seconds in phases.items():
            totals[name] += seconds
    return {name: 1e3 * seconds / steps for name, seconds in totals.items()}


# ------------------------------------------------------------------------------------------- run
def run_variant(
    variant: str,
    dataset: EpisodeDataset,
    args: argparse.Namespace,
) -> dict[str, Any]:
    gaze = None
    if variant == "fov-unet":  # a fixed stand-in for the frozen UNet's cached gaze
        gaze = dataset[: len(dataset)]["observation.gaze"].clone()
    trainers = {
        "baseline": Trainer(variant, dataset, gaze, args.batch, True, "fp32"),
        "optimised": Trainer(variant, dataset, gaze, args.batch, False, "fp32"),
    }
    if args.precision == "bf16":
        trainers["optimised bf16"] = Trainer(variant, dataset, gaze, args.batch, False, "bf16")
    if args.compile:
        trainers["optimised + compile"] = Trainer(
            variant, dataset, gaze, args.batch, False, "fp32", compile_loss=True
        )
        start = CLOCK()
        trainers["optimised + compile"].step()
        compile_s = CLOCK() - start
    times: dict[str, list[float]] = {name: [] for name in trainers}
    for round_ in range(args.warmup + args.steps):
        for name, trainer in trainers.items():
            start = CLOCK()
            trainer.step()
            if round_ >= args.warmup:
                times[name].append(CLOCK() - start)

    optimised = trainers["optimised"]
    batch = next(optimised.batches)
    with MatmulShapes() as shapes:
        optimised.step_fn(batch)
    ceilings = matmul_ceiling(shapes.counts, bf16=not args.no_bf16_ceiling)
    flops = count_flops(optimised.step_fn, next(optimised.batches)).flops / 1e9

    rows = {}
    for name, values in times.items():
        seconds = statistics.median(values)
        rows[name] = {
            "ms_per_step": 1e3 * seconds,
            "samples_per_s": args.batch / seconds,
            "gflop_per_step": flops,
            "gflop_per_s": flops / seconds,
            "fp32_ceiling_share": ceilings["fp32_s"] / seconds,
        }
    result: dict[str, Any] = {
        "variant": variant,
        "batch": args.batch,
        "rows": rows,
        "speedup": rows["baseline"]["ms_per_step"] / rows["optimised"]["ms_per_step"],
        "matmul_gflop": ceilings["matmul_gflop"],
        "fp32_ceiling_ms": 1e3 * ceilings["fp32_s"],
    }
    if "bf16_s" in ceilings:
        result["bf16_ceiling_ms"] = 1e3 * ceilings["bf16_s"]
    if args.compile:
        result["compile_cpu_s"] = compile_s
    result["breakdown_ms"] = {
        name: breakdown(trainers[name], args.breakdown_steps) for name in ("baseline", "optimised")
    }
    return result


def print_variant(result: dict[str, Any]) -> None:
    variant, batch = result["variant"], result["batch"]
    ceiling = f"fp32 {result['fp32_ceiling_ms']:.0f} ms"
    if "bf16_ceiling_ms" in result:
        ceiling += f", bf16 {result['bf16_ceiling_ms']:.0f} ms"
    print(
        f"\n{variant}, batch {batch}: matmuls {result['matmul_gflop']:.1f} GFLOP of "
        f"{next(iter(result['rows'].values()))['gflop_per_step']:.1f}; matmul ceiling {ceiling}"
    )
    print(f"  {'trainer':22s} {'ms/step':>9s} {'samples/s':>10s} {'GFLOP/s':>8s} {'ceiling':>8s}")
    for name, row in result["rows"].items():
        print(
            f"  {name:22s} {row['ms_per_step']:9.0f} {row['samples_per_s']:10.1f} "
            f"{row['gflop_per_s']:8.1f} {100 * row['fp32_ceiling_share']:7.0f}%"
        )
    print(f"  speedup (baseline / optimised): {result['speedup']:.2f}x")
    if "compile_cpu_s" in result:
        print(f"  compile: {result['compile_cpu_s']:.0f} s of CPU for the first compiled step")
    for name, phases in result["breakdown_ms"].items():
        parts = ", ".join(f"{phase} {ms:.0f}" for phase, ms in phases.items())
        print(f"  {name} step, ms: {parts}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--variants", nargs="+", default=list(VARIANTS), choices=VARIANTS)
    parser.add_argument("--batch", type=int, default=32)
    parser.add_argument("--steps", type=int, default=8, help="timed steps per trainer")
    parser.add_argument("--warmup", type=int, default=2, help="untimed steps per trainer first")
    parser.add_argument("--breakdown-steps", type=int, default=3)
    parser.add_argument("--precision", choices=("fp32", "bf16"), default="fp32",
                        help="bf16: also time the optimised step under bf16 autocast")  # fmt: skip
    parser.add_argument("--compile", action="store_true", help="also torch.compile the loss")
    parser.add_argument(
        "--no-bf16-ceiling",
        action="store_true",
        help="skip timing bf16 matmuls (slow on CPUs without native bf16)",
    )
    parser.add_argument("--json", type=Path, default=None, help="write the results here")
    args = parser.parse_args()
    torch.set_num_threads(1)
    from fovit.training.precision import cpu_has_native_bf16

    print(
        f"torch {torch.__version__}, 1 thread, CPU capability "
        f"{torch.backends.cpu.get_cpu_capability()}, native bf16: {cpu_has_native_bf16()}; "
        f"process CPU time, median of {args.steps} alternating steps"
    )
    results = []
    with tempfile.TemporaryDirectory() as tmp:
        root = make_synthetic_dataset(Path(tmp) / "data", episodes=8, frames=60)
        dataset = EpisodeDataset(root, 16, image_dtype="uint8", progress=False)
        for variant in args.variants:
            result = run_variant(variant, dataset, args)
            print_variant(result)
            results.append(result)
    if args.json is not None:
        from fovit.utils import atomic_write_text

        atomic_write_text(json.dumps(results, indent=2) + "\n", args.json)
        print(f"\nwrote {args.json}")


if __name__ == "__main__":
    main()

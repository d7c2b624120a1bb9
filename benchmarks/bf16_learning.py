"""Does bf16 autocast hurt learning? fp32 and bf16 loss curves of the same runs, on any CPU.

    python benchmarks/bf16_learning.py curves --data DATA --out RUNS   # 500 steps, seeds 0 and 1
    python benchmarks/bf16_learning.py curves --data DATA --out RUNS --steps 200 --seeds 0
    python benchmarks/bf16_learning.py train -- --data DATA --out RUN --precision bf16 ...
    python benchmarks/bf16_learning.py check                            # emulation vs real bf16
    python benchmarks/bf16_learning.py success --data DATA --gaze-model GAZE --out RUNS

``success`` trains fov-unet for 30 CPU-minutes in fp32 (the Table III grid's cell: cosine over the
budget), then in bf16 for the same number of steps (cosine over those steps), and evaluates both
final EMA policies on the same 50 seeded episodes (``python -m fovit_robot.eval``'s defaults).

``curves`` trains the same policy (``fov-act``, ``cpu`` preset, batch 32, lr 3e-4, warm-up 100) with
``--precision fp32`` and ``--precision bf16`` for each seed, then prints and writes
(``--results``: JSON and a PNG chart) the loss curves side by side: the mean of the last 100 logged
losses per run, the bf16 - fp32 gap per seed, and the fp32 seed-to-seed gap for scale. ``train``
runs ``python -m fovit_robot.train`` with the given arguments in this process.

On a CPU without native bf16 (AVX2 only), real bf16 matmuls are emulated by oneDNN 20-70x slower
than fp32, which makes hundreds of steps impractical. Both commands then run bf16 with the matmuls
*emulated at fp32 speed*: every mm / addmm / bmm / baddbmm that autocast sends with bf16 operands
is computed from those (already bf16-rounded) operands in fp32 and its result rounded to bf16, which
is what a bf16 GEMM with fp32 accumulation returns (up to the order of the additions). Everything
else is real: autocast's casting rules, bf16 element-wise ops, the backward pass in bf16, fp32
master weights. ``check`` compares the emulation with real bf16 on a small policy. Only the
arithmetic is emulated, not the speed: ``benchmarks/train_step.py --precision bf16`` measures that.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import statistics
import sys
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import torch
from torch.utils._python_dispatch import TorchDispatchMode

aten = torch.ops.aten
MATMULS = (aten.mm, aten.addmm, aten.bmm, aten.baddbmm)


class EmulatedBf16Matmuls(TorchDispatchMode):
    """Compute bf16 matmuls from their bf16 operands in fp32, rounding the result to bf16."""

    def __torch_dispatch__(self, func, types, args=(), kwargs=None):
        kwargs = kwargs or {}
        packet = getattr(func, "overloadpacket", None)
        if packet in MATMULS and any(
            torch.is_tensor(a) and a.dtype == torch.bfloat16 for a in args
        ):
            widened = [a.float() if torch.is_tensor(a) else a for a in args]
            out = kwargs.pop("out", None)
            result = func(*widened, **kwargs).to(torch.bfloat16)
            if out is not None:
                return out.copy_(result)
            return result
        return func(*args, **kwargs)


@contextlib.contextmanager
def bf16_arithmetic() -> Iterator[str]:
    """Real bf16 where the CPU has it natively, else :class:`EmulatedBf16Matmuls`; yields which."""
    from fovit.training.precision import cpu_has_native_bf16

    if cpu_has_native_bf16():
        yield "native"
        return
    with EmulatedBf16Matmuls():
        yield "emulated"


def check() -> float:
    """Largest relative difference of loss and gradients, emulated vs real bf16, small policy."""
    from fovit.training import precision_autocast
    from fovit_robot.policy import GazePolicy, make_config

    config = make_config(
        "fov-act", "cpu", vit_depth=2, width=64, depth=1, num_heads=2, num_queries=4,
        qformer_layers=2, timestep_dim=16, timestep_hidden=32, image_size=[96, 128],
    )  # fmt: skip
    torch.manual_seed(0)
    policy = GazePolicy(config).train()
    batch = {
        config.image_key: torch.randint(0, 256, (4, 3, 96, 128), dtype=torch.uint8),
        config.state_key: torch.randn(4, 21),
        "observation.gaze": torch.rand(4, 2) * 2 - 1,
        "action": torch.randn(4, config.chunk_size, 21),
        "action.gaze": torch.rand(4, config.chunk_size, 2) * 2 - 1,
        "action_is_pad": torch.zeros(4, config.chunk_size, dtype=torch.bool),
    }
    results = []
    for emulate in (False, True):
        policy.zero_grad(set_to_none=True)
        with EmulatedBf16Matmuls() if emulate else contextlib.nullcontext():
            with precision_autocast("cpu", "bf16"):
                loss, _ = policy.compute_loss(batch, generator=torch.Generator().manual_seed(0))
            loss.backward()  # the backward's bf16 matmuls are emulated too
        grads = torch.cat([p.grad.flatten() for p in policy.parameters() if p.grad is not None])
        results.append((loss.detach().float(), grads))
    (real_loss, real_grads), (emulated_loss, emulated_grads) = results
    loss_gap = float((emulated_loss - real_loss).abs() / real_loss.abs())
    grad_gap = float((emulated_grads - real_grads).norm() / real_grads.norm())
    print(f"emulated vs real bf16: loss {loss_gap:.2e}, gradients {grad_gap:.2e} (relative)")
    return max(loss_gap, grad_gap)


def _train(argv: list[str]) -> int:
    from fovit_robot.train import main

    with bf16_arithmetic() as kind:
        if "bf16" in argv:
            print(f"bf16 arithmetic: {kind}", file=sys.stderr)
        return main(argv)


def _losses(run: Path) -> list[tuple[int, float]]:
    from fovit.training import read_jsonl

    return [(row["step"], row["loss"]) for row in read_jsonl(run / "log.jsonl") if "loss" in row]


def curves(args: argparse.Namespace) -> dict[str, Any]:
    runs: dict[str, list[tuple[int, float]]] = {}
    for seed in args.seeds:
        for precision in ("fp32", "bf16"):
            name = f"{precision}_seed{seed}"
            out = args.out / name
            argv = [
                "--data", str(args.data), "--policy", args.variant, "--preset", "cpu",
                "--batch", "32", "--steps", str(args.steps), "--lr", "3e-4", "--warmup", "100",
                "--seed", str(seed), "--precision", precision, "--log-every", "5",
                "--checkpoint-every", "100", "--out", str(out),
            ]  # fmt: skip
            if args.gaze_model:
                argv += ["--gaze-model", str(args.gaze_model)]
            if (out / "run.json").exists():
                argv.append("--resume")
            if not (out / "policy.safetensors").exists() and _train(argv) != 0:
                raise SystemExit(f"training {name} failed")
            runs[name] = _losses(out)

    def tail(name: str) -> float:
        return statistics.mean(loss for _, loss in runs[name][-20:])  # last 100 steps

    summary: dict[str, Any] = {"variant": args.variant, "steps": args.steps, "runs": {}}
    print(f"\n{args.variant}, {args.steps} steps: mean loss over the last 100 steps")
    for seed in args.seeds:
        fp32, bf16 = tail(f"fp32_seed{seed}"), tail(f"bf16_seed{seed}")
        summary["runs"][seed] = {"fp32": fp32, "bf16": bf16, "gap": bf16 - fp32}
        print(f"  seed {seed}: fp32 {fp32:.4f}  bf16 {bf16:.4f}  (bf16 - fp32 {bf16 - fp32:+.4f})")
    if len(args.seeds) >= 2:
        fp32s = [tail(f"fp32_seed{s}") for s in args.seeds]
        summary["fp32_seed_spread"] = max(fp32s) - min(fp32s)
        print(f"  fp32 seed-to-seed spread: {summary['fp32_seed_spread']:.4f}")
    summary["curves"] = runs
    if args.results is not None:
        from fovit.utils import atomic_write_text

        args.results.mkdir(parents=True, exist_ok=True)
        atomic_write_text(json.dumps(summary, indent=1) + "\n", args.results / "bf16_curves.json")
        _chart(runs, args.results / "bf16_curves.png", f"{args.variant}: fp32 vs bf16 loss")
        print(f"wrote {args.results / 'bf16_curves.json'} and bf16_curves.png")
    return summary


def success(args: argparse.Namespace) -> dict[str, Any]:
    import subprocess

    from fovit.training import read_jsonl

    common = [
        "--data", str(args.data), "--policy", "fov-unet", "--gaze-model", str(args.gaze_model),
        "--preset", "cpu", "--batch", "32", "--lr", "3e-4", "--warmup", "100", "--seed", "0",
        "--checkpoint-every", "100", "--time-clock", "cpu",
    ]  # fmt: skip
    summary: dict[str, Any] = {"variant": "fov-unet", "budget_cpu_min": args.budget_cpu_min}
    steps = None
    for precision in ("fp32", "bf16"):
        out = args.out / f"success_{precision}"
        if precision == "fp32":
            length = ["--steps", "1000000", "--time-limit", str(args.budget_cpu_min),
                      "--schedule", "time"]  # fmt: skip
        else:
            # a budget shorter than the warm-up (a smoke run) warms up over all its steps
            warmup = str(min(100, steps))
            length = ["--steps", str(steps), "--schedule", "steps", "--warmup", warmup]
        argv = [*common, *length, "--precision", precision, "--out", str(out)]
        if (out / "run.json").exists():
            argv.append("--resume")
        if not (out / "policy.safetensors").exists() and _train(argv) != 0:
            raise SystemExit(f"training success_{precision} failed")
        steps = max(row["step"] for row in read_jsonl(out / "log.jsonl") if "loss" in row)
        if not (out / "eval.json").exists():
            command = [
                sys.executable, "-m", "fovit_robot.eval", str(out), "--workers", "1",
                "--episodes", str(args.episodes), "--json", str(out / "eval.json"),
            ]  # fmt: skip
            subprocess.run(command, check=True)
        result = json.loads((out / "eval.json").read_text())
        summary[precision] = {"steps": steps, "eval": result}
        print(f"{precision}: {steps} steps, {json.dumps(result)[:200]}")
    if args.results is not None:
        from fovit.utils import atomic_write_text

        args.results.mkdir(parents=True, exist_ok=True)
        atomic_write_text(json.dumps(summary, indent=1) + "\n", args.results / "bf16_success.json")
    return summary


def _chart(runs: dict[str, list[tuple[int, float]]], path: Path, title: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    figure, axis = plt.subplots(figsize=(7, 4))
    for name, rows in sorted(runs.items()):
        steps = [s for s, _ in rows]
        window = 10  # a running mean over 50 steps: the raw losses jump with each batch
        losses = [statistics.mean(v for _, v in rows[max(0, i - window + 1) : i + 1])
                  for i in range(len(rows))]  # fmt: skip
        style = "-" if name.startswith("fp32") else "--"
        axis.plot(steps, losses, style, label=name.replace("_", ", "))
    axis.set_xlabel("step")
    axis.set_ylabel("flow matching loss (running mean of 50 steps)")
    axis.set_yscale("log")
    axis.set_title(title)
    axis.legend()
    figure.tight_layout()
    from fovit.utils import atomic_path

    with atomic_path(path) as temporary:
        figure.savefig(temporary, format="png", dpi=110)
    plt.close(figure)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    sub = parser.add_subparsers(dest="command", required=True)
    curve = sub.add_parser("curves", help="fp32 and bf16 loss curves, per seed")
    curve.add_argument("--data", type=Path, required=True)
    curve.add_argument("--out", type=Path, required=True, help="folder for the runs")
    curve.add_argument("--variant", default="fov-act")
    curve.add_argument("--gaze-model", type=Path, default=None, help="fov-unet's gaze run")
    curve.add_argument("--steps", type=int, default=500)
    curve.add_argument("--seeds", type=int, nargs="+", default=[0, 1])
    curve.add_argument("--results", type=Path, default=None, help="write JSON + PNG here")
    won = sub.add_parser("success", help="30 CPU-min fov-unet, fp32 then bf16, 50 episodes each")
    won.add_argument("--data", type=Path, required=True)
    won.add_argument("--gaze-model", type=Path, required=True, help="fov-unet's gaze run")
    won.add_argument("--out", type=Path, required=True, help="folder for the runs")
    won.add_argument("--budget-cpu-min", type=float, default=30.0)
    won.add_argument("--episodes", type=int, default=50)
    won.add_argument("--results", type=Path, default=None, help="write JSON here")
    train = sub.add_parser("train", help="python -m fovit_robot.train, bf16 emulated if needed")
    train.add_argument("train_args", nargs=argparse.REMAINDER)
    sub.add_parser("check", help="the emulation against real bf16 on a small policy")
    args = parser.parse_args()
    torch.set_num_threads(1)
    if args.command == "check":
        return 0 if check() < 2e-2 else 1
    if args.command == "train":
        return _train([a for a in args.train_args if a != "--"])
    if args.command == "success":
        success(args)
        return 0
    curves(args)
    return 0


if __name__ == "__main__":
    sys.exit(main())

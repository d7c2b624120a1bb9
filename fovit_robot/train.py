"""Train a GazePolicy on recorded demonstrations.

``python -m fovit_robot.train --data data/cube --policy fov-unet --gaze-model runs/gaze --preset cpu
--steps 3000 --out runs/fov_unet``

AdamW (betas 0.95, 0.999, weight decay 1e-6), lr 1e-4 (the ViT 1e-5 when it starts from
pretrained weights), linear warm-up then cosine, gradient clipping at 1.0, EMA of the weights (decay
0.99; the EMA weights are what is evaluated and exported), fp16 AMP on CUDA, progress bar, JSONL
log, atomic checkpoints with exact resume, evaluation in the simulator every M steps, and several
GPUs / nodes through ``torchrun --nproc-per-node N -m fovit_robot.train ...`` (all from
:mod:`fovit.training`).

A run directory holds ``checkpoints/step_*.pt``, ``log.jsonl``, ``run.json``, ``policy.pt`` (final
EMA weights) and, when evaluations ran, ``best.pt`` (the EMA weights of the best evaluation) and
``evals.jsonl``.
"""

from __future__ import annotations

import argparse
import json
import logging
import math
import os
import sys
import time
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import torch

logger = logging.getLogger(__name__)

DEFAULT_WARMUP = 500
CLOCKS = {"wall": time.monotonic, "cpu": time.process_time}


def _parse_overrides(pairs: list[str]) -> dict[str, Any]:
    """``["depth=2", "dropout=0.1"]`` -> ``{"depth": 2, "dropout": 0.1}`` (values read as JSON)."""
    overrides: dict[str, Any] = {}
    for pair in pairs:
        if "=" not in pair:
            raise ValueError(f"--set expects KEY=VALUE, got {pair!r}")
        key, text = pair.split("=", 1)
        try:
            overrides[key] = json.loads(text)
        except json.JSONDecodeError:
            overrides[key] = text
    return overrides


class GazeCacheDataset(torch.utils.data.Dataset):
    """Adds the frozen UNet's gaze of every sample (computed once) to a dataset's samples.

    The UNet is frozen and deterministic (eval mode), so its gaze per frame never changes during
    policy training; computing it once saves a UNet forward per sample and step.

    Args:
        dataset: map-style dataset of sample dicts with the policy's image key.
        gaze: (len(dataset), 2) float, the UNet gaze per sample.
    """

    def __init__(self, dataset: torch.utils.data.Dataset, gaze: torch.Tensor) -> None:
        if gaze.shape != (len(dataset), 2):
            raise ValueError(
                f"GazeCacheDataset: gaze must be ({len(dataset)}, 2), got {tuple(gaze.shape)}"
            )
        self.dataset = dataset
        self.gaze = gaze

    def __len__(self) -> int:
        return len(self.dataset)

    def __getitem__(self, index: int) -> dict[str, Any]:
        from fovit_robot.policy.modeling import UNET_GAZE_KEY

        sample = dict(self.dataset[index])
        sample[UNET_GAZE_KEY] = self.gaze[index]
        return sample

    def set_epoch(self, epoch: int) -> None:
        if hasattr(self.dataset, "set_epoch"):
            self.dataset.set_epoch(epoch)


@torch.no_grad()
def compute_unet_gaze(
    gaze_model: torch.nn.Module,
    dataset: torch.utils.data.Dataset,
    image_key: str,
    device: torch.device,
    batch_size: int = 64,
    num_workers: int = 0,
) -> torch.Tensor:
    """(len(dataset), 2) gaze of a frozen GazeUNet on every sample, in dataset order."""
    from fovit.training import ProgressBar

    loader = torch.utils.data.DataLoader(
        dataset, batch_size=batch_size, shuffle=False, num_workers=num_workers
    )
    model = gaze_model.to(device).eval()
    out = []
    with ProgressBar(len(loader), desc="unet gaze", unit="batch", item_unit="frame") as bar:
        for batch in loader:
            out.append(model(batch[image_key].to(device)).float().cpu())
            bar.update(1, items=len(out[-1]))
    return torch.cat(out)


def build_optimizer(policy, lr: float, vit_lr: float, weight_decay: float) -> torch.optim.Optimizer:
    """AdamW (0.95, 0.999) with the ViT in its own parameter group."""
    groups = policy.trainable_parameter_groups()
    return torch.optim.AdamW(
        [
            {"params": groups["vit"], "lr": vit_lr, "name": "vit"},
            {"params": groups["head"], "lr": lr, "name": "head"},
        ],
        betas=(0.95, 0.999),
        weight_decay=weight_decay,
    )


def _make_dataset(data: str | os.PathLike, episodes: list[int] | None, chunk_size: int):
    from fovit_robot.data import EpisodeDataset

    return EpisodeDataset(data, chunk_size, episodes=episodes, image_dtype="uint8")


def _to_device(batch: Mapping[str, Any], device: torch.device) -> dict[str, Any]:
    return {
        k: v.to(device, non_blocking=True) if torch.is_tensor(v) else v for k, v in batch.items()
    }


def train_policy(
    data: str | os.PathLike,
    out: str | os.PathLike,
    steps: int,
    *,
    policy_variant: str = "fov-unet",
    preset: str = "cpu",
    gaze_model: str | os.PathLike | None = None,
    vit_weights: str | None = None,
    overrides: Mapping[str, Any] | None = None,
    batch_size: int = 64,
    lr: float = 1e-4,
    vit_lr: float | None = None,
    weight_decay: float = 1e-6,
    warmup: int | None = None,
    grad_clip: float = 1.0,
    ema_decay: float = 0.99,
    amp: bool = True,
    gaze_cache: bool = True,
    eval_every: int = 0,
    eval_episodes: int = 50,
    eval_workers: int = 1,
    eval_task: str | None = None,
    checkpoint_every: int = 500,
    log_every: int = 10,
    seed: int = 0,
    num_workers: int = 0,
    device: str | None = None,
    resume: bool = False,
    time_limit_min: float | None = None,
    time_clock: str = "wall",
) -> Path:
    """Train a policy; returns the path of the exported EMA policy (``OUT/policy.pt``).

    Args:
        data: dataset folder.
        out: run directory.
        steps: optimizer steps.
        policy_variant: ``fine``, ``coarse``, ``fov-unet`` or ``fov-act``.
        preset: ``paper`` or ``cpu`` size.
        gaze_model: GazeUNet run (or gaze.pt) for fov-unet; required there, refused elsewhere.
        vit_weights: pretrained encoder (``python -m fovit.mae export``); the ViT then trains
            at ``vit_lr``.
        overrides: PolicyConfig fields to override.
        vit_lr: learning rate of the ViT; default 1e-5 with ``vit_weights``, else ``lr``.
        warmup: warm-up steps; default min(500, steps // 10).
        gaze_cache: fov-unet: compute the frozen UNet's gaze once per frame before training.
        eval_every: evaluate in the simulator every this many steps (0: never).
        eval_episodes: episodes per evaluation (seeded, the same for every policy).
        eval_workers: parallel environment processes during evaluation.
        eval_task: task to evaluate on; default the dataset's task.
        resume: continue the run in ``out``.
        time_limit_min: stop (checkpoint, evaluate, export) once this many minutes of optimisation
            (evaluations excluded) have passed, even before ``steps``.
        time_clock: ``wall`` (seconds waited) or ``cpu`` (this process's CPU seconds, all threads:
            on a machine shared with other jobs, the compute the run actually got).

    Raises:
        FileExistsError: ``out`` holds a run and ``resume`` is False.
        ValueError: inconsistent arguments.
    """
    from fovit import training
    from fovit.utils import atomic_write_text
    from fovit_robot.policy import GazePolicy, make_config

    if isinstance(steps, bool) or not isinstance(steps, int) or steps < 1:
        raise ValueError(f"train_policy: steps must be a positive int, got {steps!r}")
    if policy_variant == "fov-unet" and gaze_model is None:
        raise ValueError("train_policy: --policy fov-unet needs --gaze-model (a gaze training run)")
    if policy_variant != "fov-unet" and gaze_model is not None:
        raise ValueError(f"train_policy: --gaze-model is only for fov-unet, not {policy_variant!r}")
    for name, value in (("lr", lr), ("grad_clip", grad_clip)):
        if not value > 0:
            raise ValueError(f"train_policy: {name} must be > 0, got {value}")
    if time_clock not in CLOCKS:
        raise ValueError(
            f"train_policy: time_clock must be one of {sorted(CLOCKS)}, got {time_clock!r}"
        )
    clock = CLOCKS[time_clock]
    if eval_every < 0 or checkpoint_every < 0:
        raise ValueError("train_policy: eval_every and checkpoint_every must be >= 0")
    if eval_task is not None:  # a misspelt task fails now, not at the first evaluation
        from fovit_robot import resolve_task_name

        eval_task = resolve_task_name(eval_task)
    warmup = min(DEFAULT_WARMUP, steps // 10) if warmup is None else warmup
    vit_lr = (1e-5 if vit_weights else lr) if vit_lr is None else vit_lr

    out = Path(out)
    run_file = out / "run.json"
    checkpoint_dir = out / "checkpoints"
    if not resume and (run_file.exists() or any(checkpoint_dir.glob("step_*.pt"))):
        raise FileExistsError(f"train_policy: {out} already holds a run; pass --resume to continue")
    info = training.init_distributed(device)
    training.seed_everything(seed)  # the same initial weights on every rank

    config = make_config(policy_variant, preset, vit_weights=vit_weights, **dict(overrides or {}))
    unet = None
    if gaze_model is not None:
        from fovit_robot.gaze import load_gaze_model

        unet = load_gaze_model(gaze_model)
    dataset = _make_dataset(data, None, config.chunk_size)
    policy = GazePolicy(config, stats=dataset.stats, gaze_model=unet).to(info.device)
    training.seed_everything(seed + info.rank)
    if config.gaze_source == "unet" and gaze_cache:
        gaze = compute_unet_gaze(policy.gaze_model, dataset, config.image_key, info.device)
        dataset = GazeCacheDataset(dataset, gaze)
    loader = training.ResumableLoader(dataset, batch_size, seed=seed, num_workers=num_workers)

    optimizer = build_optimizer(policy, lr, vit_lr, weight_decay)
    scheduler = training.cosine_schedule(optimizer, warmup, steps)
    scaler = training.grad_scaler(info.device, enabled=amp)
    ema = training.EMA(policy, ema_decay)
    model = training.wrap_ddp(policy, info)
    manager = training.CheckpointManager(
        checkpoint_dir,
        every=checkpoint_every,
        policy=policy,
        optimizer=optimizer,
        scheduler=scheduler,
        scaler=scaler,
        ema=ema,
        loader=loader,
    )
    run = {
        "kind": "policy_run",
        "data": str(Path(data).resolve()),
        "policy": policy_variant,
        "preset": preset,
        "config": config.to_dict(),
        "gaze_model": None if gaze_model is None else str(gaze_model),
        "steps": steps,
        "batch_size": batch_size * info.world_size,
        "lr": lr,
        "vit_lr": vit_lr,
        "weight_decay": weight_decay,
        "warmup": warmup,
        "grad_clip": grad_clip,
        "ema_decay": ema_decay,
        "seed": seed,
        "eval_every": eval_every,
        "eval_episodes": eval_episodes,
        "params_m": sum(p.numel() for p in policy.parameters()) / 1e6,
    }
    log = training.JsonlLogger(out / "log.jsonl")
    evals_log = training.JsonlLogger(out / "evals.jsonl")
    start = 0
    train_seconds = 0.0  # optimisation time on ``time_clock``, evaluations excluded
    wall_seconds = 0.0
    time_limit_s = 60.0 * time_limit_min if time_limit_min else 0.0
    best = {"success_rate": -1.0, "step": None}
    if resume:
        restored = manager.restore(map_location=info.device)
        if restored is not None:
            start = restored["step"]
            best = restored["extra"].get("best", best)
            train_seconds = float(restored["extra"].get("train_seconds", 0.0))
            wall_seconds = float(restored["extra"].get("wall_seconds", 0.0))
            log.truncate_after(start)
            evals_log.truncate_after(start)
            logger.info("train: resumed %s at step %d", restored["path"], start)
    if info.is_main and not run_file.exists():
        atomic_write_text(json.dumps(run, indent=2), run_file)

    bar = training.ProgressBar(steps, initial=start, desc=f"train {policy_variant}", unit="step",
                               item_unit="sample")  # fmt: skip
    trainable = [p for group in optimizer.param_groups for p in group["params"]]
    model.train()
    batches = iter(loader)
    last = start
    tic, wall_tic = clock(), time.monotonic()
    for step in range(start + 1, steps + 1):
        batch = _to_device(next(batches), info.device)
        with training.autocast(info.device, enabled=amp):
            loss, metrics = model(batch)
        if not math.isfinite(loss.item()):
            raise FloatingPointError(f"train: loss is {loss.item()} at step {step}")
        grad_norm = training.optimizer_step(
            loss, optimizer, scaler, parameters=trainable, clip_grad_norm=grad_clip,
            scheduler=scheduler,
        )  # fmt: skip
        ema.update(policy)
        train_seconds += clock() - tic
        wall_seconds += time.monotonic() - wall_tic
        last = step
        stop = bool(time_limit_s) and train_seconds >= time_limit_s
        if time_limit_s and info.is_distributed:
            stop = training.broadcast_object(stop)
        final = step == steps or stop
        bar.update(1, items=batch_size * info.world_size, loss=metrics["loss"])
        if step % log_every == 0 or final:
            log.log(
                step=step,
                **metrics,
                grad_norm=float(grad_norm) if grad_norm is not None else None,
                lr=optimizer.param_groups[1]["lr"],
                vit_lr=optimizer.param_groups[0]["lr"],
                train_s=train_seconds,
                wall_s=wall_seconds,
            )
        if eval_every and (step % eval_every == 0 or final):
            result = _evaluate_during_training(
                policy, ema, out, step, eval_task, eval_episodes, eval_workers, info, data
            )
            if result is not None:
                evals_log.log(step=step, train_s=train_seconds, **result)
                bar.write(
                    f"eval @ {step}: success {result['success_rate']:.2f} "
                    f"[{result['ci_low']:.2f}, {result['ci_high']:.2f}] "
                    f"over {result['episodes']} episodes"
                )
                if result["success_rate"] > best["success_rate"]:
                    best = {"success_rate": result["success_rate"], "step": step}
                    with ema.swapped_in(policy):
                        policy.save(out / "best.pt", extra={"step": step, "eval": result})
            best = training.broadcast_object(best)
        manager.maybe_save(
            step, final=final, best=best, train_seconds=train_seconds, wall_seconds=wall_seconds
        )
        if stop:
            bar.write(
                f"train: time limit reached after {train_seconds / 60:.1f} min ({time_clock}) "
                f"at step {step}"
            )
            break
        tic, wall_tic = clock(), time.monotonic()
    bar.close()

    export = out / "policy.pt"
    if info.is_main:
        with ema.swapped_in(policy):
            policy.save(export, extra={"step": last, "ema_decay": ema_decay, "best": best,
                                       "train_seconds": train_seconds, "time_clock": time_clock,
                                       "wall_seconds": wall_seconds})  # fmt: skip
        bar.write(f"train: wrote {export} (EMA weights, step {last})")
    log.close()
    evals_log.close()
    training.barrier()
    training.cleanup_distributed()
    return export


def _evaluate_during_training(
    policy, ema, out: Path, step: int, task: str | None, episodes: int, workers: int, info, data
) -> dict[str, Any] | None:
    """Evaluate the EMA weights on rank 0 (others wait); None when the simulator is unavailable."""
    result = None
    if info.is_main:
        from fovit_robot.eval import evaluate_policy

        if task is None:
            from fovit_robot.data import read_meta

            task = read_meta(data).task
        snapshot = out / "eval_snapshot.pt"
        with ema.swapped_in(policy):
            policy.save(snapshot, extra={"step": step})
        try:
            # A private RNG stream: evaluating must not shift the training's random draws.
            with torch.random.fork_rng(devices=[]):
                result = evaluate_policy(snapshot, task=task, episodes=episodes, workers=workers,
                                         progress=False).summary()  # fmt: skip
        except ImportError as error:
            logger.warning("train: skipping evaluation at step %d: %s", step, error)
        policy.train()
    training_barrier()
    return result


def training_barrier() -> None:
    from fovit import training

    training.barrier()


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m fovit_robot.train",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument(
        "--data", required=True, help="dataset folder (python -m fovit_robot.record)"
    )
    parser.add_argument(
        "--policy", default="fov-unet", choices=("fine", "coarse", "fov-unet", "fov-act")
    )
    parser.add_argument("--preset", default="cpu", choices=("paper", "cpu"), help="model size")
    parser.add_argument("--gaze-model", default=None, help="gaze run (fov-unet only)")
    parser.add_argument("--vit-weights", default=None, help="pretrained encoder (fovit.mae export)")
    parser.add_argument("--steps", type=int, required=True)
    parser.add_argument("--out", required=True, help="run directory")
    parser.add_argument("--batch", type=int, default=64, help="batch size per process (default 64)")
    parser.add_argument("--lr", type=float, default=1e-4)
    parser.add_argument("--vit-lr", type=float, default=None, help="default 1e-5 when pretrained")
    parser.add_argument("--weight-decay", type=float, default=1e-6)
    parser.add_argument("--warmup", type=int, default=None, help="default min(500, steps/10)")
    parser.add_argument("--grad-clip", type=float, default=1.0)
    parser.add_argument("--ema", type=float, default=0.99, help="EMA decay")
    parser.add_argument("--no-amp", action="store_true", help="no fp16 autocast on CUDA")
    parser.add_argument(
        "--no-gaze-cache",
        action="store_true",
        help="fov-unet: run the UNet on every batch instead of once per frame",
    )
    parser.add_argument(
        "--eval-every", type=int, default=0, help="steps between evaluations (0 off)"
    )
    parser.add_argument("--eval-episodes", type=int, default=50)
    parser.add_argument("--eval-workers", type=int, default=1, help="parallel env processes")
    parser.add_argument("--eval-task", default=None, help="default: the dataset's task")
    parser.add_argument("--checkpoint-every", type=int, default=500)
    parser.add_argument("--log-every", type=int, default=10)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--workers", type=int, default=0, help="DataLoader worker processes")
    parser.add_argument("--device", default=None, help="cpu or cuda (default: cuda when available)")
    parser.add_argument("--resume", action="store_true", help="continue the run in --out")
    parser.add_argument(
        "--time-limit",
        type=float,
        default=None,
        metavar="MIN",
        help="stop after MIN minutes of optimisation (evaluations excluded)",
    )
    parser.add_argument(
        "--time-clock",
        default="wall",
        choices=("wall", "cpu"),
        help="clock of --time-limit: wall time, or this process's CPU time",
    )
    parser.add_argument(
        "--set",
        nargs="*",
        default=[],
        metavar="KEY=VALUE",
        help="override PolicyConfig fields, e.g. --set depth=2 flow_steps=4",
    )
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(message)s")
    train_policy(
        args.data, args.out, args.steps, policy_variant=args.policy, preset=args.preset,
        gaze_model=args.gaze_model, vit_weights=args.vit_weights,
        overrides=_parse_overrides(args.set), batch_size=args.batch, lr=args.lr, vit_lr=args.vit_lr,
        weight_decay=args.weight_decay, warmup=args.warmup, grad_clip=args.grad_clip,
        ema_decay=args.ema, amp=not args.no_amp, gaze_cache=not args.no_gaze_cache,
        eval_every=args.eval_every, eval_episodes=args.eval_episodes,
        eval_workers=args.eval_workers,
        eval_task=args.eval_task, checkpoint_every=args.checkpoint_every, log_every=args.log_every,
        seed=args.seed, num_workers=args.workers, device=args.device, resume=args.resume,
        time_limit_min=args.time_limit, time_clock=args.time_clock,
    )  # fmt: skip
    return 0


if __name__ == "__main__":
    sys.exit(main())

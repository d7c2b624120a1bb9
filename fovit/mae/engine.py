"""MAE pretraining: the data, the held-out evaluation and the training loop (single process or
torchrun), on the run skeleton of :mod:`fovit.training`."""

from __future__ import annotations

from collections.abc import Callable, Mapping
from typing import Any

import torch
from torch import nn

from fovit import training
from fovit.mae.config import TrainConfig
from fovit.mae.io import check_pattern, initial_mae
from fovit.mae.model import MAE, MAEOutput, resolve_pattern, weighted_mean
from fovit.patterns import Pattern

__all__ = [
    "RESUME_RULES",
    "build_dataset",
    "eval_dataset",
    "evaluate",
    "evaluate_both",
    "describe_eval",
    "train",
]


def _image_size(cfg: TrainConfig, pattern: Pattern) -> tuple[int, int]:
    if cfg.image_size is None:
        return pattern.canvas
    return (cfg.image_size, cfg.image_size)


def build_dataset(cfg: TrainConfig, pattern: Pattern) -> Any:
    """The training set: an image folder or ``synthetic`` images, with MAE augmentation."""
    from fovit import images

    size = _image_size(cfg, pattern)
    transform = images.TrainTransform(size)
    if cfg.data == "synthetic":
        return images.SyntheticImages(
            cfg.synthetic_images, size, transform=transform, seed=cfg.seed
        )
    return images.ImageFolder(cfg.data, transform, seed=cfg.seed)


@torch.no_grad()
def evaluate(
    mae: MAE,
    dataset: Any,
    batch_size: int = 32,
    seed: int = 0,
    jitter: bool = False,
    device: torch.device | str | None = None,
) -> dict[str, float]:
    """Masked-token loss against two context-free baselines over a dataset, with fixed masks.

    - ``baseline``: predict each masked token's own mean (the zero prediction with
      ``norm_pix_loss``, loss ~1 per token). It even knows the true mean, but nothing else.
    - ``slot_baseline``: predict, for each token slot, the average target of that slot over this
      very dataset (fitted on the evaluation data, so optimistic): the best a model can do that
      ignores the visible tokens.

    Uses its own generator (seeded by ``seed``), so it neither depends on nor disturbs the global
    RNG.

    Args:
        mae: the model (evaluated in eval mode, then put back).
        dataset: items (3, H, W) float.
        batch_size: images per forward pass.
        seed: masking (and jitter) seed.
        jitter: foveate at jittered gaze as in training (else centred).
        device: default: the model's device.

    Returns:
        {"loss", "baseline", "slot_baseline", "ratio" (loss / baseline), "tokens"}: means over all
        masked valid tokens of the dataset.
    """
    device = torch.device(device) if device is not None else next(mae.parameters()).device
    generator = torch.Generator(device=device).manual_seed(seed)
    was_training = mae.training
    mae.eval()
    losses, baselines, targets, weights, masks = [], [], [], [], []
    for start in range(0, len(dataset), batch_size):
        items = [dataset[i] for i in range(start, min(len(dataset), start + batch_size))]
        batch = torch.stack(items).to(device)
        gaze = mae.sample_gaze(batch.shape[0], device, generator) if jitter else None
        out = mae(batch, gaze=gaze, generator=generator)
        weight = out.pixel_weight.repeat(1, 1, 3)
        per_token = weighted_mean((out.pred.float() - out.target) ** 2, weight)
        token_mean = weighted_mean(out.target, weight)[..., None]
        losses.append(per_token[out.loss_mask].cpu())
        baselines.append(weighted_mean((out.target - token_mean) ** 2, weight)[out.loss_mask].cpu())
        targets.append(out.target.cpu())
        weights.append(weight.cpu())
        masks.append(out.loss_mask.cpu())
    mae.train(was_training)
    target, weight, mask = torch.cat(targets), torch.cat(weights), torch.cat(masks)
    # The constant per slot that minimises the loss: a per-pixel mean of the target over the loss
    # tokens, each token's pixels weighted as in its own loss (w / sum of its w).
    slot_weight = weight / weight.sum(-1, keepdim=True).clamp_min(1e-12) * mask[..., None]
    slot_mean = (target * slot_weight).sum(0) / slot_weight.sum(0).clamp_min(1e-12)
    slot_loss = weighted_mean((slot_mean[None] - target) ** 2, weight)[mask]
    loss = torch.cat(losses).mean().item() if mask.any() else float("nan")
    baseline = torch.cat(baselines).mean().item() if mask.any() else float("nan")
    return {
        "loss": loss,
        "baseline": baseline,
        "slot_baseline": slot_loss.mean().item() if mask.any() else float("nan"),
        "ratio": loss / max(baseline, 1e-12),
        "tokens": int(mask.sum()),
    }


def eval_dataset(cfg: TrainConfig, pattern: Pattern, num_images: int) -> Any:
    """Held-out images: generated with another seed, or the data folder centre-cropped."""
    from fovit import images

    size = _image_size(cfg, pattern)
    if cfg.data == "synthetic":
        return images.SyntheticImages(
            num_images, size, transform=images.EvalTransform(size), seed=cfg.seed + 1_000_003
        )
    folder = images.ImageFolder(cfg.data, images.EvalTransform(size), seed=cfg.seed)
    return torch.utils.data.Subset(folder, range(min(num_images, len(folder))))


def evaluate_both(mae: MAE, dataset: Any, seed: int) -> dict[str, dict[str, float]]:
    return {
        "centred": evaluate(mae, dataset, seed=seed),
        "jittered": evaluate(mae, dataset, seed=seed, jitter=True),
    }


def describe_eval(result: Mapping[str, Mapping[str, float]], num_images: int) -> str:
    lines = [f"held-out evaluation on {num_images} images (masked valid tokens only):"]
    for name, row in result.items():
        lines.append(
            f"  {name:9s} gaze: loss {row['loss']:.4f} | per-token-mean baseline "
            f"{row['baseline']:.4f} | best per-slot constant {row['slot_baseline']:.4f} "
            f"| {row['tokens']} tokens"
        )
    return "\n".join(lines)


# What may change when a run is resumed (python -m fovit.mae train ... --resume), by config.json
# name: the total steps (from --steps or --epochs; the cosine is re-planned), the lr (from --lr or
# --blr) and the options below; options that shape the model are compared through "mae" (the
# MAE's config), everything else is fixed. See training.ResumeRules.
RESUME_RULES = training.ResumeRules(
    steps="total_steps",
    lrs=("lr",),
    free=(
        *(
            f"train.{name}"
            for name in (
                "out", "resume", "epochs", "steps", "blr", "lr", "warmup_epochs", "workers",
                "save_every", "keep", "log_every", "eval_images", "device", "threads",
                "time_limit_min",
                # these reach the model only through "mae", compared there:
                "pattern", "size", "depth", "mask_ratio", "gaze_std", "norm_pix_loss",
                "decoder_width", "decoder_depth", "decoder_heads", "drop_path",
            )
        ),
        "world_size",  # CheckpointManager warns: random streams do not continue exactly
        "steps_per_epoch",
    ),
    model=("mae.encoder", "mae.decoder_width", "mae.decoder_depth", "mae.decoder_heads",
           "mae.mlp_ratio"),
    added={"train.betas": [0.9, 0.95]},  # recorded since the betas became an option
)  # fmt: skip


def train(
    cfg: TrainConfig, callback: Callable[[int, MAEOutput], None] | None = None
) -> dict[str, Any]:
    """Pretrain an MAE as ``cfg`` says; single process, or one of torchrun's processes.

    Writes ``cfg.out/config.json``, ``cfg.out/log.jsonl`` (rank 0) and ``cfg.out/checkpoints/``.
    With ``cfg.resume`` the newest intact checkpoint is continued exactly (weights, optimizer,
    schedule, scaler, data position, every rank's RNG); settings may change on resume only as
    :data:`RESUME_RULES` says. Without it, a folder that holds a run is refused
    (:class:`fovit.training.RunFolder`).

    Args:
        cfg: the run's settings.
        callback: called as ``callback(step, output)`` after every optimizer step, before its
            checkpoint (all ranks).

    Returns:
        {"step", "loss", "model" (the unwrapped MAE), "checkpoint" (last path or None), "eval"}.
    """
    if cfg.threads is not None:
        torch.set_num_threads(cfg.threads)
    info = training.init_distributed(cfg.device)
    try:
        return _train(cfg, info, callback)
    finally:
        training.cleanup_distributed()


def _train(
    cfg: TrainConfig,
    info: training.DistInfo,
    callback: Callable[[int, MAEOutput], None] | None,
) -> dict[str, Any]:
    run = training.RunFolder(cfg.out, resume=cfg.resume, settings_file="config.json")
    pattern = _pattern_to_resume(cfg, run)
    training.seed_everything(cfg.seed)  # identical initial weights for any world size
    mae = initial_mae(cfg, pattern).to(info.device)
    training.seed_everything(cfg.seed + info.rank)  # but a different random stream per rank
    dataset = build_dataset(cfg, pattern)
    loader = training.ResumableLoader(
        dataset, cfg.batch, seed=cfg.seed, num_workers=cfg.workers,
        pin_memory=info.device.type == "cuda",
    )  # fmt: skip
    settings = _settings(cfg, run, info, mae, loader, len(dataset))
    run.check_settings(settings, RESUME_RULES)
    optimizer = training.make_optimizer(
        torch.optim.AdamW, training.param_groups(mae, cfg.weight_decay), info.device,
        lr=settings["lr"], betas=cfg.betas,
    )  # fmt: skip
    budget = training.TimeBudget(cfg.time_clock, cfg.time_limit_min)
    scheduler = training.lr_schedule(
        optimizer, cfg.schedule, warmup_steps=settings["warmup_steps"],
        total_steps=settings["total_steps"], budget=budget, min_ratio=cfg.min_lr_ratio,
        # a time budget warms up over its first 5%, unless the warm-up is given in epochs
        warmup_s=0.05 * budget.limit_s if cfg.warmup_epochs is None else 0.0,
    )  # fmt: skip
    scaler = training.grad_scaler(info.device, enabled=cfg.amp)
    model = training.wrap_ddp(mae, info)
    loop = training.TrainLoop(
        run, total_steps=settings["total_steps"], budget=budget, log_every=cfg.log_every,
        checkpoint_every=cfg.save_every, keep=cfg.keep, name="mae", item_unit="img",
        desc=f"mae {pattern.name or 'custom'}", show_total=cfg.schedule != "time",
        model=mae, optimizer=optimizer, scheduler=scheduler, scaler=scaler, loader=loader,
    )  # fmt: skip
    run.write_settings(settings)
    if loop.start == 0:
        loop.log.log(event="start", **{k: v for k, v in settings.items() if k != "train"})
    outputs: list[MAEOutput] = []

    def step(images: torch.Tensor, number: int) -> dict[str, float]:
        images = images.to(info.device, non_blocking=True)
        with training.autocast(info.device, enabled=cfg.amp):
            outputs[:] = [model(images)]
        training.optimizer_step(
            outputs[0].loss, optimizer, scaler, parameters=mae.parameters(),
            clip_grad_norm=cfg.clip_grad, scheduler=scheduler,
        )  # fmt: skip
        stats = torch.stack([outputs[0].loss.detach(), outputs[0].baseline])
        loss, baseline = training.all_reduce_mean(stats).tolist()
        return {"loss": loss, "baseline": baseline}

    def row(metrics: Mapping[str, float]) -> dict[str, Any]:
        return {"epoch": loader.epoch, **metrics, "lr": optimizer.param_groups[0]["lr"],
                "images_per_s": loop.items_per_s(), "train_s": budget.train_s}  # fmt: skip

    model.train()
    loop.run(
        step, loader, items=cfg.batch * info.world_size, show=("loss", "baseline"), row=row,
        after_step=None if callback is None else lambda number, _: callback(number, outputs[0]),
        extra=lambda: {"mae": mae.config(), "train": cfg.to_dict()},
    )  # fmt: skip
    result: dict[str, Any] = {"step": loop.step, "train_seconds": budget.train_s,
                              "loss": loop.metrics.get("loss", float("nan")), "model": mae,
                              "checkpoint": loop.last_checkpoint}  # fmt: skip
    if info.is_distributed:
        result["ranks_agree"] = _check_ranks_agree(mae, loop.log, loop.step)
    if cfg.eval_images and info.is_main:
        eval_set = eval_dataset(cfg, pattern, cfg.eval_images)
        result["eval"] = evaluate_both(mae, eval_set, cfg.seed)
        loop.log.log(event="eval", step=loop.step, images=len(eval_set), **result["eval"])
        loop.bar.write(describe_eval(result["eval"], len(eval_set)))
    loop.close()
    return result


def _pattern_to_resume(cfg: TrainConfig, run: training.RunFolder) -> Pattern:
    """``cfg.pattern``, checked against the checkpoint a resumed run continues."""
    pattern = resolve_pattern(cfg.pattern)
    if run.checkpoint is not None:
        saved_mae = run.checkpoint["extra"].get("mae")
        if not isinstance(saved_mae, dict):
            raise training.RunError(
                f"cannot resume {cfg.out!r}: {str(run.checkpoint_path)!r} is not an MAE checkpoint"
            )
        try:
            check_pattern(saved_mae, pattern, str(run.checkpoint_path))
        except ValueError as error:
            raise training.RunError(f"cannot resume {cfg.out!r}: {error}") from None
    return pattern


def _settings(
    cfg: TrainConfig, run: training.RunFolder, info: training.DistInfo, mae: MAE, loader: Any,
    images: int,
) -> dict[str, Any]:  # fmt: skip
    """What config.json records: the options, the MAE's config and what the run derives from them
    (total steps, warm-up, lr for the effective batch)."""
    total_steps = cfg.steps if cfg.steps is not None else cfg.epochs * loader.steps_per_epoch
    if cfg.warmup_epochs is None:  # MAE: 40 of 800 epochs; a resumed run keeps its warm-up
        warmup_steps = run.saved("warmup_steps", max(1, round(0.05 * total_steps)))
    else:
        warmup_steps = round(cfg.warmup_epochs * loader.steps_per_epoch)
    effective_batch = cfg.batch * info.world_size
    return {
        "train": cfg.to_dict(),
        "mae": mae.config(),
        "world_size": info.world_size,
        "effective_batch": effective_batch,
        "lr": cfg.lr if cfg.lr is not None else cfg.blr * effective_batch / 256,
        "total_steps": total_steps,
        "warmup_steps": min(warmup_steps, total_steps),
        "steps_per_epoch": loader.steps_per_epoch,
        "images": images,
    }


def _check_ranks_agree(model: nn.Module, logger: training.JsonlLogger, step: int) -> bool:
    """Compare every rank's weights (per-tensor float64 sums); a mismatch means DDP lost sync."""
    sums = torch.stack([value.detach().double().sum() for value in model.state_dict().values()])
    gathered = training.all_gather_objects(sums.cpu())
    agree = all(torch.equal(gathered[0], other) for other in gathered[1:])
    logger.log(
        event="ranks",
        step=step,
        world_size=len(gathered),
        agree=agree,
        checksums=[float(g.sum()) for g in gathered],
    )
    if not agree:
        raise RuntimeError(f"ranks ended with different weights after {step} steps (DDP desync)")
    return agree

"""Train and evaluate a GazeUNet on a recorded dataset (MSE on the gaze, Adam 1e-4, batch 64).

A run directory holds ``checkpoints/step_*.safetensors`` (resumable), ``log.jsonl``, ``run.json``
(the settings in force and the held-out episodes) and, at the end, ``gaze.safetensors`` (the model
alone, what policies load). Files are in fovit's checkpoint format (:mod:`fovit.checkpoint`).
"""

from __future__ import annotations

import dataclasses
import logging
import math
import os
from pathlib import Path
from typing import Any

import torch
import torch.nn.functional as F

from fovit import training
from fovit.files import read_json
from fovit_robot.gaze.unet import (
    DEFAULT_DECODER_CHANNELS,
    DEFAULT_INPUT_SIZE,
    GAZE_FILE,
    LEGACY_GAZE_FILE,
    GazeUNet,
    heatmap_cross_entropy,
    load_gaze_model,
    save_gaze_model,
)
from fovit_robot.vocab import GAZE_KEY, IMAGE_KEY

logger = logging.getLogger(__name__)


def _frame_dataset(
    data: str | os.PathLike,
    episodes: list[int] | None,
    image_size: tuple[int, int],
    keys: Any = None,
):
    """Per-frame samples (image, gaze) of the given episodes, resized once to the UNet's input."""
    from fovit_robot.data import EpisodeDataset

    return EpisodeDataset(
        data,
        chunk_size=1,
        episodes=episodes,
        image_size=tuple(image_size),
        image_dtype="uint8",
        keys=keys,
    )


def _keys_from_run(run: dict[str, Any]) -> Any:
    """The LeRobot KeyMap a run was trained with (None for fovit datasets)."""
    if not run.get("data_keys"):
        return None
    from fovit_robot.data.lerobot import KeyMap

    return KeyMap(**run["data_keys"])


def _frame_hw(dataset) -> tuple[int, int]:
    """(H, W) of the recorded frames (pixel errors are measured at this resolution)."""
    shape = dataset.meta.features[IMAGE_KEY]["shape"]
    return int(shape[0]), int(shape[1])


def _batch_to(batch: dict[str, Any], device: torch.device) -> tuple[torch.Tensor, torch.Tensor]:
    for key in (IMAGE_KEY, GAZE_KEY):
        if key not in batch:
            raise KeyError(f"gaze training: samples lack {key!r} (have {sorted(batch)})")
    return batch[IMAGE_KEY].to(device, non_blocking=True), batch[GAZE_KEY].float().to(device)


@torch.no_grad()
def gaze_errors(
    model: GazeUNet,
    dataset,
    frame_hw: tuple[int, int],
    batch_size: int = 64,
    device: str | torch.device = "cpu",
) -> dict:
    """Mean gaze error over a dataset, in normalised units and in pixels of ``frame_hw`` frames.

    Returns:
        ``{"frames", "mean_px", "median_px", "mean_norm", "centre_mean_px", "image_hw"}``; the
        centre baseline always predicts (0, 0).
    """
    from torch.utils.data import DataLoader

    device = torch.device(device)
    model = model.to(device).eval()
    pixel_errors, norm_errors, centre_errors = [], [], []
    half = torch.tensor([frame_hw[1] / 2, frame_hw[0] / 2], device=device)
    for batch in DataLoader(dataset, batch_size=batch_size, shuffle=False):
        images, gaze = _batch_to(batch, device)
        predicted = model(images)
        pixel_errors.append(((predicted - gaze) * half).norm(dim=-1).cpu())
        norm_errors.append((predicted - gaze).norm(dim=-1).cpu())
        centre_errors.append((gaze * half).norm(dim=-1).cpu())
    if not pixel_errors:
        raise ValueError("gaze_errors: the dataset is empty")
    px = torch.cat(pixel_errors)
    return {
        "frames": int(px.numel()),
        "mean_px": float(px.mean()),
        "median_px": float(px.median()),
        "mean_norm": float(torch.cat(norm_errors).mean()),
        "centre_mean_px": float(torch.cat(centre_errors).mean()),
        "image_hw": list(frame_hw),
    }


# What may change when a gaze run is resumed, by setting (a GazeTrainConfig field or a derived
# value, as run.json records it): the steps (Adam at a constant lr: nothing to re-plan), the lr
# (applies from the resume step on) and the names below. The UNet's shape (decoder_channels,
# input_size) is the model; everything else is fixed, the episode split included (a dataset that
# grew since gives another split).
RESUME_RULES = training.ResumeRules(
    steps="steps",
    lrs=("lr",),
    free=("pretrained", "val_fraction", "checkpoint_every", "log_every", "num_workers", "device"),
    model=("decoder_channels", "input_size"),
    added={"betas": [0.9, 0.999], "weight_decay": 0.0},  # options since; runs before had these
)


@dataclasses.dataclass
class GazeTrainConfig(training.RunConfig):
    """Settings of a gaze training run (the options of ``python -m fovit_robot.gaze train``).

    The run records every field but ``out`` and ``resume`` (:meth:`settings`) in ``run.json`` and
    checks them on resume by :data:`RESUME_RULES`.

    Attributes:
        data: a fovit dataset or a LeRobot root.
        out: the run directory.
        steps: optimizer steps.
        data_keys: for a LeRobot root, a :class:`fovit_robot.data.lerobot.KeyMap` (or its dict)
            naming its camera and gaze features.
        batch_size: frames per step and process.
        lr: Adam learning rate.
        betas: Adam's betas.
        weight_decay: Adam's weight decay (an L2 penalty; none by default), not on biases and
            norms (:func:`fovit.training.param_groups`).
        heatmap_loss: weight of the heatmap cross-entropy against a Gaussian of ``heatmap_sigma``
            UNet pixels at the gaze, added to the MSE on the gaze (see ``heatmap_cross_entropy``).
        heatmap_sigma: that Gaussian's width.
        pretrained: a torchvision-format ResNet18 state dict file for the encoder.
        decoder_channels: five decoder widths, coarse to fine.
        input_size: the UNet's (H, W) input.
        seed: initial weights, data order and the episode split.
        val_fraction: episodes held out, in [0, 1).
        checkpoint_every: steps between checkpoints (0: only at the end).
        log_every: steps between log rows.
        num_workers: DataLoader worker processes.
        device: "cpu", "cuda", or None for CUDA when available.
        resume: continue the run in ``out`` from its newest intact checkpoint.
    """

    data: str
    out: str
    steps: int
    data_keys: Any = None
    batch_size: int = 64
    lr: float = 1e-4
    betas: tuple[float, float] = (0.9, 0.999)
    weight_decay: float = 0.0
    heatmap_loss: float = 0.0
    heatmap_sigma: float = 2.0
    pretrained: str | None = None
    decoder_channels: tuple[int, ...] = DEFAULT_DECODER_CHANNELS
    input_size: tuple[int, int] = DEFAULT_INPUT_SIZE
    seed: int = 0
    val_fraction: float = 0.1
    checkpoint_every: int = 500
    log_every: int = 10
    num_workers: int = 0
    device: str | None = None
    resume: bool = False

    def __post_init__(self) -> None:
        self.check_path("data")
        self.check_path("out")
        self.check_int("steps", minimum=1)
        if self.data_keys is not None:
            from fovit_robot.data.lerobot import KeyMap

            self.check_instance("data_keys", KeyMap)
        self.check_int("batch_size", minimum=1)
        self.check_number("lr", above=0.0)
        self.check_betas("betas")
        self.check_number("weight_decay", minimum=0.0)
        self.check_number("heatmap_loss", minimum=0.0)
        self.check_number("heatmap_sigma", above=0.0)
        self.check_path("pretrained", optional=True)
        self.check_ints("decoder_channels", 5, minimum=1)
        self.check_ints("input_size", 2, minimum=1)
        self.check_int("seed", minimum=0)
        self.check_number("val_fraction", minimum=0.0, below=1.0)
        self.check_int("checkpoint_every", minimum=0)
        self.check_int("log_every", minimum=1)
        self.check_int("num_workers", minimum=0)
        self.check_device("device")
        self.check_bool("resume")


def train_gaze(cfg: GazeTrainConfig) -> Path:
    """Train a GazeUNet as ``cfg`` says; returns the path of the exported ``gaze.safetensors``.

    The loss is the MSE on the gaze plus ``cfg.heatmap_loss`` times the heatmap cross-entropy.
    The run folder, resume and changed settings follow :class:`fovit.training.RunFolder` and
    :data:`RESUME_RULES`.

    Raises:
        fovit.training.RunError: ``cfg.out`` already holds a run and ``cfg.resume`` is False,
            or a setting that is fixed for a run changed on resume.
        TypeError: ``cfg`` is not a GazeTrainConfig.
    """
    if not isinstance(cfg, GazeTrainConfig):
        raise TypeError(f"train_gaze: expected a GazeTrainConfig, got {type(cfg).__name__}")
    from fovit_robot.data import read_dataset_meta, split_episodes

    info = training.init_distributed(cfg.device)
    run = training.RunFolder(cfg.out, resume=cfg.resume, exports=(GAZE_FILE, LEGACY_GAZE_FILE))
    training.seed_everything(cfg.seed + info.rank)
    count = read_dataset_meta(cfg.data, cfg.data_keys).num_episodes
    train_episodes, val_episodes = split_episodes(count, held_out=cfg.val_fraction, seed=cfg.seed)
    settings = cfg.settings(
        data=str(Path(cfg.data).resolve()),
        train_episodes=list(train_episodes),
        val_episodes=list(val_episodes),
    )
    run.check_settings(settings, RESUME_RULES)
    model = GazeUNet(cfg.input_size, cfg.decoder_channels, pretrained=cfg.pretrained)
    model = model.to(info.device)
    ddp_model = training.wrap_ddp(model, info)
    optimizer = training.make_optimizer(
        torch.optim.Adam, training.param_groups(model, cfg.weight_decay), info.device,
        lr=cfg.lr, betas=cfg.betas,
    )  # fmt: skip
    scaler = training.grad_scaler(info.device)
    train_set = _frame_dataset(cfg.data, list(train_episodes), model.input_size, cfg.data_keys)
    loader = training.ResumableLoader(  # collate: the dataset's batched gather, not re-stacked
        train_set, cfg.batch_size, seed=cfg.seed, num_workers=cfg.num_workers,
        collate_fn=type(train_set).collate,
    )  # fmt: skip
    loop = training.TrainLoop(
        run, total_steps=cfg.steps, log_every=cfg.log_every, checkpoint_every=cfg.checkpoint_every,
        name="gaze", item_unit="img", model=model, optimizer=optimizer, scaler=scaler,
        loader=loader,
    )  # fmt: skip
    run.write_settings(settings, info={"kind": "gaze_unet_run"})
    step = GazeStep(ddp_model, optimizer, scaler, cfg, _frame_hw(train_set))
    ddp_model.train()
    loop.run(
        step, loader, items=cfg.batch_size * info.world_size, show=("loss", "train_px"),
        row=lambda metrics: {**metrics, "lr": optimizer.param_groups[0]["lr"]},
    )  # fmt: skip
    export = run.directory / GAZE_FILE
    if info.is_main:
        _export(model, cfg, val_episodes, step.frame_hw, loop, export, info.device)
    loop.close()
    training.cleanup_distributed()
    return export


class GazeStep:
    """One optimisation step of the gaze UNet: the MSE on the gaze (plus the heatmap
    cross-entropy), backward and the Adam step.

    Args:
        model: the UNet (or its DDP wrapper).
        optimizer: its optimizer.
        scaler: from :func:`fovit.training.grad_scaler`.
        cfg: the run's settings (``heatmap_loss``, ``heatmap_sigma``).
        frame_hw: (H, W) of the recorded frames, for the error in pixels.
    """

    def __init__(
        self,
        model: torch.nn.Module,
        optimizer: torch.optim.Optimizer,
        scaler: torch.amp.GradScaler,
        cfg: GazeTrainConfig,
        frame_hw: tuple[int, int],
    ) -> None:
        self.model, self.optimizer, self.scaler = model, optimizer, scaler
        self.heatmap_loss, self.heatmap_sigma = cfg.heatmap_loss, cfg.heatmap_sigma
        self.frame_hw = frame_hw
        self.device = next(training.unwrap_model(model).parameters()).device

    def __call__(self, batch: dict[str, Any], step: int) -> dict[str, float]:
        """Train on one batch; returns ``{"loss", "train_px"}`` (the mean error in pixels).

        Raises:
            FloatingPointError: the loss is not finite.
        """
        images, gaze = _batch_to(batch, self.device)
        with training.autocast(self.device):
            predicted, heatmap = self.model(images, return_heatmap=True)
        loss = F.mse_loss(predicted.float(), gaze)
        if self.heatmap_loss > 0:
            loss = loss + self.heatmap_loss * heatmap_cross_entropy(
                heatmap, gaze, self.heatmap_sigma
            )
        if not math.isfinite(loss.item()):
            raise FloatingPointError(f"gaze training: loss is {loss.item()} at step {step}")
        training.optimizer_step(loss, self.optimizer, self.scaler)
        half = gaze.new_tensor([self.frame_hw[1] / 2, self.frame_hw[0] / 2])
        px = float(((predicted.detach().float() - gaze) * half).norm(dim=-1).mean())
        return {"loss": loss.item(), "train_px": px}


def _export(
    model: GazeUNet,
    cfg: GazeTrainConfig,
    val_episodes: list[int],
    frame_hw: tuple[int, int],
    loop: training.TrainLoop,
    export: Path,
    device: torch.device,
) -> None:
    """The held-out error (logged) and ``gaze.safetensors``, on rank 0."""
    extra: dict[str, Any] = {"steps": cfg.steps, "val_episodes": list(val_episodes)}
    if val_episodes:
        val_set = _frame_dataset(cfg.data, list(val_episodes), model.input_size, cfg.data_keys)
        errors = gaze_errors(model, val_set, frame_hw, device=device)
        extra["val"] = errors
        loop.log.log(
            step=cfg.steps, **{f"val_{k}": v for k, v in errors.items() if k != "image_hw"}
        )
        loop.bar.write(
            f"gaze: held-out mean error {errors['mean_px']:.2f} px over {errors['frames']} "
            f"frames (always-centre baseline {errors['centre_mean_px']:.2f} px)"
        )
    save_gaze_model(model.cpu(), export, extra=extra)
    loop.bar.write(f"gaze: wrote {export}")


def evaluate_gaze_run(
    run: str | os.PathLike,
    data: str | os.PathLike | None = None,
    device: str = "cpu",
    data_keys: Any = None,
) -> dict:
    """Held-out gaze error of a run (its ``gaze.safetensors``) on the episodes held out in
    training.

    Args:
        run: run directory (or a gaze file next to a run.json).
        data: dataset folder; default the one the run was trained on.
        data_keys: LeRobot keys of ``data``; default the run's when it is the training data.

    Returns:
        ``gaze_errors`` output plus ``episodes``.
    """
    run = Path(run)
    run_dir = run if run.is_dir() else run.parent
    run_file = run_dir / "run.json"
    if not run_file.exists():
        raise FileNotFoundError(
            f"evaluate_gaze_run: {run_file} not found (not a gaze training run)"
        )
    meta = read_json(run_file, "a gaze run's run.json")
    model = load_gaze_model(run)
    if not isinstance(meta, dict) or not isinstance(meta.get("data"), str):
        raise training.RunError(f"{str(run_file)!r} does not record the run's data")
    same_data = data is None or Path(data).resolve() == Path(meta["data"])
    if same_data:
        episodes = meta["val_episodes"]
        if not episodes:
            raise ValueError(f"evaluate_gaze_run: {run} held out no episodes (val_fraction 0)")
    else:
        episodes = None  # a different dataset: every episode is held out
    if data_keys is None and same_data:
        data_keys = _keys_from_run(meta)
    dataset = _frame_dataset(data or meta["data"], episodes, model.input_size, data_keys)
    errors = gaze_errors(model, dataset, _frame_hw(dataset), device=device)
    return {**errors, "episodes": list(dataset.episodes)}

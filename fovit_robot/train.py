"""Train a GazePolicy on recorded demonstrations.

``python -m fovit_robot.train --data data/cube --policy fov-unet --gaze-model runs/gaze --preset cpu
--steps 3000 --out runs/fov_unet``

AdamW (betas 0.95, 0.999, weight decay 1e-6 on every parameter), lr 1e-4 (the ViT 1e-5 when it
starts from pretrained weights; all of them settings of :class:`PolicyTrainConfig`), linear warm-up
then cosine, gradient clipping at 1.0, EMA of the weights (decay
0.99; the EMA weights are what is evaluated and exported), fp16 AMP on CUDA, progress bar, JSONL
log, atomic checkpoints with exact resume, evaluation in the simulator every M steps, and several
GPUs / nodes through ``torchrun --nproc-per-node N -m fovit_robot.train ...`` (all from
:mod:`fovit.training`).

A run directory holds ``checkpoints/step_*.safetensors``, ``log.jsonl``, ``run.json`` (the settings
in force), ``policy.safetensors`` (final EMA weights) and, when evaluations ran,
``best.safetensors`` (the EMA weights of the best evaluation) and ``evals.jsonl``. Files are in
fovit's checkpoint format (:mod:`fovit.checkpoint`).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import logging
import math
import os
import sys
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any

import torch

from fovit import checkpoint, training
from fovit_robot.policy.config import POLICY_VARIANTS, SIZE_PRESETS
from fovit_robot.policy.modeling import LEGACY_POLICY_FILE, POLICY_FILE
from fovit_robot.vocab import ACTION_KEY, UNET_GAZE_KEY, resolve_task_name

logger = logging.getLogger(__name__)

DEFAULT_WARMUP = 500
WEIGHT_DECAY_RULES = ("all", "standard")
BEST_FILE = "best.safetensors"  # EMA weights of the best evaluation
SNAPSHOT_FILE = "eval_snapshot.safetensors"  # what an evaluation during training loads

# What may change when a policy run is resumed, by setting (a PolicyTrainConfig field or a derived
# value, as run.json records it): the steps (the cosine is re-planned to end there), the learning
# rates (from the resume step on) and the names below. The model's config (--policy, --preset,
# --set) is the architecture; everything else is fixed.
RESUME_RULES = training.ResumeRules(
    steps="steps",
    lrs=("lr", "vit_lr"),
    free=(
        "gaze_cache", "eval_every", "eval_episodes", "eval_workers", "eval_task",
        "checkpoint_every", "log_every", "num_workers", "device", "time_limit_min",
        "config.vit_weights",  # read only when a run starts; the checkpoint holds the weights
    ),
    model=("config",),
    added={"betas": [0.95, 0.999], "weight_decay_rule": "all"},  # options since: runs before
)  # fmt: skip


def parse_overrides(pairs: Iterable[str]) -> dict[str, Any]:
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
        sample = dict(self.dataset[index])
        sample[UNET_GAZE_KEY] = self.gaze[index]
        return sample

    def __getitems__(self, indices: list[int]) -> Any:
        """The wrapped dataset's batched gather (one per key) plus the cached gaze rows."""
        from fovit_robot.data.dataset import SampleBatch

        if not hasattr(self.dataset, "__getitems__"):
            return [self[i] for i in indices]
        batch = self.dataset.__getitems__(indices)
        if not isinstance(batch, SampleBatch):
            return [
                {**sample, UNET_GAZE_KEY: self.gaze[i]}
                for sample, i in zip(batch, indices, strict=True)
            ]
        gaze = self.gaze.index_select(0, torch.as_tensor(indices, dtype=torch.long))
        return SampleBatch({**batch.batch, UNET_GAZE_KEY: gaze})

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


GAZE_CACHE = checkpoint.FileKind(
    "unet_gaze_cache",
    "a UNet gaze cache written by `python -m fovit_robot.train` (gaze_cache/ of a gaze run)",
    recreate="Delete it: the next fov-unet training on that data computes it again.",
    what="UNet gaze cache",
)


def _gaze_cache_file(gaze_model: str | os.PathLike, dataset: Any, image_key: str) -> Path:
    """Where the frozen UNet's gaze of every sample of ``dataset`` is kept: beside the gaze model,
    named by a digest of the model file, the dataset's index and the image key (so a changed
    model, dataset or key never reuses an old cache)."""
    import hashlib

    from fovit_robot.gaze.unet import gaze_model_file

    model_file = Path(gaze_model_file(gaze_model))
    digest = hashlib.sha256()
    with open(model_file, "rb") as handle:
        for block in iter(lambda: handle.read(1 << 20), b""):
            digest.update(block)
    meta = dataset.meta
    identity = {
        "episodes": [
            {k: e.get(k) for k in ("file", "sha256", "num_frames")} for e in meta.episodes
        ],
        "selected": list(getattr(dataset, "episodes", [])),
        "image_key": image_key,
        "image_size": list(getattr(dataset, "image_size", ())),
        "samples": len(dataset),
    }
    digest.update(json.dumps(identity, sort_keys=True, default=str).encode())
    return model_file.parent / "gaze_cache" / f"{digest.hexdigest()[:24]}.safetensors"


def cached_unet_gaze(
    gaze_model_path: str | os.PathLike,
    gaze_model: torch.nn.Module,
    dataset: Any,
    image_key: str,
    device: torch.device,
) -> torch.Tensor:
    """:func:`compute_unet_gaze`, computed once per (gaze model, dataset) and kept in a file
    beside the gaze model (``gaze_cache/``), so the runs that share a UNet and a dataset (seeds,
    pretraining arms, the Table III grid) do not each run it over every frame again. Where that
    folder cannot be written, the gaze is computed and not kept."""
    path = _gaze_cache_file(gaze_model_path, dataset, image_key)
    if path.is_file():
        try:
            stored = GAZE_CACHE.load(path)
            gaze = stored.tensors["gaze"]
            if gaze.shape == (len(dataset), 2):
                logger.info("train: UNet gaze of %d frames from %s", len(dataset), path)
                return gaze
        except (checkpoint.CheckpointError, KeyError, OSError) as error:
            logger.warning("train: recomputing the UNet gaze (%s)", error)
    gaze = compute_unet_gaze(gaze_model, dataset, image_key, device)
    try:
        GAZE_CACHE.save(path, {"gaze": gaze}, {"samples": len(dataset)})
    except OSError as error:
        logger.warning("train: could not keep the UNet gaze in %s (%s)", path, error)
    return gaze


def build_optimizer(
    policy,
    lr: float,
    vit_lr: float,
    weight_decay: float,
    device: str | torch.device = "cpu",
    *,
    betas: tuple[float, float] = (0.95, 0.999),
    weight_decay_rule: str = "all",
) -> torch.optim.Optimizer:
    """AdamW with the ViT's parameters in their own group ("vit", at ``vit_lr``) before the rest
    ("head", at ``lr``), fused where the device has the kernel
    (:func:`fovit.training.make_optimizer`). ``weight_decay_rule`` "all" decays every parameter
    (this trainer's rule from the start); "standard" exempts biases, norms and the embeddings and
    queries the policy's modules declare (:func:`fovit.training.param_groups`; each part then has
    a ``.no_decay`` group)."""
    if weight_decay_rule not in WEIGHT_DECAY_RULES:
        raise ValueError(
            f"weight_decay_rule must be one of {list(WEIGHT_DECAY_RULES)}, got "
            f"{weight_decay_rule!r}"
        )
    groups = training.param_groups(
        policy, weight_decay, parts={"vit": {"lr": vit_lr}}, rest="head",
        exempt=weight_decay_rule == "standard",
    )  # fmt: skip
    return training.make_optimizer(
        torch.optim.AdamW, groups, device, lr=lr, betas=betas, weight_decay=weight_decay
    )


def _group_lr(optimizer: torch.optim.Optimizer, name: str) -> float:
    """The learning rate of the parameter group ``name`` ("vit", "head")."""
    return next(group["lr"] for group in optimizer.param_groups if group.get("name") == name)


def _make_dataset(
    data: str | os.PathLike, episodes: list[int] | None, chunk_size: int, keys: Any = None
):
    from fovit_robot.data import EpisodeDataset

    return EpisodeDataset(data, chunk_size, episodes=episodes, image_dtype="uint8", keys=keys)


def check_policy_inputs(config: Any, dataset: Any) -> None:
    """Fail early, naming the field, when ``dataset``'s samples do not hold what the policy
    ``config`` declares (``PolicyConfig.input_features`` / ``output_features``).

    Raises:
        ValueError: a declared key is missing from the samples, or a vector's size differs.
    """
    sample = dataset[0]
    fields = {config.image_key: "image_key", config.state_key: "state_key"}
    for key, shape in {**config.input_features, ACTION_KEY: (config.action_dim,)}.items():
        if key not in sample:
            field = fields.get(key, "action")
            raise ValueError(
                f"the policy reads {key!r} (PolicyConfig.{field}) but the dataset's samples hold "
                f"{sorted(sample)}; set it with --set {field}=KEY"
            )
        if key == config.image_key:
            continue  # images of any size are resized to config.image_size
        size = int(sample[key].shape[-1])
        if size != shape[0]:
            field = "state_dim" if key == config.state_key else "action_dim"
            raise ValueError(
                f"the dataset's {key!r} has {size} values per step, the policy config's {field} "
                f"is {shape[0]}; set --set {field}={size}"
            )


def sized_to_dataset(config: Any, dataset: Any, given: Mapping[str, Any] = ()) -> Any:
    """``config`` with ``state_dim`` / ``action_dim`` read from ``dataset``'s samples (the sizes
    of its ``config.state_key`` and ``action`` vectors), except those in ``given`` (fields the
    user set, e.g. by ``--set``; :func:`check_policy_inputs` then checks them). ``config`` itself
    is left unchanged."""
    sample = dataset[0]
    sizes = {}
    for field, key in (("state_dim", config.state_key), ("action_dim", ACTION_KEY)):
        if field not in given and key in sample:
            sizes[field] = int(sample[key].shape[-1])
    return dataclasses.replace(config, **sizes) if sizes else config


class PolicyStep:
    """One optimisation step of a policy: forward and loss under the run's precision, backward,
    gradient clipping, the (fused) optimizer and schedule step, then the EMA update.

    What the trainer runs for every batch, and what ``benchmarks/train_step.py`` times.

    Args:
        model: the policy (or its DDP wrapper); ``model(batch)`` returns (loss, metrics).
        optimizer: from :func:`build_optimizer`.
        scheduler: stepped after the optimizer.
        scaler: from :func:`fovit.training.precision_scaler` (a pass-through but for fp16).
        ema: the weights' moving average, or None.
        precision: the run's resolved precision (``fp32``, ``bf16``, ``fp16``).
        grad_clip: max total gradient norm.
    """

    def __init__(
        self,
        model: torch.nn.Module,
        optimizer: torch.optim.Optimizer,
        scheduler: Any,
        scaler: torch.amp.GradScaler,
        ema: training.EMA | None,
        precision: str,
        grad_clip: float,
    ) -> None:
        self.model = model
        self.optimizer = optimizer
        self.scheduler = scheduler
        self.scaler = scaler
        self.ema = ema
        self.precision = precision
        self.grad_clip = grad_clip
        self.device = next(training.unwrap_model(model).parameters()).device
        self.trainable = [p for group in optimizer.param_groups for p in group["params"]]

    def __call__(
        self, batch: Mapping[str, Any], step: int | None = None
    ) -> tuple[dict[str, float], torch.Tensor | None]:
        """Train on one batch (already on the device).

        Returns:
            The loss metrics (floats) and the gradient norm before clipping.

        Raises:
            FloatingPointError: the loss is not finite (``step`` names the step).
        """
        with training.precision_autocast(self.device, self.precision):
            loss, metrics = self.model(batch)
        if not math.isfinite(metrics["loss"]):
            raise FloatingPointError(f"train: loss is {metrics['loss']} at step {step}")
        grad_norm = training.optimizer_step(
            loss, self.optimizer, self.scaler, parameters=self.trainable,
            clip_grad_norm=self.grad_clip, scheduler=self.scheduler,
        )  # fmt: skip
        if self.ema is not None:
            self.ema.update(training.unwrap_model(self.model))
        return metrics, grad_norm


def _to_device(batch: Mapping[str, Any], device: torch.device) -> dict[str, Any]:
    return {
        k: v.to(device, non_blocking=True) if torch.is_tensor(v) else v for k, v in batch.items()
    }


@dataclasses.dataclass
class PolicyTrainConfig(training.RunConfig):
    """Settings of a policy training run (the options of ``python -m fovit_robot.train``).

    The run records every field but ``out``, ``resume``, ``vit_weights``, ``overrides`` and
    ``vit_lr_pretrained`` (:meth:`settings`; ``vit_weights`` and ``overrides`` shape the model,
    recorded as ``config``, the PolicyConfig built from them; ``vit_lr_pretrained`` as the
    ``vit_lr`` it gives) in ``run.json``, with the defaults it resolved, and checks them on resume
    by :data:`RESUME_RULES`.

    Attributes:
        data: dataset folder: a fovit dataset, or a LeRobot root (v3.0 or v2.1, read directly).
        out: run directory.
        steps: optimizer steps (with ``schedule="time"`` an upper bound).
        data_keys: for a LeRobot root, a :class:`fovit_robot.data.lerobot.KeyMap` (or its dict)
            naming its image, state, action, gaze and stage features (default: fovit's names).
        policy: ``fine``, ``coarse``, ``fov-unet`` or ``fov-act``.
        preset: ``paper`` or ``cpu`` size.
        vit_weights: pretrained encoder (``python -m fovit.mae export``) or a timm ViT checkpoint
            (:func:`fovit.from_timm`; one on a uniform grid is resampled onto the policy's
            pattern); the ViT then trains at ``vit_lr``.
        overrides: PolicyConfig fields to override (``--set KEY=VALUE``).
        gaze_model: GazeUNet run (or its gaze.safetensors) for fov-unet; required there,
            refused elsewhere.
        batch_size: samples per step and process (``run.json`` records the global batch).
        lr: learning rate of everything but the ViT.
        vit_lr: learning rate of the ViT; default ``vit_lr_pretrained`` with ``vit_weights``, else
            ``lr`` (:meth:`resolved_vit_lr`; ``run.json`` records the value in force).
        vit_lr_pretrained: the ViT's default learning rate when it starts from ``vit_weights``
            (the paper's 1e-5).
        betas: AdamW's betas.
        weight_decay: AdamW weight decay.
        weight_decay_rule: ``all`` (every parameter decays, this trainer's rule from the start) or
            ``standard`` (biases, norms, positional embeddings, registers and the Q-Former's
            queries do not: :func:`fovit.training.param_groups`).
        warmup: warm-up steps; default min(500, steps // 10) (a resumed run keeps its own).
        grad_clip: max total gradient norm.
        ema_decay: decay of the EMA of the weights (what is evaluated and exported).
        amp: with ``precision="auto"`` on CUDA, fp16 autocast (False: fp32).
        precision: ``auto``, ``fp32``, ``bf16`` or ``fp16`` (CUDA only). ``auto`` is fp16
            autocast on CUDA (see ``amp``) and, on a CPU, bf16 autocast (attention kept in fp32)
            only where the CPU multiplies bf16 natively and a probe at the model's shapes
            measures it faster; else fp32 (:func:`fovit.training.resolve_precision`). ``run.json``
            records what it resolved to, and a resumed run keeps that.
        seed: initial weights, data order and per-sample randomness.
        gaze_cache: fov-unet: compute the frozen UNet's gaze once per frame before training.
        eval_every: evaluate in the simulator every this many steps (0: never).
        eval_episodes: episodes per evaluation (seeded, the same for every policy).
        eval_workers: parallel environment processes during evaluation.
        eval_task: task to evaluate on; default the dataset's task.
        checkpoint_every: steps between checkpoints (0: only at the end).
        log_every: steps between log rows.
        num_workers: DataLoader worker processes.
        device: "cpu", "cuda", or None for CUDA when available.
        resume: continue the run in ``out`` from its newest intact checkpoint; settings may
            change only as :data:`RESUME_RULES` says (:class:`fovit.training.RunFolder`).
        time_limit_min: stop (checkpoint, evaluate, export) once this many minutes of
            optimisation (evaluations excluded) have passed, even before ``steps``; None or 0: no
            limit.
        time_clock: ``wall`` (seconds waited) or ``cpu`` (this process's CPU seconds, all
            threads: on a machine shared with other jobs, the compute the run actually got).
        schedule: ``steps`` (warm-up + cosine over ``steps``) or ``time`` (the cosine spans
            ``time_limit_min`` on ``time_clock``: runs of different cost per step all finish
            their schedule at the same budget).
    """

    NOT_SETTINGS = ("out", "resume", "vit_weights", "overrides", "vit_lr_pretrained")

    data: str
    out: str
    steps: int
    data_keys: Any = None
    policy: str = "fov-unet"
    preset: str = "cpu"
    vit_weights: str | None = None
    overrides: dict[str, Any] = dataclasses.field(default_factory=dict)
    gaze_model: str | None = None
    batch_size: int = 64
    lr: float = 1e-4
    vit_lr: float | None = None
    vit_lr_pretrained: float = 1e-5
    betas: tuple[float, float] = (0.95, 0.999)
    weight_decay: float = 1e-6
    weight_decay_rule: str = "all"
    warmup: int | None = None
    grad_clip: float = 1.0
    ema_decay: float = 0.99
    amp: bool = True
    precision: str = "auto"
    seed: int = 0
    gaze_cache: bool = True
    eval_every: int = 0
    eval_episodes: int = 50
    eval_workers: int = 1
    eval_task: str | None = None
    checkpoint_every: int = 500
    log_every: int = 10
    num_workers: int = 0
    device: str | None = None
    resume: bool = False
    time_limit_min: float | None = None
    time_clock: str = "wall"
    schedule: str = "steps"

    def __post_init__(self) -> None:
        name = type(self).__name__
        self.check_path("data")
        self.check_path("out")
        self.check_int("steps", minimum=1)
        if self.data_keys is not None:
            from fovit_robot.data.lerobot import KeyMap

            self.check_instance("data_keys", KeyMap)
        for field in ("policy", "preset"):
            if not isinstance(getattr(self, field), str):
                self._fail(field, "a name", TypeError)
        self.check_path("vit_weights", optional=True)
        if not isinstance(self.overrides, Mapping) or not all(
            isinstance(key, str) for key in self.overrides
        ):
            self._fail("overrides", "a mapping of PolicyConfig field names to values", TypeError)
        self.overrides = dict(self.overrides)
        self.check_path("gaze_model", optional=True)
        if self.policy == "fov-unet" and self.gaze_model is None:
            raise ValueError(
                f"{name}: policy 'fov-unet' needs --gaze-model (gaze_model: a gaze training run)"
            )
        if self.policy != "fov-unet" and self.gaze_model is not None:
            raise ValueError(
                f"{name}: gaze_model (--gaze-model) is only for fov-unet, not {self.policy!r}"
            )
        self.check_int("batch_size", minimum=1)
        self.check_number("lr", above=0.0)
        self.check_number("vit_lr", minimum=0.0, optional=True)
        self.check_number("vit_lr_pretrained", above=0.0)
        self.check_betas("betas")
        self.check_number("weight_decay", minimum=0.0)
        self.check_choice("weight_decay_rule", WEIGHT_DECAY_RULES)
        self.check_int("warmup", minimum=0, optional=True)
        self.check_number("grad_clip", above=0.0)
        self.check_number("ema_decay", minimum=0.0, below=1.0)
        self.check_bool("amp")
        self.check_choice("precision", training.PRECISIONS)
        self.check_int("seed", minimum=0)
        self.check_bool("gaze_cache")
        self.check_int("eval_every", minimum=0)
        self.check_int("eval_episodes", minimum=1)
        self.check_int("eval_workers", minimum=1)
        if self.eval_task is not None:
            if not isinstance(self.eval_task, str):
                self._fail("eval_task", "None or a task name", TypeError)
            self.eval_task = resolve_task_name(self.eval_task)
        self.check_int("checkpoint_every", minimum=0)
        self.check_int("log_every", minimum=1)
        self.check_int("num_workers", minimum=0)
        self.check_device("device")
        self.check_bool("resume")
        self.check_number("time_limit_min", minimum=0.0, optional=True)
        self.check_choice("time_clock", sorted(training.CLOCKS))
        self.check_choice("schedule", ("steps", "time"))
        if self.schedule == "time" and not self.time_limit_min:
            raise ValueError(
                f"{name}: schedule 'time' needs a time limit (time_limit_min, --time-limit MIN)"
            )

    def resolved_vit_lr(self) -> float:
        """The ViT's learning rate: ``vit_lr``, else ``vit_lr_pretrained`` when it starts from
        ``vit_weights``, else ``lr``."""
        if self.vit_lr is not None:
            return self.vit_lr
        return self.vit_lr_pretrained if self.vit_weights else self.lr


def train_policy(cfg: PolicyTrainConfig) -> Path:
    """Train a policy as ``cfg`` says; returns the path of the exported EMA policy
    (``OUT/policy.safetensors``).

    Raises:
        fovit.training.RunError: ``cfg.out`` holds a run and ``cfg.resume`` is False, or a
            setting that is fixed for a run changed on resume (see :data:`RESUME_RULES`).
        TypeError: ``cfg`` is not a PolicyTrainConfig.
        ValueError: the model config (``cfg.policy``, ``cfg.preset``, ``cfg.overrides``) is
            invalid.
    """
    from fovit_robot.data import EpisodeDataset

    if not isinstance(cfg, PolicyTrainConfig):
        raise TypeError(f"train_policy: expected a PolicyTrainConfig, got {type(cfg).__name__}")
    info = training.init_distributed(cfg.device)
    run = training.RunFolder(
        cfg.out, resume=cfg.resume, logs=("log.jsonl", "evals.jsonl"),
        exports=(POLICY_FILE, BEST_FILE, LEGACY_POLICY_FILE, "best.pt"),
        scratch=(SNAPSHOT_FILE, "eval_snapshot.pt"),
    )  # fmt: skip
    training.seed_everything(cfg.seed)  # the same initial weights on every rank
    policy, dataset, settings = _policy_and_settings(cfg, run, info)
    run.check_settings(settings, RESUME_RULES)
    training.seed_everything(cfg.seed + info.rank)
    if policy.config.gaze_source == "unet" and cfg.gaze_cache:
        gaze = cached_unet_gaze(
            cfg.gaze_model, policy.gaze_model, dataset, policy.config.image_key, info.device
        )
        dataset = GazeCacheDataset(dataset, gaze)
    loader = training.ResumableLoader(  # collate: the dataset's batched gather, not re-stacked
        dataset, cfg.batch_size, seed=cfg.seed, num_workers=cfg.num_workers,
        collate_fn=EpisodeDataset.collate,
    )  # fmt: skip
    optimizer = build_optimizer(
        policy, cfg.lr, settings["vit_lr"], cfg.weight_decay, info.device, betas=cfg.betas,
        weight_decay_rule=cfg.weight_decay_rule,
    )  # fmt: skip
    budget = training.TimeBudget(cfg.time_clock, cfg.time_limit_min)  # evaluations excluded
    scheduler = training.lr_schedule(
        optimizer, cfg.schedule, warmup_steps=settings["warmup"], total_steps=cfg.steps,
        budget=budget,
    )  # fmt: skip
    scaler = training.precision_scaler(info.device, settings["precision"])
    ema = training.EMA(policy, cfg.ema_decay)
    model = training.wrap_ddp(policy, info)
    loop = training.TrainLoop(  # on the time schedule the steps only bound the run
        run, total_steps=cfg.steps, budget=budget, log_every=cfg.log_every,
        checkpoint_every=cfg.checkpoint_every, desc=f"train {cfg.policy}", item_unit="sample",
        show_total=cfg.schedule != "time", policy=policy, optimizer=optimizer,
        scheduler=scheduler, scaler=scaler, ema=ema, loader=loader,
    )  # fmt: skip
    params_m = sum(p.numel() for p in policy.parameters()) / 1e6
    run.write_settings(settings, info={"kind": "policy_run", "params_m": params_m})
    evaluations = TrainingEvaluations(policy, ema, cfg, settings["eval_task"], loop, info)
    step = PolicyStep(model, optimizer, scheduler, scaler, ema, settings["precision"],
                      cfg.grad_clip)  # fmt: skip
    model.train()
    loop.run(
        lambda batch, n: _step_metrics(*step(_to_device(batch, info.device), n)), loader,
        items=cfg.batch_size * info.world_size, after_step=evaluations,
        row=lambda metrics: {**metrics, "lr": _group_lr(optimizer, "head"),
                             "vit_lr": _group_lr(optimizer, "vit"), "train_s": budget.train_s,
                             "wall_s": budget.wall_s},
        extra=lambda: {"best": evaluations.best}, intro=f"precision {settings['precision']}",
    )  # fmt: skip
    export = run.directory / POLICY_FILE
    if info.is_main:
        with ema.swapped_in(policy):
            policy.save(export, extra={"step": loop.step, "ema_decay": cfg.ema_decay,
                                       "best": evaluations.best, "train_seconds": budget.train_s,
                                       "time_clock": cfg.time_clock,
                                       "wall_seconds": budget.wall_s})  # fmt: skip
        loop.bar.write(f"train: wrote {export} (EMA weights, step {loop.step})")
    evaluations.close()
    loop.close()
    training.cleanup_distributed()
    return export


def _policy_and_settings(
    cfg: PolicyTrainConfig, run: training.RunFolder, info: training.DistInfo
) -> tuple[Any, Any, dict[str, Any]]:
    """The policy (its initial weights from the global generators), its dataset and the run's
    settings (``cfg``'s and what the run resolved from it and from the data)."""
    from fovit_robot.policy import GazePolicy, make_config

    config = make_config(cfg.policy, cfg.preset, vit_weights=cfg.vit_weights, **cfg.overrides)
    unet = None
    if cfg.gaze_model is not None:
        from fovit_robot.gaze import load_gaze_model

        unet = load_gaze_model(cfg.gaze_model)
    dataset = _make_dataset(cfg.data, None, config.chunk_size, cfg.data_keys)
    config = sized_to_dataset(config, dataset, cfg.overrides)
    check_policy_inputs(config, dataset)
    policy = GazePolicy(config, stats=dataset.stats, gaze_model=unet).to(info.device)
    warmup = cfg.warmup  # by default a resumed run keeps its warm-up when extended
    if warmup is None:
        warmup = run.saved("warmup", min(DEFAULT_WARMUP, cfg.steps // 10))
    settings = cfg.settings(
        data=str(Path(cfg.data).resolve()),
        task=dataset.task,
        samples=len(dataset),
        config=policy.config.to_dict(),  # what the model resolved (ViT options, UNet)
        gaze_model=None if cfg.gaze_model is None else str(Path(cfg.gaze_model).resolve()),
        batch_size=cfg.batch_size * info.world_size,
        vit_lr=cfg.resolved_vit_lr(),
        warmup=warmup,
        eval_task=cfg.eval_task or dataset.task,
        precision=_resolve_precision(cfg, run, policy, info.device),
    )
    return policy, dataset, settings


def _step_metrics(metrics: Mapping[str, float], grad_norm: torch.Tensor | None) -> dict[str, Any]:
    """A :class:`PolicyStep`'s result as one row of metrics (the log writes the norm as a float)."""
    return {**metrics, "grad_norm": grad_norm}


def _resolve_precision(cfg: PolicyTrainConfig, run, policy, device: torch.device) -> str:
    """The run's precision: a resumed run's own, else ``cfg.precision`` resolved on this machine
    (``auto`` probes the policy's ViT matmul shape, batch x tokens by width by 4 x width)."""
    if cfg.precision == "auto":
        saved = run.saved("precision", None)
        if saved is not None:
            return saved
    tokens = cfg.batch_size * (policy.vit.pattern.num_tokens + policy.config.num_registers)
    width = policy.vit.embed_dim
    return training.resolve_precision(
        cfg.precision, device, amp=cfg.amp, probe_shape=(tokens, width, 4 * width)
    )


class TrainingEvaluations:
    """The evaluations in the simulator during training: every ``cfg.eval_every`` steps and at the
    last step (none when it is 0), of the EMA weights, on rank 0 while the others wait; each in
    ``evals.jsonl``, the EMA weights of the best so far in ``best.safetensors``.

    Called by :meth:`fovit.training.TrainLoop.run` after each step, before its checkpoint (which
    keeps ``best``).

    Args:
        policy: the policy trained.
        ema: its weights' moving average (what is evaluated).
        cfg: the run's settings.
        task: the task evaluated.
        loop: the run's loop (its folder, progress bar and time budget).
        info: this process's place in the run.

    Attributes:
        best: ``{"success_rate", "step"}`` of the best evaluation (-1 and None before the first).
    """

    def __init__(
        self, policy, ema: training.EMA, cfg: PolicyTrainConfig, task: str,
        loop: training.TrainLoop, info: training.DistInfo,
    ) -> None:  # fmt: skip
        self.policy, self.ema, self.cfg, self.task = policy, ema, cfg, task
        self.loop, self.info = loop, info
        self.out = loop.run_folder.directory
        self.best = loop.extra.get("best", {"success_rate": -1.0, "step": None})
        self.log = training.JsonlLogger(self.out / "evals.jsonl")

    def __call__(self, step: int, last: bool) -> None:
        every = self.cfg.eval_every
        if not every or not (step % every == 0 or last):
            return
        result = self.evaluate(step)
        if result is not None:
            self.log.log(step=step, train_s=self.loop.budget.train_s, **result)
            self.loop.bar.write(
                f"eval @ {step}: success {result['success_rate']:.2f} "
                f"[{result['ci_low']:.2f}, {result['ci_high']:.2f}] "
                f"over {result['episodes']} episodes"
            )
            if result["success_rate"] > self.best["success_rate"]:
                self.best = {"success_rate": result["success_rate"], "step": step}
                with self.ema.swapped_in(self.policy):
                    self.policy.save(self.out / BEST_FILE, extra={"step": step, "eval": result})
        self.best = training.broadcast_object(self.best)

    def evaluate(self, step: int) -> dict[str, Any] | None:
        """The EMA weights' evaluation summary on rank 0 (others wait and get None); None too
        when the simulator is unavailable."""
        result = None
        if self.info.is_main:
            from fovit_robot.eval import evaluate_policy

            snapshot = self.out / SNAPSHOT_FILE
            with self.ema.swapped_in(self.policy):
                self.policy.save(snapshot, extra={"step": step})
            try:
                # A private RNG stream: evaluating must not shift the training's random draws.
                with torch.random.fork_rng(devices=[]):
                    result = evaluate_policy(
                        snapshot, task=self.task, episodes=self.cfg.eval_episodes,
                        workers=self.cfg.eval_workers, progress=False,
                    ).summary()  # fmt: skip
            except ImportError as error:
                logger.warning("train: skipping evaluation at step %d: %s", step, error)
            self.policy.train()
        training.barrier()
        return result

    def close(self) -> None:
        self.log.close()


def build_parser() -> argparse.ArgumentParser:
    from fovit.cli import OneLineArgumentParser, add_time_budget_arguments

    parser = OneLineArgumentParser(
        prog="python -m fovit_robot.train",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument(
        "--data",
        required=True,
        help="dataset folder (python -m fovit_robot.record) or a LeRobot dataset root",
    )
    parser.add_argument("--policy", default="fov-unet", choices=list(POLICY_VARIANTS))
    parser.add_argument("--preset", default="cpu", choices=list(SIZE_PRESETS), help="model size")
    parser.add_argument("--gaze-model", default=None, help="gaze run (fov-unet only)")
    parser.add_argument(
        "--vit-weights",
        default=None,
        help="pretrained encoder: fovit.mae export, or a timm ViT checkpoint (.safetensors/.pth)",
    )
    parser.add_argument("--steps", type=int, required=True)
    parser.add_argument("--out", required=True, help="run directory")
    parser.add_argument("--batch", type=int, default=64, help="batch size per process (default 64)")
    parser.add_argument("--lr", type=float, default=1e-4)
    parser.add_argument(
        "--vit-lr", type=float, default=None, help="default --vit-lr-pretrained when pretrained"
    )
    parser.add_argument("--vit-lr-pretrained", type=float, default=1e-5, help="default 1e-5")
    parser.add_argument(
        "--betas", type=float, nargs=2, default=(0.95, 0.999), metavar=("B1", "B2"),
        help="AdamW's betas (default 0.95 0.999)",
    )  # fmt: skip
    parser.add_argument("--weight-decay", type=float, default=1e-6)
    parser.add_argument(
        "--weight-decay-rule",
        default="all",
        choices=WEIGHT_DECAY_RULES,
        help="all (default): every parameter decays; standard: not biases, norms, embeddings",
    )
    parser.add_argument("--warmup", type=int, default=None, help="default min(500, steps/10)")
    parser.add_argument("--grad-clip", type=float, default=1.0)
    parser.add_argument("--ema", type=float, default=0.99, help="EMA decay")
    parser.add_argument("--no-amp", action="store_true", help="no fp16 autocast on CUDA")
    parser.add_argument(
        "--precision",
        default="auto",
        choices=list(training.PRECISIONS),
        help="auto (default): fp16 autocast on CUDA; bf16 on a CPU only where it has native bf16 "
        "and measures faster, else fp32",
    )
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
    add_time_budget_arguments(
        parser,
        limit_help="stop after MIN minutes of optimisation (evaluations excluded)",
        schedule_help="cosine over --steps, or over --time-limit on --time-clock "
        "(compute-matched runs)",
    )
    parser.add_argument(
        "--set",
        nargs="*",
        default=[],
        metavar="KEY=VALUE",
        help="override PolicyConfig fields, e.g. --set depth=2 flow_steps=4",
    )
    from fovit_robot.data.lerobot import add_key_arguments

    add_key_arguments(parser)
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(message)s")
    from fovit.cli import run_command

    return run_command("python -m fovit_robot.train", lambda: _run(args))


# PolicyTrainConfig fields whose option has another name (the rest are --field-name).
FLAGS = {
    "batch_size": "--batch", "ema_decay": "--ema", "num_workers": "--workers",
    "time_limit_min": "--time-limit", "overrides": "--set", "amp": "--no-amp",
    "gaze_cache": "--no-gaze-cache",
}  # fmt: skip


def _run(args: argparse.Namespace) -> int:
    from fovit.cli import check_input, check_output_folder, checked_config

    config = checked_config(lambda: train_config(args), FLAGS)  # every value, before any work
    check_output_folder(config.out, "--out")
    check_input(config.data, "--data", "a dataset folder or a LeRobot root")
    check_input(config.gaze_model, "--gaze-model", "a gaze run or its gaze.safetensors")
    check_input(config.vit_weights, "--vit-weights", "a ViT file or a timm checkpoint")
    train_policy(config)
    return 0


def train_command(cfg: PolicyTrainConfig) -> list[str]:
    """The ``python -m fovit_robot.train`` line that trains as ``cfg`` says (what a caller of
    :func:`train_policy` logs; :func:`train_config` of its parse gives ``cfg`` back)."""
    from fovit.cli import config_command
    from fovit_robot.data.lerobot import key_arguments

    return config_command(build_parser(), cfg, FLAGS, expand={"data_keys": key_arguments})


def train_config(args: argparse.Namespace) -> PolicyTrainConfig:
    """The PolicyTrainConfig of the parsed options (validated: a bad value raises)."""
    from fovit_robot.data.lerobot import keys_from_args

    return PolicyTrainConfig(
        data=args.data, out=args.out, steps=args.steps, data_keys=keys_from_args(args),
        policy=args.policy, preset=args.preset, vit_weights=args.vit_weights,
        overrides=parse_overrides(args.set), gaze_model=args.gaze_model, batch_size=args.batch,
        lr=args.lr, vit_lr=args.vit_lr, vit_lr_pretrained=args.vit_lr_pretrained,
        betas=tuple(args.betas), weight_decay=args.weight_decay,
        weight_decay_rule=args.weight_decay_rule, warmup=args.warmup,
        grad_clip=args.grad_clip, ema_decay=args.ema, amp=not args.no_amp,
        precision=args.precision, seed=args.seed,
        gaze_cache=not args.no_gaze_cache, eval_every=args.eval_every,
        eval_episodes=args.eval_episodes, eval_workers=args.eval_workers,
        eval_task=args.eval_task, checkpoint_every=args.checkpoint_every,
        log_every=args.log_every, num_workers=args.workers, device=args.device,
        resume=args.resume, time_limit_min=args.time_limit, time_clock=args.time_clock,
        schedule=args.schedule,
    )  # fmt: skip


if __name__ == "__main__":
    sys.exit(main())

"""Shared training machinery for every fovit trainer (MAE pretraining, robot policies).

One place for the parts that every training loop needs and that are easy to get subtly wrong:

- ``init_distributed``: torch.distributed from the torchrun environment (nccl on CUDA, gloo on
  CPU), rank and world-size helpers, DistributedDataParallel wrapping.
- ``seed_everything``, ``get_rng_state`` / ``set_rng_state``: python, numpy, torch and CUDA
  generators.
- ``cosine_schedule``: linear warm-up then cosine decay, as a ``LambdaLR``.
- ``ResumableLoader``: epoch-by-epoch batches through a ``DistributedSampler`` whose position
  (epoch, batch) is saved and restored, so a resumed run sees exactly the batches the uninterrupted
  run would have seen.
- ``CheckpointManager``: atomic, checksummed checkpoints (:mod:`fovit.checkpoint`: safetensors +
  JSON, no pickle) every N steps and at the end; restores model, optimizer, scheduler, GradScaler,
  EMA, data position and every rank's RNG states, so that resuming on CPU is bit-exact; falls back
  to the newest intact checkpoint.
- ``RunFolder``, ``ResumeRules``, ``RunError``: the run skeleton of every trainer: an existing run
  is never overwritten, ``--resume`` continues the newest intact checkpoint (or restarts a run that
  stopped before its first), settings changed on resume are applied or refused by name, and logs
  never hold a step twice.
- ``JsonlLogger`` (rank 0, append, flushed), ``ProgressBar`` (no tqdm), ``autocast`` /
  ``grad_scaler`` (AMP on CUDA only), ``optimizer_step`` and ``EMA`` (with a swap-in context
  manager for evaluation).

Exact resume needs two things from the caller: every random draw of a step comes from the
generators that the checkpoint captures (the global torch/numpy/python ones), and per-sample data
randomness is a function of (seed, epoch, index), e.g. through :func:`sample_rng`, rather than of a
worker's running generator.
"""

from __future__ import annotations

import contextlib
import datetime
import json
import math
import os
import random
import re
import sys
import time
import warnings
from collections import deque
from collections.abc import Callable, Iterator, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
import torch.distributed as dist
from torch import nn
from torch.utils.data import DataLoader, Dataset, DistributedSampler

from fovit import checkpoint as checkpoint_format
from fovit.utils import atomic_write_bytes, atomic_write_text

__all__ = [
    "DistInfo",
    "init_distributed",
    "cleanup_distributed",
    "get_rank",
    "get_world_size",
    "is_main_process",
    "barrier",
    "all_reduce_mean",
    "all_gather_objects",
    "broadcast_object",
    "wrap_ddp",
    "unwrap_model",
    "seed_everything",
    "sample_rng",
    "get_rng_state",
    "set_rng_state",
    "WarmupCosine",
    "cosine_schedule",
    "ResumableSampler",
    "ResumableLoader",
    "CheckpointManager",
    "load_checkpoint",
    "RunError",
    "ResumeRules",
    "RunFolder",
    "JsonlLogger",
    "read_jsonl",
    "ProgressBar",
    "autocast",
    "grad_scaler",
    "optimizer_step",
    "EMA",
]

CHECKPOINT_FORMAT = "fovit.training/1"


# --------------------------------------------------------------------------------------------------
# torch.distributed
# --------------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class DistInfo:
    """Where this process sits in a (possibly single-process) run.

    Attributes:
        rank: global rank, 0 .. world_size - 1.
        world_size: number of processes.
        local_rank: rank on this node (selects the CUDA device).
        device: the device this process computes on.
        backend: "nccl" or "gloo" when a process group was created, else None.
    """

    rank: int
    world_size: int
    local_rank: int
    device: torch.device
    backend: str | None

    @property
    def is_main(self) -> bool:
        """True on rank 0, the process that writes logs and checkpoints."""
        return self.rank == 0

    @property
    def is_distributed(self) -> bool:
        """True when more than one process takes part."""
        return self.world_size > 1


def _env_int(name: str, default: int) -> int:
    value = os.environ.get(name)
    if value is None or value == "":
        return default
    try:
        return int(value)
    except ValueError:
        raise ValueError(f"environment variable {name}={value!r} must be an integer") from None


def init_distributed(
    device: str | torch.device | None = None,
    backend: str | None = None,
    timeout_s: float = 1800.0,
) -> DistInfo:
    """Set up torch.distributed from the variables torchrun exports (RANK, WORLD_SIZE, LOCAL_RANK).

    Without those variables this is a single process (rank 0 of 1) and no process group is created.
    Launch several processes with ``torchrun --nproc-per-node N -m your.module ...``; multi-node
    runs add torchrun's ``--nnodes``/``--rdzv-*`` options, nothing here changes.

    Args:
        device: "cpu", "cuda" (becomes cuda:LOCAL_RANK), a full device, or None for CUDA when
            available.
        backend: process-group backend; None picks "nccl" for CUDA and "gloo" for CPU.
        timeout_s: collective timeout in seconds.

    Returns:
        The process's DistInfo.
    """
    world_size = _env_int("WORLD_SIZE", 1)
    rank = _env_int("RANK", 0)
    local_rank = _env_int("LOCAL_RANK", rank)
    if world_size < 1:
        raise ValueError(f"WORLD_SIZE must be >= 1, got {world_size}")
    if not 0 <= rank < world_size:
        raise ValueError(f"RANK must be in [0, {world_size}), got {rank}")

    if device is None:
        device = "cuda" if torch.cuda.is_available() else "cpu"
    device = torch.device(device)
    if device.type == "cuda":
        if not torch.cuda.is_available():
            raise ValueError(f"device {device} requested but CUDA is not available")
        if device.index is None:
            device = torch.device("cuda", local_rank % torch.cuda.device_count())
        torch.cuda.set_device(device)

    chosen_backend = None
    if world_size > 1:
        chosen_backend = backend or ("nccl" if device.type == "cuda" else "gloo")
        if not dist.is_initialized():
            dist.init_process_group(
                backend=chosen_backend,
                init_method="env://",
                rank=rank,
                world_size=world_size,
                timeout=datetime.timedelta(seconds=timeout_s),
            )
    return DistInfo(rank, world_size, local_rank, device, chosen_backend)


def cleanup_distributed() -> None:
    """Destroy the process group if one exists (call once at the end of a run)."""
    if dist.is_available() and dist.is_initialized():
        dist.destroy_process_group()


def _dist_active() -> bool:
    return dist.is_available() and dist.is_initialized()


def get_rank() -> int:
    """Global rank (0 without a process group)."""
    return dist.get_rank() if _dist_active() else 0


def get_world_size() -> int:
    """Number of processes (1 without a process group)."""
    return dist.get_world_size() if _dist_active() else 1


def is_main_process() -> bool:
    """True on rank 0."""
    return get_rank() == 0


def barrier() -> None:
    """Wait for all ranks (no-op in a single process)."""
    if _dist_active():
        dist.barrier()


def all_reduce_mean(value: torch.Tensor) -> torch.Tensor:
    """Mean of a tensor over all ranks (a detached copy; the input is untouched).

    Args:
        value: any-shape tensor on this process's device.

    Returns:
        Tensor of the same shape, the element-wise mean over ranks.
    """
    out = value.detach().clone()
    if _dist_active():
        dist.all_reduce(out, op=dist.ReduceOp.SUM)
        out /= dist.get_world_size()
    return out


def all_gather_objects(obj: Any) -> list[Any]:
    """Every rank's picklable ``obj``, in rank order ([obj] in a single process)."""
    if not _dist_active():
        return [obj]
    gathered: list[Any] = [None] * dist.get_world_size()
    dist.all_gather_object(gathered, obj)
    return gathered


def broadcast_object(obj: Any, src: int = 0) -> Any:
    """Rank ``src``'s picklable ``obj`` on every rank."""
    if not _dist_active():
        return obj
    box = [obj]
    dist.broadcast_object_list(box, src=src)
    return box[0]


def wrap_ddp(model: nn.Module, info: DistInfo, **ddp_kwargs: Any) -> nn.Module:
    """Wrap ``model`` (already on ``info.device``) in DistributedDataParallel when distributed.

    DDP broadcasts rank 0's parameters and buffers at construction, so every rank starts identical
    even when ranks were seeded differently.
    """
    if not info.is_distributed:
        return model
    if info.device.type == "cuda":
        ddp_kwargs.setdefault("device_ids", [info.device.index])
    return nn.parallel.DistributedDataParallel(model, **ddp_kwargs)


def unwrap_model(model: nn.Module) -> nn.Module:
    """The module inside a DDP (or torch.compile) wrapper; the model itself otherwise."""
    while True:
        if isinstance(model, nn.parallel.DistributedDataParallel):
            model = model.module
        elif hasattr(model, "_orig_mod") and isinstance(model._orig_mod, nn.Module):
            model = model._orig_mod
        else:
            return model


# --------------------------------------------------------------------------------------------------
# Seeding and RNG state
# --------------------------------------------------------------------------------------------------


def _check_seed(seed: Any) -> int:
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)):
        raise TypeError(f"seed must be an int, got {type(seed).__name__} {seed!r}")
    if seed < 0:
        raise ValueError(f"seed must be >= 0, got {seed}")
    return int(seed)


def seed_everything(seed: int) -> None:
    """Seed python's ``random``, numpy's global generator and torch (CPU and every CUDA device).

    In a distributed run pass ``seed + rank`` so that ranks draw different masks/augmentations; DDP
    makes the initial weights identical anyway.
    """
    seed = _check_seed(seed)
    random.seed(seed)
    np.random.seed(seed % 2**32)
    torch.manual_seed(seed)


def sample_rng(*keys: int) -> np.random.Generator:
    """A numpy generator that depends only on ``keys``, e.g. ``sample_rng(seed, epoch, index)``.

    Data pipelines that draw per-sample randomness this way give the same sample wherever and
    whenever it is loaded (any worker, any number of workers, before or after a resume).
    """
    return np.random.default_rng(np.random.SeedSequence([_check_seed(k) for k in keys]))


def get_rng_state() -> dict[str, Any]:
    """Snapshot of the python, numpy, torch and CUDA global generators.

    Holds only tensors and plain python values, so a checkpoint stores it exactly (as tensors and
    JSON, see :func:`fovit.checkpoint.flatten`).
    """
    py_version, py_internal, py_gauss = random.getstate()
    np_name, np_keys, np_pos, np_has_gauss, np_gauss = np.random.get_state()
    state: dict[str, Any] = {
        "python": [py_version, list(py_internal), py_gauss],
        "numpy": {
            "name": np_name,
            "keys": torch.from_numpy(np_keys.astype(np.int64)),
            "pos": int(np_pos),
            "has_gauss": int(np_has_gauss),
            "cached_gaussian": float(np_gauss),
        },
        "torch": torch.get_rng_state(),
    }
    if torch.cuda.is_available() and torch.cuda.is_initialized():
        state["cuda"] = torch.cuda.get_rng_state_all()
    return state


def set_rng_state(state: Mapping[str, Any]) -> None:
    """Restore a snapshot taken by :func:`get_rng_state`."""
    py_version, py_internal, py_gauss = state["python"]
    random.setstate((py_version, tuple(py_internal), py_gauss))
    np_state = state["numpy"]
    np.random.set_state(
        (
            np_state["name"],
            np_state["keys"].numpy().astype(np.uint32),
            np_state["pos"],
            np_state["has_gauss"],
            np_state["cached_gaussian"],
        )
    )
    torch.set_rng_state(state["torch"])
    if "cuda" in state and torch.cuda.is_available():
        cuda_states = state["cuda"]
        if len(cuda_states) == torch.cuda.device_count():
            torch.cuda.set_rng_state_all(cuda_states)
        else:
            warnings.warn(
                f"checkpoint holds {len(cuda_states)} CUDA RNG states but "
                f"{torch.cuda.device_count()} devices are visible; CUDA generators are not "
                "restored",
                stacklevel=2,
            )


# --------------------------------------------------------------------------------------------------
# Learning-rate schedule
# --------------------------------------------------------------------------------------------------


class WarmupCosine:
    """LR multiplier: linear warm-up to 1 over ``warmup_steps``, then cosine decay to ``min_ratio``.

    ``factor(s)`` for s < warmup is (s + 1) / warmup, so the very first step already learns; the
    cosine runs from step ``warmup_steps`` (factor 1) to ``total_steps`` (factor ``min_ratio``) and
    stays there after. A class, not a lambda, so that ``LambdaLR.state_dict()`` records its
    settings.
    """

    def __init__(self, warmup_steps: int, total_steps: int, min_ratio: float = 0.0) -> None:
        if isinstance(total_steps, bool) or not isinstance(total_steps, int) or total_steps < 1:
            raise ValueError(f"total_steps must be a positive int, got {total_steps!r}")
        if isinstance(warmup_steps, bool) or not isinstance(warmup_steps, int):
            raise TypeError(f"warmup_steps must be an int, got {warmup_steps!r}")
        if not 0 <= warmup_steps <= total_steps:
            raise ValueError(
                f"warmup_steps must be in [0, total_steps={total_steps}], got {warmup_steps}"
            )
        if not 0.0 <= min_ratio <= 1.0:
            raise ValueError(f"min_ratio must be in [0, 1], got {min_ratio}")
        self.warmup_steps = warmup_steps
        self.total_steps = total_steps
        self.min_ratio = float(min_ratio)

    def __call__(self, step: int) -> float:
        if step < self.warmup_steps:
            return (step + 1) / self.warmup_steps
        decay_steps = self.total_steps - self.warmup_steps
        progress = 1.0 if decay_steps == 0 else min(1.0, (step - self.warmup_steps) / decay_steps)
        return self.min_ratio + (1.0 - self.min_ratio) * 0.5 * (1.0 + math.cos(math.pi * progress))


def cosine_schedule(
    optimizer: torch.optim.Optimizer,
    warmup_steps: int,
    total_steps: int,
    min_lr_ratio: float = 0.0,
) -> torch.optim.lr_scheduler.LambdaLR:
    """Warm-up + cosine schedule, stepped once per optimizer step (see :class:`WarmupCosine`)."""
    return torch.optim.lr_scheduler.LambdaLR(
        optimizer, WarmupCosine(warmup_steps, total_steps, min_lr_ratio)
    )


class BudgetCosine:
    """Warm-up + cosine over a budget of seconds instead of steps; a drop-in for a scheduler.

    After each ``step()`` the learning rate of every parameter group is its initial lr times
    ``min(1, (n + 1) / warmup_steps) * cos_factor(elapsed() / budget_s)``, where ``n`` counts the
    steps so far and ``cos_factor`` falls from 1 to ``min_ratio`` as the elapsed fraction goes from
    0 to 1 (and stays there). Runs with different costs per step (a 324-token and a 20-token ViT)
    then all finish their schedule at the same compute budget: the compute-matched comparison.

    Args:
        optimizer: its groups' ``lr`` are set; their starting values are kept as ``initial_lr``.
        warmup_steps: linear warm-up length in steps (>= 0).
        budget_s: seconds (on the caller's clock) the schedule spans (> 0).
        elapsed: returns the seconds spent so far on that clock (e.g. CPU seconds of training).
        min_ratio: final lr / initial lr.
    """

    def __init__(
        self,
        optimizer: torch.optim.Optimizer,
        warmup_steps: int,
        budget_s: float,
        elapsed: Any,
        min_ratio: float = 0.0,
    ) -> None:
        if isinstance(warmup_steps, bool) or not isinstance(warmup_steps, int) or warmup_steps < 0:
            raise ValueError(
                f"BudgetCosine: warmup_steps must be an int >= 0, got {warmup_steps!r}"
            )
        if not (isinstance(budget_s, (int, float)) and math.isfinite(budget_s) and budget_s > 0):
            raise ValueError(
                f"BudgetCosine: budget_s must be a finite number > 0, got {budget_s!r}"
            )
        if not 0.0 <= min_ratio <= 1.0:
            raise ValueError(f"BudgetCosine: min_ratio must be in [0, 1], got {min_ratio}")
        self.optimizer = optimizer
        self.warmup_steps = warmup_steps
        self.budget_s = float(budget_s)
        self.elapsed = elapsed
        self.min_ratio = float(min_ratio)
        self.steps = 0
        for group in optimizer.param_groups:
            group.setdefault("initial_lr", group["lr"])
        self._apply()

    def factor(self) -> float:
        """The current lr multiplier."""
        warm = 1.0 if self.warmup_steps == 0 else min(1.0, (self.steps + 1) / self.warmup_steps)
        progress = min(1.0, max(0.0, float(self.elapsed()) / self.budget_s))
        cosine = 0.5 * (1.0 + math.cos(math.pi * progress))
        return warm * (self.min_ratio + (1.0 - self.min_ratio) * cosine)

    def _apply(self) -> None:
        factor = self.factor()
        for group in self.optimizer.param_groups:
            group["lr"] = group["initial_lr"] * factor

    def step(self) -> None:
        self.steps += 1
        self._apply()

    def get_last_lr(self) -> list[float]:
        return [group["lr"] for group in self.optimizer.param_groups]

    def state_dict(self) -> dict[str, Any]:
        return {"steps": self.steps, "warmup_steps": self.warmup_steps,
                "budget_s": self.budget_s, "min_ratio": self.min_ratio}  # fmt: skip

    def load_state_dict(self, state: Mapping[str, Any]) -> None:
        """Restore the step count; the budget and warm-up are this run's (they may be extended)."""
        self.steps = int(state["steps"])
        self._apply()


# --------------------------------------------------------------------------------------------------
# Data order that survives a resume
# --------------------------------------------------------------------------------------------------


class ResumableSampler(DistributedSampler):
    """A DistributedSampler that can start part-way through an epoch.

    Order per epoch is DistributedSampler's (a permutation seeded by seed + epoch, split over
    ranks); ``set_position(epoch, start)`` skips the first ``start`` indices of this rank's share
    without loading them. Works without a process group when ``num_replicas`` and ``rank`` are
    given (or default to 1, 0).
    """

    def __init__(
        self,
        dataset: Dataset,
        num_replicas: int | None = None,
        rank: int | None = None,
        shuffle: bool = True,
        seed: int = 0,
        drop_last: bool = False,
    ) -> None:
        super().__init__(
            dataset,
            num_replicas=get_world_size() if num_replicas is None else num_replicas,
            rank=get_rank() if rank is None else rank,
            shuffle=shuffle,
            seed=_check_seed(seed),
            drop_last=drop_last,
        )
        self.start_index = 0

    def set_position(self, epoch: int, start_index: int = 0) -> None:
        """Next iteration yields epoch ``epoch`` from this rank's ``start_index``-th index on."""
        if not 0 <= start_index <= self.num_samples:
            raise ValueError(f"start_index must be in [0, {self.num_samples}], got {start_index}")
        self.set_epoch(epoch)
        self.start_index = start_index

    def __iter__(self) -> Iterator[int]:
        indices = list(super().__iter__())
        return iter(indices[self.start_index :])

    def __len__(self) -> int:
        return self.num_samples - self.start_index


class ResumableLoader:
    """Endless, epoch-by-epoch batches whose position is part of a checkpoint.

    Iterating yields batches forever (epoch after epoch); ``epoch`` and ``batch_in_epoch`` always
    describe the position after the batch last yielded. ``state_dict()`` / ``load_state_dict()``
    make a resumed run continue with exactly the next batch. Before each epoch,
    ``dataset.set_epoch(epoch)`` is called when the dataset has it (workers are not persistent, so
    they see the new epoch).

    Args:
        dataset: a map-style dataset.
        batch_size: samples per batch on this process.
        shuffle: shuffle each epoch.
        drop_last: drop the last incomplete batch of an epoch (and make ranks' shares equal).
        seed: shuffling seed (the same on every rank).
        num_workers: DataLoader worker processes.
        num_replicas, rank: default to the process group's world size and rank.
        collate_fn, pin_memory: passed to DataLoader.
    """

    def __init__(
        self,
        dataset: Dataset,
        batch_size: int,
        *,
        shuffle: bool = True,
        drop_last: bool = True,
        seed: int = 0,
        num_workers: int = 0,
        num_replicas: int | None = None,
        rank: int | None = None,
        collate_fn: Callable[[list[Any]], Any] | None = None,
        pin_memory: bool = False,
    ) -> None:
        if isinstance(batch_size, bool) or not isinstance(batch_size, int) or batch_size < 1:
            raise ValueError(f"batch_size must be a positive int, got {batch_size!r}")
        if isinstance(num_workers, bool) or not isinstance(num_workers, int) or num_workers < 0:
            raise ValueError(f"num_workers must be an int >= 0, got {num_workers!r}")
        self.dataset = dataset
        self.batch_size = batch_size
        self.drop_last = drop_last
        self.seed = _check_seed(seed)
        self.num_workers = num_workers
        self.collate_fn = collate_fn
        self.pin_memory = pin_memory
        self.sampler = ResumableSampler(
            dataset, num_replicas, rank, shuffle=shuffle, seed=seed, drop_last=drop_last
        )
        if self.steps_per_epoch == 0:
            raise ValueError(
                f"dataset of {len(dataset)} samples gives no full batch of {batch_size} per "
                f"process ({self.sampler.num_replicas} processes): use a smaller batch or more data"
            )
        self.epoch = 0
        self.batch_in_epoch = 0

    @property
    def steps_per_epoch(self) -> int:
        """Batches per epoch on this process."""
        per_rank = self.sampler.num_samples
        return (
            per_rank // self.batch_size if self.drop_last else math.ceil(per_rank / self.batch_size)
        )

    def state_dict(self) -> dict[str, int]:
        """Position after the last yielded batch."""
        return {"epoch": self.epoch, "batch_in_epoch": self.batch_in_epoch, "seed": self.seed}

    def load_state_dict(self, state: Mapping[str, int]) -> None:
        """Continue from a saved position (the next batch is the one after it)."""
        if state.get("seed", self.seed) != self.seed:
            warnings.warn(
                f"data seed changed from {state['seed']} to {self.seed}: resumed order differs",
                stacklevel=2,
            )
        self.epoch = int(state["epoch"])
        self.batch_in_epoch = int(state["batch_in_epoch"])
        if self.batch_in_epoch > self.steps_per_epoch:
            raise ValueError(
                f"saved position batch {self.batch_in_epoch} exceeds {self.steps_per_epoch} "
                "batches per epoch: dataset, batch size or world size changed since the checkpoint"
            )

    def __iter__(self) -> Iterator[Any]:
        while True:
            if self.batch_in_epoch >= self.steps_per_epoch:
                self.epoch += 1
                self.batch_in_epoch = 0
            self.sampler.set_position(self.epoch, self.batch_in_epoch * self.batch_size)
            if hasattr(self.dataset, "set_epoch"):
                self.dataset.set_epoch(self.epoch)
            # A private generator: creating the iterator must not consume the global torch RNG,
            # whose state the checkpoint captures (it seeds worker base seeds).
            generator = torch.Generator().manual_seed(self.seed * 100_003 + self.epoch)
            loader = DataLoader(
                self.dataset,
                batch_size=self.batch_size,
                sampler=self.sampler,
                drop_last=self.drop_last,
                num_workers=self.num_workers,
                collate_fn=self.collate_fn,
                pin_memory=self.pin_memory,
                generator=generator,
                persistent_workers=False,
            )
            for batch in loader:
                self.batch_in_epoch += 1
                yield batch
            self.epoch += 1
            self.batch_in_epoch = 0


# --------------------------------------------------------------------------------------------------
# Checkpoints
# --------------------------------------------------------------------------------------------------

CHECKPOINT_KIND = "training"  # the kind of a training checkpoint in fovit's format
_CHECKPOINT_EXPECTED = "a training checkpoint written by fovit.training.CheckpointManager"
_CHECKPOINT_RECREATE = (
    "Re-create it with this fovit: resume the run from an older intact checkpoint (--resume takes "
    "the newest intact one) or start the run again."
)
_CHECKPOINT_PARTS = ("step", "state", "rng", "world_size", "extra")


def _checkpoint_from_legacy(content: Any) -> tuple[str, dict[str, Any], dict[str, torch.Tensor]]:
    """An old ``step_*.pt`` (read with weights_only=True) as (kind, meta tree, tensors)."""
    if not isinstance(content, dict) or content.get("format") != CHECKPOINT_FORMAT:
        found = content.get("format") if isinstance(content, dict) else type(content).__name__
        raise ValueError(f"its format is {found!r}, not {CHECKPOINT_FORMAT!r}")
    tree, tensors = checkpoint_format.flatten({key: content[key] for key in _CHECKPOINT_PARTS})
    return CHECKPOINT_KIND, tree, tensors


def load_checkpoint(path: str | os.PathLike, map_location: Any = "cpu") -> dict[str, Any]:
    """Read and verify a training checkpoint written by :class:`CheckpointManager`.

    The file is fovit's checkpoint format (:mod:`fovit.checkpoint`): tensors in safetensors, the
    rest (step, optimizer hyper-parameters, schedule, RNG states, data position, extra) as a JSON
    tree, all under one SHA-256. Old ``step_*.pt`` files are read with ``weights_only=True``.
    Nothing is ever unpickled with code.

    Returns:
        The checkpoint dict: "format", "step", "state" (name -> state dict), "rng" (one per rank),
        "world_size", "extra".

    Raises:
        FileNotFoundError: no such file.
        fovit.checkpoint.CheckpointError: not a readable, intact training checkpoint (its
            subclass CorruptCheckpointError for a truncated file or a checksum mismatch).
    """
    stored = checkpoint_format.load(
        path,
        CHECKPOINT_KIND,
        expected=_CHECKPOINT_EXPECTED,
        legacy=_checkpoint_from_legacy,
        recreate=_CHECKPOINT_RECREATE,
        map_location=map_location,
    )
    try:
        content = checkpoint_format.unflatten(stored.meta, stored.tensors)
    except KeyError as error:
        raise checkpoint_format.CorruptCheckpointError(
            f"{os.fspath(path)!r} is damaged: tensor {error} named in its metadata is missing"
        ) from None
    missing = [key for key in _CHECKPOINT_PARTS if key not in content]
    if missing:
        raise checkpoint_format.CheckpointError(
            f"{os.fspath(path)!r} is a fovit training checkpoint without {missing}"
        )
    return {"format": CHECKPOINT_FORMAT, **{key: content[key] for key in _CHECKPOINT_PARTS}}


def _check_module_state(
    name: str, module: nn.Module, saved: Mapping[str, Any], source: str
) -> None:
    """Refuse, in words, a state dict of another architecture (before load_state_dict does)."""
    current = module.state_dict()
    missing = sorted(set(current) - set(saved))
    unexpected = sorted(set(saved) - set(current))
    reshaped = [
        f"{key} {tuple(saved[key].shape)} saved vs {tuple(value.shape)} here"
        for key, value in current.items()
        if key in saved and isinstance(saved[key], torch.Tensor) and saved[key].shape != value.shape
    ]
    if not (missing or unexpected or reshaped):
        return
    details = []
    if reshaped:
        details.append(f"{len(reshaped)} tensors of another shape ({'; '.join(reshaped[:3])})")
    if missing:
        details.append(f"{len(missing)} tensors missing ({', '.join(missing[:3])})")
    if unexpected:
        details.append(f"{len(unexpected)} unknown tensors ({', '.join(unexpected[:3])})")
    raise checkpoint_format.CheckpointError(
        f"{source} holds a {name} of another architecture than the one built now: "
        f"{', '.join(details)}"
    )


class CheckpointManager:
    """Atomic, verified, resumable training checkpoints in one directory.

    Tracks named objects that have ``state_dict()`` / ``load_state_dict()`` (model, optimizer,
    scheduler, GradScaler, EMA, ResumableLoader, ...; DDP wrappers are unwrapped). Every checkpoint
    also stores each rank's RNG states. Files are ``step_00001234.safetensors`` in fovit's
    checkpoint format (see :func:`load_checkpoint`), written to a temporary name and renamed; the
    newest ``keep`` are kept. Old ``step_*.pt`` files in the directory are still found and read.

    ``save`` and ``maybe_save`` are collective in a distributed run (they gather RNG states): call
    them on every rank. Only rank 0 writes.

    Args:
        directory: where checkpoints live (created on first save).
        every: save when ``step % every == 0`` in :meth:`maybe_save` (0: only final saves).
        keep: how many of the newest checkpoints to keep (>= 1).
        **tracked: the objects to save and restore, by name.
    """

    _name = re.compile(r"^step_(\d+)(\.safetensors|\.pt)$")

    def __init__(
        self, directory: str | os.PathLike, *, every: int = 0, keep: int = 2, **tracked: Any
    ) -> None:
        if isinstance(every, bool) or not isinstance(every, int) or every < 0:
            raise ValueError(f"every must be an int >= 0, got {every!r}")
        if isinstance(keep, bool) or not isinstance(keep, int) or keep < 1:
            raise ValueError(f"keep must be an int >= 1, got {keep!r}")
        for name, obj in tracked.items():
            if obj is None:
                continue
            if not (hasattr(obj, "state_dict") and hasattr(obj, "load_state_dict")):
                raise TypeError(f"tracked object {name!r} ({type(obj).__name__}) has no state_dict")
        self.directory = Path(directory)
        self.every = every
        self.keep = keep
        self.tracked = {name: obj for name, obj in tracked.items() if obj is not None}

    def path_for(self, step: int) -> Path:
        """File name of the checkpoint at ``step``."""
        return self.directory / f"step_{step:08d}{checkpoint_format.SUFFIX}"

    @classmethod
    def step_of(cls, path: str | os.PathLike) -> int:
        """The step in a checkpoint's file name."""
        match = cls._name.match(Path(path).name)
        if match is None:
            raise ValueError(f"{os.fspath(path)!r} is not named like a checkpoint (step_N)")
        return int(match.group(1))

    def checkpoints(self) -> list[Path]:
        """Existing checkpoint files, oldest first (at one step, an old .pt before the new file)."""
        if not self.directory.is_dir():
            return []
        found = []
        for path in self.directory.iterdir():
            match = self._name.match(path.name)
            if match:
                current = match.group(2) == checkpoint_format.SUFFIX
                found.append((int(match.group(1)), current, path))
        return [path for *_, path in sorted(found)]

    def load_latest(self, map_location: Any = "cpu") -> tuple[Path, dict[str, Any]] | None:
        """The newest checkpoint that reads and verifies, loaded.

        A newer one that is truncated, fails its checksum or cannot be read safely is skipped
        with a warning naming it; older ones are tried in turn.

        Returns:
            ``(path, checkpoint)`` or None when the directory holds no checkpoint.

        Raises:
            fovit.checkpoint.CorruptCheckpointError: checkpoints exist but none is intact.
        """
        bad: list[tuple[Path, str]] = []
        for path in reversed(self.checkpoints()):
            try:
                checkpoint = load_checkpoint(path, map_location=map_location)
            except checkpoint_format.CheckpointError as error:
                bad.append((path, str(error)))
                continue
            for skipped, error in bad:
                warnings.warn(
                    f"skipping checkpoint {skipped.name}: {error}; using {path.name}, the newest "
                    "intact one",
                    stacklevel=2,
                )
            return path, checkpoint
        if bad:
            raise checkpoint_format.CorruptCheckpointError(
                f"no intact checkpoint in {str(self.directory)!r}: "
                f"{' | '.join(error for _, error in bad)}"
            )
        return None

    def latest(self) -> Path | None:
        """The newest intact checkpoint (read and verified, see :meth:`load_latest`), or None."""
        found = self.load_latest()
        return None if found is None else found[0]

    def save(self, step: int, **extra: Any) -> Path | None:
        """Write a checkpoint for ``step`` (after that optimizer step). Returns its path on rank 0.

        Checkpoints of later steps (left by a run that was resumed from an earlier one) are
        removed, then all but the newest ``keep``.

        Args:
            step: optimizer steps done.
            **extra: small JSON-able values (configs as dicts, metrics) stored under "extra".
        """
        rng_states = all_gather_objects(get_rng_state())
        if not is_main_process():
            return None
        state = {}
        for name, obj in self.tracked.items():
            target = unwrap_model(obj) if isinstance(obj, nn.Module) else obj
            state[name] = target.state_dict()
        content = {
            "step": int(step),
            "state": state,
            "rng": rng_states,
            "world_size": get_world_size(),
            "extra": extra,
        }
        tree, tensors = checkpoint_format.flatten(content)
        path = self.path_for(step)
        checkpoint_format.save(path, CHECKPOINT_KIND, tensors, tree)
        for other in self.checkpoints():
            if other != path and self.step_of(other) >= step:  # an abandoned future, or an old .pt
                with contextlib.suppress(FileNotFoundError):
                    other.unlink()
        for old in self.checkpoints()[: -self.keep]:
            with contextlib.suppress(FileNotFoundError):
                old.unlink()
        return path

    def maybe_save(self, step: int, *, final: bool = False, **extra: Any) -> Path | None:
        """Save when ``step`` is a multiple of ``every`` or ``final`` is True (collective)."""
        if final or (self.every > 0 and step % self.every == 0):
            return self.save(step, **extra)
        return None

    def restore(
        self,
        path: str | os.PathLike | None = None,
        *,
        map_location: Any = "cpu",
        checkpoint: Mapping[str, Any] | None = None,
    ) -> dict[str, Any] | None:
        """Load a checkpoint into the tracked objects and the RNGs.

        Args:
            path: a checkpoint file; None takes the newest intact one in the directory.
            map_location: where tensors are loaded (then moved by each load_state_dict).
            checkpoint: an already loaded :func:`load_checkpoint` dict (``path`` names it).

        Returns:
            None when ``path`` is None and there is no checkpoint yet; otherwise a dict with "step",
            "extra" and "path".

        Raises:
            fovit.checkpoint.CheckpointError: unreadable, damaged, or the state of another
                architecture or of other tracked objects.
        """
        if checkpoint is None:
            if path is None:
                found = self.load_latest(map_location=map_location)
                if found is None:
                    return None
                path, checkpoint = found
            else:
                checkpoint = load_checkpoint(path, map_location=map_location)
        source = f"checkpoint {os.fspath(path)!r}" if path is not None else "the checkpoint"
        missing = sorted(set(self.tracked) - set(checkpoint["state"]))
        if missing:
            raise checkpoint_format.CheckpointError(
                f"{source} has no state for {missing} (it holds {sorted(checkpoint['state'])})"
            )
        for name, obj in self.tracked.items():
            if isinstance(obj, nn.Module):
                _check_module_state(name, unwrap_model(obj), checkpoint["state"][name], source)
        for name, obj in self.tracked.items():
            target = unwrap_model(obj) if isinstance(obj, nn.Module) else obj
            target.load_state_dict(checkpoint["state"][name])
        rank, world_size = get_rank(), get_world_size()
        if checkpoint["world_size"] != world_size:
            warnings.warn(
                f"checkpoint was written by {checkpoint['world_size']} processes, resuming with "
                f"{world_size}: random streams and data order are not continued exactly",
                stacklevel=2,
            )
        set_rng_state(checkpoint["rng"][rank % len(checkpoint["rng"])])
        return {
            "step": checkpoint["step"],
            "extra": checkpoint["extra"],
            "path": None if path is None else Path(path),
        }


# --------------------------------------------------------------------------------------------------
# JSONL log
# --------------------------------------------------------------------------------------------------


def _jsonable(value: Any) -> Any:
    if isinstance(value, torch.Tensor):
        return value.item() if value.numel() == 1 else value.tolist()
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, Path):
        return str(value)
    raise TypeError(f"cannot write {type(value).__name__} to a JSON log")


def read_jsonl(path: str | os.PathLike) -> list[dict[str, Any]]:
    """All records of a JSONL log (an unfinished last line, from a killed writer, is ignored)."""
    records = []
    with open(path, encoding="utf-8") as handle:
        for line in handle:
            line = line.strip()
            if not line:
                continue
            try:
                records.append(json.loads(line))
            except json.JSONDecodeError:
                continue
    return records


class JsonlLogger:
    """Append one JSON object per line, flushed at once; only rank 0 writes.

    Args:
        path: the log file (parent folders are created).
        enabled: write at all; None means "on rank 0 only".
    """

    def __init__(self, path: str | os.PathLike, *, enabled: bool | None = None) -> None:
        self.path = Path(path)
        self.enabled = is_main_process() if enabled is None else enabled
        self._handle = None

    def _open(self):
        if self._handle is None:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            self._handle = open(self.path, "a", encoding="utf-8")  # noqa: SIM115 (kept open)
        return self._handle

    def log(self, **record: Any) -> None:
        """Write ``record`` (tensors, numpy scalars and paths are converted)."""
        if not self.enabled:
            return
        handle = self._open()
        handle.write(json.dumps(record, default=_jsonable) + "\n")
        handle.flush()

    def truncate_after(self, step: int, key: str = "step") -> None:
        """Drop records with ``record[key] > step`` (what a killed run logged after its last
        checkpoint).

        Rewrites the file atomically; records without ``key`` are kept.
        """
        if not self.enabled or not self.path.exists():
            return
        self.close()
        kept = [r for r in read_jsonl(self.path) if not (key in r and r[key] > step)]
        text = "".join(json.dumps(r, default=_jsonable) + "\n" for r in kept)
        atomic_write_bytes(text.encode("utf-8"), self.path)

    def close(self) -> None:
        """Close the file (it reopens on the next log)."""
        if self._handle is not None:
            self._handle.close()
            self._handle = None

    def __enter__(self) -> JsonlLogger:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


# --------------------------------------------------------------------------------------------------
# Run folders: start, resume, changed settings
# --------------------------------------------------------------------------------------------------


class RunError(ValueError):
    """A run folder cannot be used as asked (the message says why and what to do).

    Raised when the folder already holds a run and resuming was not asked for, when a resumed
    run's settings changed in a way that cannot be applied, or when nothing intact is left to
    resume.
    """


@dataclass(frozen=True)
class ResumeRules:
    """Which settings of a run may change when it is resumed; every setting not named is fixed.

    Settings are compared as flat dotted names (``config.depth`` for ``{"config": {"depth": 1}}``);
    a rule naming ``config`` covers every ``config.*``. Allowed changes take effect from the
    resume step on:

    - ``steps``: the total number of optimizer steps may be changed to any value >= the steps
      already done. The warm-up + cosine schedule is re-planned to end at the new total, as if the
      run had been started with it: from the resume step on the lr is
      ``base_lr * WarmupCosine(warmup, new_total)(step)`` (the warm-up keeps its length). So
      extending a finished run whose lr had decayed to ``min_ratio`` restarts from the lr that
      the longer schedule has at that step.
    - ``lrs``: base learning rates; the new value times the schedule's factor applies from the
      resume step on.
    - ``free``: settings that simply take the new value (logging and checkpoint cadence, data
      loader workers, device, evaluation settings, ...).
    - ``model``: settings that define the model's architecture; a change is refused as such (the
      checkpoint's weights belong to the model they were trained with).

    Attributes:
        steps: name of the total-steps setting.
        lrs: names of the base learning-rate settings.
        free: names (or prefixes) that may change freely.
        model: names (or prefixes) of the architecture.
    """

    steps: str = "steps"
    lrs: tuple[str, ...] = ("lr",)
    free: tuple[str, ...] = ()
    model: tuple[str, ...] = ()

    @staticmethod
    def _matches(name: str, names: tuple[str, ...]) -> bool:
        return any(name == n or name.startswith(n + ".") for n in names)

    def category(self, name: str) -> str:
        """``"steps"``, ``"lr"``, ``"free"``, ``"model"`` or ``"fixed"`` for a dotted name."""
        if name == self.steps:
            return "steps"
        if name in self.lrs:
            return "lr"
        if self._matches(name, self.free):
            return "free"
        if self._matches(name, self.model):
            return "model"
        return "fixed"

    def changeable(self) -> list[str]:
        """The names that may change on resume (for messages)."""
        return [self.steps, *self.lrs, *self.free]


_MISSING = object()


def _plain(value: Any) -> Any:
    """``value`` as JSON would give it back (tuples -> lists, paths -> strings)."""
    return json.loads(json.dumps(value, default=_jsonable))


def _flat_settings(settings: Mapping[str, Any], prefix: str = "") -> dict[str, Any]:
    flat: dict[str, Any] = {}
    for key, value in settings.items():
        name = f"{prefix}{key}"
        if isinstance(value, Mapping) and value:
            flat.update(_flat_settings(value, name + "."))
        else:
            flat[name] = value
    return flat


def _short(value: Any, width: int = 48) -> str:
    text = "(not recorded)" if value is _MISSING else json.dumps(value)
    return text if len(text) <= width else text[: width - 3] + "..."


def _say(message: str) -> None:
    if is_main_process():
        print(message, file=sys.stderr, flush=True)


class RunFolder:
    """A training run's folder, and how a trainer starts in it: new, resumed or restarted.

    The one run skeleton every fovit trainer uses (MAE, gaze, policy)::

        run = RunFolder(out, resume=resume, exports=("policy.safetensors",))  # refuses a run
        warmup = run.saved("warmup", default_warmup)     # a derived default keeps its old value
        settings = {...}                                 # JSON-able, the values in force
        run.check_settings(settings, rules)              # RunError naming refused changes
        manager = CheckpointManager(run.checkpoint_dir, model=..., optimizer=..., ...)
        start = run.restore(manager)                     # step to continue from (0 when new)
        run.write_settings(settings, info={...})         # the settings file, updated
        log = JsonlLogger(run.directory / "log.jsonl")   # opened after restore
        manager.maybe_save(step, **run.checkpoint_extra(), ...)

    What happens, by what the folder holds (any of the settings file, the logs, a non-empty
    ``checkpoints/`` and the exports is a run artefact):

    - nothing: a new run (with ``resume`` it says there was nothing to resume);
    - artefacts, ``resume`` False: :class:`RunError` ("already holds a run ... --resume");
    - an intact checkpoint, ``resume``: the newest intact one is continued (damaged newer ones are
      skipped with a warning naming them); log rows after its step are dropped;
    - artefacts but no checkpoint (killed before its first), ``resume``: the run starts again
      from step 0 and its logs are cleared (it says so); refused if an export exists, since that
      came from a run whose checkpoints are gone;
    - checkpoints but none intact: :class:`RunError` naming each.

    Construct it on every rank after :func:`init_distributed` (it ends with a barrier); only rank
    0 writes.

    Args:
        directory: the run folder.
        resume: continue the run there (``--resume``).
        settings_file: the settings file's name in the folder.
        logs: JSONL logs truncated on resume.
        exports: final products (e.g. ``policy.safetensors``); they mark a run too.
        scratch: other files that mark a run (e.g. an evaluation snapshot).
    """

    def __init__(
        self,
        directory: str | os.PathLike,
        *,
        resume: bool,
        settings_file: str = "run.json",
        logs: tuple[str, ...] = ("log.jsonl",),
        exports: tuple[str, ...] = (),
        scratch: tuple[str, ...] = (),
    ) -> None:
        self.directory = Path(directory)
        self.checkpoint_dir = self.directory / "checkpoints"
        self.settings_path = self.directory / settings_file
        self.logs = tuple(logs)
        self.exports = tuple(exports)
        self.scratch = tuple(scratch)
        self.resume = bool(resume)
        self.mode = "new"  # or "resume", "restart"
        self.checkpoint: dict[str, Any] | None = None
        self.checkpoint_path: Path | None = None
        self.changes: dict[str, tuple[Any, Any]] = {}
        self.settings: dict[str, Any] | None = None
        found = self.artefacts()
        where = str(self.directory)
        if found and not self.resume:
            raise RunError(
                f"{where!r} already holds a run ({', '.join(found)}): pass --resume to continue "
                "it, or choose another --out"
            )
        if self.resume and not found:
            _say(f"--resume: nothing to resume in {where!r} (no run there yet): starting a new run")
        elif self.resume:
            try:
                located = CheckpointManager(self.checkpoint_dir).load_latest()
            except checkpoint_format.CorruptCheckpointError as error:
                raise RunError(f"cannot resume {where!r}: {error}") from None
            if located is None:
                exported = [name for name in self.exports if (self.directory / name).exists()]
                if exported:
                    raise RunError(
                        f"cannot resume {where!r}: it holds {', '.join(exported)} but no "
                        "checkpoint to continue from; move those files away to train it again "
                        "from step 0, or choose another --out"
                    )
                self.mode = "restart"
                _say(
                    f"--resume: {where!r} has no checkpoint yet (the run stopped before its "
                    "first one): starting it again from step 0, its logs cleared"
                )
            else:
                self.mode = "resume"
                self.checkpoint_path, self.checkpoint = located
        barrier()

    # -- what is there -----------------------------------------------------------------------------
    def artefacts(self) -> list[str]:
        """Names of the run artefacts in the folder (``checkpoints/`` when it holds anything)."""
        if not self.directory.is_dir():
            return []
        names = [self.settings_path.name, *self.logs, *self.exports, *self.scratch]
        found = [name for name in dict.fromkeys(names) if (self.directory / name).exists()]
        if self.checkpoint_dir.is_dir() and any(self.checkpoint_dir.iterdir()):
            found.append(self.checkpoint_dir.name + "/")
        return found

    @property
    def step(self) -> int:
        """Steps done by the checkpoint resumed (0 for a new or restarted run)."""
        return int(self.checkpoint["step"]) if self.checkpoint is not None else 0

    @property
    def saved_settings(self) -> dict[str, Any] | None:
        """The settings in force when the resumed checkpoint was written (None unless resuming).

        Taken from the checkpoint itself; for a checkpoint of an older fovit, from the settings
        file.
        """
        if self.checkpoint is None:
            return None
        recorded = self.checkpoint["extra"].get("run")
        if isinstance(recorded, dict):
            return recorded
        if self.settings_path.is_file():
            try:
                return json.loads(self.settings_path.read_text(encoding="utf-8"))
            except json.JSONDecodeError as error:
                raise RunError(f"{str(self.settings_path)!r} is not valid JSON ({error})") from None
        return {}

    def saved(self, name: str, default: Any) -> Any:
        """A saved setting when resuming (e.g. a derived default that must not move), else
        ``default``."""
        saved = self.saved_settings
        return saved.get(name, default) if saved else default

    # -- settings ----------------------------------------------------------------------------------
    def check_settings(
        self, settings: Mapping[str, Any], rules: ResumeRules
    ) -> dict[str, tuple[Any, Any]]:
        """Compare the settings now with the resumed checkpoint's; refuse what may not change.

        Args:
            settings: JSON-able settings in force (nested dicts compare as dotted names).
            rules: what may change.

        Returns:
            The allowed changes, ``{name: (old, new)}`` (empty unless resuming).

        Raises:
            RunError: one message naming each refused change (old -> new).
        """
        self.settings = _plain(dict(settings))
        self.rules = rules
        if self.mode != "resume":
            return {}
        saved = _flat_settings(_plain(self.saved_settings or {}))
        current = _flat_settings(self.settings)
        changed = {
            name: (saved.get(name, _MISSING), value)
            for name, value in current.items()
            if saved.get(name, _MISSING) != value
        }
        model, fixed, unrecorded, allowed = [], [], [], {}
        for name, (old, new) in changed.items():
            category = rules.category(name)
            if category in ("free", "steps", "lr"):
                allowed[name] = (old, new)
            elif old is _MISSING:
                unrecorded.append(name)
            elif category == "model":
                model.append(f"{name} {_short(old)} -> {_short(new)}")
            else:
                fixed.append(f"{name} {_short(old)} -> {_short(new)}")
        total = current.get(rules.steps)
        too_few = isinstance(total, int) and total < self.step
        if too_few:
            allowed.pop(rules.steps, None)
        if unrecorded:
            warnings.warn(
                f"{str(self.checkpoint_path)!r} does not record {', '.join(unrecorded)} (written "
                "by an older fovit): resuming without checking them",
                stacklevel=2,
            )
        if model or fixed or too_few:
            parts = []
            if too_few:
                parts.append(f"{rules.steps} {total} is fewer than the {self.step} steps done")
            if model:
                parts.append(
                    f"the model changed ({', '.join(model)}), and the checkpoint holds the weights "
                    "of the model it was trained with"
                )
            if fixed:
                parts.append(f"settings fixed for a run changed ({', '.join(fixed)})")
            raise RunError(
                f"cannot resume {str(self.directory)!r} from {self.checkpoint_path.name}: "
                f"{'; '.join(parts)}. Resume with the original values or start a new run with "
                f"another --out; these may change on resume: {', '.join(rules.changeable())}"
            )
        self.changes = allowed
        if allowed:
            described = ", ".join(
                f"{n} {_short(o)} -> {_short(v)}" for n, (o, v) in allowed.items()
            )
            _say(f"resuming {str(self.directory)!r} at step {self.step} with {described}")
        return allowed

    # -- resume ------------------------------------------------------------------------------------
    def restore(self, manager: CheckpointManager) -> int:
        """Load the resumed checkpoint into ``manager``'s objects; returns the step to resume at.

        Applies allowed changes of learning rates and total steps to the optimizer and schedule
        (see :class:`ResumeRules`), drops log rows after the resumed step, and for a restarted run
        clears the logs. Call :meth:`check_settings` first.
        """
        if self.settings is None:
            raise RuntimeError("RunFolder.restore: call check_settings(settings, rules) first")
        if self.mode != "new" and is_main_process():
            if self.checkpoint_dir.is_dir():
                for leftover in self.checkpoint_dir.glob(".*.tmp"):  # an interrupted write
                    leftover.unlink(missing_ok=True)
            if self.mode == "restart":
                for name in self.logs:
                    (self.directory / name).unlink(missing_ok=True)
        if self.mode != "resume":
            return 0
        replan = any(self.rules.category(n) in ("steps", "lr") for n in self.changes)
        planned = _schedule_settings(manager) if replan else None
        manager.restore(self.checkpoint_path, checkpoint=self.checkpoint)
        if planned is not None:
            _apply_schedule_settings(manager, planned)
        for name in self.logs:
            JsonlLogger(self.directory / name).truncate_after(self.step)
        _say(f"resumed {str(self.checkpoint_path)!r} at step {self.step}")
        step = self.step
        self.checkpoint = {"step": step, "extra": self.checkpoint["extra"]}  # free the tensors
        return step

    def write_settings(
        self, settings: Mapping[str, Any], info: Mapping[str, Any] | None = None
    ) -> None:
        """Write the settings file (rank 0, atomically): the settings in force, ``info`` (facts
        that are not settings, e.g. parameter counts) and, after resumes with changes, their
        history under ``"resumed"``."""
        if not is_main_process():
            return
        content = {**_plain(dict(settings)), **_plain(dict(info or {}))}
        history: list[Any] = []
        if self.mode == "resume" and self.settings_path.is_file():
            with contextlib.suppress(json.JSONDecodeError, AttributeError):
                history = list(json.loads(self.settings_path.read_text("utf-8")).get("resumed", []))
        if self.changes:
            history.append(
                {
                    "step": self.step,
                    "changed": {
                        n: [None if o is _MISSING else o, v] for n, (o, v) in self.changes.items()
                    },
                }
            )
        if history:
            content["resumed"] = history
        atomic_write_text(json.dumps(content, indent=2) + "\n", self.settings_path)

    def checkpoint_extra(self) -> dict[str, Any]:
        """What every checkpoint of the run stores besides state: ``{"run": settings}``."""
        if self.settings is None:
            raise RuntimeError("RunFolder.checkpoint_extra: call check_settings first")
        return {"run": self.settings}


def _schedule_settings(manager: CheckpointManager) -> list[tuple[Any, Any, Any]]:
    """Learning rates and schedule shapes of the freshly built optimizers and schedulers."""
    planned = []
    schedulers = [
        obj
        for obj in manager.tracked.values()
        if isinstance(obj, torch.optim.lr_scheduler.LRScheduler)
    ]
    for optimizer in (o for o in manager.tracked.values() if isinstance(o, torch.optim.Optimizer)):
        scheduler = next((s for s in schedulers if s.optimizer is optimizer), None)
        lrs = [group["lr"] for group in optimizer.param_groups]
        shape = None
        if scheduler is not None:
            if not isinstance(scheduler, torch.optim.lr_scheduler.LambdaLR):
                raise RunError(
                    f"cannot re-plan a {type(scheduler).__name__} schedule on resume (only "
                    "LambdaLR schedules such as cosine_schedule): keep steps and lr unchanged"
                )
            shape = (list(scheduler.base_lrs), [dict(vars(f)) for f in scheduler.lr_lambdas])
        planned.append((optimizer, scheduler, (lrs, shape)))
    return planned


def _apply_schedule_settings(
    manager: CheckpointManager, planned: list[tuple[Any, Any, Any]]
) -> None:
    """After a restore: the new base lrs and schedule length, at the restored step."""
    for optimizer, scheduler, (lrs, shape) in planned:
        if scheduler is None:
            for group, lr in zip(optimizer.param_groups, lrs, strict=True):
                group["lr"] = lr
            continue
        base_lrs, lambdas = shape
        scheduler.base_lrs = list(base_lrs)
        for function, settings in zip(scheduler.lr_lambdas, lambdas, strict=True):
            function.__dict__.update(settings)
        for group, base, function in zip(
            optimizer.param_groups, scheduler.base_lrs, scheduler.lr_lambdas, strict=True
        ):
            group["initial_lr"] = base
            group["lr"] = base * function(scheduler.last_epoch)
        scheduler._last_lr = [group["lr"] for group in optimizer.param_groups]


# --------------------------------------------------------------------------------------------------
# Progress bar
# --------------------------------------------------------------------------------------------------


def _format_duration(seconds: float) -> str:
    if not math.isfinite(seconds):
        return "--:--"
    seconds = int(round(seconds))
    hours, rest = divmod(seconds, 3600)
    minutes, secs = divmod(rest, 60)
    return f"{hours}:{minutes:02d}:{secs:02d}" if hours else f"{minutes:02d}:{secs:02d}"


def _format_metric(value: Any) -> str:
    if isinstance(value, torch.Tensor):
        value = value.item()
    if isinstance(value, float):
        return f"{value:.4g}"
    return str(value)


class ProgressBar:
    """A text progress bar: step/total, metrics, items per second and ETA.

    On a terminal it redraws one line (at most every ``min_interval_s``); elsewhere (logs, CI) it
    prints a full line every ``line_interval_s`` and at the end. Only rank 0 draws unless
    ``enabled`` says otherwise.

    Args:
        total: steps in the whole run.
        initial: steps already done (a resumed run).
        desc: a short label in front.
        unit: name of one step ("it", "step").
        item_unit: name of the items counted by ``update(items=...)`` ("img").
        enabled: None means "on rank 0 only".
        stream: where to write (default stderr).
        min_interval_s: least time between terminal redraws.
        line_interval_s: time between lines when the stream is not a terminal.
    """

    def __init__(
        self,
        total: int,
        *,
        initial: int = 0,
        desc: str = "",
        unit: str = "it",
        item_unit: str = "items",
        enabled: bool | None = None,
        stream: Any = None,
        min_interval_s: float = 0.2,
        line_interval_s: float = 30.0,
        width: int = 24,
    ) -> None:
        if total < 0 or initial < 0:
            raise ValueError(f"total and initial must be >= 0, got {total} and {initial}")
        self.total = total
        self.count = initial
        self.desc = desc
        self.unit = unit
        self.item_unit = item_unit
        self.enabled = is_main_process() if enabled is None else enabled
        self.stream = sys.stderr if stream is None else stream
        self.is_tty = bool(getattr(self.stream, "isatty", lambda: False)())
        self.min_interval_s = min_interval_s
        self.line_interval_s = line_interval_s
        self.width = width
        self.metrics: dict[str, Any] = {}
        now = time.monotonic()
        self._start = now
        self._last_draw = -math.inf
        self._last_line = now
        self._window: deque[tuple[float, int, int]] = deque(maxlen=50)  # (time, steps, items)
        self._items = 0
        self._window.append((now, self.count, 0))
        self._last_len = 0
        self._closed = False

    def _rates(self) -> tuple[float, float]:
        t0, steps0, items0 = self._window[0]
        t1, steps1, items1 = self._window[-1]
        dt = t1 - t0
        if dt <= 0:
            return math.nan, math.nan
        return (steps1 - steps0) / dt, (items1 - items0) / dt

    def render(self) -> str:
        """The current status line."""
        step_rate, item_rate = self._rates()
        frac = min(1.0, self.count / self.total) if self.total else 1.0
        filled = int(round(frac * self.width))
        parts = [f"{self.desc} " if self.desc else ""]
        parts.append(f"{self.count}/{self.total} [{'#' * filled}{'.' * (self.width - filled)}]")
        parts.append(f" {100 * frac:3.0f}%")
        for key, value in self.metrics.items():
            parts.append(f" {key}={_format_metric(value)}")
        if math.isfinite(item_rate) and self._items:
            parts.append(f" {item_rate:.1f} {self.item_unit}/s")
        if math.isfinite(step_rate):
            parts.append(f" {step_rate:.2f} {self.unit}/s")
        remaining = self.total - self.count
        eta = remaining / step_rate if math.isfinite(step_rate) and step_rate > 0 else math.inf
        parts.append(f" ETA {_format_duration(eta)}")
        return "".join(parts)

    def update(self, n: int = 1, *, items: int = 0, **metrics: Any) -> None:
        """Advance by ``n`` steps that processed ``items`` items, and show ``metrics``."""
        self.count += n
        self._items += items
        self.metrics.update(metrics)
        now = time.monotonic()
        self._window.append((now, self.count, self._items))
        if not self.enabled:
            return
        if self.is_tty:
            if now - self._last_draw >= self.min_interval_s or self.count >= self.total:
                self._draw_tty()
                self._last_draw = now
        elif now - self._last_line >= self.line_interval_s:
            self.stream.write(self.render() + "\n")
            self.stream.flush()
            self._last_line = now

    def _draw_tty(self) -> None:
        line = self.render()
        pad = max(0, self._last_len - len(line))
        self.stream.write("\r" + line + " " * pad)
        self.stream.flush()
        self._last_len = len(line)

    def write(self, message: str) -> None:
        """Print a message above the bar without garbling it."""
        if not self.enabled:
            return
        if self.is_tty and self._last_len:
            self.stream.write("\r" + " " * self._last_len + "\r")
        self.stream.write(message + "\n")
        if self.is_tty and not self._closed:
            self._draw_tty()
        self.stream.flush()

    def close(self) -> None:
        """Draw the final state and end the line."""
        if self._closed:
            return
        self._closed = True
        if not self.enabled:
            return
        if self.is_tty:
            self._draw_tty()
            self.stream.write("\n")
        else:
            self.stream.write(self.render() + f" ({_format_duration(self.elapsed)} elapsed)\n")
        self.stream.flush()

    @property
    def elapsed(self) -> float:
        """Seconds since the bar was created."""
        return time.monotonic() - self._start

    def __enter__(self) -> ProgressBar:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


# --------------------------------------------------------------------------------------------------
# Mixed precision and the optimizer step
# --------------------------------------------------------------------------------------------------


def autocast(
    device: str | torch.device, enabled: bool = True, dtype: torch.dtype = torch.float16
) -> contextlib.AbstractContextManager:
    """Autocast on CUDA (float16 by default, or bfloat16); a no-op context on any other device."""
    device = torch.device(device)
    if device.type != "cuda" or not enabled:
        return contextlib.nullcontext()
    return torch.autocast(device_type="cuda", dtype=dtype)


def grad_scaler(
    device: str | torch.device, enabled: bool = True, dtype: torch.dtype = torch.float16
) -> torch.amp.GradScaler:
    """A GradScaler that is active only for float16 autocast on CUDA.

    Elsewhere it is disabled (a pass-through), so one training loop runs everywhere and its state
    still checkpoints.
    """
    device = torch.device(device)
    active = enabled and device.type == "cuda" and dtype == torch.float16
    return torch.amp.GradScaler("cuda" if device.type == "cuda" else "cpu", enabled=active)


def optimizer_step(
    loss: torch.Tensor,
    optimizer: torch.optim.Optimizer,
    scaler: torch.amp.GradScaler,
    *,
    parameters: Any = None,
    clip_grad_norm: float | None = None,
    scheduler: Any = None,
) -> torch.Tensor | None:
    """Backward, optional gradient clipping, (scaled) optimizer step, scheduler step, zero grads.

    Args:
        loss: scalar loss of this step.
        optimizer: the optimizer.
        scaler: from :func:`grad_scaler` (pass-through when disabled).
        parameters: what to clip (required with ``clip_grad_norm``).
        clip_grad_norm: max total gradient norm, or None for no clipping.
        scheduler: stepped after the optimizer when given.

    Returns:
        The total gradient norm before clipping when clipping, else None.
    """
    scaler.scale(loss).backward()
    grad_norm = None
    if clip_grad_norm is not None:
        if parameters is None:
            raise ValueError("optimizer_step: clip_grad_norm needs parameters")
        scaler.unscale_(optimizer)
        grad_norm = torch.nn.utils.clip_grad_norm_(parameters, clip_grad_norm)
    scaler.step(optimizer)
    scaler.update()
    if scheduler is not None:
        scheduler.step()
    optimizer.zero_grad(set_to_none=True)
    return grad_norm


# --------------------------------------------------------------------------------------------------
# Exponential moving average of weights
# --------------------------------------------------------------------------------------------------


class EMA:
    """Exponential moving average of a model's floating-point parameters and buffers.

    ``update(model)`` after each optimizer step: shadow = decay * shadow + (1 - decay) * weights;
    integer buffers (e.g. BatchNorm's counters) are copied. ``with ema.swapped_in(model):
    evaluate(model)`` runs with the averaged weights and puts the trained ones back afterwards;
    ``copy_to`` makes the swap permanent.

    Args:
        model: the model to follow (a DDP wrapper is unwrapped).
        decay: in [0, 1); 0.99 .. 0.9999 are usual.
    """

    def __init__(self, model: nn.Module, decay: float = 0.999) -> None:
        if not 0.0 <= decay < 1.0:
            raise ValueError(f"EMA decay must be in [0, 1), got {decay}")
        self.decay = float(decay)
        self.num_updates = 0
        self.shadow = {
            name: value.detach().clone() for name, value in unwrap_model(model).state_dict().items()
        }

    @torch.no_grad()
    def update(self, model: nn.Module) -> None:
        """Move the average towards ``model``'s current weights."""
        self.num_updates += 1
        for name, value in unwrap_model(model).state_dict().items():
            shadow = self.shadow[name]
            if shadow.is_floating_point():
                shadow.lerp_(value.detach().to(shadow.dtype), 1.0 - self.decay)
            else:
                shadow.copy_(value)

    @torch.no_grad()
    def copy_to(self, model: nn.Module) -> None:
        """Overwrite ``model``'s weights with the average."""
        unwrap_model(model).load_state_dict(self.shadow)

    @contextlib.contextmanager
    def swapped_in(self, model: nn.Module) -> Iterator[nn.Module]:
        """Temporarily run ``model`` with the averaged weights."""
        target = unwrap_model(model)
        backup = {name: value.detach().clone() for name, value in target.state_dict().items()}
        target.load_state_dict(self.shadow)
        try:
            yield model
        finally:
            target.load_state_dict(backup)

    def state_dict(self) -> dict[str, Any]:
        """Decay, update count and the averaged tensors."""
        return {"decay": self.decay, "num_updates": self.num_updates, "shadow": dict(self.shadow)}

    def load_state_dict(self, state: Mapping[str, Any]) -> None:
        """Restore from :meth:`state_dict` (copied into the shadow, keeping its devices)."""
        unknown = set(state["shadow"]) ^ set(self.shadow)
        if unknown:
            raise ValueError(
                f"EMA state does not match the model: differing keys {sorted(unknown)}"
            )
        self.decay = float(state["decay"])
        self.num_updates = int(state["num_updates"])
        for name, value in state["shadow"].items():
            self.shadow[name].copy_(value)

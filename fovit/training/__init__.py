"""Shared training machinery for every fovit trainer (MAE pretraining, gaze, robot policies).

One place for the parts that every training loop needs and that are easy to get subtly wrong, one
module each:

- :mod:`~fovit.training.distributed`: torch.distributed from the torchrun environment (nccl on
  CUDA, gloo on CPU), rank and world-size helpers, DistributedDataParallel wrapping.
- :mod:`~fovit.training.rng`: ``seed_everything``, ``sample_rng``, ``get_rng_state`` /
  ``set_rng_state`` (python, numpy, torch and CUDA generators).
- :mod:`~fovit.training.schedules`: ``cosine_schedule`` (linear warm-up then cosine decay, as a
  ``LambdaLR``), ``BudgetCosine`` (the same over a budget of seconds) and ``lr_schedule`` (either,
  as a run's ``schedule`` setting says).
- :mod:`~fovit.training.loader`: ``ResumableLoader``, epoch-by-epoch batches whose position is
  saved and restored, so a resumed run sees exactly the batches the uninterrupted run would have.
- :mod:`~fovit.training.checkpoints`: ``CheckpointManager``, atomic, checksummed checkpoints
  (:mod:`fovit.checkpoint`: safetensors + JSON, no pickle) with bit-exact resume on CPU and a
  fall-back to the newest intact checkpoint.
- :mod:`~fovit.training.jsonl`: ``JsonlLogger`` (rank 0, append, flushed) and ``read_jsonl``.
- :mod:`~fovit.training.config`, :mod:`~fovit.training.rules`, :mod:`~fovit.training.run_folder`:
  the run skeleton of every trainer. ``RunConfig`` is the base of a trainer's validated config
  dataclass and gives the settings a run records; ``RunFolder`` never overwrites an existing run,
  continues the newest intact checkpoint on ``--resume`` (or restarts a run that stopped before
  its first), applies or refuses settings changed on resume by name (``ResumeRules``,
  ``RunError``) and keeps logs free of repeated steps.
- :mod:`~fovit.training.loop`: ``TrainLoop``, the step loop of every trainer apart from its
  setup (resume, steps on a ``TimeBudget``, progress bar, log rows, an evaluation hook,
  checkpoints).
- :mod:`~fovit.training.progress`: ``ProgressBar`` (tqdm, full lines when not on a terminal).
- :mod:`~fovit.training.amp`: ``autocast`` / ``grad_scaler`` (AMP on CUDA only) and
  ``optimizer_step``; :mod:`~fovit.training.precision`: ``resolve_precision`` (fp32, bf16 or fp16,
  decided by measurement on the machine), ``precision_autocast``, ``precision_scaler``;
  :mod:`~fovit.training.optim`: ``make_optimizer`` (fused kernels where the device has them) and
  ``param_groups`` (weight decay or none, as the models declare with ``no_weight_decay()``;
  named parts at their own learning rate);
  :mod:`~fovit.training.environment`: the process settings a run benefits from
  (``recommended_environment``, ``describe_process``);
  :mod:`~fovit.training.ema`: ``EMA`` (one fused lerp per update, with a swap-in context manager
  for evaluation).

Everything is importable from ``fovit.training`` itself. Exact resume needs two things from the
caller: every random draw of a step comes from the generators that the checkpoint captures (the
global torch/numpy/python ones), and per-sample data randomness is a function of (seed, epoch,
index), e.g. through :func:`sample_rng`, rather than of a worker's running generator.
"""

from __future__ import annotations

from fovit.training.amp import autocast, grad_scaler, optimizer_step
from fovit.training.checkpoints import (
    CHECKPOINT_FORMAT,
    CHECKPOINT_KIND,
    TRAINING_CHECKPOINT,
    CheckpointManager,
    load_checkpoint,
)
from fovit.training.config import RunConfig
from fovit.training.distributed import (
    DistInfo,
    all_gather_objects,
    all_reduce_mean,
    barrier,
    broadcast_object,
    cleanup_distributed,
    get_rank,
    get_world_size,
    init_distributed,
    is_main_process,
    unwrap_model,
    wrap_ddp,
)
from fovit.training.ema import EMA
from fovit.training.environment import ALLOCATOR_TUNABLES, recommended_environment
from fovit.training.environment import describe as describe_process
from fovit.training.jsonl import JsonlLogger, read_jsonl
from fovit.training.loader import ResumableLoader, ResumableSampler
from fovit.training.loop import CLOCKS, TimeBudget, TrainLoop
from fovit.training.optim import (
    fused_supported,
    make_optimizer,
    no_weight_decay_names,
    param_groups,
)
from fovit.training.precision import (
    PRECISIONS,
    precision_autocast,
    precision_scaler,
    resolve_precision,
)
from fovit.training.progress import ProgressBar
from fovit.training.rng import get_rng_state, sample_rng, seed_everything, set_rng_state
from fovit.training.rules import ResumeRules, RunError
from fovit.training.run_folder import RunFolder, exported_file
from fovit.training.schedules import BudgetCosine, WarmupCosine, cosine_schedule, lr_schedule

__all__ = [
    "ALLOCATOR_TUNABLES",
    "CHECKPOINT_FORMAT",
    "CLOCKS",
    "CHECKPOINT_KIND",
    "TRAINING_CHECKPOINT",
    "EMA",
    "PRECISIONS",
    "BudgetCosine",
    "CheckpointManager",
    "DistInfo",
    "JsonlLogger",
    "ProgressBar",
    "ResumableLoader",
    "ResumableSampler",
    "ResumeRules",
    "RunConfig",
    "RunError",
    "RunFolder",
    "TimeBudget",
    "TrainLoop",
    "WarmupCosine",
    "all_gather_objects",
    "all_reduce_mean",
    "autocast",
    "barrier",
    "broadcast_object",
    "cleanup_distributed",
    "cosine_schedule",
    "describe_process",
    "exported_file",
    "fused_supported",
    "get_rank",
    "get_rng_state",
    "get_world_size",
    "grad_scaler",
    "init_distributed",
    "is_main_process",
    "load_checkpoint",
    "lr_schedule",
    "make_optimizer",
    "no_weight_decay_names",
    "optimizer_step",
    "param_groups",
    "precision_autocast",
    "precision_scaler",
    "read_jsonl",
    "recommended_environment",
    "resolve_precision",
    "sample_rng",
    "seed_everything",
    "set_rng_state",
    "unwrap_model",
    "wrap_ddp",
]

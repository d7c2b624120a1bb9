"""Training checkpoints: atomic, checksummed, every N steps, with exact resume.

Files are fovit's checkpoint format (:mod:`fovit.checkpoint`: safetensors + JSON, no pickle). A
:class:`CheckpointManager` restores model, optimizer, scheduler, GradScaler, EMA, data position and
every rank's RNG states, so that resuming on CPU is bit-exact, and falls back to the newest intact
checkpoint when newer ones are damaged.
"""

from __future__ import annotations

import contextlib
import os
import re
import warnings
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import torch
from torch import nn

from fovit import checkpoint as checkpoint_format
from fovit.training.distributed import (
    all_gather_objects,
    get_rank,
    get_world_size,
    is_main_process,
    unwrap_model,
)
from fovit.training.rng import get_rng_state, set_rng_state

__all__ = ["CHECKPOINT_FORMAT", "CHECKPOINT_KIND", "CheckpointManager", "load_checkpoint"]

CHECKPOINT_FORMAT = "fovit.training/1"  # the "format" of old step_*.pt files and of loaded dicts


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


# How an optimizer computes, not what it computes: these stay as the optimizer was built when a
# checkpoint of one built otherwise (e.g. by an older fovit, before fused kernels) is loaded.
_OPTIMIZER_IMPLEMENTATION_FLAGS = ("fused", "foreach", "capturable", "differentiable")


def _load_optimizer_state(optimizer: torch.optim.Optimizer, state: Mapping[str, Any]) -> None:
    built = [
        {flag: group[flag] for flag in _OPTIMIZER_IMPLEMENTATION_FLAGS if flag in group}
        for group in optimizer.param_groups
    ]
    optimizer.load_state_dict(state)
    for group, flags in zip(optimizer.param_groups, built, strict=True):
        group.update(flags)
        if group.get("fused") or group.get("capturable"):  # their step counts live by the params
            for param in group["params"]:
                step = optimizer.state.get(param, {}).get("step")
                if torch.is_tensor(step):
                    optimizer.state[param]["step"] = step.to(param.device, torch.float32)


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
            if isinstance(target, torch.optim.Optimizer):
                _load_optimizer_state(target, checkpoint["state"][name])
            else:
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

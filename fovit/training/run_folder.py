"""A training run's folder and how a trainer starts in it: new, resumed or restarted.

An existing run is never overwritten; ``--resume`` continues the newest intact checkpoint (or
restarts a run that stopped before its first); settings changed on resume are applied or refused
by name (:class:`fovit.training.rules.ResumeRules`); logs never hold a step twice; one process
writes a run folder at a time (:class:`fovit.files.FolderLock`, held for the run's life).
"""

from __future__ import annotations

import contextlib
import json
import os
import sys
import warnings
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import torch

from fovit import checkpoint as checkpoint_format
from fovit.files import FolderLock, UntrustedFileError, read_json
from fovit.training.checkpoints import CheckpointManager
from fovit.training.distributed import barrier, is_main_process
from fovit.training.jsonl import JsonlLogger
from fovit.training.rules import (
    NOT_RECORDED,
    ResumeRules,
    RunError,
    as_json,
    flat_settings,
    shorten,
)
from fovit.utils import atomic_write_text

__all__ = ["RunFolder", "exported_file"]


def exported_file(path: str | os.PathLike, names: tuple[str, ...], missing: str) -> str:
    """The model file ``path`` names: ``path`` itself, or in a run folder the first of ``names``
    it holds (a trainer's export, then its older names).

    Args:
        path: a model file or a run folder.
        names: the export file names a run folder may hold, newest format first.
        missing: the end of the error for a folder that holds none of them ("expected ...").

    Raises:
        FileNotFoundError: no such path, or a folder without any of ``names``.
    """
    path = os.fspath(path)
    if not os.path.isdir(path):
        if not os.path.exists(path):
            raise FileNotFoundError(f"no file or run folder {path!r} ({missing})")
        return path
    for name in names:  # anything by that name: the loader refuses what is no regular file
        if os.path.lexists(os.path.join(path, name)):
            return os.path.join(path, name)
    raise FileNotFoundError(f"{path!r} holds no {names[0]} ({missing})")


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
    - checkpoints but none intact: :class:`RunError` naming each;
    - another process writing the folder: :class:`fovit.files.FolderInUseError` naming its pid
      and host. Rank 0 holds the folder's lock from here until this object is dropped (or
      :meth:`release`); a killed run's lock goes with its process.

    Construct it on every rank after :func:`~fovit.training.distributed.init_distributed` (it ends
    with a barrier); only rank 0 writes.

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
        where = str(self.directory)
        if self.directory.exists() and not self.directory.is_dir():
            raise RunError(f"{where!r} is a file, not a run folder: choose another --out")
        self.lock = FolderLock(self.directory, "a training run")
        if is_main_process():  # one writer per run folder, for the run's life (see release)
            try:
                self.lock.acquire()
            except (NotADirectoryError, FileExistsError, PermissionError) as error:
                raise RunError(f"cannot create the run folder {where!r}: {error}") from None
        try:  # a refused folder is let go at once, not when this object is collected
            self._locate(where)
        except BaseException:
            self.lock.release()
            raise
        barrier()

    def _locate(self, where: str) -> None:
        """Decide the mode (new, resume, restart) from what the folder holds; refuse what cannot
        be continued as asked."""
        found = self.artefacts()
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
        if self.settings_path.exists():
            try:
                saved = read_json(self.settings_path, "a run's settings file")
            except UntrustedFileError as error:
                raise RunError(f"cannot resume {str(self.directory)!r}: {error}") from None
            if not isinstance(saved, dict):
                raise RunError(f"{str(self.settings_path)!r} is not a JSON object of settings")
            return saved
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
        self.settings = as_json(dict(settings))
        self.rules = rules
        if self.mode != "resume":
            return {}
        saved = {**as_json(dict(rules.added)), **flat_settings(as_json(self.saved_settings or {}))}
        current = flat_settings(self.settings)
        changed = {
            name: (saved.get(name, NOT_RECORDED), value)
            for name, value in current.items()
            if saved.get(name, NOT_RECORDED) != value
        }
        model, fixed, unrecorded, allowed = [], [], [], {}
        for name, (old, new) in changed.items():
            category = rules.category(name)
            if category in ("free", "steps", "lr"):
                allowed[name] = (old, new)
            elif old is NOT_RECORDED:
                unrecorded.append(name)
            elif category == "model":
                model.append(f"{name} {shorten(old)} -> {shorten(new)}")
            else:
                fixed.append(f"{name} {shorten(old)} -> {shorten(new)}")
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
                f"{n} {shorten(o)} -> {shorten(v)}" for n, (o, v) in allowed.items()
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
        content = {**as_json(dict(settings)), **as_json(dict(info or {}))}
        history: list[Any] = []
        if self.mode == "resume" and self.settings_path.is_file():
            with contextlib.suppress(UntrustedFileError, AttributeError, TypeError):
                history = list(read_json(self.settings_path).get("resumed", []))
        if self.changes:
            history.append(
                {
                    "step": self.step,
                    "changed": {
                        n: [None if o is NOT_RECORDED else o, v]
                        for n, (o, v) in self.changes.items()
                    },
                }
            )
        if history:
            content["resumed"] = history
        atomic_write_text(json.dumps(content, indent=2) + "\n", self.settings_path)

    def release(self) -> None:
        """Let another writer have the folder (the run's lock is otherwise held until this object
        is dropped, or the process ends)."""
        self.lock.release()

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

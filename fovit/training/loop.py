"""The step loop of every trainer (MAE, gaze, policy), apart from its setup.

A trainer builds its model, optimizer, schedule and data, checks its settings against the run
folder (:class:`~fovit.training.RunFolder`), then hands the objects a checkpoint holds to a
:class:`TrainLoop`, which restores the newest one into them and runs the steps::

    run = RunFolder(cfg.out, resume=cfg.resume)
    run.check_settings(cfg.settings(), RESUME_RULES)
    ...                                                  # model, optimizer, scheduler, loader
    budget = TimeBudget(cfg.time_clock, cfg.time_limit_min)
    loop = TrainLoop(run, total_steps=cfg.steps, budget=budget, checkpoint_every=500,
                     model=model, optimizer=optimizer, scheduler=scheduler, loader=loader)
    run.write_settings(run.settings)
    loop.run(step, loader, items=cfg.batch)              # step(batch, n) -> {"loss": ...}
    ...                                                  # export the model
    loop.close()

Each step: the batch is taken and the step computed on the budget's clock, then the progress bar,
a log row every ``log_every`` steps (and at the last), the caller's hook (an evaluation), and a
checkpoint every ``checkpoint_every`` steps (and at the last). The loop ends at ``total_steps`` or
when the time budget is spent; a run resumed after its budget was spent takes no further step.
"""

from __future__ import annotations

import contextlib
import dataclasses
import time
from collections.abc import Callable, Iterable, Iterator, Mapping, Sequence
from pathlib import Path
from typing import Any

from fovit.training.checkpoints import CheckpointManager
from fovit.training.distributed import barrier, broadcast_object, get_world_size
from fovit.training.environment import describe as describe_process
from fovit.training.jsonl import JsonlLogger
from fovit.training.progress import ProgressBar
from fovit.training.run_folder import RunFolder

__all__ = ["CLOCKS", "TimeBudget", "TrainLoop"]

#: The clocks a time budget counts on: seconds waited, or this process's CPU seconds (all its
#: threads: on a machine shared with other jobs, the compute the run actually got).
CLOCKS: dict[str, Callable[[], float]] = {"wall": time.monotonic, "cpu": time.process_time}


@dataclasses.dataclass
class TimeBudget:
    """The seconds of optimisation a run has spent (steps only: evaluations, logs and checkpoints
    excluded), on a clock, against an optional limit.

    A checkpoint stores :meth:`state`; :class:`TrainLoop` restores it before the schedule, so a
    time schedule (:class:`~fovit.training.BudgetCosine` on :meth:`elapsed`) resumes where it was.

    Attributes:
        clock: ``wall`` or ``cpu`` (see :data:`CLOCKS`).
        limit_min: minutes after which the run stops; None or 0: no limit.
        train_s: seconds spent so far on ``clock``.
        wall_s: the same steps' wall-clock seconds.
        timer: the clock itself (default ``CLOCKS[clock]``; tests give their own).
    """

    clock: str = "wall"
    limit_min: float | None = None
    train_s: float = 0.0
    wall_s: float = 0.0
    timer: Callable[[], float] | None = dataclasses.field(default=None, repr=False)

    def __post_init__(self) -> None:
        if self.clock not in CLOCKS:
            raise ValueError(f"TimeBudget: clock must be one of {list(CLOCKS)}, got {self.clock!r}")
        if self.limit_min is not None and not self.limit_min >= 0:
            raise ValueError(f"TimeBudget: limit_min must be None or >= 0, got {self.limit_min!r}")
        if self.timer is None:
            self.timer = CLOCKS[self.clock]

    @property
    def limit_s(self) -> float:
        """The limit in seconds (0.0: none)."""
        return 60.0 * self.limit_min if self.limit_min else 0.0

    def elapsed(self) -> float:
        """Seconds spent on the clock (what a time schedule reads)."""
        return self.train_s

    @property
    def spent(self) -> bool:
        """Whether there is a limit and it has been reached."""
        return bool(self.limit_s) and self.train_s >= self.limit_s

    @contextlib.contextmanager
    def timing(self) -> Iterator[None]:
        """Count the block's time on the clock (and on the wall)."""
        start, wall = self.timer(), time.monotonic()
        yield
        self.train_s += self.timer() - start
        self.wall_s += time.monotonic() - wall

    def state(self) -> dict[str, float]:
        """What a checkpoint stores: ``{"train_seconds", "wall_seconds"}``."""
        return {"train_seconds": self.train_s, "wall_seconds": self.wall_s}

    def restore(self, extra: Mapping[str, Any]) -> None:
        """Continue from a checkpoint's :meth:`state` (0 for what it does not hold)."""
        self.train_s = float(extra.get("train_seconds", 0.0))
        self.wall_s = float(extra.get("wall_seconds", 0.0))


class TrainLoop:
    """Runs the steps of a run after its setup: resume, steps, log, hook, checkpoints.

    Construction restores the run's newest checkpoint (if it resumes one) into ``tracked``, and
    the budget from it first. Call :meth:`run` once, then :meth:`close`.

    Args:
        run: the run folder, its settings checked (:meth:`RunFolder.check_settings`).
        total_steps: the run's last step (on a time budget, a bound).
        budget: the run's time budget (default: none, on the wall clock).
        log_every: steps between log rows (and the last step's).
        checkpoint_every: steps between checkpoints (0: only the last step's).
        keep: checkpoints kept.
        name: what the loop's messages start with (``"mae"``, ``"gaze"``, ``"train"``).
        desc: the progress bar's label (default ``name``).
        item_unit: what :meth:`run`'s ``items`` count (``"img"``).
        show_total: the bar shows ``total_steps`` (False when the budget ends the run).
        **tracked: the objects a checkpoint holds (model, optimizer, scheduler, scaler, EMA,
            loader), by name.

    Attributes:
        start: the step the run continues after (0 for a new run).
        step: the last step done.
        extra: the resumed checkpoint's ``extra`` ({} for a new run).
        metrics: what the last step returned.
        last_checkpoint: the newest checkpoint written by this loop (rank 0), or None.
        checkpoints: the :class:`CheckpointManager`.
        log: the run's ``log.jsonl``.
        bar: the progress bar.
    """

    def __init__(
        self,
        run: RunFolder,
        *,
        total_steps: int,
        budget: TimeBudget | None = None,
        log_every: int = 10,
        checkpoint_every: int = 0,
        keep: int = 2,
        name: str = "train",
        desc: str | None = None,
        item_unit: str = "items",
        show_total: bool = True,
        **tracked: Any,
    ) -> None:
        self.run_folder = run
        self.total_steps = total_steps
        self.budget = TimeBudget() if budget is None else budget
        self.log_every = log_every
        self.name = name
        self.checkpoints = CheckpointManager(
            run.checkpoint_dir, every=checkpoint_every, keep=keep, **tracked
        )
        self.extra: dict[str, Any] = dict(run.checkpoint["extra"]) if run.checkpoint else {}
        self.budget.restore(self.extra)  # before the schedule's state: BudgetCosine reads it
        self.start = self.step = run.restore(self.checkpoints)
        self.metrics: Mapping[str, Any] = {}
        self.last_checkpoint: Path | None = None
        self.log = JsonlLogger(run.directory / "log.jsonl")
        self.bar = ProgressBar(
            total_steps if show_total else None, initial=self.start, desc=desc or name,
            unit="step", item_unit=item_unit,
        )  # fmt: skip
        self._window = (time.monotonic(), self.start)  # since the last log row: time, step

    def run(
        self,
        step: Callable[[Any, int], Mapping[str, Any]],
        batches: Iterable[Any],
        *,
        items: int,
        show: Sequence[str] = ("loss",),
        row: Callable[[Mapping[str, Any]], Mapping[str, Any]] | None = None,
        after_step: Callable[[int, bool], None] | None = None,
        extra: Callable[[], Mapping[str, Any]] | None = None,
        intro: str = "",
    ) -> int:
        """Run the steps; returns the last step done.

        Args:
            step: ``step(batch, n)`` trains step ``n`` on the next batch and returns its metrics
                (floats or one-element tensors).
            batches: where the batches come from (a resumable loader continues where it was).
            items: samples per step over all processes (the bar's rate).
            show: metrics on the progress bar.
            row: the log row of a step from its metrics (default: the metrics); ``step`` is
                written first.
            after_step: ``after_step(n, last)`` after the log, before the checkpoint (e.g. an
                evaluation whose result the checkpoint keeps).
            extra: what each checkpoint stores besides the state, the budget and the run's
                settings.
            intro: said before the process settings when the loop starts.
        """
        self.items = items
        self.bar.write(f"{self.name}: {intro + '; ' if intro else ''}{describe_process()}")
        stream = iter(batches)
        while self.step < self.total_steps and not self.budget.spent:
            number = self.step + 1
            with self.budget.timing():
                self.metrics = step(next(stream), number)
            self.step = number
            stop = self.budget.spent
            if self.budget.limit_s and get_world_size() > 1:
                stop = broadcast_object(stop)  # rank 0's clock decides for all
            last = number == self.total_steps or stop
            shown = {key: self.metrics[key] for key in show}
            self.bar.update(1, items=items, **shown, **self._spent())
            if number % self.log_every == 0 or last:
                self.log.log(step=number, **(self.metrics if row is None else row(self.metrics)))
                self._window = (time.monotonic(), number)
            if after_step is not None:
                after_step(number, last)
            saved = self.checkpoints.maybe_save(
                number, final=last, **(extra() if extra else {}), **self.budget.state(),
                **self.run_folder.checkpoint_extra(),
            )  # fmt: skip
            self.last_checkpoint = saved or self.last_checkpoint
            if stop:
                self.bar.write(
                    f"{self.name}: time limit reached after {self.budget.train_s / 60:.1f} min "
                    f"({self.budget.clock}) at step {number}"
                )
                break
        self.bar.close()
        return self.step

    def items_per_s(self) -> float:
        """Items per wall-clock second since the last log row (or the start)."""
        since, step = self._window
        return (self.step - step) * self.items / max(time.monotonic() - since, 1e-9)

    def _spent(self) -> dict[str, str]:
        if not self.budget.limit_s:
            return {}
        return {"budget": f"{self.budget.train_s / 60:.3g}/{self.budget.limit_min:g} min"}

    def close(self) -> None:
        """Close the log, wait for every rank and let the run folder go (its lock)."""
        self.bar.close()
        self.log.close()
        barrier()
        self.run_folder.release()

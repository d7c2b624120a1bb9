"""A progress bar for training loops and long jobs: tqdm behind a small, stable interface.

On a terminal the bar redraws one line in place; anywhere else (a log file, CI) it prints a full
line now and then and at the end, never carriage-return redraws. tqdm is imported when a bar is
first shown, so ``import fovit`` stays light.
"""

from __future__ import annotations

import functools
import math
import sys
import time
from typing import Any

import torch

from fovit.training.distributed import is_main_process

__all__ = ["ProgressBar"]


@functools.cache
def _tqdm_class() -> type:
    """tqdm without its monitor thread (a thread alive at fork time is a hazard for workers)."""
    from tqdm import tqdm

    class _Tqdm(tqdm):
        monitor_interval = 0

    return _Tqdm


class _Discard:
    """A file that drops what is written: a non-terminal bar is printed by :class:`ProgressBar`."""

    def write(self, text: str) -> int:
        return len(text)

    def flush(self) -> None:
        pass


def _format_metric(value: Any) -> str:
    if isinstance(value, torch.Tensor):
        value = value.item()
    if isinstance(value, float):
        return f"{value:.4g}"
    return str(value)


class ProgressBar:
    """A progress bar: step/total, metrics, steps and items per second, elapsed time and ETA.

    A thin adapter over tqdm. On a terminal it redraws one line (at most every
    ``min_interval_s``); elsewhere (logs, CI) it prints a full line every ``line_interval_s`` and
    one at the end. Only rank 0 draws unless ``enabled`` says otherwise.

    Args:
        total: steps in the whole run; None when unknown (a run that a time budget ends): the bar
            then shows the count and rates without a percentage or ETA.
        initial: steps already done (a resumed run).
        desc: a short label in front.
        unit: name of one step ("it", "step").
        item_unit: name of the items counted by ``update(items=...)`` ("img").
        enabled: None means "on rank 0 only".
        stream: where to write (default stderr).
        min_interval_s: least time between terminal redraws.
        line_interval_s: time between lines when the stream is not a terminal.
        width: characters of the bar itself.
    """

    def __init__(
        self,
        total: int | None,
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
        if (total is not None and total < 0) or initial < 0:
            raise ValueError(f"total and initial must be >= 0, got {total} and {initial}")
        self.total = total
        self.initial = initial
        self.count = initial
        self.desc = desc
        self.unit = unit
        self.item_unit = item_unit
        self.enabled = is_main_process() if enabled is None else enabled
        self.stream = sys.stderr if stream is None else stream
        self.is_tty = bool(getattr(self.stream, "isatty", lambda: False)())
        self.line_interval_s = line_interval_s
        self.metrics: dict[str, Any] = {}
        self._items = 0
        self._start = self._last_line = time.monotonic()
        self._closed = False
        self._bar = None
        if self.enabled:
            self._bar = _tqdm_class()(
                total=total,
                initial=initial,
                desc=desc or None,
                unit=unit,
                # A non-terminal bar never draws itself: update() and close() print its lines.
                file=self.stream if self.is_tty else _Discard(),
                mininterval=min_interval_s if self.is_tty else math.inf,
                ascii=None if self.is_tty else True,
                dynamic_ncols=self.is_tty,
                # tqdm's own format for an unknown total: count, elapsed time and rates, no bar.
                bar_format=None if total is None else f"{{l_bar}}{{bar:{width}}}{{r_bar}}",
                leave=True,
            )

    def _postfix(self) -> str:
        parts = [f"{key}={_format_metric(value)}" for key, value in self.metrics.items()]
        steps = self.count - self.initial
        rate = self._bar.format_dict["rate"] or steps / max(self.elapsed, 1e-9)
        if self._items and steps > 0:
            parts.append(f"{rate * self._items / steps:.1f} {self.item_unit}/s")
        return ", ".join(parts)

    def render(self) -> str:
        """The current status line ("" when the bar is disabled)."""
        return "" if self._bar is None else str(self._bar)

    def update(self, n: int = 1, *, items: int = 0, **metrics: Any) -> None:
        """Advance by ``n`` steps that processed ``items`` items, and show ``metrics``."""
        self.count += n
        self._items += items
        self.metrics.update(metrics)
        if self._bar is None:
            return
        self._bar.set_postfix_str(self._postfix(), refresh=False)
        self._bar.update(n)  # draws on a terminal; elsewhere the line is printed here
        now = time.monotonic()
        if not self.is_tty and now - self._last_line >= self.line_interval_s:
            self._print_line()
            self._last_line = now

    def _print_line(self) -> None:
        self.stream.write(str(self._bar) + "\n")
        self.stream.flush()

    def write(self, message: str) -> None:
        """Print a message above the bar without garbling it."""
        if self._bar is None:
            return
        if self.is_tty and not self._closed:
            self._bar.write(message, file=self.stream)
        else:
            self.stream.write(message + "\n")
            self.stream.flush()

    def close(self) -> None:
        """Draw the final state and end the line."""
        if self._closed:
            return
        self._closed = True
        if self._bar is None:
            return
        self._bar.set_postfix_str(self._postfix(), refresh=False)
        if not self.is_tty:
            self._print_line()
        self._bar.close()

    @property
    def elapsed(self) -> float:
        """Seconds since the bar was created."""
        return time.monotonic() - self._start

    def __enter__(self) -> ProgressBar:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

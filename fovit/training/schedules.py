"""Learning-rate schedules: warm-up + cosine over steps, or over a budget of seconds."""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

import torch

__all__ = ["WarmupCosine", "cosine_schedule", "BudgetCosine", "lr_schedule"]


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
        self.warmup_steps = warmup_steps
        self.total_steps = total_steps
        self.min_ratio = _check_min_ratio(min_ratio, "")

    def __call__(self, step: int) -> float:
        if step < self.warmup_steps:
            return (step + 1) / self.warmup_steps
        decay_steps = self.total_steps - self.warmup_steps
        progress = 1.0 if decay_steps == 0 else min(1.0, (step - self.warmup_steps) / decay_steps)
        return _cosine(progress, self.min_ratio)


def _cosine(progress: float, min_ratio: float) -> float:
    """Half a cosine from 1 at ``progress`` 0 down to ``min_ratio`` at 1."""
    return min_ratio + (1.0 - min_ratio) * 0.5 * (1.0 + math.cos(math.pi * progress))


def _check_min_ratio(min_ratio: float, owner: str) -> float:
    """``min_ratio`` as a float in [0, 1]; ``owner`` prefixes the error ("BudgetCosine: ")."""
    if not 0.0 <= min_ratio <= 1.0:
        raise ValueError(f"{owner}min_ratio must be in [0, 1], got {min_ratio}")
    return float(min_ratio)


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
    With ``warmup_s`` instead of ``warmup_steps`` the warm-up is linear in the elapsed seconds
    (``min(1, elapsed() / warmup_s)``, at least one step's worth), so it too spans the same share
    of every run's budget.

    Args:
        optimizer: its groups' ``lr`` are set; their starting values are kept as ``initial_lr``.
        warmup_steps: linear warm-up length in steps (>= 0).
        budget_s: seconds (on the caller's clock) the schedule spans (> 0).
        elapsed: returns the seconds spent so far on that clock (e.g. CPU seconds of training).
        min_ratio: final lr / initial lr.
        warmup_s: linear warm-up length in seconds (>= 0; only with ``warmup_steps=0``).
    """

    def __init__(
        self,
        optimizer: torch.optim.Optimizer,
        warmup_steps: int,
        budget_s: float,
        elapsed: Any,
        min_ratio: float = 0.0,
        warmup_s: float = 0.0,
    ) -> None:
        if isinstance(warmup_steps, bool) or not isinstance(warmup_steps, int) or warmup_steps < 0:
            raise ValueError(
                f"BudgetCosine: warmup_steps must be an int >= 0, got {warmup_steps!r}"
            )
        if not (isinstance(budget_s, (int, float)) and math.isfinite(budget_s) and budget_s > 0):
            raise ValueError(
                f"BudgetCosine: budget_s must be a finite number > 0, got {budget_s!r}"
            )
        if not (isinstance(warmup_s, (int, float)) and math.isfinite(warmup_s) and warmup_s >= 0):
            raise ValueError(
                f"BudgetCosine: warmup_s must be a finite number >= 0, got {warmup_s!r}"
            )
        if warmup_s and warmup_steps:
            raise ValueError("BudgetCosine: give warmup_steps or warmup_s, not both")
        self.optimizer = optimizer
        self.warmup_steps = warmup_steps
        self.warmup_s = float(warmup_s)
        self.budget_s = float(budget_s)
        self.elapsed = elapsed
        self.min_ratio = _check_min_ratio(min_ratio, "BudgetCosine: ")
        self.steps = 0
        for group in optimizer.param_groups:
            group.setdefault("initial_lr", group["lr"])
        self._apply()

    def factor(self) -> float:
        """The current lr multiplier."""
        if self.warmup_steps:
            warm = min(1.0, (self.steps + 1) / self.warmup_steps)
        elif self.warmup_s:  # at least the first step's share: a zero lr would waste that step
            warm = min(1.0, max(float(self.elapsed()), 1e-3 * self.warmup_s) / self.warmup_s)
        else:
            warm = 1.0
        progress = min(1.0, max(0.0, float(self.elapsed()) / self.budget_s))
        return warm * _cosine(progress, self.min_ratio)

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
                "warmup_s": self.warmup_s, "budget_s": self.budget_s,
                "min_ratio": self.min_ratio}  # fmt: skip

    def load_state_dict(self, state: Mapping[str, Any]) -> None:
        """Restore the step count; the budget and warm-up are this run's (they may be extended)."""
        self.steps = int(state["steps"])
        self._apply()


def lr_schedule(
    optimizer: torch.optim.Optimizer,
    schedule: str,
    *,
    warmup_steps: int,
    total_steps: int,
    budget: Any = None,
    min_ratio: float = 0.0,
    warmup_s: float = 0.0,
) -> torch.optim.lr_scheduler.LambdaLR | BudgetCosine:
    """A run's warm-up + cosine schedule: over its steps (``"steps"``: :func:`cosine_schedule`)
    or over its time budget (``"time"``: :class:`BudgetCosine` over ``budget.limit_s`` seconds
    of ``budget.elapsed()``, a :class:`~fovit.training.TimeBudget`; with ``warmup_s`` the
    warm-up spans those seconds instead of ``warmup_steps``)."""
    if schedule == "steps":
        return cosine_schedule(optimizer, warmup_steps, total_steps, min_ratio)
    if schedule != "time":
        raise ValueError(f"schedule must be 'steps' or 'time', got {schedule!r}")
    if budget is None or not budget.limit_s:
        raise ValueError("schedule 'time' needs a time budget with a limit")
    return BudgetCosine(
        optimizer, 0 if warmup_s else warmup_steps, budget.limit_s, budget.elapsed, min_ratio,
        warmup_s=warmup_s,
    )  # fmt: skip

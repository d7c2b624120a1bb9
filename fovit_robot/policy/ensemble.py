"""ACT-style temporal ensembling of overlapping action chunks."""

from __future__ import annotations

import math

import torch


class TemporalEnsembler:
    """Keeps the plans that cover the current step and blends them.

    A plan made at step s covers steps s .. s + K - 1. The action for step t is the weighted average
    of every live plan's entry for t, weights exp(-decay * i) with i = 0 for the oldest plan (ACT).
    With ``enabled=False`` the newest plan's entry is used alone. Plans are (K, A), or (B, K, A)
    for B environments stepped together (every env replans at the same steps).

    Args:
        chunk_size: K.
        decay: the k in exp(-k i).
        enabled: blend (True) or take the newest plan (False).
    """

    def __init__(self, chunk_size: int, decay: float = 0.01, enabled: bool = True) -> None:
        self.chunk_size = chunk_size
        self.decay = decay
        self.enabled = enabled
        self.plans: list[tuple[int, torch.Tensor]] = []

    def reset(self) -> None:
        self.plans = []

    def add(self, step: int, chunk: torch.Tensor) -> None:
        """Args: step: the step the plan starts at; chunk: (K, A) or (B, K, A)."""
        if chunk.dim() not in (2, 3) or chunk.shape[-2] != self.chunk_size:
            raise ValueError(
                f"TemporalEnsembler.add: expected ([B,] {self.chunk_size}, A), "
                f"got {tuple(chunk.shape)}"
            )
        self.plans.append((step, chunk))

    def _live(self, step: int) -> list[tuple[int, torch.Tensor]]:
        self.plans = [(s, c) for s, c in self.plans if s + self.chunk_size > step]
        return [(s, c) for s, c in self.plans if s <= step]

    def covers(self, step: int) -> bool:
        return bool(self._live(step))

    def latest(self) -> tuple[int, torch.Tensor] | None:
        """(start step, (K, A) or (B, K, A) chunk) of the newest plan, or None."""
        return self.plans[-1] if self.plans else None

    def action(self, step: int) -> torch.Tensor:
        """(A,) or (B, A) blended action for ``step``. Raises RuntimeError if no plan covers
        it."""
        live = self._live(step)
        if not live:
            raise RuntimeError(f"TemporalEnsembler: no plan covers step {step}")
        if not self.enabled:
            start, chunk = live[-1]
            return chunk[..., step - start, :]
        # oldest first
        entries = torch.stack([chunk[..., step - start, :] for start, chunk in live])
        weights = torch.tensor(
            [math.exp(-self.decay * i) for i in range(len(live))], dtype=entries.dtype
        )
        weights = (weights / weights.sum()).to(entries.device)
        return (weights.view(-1, *([1] * (entries.dim() - 1))) * entries).sum(dim=0)

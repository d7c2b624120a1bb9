"""One row of a profile table (:class:`ProfileRecord`) and its ratios to the first row."""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

__all__ = ["RELATIVE_FIELDS", "ProfileRecord", "relative_to_first"]


@dataclass
class ProfileRecord:
    """One row of a profile table.

    Attributes:
        what: the workload ("vit", "foveate", "train", "policy", ...).
        pattern: the row's label.
        tokens: tokens per image (registers excluded).
        params_m: trainable parameters, millions.
        gmacs: multiply-accumulates per call (batch), billions.
        gflops: 2 x gmacs.
        latency_ms: median time per call, or None with ``flops_only``.
        latency_iqr_ms: inter-quartile range of the call times.
        images_per_s: batch / median latency.
        peak_mib: peak memory of one call (see the module docstring).
        gflop_per_s: achieved GFLOP/s = gflops / median latency.
        sdpa_backend: attention kernel that ran ("flash (CPU)", "memory-efficient", "math", ...).
        flops_by_op: flops per aten op.
    """

    what: str
    pattern: str
    tokens: int
    params_m: float
    gmacs: float
    gflops: float
    latency_ms: float | None = None
    latency_iqr_ms: float | None = None
    images_per_s: float | None = None
    peak_mib: float | None = None
    gflop_per_s: float | None = None
    sdpa_backend: str | None = None
    flops_by_op: dict[str, int] = field(default_factory=dict)

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)


RELATIVE_FIELDS = (
    "tokens",
    "params_m",
    "gmacs",
    "gflops",
    "latency_ms",
    "images_per_s",
    "peak_mib",
    "gflop_per_s",
)


def relative_to_first(records: Sequence[ProfileRecord]) -> list[dict[str, float | None]]:
    """Each record's :data:`RELATIVE_FIELDS` over the first record's (None where undefined)."""
    if not records:
        return []
    first = records[0]
    out = []
    for record in records:
        ratios: dict[str, float | None] = {}
        for name in RELATIVE_FIELDS:
            value, base = getattr(record, name), getattr(first, name)
            ratios[name] = value / base if value is not None and base else None
        out.append(ratios)
    return out

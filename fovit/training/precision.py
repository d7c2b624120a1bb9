"""Numeric precision of a training run, decided by measurement: fp32, bf16 or fp16 autocast.

``resolve_precision("auto", device)`` picks what a run uses:

- on CUDA, fp16 autocast (with a GradScaler) unless AMP is turned off;
- on a CPU, bf16 autocast only where the CPU multiplies bf16 natively (oneDNN reports AVX512-BF16
  or AMX) *and* a short probe at the model's own matrix shapes measures bf16 faster than fp32;
  everywhere else fp32. On a CPU without native bf16 (AVX2), bf16 matmuls are emulated and run
  20-70x slower than fp32, so "auto" never picks them there.

Under CPU autocast, attention runs in fp32 (``fovit.layers``): bf16 attention backward is slower
than fp32 on CPUs, and attention's share of the FLOPs is small at these token counts. The resolved
precision is a fixed setting of a run (a resumed run keeps it), so one run never mixes precisions.
"""

from __future__ import annotations

import contextlib
import functools
import time

import torch

__all__ = [
    "PRECISIONS",
    "cpu_has_native_bf16",
    "measure_matmul",
    "precision_autocast",
    "precision_scaler",
    "resolve_precision",
]

PRECISIONS = ("auto", "fp32", "bf16", "fp16")
_DTYPES = {"bf16": torch.bfloat16, "fp16": torch.float16}
# bf16 must beat fp32 by this much at the probe's shapes: autocast adds casts around every matmul.
MIN_BF16_SPEEDUP = 1.25


@functools.cache
def cpu_has_native_bf16() -> bool:
    """Whether this CPU multiplies bf16 in hardware (oneDNN's AVX512-BF16 / AMX check)."""
    try:
        return bool(torch.ops.mkldnn._is_mkldnn_bf16_supported())
    except (AttributeError, RuntimeError):
        return False


def measure_matmul(
    rows: int, inner: int, cols: int, dtype: torch.dtype, seconds: float = 0.2
) -> float:
    """GFLOP/s of one thread's ``(rows, inner) @ (inner, cols)`` matmuls in ``dtype`` on this CPU,
    timed on the process CPU clock for about ``seconds`` after a warm-up."""
    a = torch.randn(rows, inner).to(dtype)
    b = torch.randn(inner, cols).to(dtype)
    a @ b
    count, start = 0, time.process_time()
    while True:
        a @ b
        count += 1
        elapsed = time.process_time() - start
        if elapsed >= seconds and count >= 3:
            return 2.0 * rows * inner * cols * count / elapsed / 1e9


def _bf16_pays(shape: tuple[int, int, int]) -> bool:
    return measure_matmul(*shape, torch.bfloat16) >= MIN_BF16_SPEEDUP * measure_matmul(
        *shape, torch.float32
    )


def resolve_precision(
    requested: str,
    device: str | torch.device,
    *,
    amp: bool = True,
    probe_shape: tuple[int, int, int] = (512, 192, 768),
) -> str:
    """The precision a run on ``device`` uses: ``fp32``, ``bf16`` or ``fp16``.

    Args:
        requested: one of :data:`PRECISIONS`; anything but ``auto`` is returned as is (after
            checking that the device supports it).
        device: the training device.
        amp: with ``auto`` on CUDA, fp16 autocast (False: fp32).
        probe_shape: (rows, inner, cols) of the probe matmul on a CPU with native bf16; use the
            model's own (batch x tokens, width, 4 x width).

    Raises:
        ValueError: an unknown name, or fp16 on a CPU.
    """
    if requested not in PRECISIONS:
        raise ValueError(f"precision must be one of {list(PRECISIONS)}, got {requested!r}")
    kind = torch.device(device).type
    if requested == "fp16" and kind == "cpu":
        raise ValueError("precision 'fp16' needs CUDA; on a CPU use 'bf16' or 'fp32'")
    if requested != "auto":
        return requested
    if kind == "cuda":
        return "fp16" if amp else "fp32"
    if kind == "cpu" and cpu_has_native_bf16() and _bf16_pays(probe_shape):
        return "bf16"
    return "fp32"


def precision_autocast(
    device: str | torch.device, precision: str
) -> contextlib.AbstractContextManager:
    """The autocast context of a resolved precision (``fp32``: none)."""
    if precision == "fp32":
        return contextlib.nullcontext()
    if precision not in _DTYPES:
        raise ValueError(f"precision must be 'fp32', 'bf16' or 'fp16', got {precision!r}")
    return torch.autocast(device_type=torch.device(device).type, dtype=_DTYPES[precision])


def precision_scaler(device: str | torch.device, precision: str) -> torch.amp.GradScaler:
    """A GradScaler, active only for fp16 (on CUDA); a pass-through that still checkpoints."""
    kind = torch.device(device).type
    return torch.amp.GradScaler(
        "cuda" if kind == "cuda" else "cpu", enabled=precision == "fp16" and kind == "cuda"
    )

"""Profiling a workload: FLOPs on meta tensors, then warm-up, peak memory and round-robin timing
on the device (:func:`profile`, :func:`profile_vit`)."""

from __future__ import annotations

import dataclasses
import gc
import warnings
from collections.abc import Callable, Sequence
from typing import Any

import torch

from fovit.profile.flops import FlopCount, count_flops
from fovit.profile.inputs import (
    check_patterns,
    parse_device,
    parse_dtype,
    positive_int,
    resolve_item,
)
from fovit.profile.memory import MIB, TensorMemoryTracker, sdpa_backend, tensor_bytes
from fovit.profile.records import ProfileRecord
from fovit.profile.timing import CLOCKS, busy_cpu_warning, time_round_robin
from fovit.profile.workloads import (
    DEFAULT_PATTERNS,
    Workload,
    WorkloadEntry,
    WorkloadSpec,
    get_workload,
)

__all__ = ["profile", "profile_vit"]


def _measure_peak(
    workload: Workload, step: Callable[[], Any], device: torch.device
) -> tuple[int, str]:
    """(peak bytes of one call incl. resident tensors, SDPA backend that ran)."""
    resident = tensor_bytes(workload.resident)
    gc.collect()
    if device.type == "cuda":
        torch.cuda.synchronize(device)
        before = torch.cuda.memory_allocated(device)
        torch.cuda.reset_peak_memory_stats(device)
        step()
        torch.cuda.synchronize(device)
        extra = torch.cuda.max_memory_allocated(device) - before
        with TensorMemoryTracker() as probe:  # a second call, only to see which kernels run
            step()
        return resident + extra, sdpa_backend(probe.ops)
    with TensorMemoryTracker() as tracker:
        step()
    return resident + tracker.peak, sdpa_backend(tracker.ops)


def _in_mode(workload: Workload) -> Callable[[], Any]:
    if not workload.inference:
        return workload.step

    def step() -> Any:
        with torch.inference_mode():
            return workload.step()

    return step


def _count_workload(
    entry: WorkloadEntry, spec: WorkloadSpec, progress: _Progress
) -> tuple[Workload, FlopCount]:
    """Build on meta and count there; if the workload cannot run on meta, count on the device."""
    meta_spec = dataclasses.replace(spec, device=torch.device("meta"))
    try:
        workload = entry.builder(meta_spec)
        return workload, count_flops(_in_mode(workload))
    except (NotImplementedError, RuntimeError) as error:
        progress.note(
            f"cannot count on meta tensors ({str(error).splitlines()[0][:80]}); "
            f"counting on {spec.device}"
        )
    workload = entry.builder(spec)
    return workload, count_flops(_in_mode(workload))


def profile(
    what: str = "vit",
    patterns: Sequence[Any] | None = None,
    *,
    model: str = "vit_base",
    batch: int = 64,
    device: str | torch.device | None = None,
    dtype: str | torch.dtype = torch.float32,
    iters: int = 100,
    warmup: int = 10,
    num_registers: int = 1,
    final_norm: bool = False,
    image_size: tuple[int, int] | None = None,
    flops_only: bool = False,
    clock: str = "wall",
    seed: int = 0,
    progress: bool | Callable[[str], None] = False,
) -> list[ProfileRecord]:
    """Profile one workload for several patterns.

    Args:
        what: a registered workload (:func:`~fovit.profile.workloads.list_workloads`): "vit",
            "foveate", "train", "policy".
        patterns: pattern names, Patterns, or JSON paths (``Pattern.to_dict()``), or the workload's
            own variant names; default: the workload's default rows (foveated, fine, coarse).
        model: "vit_tiny" | "vit_small" | "vit_base".
        batch: images per call.
        device: "cpu", "cuda", "cuda:N"; default CUDA if available.
        dtype: "float32" | "bfloat16" | "float16" or the torch dtype.
        iters: timed calls per pattern.
        warmup: untimed calls per pattern before timing.
        num_registers: register tokens.
        final_norm: end the ViT with a LayerNorm (the paper's encoder has none).
        image_size: (H, W) of the images for "foveate"; default each pattern's canvas.
        flops_only: count FLOPs only (no model on the device, no timing, no memory).
        clock: "wall" or "cpu" (process CPU time, see :data:`CLOCKS`); CUDA always uses events.
        seed: seed for weights and inputs.
        progress: print progress to stderr (True) or pass each message to a callable.

    Returns:
        One :class:`ProfileRecord` per pattern, in the given order.

    Raises:
        ValueError: unknown workload, pattern, device or dtype; batch, iters < 1; warmup < 0.
        WorkloadUnavailableError: the workload's provider (fovit_robot) is not importable.
    """
    entry = get_workload(what)
    batch = positive_int(batch, "batch")
    iters = positive_int(iters, "iters")
    warmup = positive_int(warmup, "warmup", minimum=0)
    num_registers = positive_int(num_registers, "num_registers", minimum=0)
    device_ = parse_device(device)
    dtype_ = parse_dtype(dtype)
    if clock not in CLOCKS:
        raise ValueError(f"unknown clock {clock!r}; expected one of {list(CLOCKS)}")
    items = [resolve_item(item) for item in (patterns or entry.default_items)]
    if not items:
        raise ValueError("patterns must name at least one pattern")
    if what in ("vit", "foveate", "train"):
        check_patterns(items)
    shared = dict(model=model, batch=batch, device=device_, dtype=dtype_, seed=seed,
                  num_registers=num_registers, final_norm=final_norm,
                  image_size=image_size)  # fmt: skip
    specs = [WorkloadSpec(item=item, label=label, **shared) for label, item in items]
    calls = len(specs) * (1 if flops_only else 1 + max(warmup, 1) + iters)
    say = _Progress(progress, total=calls)
    try:
        return _profile_specs(entry, what, specs, flops_only, warmup, iters, clock, say)
    finally:
        say.close()


def _profile_specs(
    entry: WorkloadEntry,
    what: str,
    specs: Sequence[WorkloadSpec],
    flops_only: bool,
    warmup: int,
    iters: int,
    clock: str,
    say: _Progress,
) -> list[ProfileRecord]:
    records = []
    for spec in specs:
        say(f"[{spec.label}] counting FLOPs")
        workload, flops = _count_workload(entry, spec, say)
        say(f"[{spec.label}] counted", advance=1)
        records.append(
            ProfileRecord(
                what=what,
                pattern=spec.label,
                tokens=workload.tokens,
                params_m=workload.params / 1e6,
                gmacs=flops.macs / 1e9,
                gflops=flops.flops / 1e9,
                flops_by_op=flops.by_op,
            )
        )
        del workload
    if flops_only:
        return records

    device = specs[0].device
    busy = busy_cpu_warning(device, clock)
    if busy and not say.note(busy):
        warnings.warn(busy, stacklevel=3)
    workloads = []
    for spec, record in zip(specs, records, strict=True):
        say(f"[{spec.label}] building")
        workload = entry.builder(spec)
        step = _in_mode(workload)
        for i in range(warmup - 1):
            say(f"[{spec.label}] warm-up {i + 1}/{warmup}")
            step()
            say(f"[{spec.label}] warm-up {i + 1}/{warmup}", advance=1)
        # the last warm-up call (or one extra call without warm-up) measures memory
        say(f"[{spec.label}] warm-up + peak memory")
        peak, record.sdpa_backend = _measure_peak(workload, step, device)
        say(f"[{spec.label}] warm-up + peak memory", advance=1)
        record.peak_mib = peak / MIB
        workloads.append((workload, step))
    measurements = time_round_robin([step for _, step in workloads], device, iters, say, clock)
    for record, (workload, _), measurement in zip(records, workloads, measurements, strict=True):
        median = measurement.median
        record.latency_ms = median * 1e3
        record.latency_iqr_ms = measurement.iqr * 1e3
        record.images_per_s = workload.images / median
        record.gflop_per_s = record.gflops / median
    return records


def profile_vit(
    patterns: Sequence[Any] = DEFAULT_PATTERNS, model: str = "vit_base", **options: Any
) -> list[ProfileRecord]:
    """Paper Table II: the ViT encoder's forward per pattern; ``profile("vit", ...)`` with the same
    keyword options (``batch``, ``device``, ``dtype``, ``iters``, ``warmup``, ...)."""
    return profile("vit", patterns, model=model, **options)


class _Progress:
    """Progress of a profile run: a :class:`fovit.training.ProgressBar` over all calls (on stderr),
    the messages passed to a callable, or nothing."""

    def __init__(self, progress: bool | Callable[[str], None], total: int) -> None:
        self._callback = progress if callable(progress) else None
        self._bar = None
        if progress is True:
            from fovit.training import ProgressBar

            self._bar = ProgressBar(total, desc="fovit.profile", unit="call", enabled=True)

    def __call__(self, message: str, advance: int = 0) -> None:
        """Show ``message`` as the current stage; ``advance`` calls are done."""
        if self._callback is not None:
            self._callback(message)
        if self._bar is not None:
            self._bar.update(advance, at=message)

    def note(self, message: str) -> bool:
        """A line of its own (a warning) above the bar; False if nobody is shown progress."""
        if self._callback is not None:
            self._callback(message)
        if self._bar is not None:
            self._bar.write(f"fovit.profile: {message}")
        return self._callback is not None or self._bar is not None

    def close(self) -> None:
        if self._bar is not None:
            self._bar.close()

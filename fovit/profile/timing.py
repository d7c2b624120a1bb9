"""Timing calls fairly: round-robin over the patterns, one sample per call, and a warning when a
busy CPU makes spin-waiting OpenMP threads distort the ratios.

:class:`torch.utils.benchmark.Measurement` (median, IQR) is imported when timing starts, not with
this module: ``torch.utils.benchmark`` loads ``torch.utils.cpp_extension``, which takes a while and
warns on CPU machines with a CUDA build of torch.
"""

from __future__ import annotations

import os
import time
from collections.abc import Callable, Sequence
from typing import TYPE_CHECKING, Any

import torch

if TYPE_CHECKING:
    from torch.utils.benchmark import Measurement

__all__ = ["CLOCKS", "busy_cpu_warning", "time_round_robin"]


CLOCKS = {"wall": time.perf_counter, "cpu": time.process_time}
"""CPU clocks: wall time (what a user waits), or this process's CPU time (``--clock cpu``: on a
machine shared with other jobs and with ``--threads 1``, the core-seconds the work itself takes;
with more threads it also counts the threads' spin-waiting)."""


def time_round_robin(
    steps: Sequence[Callable[[], Any]],
    device: torch.device,
    iters: int,
    progress: Callable[..., None],
    clock: str = "wall",
) -> list[Measurement]:
    """Time ``iters`` calls of every step, one call of each in turn.

    Each call is timed alone (CUDA events and a synchronisation on CUDA, ``time.perf_counter`` like
    ``torch.utils.benchmark.Timer`` or ``time.process_time`` elsewhere), with torch's thread count
    fixed, so that medians and IQRs come from ``iters`` samples; ``Timer.timeit`` would add two
    warm-up calls to every sample.
    """
    from torch.utils.benchmark import Measurement
    from torch.utils.benchmark.utils.common import TaskSpec, set_torch_threads

    now = CLOCKS[clock]

    times: list[list[float]] = [[] for _ in steps]
    with set_torch_threads(torch.get_num_threads()):
        for i in range(iters):
            for step, samples in zip(steps, times, strict=True):
                progress(f"timing {i + 1}/{iters}")
                if device.type == "cuda":
                    start = torch.cuda.Event(enable_timing=True)
                    end = torch.cuda.Event(enable_timing=True)
                    start.record()
                    step()
                    end.record()
                    torch.cuda.synchronize(device)
                    samples.append(start.elapsed_time(end) / 1e3)
                else:
                    start_s = now()
                    step()
                    samples.append(now() - start_s)
                progress(f"timing {i + 1}/{iters}", 1)
    task = TaskSpec(stmt="step()", setup="pass", num_threads=torch.get_num_threads())
    return [Measurement(number_per_run=1, raw_times=samples, task_spec=task) for samples in times]


def busy_cpu_warning(device: torch.device, clock: str) -> str | None:
    """A warning when other processes keep the CPU busy and several OpenMP threads spin-wait.

    Each of the ~170 parallel regions of a ViT forward ends at a barrier where OpenMP threads spin
    by default; on a busy CPU the spinning thread takes the core from the one still working, which
    costs small workloads (foveated: short regions) far more than large ones (fine). ViT-S, batch
    64, 2 threads, 2-core machine at load 6-8: foveated reached 69-72% of fine's GFLOP/s in wall
    time, 100% with ``OMP_WAIT_POLICY=PASSIVE`` (read when OpenMP loads: set it before starting
    Python) or with one thread.
    """
    if device.type != "cpu" or clock != "wall" or torch.get_num_threads() < 2:
        return None
    if os.environ.get("OMP_WAIT_POLICY", "").upper() == "PASSIVE":
        return None
    if not hasattr(os, "getloadavg") or os.getloadavg()[0] <= (os.cpu_count() or 1):
        return None
    return (
        f"the CPU is busy (1-min load {os.getloadavg()[0]:.1f} on {os.cpu_count()} CPUs): "
        f"{torch.get_num_threads()} spin-waiting OpenMP threads penalise small workloads; "
        "for fair ratios run with OMP_WAIT_POLICY=PASSIVE, or --threads 1"
    )

"""Process-wide settings a training run benefits from, set through documented environment variables.

Nothing here changes the running process: glibc reads ``GLIBC_TUNABLES`` and OpenMP reads
``OMP_NUM_THREADS`` once, at start-up, so they belong in the environment of the command that
starts a run. Trainers print :func:`describe` when they start; ``python -m fovit_robot.experiment``
starts its stages with :func:`recommended_environment`.

``GLIBC_TUNABLES`` (glibc's documented tunables, ``man 3 mallopt``): a training step allocates and
frees tensors of tens of MB; by default glibc returns such blocks to the kernel and page-faults
them back in on the next step (about 1,600-2,600 minor faults and ~1% of a ``cpu``-preset policy
step on one thread, ``benchmarks/train_step.py``). Keeping blocks up to 32 MiB on the heap
(``mmap_threshold``, glibc's upper limit on 64-bit) and not trimming freed memory below 1 GiB
(``trim_threshold``) removes nearly all of those faults.
"""

from __future__ import annotations

import os
from collections.abc import Mapping

__all__ = ["ALLOCATOR_TUNABLES", "describe", "recommended_environment"]

ALLOCATOR_TUNABLES = "glibc.malloc.mmap_threshold=33554432:glibc.malloc.trim_threshold=1073741824"


def recommended_environment(environ: Mapping[str, str] | None = None) -> dict[str, str]:
    """``environ`` (default ``os.environ``) with ``GLIBC_TUNABLES`` set to
    :data:`ALLOCATOR_TUNABLES` on Linux when it is unset; a value already set is kept."""
    env = dict(os.environ if environ is None else environ)
    if os.name == "posix" and "GLIBC_TUNABLES" not in env:
        env["GLIBC_TUNABLES"] = ALLOCATOR_TUNABLES
    return env


def describe() -> str:
    """One line naming the process settings in force (threads, ``GLIBC_TUNABLES``)."""
    import torch

    tunables = os.environ.get("GLIBC_TUNABLES")
    allocator = (
        f"GLIBC_TUNABLES={tunables}"
        if tunables
        else f"GLIBC_TUNABLES unset (set GLIBC_TUNABLES={ALLOCATOR_TUNABLES} before starting to "
        "keep freed tensors on the heap)"
    )
    return f"process: {torch.get_num_threads()} torch thread(s), {allocator}"

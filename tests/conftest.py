import contextlib
import os
import re
from collections.abc import Iterator

import pytest

os.environ.setdefault("MUJOCO_GL", "egl")


@pytest.fixture(scope="session")
def tiny_mae_flags() -> list[str]:
    """Flags of ``python -m fovit.mae train`` for a one-block vit_tiny MAE with a one-block decoder
    that trains in seconds on a CPU (batch 4, a log line every step)."""
    return [
        "--size", "vit_tiny", "--depth", "1", "--decoder-width", "32", "--decoder-depth", "1",
        "--decoder-heads", "2", "--batch", "4", "--log-every", "1",
    ]  # fmt: skip


@contextlib.contextmanager
def _bounded_memory(extra_bytes: int) -> Iterator[None]:
    """Inside the block, any allocation that would take this process's data segment more than
    ``extra_bytes`` beyond its size now fails (``RLIMIT_DATA``; Linux only, else no bound): an
    attempted huge allocation becomes an error instead of going unnoticed."""
    try:
        import resource

        with open("/proc/self/status") as status:
            data = int(re.search(r"VmData:\s+(\d+) kB", status.read()).group(1)) * 1024
    except (ImportError, OSError, AttributeError):
        yield
        return
    soft, hard = resource.getrlimit(resource.RLIMIT_DATA)
    limit = data + extra_bytes
    resource.setrlimit(resource.RLIMIT_DATA, (limit if hard < 0 else min(limit, hard), hard))
    try:
        yield
    finally:
        resource.setrlimit(resource.RLIMIT_DATA, (soft, hard))


@pytest.fixture(scope="session")
def bounded_memory():
    """``with bounded_memory(2**30): ...`` fails any allocation of more than 1 GiB beyond now."""
    return _bounded_memory

import os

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

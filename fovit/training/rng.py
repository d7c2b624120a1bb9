"""Seeding, per-sample generators and snapshots of the global random generators.

Exact resume needs every random draw of a step to come from the generators that a checkpoint
captures (python's, numpy's and torch's global ones), and per-sample data randomness to be a
function of (seed, epoch, index), e.g. through :func:`sample_rng`, rather than of a worker's running
generator.
"""

from __future__ import annotations

import random
import warnings
from collections.abc import Mapping
from typing import Any

import numpy as np
import torch

__all__ = ["check_seed", "seed_everything", "sample_rng", "get_rng_state", "set_rng_state"]


def check_seed(seed: Any) -> int:
    """``seed`` as a python int; TypeError unless an int (not a bool), ValueError if negative."""
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)):
        raise TypeError(f"seed must be an int, got {type(seed).__name__} {seed!r}")
    if seed < 0:
        raise ValueError(f"seed must be >= 0, got {seed}")
    return int(seed)


def seed_everything(seed: int) -> None:
    """Seed python's ``random``, numpy's global generator and torch (CPU and every CUDA device).

    In a distributed run pass ``seed + rank`` so that ranks draw different masks/augmentations; DDP
    makes the initial weights identical anyway.
    """
    seed = check_seed(seed)
    random.seed(seed)
    np.random.seed(seed % 2**32)
    torch.manual_seed(seed)


def sample_rng(*keys: int) -> np.random.Generator:
    """A numpy generator that depends only on ``keys``, e.g. ``sample_rng(seed, epoch, index)``.

    Data pipelines that draw per-sample randomness this way give the same sample wherever and
    whenever it is loaded (any worker, any number of workers, before or after a resume).
    """
    return np.random.default_rng(np.random.SeedSequence([check_seed(k) for k in keys]))


def get_rng_state() -> dict[str, Any]:
    """Snapshot of the python, numpy, torch and CUDA global generators.

    Holds only tensors and plain python values, so a checkpoint stores it exactly (as tensors and
    JSON, see :func:`fovit.checkpoint.flatten`).
    """
    py_version, py_internal, py_gauss = random.getstate()
    np_name, np_keys, np_pos, np_has_gauss, np_gauss = np.random.get_state()
    state: dict[str, Any] = {
        "python": [py_version, list(py_internal), py_gauss],
        "numpy": {
            "name": np_name,
            "keys": torch.from_numpy(np_keys.astype(np.int64)),
            "pos": int(np_pos),
            "has_gauss": int(np_has_gauss),
            "cached_gaussian": float(np_gauss),
        },
        "torch": torch.get_rng_state(),
    }
    if torch.cuda.is_available() and torch.cuda.is_initialized():
        state["cuda"] = torch.cuda.get_rng_state_all()
    return state


def set_rng_state(state: Mapping[str, Any]) -> None:
    """Restore a snapshot taken by :func:`get_rng_state`."""
    py_version, py_internal, py_gauss = state["python"]
    random.setstate((py_version, tuple(py_internal), py_gauss))
    np_state = state["numpy"]
    np.random.set_state(
        (
            np_state["name"],
            np_state["keys"].numpy().astype(np.uint32),
            np_state["pos"],
            np_state["has_gauss"],
            np_state["cached_gaussian"],
        )
    )
    torch.set_rng_state(state["torch"])
    if "cuda" in state and torch.cuda.is_available():
        cuda_states = state["cuda"]
        if len(cuda_states) == torch.cuda.device_count():
            torch.cuda.set_rng_state_all(cuda_states)
        else:
            warnings.warn(
                f"checkpoint holds {len(cuda_states)} CUDA RNG states but "
                f"{torch.cuda.device_count()} devices are visible; CUDA generators are not "
                "restored",
                stacklevel=2,
            )

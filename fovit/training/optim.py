"""Optimizers with torch's fused kernels wherever the device has them."""

from __future__ import annotations

import functools
from collections.abc import Iterable
from typing import Any

import torch

__all__ = ["make_optimizer", "fused_supported"]


@functools.cache
def _fused_works(cls: type[torch.optim.Optimizer], device_type: str) -> bool:
    try:
        probe = torch.nn.Parameter(torch.zeros(1, device=device_type))
        probe.grad = torch.zeros_like(probe)
        cls([probe], lr=1e-3, fused=True).step()
    except (RuntimeError, TypeError, ValueError):
        return False
    return True


def fused_supported(cls: type[torch.optim.Optimizer], device: str | torch.device) -> bool:
    """Whether ``cls(..., fused=True)`` works on ``device`` with this torch (Adam/AdamW: CUDA, and
    CPU since torch 2.4)."""
    return _fused_works(cls, torch.device(device).type)


def make_optimizer(
    cls: type[torch.optim.Optimizer],
    params: Iterable[Any],
    device: str | torch.device,
    **hyperparameters: Any,
) -> torch.optim.Optimizer:
    """``cls(params, **hyperparameters)``, with ``fused=True`` where the device supports it.

    The fused kernel updates every parameter in one pass: on one CPU thread AdamW's step over the
    ~11 M parameters of a ``cpu``-preset policy takes ~16 ms fused against ~60 ms unfused
    (``benchmarks/train_step.py``), with updates equal to float rounding. Its state dict is the
    same as the unfused one's, so checkpoints of either resume in the other.
    """
    if "fused" not in hyperparameters and fused_supported(cls, device):
        hyperparameters["fused"] = True
    return cls(params, **hyperparameters)

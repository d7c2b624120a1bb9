"""Mixed precision (autocast and GradScaler on CUDA only) and the optimizer step."""

from __future__ import annotations

import contextlib
from typing import Any

import torch

__all__ = ["autocast", "grad_scaler", "optimizer_step"]


def autocast(
    device: str | torch.device, enabled: bool = True, dtype: torch.dtype = torch.float16
) -> contextlib.AbstractContextManager:
    """Autocast on CUDA (float16 by default, or bfloat16); a no-op context on any other device."""
    device = torch.device(device)
    if device.type != "cuda" or not enabled:
        return contextlib.nullcontext()
    return torch.autocast(device_type="cuda", dtype=dtype)


def grad_scaler(
    device: str | torch.device, enabled: bool = True, dtype: torch.dtype = torch.float16
) -> torch.amp.GradScaler:
    """A GradScaler that is active only for float16 autocast on CUDA.

    Elsewhere it is disabled (a pass-through), so one training loop runs everywhere and its state
    still checkpoints.
    """
    device = torch.device(device)
    active = enabled and device.type == "cuda" and dtype == torch.float16
    return torch.amp.GradScaler("cuda" if device.type == "cuda" else "cpu", enabled=active)


def optimizer_step(
    loss: torch.Tensor,
    optimizer: torch.optim.Optimizer,
    scaler: torch.amp.GradScaler,
    *,
    parameters: Any = None,
    clip_grad_norm: float | None = None,
    scheduler: Any = None,
) -> torch.Tensor | None:
    """Backward, optional gradient clipping, (scaled) optimizer step, scheduler step, zero grads.

    Args:
        loss: scalar loss of this step.
        optimizer: the optimizer.
        scaler: from :func:`grad_scaler` (pass-through when disabled).
        parameters: what to clip (required with ``clip_grad_norm``).
        clip_grad_norm: max total gradient norm, or None for no clipping.
        scheduler: stepped after the optimizer when given.

    Returns:
        The total gradient norm before clipping when clipping, else None.
    """
    scaler.scale(loss).backward()
    grad_norm = None
    if clip_grad_norm is not None:
        if parameters is None:
            raise ValueError("optimizer_step: clip_grad_norm needs parameters")
        scaler.unscale_(optimizer)
        grad_norm = torch.nn.utils.clip_grad_norm_(parameters, clip_grad_norm)
    scaler.step(optimizer)
    scaler.update()
    if scheduler is not None:
        scheduler.step()
    optimizer.zero_grad(set_to_none=True)
    return grad_norm

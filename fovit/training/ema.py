"""Exponential moving average of a model's weights, with a swap-in context for evaluation."""

from __future__ import annotations

import contextlib
from collections.abc import Iterator, Mapping
from typing import Any

import torch
from torch import nn

from fovit.training.distributed import unwrap_model

__all__ = ["EMA"]


class EMA:
    """Exponential moving average of a model's floating-point parameters and buffers.

    ``update(model)`` after each optimizer step: shadow = decay * shadow + (1 - decay) * weights;
    integer buffers (e.g. BatchNorm's counters) are copied. ``with ema.swapped_in(model):
    evaluate(model)`` runs with the averaged weights and puts the trained ones back afterwards;
    ``copy_to`` makes the swap permanent.

    Args:
        model: the model to follow (a DDP wrapper is unwrapped).
        decay: in [0, 1); 0.99 .. 0.9999 are usual.
    """

    def __init__(self, model: nn.Module, decay: float = 0.999) -> None:
        if not 0.0 <= decay < 1.0:
            raise ValueError(f"EMA decay must be in [0, 1), got {decay}")
        self.decay = float(decay)
        self.num_updates = 0
        self.shadow = {
            name: value.detach().clone() for name, value in unwrap_model(model).state_dict().items()
        }

    @torch.no_grad()
    def update(self, model: nn.Module) -> None:
        """Move the average towards ``model``'s current weights."""
        self.num_updates += 1
        for name, value in unwrap_model(model).state_dict().items():
            shadow = self.shadow[name]
            if shadow.is_floating_point():
                shadow.lerp_(value.detach().to(shadow.dtype), 1.0 - self.decay)
            else:
                shadow.copy_(value)

    @torch.no_grad()
    def copy_to(self, model: nn.Module) -> None:
        """Overwrite ``model``'s weights with the average."""
        unwrap_model(model).load_state_dict(self.shadow)

    @contextlib.contextmanager
    def swapped_in(self, model: nn.Module) -> Iterator[nn.Module]:
        """Temporarily run ``model`` with the averaged weights."""
        target = unwrap_model(model)
        backup = {name: value.detach().clone() for name, value in target.state_dict().items()}
        target.load_state_dict(self.shadow)
        try:
            yield model
        finally:
            target.load_state_dict(backup)

    def state_dict(self) -> dict[str, Any]:
        """Decay, update count and the averaged tensors."""
        return {"decay": self.decay, "num_updates": self.num_updates, "shadow": dict(self.shadow)}

    def load_state_dict(self, state: Mapping[str, Any]) -> None:
        """Restore from :meth:`state_dict` (copied into the shadow, keeping its devices)."""
        unknown = set(state["shadow"]) ^ set(self.shadow)
        if unknown:
            raise ValueError(
                f"EMA state does not match the model: differing keys {sorted(unknown)}"
            )
        self.decay = float(state["decay"])
        self.num_updates = int(state["num_updates"])
        for name, value in state["shadow"].items():
            self.shadow[name].copy_(value)

"""Exponential moving average of a model's weights, with a swap-in context for evaluation."""

from __future__ import annotations

import contextlib
from collections.abc import Iterator, Mapping
from typing import Any

import torch
from torch import nn

from fovit.training.distributed import unwrap_model

__all__ = ["EMA"]


def _state_slots(model: nn.Module) -> dict[str, tuple[nn.Module, str, bool]]:
    """``{state_dict key: (owning module, attribute name, is_parameter)}`` in state_dict order.

    Reading the live tensors through these slots costs a few hundred attribute lookups, where
    ``model.state_dict()`` runs every module's hooks and builds a new dict on each call; looking
    them up again each time (rather than keeping the tensors) follows ``model.to(...)``, which
    replaces buffers.
    """
    slots: dict[str, tuple[nn.Module, str, bool]] = {}
    for prefix, module in model.named_modules(remove_duplicate=True):
        dot = f"{prefix}." if prefix else ""
        for name, param in module._parameters.items():
            if param is not None:
                slots.setdefault(dot + name, (module, name, True))
        for name, buffer in module._buffers.items():
            if buffer is not None and name not in module._non_persistent_buffers_set:
                slots.setdefault(dot + name, (module, name, False))
    return slots


class EMA:
    """Exponential moving average of a model's floating-point parameters and buffers.

    ``update(model)`` after each optimizer step: shadow = decay * shadow + (1 - decay) * weights,
    as one fused ``torch._foreach_lerp_`` over every floating-point tensor; integer buffers (e.g.
    BatchNorm's counters) are copied. Parameters that do not require grad (a frozen sub-model)
    are not averaged: their shadow is the live tensor itself, which is what averaging a constant
    gives, without the work. ``with ema.swapped_in(model): evaluate(model)`` runs with the
    averaged weights and puts the trained ones back afterwards; ``copy_to`` makes the swap
    permanent.

    Args:
        model: the model to follow (a DDP wrapper is unwrapped).
        decay: in [0, 1); 0.99 .. 0.9999 are usual.
    """

    def __init__(self, model: nn.Module, decay: float = 0.999) -> None:
        if not 0.0 <= decay < 1.0:
            raise ValueError(f"EMA decay must be in [0, 1), got {decay}")
        self.decay = float(decay)
        self.num_updates = 0
        target = unwrap_model(model)
        state = target.state_dict()
        slots = _state_slots(target)
        if list(slots) != list(state):  # a module with its own _save_to_state_dict
            raise ValueError(
                "EMA: the model's state_dict keys are not its parameters and persistent buffers "
                f"(extra: {sorted(set(state) - set(slots))[:5]}, missing: "
                f"{sorted(set(slots) - set(state))[:5]})"
            )
        self._averaged: list[tuple[str, tuple[nn.Module, str, bool]]] = []
        self._copied: list[tuple[str, tuple[nn.Module, str, bool]]] = []
        self._frozen: list[tuple[str, tuple[nn.Module, str, bool]]] = []
        self.shadow: dict[str, torch.Tensor] = {}
        for name, slot in slots.items():
            value = state[name]
            module, attribute, is_param = slot
            if is_param and not getattr(module, attribute).requires_grad:
                self._frozen.append((name, slot))
                self.shadow[name] = value  # the live tensor: a constant's average is itself
                continue
            self.shadow[name] = value.detach().clone()
            (self._averaged if value.is_floating_point() else self._copied).append((name, slot))

    @staticmethod
    def _live(slot: tuple[nn.Module, str, bool]) -> torch.Tensor:
        module, attribute, _ = slot
        return getattr(module, attribute).detach()

    @torch.no_grad()
    def update(self, model: nn.Module) -> None:
        """Move the average towards ``model``'s current weights (the model it was built on)."""
        self.num_updates += 1
        if self._averaged:
            shadows = [self.shadow[name] for name, _ in self._averaged]
            live = [self._live(slot).to(shadow.dtype) for (_, slot), shadow in
                    zip(self._averaged, shadows, strict=True)]  # fmt: skip
            torch._foreach_lerp_(shadows, live, 1.0 - self.decay)
        for name, slot in self._copied:
            self.shadow[name].copy_(self._live(slot))
        for name, slot in self._frozen:  # follow a frozen part that was moved or replaced
            self.shadow[name] = self._live(slot)

    @torch.no_grad()
    def copy_to(self, model: nn.Module) -> None:
        """Overwrite ``model``'s weights with the average."""
        unwrap_model(model).load_state_dict(self.shadow)

    @contextlib.contextmanager
    def swapped_in(self, model: nn.Module) -> Iterator[nn.Module]:
        """Temporarily run ``model`` with the averaged weights."""
        target = unwrap_model(model)
        frozen = {name for name, _ in self._frozen}
        backup = {
            name: value.detach().clone()
            for name, value in target.state_dict().items()
            if name not in frozen  # the shadow of a frozen tensor is the tensor itself
        }
        target.load_state_dict(self.shadow)
        try:
            yield model
        finally:
            target.load_state_dict(backup, strict=False)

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
        frozen = {name for name, _ in self._frozen}
        for name, value in state["shadow"].items():
            if name not in frozen:  # a frozen tensor's average is the model's own (restored there)
                self.shadow[name].copy_(value)

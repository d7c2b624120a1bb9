"""Optimizers with torch's fused kernels wherever the device has them, and their parameter groups
(weight decay or none, named parts at their own learning rate) built in one place."""

from __future__ import annotations

import functools
from collections.abc import Iterable, Mapping
from typing import Any

import torch
from torch import nn

__all__ = ["make_optimizer", "fused_supported", "no_weight_decay_names", "param_groups"]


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


def no_weight_decay_names(model: nn.Module) -> set[str]:
    """The parameters ``model`` exempts from weight decay by name: what the ``no_weight_decay()``
    method of the model and of each of its modules returns (names relative to that module, as
    timm's models declare them: positional embeddings, registers, mask tokens), as names of
    ``model.named_parameters()``."""
    names: set[str] = set()
    for prefix, module in model.named_modules():
        declared = getattr(module, "no_weight_decay", None)
        if callable(declared):
            dot = f"{prefix}." if prefix else ""
            names.update(dot + name for name in declared())
    return names


def param_groups(
    model: nn.Module,
    weight_decay: float,
    *,
    parts: Mapping[str, Mapping[str, Any]] | None = None,
    rest: str = "",
    exempt: bool = True,
) -> list[dict[str, Any]]:
    """Optimizer parameter groups of ``model``'s trainable parameters, each part split into a group
    with ``weight_decay`` and one without.

    Exempt from weight decay (with ``exempt``): 1-D parameters (biases, norm gains) and the names
    :func:`no_weight_decay_names` finds (what the models declare). A part whose parameters all
    decay alike (``exempt`` False, ``weight_decay`` 0, or nothing to exempt) is one group; empty
    groups are left out. Parameters keep ``model.named_parameters()``'s order within a group.

    Args:
        model: the model (frozen parameters are left out).
        weight_decay: of the decaying groups.
        parts: ``{submodule name: group options}``, e.g. ``{"vit": {"lr": 1e-5}}``: the
            parameters under ``model.vit`` form groups of their own with those options, before
            the rest and in the order given.
        rest: the name of the part of every other parameter ("": its groups have no name).
        exempt: apply the exemptions above (False: every parameter decays).

    Returns:
        ``[{"params", "weight_decay", "name", **options}, ...]``: per part, its decaying group
        (named after the part), then its group without weight decay (``"<part>.no_decay"``);
        the groups of the unnamed part have no ``name``.
    """
    parts = dict(parts or {})
    exempted = no_weight_decay_names(model) if exempt else set()
    members: dict[str, list[tuple[str, nn.Parameter]]] = {name: [] for name in [*parts, rest]}
    for name, param in model.named_parameters():
        if param.requires_grad:
            part = next((p for p in parts if name == p or name.startswith(p + ".")), rest)
            members[part].append((name, param))
    groups = []
    for part, named in members.items():
        options = dict(parts.get(part, {}))
        label = {"name": part} if part else {}
        skip = [p for n, p in named if exempt and weight_decay and (p.ndim <= 1 or n in exempted)]
        skipped = {id(p) for p in skip}
        decay = [p for _, p in named if id(p) not in skipped]
        if decay:
            groups.append({"params": decay, "weight_decay": weight_decay, **label, **options})
        if skip:
            label = {"name": f"{part}.no_decay"} if part else {}
            groups.append({"params": skip, "weight_decay": 0.0, **label, **options})
    return groups

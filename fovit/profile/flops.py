"""FLOP counting: :class:`torch.utils.flop_counter.FlopCounterMode` plus the formulas it lacks.

Conventions: one fused multiply-add is 1 MAC and 2 flops; matmuls, convolutions and both matmuls of
scaled-dot-product attention are counted, LayerNorm at 5 MACs per element (4 without affine), as
fvcore does; softmax, GELU and adds are not.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import torch

__all__ = ["EXTRA_FLOP_FORMULAS", "PAPER_TABLE2_GMACS", "FlopCount", "count_flops"]

aten = torch.ops.aten

PAPER_TABLE2_GMACS: dict[str, float] = {"fine": 1905.4, "coarse": 126.9, "foveated": 115.6}
"""Paper Table II: ViT-B forward, 1 register, batch 64, in GMACs (printed there as "GFLOPs")."""


def _sdpa_forward_flops(
    query_shape, key_shape, value_shape, *args, out_shape=None, **kwargs
) -> int:
    """Both matmuls of attention: 2 * (2*B*H*L*S*E) flops (q @ k^T and p @ v)."""
    return torch.utils.flop_counter.sdpa_flop_count(query_shape, key_shape, value_shape)


def _sdpa_backward_flops(
    grad_out_shape, query_shape, key_shape, value_shape, *args, out_shape=None, **kwargs
) -> int:
    """The four matmuls of attention's backward (grads of q, k, v and the scores)."""
    return torch.utils.flop_counter.sdpa_backward_flop_count(
        grad_out_shape, query_shape, key_shape, value_shape
    )


def _layer_norm_flops(
    input_shape, normalized_shape, weight_shape, *args, out_shape=None, **kw
) -> int:
    """fvcore's LayerNorm convention: 5 MACs per element with affine, 4 without (x2: in flops)."""
    per_element = 5 if weight_shape is not None else 4
    return 2 * per_element * math.prod(input_shape)


EXTRA_FLOP_FORMULAS: dict[Any, Callable[..., int]] = {
    # torch 2.13 has no formula for the CPU flash-attention kernel: it would count SDPA on CPU as 0.
    aten._scaled_dot_product_flash_attention_for_cpu: _sdpa_forward_flops,
    aten._scaled_dot_product_flash_attention_for_cpu_backward: _sdpa_backward_flops,
    aten.native_layer_norm: _layer_norm_flops,
}
"""Formulas (in flops = 2 x MACs, on shapes) added to FlopCounterMode's registry."""


@dataclass(frozen=True)
class FlopCount:
    """FLOPs of one call, in the counter's unit (one multiply-add = 2 flops).

    Attributes:
        flops: total flops.
        by_op: flops per aten op name, e.g. ``{"addmm": ..., "native_layer_norm": ...}``.
    """

    flops: int
    by_op: dict[str, int]

    @property
    def macs(self) -> float:
        """Multiply-accumulates (fvcore's "flops"): flops / 2."""
        return self.flops / 2


def count_flops(fn: Callable[..., Any], *args: Any, **kwargs: Any) -> FlopCount:
    """Count the flops of ``fn(*args, **kwargs)``: FlopCounterMode + :data:`EXTRA_FLOP_FORMULAS`.

    Runs ``fn`` once; pass meta tensors (``device="meta"``) to count without computing anything.

    Returns:
        The :class:`FlopCount`.
    """
    from torch.utils.flop_counter import FlopCounterMode

    counter = FlopCounterMode(display=False, custom_mapping=EXTRA_FLOP_FORMULAS)
    with counter:
        fn(*args, **kwargs)
    by_op = {
        str(op).split(".")[-1]: int(n)
        for op, n in counter.get_flop_counts().get("Global", {}).items()
    }
    return FlopCount(flops=int(counter.get_total_flops()), by_op=by_op)

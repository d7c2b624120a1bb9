"""Memory of a workload: bytes of the tensors it keeps, and the peak of the tensors one call creates
(the CPU has no ``max_memory_allocated``), plus which attention kernel ran.
"""

from __future__ import annotations

import weakref
from collections.abc import Iterable
from typing import Any

import torch
from torch.utils._python_dispatch import TorchDispatchMode

__all__ = ["MIB", "TensorMemoryTracker", "sdpa_backend", "tensor_bytes"]

MIB = 2**20


def _storage_key(tensor: torch.Tensor, meta: bool = False) -> tuple[str, int] | None:
    """(device, storage address), or None for tensors without real storage (empty, sparse, and meta
    unless ``meta``: a meta storage is keyed by its storage object, all sit at address 0)."""
    if tensor.layout != torch.strided or (tensor.device.type == "meta" and not meta):
        return None
    storage = tensor.untyped_storage()
    if storage.nbytes() == 0:
        return None
    if tensor.device.type == "meta":
        return "meta", storage._cdata
    return str(tensor.device), storage.data_ptr()


def tensor_bytes(objects: Iterable[Any]) -> int:
    """Bytes of the distinct storages held by ``objects``.

    Args:
        objects: tensors, modules (parameters, their gradients and buffers), optimizers (their
            state), and lists, tuples or dicts of these.
    """
    seen: dict[tuple[str, int], int] = {}
    for tensor in _tensors_in(objects):
        key = _storage_key(tensor)
        if key is not None:
            seen[key] = tensor.untyped_storage().nbytes()
    return sum(seen.values())


def _tensors_in(objects: Iterable[Any]) -> Iterable[torch.Tensor]:
    for obj in objects:
        if isinstance(obj, torch.Tensor):
            yield obj
        elif isinstance(obj, torch.nn.Module):
            yield from obj.buffers()
            for parameter in obj.parameters():
                yield parameter
                if parameter.grad is not None:
                    yield parameter.grad
        elif isinstance(obj, torch.optim.Optimizer):
            for state in obj.state.values():
                yield from _tensors_in(state.values())
        elif isinstance(obj, dict):
            yield from _tensors_in(obj.values())
        elif isinstance(obj, (list, tuple)):
            yield from _tensors_in(obj)


class TensorMemoryTracker(TorchDispatchMode):
    """Peak bytes of tensor storages created inside the context and still alive (the CPU's missing
    ``max_memory_allocated``).

    Every operator output whose storage is new is counted until the last tensor viewing that storage
    is freed. Storages that existed before the context (parameters, inputs) are never counted. Also
    records the kernels that ran (``ops``, :attr:`attention_ops`). Allocations that kernels make
    internally and never hand out as tensors are not seen.

    Args:
        meta: also count ``meta`` tensors by the bytes they would take, so that the memory a
            computation needs (a backward, say) is measured without allocating any of it.
    """

    def __init__(self, meta: bool = False) -> None:
        super().__init__()
        self.meta = meta
        self.current = 0
        self.peak = 0
        self.ops: set[str] = set()
        self._views: dict[tuple[str, int], dict[int, weakref.ref]] = {}
        self._sizes: dict[tuple[str, int], int] = {}
        # storages seen as inputs before any op made them, by key; a weak reference to a tensor on
        # each, so that a freed one whose address is reused counts again (inputs re-add live ones)
        self._preexisting: dict[tuple[str, int], weakref.ref] = {}

    def __torch_dispatch__(self, func, types, args=(), kwargs=None):
        kwargs = kwargs or {}
        for tensor in _flat_tensors((args, kwargs)):
            key = _storage_key(tensor, self.meta)
            if key is not None and key not in self._sizes:
                self._preexisting[key] = weakref.ref(tensor)
        # composite ops (linear, layer_norm, SDPA under inference_mode): run their decomposition
        with self:  # the mode is popped inside __torch_dispatch__: re-enter it for the inner ops
            decomposed = func.decompose(*args, **kwargs)
        if decomposed is not NotImplemented:
            return decomposed
        self.ops.add(func.__name__.split(".")[0])
        out = func(*args, **kwargs)
        for tensor in _flat_tensors(out):
            self._track(tensor)
        return out

    def _track(self, tensor: torch.Tensor) -> None:
        key = _storage_key(tensor, self.meta)
        seen_before = self._preexisting.get(key) if key is not None else None
        if key is None or (seen_before is not None and seen_before() is not None):
            return
        if key not in self._sizes:
            self._sizes[key] = tensor.untyped_storage().nbytes()
            self._views[key] = {}
            self.current += self._sizes[key]
            self.peak = max(self.peak, self.current)

        def release(ref: weakref.ref, key: tuple[str, int] = key) -> None:
            views = self._views.get(key)
            if views is None:
                return
            views.pop(id(ref), None)
            if not views:
                self.current -= self._sizes.pop(key)
                del self._views[key]

        ref = weakref.ref(tensor, release)
        self._views[key][id(ref)] = ref  # keyed by id: weakrefs to tensors compare by tensor value

    @property
    def attention_ops(self) -> set[str]:
        """Attention kernels seen, e.g. ``{"_scaled_dot_product_flash_attention_for_cpu"}``."""
        return {op for op in self.ops if "attention" in op}


def _flat_tensors(tree: Any) -> list[torch.Tensor]:
    return [
        leaf for leaf in torch.utils._pytree.tree_leaves(tree) if isinstance(leaf, torch.Tensor)
    ]


_SDPA_BACKENDS = {
    "_scaled_dot_product_flash_attention_for_cpu": "flash (CPU)",
    "_scaled_dot_product_flash_attention": "flash",
    "_scaled_dot_product_efficient_attention": "memory-efficient",
    "_scaled_dot_product_cudnn_attention": "cuDNN",
    "_scaled_dot_product_fused_attention_overrideable": "fused (overrideable)",
}


def sdpa_backend(ops: set[str]) -> str:
    """The attention kernel(s) among the aten ops that ran, e.g. "flash (CPU)", "math", "none"."""
    names = sorted({_SDPA_BACKENDS[op] for op in ops if op in _SDPA_BACKENDS})
    if names:
        return "+".join(names)
    if "_safe_softmax" in ops or "_softmax" in ops:
        return "math"
    return "none"

"""What each token pattern costs: tokens, parameters, GMACs, latency, throughput, peak memory.

``python -m fovit.profile`` prints the paper's Table II (ViT forward per pattern) measured on this
machine; ``fovit.profile.profile_vit(...)`` returns the same figures as :class:`ProfileRecord`
objects.

Conventions (also printed in every table's header):

* **GMACs** count one fused multiply-add as 1 (fvcore's convention; what the paper prints as
  "GFLOPs"). **GFLOPs** = 2 x GMACs. Matmuls, convolutions and both matmuls of scaled-dot-product
  attention are counted; LayerNorm at 5 per element (4 without affine), as fvcore does; softmax,
  GELU, adds, the positional-embedding add and the register concatenation are not counted.
* FLOPs are counted by :class:`torch.utils.flop_counter.FlopCounterMode` on ``meta`` tensors, so
  counting ViT-B on 324 tokens at batch 64 takes seconds, with the formulas it lacks registered here
  (:data:`EXTRA_FLOP_FORMULAS`).
* Latency: ``warmup`` untimed calls per pattern, then ``iters`` timed calls. On CPU each call is
  timed by ``time.perf_counter`` (the clock of :class:`torch.utils.benchmark.Timer`, whose
  ``timeit`` would add two warm-up calls to every sample) with torch's thread count fixed; on CUDA
  by CUDA events around the call followed by a synchronisation. The patterns are timed round-robin
  (one call of each in turn), so that load from other processes lands on every pattern alike and the
  ratios stay fair. Median and inter-quartile range over the ``iters`` calls come from
  :class:`torch.utils.benchmark.Measurement`. Forward-only workloads run under
  ``torch.inference_mode``.
* Peak memory: the workload's resident tensors (parameters, buffers, inputs, optimizer state) plus
  the highest amount one call allocates on top. On CUDA the latter is
  ``torch.cuda.max_memory_allocated`` after ``reset_peak_memory_stats`` (minus what was allocated
  before); on CPU, which has no allocator statistics, every tensor storage an operator creates is
  tracked until it is freed (:class:`TensorMemoryTracker`), so scratch space that kernels allocate
  internally is not seen.

Workloads (``--what``): ``vit`` (the encoder on pre-cut tokens, Table II), ``foveate`` (the
tokenizer), ``train`` (forward, backward and AdamW step of the encoder), and ``policy`` (whole
policies, Table I), which ``fovit_robot`` provides: importing :data:`POLICY_MODULE` registers it
with :func:`register_workload`.
"""

from __future__ import annotations

import argparse
import csv
import dataclasses
import gc
import importlib
import io
import json
import math
import os
import sys
import time
import warnings
import weakref
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field
from typing import Any

import torch
from torch.utils._python_dispatch import TorchDispatchMode
from torch.utils.benchmark import Measurement

__all__ = [
    "EXTRA_FLOP_FORMULAS",
    "PAPER_TABLE2_GMACS",
    "POLICY_MODULE",
    "FlopCount",
    "ProfileRecord",
    "TensorMemoryTracker",
    "Workload",
    "WorkloadSpec",
    "WorkloadUnavailableError",
    "count_flops",
    "format_records",
    "list_workloads",
    "main",
    "profile",
    "profile_vit",
    "register_workload",
]

aten = torch.ops.aten

PAPER_TABLE2_GMACS: dict[str, float] = {"fine": 1905.4, "coarse": 126.9, "foveated": 115.6}
"""Paper Table II: ViT-B forward, 1 register, batch 64, in GMACs (printed there as "GFLOPs")."""

POLICY_MODULE = "fovit_robot.policy"
"""Imported by ``--what policy``; it must call ``register_workload("policy", builder, ...)``."""

DEFAULT_PATTERNS = ("foveated", "fine", "coarse")
DTYPES = {"float32": torch.float32, "bfloat16": torch.bfloat16, "float16": torch.float16}
MIB = 2**20


# --------------------------------------------------------------------------------------------------
# FLOP counting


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


# --------------------------------------------------------------------------------------------------
# Memory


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
    records the kernels that ran (:attr:`ops`, :attr:`attention_ops`). Allocations that kernels make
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


def _sdpa_backend(ops: set[str]) -> str:
    names = sorted({_SDPA_BACKENDS[op] for op in ops if op in _SDPA_BACKENDS})
    if names:
        return "+".join(names)
    if "_safe_softmax" in ops or "_softmax" in ops:
        return "math"
    return "none"


# --------------------------------------------------------------------------------------------------
# Workloads


class WorkloadUnavailableError(RuntimeError):
    """A workload was asked for whose provider (e.g. fovit_robot's policies) is not importable."""


@dataclass(frozen=True)
class WorkloadSpec:
    """What a workload builder is asked to build.

    Attributes:
        item: the pattern (a name, or a Pattern, e.g. loaded from a JSON file), or for workloads
            that take other variants (e.g. policies: "fov-act") the variant name as given.
        label: the row's name in the table.
        model: ViT size, "vit_tiny" | "vit_small" | "vit_base".
        batch: images per call.
        device: where to build; ``meta`` when only FLOPs are counted.
        dtype: parameter and input dtype.
        num_registers: register tokens of the ViT.
        final_norm: whether the ViT ends with a LayerNorm (the paper's policy encoder has none).
        image_size: (H, W) of the input images, or None for each pattern's canvas.
        seed: seed for weights and inputs.
    """

    item: Any
    label: str
    model: str = "vit_base"
    batch: int = 64
    device: torch.device = torch.device("cpu")
    dtype: torch.dtype = torch.float32
    num_registers: int = 1
    final_norm: bool = False
    image_size: tuple[int, int] | None = None
    seed: int = 0

    @property
    def pattern(self):
        """The item as a :class:`fovit.Pattern`."""
        import fovit

        return self.item if isinstance(self.item, fovit.Pattern) else fovit.get_pattern(self.item)


@dataclass
class Workload:
    """One thing to profile, built by a workload builder for one :class:`WorkloadSpec`.

    Attributes:
        step: one call of the work (a forward, a tokenization, a training step) on ``spec.device``.
        tokens: tokens per image (registers excluded).
        params: trainable parameters.
        images: images processed per call (for images/s).
        inference: run ``step`` under ``torch.inference_mode`` (False for training).
        resident: what the step keeps alive between calls (modules, optimizers, input tensors),
            counted in its peak memory.
    """

    step: Callable[[], Any]
    tokens: int
    params: int
    images: int
    inference: bool = True
    resident: list[Any] = field(default_factory=list)


WorkloadBuilder = Callable[[WorkloadSpec], Workload]


@dataclass(frozen=True)
class _WorkloadEntry:
    builder: WorkloadBuilder
    description: str
    default_items: tuple[str, ...]


_WORKLOADS: dict[str, _WorkloadEntry] = {}
_PROVIDERS: dict[str, str] = {"policy": POLICY_MODULE}


def register_workload(
    name: str,
    builder: WorkloadBuilder,
    *,
    description: str = "",
    default_items: Sequence[str] = DEFAULT_PATTERNS,
    overwrite: bool = False,
) -> None:
    """Make ``builder`` profilable as ``--what NAME`` / ``profile(NAME, ...)``.

    ``fovit_robot``'s policy module registers ``"policy"`` this way at import, e.g.::

        def build_policy(spec: WorkloadSpec) -> Workload:
            policy = make_policy(spec.item).to(spec.device, spec.dtype)  # spec.item: "fov-act"
            batch = fake_batch(spec.batch, spec.device)
            return Workload(step=lambda: policy.select_action(batch), tokens=..., params=...,
                            images=spec.batch, resident=[policy, batch])

        register_workload("policy", build_policy, default_items=("fine", "coarse", "fov-act"))

    The builder is called once with ``spec.device = meta`` to count FLOPs (if that raises, FLOPs are
    counted on the real device instead) and once on the real device to time.

    Args:
        name: the workload's name.
        builder: ``builder(spec) -> Workload``.
        description: one line for ``--help``.
        default_items: the rows profiled when no patterns are given.
        overwrite: replace an existing registration instead of raising ValueError.
    """
    if not isinstance(name, str) or not name:
        raise ValueError(f"register_workload: name must be a non-empty string, got {name!r}")
    if not callable(builder):
        raise TypeError(
            f"register_workload: builder must be callable, got {type(builder).__name__}"
        )
    if name in _WORKLOADS and not overwrite:
        raise ValueError(f"register_workload: {name!r} is already registered (pass overwrite=True)")
    _WORKLOADS[name] = _WorkloadEntry(builder, description, tuple(default_items))


def list_workloads() -> list[str]:
    """Names accepted by ``--what``: the registered workloads and those a provider module adds."""
    return sorted(set(_WORKLOADS) | set(_PROVIDERS))


def _workload(name: str) -> _WorkloadEntry:
    if name not in _WORKLOADS and name in _PROVIDERS:
        module = _PROVIDERS[name]
        try:
            importlib.import_module(module)
        except ImportError as error:
            raise WorkloadUnavailableError(
                f"--what {name} needs {module}, which could not be imported ({error}); "
                "install it with pip install 'fovit[robot]'"
            ) from error
        if name not in _WORKLOADS:
            raise WorkloadUnavailableError(
                f"--what {name}: {module} imported but registered no {name!r} workload "
                f"(it should call fovit.profile.register_workload({name!r}, builder))"
            )
    if name not in _WORKLOADS:
        raise ValueError(f"unknown workload {name!r}; expected one of {list_workloads()}")
    return _WORKLOADS[name]


def _num_params(module: torch.nn.Module) -> int:
    return sum(p.numel() for p in module.parameters() if p.requires_grad)


def _make_vit(spec: WorkloadSpec, **options: Any) -> torch.nn.Module:
    import fovit

    kwargs = dict(
        pattern=spec.pattern,
        num_registers=spec.num_registers,
        final_norm=spec.final_norm,
        **options,
    )
    torch.manual_seed(spec.seed)
    if spec.device.type == "meta":
        try:  # no weight init; a ViT whose constructor needs real tensors is built on CPU below
            with torch.device("meta"):
                return fovit.create_vit(spec.model, **kwargs)
        except (RuntimeError, NotImplementedError, TypeError):
            pass
    return fovit.create_vit(spec.model, **kwargs).to(device=spec.device, dtype=spec.dtype)


def _token_inputs(spec: WorkloadSpec) -> tuple[torch.Tensor, torch.Tensor]:
    """Pre-cut tokens as the Foveator returns them, all valid: (B, N, 3, p, p), (B, N) bool."""
    pattern = spec.pattern
    shape = (spec.batch, pattern.num_tokens, 3, pattern.token_size, pattern.token_size)
    generator = torch.Generator().manual_seed(spec.seed)
    if spec.device.type == "meta":
        patches = torch.empty(shape, device="meta", dtype=spec.dtype)
    else:
        patches = torch.randn(shape, generator=generator).to(spec.device, spec.dtype)
    key_valid = torch.ones(spec.batch, pattern.num_tokens, dtype=torch.bool, device=spec.device)
    return patches, key_valid


def _build_vit_forward(spec: WorkloadSpec) -> Workload:
    """Table II: patch embedding + blocks on pre-cut tokens, with the key-padding mask the policy
    encoder passes (here every token valid, as for a centred gaze)."""
    vit = _make_vit(spec).eval()
    patches, key_valid = _token_inputs(spec)

    def step() -> torch.Tensor:
        features, _ = vit.encode(vit.embed_tokens(patches), key_valid)
        return features

    return Workload(
        step=step,
        tokens=spec.pattern.num_tokens,
        params=_num_params(vit),
        images=spec.batch,
        resident=[vit, patches, key_valid],
    )


def _build_vit_train(spec: WorkloadSpec) -> Workload:
    """One training step of the encoder: forward, mean-square loss, backward, AdamW step."""
    vit = _make_vit(spec).train()
    patches, key_valid = _token_inputs(spec)
    counting = spec.device.type == "meta"
    optimizer = None if counting else torch.optim.AdamW(vit.parameters(), lr=1e-4)

    def step() -> torch.Tensor:
        features, _ = vit.encode(vit.embed_tokens(patches), key_valid)
        loss = features.float().square().mean()
        loss.backward()
        if optimizer is not None:  # the optimizer's elementwise update is not counted as FLOPs
            optimizer.step()
        # set_to_none between steps: gradients count as memory of the step, not as resident memory
        vit.zero_grad(set_to_none=True)
        return loss.detach()

    return Workload(
        step=step,
        tokens=spec.pattern.num_tokens,
        params=_num_params(vit),
        images=spec.batch,
        inference=False,
        resident=[vit, optimizer, patches, key_valid],
    )


def _build_foveate(spec: WorkloadSpec) -> Workload:
    """The tokenizer: a batch of images and per-sample gaze in [-0.5, 0.5] -> Tokens."""
    import fovit

    pattern = spec.pattern
    foveator = fovit.Foveator(pattern).to(spec.device)
    height, width = spec.image_size or pattern.canvas
    generator = torch.Generator().manual_seed(spec.seed)
    images = torch.rand(spec.batch, 3, height, width, generator=generator)
    gaze = torch.empty(spec.batch, 2).uniform_(-0.5, 0.5, generator=generator)
    images, gaze = images.to(spec.device, spec.dtype), gaze.to(spec.device, spec.dtype)

    def step() -> Any:
        return foveator(images, gaze)

    return Workload(
        step=step,
        tokens=pattern.num_tokens,
        params=_num_params(foveator),
        images=spec.batch,
        resident=[foveator, images, gaze],
    )


register_workload("vit", _build_vit_forward, description="ViT encoder forward on pre-cut tokens")
register_workload("foveate", _build_foveate, description="Foveator: images + gaze -> tokens")
register_workload("train", _build_vit_train, description="ViT encoder forward+backward+AdamW step")


# --------------------------------------------------------------------------------------------------
# Measuring


@dataclass
class ProfileRecord:
    """One row of a profile table.

    Attributes:
        what: the workload ("vit", "foveate", "train", "policy", ...).
        pattern: the row's label.
        tokens: tokens per image (registers excluded).
        params_m: trainable parameters, millions.
        gmacs: multiply-accumulates per call (batch), billions.
        gflops: 2 x gmacs.
        latency_ms: median time per call, or None with ``flops_only``.
        latency_iqr_ms: inter-quartile range of the call times.
        images_per_s: batch / median latency.
        peak_mib: peak memory of one call (see the module docstring).
        gflop_per_s: achieved GFLOP/s = gflops / median latency.
        sdpa_backend: attention kernel that ran ("flash (CPU)", "memory-efficient", "math", ...).
        flops_by_op: flops per aten op.
    """

    what: str
    pattern: str
    tokens: int
    params_m: float
    gmacs: float
    gflops: float
    latency_ms: float | None = None
    latency_iqr_ms: float | None = None
    images_per_s: float | None = None
    peak_mib: float | None = None
    gflop_per_s: float | None = None
    sdpa_backend: str | None = None
    flops_by_op: dict[str, int] = field(default_factory=dict)

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)


RELATIVE_FIELDS = (
    "tokens",
    "params_m",
    "gmacs",
    "gflops",
    "latency_ms",
    "images_per_s",
    "peak_mib",
    "gflop_per_s",
)


def relative_to_first(records: Sequence[ProfileRecord]) -> list[dict[str, float | None]]:
    """Each record's :data:`RELATIVE_FIELDS` over the first record's (None where undefined)."""
    if not records:
        return []
    first = records[0]
    out = []
    for record in records:
        ratios: dict[str, float | None] = {}
        for name in RELATIVE_FIELDS:
            value, base = getattr(record, name), getattr(first, name)
            ratios[name] = value / base if value is not None and base else None
        out.append(ratios)
    return out


def _parse_device(device: str | torch.device | None) -> torch.device:
    if device is None:
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    try:
        parsed = torch.device(device)
    except (RuntimeError, TypeError) as error:
        raise ValueError(
            f"unknown device {device!r}; expected 'cpu', 'cuda' or 'cuda:N'"
        ) from error
    if parsed.type == "cuda":
        if not torch.cuda.is_available():
            raise ValueError(
                f"device {device!r} requested but CUDA is not available on this machine"
            )
        if parsed.index is not None and parsed.index >= torch.cuda.device_count():
            raise ValueError(
                f"device {device!r} requested but only {torch.cuda.device_count()} CUDA "
                "device(s) exist"
            )
    elif parsed.type not in ("cpu", "mps"):
        raise ValueError(f"unsupported device {device!r}; expected 'cpu', 'cuda' or 'cuda:N'")
    return parsed


def _parse_dtype(dtype: str | torch.dtype) -> torch.dtype:
    if isinstance(dtype, torch.dtype) and dtype in DTYPES.values():
        return dtype
    if isinstance(dtype, str) and dtype in DTYPES:
        return DTYPES[dtype]
    raise ValueError(f"unsupported dtype {dtype!r}; expected one of {list(DTYPES)}")


def _positive_int(value: Any, what: str, minimum: int = 1) -> int:
    if isinstance(value, bool) or not isinstance(value, int) or value < minimum:
        raise ValueError(f"{what} must be an integer >= {minimum}, got {value!r}")
    return value


def _resolve_item(item: Any) -> tuple[str, Any]:
    """A pattern name, a Pattern, or a ``Pattern.to_dict()`` JSON path -> (label, item)."""
    import fovit

    if isinstance(item, fovit.Pattern):
        return item.name or f"custom{item.num_tokens}", item
    if not isinstance(item, str):
        raise TypeError(
            f"pattern must be a name, a Pattern or a JSON path, got {type(item).__name__}"
        )
    if item.endswith(".json") or os.path.sep in item:
        if not os.path.isfile(item):
            raise ValueError(f"pattern file {item!r} does not exist")
        try:
            with open(item, encoding="utf-8") as stream:
                pattern = fovit.Pattern.from_dict(json.load(stream))
        except (json.JSONDecodeError, KeyError, TypeError) as error:
            raise ValueError(
                f"pattern file {item!r} is not a Pattern.to_dict() JSON: {error}"
            ) from error
        stem = os.path.splitext(os.path.basename(item))[0]
        return pattern.name or stem, pattern
    return item, item


def _check_patterns(items: Sequence[tuple[str, Any]]) -> None:
    import fovit

    known = fovit.list_patterns()
    for _, item in items:
        if isinstance(item, str) and item not in known:
            raise ValueError(
                f"unknown pattern {item!r}; expected one of {known} "
                "or a Pattern.to_dict() JSON file"
            )


CLOCKS = {"wall": time.perf_counter, "cpu": time.process_time}
"""CPU clocks: wall time (what a user waits), or this process's CPU time (``--clock cpu``: on a
machine shared with other jobs and with ``--threads 1``, the core-seconds the work itself takes;
with more threads it also counts the threads' spin-waiting)."""


def _time_round_robin(
    steps: Sequence[Callable[[], Any]],
    device: torch.device,
    iters: int,
    progress: Callable[..., None],
    clock: str = "wall",
) -> list[Measurement]:
    """Time ``iters`` calls of every step, one call of each in turn.

    Each call is timed alone (CUDA events and a synchronisation on CUDA, ``time.perf_counter`` like
    ``torch.utils.benchmark.Timer`` or ``time.process_time`` elsewhere), with torch's thread count
    fixed, so that medians and IQRs come from ``iters`` samples; ``Timer.timeit`` would add two
    warm-up calls to every sample.
    """
    now = CLOCKS[clock]
    from torch.utils.benchmark.utils.common import TaskSpec, set_torch_threads

    times: list[list[float]] = [[] for _ in steps]
    with set_torch_threads(torch.get_num_threads()):
        for i in range(iters):
            for step, samples in zip(steps, times, strict=True):
                progress(f"timing {i + 1}/{iters}")
                if device.type == "cuda":
                    start = torch.cuda.Event(enable_timing=True)
                    end = torch.cuda.Event(enable_timing=True)
                    start.record()
                    step()
                    end.record()
                    torch.cuda.synchronize(device)
                    samples.append(start.elapsed_time(end) / 1e3)
                else:
                    start_s = now()
                    step()
                    samples.append(now() - start_s)
                progress(f"timing {i + 1}/{iters}", 1)
    task = TaskSpec(stmt="step()", setup="pass", num_threads=torch.get_num_threads())
    return [Measurement(number_per_run=1, raw_times=samples, task_spec=task) for samples in times]


def _measure_peak(
    workload: Workload, step: Callable[[], Any], device: torch.device
) -> tuple[int, str]:
    """(peak bytes of one call incl. resident tensors, SDPA backend that ran)."""
    resident = tensor_bytes(workload.resident)
    gc.collect()
    if device.type == "cuda":
        torch.cuda.synchronize(device)
        before = torch.cuda.memory_allocated(device)
        torch.cuda.reset_peak_memory_stats(device)
        step()
        torch.cuda.synchronize(device)
        extra = torch.cuda.max_memory_allocated(device) - before
        with TensorMemoryTracker() as probe:  # a second call, only to see which kernels run
            step()
        return resident + extra, _sdpa_backend(probe.ops)
    with TensorMemoryTracker() as tracker:
        step()
    return resident + tracker.peak, _sdpa_backend(tracker.ops)


def _busy_cpu_warning(device: torch.device, clock: str) -> str | None:
    """A warning when other processes keep the CPU busy and several OpenMP threads spin-wait.

    Each of the ~170 parallel regions of a ViT forward ends at a barrier where OpenMP threads spin
    by default; on a busy CPU the spinning thread takes the core from the one still working, which
    costs small workloads (foveated: short regions) far more than large ones (fine). ViT-S, batch
    64, 2 threads, 2-core machine at load 6-8: foveated reached 69-72% of fine's GFLOP/s in wall
    time, 100% with ``OMP_WAIT_POLICY=PASSIVE`` (read when OpenMP loads: set it before starting
    Python) or with one thread.
    """
    if device.type != "cpu" or clock != "wall" or torch.get_num_threads() < 2:
        return None
    if os.environ.get("OMP_WAIT_POLICY", "").upper() == "PASSIVE":
        return None
    if not hasattr(os, "getloadavg") or os.getloadavg()[0] <= (os.cpu_count() or 1):
        return None
    return (
        f"the CPU is busy (1-min load {os.getloadavg()[0]:.1f} on {os.cpu_count()} CPUs): "
        f"{torch.get_num_threads()} spin-waiting OpenMP threads penalise small workloads; "
        "for fair ratios run with OMP_WAIT_POLICY=PASSIVE, or --threads 1"
    )


def _in_mode(workload: Workload) -> Callable[[], Any]:
    if not workload.inference:
        return workload.step

    def step() -> Any:
        with torch.inference_mode():
            return workload.step()

    return step


def _count_workload(
    entry: _WorkloadEntry, spec: WorkloadSpec, progress: _Progress
) -> tuple[Workload, FlopCount]:
    """Build on meta and count there; if the workload cannot run on meta, count on the device."""
    meta_spec = dataclasses.replace(spec, device=torch.device("meta"))
    try:
        workload = entry.builder(meta_spec)
        return workload, count_flops(_in_mode(workload))
    except (NotImplementedError, RuntimeError) as error:
        progress.note(
            f"cannot count on meta tensors ({str(error).splitlines()[0][:80]}); "
            f"counting on {spec.device}"
        )
    workload = entry.builder(spec)
    return workload, count_flops(_in_mode(workload))


def profile(
    what: str = "vit",
    patterns: Sequence[Any] | None = None,
    *,
    model: str = "vit_base",
    batch: int = 64,
    device: str | torch.device | None = None,
    dtype: str | torch.dtype = torch.float32,
    iters: int = 100,
    warmup: int = 10,
    num_registers: int = 1,
    final_norm: bool = False,
    image_size: tuple[int, int] | None = None,
    flops_only: bool = False,
    clock: str = "wall",
    seed: int = 0,
    progress: bool | Callable[[str], None] = False,
) -> list[ProfileRecord]:
    """Profile one workload for several patterns.

    Args:
        what: a registered workload (:func:`list_workloads`): "vit", "foveate", "train", "policy".
        patterns: pattern names, Patterns, or JSON paths (``Pattern.to_dict()``), or the workload's
            own variant names; default: the workload's default rows (foveated, fine, coarse).
        model: "vit_tiny" | "vit_small" | "vit_base".
        batch: images per call.
        device: "cpu", "cuda", "cuda:N"; default CUDA if available.
        dtype: "float32" | "bfloat16" | "float16" or the torch dtype.
        iters: timed calls per pattern.
        warmup: untimed calls per pattern before timing.
        num_registers: register tokens.
        final_norm: end the ViT with a LayerNorm (the paper's encoder has none).
        image_size: (H, W) of the images for "foveate"; default each pattern's canvas.
        flops_only: count FLOPs only (no model on the device, no timing, no memory).
        clock: "wall" or "cpu" (process CPU time, see :data:`CLOCKS`); CUDA always uses events.
        seed: seed for weights and inputs.
        progress: print progress to stderr (True) or pass each message to a callable.

    Returns:
        One :class:`ProfileRecord` per pattern, in the given order.

    Raises:
        ValueError: unknown workload, pattern, device or dtype; batch, iters < 1; warmup < 0.
        WorkloadUnavailableError: the workload's provider (fovit_robot) is not importable.
    """
    entry = _workload(what)
    batch = _positive_int(batch, "batch")
    iters = _positive_int(iters, "iters")
    warmup = _positive_int(warmup, "warmup", minimum=0)
    num_registers = _positive_int(num_registers, "num_registers", minimum=0)
    device_ = _parse_device(device)
    dtype_ = _parse_dtype(dtype)
    if clock not in CLOCKS:
        raise ValueError(f"unknown clock {clock!r}; expected one of {list(CLOCKS)}")
    items = [_resolve_item(item) for item in (patterns or entry.default_items)]
    if not items:
        raise ValueError("patterns must name at least one pattern")
    if what in ("vit", "foveate", "train"):
        _check_patterns(items)
    specs = [
        WorkloadSpec(
            item=item,
            label=label,
            model=model,
            batch=batch,
            device=device_,
            dtype=dtype_,
            num_registers=num_registers,
            final_norm=final_norm,
            image_size=image_size,
            seed=seed,
        )
        for label, item in items
    ]
    calls = len(specs) * (1 if flops_only else 1 + max(warmup, 1) + iters)
    say = _Progress(progress, total=calls)
    try:
        return _profile_specs(entry, what, specs, flops_only, warmup, iters, clock, say)
    finally:
        say.close()


def _profile_specs(
    entry: _WorkloadEntry,
    what: str,
    specs: Sequence[WorkloadSpec],
    flops_only: bool,
    warmup: int,
    iters: int,
    clock: str,
    say: _Progress,
) -> list[ProfileRecord]:
    records = []
    for spec in specs:
        say(f"[{spec.label}] counting FLOPs")
        workload, flops = _count_workload(entry, spec, say)
        say(f"[{spec.label}] counted", advance=1)
        records.append(
            ProfileRecord(
                what=what,
                pattern=spec.label,
                tokens=workload.tokens,
                params_m=workload.params / 1e6,
                gmacs=flops.macs / 1e9,
                gflops=flops.flops / 1e9,
                flops_by_op=flops.by_op,
            )
        )
        del workload
    if flops_only:
        return records

    device = specs[0].device
    busy = _busy_cpu_warning(device, clock)
    if busy and not say.note(busy):
        warnings.warn(busy, stacklevel=3)
    workloads = []
    for spec, record in zip(specs, records, strict=True):
        say(f"[{spec.label}] building")
        workload = entry.builder(spec)
        step = _in_mode(workload)
        for i in range(warmup - 1):
            say(f"[{spec.label}] warm-up {i + 1}/{warmup}")
            step()
            say(f"[{spec.label}] warm-up {i + 1}/{warmup}", advance=1)
        # the last warm-up call (or one extra call without warm-up) measures memory
        say(f"[{spec.label}] warm-up + peak memory")
        peak, record.sdpa_backend = _measure_peak(workload, step, device)
        say(f"[{spec.label}] warm-up + peak memory", advance=1)
        record.peak_mib = peak / MIB
        workloads.append((workload, step))
    measurements = _time_round_robin([step for _, step in workloads], device, iters, say, clock)
    for record, (workload, _), measurement in zip(records, workloads, measurements, strict=True):
        median = measurement.median
        record.latency_ms = median * 1e3
        record.latency_iqr_ms = measurement.iqr * 1e3
        record.images_per_s = workload.images / median
        record.gflop_per_s = record.gflops / median
    return records


def profile_vit(
    patterns: Sequence[Any] = DEFAULT_PATTERNS,
    model: str = "vit_base",
    batch: int = 64,
    device: str | torch.device | None = None,
    dtype: str | torch.dtype = torch.float32,
    iters: int = 100,
    warmup: int = 10,
    **options: Any,
) -> list[ProfileRecord]:
    """Paper Table II: the ViT encoder's forward per pattern (:func:`profile` has all options)."""
    return profile(
        "vit",
        patterns,
        model=model,
        batch=batch,
        device=device,
        dtype=dtype,
        iters=iters,
        warmup=warmup,
        **options,
    )


class _Progress:
    """Progress of a profile run: a :class:`fovit.training.ProgressBar` over all calls (on stderr),
    the messages passed to a callable, or nothing."""

    def __init__(self, progress: bool | Callable[[str], None], total: int) -> None:
        self._callback = progress if callable(progress) else None
        self._bar = None
        if progress is True:
            from fovit.training import ProgressBar

            self._bar = ProgressBar(total, desc="fovit.profile", unit="call", enabled=True)

    def __call__(self, message: str, advance: int = 0) -> None:
        """Show ``message`` as the current stage; ``advance`` calls are done."""
        if self._callback is not None:
            self._callback(message)
        if self._bar is not None:
            self._bar.update(advance, at=message)

    def note(self, message: str) -> bool:
        """A line of its own (a warning) above the bar; False if nobody is shown progress."""
        if self._callback is not None:
            self._callback(message)
        if self._bar is not None:
            self._bar.write(f"fovit.profile: {message}")
        return self._callback is not None or self._bar is not None

    def close(self) -> None:
        if self._bar is not None:
            self._bar.close()


# --------------------------------------------------------------------------------------------------
# Output


def device_name(device: torch.device) -> str:
    """A readable name of the device, e.g. "NVIDIA H100 80GB HBM3" or "AMD EPYC (2 threads)"."""
    if device.type == "cuda":
        return torch.cuda.get_device_name(device)
    name = "CPU"
    try:
        with open("/proc/cpuinfo", encoding="utf-8") as stream:
            for line in stream:
                if line.startswith("model name"):
                    name = line.split(":", 1)[1].strip()
                    break
    except OSError:
        pass
    return f"{name} ({torch.get_num_threads()} threads)"


def make_header(
    records: Sequence[ProfileRecord], settings: dict[str, Any], flops_only: bool
) -> dict[str, Any]:
    """The conventions and settings that a table's numbers depend on."""
    device = torch.device(settings["device"])
    backends = sorted({r.sdpa_backend for r in records if r.sdpa_backend})
    header = {
        "what": settings["what"],
        "model": settings["model"],
        "registers": settings["num_registers"],
        "final_norm": settings["final_norm"],
        "batch": settings["batch"],
        "dtype": str(settings["dtype"]).replace("torch.", ""),
        "device": device_name(device) if not flops_only else "none (FLOPs counted on meta tensors)",
        "torch": torch.__version__,
        "sdpa_backend": "+".join(backends) if backends else "n/a",
        "macs": "GMACs per batch, 1 fused multiply-add = 1 (fvcore; the paper's 'GFLOPs'); "
        "GFLOPs = 2 x GMACs; LayerNorm 5/element; softmax, GELU, adds not counted",
    }
    if not flops_only:
        clock = settings.get("clock", "wall")
        if device.type == "cuda":
            timer = "CUDA events + synchronize"
        else:
            timer = "wall time (perf_counter)" if clock == "wall" else "process CPU time"
        memory = (
            "torch.cuda.max_memory_allocated after reset_peak_memory_stats"
            if device.type == "cuda"
            else "tracked tensor storages (TensorMemoryTracker)"
        )
        header["timing"] = (
            f"{settings['warmup']} warm-up + {settings['iters']} timed calls per pattern, "
            "round-robin, "
            f"{timer} per call, median and IQR (torch.utils.benchmark.Measurement); "
            "inference_mode for forward-only workloads"
        )
        header["memory"] = f"peak MiB: resident tensors + peak allocated by one call ({memory})"
        if device.type == "cpu":
            policy = os.environ.get("OMP_WAIT_POLICY", "unset")
            header["threads"] = f"{torch.get_num_threads()} (OMP_WAIT_POLICY={policy})"
        if device.type == "cpu" and hasattr(os, "getloadavg"):
            header["load"] = (
                f"1-min load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} CPUs when done "
                "(other processes slow every pattern alike; compare ratios)"
            )
    return header


def _cell(value: float | None, ratio: float | None, digits: int) -> str:
    if value is None:
        return "-"
    text = f"{value:,.{digits}f}"
    return f"{text} ({ratio:.2f}x)" if ratio is not None else text


def _rows(records: Sequence[ProfileRecord], flops_only: bool) -> tuple[list[str], list[list[str]]]:
    columns = ["pattern", "tokens", "params (M)", "GMACs", "GFLOPs"]
    if not flops_only:
        columns += ["latency ms (median)", "IQR ms", "images/s", "peak MiB", "GFLOP/s"]
    rows = []
    for record, rel in zip(records, relative_to_first(records), strict=True):
        row = [
            record.pattern,
            _cell(record.tokens, rel["tokens"], 0),
            _cell(record.params_m, rel["params_m"], 2),
            _cell(record.gmacs, rel["gmacs"], 1),
            _cell(record.gflops, rel["gflops"], 1),
        ]
        if not flops_only:
            row += [
                _cell(record.latency_ms, rel["latency_ms"], 1),
                _cell(record.latency_iqr_ms, None, 1),
                _cell(record.images_per_s, rel["images_per_s"], 1),
                _cell(record.peak_mib, rel["peak_mib"], 0),
                _cell(record.gflop_per_s, rel["gflop_per_s"], 1),
            ]
        rows.append(row)
    return columns, rows


def format_records(
    records: Sequence[ProfileRecord],
    header: dict[str, Any],
    fmt: str = "text",
    flops_only: bool = False,
) -> str:
    """Render records as "text" (aligned), "markdown", "csv" or "json"; ratios to the first row."""
    if fmt == "json":
        payload = {
            "header": header,
            "records": [
                {**record.to_dict(), "relative": rel}
                for record, rel in zip(records, relative_to_first(records), strict=True)
            ],
        }
        return json.dumps(payload, indent=2) + "\n"
    if fmt == "csv":
        buffer = io.StringIO()
        for key, value in header.items():
            buffer.write(f"# {key}: {value}\n")
        names = [f.name for f in dataclasses.fields(ProfileRecord) if f.name != "flops_by_op"]
        writer = csv.writer(buffer, lineterminator="\n")
        writer.writerow(names + [f"{name}_rel" for name in RELATIVE_FIELDS])
        for record, rel in zip(records, relative_to_first(records), strict=True):
            values = [getattr(record, name) for name in names]
            writer.writerow(
                ["" if v is None else v for v in values + [rel[n] for n in RELATIVE_FIELDS]]
            )
        return buffer.getvalue()
    columns, rows = _rows(records, flops_only)
    if fmt == "markdown":
        lines = [f"- **{key}**: {value}" for key, value in header.items()]
        lines += ["", "| " + " | ".join(columns) + " |", "|" + "---|" * len(columns)]
        lines += ["| " + " | ".join(row) + " |" for row in rows]
        lines.append("\n(ratios in brackets: relative to the first row)")
        return "\n".join(lines) + "\n"
    if fmt != "text":
        raise ValueError(f"unknown format {fmt!r}; expected text, markdown, csv or json")
    widths = [max(len(c), *(len(r[i]) for r in rows)) for i, c in enumerate(columns)]
    lines = [f"# {key}: {value}" for key, value in header.items()]
    lines.append("# ratios in brackets: relative to the first row")

    def line(cells: Sequence[str]) -> str:
        first = cells[0].ljust(widths[0])
        return "  ".join([first] + [c.rjust(w) for c, w in zip(cells[1:], widths[1:], strict=True)])

    lines += [line(columns), line(["-" * w for w in widths])]
    lines += [line(row) for row in rows]
    return "\n".join(lines) + "\n"


# --------------------------------------------------------------------------------------------------
# Command line

PRESETS: dict[str, dict[str, Any]] = {
    # finishes in well under a minute on a 2-core CPU
    "default": {"model": "vit_small", "batch": 8, "iters": 3, "warmup": 1},
    # the paper's Table II configuration (for a GPU)
    "paper": {"model": "vit_base", "batch": 64, "iters": 100, "warmup": 10},
}


class _ArgumentParser(argparse.ArgumentParser):
    def error(self, message: str) -> None:  # one line, no usage block
        self.exit(2, f"{self.prog}: error: {message}\n")


def _build_parser() -> argparse.ArgumentParser:
    parser = _ArgumentParser(
        prog="python -m fovit.profile",
        description="Tokens, parameters, GMACs, latency, throughput and peak memory per pattern.",
        epilog="Ratios are relative to the first pattern. Conventions: see the table header.",
    )
    parser.add_argument(
        "--what",
        default="vit",
        help=f"workload: {', '.join(list_workloads())} (default vit = paper Table II)",
    )
    parser.add_argument(
        "--patterns",
        nargs="+",
        default=None,
        help="pattern names (fovit.list_patterns()) or Pattern.to_dict() JSON files; "
        "default: foveated fine coarse",
    )
    parser.add_argument(
        "--paper",
        action="store_true",
        help="paper Table II setup: vit_base, 1 register, batch 64, 10 warm-up, 100 iterations",
    )
    parser.add_argument("--model", help="vit_tiny | vit_small | vit_base (default vit_small)")
    parser.add_argument("--batch", type=int, help="images per call (default 8; --paper 64)")
    parser.add_argument(
        "--iters", type=int, help="timed calls per pattern (default 3; --paper 100)"
    )
    parser.add_argument(
        "--warmup", type=int, help="untimed calls per pattern (default 1; --paper 10)"
    )
    parser.add_argument("--registers", type=int, default=1, help="register tokens (default 1)")
    parser.add_argument(
        "--final-norm",
        action="store_true",
        help="end the ViT with a LayerNorm (the paper's has none)",
    )
    parser.add_argument("--device", help="cpu | cuda | cuda:N (default: cuda if available)")
    parser.add_argument("--dtype", default="float32", help=f"one of {', '.join(DTYPES)}")
    parser.add_argument("--threads", type=int, help="torch CPU threads (default: torch's choice)")
    parser.add_argument(
        "--image-size", type=int, nargs=2, metavar=("H", "W"), help="image size for --what foveate"
    )
    parser.add_argument("--flops-only", action="store_true", help="count FLOPs only, no timing")
    parser.add_argument(
        "--clock",
        default="wall",
        choices=list(CLOCKS),
        help="CPU timing: wall time, or process CPU time (fair on a shared CPU with --threads 1)",
    )
    parser.add_argument(
        "--format",
        default="text",
        choices=["text", "markdown", "csv", "json"],
        help="output format",
    )
    parser.add_argument("--out", help="write the table to this file (atomically) instead of stdout")
    parser.add_argument("--seed", type=int, default=0, help="seed for weights and inputs")
    parser.add_argument("--quiet", action="store_true", help="no progress messages on stderr")
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Command-line entry point; returns the exit status (2 on bad input)."""
    parser = _build_parser()
    args = parser.parse_args(argv)
    preset = dict(PRESETS["paper" if args.paper else "default"])
    for key in ("model", "batch", "iters", "warmup"):
        if getattr(args, key) is not None:
            preset[key] = getattr(args, key)
    settings = dict(
        what=args.what,
        device=None,
        dtype=args.dtype,
        num_registers=args.registers,
        final_norm=args.final_norm,
        clock=args.clock,
        **preset,
    )
    try:
        if args.threads is not None:
            torch.set_num_threads(_positive_int(args.threads, "--threads"))
        device = _parse_device(args.device)
        settings["device"] = device
        records = profile(
            args.what,
            args.patterns,
            model=preset["model"],
            batch=preset["batch"],
            device=device,
            dtype=args.dtype,
            iters=preset["iters"],
            warmup=preset["warmup"],
            num_registers=args.registers,
            final_norm=args.final_norm,
            image_size=tuple(args.image_size) if args.image_size else None,
            flops_only=args.flops_only,
            clock=args.clock,
            seed=args.seed,
            progress=not args.quiet,
        )
    except (ValueError, TypeError, WorkloadUnavailableError) as error:
        parser.exit(2, f"{parser.prog}: error: {error}\n")
    settings["dtype"] = _parse_dtype(args.dtype)
    header = make_header(records, settings, args.flops_only)
    text = format_records(records, header, args.format, flops_only=args.flops_only)
    if args.out:
        from fovit.utils import atomic_write_text

        atomic_write_text(text, args.out)
        if not args.quiet:
            print(f"fovit.profile: wrote {args.out}", file=sys.stderr)
    else:
        sys.stdout.write(text)
    return 0


if __name__ == "__main__":
    # OpenMP reads OMP_WAIT_POLICY once, when torch loads it, so the CLI restarts itself with the
    # policy set: spin-waiting threads (the default) make small workloads look up to 4x slower
    # than they are whenever anything else uses the CPU (see _busy_cpu_warning). A policy the user
    # set wins.
    if os.name == "posix" and "OMP_WAIT_POLICY" not in os.environ:
        os.environ["OMP_WAIT_POLICY"] = "PASSIVE"
        os.execv(sys.executable, [sys.executable, "-m", "fovit.profile", *sys.argv[1:]])
    # Run the importable module's main: providers (fovit_robot.policy) register their workloads in
    # ``fovit.profile``'s registry, not in this ``__main__`` copy's.
    from fovit import profile as _importable

    sys.exit(_importable.main())

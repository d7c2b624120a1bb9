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
policies, Table I), which ``fovit_robot`` plugs in through the ``fovit.profile.workloads`` entry
point (:mod:`fovit.profile.workloads`).

Modules: :mod:`~fovit.profile.flops` (counting), :mod:`~fovit.profile.memory` (tensor bytes, peak
tracking), :mod:`~fovit.profile.workloads` (specs, registry, plugins), :mod:`~fovit.profile.builtin`
(vit, train, foveate), :mod:`~fovit.profile.inputs` (argument checks), :mod:`~fovit.profile.timing`
(clocks, round-robin timing), :mod:`~fovit.profile.measure` (:func:`profile`),
:mod:`~fovit.profile.records` (rows), :mod:`~fovit.profile.tables` (formats),
:mod:`~fovit.profile.cli` (the command line).
"""

from fovit.profile import builtin as _builtin  # noqa: F401  (registers vit, train, foveate)
from fovit.profile.cli import PRESETS, main
from fovit.profile.flops import EXTRA_FLOP_FORMULAS, PAPER_TABLE2_GMACS, FlopCount, count_flops
from fovit.profile.inputs import DTYPES
from fovit.profile.measure import profile, profile_vit
from fovit.profile.memory import MIB, TensorMemoryTracker, tensor_bytes
from fovit.profile.records import RELATIVE_FIELDS, ProfileRecord, relative_to_first
from fovit.profile.tables import device_name, format_records, make_header
from fovit.profile.timing import CLOCKS
from fovit.profile.workloads import (
    DEFAULT_PATTERNS,
    ENTRY_POINT_GROUP,
    Workload,
    WorkloadBuilder,
    WorkloadSpec,
    WorkloadUnavailableError,
    list_workloads,
    register_workload,
)

__all__ = [
    "CLOCKS",
    "DEFAULT_PATTERNS",
    "DTYPES",
    "ENTRY_POINT_GROUP",
    "EXTRA_FLOP_FORMULAS",
    "MIB",
    "PAPER_TABLE2_GMACS",
    "PRESETS",
    "RELATIVE_FIELDS",
    "FlopCount",
    "ProfileRecord",
    "TensorMemoryTracker",
    "Workload",
    "WorkloadBuilder",
    "WorkloadSpec",
    "WorkloadUnavailableError",
    "count_flops",
    "device_name",
    "format_records",
    "list_workloads",
    "main",
    "make_header",
    "profile",
    "profile_vit",
    "register_workload",
    "relative_to_first",
    "tensor_bytes",
]

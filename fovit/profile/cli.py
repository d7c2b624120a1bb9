"""``python -m fovit.profile``: the command line of the profiler."""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from typing import Any

import torch

from fovit.cli import OneLineArgumentParser
from fovit.profile.inputs import DTYPES, parse_device, parse_dtype, positive_int
from fovit.profile.measure import profile
from fovit.profile.tables import format_records, make_header
from fovit.profile.timing import CLOCKS
from fovit.profile.workloads import WorkloadUnavailableError, list_workloads

__all__ = ["PRESETS", "main"]

PRESETS: dict[str, dict[str, Any]] = {
    # finishes in well under a minute on a 2-core CPU
    "default": {"model": "vit_small", "batch": 8, "iters": 3, "warmup": 1},
    # the paper's Table II configuration (for a GPU)
    "paper": {"model": "vit_base", "batch": 64, "iters": 100, "warmup": 10},
}


def _build_parser() -> argparse.ArgumentParser:
    parser = OneLineArgumentParser(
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
            torch.set_num_threads(positive_int(args.threads, "--threads"))
        device = parse_device(args.device)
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
        parser.error(str(error))
    settings["dtype"] = parse_dtype(args.dtype)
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

"""Measure the ViT encoder per pattern on this machine (paper Table II) and the ratios that matter.

Runs :func:`fovit.profile.profile_vit` ``--repeats`` times (each run times all patterns round-robin,
so load from other processes lands on every pattern alike), prints each table, then the median over
the repeats of: each pattern's latency relative to the first, and each pattern's achieved GFLOP/s
relative to the first (the goal: foveated reaches >= 85% of fine's GFLOP/s on the same device).

    python benchmarks/profile_vit.py                                   # ViT-S, batch 64, CPU-sized
    python benchmarks/profile_vit.py --model vit_base --iters 3 --repeats 2
    python benchmarks/profile_vit.py --patterns fine foveated --out /tmp/profile.json
    python benchmarks/profile_vit.py --threads 1 --clock cpu      # fair on a CPU shared with others
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys

import torch

from fovit import profile as fp
from fovit.profile.inputs import parse_device, parse_dtype

#: The options handed to fovit.profile.profile_vit as they are.
RUN_OPTIONS = ("model", "batch", "device", "dtype", "iters", "warmup", "clock")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--patterns", nargs="+", default=["foveated", "fine", "coarse"])
    parser.add_argument("--model", default="vit_small")
    parser.add_argument("--batch", type=int, default=64)
    parser.add_argument("--iters", type=int, default=5)
    parser.add_argument("--warmup", type=int, default=1)
    parser.add_argument("--repeats", type=int, default=2)
    parser.add_argument("--device", default=None)
    parser.add_argument("--dtype", default="float32")
    parser.add_argument("--threads", type=int, default=None)
    parser.add_argument("--clock", default="wall", choices=list(fp.CLOCKS))
    parser.add_argument("--out", default=None, help="also write all runs as JSON here (atomically)")
    args = parser.parse_args(argv)
    if args.threads:
        torch.set_num_threads(args.threads)

    options = {name: getattr(args, name) for name in RUN_OPTIONS}
    # what make_header reports, with the defaults profile_vit used for the rest
    settings = {**options, "what": "vit", "num_registers": 1, "final_norm": False,
                "dtype": parse_dtype(args.dtype), "device": parse_device(args.device)}  # fmt: skip
    runs = []
    for repeat in range(args.repeats):
        records = fp.profile_vit(args.patterns, progress=True, **options)
        header = fp.make_header(records, settings, flops_only=False)
        print(f"\n## run {repeat + 1}/{args.repeats}", flush=True)
        print(fp.format_records(records, header), flush=True)
        runs.append(records)

    first = args.patterns[0]
    print(f"## median over {args.repeats} runs (relative to {first})")
    for index, name in enumerate(args.patterns):
        latency = [run[index].latency_ms / run[0].latency_ms for run in runs]
        rate = [run[index].gflop_per_s / run[0].gflop_per_s for run in runs]
        absolute = [run[index].gflop_per_s for run in runs]
        print(
            f"{name:>10}: latency x{statistics.median(latency):6.2f}   "
            f"GFLOP/s {statistics.median(absolute):7.1f} "
            f"(x{statistics.median(rate):.2f} of {first})   "
            f"runs: {', '.join(f'{r:.2f}' for r in rate)}"
        )
    if args.out:
        from fovit.utils import atomic_write_text

        payload = {"header": header, "runs": [[r.to_dict() for r in run] for run in runs]}
        atomic_write_text(json.dumps(payload, indent=2), args.out)
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""Held-out masked-token loss of the runs of ``benchmarks/mae_transfer.sh``, side by side.

    RUNS=$HOME/fovit_runs/i16 python benchmarks/mae_transfer.py [--images 780] [--json OUT.json]

Every model is evaluated on the same held-out frames (episodes never trained on, centre-cropped to
the pattern's canvas), with the same masks (seed 0), at centred gaze and at gaze jittered as in
training (N(0, 0.25^2)). Losses are in ``norm_pix_loss`` units: 1.0 is predicting each masked
token's own mean. Rows:

* each trained run on its own pattern, with its CPU seconds;
* the uniform runs moved onto ``foveated`` with no training (``fovit.mae.transfer_mae``), with
  both positional-embedding resamplings ("area" and "bilinear",
  :func:`fovit.vit.resample_pos_embed`), and onto a second ring pattern with 64-px outer boxes:
  how the default resampling was chosen.
"""

from __future__ import annotations

import argparse
import json
import os
from pathlib import Path

import torch

from fovit import images, patterns
from fovit.mae import evaluate, load_mae, resolve_pattern, transfer_mae
from fovit.utils import atomic_write_text

EXTRA_RINGS = patterns.rings(16, [1, 2, 4], [4, 4, 4], name="rings_16_32_64")


def held_out(folder: Path, canvas: tuple[int, int], count: int) -> torch.utils.data.Dataset:
    dataset = images.ImageFolder(folder, images.EvalTransform(canvas))
    return torch.utils.data.Subset(dataset, range(min(count, len(dataset))))


def cpu_seconds(run: Path) -> float | None:
    path = run / "cpu_seconds"
    return float(path.read_text()) if path.is_file() else None


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--runs", default=os.environ.get("RUNS", "runs/mae_transfer"))
    parser.add_argument("--images", type=int, default=780, help="held-out frames to evaluate")
    parser.add_argument("--json", default=None, help="also write the rows as JSON")
    args = parser.parse_args()
    torch.set_num_threads(1)
    runs = Path(args.runs)
    folder = runs / "frames_heldout"
    rows = []

    def add(name: str, mae, pattern_name: str, seconds: float | None) -> None:
        data = held_out(folder, mae.pattern.canvas, args.images)
        centred = evaluate(mae, data, seed=0)
        jittered = evaluate(mae, data, seed=0, jitter=True)
        rows.append(
            {
                "model": name,
                "pattern": pattern_name,
                "cpu_min": None if seconds is None else seconds / 60,
                "centred": centred["loss"],
                "jittered": jittered["loss"],
                "slot_baseline": centred["slot_baseline"],
                "tokens": centred["tokens"],
            }
        )
        row = rows[-1]
        minutes = "" if seconds is None else f"{seconds / 60:.1f}"
        print(
            f"| {name} | {pattern_name} | {minutes} | {row['centred']:.4f} | "
            f"{row['jittered']:.4f} | {row['slot_baseline']:.4f} |",
            flush=True,
        )

    print("| model | pattern | CPU min | centred | jittered | best per-slot constant |")
    print("|---|---|---|---|---|---|")
    for run_name in ("fine20", "fov20", "fine10", "fine10+fov10"):
        run = runs / run_name
        if not run.exists():
            continue
        mae = load_mae(run)
        add(run_name, mae, mae.pattern.name or "custom", cpu_seconds(run))
    for run_name in ("fine20", "fine10"):
        run = runs / run_name
        if not run.exists():
            continue
        mae = load_mae(run)
        for target in (resolve_pattern("foveated"), EXTRA_RINGS):
            for method in ("area", "bilinear"):
                moved = transfer_mae(mae, target, resample=method).eval()
                add(f"{run_name} moved, {method}", moved, target.name, cpu_seconds(run))
    if args.json:
        atomic_write_text(json.dumps(rows, indent=2) + "\n", args.json)


if __name__ == "__main__":
    main()

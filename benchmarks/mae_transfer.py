"""Held-out masked-token loss of the runs of ``benchmarks/mae_transfer.sh``, side by side.

    RUNS=$HOME/fovit_runs/i16 python benchmarks/mae_transfer.py [--images 260] [--json OUT.json]

Every model is evaluated on the same held-out frames (episodes never trained on, centre-cropped to
the pattern's canvas), with the same masks (seed 0), at centred gaze and at gaze jittered as in
training (N(0, 0.25^2)). Losses are in ``norm_pix_loss`` units: 1.0 is predicting each masked
token's own mean. Rows:

* each trained run on its own pattern, with its CPU minutes;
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


@torch.no_grad()
def outermost_level_loss(mae, data, seed: int = 0, batch_size: int = 32) -> float:
    """Centred-gaze masked-token loss over the pattern's outermost ring only (the largest boxes,
    where the two resamplings differ), with the masks :func:`fovit.mae.evaluate` draws."""
    generator = torch.Generator().manual_seed(seed)
    outer = mae.pattern.levels == mae.pattern.levels.max()
    total, count = 0.0, 0
    for start in range(0, len(data), batch_size):
        batch = torch.stack([data[i] for i in range(start, min(len(data), start + batch_size))])
        out = mae(batch, generator=generator)
        weight = out.pixel_weight.repeat(1, 1, 3)
        per_token = ((out.pred - out.target) ** 2 * weight).sum(-1) / weight.sum(-1).clamp_min(
            1e-12
        )
        chosen = out.loss_mask & outer[None]
        total += per_token[chosen].sum().item()
        count += int(chosen.sum())
    return total / max(count, 1)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--runs", default=os.environ.get("RUNS", "runs/mae_transfer"))
    parser.add_argument("--images", type=int, default=260, help="held-out frames to evaluate")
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
        levels = mae.pattern.levels
        # a uniform grid has one level: its outermost ring is every token (no third pass)
        outer = outermost_level_loss(mae.eval(), data) if levels.max() > levels.min() else None
        rows.append(
            {
                "model": name,
                "pattern": pattern_name,
                "cpu_min": None if seconds is None else seconds / 60,
                "centred": centred["loss"],
                "jittered": jittered["loss"],
                "outermost_level": centred["loss"] if outer is None else outer,
                "slot_baseline": centred["slot_baseline"],
                "tokens": centred["tokens"],
            }
        )
        row = rows[-1]
        minutes = "" if seconds is None else f"{seconds / 60:.1f}"
        print(
            f"| {name} | {pattern_name} | {minutes} | {row['centred']:.4f} | "
            f"{row['jittered']:.4f} | {row['centred'] if outer is None else outer:.4f} | "
            f"{row['slot_baseline']:.4f} |",
            flush=True,
        )

    print(
        "| model | pattern | CPU min | centred | jittered | outermost ring, centred "
        "| best per-slot constant |"
    )
    print("|---|---|---|---|---|---|---|")
    finished = [
        path.name
        for path in runs.iterdir()
        if path.name != "calibration" and cpu_seconds(path) is not None
    ]
    finished.sort(key=lambda name: ("+" in name, -cpu_seconds(runs / name), name))
    for run_name in finished:
        run = runs / run_name
        mae = load_mae(run)
        add(run_name, mae, mae.pattern.name or "custom", cpu_seconds(run))
    for run_name in [name for name in finished if name.startswith("fine") and "+" not in name]:
        run = runs / run_name
        mae = load_mae(run)
        for target in (resolve_pattern("foveated"), EXTRA_RINGS):
            for method in ("area", "bilinear"):
                moved = transfer_mae(mae, target, resample=method).eval()
                add(f"{run_name} moved, {method}", moved, target.name, cpu_seconds(run))
    if args.json:
        atomic_write_text(json.dumps(rows, indent=2) + "\n", args.json)


if __name__ == "__main__":
    main()

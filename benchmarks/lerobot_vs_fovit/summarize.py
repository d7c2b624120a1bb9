"""Summarise the runs of stage1.sh / stage2.sh: ``python summarize.py RUNS OUT`` writes OUT.json
and OUT.md with what exists so far (ms per step of each trainer, success in each evaluator)."""

from __future__ import annotations

import json
import sys
from pathlib import Path

from fovit.utils import atomic_write_text

WHAT = (
    "fov-unet on CubeTransfer: the same 200 recorded episodes (seed 0), gaze UNet 500 steps, "
    "preset cpu, batch 32, 2100 steps, lr 3e-4, warm-up 100, EMA 0.99, the UNet run on every batch "
    "in both; trained by python -m fovit_robot.train and by lerobot-train --policy.type=fovit "
    "(LeRobot 0.7.1, on a lossless export of the same frames); success on seeds 100000..100049 in "
    "python -m fovit_robot.eval and lerobot-eval; one thread each (OMP_NUM_THREADS=1) on a 2-core "
    "machine shared with other jobs"
)


def per_step(path: Path, up_to: float = float("inf")) -> dict | None:
    """CPU and wall ms per step from a monitor CSV. Each run of a trainer is a segment (its clocks
    restart); its first 10 steps are left out (start-up: imports, loading the dataset, a resumed
    run's restore), the rest up to step ``up_to`` summed over consecutive samples."""
    if not path.exists():
        return None
    rows = [tuple(map(float, line.split(","))) for line in path.read_text().splitlines()]
    steps = cpu = wall = 0.0
    first = rows[0][2] if rows else 0.0
    for (w0, c0, s0), (w1, c1, s1) in zip(rows, rows[1:], strict=False):
        if w1 < w0 or c1 < c0:  # a new segment starts at (w1, c1, s1)
            first = s1
            continue
        if s0 >= first + 10 and s0 <= s1 <= up_to:
            steps, cpu, wall = steps + s1 - s0, cpu + c1 - c0, wall + w1 - w0
    if not steps:
        return None
    return {
        "steps_timed": int(steps),
        "cpu_ms_per_step": round(1000 * cpu / steps, 1),
        "wall_ms_per_step": round(1000 * wall / steps, 1),
        "last_step": int(max(row[2] for row in rows)),
    }


def fovit_eval(path: Path) -> dict | None:
    if not path.exists():
        return None
    summary = json.loads(path.read_text())
    return {k: summary[k] for k in ("episodes", "successes", "success_rate", "ci_low", "ci_high")}


def lerobot_eval(folder: Path) -> dict | None:
    if not (folder / "eval_info.json").exists():
        return None
    overall = json.loads((folder / "eval_info.json").read_text())["overall"]
    low, high = overall["pc_success_ci95"]
    return {"episodes": overall["n_episodes"], "successes": overall["n_success"],
            "success_rate": overall["pc_success"] / 100, "ci_low": low / 100,
            "ci_high": high / 100}  # fmt: skip


def main() -> int:
    runs, out = Path(sys.argv[1]), Path(sys.argv[2])
    result = {
        "what": WHAT,
        "commands": "benchmarks/lerobot_vs_fovit/stage1.sh and stage2.sh",
        "time_per_step": {  # the same window for both: steps 10..100 of the first segment
            "fovit_robot.train": per_step(runs / "timing_fovit.csv", up_to=100),
            "lerobot-train": per_step(runs / "timing_lerobot.csv", up_to=100),
        },
        "time_per_step_all_so_far": {
            "fovit_robot.train": per_step(runs / "timing_fovit.csv"),
            "lerobot-train": per_step(runs / "timing_lerobot.csv"),
        },
        "success": {
            "fovit-trained, fovit_robot.eval": fovit_eval(runs / "eval_fovit_by_fovit.json"),
            "fovit-trained, lerobot-eval (converted)": lerobot_eval(runs / "eval_fovit_by_lerobot"),
            "lerobot-trained, lerobot-eval": lerobot_eval(runs / "eval_lerobot_by_lerobot"),
            "lerobot-trained, fovit_robot.eval (converted)": fovit_eval(
                runs / "eval_lerobot_by_fovit.json"
            ),
        },
    }
    atomic_write_text(json.dumps(result, indent=2) + "\n", out.with_suffix(".json"))
    header = "| trainer | steps timed | CPU ms / step | wall ms / step | last step |"
    lines = ["# fov-unet on CubeTransfer: lerobot-train vs python -m fovit_robot.train", "",
             WHAT + ".", "", header, "|---|---|---|---|---|"]  # fmt: skip
    for name, t in result["time_per_step"].items():
        keys = ("steps_timed", "cpu_ms_per_step", "wall_ms_per_step", "last_step")
        cells = " | ".join(str(t[key]) for key in keys) if t else "not yet | | |"
        lines.append(f"| {name} | {cells} |")
    lines += [
        "",
        "| policy, evaluator | success (50 seeds) | 95% Wilson interval |",
        "|---|---|---|",
    ]
    for name, s in result["success"].items():
        cells = (f"{s['successes']}/{s['episodes']} = {s['success_rate']:.0%} | "
                 f"{s['ci_low']:.0%} .. {s['ci_high']:.0%}" if s else "not yet |")  # fmt: skip
        lines.append(f"| {name} | {cells} |")
    atomic_write_text("\n".join(lines) + "\n", out.with_suffix(".md"))
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""The CubeTransfer bisect's table, from the points `cube_transfer_bisect.sh` ran.

    python benchmarks/cube_transfer_bisect.py $HOME/bisect_runs/75c66a4 $HOME/bisect_runs/c1f77a2 \
        --json bisect.json --markdown bisect.md

For each point (a folder ``NAME`` with ``data/``, ``runs/gaze``, ``runs/fov-unet`` and
``times.log``, its output in ``NAME.log`` beside it): the commit, the workcell version the
recording was made with (``meta.json``), the gaze UNet's held-out error in pixels (from the output
of ``gaze eval``), the policy's steps and CPU milliseconds per step (``log.jsonl``), the success
curve during training (``evals.jsonl``, 20 episodes each) and the final evaluation (50 episodes at
seeds 100000..): success with its 95% Wilson interval, the share of episodes reaching each stage,
and where the failed episodes stopped. A point still running is listed with what it has so far.
"""

from __future__ import annotations

import argparse
import json
import re
import sys
from pathlib import Path
from typing import Any

# CubeTransfer's stages 1..4 (fovit_robot.sim.tasks.cube_transfer): the right gripper touches the
# cube, lifts it alone, both hold it in the air, the left alone holds it (success).
STAGES = ("touched", "lifted", "both hold", "transferred")
GAZE_ERROR = re.compile(r"held-out mean error ([0-9.]+) px")


def _rows(path: Path) -> list[dict[str, Any]]:
    if not path.exists():
        return []
    return [json.loads(line) for line in path.read_text().splitlines() if line.strip()]


def summarise(point: Path, seed: int = 0) -> dict[str, Any]:
    """One bisect point's figures (see the module's docstring); missing parts are None.

    Args:
        point: the point's folder.
        seed: the policy's training seed (0: ``runs/fov-unet``; N: ``runs/fov-unet-seedN``, which
            ``SEED=N cube_transfer_bisect.sh`` trains on the same recording and gaze UNet).
    """
    times = (point / "times.log").read_text() if (point / "times.log").exists() else ""
    commits = re.findall(r"commit ([0-9a-f]{40})", times)
    meta_file = point / "data" / "meta.json"
    info = json.loads(meta_file.read_text()).get("info", {}) if meta_file.exists() else {}
    log_file = point.parent / f"{point.name}.log"
    errors = GAZE_ERROR.findall(log_file.read_text(errors="replace")) if log_file.exists() else []
    policy = point / "runs" / ("fov-unet" if seed == 0 else f"fov-unet-seed{seed}")
    log = [row for row in _rows(policy / "log.jsonl") if "train_s" in row]
    final = (
        json.loads((policy / "eval.json").read_text()) if (policy / "eval.json").exists() else None
    )
    result: dict[str, Any] = {
        "name": point.name if seed == 0 else f"{point.name} seed {seed}",
        "train_seed": seed,
        "commit": commits[-1] if commits else None,
        "workcell_version": info.get("workcell_version", 1) if info else None,
        "gaze_error_px": float(errors[-1]) if errors else None,
        "steps": log[-1]["step"] if log else 0,
        "cpu_ms_per_step": 1000 * log[-1]["train_s"] / log[-1]["step"] if log else None,
        "curve": [
            {k: row[k] for k in ("step", "episodes", "successes", "success_rate", "stage_rates")}
            for row in _rows(policy / "evals.jsonl")
        ],
        "final": None,
    }
    if final is not None:
        episodes = final.get("per_episode", [])
        failed = [e for e in episodes if not e.get("success")]
        stopped = [0] * (len(STAGES) + 1)  # failed episodes by the last stage they reached
        for episode in failed:
            stopped[min(int(episode["max_stage"]), len(STAGES))] += 1
        result["final"] = {
            key: final[key]
            for key in ("episodes", "successes", "success_rate", "ci_low", "ci_high", "stage_rates")
        }
        result["final"]["failed_stopped_after_stage"] = stopped
    return result


def markdown(points: list[dict[str, Any]]) -> str:
    """The bisect table and the failed episodes' last stages, as markdown."""
    lines = [
        "# CubeTransfer bisect: fov-unet with the example's recipe at each commit",
        "",
        "Written by `python benchmarks/cube_transfer_bisect.py` from the points "
        "`benchmarks/cube_transfer_bisect.sh COMMIT` ran (one thread, CPU clock; 200 "
        "demonstrations from seed 0, gaze UNet 500 steps, fov-unet `--preset cpu --batch 32 "
        "--steps 2100 --lr 3e-4 --warmup 100`, final EMA policy, 50 episodes at seeds 100000..). "
        "Stage columns: share of the 50 episodes that reached each stage. What it means: "
        "[the CubeTransfer bisect](../../table3.md#cubetransfer-from-96-to-60-the-bisect).",
        "",
        "| point | commit | workcell | gaze UNet error | steps (CPU ms/step) | during training: "
        "step: successes of 20 | final success (50 episodes) [95%] | "
        + " | ".join(f"{s}" for s in STAGES)
        + " |",
        "|---|---|---|---:|---:|---|---|" + "---:|" * len(STAGES),
    ]
    for p in points:
        curve = ", ".join(f"{c['step']}: {c['successes']}" for c in p["curve"]) or "-"
        final = p["final"]
        if final:
            rate = (
                f"{final['successes']}/{final['episodes']} = {100 * final['success_rate']:.0f}% "
                f"[{100 * final['ci_low']:.0f}, {100 * final['ci_high']:.0f}]"
            )
            stages = " | ".join(f"{100 * r:.0f}%" for r in final["stage_rates"])
        else:
            rate, stages = "running", " | ".join("-" for _ in STAGES)
        gaze = f"{p['gaze_error_px']:.2f} px" if p["gaze_error_px"] is not None else "-"
        speed = f"{p['cpu_ms_per_step']:.0f}" if p["cpu_ms_per_step"] else "-"
        lines.append(
            f"| {p['name']} | {(p['commit'] or '-')[:7]} | v{p['workcell_version']} | {gaze} | "
            f"{p['steps']} ({speed}) | {curve} | {rate} | {stages} |"
        )
    lines += [
        "",
        "Failed episodes by the last stage they reached (none / " + " / ".join(STAGES[:-1]) + "):",
        "",
    ]
    for p in points:
        if p["final"]:
            stopped = p["final"]["failed_stopped_after_stage"][: len(STAGES)]
            lines.append(f"- {p['name']}: " + " / ".join(str(n) for n in stopped))
    seeded = [s for s in over_seeds(points) if len(s["rates"]) > 1]
    if seeded:
        lines += [
            "",
            "Over training seeds (the same recording and gaze UNet, `SEED=N "
            "cube_transfer_bisect.sh`): each seed's success, their mean and range, and all "
            "episodes pooled with a 95% Wilson interval (which counts episodes, not seeds):",
            "",
            "| commit | seeds | success per seed | mean | range | pooled [95%] |",
            "|---|---:|---|---:|---:|---|",
        ]
        for s in seeded:
            rates = [100 * r for r in s["rates"]]
            lines.append(
                f"| {s['name']} | {len(rates)} | {', '.join(f'{r:.0f}%' for r in rates)} | "
                f"{s['mean'] * 100:.0f}% | {min(rates):.0f}-{max(rates):.0f}% | "
                f"{s['successes']}/{s['episodes']} = {100 * s['pooled']:.0f}% "
                f"[{100 * s['ci_low']:.0f}, {100 * s['ci_high']:.0f}] |"
            )
    return "\n".join(lines) + "\n"


def over_seeds(points: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """Each point's finished training seeds together: success rates, mean, pooled episodes."""
    from fovit_robot.eval import wilson_interval

    groups: dict[str, list[dict[str, Any]]] = {}
    for p in points:
        if p["final"]:
            groups.setdefault(p["name"].split(" seed ")[0], []).append(p["final"])
    summary = []
    for name, finals in groups.items():
        successes = sum(f["successes"] for f in finals)
        episodes = sum(f["episodes"] for f in finals)
        low, high = wilson_interval(successes, episodes)
        rates = [f["success_rate"] for f in finals]
        summary.append(
            {"name": name, "rates": rates, "mean": sum(rates) / len(rates),
             "successes": successes, "episodes": episodes, "pooled": successes / episodes,
             "ci_low": low, "ci_high": high}
        )  # fmt: skip
    return summary


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument(
        "points", nargs="+", type=Path, help="folders written by cube_transfer_bisect.sh"
    )
    parser.add_argument("--json", type=Path, default=None, help="write the figures here")
    parser.add_argument("--markdown", type=Path, default=None, help="write the table here")
    args = parser.parse_args(argv)
    missing = [str(p) for p in args.points if not p.is_dir()]
    if missing:
        parser.error(f"not a bisect point folder: {', '.join(missing)}")
    from fovit.utils import atomic_write_text

    points = []
    for point in (p.resolve() for p in args.points):
        seeds = sorted(int(d.name.rsplit("seed", 1)[1]) for d in point.glob("runs/fov-unet-seed*"))
        points += [summarise(point, seed) for seed in [0, *seeds]]
    text = markdown(points)
    sys.stdout.write(text)
    if args.json:
        figures = {"points": points, "over_seeds": over_seeds(points)}
        atomic_write_text(json.dumps(figures, indent=2) + "\n", args.json)
    if args.markdown:
        atomic_write_text(text, args.markdown)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

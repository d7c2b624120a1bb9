"""Which CubeTransfer start states the bisect's policies fail, and where those cubes start.

    python benchmarks/cube_transfer_failures.py $HOME/bisect_runs/75c66a4/runs/fov-unet \
        $HOME/bisect_runs/c1f77a2/runs/fov-unet* $HOME/bisect_runs/main_249d1f4/runs/fov-unet* \
        --markdown failures.md --json failures.json

Each argument is a policy run folder with the ``eval.json`` of ``python -m fovit_robot.eval`` (50
episodes at seeds 100000..). For each episode the cube's start position on the table comes from
``fovit_robot.sim.env.start_layout`` (what ``reset`` places, without simulating), and the start
states are split into the sides of the cube's range (``|x| >= --side-cm`` from the middle, across
the table) and the rest. The table gives each run's failures in both parts, and the episodes that
no run touched or no run solved, so a failure that belongs to a start state (the same episode in
every run) is told apart from one that belongs to a training seed.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any


def cube_starts(seeds: list[int]) -> list[tuple[float, float]]:
    """The cube's (x, y) start on the table, metres, for each episode seed, as reset places it."""
    from fovit_robot.sim.env import start_layout

    return [tuple(float(v) for v in start_layout("CubeTransfer", seed)["cube"][0][:2])
            for seed in seeds]  # fmt: skip


def analyse(runs: list[Path], side_m: float) -> dict[str, Any]:
    """Failures per run, split by where the cube starts; see the module's docstring."""
    episodes = {}
    for run in runs:
        path = run / "eval.json"
        if not path.exists():
            raise SystemExit(f"{run}: no eval.json (evaluate it with python -m fovit_robot.eval)")
        episodes[run] = json.loads(path.read_text())["per_episode"]
    seeds = [e["seed"] for e in next(iter(episodes.values()))]
    if any([e["seed"] for e in rows] != seeds for rows in episodes.values()):
        raise SystemExit("the runs were evaluated on different episode seeds")
    starts = cube_starts(seeds)
    side = {i for i, (x, _) in enumerate(starts) if abs(x) >= side_m}
    table = []
    for run, rows in episodes.items():
        failed = {i for i, e in enumerate(rows) if not e["success"]}
        untouched = {i for i, e in enumerate(rows) if e["max_stage"] == 0}
        table.append({
            "run": str(run), "failed": sorted(failed), "never_touched": sorted(untouched),
            "failed_at_sides": len(failed & side), "failed_in_middle": len(failed - side),
        })  # fmt: skip
    return {
        "seeds": seeds, "cube_starts_m": starts, "side_m": side_m, "sides": sorted(side),
        "runs": table,
        "never_touched_by_any": sorted(set.intersection(*(set(r["never_touched"]) for r in table))),
        "failed_by_all": sorted(set.intersection(*(set(r["failed"]) for r in table))),
    }  # fmt: skip


def markdown(result: dict[str, Any], names: list[str]) -> str:
    sides, total = len(result["sides"]), len(result["seeds"])
    cm = 100 * result["side_m"]
    lines = [
        "# CubeTransfer: which start states the bisect's policies fail",
        "",
        "Written by `python benchmarks/cube_transfer_failures.py`. Sides: the "
        f"{sides} of {total} episodes whose cube starts at least {cm:.1f} cm to the left or right "
        "of the middle of its range (x in [-5, 5] cm); middle: the other "
        f"{total - sides}.",
        "",
        f"| run | failed | at the sides (of {sides}) | in the middle (of {total - sides}) "
        "| never touched the cube |",
        "|---|---:|---:|---:|---:|",
    ]
    for name, r in zip(names, result["runs"], strict=True):
        lines.append(
            f"| {name} | {len(r['failed'])} | {r['failed_at_sides']} | {r['failed_in_middle']} "
            f"| {len(r['never_touched'])} |"
        )
    never, failed = result["never_touched_by_any"], result["failed_by_all"]
    in_sides = len(set(never) & set(result["sides"]))
    lines += [
        "",
        f"Episodes no run touched the cube in: {len(never)} ({in_sides} of them at the sides): "
        f"{', '.join(str(i) for i in never) or 'none'}. Failed by every run: {len(failed)}.",
        "",
        "Never touched, per episode (episode index: the runs that never touched the cube in it):",
        "",
    ]
    for i in range(total):
        which = [n for n, r in zip(names, result["runs"], strict=True) if i in r["never_touched"]]
        if which:
            where = "side" if i in result["sides"] else "middle"
            lines.append(f"- {i} ({where}): {', '.join(which)}")
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("runs", nargs="+", type=Path, help="policy run folders with eval.json")
    parser.add_argument("--names", nargs="+", default=None, help="a label per run")
    parser.add_argument("--side-cm", type=float, default=2.6, help="|x| from here on: a side")
    parser.add_argument("--json", type=Path, default=None)
    parser.add_argument("--markdown", type=Path, default=None)
    args = parser.parse_args(argv)
    names = args.names or [f"{r.parent.parent.name}/{r.name}" for r in args.runs]
    if len(names) != len(args.runs):
        parser.error(f"--names: {len(names)} names for {len(args.runs)} runs")
    result = analyse(args.runs, args.side_cm / 100)
    text = markdown(result, names)
    sys.stdout.write(text)
    from fovit.utils import atomic_write_text

    if args.json:
        atomic_write_text(json.dumps(result, indent=1) + "\n", args.json)
    if args.markdown:
        atomic_write_text(text, args.markdown)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

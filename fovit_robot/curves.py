"""Success curves over training, from the ``evals.jsonl`` of one or more training runs.

``python -m fovit_robot.curves RUN [RUN ...] [--x step|minutes] [--out curves.png]`` prints one
Markdown table per run (step, optimisation minutes, success with its 95% interval, stage rates) and
draws the success rates of all runs in one chart. A run's label is its policy variant (from
``run.json``) unless ``--labels`` names them.
"""

from __future__ import annotations

import argparse
import contextlib
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from fovit.files import MAX_JSON_BYTES, UntrustedFileError, open_regular, parse_json, read_json


def read_evals(run: str | Path) -> list[dict[str, Any]]:
    """The periodic evaluations of a training run, in step order.

    Raises:
        FileNotFoundError: the run has no ``evals.jsonl``.
        ValueError: a line is not a JSON evaluation record.
    """
    path = Path(run) / "evals.jsonl"
    if not path.is_file():
        raise FileNotFoundError(f"curves: {path} not found (is {run} a training run directory?)")
    records = []
    with open_regular(path, "a training run's evals.jsonl") as stream:
        text = stream.read(MAX_JSON_BYTES + 1).decode("utf-8", errors="replace")
    for number, line in enumerate(text.splitlines(), start=1):
        if not line.strip():
            continue
        try:
            record = parse_json(line, f"{path} line {number}")
        except UntrustedFileError as error:
            raise ValueError(f"curves: {error}") from None
        if not isinstance(record, dict):
            raise ValueError(f"curves: {path} line {number} is not a JSON object")
        missing = {"step", "success_rate", "episodes"} - set(record)
        if missing:
            raise ValueError(f"curves: {path} line {number} lacks {sorted(missing)}")
        records.append(record)
    return sorted(records, key=lambda record: record["step"])


def run_label(run: str | Path) -> str:
    """The run's policy variant from ``run.json``, else the directory name."""
    info = Path(run) / "run.json"
    if info.is_file():
        with contextlib.suppress(UntrustedFileError):
            settings = read_json(info, "a training run's run.json")
            policy = settings.get("policy") if isinstance(settings, dict) else None
            if policy:
                return str(policy)
    return Path(run).name


def format_table(label: str, records: Sequence[dict[str, Any]]) -> str:
    """Markdown table of one run's evaluations."""
    lines = [
        f"### {label}",
        "",
        "| step | optimisation min | episodes | success | 95% interval | stage rates |",
        "|---:|---:|---:|---:|---|---|",
    ]
    for r in records:
        minutes = r.get("train_s", float("nan")) / 60
        interval = f"{r.get('ci_low', float('nan')):.0%} .. {r.get('ci_high', float('nan')):.0%}"
        stages = " / ".join(f"{rate:.0%}" for rate in r.get("stage_rates", []))
        lines.append(
            f"| {r['step']} | {minutes:.1f} | {r['episodes']} | {r['success_rate']:.0%} | "
            f"{interval} | {stages} |"
        )
    return "\n".join(lines)


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m fovit_robot.curves", description=__doc__)
    parser.add_argument("runs", nargs="+", help="training run directories")
    parser.add_argument("--labels", nargs="*", default=None, help="one label per run")
    parser.add_argument("--x", default="step", choices=("step", "minutes"), help="x axis")
    parser.add_argument("--out", default=None, help="write the chart to this PNG")
    args = parser.parse_args(argv)
    if args.labels is not None and len(args.labels) != len(args.runs):
        parser.error(f"--labels: got {len(args.labels)} labels for {len(args.runs)} runs")
    try:
        series = {}
        for index, run in enumerate(args.runs):
            records = read_evals(run)
            if not records:
                raise ValueError(f"curves: {run}/evals.jsonl holds no evaluations yet")
            label = args.labels[index] if args.labels else run_label(run)
            if label in series:
                label = f"{label} ({Path(run).name})"
            print(format_table(label, records), end="\n\n")
            xs = [r["step"] if args.x == "step" else r.get("train_s", 0.0) / 60 for r in records]
            series[label] = (xs, [100 * r["success_rate"] for r in records])
    except (FileNotFoundError, ValueError) as error:
        print(error, file=sys.stderr)
        return 2
    if args.out:
        from fovit import viz

        chart = viz.line_chart(
            series,
            title="success over training (seeded evaluation episodes)",
            x_label="optimizer step" if args.x == "step" else "optimisation minutes",
            y_label="success %",
            y_range=(0.0, 100.0),
        )
        print(f"curves: wrote {viz.save_png(chart, args.out)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())

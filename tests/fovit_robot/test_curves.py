"""Success curves: reading evals.jsonl, the table and the chart."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from fovit import viz
from fovit_robot import curves


def _write_run(path, policy, rates):
    path.mkdir()
    (path / "run.json").write_text(json.dumps({"policy": policy}))
    lines = [
        json.dumps(
            {
                "step": 100 * (i + 1),
                "train_s": 60.0 * (i + 1),
                "episodes": 20,
                "success_rate": rate,
                "ci_low": 0.0,
                "ci_high": 1.0,
                "stage_rates": [rate, rate],
            }
        )
        for i, rate in enumerate(rates)
    ]
    (path / "evals.jsonl").write_text("\n".join(reversed(lines)) + "\n")  # out of order on purpose
    return path


def test_read_evals_sorts_by_step_and_names_bad_lines(tmp_path):
    run = _write_run(tmp_path / "a", "fov-act", [0.1, 0.35, 0.5])
    assert [r["step"] for r in curves.read_evals(run)] == [100, 200, 300]
    (run / "evals.jsonl").write_text('{"step": 1}\n')
    with pytest.raises(ValueError, match="line 1 lacks"):
        curves.read_evals(run)
    with pytest.raises(FileNotFoundError, match="evals.jsonl"):
        curves.read_evals(tmp_path / "missing")


def test_cli_prints_tables_and_draws_every_run(tmp_path, capsys):
    a = _write_run(tmp_path / "a", "fov-act", [0.1, 0.35, 0.5])
    b = _write_run(tmp_path / "b", "fov-act", [0.2, 0.6])
    out = tmp_path / "curves.png"
    assert curves.main([str(a), str(b), "--out", str(out), "--x", "minutes"]) == 0
    text = capsys.readouterr().out
    assert "### fov-act\n" in text and "### fov-act (b)" in text  # same variant: told apart
    assert "| 300 | 3.0 | 20 | 50% |" in text
    picture = viz.read_image(out)
    assert picture.shape == (360, 560, 3)
    for colour in viz.SERIES_COLOURS[:2]:  # both series drawn
        assert (np.abs(picture.astype(int) - colour).sum(-1) < 30).sum() > 50


def test_cli_reports_missing_run(tmp_path, capsys):
    assert curves.main([str(tmp_path / "nope")]) == 2
    assert "evals.jsonl" in capsys.readouterr().err


def test_line_chart_places_points_and_rejects_bad_series():
    chart = viz.line_chart({"s": ([0, 10], [0, 100])}, y_range=(0, 100), size=(200, 300))
    assert chart.shape == (200, 300, 3)
    colour = np.array(viz.SERIES_COLOURS[0])
    mask = np.abs(chart.astype(int) - colour).sum(-1) < 30
    rows, cols = np.nonzero(mask)
    # the line rises from bottom-left to top-right: its left end is lower in the picture
    assert rows[cols.argmin()] > rows[cols.argmax()]
    with pytest.raises(ValueError, match="'bad'"):
        viz.line_chart({"bad": ([1, 2], [1])})
    with pytest.raises(ValueError, match="at least one"):
        viz.line_chart({})


def test_matplotlib_is_imported_by_line_chart_only():
    code = (
        "import sys, fovit, fovit.viz, fovit_robot.curves\n"
        "assert 'matplotlib' not in sys.modules\n"
        "chart = fovit.viz.line_chart({'s': ([0, 1], [2, 3])}, size=(50, 80))\n"
        "assert chart.shape == (50, 80, 3) and 'matplotlib' in sys.modules\n"
        "assert 'matplotlib.pyplot' not in sys.modules  # no global figure state\n"
    )
    env = {**os.environ, "PYTHONPATH": str(Path(__file__).resolve().parents[2])}
    result = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, env=env, timeout=120
    )
    assert result.returncode == 0, result.stderr


def test_line_chart_rejects_a_bad_size():
    with pytest.raises(ValueError, match="size must be"):
        viz.line_chart({"s": ([0], [1])}, size=(0, 100))

"""Published Table III (docs/results): what the grid wrote, shown unchanged in the README."""

from __future__ import annotations

import json
from pathlib import Path

from fovit_robot.experiment import ExperimentConfig, format_markdown

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "docs" / "results"


def _published() -> tuple[dict, str]:
    blob = json.loads((RESULTS / "table3.json").read_text())
    return blob, (RESULTS / "table3.md").read_text()


def test_table3_markdown_is_regenerated_from_its_json() -> None:
    """A hand edit of table3.md (or a json from other settings) would make the two disagree."""
    blob, markdown = _published()
    config = ExperimentConfig.from_dict(blob["settings"])
    assert format_markdown(blob["rows"], blob["tasks"], blob["variants"], config) == markdown
    settings = json.loads((RESULTS / "table3_experiment.json").read_text())["config"]
    assert settings == blob["settings"]


def test_readme_shows_the_published_table3_verbatim() -> None:
    _, markdown = _published()
    heading, body = markdown.split("\n", 1)
    assert heading == "# Table III at CPU scale"
    assert body.strip() in (ROOT / "README.md").read_text(), (
        "README's Table III differs from docs/results/table3.md: paste the file's body (without "
        "its heading) into the README's 'Table III at CPU scale' section"
    )


def test_every_row_is_a_consistent_cell() -> None:
    blob, _ = _published()
    keys = [(r["task"], r["variant"], r["condition"]) for r in blob["rows"]]
    assert len(keys) == len(set(keys))
    for row in blob["rows"]:
        assert row["task"] in blob["tasks"] and row["variant"] in blob["variants"]
        assert 0 <= row["successes"] <= row["episodes"] == blob["settings"]["eval_episodes"]
        assert abs(row["success_rate"] - row["successes"] / row["episodes"]) < 1e-9
        assert row["ci_low"] <= row["success_rate"] <= row["ci_high"]
        assert row["cpu_minutes"] <= blob["settings"]["budget_cpu_min"] * 1.05

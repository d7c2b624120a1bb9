"""Published Table III (docs/results): what the grid wrote, linked from the README and its page."""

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


def test_the_readme_and_the_table3_page_link_the_published_table_and_copy_none_of_it() -> None:
    """The generated table lives in one place: the README and docs/table3.md link it (and the
    site builds it as a page of its own), so no copy can go stale."""
    _, markdown = _published()
    heading, body = markdown.split("\n", 1)
    assert heading == "# Table III at CPU scale"
    # data rows (a header such as "| task | fov-unet | ..." may well stand in other tables)
    rows = [row for row in body.splitlines() if row.startswith("| ") and any(map(str.isdigit, row))]
    assert len(rows) >= 4, "the published table has no rows"
    readme = (ROOT / "README.md").read_text()
    page = (ROOT / "docs" / "table3.md").read_text()
    assert "](docs/results/table3.md)" in readme and "](docs/table3.md)" in readme
    assert "](results/table3.md)" in page
    for name, text in (("README.md", readme), ("docs/table3.md", page)):
        copied = [row for row in rows if row in text]
        assert not copied, f"{name} copies rows of docs/results/table3.md: {copied[:2]}; link it"
    index = (ROOT / "docs" / "index.md").read_text()
    assert "results/table3" in index.split("```{toctree}", 1)[1], "the site leaves the table out"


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

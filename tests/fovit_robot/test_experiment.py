"""python -m fovit_robot.experiment end to end on a tiny budget: every stage, results, resume."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from fovit_robot.experiment import CONDITIONS, ExperimentConfig, format_markdown, plan_stages

pytestmark = [pytest.mark.sim, pytest.mark.slow]

TINY = [
    "--tasks", "cube_transfer", "--variants", "coarse", "fov-unet", "--budget-cpu-min", "0.01",
    "--demos", "2", "--image-size", "48", "64", "--gaze-steps", "1", "--eval-episodes", "1",
    "--eval-max-steps", "2", "--set", "depth=1", "qformer_layers=1", "--batch", "2",
    "--warmup", "1", "--checkpoint-every", "2",
]  # fmt: skip


def _run(out: Path, *extra: str) -> subprocess.CompletedProcess:
    command = [sys.executable, "-m", "fovit_robot.experiment", "--out", str(out), *TINY, *extra]
    return subprocess.run(command, capture_output=True, text=True, timeout=900)


def test_plan_orders_dependencies_first() -> None:
    stages = plan_stages(["CubeTransfer"], ["fine", "fov-unet"])
    ids = [s.id for s in stages]
    assert ids[:2] == ["record.CubeTransfer", "gaze.CubeTransfer"]
    for stage in stages:
        assert all(ids.index(dep) < ids.index(stage.id) for dep in stage.deps)
    unet = next(s for s in stages if s.id == "train.CubeTransfer.fov-unet")
    assert "gaze.CubeTransfer" in unet.deps
    fine = next(s for s in stages if s.id == "train.CubeTransfer.fine")
    assert "gaze.CubeTransfer" not in fine.deps
    assert len(stages) == 2 + 2 * (1 + len(CONDITIONS))


def test_config_validates() -> None:
    with pytest.raises(ValueError, match="budget_cpu_min"):
        ExperimentConfig(budget_cpu_min=0)
    with pytest.raises(ValueError, match="eval_episodes"):
        ExperimentConfig(eval_episodes=0)


def test_markdown_shows_paper_beside_missing_cells() -> None:
    text = format_markdown([], ["CubeTransfer"], ["fine", "fov-unet"], ExperimentConfig())
    assert "| CubeTransfer | standard | - (72%) | - (100%) |" in text
    assert "| CubeTransfer | distractors | - (46%) | - (66%) |" in text


def test_tiny_grid_end_to_end_and_resume(tmp_path: Path) -> None:
    out = tmp_path / "grid"
    first = _run(out, "--results", str(tmp_path / "docs"))
    assert first.returncode == 0, first.stdout[-3000:] + first.stderr[-3000:]
    blob = json.loads((out / "results" / "table3.json").read_text())
    rows = blob["rows"]
    assert {(r["variant"], r["condition"]) for r in rows} == {
        (v, c) for v in ("coarse", "fov-unet") for c in CONDITIONS
    }
    for row in rows:
        assert row["task"] == "CubeTransfer" and row["episodes"] == 1
        assert 0 <= row["successes"] <= row["episodes"]
        assert row["steps"] >= 1
        # The budget ends training: at most one step past it.
        assert row["cpu_minutes"] <= 0.01 + row["ms_per_step"] / 60000 * 1.5
        assert row["paper_success_rate"] in (0.98, 0.76, 1.0, 0.66)
    unet = [r for r in rows if r["variant"] == "fov-unet"]
    assert all(r["gaze_unet_cpu_minutes"] > 0 for r in unet)
    for name in ("table3.json", "table3.md", "table3.png"):
        assert (tmp_path / "docs" / name).stat().st_size > 0
    assert (out / "results" / "table3.png").read_bytes()[:4] == b"\x89PNG"

    stage_files = {p.name: p.stat().st_mtime_ns for p in (out / "stages").iterdir()}
    assert len(stage_files) == 8
    # Each stage called its function; its log and record hold the equivalent command line.
    trained = json.loads((out / "stages" / "train.CubeTransfer.coarse.json").read_text())
    [command] = trained["commands"]
    assert command.startswith("python -m fovit_robot.train --data ")
    assert f"$ {command}\n" in (out / "logs" / "train.CubeTransfer.coarse.log").read_text()
    again = _run(out)
    assert again.returncode == 0, again.stderr[-3000:]
    assert "8/8 stages done; 0 to run" in again.stdout
    assert {p.name: p.stat().st_mtime_ns for p in (out / "stages").iterdir()} == stage_files

    # A stage killed before it wrote its record runs again; the finished training it finds is
    # kept, not restarted or stepped further.
    train_log = out / "CubeTransfer" / "coarse" / "train" / "log.jsonl"
    logged = train_log.read_text()
    (out / "stages" / "train.CubeTransfer.coarse.json").unlink()
    third = _run(out)
    assert third.returncode == 0, third.stdout[-3000:] + third.stderr[-3000:]
    assert "7/8 stages done; 1 to run" in third.stdout
    assert train_log.read_text() == logged
    assert (
        json.loads((out / "stages" / "train.CubeTransfer.coarse.json").read_text())["commands"]
        == []
    )  # nothing called: the run's export was there

    changed = _run(out, "--lr", "0.001")
    assert changed.returncode == 2
    assert "lr: 0.0003 -> 0.001" in changed.stderr


def test_published_results_keep_the_rows_of_other_tasks(tmp_path: Path) -> None:
    """A later grid that runs only new tasks into a new folder must not drop the published rows
    of the tasks an earlier grid finished; results of other settings are refused."""
    from fovit_robot.experiment import Experiment

    publish = tmp_path / "docs"
    publish.mkdir()
    config = ExperimentConfig(budget_cpu_min=1.0)
    earlier = {"task": "CubeTransfer", "variant": "coarse", "condition": "standard",
               "episodes": 50, "successes": 14, "success_rate": 0.28, "ci_low": 0.17,
               "ci_high": 0.42, "steps": 1640, "cpu_minutes": 1.0, "ms_per_step": 1.0}  # fmt: skip
    blob = {"settings": config.to_dict(), "tasks": ["CubeTransfer"], "variants": ["coarse"],
            "rows": [earlier]}  # fmt: skip
    (publish / "table3.json").write_text(json.dumps(blob))
    later = Experiment(tmp_path / "grid", config, publish=publish)
    later.open()
    assert later.published_settings() == config.to_dict()
    later.write_results(["ThreadNeedle"], ["coarse", "fine"])  # nothing finished yet
    merged = json.loads((publish / "table3.json").read_text())
    assert merged["rows"] == [earlier]
    assert merged["tasks"] == ["CubeTransfer", "ThreadNeedle"]
    assert merged["variants"] == ["coarse", "fine"]
    text = (publish / "table3.md").read_text()
    assert "| CubeTransfer | standard | **28%**" in text and "| ThreadNeedle | standard |" in text
    # The grid's own results folder holds only its own tasks.
    own = json.loads((tmp_path / "grid" / "results" / "table3.json").read_text())
    assert own["rows"] == [] and own["tasks"] == ["ThreadNeedle"]

    result = subprocess.run(
        [sys.executable, "-m", "fovit_robot.experiment", "--out", str(tmp_path / "g2"),
         "--tasks", "ThreadNeedle", "--budget-cpu-min", "2", "--results", str(publish), "--plan"],
        capture_output=True, text=True, timeout=300,
    )  # fmt: skip
    assert result.returncode == 2 and "other settings" in result.stderr
    assert not (tmp_path / "g2").exists()  # refused before anything is written


def test_plan_of_the_arms_orders_dependencies_first() -> None:
    config = ExperimentConfig(
        seed_tasks=("CubeTransfer",), extra_seeds=(1, 2), mae_tasks=("CubeTransfer",),
        matched_task="CubeTransfer",
    )  # fmt: skip
    stages = plan_stages(["CubeTransfer", "ThreadNeedle"], ["fine", "fov-unet"], config)
    ids = [s.id for s in stages]
    assert len(ids) == len(set(ids))
    for stage in stages:
        assert all(ids.index(dep) < ids.index(stage.id) for dep in stage.deps)
    trains = [s.id for s in stages if s.kind == "train"]
    assert trains[:2] == ["train.CubeTransfer.fine", "train.CubeTransfer.fov-unet"]
    assert "train.CubeTransfer.fov-unet.seed2" in trains and "train.ThreadNeedle.fine" in trains
    assert "train.ThreadNeedle.fine.mae" not in trains  # MAE only where asked
    mae = next(s for s in stages if s.id == "train.CubeTransfer.fov-unet.mae")
    assert "mae.pretraining.foveated" in mae.deps and "gaze.CubeTransfer" in mae.deps
    matched = next(s for s in stages if s.id == "train.CubeTransfer.fov-unet.matched")
    assert "train.CubeTransfer.fine.matched" in matched.deps  # it trains for fine's steps
    assert {s.id for s in stages if s.kind == "mae"} == {
        "mae.pretraining.fine", "mae.pretraining.foveated"
    }  # fmt: skip
    assert "eval.CubeTransfer.fine.seed1.distractors" in ids
    # The default arm's ids are those of a grid without arms: such grids resume as they were.
    plain = [s.id for s in plan_stages(["CubeTransfer"], ["fine", "fov-unet"])]
    assert all(i in ids for i in plain)
    with pytest.raises(ValueError, match="extra_seeds"):
        ExperimentConfig(extra_seeds=(0,))
    with pytest.raises(ValueError, match="overlaps the evaluation seeds"):
        ExperimentConfig(mae_seed_base=100_010)


def test_tiny_grid_with_mae_pretraining_and_a_step_matched_cell(tmp_path: Path) -> None:
    from fovit_robot import list_tasks

    out = tmp_path / "grid"
    extra = [
        "--mae-tasks", "CubeTransfer", "--mae-budget-cpu-min", "0.005", "--mae-frame-episodes",
        "1", "--matched-task", "CubeTransfer", "--matched-budget-cpu-min", "0.02", "--variants",
        "fine", "fov-unet",
    ]  # fmt: skip
    command = [sys.executable, "-m", "fovit_robot.experiment", "--out", str(out), *TINY, *extra]
    done = subprocess.run(command, capture_output=True, text=True, timeout=1500)
    assert done.returncode == 0, done.stdout[-3000:] + done.stderr[-3000:]
    rows = json.loads((out / "results" / "table3.json").read_text())["rows"]
    assert {(r["variant"], r["arm"]) for r in rows} == {
        (v, a) for v in ("fine", "fov-unet") for a in ("", "matched", "mae")
    }
    for row in rows:
        assert row["pretraining"] == ("mae" if row["arm"] == "mae" else "none")
        assert row["train_seed"] == 0
        assert row["code_revision"] is None or len(row["code_revision"].split("+")[0]) == 40
    by = {(r["variant"], r["arm"], r["condition"]): r for r in rows}
    # fov-unet's matched cell trained for exactly the steps fine reached in its longer budget.
    fine_steps = by[("fine", "matched", "standard")]["steps"]
    assert by[("fov-unet", "matched", "standard")]["steps"] == fine_steps
    assert by[("fine", "matched", "standard")]["budget_cpu_min"] == 0.02
    assert by[("fine", "mae", "standard")]["mae_steps"] >= 1
    fine_mae = json.loads(
        (out / "CubeTransfer" / "fine" / "mae" / "train" / "run.json").read_text()
    )
    assert fine_mae["vit_lr"] == 1e-5 and fine_mae["seed"] == 0
    frames = list((out / "pretraining" / "frames").glob("*.png"))
    assert {f.name.split("_ep")[0] for f in frames} == set(list_tasks())  # all six tasks
    text = (out / "results" / "table3.md").read_text()
    assert "## With MAE pretraining" in text and "## Step-matched" in text
    assert "| fov-unet, fine's steps | " + str(fine_steps) in text


def test_markdown_of_the_seed_arms_gives_each_seed_its_mean_and_range() -> None:
    config = ExperimentConfig(seed_tasks=("CubeTransfer",), extra_seeds=(1, 2))
    rows = [
        {"task": "CubeTransfer", "variant": "fine", "condition": "standard", "arm": arm,
         "success_rate": rate, "ci_low": rate - 0.1, "ci_high": rate + 0.1, "steps": 10,
         "ms_per_step": 1.0}
        for arm, rate in (("", 0.5), ("seed1", 0.3), ("seed2", 0.4))
    ]  # fmt: skip
    text = format_markdown(rows, ["CubeTransfer"], ["fine"], config)
    assert "| CubeTransfer | standard | **50%** [40%, 60%] (72%) |" in text  # seed 0 is the table
    line = next(x for x in text.splitlines() if x.startswith("| CubeTransfer | standard | fine |"))
    assert line.endswith("| 40% | 30%-50% |") and "30% [20%, 40%]" in line
    missing = next(
        x for x in text.splitlines() if x.startswith("| CubeTransfer | distractors | fine |")
    )
    assert missing.endswith("| - | - | - | - | - |")

"""The grid's stages call the trainers' typed APIs; the command line each stage logs is the same
call (its parse through the stage's own CLI gives the same config)."""

from __future__ import annotations

import json
import shlex
from pathlib import Path

import pytest

from fovit_robot.experiment import (
    ARM_MAE,
    ARM_MATCHED,
    PATTERN_OF,
    Experiment,
    ExperimentConfig,
    Stage,
    plan_stages,
)

CONFIG = ExperimentConfig(
    budget_cpu_min=3.0, policy_overrides=("depth=1", "qformer_layers=1"), eval_max_steps=2,
    seed_tasks=("CubeTransfer",), extra_seeds=(2,), mae_tasks=("CubeTransfer",),
    matched_task="CubeTransfer", matched_budget_cpu_min=7.0,
)  # fmt: skip
FINE_STEPS = 77  # what the matched arm's fine stage recorded


@pytest.fixture
def grid(tmp_path: Path) -> Experiment:
    experiment = Experiment(tmp_path / "grid", CONFIG)
    experiment.open()
    record = experiment.stage_file(f"train.CubeTransfer.fine.{ARM_MATCHED}")
    record.parent.mkdir(parents=True)
    record.write_text(json.dumps({"result": {"steps": FINE_STEPS}}))
    return experiment


def _parsed(words: list[str], prog: str) -> list[str]:
    line = shlex.join(words)
    assert line.startswith(prog + " ")
    return shlex.split(line)[len(prog.split()) :]


def test_each_policy_stage_logs_the_command_of_its_config(grid: Experiment) -> None:
    from fovit_robot import train

    stages = plan_stages(["CubeTransfer"], ["fine", "fov-unet"], CONFIG)
    trains = [s for s in stages if s.kind == "train"]
    assert {s.arm for s in trains} == {"", "seed2", ARM_MATCHED, ARM_MAE}
    for stage in trains:
        cfg = grid.policy_config(stage)
        args = train.build_parser().parse_args(
            _parsed(train.train_command(cfg), "python -m fovit_robot.train")
        )
        assert train.train_config(args) == cfg
        assert cfg.out == str(grid.train_dir("CubeTransfer", stage.variant, stage.arm))
        assert cfg.resume and cfg.time_clock == "cpu" and cfg.overrides == {
            "depth": 1, "qformer_layers": 1
        }  # fmt: skip
        assert cfg.seed == (2 if stage.arm == "seed2" else 0)
        assert (cfg.gaze_model is not None) == (stage.variant == "fov-unet")
        if stage.arm == ARM_MATCHED and stage.variant == "fov-unet":  # fine's steps
            assert (cfg.steps, cfg.schedule, cfg.time_limit_min) == (FINE_STEPS, "steps", None)
        else:  # the budget ends the run, the schedule spans it
            budget = 7.0 if stage.arm == ARM_MATCHED else 3.0
            assert (cfg.schedule, cfg.time_limit_min) == ("time", budget)
        if stage.arm == ARM_MAE:
            encoder = grid.encoder_file(PATTERN_OF[stage.variant])
            assert (cfg.vit_weights, cfg.resolved_vit_lr()) == (str(encoder), 1e-5)
        else:
            assert cfg.vit_weights is None and cfg.resolved_vit_lr() == CONFIG.lr


def test_the_gaze_and_mae_stages_log_the_commands_of_their_configs(grid: Experiment) -> None:
    from fovit.mae import TrainConfig
    from fovit.mae.cli import _parser, train_command
    from fovit_robot.gaze.__main__ import build_parser
    from fovit_robot.gaze.__main__ import train_command as gaze_command
    from fovit_robot.gaze.__main__ import train_config as gaze_config

    cfg = grid.gaze_config("CubeTransfer")
    args = build_parser().parse_args(_parsed(gaze_command(cfg), "python -m fovit_robot.gaze"))
    assert gaze_config(args) == cfg and not cfg.resume
    assert (cfg.steps, cfg.batch_size, cfg.lr) == (CONFIG.gaze_steps, CONFIG.gaze_batch, 6e-4)
    (grid.gaze_dir("CubeTransfer") / "run.json").parent.mkdir(parents=True)
    (grid.gaze_dir("CubeTransfer") / "run.json").write_text("{}")
    assert grid.gaze_config("CubeTransfer").resume  # a started run resumes

    cfg = grid.mae_config("foveated")
    options = vars(_parser().parse_args(_parsed(train_command(cfg), "python -m fovit.mae")))
    assert options.pop("command") == "train"
    assert TrainConfig(**options) == cfg
    assert (cfg.time_limit_min, cfg.time_clock, cfg.schedule, cfg.threads) == (
        CONFIG.mae_budget_cpu_min, "cpu", "time", 1
    )  # fmt: skip


def test_an_eval_stage_calls_evaluate_policy_and_records_its_command(
    grid: Experiment, monkeypatch, capsys
) -> None:
    from fovit_robot import eval as evaluation

    calls = []

    def fake_evaluate(policy, task, episodes, **kwargs):
        calls.append((policy, task, episodes, kwargs))
        episodes_done = [evaluation.EpisodeResult(100_000 + i, i == 0, 1, 5) for i in range(2)]
        return evaluation.EvalResult(task, kwargs["distractors"], 3, episodes_done)

    monkeypatch.setattr(evaluation, "evaluate_policy", fake_evaluate)
    stage = Stage("eval", "CubeTransfer", "fine", "distractors", "seed2")
    record = grid.run_stage(stage)
    run = grid.train_dir("CubeTransfer", "fine", "seed2")
    assert calls == [(run, "CubeTransfer", CONFIG.eval_episodes,
                      {"seed_base": 100_000, "distractors": True, "max_steps": 2})]  # fmt: skip
    target = grid.eval_file("CubeTransfer", "fine", "distractors", "seed2")
    saved = json.loads(target.read_text())
    assert (saved["successes"], saved["episodes"], len(saved["per_episode"])) == (1, 2, 2)
    assert record["result"] == saved
    assert json.loads(grid.stage_file(stage.id).read_text()) == record
    [command] = record["commands"]
    assert f"$ {command}" in capsys.readouterr().out  # printed into the stage's log
    args = evaluation.build_parser().parse_args(
        _parsed(shlex.split(command), "python -m fovit_robot.eval")
    )
    assert (Path(args.run), args.task, args.episodes, args.distractors) == (
        run, "CubeTransfer", CONFIG.eval_episodes, True
    )  # fmt: skip
    assert (args.seed_base, args.max_steps, Path(args.json)) == (100_000, 2, target)

"""The run skeleton shared by the three trainers: existing runs, resume, changed settings, logs.

Engine-level tests use a tiny linear model; trainer-level ones run the MAE, gaze and policy
trainers on tiny configs (a few seconds each).
"""

from __future__ import annotations

import dataclasses
import json
import warnings
from pathlib import Path

import pytest
import torch
from torch import nn

from fovit import mae, training
from fovit.training import (
    CheckpointManager,
    ResumeRules,
    RunError,
    RunFolder,
    WarmupCosine,
    read_jsonl,
)

# --------------------------------------------------------------------------------------------------
# Engine: RunFolder and ResumeRules
# --------------------------------------------------------------------------------------------------

RULES = ResumeRules(steps="steps", lrs=("lr",), free=("log_every",), model=("model",))


def _tiny_run(directory: Path, steps: int, lr: float, *, resume: bool, **changes) -> dict:
    """Train a linear model with warm-up + cosine; returns {step: lr used at that step}."""
    run = RunFolder(directory, resume=resume)
    settings = {"steps": steps, "lr": lr, "seed": 0, "log_every": 1, "model": {"width": 4}}
    settings.update(changes)
    run.check_settings(settings, RULES)
    torch.manual_seed(0)
    model = nn.Linear(settings["model"]["width"], 1)
    optimizer = torch.optim.SGD(model.parameters(), lr=lr)
    scheduler = training.cosine_schedule(optimizer, 2, steps)
    manager = CheckpointManager(
        run.checkpoint_dir, every=1, model=model, optimizer=optimizer, scheduler=scheduler
    )
    start = run.restore(manager)
    run.write_settings(settings)
    log = training.JsonlLogger(directory / "log.jsonl")
    used = {}
    for step in range(start + 1, steps + 1):
        used[step] = optimizer.param_groups[0]["lr"]
        loss = model(torch.ones(2, settings["model"]["width"])).square().mean()
        training.optimizer_step(loss, optimizer, training.grad_scaler("cpu"), scheduler=scheduler)
        log.log(step=step, lr=used[step])
        manager.maybe_save(step, final=step == steps, **run.checkpoint_extra())
    log.close()
    return used


@pytest.mark.parametrize(
    "artefact",
    ["run.json", "log.jsonl", "evals.jsonl", "policy.safetensors", "checkpoints/step_00000001.pt",
     "checkpoints/.step_00000001.safetensors.x1y2.tmp"],
)  # fmt: skip
def test_every_run_artefact_marks_an_existing_run(tmp_path, artefact):
    (tmp_path / artefact).parent.mkdir(parents=True, exist_ok=True)
    (tmp_path / artefact).write_text("{}")
    shown = artefact.split("/")[0] + ("/" if "/" in artefact else "")
    with pytest.raises(RunError, match=f"already holds a run \\({shown}\\): pass --resume"):
        RunFolder(tmp_path, resume=False, logs=("log.jsonl", "evals.jsonl"),
                  exports=("policy.safetensors",))  # fmt: skip


def test_resume_with_nothing_to_resume_says_so(tmp_path, capsys):
    assert _tiny_run(tmp_path / "run", 3, 0.1, resume=True)  # trains from step 1
    assert "nothing to resume in" in capsys.readouterr().err
    assert RunFolder(tmp_path / "empty", resume=False).mode == "new"


def test_a_run_stopped_before_its_first_checkpoint_restarts_cleanly(tmp_path, capsys):
    run = tmp_path / "run"
    run.mkdir()
    (run / "run.json").write_text("{}")
    (run / "log.jsonl").write_text("".join(json.dumps({"step": s}) + "\n" for s in (1, 2, 3)))
    with pytest.raises(RunError, match="already holds a run \\(run.json, log.jsonl\\)"):
        _tiny_run(run, 4, 0.1, resume=False)
    _tiny_run(run, 4, 0.1, resume=True)
    assert "has no checkpoint yet" in capsys.readouterr().err
    assert [r["step"] for r in read_jsonl(run / "log.jsonl")] == [1, 2, 3, 4]  # no duplicates

    exported = tmp_path / "exported"
    exported.mkdir()
    (exported / "policy.safetensors").write_bytes(b"weights")
    (exported / "log.jsonl").write_text("")
    with pytest.raises(RunError, match="holds policy.safetensors but no checkpoint"):
        RunFolder(exported, resume=True, exports=("policy.safetensors",))


def test_resume_drops_log_rows_after_the_checkpoint(tmp_path):
    _tiny_run(tmp_path, 5, 0.1, resume=False)
    manager = CheckpointManager(tmp_path / "checkpoints")
    for path in manager.checkpoints()[-1:]:
        path.unlink()  # as if killed after logging step 5, before its checkpoint
    _tiny_run(tmp_path, 5, 0.1, resume=True)
    assert [r["step"] for r in read_jsonl(tmp_path / "log.jsonl")] == [1, 2, 3, 4, 5]


def test_more_steps_and_a_new_lr_replan_the_schedule(tmp_path):
    first = _tiny_run(tmp_path, 10, 0.1, resume=False)
    assert first[10] == pytest.approx(0.1 * WarmupCosine(2, 10)(9))
    extended = _tiny_run(tmp_path, 14, 0.5, resume=True)
    assert list(extended) == [11, 12, 13, 14]
    for step, lr in extended.items():  # the schedule of a 14-step run, at the new lr
        assert lr == pytest.approx(0.5 * WarmupCosine(2, 14)(step - 1)) and lr > 0
    settings = json.loads((tmp_path / "run.json").read_text())
    assert settings["steps"] == 14 and settings["lr"] == 0.5
    assert settings["resumed"] == [{"step": 10, "changed": {"steps": [10, 14], "lr": [0.1, 0.5]}}]
    assert _tiny_run(tmp_path, 14, 0.5, resume=True) == {}  # finished: nothing more to do


def test_refused_changes_are_named_with_old_and_new_values(tmp_path):
    _tiny_run(tmp_path, 4, 0.1, resume=False)
    with pytest.raises(RunError, match="fixed for a run changed \\(seed 0 -> 1\\)"):
        _tiny_run(tmp_path, 4, 0.1, resume=True, seed=1)
    with pytest.raises(RunError, match="the model changed \\(model.width 4 -> 8\\)"):
        _tiny_run(tmp_path, 4, 0.1, resume=True, model={"width": 8})
    with pytest.raises(RunError, match="steps 3 is fewer than the 4 steps done"):
        _tiny_run(tmp_path, 3, 0.1, resume=True)
    with pytest.raises(RunError, match="may change on resume: steps, lr, log_every"):
        _tiny_run(tmp_path, 4, 0.1, resume=True, seed=1)
    assert _tiny_run(tmp_path, 4, 0.1, resume=True, log_every=5) == {}  # free: accepted


def test_a_setting_added_since_a_run_started_is_checked_at_its_old_value(tmp_path):
    """A checkpoint of an older fovit does not record a setting added since: ResumeRules.added
    gives the value every run had before, so the run resumes at that value without a warning
    and refuses another; without it the setting goes unchecked, with a warning."""
    _tiny_run(tmp_path, 4, 0.1, resume=False)  # records no "betas"
    settings = {"steps": 4, "lr": 0.1, "seed": 0, "log_every": 1, "model": {"width": 4}}
    rules = dataclasses.replace(RULES, added={"betas": [0.9, 0.999]})

    def check(betas, rules) -> dict:
        run = RunFolder(tmp_path, resume=True)
        try:
            return run.check_settings({**settings, "betas": betas}, rules)
        finally:
            run.release()

    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert check((0.9, 0.999), rules) == {}
    with pytest.raises(RunError, match=r"changed \(betas \[0.9, 0.999\] -> \[0.5, 0.999\]\)"):
        check((0.5, 0.999), rules)
    with pytest.warns(UserWarning, match="does not record betas"):
        assert check((0.5, 0.999), RULES) == {}


def test_a_damaged_newest_checkpoint_is_skipped_with_a_warning(tmp_path):
    _tiny_run(tmp_path, 4, 0.1, resume=False)  # keeps steps 3 and 4
    newest = tmp_path / "checkpoints" / "step_00000004.safetensors"
    damaged = bytearray(newest.read_bytes())
    damaged[-1] ^= 0x01
    newest.write_bytes(bytes(damaged))
    with pytest.warns(UserWarning, match="skipping checkpoint step_00000004.safetensors"):
        redone = _tiny_run(tmp_path, 4, 0.1, resume=True)
    assert list(redone) == [4]
    for path in CheckpointManager(tmp_path / "checkpoints").checkpoints():
        training.load_checkpoint(path)  # the damaged file was replaced by an intact one


# --------------------------------------------------------------------------------------------------
# The three trainers
# --------------------------------------------------------------------------------------------------

TINY = [
    "vit_depth=1", "width=32", "depth=1", "num_heads=2", "num_queries=4", "qformer_layers=2",
    "timestep_dim=16", "timestep_hidden=32", "image_size=[120,160]",
]  # fmt: skip


@pytest.fixture(scope="module")
def data(tmp_path_factory):
    from fovit_robot.data import make_synthetic_dataset

    return make_synthetic_dataset(
        tmp_path_factory.mktemp("resume") / "data", episodes=3, frames=12, image_size=(120, 160)
    )


def policy_args(data, out, steps=4, lr="1e-3", extra=(), tiny=()):
    return [
        "--data", str(data), "--policy", "fov-act", "--steps", str(steps), "--out", str(out),
        "--batch", "4", "--checkpoint-every", "2", "--log-every", "1", "--lr", lr, *extra,
        "--set", *TINY, *tiny,
    ]  # fmt: skip


def gaze_args(data, out, steps=2, lr="6e-4", extra=()):
    return [
        "train", "--data", str(data), "--steps", str(steps), "--out", str(out), "--batch", "4",
        "--input-size", "48", "64", "--decoder-channels", "8,8,8,8,8", "--checkpoint-every", "1",
        "--lr", lr, *extra,
    ]  # fmt: skip


def mae_args(out, *extra):
    return [
        "train", "--out", str(out), "--size", "vit_tiny", "--depth", "1", "--decoder-width", "32",
        "--decoder-depth", "1", "--decoder-heads", "2", "--batch", "4", "--synthetic-images", "8",
        "--image-size", "96", "--workers", "0", "--log-every", "1", "--device", "cpu", *extra,
    ]  # fmt: skip


def _rows(run: Path, key: str = "loss") -> list[dict]:
    return [r for r in read_jsonl(run / "log.jsonl") if key in r and "event" not in r]


def test_policy_resume_with_more_steps_and_a_new_lr_applies_both(data, tmp_path, capsys):
    """The issue's case: --steps 40 --lr 0.5 --resume on a finished 30-step run trained at lr 0."""
    from fovit_robot.train import PolicyTrainConfig, main

    out = tmp_path / "run"
    assert main(policy_args(data, out, steps=4)) == 0
    assert main(policy_args(data, out, steps=6, lr="0.5", extra=("--resume",))) == 0
    rows = _rows(out)
    assert [r["step"] for r in rows] == [1, 2, 3, 4, 5, 6]
    warmup = json.loads((out / "run.json").read_text())["warmup"]
    for row in rows[4:]:  # logged after the step: the lr of the next step, on a 6-step cosine
        assert row["lr"] == pytest.approx(0.5 * WarmupCosine(warmup, 6)(row["step"]))
        assert row["vit_lr"] == row["lr"]  # --vit-lr defaults to --lr
    assert rows[4]["lr"] > 0.01  # before: 0 (the restored schedule ended at step 4)
    settings = json.loads((out / "run.json").read_text())
    assert settings["steps"] == 6 and settings["lr"] == 0.5 and settings["vit_lr"] == 0.5
    assert settings["resumed"][0]["changed"]["steps"] == [4, 6]
    # One list of settings: the config's fields (less where/how to start and the model's inputs,
    # recorded as "config"), what the run derived, and facts that are not settings.
    config = PolicyTrainConfig(
        data=data, out=out, steps=6, policy="fov-act", batch_size=4, lr=0.5,
        checkpoint_every=2, log_every=1, overrides={"depth": 1},
    )  # fmt: skip
    recorded = config.settings()
    assert set(settings) == {*recorded, "task", "samples", "config", "kind", "params_m", "resumed"}
    derived = {"data", "vit_lr", "warmup", "eval_task", "precision"}
    assert {k: v for k, v in recorded.items() if k not in derived} == {
        k: settings[k] for k in recorded if k not in derived
    }
    capsys.readouterr()

    assert (
        main(policy_args(data, out, steps=6, lr="0.5", extra=("--resume",), tiny=["depth=2"])) == 2
    )
    error = capsys.readouterr().err
    assert "the model changed (config.depth 1 -> 2)" in error and "size mismatch" not in error
    assert main(policy_args(data, out, 6, "0.5", ("--resume", "--batch", "8"))) == 2
    assert "settings fixed for a run changed (batch_size 4 -> 8)" in capsys.readouterr().err


def test_policy_run_stopped_before_its_first_checkpoint(data, tmp_path, capsys):
    from fovit_robot.train import main

    out = tmp_path / "run"
    assert main(policy_args(data, out)) == 0
    reference = [r["loss"] for r in _rows(out)]
    for path in (out / "checkpoints").iterdir():
        path.unlink()  # what a run killed before its first checkpoint leaves: run.json, a log
    (out / "policy.safetensors").unlink()
    assert main(policy_args(data, out)) == 2
    assert "already holds a run (run.json, log.jsonl)" in capsys.readouterr().err
    assert main(policy_args(data, out, extra=("--resume",))) == 0
    assert "starting it again from step 0" in capsys.readouterr().err
    assert [r["step"] for r in _rows(out)] == [1, 2, 3, 4]  # not 1..4 then 1..4
    assert [r["loss"] for r in _rows(out)] == reference

    only_export = tmp_path / "only_export"  # a policy and a log, nothing else
    only_export.mkdir()
    (only_export / "policy.safetensors").write_bytes((out / "policy.safetensors").read_bytes())
    (only_export / "log.jsonl").write_text((out / "log.jsonl").read_text())
    assert main(policy_args(data, only_export)) == 2
    assert "already holds a run (log.jsonl, policy.safetensors)" in capsys.readouterr().err
    assert (only_export / "policy.safetensors").read_bytes() == (
        out / "policy.safetensors"
    ).read_bytes()


def test_policy_resume_falls_back_to_the_newest_intact_checkpoint(data, tmp_path):
    from fovit_robot.train import main

    out = tmp_path / "run"
    assert main(policy_args(data, out)) == 0
    reference = [r["loss"] for r in _rows(out)]
    newest = out / "checkpoints" / "step_00000004.safetensors"
    damaged = bytearray(newest.read_bytes())
    damaged[len(damaged) // 2] ^= 0x04
    newest.write_bytes(bytes(damaged))
    with pytest.warns(UserWarning, match="skipping checkpoint step_00000004.safetensors"):
        assert main(policy_args(data, out, extra=("--resume",))) == 0
    assert [r["loss"] for r in _rows(out)] == reference  # steps 3 and 4 redone exactly
    training.load_checkpoint(newest)


def test_the_three_trainers_refuse_an_existing_run_alike(data, tmp_path):
    from fovit_robot.gaze.train import GazeTrainConfig, train_gaze
    from fovit_robot.train import PolicyTrainConfig, train_policy

    for name in ("mae", "gaze", "policy"):
        (tmp_path / name).mkdir()
        (tmp_path / name / "log.jsonl").write_text('{"step": 1, "loss": 1.0}\n')
    expected = "already holds a run \\(log.jsonl\\): pass --resume to continue it"
    with pytest.raises(RunError, match=expected):
        mae.train(mae.TrainConfig(out=str(tmp_path / "mae"), size="vit_tiny", steps=1))
    with pytest.raises(RunError, match=expected):
        train_gaze(GazeTrainConfig(data=data, out=tmp_path / "gaze", steps=1))
    with pytest.raises(RunError, match=expected):
        train_policy(
            PolicyTrainConfig(data=data, out=tmp_path / "policy", steps=1, policy="fov-act")
        )


def test_gaze_resume_applies_a_new_lr_and_refuses_another_unet(data, tmp_path, capsys):
    from fovit_robot.gaze.__main__ import main
    from fovit_robot.gaze.train import GazeTrainConfig

    out = tmp_path / "gaze"
    assert main(gaze_args(data, out, steps=2)) == 0
    assert main(gaze_args(data, out, steps=3, lr="1e-2", extra=("--resume",))) == 0
    rows = _rows(out)
    assert [r["step"] for r in rows] == [2, 3] and rows[-1]["lr"] == 1e-2
    settings = json.loads((out / "run.json").read_text())
    assert settings["steps"] == 3 and settings["lr"] == 1e-2
    config = GazeTrainConfig(
        data=data, out=out, steps=3, batch_size=4, lr=1e-2, input_size=(48, 64),
        decoder_channels=(8, 8, 8, 8, 8), checkpoint_every=1,
    )  # fmt: skip
    recorded = config.settings(data=str(Path(data).resolve()))
    assert set(settings) == {*recorded, "train_episodes", "val_episodes", "kind", "resumed"}
    assert {k: settings[k] for k in recorded} == recorded  # the config's settings, no other list
    capsys.readouterr()
    changed = gaze_args(data, out, steps=3, extra=("--resume",))
    changed[changed.index("8,8,8,8,8")] = "16,8,8,8,8"
    assert main(changed) == 2
    error = capsys.readouterr().err
    assert "the model changed (decoder_channels [8, 8, 8, 8, 8] -> [16, 8, 8, 8, 8])" in error


def test_mae_resume_extends_the_schedule_and_applies_a_new_lr(tmp_path, capsys):
    out = tmp_path / "mae"
    assert mae.main(mae_args(out, "--steps", "3", "--lr", "1e-3")) == 0
    assert mae.main(mae_args(out, "--steps", "5", "--lr", "1e-2", "--resume")) == 0
    config = json.loads((out / "config.json").read_text())
    assert config["total_steps"] == 5 and config["lr"] == 1e-2 and config["warmup_steps"] == 1
    rows = _rows(out)
    assert [r["step"] for r in rows] == [1, 2, 3, 4, 5]
    for row in rows[3:]:
        assert row["lr"] == pytest.approx(1e-2 * WarmupCosine(1, 5)(row["step"]))
    capsys.readouterr()
    assert mae.main(mae_args(out, "--steps", "5", "--decoder-depth", "2", "--resume")) == 2
    assert "the model changed (mae.decoder_depth 1 -> 2)" in capsys.readouterr().err


def test_resume_rules_name_only_settings_the_trainers_record():
    from fovit_robot import train
    from fovit_robot.gaze import train as gaze_train

    for config, rules, derived in (
        (
            gaze_train.GazeTrainConfig(data="d", out="o", steps=1),
            gaze_train.RESUME_RULES,
            {"train_episodes", "val_episodes"},
        ),
        (
            train.PolicyTrainConfig(data="d", out="o", steps=1, policy="fov-act"),
            train.RESUME_RULES,
            {"task", "samples", "config"},
        ),
    ):
        names = {*config.settings(), *derived}
        for name in (rules.steps, *rules.lrs, *rules.free, *rules.model):
            assert name.split(".")[0] in names, (type(config).__name__, name)


def test_trainer_configs_validate_by_field_and_round_trip():
    from fovit_robot.data.lerobot import KeyMap
    from fovit_robot.gaze.train import GazeTrainConfig
    from fovit_robot.train import PolicyTrainConfig

    keys = KeyMap(image="observation.images.top", gaze=None)
    gaze = GazeTrainConfig(data="d", out="o", steps=2, data_keys=keys, input_size=[48, 64])
    assert gaze.input_size == (48, 64)
    assert GazeTrainConfig.from_dict(json.loads(json.dumps(gaze.to_dict()))) == gaze
    policy = PolicyTrainConfig(
        data="d", out="o", steps=2, policy="fov-act", overrides={"depth": 2}, data_keys=keys
    )
    assert PolicyTrainConfig.from_dict(json.loads(json.dumps(policy.to_dict()))) == policy
    assert {"overrides", "vit_weights", "out", "resume"}.isdisjoint(policy.settings())
    bad = [
        (GazeTrainConfig, {"steps": 0}, ValueError, "GazeTrainConfig: steps must be an int >= 1"),
        (GazeTrainConfig, {"val_fraction": 1.0}, ValueError, "val_fraction must be a number"),
        (GazeTrainConfig, {"decoder_channels": (8, 8)}, ValueError, "decoder_channels must be 5"),
        (GazeTrainConfig, {"data_keys": {"camera": "x"}}, TypeError, "data_keys: .*camera"),
        (PolicyTrainConfig, {"policy": "fov-unet"}, ValueError, "needs --gaze-model"),
        (PolicyTrainConfig, {"gaze_model": "g"}, ValueError, "only for fov-unet"),
        (PolicyTrainConfig, {"time_clock": "gpu"}, ValueError, "time_clock must be one of"),
        (PolicyTrainConfig, {"schedule": "time"}, ValueError, "schedule 'time' needs a time"),
        (PolicyTrainConfig, {"ema_decay": 1.0}, ValueError, "ema_decay must be a number"),
        (PolicyTrainConfig, {"log_every": 0}, ValueError, "log_every must be an int >= 1"),
        (PolicyTrainConfig, {"overrides": ["depth=2"]}, TypeError, "overrides must be a mapping"),
    ]
    for kind, changes, error, message in bad:
        base = {"data": "d", "out": "o", "steps": 1}
        if kind is PolicyTrainConfig:
            base["policy"] = "fov-act"
        with pytest.raises(error, match=message):
            kind(**{**base, **changes})

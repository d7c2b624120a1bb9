"""Training and evaluation CLIs on tiny configs: exact resume, EMA export, errors, sim eval."""

from __future__ import annotations

import json

import pytest
import torch

from fovit.training import RunError, load_checkpoint, read_jsonl

TINY = [
    "vit_depth=1", "width=32", "depth=1", "num_heads=2", "num_queries=4", "qformer_layers=2",
    "timestep_dim=16", "timestep_hidden=32", "image_size=[120,160]",
    'gaze_unet={"input_size":[48,64],"decoder_channels":[8,8,8,8,8]}',
]  # fmt: skip


@pytest.fixture(scope="module")
def data(tmp_path_factory):
    from fovit_robot.data import make_synthetic_dataset

    return make_synthetic_dataset(
        tmp_path_factory.mktemp("train") / "data", episodes=3, frames=12, image_size=(120, 160)
    )


def train_args(data, out, variant="fov-act", steps=4, extra=()):
    return [
        "--data", str(data), "--policy", variant, "--preset", "cpu", "--steps", str(steps),
        "--out", str(out), "--batch", "4", "--checkpoint-every", "2", "--log-every", "1",
        "--lr", "1e-3", *extra, "--set", *TINY,
    ]  # fmt: skip


def test_train_resumes_exactly_and_exports_ema(data, tmp_path):
    from fovit_robot.policy import GazePolicy
    from fovit_robot.train import PolicyTrainConfig, main, train_policy

    out = tmp_path / "run"
    assert main(train_args(data, out)) == 0
    full_log = [r for r in read_jsonl(out / "log.jsonl") if "loss" in r]
    assert [r["step"] for r in full_log] == [1, 2, 3, 4]
    exported = GazePolicy.load(out)
    assert exported.config.variant == "fov-act" and exported.config.width == 32
    # The export holds the EMA weights, not the raw ones.
    checkpoint = load_checkpoint(out / "checkpoints" / "step_00000004.safetensors")
    raw, shadow = checkpoint["state"]["policy"], checkpoint["state"]["ema"]["shadow"]
    name = "flow.final.linear.weight"
    torch.testing.assert_close(exported.state_dict()[name], shadow[name])
    assert not torch.equal(raw[name], shadow[name])

    # Simulate a kill after step 2: drop what came later, resume, and get the same run.
    (out / "checkpoints" / "step_00000004.safetensors").unlink()
    (out / "policy.safetensors").unlink()
    assert main(train_args(data, out, extra=("--resume",))) == 0
    resumed_log = [r for r in read_jsonl(out / "log.jsonl") if "loss" in r]
    assert [r["step"] for r in resumed_log] == [1, 2, 3, 4]
    for before, after in zip(full_log, resumed_log, strict=True):
        assert before["loss"] == after["loss"], (before, after)
    again = GazePolicy.load(out)
    for key, value in exported.state_dict().items():
        torch.testing.assert_close(again.state_dict()[key], value, rtol=0, atol=0)

    with pytest.raises(RunError, match="already holds a run.*--resume"):
        train_policy(PolicyTrainConfig(data=data, out=out, steps=4, policy="fov-act"))


def test_fov_unet_training_needs_a_gaze_model_and_others_refuse_one(data, tmp_path, capsys):
    from fovit_robot.gaze.__main__ import main as gaze_main
    from fovit_robot.policy import GazePolicy
    from fovit_robot.train import main

    assert main(train_args(data, tmp_path / "a", variant="fov-unet")) == 2  # one line each
    assert "needs --gaze-model" in capsys.readouterr().err
    assert main(train_args(data, tmp_path / "b", extra=("--gaze-model", str(tmp_path)))) == 2
    assert "only for fov-unet" in capsys.readouterr().err

    gaze_run = tmp_path / "gaze"
    gaze_args = [
        "train", "--data", str(data), "--steps", "2", "--out", str(gaze_run), "--batch", "4",
        "--input-size", "48", "64", "--decoder-channels", "8,8,8,8,8", "--checkpoint-every", "1",
        "--heatmap-loss", "1e-3",
    ]  # fmt: skip
    assert gaze_main(gaze_args) == 0
    assert gaze_main(gaze_args) == 2  # an existing run: one line on stderr, exit status 2
    assert gaze_main([*gaze_args[:4], "3", *gaze_args[5:], "--resume"]) == 0
    steps = [r["step"] for r in read_jsonl(gaze_run / "log.jsonl") if "loss" in r]
    assert steps == [2, 3]  # logged every 10 steps and at the end: 2 (first run), 3 (resumed)
    meta = json.loads((gaze_run / "run.json").read_text())
    assert meta["val_episodes"] and not set(meta["val_episodes"]) & set(meta["train_episodes"])
    assert gaze_main(["eval", str(gaze_run)]) == 0

    out = tmp_path / "unet_policy"
    main(train_args(data, out, variant="fov-unet", steps=2, extra=("--gaze-model", str(gaze_run))))
    policy = GazePolicy.load(out)
    from fovit_robot.gaze import load_gaze_model

    unet = load_gaze_model(gaze_run)
    for key, value in unet.state_dict().items():  # the frozen UNet travels in the policy file
        torch.testing.assert_close(policy.gaze_model.state_dict()[key], value, rtol=0, atol=0)

    # The UNet's gaze per frame is computed once and kept beside the gaze model: a second run on
    # the same data reads it (equal to computing it again); another dataset gets its own file.
    from fovit_robot.data import EpisodeDataset
    from fovit_robot.train import cached_unet_gaze, compute_unet_gaze

    caches = sorted((gaze_run / "gaze_cache").glob("*.safetensors"))
    assert len(caches) == 1
    dataset = EpisodeDataset(data, policy.config.chunk_size, image_dtype="uint8", progress=False)
    key = policy.config.image_key
    fresh = compute_unet_gaze(unet, dataset, key, torch.device("cpu"))
    stamp = caches[0].stat().st_mtime_ns
    kept = cached_unet_gaze(gaze_run, unet, dataset, key, torch.device("cpu"))
    torch.testing.assert_close(kept, fresh, rtol=0, atol=0)
    assert caches[0].stat().st_mtime_ns == stamp  # read, not rewritten
    subset = EpisodeDataset(
        data, policy.config.chunk_size, episodes=[0, 1], image_dtype="uint8", progress=False
    )
    assert cached_unet_gaze(gaze_run, unet, subset, key, torch.device("cpu")).shape == (
        len(subset),
        2,
    )
    assert len(list((gaze_run / "gaze_cache").glob("*.safetensors"))) == 2
    caches[0].write_bytes(b"damaged")  # a damaged cache is recomputed, not trusted
    again = cached_unet_gaze(gaze_run, unet, dataset, key, torch.device("cpu"))
    torch.testing.assert_close(again, fresh, rtol=0, atol=0)


@pytest.mark.parametrize("source", ["timm", "fovit_mae_export"])
def test_pretrained_vit_weights_train_at_their_own_lr_and_reload(data, tmp_path, source):
    import fovit
    from fovit_robot.policy import GazePolicy
    from fovit_robot.train import main

    if source == "timm":
        timm = pytest.importorskip("timm")
        from safetensors.torch import save_file

        model = timm.create_model("vit_tiny_patch16_224", pretrained=False, depth=1)
        weights = tmp_path / "vit_tiny.safetensors"  # a 14 x 14 grid, resampled onto foveated
        save_file({k: v.contiguous() for k, v in model.state_dict().items()}, str(weights))
        expected = fovit.from_timm(weights, "foveated")
    else:  # an MAE encoder has a final norm, the policy's own ViT has none
        from fovit.mae import MAE

        encoder = MAE("vit_tiny", "foveated", decoder_width=32, decoder_depth=1,
                      decoder_heads=2, depth=1).encoder  # fmt: skip
        weights = tmp_path / "encoder.safetensors"
        encoder.save(weights)
        expected = encoder
    out = tmp_path / "run"
    extra = ("--vit-weights", str(weights), "--vit-lr", "1e-5")
    assert main(train_args(data, out, steps=2, extra=extra)) == 0
    run = json.loads((out / "run.json").read_text())
    assert run["vit_lr"] == 1e-5 and run["lr"] == 1e-3
    assert run["config"]["vit_options"]["final_norm"] is True
    logged = [r for r in read_jsonl(out / "log.jsonl") if "loss" in r]
    assert any(r["lr"] > 0 for r in logged)
    assert all(r["vit_lr"] == pytest.approx(r["lr"] * 1e-2) for r in logged)
    policy = GazePolicy.load(out)  # rebuilt from its own file, the weights file is not read
    weights.unlink()
    again = GazePolicy.load(out)
    assert again.vit.config == policy.vit.config and policy.vit.config.final_norm
    assert policy.vit.config.class_token == (source == "timm")
    # two steps at 1e-5 (EMA of them) leave the pretrained weights close to where they started
    torch.testing.assert_close(policy.vit.pos_embed, expected.pos_embed, atol=1e-3, rtol=0)


@pytest.mark.sim
def test_evaluation_is_seeded_and_writes_video(tmp_path):
    pytest.importorskip("mujoco")
    from fovit_robot.eval import evaluate_policy, wilson_interval
    from fovit_robot.policy import GazePolicy, make_config

    config = make_config(
        "fov-act", "cpu", vit_depth=1, width=32, depth=1, num_heads=2, num_queries=4,
        qformer_layers=2, timestep_dim=16, timestep_hidden=32,
    )  # fmt: skip
    torch.manual_seed(0)
    GazePolicy(config).save(tmp_path / "policy.safetensors")
    video = tmp_path / "eval.mp4"
    first = evaluate_policy(tmp_path, "cube_transfer", 2, max_steps=3, video=video, progress=False)
    second = evaluate_policy(tmp_path, "CubeTransfer", 2, max_steps=3, progress=False)
    assert [e.seed for e in first.episodes] == [100_000, 100_001]
    assert first.episodes == second.episodes  # same seeds, same rollouts
    summary = first.summary()
    assert summary["episodes"] == 2 and len(summary["stage_rates"]) == 4
    assert summary["ci_low"] <= summary["success_rate"] <= summary["ci_high"]
    assert video.stat().st_size > 0
    low, high = wilson_interval(25, 50)
    assert abs(low - 0.366) < 2e-3 and abs(high - 0.634) < 2e-3
    with pytest.raises(ValueError, match="unknown task"):
        evaluate_policy(tmp_path, "CubeTransfr", 1)


def test_state_and_action_sizes_come_from_the_dataset(tmp_path):
    """A 14-D dataset trains without ``--set state_dim=14 action_dim=14``; a size given by hand
    that differs from the data is refused, naming both."""
    from fovit_robot.data import make_synthetic_dataset
    from fovit_robot.policy import GazePolicy
    from fovit_robot.train import main

    data = make_synthetic_dataset(
        tmp_path / "data14", episodes=2, frames=8, image_size=(120, 160), state_dim=14
    )
    out = tmp_path / "run14"
    assert main(train_args(data, out, variant="fine", steps=1)) == 0
    config = json.loads((out / "run.json").read_text())["config"]
    assert (config["state_dim"], config["action_dim"]) == (14, 14)
    assert GazePolicy.load(out).config.state_dim == 14
    with pytest.raises(ValueError, match="dataset's 'observation.state' has 14 values.*is 21"):
        main([*train_args(data, tmp_path / "bad", variant="fine", steps=1), "state_dim=21"])

"""MAE: masking invariants, padding-free loss, every pattern, export/show, bad inputs."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

import fovit
from fovit import images, mae, training
from fovit.mae import MAE
from fovit.patterns import from_boxes, rings

TINY = {"decoder_width": 32, "decoder_depth": 1, "decoder_heads": 2, "depth": 1}


def tiny_mae(pattern="foveated", **kwargs) -> MAE:
    torch.manual_seed(0)
    return MAE("vit_tiny", pattern, **{**TINY, **kwargs})


# -- masking ---------------------------------------------------------------------------------------


def test_masking_keeps_only_valid_tokens_and_counts_per_sample():
    model = tiny_mae()  # 20 tokens, K = 5
    assert model.num_keep == 5
    valid = torch.ones(6, 20, dtype=torch.bool)
    valid[1, 4:] = False  # 4 valid: keep round(1) = 1
    valid[2, 1:] = False  # 1 valid: keep it (nothing left to predict)
    valid[3, :] = False  # none valid: keep nothing
    valid[4, ::2] = False  # 10 valid: keep round(2.5) = 3 (half up)
    valid[5, 2:] = False  # 2 valid: keep 1, predict 1
    for seed in range(20):
        generator = torch.Generator().manual_seed(seed)
        keep_index, keep_valid, visible = model.random_masking(valid, generator)
        assert keep_index.shape == keep_valid.shape == (6, 5)
        assert visible.sum(1).tolist() == [5, 1, 1, 0, 3, 1]
        assert not (visible & ~valid).any()  # never a token without pixels in the image
        for b in range(6):  # the really kept slots name exactly the visible tokens
            kept = set(keep_index[b][keep_valid[b]].tolist())
            assert kept == set(torch.nonzero(visible[b]).flatten().tolist())
    # different noise -> different subsets, on the same device as the input
    draws = {
        tuple(model.random_masking(valid)[2][0].nonzero().flatten().tolist()) for _ in range(8)
    }
    assert len(draws) > 1


@pytest.mark.parametrize("ratio", [0.0, 1.0, -0.2, 1.5])
def test_mask_ratio_outside_open_interval_is_rejected(ratio):
    with pytest.raises(ValueError, match=r"mask_ratio must be in \(0, 1\)"):
        tiny_mae(mask_ratio=ratio)


def test_mask_ratio_that_keeps_nothing_or_everything_is_rejected():
    with pytest.raises(ValueError, match="keeps 0 of the pattern's 20"):
        tiny_mae(mask_ratio=0.99)
    with pytest.raises(ValueError, match="keeps 20 of the pattern's 20"):
        tiny_mae(mask_ratio=0.01)
    with pytest.raises(TypeError, match="mask_ratio"):
        tiny_mae(mask_ratio="0.5")
    with pytest.raises(ValueError, match="gaze_std"):
        tiny_mae(gaze_std=-1.0)


def test_forward_loss_is_valid_masked_tokens_only_and_matches_manual():
    model = tiny_mae()
    images_ = torch.randn(4, 3, 288, 288)
    gaze = torch.tensor([[0.0, 0.0], [0.9, 0.9], [-1.0, 0.3], [1.0, -1.0]])
    out = model(images_, gaze)
    valid = out.tokens.valid > 0
    assert (valid.sum(1) < 20)[1:].all()  # off-centre gaze pushes tokens out of the image
    assert torch.equal(out.loss_mask, valid & ~out.visible)
    assert not (out.visible & ~valid).any()
    assert out.visible[0].sum() == 5  # centred, all valid: 5 of 20 visible
    # manual loss: pixel-weighted MSE per token, mean over the loss tokens
    weight = out.pixel_weight.repeat(1, 1, 3)
    per_token = ((out.pred - out.target) ** 2 * weight).sum(-1) / weight.sum(-1).clamp_min(1e-12)
    expected = per_token[out.loss_mask].mean()
    torch.testing.assert_close(out.loss, expected)
    # the pixel weights are the in-image fraction: they average to the token's valid fraction
    torch.testing.assert_close(out.pixel_weight.mean(-1), out.tokens.valid)
    # with norm_pix_loss, predicting each token's mean (0) scores the baseline, ~1 per token
    assert 0.95 < out.baseline.item() <= 1.0


def test_padding_never_enters_targets_or_loss():
    """A constant image at a corner gaze: many tokens are partly padding. With padding weighed out,
    every loss token's target is exactly flat, so the per-token-mean baseline is 0; had the zeros
    entered the normalisation (as upstream), partial tokens would have targets of about +-1."""
    model = tiny_mae()
    flat = torch.full((2, 3, 288, 288), 1.5)
    out = model(flat, torch.tensor([[0.6, 0.6], [-0.7, 0.4]]))
    partial = (out.tokens.valid > 0) & (out.tokens.valid < 1)
    assert partial.any() and (out.loss_mask & partial).any()
    weighted_target = out.target * out.pixel_weight.repeat(1, 1, 3)
    assert weighted_target.abs().max() < 1e-3
    assert out.baseline.item() < 1e-6


SMALL = from_boxes((32, 32), 8, [(0, 0, 16), (0, 16, 16), (16, 0, 16), (16, 16, 16)])


def test_gaze_jitter_in_training_only():
    model = tiny_mae(SMALL, gaze_std=0.25, mask_ratio=0.5)
    x = torch.randn(256, 3, 32, 32)
    out = model.train()(x)
    assert out.gaze.std().item() == pytest.approx(0.25, rel=0.2)
    assert out.gaze.abs().max() <= 1.0
    assert torch.equal(model.eval()(x).gaze, torch.zeros(256, 2))
    assert torch.equal(
        tiny_mae(SMALL, gaze_std=0.0, mask_ratio=0.5).train()(x).gaze, torch.zeros(256, 2)
    )


# -- every pattern ---------------------------------------------------------------------------------

CUSTOM = {
    "custom-rings": lambda: rings(8, [1, 2], [2, 3]),  # 4 + 8 = 12 tokens
    "custom-boxes": lambda: from_boxes((64, 64), 16, [(0, 0, 32), (0, 32, 32), (32, 0, 16)]),
}


@pytest.mark.parametrize("name", fovit.list_patterns() + sorted(CUSTOM))
def test_every_pattern_trains_forward_and_backward(name):
    pattern = CUSTOM[name]() if name in CUSTOM else fovit.get_pattern(name)
    model = tiny_mae(pattern)
    height, width = pattern.canvas
    if height > 512:  # stt's 1280 canvas: a smaller frame, so the periphery is padding
        height = width = 160
    x = torch.randn(2, 3, height, width)
    out = model(x)
    out.loss.backward()
    n = pattern.num_tokens
    assert out.pred.shape == (2, n, 3 * pattern.token_size**2)
    assert torch.isfinite(out.loss) and out.loss_mask.any()
    assert not (out.visible & ~(out.tokens.valid > 0)).any()
    missing = [k for k, p in model.named_parameters() if p.grad is None]
    assert not missing, f"parameters without gradient: {missing}"


def test_no_registers_and_a_sample_without_valid_tokens_stay_finite():
    model = tiny_mae(num_registers=0)
    out = model(torch.randn(2, 3, 64, 64), torch.tensor([[0.0, 0.0], [30.0, 30.0]]))
    assert (out.tokens.valid[1] == 0).all()
    assert torch.isfinite(out.pred).all() and torch.isfinite(out.loss)
    out.loss.backward()


def test_encoder_instance_and_pattern_mismatch():
    vit = fovit.create_vit("vit_tiny", "coarse", depth=1)
    model = MAE(vit, decoder_width=32, decoder_depth=1, decoder_heads=2)
    assert model.pattern == vit.pattern and model.config()["encoder"]["pattern"]["name"] == "coarse"
    with pytest.raises(ValueError, match="differs from the encoder's pattern"):
        MAE(vit, "foveated")
    with pytest.raises(TypeError, match="not a fovit ViT"):
        MAE(torch.nn.Linear(2, 2))
    rebuilt = MAE.from_config(model.config())
    assert rebuilt.config() == model.config()


# -- training, export, show ------------------------------------------------------------------------


def _train_args(flags, out, *extra):
    """``python -m fovit.mae train`` of the tiny MAE (``flags``) on 8 synthetic 96x96 images."""
    return ["train", "--out", str(out), *flags, "--synthetic-images", "8", "--image-size", "96",
            "--workers", "0", *extra]  # fmt: skip


@pytest.fixture(scope="module")
def trained_run(tmp_path_factory, tiny_mae_flags):
    run = tmp_path_factory.mktemp("run")
    pattern = rings(16, [1, 2], [2, 3]).to_dict()  # a small custom pattern from a JSON file
    (run.parent / "pattern.json").write_text(json.dumps(pattern))
    args = _train_args(
        tiny_mae_flags, run, "--pattern", str(run.parent / "pattern.json"), "--steps", "3"
    )
    assert mae.main([*args, "--eval-images", "4"]) == 0
    return run


def test_train_writes_log_config_and_checkpoints(trained_run):
    records = training.read_jsonl(trained_run / "log.jsonl")
    steps = [r for r in records if "loss" in r and "event" not in r]
    assert [r["step"] for r in steps] == [1, 2, 3]
    assert all(np.isfinite(r["loss"]) and r["images_per_s"] > 0 for r in steps)
    assert records[-1]["event"] == "eval" and records[-1]["centred"]["tokens"] > 0
    for gaze in ("centred", "jittered"):
        row = records[-1][gaze]
        assert 0.9 < row["baseline"] <= 1.0 and 0 < row["slot_baseline"] <= row["baseline"] + 1e-6
    config = json.loads((trained_run / "config.json").read_text())
    assert config["lr"] == pytest.approx(1.5e-4 * 4 / 256) and config["total_steps"] == 3
    names = [p.name for p in (trained_run / "checkpoints").iterdir()]
    assert names == ["step_00000003.safetensors"]


def test_eval_command_reports_loss_and_baselines(trained_run, capsys):
    assert mae.main(["eval", str(trained_run), "--images", "6"]) == 0
    printed = capsys.readouterr().out
    result = json.loads(printed.strip().splitlines()[-1])
    assert "per-token-mean baseline" in printed and set(result) == {"centred", "jittered"}
    assert result["centred"]["tokens"] > 0 and np.isfinite(result["centred"]["loss"])


def test_export_round_trip_through_create_vit(trained_run, tmp_path):
    out = tmp_path / "encoder.safetensors"
    assert mae.main(["export", str(trained_run), "--out", str(out)]) == 0
    model = mae.load_mae(trained_run)
    pattern = model.pattern
    vit = fovit.create_vit("vit_tiny", pattern, depth=1, weights=out)
    loaded = fovit.load_vit(out)
    x = torch.randn(2, 3, 96, 96)
    vit.eval(), loaded.eval()
    with torch.no_grad():
        expected = model.encoder(x).features
        torch.testing.assert_close(vit(x).features, expected, rtol=0, atol=0)
        torch.testing.assert_close(loaded(x).features, expected, rtol=0, atol=0)


def test_show_writes_the_figure(trained_run, tmp_path):
    picture = tmp_path / "in.png"
    images.write_image(picture, images.SyntheticImages(1, (120, 160), seed=3).image(0))
    out = tmp_path / "show.png"
    args = ["show", str(trained_run), "--image", str(picture), "--out", str(out)]
    assert mae.main([*args, "--gaze", "0.2", "-0.1"]) == 0
    figure = images.read_image(out)
    height, width = mae.load_mae(trained_run).pattern.canvas
    assert figure.shape[1] == 4 * width + 3 * 6 and figure.shape[0] > height
    assert figure.std() > 10  # a real picture, not a blank canvas
    assert mae.main(["show", str(trained_run), "--out", str(tmp_path / "default.png")]) == 0


def test_checkpoint_from_another_pattern_is_a_clear_error(
    trained_run, tmp_path, capsys, tiny_mae_flags
):
    with pytest.raises(ValueError, match="was trained on pattern 'custom'.*'foveated'"):
        mae.load_mae(trained_run, pattern="foveated")
    assert mae.main(_train_args(tiny_mae_flags, trained_run, "--steps", "3")) == 2
    assert "already holds a run" in capsys.readouterr().err
    with pytest.raises(training.RunError, match="was trained on pattern 'custom'.*'foveated'"):
        mae.train(mae.TrainConfig(out=str(trained_run), pattern="foveated", steps=4, resume=True))
    with pytest.raises(FileNotFoundError, match="no checkpoints"):
        mae.load_mae(tmp_path)
    torch.save({"x": 1}, tmp_path / "foreign.pt")
    with pytest.raises(ValueError, match="foreign.pt' is a .pt file but not an old fovit"):
        mae.load_mae(tmp_path / "foreign.pt")


def test_bad_data_folders(tmp_path, capsys, tiny_mae_flags):
    missing = _train_args(
        tiny_mae_flags, tmp_path / "a", "--data", str(tmp_path / "missing"), "--steps", "1"
    )
    assert mae.main(missing) == 2  # one line, no traceback, before the run folder is made
    err = capsys.readouterr().err
    assert "error: --data" in err and "does not exist" in err and not (tmp_path / "a").exists()
    (tmp_path / "empty").mkdir()
    with pytest.raises(ValueError, match="holds no images"):
        mae.main(
            _train_args(
                tiny_mae_flags, tmp_path / "b", "--data", str(tmp_path / "empty"), "--steps", "1"
            )
        )
    bad_ratio = _train_args(tiny_mae_flags, tmp_path / "c", "--mask-ratio", "1.0", "--steps", "1")
    assert mae.main(bad_ratio) == 2  # one line naming the option
    assert "error: --mask-ratio must be a number > 0.0 and < 1.0" in capsys.readouterr().err

"""MAE from pretrained weights: --init (MAE runs, encoders, timm files), transfer_mae, export."""

from __future__ import annotations

import json

import pytest
import torch

import fovit
from fovit import mae, patterns
from fovit.mae import MAE, TrainConfig, initial_mae, transfer_mae
from fovit.vit import resample_pos_embed

TINY_ARGS = ["--size", "vit_tiny", "--depth", "1", "--decoder-width", "32", "--decoder-depth",
             "1", "--decoder-heads", "2", "--batch", "4", "--synthetic-images", "8",
             "--image-size", "96", "--workers", "0", "--log-every", "1"]  # fmt: skip
GRID = patterns.grid(96, 16)  # 6 x 6 tokens


@pytest.fixture(scope="module")
def grid_run(tmp_path_factory):
    run = tmp_path_factory.mktemp("grid_run")
    pattern_file = run.parent / "grid.json"
    pattern_file.write_text(json.dumps(GRID.to_dict()))
    args = ["train", "--out", str(run), "--pattern", str(pattern_file), "--steps", "2"]
    assert mae.main([*args, *TINY_ARGS]) == 0
    return run


def config(out, **changes) -> TrainConfig:
    base = dict(out=str(out), size="vit_tiny", depth=1, decoder_width=32, decoder_depth=1,
                decoder_heads=2)  # fmt: skip
    return TrainConfig(**{**base, **changes})


def test_init_from_an_mae_run_moves_encoder_and_decoder_onto_the_pattern(grid_run, tmp_path):
    saved = mae.load_mae(grid_run)
    moved = initial_mae(
        config(tmp_path, init=str(grid_run), mask_ratio=0.6), fovit.get_pattern("foveated")
    )
    assert moved.pattern.name == "foveated" and moved.mask_ratio == 0.6
    for key in ("encoder.pos_embed", "decoder_pos"):
        grid_embed = saved.state_dict()[key][0].reshape(6, 6, -1)
        expected = resample_pos_embed(grid_embed, moved.pattern)
        torch.testing.assert_close(moved.state_dict()[key][0], expected)
    for key in ("encoder.blocks.0.attn.qkv.weight", "decoder_pred.weight", "mask_token"):
        torch.testing.assert_close(moved.state_dict()[key], saved.state_dict()[key])
    # on its own pattern the whole MAE is copied, loss for loss
    same = initial_mae(config(tmp_path, init=str(grid_run)), GRID).eval()
    images = torch.randn(2, 3, 96, 96)
    with torch.no_grad():
        generator = torch.Generator().manual_seed(0)
        expected = saved.eval()(images, generator=generator).loss
        generator = torch.Generator().manual_seed(0)
        torch.testing.assert_close(same(images, generator=generator).loss, expected)
    with pytest.raises(ValueError, match="decoder_width 32 in --init vs 64 asked"):
        initial_mae(config(tmp_path, init=str(grid_run), decoder_width=64), GRID)


def test_init_from_a_timm_checkpoint_trains(tmp_path):
    timm = pytest.importorskip("timm")
    from safetensors.torch import save_file

    model = timm.create_model("vit_tiny_patch16_224", pretrained=False, depth=1, img_size=96)
    path = tmp_path / "vit_tiny.safetensors"
    save_file({k: v.contiguous() for k, v in model.state_dict().items()}, str(path))
    run = tmp_path / "run"
    assert (
        mae.main(["train", "--out", str(run), "--init", str(path), "--steps", "1", *TINY_ARGS]) == 0
    )
    assert json.loads((run / "config.json").read_text())["train"]["init"] == str(path)
    start = initial_mae(config(run, init=str(path)), fovit.get_pattern("foveated"))
    reference = fovit.from_timm(path, "foveated")
    torch.testing.assert_close(start.encoder.pos_embed, reference.pos_embed)
    torch.testing.assert_close(start.encoder.registers, reference.registers)
    assert start.encoder.config.class_token and start.num_registers == 1
    with pytest.raises(ValueError, match="depth=2 asked, the checkpoint has 1"):
        initial_mae(config(run, init=str(path), depth=2), fovit.get_pattern("foveated"))


def test_init_from_an_exported_encoder_and_export_onto_a_pattern(grid_run, tmp_path):
    grid_encoder = tmp_path / "grid_encoder.safetensors"
    foveated_encoder = tmp_path / "foveated_encoder.safetensors"
    assert mae.main(["export", str(grid_run), "--out", str(grid_encoder)]) == 0
    args = ["export", str(grid_run), "--out", str(foveated_encoder), "--pattern", "foveated"]
    assert mae.main(args) == 0
    exported = fovit.load_vit(foveated_encoder)
    assert exported.pattern.name == "foveated"
    expected = transfer_mae(mae.load_mae(grid_run), "foveated").encoder
    torch.testing.assert_close(exported.pos_embed, expected.pos_embed)
    start = initial_mae(config(tmp_path, init=str(grid_encoder)), fovit.get_pattern("foveated"))
    torch.testing.assert_close(start.encoder.pos_embed, exported.pos_embed)


def test_transfer_needs_a_uniform_grid_and_the_same_token_size():
    torch.manual_seed(0)
    foveated = MAE(
        "vit_tiny", "foveated", decoder_width=32, decoder_depth=1, decoder_heads=2, depth=1
    )
    with pytest.raises(ValueError, match="needs an MAE on a uniform grid"):
        transfer_mae(foveated, "fine")
    grid = MAE("vit_tiny", GRID, decoder_width=32, decoder_depth=1, decoder_heads=2, depth=1)
    with pytest.raises(ValueError, match="token size 64"):
        transfer_mae(grid, "coarse")
    with pytest.raises(TypeError, match="can change"):
        transfer_mae(grid, "foveated", decoder_width=64)
    # 12 x 12 cells under the 288-pixel canvas: the outer ring's boxes span 4 x 4 cells, where
    # "area" averages all 16 and "bilinear" the middle 4; the fovea's (2/3 of a cell) agree
    fine = MAE("vit_tiny", patterns.grid(192, 16), decoder_width=32, decoder_depth=1,
               decoder_heads=2, depth=1)  # fmt: skip
    area = transfer_mae(fine, "foveated").decoder_pos[0]
    bilinear = transfer_mae(fine, "foveated", resample="bilinear").decoder_pos[0]
    levels = fovit.get_pattern("foveated").levels
    torch.testing.assert_close(area[levels == 0], bilinear[levels == 0])
    assert not torch.allclose(area[levels == 2], bilinear[levels == 2])

"""fovit.from_timm / to_timm: exact on timm's own grid, any pattern, files, errors."""

import pytest
import torch
import torch.nn.functional as F

import fovit
from fovit import patterns
from fovit.images import IMAGENET_MEAN, IMAGENET_STD
from fovit.timm import from_timm, is_timm_checkpoint, to_timm, to_timm_state_dict
from fovit.vit import resample_pos_embed

timm = pytest.importorskip("timm", reason="the timm extra: pip install 'fovit[timm]'")


def randomised(model: torch.nn.Module, seed: int = 0) -> torch.nn.Module:
    """Perturb every parameter (timm starts class tokens at 1e-6, LayerScale at 1e-5, biases at
    0): the comparison then exercises each weight."""
    generator = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        for param in model.parameters():
            param.add_(torch.randn(param.shape, generator=generator) * 0.05)
    return model.eval()


def tiny_timm(name: str = "vit_tiny_patch16_224", **kwargs) -> torch.nn.Module:
    return randomised(timm.create_model(name, pretrained=False, depth=2, **kwargs))


def normalised(raw: torch.Tensor, mean, std) -> torch.Tensor:
    return (raw - torch.tensor(mean).view(1, -1, 1, 1)) / torch.tensor(std).view(1, -1, 1, 1)


@pytest.mark.parametrize(
    "name,kwargs,side,patch",
    [
        ("vit_small_patch16_224", {}, 224, 16),
        ("vit_small_patch14_reg4_dinov2", {"img_size": 126}, 126, 14),
    ],
)
def test_exact_on_the_checkpoints_grid_and_round_trip(name, kwargs, side, patch):
    model = randomised(timm.create_model(name, pretrained=False, **kwargs))
    cfg = model.pretrained_cfg
    vit = from_timm(model, patterns.grid(side, patch)).eval()
    assert vit.num_registers == model.num_prefix_tokens and vit.config.class_token
    assert (vit.config.layer_scale is not None) == ("dinov2" in name)
    raw = torch.rand(2, 3, side, side, generator=torch.Generator().manual_seed(1))
    with torch.no_grad():
        # timm sees its own normalisation (0.5 / 0.5 for vit_small_patch16_224), fovit ImageNet's;
        # a canvas the size of the image at gaze 0 (the default) is the image itself
        expected = model.forward_features(normalised(raw, cfg["mean"], cfg["std"]))
        out = vit(normalised(raw, IMAGENET_MEAN, IMAGENET_STD))
    prefix = model.num_prefix_tokens
    assert out.valid.all()
    torch.testing.assert_close(out.features, expected[:, prefix:], atol=1e-4, rtol=0)
    torch.testing.assert_close(out.registers, expected[:, :prefix], atol=1e-4, rtol=0)

    built = to_timm(vit)  # a fresh timm model fed ImageNet-normalised images
    fresh = timm.create_model(name, pretrained=False, **kwargs).eval()
    assert to_timm(vit, fresh) is fresh  # the original layout, fed its own normalisation
    with torch.no_grad():
        from_built = built.forward_features(normalised(raw, IMAGENET_MEAN, IMAGENET_STD))
        from_fresh = fresh.forward_features(normalised(raw, cfg["mean"], cfg["std"]))
    torch.testing.assert_close(from_built, expected, atol=1e-4, rtol=0)
    torch.testing.assert_close(from_fresh, expected, atol=1e-4, rtol=0)
    assert built.pretrained_cfg["mean"] == pytest.approx(IMAGENET_MEAN)


def test_prefix_positional_embedding_is_folded_into_the_tokens():
    model = tiny_timm(img_size=64)  # no_embed_class=False: pos_embed has a class-token row
    assert not model.no_embed_class
    vit = from_timm(model, pixel_mean=IMAGENET_MEAN, pixel_std=IMAGENET_STD)
    folded = model.cls_token[0, 0] + model.pos_embed[0, 0]
    torch.testing.assert_close(vit.registers[0, 0], folded.detach())
    state = to_timm_state_dict(vit, no_embed_class=False)
    assert torch.count_nonzero(state["pos_embed"][0, 0]) == 0
    torch.testing.assert_close(state["cls_token"][0, 0], folded.detach())


def test_files_and_state_dicts_in_timm_names(tmp_path):
    from safetensors.torch import save_file

    model = tiny_timm(img_size=64, reg_tokens=2, no_embed_class=True, init_values=1e-5)
    state = model.state_dict()
    safetensors_path = tmp_path / "model.safetensors"
    save_file({k: v.contiguous() for k, v in state.items()}, str(safetensors_path))
    pth_path = tmp_path / "checkpoint.pth"
    torch.save({"model": state, "epoch": 3}, pth_path)  # a DeiT / MAE style wrapper
    assert is_timm_checkpoint(safetensors_path) and is_timm_checkpoint(pth_path)
    mean, std = model.pretrained_cfg["mean"], model.pretrained_cfg["std"]
    reference = from_timm(model, "foveated").eval()
    images = torch.randn(2, 3, 200, 260)
    gaze = torch.tensor([[0.0, 0.0], [0.7, -0.4]])
    with torch.no_grad():
        expected = reference(images, gaze).features
    for source in (state, safetensors_path, str(pth_path)):
        vit = from_timm(source, "foveated", pixel_mean=mean, pixel_std=std).eval()
        assert vit.config == reference.config
        with torch.no_grad():
            torch.testing.assert_close(vit(images, gaze).features, expected)
    # create_vit / load_vit recognise the file; the size must agree, the rest comes from it
    made = fovit.create_vit("vit_tiny", "foveated", weights=safetensors_path, depth=2).eval()
    loaded = fovit.load_vit(pth_path, pattern="foveated").eval()
    assert made.config.num_registers == 3 and made.config.layer_scale == 1e-5
    with torch.no_grad():
        torch.testing.assert_close(made(images, gaze).features, loaded(images, gaze).features)
    with pytest.raises(ValueError, match="embed_dim=384 asked, the checkpoint has 192"):
        fovit.create_vit("vit_small", "foveated", weights=safetensors_path, depth=2)
    with pytest.raises(ValueError, match="final_norm=False asked"):
        fovit.create_vit("vit_tiny", "foveated", weights=pth_path, depth=2, final_norm=False)


def test_pixel_normalisation_folds_into_the_patch_embedding():
    model = tiny_timm(img_size=64)
    mean, std = (0.3, 0.5, 0.7), (0.2, 0.25, 0.3)
    vit = from_timm(model.state_dict(), pixel_mean=mean, pixel_std=std).eval()
    raw = torch.rand(1, 3, 64, 64)
    with torch.no_grad():
        expected = model.forward_features(normalised(raw, mean, std))[:, 1:]
        got = vit(normalised(raw, IMAGENET_MEAN, IMAGENET_STD)).features
    torch.testing.assert_close(got, expected, atol=1e-4, rtol=0)


def test_any_pattern_uses_the_padding_mask():
    vit = from_timm(tiny_timm(), "foveated").eval()
    images = torch.randn(1, 3, 240, 320)
    gaze = torch.tensor([[0.95, 0.95]])  # near the corner: many tokens are padding
    tokens = vit.foveator(images, gaze)
    valid = tokens.valid[0] > 0
    assert 0 < valid.sum() < vit.num_tokens
    noisy = tokens.patches.clone()
    noisy[:, ~valid] = torch.randn_like(noisy[:, ~valid]) * 10
    with torch.no_grad():
        clean = vit.forward_tokens(tokens).features[0, valid]
        other = vit.forward_tokens(fovit.Tokens(noisy, tokens.valid)).features[0, valid]
    torch.testing.assert_close(clean, other)  # padding tokens are never attended to


def test_custom_rings_and_token_size_check():
    model = tiny_timm("vit_small_patch14_reg4_dinov2", img_size=70)
    rings = patterns.rings(14, [1, 3], [3, 3])
    vit = from_timm(model, rings)
    assert vit.num_tokens == 9 + 8 and vit.pattern.token_size == 14
    with pytest.raises(ValueError, match="token size 16 but the checkpoint's patches are 14"):
        from_timm(model, "foveated")


def test_resampling_matches_torch_interpolation_on_grids():
    grid_embed = torch.randn(14, 14, 8, dtype=torch.float64)
    channels_first = grid_embed.permute(2, 0, 1)[None]
    own = resample_pos_embed(grid_embed, patterns.grid(224, 16))
    torch.testing.assert_close(own, grid_embed.reshape(196, 8), rtol=0, atol=0)
    # boxes smaller than a cell: both methods are bilinear at the box centre
    up = patterns.grid(288, 16)  # 18 x 18 boxes over the 14 x 14 grid
    reference = F.interpolate(channels_first, size=(18, 18), mode="bilinear", align_corners=False)
    reference = reference[0].permute(1, 2, 0).reshape(-1, 8)
    for method in ("area", "bilinear"):
        torch.testing.assert_close(resample_pos_embed(grid_embed, up, method), reference)
    # boxes of 2 x 2 cells: "area" averages them, "bilinear" samples the centre
    down = patterns.grid(224, 32, token_size=16)
    pooled = F.avg_pool2d(channels_first, 2)[0].permute(1, 2, 0).reshape(-1, 8)
    torch.testing.assert_close(resample_pos_embed(grid_embed, down, "area"), pooled)
    centre = F.interpolate(channels_first, size=(7, 7), mode="bilinear", align_corners=False)
    centre = centre[0].permute(1, 2, 0).reshape(-1, 8)
    torch.testing.assert_close(resample_pos_embed(grid_embed, down, "bilinear"), centre)
    with pytest.raises(ValueError, match="must be one of"):
        resample_pos_embed(grid_embed, down, "nearest")


def test_to_timm_refuses_patterns_timm_cannot_represent():
    vit = from_timm(tiny_timm(), "foveated")
    with pytest.raises(ValueError, match="uniform grid of full-resolution patches"):
        to_timm(vit)
    downsampled = fovit.create_vit("vit_tiny", patterns.grid(64, 32, token_size=16), depth=1)
    with pytest.raises(ValueError, match="uniform grid of full-resolution patches"):
        to_timm_state_dict(downsampled)


def test_fovit_models_export_to_timm():
    vit = fovit.create_vit("vit_tiny", patterns.grid((48, 64), 16), depth=2, num_registers=2)
    vit = randomised(vit)
    model = to_timm(vit)
    assert not model.has_class_token and model.num_reg_tokens == 2
    images = torch.randn(2, 3, 48, 64)
    with torch.no_grad():
        out = vit(images)
        torch.testing.assert_close(model.forward_features(images)[:, 2:], out.features)


def test_unsupported_variants_are_refused():
    qk_norm = timm.create_model("vit_tiny_patch16_224", pretrained=False, depth=1, qk_norm=True)
    with pytest.raises(ValueError, match="qk-norm"):
        from_timm(qk_norm)
    with pytest.raises(ValueError, match="keys fovit does not map"):
        from_timm(qk_norm.state_dict())
    plain = timm.create_model("vit_tiny_patch16_224", pretrained=False, depth=1, img_size=(32, 48))
    with pytest.raises(ValueError, match="pass grid_size"):
        from_timm(plain.state_dict())
    assert from_timm(plain.state_dict(), grid_size=(2, 3)).pattern.canvas == (32, 48)
    with pytest.raises(ValueError, match="not exact GELU"):
        from_timm(timm.create_model("vit_tiny_patch16_224", depth=1, act_layer="quick_gelu"))
    with pytest.raises(TypeError, match="unknown options"):
        from_timm(plain, depht=1)


def test_fovit_files_are_not_timm_checkpoints(tmp_path):
    vit = fovit.create_vit("vit_tiny", patterns.grid(64, 16), depth=1)
    path = tmp_path / "vit.safetensors"
    vit.save(path)
    assert not is_timm_checkpoint(path)
    with pytest.raises(ValueError, match="is a fovit 'vit' file, not a timm checkpoint"):
        from_timm(path)
    assert fovit.create_vit("vit_tiny", "foveated", depth=1, weights=path).num_tokens == 20


def test_pickled_objects_in_a_pth_are_refused_not_run(tmp_path):
    import argparse

    from fovit.checkpoint import UnsafeCheckpointError

    state = tiny_timm(img_size=64).state_dict()
    path = tmp_path / "train_checkpoint.pth"
    torch.save({"model": state, "args": argparse.Namespace(lr=1.0)}, path)  # as DeiT writes
    assert not is_timm_checkpoint(path)
    with pytest.raises(UnsafeCheckpointError, match="unpickling it would run code"):
        from_timm(path)

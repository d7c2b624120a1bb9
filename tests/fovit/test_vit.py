"""FoveatedViT: shapes, masking, registers, save/load, pattern transfer."""

import subprocess
import sys
import warnings

import pytest
import torch

import fovit
from fovit import layers
from fovit.vit import ViTConfig


def small_vit(pattern="foveated", **overrides):
    return fovit.create_vit("vit_tiny", pattern=pattern, **{"depth": 2, **overrides})


def test_shapes_and_contract():
    vit = small_vit()
    assert vit.embed_dim == 192 and vit.num_registers == 1 and vit.pattern.name == "foveated"
    images = torch.randn(2, 3, 240, 320)
    gaze = torch.tensor([[0.0, 0.0], [0.95, 0.95]])
    out = vit(images, gaze)
    assert out.features.shape == (2, 20, 192)
    assert out.registers.shape == (2, 1, 192)
    assert out.valid.dtype == torch.bool and out.valid.shape == (2, 20)
    tokens = vit.foveator(images, gaze)
    again = vit.forward_tokens(tokens)
    torch.testing.assert_close(again.features, out.features)
    x = vit.embed_tokens(tokens.patches)
    feats, regs = vit.encode(x, out.valid)
    torch.testing.assert_close(feats, out.features)


@pytest.mark.parametrize(
    "size,dims", [("vit_tiny", (192, 3)), ("vit_small", (384, 6)), ("vit_base", (768, 12))]
)
def test_sizes(size, dims):
    with torch.device("meta"):
        vit = fovit.create_vit(size)
    assert (vit.config.embed_dim, vit.config.num_heads, vit.config.depth) == (*dims, 12)


def test_coarse_patch_embedding_full_resolution():
    with torch.device("meta"):
        vit = fovit.create_vit("vit_base", pattern="coarse")
    assert vit.patch_embed.in_features == 3 * 64 * 64 == 12288


def test_save_load_roundtrip(tmp_path):
    vit = small_vit().eval()
    path = tmp_path / "vit.safetensors"
    vit.save(path)
    loaded = fovit.load_vit(path).eval()
    images = torch.randn(1, 3, 100, 120)
    torch.testing.assert_close(loaded(images).features, vit(images).features)
    again = fovit.create_vit("vit_tiny", pattern="foveated", depth=2, weights=path).eval()
    torch.testing.assert_close(again(images).features, vit(images).features)
    with pytest.raises(ValueError, match="per-slot positional embeddings do not transfer"):
        fovit.create_vit("vit_tiny", pattern="fine", depth=2, weights=path)
    with pytest.raises(ValueError, match="different architecture: depth"):
        fovit.create_vit("vit_tiny", pattern="foveated", depth=3, weights=path)


def test_geometry_embedding_transfers(tmp_path):
    vit = small_vit(pos_embed="geometry")
    path = tmp_path / "geo.safetensors"
    vit.save(path)
    other = fovit.load_vit(path, pattern="stt")
    assert other.pattern.name == "stt"
    out = other(torch.randn(1, 3, 64, 64))
    assert out.features.shape == (1, 172, 192)


def test_uniform_grid_checkpoint_loads_into_any_pattern(tmp_path):
    from fovit.vit import resample_pos_embed

    fine = small_vit(pattern="fine")
    path = tmp_path / "fine.safetensors"
    fine.save(path)
    foveated = fovit.create_vit("vit_tiny", pattern="foveated", depth=2, weights=path)
    grid_embed = fine.pos_embed.detach()[0].reshape(18, 18, 192)
    torch.testing.assert_close(
        foveated.pos_embed.detach()[0], resample_pos_embed(grid_embed, foveated.pattern)
    )
    torch.testing.assert_close(foveated.blocks[1].mlp.fc2.weight, fine.blocks[1].mlp.fc2.weight)
    assert fovit.load_vit(path, pattern="stt").num_tokens == 172


@pytest.mark.parametrize("suffix", [".safetensors", ".pt"])
def test_checkpoints_without_the_timm_fields_still_load(tmp_path, suffix):
    from fovit import checkpoint as checkpoint_format

    vit = small_vit().eval()
    checkpoint = vit.checkpoint()
    for name in ("layer_scale", "norm_eps", "pre_norm", "class_token"):
        del checkpoint["config"][name]  # as written before these fields existed
    path = tmp_path / f"old{suffix}"
    if suffix == ".pt":  # the old pickle-based format
        torch.save(checkpoint, path)
    else:
        meta = {"config": checkpoint["config"], "pattern": checkpoint["pattern"]}
        checkpoint_format.save(path, "vit", checkpoint["state_dict"], meta)
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", "read .* in the old .pt format")
        loaded = fovit.load_vit(path).eval()
    assert set(loaded.state_dict()) == set(vit.state_dict())
    images = torch.randn(1, 3, 64, 64)
    torch.testing.assert_close(loaded(images).features, vit(images).features)


def test_layer_scale_pre_norm_and_class_token_options(tmp_path):
    vit = small_vit(layer_scale=1e-5, pre_norm=True, norm_eps=1e-5, class_token=True)
    assert vit.blocks[0].ls1.gamma.detach().eq(1e-5).all()
    assert vit.norm_pre.eps == 1e-5 and vit.blocks[1].norm2.eps == 1e-5
    path = tmp_path / "ls.safetensors"
    vit.save(path)
    loaded = fovit.load_vit(path)
    assert loaded.config == vit.config
    with pytest.raises(ValueError, match="layer_scale: 1e-05 saved vs None here"):
        fovit.create_vit("vit_tiny", depth=2, pre_norm=True, norm_eps=1e-5, class_token=True,
                         weights=path)  # fmt: skip
    with pytest.raises(ValueError, match="class_token needs a register"):
        ViTConfig(num_registers=0, class_token=True)


def test_bad_config():
    with pytest.raises(ValueError, match="unknown ViT size 'vit_huge'; expected one of: vit_tiny"):
        fovit.create_vit("vit_huge")
    with pytest.raises(ValueError, match="pos_embed must be 'slot' or 'geometry'"):
        fovit.create_vit("vit_tiny", pos_embed="learned")
    with pytest.raises(TypeError, match="unknown options"):
        fovit.create_vit("vit_tiny", width=3)
    with pytest.raises(ValueError, match="multiple of num_heads"):
        ViTConfig(embed_dim=100, num_heads=3)


def test_invalid_tokens_are_not_attended():
    vit = small_vit().eval()
    images = torch.randn(1, 3, 240, 320)
    gaze = torch.tensor([[0.9, 0.9]])  # far corner: many tokens fall outside the image
    tokens = vit.foveator(images, gaze)
    out = vit.forward_tokens(tokens)
    assert 0 < out.valid.sum() < 20
    # scribbling on invalid tokens changes neither valid features nor registers
    scribbled = tokens.patches.clone()
    scribbled[~out.valid] = 5.0
    again = vit.forward_tokens(tokens._replace(patches=scribbled))
    torch.testing.assert_close(again.features[out.valid], out.features[out.valid])
    torch.testing.assert_close(again.registers, out.registers)
    # without the mask they do change
    unmasked = vit.forward_tokens(tokens._replace(patches=scribbled), mask_invalid=False)
    assert not torch.allclose(unmasked.features[out.valid], out.features[out.valid])


def test_no_mask_equals_all_valid_mask():
    vit = small_vit().eval()
    x = torch.randn(2, 20, 192)
    masked, _ = vit.encode(x, torch.ones(2, 20, dtype=torch.bool))
    plain, _ = vit.encode(x, None)
    torch.testing.assert_close(masked, plain)


def test_options_drop_path_final_norm_registers():
    vit = small_vit(drop_path=0.5, final_norm=False, num_registers=3)
    assert vit.num_registers == 3 and isinstance(vit.norm, torch.nn.Identity)
    assert [block.drop_path1.p for block in vit.blocks] == [0.0, 0.5]
    images = torch.randn(4, 3, 64, 64)
    vit.train()
    torch.manual_seed(0)
    first = vit(images).features
    second = vit(images).features
    assert not torch.allclose(first, second)  # stochastic depth is active in training
    vit.eval()
    torch.testing.assert_close(vit(images).features, vit(images).features)
    assert vit(images).registers.shape == (4, 3, 192)


def test_backward_reaches_every_parameter():
    vit = small_vit(pos_embed="geometry")
    out = vit(torch.randn(2, 3, 240, 320), torch.tensor([[0.1, 0.2], [-0.3, 0.0]]))
    (out.features.sum() + out.registers.sum()).backward()
    missing = [name for name, p in vit.named_parameters() if p.grad is None]
    assert not missing


def test_bad_tokens_and_masks():
    vit = small_vit()
    with pytest.raises(
        ValueError, match=r"patches must have shape \(B, N, C, p, p\) = \(B, 20, 3, 16, 16\)"
    ):
        vit.embed_tokens(torch.zeros(1, 21, 3, 16, 16))
    with pytest.raises(ValueError, match=r"key_valid must be a bool tensor of shape \(B, M\)"):
        vit.encode(torch.zeros(1, 5, 192), torch.ones(1, 5))
    with pytest.raises(ValueError, match=r"x must have shape \(B, M, 192\)"):
        vit.encode(torch.zeros(1, 5, 7))


def test_load_rejects_foreign_files(tmp_path):
    path = tmp_path / "other.pt"
    torch.save({"weights": 1}, path)
    with pytest.raises(ValueError, match="other.pt' is a .pt file but not an old fovit checkpoint"):
        fovit.load_vit(path)
    with pytest.raises(FileNotFoundError, match="missing.safetensors' does not exist.*ViT"):
        fovit.load_vit(tmp_path / "missing.safetensors")


# -- layers ------------------------------------------------------------------------------------
def reference_attention(q, k, v, key_mask):
    scores = q @ k.transpose(-1, -2) / q.shape[-1] ** 0.5
    scores = scores.masked_fill(~key_mask[:, None, None, :], float("-inf"))
    return scores.softmax(-1) @ v


def test_attention_matches_reference_with_mask():
    torch.manual_seed(0)
    layer = layers.Attention(16, 4).eval()
    x = torch.randn(2, 5, 16)
    key_mask = torch.tensor([[1, 1, 0, 1, 0], [1, 0, 0, 0, 0]], dtype=torch.bool)
    q, k, v = layer.qkv(x).view(2, 5, 3, 4, 4).permute(2, 0, 3, 1, 4)
    expected = reference_attention(q, k, v, key_mask).transpose(1, 2).reshape(2, 5, 16)
    torch.testing.assert_close(layer(x, key_mask), layer.proj(expected))
    with pytest.raises(ValueError, match=r"key_mask must have shape \(B, M\) = \(2, 5\)"):
        layer(x, key_mask[:, :3])
    with pytest.raises(TypeError, match="key_mask must be a bool tensor"):
        layer(x, key_mask.float())


def test_cross_attention_and_block():
    torch.manual_seed(0)
    cross = layers.CrossAttention(16, 2, kv_dim=8).eval()
    x, context = torch.randn(3, 4, 16), torch.randn(3, 6, 8)
    key_mask = torch.ones(3, 6, dtype=torch.bool)
    key_mask[:, 3:] = False
    out = cross(x, context, key_mask)
    assert out.shape == (3, 4, 16)
    torch.testing.assert_close(out, cross(x, context[:, :3]))  # masked keys count for nothing
    block = layers.Block(16, 2, mlp_ratio=2.0).eval()
    assert block(x).shape == (3, 4, 16) and block.mlp.fc1.out_features == 32
    with pytest.raises(ValueError, match="dim 10 must be a positive multiple of num_heads 3"):
        layers.Attention(10, 3)


def test_drop_path_statistics():
    layer = layers.DropPath(0.25).train()
    torch.manual_seed(0)
    out = layer(torch.ones(20000, 3))
    kept = out[:, 0] != 0
    assert abs(kept.float().mean().item() - 0.75) < 0.02
    torch.testing.assert_close(out[kept], torch.full_like(out[kept], 1 / 0.75))
    assert torch.equal(layer.eval()(torch.ones(4, 3)), torch.ones(4, 3))
    with pytest.raises(ValueError, match=r"drop-path probability must be in \[0, 1\)"):
        layers.DropPath(1.0)


def test_trunc_normal_is_truncated():
    values = layers.trunc_normal_(torch.empty(100000), std=0.02)
    assert values.abs().max() <= 0.04 and abs(values.std().item() - 0.0176) < 0.001


def test_import_fovit_imports_no_optional_library():
    optional = "('timm', 'torchvision', 'matplotlib')"
    code = f"import sys, fovit; print(sorted(m for m in {optional} if m in sys.modules))"
    result = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, check=True
    )
    assert result.stdout.strip() == "[]"

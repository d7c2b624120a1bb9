"""FoveatedViT: shapes, masking, registers, save/load, pattern transfer."""

import pytest
import torch

import fovit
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
    path = tmp_path / "vit.pt"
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
    path = tmp_path / "geo.pt"
    vit.save(path)
    other = fovit.load_vit(path, pattern="stt")
    assert other.pattern.name == "stt"
    out = other(torch.randn(1, 3, 64, 64))
    assert out.features.shape == (1, 172, 192)


def test_bad_config():
    with pytest.raises(ValueError, match="unknown ViT size 'vit_huge'; known sizes: vit_tiny"):
        fovit.create_vit("vit_huge")
    with pytest.raises(ValueError, match="pos_embed must be 'slot' or 'geometry'"):
        fovit.create_vit("vit_tiny", pos_embed="learned")
    with pytest.raises(TypeError, match="unknown options"):
        fovit.create_vit("vit_tiny", width=3)
    with pytest.raises(ValueError, match="multiple of num_heads"):
        ViTConfig(embed_dim=100, num_heads=3)

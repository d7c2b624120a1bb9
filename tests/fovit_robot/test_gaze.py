"""GazeUNet: spatial softmax, torchvision ResNet18 key names, frozen behaviour, training CLI."""

from __future__ import annotations

import pytest
import torch

from fovit_robot.gaze import GazeUNet, load_gaze_model, save_gaze_model, spatial_softmax
from fovit_robot.gaze.unet import heatmap_cross_entropy


def torchvision_resnet18_shapes() -> dict[str, tuple[int, ...]]:
    """Keys and shapes of torchvision's resnet18 state dict, spelled out from its definition."""
    shapes: dict[str, tuple[int, ...]] = {"conv1.weight": (64, 3, 7, 7)}

    def bn(prefix: str, c: int) -> None:
        for name in ("weight", "bias", "running_mean", "running_var"):
            shapes[f"{prefix}.{name}"] = (c,)
        shapes[f"{prefix}.num_batches_tracked"] = ()

    bn("bn1", 64)
    in_c = 64
    for layer, c in enumerate((64, 128, 256, 512), start=1):
        for block in range(2):
            p = f"layer{layer}.{block}"
            cin = in_c if block == 0 else c
            shapes[f"{p}.conv1.weight"] = (c, cin, 3, 3)
            bn(f"{p}.bn1", c)
            shapes[f"{p}.conv2.weight"] = (c, c, 3, 3)
            bn(f"{p}.bn2", c)
            if block == 0 and layer > 1:
                shapes[f"{p}.downsample.0.weight"] = (c, cin, 1, 1)
                bn(f"{p}.downsample.1", c)
        in_c = c
    shapes["fc.weight"] = (1000, 512)
    shapes["fc.bias"] = (1000,)
    return shapes


def test_spatial_softmax_peak_lands_on_pixel_centre():
    heatmap = torch.full((3, 1, 12, 16), -1e4)
    heatmap[0, 0, 0, 0] = 0  # top-left pixel
    heatmap[1, 0, 11, 15] = 0  # bottom-right pixel
    heatmap[2, 0, 6, 4] = 0
    gaze = spatial_softmax(heatmap)
    expected = torch.tensor(
        [[1 / 16 - 1, 1 / 12 - 1], [1 - 1 / 16, 1 - 1 / 12], [9 / 16 - 1, 13 / 12 - 1]]
    )
    torch.testing.assert_close(gaze, expected)
    # A flat heatmap averages to the centre.
    torch.testing.assert_close(
        spatial_softmax(torch.zeros(1, 1, 12, 16)), torch.zeros(1, 2), atol=1e-6, rtol=0
    )


def test_heatmap_cross_entropy_is_lowest_at_the_gaze_and_pulls_the_peak_there():
    gaze = torch.tensor([[0.25, -0.5]])
    xs = (2 * torch.arange(16) + 1) / 16 - 1
    ys = (2 * torch.arange(12) + 1) / 12 - 1

    def bump(at: torch.Tensor) -> torch.Tensor:
        d2 = ((xs.view(1, 16) - at[0]) * 8) ** 2 + ((ys.view(12, 1) - at[1]) * 6) ** 2
        return (-d2 / 8).view(1, 1, 12, 16)  # log of a sigma-2 Gaussian, unnormalised

    on_target = heatmap_cross_entropy(bump(gaze[0]), gaze)
    shifted = heatmap_cross_entropy(bump(gaze[0] + torch.tensor([0.3, 0.2])), gaze)
    flat = heatmap_cross_entropy(torch.zeros(1, 1, 12, 16), gaze)
    assert on_target < shifted < flat
    # From a flat heatmap, the cross-entropy alone moves the peak onto the target pixel.
    logits = torch.zeros(1, 1, 12, 16, requires_grad=True)
    optimizer = torch.optim.Adam([logits], lr=0.1)
    for _ in range(60):
        optimizer.zero_grad()
        heatmap_cross_entropy(logits, gaze).backward()
        optimizer.step()
    row, col = divmod(int(logits.detach().flatten().argmax()), 16)
    assert (row, col) in {(2, 9), (2, 10), (3, 9), (3, 10)}  # pixel centres around (0.25, -0.5)
    torch.testing.assert_close(spatial_softmax(logits.detach()), gaze, atol=0.1, rtol=0)  # < 1 px


def test_gaze_unet_any_frame_size_to_valid_gaze():
    model = GazeUNet(decoder_channels=(32, 16, 16, 8, 8)).eval()
    for size in ((240, 320), (120, 160), (97, 131)):
        gaze = model(torch.randint(0, 256, (2, 3, *size), dtype=torch.uint8))
        assert gaze.shape == (2, 2) and torch.all(gaze.abs() <= 1)
    assert model.heatmap(torch.rand(1, 3, 240, 320)).shape == (1, 1, 120, 160)


def test_loads_torchvision_resnet18_state_dict(tmp_path, caplog):
    shapes = torchvision_resnet18_shapes()
    generator = torch.Generator().manual_seed(0)
    state = {
        k: torch.randn(s, generator=generator) if s else torch.tensor(7) for k, s in shapes.items()
    }
    path = tmp_path / "resnet18.pth"
    torch.save(state, path)
    with caplog.at_level("INFO"):
        model = GazeUNet(pretrained=path)
    assert "loaded ResNet18 encoder weights" in caplog.text
    loaded = model.encoder.state_dict()
    assert set(loaded) == set(shapes) - {"fc.weight", "fc.bias"}
    for key, value in loaded.items():
        torch.testing.assert_close(value.float(), state[key].float())

    bad = dict(state)
    bad["layer1.0.conv1.weight"] = torch.zeros(64, 64, 1, 1)
    torch.save(bad, tmp_path / "bad.pth")
    with pytest.raises(ValueError, match="layer1.0.conv1.weight"):
        GazeUNet(pretrained=tmp_path / "bad.pth")
    with pytest.raises(FileNotFoundError):
        GazeUNet(pretrained=tmp_path / "missing.pth")


def test_frozen_unet_stays_in_eval_mode_and_round_trips(tmp_path):
    model = GazeUNet(decoder_channels=(32, 16, 16, 8, 8)).freeze()
    model.train()
    assert not model.training and not any(m.training for m in model.modules())
    assert not any(p.requires_grad for p in model.parameters())
    before = {k: v.clone() for k, v in model.state_dict().items()}
    model(torch.rand(4, 3, 120, 160))
    for key, value in model.state_dict().items():
        assert torch.equal(value, before[key]), key
    save_gaze_model(model, tmp_path / "gaze.safetensors")
    again = load_gaze_model(tmp_path)
    x = torch.rand(2, 3, 120, 160)
    torch.testing.assert_close(again(x), model(x))


def test_bad_arguments():
    with pytest.raises(ValueError, match="decoder_channels"):
        GazeUNet(decoder_channels=(8, 8))
    with pytest.raises(ValueError, match="input_size"):
        GazeUNet(input_size=(8, 8))
    with pytest.raises(ValueError, match=r"\(B, 3, H, W\)"):
        GazeUNet()(torch.rand(3, 120, 160))

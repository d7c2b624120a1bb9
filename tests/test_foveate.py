"""Foveator: exact against an independent naive crop + area-resize, gradients, dtypes, compile, errors."""

import numpy as np
import pytest
import torch
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import fovit
from fovit import Foveator
from fovit.patterns import from_boxes, grid, rings

BUILT_INS = ["foveated", "fine", "coarse", "stt"]


# -- an independent reference: pad a canvas explicitly, crop each box, average f x f blocks -------
def naive_tokens(
    image: np.ndarray, shift: tuple[int, int], pattern
) -> tuple[np.ndarray, np.ndarray]:
    """image (C, H, W) float64; integer (shift_y, shift_x) = canvas minus image position."""
    channels, height, width = image.shape
    p = pattern.token_size
    patches, valid = [], []
    for y0, x0, size in pattern.boxes.tolist():
        crop = np.zeros((channels, size, size))
        # image rows/cols shown in this box
        top, left = y0 - shift[0], x0 - shift[1]
        r0, r1 = max(top, 0), min(top + size, height)
        c0, c1 = max(left, 0), min(left + size, width)
        if r1 > r0 and c1 > c0:
            crop[:, r0 - top : r1 - top, c0 - left : c1 - left] = image[:, r0:r1, c0:c1]
        factor = size // p
        patches.append(crop.reshape(channels, p, factor, p, factor).mean(axis=(2, 4)))
        valid.append(max(r1 - r0, 0) * max(c1 - c0, 0) / size**2)
    return np.stack(patches), np.array(valid)


def whole_pixel_gaze(corner: tuple[int, int], image_hw, canvas_hw) -> tuple[float, float]:
    """Gaze whose point lands on canvas centre with an integer shift; returns (x, y) and the shift.

    ``corner`` is the integer image position (v, u) that should sit on the canvas centre for even
    canvases (pixel corners); for odd canvas sides it is shifted by half a pixel (pixel centres).
    """
    (height, width), (canvas_h, canvas_w) = image_hw, canvas_hw
    v = corner[0] + (canvas_h % 2) / 2
    u = corner[1] + (canvas_w % 2) / 2
    return 2 * u / width - 1, 2 * v / height - 1


def expected_shift(corner, canvas_hw):
    return (canvas_hw[0] // 2 - corner[0], canvas_hw[1] // 2 - corner[1])


def test_centre_gaze_shift_convention():
    # 240x320 frame on the 288 canvas: gaze 0 puts image pixel (120, 160) on canvas pixel (144, 144)
    image = torch.zeros(1, 1, 240, 320)
    image[0, 0, 120, 160] = 1.0
    canvas = Foveator("foveated").canvas(image)
    assert canvas.shape == (1, 1, 288, 288)
    assert canvas[0, 0, 144, 144] == 1.0 and canvas.sum() == 1.0
    # gaze (-1, -1): the top-left image corner lands on the canvas centre
    canvas = Foveator("foveated").canvas(image, torch.tensor([[-1.0, -1.0]]))
    image[0, 0, 0, 0] = 2.0
    canvas = Foveator("foveated").canvas(image, torch.tensor([[-1.0, -1.0]]))
    assert canvas[0, 0, 144, 144] == 2.0


@pytest.mark.parametrize("name", BUILT_INS)
def test_matches_naive_on_fixed_case(name):
    pattern = fovit.get_pattern(name)
    generator = torch.Generator().manual_seed(0)
    images = torch.rand(2, 3, 37, 51, generator=generator)
    corners = [(10, 20), (-30, 70)]
    gaze = torch.tensor([whole_pixel_gaze(c, (37, 51), pattern.canvas) for c in corners])
    tokens = Foveator(pattern)(images, gaze)
    assert tokens.patches.shape == (
        2,
        pattern.num_tokens,
        3,
        pattern.token_size,
        pattern.token_size,
    )
    for b, corner in enumerate(corners):
        patches, valid = naive_tokens(
            images[b].double().numpy(), expected_shift(corner, pattern.canvas), pattern
        )
        np.testing.assert_allclose(tokens.patches[b].numpy(), patches, atol=1e-5)
        np.testing.assert_allclose(tokens.valid[b].numpy(), valid, atol=1e-6)


def test_basic_batch_and_default_gaze():
    images = torch.rand(3, 3, 240, 320)
    fov = Foveator("foveated")
    tokens = fov(images)
    assert tokens.valid.shape == (3, 20) and tokens.valid.dtype == torch.float32
    assert torch.equal(tokens.patches, fov(images, torch.zeros(3, 2)).patches)
    # 288 canvas centred on a 240-row frame: the central levels are fully inside
    assert (tokens.valid[:, :12] == 1).all()

"""Foveator: exact vs a naive crop + area-resize; gradients, dtypes, compile, bad inputs."""

import numpy as np
import pytest
import torch
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import fovit
from fovit import Foveator
from fovit.patterns import from_boxes, grid, rings
from fovit.profile import TensorMemoryTracker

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


# -- property tests ----------------------------------------------------------------------------
# Built-ins plus two custom patterns: boxes off the token grid (pixel-wise gather path) and an odd
# canvas (centre on a pixel centre).
EXTRA_PATTERNS = {
    "unaligned": from_boxes(
        (30, 34), 3, [(1, 2, 6), (7, 2, 3), (10, 20, 12), (25, 0, 3), (0, 28, 6)]
    ),
    "odd_canvas": grid((15, 21), 3, token_size=1),
}
PROPERTY_PATTERNS = BUILT_INS + sorted(EXTRA_PATTERNS)


def get_test_pattern(name):
    return EXTRA_PATTERNS[name] if name in EXTRA_PATTERNS else fovit.get_pattern(name)


@st.composite
def foveation_case(draw):
    name = draw(st.sampled_from(PROPERTY_PATTERNS))
    pattern = get_test_pattern(name)
    height = draw(st.integers(1, 48))
    width = draw(st.integers(1, 48))
    batch = draw(st.integers(1, 3))
    channels = draw(st.sampled_from([1, 3]))
    canvas_h, canvas_w = pattern.canvas
    # gaze points from well outside the image (beyond the canvas) to inside it
    corners = [
        (
            draw(st.integers(-canvas_h // 2 - 8, height + canvas_h // 2 + 8)),
            draw(st.integers(-canvas_w // 2 - 8, width + canvas_w // 2 + 8)),
        )
        for _ in range(batch)
    ]
    seed = draw(st.integers(0, 2**31 - 1))
    return name, (batch, channels, height, width), corners, seed


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(case=foveation_case())
def test_property_matches_naive_crop_and_area_resize(case):
    name, shape, corners, seed = case
    pattern = get_test_pattern(name)
    images = torch.randn(shape, generator=torch.Generator().manual_seed(seed))
    gaze = torch.tensor([whole_pixel_gaze(c, shape[2:], pattern.canvas) for c in corners])
    tokens = Foveator(pattern)(images, gaze)
    for b, corner in enumerate(corners):
        shift = expected_shift(corner, pattern.canvas)
        patches, valid = naive_tokens(images[b].double().numpy(), shift, pattern)
        np.testing.assert_allclose(tokens.patches[b].numpy(), patches, rtol=0, atol=1e-5)
        np.testing.assert_allclose(tokens.valid[b].numpy(), valid, rtol=0, atol=1e-6)


@settings(max_examples=20, deadline=None)
@given(
    frac=st.tuples(st.floats(0.05, 0.95), st.floats(0.05, 0.95)),
    corner=st.tuples(st.integers(-20, 30), st.integers(-20, 40)),
    seed=st.integers(0, 2**31 - 1),
)
def test_property_subpixel_is_bilinear_in_the_shift(frac, corner, seed):
    """Sub-pixel tokens are the bilinear blend of the four neighbouring whole-pixel results."""
    pattern = EXTRA_PATTERNS["unaligned"]
    images = torch.randn(1, 2, 17, 23, generator=torch.Generator().manual_seed(seed)).double()
    x, y = whole_pixel_gaze(corner, (17, 23), pattern.canvas)
    # moving the gaze point by -a pixels increases the shift by +a
    gaze = torch.tensor([[x - 2 * frac[1] / 23, y - 2 * frac[0] / 17]], dtype=torch.float64)
    tokens = Foveator(pattern, subpixel=True)(images, gaze)
    base = expected_shift(corner, pattern.canvas)
    blend = 0
    for dy, wy in ((0, 1 - frac[0]), (1, frac[0])):
        for dx, wx in ((0, 1 - frac[1]), (1, frac[1])):
            patches, _ = naive_tokens(images[0].numpy(), (base[0] + dy, base[1] + dx), pattern)
            blend = blend + wy * wx * patches
    np.testing.assert_allclose(tokens.patches[0].numpy(), blend, atol=1e-9)


def test_subpixel_equals_default_for_whole_pixel_gaze():
    images = torch.randn(2, 3, 40, 52)
    gaze = torch.tensor([whole_pixel_gaze(c, (40, 52), (288, 288)) for c in [(20, 26), (3, 60)]])
    exact = Foveator("foveated")(images, gaze)
    smooth = Foveator("foveated", subpixel=True)(images, gaze)
    torch.testing.assert_close(smooth.patches, exact.patches, atol=1e-4, rtol=0)
    torch.testing.assert_close(smooth.valid, exact.valid, atol=1e-4, rtol=0)


def coordinate_images(batch: int, height: int, width: int) -> torch.Tensor:
    """(B, 2, H, W) float64: channel 0 holds each pixel's row index, channel 1 its column."""
    rows = torch.arange(height, dtype=torch.float64)[:, None].expand(height, width)
    cols = torch.arange(width, dtype=torch.float64)[None].expand(height, width)
    return torch.stack([rows, cols])[None].expand(batch, 2, height, width).contiguous()


@pytest.mark.parametrize(
    ("scale", "subpixel"), [(1.0, False), (1.0, True), (0.5, False), (2.0, False), (0.5, True)]
)
def test_image_boxes_are_the_boxes_the_tokens_come_from(scale, subpixel):
    """Foveator.image_boxes says where each token's pixels were cut: on an image whose pixels hold
    their own coordinates, a token inside the image averages to its drawn box's centre (minus the
    half pixel of the pixel-centre convention), with the scale's resize, the rounding of the shift
    and the sub-pixel shift all in; and the valid fraction is the drawn box's share of the image."""
    height, width = 96, 128
    pattern = rings(token_size=4, strides=[1, 2, 4], grids=[4, 4, 4])  # 40 tokens, 64 x 64
    foveator = Foveator(pattern, scale=scale, subpixel=subpixel)
    gaze = torch.tensor([[0.0, 0.0], [0.137, -0.211], [-0.43, 0.389], [0.9, 0.95]])
    tokens = foveator(coordinate_images(4, height, width), gaze)
    boxes = foveator.image_boxes((height, width), gaze)  # (B, N, 4) y0, x0, y1, x1
    assert boxes.shape == (4, pattern.num_tokens, 4)
    centre = (boxes[..., :2] + boxes[..., 2:]) / 2 - 0.5  # (B, N, 2) as (row, column)
    mean = tokens.patches.mean((3, 4))  # (B, N, 2): mean row, mean column of each token
    margin = 2.0  # pixels where the resize or the bilinear shift blends in the border or padding
    inside = (boxes[..., 0] >= margin) & (boxes[..., 1] >= margin)
    inside &= (boxes[..., 2] <= height - margin) & (boxes[..., 3] <= width - margin)
    assert inside.sum() > 40, "too few tokens inside the image to check"
    torch.testing.assert_close(mean[inside], centre[inside].to(mean.dtype), atol=1e-4, rtol=0)
    overlap_y = (boxes[..., 2].clamp(max=height) - boxes[..., 0].clamp(min=0)).clamp(min=0)
    overlap_x = (boxes[..., 3].clamp(max=width) - boxes[..., 1].clamp(min=0)).clamp(min=0)
    area = (boxes[..., 2] - boxes[..., 0]) * (boxes[..., 3] - boxes[..., 1])
    fraction = (overlap_y * overlap_x / area).to(tokens.valid.dtype)
    torch.testing.assert_close(tokens.valid, fraction, atol=1e-5, rtol=0)  # float32 shift
    # a half-pixel error (the rounding dropped, the scale ignored) would have shown
    if scale != 1.0:
        unscaled = Foveator(pattern, subpixel=subpixel).image_boxes((height, width), gaze)
        assert (unscaled[inside] - boxes[inside]).abs().max() > 1
    if not subpixel:
        unrounded = Foveator(pattern, scale=scale, subpixel=True).image_boxes((height, width), gaze)
        assert (unrounded[inside] - boxes[inside]).abs().max() > 0.1
        assert torch.equal(foveator.shift((height, width), gaze).frac(), torch.zeros(4, 2))


def test_shift_and_scaled_size():
    foveator = Foveator("foveated", scale=0.5)
    assert foveator.scaled_size((240, 320)) == (120, 160)
    assert Foveator("foveated").scaled_size((241, 7)) == (241, 7)
    assert Foveator("foveated", scale=0.01).scaled_size((10, 10)) == (1, 1)
    # centre gaze: the 288 canvas centre (144, 144) on the 120 x 160 scaled image's centre
    torch.testing.assert_close(foveator.shift((240, 320)), torch.tensor([[84.0, 64.0]]))
    # far outside the image the shift is clamped (the canvas is all padding either way)
    far = foveator.shift((240, 320), torch.tensor([[1e6, -1e6]], dtype=torch.float64))
    assert far.dtype == torch.float64 and far.tolist() == [[290.0, -162.0]]


def test_gradcheck_subpixel_gaze_and_pixels():
    pattern = from_boxes((8, 8), 2, [(0, 0, 4), (4, 4, 4), (0, 4, 2), (6, 0, 2)])
    fov = Foveator(pattern, subpixel=True)
    generator = torch.Generator().manual_seed(1)
    images = torch.randn(2, 1, 5, 6, dtype=torch.float64, generator=generator, requires_grad=True)
    # shifts well away from whole pixels, where the bilinear weights are smooth
    gaze = torch.tensor([[0.13, -0.21], [0.61, 0.37]], dtype=torch.float64, requires_grad=True)
    assert torch.autograd.gradcheck(lambda g: fov(images.detach(), g).patches, (gaze,))
    assert torch.autograd.gradcheck(
        lambda im: fov(im, gaze.detach()).patches, (images,), fast_mode=True
    )
    # a larger image: the pooled groups gather a window of it first
    big = torch.randn(1, 1, 12, 14, dtype=torch.float64, generator=generator, requires_grad=True)
    one_gaze = gaze[:1].detach().requires_grad_()
    assert torch.autograd.gradcheck(lambda g: fov(big.detach(), g).patches, (one_gaze,))
    assert torch.autograd.gradcheck(
        lambda im: fov(im, one_gaze.detach()).patches, (big,), fast_mode=True
    )
    # the default mode is differentiable w.r.t. pixels only
    exact = Foveator(pattern)
    assert torch.autograd.gradcheck(
        lambda im: exact(im, gaze.detach()).patches, (images,), fast_mode=True
    )
    assert exact(images, gaze).patches.grad_fn is not None


@pytest.mark.parametrize("subpixel", [False, True])
@pytest.mark.parametrize("name", BUILT_INS)
def test_backward_to_pixels_costs_about_the_forward_in_memory(name, subpixel):
    """Batch 64 of 240x320 frames, measured on meta tensors (nothing is allocated): the backward's
    peak is a few image-sized gradients at most. It used to try 1.6 TB for ``foveated``, through
    the backward of a gather from an overlapping strided view."""
    fov = Foveator(name, subpixel=subpixel).to("meta")
    images = torch.empty(64, 3, 240, 320, device="meta", requires_grad=True)
    gaze = torch.empty(64, 2, device="meta", requires_grad=subpixel)
    with TensorMemoryTracker(meta=True) as forward:
        patches = fov(images, gaze).patches
    with TensorMemoryTracker(meta=True) as backward:
        patches.backward(torch.empty_like(patches))
    image_bytes = images.numel() * images.element_size()
    assert images.grad.shape == images.shape
    assert 0 < backward.peak <= 3 * max(forward.peak, image_bytes), (
        f"{name}: backward peak {backward.peak / 1e6:.0f} MB, forward {forward.peak / 1e6:.0f} MB"
    )


def test_windowed_groups_backward_matches_finite_differences_twice():
    """Windows (a copied factor-1 region, a pooled band) and a whole-image read share one autograd
    node; its backward is checked to second order."""
    pattern = rings(2, [1, 2, 6], [2, 3, 3])  # 36 x 36 canvas: windows on a 30 x 40 image
    generator = torch.Generator().manual_seed(3)
    images = torch.randn(2, 2, 30, 40, dtype=torch.float64, generator=generator).requires_grad_()
    gaze = torch.tensor([[0.1, -0.3], [-0.6, 0.45]], dtype=torch.float64)
    for subpixel in (False, True):
        fov = Foveator(pattern, subpixel=subpixel)
        shift = fov._prepare(images, gaze)[1]
        windows = [fov._window(shift, group, (30, 40)) for group in fov.groups]
        assert sum(w is not None for w in windows) == 2 and windows[-1] is None

        def patches(im, fov=fov):
            return fov(im, gaze).patches

        assert torch.autograd.gradcheck(patches, (images,), fast_mode=True)
        assert torch.autograd.gradgradcheck(patches, (images,), fast_mode=True)


def test_backward_memory_on_meta_matches_real_tensors():
    """The meta measurement above sees what a real CPU backward allocates (the foveated pattern's
    rings at a quarter of the size, so that a regression stays small here)."""
    generator = torch.Generator().manual_seed(0)
    peaks = {}
    for device in ("cpu", "meta"):
        fov = Foveator(rings(4, [1, 2, 6], [2, 3, 3])).to(device)
        images = torch.rand(2, 3, 60, 80, generator=generator).to(device).requires_grad_()
        patches = fov(images, torch.zeros(2, 2, device=device)).patches
        with TensorMemoryTracker(meta=True) as backward:
            patches.backward(torch.ones_like(patches))
        peaks[device] = backward.peak
    assert peaks["cpu"] > 0 and peaks["meta"] == peaks["cpu"]


def test_gaze_gradient_is_nonzero_and_points_the_right_way():
    # a bright column right of the gaze: moving the gaze right brings it towards the centre token
    images = torch.zeros(1, 1, 32, 32)
    images[..., 19] = 1.0
    # gaze x 0.1: u = 17.6, the box's last column samples image columns 18 and 19
    pattern = from_boxes((8, 8), 4, [(2, 2, 4)])
    gaze = torch.tensor([[0.1, 0.0]], requires_grad=True)
    Foveator(pattern, subpixel=True)(images, gaze).patches.sum().backward()
    assert gaze.grad[0, 0] > 0 and gaze.grad[0, 1] == 0


@pytest.mark.parametrize("dtype", [torch.float32, torch.bfloat16, torch.float16])
def test_dtypes(dtype):
    images = torch.rand(2, 3, 50, 70)
    gaze = torch.tensor([[0.1, -0.2], [-0.7, 0.4]])
    reference = Foveator("foveated")(images, gaze)
    for subpixel in (False, True):
        # gaze stays float32: a bf16 gaze itself is only good to ~1e-3 (a fraction of a pixel)
        tokens = Foveator("foveated", subpixel=subpixel)(images.to(dtype), gaze)
        assert tokens.patches.dtype == dtype and tokens.valid.dtype == torch.float32
        tolerance = 1e-5 if dtype == torch.float32 else 2e-2
        if not subpixel:
            torch.testing.assert_close(
                tokens.patches.float(), reference.patches, atol=tolerance, rtol=tolerance
            )
            torch.testing.assert_close(tokens.valid, reference.valid)


def test_module_half_keeps_box_geometry():
    fov = Foveator("stt").half()
    assert fov.boxes.dtype == torch.int64
    tokens = fov(torch.rand(1, 3, 64, 64).half(), torch.tensor([[0.3, -0.2]]))
    reference = Foveator("stt")(torch.rand(1, 3, 64, 64), torch.tensor([[0.3, -0.2]]))
    torch.testing.assert_close(tokens.valid, reference.valid)


def test_torch_compile():
    pattern = rings(2, [1, 2], [2, 3])
    fov = Foveator(pattern)
    compiled = torch.compile(fov, fullgraph=True)
    images = torch.rand(2, 3, 9, 11)
    gaze = torch.tensor([[0.2, -0.4], [1.5, 0.3]])
    expected = fov(images, gaze)
    got = compiled(images, gaze)
    torch.testing.assert_close(got.patches, expected.patches)
    torch.testing.assert_close(got.valid, expected.valid)


def test_meta_and_scale():
    with torch.device("meta"):
        tokens = Foveator("foveated")(torch.empty(4, 3, 240, 320), torch.empty(4, 2))
    assert tokens.patches.shape == (4, 20, 3, 16, 16) and tokens.patches.device.type == "meta"
    # scale 0.5 on a 2x-upsampled image equals scale 1 on the original (area averaging)
    images = torch.rand(1, 3, 30, 40)
    big = images.repeat_interleave(2, 2).repeat_interleave(2, 3)
    gaze = torch.tensor([[0.25, -0.5]])
    torch.testing.assert_close(
        Foveator("foveated", scale=0.5)(big, gaze).patches,
        Foveator("foveated")(images, gaze).patches,
    )
    assert (
        Foveator("foveated", scale=2.0)(images, gaze).valid.sum()
        > Foveator("foveated")(images, gaze).valid.sum()
    )


def test_gaze_on_another_device_type_is_moved():
    images = torch.rand(1, 3, 20, 20, dtype=torch.float64)
    tokens = Foveator("foveated")(images, torch.zeros(1, 2, dtype=torch.float32))
    assert tokens.patches.dtype == torch.float64 and tokens.valid.dtype == torch.float64


@pytest.mark.parametrize(
    ("images", "gaze", "error", "message"),
    [
        (np.zeros((1, 3, 8, 8)), None, TypeError, r"images must be a torch.Tensor \(B, C, H, W\)"),
        (torch.zeros(3, 8, 8), None, ValueError, r"shape \(B, C, H, W\), got shape \(3, 8, 8\)"),
        (
            torch.zeros(1, 3, 8, 8, dtype=torch.uint8),
            None,
            TypeError,
            r"float tensor .* torch.uint8",
        ),
        (torch.zeros(1, 3, 0, 8), None, ValueError, r"non-empty"),
        # channels-last frames (simulators, OpenCV) once came out as (2, 20, 240, 16, 16)
        (torch.rand(2, 240, 320, 3), None, ValueError, r"\(2, 240, 320, 3\) look channels-last"),
        (torch.rand(1, 48, 64, 1), None, ValueError, r"channels-last .*\.permute\(0, 3, 1, 2\)"),
        (
            torch.zeros(1, 240, 320, 4, dtype=torch.uint8),
            None,
            ValueError,
            r"channels-last .*\.float\(\) / 255",
        ),
        (torch.zeros(2, 3, 8, 8), torch.zeros(3, 2), ValueError, r"batch size mismatch.*\(2, 2\)"),
        (torch.zeros(2, 3, 8, 8), torch.zeros(2, 3), ValueError, r"gaze must have shape \(B, 2\)"),
        (torch.zeros(2, 3, 8, 8), torch.zeros(2), ValueError, r"gaze must have shape \(B, 2\)"),
        (
            torch.zeros(1, 3, 8, 8),
            torch.zeros(1, 2, dtype=torch.long),
            TypeError,
            r"gaze must be a float",
        ),
        (torch.zeros(1, 3, 8, 8), [[0.0, 0.0]], TypeError, r"gaze must be a torch.Tensor"),
        (torch.zeros(1, 3, 8, 8), torch.tensor([[float("nan"), 0.0]]), ValueError, r"finite"),
        (torch.zeros(1, 3, 8, 8), torch.tensor([[0.0, float("inf")]]), ValueError, r"finite"),
    ],
)
def test_bad_inputs(images, gaze, error, message):
    with pytest.raises(error, match=message):
        Foveator("foveated")(images, gaze)


def test_channels_first_with_many_channels_still_works():
    """Feature maps with more than 4 channels are channels-first as long as W > 4."""
    tokens = Foveator("foveated")(torch.rand(2, 16, 24, 5), None)
    assert tokens.patches.shape == (2, 20, 16, 16, 16)
    tokens = Foveator("foveated")(torch.rand(1, 3, 8, 3), None)  # 3 channels, 3 wide
    assert tokens.patches.shape == (1, 20, 3, 16, 16)


def test_bad_options():
    with pytest.raises(
        ValueError, match=r"scale must be a positive finite float \(at most 64.0\), got 0"
    ):
        Foveator("foveated", scale=0)
    with pytest.raises(ValueError, match="scale must be a positive finite float"):
        Foveator("foveated", scale=float("nan"))
    with pytest.raises(TypeError, match="scale must be a positive float"):
        Foveator("foveated", scale="1")
    with pytest.raises(ValueError, match=r"at most 64.0\), got 1e\+300"):
        Foveator("foveated", scale=1e300)  # would resize a frame to 1e302 pixels
    with pytest.raises(TypeError, match="subpixel must be a bool, got 'no'"):
        Foveator("foveated", subpixel="no")
    with pytest.raises(ValueError, match="unknown pattern 'nope'; expected one of: foveated"):
        Foveator("nope")


@pytest.mark.parametrize("name", ["foveated", "fine", "coarse"])
def test_autocast_does_not_round_the_tokens(name):
    foveator = Foveator(fovit.get_pattern(name))
    torch.manual_seed(0)
    images, gaze = torch.rand(2, 3, 240, 320), torch.rand(2, 2) * 2 - 1
    exact = foveator(images, gaze)
    with torch.autocast("cpu", dtype=torch.bfloat16):
        under_autocast = foveator(images, gaze)
    assert under_autocast.patches.dtype == torch.float32
    assert torch.equal(under_autocast.patches, exact.patches)

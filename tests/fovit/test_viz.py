"""Pictures: boxes land where the Foveator takes them; the ViT view; the CLI writes a PNG."""

import numpy as np
import pytest
import torch

import fovit
from fovit import show, viz


def test_image_boxes_follow_the_gaze():
    # 240x320 frame, centre gaze: the 288 canvas centre (144, 144) sits on image (120, 160)
    boxes = viz.image_boxes("foveated", (240, 320))
    pattern = fovit.get_pattern("foveated")
    expected = pattern.boxes.double().numpy()
    np.testing.assert_allclose(boxes[:, 0], expected[:, 0] - 24)
    np.testing.assert_allclose(boxes[:, 1], expected[:, 1] + 16)
    np.testing.assert_allclose(boxes[:, 2] - boxes[:, 0], expected[:, 2])
    # the valid fraction the Foveator reports matches the drawn boxes' overlap with the image
    gaze = (0.6, -0.8)
    boxes = viz.image_boxes("foveated", (240, 320), gaze)
    overlap_y = (np.minimum(boxes[:, 2], 240) - np.maximum(boxes[:, 0], 0)).clip(0)
    overlap_x = (np.minimum(boxes[:, 3], 320) - np.maximum(boxes[:, 1], 0)).clip(0)
    fraction = overlap_y * overlap_x / (boxes[:, 2] - boxes[:, 0]) ** 2
    valid = fovit.Foveator("foveated")(torch.zeros(1, 3, 240, 320), torch.tensor([gaze])).valid
    np.testing.assert_allclose(fraction, valid[0].numpy(), atol=1e-6)
    # scale 0.5: boxes twice as large in the image
    half = viz.image_boxes("foveated", (240, 320), scale=0.5)
    np.testing.assert_allclose(half[:, 2] - half[:, 0], 2 * expected[:, 2])


def test_pictures_take_a_vits_foveator_with_its_scale_and_subpixel_setting():
    """A ViT's own Foveator brings its scale and sub-pixel setting, so a picture shows the boxes
    its tokens came from; a pattern alone (scale 1, rounded shift) would draw other boxes."""
    vit = fovit.create_vit("vit_tiny", "foveated", depth=1, scale=0.5, subpixel=True)
    gaze = (0.137, -0.211)
    boxes = viz.image_boxes(vit.foveator, (240, 320), gaze)
    expected = vit.foveator.image_boxes((240, 320), torch.tensor([gaze]))[0].double().numpy()
    np.testing.assert_array_equal(boxes, expected)
    assert np.abs(viz.image_boxes("foveated", (240, 320), gaze) - boxes).max() > 1
    np.testing.assert_array_equal(
        viz.image_boxes("foveated", (240, 320), gaze, scale=0.5, subpixel=True), boxes
    )
    image = viz.demo_image(240, 320)
    np.testing.assert_array_equal(
        viz.draw_pattern(image, vit.foveator, gaze),
        viz.draw_boxes(image, boxes, vit.pattern.levels, gaze),
    )
    with pytest.raises(ValueError, match="a Foveator brings its own"):
        viz.draw_pattern(image, vit.foveator, gaze, scale=2.0)
    with pytest.raises(ValueError, match=r"boxes must have shape \(N, 4\)"):
        viz.draw_boxes(image, boxes[:3], vit.pattern.levels)


def test_vit_view_on_fine_pattern_is_the_image():
    # the fine pattern keeps full resolution: where the canvas covers the image, it is the image
    image = viz.demo_image(64, 80)
    view = viz.vit_view(image, "fine")
    assert view.shape == image.shape and view.dtype == np.uint8
    np.testing.assert_array_equal(view, image)


def test_paint_tokens_inverts_uniform_tokens():
    pattern = fovit.get_pattern("foveated")
    patches = torch.arange(20.0)[:, None, None, None].expand(20, 1, 16, 16)
    canvas = viz.paint_tokens(pattern, patches)
    for index, (y0, x0, size) in enumerate(pattern.boxes.tolist()):
        assert (canvas[0, y0 : y0 + size, x0 : x0 + size] == index).all()
    with pytest.raises(ValueError, match=r"patches must have shape \(N, C, p, p\)"):
        viz.paint_tokens(pattern, patches[:5])


def test_draw_pattern_and_figure():
    image = viz.demo_image(120, 160)
    drawn = viz.draw_pattern(image, "foveated", (0.1, 0.2))
    assert drawn.shape == image.shape and (drawn != image).any()
    figure = viz.foveation_figure(image, "foveated", (0.1, 0.2))
    assert figure.shape[1] == 2 * 160 + 6 and figure.shape[0] > 120
    with pytest.raises(ValueError, match="share a height"):
        viz.side_by_side([image, image[:10]])


def test_show_cli_writes_png(tmp_path, capsys):
    cv2 = pytest.importorskip("cv2")
    out = tmp_path / "nested" / "fov.png"
    assert show.main(["--pattern", "foveated", "--gaze", "0.2", "-0.1", "--out", str(out)]) == 0
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    picture = cv2.imread(str(out))
    assert picture.shape == (240 + 18, 2 * 320 + 6, 3)
    # round trip through --image
    again = tmp_path / "again.png"
    assert show.main(["--image", str(out), "--pattern", "coarse", "--out", str(again)]) == 0
    assert again.is_file()
    assert "wrote" in capsys.readouterr().out
    assert not list(tmp_path.glob("**/*.tmp"))


def test_show_cli_errors(tmp_path, capsys):
    assert show.main(["--pattern", "nope", "--out", str(tmp_path / "x.png")]) == 2
    assert "unknown pattern 'nope'" in capsys.readouterr().err
    assert (
        show.main(["--image", str(tmp_path / "missing.png"), "--out", str(tmp_path / "x.png")]) == 2
    )
    assert "no image file" in capsys.readouterr().err
    assert not (tmp_path / "x.png").exists()

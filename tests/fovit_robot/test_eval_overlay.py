"""The evaluation video draws the boxes of the tokens the policy's ViT cut, in the env frame."""

import numpy as np
import torch
import torch.nn.functional as F

from fovit import Foveator
from fovit.patterns import rings
from fovit_robot.eval import draw_overlay, policy_view_boxes


def test_overlay_boxes_are_the_policys_tokens_in_frame_pixels():
    """The policy resizes a frame to its input size, then its ViT's Foveator (scale, sub-pixel
    shift) cuts the tokens: on a frame whose pixels hold their own row and column, each token
    inside the frame averages to the centre of its drawn box (minus the half-pixel convention)."""
    frame_hw, input_hw = (60, 80), (120, 160)
    rows = torch.arange(frame_hw[0], dtype=torch.float64)[:, None].expand(frame_hw)
    cols = torch.arange(frame_hw[1], dtype=torch.float64)[None].expand(frame_hw)
    frame = torch.stack([rows, cols])[None]
    seen = F.interpolate(frame, size=input_hw, mode="bilinear", align_corners=False)
    foveator = Foveator(rings(4, [1, 2, 4], [4, 4, 4]), scale=0.5, subpixel=True)
    for gaze in (torch.tensor([[0.21, -0.13]]), None):
        tokens = foveator(seen, gaze)
        boxes = torch.from_numpy(policy_view_boxes(frame_hw, foveator, gaze, input_hw))
        centre = (boxes[:, :2] + boxes[:, 2:]) / 2 - 0.5
        inside = (boxes[:, :2] >= 2).all(1) & (boxes[:, 2] <= 58) & (boxes[:, 3] <= 78)
        assert inside.sum() >= 16
        torch.testing.assert_close(tokens.patches[0].mean((2, 3))[inside], centre[inside])
    # without a resize the boxes are the Foveator's own
    same = policy_view_boxes(input_hw, foveator, None)
    np.testing.assert_array_equal(same, foveator.image_boxes(input_hw)[0].double().numpy())


def test_draw_overlay_marks_the_frame():
    frame = np.zeros((60, 80, 3), np.uint8)
    foveator = Foveator(rings(4, [1, 2, 4], [4, 4, 4]), scale=0.5)
    drawn = draw_overlay(frame, foveator, torch.tensor([[0.1, 0.2]]), (120, 160))
    assert drawn.shape == frame.shape and drawn.dtype == np.uint8 and drawn.any()
    assert not frame.any()

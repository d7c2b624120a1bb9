"""The MAE reconstruction figure: input | visible tokens | reconstruction | all tokens."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import torch
from torch import Tensor

from fovit.mae.model import MAE

__all__ = ["reconstruction_figure"]


def reconstruction_figure(
    mae: MAE,
    image: Tensor,
    gaze: Sequence[float] | None = None,
    seed: int = 0,
) -> Any:
    """The MAE figure for one image: input | visible tokens | reconstruction | all tokens.

    Every panel is the gaze-centred canvas: the input with the pattern drawn over it, the visible
    tokens (masked ones grey), the visible tokens plus the predicted ones (:meth:`MAE.reconstruct`)
    and every token as the encoder would see it (the best reconstruction at token resolution).

    Args:
        mae: a trained model.
        image: (3, H, W) float, normalised.
        gaze: (x, y) in [-1, 1]; default centred.
        seed: seed of the random mask.

    Returns:
        (H_c + label strip, 4 * W_c + 3 gaps, 3) uint8 RGB numpy array.
    """
    from fovit import viz
    from fovit.images import IMAGENET_MEAN, IMAGENET_STD

    device = next(mae.parameters()).device
    images = image[None].to(device)
    gaze_t = torch.tensor([list(gaze) if gaze is not None else [0.0, 0.0]], device=device)
    generator = torch.Generator(device=device).manual_seed(seed)
    was_training = mae.training
    mae.eval()
    with torch.no_grad():
        out = mae(images, gaze=gaze_t, generator=generator)
        recon = mae.reconstruct(out)[0]
        canvas = mae.encoder.foveator.canvas(images, gaze_t)[0]
    mae.train(was_training)
    pattern = mae.pattern
    patches = out.tokens.patches[0]
    valid = out.tokens.valid[0] > 0
    visible = out.visible[0]

    def picture(values: Tensor) -> Any:  # normalised (3, H, W), NaN = grey
        return viz.to_rgb_uint8(values, IMAGENET_MEAN, IMAGENET_STD)

    grey = float("nan")
    panels = [
        viz.draw_pattern(picture(canvas), pattern),
        picture(viz.paint_tokens(pattern, patches, visible, fill=grey)),
        picture(viz.paint_tokens(pattern, recon, valid, fill=grey)),
        picture(viz.paint_tokens(pattern, patches, valid, fill=grey)),
    ]
    labels = [
        "input",
        f"visible ({int(visible.sum())}/{pattern.num_tokens})",
        "reconstruction",
        "all tokens",
    ]
    return viz.side_by_side(panels, labels)

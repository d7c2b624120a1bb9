"""Pictures: a pattern's boxes over an image at a gaze, and what the ViT sees.

All pictures are ``(H, W, 3)`` uint8 RGB numpy arrays. opencv is imported lazily (only here and in
:mod:`fovit.show`), and matplotlib only by :func:`line_chart`, so ``import fovit`` stays light.
"""

from __future__ import annotations

import numbers
import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import Tensor

from fovit.foveate import Foveator
from fovit.patterns import Pattern, get_pattern
from fovit.utils import atomic_write_bytes

__all__ = [
    "LEVEL_COLOURS",
    "to_rgb_uint8",
    "image_boxes",
    "draw_pattern",
    "draw_boxes",
    "paint_tokens",
    "vit_view",
    "side_by_side",
    "foveation_figure",
    "demo_image",
    "read_image",
    "save_png",
    "line_chart",
]

# one colour per ring level (RGB), cycled for deeper patterns
LEVEL_COLOURS = [(255, 60, 60), (255, 200, 0), (60, 220, 60), (60, 160, 255), (220, 80, 255)]


# line chart colours (RGB): blue, orange, green, red, purple (matplotlib's first five)
SERIES_COLOURS = [(31, 119, 180), (255, 127, 14), (44, 160, 44), (214, 39, 40), (148, 103, 189)]


def _cv2() -> Any:
    try:
        import cv2
    except ImportError as error:  # pragma: no cover - opencv is a core dependency
        raise ImportError("fovit.viz needs opencv: pip install opencv-python-headless") from error
    return cv2


def to_rgb_uint8(
    image: Any, mean: Sequence[float] | None = None, std: Sequence[float] | None = None
) -> np.ndarray:
    """Any image to an ``(H, W, 3)`` uint8 RGB array.

    Args:
        image: uint8 ``(H, W, 3)`` / ``(H, W)`` array, or a float tensor/array ``(3, H, W)`` or
            ``(H, W, 3)`` in ``[0, 1]`` (or normalised, with ``mean``/``std``), or ``(1, H, W)``.
        mean, std: per-channel normalisation to undo (``x * std + mean``).
    """
    if isinstance(image, Tensor):
        image = image.detach().float().cpu().numpy()
    array = np.asarray(image)
    if array.ndim == 2:
        array = array[..., None]
    if array.ndim != 3:
        raise ValueError(f"image must be (H, W, 3), (3, H, W) or (H, W), got shape {array.shape}")
    if array.shape[0] in (1, 3) and array.shape[2] not in (1, 3):
        array = array.transpose(1, 2, 0)
    if array.shape[2] == 1:
        array = np.repeat(array, 3, axis=2)
    if array.shape[2] != 3:
        raise ValueError(f"image must have 1 or 3 channels, got shape {array.shape}")
    if array.dtype == np.uint8:
        return np.ascontiguousarray(array)
    array = array.astype(np.float32)
    if std is not None:
        array = array * np.asarray(std, dtype=np.float32)
    if mean is not None:
        array = array + np.asarray(mean, dtype=np.float32)
    array = np.nan_to_num(array, nan=0.5)
    return np.ascontiguousarray((np.clip(array, 0, 1) * 255).round().astype(np.uint8))


def _rgb_float(image: np.ndarray) -> Tensor:
    """(H, W, 3) uint8 -> (1, 3, H, W) float in [0, 1]."""
    return torch.from_numpy(image).permute(2, 0, 1)[None].float() / 255


def _foveator(
    pattern: Foveator | Pattern | str, scale: float = 1.0, subpixel: bool = False
) -> Foveator:
    """The Foveator whose tokens a picture shows: ``pattern`` itself when it is one (then
    ``scale`` and ``subpixel`` are its own), else one built from the three."""
    if not isinstance(pattern, Foveator):
        return Foveator(pattern, scale=scale, subpixel=subpixel)
    if (scale, subpixel) != (1.0, False) and (scale, subpixel) != (
        pattern.scale,
        pattern.subpixel,
    ):
        raise ValueError(
            f"got a Foveator (scale={pattern.scale}, subpixel={pattern.subpixel}) and also "
            f"scale={scale}, subpixel={subpixel}; a Foveator brings its own, pass those only "
            "with a pattern"
        )
    return pattern


def _gaze_tensor(gaze: Sequence[float] | Tensor | None) -> Tensor:
    """(1, 2) float32 gaze, as a forward call would get it (None: the centre)."""
    if gaze is None:
        return torch.zeros(1, 2)
    if isinstance(gaze, Tensor):
        return gaze.detach().reshape(1, 2).float().cpu()
    return torch.tensor([[float(gaze[0]), float(gaze[1])]], dtype=torch.float32)


def image_boxes(
    pattern: Foveator | Pattern | str,
    image_hw: tuple[int, int],
    gaze: Sequence[float] | Tensor | None = None,
    scale: float = 1.0,
    subpixel: bool = False,
) -> np.ndarray:
    """Where each token's box lies in the image (:meth:`fovit.foveate.Foveator.image_boxes`).

    Args:
        pattern: a :class:`~fovit.foveate.Foveator` (a ViT's ``vit.foveator``: its scale and
            sub-pixel setting included), or a pattern or name.
        image_hw: ``(H, W)`` of the image.
        gaze: ``(x, y)`` in ``[-1, 1]``; None is the centre.
        scale, subpixel: as :class:`~fovit.foveate.Foveator`, with a pattern.

    Returns:
        (N, 4) float64 ``(y0, x0, y1, x1)`` in image pixels (may extend past the image).
    """
    foveator = _foveator(pattern, scale, subpixel)
    boxes = foveator.image_boxes(image_hw, _gaze_tensor(gaze))[0]
    return boxes.detach().cpu().double().numpy()


def draw_pattern(
    image: Any,
    pattern: Foveator | Pattern | str,
    gaze: Sequence[float] | Tensor | None = None,
    scale: float = 1.0,
    subpixel: bool = False,
    thickness: int = 1,
) -> np.ndarray:
    """The pattern's boxes drawn over the image at a gaze, coloured by ring level.

    Args:
        image: anything :func:`to_rgb_uint8` accepts.
        pattern: a :class:`~fovit.foveate.Foveator` (its scale and sub-pixel setting included),
            or a pattern or name.
        gaze: ``(x, y)`` in ``[-1, 1]``; None is the centre.
        scale, subpixel: as :class:`~fovit.foveate.Foveator`, with a pattern.
        thickness: line width in pixels.

    Returns:
        (H, W, 3) uint8 RGB.
    """
    foveator = _foveator(pattern, scale, subpixel)
    picture = to_rgb_uint8(image)
    boxes = image_boxes(foveator, picture.shape[:2], gaze)
    return draw_boxes(picture, boxes, foveator.pattern.levels, gaze, thickness)


def draw_boxes(
    image: Any,
    boxes: np.ndarray,
    levels: Sequence[int] | np.ndarray,
    gaze: Sequence[float] | Tensor | None = None,
    thickness: int = 1,
) -> np.ndarray:
    """Boxes in image pixels drawn over the image, coloured by ring level, and the gaze as a cross.

    Args:
        image: anything :func:`to_rgb_uint8` accepts.
        boxes: (N, 4) ``(y0, x0, y1, x1)`` in image pixels, e.g. from :func:`image_boxes`.
        levels: (N,) ring level of each box (``pattern.levels``).
        gaze: ``(x, y)`` in ``[-1, 1]``; None is the centre.
        thickness: line width in pixels.

    Returns:
        (H, W, 3) uint8 RGB.
    """
    cv2 = _cv2()
    picture = to_rgb_uint8(image).copy()
    levels = np.asarray(levels).tolist()
    if np.shape(boxes) != (len(levels), 4):
        raise ValueError(
            f"boxes must have shape (N, 4) with one level each, got {np.shape(boxes)} boxes and "
            f"{len(levels)} levels"
        )
    for (y0, x0, y1, x1), level in zip(np.asarray(boxes, np.float64), levels, strict=True):
        colour = LEVEL_COLOURS[level % len(LEVEL_COLOURS)]
        top_left = (int(round(x0)), int(round(y0)))
        bottom_right = (int(round(x1)) - 1, int(round(y1)) - 1)
        cv2.rectangle(picture, top_left, bottom_right, colour, thickness)
    height, width = picture.shape[:2]
    gaze_xy = _gaze_tensor(gaze)[0].tolist()
    centre = (int(round((gaze_xy[0] + 1) / 2 * width)), int(round((gaze_xy[1] + 1) / 2 * height)))
    cv2.drawMarker(picture, centre, (255, 255, 255), cv2.MARKER_CROSS, 9, 1)
    return picture


def paint_tokens(
    pattern: Pattern | str, patches: Tensor, show: Tensor | None = None, fill: float = float("nan")
) -> Tensor:
    """Each token upsampled (nearest) back into its box on the canvas.

    Args:
        pattern: pattern or name.
        patches: (N, C, p, p) token pixels.
        show: optional (N,) bool: tokens to paint (others keep ``fill``).
        fill: value of canvas pixels no token paints.

    Returns:
        (C, H_c, W_c) float32 canvas.
    """
    pattern = get_pattern(pattern)
    p = pattern.token_size
    if patches.ndim != 4 or tuple(patches.shape[::2]) != (pattern.num_tokens, p):
        raise ValueError(
            f"patches must have shape (N, C, p, p) = ({pattern.num_tokens}, C, {p}, {p}), "
            f"got {tuple(patches.shape)}"
        )
    patches = patches.detach().float().cpu()
    canvas = torch.full((patches.shape[1], *pattern.canvas), fill)
    keep = [True] * pattern.num_tokens if show is None else show.tolist()
    for (y0, x0, size), patch, on in zip(pattern.boxes.tolist(), patches, keep, strict=True):
        if on:
            factor = size // p
            up = patch.repeat_interleave(factor, 1).repeat_interleave(factor, 2)
            canvas[:, y0 : y0 + size, x0 : x0 + size] = up
    return canvas


def vit_view(
    image: Any,
    pattern: Foveator | Pattern | str,
    gaze: Sequence[float] | Tensor | None = None,
    scale: float = 1.0,
    subpixel: bool = False,
) -> np.ndarray:
    """What the ViT sees, laid back onto the image frame: every token upsampled into its box.

    Image areas no token covers are grey.

    Args:
        image: anything :func:`to_rgb_uint8` accepts.
        pattern: a :class:`~fovit.foveate.Foveator` (its scale and sub-pixel setting included),
            or a pattern or name.
        gaze: ``(x, y)`` in ``[-1, 1]``; None is the centre.
        scale, subpixel: as :class:`~fovit.foveate.Foveator`, with a pattern.

    Returns:
        (H, W, 3) uint8 RGB, the size of the input.
    """
    picture = to_rgb_uint8(image)
    height, width = picture.shape[:2]
    foveator = _foveator(pattern, scale, subpixel)
    gaze_t = _gaze_tensor(gaze)
    tokens = foveator(
        _rgb_float(picture).to(foveator.boxes.device), gaze_t.to(foveator.boxes.device)
    )
    canvas = paint_tokens(foveator.pattern, tokens.patches[0])  # (3, H_c, W_c), NaN unpainted
    shift = foveator.shift((height, width), gaze_t)[0].double().cpu().numpy()
    scaled_h, scaled_w = foveator.scaled_size((height, width))
    # sample the canvas at each (resized) image pixel's centre: canvas = image + shift
    rows = np.floor((np.arange(height) + 0.5) * (scaled_h / height) + shift[0]).astype(np.int64)
    cols = np.floor((np.arange(width) + 0.5) * (scaled_w / width) + shift[1]).astype(np.int64)
    canvas_h, canvas_w = foveator.pattern.canvas
    inside = (rows[:, None] >= 0) & (rows[:, None] < canvas_h)
    inside = inside & (cols[None] >= 0) & (cols[None] < canvas_w)
    sampled = canvas.numpy()[:, rows.clip(0, canvas_h - 1)][:, :, cols.clip(0, canvas_w - 1)]
    sampled = np.where(inside[None], sampled, np.nan)
    return to_rgb_uint8(sampled)


def side_by_side(
    panels: Sequence[np.ndarray], labels: Sequence[str] | None = None, gap: int = 6
) -> np.ndarray:
    """Panels of equal height next to each other on white, with optional labels above.

    Args:
        panels: (H, W_i, 3) uint8 RGB arrays.
        labels: one caption per panel.
        gap: white pixels between panels.

    Returns:
        (H + label strip, sum W_i + gaps, 3) uint8 RGB.
    """
    cv2 = _cv2()
    if not panels:
        raise ValueError("side_by_side needs at least one panel")
    height = panels[0].shape[0]
    if any(panel.shape[0] != height for panel in panels):
        raise ValueError(f"panels must share a height, got {[panel.shape for panel in panels]}")
    if labels is not None and len(labels) != len(panels):
        raise ValueError(f"got {len(labels)} labels for {len(panels)} panels")
    strip = 0 if labels is None else max(18, height // 14)
    width = sum(panel.shape[1] for panel in panels) + gap * (len(panels) - 1)
    figure = np.full((height + strip, width, 3), 255, np.uint8)
    left = 0
    for index, panel in enumerate(panels):
        figure[strip:, left : left + panel.shape[1]] = panel
        if labels is not None:
            cv2.putText(
                figure,
                labels[index],
                (left + 2, int(strip * 0.75)),
                cv2.FONT_HERSHEY_SIMPLEX,
                strip / 36,
                (0, 0, 0),
                1,
                cv2.LINE_AA,
            )
        left += panel.shape[1] + gap
    return figure


def foveation_figure(
    image: Any,
    pattern: Foveator | Pattern | str,
    gaze: Sequence[float] | Tensor | None = None,
    scale: float = 1.0,
    subpixel: bool = False,
) -> np.ndarray:
    """Input with the pattern drawn at the gaze | what the ViT sees, side by side.

    Args:
        image: anything :func:`to_rgb_uint8` accepts.
        pattern: a :class:`~fovit.foveate.Foveator`, or a pattern or name.
        gaze: ``(x, y)`` in ``[-1, 1]``; None is the centre.
        scale, subpixel: as :class:`~fovit.foveate.Foveator`, with a pattern.

    Returns:
        (H + label strip, 2 W + gap, 3) uint8 RGB.
    """
    foveator = _foveator(pattern, scale, subpixel)
    gaze_xy = _gaze_tensor(gaze)[0].tolist()
    name = foveator.pattern.name or "pattern"
    return side_by_side(
        [draw_pattern(image, foveator, gaze_xy), vit_view(image, foveator, gaze_xy)],
        [
            f"{name}: {foveator.num_tokens} tokens, gaze ({gaze_xy[0]:+.2f}, {gaze_xy[1]:+.2f})",
            "what the ViT sees",
        ],
    )


def demo_image(height: int = 240, width: int = 320, seed: int = 0) -> np.ndarray:
    """A generated test picture with fine detail (checkerboard, rings, text, shapes).

    Returns:
        (height, width, 3) uint8 RGB.
    """
    cv2 = _cv2()
    rng = np.random.default_rng(seed)
    yy, xx = np.mgrid[0:height, 0:width].astype(np.float32)
    picture = np.stack(
        [80 + 120 * xx / max(width - 1, 1), 90 + 100 * yy / max(height - 1, 1), 150 + 0 * xx], -1
    )
    checker = ((yy // 8 + xx // 8) % 2).astype(np.float32)
    picture[: height // 3, : width // 3] = (60 + 160 * checker[: height // 3, : width // 3])[
        ..., None
    ]
    radius = np.hypot(yy - height * 0.6, xx - width * 0.7)
    rings = (np.sin(radius / 2.5) > 0).astype(np.float32)
    disk = radius < min(height, width) * 0.22
    picture[disk] = np.stack([230 * rings, 80 + 0 * rings, 60 + 120 * rings], -1)[disk]
    picture = np.ascontiguousarray(picture.clip(0, 255).astype(np.uint8))
    for _ in range(6):
        centre = (int(rng.integers(0, width)), int(rng.integers(0, height)))
        colour = tuple(int(c) for c in rng.integers(0, 256, 3))
        cv2.circle(picture, centre, int(rng.integers(4, 14)), colour, -1, cv2.LINE_AA)
    font_scale = max(height, 60) / 480
    cv2.putText(
        picture,
        "fovit",
        (width // 20, height - height // 10),
        cv2.FONT_HERSHEY_SIMPLEX,
        3 * font_scale,
        (255, 255, 255),
        2,
        cv2.LINE_AA,
    )
    cv2.putText(
        picture,
        "small print 0123456789",
        (width // 3, height // 2),
        cv2.FONT_HERSHEY_PLAIN,
        2 * font_scale,
        (10, 10, 10),
        1,
        cv2.LINE_AA,
    )
    return picture


def read_image(path: str | os.PathLike) -> np.ndarray:
    """Read an image file as (H, W, 3) uint8 RGB.

    Raises:
        FileNotFoundError: if the file is missing; ValueError if opencv cannot decode it.
    """
    cv2 = _cv2()
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"no image file at {os.fspath(path)!r}")
    data = np.frombuffer(path.read_bytes(), np.uint8)
    picture = cv2.imdecode(data, cv2.IMREAD_COLOR)
    if picture is None:
        raise ValueError(f"cannot decode {os.fspath(path)!r} as an image")
    return cv2.cvtColor(picture, cv2.COLOR_BGR2RGB)


def save_png(picture: np.ndarray, path: str | os.PathLike) -> Path:
    """Write an (H, W, 3) uint8 RGB array as PNG (atomically); returns the path."""
    cv2 = _cv2()
    picture = to_rgb_uint8(picture)
    ok, encoded = cv2.imencode(".png", cv2.cvtColor(picture, cv2.COLOR_RGB2BGR))
    if not ok:  # pragma: no cover - opencv failure
        raise RuntimeError(f"opencv could not encode a PNG of shape {picture.shape}")
    return atomic_write_bytes(encoded.tobytes(), path)


def _matplotlib_canvas() -> tuple[Any, Any]:
    """matplotlib's ``Figure`` and Agg canvas classes (no pyplot: no global figure state)."""
    try:
        from matplotlib.backends.backend_agg import FigureCanvasAgg
        from matplotlib.figure import Figure
    except ImportError as error:
        raise ImportError(
            "fovit.viz.line_chart needs matplotlib: pip install 'fovit[robot]' (or matplotlib)"
        ) from error
    return Figure, FigureCanvasAgg


def line_chart(
    series: dict[str, tuple[Sequence[float], Sequence[float]]],
    title: str = "",
    x_label: str = "",
    y_label: str = "",
    y_range: tuple[float, float] | None = None,
    size: tuple[int, int] = (360, 560),
) -> np.ndarray:
    """A line chart with markers, axes, ticks and a legend, drawn with matplotlib (imported here).

    Args:
        series: ``{name: (xs, ys)}``; each series is drawn in its own colour
            (:data:`SERIES_COLOURS`, cycled), in order.
        title, x_label, y_label: captions.
        y_range: fixed (low, high) for the y axis; default: the data's range.
        size: (height, width) of the picture in pixels.

    Returns:
        (height, width, 3) uint8 RGB.

    Raises:
        ValueError: no series, a series whose xs and ys differ in length or are empty, or a size
            that is not two positive integers.
    """
    if not series:
        raise ValueError("line_chart needs at least one series")
    for name, (xs, ys) in series.items():
        if len(xs) != len(ys) or len(xs) == 0:
            raise ValueError(
                f"line_chart: series {name!r} needs as many xs as ys (>= 1), "
                f"got {len(xs)} and {len(ys)}"
            )
    if len(size) != 2 or not all(
        isinstance(n, numbers.Integral) and not isinstance(n, bool) and n > 0 for n in size
    ):
        raise ValueError(f"line_chart: size must be (height, width) in pixels, got {size!r}")
    height, width = int(size[0]), int(size[1])
    figure_class, canvas_class = _matplotlib_canvas()
    dpi = 100
    figure = figure_class(figsize=(width / dpi, height / dpi), dpi=dpi, layout="constrained")
    canvas = canvas_class(figure)
    axes = figure.add_subplot()
    for index, (name, (xs, ys)) in enumerate(series.items()):
        colour = np.array(SERIES_COLOURS[index % len(SERIES_COLOURS)]) / 255
        # not clipped: points on the frame (0% or 100% of a fixed range) stay whole
        axes.plot(xs, ys, color=colour, linewidth=1.5, marker="o", markersize=5, clip_on=False,
                  label=name)  # fmt: skip
    smallest_x = min(min(float(x) for x in xs) for xs, _ in series.values())
    axes.set_xlim(left=min(0.0, smallest_x))
    if y_range is not None:
        axes.set_ylim(*y_range)
    axes.grid(axis="y", color=(0.85, 0.85, 0.85), linewidth=0.8)
    axes.set_axisbelow(True)
    axes.set_title(title, loc="left", fontsize=9)
    axes.set_xlabel(x_label, fontsize=8)
    axes.set_ylabel(y_label, fontsize=8)
    axes.tick_params(labelsize=7)
    axes.legend(loc="best", fontsize=7, frameon=False)
    canvas.draw()
    picture = np.asarray(canvas.buffer_rgba())[..., :3]
    if picture.shape[:2] != (height, width):  # pragma: no cover - rounding of the figure size
        picture = _cv2().resize(picture, (width, height), interpolation=_cv2().INTER_AREA)
    return np.ascontiguousarray(picture)

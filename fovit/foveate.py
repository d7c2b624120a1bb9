"""Gaze-centred foveation: cut a pattern's tokens out of a batch of images around per-sample gaze.

Coordinates (continuous, in pixels; pixel ``j`` spans ``[j, j + 1)``):

* Gaze ``(x, y)`` in ``[-1, 1]``: x right, y down; ``x = -1`` is the left edge of pixel column 0 and
  ``x = +1`` the right edge of column ``W - 1``, so the gaze point is ``u = (x + 1) / 2 * W``,
  ``v = (y + 1) / 2 * H``. Gaze outside ``[-1, 1]`` is allowed (the canvas then shows mostly
  padding).
* The canvas centre is ``(H_c / 2, W_c / 2)`` in the same convention: for an even canvas it is the
  corner shared by the four middle pixels.
* Shift and pad: canvas position ``X`` shows image position ``X - shift`` with
  ``shift = W_c / 2 - u`` (likewise in y); pixels from outside the image are 0.

By default (``subpixel=False``) the shift is rounded to the nearest whole pixel
(``floor(shift + 0.5)``) and the canvas is an exact integer translation of the image. "Whole-pixel
gaze" means the shift is already an integer: with an even canvas the gaze point ``u`` is a pixel
corner (e.g. gaze 0 on a 240x320 frame), and the pixel whose top-left corner is the gaze point lands
on canvas pixel ``(H_c / 2, W_c / 2)``. Each token is then exactly the area-average of its box
resampled to ``p x p``.

With ``subpixel=True`` the canvas is the bilinear interpolation of the zero-padded image at the real
shift, so tokens are differentiable with respect to the gaze as well as the pixels (equal to the
default mode when the shift is whole).

``scale`` maps image pixels to canvas pixels: the image is first resized to
``(round(H * scale), round(W * scale))`` (area averaging when shrinking, bilinear when enlarging)
and then foveated as above. ``scale=1`` (default) foveates the frame at its own resolution, without
squashing.

Implementation: shift, zero padding and box pooling are linear and separable, so for each group of
boxes sharing a pool factor ``f = size / p`` and phase, the group's pooled canvas is
``rows_b @ image_b @ cols_b^T`` with small per-sample 0/1 (bilinear in sub-pixel mode) weight
matrices built from the shift: two batched matmuls per group, no padded copy of the image and no
prefix sums (which lose precision in float32). Where a group spans a small part of the image, only
that window of image pixels is gathered first (factor-1 groups at a whole-pixel shift are copied
outright, with no matmul). All groups read the image through one autograd node
(:class:`_GatherWindows`) whose backward adds every group's gradient into a single image-sized
tensor, so gradients to the pixels cost about what the forward costs (a test bounds the backward's
memory at batch 64 for every built-in pattern). Tokens are then picked from the pooled maps
with precomputed index buffers, whole ``C x p x p`` cells at a time when the boxes sit on the
group's token grid (rings and grids do), pixel by pixel otherwise. No Python loop over tokens or
samples runs in ``forward`` and nothing branches on tensor values, so it runs on meta tensors and
under ``torch.compile``. Pixels are combined with weight 0 as well as 1, so images must be finite (a
NaN/inf pixel spreads to its whole row band).
"""

from __future__ import annotations

import contextlib
import math
from typing import Any, NamedTuple

import numpy as np
import torch
import torch.nn.functional as F
from torch import Tensor, nn

from fovit.patterns import MAX_CANVAS_SIDE, Pattern, get_pattern

__all__ = ["Foveator", "Tokens", "gaze_to_shift"]


MAX_SCALE = 64.0
"""Largest ``scale``: the image is resized by it before foveation, so a huge value is refused
rather than left to fail in an allocation. The resized image is bounded too: its sides may not
exceed :data:`fovit.patterns.MAX_CANVAS_SIDE` (a 200 x 200 image at scale 64 would be 2 GB)."""


class Tokens(NamedTuple):
    """Foveated tokens.

    Attributes:
        patches: (B, N, C, p, p) token pixels, in the images' dtype.
        valid: (B, N) float fraction of each token's source box that lies inside the image (float32,
            or float64 for float64 images).
    """

    patches: Tensor
    valid: Tensor


def gaze_to_shift(gaze: Tensor, image_hw: tuple[int, int], canvas_hw: tuple[int, int]) -> Tensor:
    """Real shift (canvas minus image position) that puts the gaze point on the canvas centre.

    Args:
        gaze: (B, 2) float, ``(x, y)`` in ``[-1, 1]``.
        image_hw: ``(H, W)`` of the image (after any scaling).
        canvas_hw: ``(H_c, W_c)`` of the canvas.

    Returns:
        (B, 2) shifts ``(shift_y, shift_x)`` in pixels, same dtype as ``gaze``.
    """
    height, width = image_hw
    canvas_h, canvas_w = canvas_hw
    shift_x = canvas_w / 2 - (gaze[:, 0] + 1) * (width / 2)
    shift_y = canvas_h / 2 - (gaze[:, 1] + 1) * (height / 2)
    return torch.stack([shift_y, shift_x], 1)


def _has_data(tensor: Tensor) -> bool:
    """False for meta and fake tensors and while torch.compile traces: value checks are skipped."""
    if tensor.device.type == "meta" or torch.compiler.is_compiling():
        return False
    from torch._subclasses.fake_tensor import is_fake

    return not is_fake(tensor)


class _Group(NamedTuple):
    """Boxes sharing one pool factor and phase, pooled together over their bounding region.

    ``y0, x0, y1, x1`` bound the region in canvas pixels; the pooled map is ``h x w`` with
    ``h = (y1 - y0) / factor``. ``cells`` tells whether every box sits on the region's grid of
    ``p x p`` pooled cells (then tokens are gathered as whole cells).
    """

    factor: int
    y0: int
    x0: int
    y1: int
    x1: int
    cells: bool
    dense: bool = False  # cells, and the boxes are every cell in row-major order


def _pooled_hw(group: _Group) -> tuple[int, int]:
    """(h, w) of a group's pooled map. A function, not a property of the NamedTuple: torch.compile
    (fullgraph) on torch 2.10 cannot trace a NamedTuple property."""
    return ((group.y1 - group.y0) // group.factor, (group.x1 - group.x0) // group.factor)


def _bin_table(
    start: int,
    factor: int,
    num_bins: int,
    first_position: int,
    length: int,
    value: float,
    device: torch.device,
    dtype: torch.dtype,
) -> Tensor:
    """Which bin each canvas position falls in, as a (length, num_bins) table.

    Row ``j`` is canvas position ``first_position + j``; it holds ``value`` in the column of its bin
    (bin ``k`` covers ``[start + k * factor, start + (k + 1) * factor)``) and 0 elsewhere.
    """
    positions = torch.arange(first_position, first_position + length, device=device)
    bins = torch.div(positions - start, factor, rounding_mode="floor")
    hit = bins[:, None] == torch.arange(num_bins, device=device)[None, :]
    return hit.to(dtype) * value


def _windows(table: Tensor, first_row: Tensor, rows: int) -> Tensor:
    """Per-sample windows of ``rows`` consecutive table rows, in one gather.

    Args:
        table: (J, K) contiguous.
        first_row: (B,) int64 first row of each window, ``0 <= first_row <= J - rows``.
        rows: window height.

    Returns:
        (B, rows, K).
    """
    num_rows, width = table.shape
    overlapping = table.as_strided((num_rows - rows + 1, rows * width), (width, 1))
    return overlapping.index_select(0, first_row).view(-1, rows, width)


class _Window(NamedTuple):
    """The pixels a group reads: ``image[b, :, rows[b, i], cols[b, j]]``.

    ``inside`` (B, h, w) marks the pixels that are really in the image (the indices are clamped);
    None when all are.
    """

    rows: Tensor  # (B, h) int64 in [0, H); consecutive when ``inside`` is None
    cols: Tensor  # (B, w) int64 in [0, W); likewise
    inside: Tensor | None = None


def _gather_window(images: Tensor, rows: Tensor, cols: Tensor) -> Tensor:
    """``out[b, c, i, j] = images[b, c, rows[b, i], cols[b, j]]``: whole rows (an embedding
    lookup), then columns (``gather``).

    Args:
        images: (B, C, H, W) contiguous.
        rows: (B, h) int64 row indices in ``[0, H)``.
        cols: (B, w) int64 column indices in ``[0, W)``.

    Returns:
        (B, C, h, w).
    """
    batch, channels, height, width = images.shape
    planes = torch.arange(batch * channels, device=images.device).view(batch, channels, 1) * height
    picked_rows = F.embedding(planes + rows[:, None], images.reshape(-1, width))  # (B, C, h, W)
    cols = cols[:, None, None, :].expand(-1, channels, rows.shape[1], -1)
    return picked_rows.gather(3, cols)


def _gather_block(images: Tensor, first_row: Tensor, first_col: Tensor, h: int, w: int) -> Tensor:
    """Per-sample ``h x w`` blocks at (first_row, first_col) inside the image, in one gather of
    whole blocks from an overlapping strided view (fast; forward only: the backward of this
    formulation would be the size of the view, which is why it only runs inside
    :class:`_GatherWindows`).

    Args:
        images: (B, C, H, W) contiguous.
        first_row, first_col: (B,) int64, with the block inside the image.

    Returns:
        (B, C, h, w).
    """
    batch, channels, height, width = images.shape
    plane = torch.arange(batch * channels, device=images.device).view(batch, channels)
    starts = plane * (height * width) + (first_row * width + first_col)[:, None]
    flat = images.reshape(-1)
    blocks = flat.as_strided((flat.numel() - (h - 1) * width - w + 1, h, w), (1, width, 1))
    return blocks.index_select(0, starts.reshape(-1)).view(batch, channels, h, w)


class _GatherWindows(torch.autograd.Function):
    """The pixels each group reads, in one autograd node: per group a window
    (:func:`_gather_window`) or the whole image.

    The backward adds every group's gradient into a single image-sized tensor: a copy of the
    gradient of the first whole-image read (or zeros), into which each window's gradient is added
    in place with one scatter. That costs about what the gathers cost, where separate gathers
    would give each group its own zero-filled image-sized gradient for autograd to sum (and the
    gradient of a gather from an overlapping strided view is the size of that view). Double
    backward works (the backward is made of differentiable ops).

    Inputs: images (B, C, H, W) contiguous; ``rows`` (B, sum_k h_k) and ``cols`` (B, sum_k w_k), the
    windows' row and column indices side by side; ``sizes``: per group ``(h_k, w_k, block_k)``
    (``block_k``: the indices are consecutive, so the window is gathered as whole blocks), or None
    for the whole image.
    Outputs: per group, its (B, C, h_k, w_k) window or the (B, C, H, W) image.
    """

    @staticmethod
    def forward(
        ctx: Any,
        images: Tensor,
        rows: Tensor,
        cols: Tensor,
        sizes: tuple[tuple[int, int, bool] | None, ...],
    ) -> tuple[Tensor, ...]:
        ctx.save_for_backward(rows, cols)
        ctx.image_shape = images.shape
        ctx.sizes = sizes
        windows = [size for size in sizes if size is not None]
        row_parts = iter(rows.split([size[0] for size in windows], 1))
        col_parts = iter(cols.split([size[1] for size in windows], 1))
        outputs = []
        for size in sizes:
            if size is None:
                outputs.append(images.view_as(images))
                continue
            window_rows, window_cols = next(row_parts), next(col_parts)
            if size[2]:
                block = _gather_block(images, window_rows[:, 0], window_cols[:, 0], *size[:2])
                outputs.append(block)
            else:
                outputs.append(_gather_window(images, window_rows, window_cols))
        return tuple(outputs)

    @staticmethod
    def backward(ctx: Any, *grads: Tensor | None) -> tuple[Tensor | None, ...]:
        rows, cols = ctx.saved_tensors
        if not ctx.needs_input_grad[0] or all(g is None for g in grads):
            return None, None, None, None
        batch, channels, height, width = ctx.image_shape
        whole = [
            g for g, size in zip(grads, ctx.sizes, strict=True) if size is None and g is not None
        ]
        if whole:  # a fresh tensor: incoming gradients are never written to
            grad = whole[0].clone(memory_format=torch.contiguous_format)
            for other in whole[1:]:
                grad += other
        else:
            present = next(g for g in grads if g is not None)
            grad = present.new_zeros(ctx.image_shape)
        flat = grad.view(batch * channels * height, width)
        planes = torch.arange(batch * channels, device=grad.device).view(batch, channels, 1, 1)
        windows = [size for size in ctx.sizes if size is not None]
        row_parts = iter(rows.split([size[0] for size in windows], 1))
        col_parts = iter(cols.split([size[1] for size in windows], 1))
        for size, window_grad in zip(ctx.sizes, grads, strict=True):
            if size is None:
                continue
            window_rows, window_cols = next(row_parts), next(col_parts)
            if window_grad is None:
                continue
            flat_rows = planes * height + window_rows[:, None, :, None]  # (B, C, h, 1)
            flat.index_put_(
                (flat_rows, window_cols[:, None, None, :]), window_grad, accumulate=True
            )
        return grad, None, None, None


class Foveator(nn.Module):
    """Cut a pattern's tokens out of images around per-sample gaze (see the module docstring).

    Args:
        pattern: a :class:`~fovit.patterns.Pattern` or a registered pattern name.
        scale: canvas pixels per image pixel (> 0); the image is resized by it before foveation.
        subpixel: use the real (not rounded) shift, bilinear in the pixels; differentiable in the
            gaze.

    Forward:
        images: (B, C, H, W) float, any H, W; finite. Channels-first only: a tensor whose last
            dimension is 1, 3 or 4 while its second is larger than 4 is taken for a channels-last
            (B, H, W, C) frame and refused with a ValueError (convert with
            ``frames.permute(0, 3, 1, 2).float() / 255``); uint8 is refused with a TypeError.
        gaze: (B, 2) float ``(x, y)`` in ``[-1, 1]`` (x right, y down), or None for the image
            centre.

    Returns:
        :class:`Tokens` with ``patches`` (B, N, C, p, p) and ``valid`` (B, N).
    """

    def __init__(self, pattern: Pattern | str, scale: float = 1.0, subpixel: bool = False) -> None:
        super().__init__()
        self.pattern = get_pattern(pattern)
        if isinstance(scale, bool) or not isinstance(scale, (int, float)):
            raise TypeError(f"scale must be a positive float, got {scale!r}")
        if not math.isfinite(scale) or not 0 < scale <= MAX_SCALE:
            raise ValueError(
                f"scale must be a positive finite float (at most {MAX_SCALE}), got {scale!r}"
            )
        self.scale = float(scale)
        if not isinstance(subpixel, bool):
            raise TypeError(f"subpixel must be a bool, got {subpixel!r}")
        self.subpixel = subpixel
        boxes = self.pattern.numpy_boxes()
        p = self.pattern.token_size
        self.token_size = p
        self.num_tokens = len(boxes)
        # int64 so that module.half() / .to(dtype) cannot round them
        self.register_buffer("boxes", torch.tensor(boxes), persistent=False)
        y0, x0, size = boxes[:, 0], boxes[:, 1], boxes[:, 2]
        factor = size // p
        keys = sorted(
            {(int(f), int(a % f), int(b % f)) for f, a, b in zip(factor, y0, x0, strict=True)}
        )
        groups: list[_Group] = []
        concatenated: list[np.ndarray] = []
        for key_index, (f, phase_y, phase_x) in enumerate(keys):
            members = np.flatnonzero((factor == f) & (y0 % f == phase_y) & (x0 % f == phase_x))
            gy0, gx0 = int(y0[members].min()), int(x0[members].min())
            gy1 = int((y0[members] + size[members]).max())
            gx1 = int((x0[members] + size[members]).max())
            row = (y0[members] - gy0) // f  # first pooled row / column of each box
            col = (x0[members] - gx0) // f
            cells = bool(
                np.all(row % p == 0)
                and np.all(col % p == 0)
                and ((gy1 - gy0) // f) % p == 0
                and ((gx1 - gx0) // f) % p == 0
            )
            pooled_w = (gx1 - gx0) // f
            dense = False
            if cells:
                index = np.stack([row // p, col // p])  # (2, n) cell row and column
                cell_ids = index[0] * (pooled_w // p) + index[1]
                grid_cells = ((gy1 - gy0) // f // p) * (pooled_w // p)
                dense = bool(np.array_equal(cell_ids, np.arange(grid_cells)))
            else:
                ii = np.arange(p)
                base = row * pooled_w + col
                index = (base[:, None, None] + ii[None, :, None] * pooled_w + ii).reshape(-1)
            self.register_buffer(f"group{key_index}_index", torch.tensor(index), persistent=False)
            groups.append(_Group(f, gy0, gx0, gy1, gx1, cells, dense))
            concatenated.append(members)
        self.groups = tuple(groups)
        order = np.concatenate(concatenated)
        self.needs_reorder = not np.array_equal(order, np.arange(len(boxes)))
        # position of token n inside the group-ordered concatenation
        self.register_buffer(
            "token_order", torch.tensor(np.argsort(order, kind="stable")), persistent=False
        )

    def extra_repr(self) -> str:
        return (
            f"pattern={self.pattern!r}, scale={self.scale}, subpixel={self.subpixel}, "
            f"pool_factors={[g.factor for g in self.groups]}"
        )

    # -- input checks ------------------------------------------------------------------------------
    @staticmethod
    def check_inputs(images: Tensor, gaze: Tensor | None) -> None:
        """Raise TypeError/ValueError naming the expected shape or dtype."""
        if not isinstance(images, Tensor):
            raise TypeError(
                f"images must be a torch.Tensor (B, C, H, W), got {type(images).__name__}"
            )
        if images.ndim != 4:
            raise ValueError(
                f"images must have shape (B, C, H, W), got shape {tuple(images.shape)}"
            )
        if images.shape[-1] in (1, 3, 4) and images.shape[1] > 4:
            raise ValueError(
                f"images of shape {tuple(images.shape)} look channels-last (B, H, W, C), the "
                "layout of simulator and OpenCV frames; the Foveator takes channels-first "
                "(B, C, H, W): pass images.permute(0, 3, 1, 2) (and .float() / 255 for uint8)"
            )
        if not images.is_floating_point():
            raise TypeError(
                f"images must be a float tensor (B, C, H, W), got dtype {images.dtype}; "
                "convert first, e.g. images.float() / 255"
            )
        if min(images.shape) < 1:
            raise ValueError(
                f"images must be non-empty (B, C, H, W), got shape {tuple(images.shape)}"
            )
        if gaze is None:
            return
        if not isinstance(gaze, Tensor):
            raise TypeError(
                f"gaze must be a torch.Tensor (B, 2) or None, got {type(gaze).__name__}"
            )
        if gaze.ndim != 2 or gaze.shape[1] != 2:
            raise ValueError(
                f"gaze must have shape (B, 2) as (x, y), got shape {tuple(gaze.shape)}"
            )
        if not gaze.is_floating_point():
            raise TypeError(f"gaze must be a float tensor (B, 2), got dtype {gaze.dtype}")
        if gaze.shape[0] != images.shape[0]:
            raise ValueError(
                f"batch size mismatch: images have B={images.shape[0]} but gaze has shape "
                f"{tuple(gaze.shape)}; expected gaze (B, 2) = ({images.shape[0]}, 2)"
            )
        if _has_data(gaze) and not bool(torch.isfinite(gaze).all()):
            raise ValueError(f"gaze must be finite (no NaN/inf), got {gaze.tolist()}")

    # -- geometry: where the tokens come from ----------------------------------------------------
    def scaled_size(self, image_hw: tuple[int, int]) -> tuple[int, int]:
        """The size an ``(H, W)`` image is resized to before foveation: ``round(H * scale)`` by
        ``round(W * scale)``, at least 1 (``(H, W)`` itself at ``scale=1``)."""
        height, width = image_hw
        if self.scale == 1.0:
            return height, width
        return max(1, round(height * self.scale)), max(1, round(width * self.scale))

    def shift(self, image_hw: tuple[int, int], gaze: Tensor | None = None) -> Tensor:
        """The shift that :meth:`forward` uses: canvas position minus scaled-image position.

        Canvas pixel ``X`` shows scaled-image position ``X - shift``. The shift puts the gaze point
        on the canvas centre (:func:`gaze_to_shift`), clamped to where the canvas is all padding
        either way, and rounded to whole pixels (``floor(shift + 0.5)``) unless ``subpixel``.

        Args:
            image_hw: ``(H, W)`` of the images as given to :meth:`forward` (before ``scale``).
            gaze: (B, 2) float ``(x, y)`` in ``[-1, 1]``, or None for one centred gaze (B = 1).

        Returns:
            (B, 2) ``(shift_y, shift_x)`` in canvas pixels, in ``gaze``'s dtype (at least
            float32), on its device.
        """
        height, width = self.scaled_size(image_hw)
        canvas_h, canvas_w = self.pattern.canvas
        if gaze is None:
            gaze = torch.zeros(1, 2, dtype=torch.float32, device=self.boxes.device)
        gaze = gaze.to(dtype=torch.promote_types(gaze.dtype, torch.float32))
        shift = gaze_to_shift(gaze, (height, width), (canvas_h, canvas_w))
        # Beyond these limits the canvas is all padding either way; clamping keeps the ints small.
        low = shift.new_tensor([-height - 2.0, -width - 2.0])
        high = shift.new_tensor([canvas_h + 2.0, canvas_w + 2.0])
        shift = torch.maximum(torch.minimum(shift, high), low)
        return shift if self.subpixel else torch.floor(shift + 0.5)

    def image_boxes(self, image_hw: tuple[int, int], gaze: Tensor | None = None) -> Tensor:
        """Where every token's source box lies in the image, for each gaze.

        Token ``n`` of :meth:`forward` is the area average of box ``n`` of the scaled image (the
        pattern's box moved by :meth:`shift`); this is that box in the pixels of the image as
        given, ``scale`` undone. Pixel ``j`` spans ``[j, j + 1)``; boxes may extend past the image
        (that part is padding, see ``Tokens.valid``).

        Args:
            image_hw: ``(H, W)`` of the images as given to :meth:`forward`.
            gaze: (B, 2) float ``(x, y)`` in ``[-1, 1]``, or None for one centred gaze (B = 1).

        Returns:
            (B, N, 4) ``(y0, x0, y1, x1)`` in image pixels, in the dtype of :meth:`shift`.
        """
        shift = self.shift(image_hw, gaze)
        scaled_h, scaled_w = self.scaled_size(image_hw)
        per_pixel = shift.new_tensor([scaled_h / image_hw[0], scaled_w / image_hw[1]])
        boxes = self.boxes.to(device=shift.device, dtype=shift.dtype)
        top_left = (boxes[None, :, :2] - shift[:, None]) / per_pixel  # (B, N, 2)
        size = boxes[None, :, 2:] / per_pixel  # (1, N, 2)
        return torch.cat([top_left, top_left + size], 2)

    # -- the pieces ------------------------------------------------------------------------------
    def _prepare(self, images: Tensor, gaze: Tensor | None) -> tuple[Tensor, Tensor]:
        """Check, rescale, and turn gaze into a (B, 2) canvas-pixel shift ``(shift_y, shift_x)``."""
        self.check_inputs(images, gaze)
        image_hw = (images.shape[2], images.shape[3])
        if self.scale != 1.0:
            size = self.scaled_size(image_hw)
            if max(size) > MAX_CANVAS_SIDE:  # before the resize allocates it
                raise ValueError(
                    f"scale {self.scale:g} resizes {image_hw[0]}x{image_hw[1]} images to "
                    f"{size[0]}x{size[1]}; a resized image has sides of at most {MAX_CANVAS_SIDE} "
                    "pixels (the largest canvas): use a smaller scale or smaller images"
                )
            if self.scale < 1.0:
                images = F.interpolate(images, size=size, mode="area")
            else:
                images = F.interpolate(images, size=size, mode="bilinear", align_corners=False)
        if gaze is None:
            gaze = torch.zeros(images.shape[0], 2, device=images.device, dtype=torch.float32)
        return images, self.shift(image_hw, gaze.to(images.device))

    def _axis_weights(
        self,
        group: _Group,
        axis: int,
        image_length: int,
        first_position: Tensor,
        length: int,
        whole: Tensor,
        frac: Tensor | None,
        dtype: torch.dtype,
    ) -> Tensor:
        """Weights from image positions to the group's bins along one axis.

        Image position ``r`` lands on canvas position ``r + whole`` (weight ``1 - frac``) and, in
        sub-pixel mode, also on ``r + whole + 1`` (weight ``frac``).

        Args:
            group: the group.
            axis: 0 for rows, 1 for columns.
            image_length: image size along the axis.
            first_position: (B,) first image position of each sample's window.
            length: window length L.
            whole: (B,) integer shift, clamped as in :meth:`_prepare`.
            frac: (B,) fractional shift, or None (whole-pixel mode).
            dtype: weight dtype.

        Returns:
            (B, L, K) weights; K bins.
        """
        canvas_length = self.pattern.canvas[axis]
        start = group.y0 if axis == 0 else group.x0
        num_bins = _pooled_hw(group)[axis]
        # canvas positions r + whole (+1) lie in [lowest, lowest + table_length)
        lowest = -image_length - 3
        table_length = 2 * image_length + canvas_length + 8
        # rows carry 1 / factor^2 so no division follows, except in low precision where the
        # rounded 1 / factor^2 would bias every token: there the sums are divided afterwards
        exact_scale = dtype in (torch.float32, torch.float64)
        value = 1.0 / group.factor**2 if axis == 0 and exact_scale else 1.0
        table = self._cached(
            ("bins", group, axis, image_length, first_position.device, dtype),
            lambda: _bin_table(
                start,
                group.factor,
                num_bins,
                lowest,
                table_length,
                value,
                first_position.device,
                dtype,
            ),
            first_position,
        )
        offset = first_position + whole - lowest
        weights = _windows(table, offset, length)
        if frac is None:
            return weights
        frac = frac.to(dtype)[:, None, None]
        return weights * (1 - frac) + _windows(table, offset + 1, length) * frac

    def _cached(self, key: tuple, build: Any, like: Tensor) -> Tensor:
        """Shape-only tables (no data dependence) are built once per image size, device, dtype.

        Nothing is cached while tracing or for meta/fake tensors.
        """
        if not _has_data(like):
            return build()
        cache = self.__dict__.setdefault("_table_cache", {})
        if key not in cache:
            cache[key] = build()
        return cache[key]

    def _window(self, shift: Tensor, group: _Group, image_hw: tuple[int, int]) -> _Window | None:
        """The window of image pixels that can reach a group's region, or None for the whole
        image (when the window would save little).

        Factor-1 groups at a whole-pixel shift read exactly their canvas region (clamped, with an
        ``inside`` mask): nothing is pooled, so copying beats the matmuls of :meth:`_pool` by far.
        Pooled groups read the band of rows and columns their region spans, clamped into the image.
        """
        height, width = image_hw
        device = shift.device
        if group.factor == 1 and not self.subpixel:
            whole = shift.long()
            rows = torch.arange(group.y0, group.y1, device=device)[None] - whole[:, :1]  # (B, h)
            cols = torch.arange(group.x0, group.x1, device=device)[None] - whole[:, 1:]  # (B, w)
            inside = ((rows >= 0) & (rows < height))[:, :, None] & ((cols >= 0) & (cols < width))[
                :, None
            ]
            return _Window(rows.clamp(0, height - 1), cols.clamp(0, width - 1), inside)
        extra = 1 if self.subpixel else 0
        band_h = min(group.y1 - group.y0 + extra, height)
        band_w = min(group.x1 - group.x0 + extra, width)
        if band_h * band_w > 0.6 * height * width:
            return None
        whole = torch.floor(shift).long()
        first_row = (group.y0 - extra - whole[:, 0]).clamp(0, height - band_h)  # (B,)
        first_col = (group.x0 - extra - whole[:, 1]).clamp(0, width - band_w)
        return _Window(
            first_row[:, None] + torch.arange(band_h, device=device),
            first_col[:, None] + torch.arange(band_w, device=device),
        )

    def _regions(self, images: Tensor, shift: Tensor, groups: tuple[_Group, ...]) -> list[Tensor]:
        """(B, C, h, w) canvas region of each group (pooled by its factor)."""
        images = images.contiguous()
        image_hw = (images.shape[2], images.shape[3])
        windows = [self._window(shift, group, image_hw) for group in groups]
        used = [w for w in windows if w is not None]
        empty = torch.zeros(shift.shape[0], 0, dtype=torch.long, device=shift.device)
        rows = torch.cat([w.rows for w in used], 1) if used else empty
        cols = torch.cat([w.cols for w in used], 1) if used else empty
        sizes = tuple(
            None if w is None else (w.rows.shape[1], w.cols.shape[1], w.inside is None)
            for w in windows
        )
        sources = _GatherWindows.apply(images, rows, cols, sizes)
        regions = []
        for group, window, source in zip(groups, windows, sources, strict=True):
            if window is not None and window.inside is not None:  # a copied factor-1 region
                regions.append(source * window.inside[:, None].to(images.dtype))
            else:
                regions.append(self._pool(source, window, shift, group, image_hw))
        return regions

    def _pool(
        self,
        source: Tensor,
        window: _Window | None,
        shift: Tensor,
        group: _Group,
        image_hw: tuple[int, int],
    ) -> Tensor:
        """Pooled canvas of one group: bin means ``rows_b @ source_b @ cols_b^T``.

        Args:
            source: (B, C, h, w) the group's window of the image, or the whole image.
            window: where ``source`` lies in the image (None: it is the whole image).
            shift: (B, 2) ``(shift_y, shift_x)``.
            group: the group's region and factor.
            image_hw: ``(H, W)`` of the image.

        Returns:
            (B, C, h, w) bin means in the images' dtype (a transposed view).
        """
        batch, channels, band_h, band_w = source.shape
        height, width = image_hw
        dtype = source.dtype
        whole = torch.floor(shift)
        frac = (shift - whole) if self.subpixel else None
        whole = whole.long()
        pooled_h, pooled_w = _pooled_hw(group)
        if window is None:
            first_row = first_col = torch.zeros_like(whole[:, 0])
        else:
            first_row, first_col = window.rows[:, 0], window.cols[:, 0]
        source = source.reshape(batch, channels * band_h, band_w)
        cols = self._axis_weights(
            group,
            1,
            width,
            first_col,
            band_w,
            whole[:, 1],
            None if frac is None else frac[:, 1],
            dtype,
        )  # (B, band_w, w)
        rows = self._axis_weights(
            group,
            0,
            height,
            first_row,
            band_h,
            whole[:, 0],
            None if frac is None else frac[:, 0],
            dtype,
        )  # (B, band_h, h)
        band = band_h
        summed = torch.bmm(source, cols)  # (B, C * band, w)
        summed = summed.view(batch, channels, band, pooled_w).transpose(1, 2)
        summed = torch.bmm(rows.transpose(1, 2), summed.reshape(batch, band, channels * pooled_w))
        summed = summed.view(batch, pooled_h, channels, pooled_w).transpose(1, 2)
        if group.factor > 1 and dtype not in (torch.float32, torch.float64):
            summed = summed / (group.factor * group.factor)
        return summed

    def _valid(self, shift: Tensor, image_hw: tuple[int, int]) -> Tensor:
        """(B, N) fraction of each box inside the image, analytic from the shift."""
        height, width = image_hw
        boxes = self.boxes.to(shift.dtype)
        top = boxes[None, :, 0] - shift[:, :1]  # box edges in image pixels, (B, N)
        left = boxes[None, :, 1] - shift[:, 1:]
        size = boxes[None, :, 2]
        overlap_y = ((top + size).clamp(max=height) - top.clamp(min=0)).clamp(min=0)
        overlap_x = ((left + size).clamp(max=width) - left.clamp(min=0)).clamp(min=0)
        return overlap_y * overlap_x / (size * size)

    def canvas(self, images: Tensor, gaze: Tensor | None = None) -> Tensor:
        """The whole shifted, zero-padded canvas (what the pattern is laid over).

        Args:
            images: (B, C, H, W) float.
            gaze: (B, 2) float or None.

        Returns:
            (B, C, H_c, W_c) in the images' dtype.
        """
        images, shift = self._prepare(images, gaze)
        canvas_h, canvas_w = self.pattern.canvas
        whole_canvas = _Group(1, 0, 0, canvas_h, canvas_w, False)
        return self._regions(images, shift, (whole_canvas,))[0].contiguous()

    def _group_tokens(self, pooled: Tensor, group: _Group, index: Tensor) -> Tensor:
        """Tokens of one group from its pooled map.

        Args:
            pooled: (B, C, h, w), any strides.
            group: the group.
            index: (2, n) cell rows and columns, or (n * p * p,) pixel ids into the pooled map.

        Returns:
            (B, n, C * p * p).
        """
        batch, channels, pooled_h, pooled_w = pooled.shape
        p = self.token_size
        if group.cells:
            grid_h, grid_w = pooled_h // p, pooled_w // p
            cells = pooled.unflatten(2, (grid_h, p)).unflatten(4, (grid_w, p))
            cells = cells.permute(0, 2, 4, 1, 3, 5)  # (B, grid_h, grid_w, C, p, p)
            if group.dense:
                return cells.reshape(batch, grid_h * grid_w, channels * p * p)
            return cells[:, index[0], index[1]].reshape(batch, -1, channels * p * p)
        offsets = torch.arange(batch, device=pooled.device)[:, None]
        table = pooled.permute(0, 2, 3, 1).reshape(batch * pooled_h * pooled_w, channels)
        picked = F.embedding(offsets * (pooled_h * pooled_w) + index, table)  # (B, n*p*p, C)
        picked = picked.view(batch, -1, p * p, channels).transpose(2, 3)
        return picked.reshape(batch, -1, channels * p * p)

    def forward(self, images: Tensor, gaze: Tensor | None = None) -> Tokens:
        """Foveate ``images`` (B, C, H, W) around ``gaze`` (B, 2); returns :class:`Tokens`.

        Computed in the images' own dtype also under autocast (which would run the pooling
        matmuls in bf16 or fp16 and round every pixel sum).
        """
        images, shift = self._prepare(images, gaze)
        batch, channels = images.shape[:2]
        p = self.token_size
        pieces = []
        device_type = images.device.type
        with (
            torch.autocast(device_type, enabled=False)
            if device_type in ("cpu", "cuda")
            else (contextlib.nullcontext())
        ):
            regions = self._regions(images, shift, self.groups)
        for group_index, (group, pooled) in enumerate(zip(self.groups, regions, strict=True)):
            index = getattr(self, f"group{group_index}_index")
            pieces.append(self._group_tokens(pooled, group, index))
        tokens = pieces[0] if len(pieces) == 1 else torch.cat(pieces, 1)  # (B, N, C*p*p)
        if self.needs_reorder:
            tokens = tokens.index_select(1, self.token_order)
        patches = tokens.view(batch, self.num_tokens, channels, p, p)
        valid = self._valid(shift, tuple(images.shape[2:]))
        valid_dtype = torch.float64 if images.dtype == torch.float64 else torch.float32
        return Tokens(patches, valid.to(valid_dtype))

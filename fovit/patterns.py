"""Tokenization patterns: where on the canvas each token comes from.

A :class:`Pattern` is immutable, validated data: a canvas ``(H, W)`` in pixels, a token size ``p``
and one square source box ``(y0, x0, size)`` per token, plus the ring level of every token. Each
token is the area-average of its box resampled to ``p x p``, so a box's size must be a multiple of
``p``.

Constructors:

* :func:`grid`: a uniform grid (the paper's ``fine`` and ``coarse`` patterns).
* :func:`rings`: concentric rings with Segment-This-Thing semantics (the ``foveated`` and ``stt``
  patterns).
* :func:`from_boxes`: any list of non-overlapping square boxes.

Named patterns live in a registry (:func:`register_pattern`, :func:`get_pattern`,
:func:`list_patterns`).
"""

from __future__ import annotations

import bisect
import heapq
from collections.abc import Callable, Iterable, Mapping, Sequence
from typing import Any

import numpy as np
import torch

from fovit.registry import Registry

__all__ = [
    "PATTERNS",
    "MAX_CANVAS_SIDE",
    "MAX_TOKENS",
    "Pattern",
    "grid",
    "rings",
    "from_boxes",
    "grid_shape",
    "register_pattern",
    "get_pattern",
    "list_patterns",
]


MAX_CANVAS_SIDE = 8192
"""Largest canvas side in pixels (six times the largest built-in canvas, stt's 1280). The
Foveator's index tables grow with the canvas, so a larger one is refused with a message rather
than left to fail in an allocation."""


MAX_TOKENS = 1 << 16
"""Most tokens (boxes) a pattern may have (the largest built-in has 324): a grid of 1-pixel
patches over a large canvas is refused before millions of boxes are built."""


def _check_token_count(count: int, what: str) -> None:
    if count > MAX_TOKENS:
        raise ValueError(f"{what} would have {count} tokens; at most {MAX_TOKENS} are allowed")


def _as_positive_int(value: Any, what: str, limit: int | None = None) -> int:
    """Return ``value`` as an int, or raise if it is not a positive whole number (at most
    ``limit``)."""
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
        if isinstance(value, (float, np.floating)) and float(value).is_integer():
            value = int(value)
        else:
            raise TypeError(f"{what} must be a positive int, got {value!r}")
    value = int(value)
    if value <= 0:
        raise ValueError(f"{what} must be a positive int, got {value}")
    if limit is not None and value > limit:
        raise ValueError(f"{what} must be at most {limit} pixels, got {value}")
    return value


def _as_canvas(canvas: Any) -> tuple[int, int]:
    if isinstance(canvas, (int, np.integer)) and not isinstance(canvas, bool):
        canvas = (canvas, canvas)
    if isinstance(canvas, (str, bytes)) or not isinstance(canvas, Sequence) or len(canvas) != 2:
        raise ValueError(f"canvas must be (H, W), got {canvas!r}")
    return (
        _as_positive_int(canvas[0], "canvas H", MAX_CANVAS_SIDE),
        _as_positive_int(canvas[1], "canvas W", MAX_CANVAS_SIDE),
    )


def _as_box_array(boxes: Any) -> np.ndarray:
    """Boxes as an (N, 3) int64 array, or a clear error."""
    if isinstance(boxes, torch.Tensor):
        boxes = boxes.detach().cpu().numpy()
    if isinstance(boxes, (str, bytes)):
        raise TypeError(f"boxes must be an (N, 3) list of (y0, x0, size), got {boxes!r}")
    try:
        array = np.asarray(boxes)
    except (ValueError, TypeError) as error:  # ragged input
        raise ValueError(
            f"boxes must be an (N, 3) list of (y0, x0, size), got {boxes!r}"
        ) from error
    if array.size == 0:
        raise ValueError("a pattern needs at least one box, got an empty box list")
    if array.ndim != 2 or array.shape[1] != 3:
        raise ValueError(
            f"boxes must have shape (N, 3) rows (y0, x0, size), got shape {array.shape}"
        )
    _check_token_count(len(array), "the pattern")
    if array.dtype.kind == "O":  # Python ints beyond int64, or mixed objects
        try:
            array = array.astype(np.float64)
        except (TypeError, ValueError, OverflowError) as error:
            raise TypeError(f"boxes must be integers, got {boxes!r}") from error
    if array.dtype.kind not in "iuf":
        raise TypeError(f"boxes must be integers, got dtype {array.dtype}")
    if array.dtype.kind == "f":
        whole = np.isfinite(array) & (array == np.round(array))
        if not whole.all():
            bad = int(np.argmax(~whole.all(1)))
            raise ValueError(f"box {bad} {array[bad].tolist()} must hold whole pixel numbers")
    # Compared before the cast to int64 (which would wrap or warn): no valid box reaches this far.
    beyond = (array > MAX_CANVAS_SIDE) | (array < -MAX_CANVAS_SIDE)
    if beyond.any():
        bad = int(np.argmax(beyond.any(1)))
        raise ValueError(
            f"box {bad} {array[bad].tolist()} lies outside any canvas (coordinates and sizes "
            f"are at most {MAX_CANVAS_SIDE} pixels)"
        )
    return array.astype(np.int64)


class Pattern:
    """An immutable, validated tokenization pattern.

    Args:
        canvas: ``(H, W)`` of the canvas in pixels (an int means square); each side at most
            :data:`MAX_CANVAS_SIDE`.
        token_size: side ``p`` of every token in pixels; each box is resampled to ``p x p``.
        boxes: ``(N, 3)`` integer rows ``(y0, x0, size)`` in canvas pixels; boxes are square, lie
            inside the canvas, do not overlap, and ``size`` is a positive multiple of
            ``token_size``.
        levels: ``(N,)`` ring level per token (non-negative); defaults to all 0.
        name: optional display name (not part of equality).

    Raises:
        ValueError: naming the box and the rule it breaks.
    """

    __slots__ = ("_canvas", "_token_size", "_boxes", "_levels", "_name")

    def __init__(
        self,
        canvas: tuple[int, int] | int,
        token_size: int,
        boxes: Any,
        levels: Any = None,
        name: str | None = None,
    ) -> None:
        canvas_hw = _as_canvas(canvas)
        token_size = _as_positive_int(token_size, "token_size", MAX_CANVAS_SIDE)
        if name is not None and not isinstance(name, str):
            raise TypeError(f"pattern name must be a str or None, got {name!r}")
        array = _as_box_array(boxes)
        if levels is None:
            level_array = np.zeros(len(array), dtype=np.int64)
        else:
            if isinstance(levels, torch.Tensor):
                levels = levels.detach().cpu().numpy()
            level_array = np.asarray(levels)
            if level_array.shape != (len(array),) or level_array.dtype.kind not in "iu":
                raise ValueError(
                    f"levels must be {len(array)} integers (one per box), got {levels!r}"
                )
            level_array = level_array.astype(np.int64)
            if (level_array < 0).any():
                bad = int(np.argmax(level_array < 0))
                raise ValueError(f"level of box {bad} must be >= 0, got {int(level_array[bad])}")
        _validate_boxes(canvas_hw, token_size, array)
        array.setflags(write=False)
        level_array.setflags(write=False)
        for key, value in (
            ("_canvas", canvas_hw),
            ("_token_size", token_size),
            ("_boxes", array),
            ("_levels", level_array),
            ("_name", name),
        ):
            object.__setattr__(self, key, value)

    # -- read-only views -------------------------------------------------------------------------
    @property
    def canvas(self) -> tuple[int, int]:
        """``(H, W)`` of the canvas in pixels."""
        return self._canvas

    @property
    def token_size(self) -> int:
        """Side ``p`` of each token in pixels."""
        return self._token_size

    @property
    def num_tokens(self) -> int:
        """Number of tokens ``N``."""
        return len(self._boxes)

    @property
    def boxes(self) -> torch.Tensor:
        """``(N, 3)`` int64 rows ``(y0, x0, size)`` in canvas pixels (a fresh copy)."""
        return torch.from_numpy(self._boxes.copy())

    @property
    def levels(self) -> torch.Tensor:
        """``(N,)`` int64 ring level of each token (a fresh copy)."""
        return torch.from_numpy(self._levels.copy())

    @property
    def num_levels(self) -> int:
        """Number of distinct ring levels."""
        return len(np.unique(self._levels))

    @property
    def name(self) -> str | None:
        """Display name, if the pattern came from the registry or was given one."""
        return self._name

    @property
    def centers(self) -> torch.Tensor:
        """``(N, 2)`` float32 box centres ``(cy, cx)`` in canvas pixels."""
        b = self._boxes.astype(np.float64)
        return torch.from_numpy(np.stack([b[:, 0] + b[:, 2] / 2, b[:, 1] + b[:, 2] / 2], 1)).float()

    @property
    def sizes(self) -> torch.Tensor:
        """``(N,)`` int64 box sides in canvas pixels."""
        return torch.from_numpy(self._boxes[:, 2].copy())

    def numpy_boxes(self) -> np.ndarray:
        """``(N, 3)`` read-only int64 numpy view of the boxes (no copy)."""
        return self._boxes

    def with_name(self, name: str | None) -> Pattern:
        """The same pattern under another display name."""
        return Pattern(self._canvas, self._token_size, self._boxes, self._levels, name=name)

    # -- serialisation ---------------------------------------------------------------------------
    def to_dict(self) -> dict[str, Any]:
        """Plain-Python description (ints and lists), suitable for JSON and checkpoints."""
        return {
            "canvas": list(self._canvas),
            "token_size": self._token_size,
            "boxes": self._boxes.tolist(),
            "levels": self._levels.tolist(),
            "name": self._name,
        }

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> Pattern:
        """Inverse of :meth:`to_dict`; validates like the constructor."""
        if not isinstance(data, Mapping):
            raise TypeError(f"Pattern.from_dict expects a mapping, got {type(data).__name__}")
        keys = {str(key) for key in data}
        missing = {"canvas", "token_size", "boxes"} - keys
        if missing:
            raise ValueError(f"pattern dict lacks keys {sorted(missing)}; got keys {sorted(keys)}")
        unknown = keys - {"canvas", "token_size", "boxes", "levels", "name"}
        if unknown:
            raise ValueError(
                f"pattern dict has unknown keys {sorted(unknown)}; expected canvas, token_size, "
                "boxes and optionally levels, name"
            )
        return cls(
            data["canvas"],
            data["token_size"],
            data["boxes"],
            data.get("levels"),
            name=data.get("name"),
        )

    # -- value semantics -------------------------------------------------------------------------
    def _key(self) -> tuple:
        return (self._canvas, self._token_size, self._boxes.tobytes(), self._levels.tobytes())

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, Pattern):
            return NotImplemented
        return self._key() == other._key()

    def __hash__(self) -> int:
        return hash(self._key())

    def __setattr__(self, key: str, value: Any) -> None:
        raise AttributeError(f"Pattern is immutable; cannot set {key!r}")

    def __repr__(self) -> str:
        sizes = sorted(set(self._boxes[:, 2].tolist()))
        label = f"{self._name!r}, " if self._name else ""
        return (
            f"Pattern({label}canvas={self._canvas}, token_size={self._token_size}, "
            f"num_tokens={self.num_tokens}, box_sizes={sizes})"
        )


def _validate_boxes(canvas: tuple[int, int], token_size: int, boxes: np.ndarray) -> None:
    height, width = canvas
    for index, (y0, x0, size) in enumerate(boxes.tolist()):
        if size <= 0:
            raise ValueError(f"box {index} (y0={y0}, x0={x0}, size={size}): size must be positive")
        if size % token_size:
            raise ValueError(
                f"box {index} (y0={y0}, x0={x0}, size={size}): size is not a multiple of the "
                f"token size {token_size}"
            )
        if y0 < 0 or x0 < 0 or y0 + size > height or x0 + size > width:
            raise ValueError(
                f"box {index} (y0={y0}, x0={x0}, size={size}) lies outside the canvas "
                f"(H={height}, W={width})"
            )
    overlap = _overlapping_pair(boxes)
    if overlap is not None:
        first, second = sorted(overlap)
        py = max(int(boxes[first, 0]), int(boxes[second, 0]))
        px = max(int(boxes[first, 1]), int(boxes[second, 1]))
        raise ValueError(
            f"box {second} {boxes[second].tolist()} overlaps box {first} {boxes[first].tolist()} "
            f"(both cover canvas pixel y={py}, x={px}); boxes must not overlap"
        )


def _overlapping_pair(boxes: np.ndarray) -> tuple[int, int] | None:
    """Two overlapping boxes, or None: a sweep down the rows, O(N log N) in the number of boxes.

    Boxes are half-open ``[y0, y0 + size) x [x0, x0 + size)``. Going down in order of ``y0``, the
    boxes whose rows span the current one are active; as long as no overlap was found their column
    intervals are disjoint, so a new box can only overlap its two neighbours in the sorted list of
    active intervals. Every overlapping pair has a box that starts while the other is active.

    Args:
        boxes: (N, 3) int64 rows ``(y0, x0, size)``.
    """
    top, left, size = (boxes[:, k].tolist() for k in range(3))
    order = sorted(range(len(top)), key=lambda i: (top[i], left[i]))
    starts: list[int] = []  # left edges of the active boxes, sorted
    members: list[int] = []  # their box indices, in the same order
    ending: list[tuple[int, int]] = []  # heap of (bottom edge, box index) of the active boxes
    for index in order:
        while ending and ending[0][0] <= top[index]:
            _, gone = heapq.heappop(ending)
            position = bisect.bisect_left(starts, left[gone])
            del starts[position], members[position]
        position = bisect.bisect_left(starts, left[index])
        if position > 0:
            before = members[position - 1]
            if left[before] + size[before] > left[index]:
                return before, index
        if position < len(starts) and starts[position] < left[index] + size[index]:
            return members[position], index
        starts.insert(position, left[index])
        members.insert(position, index)
        heapq.heappush(ending, (top[index] + size[index], index))
    return None


def from_boxes(
    canvas: tuple[int, int] | int,
    token_size: int,
    boxes: Any,
    levels: Any = None,
    name: str | None = None,
) -> Pattern:
    """A pattern from an explicit list of square boxes.

    Args:
        canvas: ``(H, W)`` in pixels.
        token_size: token side ``p``.
        boxes: ``(N, 3)`` rows ``(y0, x0, size)`` (list, array or tensor of ints).
        levels: optional ``(N,)`` level per box (default all 0).
        name: optional display name.

    Returns:
        The validated :class:`Pattern`.
    """
    return Pattern(canvas, token_size, boxes, levels, name=name)


def grid(
    canvas: tuple[int, int] | int,
    patch_size: int,
    token_size: int | None = None,
    name: str | None = None,
) -> Pattern:
    """A uniform grid of ``patch_size`` boxes covering the canvas, row-major.

    Args:
        canvas: ``(H, W)`` in pixels; both must be multiples of ``patch_size``.
        patch_size: side of each box in canvas pixels.
        token_size: side of each token; ``None`` keeps the patch at full resolution
            (``token_size = patch_size``, as the paper's coarse pattern). Otherwise ``patch_size``
            must be a multiple of it and each patch is area-downsampled.
        name: optional display name.
    """
    height, width = _as_canvas(canvas)
    patch_size = _as_positive_int(patch_size, "patch_size")
    token_size = patch_size if token_size is None else _as_positive_int(token_size, "token_size")
    if height % patch_size or width % patch_size:
        raise ValueError(
            f"grid: canvas (H={height}, W={width}) is not a multiple of patch_size {patch_size}"
        )
    if patch_size % token_size:
        raise ValueError(
            f"grid: patch_size {patch_size} is not a multiple of token_size {token_size}"
        )
    _check_token_count((height // patch_size) * (width // patch_size), f"grid {canvas!r}")
    ys, xs = np.meshgrid(
        np.arange(0, height, patch_size), np.arange(0, width, patch_size), indexing="ij"
    )
    boxes = np.stack([ys.ravel(), xs.ravel(), np.full(ys.size, patch_size)], 1)
    return Pattern((height, width), token_size, boxes, name=name)


def grid_shape(pattern: Pattern) -> tuple[int, int] | None:
    """``(rows, cols)`` if ``pattern`` is a uniform grid over its whole canvas, else None.

    A uniform grid is what :func:`grid` builds: equal boxes tiling the canvas in row-major order
    (any token size), so token ``i`` is cell ``(i // cols, i % cols)`` as in a standard ViT.
    """
    boxes = pattern.numpy_boxes()
    size = int(boxes[0, 2])
    height, width = pattern.canvas
    if height % size or width % size or len(boxes) != (height // size) * (width // size):
        return None
    expected = grid(pattern.canvas, size, pattern.token_size).numpy_boxes()
    return (height // size, width // size) if np.array_equal(boxes, expected) else None


def rings(
    token_size: int,
    strides: Sequence[int],
    grids: Sequence[int],
    name: str | None = None,
) -> Pattern:
    """Concentric rings (Segment-This-Thing semantics).

    Level ``i`` is a ``grids[i] x grids[i]`` block of cells of ``token_size * strides[i]`` pixels,
    centred on the canvas. Level 0 is the full block; every later level drops the cells covered by
    the previous block, leaving a ring. The canvas is the outermost block. Tokens are ordered level
    by level, row-major.

    Args:
        token_size: token side ``p`` in pixels.
        strides: cell size of each level in tokens; strictly increasing.
        grids: cells per side of each level.
        name: optional display name.

    Raises:
        ValueError: naming the level whose strides/grids do not nest.
    """
    token_size = _as_positive_int(token_size, "token_size")
    if isinstance(strides, (str, bytes)) or not isinstance(strides, Iterable):
        raise TypeError(f"strides must be a sequence of ints, got {strides!r}")
    if isinstance(grids, (str, bytes)) or not isinstance(grids, Iterable):
        raise TypeError(f"grids must be a sequence of ints, got {grids!r}")
    strides = [_as_positive_int(s, f"strides[{i}]") for i, s in enumerate(strides)]
    grids = [_as_positive_int(g, f"grids[{i}]") for i, g in enumerate(grids)]
    if not strides:
        raise ValueError("rings: need at least one level, got empty strides")
    if len(strides) != len(grids):
        raise ValueError(f"rings: strides {strides} and grids {grids} must have the same length")
    blocks = [s * g for s, g in zip(strides, grids, strict=True)]  # block side in tokens
    holes = [0]
    for level in range(1, len(strides)):
        stride, cells, previous = strides[level], grids[level], blocks[level - 1]
        if stride <= strides[level - 1]:
            raise ValueError(
                f"rings: level {level} stride {stride} must be larger than level {level - 1} "
                f"stride {strides[level - 1]} (strides must strictly increase)"
            )
        if blocks[level] <= previous:
            raise ValueError(
                f"rings: level {level} block ({cells} cells x stride {stride} = {blocks[level]} "
                f"tokens) does not enclose level {level - 1} block ({previous} tokens); "
                "rings must nest"
            )
        if previous % stride:
            raise ValueError(
                f"rings: level {level}: the hole left by level {level - 1} ({previous} tokens) "
                f"is not a whole number of level-{level} cells (stride {stride}); rings must nest"
            )
        hole = previous // stride
        if (cells - hole) % 2:
            raise ValueError(
                f"rings: level {level}: ring thickness ({cells} - {hole}) / 2 is not a whole "
                "number of cells; rings must nest symmetrically"
            )
        holes.append(hole)
    canvas_tokens = blocks[-1]
    if canvas_tokens * token_size > MAX_CANVAS_SIDE:  # before the loops below grow with it
        raise ValueError(
            f"rings: the canvas would be {canvas_tokens * token_size} pixels wide "
            f"({canvas_tokens} tokens of {token_size}); at most {MAX_CANVAS_SIDE} are allowed"
        )
    _check_token_count(
        sum(cells * cells - hole * hole for cells, hole in zip(grids, holes, strict=True)),
        "rings",
    )
    rows: list[tuple[int, int, int]] = []
    level_ids: list[int] = []
    for level, (stride, cells, hole) in enumerate(zip(strides, grids, holes, strict=True)):
        cell_px = stride * token_size
        origin = (canvas_tokens - blocks[level]) * token_size // 2
        thickness = (cells - hole) // 2
        for r in range(cells):
            for c in range(cells):
                in_hole = thickness <= r < thickness + hole and thickness <= c < thickness + hole
                if not in_hole:
                    rows.append((origin + r * cell_px, origin + c * cell_px, cell_px))
                    level_ids.append(level)
    side = canvas_tokens * token_size
    return Pattern((side, side), token_size, rows, level_ids, name=name)


# -- registry ------------------------------------------------------------------------------------
PatternFactory = Callable[[], Pattern]


def _named(name: str, pattern: Pattern) -> Pattern:
    """A registered pattern carries its registry name (what checkpoints and tables show)."""
    return pattern if pattern.name == name else pattern.with_name(name)


PATTERNS: Registry[Pattern] = Registry("pattern", value_type=Pattern, prepare=_named)
"""The named patterns (``foveated``, ``fine``, ``coarse``, ``stt`` and any registered later)."""


def register_pattern(
    name: str, pattern_or_factory: Pattern | PatternFactory, overwrite: bool = False
) -> None:
    """Register a named pattern.

    Args:
        name: registry key.
        pattern_or_factory: a :class:`Pattern`, or a zero-argument callable returning one (built
            lazily on first :func:`get_pattern`).
        overwrite: allow replacing an existing name.

    Raises:
        TypeError: ``pattern_or_factory`` is neither a Pattern nor callable.
        ValueError: ``name`` is taken and ``overwrite`` is False.
    """
    if isinstance(pattern_or_factory, Pattern):
        PATTERNS.register(name, pattern_or_factory, overwrite=overwrite)
    elif callable(pattern_or_factory):
        PATTERNS.register(name, factory=pattern_or_factory, overwrite=overwrite)
    else:
        raise TypeError(
            f"register_pattern({name!r}, ...) expects a Pattern or a factory returning one, got "
            f"{type(pattern_or_factory).__name__}"
        )


def get_pattern(name: str | Pattern) -> Pattern:
    """Look a pattern up by name (a :class:`Pattern` is returned unchanged).

    Raises:
        TypeError: ``name`` is neither a string nor a Pattern, or a factory returned no Pattern.
        ValueError: for an unknown name, listing the known ones.
    """
    if isinstance(name, Pattern):
        return name
    if not isinstance(name, str):
        raise TypeError(f"pattern must be a name or a Pattern, got {type(name).__name__}")
    return PATTERNS.get(name)


def list_patterns() -> list[str]:
    """Sorted names of all registered patterns."""
    return sorted(PATTERNS)


register_pattern("foveated", lambda: rings(16, [1, 2, 6], [2, 3, 3]))
register_pattern("fine", lambda: grid((288, 288), 16))
register_pattern("coarse", lambda: grid((256, 320), 64))
register_pattern("stt", lambda: rings(16, [1, 2, 4, 6, 8], [4, 4, 6, 8, 10]))

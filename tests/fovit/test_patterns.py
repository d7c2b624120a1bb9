"""Patterns: built-ins match the paper, constructors validate, registry and serialisation work."""

import warnings

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

import fovit
from fovit.patterns import Pattern, from_boxes, grid, rings

BUILT_IN_TOKENS = {"foveated": 20, "fine": 324, "coarse": 20, "stt": 172}


def coverage(pattern: Pattern) -> np.ndarray:
    """Naive per-pixel box count on the canvas."""
    count = np.zeros(pattern.canvas, dtype=np.int64)
    for y0, x0, size in pattern.boxes.tolist():
        count[y0 : y0 + size, x0 : x0 + size] += 1
    return count


@pytest.mark.parametrize("name", sorted(BUILT_IN_TOKENS))
def test_builtin_token_counts_and_tiling(name):
    pattern = fovit.get_pattern(name)
    assert pattern.num_tokens == BUILT_IN_TOKENS[name]
    assert pattern.boxes.shape == (pattern.num_tokens, 3)
    assert pattern.boxes.dtype == torch.int64
    assert pattern.levels.shape == (pattern.num_tokens,)
    # every built-in tiles its canvas exactly, without overlap
    assert (coverage(pattern) == 1).all()
    assert pattern.name == name


def test_builtin_geometry_matches_reference():
    foveated = fovit.get_pattern("foveated")
    assert foveated.canvas == (288, 288) and foveated.token_size == 16
    boxes = foveated.boxes
    levels = foveated.levels
    assert sorted(set(boxes[levels == 0, 2].tolist())) == [16]
    assert sorted(set(boxes[levels == 1, 2].tolist())) == [32]
    assert sorted(set(boxes[levels == 2, 2].tolist())) == [96]
    assert torch.bincount(levels).tolist() == [4, 8, 8]
    level0 = boxes[levels == 0]
    assert level0[:, 0].min() == 128 and (level0[:, 0] + level0[:, 2]).max() == 160
    level1 = boxes[levels == 1]
    assert level1[:, :2].min() == 96 and (level1[:, :2] + level1[:, 2:]).max() == 192
    coarse = fovit.get_pattern("coarse")
    assert coarse.canvas == (256, 320) and coarse.token_size == 64
    fine = fovit.get_pattern("fine")
    assert fine.canvas == (288, 288) and fine.token_size == 16
    stt = fovit.get_pattern("stt")
    assert stt.canvas == (1280, 1280)
    assert torch.bincount(stt.levels).tolist() == [16, 12, 32, 48, 64]


def test_list_and_register():
    assert {"foveated", "fine", "coarse", "stt"} <= set(fovit.list_patterns())
    custom = grid((64, 96), 32, token_size=16)
    fovit.register_pattern("test_custom_grid", custom)
    assert fovit.get_pattern("test_custom_grid") == custom
    fovit.register_pattern("test_custom_factory", lambda: rings(8, [1, 2], [2, 3]))
    assert fovit.get_pattern("test_custom_factory").num_tokens == 4 + 8
    with pytest.raises(ValueError, match="already registered"):
        fovit.register_pattern("test_custom_grid", custom)
    fovit.register_pattern("test_custom_grid", grid(64, 32), overwrite=True)
    assert fovit.get_pattern("test_custom_grid").canvas == (64, 64)
    with pytest.raises(ValueError, match="expected one of: .*foveated"):
        fovit.get_pattern("no_such_pattern")
    with pytest.raises(TypeError):
        fovit.register_pattern("bad", 3)


def test_roundtrip_and_immutability():
    pattern = fovit.get_pattern("stt")
    again = Pattern.from_dict(pattern.to_dict())
    assert again == pattern and hash(again) == hash(pattern)
    assert again.levels.tolist() == pattern.levels.tolist()
    boxes = pattern.boxes
    boxes[0, 0] = 999  # a copy: the pattern does not change
    assert pattern.boxes[0, 0] != 999
    with pytest.raises(AttributeError):
        pattern.token_size = 8
    with pytest.raises(ValueError, match="lacks keys"):
        Pattern.from_dict({"canvas": [4, 4]})


def test_grid_token_size_none_keeps_full_resolution():
    pattern = grid((256, 320), 64)
    assert pattern.token_size == 64 and pattern.num_tokens == 20
    down = grid((256, 320), 64, token_size=16)
    assert down.token_size == 16 and down.boxes[:, 2].unique().tolist() == [64]


def test_from_boxes_any_layout():
    pattern = from_boxes((40, 40), 4, [(0, 0, 8), (8, 0, 4), (20, 17, 12)], levels=[0, 1, 1])
    assert pattern.num_tokens == 3 and pattern.num_levels == 2
    centers = pattern.centers
    assert centers[2].tolist() == [26.0, 23.0]


@pytest.mark.parametrize(
    ("boxes", "message"),
    [
        ([(0, 0, 8), (4, 4, 8)], r"box 1 \[4, 4, 8\] overlaps box 0 \[0, 0, 8\]"),
        ([(0, 0, 8), (30, 0, 16)], r"box 1 .* outside the canvas"),
        ([(-4, 0, 8)], r"box 0 .* outside the canvas"),
        ([(0, 0, 6)], r"box 0 .* not a multiple of the token size 4"),
        ([(0, 0, 0)], r"box 0 .* size must be positive"),
        ([(0, 0, -4)], r"box 0 .* size must be positive"),
        ([], r"at least one box"),
        ([(0, 0)], r"shape \(N, 3\)"),
    ],
)
def test_bad_boxes(boxes, message):
    with pytest.raises(ValueError, match=message):
        from_boxes((32, 32), 4, boxes)


def test_bad_scalars():
    with pytest.raises(ValueError, match="token_size must be a positive int"):
        from_boxes((32, 32), 0, [(0, 0, 8)])
    with pytest.raises(ValueError, match="canvas H must be a positive int"):
        from_boxes((-1, 32), 4, [(0, 0, 8)])
    with pytest.raises(TypeError, match="boxes must be integers"):
        from_boxes((32, 32), 4, np.array([["a", "b", "c"]]))
    with pytest.raises(ValueError, match="whole pixel"):
        from_boxes((32, 32), 4, [(0.5, 0, 8)])
    with pytest.raises(ValueError, match="not a multiple of patch_size"):
        grid((30, 32), 8)
    with pytest.raises(ValueError, match="patch_size 12 is not a multiple of token_size 8"):
        grid((24, 24), 12, token_size=8)
    with pytest.raises(ValueError, match=r"levels must be 1 integers"):
        from_boxes((32, 32), 4, [(0, 0, 8)], levels=[0, 1])


@pytest.mark.parametrize(
    ("strides", "grids", "message"),
    [
        ([1, 1], [2, 4], r"level 1 stride 1 must be larger than level 0 stride 1"),
        ([2, 1], [2, 8], r"level 1 stride 1 must be larger"),
        ([1, 2], [4, 2], r"level 1 block .* does not enclose level 0 .* rings must nest"),
        ([1, 3], [4, 4], r"level 1: the hole left by level 0 \(4 tokens\) is not a whole number"),
        ([1, 2], [2, 3], None),
        ([1, 2], [4, 5], r"level 1: ring thickness"),
        ([1, 2], [2], r"same length"),
        ([], [], r"at least one level"),
        ([1, 0], [2, 3], r"strides\[1\] must be a positive int"),
    ],
)
def test_bad_rings(strides, grids, message):
    if message is None:
        assert rings(16, strides, grids).num_tokens == 4 + 8
        return
    with pytest.raises(ValueError, match=message):
        rings(16, strides, grids)


# -- size limits and the overlap check ----------------------------------------------------------
def _overlaps_brute_force(boxes) -> bool:
    for i, (y0, x0, s0) in enumerate(boxes):
        for y1, x1, s1 in boxes[i + 1 :]:
            if y0 < y1 + s1 and y1 < y0 + s0 and x0 < x1 + s1 and x1 < x0 + s0:
                return True
    return False


@settings(max_examples=200, deadline=None)
@given(
    st.lists(
        st.tuples(st.integers(0, 12), st.integers(0, 12), st.integers(1, 4)),
        min_size=1,
        max_size=12,
    )
)
def test_overlap_check_agrees_with_all_pairs(raw):
    boxes = [(2 * y, 2 * x, 2 * s) for y, x, s in raw]  # token size 2, inside a 40 x 40 canvas
    if _overlaps_brute_force(boxes):
        with pytest.raises(ValueError, match=r"overlaps box .* \(both cover canvas pixel"):
            from_boxes((40, 40), 2, boxes)
    else:
        assert from_boxes((40, 40), 2, boxes).num_tokens == len(boxes)


def test_overlap_message_names_a_shared_pixel():
    with pytest.raises(
        ValueError, match=r"box 2 \[8, 12, 8\] overlaps box 0 \[4, 4, 12\] .*y=8, x=12"
    ):
        from_boxes((32, 32), 4, [(4, 4, 12), (0, 16, 4), (8, 12, 8)])


def test_overlap_check_does_not_scale_with_the_canvas_area():
    """The old check built an (H + 1, W + 1) coverage array: 268 MB here, 37 GiB at 100000^2."""
    import tracemalloc

    tracemalloc.start()
    try:
        pattern = from_boxes((8192, 8192), 16, [(0, 0, 16), (8000, 8000, 192), (4096, 0, 4096)])
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    assert pattern.num_tokens == 3
    assert peak < 5_000_000


def test_huge_canvas_and_boxes_are_refused_with_a_message():
    with pytest.raises(ValueError, match=r"canvas H must be at most 8192 pixels, got 100000"):
        Pattern.from_dict({"canvas": [100000, 100000], "token_size": 16, "boxes": [[0, 0, 16]]})
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # no "invalid value encountered in cast"
        with pytest.raises(ValueError, match=r"box 0 .* lies outside any canvas"):
            Pattern.from_dict({"canvas": [32, 32], "token_size": 4, "boxes": [[0, 0, 1e300]]})
        with pytest.raises(ValueError, match=r"box 1 .* lies outside any canvas"):
            from_boxes((32, 32), 4, np.array([[0, 0, 4], [2**63, 0, 4]], dtype=np.uint64))
        with pytest.raises(ValueError, match=r"box 0 .* lies outside any canvas"):
            from_boxes((32, 32), 4, [[0, 0, 10**30]])
    with pytest.raises(ValueError, match="whole pixel"):
        from_boxes((32, 32), 4, [[0, 0, float("nan")]])
    with pytest.raises(ValueError, match=r"token_size must be at most 8192"):
        from_boxes((32, 32), 10**12, [[0, 0, 4]])
    with pytest.raises(ValueError, match=r"rings: the canvas would be 16000000000 pixels"):
        rings(16, [1], [10**9])  # refused before building a billion rows
    with pytest.raises(TypeError, match="canvas H must be a positive int"):
        from_boxes(("32", 32), 4, [[0, 0, 4]])
    with pytest.raises(TypeError, match="boxes must be integers"):
        from_boxes((32, 32), 4, [[0, 0, True]] * 1 + [[0, 4, "x"]])


def test_from_dict_refuses_unknown_keys_and_bad_names():
    data = grid((32, 32), 16).to_dict()
    with pytest.raises(ValueError, match=r"unknown keys \['strides'\]"):
        Pattern.from_dict({**data, "strides": [1, 2]})
    with pytest.raises(TypeError, match="pattern name must be a str or None, got 7"):
        Pattern.from_dict({**data, "name": 7})


def test_token_count_is_limited_before_anything_is_built():
    """A grid of 1-pixel patches over an 8192^2 canvas would be 67 million boxes."""
    with pytest.raises(ValueError, match=r"grid \(8192, 8192\) would have 67108864 tokens"):
        grid((8192, 8192), 1)
    with pytest.raises(ValueError, match="would have .* tokens; at most 65536"):
        rings(1, [1], [300])
    assert grid((8192, 8192), 32).num_tokens == 65536  # the limit itself is fine

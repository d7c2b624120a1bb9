"""Property: every public entry point, given random shapes, dtypes and values, returns a correct
result or raises a ValueError/TypeError with a message; never another exception, a crash or a hang.

Covered: ``Foveator``; ``patterns.grid``, ``rings``, ``from_boxes``, ``Pattern.from_dict``;
``create_vit`` and ``load_vit`` with bad arguments; ``fovit_robot.make``, ``reset`` and ``step``
with random options and actions; ``DatasetWriter`` with random episodes. Where a call succeeds, the
result is checked (shapes, round trips, tilings), so "no exception" alone does not pass.
"""

from __future__ import annotations

import math
import tempfile
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import torch
from hypothesis import HealthCheck, event, given, settings
from hypothesis import strategies as st

import fovit
from fovit.patterns import Pattern, from_boxes, grid, rings

EXPECTED = (ValueError, TypeError)
FAST = settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])


def attempt(fn: Any, *args: Any, **kwargs: Any) -> tuple[Any, Exception | None]:
    """(result, None), or (None, error) for a ValueError/TypeError with a message; anything else
    propagates and fails the property."""
    name = getattr(fn, "__name__", type(fn).__name__)
    try:
        result = fn(*args, **kwargs)
    except EXPECTED as error:
        assert str(error).strip(), f"{type(error).__name__} without a message"
        event(f"{name}: {type(error).__name__}")  # --hypothesis-show-statistics shows the mix
        return None, error
    event(f"{name}: ok")
    return result, None


# -- values of every kind -------------------------------------------------------------------------
scalars = st.one_of(
    st.none(),
    st.booleans(),
    st.integers(-(10**20), 10**20),
    st.floats(allow_nan=True, allow_infinity=True),
    st.text(max_size=4),
    st.binary(max_size=3),
)
junk = st.recursive(
    scalars,
    lambda children: (
        st.lists(children, max_size=3)
        | st.tuples(children, children)
        | st.dictionaries(st.text(max_size=3), children, max_size=2)
    ),
    max_leaves=6,
)
small_ints = st.integers(-2, 40)


def maybe(valid: st.SearchStrategy) -> st.SearchStrategy:
    """Mostly plausible values, sometimes junk."""
    return st.one_of(valid, valid, junk)


def mostly(valid: st.SearchStrategy, other: st.SearchStrategy) -> st.SearchStrategy:
    """``valid`` three times in four."""
    return st.one_of(valid, valid, valid, other)


@st.composite
def arguments(draw, **valid: st.SearchStrategy) -> dict[str, Any]:
    """Plausible keyword arguments, of which at most one (half of the time) is replaced by junk:
    every argument's checks are reached, and well-formed calls are common enough to check their
    results."""
    drawn = {name: draw(strategy) for name, strategy in valid.items()}
    bad = draw(st.none() | st.sampled_from(sorted(valid)))
    if bad is not None:
        drawn[bad] = draw(junk)
    return drawn


# -- patterns -------------------------------------------------------------------------------------
@FAST
@given(
    args=arguments(
        canvas=st.tuples(st.sampled_from([8, 16, 24, 30]), st.sampled_from([8, 16, 32, 40]))
        | small_ints,
        patch=st.sampled_from([1, 2, 4, 8]) | small_ints,
        token=st.none() | st.sampled_from([1, 2, 4]) | small_ints,
    )
)
def test_grid(args):
    canvas, patch, token = args["canvas"], args["patch"], args["token"]
    pattern, error = attempt(grid, canvas, patch, token)
    if error is None:
        height, width = pattern.canvas
        assert pattern.num_tokens * patch * patch == height * width  # a tiling


@FAST
@given(
    args=arguments(
        token=st.integers(-1, 8),
        levels=st.sampled_from([([1], [2]), ([1, 2], [2, 3]), ([1, 2, 6], [2, 3, 3])])
        | st.tuples(
            st.lists(st.integers(-1, 6), max_size=4), st.lists(st.integers(-1, 8), max_size=4)
        ),
    )
)
def test_rings(args):
    token, levels = args["token"], args["levels"]
    strides, grids = levels if isinstance(levels, tuple) and len(levels) == 2 else (levels, [2])
    pattern, error = attempt(rings, token, strides, grids)
    if error is None:  # rings tile their canvas without overlap
        sizes = pattern.sizes.numpy().astype(np.int64)
        assert int((sizes**2).sum()) == pattern.canvas[0] * pattern.canvas[1]


box = st.tuples(st.integers(-4, 40), st.integers(-4, 40), st.integers(-4, 24))


# disjoint boxes: distinct cells of a 5 x 5 grid of 8-pixel cells on a 40 x 40 canvas
disjoint_boxes = st.lists(
    st.tuples(st.integers(0, 4), st.integers(0, 4)), min_size=1, max_size=5, unique=True
).flatmap(
    lambda cells: st.tuples(*[st.sampled_from([4, 8]) for _ in cells]).map(
        lambda sizes: [(8 * r, 8 * c, size) for (r, c), size in zip(cells, sizes, strict=True)]
    )
)


@FAST
@given(
    args=arguments(
        canvas=mostly(st.just((40, 40)), st.tuples(small_ints, small_ints)),
        token=mostly(st.just(4), st.integers(-1, 6)),
        boxes=mostly(disjoint_boxes, st.lists(box, max_size=6)),
        levels=mostly(st.none(), st.lists(st.integers(-1, 3), max_size=6)),
    )
)
def test_from_boxes(args):
    pattern, error = attempt(
        from_boxes, args["canvas"], args["token"], args["boxes"], args["levels"]
    )
    if error is None:
        assert pattern.boxes.tolist() == [list(b) for b in args["boxes"]]
        assert Pattern.from_dict(pattern.to_dict()) == pattern


@FAST
@given(
    key=st.sampled_from(["canvas", "token_size", "boxes", "levels", "name", "extra"]),
    value=junk,
    drop=st.booleans(),
)
def test_pattern_from_dict(key, value, drop):
    data = fovit.get_pattern("foveated").to_dict()
    if drop:
        data.pop(key, None)
    else:
        data[key] = value
    pattern, error = attempt(Pattern.from_dict, data)
    if error is None:
        assert Pattern.from_dict(pattern.to_dict()) == pattern
    assert attempt(Pattern.from_dict, value)[1] is not None or isinstance(value, dict)


# -- the Foveator -------------------------------------------------------------------------------
DTYPES = [torch.float32, torch.float64, torch.float16, torch.bfloat16, torch.uint8, torch.int64,
          torch.bool, torch.complex64]  # fmt: skip


@st.composite
def tensors(draw, max_ndim=5, max_side=24, values=None):
    ndim = draw(st.integers(0, max_ndim))
    shape = tuple(draw(st.integers(0, max_side)) for _ in range(ndim))
    dtype = draw(st.sampled_from(DTYPES))
    generator = torch.Generator().manual_seed(draw(st.integers(0, 2**16)))
    tensor = torch.randn(shape, generator=generator, dtype=torch.float64)
    tensor = tensor * draw(st.sampled_from([1.0, 3.0, 1e30]))
    if values is not None and tensor.numel():
        tensor.view(-1)[0] = draw(values)
    return tensor.to(dtype)


@st.composite
def frames_bchw(draw):
    """Plausible (B, C, H, W) float images."""
    shape = (
        draw(st.integers(1, 3)),
        draw(st.integers(1, 4)),
        draw(st.integers(1, 24)),
        draw(st.integers(1, 24)),
    )
    dtype = draw(st.sampled_from([torch.float32, torch.float64, torch.float16, torch.bfloat16]))
    generator = torch.Generator().manual_seed(draw(st.integers(0, 2**16)))
    return torch.rand(shape, generator=generator).to(dtype)


@st.composite
def gazes(draw, batch):
    """(B, 2) gaze, sometimes with another shape, dtype or a non-finite value."""
    good = torch.empty(batch, 2, dtype=torch.float64).uniform_(-1.5, 1.5)
    return draw(st.sampled_from([None, good, good.float()]) | tensors(3, 4, st.floats()))


@FAST
@given(
    args=arguments(
        pattern=st.sampled_from(["foveated", "fine", "coarse", "stt"]),
        scale=st.sampled_from([1.0, 1.0, 0.5, 1.5]),
        subpixel=st.booleans(),
        images=st.one_of(frames_bchw(), frames_bchw(), tensors()),
    ),
    data=st.data(),
)
def test_foveator(args, data):
    pattern, scale, subpixel, images = (args[k] for k in ("pattern", "scale", "subpixel", "images"))
    batch = images.shape[0] if isinstance(images, torch.Tensor) and images.ndim else 1
    gaze = data.draw(gazes(batch) | junk)
    foveator, error = attempt(fovit.Foveator, pattern, scale=scale, subpixel=subpixel)
    if error is not None:
        return
    tokens, error = attempt(foveator, images, gaze)
    if error is None:
        batch, channels = images.shape[:2]
        p = foveator.token_size
        assert tokens.patches.shape == (batch, foveator.num_tokens, channels, p, p)
        assert tokens.patches.dtype == images.dtype
        assert tokens.valid.shape == (batch, foveator.num_tokens)
        assert bool(((tokens.valid >= 0) & (tokens.valid <= 1 + 1e-6)).all())
        if bool(torch.isfinite(images).all()) and images.abs().max() < 1e4:
            assert bool(torch.isfinite(tokens.patches.float()).all())


# -- the ViT factory and loader ------------------------------------------------------------------
# sizes that would build a large model only come from the refused ranges
size_ints = st.one_of(st.sampled_from([1, 2, 3, 4, 8, 12]), st.integers(-(10**20), 0),
                      st.integers(10**5, 10**20))  # fmt: skip
# junk without the integers that would make a valid but large model
small_junk = junk.filter(lambda v: not (isinstance(v, int) and 12 < v < 10**5))
config_values = {
    "embed_dim": st.one_of(size_ints, size_ints, small_junk),
    "depth": st.one_of(st.sampled_from([-1, 0, 1, 2]), st.integers(10**5, 10**9), small_junk),
    "num_heads": st.one_of(size_ints, size_ints, small_junk),
    "mlp_ratio": st.floats(allow_nan=True, allow_infinity=True) | st.sampled_from([0.5, 2.0]),
    "in_chans": st.one_of(st.sampled_from([1, 3, 0]), st.integers(10**5, 10**9), small_junk),
    "num_registers": st.one_of(
        st.sampled_from([0, 1, 2, -1]), st.integers(10**5, 10**9), small_junk
    ),
    "pos_embed": maybe(st.sampled_from(["slot", "geometry", "sinusoid"])),
    "drop_path": maybe(st.floats(-1, 1.5)),
    "final_norm": maybe(st.booleans()),
    "qkv_bias": maybe(st.booleans()),
    "scale": maybe(st.floats(0.1, 2.0)),
    "subpixel": maybe(st.booleans()),
    "no_such_option": junk,
}


@st.composite
def overrides(draw):
    keys = draw(st.lists(st.sampled_from(sorted(config_values)), max_size=1))
    chosen = {key: draw(config_values[key]) for key in keys}
    # keep valid models tiny: width 8, one block, unless the draw overrode them
    return {"embed_dim": 8, "num_heads": 2, "depth": 1, **chosen}


def _check_model(model, pattern_name=None):
    pattern = model.pattern
    channels = model.config.in_chans
    images = torch.rand(1, channels, 20, 24)
    out = model(images, torch.zeros(1, 2))
    assert out.features.shape == (1, pattern.num_tokens, model.config.embed_dim)
    assert bool(torch.isfinite(out.features).all())


@FAST
@given(
    args=arguments(
        size=st.sampled_from(["vit_tiny", "vit_tiny", "vit_huge"]),
        pattern=st.sampled_from(["foveated", "coarse"]),
        weights=st.none(),
    ),
    options=overrides(),
)
def test_create_vit(args, options):
    size, pattern, weights = args["size"], args["pattern"], args["weights"]
    if isinstance(weights, str):
        weights = None  # a string is a file name: loaders' errors are tested with the loaders
    model, error = attempt(fovit.create_vit, size, pattern=pattern, weights=weights, **options)
    if error is None:
        for key, value in options.items():
            assert getattr(model.config, key) == value
        _check_model(model)


@pytest.fixture(scope="module")
def saved_vit(tmp_path_factory):
    path = tmp_path_factory.mktemp("vit") / "vit.pt"
    fovit.create_vit("vit_tiny", pattern="foveated", embed_dim=8, num_heads=2, depth=1).save(path)
    return path


@FAST
@given(
    path_kind=st.sampled_from(["saved", "saved", "junk"]),
    path_junk=junk.filter(lambda v: not isinstance(v, str)),
    pattern=mostly(st.none(), maybe(st.sampled_from(["foveated", "coarse"]))),
    options=mostly(
        st.just({}) | st.fixed_dictionaries({"drop_path": st.floats(0, 0.5)}),
        st.dictionaries(st.sampled_from(sorted(config_values)), junk, max_size=2),
    ),
)
def test_load_vit(saved_vit, path_kind, path_junk, pattern, options):
    path = saved_vit if path_kind == "saved" else path_junk
    model, error = attempt(fovit.load_vit, path, pattern=pattern, **options)
    if error is None:
        assert model.config.embed_dim == 8
        _check_model(model)


# -- the simulator -------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def env():
    pytest.importorskip("mujoco")
    fovit_robot = pytest.importorskip("fovit_robot")
    environment = fovit_robot.make("cube_transfer", cameras=())
    yield environment
    environment.close()


@settings(max_examples=30, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    args=arguments(
        seed=st.none() | st.integers(0, 2**64) | st.sampled_from([np.int64(3), np.uint16(7)]),
        options=st.none()
        | st.fixed_dictionaries(
            {},
            optional={
                "distractors": st.booleans() | st.sampled_from(["no", 0, np.bool_(True)]),
                "lighting": st.sampled_from(["default", "random", "dim"]),
            },
        ),
    ),
    steps=st.lists(st.data(), max_size=3),
)
def test_reset_and_step(env, args, steps):
    reset, error = attempt(env.reset, seed=args["seed"], options=args["options"])
    if error is not None:
        return
    observation, info = reset
    assert observation["agent_pos"].shape == (21,) and info["stage"] == 0
    for data in steps:
        action = data.draw(actions())
        before = env.get_state().physics.copy()
        result, error = attempt(env.step, action)
        if error is not None:  # a refused action leaves the simulator untouched
            np.testing.assert_array_equal(env.get_state().physics, before)
            continue
        observation, reward, terminated, truncated, info = result
        assert observation["agent_pos"].shape == (21,)
        assert np.all(np.isfinite(observation["agent_pos"]))
        assert isinstance(reward, float) and isinstance(terminated, bool)
        assert isinstance(truncated, bool)


@st.composite
def actions(draw):
    """Mostly 21 joint targets near home (list or array); otherwise another shape or dtype, a
    non-finite value, or junk."""
    from fovit_robot.sim.env import AlohaEnv

    kind = draw(st.sampled_from(["near_home", "near_home", "array", "non_finite", "junk"]))
    if kind == "junk":
        return draw(junk)
    if kind == "array":
        shape = tuple(draw(st.lists(st.integers(0, 22), max_size=2)))
        dtype = draw(st.sampled_from(["float64", "float32", "int64", "bool", "complex64", "U2"]))
        values = np.asarray(draw(st.lists(st.floats(-10, 10), min_size=1, max_size=3)))
        return np.resize(values, shape).astype(dtype)
    noise = np.asarray(draw(st.lists(st.floats(-0.3, 0.3), min_size=21, max_size=21)))
    action = AlohaEnv.home_action() + noise
    if kind == "non_finite":
        action[draw(st.integers(0, 20))] = draw(st.sampled_from([np.nan, np.inf, -np.inf]))
    return draw(st.sampled_from([list, np.asarray]))(action)


@settings(max_examples=15, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    args=arguments(
        task=st.sampled_from(["CubeTransfer", "peg_insertion", "thread_needle", "Juggling"]),
        distractors=st.booleans(),
        lighting=st.sampled_from(["default", "random"]),
        image_size=st.sampled_from([(48, 64), (8, 8)]) | st.tuples(small_ints, small_ints),
        fps=st.sampled_from([25 / 3, 12.5, 25 / 3, 10.0]),
        max_episode_steps=st.none() | st.integers(-2, 100),
        shadows=st.booleans(),
    ),
)
def test_make(env, args):
    import fovit_robot

    task = args.pop("task")
    built, error = attempt(fovit_robot.make, task, cameras=(), **args)
    if error is None:
        assert built.task.name == fovit_robot.resolve_task_name(task)
        assert built.image_size == tuple(args["image_size"])
        observation, _ = built.reset(seed=0)
        assert observation["agent_pos"].shape == (21,)
        built.close()


# -- the dataset writer ----------------------------------------------------------------------------
@st.composite
def frames(draw, state_dim=5):
    """Keyword arguments of one ``add_frame`` call; at most one of them (half of the time) is
    ill-formed: another shape or dtype, NaN, a nested list, junk."""
    rng = np.random.default_rng(draw(st.integers(0, 2**16)))
    frame = {
        "image": rng.integers(0, 256, (4, 6, 3)).astype(np.uint8),
        "state": rng.normal(size=state_dim).astype(np.float32),
        "action": rng.normal(size=state_dim).astype(np.float32),
        "gaze": rng.uniform(-1, 1, 2),
        "gaze_right": rng.uniform(-1, 1, 2).tolist(),
        "stage": draw(st.integers(-3, 3)),
    }
    bad = draw(st.none() | st.sampled_from(sorted(frame)))
    wrong = {
        "image": [
            frame["image"][..., :2],
            frame["image"].astype(np.float32),
            np.zeros((0, 6, 3), np.uint8),
            frame["image"].tolist(),  # a nested list of uint8 values is fine
        ],
        "state": [np.full(state_dim, np.nan), np.zeros(state_dim + 1), ["a"] * state_dim],
        "action": [np.full(state_dim, np.inf), np.ones(state_dim, bool), frame["action"].tolist()],
        "gaze": [np.zeros(3), np.array([np.nan, 0.0])],
        "gaze_right": [np.zeros((2, 1)), "up"],
        "stage": [1.5, True, 2**40, np.int16(2)],
    }
    if bad is not None:
        frame[bad] = draw(st.sampled_from(wrong[bad]) | junk)
    return frame


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    args=arguments(
        task=st.just("cube_transfer"),
        fps=st.floats(0.5, 30),
        codec=st.sampled_from(["png", "raw", "jpeg"]),
        seed=st.none() | st.integers(0, 10**6),
        success=st.booleans(),
    ),
    episode=st.lists(frames(), min_size=1, max_size=3),
)
def test_dataset_writer(args, episode):
    from fovit_robot import vocab
    from fovit_robot.data import DatasetWriter, load_episode
    from fovit_robot.data import format as fmt

    task, fps, codec, seed, success = (args[k] for k in ("task", "fps", "codec", "seed", "success"))
    with tempfile.TemporaryDirectory() as folder:
        root = Path(folder) / "data"
        writer, error = attempt(DatasetWriter, root, task=task, fps=fps, image_codec=codec)
        if error is not None:
            assert not root.exists()
            return
        _, error = attempt(writer.start_episode, seed)
        if error is not None:
            return
        accepted = [frame for frame in episode if attempt(writer.add_frame, **frame)[1] is None]
        entry, error = attempt(writer.end_episode, success)
        if not accepted:  # an episode without frames is refused, and nothing was written
            assert error is not None and not root.exists()
            return
        if error is not None or entry is None:
            return
        loaded = load_episode(root, 0)
        expected_state = np.stack([np.asarray(f["state"], np.float32) for f in accepted])
        np.testing.assert_array_equal(loaded[vocab.STATE_KEY], expected_state)
        if codec != "jpeg":
            images = np.stack([np.asarray(f["image"], np.uint8) for f in accepted])
            np.testing.assert_array_equal(loaded[vocab.IMAGE_KEY], images)
        assert loaded[vocab.STAGE_KEY].tolist() == [int(f["stage"]) for f in accepted]
        assert math.isclose(fmt.read_meta(root).fps, float(fps))

"""Property: real files, mutated at random, load correctly or fail with a clear error naming the
file; never a hang, another exception, code execution or an allocation beyond a bound.

The files are genuine (a ViT, a gaze UNet and a training checkpoint; a dataset's ``meta.json``; a
LeRobot export's ``info.json``). A mutation replaces one value anywhere in the JSON by a random
JSON value, a deeply nested array, a huge number or string, or a path (absolute, ``..``, a
device); checkpoints are then either re-saved with a valid checksum (what anyone can do) or left
with the old one. Each example runs with at most 1 GiB more memory (``RLIMIT_DATA``) and a
20-second alarm. No simulator; a few seconds per test.
"""

from __future__ import annotations

import json
import shutil
import signal
import tempfile
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import pytest
import torch
from hypothesis import HealthCheck, event, given, settings
from hypothesis import strategies as st

import fovit
from fovit import checkpoint, training
from fovit.checkpoint import CheckpointError
from fovit.files import UntrustedFileError
from fovit_robot.data import EpisodeDataset, make_synthetic_dataset
from fovit_robot.data import format as fmt
from fovit_robot.gaze import GazeUNet, load_gaze_model, save_gaze_model

GIB = 2**30
QUICK = settings(
    max_examples=30,
    deadline=None,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture],
)

# -- random values -------------------------------------------------------------------------------
PATHS = st.sampled_from(
    [
        "/dev/zero", "/etc/passwd", "../x.npz", "../../etc/passwd", "episodes/../../x",
        "episodes/", "episodes/a/b.npz", "", ".", "..", "\\\\server\\share", "episodes/\x00",
        "{chunk_index:>99999999}", "{0.__class__}", "{video_key!r}", "/{video_key}.mp4",
    ]
)  # fmt: skip
SCALARS = st.one_of(
    st.none(),
    st.booleans(),
    st.integers(-(10**30), 10**30),
    st.floats(allow_nan=False, allow_infinity=False),
    st.sampled_from([1e308, -1e308, 0.0, -1, 10**12, 2**63, 100000]),
    st.text(max_size=8),
    PATHS,
)
VALUES = st.recursive(
    SCALARS,
    lambda children: (
        st.lists(children, max_size=4) | st.dictionaries(st.text(max_size=6), children, max_size=3)
    ),
    max_leaves=10,
)
DEPTHS = st.sampled_from([65, 200, 900])


def locations(tree: Any, path: tuple = ()) -> list[tuple]:
    """Every place in a JSON tree (the paths of its values, the root excluded)."""
    found = []
    if isinstance(tree, dict):
        for key, value in tree.items():
            found.append((*path, key))
            found += locations(value, (*path, key))
    elif isinstance(tree, list):
        for index, value in enumerate(tree):
            found.append((*path, index))
            found += locations(value, (*path, index))
    return found


@st.composite
def mutations(draw, tree: Any) -> tuple[Any, str]:
    """``tree`` with one value replaced (or one key added), and a description."""
    tree = json.loads(json.dumps(tree))
    places = locations(tree)
    kind = draw(st.sampled_from(["value", "deep", "huge", "add"]))
    if kind == "deep":
        depth = draw(DEPTHS)
        value: Any = json.loads("[" * depth + "]" * depth) if depth < 900 else None
    elif kind == "huge":
        value = draw(st.sampled_from(["x" * 10**6, 10**60, [0] * 10**5]))
    else:
        value = draw(VALUES)
    place = draw(st.sampled_from(places)) if places and kind != "add" else ()
    parent = tree
    for key in place[:-1]:
        parent = parent[key]
    if not place:
        containers = [p for p in [(), *places] if isinstance(_at(tree, p), dict)]
        parent = _at(tree, draw(st.sampled_from(containers)))
        parent[draw(st.text(max_size=6))] = value
    else:
        parent[place[-1]] = value
    return tree, f"{kind} at {place}"


def _at(tree: Any, place: tuple) -> Any:
    for key in place:
        tree = tree[key]
    return tree


def serialise(tree: Any, depth_marker: bool) -> str:
    text = json.dumps(tree)
    if depth_marker:  # a 100,000-deep array (json.dumps could not write it)
        text = text.replace("null", "[" * 100_000 + "]" * 100_000, 1)
    return text


@contextmanager
def alarm(seconds: int = 20):
    def expired(*_):
        raise TimeoutError(f"hung for {seconds} s")

    previous = signal.signal(signal.SIGALRM, expired)
    signal.alarm(seconds)
    try:
        yield
    finally:
        signal.alarm(0)
        signal.signal(signal.SIGALRM, previous)


def assert_named(error: Exception, *names: str) -> None:
    event(f"refused: {type(error).__name__}")  # --hypothesis-show-statistics shows the mix
    assert str(error).strip(), f"{type(error).__name__} without a message"
    assert any(name in str(error) for name in names), f"the file is not named: {error}"


# --------------------------------------------------------------------------------------------------
# Checkpoint headers
# --------------------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def genuine(tmp_path_factory) -> dict[str, Path]:
    root = tmp_path_factory.mktemp("genuine")
    torch.manual_seed(0)
    fovit.create_vit("vit_tiny", "foveated", depth=1).save(root / "vit.safetensors")
    save_gaze_model(GazeUNet((48, 64), (8, 8, 8, 8, 8)), root / "gaze.safetensors")
    model = torch.nn.Linear(3, 2)
    optimizer = torch.optim.AdamW(model.parameters())
    model(torch.ones(1, 3)).sum().backward()
    optimizer.step()
    manager = training.CheckpointManager(root / "ckpt", model=model, optimizer=optimizer)
    return {
        "vit": root / "vit.safetensors",
        "gaze": root / "gaze.safetensors",
        "training": manager.save(1),
    }


LOADERS = {
    "vit": fovit.load_vit,
    "gaze": load_gaze_model,
    "training": training.load_checkpoint,
}


@QUICK
@given(data=st.data(), kind=st.sampled_from(sorted(LOADERS)), resave=st.booleans())
def test_mutated_checkpoint_metadata(genuine, bounded_memory, data, kind, resave):
    stored = checkpoint.load(genuine[kind], checkpoint.file_kind(genuine[kind]), expected="x")
    meta, where = data.draw(mutations(stored.meta))
    with tempfile.TemporaryDirectory() as folder:
        path = Path(folder) / f"{kind}.safetensors"
        if resave:  # an attacker's file: the checksum matches the new metadata
            checkpoint.save(path, stored.kind, stored.tensors, meta)
        else:  # the metadata text changed under the old checksum
            original = genuine[kind].read_bytes()
            header_length = int.from_bytes(original[:8], "little")
            header = json.loads(original[8 : 8 + header_length])
            header["__metadata__"]["meta"] = serialise(meta, data.draw(st.booleans()))
            text = json.dumps(header).encode()
            text += b" " * (-len(text) % 8)
            path.write_bytes(len(text).to_bytes(8, "little") + text + original[8 + header_length :])
        try:
            with alarm(), bounded_memory(GIB):
                loaded = LOADERS[kind](path)
        except CheckpointError as error:
            assert_named(error, str(path))
            return
        event("loaded")
        unchanged = json.dumps(meta) == json.dumps(stored.meta)
        assert resave or unchanged, f"a changed metadata text passed its old checksum ({where})"
        if kind != "training":  # a model that loads holds exactly the file's tensors
            state = loaded.state_dict()
            assert all(torch.equal(state[name], value) for name, value in stored.tensors.items())
            return
        model = torch.nn.Linear(3, 2)  # what a resume does next: restore it, or say why not
        manager = training.CheckpointManager(
            path.parent, model=model, optimizer=torch.optim.AdamW(model.parameters())
        )
        rng = torch.random.get_rng_state()
        try:
            with alarm(), bounded_memory(GIB):
                manager.restore(path, checkpoint=loaded)
        except CheckpointError as error:
            assert_named(error, str(path))
        finally:
            torch.random.set_rng_state(rng)


@QUICK
@given(data=st.data())
def test_mutated_safetensors_headers(genuine, bounded_memory, data):
    """The safetensors header itself (tensor names, dtypes, shapes, offsets, the metadata block):
    any change is a CheckpointError naming the file."""
    original = genuine["vit"].read_bytes()
    header_length = int.from_bytes(original[:8], "little")
    header = json.loads(original[8 : 8 + header_length])
    mutated, where = data.draw(mutations(header))
    text = serialise(mutated, data.draw(st.booleans())).encode()
    text += b" " * (-len(text) % 8)
    with tempfile.TemporaryDirectory() as folder:
        path = Path(folder) / "vit.safetensors"
        path.write_bytes(len(text).to_bytes(8, "little") + text + original[8 + header_length :])
        try:
            with alarm(), bounded_memory(GIB):
                fovit.load_vit(path)
        except CheckpointError as error:
            assert_named(error, str(path))
            return
        event("loaded")
        assert mutated == header or where.startswith("add"), f"accepted a changed header: {where}"


# --------------------------------------------------------------------------------------------------
# meta.json
# --------------------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def dataset_root(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("dataset") / "data"
    return make_synthetic_dataset(root, episodes=2, frames=3, image_size=(16, 24))


@QUICK
@given(data=st.data())
def test_mutated_meta_json(dataset_root, bounded_memory, data):
    meta = json.loads((dataset_root / "meta.json").read_text())
    mutated, where = data.draw(mutations(meta))
    with tempfile.TemporaryDirectory() as folder:
        root = Path(shutil.copytree(dataset_root, Path(folder) / "data"))
        (root / "meta.json").write_text(serialise(mutated, data.draw(st.booleans())))
        try:
            with alarm(), bounded_memory(GIB):
                dataset = EpisodeDataset(root, chunk_size=2, progress=False)
        except (UntrustedFileError, ValueError) as error:
            # UntrustedFileError names the index or an episode; a ValueError is a dataset that
            # parses but cannot be served (e.g. no episodes left), naming its folder
            assert_named(error, str(root))
            return
        event("loaded")
        index = fmt.read_meta(root)  # what was served is what the index says
        assert len(dataset) == sum(index.episodes[e]["num_frames"] for e in dataset.episodes)
        assert fmt.verify_dataset(root) == []


# --------------------------------------------------------------------------------------------------
# LeRobot info.json
# --------------------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def lerobot_root(tmp_path_factory) -> Path:
    pytest.importorskip("pyarrow")
    pytest.importorskip("av")
    from fovit_robot.data.lerobot import export_lerobot

    source = make_synthetic_dataset(
        tmp_path_factory.mktemp("src") / "data", episodes=2, frames=3, image_size=(16, 16)
    )
    out = tmp_path_factory.mktemp("lerobot") / "lerobot"
    return export_lerobot(source, out, codec="lossless", progress=False)


@QUICK
@given(data=st.data())
def test_mutated_lerobot_info_json(lerobot_root, bounded_memory, data):
    from fovit_robot.data.lerobot import LeRobotFormatError, LeRobotReader

    info = json.loads((lerobot_root / "meta" / "info.json").read_text())
    mutated, where = data.draw(mutations(info))
    with tempfile.TemporaryDirectory() as folder:
        root = Path(shutil.copytree(lerobot_root, Path(folder) / "lerobot"))
        (root / "meta" / "info.json").write_text(serialise(mutated, data.draw(st.booleans())))
        try:
            with alarm(), bounded_memory(GIB):
                reader = LeRobotReader(root)
                episodes = [reader.read_episode(i) for i in range(reader.num_episodes)]
        except (LeRobotFormatError, UntrustedFileError) as error:
            assert_named(error, str(root))
            return
        event("loaded")
        for arrays, length in zip(episodes, reader.lengths, strict=True):
            assert arrays[fmt.IMAGE_KEY].shape == (length, *reader.image_size, 3)

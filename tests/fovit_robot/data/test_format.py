"""Episode format and DatasetWriter: round trip, statistics, crash safety, resume, corruption."""

import json

import numpy as np
import pytest

from fovit_robot import vocab
from fovit_robot.data import format as fmt
from fovit_robot.data.format import CorruptEpisodeError, load_episode, read_meta, verify_dataset
from fovit_robot.data.recorder import DatasetWriter
from fovit_robot.sim.layout import WORKCELL_VERSION

SIZE = (24, 32)
FPS = 25 / 3


def make_episode(rng, frames, state_dim=21):
    return {
        vocab.IMAGE_KEY: rng.integers(0, 256, (frames, *SIZE, 3), dtype=np.uint8),
        vocab.STATE_KEY: rng.normal(size=(frames, state_dim)).astype(np.float32),
        vocab.ACTION_KEY: rng.normal(size=(frames, state_dim)).astype(np.float32),
        vocab.GAZE_KEY: rng.uniform(-1, 1, (frames, 2)).astype(np.float32),
        vocab.GAZE_RIGHT_KEY: rng.uniform(-1, 1, (frames, 2)).astype(np.float32),
        vocab.STAGE_KEY: rng.integers(0, 5, frames).astype(np.int32),
    }


def record(writer, episode, seed, success=True, stop_after=None):
    writer.start_episode(seed)
    for t in range(len(episode[vocab.STATE_KEY])):
        if stop_after is not None and t == stop_after:
            raise RuntimeError("simulated crash")
        writer.add_frame(
            image=episode[vocab.IMAGE_KEY][t],
            state=episode[vocab.STATE_KEY][t],
            action=episode[vocab.ACTION_KEY][t],
            gaze=episode[vocab.GAZE_KEY][t],
            gaze_right=episode[vocab.GAZE_RIGHT_KEY][t],
            stage=int(episode[vocab.STAGE_KEY][t]),
        )
    return writer.end_episode(success=success)


def assert_stats_match(meta, episodes):
    for key in vocab.STATS_KEYS:
        values = np.concatenate([e[key] for e in episodes]).astype(np.float64)
        stats = meta.stats[key]
        assert stats.count == len(values)
        np.testing.assert_allclose(stats.mean, values.mean(0), rtol=1e-10, atol=1e-12)
        np.testing.assert_allclose(stats.std, values.std(0), rtol=1e-10, atol=1e-12)
        np.testing.assert_array_equal(stats.min, values.min(0))
        np.testing.assert_array_equal(stats.max, values.max(0))


def files_in(root):
    return sorted(p.name for p in (root / "episodes").iterdir())


@pytest.mark.parametrize("codec", ["png", "raw"])
def test_round_trip_is_exact(tmp_path, codec):
    rng = np.random.default_rng(0)
    episodes = [make_episode(rng, n) for n in (5, 9, 3)]
    with DatasetWriter(tmp_path, task="cube_transfer", fps=FPS, image_codec=codec) as writer:
        for i, episode in enumerate(episodes):
            entry = record(writer, episode, seed=10 + i)
            assert entry["episode_index"] == i and entry["num_frames"] == len(
                episode[vocab.STATE_KEY]
            )
        assert writer.num_episodes == 3 and writer.seeds == [10, 11, 12]
    meta = read_meta(tmp_path)
    assert (meta.task, meta.fps, meta.num_episodes, meta.num_frames) == (
        "cube_transfer",
        FPS,
        3,
        17,
    )
    assert meta.features[vocab.IMAGE_KEY] == {"dtype": "uint8", "shape": [*SIZE, 3]}
    assert meta.features[vocab.STATE_KEY] == {"dtype": "float32", "shape": [21]}
    assert [e["success"] for e in meta.episodes] == [True] * 3
    for i, episode in enumerate(episodes):
        loaded = load_episode(tmp_path, i)
        for key, value in episode.items():
            np.testing.assert_array_equal(loaded[key], value)
            assert loaded[key].dtype == value.dtype
        frames = len(episode[vocab.STATE_KEY])
        np.testing.assert_array_equal(loaded[vocab.FRAME_INDEX_KEY], np.arange(frames))
        np.testing.assert_allclose(loaded[vocab.TIMESTAMP_KEY], np.arange(frames) / FPS, rtol=1e-6)
    assert verify_dataset(tmp_path) == []
    assert_stats_match(meta, episodes)


def test_jpeg_is_close_and_smaller(tmp_path):
    rng = np.random.default_rng(1)
    smooth = np.linspace(0, 255, SIZE[0] * SIZE[1] * 3).reshape(*SIZE, 3).astype(np.uint8)
    episode = make_episode(rng, 4)
    episode[vocab.IMAGE_KEY][:] = smooth
    with DatasetWriter(tmp_path, task="t", fps=FPS, image_codec="jpeg") as writer:
        record(writer, episode, seed=0)
    loaded = load_episode(tmp_path, 0)[vocab.IMAGE_KEY]
    assert loaded.shape == (4, *SIZE, 3)
    assert np.abs(loaded.astype(int) - smooth).mean() < 4


def test_failed_episodes_are_discarded_unless_kept(tmp_path):
    rng = np.random.default_rng(2)
    with DatasetWriter(tmp_path / "a", task="t", fps=FPS) as writer:
        assert record(writer, make_episode(rng, 3), seed=0, success=False) is None
        record(writer, make_episode(rng, 3), seed=1)
        assert writer.seeds == [1] and writer.attempted_seeds == [0, 1]
    meta = read_meta(tmp_path / "a")
    assert meta.num_episodes == 1 and meta.discarded[0]["seed"] == 0
    assert files_in(tmp_path / "a") == ["episode_000000.npz"]
    with DatasetWriter(tmp_path / "b", task="t", fps=FPS, keep_failed=True) as writer:
        record(writer, make_episode(rng, 3), seed=0, success=False)
    assert read_meta(tmp_path / "b").episodes[0]["success"] is False


def test_crash_mid_episode_keeps_earlier_episodes_and_resume_continues(tmp_path):
    rng = np.random.default_rng(3)
    episodes = [make_episode(rng, n) for n in (4, 6, 5, 7)]
    with pytest.raises(RuntimeError, match="simulated crash"):  # noqa: SIM117
        with DatasetWriter(tmp_path, task="peg", fps=FPS) as writer:
            record(writer, episodes[0], seed=100)
            record(writer, episodes[1], seed=101, success=False)
            record(writer, episodes[2], seed=102)
            record(writer, episodes[3], seed=103, stop_after=4)
    assert files_in(tmp_path) == ["episode_000000.npz", "episode_000001.npz"]  # nothing partial
    assert not list(tmp_path.glob(".*"))
    with pytest.raises(FileExistsError, match="pass resume=True"):
        DatasetWriter(tmp_path, task="peg", fps=FPS)
    with pytest.raises(
        ValueError, match="settings differ from the recorded dataset: task 'peg' -> 'cube'"
    ):
        DatasetWriter(tmp_path, task="cube", fps=FPS, resume=True)
    with DatasetWriter(tmp_path, task="peg", fps=FPS, resume=True) as writer:
        assert writer.num_episodes == 2 and writer.seeds == [100, 102]
        assert writer.attempted_seeds == [100, 101, 102]
        with pytest.raises(ValueError, match="seed 102 is already recorded"):
            writer.start_episode(102)
        record(writer, episodes[3], seed=103)
    meta = read_meta(tmp_path)
    assert meta.seeds == [100, 102, 103]
    kept = [episodes[0], episodes[2], episodes[3]]
    for i, episode in enumerate(kept):
        np.testing.assert_array_equal(
            load_episode(tmp_path, i)[vocab.ACTION_KEY], episode[vocab.ACTION_KEY]
        )
    assert_stats_match(meta, kept)  # merged across the resume


def test_crash_while_writing_the_episode_file_leaves_no_partial_file(tmp_path, monkeypatch):
    rng = np.random.default_rng(4)
    writer = DatasetWriter(tmp_path, task="t", fps=FPS)
    record(writer, make_episode(rng, 3), seed=0)

    def broken_replace(src, dst):
        raise OSError("disk full")

    monkeypatch.setattr("os.replace", broken_replace)
    with pytest.raises(OSError, match="disk full"):
        record(writer, make_episode(rng, 3), seed=1)
    monkeypatch.undo()
    assert files_in(tmp_path) == ["episode_000000.npz"]
    del writer  # the crashed process is gone, and with it its lock on the folder
    # A hard kill can leave a temporary file behind; resume removes it.
    (tmp_path / "episodes" / ".episode_000001.npz.x1y2.tmp").write_bytes(b"partial")
    resumed = DatasetWriter(tmp_path, task="t", fps=FPS, resume=True)
    assert resumed.num_episodes == 1 and files_in(tmp_path) == ["episode_000000.npz"]


def test_crash_between_episode_file_and_index_adopts_the_episode(tmp_path, monkeypatch):
    rng = np.random.default_rng(5)
    episodes = [make_episode(rng, n) for n in (3, 4)]
    writer = DatasetWriter(tmp_path, task="t", fps=FPS)
    record(writer, episodes[0], seed=0)

    def crash(root, meta):
        raise KeyboardInterrupt

    monkeypatch.setattr(fmt, "write_meta", crash)
    with pytest.raises(KeyboardInterrupt):
        record(writer, episodes[1], seed=1)
    monkeypatch.undo()
    assert read_meta(tmp_path).num_episodes == 1
    assert files_in(tmp_path) == ["episode_000000.npz", "episode_000001.npz"]
    del writer  # the crashed process is gone, and with it its lock on the folder
    with pytest.warns(UserWarning, match="adopting episodes/episode_000001.npz"):
        resumed = DatasetWriter(tmp_path, task="t", fps=FPS, resume=True)
    assert resumed.num_episodes == 2 and resumed.seeds == [0, 1]
    assert verify_dataset(tmp_path) == []
    assert_stats_match(read_meta(tmp_path), episodes)


def rewrite_episode(root, index, change):
    """Rewrite an episode file with ``change(arrays)`` applied and fix its checksum in the index."""
    path = root / fmt.episode_file_name(index)
    with np.load(path) as archive:
        arrays = {k: archive[k] for k in archive.files}
    change(arrays)
    np.savez(path, **arrays)
    meta = json.loads((root / "meta.json").read_text())
    data = path.read_bytes()
    meta["episodes"][index].update(sha256=fmt.sha256_bytes(data), bytes=len(data))
    (root / "meta.json").write_text(json.dumps(meta))
    return path


@pytest.fixture
def small_dataset(tmp_path):
    rng = np.random.default_rng(6)
    with DatasetWriter(tmp_path, task="t", fps=FPS) as writer:
        for i in range(3):
            record(writer, make_episode(rng, 4), seed=i)
    return tmp_path


def test_modified_and_truncated_episodes_are_detected(small_dataset):
    path = small_dataset / fmt.episode_file_name(1)
    data = bytearray(path.read_bytes())
    data[len(data) // 2] ^= 0xFF
    path.write_bytes(bytes(data))
    with pytest.raises(CorruptEpisodeError, match=r"episode_000001\.npz: SHA-256 differs"):
        load_episode(small_dataset, 1)
    path.write_bytes(bytes(data[: len(data) // 3]))
    with pytest.raises(CorruptEpisodeError, match=r"episode_000001\.npz: .* bytes, the index says"):
        load_episode(small_dataset, 1)
    (small_dataset / fmt.episode_file_name(2)).unlink()
    problems = verify_dataset(small_dataset)
    assert [p.path.name for p in problems] == ["episode_000001.npz", "episode_000002.npz"]
    assert "missing" in problems[1].reason
    load_episode(small_dataset, 0)  # the intact episode still loads


@pytest.mark.parametrize(
    ("change", "message"),
    [
        (lambda a: a.pop(vocab.ACTION_KEY), r"missing keys \['action'\]"),
        (lambda a: a.update({vocab.ACTION_KEY: a[vocab.ACTION_KEY][:-1]}), "'action' has 3 frames"),
        (
            lambda a: a.update({vocab.STATE_KEY: a[vocab.STATE_KEY][:-1]}),
            "3 frames of state, expected 4",
        ),
        (
            lambda a: a.update({vocab.GAZE_KEY: a[vocab.GAZE_KEY][:, :1]}),
            r"'observation.gaze' frames are \(1,\), expected \(2,\)",
        ),
        (lambda a: a[vocab.ACTION_KEY].__setitem__((0, 0), np.nan), "'action' holds NaN"),
        (
            lambda a: a[vocab.IMAGE_KEY + ".encoded"].__setitem__(slice(0, 64), 0),
            "frame 0: image bytes do not decode",
        ),
    ],
)
def test_malformed_episodes_are_reported_with_the_file_name(small_dataset, change, message):
    rewrite_episode(small_dataset, 1, change)
    with pytest.raises(CorruptEpisodeError, match=r"episode_000001\.npz: " + message):
        load_episode(small_dataset, 1)


def test_garbage_with_matching_checksum_is_unreadable(small_dataset):
    path = small_dataset / fmt.episode_file_name(0)
    path.write_bytes(b"not a zip file at all")
    meta = json.loads((small_dataset / "meta.json").read_text())
    meta["episodes"][0].update(sha256=fmt.sha256_bytes(path.read_bytes()), bytes=21)
    (small_dataset / "meta.json").write_text(json.dumps(meta))
    with pytest.raises(CorruptEpisodeError, match="unreadable npz"):
        load_episode(small_dataset, 0)


def test_bad_frames_are_rejected_with_clear_errors(tmp_path):
    rng = np.random.default_rng(7)
    episode = make_episode(rng, 2)
    frame = {
        "image": episode[vocab.IMAGE_KEY][0],
        "state": episode[vocab.STATE_KEY][0],
        "action": episode[vocab.ACTION_KEY][0],
        "gaze": episode[vocab.GAZE_KEY][0],
        "gaze_right": episode[vocab.GAZE_RIGHT_KEY][0],
    }
    writer = DatasetWriter(tmp_path, task="t", fps=FPS)
    with pytest.raises(RuntimeError, match="before start_episode"):
        writer.add_frame(**frame)
    writer.start_episode(0)
    writer.add_frame(**frame)
    with pytest.raises(ValueError, match=r"image must be \(H, W, 3\) uint8"):
        writer.add_frame(**{**frame, "image": frame["image"].astype(np.float32)})
    with pytest.raises(ValueError, match=r"image must be \(24, 32, 3\) like the dataset"):
        writer.add_frame(**{**frame, "image": np.zeros((10, 10, 3), np.uint8)})
    with pytest.raises(ValueError, match=r"state must have shape \(21,\)"):
        writer.add_frame(**{**frame, "state": np.zeros(20)})
    with pytest.raises(ValueError, match="action must be finite"):
        writer.add_frame(**{**frame, "action": np.full(21, np.nan)})
    with pytest.raises(ValueError, match=r"gaze must have shape \(2,\)"):
        writer.add_frame(**{**frame, "gaze": np.zeros(3)})
    with pytest.raises(TypeError, match="stage must be an int"):
        writer.add_frame(**frame, stage=1.5)
    with pytest.raises(RuntimeError, match="already open"):
        writer.start_episode(1)
    writer.end_episode(success=True)
    with pytest.raises(ValueError, match="fps must be > 0"):
        DatasetWriter(tmp_path / "x", task="t", fps=0)
    with pytest.raises(ValueError, match="image_codec must be one of"):
        DatasetWriter(tmp_path / "x", task="t", fps=1, image_codec="gif")
    with pytest.raises(FileNotFoundError, match="no dataset at"):
        read_meta(tmp_path / "nowhere")


# -- the index lost, files the index does not list, settings changed on resume ------------------
def recorded_dataset(root, rng, info=None, image_size=None):
    """Episodes 0..2 with seeds 10, 12, 13 (seed 11 discarded); returns their frames."""
    episodes = [make_episode(rng, n) for n in (3, 4, 2, 5)]
    with DatasetWriter(root, task="t", fps=FPS, info=info, image_size=image_size) as writer:
        record(writer, episodes[0], seed=10)
        record(writer, episodes[1], seed=11, success=False)
        record(writer, episodes[2], seed=12)
        record(writer, episodes[3], seed=13)
    return [episodes[0], episodes[2], episodes[3]]


def snapshot(root):
    return {p.relative_to(root): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()}


def test_lost_index_is_rebuilt_from_the_verified_episode_files(tmp_path):
    """It used to start a fresh index: episode_000000.npz was overwritten and the rest orphaned."""
    rng = np.random.default_rng(8)
    kept = recorded_dataset(tmp_path, rng, info={"distractors": False})
    original = read_meta(tmp_path)
    files = snapshot(tmp_path / "episodes")
    (tmp_path / "meta.json").unlink()
    with pytest.raises(FileExistsError, match=r"3 episode files and no meta.json.*resume=True"):
        DatasetWriter(tmp_path, task="t", fps=FPS)
    with pytest.warns(UserWarning, match="rebuilt the index from 3 verified episode files"):
        writer = DatasetWriter(tmp_path, task="t", fps=FPS, resume=True)
    rebuilt = read_meta(tmp_path)
    assert rebuilt.episodes == original.episodes and rebuilt.features == original.features
    assert (
        rebuilt.info
        == original.info
        == {"distractors": False, "workcell_version": WORKCELL_VERSION}
    )
    assert rebuilt.discarded == []  # only the lost index knew seed 11
    for key in vocab.STATS_KEYS:  # the same statistics, merged in the same order
        assert rebuilt.stats[key].to_dict() == original.stats[key].to_dict()
    assert_stats_match(rebuilt, kept)
    new = make_episode(rng, 3)
    record(writer, new, seed=14)
    now = snapshot(tmp_path / "episodes")
    assert len(now) == 4 and all(now[name] == data for name, data in files.items())  # untouched
    assert read_meta(tmp_path).seeds == [10, 12, 13, 14] and verify_dataset(tmp_path) == []
    loaded = load_episode(tmp_path, 3)
    np.testing.assert_array_equal(loaded[vocab.ACTION_KEY], new[vocab.ACTION_KEY])


def _rewrite_arrays(path, change):
    with np.load(path) as archive:
        arrays = {k: archive[k] for k in archive.files}
    change(arrays)
    np.savez(path, **arrays)


@pytest.mark.parametrize(
    ("damage", "message"),
    [
        (lambda p: p.write_bytes(p.read_bytes()[:-40]), r"episode_000001.npz: unreadable npz"),
        (lambda p: p.unlink(), r"episodes \[1\] are missing between 0 and 2"),
        (  # a valid file whose arrays no longer match the checksum it holds
            lambda p: _rewrite_arrays(p, lambda a: a[vocab.ACTION_KEY].__iadd__(1)),
            r"episode_000001.npz: content SHA-256 differs",
        ),
        (  # a file copied under another episode's name
            lambda p: p.write_bytes((p.parent / "episode_000000.npz").read_bytes()),
            r"episode_000001.npz says it is episode 0, not 1",
        ),
    ],
)
def test_rebuild_refuses_damaged_or_missing_files_and_changes_nothing(tmp_path, damage, message):
    recorded_dataset(tmp_path, np.random.default_rng(9))
    (tmp_path / "meta.json").unlink()
    damage(tmp_path / fmt.episode_file_name(1))
    before = snapshot(tmp_path)
    with pytest.raises(ValueError, match=message):
        DatasetWriter(tmp_path, task="t", fps=FPS, resume=True)
    assert snapshot(tmp_path) == before


def test_episode_files_outside_the_index_are_never_overwritten(tmp_path):
    """A stray episode_000004.npz used to draw a warning, then be overwritten by the 5th episode."""
    rng = np.random.default_rng(10)
    recorded_dataset(tmp_path, rng)
    stray = tmp_path / fmt.episode_file_name(4)
    stray.write_bytes(b"someone else's episode")
    before = snapshot(tmp_path)
    with pytest.raises(ValueError, match=r"episode files \['episode_000004.npz'\] are not in"):
        DatasetWriter(tmp_path, task="t", fps=FPS, resume=True)
    assert snapshot(tmp_path) == before
    # and a writer whose index disagrees with the folder does not write over a file
    stray.unlink()
    writer = DatasetWriter(tmp_path, task="t", fps=FPS, resume=True)
    (tmp_path / fmt.episode_file_name(3)).write_bytes(b"appeared meanwhile")
    with pytest.raises(FileExistsError, match="is not overwritten"):
        record(writer, make_episode(rng, 2), seed=20)
    assert (tmp_path / fmt.episode_file_name(3)).read_bytes() == b"appeared meanwhile"


def test_resume_refuses_changed_settings_naming_each(tmp_path):
    """``info`` used to be merged in: a resume with other conditions relabelled the dataset."""
    info = {"distractors": False, "lighting": "default"}
    recorded_dataset(tmp_path, np.random.default_rng(11), info=info, image_size=SIZE)
    before = snapshot(tmp_path)
    with pytest.raises(ValueError) as caught:
        DatasetWriter(
            tmp_path,
            task="t",
            fps=2 * FPS,
            resume=True,
            info={"distractors": True, "lighting": "default"},
            image_size=(48, 64),
        )
    message = str(caught.value)
    assert "fps 8.333333333333334 -> 16.666666666666668" in message
    assert "distractors False -> True" in message and "image_size (24, 32) -> (48, 64)" in message
    assert "lighting" not in message  # unchanged
    assert snapshot(tmp_path) == before
    # the same settings resume; information the dataset lacks is added
    with DatasetWriter(
        tmp_path, task="t", fps=FPS, resume=True, info={**info, "operator": "x"}, image_size=SIZE
    ) as writer:
        assert writer.num_episodes == 3
    assert read_meta(tmp_path).info == {
        **info,
        "image_size": list(SIZE),
        "operator": "x",
        "workcell_version": WORKCELL_VERSION,
    }


def test_image_size_of_an_older_dataset_comes_from_its_features(tmp_path):
    recorded_dataset(tmp_path, np.random.default_rng(12))  # no image_size given
    with pytest.raises(ValueError, match=r"image_size \(24, 32\) -> \(48, 64\)"):
        DatasetWriter(tmp_path, task="t", fps=FPS, resume=True, image_size=(48, 64))


def test_nothing_is_written_before_the_first_episode_ends(tmp_path):
    """A writer that fails or is closed before its first episode leaves nothing that blocks a
    rerun (it used to leave an empty dataset's meta.json)."""
    root = tmp_path / "new"
    with (
        pytest.warns(UserWarning, match="unfinished episode"),
        DatasetWriter(root, task="t", fps=FPS, image_size=SIZE) as writer,
    ):
        writer.start_episode(0)
    assert not root.exists()
    writer = DatasetWriter(root, task="t", fps=FPS, image_size=SIZE)  # no FileExistsError
    writer.start_episode(0)
    with pytest.raises(ValueError, match=r"image must be \(24, 32, 3\) like the dataset"):
        writer.add_frame(
            image=np.zeros((10, 10, 3), np.uint8),
            state=np.zeros(21),
            action=np.zeros(21),
            gaze=(0, 0),
            gaze_right=(0, 0),
        )
    with pytest.warns(UserWarning, match="unfinished episode"):
        writer.close()
    assert not root.exists()
    with pytest.raises(TypeError, match="info must be a dict"):
        DatasetWriter(root, task="t", fps=FPS, info=[("a", 1)])
    with pytest.raises(ValueError, match="image_size must be positive"):
        DatasetWriter(root, task="t", fps=FPS, image_size=(0, 0))
    assert not root.exists()

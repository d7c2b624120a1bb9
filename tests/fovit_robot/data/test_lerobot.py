"""LeRobot datasets in and out: the export checked against the v3.0 layout with plain pyarrow and
PyAV, round trips, a hand-written v2.1 dataset, key mapping, bad input, and training on a LeRobot
root directly."""

from __future__ import annotations

import importlib
import json
import shutil
from fractions import Fraction
from pathlib import Path

import numpy as np
import pytest
import torch

pa = pytest.importorskip("pyarrow")
pq = pytest.importorskip("pyarrow.parquet")
av = pytest.importorskip("av")

from fovit_robot import vocab  # noqa: E402
from fovit_robot.data import format as fmt  # noqa: E402
from fovit_robot.data.dataset import EpisodeDataset  # noqa: E402
from fovit_robot.data.lerobot import (  # noqa: E402
    KeyMap,
    LeRobotFormatError,
    LeRobotReader,
    export_lerobot,
    import_lerobot,
    main,
)
from fovit_robot.data.synthetic import make_synthetic_dataset  # noqa: E402

SIZE = (48, 64)
IMAGE = vocab.IMAGE_KEY
VECTORS = (vocab.STATE_KEY, vocab.ACTION_KEY, vocab.GAZE_KEY, vocab.GAZE_RIGHT_KEY)


@pytest.fixture(scope="module")
def source(tmp_path_factory):
    root = tmp_path_factory.mktemp("lerobot") / "source"
    return make_synthetic_dataset(root, episodes=3, frames=12, image_size=SIZE, frames_jitter=3)


@pytest.fixture(scope="module")
def episodes(source):
    meta = fmt.read_meta(source)
    return [fmt.load_episode(source, i, meta=meta) for i in range(meta.num_episodes)]


@pytest.fixture(scope="module")
def lossless(source, tmp_path_factory):
    """Lossless export with one episode per data and video file and 2 files per chunk, so the
    reader has to follow chunk-001/file-000."""
    out = tmp_path_factory.mktemp("lossless") / "lerobot"
    return export_lerobot(
        source,
        out,
        codec="lossless",
        chunks_size=2,
        data_files_size_in_mb=1e-6,
        video_files_size_in_mb=1e-6,
        progress=False,
    )


@pytest.fixture(scope="module")
def default_export(source, tmp_path_factory):
    return export_lerobot(source, tmp_path_factory.mktemp("av1") / "lerobot", progress=False)


def decode_all(path: Path) -> tuple[np.ndarray, list[float]]:
    """Every frame of an mp4 with plain PyAV: (N, H, W, 3) RGB and their times in seconds."""
    frames, times = [], []
    with av.open(str(path)) as container:
        stream = container.streams.video[0]
        for frame in container.decode(stream):
            frames.append(frame.to_ndarray(format="rgb24"))
            times.append(float(frame.pts * stream.time_base))
    return np.stack(frames), times


def read_episodes_table(root: Path) -> list[dict]:
    files = sorted((root / "meta" / "episodes").glob("chunk-*/file-*.parquet"))
    return [row for path in files for row in pq.read_table(path).to_pylist()]


# -- the export, checked against the format with pyarrow and PyAV ----------------------------------


def test_export_layout_and_metadata(lossless, source, episodes):
    meta = fmt.read_meta(source)
    info = json.loads((lossless / "meta" / "info.json").read_text())
    lengths = [len(e[vocab.STATE_KEY]) for e in episodes]
    assert info["codebase_version"] == "v3.0"
    assert info["fps"] == pytest.approx(meta.fps)
    assert info["total_episodes"] == 3 and info["total_frames"] == sum(lengths)
    assert info["total_tasks"] == 1 and info["chunks_size"] == 2
    assert info["data_path"] == "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"
    assert info["video_path"] == (
        "videos/{video_key}/chunk-{chunk_index:03d}/file-{file_index:03d}.mp4"
    )
    features = info["features"]
    assert features[IMAGE]["dtype"] == "video" and features[IMAGE]["shape"] == [*SIZE, 3]
    assert features[IMAGE]["names"] == ["height", "width", "channels"]
    assert features[IMAGE]["info"]["video.codec"] == "h264"
    assert features[vocab.STATE_KEY] == {
        "dtype": "float32",
        "shape": [21],
        "names": features[vocab.STATE_KEY]["names"],
    }
    assert len(features[vocab.STATE_KEY]["names"]) == 21
    assert features[vocab.GAZE_KEY]["shape"] == [2]
    assert features[vocab.STAGE_KEY]["dtype"] == "int32"
    for key, dtype in [
        ("timestamp", "float32"),
        ("frame_index", "int64"),
        ("episode_index", "int64"),
        ("index", "int64"),
        ("task_index", "int64"),
    ]:
        assert features[key] == {"dtype": dtype, "shape": [1], "names": None}

    tasks = pq.read_table(lossless / "meta" / "tasks.parquet")
    assert tasks.column("task").to_pylist() == [meta.task]
    assert tasks.column("task_index").to_pylist() == [0]
    pandas_meta = json.loads(tasks.schema.metadata[b"pandas"])
    assert pandas_meta["index_columns"] == ["task"]  # pandas reads the strings as the index

    # One episode per file, two files per chunk: chunk-000/file-000, file-001, chunk-001/file-000.
    assert sorted(p.relative_to(lossless).as_posix() for p in lossless.glob("data/*/*")) == [
        "data/chunk-000/file-000.parquet",
        "data/chunk-000/file-001.parquet",
        "data/chunk-001/file-000.parquet",
    ]
    rows = read_episodes_table(lossless)
    assert [r["episode_index"] for r in rows] == [0, 1, 2]
    assert [r["length"] for r in rows] == lengths
    assert [(r["data/chunk_index"], r["data/file_index"]) for r in rows] == [(0, 0), (0, 1), (1, 0)]
    starts = np.cumsum([0, *lengths])
    assert [r["dataset_from_index"] for r in rows] == starts[:-1].tolist()
    assert [r["dataset_to_index"] for r in rows] == starts[1:].tolist()
    for row, length in zip(rows, lengths, strict=True):
        assert row["tasks"] == [meta.task]
        assert row[f"videos/{IMAGE}/from_timestamp"] == 0.0  # each episode starts its own file
        assert row[f"videos/{IMAGE}/to_timestamp"] == pytest.approx(length / meta.fps)
        assert row[f"stats/{vocab.STATE_KEY}/count"] == [length]


def test_export_data_video_and_stats_match_the_source(lossless, default_export, episodes, source):
    fps = fmt.read_meta(source).fps
    for root in (lossless, default_export):
        rows = read_episodes_table(root)
        info = json.loads((root / "meta" / "info.json").read_text())
        for row, episode in zip(rows, episodes, strict=True):
            where = {"chunk_index": row["data/chunk_index"], "file_index": row["data/file_index"]}
            table = pq.read_table(root / info["data_path"].format(**where))
            mine = table.filter(
                pa.compute.equal(table.column("episode_index"), row["episode_index"])
            )
            count = len(episode[vocab.STATE_KEY])
            assert mine.num_rows == count
            np.testing.assert_array_equal(mine.column("frame_index").to_numpy(), np.arange(count))
            np.testing.assert_array_equal(
                mine.column("index").to_numpy(),
                np.arange(row["dataset_from_index"], row["dataset_to_index"]),
            )
            assert set(mine.column("task_index").to_pylist()) == {0}
            np.testing.assert_array_equal(
                mine.column("timestamp").to_numpy(), episode[vocab.TIMESTAMP_KEY]
            )
            for key in VECTORS:
                values = np.stack(mine.column(key).to_numpy(zero_copy_only=False))
                np.testing.assert_array_equal(values, episode[key])
            np.testing.assert_array_equal(mine.column("stage").to_numpy(), episode[vocab.STAGE_KEY])

        # Video: as many frames as rows, at from_timestamp + timestamp, of the stored size.
        video_rows: dict[str, list] = {}
        for row, episode in zip(rows, episodes, strict=True):
            where = {
                "chunk_index": row[f"videos/{IMAGE}/chunk_index"],
                "file_index": row[f"videos/{IMAGE}/file_index"],
            }
            path = info["video_path"].format(video_key=IMAGE, **where)
            video_rows.setdefault(path, []).append((row, episode))
        for path, members in video_rows.items():
            frames, times = decode_all(root / path)
            assert frames.shape == (sum(len(e[vocab.STATE_KEY]) for _, e in members), *SIZE, 3)
            offset = 0
            for row, episode in members:
                count = len(episode[vocab.STATE_KEY])
                expected = row[f"videos/{IMAGE}/from_timestamp"] + episode[vocab.TIMESTAMP_KEY]
                np.testing.assert_allclose(times[offset : offset + count], expected, atol=1e-4)
                assert row[f"videos/{IMAGE}/to_timestamp"] == pytest.approx(
                    row[f"videos/{IMAGE}/from_timestamp"] + count / fps
                )
                error = np.abs(frames[offset : offset + count].astype(int) - episode[IMAGE])
                if root == lossless:
                    assert error.max() == 0
                else:
                    assert error.mean() < 8  # av1 at LeRobot's CRF 30 on 48x64 frames
                offset += count

        # stats.json: the exact statistics of every frame.
        stats = json.loads((root / "meta" / "stats.json").read_text())
        for key in VECTORS:
            values = np.concatenate([e[key] for e in episodes]).astype(np.float64)
            np.testing.assert_allclose(stats[key]["mean"], values.mean(0), rtol=1e-9, atol=1e-12)
            np.testing.assert_allclose(stats[key]["std"], values.std(0), rtol=1e-9, atol=1e-12)
            np.testing.assert_array_equal(stats[key]["min"], values.min(0))
            np.testing.assert_array_equal(stats[key]["max"], values.max(0))
            np.testing.assert_allclose(stats[key]["q50"], np.quantile(values, 0.5, axis=0))
            assert stats[key]["count"] == [len(values)]
        pixels = np.concatenate([e[IMAGE] for e in episodes]).astype(np.float64) / 255
        assert np.array(stats[IMAGE]["mean"]).shape == (3, 1, 1)
        np.testing.assert_allclose(np.ravel(stats[IMAGE]["mean"]), pixels.mean((0, 1, 2)))
        np.testing.assert_allclose(np.ravel(stats[IMAGE]["std"]), pixels.std((0, 1, 2)))
        np.testing.assert_allclose(np.ravel(stats[IMAGE]["max"]), pixels.max((0, 1, 2)))
        assert stats["frame_index"]["max"] == [max(len(e[vocab.STATE_KEY]) for e in episodes) - 1]


# -- round trips -----------------------------------------------------------------------------------


def assert_same_dataset(root_a: Path, root_b: Path, max_image_error: int = 0) -> float:
    meta_a, meta_b = fmt.read_meta(root_a), fmt.read_meta(root_b)
    assert meta_a.num_episodes == meta_b.num_episodes and meta_a.task == meta_b.task
    assert meta_b.fps == pytest.approx(meta_a.fps)
    errors = []
    for i in range(meta_a.num_episodes):
        a, b = fmt.load_episode(root_a, i, meta=meta_a), fmt.load_episode(root_b, i, meta=meta_b)
        for key in (*VECTORS, vocab.STAGE_KEY, vocab.FRAME_INDEX_KEY, vocab.TIMESTAMP_KEY):
            assert a[key].dtype == b[key].dtype, key
            np.testing.assert_array_equal(a[key], b[key], err_msg=key)
        assert a[IMAGE].shape == b[IMAGE].shape
        error = np.abs(a[IMAGE].astype(int) - b[IMAGE])
        assert error.max() <= max_image_error
        errors.append(error.mean())
    return float(np.mean(errors))


def test_lossless_round_trip_is_exact(lossless, source, tmp_path):
    back = import_lerobot(lossless, tmp_path / "back", progress=False)
    assert_same_dataset(source, back, max_image_error=0)
    meta = fmt.read_meta(back)
    assert [e["lerobot_episode_index"] for e in meta.episodes] == [0, 1, 2]
    assert meta.info["lerobot"]["codebase_version"] == "v3.0"


def test_default_codec_round_trip_keeps_vectors_exact(default_export, source, tmp_path):
    back = import_lerobot(default_export, tmp_path / "back", progress=False)
    mean_error = assert_same_dataset(source, back, max_image_error=255)
    assert 0 < mean_error < 8


# -- a v2.1 dataset written by hand, with its own key names ----------------------------------------


def write_v21(root: Path, episodes: list[dict], fps: float, task: str) -> Path:
    """A LeRobot v2.1 dataset (one parquet and one mp4 per episode) with the AV-ALOHA key names
    of the paper's datasets (camera ``observation.images.zed_cam_left``, gaze ``left_eye``)."""
    camera = "observation.images.zed_cam_left"
    features = {
        camera: {"dtype": "video", "shape": [*SIZE, 3], "names": ["height", "width", "channels"]},
        "observation.state": {"dtype": "float32", "shape": [21], "names": None},
        "action": {"dtype": "float32", "shape": [21], "names": None},
        "left_eye": {"dtype": "float32", "shape": [2], "names": None},
        "right_eye": {"dtype": "float32", "shape": [2], "names": None},
        **{
            k: {"dtype": t, "shape": [1], "names": None}
            for k, t in [
                ("timestamp", "float32"),
                ("frame_index", "int64"),
                ("episode_index", "int64"),
                ("index", "int64"),
                ("task_index", "int64"),
            ]
        },
    }
    lengths = [len(e[vocab.STATE_KEY]) for e in episodes]
    info = {
        "codebase_version": "v2.1",
        "robot_type": "aloha",
        "total_episodes": len(episodes),
        "total_frames": sum(lengths),
        "total_tasks": 1,
        "total_videos": len(episodes),
        "total_chunks": 1,
        "chunks_size": 1000,
        "fps": fps,
        "splits": {"train": f"0:{len(episodes)}"},
        "data_path": "data/chunk-{episode_chunk:03d}/episode_{episode_index:06d}.parquet",
        "video_path": (
            "videos/chunk-{episode_chunk:03d}/{video_key}/episode_{episode_index:06d}.mp4"
        ),
        "features": features,
    }
    (root / "meta").mkdir(parents=True)
    (root / "meta" / "info.json").write_text(json.dumps(info))
    (root / "meta" / "tasks.jsonl").write_text(json.dumps({"task_index": 0, "task": task}) + "\n")
    (root / "meta" / "episodes.jsonl").write_text(
        "".join(
            json.dumps({"episode_index": i, "tasks": [task], "length": n}) + "\n"
            for i, n in enumerate(lengths)
        )
    )
    start = 0
    for i, episode in enumerate(episodes):
        count = lengths[i]
        columns = {
            "observation.state": episode[vocab.STATE_KEY],
            "action": episode[vocab.ACTION_KEY],
            "left_eye": episode[vocab.GAZE_KEY],
            "right_eye": episode[vocab.GAZE_RIGHT_KEY],
        }
        table = pa.table(
            {
                **{k: pa.array(list(v), pa.list_(pa.float32())) for k, v in columns.items()},
                "timestamp": pa.array(episode[vocab.TIMESTAMP_KEY]),
                "frame_index": pa.array(np.arange(count)),
                "episode_index": pa.array(np.full(count, i)),
                "index": pa.array(np.arange(start, start + count)),
                "task_index": pa.array(np.zeros(count, dtype=np.int64)),
            }
        )
        data = root / info["data_path"].format(episode_chunk=0, episode_index=i)
        data.parent.mkdir(parents=True, exist_ok=True)
        pq.write_table(table, data)
        video = root / info["video_path"].format(episode_chunk=0, video_key=camera, episode_index=i)
        write_mp4(video, episode[IMAGE], fps)
        start += count
    return root


def write_mp4(path: Path, images: np.ndarray, fps: float) -> None:
    """Bit-exact H.264 (RGB, quantiser 0) written with plain PyAV."""
    path.parent.mkdir(parents=True, exist_ok=True)
    rate = Fraction(fps).limit_denominator(1_000_000)
    with av.open(str(path), "w", format="mp4") as container:
        stream = container.add_stream("libx264rgb", rate=rate, options={"qp": "0", "g": "2"})
        stream.height, stream.width = images.shape[1:3]
        stream.pix_fmt = "rgb24"
        stream.time_base = 1 / rate
        for t, image in enumerate(images):
            frame = av.VideoFrame.from_ndarray(image, format="rgb24")
            frame.pts = t
            container.mux(stream.encode(frame))
        container.mux(stream.encode(None))


@pytest.fixture(scope="module")
def v21(episodes, source, tmp_path_factory):
    meta = fmt.read_meta(source)
    return write_v21(tmp_path_factory.mktemp("v21") / "ds", episodes, meta.fps, meta.task)


PAPER_KEYS = KeyMap(
    image="observation.images.zed_cam_left", gaze="left_eye", gaze_right="right_eye"
)


def test_v21_import_with_a_key_mapping(v21, source, tmp_path):
    back = import_lerobot(v21, tmp_path / "back", keys=PAPER_KEYS, progress=False)
    meta_a, meta_b = fmt.read_meta(source), fmt.read_meta(back)
    for i in range(meta_a.num_episodes):
        a, b = fmt.load_episode(source, i, meta=meta_a), fmt.load_episode(back, i, meta=meta_b)
        for key in (*VECTORS, vocab.TIMESTAMP_KEY, IMAGE):
            np.testing.assert_array_equal(a[key], b[key], err_msg=key)
        np.testing.assert_array_equal(b[vocab.STAGE_KEY], 0)  # the dataset has no stage column
    assert meta_b.info["lerobot"]["keys"]["gaze"] == "left_eye"


def test_cli_import_lists_the_keys_a_dataset_has(v21, tmp_path, capsys):
    out = tmp_path / "out"
    assert main(["import", str(v21), str(out), "--no-progress"]) == 2
    message = capsys.readouterr().err
    assert "observation.images.left_eye" in message and "--image-key" in message
    for key in ("observation.images.zed_cam_left", "left_eye", "right_eye", "observation.state"):
        assert key in message
    assert not out.exists()
    argv = ["import", str(v21), str(out), "--image-key", "observation.images.zed_cam_left"]
    assert main([*argv, "--gaze-key", "left_eye", "--gaze-right-key", "none", "--no-progress"]) == 0
    meta = fmt.read_meta(out)
    np.testing.assert_array_equal(fmt.load_episode(out, 0, meta=meta)[vocab.GAZE_RIGHT_KEY], 0)
    assert main(["keys", str(v21)]) == 0
    assert "left_eye: float32 [2]" in capsys.readouterr().out


def test_explicit_keys_must_exist(lossless):
    with pytest.raises(LeRobotFormatError, match="no feature 'phase' for the stage"):
        LeRobotReader(lossless, KeyMap(stage="phase"))
    with pytest.raises(LeRobotFormatError, match="not a camera"):
        LeRobotReader(lossless, KeyMap(image=vocab.STATE_KEY))
    with pytest.raises(LeRobotFormatError, match=r"shape \[21\], not \[2\]"):
        LeRobotReader(lossless, KeyMap(gaze=vocab.ACTION_KEY))


# -- bad input -------------------------------------------------------------------------------------


def copy(root: Path, tmp_path: Path) -> Path:
    target = tmp_path / "copy"
    shutil.copytree(root, target)
    return target


def write_pandas_tasks(path: Path, tasks: list[str], index_name: str | None) -> None:
    """meta/tasks.parquet as pandas' ``DataFrame({"task_index": ...}, index=tasks).to_parquet``
    writes it: the strings are the index, stored as the column ``index_name`` (LeRobot 0.5+ names
    it "task") or ``__index_level_0__`` (LeRobot 0.4.x leaves it unnamed), and listed in the
    pandas metadata's ``index_columns``."""
    column = index_name or "__index_level_0__"
    table = pa.table({"task_index": pa.array(range(len(tasks)), pa.int64()),
                      column: pa.array(tasks, pa.large_string())})  # fmt: skip
    meta = {"index_columns": [column], "column_indexes": [], "columns": [
        {"name": "task_index", "field_name": "task_index", "pandas_type": "int64",
         "numpy_type": "int64", "metadata": None},
        {"name": index_name, "field_name": column, "pandas_type": "unicode",
         "numpy_type": "object", "metadata": None},
    ], "pandas_version": "2.2.3"}  # fmt: skip
    pq.write_table(table.replace_schema_metadata({b"pandas": json.dumps(meta).encode()}), path)


@pytest.mark.parametrize("index_name", [None, "task"])
def test_tasks_tables_written_by_lerobots_pandas_are_read(lossless, tmp_path, index_name):
    root = copy(lossless, tmp_path)
    write_pandas_tasks(root / "meta" / "tasks.parquet", ["synthetic"], index_name)
    reader = LeRobotReader(root)
    assert reader.tasks == {0: "synthetic"} and reader.task == "synthetic"
    # no strings anywhere: an error naming what the table has
    pq.write_table(pa.table({"task_index": pa.array([0], pa.int64())}),
                   root / "meta" / "tasks.parquet")  # fmt: skip
    with pytest.raises(LeRobotFormatError, match="no task strings.*'task_index'"):
        LeRobotReader(root)


def test_not_a_lerobot_dataset_and_unsupported_version(source, lossless, tmp_path):
    with pytest.raises(LeRobotFormatError, match="not a LeRobot dataset") as caught:
        LeRobotReader(source)
    assert caught.value.path == source
    broken = copy(lossless, tmp_path)
    info_path = broken / "meta" / "info.json"
    info = json.loads(info_path.read_text())
    info["codebase_version"] = "v2.0"
    info_path.write_text(json.dumps(info))
    with pytest.raises(LeRobotFormatError, match="'v2.0' is not supported") as caught:
        LeRobotReader(broken)
    assert caught.value.path == info_path


def test_missing_video_file_is_named_and_out_is_not_written(lossless, tmp_path):
    broken = copy(lossless, tmp_path)
    video = broken / "videos" / IMAGE / "chunk-000" / "file-001.mp4"
    video.unlink()
    out = tmp_path / "out"
    with pytest.raises(LeRobotFormatError, match="video file of episode 1 is missing") as caught:
        import_lerobot(broken, out, progress=False)
    assert caught.value.path == video
    assert not out.exists() and not list(tmp_path.glob(".out.*"))  # episode 0 was not left behind


def test_mismatched_frame_counts_name_the_file(lossless, tmp_path):
    # The episode metadata promises one frame more than the data file holds.
    broken = copy(lossless, tmp_path)
    episodes_path = next((broken / "meta" / "episodes").glob("chunk-*/file-*.parquet"))
    table = pq.read_table(episodes_path)
    lengths = table.column("length").to_numpy().copy()
    lengths[2] += 1
    table = table.set_column(table.column_names.index("length"), "length", pa.array(lengths))
    pq.write_table(table, episodes_path)
    info_path = broken / "meta" / "info.json"
    info = json.loads(info_path.read_text())
    info["total_frames"] += 1
    info_path.write_text(json.dumps(info))
    reader = LeRobotReader(broken)
    message = f"holds {lengths[2] - 1} frames of episode 2; the episode metadata says {lengths[2]}"
    with pytest.raises(LeRobotFormatError, match=message) as e:
        reader.read_episode(2)
    assert e.value.path == broken / "data" / "chunk-001" / "file-000.parquet"

    # total_frames disagreeing with the episodes is caught when opening.
    info["total_frames"] += 5
    info_path.write_text(json.dumps(info))
    with pytest.raises(LeRobotFormatError, match="total_frames") as e:
        LeRobotReader(broken)
    assert e.value.path == info_path


def test_video_shorter_than_the_data_names_the_video(lossless, episodes, source, tmp_path):
    broken = copy(lossless, tmp_path)
    video = broken / "videos" / IMAGE / "chunk-000" / "file-000.mp4"
    write_mp4(video, episodes[0][IMAGE][:-2], fmt.read_meta(source).fps)
    reader = LeRobotReader(broken)
    count = len(episodes[0][vocab.STATE_KEY])
    with pytest.raises(LeRobotFormatError, match=f"{count - 2} of {count} frames found") as e:
        reader.read_episode(0)
    assert e.value.path == video


def test_export_refuses_a_non_empty_out_and_leaves_nothing_on_failure(source, tmp_path):
    occupied = tmp_path / "occupied"
    occupied.mkdir()
    (occupied / "keep.txt").write_text("mine")
    with pytest.raises(FileExistsError):
        export_lerobot(source, occupied, progress=False)
    assert (occupied / "keep.txt").read_text() == "mine"

    broken = copy(source, tmp_path)
    last = broken / fmt.read_meta(broken).episodes[-1]["file"]
    last.write_bytes(last.read_bytes()[:-10])  # episodes 0 and 1 export, then this one fails
    out = tmp_path / "out"
    with pytest.raises(fmt.CorruptEpisodeError):
        export_lerobot(broken, out, progress=False)
    assert not out.exists() and not list(tmp_path.glob(".out.*"))


def test_export_refuses_timestamps_lerobot_cannot_locate(tmp_path):
    from fovit_robot.data.recorder import DatasetWriter

    root = tmp_path / "jittered"
    rng = np.random.default_rng(0)
    with DatasetWriter(root, task="t", fps=10.0) as writer:
        writer.start_episode(0)
        for t, stamp in enumerate([0.0, 0.1, 0.25]):
            vector = rng.normal(size=21)
            writer.add_frame(image=np.zeros((8, 8, 3), np.uint8), state=vector, action=vector,
                             gaze=[0, 0], gaze_right=[0, 0], stage=t, timestamp=stamp)  # fmt: skip
        writer.end_episode(success=True)
    with pytest.raises(ValueError, match=r"differ from frame_index / fps by up to 5\.00e-02"):
        export_lerobot(root, tmp_path / "out", codec="lossless", progress=False)
    make_synthetic_dataset(tmp_path / "odd", episodes=1, frames=2, image_size=(9, 12))
    with pytest.raises(ValueError, match="even frame sizes"):
        export_lerobot(tmp_path / "odd", tmp_path / "out2", codec="av1", progress=False)


# -- training on a LeRobot root --------------------------------------------------------------------


def test_episode_dataset_reads_a_lerobot_root(lossless, source, v21):
    ours = EpisodeDataset(source, chunk_size=4, progress=False)
    theirs = EpisodeDataset(lossless, chunk_size=4, progress=False)
    assert len(theirs) == len(ours) and theirs.task == ours.task
    assert theirs.fps == pytest.approx(ours.fps)
    everything = list(range(len(ours)))
    a, b = ours[everything], theirs[everything]
    assert a.keys() == b.keys()
    for key in a:
        torch.testing.assert_close(a[key], b[key], rtol=0, atol=0, msg=key)
    for key, stats in ours.stats.items():
        for name, value in stats.items():
            torch.testing.assert_close(theirs.stats[key][name], value, rtol=0, atol=0)

    mapped = EpisodeDataset(v21, chunk_size=4, episodes=[2, 0], keys=PAPER_KEYS, progress=False)
    subset = EpisodeDataset(source, chunk_size=4, episodes=[2, 0], progress=False)
    torch.testing.assert_close(mapped[:][IMAGE], subset[:][IMAGE], rtol=0, atol=0)
    torch.testing.assert_close(mapped[:][vocab.GAZE_KEY], subset[:][vocab.GAZE_KEY], rtol=0, atol=0)
    with pytest.raises(ValueError, match="is a fovit dataset"):
        EpisodeDataset(source, keys=PAPER_KEYS, progress=False)


def test_train_on_a_lerobot_root_matches_training_on_the_source(tmp_path):
    """``--data`` with a lossless LeRobot export gives the very same training run."""
    from fovit.training import read_jsonl
    from fovit_robot.train import main as train_main

    source = make_synthetic_dataset(tmp_path / "data", episodes=2, frames=10, image_size=(120, 160))
    lerobot_root = export_lerobot(source, tmp_path / "lerobot", codec="lossless", progress=False)
    tiny = [
        "vit_depth=1", "width=32", "depth=1", "num_heads=2", "num_queries=4", "qformer_layers=2",
        "timestep_dim=16", "timestep_hidden=32", "image_size=[120,160]",
    ]  # fmt: skip
    losses = {}
    for name, data in (("fovit", source), ("lerobot", lerobot_root)):
        out = tmp_path / f"run_{name}"
        args = [
            "--data", str(data), "--policy", "fov-act", "--steps", "3", "--out", str(out),
            "--batch", "4", "--checkpoint-every", "0", "--log-every", "1", "--set", *tiny,
        ]  # fmt: skip
        if name == "lerobot":  # the key options reach the dataset (here naming the defaults)
            args += ["--image-key", IMAGE, "--gaze-key", vocab.GAZE_KEY]
        assert train_main(args) == 0
        losses[name] = [r["loss"] for r in read_jsonl(out / "log.jsonl") if "loss" in r]
        run = json.loads((out / "run.json").read_text())
        assert run["task"] == "synthetic"
        assert (run["data_keys"] or {}).get("image") == (IMAGE if name == "lerobot" else None)
    assert len(losses["fovit"]) == 3 and losses["fovit"] == losses["lerobot"]


# -- the reference reader --------------------------------------------------------------------------


def _reference_dataset_class() -> tuple[type, str]:
    """LeRobot's LeRobotDataset and a video backend it can decode with here: PyAV where this
    LeRobot's PyAV path works on its own (0.5+), else torchcodec when its FFmpeg libraries load;
    a skip naming why otherwise."""
    try:
        from lerobot.datasets.lerobot_dataset import LeRobotDataset
    except ImportError:
        try:  # the standalone packaging of LeRobot's dataset code (pip install lerobot-dataset)
            from ledataset.datasets.lerobot_dataset import LeRobotDataset
        except ImportError:
            pytest.skip(
                "neither lerobot nor lerobot-dataset is importable (LeRobot 0.5+ needs Python "
                ">= 3.12; .ci/run tests it in a venv of its own, see docs/lerobot.md)"
            )
    video_utils = importlib.import_module(
        LeRobotDataset.__module__.rsplit(".", 1)[0] + ".video_utils"
    )
    if hasattr(video_utils, "decode_video_frames_pyav"):  # its own PyAV decoder (0.5+)
        return LeRobotDataset, "pyav"
    try:
        from torchcodec.decoders import VideoDecoder  # noqa: F401  (loads libtorchcodec)
    except ImportError as error:
        pytest.skip(f"LeRobotDataset decodes video here with torchcodec, unusable: {error}")
    except RuntimeError as error:  # installed, but without the FFmpeg libraries it needs
        first_line = str(error).strip().splitlines()[0]
        pytest.skip(f"torchcodec is installed but cannot load FFmpeg: {first_line}")
    return LeRobotDataset, "torchcodec"


@pytest.mark.lerobot
@pytest.mark.parametrize("export", ["lossless", "default_export"])
def test_lerobot_itself_loads_the_export(export, episodes, request):
    dataset_class, backend = _reference_dataset_class()
    root = request.getfixturevalue(export)
    dataset = dataset_class("local/fovit_export", root=root, video_backend=backend)
    assert dataset.num_episodes == 3
    assert len(dataset) == sum(len(e[vocab.STATE_KEY]) for e in episodes)
    position, errors = 0, []
    for index, episode in enumerate(episodes):
        for t in range(len(episode[vocab.STATE_KEY])):
            item = dataset[position]  # its frame is looked up at from_timestamp + timestamp
            assert int(item["episode_index"]) == index and int(item["frame_index"]) == t
            for key in VECTORS:
                np.testing.assert_array_equal(item[key].numpy(), episode[key][t])
            image = (item[IMAGE].permute(1, 2, 0).numpy() * 255).round().astype(int)
            errors.append(np.abs(image - episode[IMAGE][t]).mean())
            assert item["task"] == "synthetic"
            position += 1
    if export == "lossless":
        assert max(errors) == 0
    else:
        assert np.mean(errors) < 8


def test_gaze_training_on_a_mapped_lerobot_root_matches_the_source(v21, source, tmp_path):
    """``python -m fovit_robot.gaze train --data`` with the paper's key names: the same run as on
    the fovit dataset it was written from; ``eval`` reuses the run's keys."""
    from fovit.training import read_jsonl
    from fovit_robot.gaze.__main__ import main as gaze_main

    keys = [
        "--image-key", "observation.images.zed_cam_left", "--gaze-key", "left_eye",
        "--gaze-right-key", "right_eye",
    ]  # fmt: skip
    losses = {}
    for name, data, extra in (("fovit", source, []), ("lerobot", v21, keys)):
        out = tmp_path / name
        args = [
            "train", "--data", str(data), "--steps", "2", "--out", str(out), "--batch", "4",
            "--input-size", "48", "64", "--decoder-channels", "8,8,8,8,8", "--checkpoint-every",
            "0", "--val-fraction", "0.34", *extra,
        ]  # fmt: skip
        assert gaze_main(args) == 0
        losses[name] = [r["loss"] for r in read_jsonl(out / "log.jsonl") if "loss" in r]
        assert gaze_main(["eval", str(out)]) == 0
    assert losses["fovit"] and losses["fovit"] == losses["lerobot"]
    run = json.loads((tmp_path / "lerobot" / "run.json").read_text())
    assert run["data_keys"]["gaze"] == "left_eye"

"""fovit dataset -> LeRobotDataset v3.0: :func:`export_lerobot`."""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

import numpy as np

import fovit_robot.data.lerobot.layout as layout
from fovit_robot import vocab
from fovit_robot.data import format as fmt
from fovit_robot.data.lerobot.stats import image_histogram, image_stats, stats_to_json, vector_stats
from fovit_robot.data.lerobot.tables import (
    RotatingParquet,
    tasks_table,
)
from fovit_robot.data.lerobot.video import (
    VIDEO_CODECS,
    RotatingVideo,
    probe_video,
    quiet_encoders,
)
from fovit_robot.sim.layout import ACTUATOR_NAMES

__all__ = ["export_lerobot"]


def _names(dim: int) -> list[str] | None:
    return list(ACTUATOR_NAMES) if dim == len(ACTUATOR_NAMES) else None


def export_lerobot(
    src: str | os.PathLike,
    out: str | os.PathLike,
    *,
    codec: str = "av1",
    robot_type: str | None = None,
    chunks_size: int = layout.DEFAULT_CHUNK_SIZE,
    data_files_size_in_mb: float = layout.DEFAULT_DATA_FILE_SIZE_IN_MB,
    video_files_size_in_mb: float = layout.DEFAULT_VIDEO_FILE_SIZE_IN_MB,
    progress: bool = True,
) -> Path:
    """Write the fovit dataset ``src`` as a LeRobotDataset v3.0 in ``out``.

    The left-eye frames become the video feature ``observation.images.left_eye``; state, action,
    both gazes and stage become columns under their fovit names, next to LeRobot's timestamp,
    frame_index, episode_index, index and task_index. The dataset's task name is its one task.
    Every episode is verified (SHA-256) on the way.

    Args:
        src: fovit dataset folder.
        out: the LeRobot root to create (must not exist, or be an empty folder).
        codec: a key of :data:`VIDEO_CODECS`: "av1" (LeRobot's default settings, lossy),
            "h264" (lossy) or "lossless" (bit-exact frames, much larger files).
        robot_type: stored in ``meta/info.json``.
        chunks_size: files per ``chunk-XXX`` folder.
        data_files_size_in_mb, video_files_size_in_mb: a new data / video file starts when the
            current one would grow past this (an episode never spans two files).
        progress: show a progress bar.

    Returns:
        ``out`` as a Path.

    Raises:
        FileExistsError: ``out`` exists and is not empty.
        ValueError: bad arguments, odd frame sizes for a chroma-subsampled codec, or timestamps
            that are not frame_index / fps (LeRobot finds video frames by timestamp).
        CorruptEpisodeError: an episode of ``src`` fails verification.
    """
    from fovit.utils import atomic_directory, atomic_write_bytes, atomic_write_text
    from fovit_robot.data.progress import episode_bar

    pa = layout.require("pyarrow")
    pq = layout.require("pyarrow.parquet")
    layout.require("av")
    if codec not in VIDEO_CODECS:
        raise ValueError(f"codec must be one of {sorted(VIDEO_CODECS)}, got {codec!r}")
    if isinstance(chunks_size, bool) or not isinstance(chunks_size, int) or chunks_size < 1:
        raise ValueError(f"chunks_size must be a positive int, got {chunks_size!r}")
    for name, value in (
        ("data_files_size_in_mb", data_files_size_in_mb),
        ("video_files_size_in_mb", video_files_size_in_mb),
    ):
        if not fmt.finite_float(value, name) > 0:
            raise ValueError(f"{name} must be > 0, got {value!r}")
    video_codec = VIDEO_CODECS[codec]
    meta = fmt.read_meta(src)
    if meta.num_episodes == 0:
        raise ValueError(f"{src} holds no episodes")
    height, width = meta.features[vocab.IMAGE_KEY]["shape"][:2]
    if video_codec.even_size and (height % 2 or width % 2):
        raise ValueError(
            f"codec {codec!r} ({video_codec.pix_fmt}) needs even frame sizes, the frames are "
            f"{height}x{width}; use codec='lossless'"
        )
    state_dim = int(meta.features[vocab.STATE_KEY]["shape"][0])
    action_dim = int(meta.features[vocab.ACTION_KEY]["shape"][0])
    quiet_encoders()

    def vector_feature(dim: int, names: list[str] | None) -> dict[str, Any]:
        return {"dtype": "float32", "shape": [dim], "names": names}

    features: dict[str, dict[str, Any]] = {
        vocab.IMAGE_KEY: {
            "dtype": "video",
            "shape": [height, width, 3],
            "names": ["height", "width", "channels"],
        },
        vocab.STATE_KEY: vector_feature(state_dim, _names(state_dim)),
        vocab.ACTION_KEY: vector_feature(action_dim, _names(action_dim)),
        vocab.GAZE_KEY: vector_feature(2, ["x", "y"]),
        vocab.GAZE_RIGHT_KEY: vector_feature(2, ["x", "y"]),
        vocab.STAGE_KEY: {"dtype": "int32", "shape": [1], "names": None},
        **{k: {"dtype": t, "shape": [1], "names": None} for k, t in layout.INDEX_FEATURES.items()},
    }
    vector_keys = (vocab.STATE_KEY, vocab.ACTION_KEY, vocab.GAZE_KEY, vocab.GAZE_RIGHT_KEY)
    scalar_keys = (vocab.STAGE_KEY, *layout.INDEX_FEATURES)
    schema = pa.schema(
        [pa.field(k, pa.list_(pa.float32(), features[k]["shape"][0])) for k in vector_keys]
        + [pa.field(k, pa.from_numpy_dtype(np.dtype(features[k]["dtype"]))) for k in scalar_keys]
    )
    columns: dict[str, list[np.ndarray]] = {k: [] for k in (*vector_keys, *scalar_keys)}
    histogram = np.zeros((3, 256), dtype=np.int64)
    episode_rows: list[dict[str, Any]] = []
    total = 0
    bar = episode_bar(meta.num_episodes, "exporting to LeRobot", progress)
    with atomic_directory(out) as staging, bar:
        data = RotatingParquet(staging, schema, data_files_size_in_mb, chunks_size)
        video = RotatingVideo(
            staging, vocab.IMAGE_KEY, video_codec, meta.fps, video_files_size_in_mb, chunks_size
        )
        try:
            for index in range(meta.num_episodes):
                frames = fmt.load_episode(src, index, meta=meta)
                count = len(frames[vocab.STATE_KEY])
                expected = frames[vocab.FRAME_INDEX_KEY] / meta.fps
                drift = float(np.max(np.abs(frames[vocab.TIMESTAMP_KEY] - expected)))
                if drift > layout.DEFAULT_TOLERANCE_S:
                    raise ValueError(
                        f"{Path(src) / meta.episodes[index]['file']}: timestamps differ from "
                        f"frame_index / fps by up to {drift:.2e} s; LeRobot locates video frames "
                        f"by timestamp and allows {layout.DEFAULT_TOLERANCE_S} s"
                    )
                row = {
                    **{k: frames[k].astype(np.float32) for k in vector_keys},
                    vocab.STAGE_KEY: frames[vocab.STAGE_KEY].astype(np.int32),
                    "timestamp": frames[vocab.TIMESTAMP_KEY].astype(np.float32),
                    "frame_index": np.arange(count, dtype=np.int64),
                    "episode_index": np.full(count, index, dtype=np.int64),
                    "index": np.arange(total, total + count, dtype=np.int64),
                    "task_index": np.zeros(count, dtype=np.int64),
                }
                table = pa.table(
                    {
                        k: pa.FixedSizeListArray.from_arrays(pa.array(v.ravel()), v.shape[1])
                        if v.ndim == 2
                        else pa.array(v)
                        for k, v in row.items()
                    },
                    schema=schema,
                )
                where_data = data.write(table)
                where_video = video.write(frames[vocab.IMAGE_KEY])
                episode_histogram = image_histogram(frames[vocab.IMAGE_KEY])
                histogram += episode_histogram
                stats = {k: vector_stats(v.reshape(count, -1)) for k, v in row.items()}
                stats[vocab.IMAGE_KEY] = image_stats(episode_histogram, count)
                episode_rows.append(
                    {
                        "episode_index": index,
                        "tasks": [meta.task],
                        "length": count,
                        "data/chunk_index": where_data["chunk_index"],
                        "data/file_index": where_data["file_index"],
                        "dataset_from_index": total,
                        "dataset_to_index": total + count,
                        f"videos/{vocab.IMAGE_KEY}/chunk_index": where_video["chunk_index"],
                        f"videos/{vocab.IMAGE_KEY}/file_index": where_video["file_index"],
                        f"videos/{vocab.IMAGE_KEY}/from_timestamp": where_video["from_timestamp"],
                        f"videos/{vocab.IMAGE_KEY}/to_timestamp": where_video["to_timestamp"],
                        "meta/episodes/chunk_index": 0,
                        "meta/episodes/file_index": 0,
                        **{
                            f"stats/{key}/{name}": value.tolist()
                            for key, s in stats.items()
                            for name, value in s.items()
                        },
                    }
                )
                for key, value in row.items():
                    columns[key].append(value)
                total += count
                bar.update(items=count)
        finally:
            data.close()
            video.close()

        features[vocab.IMAGE_KEY]["info"] = probe_video(video.first_path)
        episodes_path = staging / layout.EPISODES_PATH.format(chunk_index=0, file_index=0)
        episodes_path.parent.mkdir(parents=True, exist_ok=True)
        pq.write_table(pa.Table.from_pylist(episode_rows), episodes_path, compression="snappy")
        pq.write_table(tasks_table([meta.task]), staging / layout.TASKS_PATH)
        dataset_stats = {
            k: vector_stats(np.concatenate(v).reshape(total, -1)) for k, v in columns.items()
        }
        dataset_stats[vocab.IMAGE_KEY] = image_stats(histogram, total)
        stats_json = json.dumps(stats_to_json(dataset_stats), indent=2, allow_nan=False)
        atomic_write_text(stats_json, staging / layout.STATS_PATH)
        info = {
            "codebase_version": layout.CODEBASE_VERSION,
            "robot_type": robot_type,
            "total_episodes": meta.num_episodes,
            "total_frames": total,
            "total_tasks": 1,
            "chunks_size": chunks_size,
            "data_files_size_in_mb": layout.json_number(data_files_size_in_mb),
            "video_files_size_in_mb": layout.json_number(video_files_size_in_mb),
            "fps": layout.json_number(meta.fps),
            "splits": {"train": f"0:{meta.num_episodes}"},
            "data_path": layout.DATA_PATH,
            "video_path": layout.VIDEO_PATH,
            "features": features,
        }
        atomic_write_text(json.dumps(info, indent=4), staging / layout.INFO_PATH)
        readme = (
            f"# {meta.task}\n\nLeRobotDataset {layout.CODEBASE_VERSION} exported by fovit "
            f"(`python -m fovit_robot.data.lerobot export`): {meta.num_episodes} episodes, "
            f"{total} frames at {layout.json_number(meta.fps)} fps, video codec {codec!r}.\n"
        )
        atomic_write_bytes(readme.encode(), staging / "README.md")
    return Path(out)

"""LeRobotDataset in and out: export a fovit dataset as LeRobot v3.0, read LeRobot v3.0 and v2.1.

    python -m fovit_robot.data.lerobot export data/cube data/cube_lerobot [--codec lossless]
    python -m fovit_robot.data.lerobot import data/cube_lerobot data/cube_again
    python -m fovit_robot.data.lerobot import paper_ds data/paper \\
        --image-key observation.images.zed_cam_left --gaze-key left_eye --gaze-right-key right_eye
    python -m fovit_robot.data.lerobot keys paper_ds      # what a dataset holds

:class:`LeRobotReader` reads a LeRobot root into fovit's per-episode arrays (the keys of
:mod:`fovit_robot.data.format`); :class:`fovit_robot.data.EpisodeDataset` and
``python -m fovit_robot.train --data`` use it to train on a LeRobot root directly. Which LeRobot
key feeds which fovit key is a :class:`KeyMap`; a key that is not in the dataset is an error that
lists the keys the dataset has.

Parquet is read and written with pyarrow, video with PyAV (the optional extra
``fovit[lerobot]``); both are imported on first use. The layout written and read, and where each
fact about it comes from, is in ``docs/lerobot.md``. Output folders are built under a temporary
name beside ``OUT`` and renamed at the end: an interrupted or failed run leaves no ``OUT``.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import warnings
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field, replace
from fractions import Fraction
from pathlib import Path
from typing import Any

import numpy as np

from fovit_robot import vocab
from fovit_robot.data import format as fmt
from fovit_robot.sim.layout import ACTUATOR_NAMES

__all__ = [
    "CODEBASE_VERSION",
    "READABLE_VERSIONS",
    "VIDEO_CODECS",
    "KeyMap",
    "LeRobotFormatError",
    "LeRobotReader",
    "VideoCodec",
    "export_lerobot",
    "import_lerobot",
    "is_lerobot_dataset",
    "main",
]

CODEBASE_VERSION = "v3.0"
READABLE_VERSIONS = ("v3.0", "v2.1")

INFO_PATH = "meta/info.json"
STATS_PATH = "meta/stats.json"
TASKS_PATH = "meta/tasks.parquet"
EPISODES_PATH = "meta/episodes/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"
DATA_PATH = "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"
VIDEO_PATH = "videos/{video_key}/chunk-{chunk_index:03d}/file-{file_index:03d}.mp4"
# v2.1: one parquet and one mp4 per episode, episode lists and tasks as JSON lines.
LEGACY_EPISODES_PATH = "meta/episodes.jsonl"
LEGACY_TASKS_PATH = "meta/tasks.jsonl"

DEFAULT_CHUNK_SIZE = 1000  # files per chunk folder
DEFAULT_DATA_FILE_SIZE_IN_MB = 100
DEFAULT_VIDEO_FILE_SIZE_IN_MB = 200
#: LeRobotDataset's default: a video frame belongs to a row when their times differ by <= this.
DEFAULT_TOLERANCE_S = 1e-4
QUANTILES = {"q01": 0.01, "q10": 0.10, "q50": 0.50, "q90": 0.90, "q99": 0.99}
#: Columns every LeRobot dataset has (besides its own features), with their dtype.
INDEX_FEATURES = {
    "timestamp": "float32",
    "frame_index": "int64",
    "episode_index": "int64",
    "index": "int64",
    "task_index": "int64",
}


class LeRobotFormatError(ValueError):
    """A LeRobot dataset (or a file in it) is missing, malformed or inconsistent.

    Attributes:
        path: the offending file or folder.
        reason: what is wrong with it.
    """

    def __init__(self, path: str | os.PathLike, reason: str) -> None:
        self.path = Path(path)
        self.reason = reason
        super().__init__(f"{self.path}: {reason}")


# -- codecs ----------------------------------------------------------------------------------------


@dataclass(frozen=True)
class VideoCodec:
    """How the left-eye frames are encoded (a PyAV/FFmpeg encoder and its options).

    Attributes:
        encoder: FFmpeg encoder name.
        pix_fmt: pixel format handed to the encoder.
        options: encoder options (strings, as FFmpeg takes them).
        lossless: decoding gives back the exact RGB pixels.
        even_size: the pixel format subsamples chroma, so height and width must be even.
    """

    encoder: str
    pix_fmt: str
    options: dict[str, str] = field(default_factory=dict)
    lossless: bool = False
    even_size: bool = True


VIDEO_CODECS = {
    # LeRobot's own default encoder settings (libsvtav1, yuv420p, GOP 2, CRF 30, preset 12).
    "av1": VideoCodec("libsvtav1", "yuv420p", {"g": "2", "crf": "30", "preset": "12"}),
    "h264": VideoCodec("libx264", "yuv420p", {"g": "2", "crf": "23", "preset": "medium"}),
    # H.264 in RGB at quantiser 0: bit-exact frames, about 15x the size of "av1".
    "lossless": VideoCodec(
        "libx264rgb", "rgb24", {"g": "2", "qp": "0"}, lossless=True, even_size=False
    ),
}


def _require(module: str) -> Any:
    import importlib

    try:
        return importlib.import_module(module)
    except ImportError as error:
        raise ImportError(
            f"LeRobot datasets need {module.split('.')[0]!r}: pip install 'fovit[lerobot]'"
        ) from error


def _quiet_encoders() -> None:
    # libsvtav1 prints its whole configuration to stderr unless told otherwise (its env knob).
    os.environ.setdefault("SVT_LOG", "1")


# -- key mapping -----------------------------------------------------------------------------------


@dataclass(frozen=True)
class KeyMap:
    """Which LeRobot feature feeds which fovit array.

    Attributes:
        image: the RGB camera (a "video" or "image" feature); it becomes the left-eye image.
        state: the (S,) joint state.
        action: the (A,) action.
        gaze: the (2,) gaze of that camera in [-1, 1], (-1, -1) the top-left image corner; None
            fills (0, 0), the image centre (for datasets without eye tracking).
        gaze_right: the (2,) right-eye gaze; None fills (0, 0).
        stage: an integer task-stage column; None fills 0. The default ``"stage"`` is used when
            the dataset has it and filled with 0 otherwise; any other name must exist.
    """

    image: str = vocab.IMAGE_KEY
    state: str = vocab.STATE_KEY
    action: str = vocab.ACTION_KEY
    gaze: str | None = vocab.GAZE_KEY
    gaze_right: str | None = vocab.GAZE_RIGHT_KEY
    stage: str | None = vocab.STAGE_KEY

    def to_dict(self) -> dict[str, str | None]:
        return {name: getattr(self, name) for name in vocab.FRAME_FIELDS}


def add_key_arguments(parser: argparse.ArgumentParser) -> None:
    """Add ``--image-key`` ... ``--stage-key`` (a :class:`KeyMap`) to a command line."""
    group = parser.add_argument_group(
        "LeRobot keys", "which LeRobot feature feeds which fovit array (LeRobot datasets only)"
    )
    defaults = KeyMap()
    for name, help_text in (
        ("image", "RGB camera feature used as the left-eye image"),
        ("state", "joint-state feature"),
        ("action", "action feature"),
        ("gaze", "(2,) gaze of that camera in [-1, 1]; 'none' fills the image centre"),
        ("gaze-right", "(2,) right-eye gaze; 'none' fills the image centre"),
        ("stage", "integer task-stage column; 'none' fills 0"),
    ):
        default = getattr(defaults, name.replace("-", "_"))
        group.add_argument(
            f"--{name}-key",
            default=None,
            metavar="KEY",
            help=f"{help_text} (default {default!r})",
        )


def keys_from_args(args: argparse.Namespace) -> KeyMap | None:
    """The :class:`KeyMap` given by :func:`add_key_arguments`'s options; None when none was
    given."""
    given = {}
    for name in vocab.FRAME_FIELDS:
        value = getattr(args, f"{name}_key")
        if value is not None:
            optional = name in ("gaze", "gaze_right", "stage")
            given[name] = None if optional and value.lower() == "none" else value
    return replace(KeyMap(), **given) if given else None


# -- small helpers ---------------------------------------------------------------------------------


def is_lerobot_dataset(root: str | os.PathLike) -> bool:
    """Whether ``root`` looks like a LeRobot dataset (it has ``meta/info.json``)."""
    return (Path(root) / INFO_PATH).is_file()


def _read_json(path: Path) -> Any:
    if not path.is_file():
        raise LeRobotFormatError(path, "file is missing")
    try:
        return json.loads(path.read_text(encoding="utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError) as error:
        raise LeRobotFormatError(path, f"not valid JSON ({error})") from error


def _read_jsonl(path: Path) -> list[dict[str, Any]]:
    if not path.is_file():
        raise LeRobotFormatError(path, "file is missing")
    rows = []
    for number, line in enumerate(path.read_text(encoding="utf-8").splitlines(), 1):
        if line.strip():
            try:
                rows.append(json.loads(line))
            except json.JSONDecodeError as error:
                raise LeRobotFormatError(path, f"line {number} is not JSON ({error})") from error
    return rows


def _read_parquet(path: Path, columns: Sequence[str] | None = None) -> Any:
    pq = _require("pyarrow.parquet")
    if not path.is_file():
        raise LeRobotFormatError(path, "file is missing")
    try:
        return pq.read_table(path, columns=list(columns) if columns is not None else None)
    except Exception as error:  # pyarrow raises several types for unreadable or short files
        raise LeRobotFormatError(
            path, f"unreadable parquet ({type(error).__name__}: {error})"
        ) from error


def _column_array(table: Any, name: str, path: Path) -> np.ndarray:
    """A parquet column as an (N,) or (N, D) numpy array (list columns are stacked)."""
    pa = _require("pyarrow")
    column = table.column(name).combine_chunks()
    if pa.types.is_list(column.type) or pa.types.is_fixed_size_list(column.type):
        lengths = column.value_lengths().to_numpy(zero_copy_only=False)
        if len(lengths) and (lengths.min() != lengths.max() or column.null_count):
            raise LeRobotFormatError(path, f"column {name!r} has rows of different lengths")
        values = column.flatten().to_numpy(zero_copy_only=False)
        return values.reshape(len(column), -1 if len(column) else 0)
    if column.null_count:
        raise LeRobotFormatError(path, f"column {name!r} has missing values")
    return column.to_numpy(zero_copy_only=False)


def _image_hw(feature: dict[str, Any], key: str, info_path: Path) -> tuple[int, int]:
    shape = list(feature.get("shape") or [])
    names = list(feature.get("names") or [])
    if len(shape) != 3:
        raise LeRobotFormatError(info_path, f"feature {key!r} has shape {shape}, not 3-D")
    if names[:1] in (["channel"], ["channels"]) or (shape[0] == 3 and shape[2] != 3):
        shape = shape[1:] + shape[:1]  # (C, H, W) -> (H, W, C)
    if shape[2] != 3:
        raise LeRobotFormatError(info_path, f"feature {key!r} is {shape}, not an RGB image")
    return int(shape[0]), int(shape[1])


# -- reading ---------------------------------------------------------------------------------------


@dataclass
class _Episode:
    index: int  # LeRobot episode_index
    length: int
    tasks: list[str]
    row: dict[str, Any]  # the episode's metadata row (v3.0) or JSON line (v2.1)


class LeRobotReader:
    """Reads a LeRobot v3.0 or v2.1 dataset into fovit's per-episode arrays.

    Args:
        root: the dataset folder (holding ``meta/info.json``).
        keys: which LeRobot features become which fovit arrays.
        tolerance_s: a video frame belongs to a data row when their times differ by at most this
            (LeRobotDataset's default 1e-4 s).

    Attributes:
        root, info (``meta/info.json``), version ("v3.0" or "v2.1"), fps, features (LeRobot's),
        keys, image_size ((H, W) of the camera).

    Raises:
        LeRobotFormatError: not a LeRobot dataset, an unsupported codebase version, a missing or
            inconsistent metadata file, or a key of ``keys`` that the dataset does not have (the
            message lists the keys it has).
    """

    def __init__(
        self,
        root: str | os.PathLike,
        keys: KeyMap | None = None,
        *,
        tolerance_s: float = DEFAULT_TOLERANCE_S,
    ) -> None:
        self.root = Path(root)
        info_path = self.root / INFO_PATH
        if not info_path.is_file():
            raise LeRobotFormatError(
                self.root, f"not a LeRobot dataset (no {INFO_PATH}; a fovit dataset has meta.json)"
            )
        self.info = _read_json(info_path)
        if not isinstance(self.info, dict):
            raise LeRobotFormatError(info_path, "is not a JSON object")
        self.version = self.info.get("codebase_version")
        if self.version not in READABLE_VERSIONS:
            raise LeRobotFormatError(
                info_path,
                f"codebase_version {self.version!r} is not supported; this reader reads "
                f"{' and '.join(READABLE_VERSIONS)}",
            )
        for name in ("fps", "features", "data_path"):
            if name not in self.info:
                raise LeRobotFormatError(info_path, f"has no {name!r}")
        self.fps = fmt.finite_float(self.info["fps"], f"{info_path} fps")
        self.features: dict[str, dict[str, Any]] = self.info["features"]
        self.tolerance_s = float(tolerance_s)
        self.keys = self._check_keys(keys or KeyMap(), info_path)
        self.image_size = _image_hw(self.features[self.keys.image], self.keys.image, info_path)
        self.tasks = self._read_tasks()
        self._episodes = self._read_episodes()
        total = self.info.get("total_frames")
        lengths = sum(e.length for e in self._episodes)
        if total is not None and int(total) != lengths:
            raise LeRobotFormatError(
                info_path, f"total_frames is {total} but the episodes hold {lengths} frames"
            )
        self._table_cache: tuple[Path, Any] | None = None

    # -- metadata ------------------------------------------------------------------------------

    def _check_keys(self, keys: KeyMap, info_path: Path) -> KeyMap:
        available = sorted(self.features)

        def missing(role: str, key: str) -> LeRobotFormatError:
            option = "--" + role.replace("_", "-") + "-key"
            return LeRobotFormatError(
                info_path,
                f"has no feature {key!r} for the {role.replace('_', ' ')} (choose one with "
                f"{option}); the dataset has: {', '.join(available)}",
            )

        for role in ("image", "state", "action", "gaze", "gaze_right"):
            key = getattr(keys, role)
            if key is not None and key not in self.features:
                raise missing(role, key)
        if keys.stage is not None and keys.stage not in self.features:
            if keys.stage != vocab.STAGE_KEY:
                raise missing("stage", keys.stage)
            keys = replace(keys, stage=None)  # the default, absent: no stage in this dataset
        image = self.features[keys.image]
        if image.get("dtype") not in ("video", "image"):
            raise LeRobotFormatError(
                info_path,
                f"feature {keys.image!r} is {image.get('dtype')!r}, not a camera; cameras: "
                + ", ".join(
                    k for k, f in self.features.items() if f.get("dtype") in ("video", "image")
                ),
            )
        for role in ("gaze", "gaze_right"):
            key = getattr(keys, role)
            if key is not None and list(self.features[key].get("shape", [])) != [2]:
                raise LeRobotFormatError(
                    info_path,
                    f"gaze feature {key!r} has shape {self.features[key].get('shape')}, not [2]",
                )
        return keys

    def _read_tasks(self) -> dict[int, str]:
        if self.version == "v2.1":
            path = self.root / LEGACY_TASKS_PATH
            rows = _read_jsonl(path)
            try:
                return {int(row["task_index"]): str(row["task"]) for row in rows}
            except KeyError as error:
                raise LeRobotFormatError(path, f"a line lacks {error}") from error
        path = self.root / TASKS_PATH
        table = _read_parquet(path)
        # pandas writes the task strings as the frame's index column "task".
        names = table.column_names
        if "task_index" not in names or "task" not in names:
            raise LeRobotFormatError(path, f"needs columns 'task' and 'task_index', has {names}")
        indices = _column_array(table, "task_index", path)
        strings = table.column("task").to_pylist()
        return {int(i): str(s) for i, s in zip(indices, strings, strict=True)}

    def _read_episodes(self) -> list[_Episode]:
        if self.version == "v2.1":
            path = self.root / LEGACY_EPISODES_PATH
            rows = _read_jsonl(path)
        else:
            folder = self.root / "meta" / "episodes"
            files = sorted(folder.glob("chunk-*/file-*.parquet"))
            if not files:
                raise LeRobotFormatError(folder, "holds no chunk-XXX/file-XXX.parquet")
            pq = _require("pyarrow.parquet")
            rows = []
            for path in files:
                try:
                    names = pq.read_schema(path).names
                except Exception as error:
                    raise LeRobotFormatError(path, f"unreadable parquet ({error})") from error
                # The per-episode statistics are not needed to read the frames.
                columns = [n for n in names if not n.startswith("stats/")]
                rows.extend(_read_parquet(path, columns).to_pylist())
            path = folder
        episodes = []
        for row in rows:
            try:
                episodes.append(
                    _Episode(int(row["episode_index"]), int(row["length"]), list(row["tasks"]), row)
                )
            except (KeyError, TypeError, ValueError) as error:
                raise LeRobotFormatError(
                    path, f"an episode entry is malformed ({error!r})"
                ) from error
        episodes.sort(key=lambda e: e.index)
        if not episodes:
            raise LeRobotFormatError(path, "lists no episodes")
        if len({e.index for e in episodes}) != len(episodes):
            raise LeRobotFormatError(path, "lists an episode_index twice")
        return episodes

    @property
    def num_episodes(self) -> int:
        return len(self._episodes)

    @property
    def episode_indices(self) -> list[int]:
        """LeRobot ``episode_index`` of each episode, in reading order."""
        return [e.index for e in self._episodes]

    @property
    def lengths(self) -> list[int]:
        return [e.length for e in self._episodes]

    @property
    def task(self) -> str:
        """The dataset's task: its only task string, or the first one when there are several."""
        return self.tasks[min(self.tasks)] if self.tasks else "lerobot"

    def fovit_meta(self) -> fmt.DatasetMeta:
        """A :class:`~fovit_robot.data.format.DatasetMeta` describing this dataset in fovit's
        terms (what :class:`~fovit_robot.data.EpisodeDataset` reads from an index)."""
        height, width = self.image_size

        def vector(key: str | None, default: int) -> dict[str, Any]:
            dim = int(np.prod(self.features[key]["shape"])) if key is not None else default
            return {"dtype": "float32", "shape": [dim]}

        features = {
            vocab.IMAGE_KEY: {"dtype": "uint8", "shape": [height, width, 3]},
            vocab.STATE_KEY: vector(self.keys.state, 0),
            vocab.ACTION_KEY: vector(self.keys.action, 0),
            vocab.GAZE_KEY: vector(self.keys.gaze, 2),
            vocab.GAZE_RIGHT_KEY: vector(self.keys.gaze_right, 2),
            vocab.STAGE_KEY: {"dtype": "int32", "shape": []},
            vocab.FRAME_INDEX_KEY: {"dtype": "int64", "shape": []},
            vocab.TIMESTAMP_KEY: {"dtype": "float32", "shape": []},
        }
        episodes = [
            {
                "episode_index": position,
                "num_frames": episode.length,
                "task": episode.tasks[0] if episode.tasks else self.task,
                "seed": None,
                "success": True,
                "lerobot_episode_index": episode.index,
            }
            for position, episode in enumerate(self._episodes)
        ]
        return fmt.DatasetMeta(
            task=self.task,
            fps=self.fps,
            image_codec=str(self.features[self.keys.image]["dtype"]),
            features=features,
            episodes=episodes,
            info={"lerobot": self.source_info()},
        )

    def source_info(self) -> dict[str, Any]:
        """Where the data came from (stored with imported datasets)."""
        return {
            "root": str(self.root.resolve()),
            "codebase_version": self.version,
            "keys": self.keys.to_dict(),
            "tasks": [self.tasks[i] for i in sorted(self.tasks)],
        }

    # -- files ---------------------------------------------------------------------------------

    def _data_path(self, episode: _Episode) -> Path:
        template = str(self.info["data_path"])
        if self.version == "v2.1":
            chunk = episode.index // int(self.info.get("chunks_size", DEFAULT_CHUNK_SIZE))
            relative = template.format(episode_chunk=chunk, episode_index=episode.index)
        else:
            try:
                relative = template.format(
                    chunk_index=int(episode.row["data/chunk_index"]),
                    file_index=int(episode.row["data/file_index"]),
                )
            except KeyError as error:
                raise LeRobotFormatError(
                    self.root / "meta" / "episodes",
                    f"episode {episode.index} has no {error} entry",
                ) from error
        return self.root / relative

    def _video_path(self, episode: _Episode, key: str) -> tuple[Path, float]:
        """The mp4 holding ``key`` for ``episode`` and the time its first frame starts at."""
        template = self.info.get("video_path")
        if not template:
            raise LeRobotFormatError(self.root / INFO_PATH, "has video features but no video_path")
        if self.version == "v2.1":
            chunk = episode.index // int(self.info.get("chunks_size", DEFAULT_CHUNK_SIZE))
            relative = str(template).format(
                episode_chunk=chunk, video_key=key, episode_index=episode.index
            )
            return self.root / relative, 0.0
        prefix = f"videos/{key}/"
        relative = str(template).format(
            video_key=key,
            chunk_index=int(episode.row[prefix + "chunk_index"]),
            file_index=int(episode.row[prefix + "file_index"]),
        )
        return self.root / relative, float(episode.row[prefix + "from_timestamp"])

    def _episode_rows(self, episode: _Episode, columns: list[str]) -> tuple[Any, Path]:
        path = self._data_path(episode)
        if self._table_cache is not None and self._table_cache[0] == path:
            table = self._table_cache[1]
        else:
            table = _read_parquet(path)
            missing = [c for c in columns if c not in table.column_names]
            if missing:
                raise LeRobotFormatError(path, f"has no columns {missing}")
            self._table_cache = (path, table)
        pc = _require("pyarrow.compute")
        if "episode_index" in table.column_names:
            rows = table.filter(pc.equal(table.column("episode_index"), episode.index))
        else:
            rows = table
        if rows.num_rows != episode.length:
            raise LeRobotFormatError(
                path,
                f"holds {rows.num_rows} frames of episode {episode.index}; the episode metadata "
                f"says {episode.length}",
            )
        if "frame_index" in rows.column_names:
            order = np.argsort(_column_array(rows, "frame_index", path), kind="stable")
            rows = rows.take(order)
        return rows, path

    def read_episode(self, position: int) -> dict[str, np.ndarray]:
        """The arrays of the ``position``-th episode, under fovit's keys.

        Returns:
            ``observation.images.left_eye`` (T, H, W, 3) uint8 RGB, ``observation.state`` (T, S),
            ``action`` (T, A), ``observation.gaze`` and ``observation.gaze_right`` (T, 2) float32,
            ``stage`` (T,) int32, ``frame_index`` (T,) int64, ``timestamp`` (T,) float32.

        Raises:
            LeRobotFormatError: a data or video file is missing, or its frames do not match the
                episode metadata (the message names the file).
        """
        if not 0 <= position < self.num_episodes:
            raise IndexError(
                f"episode {position} out of range: the dataset has {self.num_episodes}"
            )
        episode = self._episodes[position]
        keys = self.keys
        image_in_rows = self.features[keys.image]["dtype"] == "image"
        wanted = [keys.state, keys.action, "timestamp"]
        wanted += [k for k in (keys.gaze, keys.gaze_right, keys.stage) if k is not None]
        rows, path = self._episode_rows(episode, wanted + ([keys.image] if image_in_rows else []))
        count = episode.length

        def vectors(key: str | None, width: int) -> np.ndarray:
            if key is None:
                return np.zeros((count, width), dtype=np.float32)
            values = _column_array(rows, key, path)
            return np.ascontiguousarray(values.reshape(count, -1), dtype=np.float32)

        timestamps = _column_array(rows, "timestamp", path).astype(np.float64).reshape(count)
        if not np.all(np.isfinite(timestamps)) or np.any(np.diff(timestamps) <= 0):
            raise LeRobotFormatError(path, f"episode {episode.index}: timestamps do not increase")
        if keys.stage is not None:
            stage = _column_array(rows, keys.stage, path).reshape(count)
            if not np.issubdtype(stage.dtype, np.integer):
                raise LeRobotFormatError(path, f"stage column {keys.stage!r} is {stage.dtype}")
            stage = stage.astype(np.int32)
        else:
            stage = np.zeros(count, dtype=np.int32)
        if image_in_rows:
            images = self._decode_image_column(rows, keys.image, path)
        else:
            try:
                video, start = self._video_path(episode, keys.image)
            except KeyError as error:
                raise LeRobotFormatError(
                    self.root / "meta" / "episodes",
                    f"episode {episode.index} has no {error} entry for its video",
                ) from error
            images = _decode_video(
                video, start + timestamps, self.tolerance_s, self.image_size, episode.index
            )
        arrays = {
            vocab.IMAGE_KEY: images,
            vocab.STATE_KEY: vectors(keys.state, 0),
            vocab.ACTION_KEY: vectors(keys.action, 0),
            vocab.GAZE_KEY: vectors(keys.gaze, 2),
            vocab.GAZE_RIGHT_KEY: vectors(keys.gaze_right, 2),
            vocab.STAGE_KEY: stage,
            vocab.FRAME_INDEX_KEY: np.arange(count, dtype=np.int64),
            vocab.TIMESTAMP_KEY: timestamps.astype(np.float32),
        }
        for key in (vocab.STATE_KEY, vocab.ACTION_KEY, vocab.GAZE_KEY, vocab.GAZE_RIGHT_KEY):
            if not np.all(np.isfinite(arrays[key])):
                raise LeRobotFormatError(path, f"episode {episode.index}: {key!r} holds NaN or inf")
        return arrays

    def _decode_image_column(self, rows: Any, key: str, path: Path) -> np.ndarray:
        import cv2

        height, width = self.image_size
        images = np.empty((rows.num_rows, height, width, 3), dtype=np.uint8)
        for i, cell in enumerate(rows.column(key).to_pylist()):
            data = cell.get("bytes") if isinstance(cell, dict) else cell
            if data is None and isinstance(cell, dict) and cell.get("path"):
                data = (self.root / cell["path"]).read_bytes()
            bgr = None if data is None else cv2.imdecode(np.frombuffer(data, np.uint8), 1)
            if bgr is None or bgr.shape != (height, width, 3):
                raise LeRobotFormatError(path, f"{key!r} row {i} is not a {height}x{width} image")
            images[i] = bgr[..., ::-1]
        return images

    def episodes(self) -> Iterator[dict[str, np.ndarray]]:
        """Every episode's arrays, in order (see :meth:`read_episode`)."""
        for position in range(self.num_episodes):
            yield self.read_episode(position)


def _decode_video(
    path: Path,
    times: np.ndarray,
    tolerance_s: float,
    image_size: tuple[int, int],
    episode_index: int,
) -> np.ndarray:
    """Frames of ``path`` at ``times`` (seconds in the file), (T, H, W, 3) uint8 RGB.

    Seeks to the keyframe before the first time and decodes forward; each wanted time must be
    matched by one frame within ``tolerance_s``.
    """
    av = _require("av")
    if not path.is_file():
        raise LeRobotFormatError(path, f"video file of episode {episode_index} is missing")
    height, width = image_size
    images = np.empty((len(times), height, width, 3), dtype=np.uint8)
    found = np.zeros(len(times), dtype=bool)
    first, last = times[0] - tolerance_s, times[-1] + tolerance_s
    try:
        with av.open(str(path)) as container:
            stream = container.streams.video[0]
            if (stream.height, stream.width) != (height, width):
                raise LeRobotFormatError(
                    path,
                    f"video is {stream.height}x{stream.width}, info.json says {height}x{width}",
                )
            if first > 0:
                container.seek(
                    max(int(math.floor(first / stream.time_base)), 0), stream=stream, backward=True
                )
            for frame in container.decode(stream):
                if frame.pts is None:
                    continue
                time = float(frame.pts * stream.time_base)
                if time < first:
                    continue
                if time > last:
                    break
                nearest = int(np.argmin(np.abs(times - time)))
                if abs(times[nearest] - time) <= tolerance_s and not found[nearest]:
                    images[nearest] = frame.to_ndarray(format="rgb24")
                    found[nearest] = True
    except av.error.FFmpegError as error:
        raise LeRobotFormatError(path, f"video does not decode ({error})") from error
    if not found.all():
        missing = np.flatnonzero(~found)
        raise LeRobotFormatError(
            path,
            f"episode {episode_index}: {int(found.sum())} of {len(times)} frames found between "
            f"{times[0]:.4f} s and {times[-1]:.4f} s (frame {missing[0]} at "
            f"{times[missing[0]]:.4f} s is not there within {tolerance_s} s): the video and the "
            "data do not match",
        )
    return images


# -- statistics ------------------------------------------------------------------------------------


def _vector_stats(values: np.ndarray) -> dict[str, np.ndarray]:
    """LeRobot statistics of (N, D) values: min, max, mean, std (population), count, quantiles."""
    values = np.asarray(values, dtype=np.float64)
    stats = {
        "min": values.min(axis=0),
        "max": values.max(axis=0),
        "mean": values.mean(axis=0),
        "std": values.std(axis=0),
        "count": np.array([len(values)]),
    }
    for name, q in QUANTILES.items():
        stats[name] = np.quantile(values, q, axis=0)
    return stats


def _image_histogram(images: np.ndarray) -> np.ndarray:
    """(3, 256) counts of each uint8 value per RGB channel over (T, H, W, 3) images."""
    return np.stack([np.bincount(images[..., c].ravel(), minlength=256) for c in range(3)])


def _image_stats(histogram: np.ndarray, frames: int) -> dict[str, np.ndarray]:
    """Per-channel statistics in [0, 1], shaped (3, 1, 1) like LeRobot's image stats (exact:
    computed from the histogram of every pixel, not a sample)."""
    levels = np.arange(256, dtype=np.float64) / 255.0
    total = histogram.sum(axis=1)
    mean = histogram @ levels / total
    std = np.sqrt(np.maximum(histogram @ levels**2 / total - mean**2, 0.0))
    present = histogram > 0
    cumulative = np.cumsum(histogram, axis=1)
    stats = {
        "min": np.array([levels[np.argmax(row)] for row in present]),
        "max": np.array([levels[255 - np.argmax(row[::-1])] for row in present]),
        "mean": mean,
        "std": std,
    }
    for name, q in QUANTILES.items():
        stats[name] = np.array(
            [levels[np.searchsorted(row, q * n)] for row, n in zip(cumulative, total, strict=True)]
        )
    stats = {k: v.reshape(3, 1, 1) for k, v in stats.items()}
    stats["count"] = np.array([frames])
    return stats


def _tolist(stats: dict[str, dict[str, np.ndarray]]) -> dict[str, dict[str, Any]]:
    return {key: {name: value.tolist() for name, value in s.items()} for key, s in stats.items()}


# -- writing ---------------------------------------------------------------------------------------


def _number(value: float) -> int | float:
    """``value`` as an int when it is integral (LeRobot's fps and file sizes are ints)."""
    return int(value) if float(value).is_integer() else float(value)


def _chunk_file(position: int, chunks_size: int) -> dict[str, int]:
    return {"chunk_index": position // chunks_size, "file_index": position % chunks_size}


def _tasks_table(tasks: list[str]) -> Any:
    """``meta/tasks.parquet``: task strings as the pandas index "task", plus ``task_index``."""
    pa = _require("pyarrow")
    table = pa.table({"task_index": pa.array(range(len(tasks)), pa.int64()), "task": tasks})
    pandas_meta = {
        "index_columns": ["task"],
        "column_indexes": [],
        "columns": [
            {"name": "task_index", "field_name": "task_index", "pandas_type": "int64",
             "numpy_type": "int64", "metadata": None},
            {"name": "task", "field_name": "task", "pandas_type": "unicode",
             "numpy_type": "object", "metadata": None},
        ],
        "creator": {"library": "pyarrow", "version": pa.__version__},
        "pandas_version": "2.0.0",
    }  # fmt: skip
    return table.replace_schema_metadata({b"pandas": json.dumps(pandas_meta).encode()})


class _RotatingParquet:
    """Data rows into ``data/chunk-XXX/file-XXX.parquet``, one row group per episode, starting a
    new file when the next episode would take the current one past ``limit_mb``."""

    def __init__(self, root: Path, schema: Any, limit_mb: float, chunks_size: int) -> None:
        self.root, self.schema, self.limit = root, schema, limit_mb * 1024 * 1024
        self.chunks_size = chunks_size
        self.position = -1
        self.writer: Any = None
        self.path: Path | None = None
        self.rows = 0

    def write(self, table: Any) -> dict[str, int]:
        pq = _require("pyarrow.parquet")
        if self.writer is not None:
            size = self.path.stat().st_size
            if size + size / self.rows * table.num_rows >= self.limit:
                self.close()
        if self.writer is None:
            self.position += 1
            where = _chunk_file(self.position, self.chunks_size)
            self.path = self.root / DATA_PATH.format(**where)
            self.path.parent.mkdir(parents=True, exist_ok=True)
            self.writer = pq.ParquetWriter(self.path, self.schema, compression="snappy")
            self.rows = 0
        self.writer.write_table(table)
        self.rows += table.num_rows
        return _chunk_file(self.position, self.chunks_size)

    def close(self) -> None:
        if self.writer is not None:
            self.writer.close()
            self.writer = None


class _RotatingVideo:
    """Frames of consecutive episodes concatenated into ``videos/<key>/chunk-XXX/file-XXX.mp4``,
    one constant-rate stream per file; a new file starts when the current one reaches
    ``limit_mb``."""

    def __init__(
        self, root: Path, key: str, codec: VideoCodec, fps: float, limit_mb: float, chunks_size: int
    ) -> None:
        self.root, self.key, self.codec = root, key, codec
        self.rate = Fraction(fps).limit_denominator(1_000_000)
        self.limit = limit_mb * 1024 * 1024
        self.chunks_size = chunks_size
        self.position = -1
        self.container: Any = None
        self.stream: Any = None
        self.path: Path | None = None
        self.frames = 0  # frames already in the current file
        self.first_path: Path | None = None

    def write(self, images: np.ndarray) -> dict[str, Any]:
        av = _require("av")
        # FFmpeg creates the file at the first muxed packet (encoders buffer a few frames).
        if (
            self.container is not None
            and self.path.exists()
            and self.path.stat().st_size >= self.limit
        ):
            self.close()
        if self.container is None:
            self.position += 1
            self.path = self.root / VIDEO_PATH.format(
                video_key=self.key, **_chunk_file(self.position, self.chunks_size)
            )
            self.path.parent.mkdir(parents=True, exist_ok=True)
            self.first_path = self.first_path or self.path
            self.container = av.open(str(self.path), "w", format="mp4")
            stream = self.container.add_stream(
                self.codec.encoder, rate=self.rate, options=dict(self.codec.options)
            )
            stream.height, stream.width = images.shape[1:3]
            stream.pix_fmt = self.codec.pix_fmt
            stream.time_base = 1 / self.rate
            self.stream = stream
            self.frames = 0
        start = self.frames
        for image in images:
            frame = av.VideoFrame.from_ndarray(np.ascontiguousarray(image), format="rgb24")
            frame.pts = self.frames
            self.container.mux(self.stream.encode(frame))
            self.frames += 1
        return {
            **_chunk_file(self.position, self.chunks_size),
            "from_timestamp": float(start / self.rate),
            "to_timestamp": float(self.frames / self.rate),
        }

    def close(self) -> None:
        if self.container is not None:
            self.container.mux(self.stream.encode(None))
            self.container.close()
            self.container = None


def _probe_video(path: Path) -> dict[str, Any]:
    """The ``info`` block of a video feature, read back from the written file."""
    av = _require("av")
    with av.open(str(path)) as container:
        stream = container.streams.video[0]
        return {
            "video.height": stream.height,
            "video.width": stream.width,
            "video.codec": stream.codec_context.codec.canonical_name,
            "video.pix_fmt": stream.pix_fmt,
            "video.is_depth_map": False,
            "video.fps": _number(float(stream.average_rate)),
            "video.channels": 3,
            "has_audio": False,
        }


def _names(dim: int) -> list[str] | None:
    return list(ACTUATOR_NAMES) if dim == len(ACTUATOR_NAMES) else None


def export_lerobot(
    src: str | os.PathLike,
    out: str | os.PathLike,
    *,
    codec: str = "av1",
    robot_type: str | None = None,
    chunks_size: int = DEFAULT_CHUNK_SIZE,
    data_files_size_in_mb: float = DEFAULT_DATA_FILE_SIZE_IN_MB,
    video_files_size_in_mb: float = DEFAULT_VIDEO_FILE_SIZE_IN_MB,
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
    from fovit.training import ProgressBar
    from fovit.utils import atomic_directory, atomic_write_bytes, atomic_write_text

    pa = _require("pyarrow")
    pq = _require("pyarrow.parquet")
    _require("av")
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
    _quiet_encoders()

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
        **{k: {"dtype": t, "shape": [1], "names": None} for k, t in INDEX_FEATURES.items()},
    }
    vector_keys = (vocab.STATE_KEY, vocab.ACTION_KEY, vocab.GAZE_KEY, vocab.GAZE_RIGHT_KEY)
    scalar_keys = (vocab.STAGE_KEY, *INDEX_FEATURES)
    schema = pa.schema(
        [pa.field(k, pa.list_(pa.float32(), features[k]["shape"][0])) for k in vector_keys]
        + [pa.field(k, pa.from_numpy_dtype(np.dtype(features[k]["dtype"]))) for k in scalar_keys]
    )
    columns: dict[str, list[np.ndarray]] = {k: [] for k in (*vector_keys, *scalar_keys)}
    histogram = np.zeros((3, 256), dtype=np.int64)
    episode_rows: list[dict[str, Any]] = []
    total = 0
    bar = ProgressBar(
        meta.num_episodes,
        desc="exporting to LeRobot",
        unit="ep",
        item_unit="frames",
        enabled=None if progress else False,
    )
    with atomic_directory(out) as staging, bar:
        data = _RotatingParquet(staging, schema, data_files_size_in_mb, chunks_size)
        video = _RotatingVideo(
            staging, vocab.IMAGE_KEY, video_codec, meta.fps, video_files_size_in_mb, chunks_size
        )
        try:
            for index in range(meta.num_episodes):
                frames = fmt.load_episode(src, index, meta=meta)
                count = len(frames[vocab.STATE_KEY])
                expected = frames[vocab.FRAME_INDEX_KEY] / meta.fps
                drift = float(np.max(np.abs(frames[vocab.TIMESTAMP_KEY] - expected)))
                if drift > DEFAULT_TOLERANCE_S:
                    raise ValueError(
                        f"{Path(src) / meta.episodes[index]['file']}: timestamps differ from "
                        f"frame_index / fps by up to {drift:.2e} s; LeRobot locates video frames "
                        f"by timestamp and allows {DEFAULT_TOLERANCE_S} s"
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
                episode_histogram = _image_histogram(frames[vocab.IMAGE_KEY])
                histogram += episode_histogram
                stats = {k: _vector_stats(v.reshape(count, -1)) for k, v in row.items()}
                stats[vocab.IMAGE_KEY] = _image_stats(episode_histogram, count)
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

        features[vocab.IMAGE_KEY]["info"] = _probe_video(video.first_path)
        episodes_path = staging / EPISODES_PATH.format(chunk_index=0, file_index=0)
        episodes_path.parent.mkdir(parents=True, exist_ok=True)
        pq.write_table(pa.Table.from_pylist(episode_rows), episodes_path, compression="snappy")
        pq.write_table(_tasks_table([meta.task]), staging / TASKS_PATH)
        dataset_stats = {
            k: _vector_stats(np.concatenate(v).reshape(total, -1)) for k, v in columns.items()
        }
        dataset_stats[vocab.IMAGE_KEY] = _image_stats(histogram, total)
        atomic_write_text(
            json.dumps(_tolist(dataset_stats), indent=2, allow_nan=False), staging / STATS_PATH
        )
        info = {
            "codebase_version": CODEBASE_VERSION,
            "robot_type": robot_type,
            "total_episodes": meta.num_episodes,
            "total_frames": total,
            "total_tasks": 1,
            "chunks_size": chunks_size,
            "data_files_size_in_mb": _number(data_files_size_in_mb),
            "video_files_size_in_mb": _number(video_files_size_in_mb),
            "fps": _number(meta.fps),
            "splits": {"train": f"0:{meta.num_episodes}"},
            "data_path": DATA_PATH,
            "video_path": VIDEO_PATH,
            "features": features,
        }
        atomic_write_text(json.dumps(info, indent=4), staging / INFO_PATH)
        readme = (
            f"# {meta.task}\n\nLeRobotDataset {CODEBASE_VERSION} exported by fovit "
            f"(`python -m fovit_robot.data.lerobot export`): {meta.num_episodes} episodes, "
            f"{total} frames at {_number(meta.fps)} fps, video codec {codec!r}.\n"
        )
        atomic_write_bytes(readme.encode(), staging / "README.md")
    return Path(out)


def import_lerobot(
    src: str | os.PathLike,
    out: str | os.PathLike,
    *,
    keys: KeyMap | None = None,
    task: str | None = None,
    image_codec: str = "png",
    image_size: tuple[int, int] | None = None,
    tolerance_s: float = DEFAULT_TOLERANCE_S,
    progress: bool = True,
) -> Path:
    """Convert the LeRobot dataset ``src`` (v3.0 or v2.1) into a fovit dataset in ``out``.

    Args:
        src: LeRobot root.
        out: fovit dataset folder to create (must not exist, or be an empty folder).
        keys: which LeRobot features become the image, state, action, gazes and stage.
        task: fovit task name; default the dataset's task string (its first one when several).
        image_codec: "png" (lossless), "jpeg" or "raw", as in :class:`DatasetWriter`.
        image_size: (H, W) to resize frames to (area filter when shrinking); None keeps them.
        tolerance_s: see :class:`LeRobotReader`.
        progress: show a progress bar.

    Returns:
        ``out`` as a Path. Each episode's index entry records its LeRobot ``episode_index`` and
        tasks; ``meta.json``'s info records the source and the key mapping.

    Raises:
        FileExistsError: ``out`` exists and is not empty.
        LeRobotFormatError: see :class:`LeRobotReader` and :meth:`LeRobotReader.read_episode`.
    """
    from fovit.training import ProgressBar
    from fovit.utils import atomic_directory
    from fovit_robot.data.dataset import _resize
    from fovit_robot.data.recorder import DatasetWriter

    reader = LeRobotReader(src, keys, tolerance_s=tolerance_s)
    if image_size is not None:
        if len(image_size) != 2 or not all(int(s) > 0 for s in image_size):
            raise ValueError(f"image_size must be (H, W) positive ints, got {image_size!r}")
        image_size = (int(image_size[0]), int(image_size[1]))
    bar = ProgressBar(
        reader.num_episodes,
        desc="importing from LeRobot",
        unit="ep",
        item_unit="frames",
        enabled=None if progress else False,
    )
    with atomic_directory(out) as staging, bar:
        writer = DatasetWriter(
            staging,
            task=task or reader.task,
            fps=reader.fps,
            image_codec=image_codec,
            info={"lerobot": reader.source_info()},
        )
        with writer:
            for position, arrays in enumerate(reader.episodes()):
                episode = reader._episodes[position]
                for key in (vocab.GAZE_KEY, vocab.GAZE_RIGHT_KEY):
                    peak = float(np.abs(arrays[key]).max())
                    if peak > 1.0 + 1e-3:
                        warnings.warn(
                            f"{src}: episode {episode.index}: gaze {key!r} reaches {peak:.3g}; "
                            "fovit expects [-1, 1] image coordinates",
                            stacklevel=2,
                        )
                writer.start_episode(
                    None, lerobot_episode_index=episode.index, lerobot_tasks=episode.tasks
                )
                for t in range(len(arrays[vocab.STATE_KEY])):
                    image = arrays[vocab.IMAGE_KEY][t]
                    writer.add_frame(
                        image=image if image_size is None else _resize(image, image_size),
                        state=arrays[vocab.STATE_KEY][t],
                        action=arrays[vocab.ACTION_KEY][t],
                        gaze=arrays[vocab.GAZE_KEY][t],
                        gaze_right=arrays[vocab.GAZE_RIGHT_KEY][t],
                        stage=int(arrays[vocab.STAGE_KEY][t]),
                        timestamp=float(arrays[vocab.TIMESTAMP_KEY][t]),
                    )
                writer.end_episode(success=True)
                bar.update(items=len(arrays[vocab.STATE_KEY]))
    return Path(out)


# -- command line ----------------------------------------------------------------------------------


def _describe(root: str | os.PathLike) -> str:
    """A short listing of a LeRobot dataset's features (for ``keys``)."""
    info = _read_json(Path(root) / INFO_PATH)
    lines = [
        f"{root}: LeRobot {info.get('codebase_version')}, {info.get('total_episodes')} episodes, "
        f"{info.get('total_frames')} frames at {info.get('fps')} fps"
    ]
    for key, feature in info.get("features", {}).items():
        lines.append(f"  {key}: {feature.get('dtype')} {feature.get('shape')}")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m fovit_robot.data.lerobot",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    commands = parser.add_subparsers(dest="command", required=True)
    export = commands.add_parser("export", help="fovit dataset -> LeRobotDataset v3.0")
    export.add_argument("src", help="fovit dataset folder")
    export.add_argument("out", help="LeRobot root to create")
    export.add_argument(
        "--codec",
        default="av1",
        choices=sorted(VIDEO_CODECS),
        help="video codec: av1 (LeRobot's default settings), h264, lossless (default av1)",
    )
    export.add_argument("--robot-type", default=None)
    export.add_argument("--chunks-size", type=int, default=DEFAULT_CHUNK_SIZE)
    export.add_argument("--data-files-size-mb", type=float, default=DEFAULT_DATA_FILE_SIZE_IN_MB)
    export.add_argument("--video-files-size-mb", type=float, default=DEFAULT_VIDEO_FILE_SIZE_IN_MB)
    export.add_argument("--no-progress", action="store_true")

    importer = commands.add_parser("import", help="LeRobotDataset v3.0 / v2.1 -> fovit dataset")
    importer.add_argument("src", help="LeRobot root (holding meta/info.json)")
    importer.add_argument("out", help="fovit dataset folder to create")
    add_key_arguments(importer)
    importer.add_argument("--task", default=None, help="fovit task name (default: the dataset's)")
    importer.add_argument("--image-codec", default="png", choices=fmt.IMAGE_CODECS)
    importer.add_argument("--image-size", type=int, nargs=2, default=None, metavar=("H", "W"))
    importer.add_argument("--tolerance-s", type=float, default=DEFAULT_TOLERANCE_S)
    importer.add_argument("--no-progress", action="store_true")

    describe = commands.add_parser("keys", help="list the features of a LeRobot dataset")
    describe.add_argument("src", help="LeRobot root")
    args = parser.parse_args(argv)
    try:
        if args.command == "export":
            path = export_lerobot(
                args.src, args.out, codec=args.codec, robot_type=args.robot_type,
                chunks_size=args.chunks_size, data_files_size_in_mb=args.data_files_size_mb,
                video_files_size_in_mb=args.video_files_size_mb, progress=not args.no_progress,
            )  # fmt: skip
            print(f"wrote LeRobotDataset {CODEBASE_VERSION} to {path}")
        elif args.command == "import":
            path = import_lerobot(
                args.src, args.out, keys=keys_from_args(args), task=args.task,
                image_codec=args.image_codec, image_size=args.image_size,
                tolerance_s=args.tolerance_s, progress=not args.no_progress,
            )  # fmt: skip
            print(f"wrote fovit dataset to {path}")
        else:
            print(_describe(args.src))
    except (LeRobotFormatError, FileExistsError, ValueError) as error:
        print(f"error: {error}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())

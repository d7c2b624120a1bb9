"""Reading a LeRobot v3.0 or v2.1 root into fovit's per-episode arrays: :class:`LeRobotReader`."""

from __future__ import annotations

import os
from collections.abc import Iterator
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from fovit.files import UntrustedFileError, image_header_size, inside_root, open_regular
from fovit_robot import vocab
from fovit_robot.data import format as fmt
from fovit_robot.data.lerobot.keys import KeyMap
from fovit_robot.data.lerobot.layout import (
    DEFAULT_CHUNK_SIZE,
    DEFAULT_TOLERANCE_S,
    INFO_PATH,
    LEGACY_EPISODES_PATH,
    LEGACY_TASKS_PATH,
    READABLE_VERSIONS,
    TASKS_PATH,
    LeRobotFormatError,
    check_template,
    require,
)
from fovit_robot.data.lerobot.tables import (
    column_array,
    read_json,
    read_jsonl,
    read_parquet,
)
from fovit_robot.data.lerobot.video import (
    decode_video,
)

__all__ = ["LeRobotReader"]

MAX_IMAGE_FILE_BYTES = 256 * 2**20  # an image file of an "image" feature, encoded


def _number(value: Any, name: str, path: Path) -> float:
    """A finite number from the dataset's metadata (a LeRobotFormatError naming it otherwise)."""
    try:
        return fmt.finite_float(value, name)
    except (TypeError, ValueError) as error:
        raise LeRobotFormatError(path, str(error)) from None


def _shape(feature: Any, key: str, info_path: Path, high: int) -> list[int]:
    """A feature's shape: a list of ints in [1, ``high``] (a LeRobotFormatError otherwise)."""
    shape = feature.get("shape") if isinstance(feature, dict) else None
    if (
        not isinstance(shape, list)
        or len(shape) > 4
        or not all(isinstance(s, int) and not isinstance(s, bool) and 1 <= s <= high for s in shape)
    ):
        raise LeRobotFormatError(
            info_path, f"feature {key!r} has shape {shape!r}; expected ints in [1, {high}]"
        )
    return shape


def _image_hw(feature: dict[str, Any], key: str, info_path: Path) -> tuple[int, int]:
    shape = _shape(feature, key, info_path, fmt.MAX_IMAGE_SIDE)
    names = feature.get("names")
    names = list(names) if isinstance(names, list) else []
    if len(shape) != 3:
        raise LeRobotFormatError(info_path, f"feature {key!r} has shape {shape}, not 3-D")
    if names[:1] in (["channel"], ["channels"]) or (shape[0] == 3 and shape[2] != 3):
        shape = shape[1:] + shape[:1]  # (C, H, W) -> (H, W, C)
    if shape[2] != 3:
        raise LeRobotFormatError(info_path, f"feature {key!r} is {shape}, not an RGB image")
    return int(shape[0]), int(shape[1])


def _task_column(table: Any, path: Any) -> str:
    """The column of ``meta/tasks.parquet`` holding the task strings.

    LeRobot writes the table with pandas, the strings being the frame's index: a column named
    ``task`` when the index is named (LeRobot 0.5+), ``__index_level_0__`` when it is not (0.4.x),
    listed in the pandas metadata's ``index_columns`` either way. A plain ``task`` column works too.
    """
    names = table.column_names
    if "task" in names:
        return "task"
    pandas_meta = table.schema.pandas_metadata or {}
    index_columns = [c for c in pandas_meta.get("index_columns", []) if isinstance(c, str)]
    text = [c for c in index_columns if c in names and _is_text(table.schema.field(c).type)]
    if len(text) == 1:
        return text[0]
    raise LeRobotFormatError(
        path,
        f"has no task strings: expected a 'task' column or a pandas index of strings, has "
        f"columns {names} (pandas index columns {index_columns})",
    )


def _is_text(arrow_type: Any) -> bool:
    types = require("pyarrow").types
    is_view = getattr(types, "is_string_view", lambda _: False)
    return types.is_string(arrow_type) or types.is_large_string(arrow_type) or is_view(arrow_type)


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
        root: the dataset's root folder.
        info: ``meta/info.json``.
        version: "v3.0" or "v2.1".
        fps: frames per second.
        features: LeRobot's feature table.
        keys: the :class:`~fovit_robot.data.lerobot.KeyMap` in use.
        image_size: (H, W) of the camera.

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
        self.info = read_json(info_path)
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
        self.fps = _number(self.info["fps"], "fps", info_path)
        if not 0 < self.fps <= fmt.MAX_FPS:
            raise LeRobotFormatError(
                info_path, f"fps is {self.info['fps']!r}; expected a rate in (0, {fmt.MAX_FPS:g}]"
            )
        features = self.info["features"]
        if not isinstance(features, dict) or not all(
            isinstance(feature, dict) for feature in features.values()
        ):
            raise LeRobotFormatError(info_path, "features must be an object of feature objects")
        self.features: dict[str, dict[str, Any]] = features
        for name in ("data_path", "video_path"):
            if name in self.info or name == "data_path":
                check_template(self.info[name], name, self.version, info_path)
        chunks = self.info.get("chunks_size", DEFAULT_CHUNK_SIZE)
        if isinstance(chunks, bool) or not isinstance(chunks, int) or not 1 <= chunks <= 10**9:
            raise LeRobotFormatError(info_path, f"chunks_size {chunks!r} is not an int >= 1")
        self.tolerance_s = float(tolerance_s)
        self.keys = self._check_keys(keys or KeyMap(), info_path)
        self.image_size = _image_hw(self.features[self.keys.image], self.keys.image, info_path)
        self.tasks = self._read_tasks()
        self._episodes = self._read_episodes()
        total = self.info.get("total_frames")
        lengths = sum(e.length for e in self._episodes)
        if total is not None and (isinstance(total, bool) or not isinstance(total, int)):
            raise LeRobotFormatError(info_path, f"total_frames {total!r} is not an int")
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
        for role in ("state", "action"):
            key = getattr(keys, role)
            if key is not None:
                shape = _shape(self.features[key], key, info_path, fmt.MAX_VECTOR_DIM)
                if int(np.prod(shape)) > fmt.MAX_VECTOR_DIM:
                    raise LeRobotFormatError(
                        info_path,
                        f"feature {key!r} has {int(np.prod(shape))} values per frame; at most "
                        f"{fmt.MAX_VECTOR_DIM} are read",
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
            rows = read_jsonl(path)
            try:
                return {int(row["task_index"]): str(row["task"]) for row in rows}
            except KeyError as error:
                raise LeRobotFormatError(path, f"a line lacks {error}") from error
        path = self.root / TASKS_PATH
        table = read_parquet(path)
        names = table.column_names
        if "task_index" not in names:
            raise LeRobotFormatError(path, f"needs a 'task_index' column, has {names}")
        column = _task_column(table, path)
        indices = column_array(table, "task_index", path)
        strings = table.column(column).to_pylist()
        if any(not isinstance(task, str) for task in strings):
            raise LeRobotFormatError(path, f"column {column!r} holds non-text tasks")
        return {int(i): task for i, task in zip(indices, strings, strict=True)}

    def _read_episodes(self) -> list[_Episode]:
        if self.version == "v2.1":
            path = self.root / LEGACY_EPISODES_PATH
            rows = read_jsonl(path)
        else:
            folder = self.root / "meta" / "episodes"
            files = sorted(folder.glob("chunk-*/file-*.parquet"))
            if not files:
                raise LeRobotFormatError(folder, "holds no chunk-XXX/file-XXX.parquet")
            pq = require("pyarrow.parquet")
            rows = []
            for path in files:
                try:
                    names = pq.read_schema(path).names
                except Exception as error:
                    raise LeRobotFormatError(path, f"unreadable parquet ({error})") from error
                # The per-episode statistics are not needed to read the frames.
                columns = [n for n in names if not n.startswith("stats/")]
                rows.extend(read_parquet(path, columns).to_pylist())
            path = folder
        episodes = []
        for row in rows:
            try:
                episodes.append(
                    _Episode(int(row["episode_index"]), int(row["length"]), list(row["tasks"]), row)
                )
            except (KeyError, TypeError, ValueError, OverflowError) as error:
                raise LeRobotFormatError(
                    path, f"an episode entry is malformed ({error!r})"
                ) from error
            if episodes[-1].length < 1 or episodes[-1].index < 0:
                raise LeRobotFormatError(
                    path, f"episode {episodes[-1].index} has length {episodes[-1].length}"
                )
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
        return self._inside(relative, f"episode {episode.index}'s data file")

    def _inside(self, relative: str, what: str) -> Path:
        """A path built from the dataset's metadata, refused unless inside the root."""
        try:
            return inside_root(self.root, relative, what)
        except UntrustedFileError as error:
            raise LeRobotFormatError(self.root / INFO_PATH, str(error)) from None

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
            return self._inside(relative, f"episode {episode.index}'s video"), 0.0
        prefix = f"videos/{key}/"
        relative = str(template).format(
            video_key=key,
            chunk_index=int(episode.row[prefix + "chunk_index"]),
            file_index=int(episode.row[prefix + "file_index"]),
        )
        name = prefix + "from_timestamp"
        start = _number(episode.row[name], name, self.root / "meta" / "episodes")
        return self._inside(relative, f"episode {episode.index}'s video"), start

    def _episode_rows(self, episode: _Episode, columns: list[str]) -> tuple[Any, Path]:
        path = self._data_path(episode)
        if self._table_cache is not None and self._table_cache[0] == path:
            table = self._table_cache[1]
        else:
            table = read_parquet(path)
            missing = [c for c in columns if c not in table.column_names]
            if missing:
                raise LeRobotFormatError(path, f"has no columns {missing}")
            self._table_cache = (path, table)
        pc = require("pyarrow.compute")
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
            order = np.argsort(column_array(rows, "frame_index", path), kind="stable")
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
            values = column_array(rows, key, path)
            return np.ascontiguousarray(values.reshape(count, -1), dtype=np.float32)

        timestamps = column_array(rows, "timestamp", path).astype(np.float64).reshape(count)
        if not np.all(np.isfinite(timestamps)) or np.any(np.diff(timestamps) <= 0):
            raise LeRobotFormatError(path, f"episode {episode.index}: timestamps do not increase")
        if keys.stage is not None:
            stage = column_array(rows, keys.stage, path).reshape(count)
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
            images = decode_video(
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
                image_path = self._inside(cell["path"], f"{key!r} row {i}'s image path")
                try:
                    with open_regular(image_path, "an image file") as stream:
                        data = stream.read(MAX_IMAGE_FILE_BYTES)
                except (FileNotFoundError, UntrustedFileError) as error:
                    raise LeRobotFormatError(image_path, str(error)) from None
            if not isinstance(data, (bytes, bytearray)):
                raise LeRobotFormatError(path, f"{key!r} row {i} holds no image bytes")
            declared = image_header_size(data)
            if declared is not None and declared != (height, width):
                raise LeRobotFormatError(
                    path,
                    f"{key!r} row {i} declares a {declared[0]}x{declared[1]} image, info.json "
                    f"says {height}x{width} (not decoded)",
                )
            bgr = cv2.imdecode(np.frombuffer(data, np.uint8), 1)
            if bgr is None or bgr.shape != (height, width, 3):
                raise LeRobotFormatError(path, f"{key!r} row {i} is not a {height}x{width} image")
            images[i] = bgr[..., ::-1]
        return images

    def episodes(self) -> Iterator[dict[str, np.ndarray]]:
        """Every episode's arrays, in order (see :meth:`read_episode`)."""
        for position in range(self.num_episodes):
            yield self.read_episode(position)

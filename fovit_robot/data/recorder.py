"""DatasetWriter: record episodes into the on-disk format, crash-safely and resumably.

Example (what ``python -m fovit_robot.record`` does per episode)::

    from fovit_robot.data import DatasetWriter

    with DatasetWriter("data/cube", task="cube_transfer", fps=25 / 3, resume=True) as writer:
        seed = first_seed + len(writer.attempted_seeds)          # continue where a crash stopped
        while writer.num_episodes < wanted:
            writer.start_episode(seed)
            for step in episode:                                 # your rollout loop
                writer.add_frame(image=rgb, state=qpos, action=target, gaze=gaze_left,
                                 gaze_right=gaze_right, stage=reward)
            writer.end_episode(success=reached_max_stage)        # kept only if successful
            seed += 1

Guarantees:

- Nothing is written until :meth:`DatasetWriter.end_episode`; the episode file is then written to a
  temporary name and renamed into place, and only after that ``meta.json`` (the index) is replaced
  atomically. A crash at any moment leaves every earlier episode readable and no partial file under
  a final name. An exception inside ``with DatasetWriter(...)`` discards the open episode.
- ``resume=True`` reopens a dataset: :attr:`DatasetWriter.num_episodes`, :attr:`DatasetWriter.seeds`
  (kept episodes) and :attr:`DatasetWriter.attempted_seeds` (kept and discarded) say where to go on;
  leftover temporary files are removed, and an episode file that was renamed into place just before
  a crash (so missing from the index) is verified and adopted.
- One writer per dataset at a time.
"""

from __future__ import annotations

import json
import os
import warnings
from pathlib import Path
from typing import Any

import numpy as np

from fovit_robot.data import format as fmt
from fovit_robot.data.format import (
    ACTION_KEY,
    EPISODES_DIR,
    FRAME_INDEX_KEY,
    GAZE_KEY,
    GAZE_RIGHT_KEY,
    IMAGE_KEY,
    STAGE_KEY,
    STATE_KEY,
    STATS_KEYS,
    TIMESTAMP_KEY,
    CorruptEpisodeError,
    DatasetMeta,
    RunningStats,
)
from fovit_robot.sim.workcell import WORKCELL_VERSION

__all__ = ["DatasetWriter"]


def _vector(value: Any, name: str, expected: tuple[int, ...] | None) -> np.ndarray:
    array = np.asarray(value, dtype=np.float32)
    if array.ndim != 1:
        raise ValueError(f"{name} must be a 1-D vector, got shape {array.shape}")
    if expected is not None and array.shape != expected:
        raise ValueError(f"{name} must have shape {expected} like the dataset, got {array.shape}")
    if not np.all(np.isfinite(array)):
        raise ValueError(f"{name} must be finite, got {value!r}")
    return array


class DatasetWriter:
    """Writes episodes of a task into ``out_dir``.

    Args:
        out_dir: dataset directory (created if needed).
        task: task name stored with every episode.
        fps: recording rate, frames per second (timestamps default to frame_index / fps).
        resume: reopen an existing dataset and append to it; without it an existing dataset is an
            error (never silently overwritten).
        keep_failed: also keep episodes ended with ``success=False`` (they are flagged in the
            index).
        image_codec: "png" (lossless, default), "jpeg" (smaller, lossy) or "raw" (no compression).
        jpeg_quality: 1..100 for "jpeg".
        info: extra JSON-serialisable dataset information stored in ``meta.json`` (e.g. options).
        workcell_version: the simulator workcell the images are rendered with (default: the
            current ``fovit_robot.sim.workcell.WORKCELL_VERSION``), stored in ``meta.json``'s
            ``info`` and in every episode's index entry under ``"workcell_version"``; None for data
            not rendered by the simulator (nothing is stored).

    Raises:
        FileExistsError: ``out_dir`` holds a dataset and ``resume`` is False.
        ValueError: on resume, when ``task``, ``fps``, ``image_codec`` or ``workcell_version``
            differ from the dataset's (a dataset without a stored version has version 1).
    """

    def __init__(
        self,
        out_dir: str | os.PathLike,
        *,
        task: str,
        fps: float,
        resume: bool = False,
        keep_failed: bool = False,
        image_codec: str = "png",
        jpeg_quality: int = 95,
        info: dict[str, Any] | None = None,
        workcell_version: int | None = WORKCELL_VERSION,
    ) -> None:
        if not isinstance(task, str) or not task:
            raise ValueError(f"task must be a non-empty string, got {task!r}")
        fps = fmt.finite_float(fps, "fps")
        if fps <= 0:
            raise ValueError(f"fps must be > 0, got {fps!r}")
        if image_codec not in fmt.IMAGE_CODECS:
            raise ValueError(f"image_codec must be one of {fmt.IMAGE_CODECS}, got {image_codec!r}")
        if not 1 <= int(jpeg_quality) <= 100:
            raise ValueError(f"jpeg_quality must be in 1..100, got {jpeg_quality!r}")
        if workcell_version is not None:  # the reader's check: an int >= 1
            fmt.workcell_version({fmt.WORKCELL_VERSION_KEY: workcell_version})
        self.workcell_version = workcell_version
        self.root = Path(out_dir)
        self.keep_failed = keep_failed
        self.jpeg_quality = int(jpeg_quality)
        self._episode: dict[str, list] | None = None
        self._episode_seed: int | None = None
        self._episode_extra: dict[str, Any] = {}

        exists = (self.root / fmt.META_FILE).is_file()
        if exists and not resume:
            raise FileExistsError(
                f"{self.root} already holds a dataset ({fmt.read_meta(self.root).num_episodes} "
                "episodes); pass resume=True to append to it, or choose another directory"
            )
        if exists:
            self.meta = fmt.read_meta(self.root)
            for name, ours, theirs in (
                ("task", task, self.meta.task),
                ("fps", fps, self.meta.fps),
                ("image_codec", image_codec, self.meta.image_codec),
            ):
                if ours != theirs:
                    raise ValueError(
                        f"cannot resume {self.root}: it was recorded with {name}={theirs!r}, "
                        f"not {ours!r}"
                    )
            recorded = fmt.workcell_version(self.meta)
            if workcell_version is not None and recorded != workcell_version:
                raise ValueError(
                    f"cannot resume {self.root}: its images were rendered with workcell version "
                    f"{recorded}, this simulator renders version {workcell_version}; record into "
                    "a new directory"
                )
            if info:
                self.meta.info.update(info)
            self._recover()
        else:
            (self.root / EPISODES_DIR).mkdir(parents=True, exist_ok=True)
            info = dict(info or {})
            if workcell_version is not None:
                info[fmt.WORKCELL_VERSION_KEY] = workcell_version
            self.meta = DatasetMeta(task=task, fps=fps, image_codec=image_codec, info=info)
            fmt.write_meta(self.root, self.meta)

    # -- what is there -----------------------------------------------------------------------------

    @property
    def num_episodes(self) -> int:
        """Episodes committed to the dataset."""
        return self.meta.num_episodes

    @property
    def num_frames(self) -> int:
        """Frames in the committed episodes."""
        return self.meta.num_frames

    @property
    def seeds(self) -> list[int | None]:
        """Seeds of the committed episodes, in order."""
        return self.meta.seeds

    @property
    def attempted_seeds(self) -> list[int | None]:
        """Seeds of every ended episode, committed or discarded (sorted; to resume a seed loop)."""
        seeds = self.meta.seeds + [d["seed"] for d in self.meta.discarded]
        return sorted(seeds, key=lambda s: (s is None, s))

    @property
    def stats(self) -> dict[str, RunningStats]:
        """Running statistics of state, action and gaze over the committed episodes."""
        return self.meta.stats

    @property
    def in_episode(self) -> bool:
        """Whether an episode was started and not ended yet."""
        return self._episode is not None

    # -- recording ---------------------------------------------------------------------------------

    def start_episode(self, seed: int | None = None, **extra: Any) -> None:
        """Begin an episode.

        Args:
            seed: the environment seed of this episode (recorded; must not repeat a committed one).
            **extra: JSON-serialisable fields stored in the episode's index entry (e.g.
            distractors).
        """
        if self._episode is not None:
            raise RuntimeError(
                "an episode is already open; end_episode() or discard_episode() first"
            )
        if seed is not None:
            if isinstance(seed, bool) or not isinstance(seed, int | np.integer):
                raise TypeError(f"seed must be an int or None, got {type(seed).__name__}")
            seed = int(seed)
            if seed in self.meta.seeds:
                raise ValueError(
                    f"seed {seed} is already recorded in {self.root} "
                    f"(episode {self.meta.seeds.index(seed)}); see writer.seeds when resuming"
                )
        json.dumps(extra)  # fail now, not after the episode was recorded
        self._episode = {key: [] for key in (IMAGE_KEY, *STATS_KEYS, STAGE_KEY, TIMESTAMP_KEY)}
        self._episode_seed = seed
        self._episode_extra = extra

    def add_frame(
        self,
        *,
        image: np.ndarray,
        state: np.ndarray,
        action: np.ndarray,
        gaze: np.ndarray,
        gaze_right: np.ndarray,
        stage: int = 0,
        timestamp: float | None = None,
    ) -> None:
        """Append one frame to the open episode.

        Args:
            image: (H, W, 3) uint8 RGB, the left-eye image (same size for the whole dataset).
            state: (S,) joint state (S = 21 for AV-ALOHA).
            action: (A,) joint targets.
            gaze: (2,) left-eye gaze in [-1, 1], (-1, -1) = top-left corner.
            gaze_right: (2,) right-eye gaze, same convention.
            stage: the task stage (the env's reward) at this frame.
            timestamp: seconds since the episode start; default frame_index / fps.
        """
        if self._episode is None:
            raise RuntimeError("add_frame() before start_episode()")
        features = self.meta.features
        image = np.asarray(image)
        if image.dtype != np.uint8 or image.ndim != 3 or image.shape[2] != 3:
            raise ValueError(f"image must be (H, W, 3) uint8 RGB, got {image.dtype} {image.shape}")
        frames = self._episode
        want_image = tuple(features[IMAGE_KEY]["shape"]) if features else None
        if frames[IMAGE_KEY]:
            want_image = frames[IMAGE_KEY][0].shape
        if want_image is not None and image.shape != tuple(want_image):
            raise ValueError(
                f"image must be {tuple(want_image)} like the dataset, got {image.shape}"
            )

        def expected(key: str) -> tuple[int, ...] | None:
            if frames[key]:
                return frames[key][0].shape
            return tuple(features[key]["shape"]) if features else None

        vectors = {
            STATE_KEY: _vector(state, "state", expected(STATE_KEY)),
            ACTION_KEY: _vector(action, "action", expected(ACTION_KEY)),
            GAZE_KEY: _vector(gaze, "gaze", (2,)),
            GAZE_RIGHT_KEY: _vector(gaze_right, "gaze_right", (2,)),
        }
        if isinstance(stage, bool) or not isinstance(stage, int | np.integer):
            raise TypeError(f"stage must be an int, got {type(stage).__name__}")
        count = len(frames[IMAGE_KEY])
        if timestamp is None:
            timestamp = count / self.meta.fps
        timestamp = fmt.finite_float(timestamp, "timestamp")
        if frames[TIMESTAMP_KEY] and timestamp <= frames[TIMESTAMP_KEY][-1]:
            raise ValueError(
                f"timestamps must increase: {timestamp} after {frames[TIMESTAMP_KEY][-1]}"
            )
        frames[IMAGE_KEY].append(image.copy())
        for key, vector in vectors.items():
            frames[key].append(vector)
        frames[STAGE_KEY].append(int(stage))
        frames[TIMESTAMP_KEY].append(timestamp)

    def end_episode(self, success: bool, **extra: Any) -> dict[str, Any] | None:
        """Close the open episode; commit it if successful (or ``keep_failed``).

        Args:
            success: whether the task was solved.
            **extra: more JSON-serialisable fields for the index entry (e.g. max_stage).

        Returns:
            The committed episode's index entry, or None if the episode was discarded.
        """
        if self._episode is None:
            raise RuntimeError("end_episode() without start_episode()")
        frames, seed = self._episode, self._episode_seed
        extra = {**self._episode_extra, **extra}
        json.dumps(extra)
        count = len(frames[IMAGE_KEY])
        if count == 0:
            self.discard_episode()
            raise ValueError("end_episode() on an episode without frames (it was discarded)")
        if not (success or self.keep_failed):
            self.meta.discarded.append(
                {"seed": seed, "num_frames": count, "success": False, "reason": "failed", **extra}
            )
            fmt.write_meta(self.root, self.meta)
            self._episode = None
            return None
        arrays = {
            IMAGE_KEY: np.stack(frames[IMAGE_KEY]),
            **{key: np.stack(frames[key]) for key in STATS_KEYS},
            STAGE_KEY: np.asarray(frames[STAGE_KEY], dtype=np.int32),
            FRAME_INDEX_KEY: np.arange(count, dtype=np.int64),
            TIMESTAMP_KEY: np.asarray(frames[TIMESTAMP_KEY], dtype=np.float32),
        }
        index = self.meta.num_episodes
        entry: dict[str, Any] = {
            "episode_index": index,
            "file": fmt.episode_file_name(index),
            "seed": seed,
            "num_frames": count,
            "success": bool(success),
            "task": self.meta.task,
            "fps": self.meta.fps,
            **extra,
        }
        if self.workcell_version is not None:
            entry[fmt.WORKCELL_VERSION_KEY] = self.workcell_version
        data = fmt.encode_episode(arrays, entry, self.meta.image_codec, self.jpeg_quality)
        from fovit.utils import atomic_write_bytes

        atomic_write_bytes(data, self.root / entry["file"])
        self._episode = None
        self._commit(entry, data, arrays)
        return entry

    def discard_episode(self) -> None:
        """Drop the open episode without writing anything (no-op when none is open)."""
        self._episode = None
        self._episode_seed = None
        self._episode_extra = {}

    def close(self) -> None:
        """Discard an open episode (committed episodes are already safe on disk)."""
        if self._episode is not None:
            warnings.warn(
                f"DatasetWriter closed with an unfinished episode (seed {self._episode_seed}); "
                "it was discarded",
                stacklevel=2,
            )
        self.discard_episode()

    def __enter__(self) -> DatasetWriter:
        return self

    def __exit__(self, exc_type: Any, exc: Any, traceback: Any) -> None:
        if exc_type is not None:
            self.discard_episode()
        self.close()

    # -- internals ---------------------------------------------------------------------------------

    def _commit(self, entry: dict[str, Any], data: bytes, arrays: dict[str, np.ndarray]) -> None:
        """Add a written episode file to the index, the features and the statistics."""
        features = fmt.features_of(arrays)
        if not self.meta.features:
            self.meta.features = features
        entry = {**entry, "sha256": fmt.sha256_bytes(data), "bytes": len(data)}
        for key in STATS_KEYS:
            episode_stats = RunningStats.of(arrays[key])
            previous = self.meta.stats.get(key)
            self.meta.stats[key] = (
                episode_stats if previous is None else previous.merge(episode_stats)
            )
        self.meta.episodes.append(entry)
        fmt.write_meta(self.root, self.meta)

    def _recover(self) -> None:
        """After a crash: drop temporary files, adopt renamed-but-unindexed episode files."""
        episodes_dir = self.root / EPISODES_DIR
        episodes_dir.mkdir(exist_ok=True)
        for leftover in episodes_dir.glob(".*.tmp"):
            leftover.unlink()
        for leftover in self.root.glob(f".{fmt.META_FILE}.*.tmp"):
            leftover.unlink()
        indexed = {e["file"] for e in self.meta.episodes}
        while True:
            name = fmt.episode_file_name(self.meta.num_episodes)
            path = self.root / name
            if name in indexed or not path.is_file():
                break
            data = path.read_bytes()
            try:
                arrays, entry = fmt.decode_episode(data, path, self.meta.features or None)
                if entry.get("episode_index") != self.meta.num_episodes:
                    raise CorruptEpisodeError(path, "its episode_meta names another episode index")
            except CorruptEpisodeError as error:
                aside = path.with_suffix(".npz.corrupt")
                os.replace(path, aside)
                warnings.warn(f"{error}; moved aside to {aside.name}", stacklevel=3)
                break
            warnings.warn(
                f"adopting {name}: written before a crash but missing from the index", stacklevel=3
            )
            self._commit(entry, data, arrays)
        unindexed = sorted(
            p.name
            for p in episodes_dir.glob("episode_*.npz")
            if f"{EPISODES_DIR}/{p.name}" not in {e["file"] for e in self.meta.episodes}
        )
        if unindexed:
            warnings.warn(
                f"{self.root}: episode files not in the index are ignored: {unindexed}",
                stacklevel=3,
            )

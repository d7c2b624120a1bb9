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

- Nothing is written until :meth:`DatasetWriter.end_episode` (a writer that never ends an episode
  leaves no dataset behind); the episode file is then written to a temporary name and renamed into
  place, and only after that ``meta.json`` (the index) is replaced atomically. A crash at any moment
  leaves every earlier episode readable and no partial file under a final name. An exception inside
  ``with DatasetWriter(...)`` discards the open episode.
- An existing episode file is never overwritten nor left out of the index: a folder holding episode
  files is an existing dataset even without ``meta.json``, and a file the index does not list (other
  than the next one, adopted below) makes ``resume`` refuse, naming it.
- ``resume=True`` reopens a dataset: :attr:`DatasetWriter.num_episodes`, :attr:`DatasetWriter.seeds`
  (kept episodes) and :attr:`DatasetWriter.attempted_seeds` (kept and discarded) say where to go on;
  leftover temporary files are removed, and an episode file that was renamed into place just before
  a crash (so missing from the index) is verified and adopted.
- With ``meta.json`` gone, ``resume=True`` rebuilds the index from the episode files, which describe
  themselves: each one is decoded completely and its content checksum, name and numbering are
  checked; any problem refuses with a message naming the file, and nothing is changed. The rebuilt
  index equals the lost one except for the discarded seeds, which only the index held (a warning
  says so; resuming then retries those seeds).
- A resume never changes what a dataset is: a different task, fps, image codec, image size or
  recording condition (any key of ``info`` the dataset already has, e.g. ``distractors``) is
  refused with one message naming each changed setting, ``old -> new``.
- One writer per dataset at a time: the writer holds an OS lock on the folder from its
  construction (for a folder that does not exist yet: from its first write, which creates it) to
  :meth:`DatasetWriter.close` (:class:`fovit.files.FolderLock`); a second writer,
  in this process or another, is refused with :class:`fovit.files.FolderInUseError` naming the
  holder's pid and host, and a killed writer's lock goes with its process.
- ``resume=True`` first verifies every episode the index lists (size and SHA-256) and refuses,
  naming each damaged or missing file, before anything is appended.
"""

from __future__ import annotations

import json
import math
import os
import warnings
from pathlib import Path
from typing import Any

import numpy as np

from fovit.files import FolderLock, UntrustedFileError, open_regular
from fovit_robot import vocab
from fovit_robot.data import format as fmt
from fovit_robot.data.format import EPISODES_DIR, CorruptEpisodeError, DatasetMeta, RunningStats
from fovit_robot.sim.layout import WORKCELL_VERSION

__all__ = ["DatasetWriter"]

_MISSING = object()


def _image_size(value: Any) -> list[int]:
    """``(H, W)`` positive ints as a JSON-friendly list, or a TypeError/ValueError."""
    if isinstance(value, (str, bytes)) or not isinstance(value, (tuple, list)) or len(value) != 2:
        raise ValueError(f"image_size must be (H, W), got {value!r}")
    for side in value:
        if isinstance(side, bool) or not isinstance(side, int | np.integer):
            raise TypeError(f"image_size must be two ints (H, W), got {value!r}")
        if side < 1:
            raise ValueError(f"image_size must be positive (H, W), got {value!r}")
    return [int(side) for side in value]


def _canonical_task(task: str) -> str:
    """The simulator's name of a known task (``cube_transfer`` -> ``CubeTransfer``), else as is."""
    try:
        return vocab.resolve_task_name(task)
    except (TypeError, ValueError):
        return task


def _json_equal(a: Any, b: Any) -> bool:
    """Equal as stored in JSON (tuples are lists there)."""
    return json.loads(json.dumps(a)) == json.loads(json.dumps(b))


def _show(value: Any) -> str:
    return repr(tuple(value)) if isinstance(value, list) else repr(value)


def _detect_codec(raw: dict[str, np.ndarray]) -> str:
    """The image codec of an episode file written before files recorded it."""
    if vocab.IMAGE_KEY in raw:
        return "raw"
    head = raw[vocab.IMAGE_KEY + fmt.ENCODED_SUFFIX][:4].tobytes()
    return "png" if head.startswith(b"\x89PNG") else "jpeg"


def _vector(value: Any, name: str, expected: tuple[int, ...] | None) -> np.ndarray:
    raw = np.asarray(value)
    if raw.dtype.kind not in "iuf":  # not bools, strings or objects read as numbers
        raise TypeError(f"{name} must hold real numbers, got dtype {raw.dtype}")
    limit = np.finfo(np.float32).max
    if raw.size and np.all(np.isfinite(raw)) and np.abs(raw).max() > limit:
        raise ValueError(f"{name} is outside the float32 range (|x| <= {limit:.3g}): {value!r}")
    array = raw.astype(np.float32)
    if array.ndim != 1:
        raise ValueError(f"{name} must be a 1-D vector, got shape {array.shape}")
    if expected is not None and array.shape != expected:
        raise ValueError(f"{name} must have shape {expected} like the dataset, got {array.shape}")
    if not np.all(np.isfinite(array)):
        raise ValueError(f"{name} must be finite, got {value!r}")
    return array


def _read_episode(path: Path) -> bytes:
    """An episode file's bytes, if it is a regular file (a CorruptEpisodeError otherwise)."""
    try:
        with open_regular(path, "an episode file (.npz)") as stream:
            return stream.read()
    except UntrustedFileError as error:
        raise CorruptEpisodeError(path, str(error)) from error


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
        info: extra JSON-serialisable dataset information stored in ``meta.json`` (e.g. recording
            conditions). On resume each key the dataset already has must keep its value; new keys
            are added.
        image_size: ``(H, W)`` of every image, if known before the first frame: stored in
            ``info["image_size"]`` and checked on resume and by :meth:`add_frame`.
        workcell_version: the simulator workcell the images are rendered with (default: the
            current ``fovit_robot.sim.layout.WORKCELL_VERSION``), stored in ``meta.json``'s
            ``info`` and in every episode's index entry under ``"workcell_version"``; None for data
            not rendered by the simulator (nothing is stored).

    Raises:
        FileExistsError: ``out_dir`` holds a dataset (``meta.json`` or episode files) and ``resume``
            is False.
        ValueError: on resume, when ``task``, ``fps``, ``image_codec``, ``image_size``,
            ``workcell_version`` (a dataset without one has version 1) or a key of ``info`` differ
            from the dataset's (all differences are named), when an episode file is not in the
            index, or when the index cannot be rebuilt from the episode files.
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
        image_size: tuple[int, int] | None = None,
        workcell_version: int | None = WORKCELL_VERSION,
    ) -> None:
        if not isinstance(task, str) or not task:
            raise ValueError(f"task must be a non-empty string, got {task!r}")
        fps = fmt.finite_float(fps, "fps")
        if fps <= 0:
            raise ValueError(f"fps must be > 0, got {fps!r}")
        if not isinstance(image_codec, str) or image_codec not in fmt.IMAGE_CODECS:
            raise ValueError(f"image_codec must be one of {fmt.IMAGE_CODECS}, got {image_codec!r}")
        if isinstance(jpeg_quality, bool) or not isinstance(jpeg_quality, int | np.integer):
            raise TypeError(f"jpeg_quality must be an int in 1..100, got {jpeg_quality!r}")
        if not 1 <= int(jpeg_quality) <= 100:
            raise ValueError(f"jpeg_quality must be in 1..100, got {jpeg_quality!r}")
        if info is not None and not isinstance(info, dict):
            raise TypeError(f"info must be a dict or None, got {type(info).__name__}")
        info = dict(info or {})
        if image_size is not None:
            info["image_size"] = _image_size(image_size)
        if workcell_version is not None:  # the reader's check: an int >= 1
            fmt.workcell_version({fmt.WORKCELL_VERSION_KEY: workcell_version})
            info[fmt.WORKCELL_VERSION_KEY] = workcell_version
        self.workcell_version = workcell_version
        json.dumps(info, allow_nan=False)  # fail now, not when the index is first written
        if not isinstance(keep_failed, bool):
            raise TypeError(f"keep_failed must be a bool, got {keep_failed!r}")
        if not isinstance(out_dir, str | os.PathLike):
            raise TypeError(f"out_dir must be a path (str or os.PathLike), got {out_dir!r}")
        self.root = Path(out_dir)
        self.keep_failed = keep_failed
        self.jpeg_quality = int(jpeg_quality)
        self._episode: dict[str, list] | None = None
        self._episode_seed: int | None = None
        self._episode_extra: dict[str, Any] = {}
        if self.root.exists() and not self.root.is_dir():
            raise FileExistsError(f"{self.root} is a file, not a dataset folder")
        meta_path = self.root / fmt.META_FILE
        if meta_path.exists() and not meta_path.is_file():
            raise FileExistsError(f"{meta_path} is not a file (expected the dataset's index)")
        # One writer per dataset, for the writer's life (released by close()); a folder that does
        # not exist yet is locked when the first episode creates it (_create).
        self._lock = FolderLock(self.root, "a DatasetWriter")
        if self.root.is_dir():
            self._lock.acquire()
        try:
            self._open(task, fps, image_codec, info, resume)
        except BaseException:
            self._lock.release()
            raise

    def _open(self, task: str, fps: float, image_codec: str, info: dict, resume: bool) -> None:
        """Start a new dataset, or reopen (checked, recovered) an existing one."""
        workcell_version = self.workcell_version
        exists = (self.root / fmt.META_FILE).is_file()
        files = fmt.episode_files(self.root)
        if (exists or files) and not resume:
            held = (
                f"{fmt.read_meta(self.root).num_episodes} episodes"
                if exists
                else f"{len(files)} episode files and no {fmt.META_FILE}"
            )
            raise FileExistsError(
                f"{self.root} already holds a dataset ({held}); pass resume=True to append to it, "
                "or choose another directory"
            )
        self._created = exists
        if exists:
            try:
                self.meta = fmt.read_meta(self.root)
            except ValueError as error:
                raise ValueError(
                    f"cannot resume {self.root}: {error}; move {fmt.META_FILE} aside to rebuild "
                    "the index from the episode files"
                ) from error
            self._verify_listed()
        elif files:
            self.meta = self._rebuild_index(files, task, fps, image_codec)
        else:
            self.meta = DatasetMeta(task=task, fps=fps, image_codec=image_codec, info=info)
            return
        recorded = fmt.workcell_version(self.meta)
        if workcell_version is not None and recorded != workcell_version:
            # checked apart from ``info``: a dataset without the key is version 1, not "unknown"
            raise ValueError(
                f"cannot resume {self.root}: its images were rendered with workcell version "
                f"{recorded}, this simulator renders version {workcell_version}; record into "
                "a new directory"
            )
        self._check_unchanged(task, fps, image_codec, info)
        added = [key for key in info if key not in self.meta.info]
        for key in added:  # information the dataset lacks is added, never replaced
            self.meta.info[key] = info[key]
        self._recover()
        if added or not exists:  # a rebuilt index goes to disk once verified and accepted
            fmt.write_meta(self.root, self.meta)
            self._created = True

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
        json.dumps(extra, allow_nan=False)  # fail now, not after the episode was recorded
        keys = (vocab.IMAGE_KEY, *vocab.STATS_KEYS, vocab.STAGE_KEY, vocab.TIMESTAMP_KEY)
        self._episode = {key: [] for key in keys}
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
        if image.dtype != np.uint8 or image.ndim != 3 or image.shape[2] != 3 or not image.size:
            raise ValueError(f"image must be (H, W, 3) uint8 RGB, got {image.dtype} {image.shape}")
        frames = self._episode
        want_image = tuple(features[vocab.IMAGE_KEY]["shape"]) if features else None
        if want_image is None and "image_size" in self.meta.info:
            want_image = (*self.meta.info["image_size"], 3)
        if frames[vocab.IMAGE_KEY]:
            want_image = frames[vocab.IMAGE_KEY][0].shape
        if want_image is not None and image.shape != tuple(want_image):
            raise ValueError(
                f"image must be {tuple(want_image)} like the dataset, got {image.shape}"
            )

        def expected(key: str) -> tuple[int, ...] | None:
            if frames[key]:
                return frames[key][0].shape
            return tuple(features[key]["shape"]) if features else None

        vectors = {
            vocab.STATE_KEY: _vector(state, "state", expected(vocab.STATE_KEY)),
            vocab.ACTION_KEY: _vector(action, "action", expected(vocab.ACTION_KEY)),
            vocab.GAZE_KEY: _vector(gaze, "gaze", (2,)),
            vocab.GAZE_RIGHT_KEY: _vector(gaze_right, "gaze_right", (2,)),
        }
        if isinstance(stage, bool) or not isinstance(stage, int | np.integer):
            raise TypeError(f"stage must be an int, got {type(stage).__name__}")
        if not -(2**31) <= stage < 2**31:
            raise ValueError(f"stage must fit in int32, got {stage}")
        count = len(frames[vocab.IMAGE_KEY])
        if timestamp is None:
            timestamp = count / self.meta.fps
        timestamp = fmt.finite_float(timestamp, "timestamp")
        if frames[vocab.TIMESTAMP_KEY] and timestamp <= frames[vocab.TIMESTAMP_KEY][-1]:
            raise ValueError(
                f"timestamps must increase: {timestamp} after {frames[vocab.TIMESTAMP_KEY][-1]}"
            )
        frames[vocab.IMAGE_KEY].append(image.copy())
        for key, vector in vectors.items():
            frames[key].append(vector)
        frames[vocab.STAGE_KEY].append(int(stage))
        frames[vocab.TIMESTAMP_KEY].append(timestamp)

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
        if not isinstance(success, bool | np.bool_):
            raise TypeError(f"success must be a bool, got {type(success).__name__} {success!r}")
        success = bool(success)
        frames, seed = self._episode, self._episode_seed
        extra = {**self._episode_extra, **extra}
        json.dumps(extra, allow_nan=False)
        count = len(frames[vocab.IMAGE_KEY])
        if count == 0:
            self.discard_episode()
            raise ValueError("end_episode() on an episode without frames (it was discarded)")
        if not (success or self.keep_failed):
            self._create()
            self.meta.discarded.append(
                {"seed": seed, "num_frames": count, "success": False, "reason": "failed", **extra}
            )
            fmt.write_meta(self.root, self.meta)
            self._episode = None
            return None
        arrays = {
            vocab.IMAGE_KEY: np.stack(frames[vocab.IMAGE_KEY]),
            **{key: np.stack(frames[key]) for key in vocab.STATS_KEYS},
            vocab.STAGE_KEY: np.asarray(frames[vocab.STAGE_KEY], dtype=np.int32),
            vocab.FRAME_INDEX_KEY: np.arange(count, dtype=np.int64),
            vocab.TIMESTAMP_KEY: np.asarray(frames[vocab.TIMESTAMP_KEY], dtype=np.float32),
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
        # the file describes itself: its entry plus the dataset information it was recorded under
        described = {**entry, "dataset_info": self.meta.info}
        data = fmt.encode_episode(arrays, described, self.meta.image_codec, self.jpeg_quality)
        from fovit.utils import atomic_write_bytes

        self._create()
        path = self.root / entry["file"]
        if path.exists():  # never overwrite an episode (the index and the folder disagree)
            raise FileExistsError(
                f"{path} exists but the index of {self.root} lists {self.meta.num_episodes} "
                "episodes; it is not overwritten (reopen with resume=True to check the dataset)"
            )
        atomic_write_bytes(data, path)
        self._episode = None
        self._commit(entry, data, arrays)
        return entry

    def discard_episode(self) -> None:
        """Drop the open episode without writing anything (no-op when none is open)."""
        self._episode = None
        self._episode_seed = None
        self._episode_extra = {}

    def close(self) -> None:
        """Discard an open episode (committed episodes are already safe on disk) and let another
        writer have the dataset."""
        if self._episode is not None:
            warnings.warn(
                f"DatasetWriter closed with an unfinished episode (seed {self._episode_seed}); "
                "it was discarded",
                stacklevel=2,
            )
        self.discard_episode()
        self._lock.release()

    def __enter__(self) -> DatasetWriter:
        return self

    def __exit__(self, exc_type: Any, exc: Any, traceback: Any) -> None:
        if exc_type is not None:
            self.discard_episode()
        self.close()

    # -- internals ---------------------------------------------------------------------------------

    def _create(self) -> None:
        """Create the dataset on disk (folder and index) before its first write."""
        if self._created:
            return
        self._lock.acquire()  # FolderInUseError when another writer created it meanwhile
        if (self.root / fmt.META_FILE).exists() or fmt.episode_files(self.root):
            raise FileExistsError(
                f"{self.root} was turned into a dataset by someone else meanwhile"
            )
        (self.root / EPISODES_DIR).mkdir(parents=True, exist_ok=True)
        fmt.write_meta(self.root, self.meta)
        self._created = True

    def _verify_listed(self) -> None:
        """Before appending: every episode the index lists has the size and SHA-256 it records.

        Raises:
            ValueError: naming each damaged or missing episode file (nothing is changed).
        """
        problems = []
        for entry in self.meta.episodes:
            try:
                data = fmt.read_episode_file(self.root, entry)
                if fmt.sha256_bytes(data) != entry["sha256"]:
                    raise CorruptEpisodeError(
                        self.root / entry["file"], "SHA-256 differs from the index"
                    )
            except CorruptEpisodeError as error:
                problems.append(str(error))
        if problems:
            shown = "; ".join(problems[:3]) + ("; ..." if len(problems) > 3 else "")
            raise ValueError(
                f"cannot resume {self.root}: {len(problems)} of its {self.meta.num_episodes} "
                f"episodes are damaged or missing ({shown}); restore them from a copy, or record "
                "into another directory (nothing was changed)"
            )

    def _check_unchanged(self, task: str, fps: float, image_codec: str, info: dict) -> None:
        """Refuse a resume that would change what the dataset is, naming every changed setting."""
        meta = self.meta
        changed = []
        if _canonical_task(task) != _canonical_task(meta.task):
            changed.append(f"task {meta.task!r} -> {task!r}")
        if not math.isclose(fps, meta.fps, rel_tol=1e-9):
            changed.append(f"fps {meta.fps!r} -> {fps!r}")
        if image_codec != meta.image_codec:
            changed.append(f"image_codec {meta.image_codec!r} -> {image_codec!r}")
        recorded_size = meta.info.get("image_size")
        if recorded_size is None and vocab.IMAGE_KEY in meta.features:
            recorded_size = list(meta.features[vocab.IMAGE_KEY]["shape"][:2])
        for key, value in info.items():
            old = recorded_size if key == "image_size" else meta.info.get(key, _MISSING)
            if old is _MISSING or old is None:
                continue
            if _json_equal(old, value):
                continue
            changed.append(f"{key} {_show(old)} -> {_show(value)}")
        if changed:
            raise ValueError(
                f"cannot resume {self.root}: these settings differ from the recorded dataset: "
                f"{', '.join(changed)}; resume with the dataset's settings or record into another "
                "directory"
            )

    def _rebuild_index(
        self, files: dict[int, Path], task: str, fps: float, image_codec: str
    ) -> DatasetMeta:
        """The index of a dataset whose ``meta.json`` is gone, from its verified episode files.

        Raises:
            ValueError: naming the first file that is corrupt, misnumbered or inconsistent, or the
                missing episode numbers; nothing on disk is changed.
        """
        missing = sorted(set(range(max(files) + 1)) - set(files))
        if missing:
            raise ValueError(
                f"cannot rebuild the index of {self.root} from its episode files: episodes "
                f"{missing} are missing between 0 and {max(files)}; restore them or move the later "
                "files aside"
            )
        meta: DatasetMeta | None = None
        for index, path in files.items():
            try:
                data = _read_episode(path)
                raw, described = fmt.decode_episode(data, path, decode_images=False)
                if "content_sha256" in described and (
                    fmt.content_sha256(raw) != described["content_sha256"]
                ):
                    raise CorruptEpisodeError(path, "content SHA-256 differs from the one it holds")
                arrays, _ = fmt.decode_episode(data, path, meta.features if meta else None)
            except CorruptEpisodeError as error:
                raise ValueError(
                    f"cannot rebuild the index of {self.root}: {error}; move the file aside (or "
                    "restore meta.json) and resume again"
                ) from error
            if described.get("episode_index") != index:
                raise ValueError(
                    f"cannot rebuild the index of {self.root}: {path.name} says it is episode "
                    f"{described.get('episode_index')!r}, not {index}"
                )
            if meta is None:
                codec = described.get("image_codec") or _detect_codec(raw)
                meta = DatasetMeta(
                    task=str(described.get("task", task)),
                    fps=float(described.get("fps", fps)),
                    image_codec=codec,
                    info=dict(described.get("dataset_info") or {}),
                )
            for key in ("task", "fps"):
                if key in described and described[key] != getattr(meta, key):
                    raise ValueError(
                        f"cannot rebuild the index of {self.root}: {path.name} was recorded with "
                        f"{key} {described[key]!r}, episode 0 with {getattr(meta, key)!r}"
                    )
            for key, value in (described.get("dataset_info") or {}).items():
                meta.info.setdefault(key, value)
            entry = {
                k: v
                for k, v in described.items()
                if k not in ("dataset_info", "content_sha256", "image_codec")
            }
            self.meta = meta
            self._commit(entry, data, arrays, write=False)
        assert meta is not None
        warnings.warn(
            f"{self.root}: {fmt.META_FILE} was missing; rebuilt the index from {len(files)} "
            "verified episode files (the seeds of discarded episodes were only in the index: "
            "resuming retries them)",
            stacklevel=3,
        )
        return meta

    def _commit(
        self, entry: dict[str, Any], data: bytes, arrays: dict[str, np.ndarray], write: bool = True
    ) -> None:
        """Add a written episode file to the index, the features and the statistics (and write
        the index unless ``write`` is False)."""
        features = fmt.features_of(arrays)
        if not self.meta.features:
            self.meta.features = features
        entry = {**entry, "sha256": fmt.sha256_bytes(data), "bytes": len(data)}
        for key in vocab.STATS_KEYS:
            episode_stats = RunningStats.of(arrays[key])
            previous = self.meta.stats.get(key)
            self.meta.stats[key] = (
                episode_stats if previous is None else previous.merge(episode_stats)
            )
        self.meta.episodes.append(entry)
        if write:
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
            try:
                data = _read_episode(path)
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
        listed = {e["file"] for e in self.meta.episodes}
        unindexed = [
            path.name
            for path in fmt.episode_files(self.root).values()
            if f"{EPISODES_DIR}/{path.name}" not in listed
        ]
        if unindexed:  # they would be overwritten by the next episodes, or left orphaned
            raise ValueError(
                f"cannot resume {self.root}: episode files {unindexed} are not in its index of "
                f"{self.meta.num_episodes} episodes; move them aside (or move {fmt.META_FILE} "
                "aside to rebuild the index from every episode file)"
            )

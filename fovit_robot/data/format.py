"""The on-disk episode format: layout, key names, validation, statistics.

A dataset is one directory::

    root/
      meta.json                    # the index: task, fps, features, episodes (+ sha256 each), stats
      episodes/episode_000000.npz  # one file per episode, written once, atomically
      episodes/episode_000001.npz

An episode file is an uncompressed ``.npz`` (a zip of ``.npy`` arrays, loaded without pickle). Per
frame (T frames, LeRobot key names, spelt once in ``fovit_robot.vocab``):

=================================  ================  ==========================================
key                                dtype (shape)     meaning
=================================  ================  ==========================================
``observation.images.left_eye``    uint8 (T,H,W,3)   left-eye RGB image, stored encoded (below)
``observation.state``              float32 (T, S)    joint state (S = 21)
``action``                         float32 (T, A)    absolute joint targets (A = 21)
``observation.gaze``               float32 (T, 2)    left-eye gaze (x, y) in [-1, 1]; (-1, -1) is
                                                     the top-left image corner
``observation.gaze_right``         float32 (T, 2)    right-eye gaze, same convention
``stage``                          int32 (T,)        task stage (the env's reward)
``frame_index``                    int64 (T,)        0 .. T-1
``timestamp``                      float32 (T,)      seconds since the episode start
=================================  ================  ==========================================

Images are stored as one PNG (default, lossless) or JPEG per frame, concatenated into
``observation.images.left_eye.encoded`` (uint8) with ``observation.images.left_eye.offsets`` (int64,
T + 1): frame ``i`` is ``encoded[offsets[i]:offsets[i + 1]]``; codec "raw" stores the (T, H, W, 3)
array itself under ``observation.images.left_eye``. ``episode_meta`` holds the episode's own
metadata as UTF-8 JSON bytes, so a file describes itself even without the index: its index entry
(episode_index, seed, num_frames, success, task, fps, ...), the dataset information it was recorded
under (``dataset_info``), its ``image_codec`` and ``content_sha256``, a SHA-256 over every other
array (:func:`content_sha256`), with which an index lost with ``meta.json`` is rebuilt from verified
files (``DatasetWriter(..., resume=True)``).

``meta.json`` lists every committed episode with its ``sha256``, and the running statistics of
``observation.state``, ``action``, ``observation.gaze`` and ``observation.gaze_right`` (count, mean,
std, min, max; merged exactly per episode with Chan's formula, so adding an episode never rereads
the others). Loading checks the checksum and the structure; any problem raises
:class:`CorruptEpisodeError` naming the file.
"""

from __future__ import annotations

import hashlib
import io
import json
import math
import os
import zipfile
from dataclasses import asdict, dataclass, field, fields
from pathlib import Path
from typing import Any

import numpy as np

from fovit.files import (
    MAX_JSON_BYTES,
    UntrustedFileError,
    image_header_size,
    inside_root,
    open_regular,
    parse_json,
)
from fovit_robot.vocab import (
    ACTION_KEY,
    FRAME_INDEX_KEY,
    GAZE_KEY,
    GAZE_RIGHT_KEY,
    IMAGE_KEY,
    STAGE_KEY,
    STATE_KEY,
    STATS_KEYS,
    TIMESTAMP_KEY,
)

__all__ = [
    "FORMAT_NAME",
    "FORMAT_VERSION",
    "IMAGE_KEY",
    "STATE_KEY",
    "ACTION_KEY",
    "GAZE_KEY",
    "GAZE_RIGHT_KEY",
    "STAGE_KEY",
    "FRAME_INDEX_KEY",
    "TIMESTAMP_KEY",
    "STATS_KEYS",
    "IMAGE_CODECS",
    "CorruptEpisodeError",
    "RunningStats",
    "DatasetMeta",
    "content_sha256",
    "episode_file_name",
    "episode_files",
    "encode_episode",
    "decode_episode",
    "read_meta",
    "write_meta",
    "check_index",
    "episode_name",
    "episode_path",
    "read_episode_file",
    "load_episode",
    "verify_dataset",
    "sha256_bytes",
    "WORKCELL_VERSION_KEY",
    "workcell_version",
]

FORMAT_NAME = "fovit-episodes"
FORMAT_VERSION = 1
META_FILE = "meta.json"
#: Key, in ``meta.json``'s ``info`` and in each episode's index entry, of the simulator workcell
#: version the images were rendered with (``fovit_robot.sim.layout.WORKCELL_VERSION``).
WORKCELL_VERSION_KEY = "workcell_version"
#: The workcell version of datasets that do not store one (recorded before it was stored).
UNVERSIONED_WORKCELL = 1
EPISODES_DIR = "episodes"

EPISODE_META_KEY = "episode_meta"
ENCODED_SUFFIX = ".encoded"
OFFSETS_SUFFIX = ".offsets"

VECTOR_DTYPES = {
    STATE_KEY: np.float32,
    ACTION_KEY: np.float32,
    GAZE_KEY: np.float32,
    GAZE_RIGHT_KEY: np.float32,
}
IMAGE_CODECS = ("png", "jpeg", "raw")
#: Bounds of what an index may claim (checked before anything is allocated for it).
MAX_FPS = 1000.0
MAX_IMAGE_SIDE = 8192
MAX_VECTOR_DIM = 4096
MAX_EPISODE_BYTES = 1 << 40


class CorruptEpisodeError(UntrustedFileError):
    """An episode file is missing, truncated, modified or malformed (a ValueError; the command
    lines print it as one line, exit status 2).

    Attributes:
        path: the episode file.
        reason: what is wrong with it.
    """

    def __init__(self, path: str | os.PathLike, reason: str) -> None:
        super().__init__(path, f"corrupt episode {Path(path)}: {reason}", reason)


def sha256_bytes(data: bytes | memoryview) -> str:
    """Hex SHA-256 of ``data``."""
    return hashlib.sha256(data).hexdigest()


def _sha256_file(path: Path) -> str:
    digest = hashlib.sha256()
    with open(path, "rb") as stream:
        for block in iter(lambda: stream.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def episode_file_name(episode_index: int) -> str:
    """Relative path of episode ``episode_index`` inside the dataset root."""
    return f"{EPISODES_DIR}/episode_{episode_index:06d}.npz"


def episode_files(root: str | os.PathLike) -> dict[int, Path]:
    """Episode files under ``root/episodes`` by the index in their name (``episode_000003.npz``)."""
    found = {}
    for path in (Path(root) / EPISODES_DIR).glob("episode_*.npz"):
        number = path.name[len("episode_") : -len(".npz")]
        if number.isdigit():
            found[int(number)] = path
    return dict(sorted(found.items()))


def content_sha256(arrays: dict[str, np.ndarray]) -> str:
    """SHA-256 over every array of an episode file except ``episode_meta``: name, dtype, shape and
    bytes of each, in sorted key order (so it can be stored inside the file it describes)."""
    digest = hashlib.sha256()
    for key in sorted(arrays):
        if key == EPISODE_META_KEY:
            continue
        array = np.ascontiguousarray(arrays[key])
        digest.update(f"{key}|{array.dtype.str}|{array.shape}|".encode())
        digest.update(array.tobytes())
    return digest.hexdigest()


# -- statistics ------------------------------------------------------------------------------------


@dataclass
class RunningStats:
    """Per-dimension count, mean, M2 (sum of squared deviations), min and max; merges exactly.

    ``std`` is the population standard deviation sqrt(M2 / count).
    """

    count: int
    mean: np.ndarray
    m2: np.ndarray
    min: np.ndarray
    max: np.ndarray

    @classmethod
    def of(cls, values: np.ndarray) -> RunningStats:
        """Statistics of ``values`` (N, D), N >= 1, computed in float64."""
        values = np.asarray(values, dtype=np.float64)
        mean = values.mean(axis=0)
        return cls(
            len(values),
            mean,
            ((values - mean) ** 2).sum(axis=0),
            values.min(axis=0),
            values.max(axis=0),
        )

    @property
    def std(self) -> np.ndarray:
        return np.sqrt(self.m2 / max(self.count, 1))

    def merge(self, other: RunningStats) -> RunningStats:
        """Statistics of the union of both samples (Chan et al.'s parallel update)."""
        total = self.count + other.count
        delta = other.mean - self.mean
        return RunningStats(
            total,
            self.mean + delta * (other.count / total),
            self.m2 + other.m2 + delta**2 * (self.count * other.count / total),
            np.minimum(self.min, other.min),
            np.maximum(self.max, other.max),
        )

    def to_dict(self) -> dict[str, Any]:
        return {
            "count": self.count,
            "mean": self.mean.tolist(),
            "std": self.std.tolist(),
            "min": self.min.tolist(),
            "max": self.max.tolist(),
            "m2": self.m2.tolist(),
        }

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> RunningStats:
        arrays = {k: np.asarray(data[k], dtype=np.float64) for k in ("mean", "m2", "min", "max")}
        return cls(int(data["count"]), **arrays)


# -- the index -------------------------------------------------------------------------------------


@dataclass
class DatasetMeta:
    """Contents of ``meta.json``.

    Attributes:
        task: task name (e.g. "cube_transfer").
        fps: frames per second of the recording.
        image_codec: "png", "jpeg" or "raw".
        features: key -> {"dtype": str, "shape": per-frame shape}; set by the first episode.
        episodes: one dict per committed episode: episode_index, file, seed, num_frames, success,
            task, fps, sha256, bytes (and whatever extra the writer was given).
        discarded: episodes that were recorded and not kept: seed, num_frames, success, reason.
        stats: key -> :class:`RunningStats` over every committed frame (keys in ``STATS_KEYS``).
        info: free-form dataset information (e.g. recording options; ``"workcell_version"``, the
            simulator workcell the images were rendered with, see ``workcell_version``).
    """

    task: str
    fps: float
    image_codec: str = "png"
    features: dict[str, dict[str, Any]] = field(default_factory=dict)
    episodes: list[dict[str, Any]] = field(default_factory=list)
    discarded: list[dict[str, Any]] = field(default_factory=list)
    stats: dict[str, RunningStats] = field(default_factory=dict)
    info: dict[str, Any] = field(default_factory=dict)
    format: str = FORMAT_NAME
    version: int = FORMAT_VERSION

    @property
    def num_episodes(self) -> int:
        return len(self.episodes)

    @property
    def workcell_version(self) -> int:
        """The simulator workcell version of the dataset (``workcell_version``; 1 when unstored)."""
        return workcell_version(self)

    @property
    def num_frames(self) -> int:
        return sum(int(e["num_frames"]) for e in self.episodes)

    @property
    def seeds(self) -> list[int | None]:
        """Seeds of the committed episodes, in episode order."""
        return [e["seed"] for e in self.episodes]

    def to_json(self) -> str:
        data = asdict(self)
        data["stats"] = {k: v.to_dict() for k, v in self.stats.items()}
        data["num_episodes"] = self.num_episodes
        data["num_frames"] = self.num_frames
        return json.dumps(data, indent=1, allow_nan=False)

    @classmethod
    def from_json(cls, text: str | bytes, source: str = "meta.json") -> DatasetMeta:
        """The index of a ``meta.json`` text, every field checked (see :func:`check_index`).

        Raises:
            fovit.files.UntrustedFileError: (a ValueError) not JSON within the reader's limits,
                not a fovit-episodes index, or a field of the wrong type, out of bounds or naming
                a file outside ``episodes/``; the message names ``source`` and the field.
        """
        data = parse_json(text, source, allow_nan=False)
        if not isinstance(data, dict) or data.get("format") != FORMAT_NAME:
            found = data.get("format") if isinstance(data, dict) else type(data).__name__
            raise UntrustedFileError(
                source, f"{source} is not a {FORMAT_NAME} index (format={found!r})"
            )
        if data.get("version") != FORMAT_VERSION:
            raise UntrustedFileError(
                source,
                f"{source} has format version {data.get('version')!r}; this code reads "
                f"version {FORMAT_VERSION}",
            )
        data.pop("num_episodes", None)
        data.pop("num_frames", None)
        check_index(data, source)
        data["stats"] = {k: RunningStats.from_dict(v) for k, v in data.get("stats", {}).items()}
        return cls(**data)


def _bad(source: str, where: str, expected: str, value: Any) -> UntrustedFileError:
    shown = repr(value)
    shown = shown if len(shown) <= 80 else shown[:77] + "..."
    return UntrustedFileError(source, f"{source}: {where} must be {expected}, got {shown}")


def _int_in(value: Any, low: int, high: int, source: str, where: str) -> int:
    if isinstance(value, bool) or not isinstance(value, int) or not low <= value <= high:
        raise _bad(source, where, f"an int in [{low}, {high}]", value)
    return value


def _check_features(features: Any, source: str) -> None:
    if not isinstance(features, dict):
        raise _bad(source, "features", "an object", features)
    for key, feature in features.items():
        where = f"features[{key!r}]"
        if not isinstance(feature, dict) or not isinstance(feature.get("dtype"), str):
            raise _bad(source, where, 'an object with "dtype" and "shape"', feature)
        shape = feature.get("shape")
        if not isinstance(shape, list) or len(shape) > 4:
            raise _bad(source, f"{where}.shape", "a list of at most 4 ints", shape)
        high = MAX_IMAGE_SIDE if key == IMAGE_KEY else MAX_VECTOR_DIM
        for side in shape:
            _int_in(side, 1, high, source, f"{where}.shape")
    if IMAGE_KEY in features:
        shape = features[IMAGE_KEY]["shape"]
        if len(shape) != 3 or shape[2] != 3:
            raise _bad(source, f"features[{IMAGE_KEY!r}].shape", "[H, W, 3]", shape)


def _check_episode(entry: Any, position: int, source: str) -> None:
    where = f"episodes[{position}]"
    if not isinstance(entry, dict):
        raise _bad(source, where, "an object", entry)
    if entry.get("episode_index") != position or isinstance(entry.get("episode_index"), bool):
        raise _bad(source, f"{where}.episode_index", str(position), entry.get("episode_index"))
    episode_name(entry.get("file"), f"{source}: {where}.file")
    size = _int_in(entry.get("bytes"), 1, MAX_EPISODE_BYTES, source, f"{where}.bytes")
    # every frame takes bytes of the file (its state alone takes more than one): a frame count
    # beyond the file's size is a lie, refused before anything is allocated for it
    _int_in(entry.get("num_frames"), 1, size, source, f"{where}.num_frames (<= its bytes)")
    digest = entry.get("sha256")
    if not isinstance(digest, str) or len(digest) != 64 or set(digest) - set("0123456789abcdef"):
        raise _bad(source, f"{where}.sha256", "64 hex digits", digest)


def check_index(data: dict[str, Any], source: str = "meta.json") -> None:
    """Check the fields of a parsed ``meta.json`` before anything trusts them.

    Types and bounds of ``task``, ``fps`` (in (0, 1000]), ``image_codec``, ``features`` (image
    sides <= 8192, vectors <= 4096 values), ``episodes`` (each: its position as
    ``episode_index``, a plain file name inside ``episodes/``, ``bytes``, ``num_frames`` <= bytes
    and a SHA-256), ``discarded``, ``stats`` and ``info``; keys that are no field are named.

    Raises:
        fovit.files.UntrustedFileError: naming ``source`` and the first bad field.
    """
    known = {f.name for f in fields(DatasetMeta)}
    unknown = sorted(set(data) - known)
    if unknown:
        raise UntrustedFileError(
            source, f"{source} holds unknown fields {unknown} (known: {sorted(known)})"
        )
    task = data.get("task")
    if not isinstance(task, str) or not task or len(task) > 256:
        raise _bad(source, "task", "a non-empty name of at most 256 characters", task)
    fps = data.get("fps")
    if isinstance(fps, bool) or not isinstance(fps, (int, float)) or not 0 < fps <= MAX_FPS:
        raise _bad(source, "fps", f"a number in (0, {MAX_FPS:g}]", fps)
    if data.get("image_codec", "png") not in IMAGE_CODECS:
        raise _bad(source, "image_codec", f"one of {list(IMAGE_CODECS)}", data.get("image_codec"))
    _check_features(data.get("features", {}), source)
    episodes = data.get("episodes", [])
    if not isinstance(episodes, list):
        raise _bad(source, "episodes", "a list", episodes)
    for position, entry in enumerate(episodes):
        _check_episode(entry, position, source)
    for name in ("discarded",):
        value = data.get(name, [])
        if not isinstance(value, list) or not all(isinstance(v, dict) for v in value):
            raise _bad(source, name, "a list of objects", value)
    if not isinstance(data.get("info", {}), dict):
        raise _bad(source, "info", "an object", data.get("info"))
    stats = data.get("stats", {})
    if not isinstance(stats, dict):
        raise _bad(source, "stats", "an object", stats)
    for key, value in stats.items():
        where = f"stats[{key!r}]"
        if not isinstance(value, dict):
            raise _bad(source, where, "an object", value)
        _int_in(value.get("count"), 0, 2**62, source, f"{where}.count")
        lengths = set()
        for name in ("mean", "m2", "min", "max"):
            column = value.get(name)
            if (
                not isinstance(column, list)
                or len(column) > MAX_VECTOR_DIM
                or not all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in column)
            ):
                raise _bad(source, f"{where}.{name}", "a list of numbers", column)
            lengths.add(len(column))
        if len(lengths) != 1:
            raise _bad(source, where, "mean, m2, min and max of one length", value)


def episode_name(file: Any, where: str = "an episode's file") -> str:
    """The file name of an episode index entry's ``file``: ``episodes/NAME`` with a plain NAME.

    Raises:
        fovit.files.UntrustedFileError: anything else (an absolute path, ``..``, a sub-folder, a
            path into another dataset).
    """
    prefix = EPISODES_DIR + "/"
    name = file[len(prefix) :] if isinstance(file, str) and file.startswith(prefix) else None
    if not name or "/" in name or "\\" in name or name in (".", "..") or "\0" in name:
        raise UntrustedFileError(
            str(file),
            f"{where} is {file!r}: expected a plain file name inside {EPISODES_DIR}/ "
            f"(e.g. {episode_file_name(0)!r})",
        )
    return name


def episode_path(root: str | os.PathLike, entry: dict[str, Any]) -> Path:
    """Where an index entry's episode file is: inside ``root/episodes/``, links resolved.

    Raises:
        fovit.files.UntrustedFileError: ``entry["file"]`` is not a plain name inside
            ``episodes/``, or it is a link that leads elsewhere.
    """
    name = episode_name(entry.get("file"), f"episode {entry.get('episode_index')}'s file")
    return inside_root(Path(root) / EPISODES_DIR, name, f"episode file {entry.get('file')!r}")


def workcell_version(record: DatasetMeta | dict[str, Any]) -> int:
    """The simulator workcell version of a dataset or of one of its episodes.

    Args:
        record: a dataset's ``DatasetMeta`` (reads ``info``) or an episode's index entry.

    Returns:
        The stored version, or ``UNVERSIONED_WORKCELL`` (1) when none is stored: the dataset was
        recorded before versions were stored.

    Raises:
        ValueError: the stored value is not an int >= 1.
    """
    values = record.info if isinstance(record, DatasetMeta) else record
    version = values.get(WORKCELL_VERSION_KEY, UNVERSIONED_WORKCELL)
    if isinstance(version, bool) or not isinstance(version, int) or version < 1:
        raise ValueError(f"{WORKCELL_VERSION_KEY} must be an int >= 1, got {version!r}")
    return version


def read_meta(root: str | os.PathLike) -> DatasetMeta:
    """Read ``root/meta.json``.

    Raises:
        FileNotFoundError: if ``root`` holds no dataset.
        ValueError: if the index is not a readable fovit-episodes index.
    """
    path = Path(root) / META_FILE
    if not path.exists():
        raise FileNotFoundError(f"no dataset at {Path(root)} (missing {META_FILE})")
    with open_regular(path, f"a dataset index ({META_FILE})") as stream:
        data = stream.read(MAX_JSON_BYTES + 1)
    return DatasetMeta.from_json(data, source=str(path))


def write_meta(root: str | os.PathLike, meta: DatasetMeta) -> None:
    """Atomically replace ``root/meta.json``."""
    from fovit.utils import atomic_write_text

    atomic_write_text(meta.to_json(), Path(root) / META_FILE)


# -- episode files ---------------------------------------------------------------------------------


def _encode_image(image: np.ndarray, codec: str, jpeg_quality: int) -> bytes:
    import cv2

    bgr = np.ascontiguousarray(image[..., ::-1])
    if codec == "png":
        ok, data = cv2.imencode(".png", bgr, [cv2.IMWRITE_PNG_COMPRESSION, 3])
    else:
        ok, data = cv2.imencode(".jpg", bgr, [cv2.IMWRITE_JPEG_QUALITY, jpeg_quality])
    if not ok:
        raise ValueError(f"opencv could not encode a {image.shape} image as {codec}")
    return data.tobytes()


def encode_episode(
    frames: dict[str, np.ndarray],
    episode_meta: dict[str, Any],
    image_codec: str = "png",
    jpeg_quality: int = 95,
) -> bytes:
    """Serialise one episode to the bytes of its ``.npz`` file.

    Args:
        frames: the per-frame arrays under the keys in the module docstring, images as (T, H, W, 3)
            uint8 RGB.
        episode_meta: JSON-serialisable metadata stored inside the file.
        image_codec: "png" (lossless), "jpeg" or "raw".
        jpeg_quality: 1..100, for "jpeg".
    """
    if image_codec not in IMAGE_CODECS:
        raise ValueError(f"image_codec must be one of {IMAGE_CODECS}, got {image_codec!r}")
    arrays = {k: v for k, v in frames.items() if k != IMAGE_KEY}
    images = frames[IMAGE_KEY]
    if image_codec == "raw":
        arrays[IMAGE_KEY] = images
    else:
        encoded = [_encode_image(image, image_codec, jpeg_quality) for image in images]
        offsets = np.zeros(len(encoded) + 1, dtype=np.int64)
        offsets[1:] = np.cumsum([len(e) for e in encoded])
        arrays[IMAGE_KEY + ENCODED_SUFFIX] = np.frombuffer(b"".join(encoded), dtype=np.uint8)
        arrays[IMAGE_KEY + OFFSETS_SUFFIX] = offsets
    episode_meta = {
        **episode_meta,
        "image_codec": image_codec,
        "content_sha256": content_sha256(arrays),
    }
    arrays[EPISODE_META_KEY] = np.frombuffer(
        json.dumps(episode_meta, allow_nan=False).encode("utf-8"), dtype=np.uint8
    )
    buffer = io.BytesIO()
    np.savez(buffer, **arrays)
    return buffer.getvalue()


def _check_offsets(path: Path, encoded: np.ndarray, offsets: np.ndarray, count: int) -> None:
    if encoded.dtype != np.uint8 or encoded.ndim != 1:
        raise CorruptEpisodeError(path, f"encoded images are {encoded.dtype} {encoded.shape}")
    if offsets.shape != (count + 1,) or offsets[0] != 0 or offsets[-1] != encoded.size:
        raise CorruptEpisodeError(path, f"image offsets do not span the {encoded.size} image bytes")
    if np.any(np.diff(offsets) <= 0):
        raise CorruptEpisodeError(path, "image offsets are not increasing")


def _decode_images(
    path: Path, encoded: np.ndarray, offsets: np.ndarray, count: int, shape: tuple[int, ...] | None
) -> np.ndarray:
    import cv2

    images = None
    for i in range(count):
        data = encoded[offsets[i] : offsets[i + 1]]
        declared = image_header_size(data)
        wanted = tuple(shape[:2]) if shape is not None else None
        if declared is not None and (
            (wanted is not None and declared != wanted) or max(declared) > MAX_IMAGE_SIDE
        ):
            expected = f"{wanted[0]}x{wanted[1]}" if wanted else f"at most {MAX_IMAGE_SIDE}"
            raise CorruptEpisodeError(
                path,
                f"frame {i}: its image header declares {declared[0]}x{declared[1]} pixels, "
                f"expected {expected} (not decoded)",
            )
        bgr = cv2.imdecode(data, cv2.IMREAD_COLOR)
        if bgr is None:
            raise CorruptEpisodeError(path, f"frame {i}: image bytes do not decode")
        if images is None:
            images = np.empty((count, *bgr.shape), dtype=np.uint8)
            if shape is not None and tuple(bgr.shape) != tuple(shape):
                raise CorruptEpisodeError(path, f"images are {bgr.shape}, expected {shape}")
        elif bgr.shape != images.shape[1:]:
            raise CorruptEpisodeError(
                path, f"frame {i}: image is {bgr.shape}, not {images.shape[1:]}"
            )
        images[i] = bgr[..., ::-1]
    assert images is not None
    return images


def decode_episode(
    data: bytes | os.PathLike | str,
    path: str | os.PathLike = "<bytes>",
    features: dict[str, dict[str, Any]] | None = None,
    num_frames: int | None = None,
    decode_images: bool = True,
) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
    """Parse and validate one episode file.

    Args:
        data: the file's bytes, or its path.
        path: the file name used in error messages.
        features: expected per-frame shapes/dtypes (from the index); None checks consistency only.
        num_frames: expected frame count (from the index).
        decode_images: decode images into (T, H, W, 3) uint8; False leaves the encoded bytes
            (``IMAGE_KEY + ".encoded"`` / ``".offsets"``) in the result.

    Returns:
        (frames, episode_meta): the per-frame arrays by key, and the metadata stored in the file.

    Raises:
        CorruptEpisodeError: on any structural problem, naming ``path``.
    """
    path = Path(path)
    source = io.BytesIO(data) if isinstance(data, bytes | bytearray) else data
    try:
        with np.load(source, allow_pickle=False) as archive:
            arrays = {k: archive[k] for k in archive.files}
    except (zipfile.BadZipFile, ValueError, EOFError, OSError, KeyError) as error:
        raise CorruptEpisodeError(
            path, f"unreadable npz ({type(error).__name__}: {error})"
        ) from error
    if EPISODE_META_KEY not in arrays:
        raise CorruptEpisodeError(path, f"missing key {EPISODE_META_KEY!r}")
    try:
        episode_meta = parse_json(arrays.pop(EPISODE_META_KEY).tobytes(), path, allow_nan=False)
    except UntrustedFileError as error:
        raise CorruptEpisodeError(path, f"episode_meta cannot be read ({error})") from error
    if not isinstance(episode_meta, dict):
        raise CorruptEpisodeError(path, "episode_meta is not a JSON object")

    required = [*VECTOR_DTYPES, STAGE_KEY, FRAME_INDEX_KEY, TIMESTAMP_KEY]
    encoded = IMAGE_KEY + ENCODED_SUFFIX in arrays
    required += [IMAGE_KEY + ENCODED_SUFFIX, IMAGE_KEY + OFFSETS_SUFFIX] if encoded else [IMAGE_KEY]
    missing = [k for k in required if k not in arrays]
    if missing:
        raise CorruptEpisodeError(path, f"missing keys {missing}")
    count = len(arrays[STATE_KEY])
    expected = num_frames if num_frames is not None else episode_meta.get("num_frames", count)
    if count != expected or count == 0:
        raise CorruptEpisodeError(path, f"{count} frames of state, expected {expected}")
    for key in [*VECTOR_DTYPES, STAGE_KEY, FRAME_INDEX_KEY, TIMESTAMP_KEY]:
        array = arrays[key]
        if len(array) != count:
            raise CorruptEpisodeError(path, f"{key!r} has {len(array)} frames, state has {count}")
        if features and key in features and list(array.shape[1:]) != list(features[key]["shape"]):
            raise CorruptEpisodeError(
                path,
                f"{key!r} frames are {array.shape[1:]}, expected {tuple(features[key]['shape'])}",
            )
        if key in VECTOR_DTYPES and not np.all(np.isfinite(array)):
            raise CorruptEpisodeError(path, f"{key!r} holds NaN or inf")
    if not np.array_equal(arrays[FRAME_INDEX_KEY], np.arange(count)):
        raise CorruptEpisodeError(path, "frame_index is not 0 .. T-1")

    image_shape = (
        tuple(features[IMAGE_KEY]["shape"]) if features and IMAGE_KEY in features else None
    )
    if not encoded:
        images = arrays[IMAGE_KEY]
        if images.dtype != np.uint8 or images.ndim != 4 or len(images) != count:
            raise CorruptEpisodeError(path, f"raw images are {images.dtype} {images.shape}")
        if image_shape is not None and images.shape[1:] != image_shape:
            raise CorruptEpisodeError(
                path, f"images are {images.shape[1:]}, expected {image_shape}"
            )
    else:
        _check_offsets(
            path, arrays[IMAGE_KEY + ENCODED_SUFFIX], arrays[IMAGE_KEY + OFFSETS_SUFFIX], count
        )
    if encoded and decode_images:
        arrays[IMAGE_KEY] = _decode_images(
            path,
            arrays.pop(IMAGE_KEY + ENCODED_SUFFIX),
            arrays.pop(IMAGE_KEY + OFFSETS_SUFFIX),
            count,
            image_shape,
        )
    return arrays, episode_meta


def _entry(meta: DatasetMeta, episode_index: int) -> dict[str, Any]:
    if not 0 <= episode_index < meta.num_episodes:
        raise IndexError(
            f"episode_index {episode_index} out of range: the dataset has {meta.num_episodes}"
        )
    return meta.episodes[episode_index]


def load_episode(
    root: str | os.PathLike,
    episode_index: int,
    *,
    meta: DatasetMeta | None = None,
    verify: bool = True,
    decode_images: bool = True,
) -> dict[str, np.ndarray]:
    """Load one committed episode, checked against the index.

    Args:
        root: dataset directory.
        episode_index: 0 .. num_episodes - 1.
        meta: the index, if already read.
        verify: compare the file's SHA-256 with the index (cheap; leave on).
        decode_images: see :func:`decode_episode`.

    Returns:
        The per-frame arrays by key (see the module docstring).

    Raises:
        CorruptEpisodeError: missing, truncated, modified or malformed file.
    """
    root = Path(root)
    meta = meta or read_meta(root)
    entry = _entry(meta, episode_index)
    data = read_episode_file(root, entry)
    path = root / entry["file"]
    if verify and sha256_bytes(data) != entry["sha256"]:
        raise CorruptEpisodeError(path, "SHA-256 differs from the index (file modified or damaged)")
    frames, _ = decode_episode(
        data, path, meta.features, int(entry["num_frames"]), decode_images=decode_images
    )
    return frames


def read_episode_file(root: str | os.PathLike, entry: dict[str, Any]) -> bytes:
    """The bytes of an index entry's episode file, read only if it is a regular file inside
    ``root/episodes/`` of the size the index gives (never more than that is read).

    Raises:
        CorruptEpisodeError: a file outside ``episodes/``, missing, not a regular file, or of
            another size than the index says.
    """
    path = Path(root) / str(entry.get("file"))
    try:
        path = episode_path(root, entry)
        with open_regular(path, "an episode file (.npz)") as stream:
            data = stream.read(int(entry["bytes"]) + 1)
    except FileNotFoundError as error:
        raise CorruptEpisodeError(path, "file is missing") from error
    except UntrustedFileError as error:
        raise CorruptEpisodeError(path, str(error)) from error
    if len(data) != entry["bytes"]:
        size = f"more than {entry['bytes']}" if len(data) > entry["bytes"] else str(len(data))
        raise CorruptEpisodeError(
            path, f"{size} bytes, the index says {entry['bytes']} (truncated or replaced?)"
        )
    return data


def verify_dataset(
    root: str | os.PathLike, decode_images: bool = True
) -> list[CorruptEpisodeError]:
    """Check every episode of a dataset; returns the problems found (empty when all is well)."""
    meta = read_meta(root)
    problems = []
    for index in range(meta.num_episodes):
        try:
            load_episode(root, index, meta=meta, decode_images=decode_images)
        except CorruptEpisodeError as error:
            problems.append(error)
    return problems


def features_of(frames: dict[str, np.ndarray]) -> dict[str, dict[str, Any]]:
    """Per-frame dtype and shape of each array (the index's ``features``)."""
    return {
        key: {"dtype": str(array.dtype), "shape": list(array.shape[1:])}
        for key, array in frames.items()
    }


def finite_float(value: float, name: str) -> float:
    """``value`` as a float, or a ValueError naming ``name`` (strings and bools are refused)."""
    if isinstance(value, str | bytes | bool | np.bool_):
        raise TypeError(f"{name} must be a number, got {type(value).__name__} {value!r}")
    try:
        number = float(value)
    except (TypeError, ValueError) as error:
        raise TypeError(f"{name} must be a number, got {type(value).__name__}") from error
    if not math.isfinite(number):
        raise ValueError(f"{name} must be finite, got {value!r}")
    return number

"""Where things are in a LeRobot dataset root (LeRobot's path templates, versions and file-size
defaults), the error every reader and writer raises, and the small helpers they share.
"""

from __future__ import annotations

import os
import re
import string
from pathlib import Path
from typing import Any

from fovit.files import UntrustedFileError

__all__ = ["CODEBASE_VERSION", "READABLE_VERSIONS", "LeRobotFormatError", "is_lerobot_dataset"]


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


class LeRobotFormatError(UntrustedFileError):
    """A LeRobot dataset (or a file in it) is missing, malformed or inconsistent (a ValueError;
    the command lines print it as one line, exit status 2).

    Attributes:
        path: the offending file or folder.
        reason: what is wrong with it.
    """

    def __init__(self, path: str | os.PathLike, reason: str) -> None:
        super().__init__(path, f"{Path(path)}: {reason}", reason)


def is_lerobot_dataset(root: str | os.PathLike) -> bool:
    """Whether ``root`` looks like a LeRobot dataset (it has ``meta/info.json``)."""
    return (Path(root) / INFO_PATH).is_file()


def require(module: str) -> Any:
    """Import ``module`` (pyarrow, PyAV) on first use; without it, an ImportError that names the
    extra to install."""
    import importlib

    try:
        return importlib.import_module(module)
    except ImportError as error:
        raise ImportError(
            f"LeRobot datasets need {module.split('.')[0]!r}: pip install 'fovit[lerobot]'"
        ) from error


#: The fields each path template of ``info.json`` may use, by codebase version and template.
TEMPLATE_FIELDS = {
    ("v3.0", "data_path"): ("chunk_index", "file_index"),
    ("v3.0", "video_path"): ("video_key", "chunk_index", "file_index"),
    ("v2.1", "data_path"): ("episode_chunk", "episode_index"),
    ("v2.1", "video_path"): ("episode_chunk", "video_key", "episode_index"),
}
# A field's format spec: nothing, or an int's zero-padded width of at most two digits ("03d").
_FORMAT_SPEC = re.compile(r"(0?[1-9]?[0-9]?d?)")
MAX_TEMPLATE_CHARS = 1024


def check_template(template: Any, name: str, version: str, source: Path) -> str:
    """A path template of ``info.json`` (``data_path``, ``video_path``), checked before use.

    Only the fields LeRobot fills in for ``name`` are allowed, each with at most a conversion to
    a zero-padded int of width <= 99 (``{chunk_index:03d}``): no attribute or item access, no
    ``!r``, no width such as ``{chunk_index:>200000000}`` that would build a 200 MB path.

    Raises:
        LeRobotFormatError: naming the template and what is wrong with it.
    """
    allowed = TEMPLATE_FIELDS[(version, name)]
    if not isinstance(template, str) or not template or len(template) > MAX_TEMPLATE_CHARS:
        raise LeRobotFormatError(
            source,
            f"{name} must be a path template of at most {MAX_TEMPLATE_CHARS} characters, got "
            f"{str(template)[:80]!r}",
        )
    try:
        parts = list(string.Formatter().parse(template))
    except ValueError as error:
        reason = f"{name} {template!r} is not a template ({error})"
        raise LeRobotFormatError(source, reason) from None
    for _, field, spec, conversion in parts:
        if field is None:
            continue
        if field not in allowed:
            raise LeRobotFormatError(
                source, f"{name} {template!r} uses {{{field}}}; it may use {list(allowed)}"
            )
        if conversion is not None or not _FORMAT_SPEC.fullmatch(spec or ""):
            raise LeRobotFormatError(
                source,
                f"{name} {template!r}: {{{field}}} has the format {spec!r}; only a zero-padded "
                "width such as '03d' is read",
            )
    return template


def chunk_file(position: int, chunks_size: int) -> dict[str, int]:
    """``chunk_index`` and ``file_index`` of the ``position``-th file, ``chunks_size`` a chunk."""
    return {"chunk_index": position // chunks_size, "file_index": position % chunks_size}


def json_number(value: float) -> int | float:
    """``value`` as an int when it is integral (LeRobot's fps and file sizes are ints)."""
    return int(value) if float(value).is_integer() else float(value)

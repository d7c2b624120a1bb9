"""LeRobotDataset in and out: export a fovit dataset as LeRobot v3.0, read LeRobot v3.0 and v2.1
(``python -m fovit_robot.data.lerobot export|import|keys``, :mod:`~.cli`).

:class:`LeRobotReader` reads a LeRobot root into fovit's per-episode arrays, which
:class:`fovit_robot.data.EpisodeDataset` and ``python -m fovit_robot.train --data`` train on
directly; a :class:`KeyMap` says which LeRobot key feeds which fovit key. pyarrow and PyAV (the
extra ``fovit[lerobot]``) are imported on first use; ``docs/lerobot.md`` describes the layout
written and read.

The package, one idea per module: :mod:`~.layout` (paths, versions, the error),
:mod:`~.keys` (:class:`KeyMap`), :mod:`~.tables` (JSON and parquet files), :mod:`~.stats`
(``meta/stats.json``), :mod:`~.video` (codecs, decoding, writing), :mod:`~.reader`
(:class:`LeRobotReader`), :mod:`~.to_lerobot` (:func:`export_lerobot`), :mod:`~.from_lerobot`
(:func:`import_lerobot`) and :mod:`~.cli` (``main``).
"""

from fovit_robot.data.lerobot.cli import main
from fovit_robot.data.lerobot.from_lerobot import import_lerobot
from fovit_robot.data.lerobot.keys import (
    KeyMap,
    add_key_arguments,
    key_arguments,
    keys_from_args,
)
from fovit_robot.data.lerobot.layout import (
    CODEBASE_VERSION,
    DATA_PATH,
    DEFAULT_CHUNK_SIZE,
    DEFAULT_DATA_FILE_SIZE_IN_MB,
    DEFAULT_TOLERANCE_S,
    DEFAULT_VIDEO_FILE_SIZE_IN_MB,
    EPISODES_PATH,
    INDEX_FEATURES,
    INFO_PATH,
    LEGACY_EPISODES_PATH,
    LEGACY_TASKS_PATH,
    QUANTILES,
    READABLE_VERSIONS,
    STATS_PATH,
    TASKS_PATH,
    VIDEO_PATH,
    LeRobotFormatError,
    is_lerobot_dataset,
)
from fovit_robot.data.lerobot.reader import LeRobotReader
from fovit_robot.data.lerobot.to_lerobot import export_lerobot
from fovit_robot.data.lerobot.video import VIDEO_CODECS, VideoCodec

__all__ = [
    "CODEBASE_VERSION",
    "DATA_PATH",
    "DEFAULT_CHUNK_SIZE",
    "DEFAULT_DATA_FILE_SIZE_IN_MB",
    "DEFAULT_TOLERANCE_S",
    "DEFAULT_VIDEO_FILE_SIZE_IN_MB",
    "EPISODES_PATH",
    "INDEX_FEATURES",
    "INFO_PATH",
    "LEGACY_EPISODES_PATH",
    "LEGACY_TASKS_PATH",
    "QUANTILES",
    "READABLE_VERSIONS",
    "STATS_PATH",
    "TASKS_PATH",
    "VIDEO_CODECS",
    "VIDEO_PATH",
    "KeyMap",
    "LeRobotFormatError",
    "LeRobotReader",
    "VideoCodec",
    "add_key_arguments",
    "export_lerobot",
    "import_lerobot",
    "is_lerobot_dataset",
    "key_arguments",
    "keys_from_args",
    "main",
]

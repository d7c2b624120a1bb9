"""Demonstration data: gaze/frame synchronisation, the episode format, its writer and a torch
Dataset.

Needs no simulator. Submodules load on first use, so ``import fovit_robot.data`` stays cheap (torch
is only imported by :mod:`fovit_robot.data.dataset`).

- :mod:`~fovit_robot.data.sync`: :func:`sync_gaze`, :class:`GazeSynchronizer`.
- :mod:`~fovit_robot.data.format`: on-disk layout, key names, validation, statistics.
- :mod:`~fovit_robot.data.recorder`: :class:`DatasetWriter` (crash-safe, resumable).
- :mod:`~fovit_robot.data.dataset`: :class:`EpisodeDataset` (chunked training samples).
- :mod:`~fovit_robot.data.synthetic`: :func:`make_synthetic_dataset` for tests.
- :mod:`~fovit_robot.data.export`: :func:`export_frames` (left-eye frames as PNG files).
- :mod:`~fovit_robot.data.lerobot`: LeRobotDataset v3.0 export, v3.0 / v2.1 import and reading
  (``python -m fovit_robot.data.lerobot``; needs ``fovit[lerobot]``).
"""

from __future__ import annotations

import importlib
from typing import Any

_EXPORTS = {
    "sync_gaze": "sync",
    "GazeSynchronizer": "sync",
    "GazeSource": "sync",
    "DatasetWriter": "recorder",
    "CorruptEpisodeError": "format",
    "DatasetMeta": "format",
    "read_meta": "format",
    "load_episode": "format",
    "verify_dataset": "format",
    "EpisodeDataset": "dataset",
    "split_episodes": "dataset",
    "read_dataset_meta": "dataset",
    "export_lerobot": "lerobot",
    "import_lerobot": "lerobot",
    "LeRobotReader": "lerobot",
    "LeRobotFormatError": "lerobot",
    "KeyMap": "lerobot",
    "make_synthetic_dataset": "synthetic",
    "export_frames": "export",
}

__all__ = sorted(_EXPORTS)


def __getattr__(name: str) -> Any:
    module = _EXPORTS.get(name)
    if module is None:
        raise AttributeError(f"module 'fovit_robot.data' has no attribute {name!r}")
    return getattr(importlib.import_module(f"{__name__}.{module}"), name)

"""Checks of the environment's options, shared by ``AlohaEnv`` and the recording CLI.

Each returns the value in its canonical form or raises a ``TypeError`` / ``ValueError`` that names
the option, the value and what was expected. No MuJoCo or gymnasium: a command line checks its
arguments with these before it builds anything.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from fovit_robot.sim.layout import CAMERA_NAMES, CONTROL_DT

__all__ = [
    "LIGHTING_MODES",
    "MAX_IMAGE_SIDE",
    "MIN_IMAGE_SIDE",
    "check_bool",
    "check_cameras",
    "check_count",
    "check_image_size",
    "check_int",
    "check_lighting",
    "ticks_per_step",
]

LIGHTING_MODES = ("default", "random")
MIN_IMAGE_SIDE, MAX_IMAGE_SIDE = 8, 4096


def check_bool(value: Any, name: str) -> bool:
    """A bool means a bool (numpy's included): ``"no"`` or ``1`` are refused, not read as true."""
    if not isinstance(value, (bool, np.bool_)):
        raise TypeError(f"{name} must be a bool, got {type(value).__name__} {value!r}")
    return bool(value)


def check_int(value: Any, name: str) -> int:
    """An int, numpy integers included; bools and floats are refused."""
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, (int, np.integer)):
        raise TypeError(f"{name} must be an int, got {type(value).__name__} {value!r}")
    return int(value)


def check_count(value: Any, name: str, minimum: int) -> int:
    """An int (see :func:`check_int`) of at least ``minimum``."""
    value = check_int(value, name)
    if value < minimum:
        raise ValueError(f"{name} must be >= {minimum}, got {value}")
    return value


def check_lighting(lighting: Any) -> str:
    if not isinstance(lighting, str) or lighting not in LIGHTING_MODES:
        raise ValueError(f"lighting must be one of {LIGHTING_MODES}, got {lighting!r}")
    return lighting


def check_cameras(cameras: Any) -> tuple[str, ...]:
    if isinstance(cameras, str):
        cameras = (cameras,)
    if not isinstance(cameras, (tuple, list)):
        raise TypeError(f"cameras must be a tuple of camera names, got {cameras!r}")
    for camera in cameras:
        if not isinstance(camera, str) or camera not in CAMERA_NAMES:
            raise ValueError(f"unknown camera {camera!r}; known cameras: {', '.join(CAMERA_NAMES)}")
    return tuple(dict.fromkeys(cameras))


def check_image_size(image_size: Any) -> tuple[int, int]:
    """``image_size`` as ``(height, width)`` ints in [8, 4096], or a ValueError/TypeError.

    Shared by the env and the recording CLI, which checks it before writing anything.
    """
    if isinstance(image_size, (str, bytes)) or not isinstance(image_size, (tuple, list)):
        raise TypeError(f"image_size must be (height, width), got {image_size!r}")
    if len(image_size) != 2:
        raise ValueError(f"image_size must be (height, width), got {image_size!r}")
    height, width = (check_int(v, "image_size") for v in image_size)
    if not (
        MIN_IMAGE_SIDE <= height <= MAX_IMAGE_SIDE and MIN_IMAGE_SIDE <= width <= MAX_IMAGE_SIDE
    ):
        raise ValueError(
            f"image_size must be between {MIN_IMAGE_SIDE} and {MAX_IMAGE_SIDE} pixels per side, "
            f"got {tuple(image_size)}"
        )
    return height, width


def ticks_per_step(fps: Any) -> int:
    try:
        fps = float(fps)
    except (TypeError, ValueError):
        raise ValueError(f"fps must be a number, got {fps!r}") from None
    if not fps > 0 or not math.isfinite(fps):
        raise ValueError(f"fps must be positive, got {fps}")
    ticks = round(1.0 / (fps * CONTROL_DT))
    if ticks < 1 or abs(ticks * CONTROL_DT * fps - 1.0) > 0.01:
        raise ValueError(
            f"fps must be 25 Hz divided by a whole number of 0.04 s control ticks "
            f"(25, 12.5, 8.33, 6.25, ...), got {fps}"
        )
    return ticks

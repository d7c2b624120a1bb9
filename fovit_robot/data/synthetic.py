"""Synthetic recorded datasets for tests and tiny training runs (no simulator needed).

Each episode has smooth joint trajectories, an action that leads the state by one frame, a gaze that
wanders smoothly over the image, and images showing a coloured square exactly where the gaze points,
so a gaze predictor or a foveated policy has something real to learn.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from fovit_robot.data.recorder import DatasetWriter
from fovit_robot.sim.layout import ACTION_SLICES, HOME_ACTION
from fovit_robot.vocab import FRAME_FIELDS, UPSTREAM_FPS

__all__ = ["make_synthetic_dataset", "gaze_to_pixel", "synthetic_episode"]

# The AV-ALOHA home pose (grippers open), around which the joints wander.
HOME_STATE = np.array(HOME_ACTION, dtype=np.float32)
GRIPPER_DIMS = (ACTION_SLICES["left_gripper"].start, ACTION_SLICES["right_gripper"].start)
SQUARE_COLOR = (230, 40, 40)  # RGB


def gaze_to_pixel(gaze: np.ndarray, image_size: tuple[int, int]) -> np.ndarray:
    """Gaze (..., 2) in [-1, 1] -> continuous pixel coordinates (..., 2) as (u, v) = (column, row).

    (-1, -1) is the top-left corner of the top-left pixel, (1, 1) the bottom-right corner of the
    bottom-right one: u = (x + 1) / 2 * W, v = (y + 1) / 2 * H.
    """
    height, width = image_size
    gaze = np.asarray(gaze, dtype=np.float64)
    return np.stack([(gaze[..., 0] + 1) / 2 * width, (gaze[..., 1] + 1) / 2 * height], axis=-1)


def synthetic_episode(
    frames: int, image_size: tuple[int, int], rng: np.random.Generator, state_dim: int = 21
) -> dict[str, np.ndarray]:
    """Arrays of one synthetic episode.

    Returns:
        "image" (T, H, W, 3) uint8, "state" (T, S), "action" (T, S), "gaze" (T, 2),
        "gaze_right" (T, 2) float32, "stage" (T,) int (0 .. 4, reaching 4 on the last frame).
    """
    height, width = image_size
    t = np.arange(frames, dtype=np.float64)[:, None]
    home = np.resize(HOME_STATE, state_dim).astype(np.float64)
    amplitude = rng.uniform(0.1, 0.4, (2, state_dim))
    frequency = rng.uniform(0.02, 0.08, (2, state_dim)) * 2 * np.pi
    phase = rng.uniform(0, 2 * np.pi, (2, state_dim))
    # One extra step so that action[t] = state[t + 1] (an absolute target one frame ahead).
    tt = np.arange(frames + 1, dtype=np.float64)[:, None]
    path = home + sum(amplitude[i] * np.sin(frequency[i] * tt + phase[i]) for i in range(2))
    for dim in GRIPPER_DIMS:
        if dim < state_dim:
            path[:, dim] = 0.5 + 0.5 * np.cos(frequency[0, dim] * tt[:, 0] + phase[0, dim])
    state, action = path[:-1], path[1:]

    gaze_frequency = rng.uniform(0.05, 0.12, 2) * 2 * np.pi
    gaze_phase = rng.uniform(0, 2 * np.pi, 2)
    gaze = 0.7 * np.sin(gaze_frequency * t + gaze_phase)
    gaze_right = gaze + np.array([-0.04, 0.0])  # the right eye sees the target a little to the left

    background = rng.uniform(60, 140, 3)
    rows = np.linspace(0.0, 1.0, height)[:, None, None]
    cols = np.linspace(0.0, 1.0, width)[None, :, None]
    base = np.clip(background + 50 * rows - 30 * cols, 0, 255).astype(np.uint8)
    half = max(2, round(min(height, width) * 0.05))
    centres = np.round(gaze_to_pixel(gaze, image_size) - 0.5).astype(int)  # pixel containing gaze
    images = np.repeat(base[None], frames, axis=0)
    for k, (u, v) in enumerate(centres):
        images[k, max(v - half, 0) : v + half + 1, max(u - half, 0) : u + half + 1] = SQUARE_COLOR
    stage = np.minimum(np.arange(frames) * 5 // max(frames - 1, 1), 4)
    return {
        "image": images,
        "state": state.astype(np.float32),
        "action": action.astype(np.float32),
        "gaze": gaze.astype(np.float32),
        "gaze_right": gaze_right.astype(np.float32),
        "stage": stage,
    }


def make_synthetic_dataset(
    root: str | os.PathLike,
    episodes: int = 4,
    frames: int = 30,
    image_size: tuple[int, int] = (240, 320),
    seed: int = 0,
    *,
    task: str = "synthetic",
    fps: float = UPSTREAM_FPS,
    state_dim: int = 21,
    image_codec: str = "png",
    frames_jitter: int = 0,
) -> Path:
    """Write a synthetic dataset with the real :class:`DatasetWriter`.

    Args:
        root: output directory (must not hold a dataset yet).
        episodes: number of episodes (seeds ``seed .. seed + episodes - 1``).
        frames: frames per episode.
        image_size: (H, W) of the images.
        seed: first episode's seed; episode i is generated from seed + i.
        task, fps, state_dim, image_codec: as in :class:`DatasetWriter`.
        frames_jitter: episode i has ``frames + U{-j, j}`` frames (at least 1), for unequal lengths.

    Returns:
        ``root`` as a Path.
    """
    if episodes < 1 or frames < 1:
        raise ValueError(f"episodes and frames must be >= 1, got {episodes} and {frames}")
    with DatasetWriter(
        root,
        task=task,
        fps=fps,
        image_codec=image_codec,
        info={"synthetic": True},
        workcell_version=None,  # drawn here, not rendered by the simulator
    ) as writer:
        for i in range(episodes):
            rng = np.random.default_rng(seed + i)
            length = max(1, frames + int(rng.integers(-frames_jitter, frames_jitter + 1)))
            arrays = synthetic_episode(length, image_size, rng, state_dim)
            writer.start_episode(seed + i)
            for k in range(length):
                writer.add_frame(**{field: arrays[field][k] for field in FRAME_FIELDS})
            writer.end_episode(success=True)
    return Path(root)

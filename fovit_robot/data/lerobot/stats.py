"""LeRobot's ``meta/stats.json`` statistics: min, max, mean, std, count and quantiles per vector
feature, exact per-channel statistics of the images (from a histogram of every pixel).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from fovit_robot.data.lerobot.layout import (
    QUANTILES,
)


def vector_stats(values: np.ndarray) -> dict[str, np.ndarray]:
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


def image_histogram(images: np.ndarray) -> np.ndarray:
    """(3, 256) counts of each uint8 value per RGB channel over (T, H, W, 3) images."""
    return np.stack([np.bincount(images[..., c].ravel(), minlength=256) for c in range(3)])


def image_stats(histogram: np.ndarray, frames: int) -> dict[str, np.ndarray]:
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


def stats_to_json(stats: dict[str, dict[str, np.ndarray]]) -> dict[str, dict[str, Any]]:
    return {key: {name: value.tolist() for name, value in s.items()} for key, s in stats.items()}

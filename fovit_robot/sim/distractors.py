"""Distractor objects and the seeded rejection sampler that places them.

Three small objects (a yellow box 3x3x2 cm, a magenta cylinder r 1.5 cm x 2 cm, a cyan ellipsoid
4x4x2 cm) are part of every task's model. Without distractors they are parked under the table with
collisions and gravity off; with distractors they are placed on the table in the task's region:

* every distractor centre is at least ``min_distance`` (0.08 m, 0.1 m for ThreadNeedle) from every
  other distractor centre and from every task object's centre (the upstream rule), and
* every distractor's bounding circle keeps ``clearance`` (1 cm) from every task object's footprint
  rectangle, so long objects (the 34 cm stick, the 12 cm peg) are never overlapped either;
* each gets a uniformly random yaw.

Sampling uses only the ``numpy.random.Generator`` it is given.
"""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET
from dataclasses import dataclass

import numpy as np

from fovit_robot.sim.mjcf import sub


@dataclass(frozen=True)
class Distractor:
    """One distractor: MJCF geom type, size (MuJoCo convention), colour and footprint radius."""

    name: str
    geom_type: str
    size: tuple[float, ...]
    rgba: tuple[float, float, float, float]
    half_height: float
    radius: float  # radius of a circle containing the footprint at any yaw


DISTRACTORS = (
    Distractor(
        "distractor_box",
        "box",
        (0.015, 0.015, 0.01),
        (1, 1, 0, 1),
        0.01,
        math.hypot(0.015, 0.015),
    ),
    Distractor("distractor_cylinder", "cylinder", (0.015, 0.01), (1, 0, 1, 1), 0.01, 0.015),
    Distractor("distractor_ellipsoid", "ellipsoid", (0.02, 0.02, 0.01), (0, 1, 1, 1), 0.01, 0.02),
)
PARKED_POSITION = (0.0, 0.0, -0.5)  # under the table, out of every camera's view


@dataclass(frozen=True)
class Footprint:
    """Axis-aligned rectangle on the table occupied by a task object: centre (x, y), half sizes."""

    center: tuple[float, float]
    half_size: tuple[float, float]

    def distance(self, points: np.ndarray) -> np.ndarray:
        """Distance from each point (N, 2) to the rectangle (0 inside): (N,)."""
        delta = np.abs(points - np.asarray(self.center)) - np.asarray(self.half_size)
        return np.linalg.norm(np.maximum(delta, 0.0), axis=-1)


def add_distractors(worldbody: ET.Element) -> None:
    """Add the three distractor bodies (free joints, parked) to the MJCF world body."""
    for d in DISTRACTORS:
        body = sub(worldbody, "body", name=d.name, pos=PARKED_POSITION)
        sub(body, "freejoint", name=f"{d.name}_joint")
        sub(
            body,
            "geom",
            name=d.name,
            class_="object",
            type=d.geom_type,
            size=d.size,
            rgba=d.rgba,
            mass=0.02,
        )


def sample_distractors(
    rng: np.random.Generator,
    region: tuple[tuple[float, float], tuple[float, float]],
    object_centers: np.ndarray,
    footprints: list[Footprint],
    min_distance: float = 0.08,
    clearance: float = 0.01,
    max_rounds: int = 200,
    batch: int = 64,
) -> tuple[np.ndarray, np.ndarray]:
    """Rejection-sample table positions and yaws for the distractors.

    Args:
        rng: the random generator to draw from.
        region: ((x_min, x_max), (y_min, y_max)) where distractor centres may lie.
        object_centers: (M, 2) xy centres of the task objects that rest on the table.
        footprints: rectangles the distractors' bounding circles must keep ``clearance`` from.
        min_distance: minimum centre distance between distractors and to each object centre.
        clearance: minimum gap between a distractor's bounding circle and any footprint.
        max_rounds: attempts (each of ``batch`` candidates per distractor) before giving up.
        batch: candidates drawn at once.

    Returns:
        positions (K, 3) centres (z = half height) and yaws (K,) in radians, K = len(DISTRACTORS).

    Raises:
        RuntimeError: no valid placement was found (the region is too crowded).
    """
    low = np.array([region[0][0], region[1][0]])
    high = np.array([region[0][1], region[1][1]])
    centers = np.asarray(object_centers, dtype=float).reshape(-1, 2)
    for _ in range(max_rounds):
        placed: list[np.ndarray] = []
        for distractor in DISTRACTORS:
            candidates = rng.uniform(low, high, size=(batch, 2))
            ok = np.ones(batch, dtype=bool)
            for center in [*centers, *placed]:
                ok &= np.linalg.norm(candidates - center, axis=1) >= min_distance
            for footprint in footprints:
                ok &= footprint.distance(candidates) >= distractor.radius + clearance
            if not ok.any():
                break
            placed.append(candidates[np.argmax(ok)])
        if len(placed) == len(DISTRACTORS):
            yaws = rng.uniform(0.0, 2 * np.pi, size=len(DISTRACTORS))
            z = np.array([d.half_height for d in DISTRACTORS])
            return np.column_stack([np.stack(placed), z]), yaws
    raise RuntimeError(
        f"could not place {len(DISTRACTORS)} distractors {min_distance} m apart in region {region} "
        f"around objects at {centers.tolist()} after {max_rounds} rounds"
    )

"""Camera projection and a synthetic, human-like gaze model for scripted demonstrations.

``project`` maps a world point into a camera's image with the pinhole model of
``fovit_robot.vocab`` (``docs/workcell.md``, "Cameras and gaze": MuJoCo cameras look along their
-z axis, image y points up, gaze (-1, -1) is the top-left corner). ``HumanGaze`` turns a
sequence of fixation targets (3-D points, one per task stage) into an eye-tracker-like signal:
the expert asks for the target of the stage it will be in ``lead`` seconds
from now (the eyes lead the hand), the gaze jumps there in a short saccade, holds fixations of a
few hundred milliseconds (each with its own small offset from the target, as real fixations land
near, not on, the point of interest), follows a moving target smoothly in between, and trembles
slightly from sample to sample.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from fovit_robot.sim.layout import EYE_BASELINE, EYE_FOVY
from fovit_robot.vocab import camera_description

__all__ = ["GazeParams", "HumanGaze", "eye_camera", "project"]

#: Rotation from the stereo head's frame (x forward, y left, z up) to a MuJoCo eye camera's frame
#: (columns: camera x = image right = -head y, camera y = image up = head z, camera z = -head x).
HEAD_TO_CAMERA = np.array([[0.0, 0.0, -1.0], [-1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])


def project(point: Any, camera: dict[str, Any]) -> np.ndarray:
    """Normalised image position (2,) of a world point, in [-1, 1] inside the image.

    Args:
        point: (3,) world position.
        camera: a camera description as in the env's ``info["cameras"][name]``: ``position``
            (3,), ``rotation`` (3, 3) with the camera axes as columns, ``f`` (px), ``width`` and
            ``height`` (px); ``cx`` / ``cy`` default to the image centre.

    Returns:
        (x, y) with (-1, -1) the top-left and (1, 1) the bottom-right corner; points behind the
        camera come out as NaN.
    """
    p = np.asarray(point, dtype=np.float64).reshape(3)
    rotation = np.asarray(camera["rotation"], dtype=np.float64).reshape(3, 3)
    p_cam = rotation.T @ (p - np.asarray(camera["position"], dtype=np.float64).reshape(3))
    depth = -p_cam[2]
    if depth <= 1e-9:
        return np.full(2, np.nan)
    width, height = float(camera["width"]), float(camera["height"])
    f = float(camera["f"])
    u = float(camera.get("cx", width / 2)) + f * p_cam[0] / depth
    v = float(camera.get("cy", height / 2)) - f * p_cam[1] / depth
    return np.array([2 * u / width - 1, 2 * v / height - 1])


def eye_camera(
    head_position: np.ndarray,
    head_rotation: np.ndarray,
    eye: str,
    image_size: tuple[int, int] = (240, 320),
) -> dict[str, Any]:
    """Camera description of one eye from the stereo head's pose (e.g. from AV-arm kinematics).

    Gives the same numbers as the env's ``camera_info`` for ``left_eye`` / ``right_eye``, without
    a renderer.

    Args:
        head_position: (3,) world position of the head centre site.
        head_rotation: (3, 3) head frame (x forward, y towards the left eye, z up).
        eye: "left_eye" or "right_eye".
        image_size: (H, W) of the images the gaze refers to.
    """
    if eye not in ("left_eye", "right_eye"):
        raise ValueError(f"eye must be 'left_eye' or 'right_eye', got {eye!r}")
    head_rotation = np.asarray(head_rotation, dtype=np.float64).reshape(3, 3)
    side = 1.0 if eye == "left_eye" else -1.0
    offset = head_rotation @ np.array([0.0, side * EYE_BASELINE / 2, 0.0])
    return camera_description(
        EYE_FOVY,
        image_size,
        np.asarray(head_position, dtype=np.float64).reshape(3) + offset,
        head_rotation @ HEAD_TO_CAMERA,
    )


@dataclass(frozen=True)
class GazeParams:
    """Timing and noise of the synthetic gaze (seconds; normalised image units).

    Attributes:
        lead: range of how far ahead of the hand the eyes move on (drawn per episode).
        fixation: range of fixation durations; a new fixation starts with a small re-fixation
            (a new offset) when one runs out.
        saccade: duration of a saccade between fixation targets.
        offset: standard deviation of each fixation's offset from its target.
        tremor: standard deviation of the sample-to-sample jitter.
    """

    lead: tuple[float, float] = (0.3, 0.5)
    fixation: tuple[float, float] = (0.2, 0.4)
    saccade: float = 0.05
    offset: float = 0.01
    tremor: float = 0.005

    def __post_init__(self) -> None:
        for name in ("lead", "fixation"):
            low, high = getattr(self, name)
            if not 0 <= low <= high:
                raise ValueError(f"{name} must be a range (low, high) with 0 <= low <= high")
        for name in ("saccade", "offset", "tremor"):
            if getattr(self, name) < 0:
                raise ValueError(f"{name} must be >= 0, got {getattr(self, name)}")


class HumanGaze:
    """Fixations, saccades and jitter over a sequence of 3-D fixation targets.

    Call ``reset(rng)`` at the start of an episode, then ``update(t, key, point, cameras)`` once
    per frame with the target the eyes should be on (the expert passes the one of the stage
    ``lead`` seconds ahead). ``key`` names the target: a new key triggers a saccade; the same key
    with a moving ``point`` is followed smoothly.

    Args:
        params: timing and noise (``GazeParams``).
    """

    def __init__(self, params: GazeParams | None = None) -> None:
        self.params = params or GazeParams()
        self.reset(np.random.default_rng(0))

    def reset(self, rng: np.random.Generator) -> None:
        """Start an episode with the given random generator (draws this episode's lead)."""
        self.rng = rng
        self.lead = float(rng.uniform(*self.params.lead))
        self.key: str | None = None
        self.fixation_end = -math.inf
        self.offset = np.zeros(2)
        self.saccade_start = -math.inf
        self.saccade_from: dict[str, np.ndarray] = {}
        self.last: dict[str, np.ndarray] = {}

    def _new_fixation(self, t: float) -> None:
        self.fixation_end = t + float(self.rng.uniform(*self.params.fixation))
        self.offset = self.rng.normal(0.0, self.params.offset, size=2)

    def update(
        self, t: float, key: str, point: Any, cameras: dict[str, dict[str, Any]]
    ) -> dict[str, np.ndarray]:
        """Gaze sample at time ``t`` (s) for each camera in ``cameras``.

        Args:
            t: time since the episode start (s), non-decreasing.
            key: identifier of the current fixation target.
            point: (3,) world position of the target.
            cameras: {name: camera description} (see ``project``), e.g. both eyes.

        Returns:
            {camera name: (2,) gaze in [-1, 1] (clipped), (-1, -1) = top-left}.
        """
        if key != self.key:
            self.saccade_from = dict(self.last)
            self.saccade_start = t
            self.key = key
            self._new_fixation(t)
        elif t >= self.fixation_end:
            self._new_fixation(t)
        tremor = self.rng.normal(0.0, self.params.tremor, size=2)
        progress = 1.0
        if self.params.saccade > 0:
            progress = min(1.0, (t - self.saccade_start) / self.params.saccade)
        out = {}
        for name, camera in cameras.items():
            target = project(point, camera)
            if not np.all(np.isfinite(target)):  # behind the eye: look straight ahead
                target = np.zeros(2)
            gaze = target + self.offset
            start = self.saccade_from.get(name)
            if progress < 1.0 and start is not None:
                gaze = start + (gaze - start) * progress
            out[name] = np.clip(gaze + tremor, -1.0, 1.0)
        self.last = {name: value.copy() for name, value in out.items()}
        return out

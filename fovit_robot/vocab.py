"""The data path's vocabulary: keys, task names, the camera model and the image normalisation.

One place for the names that the simulator, the scripted experts, the recorded datasets, the gaze
predictor and the policies share, so that a key is spelt once:

* the environment's observation keys (the gymnasium convention of the upstream simulator):
  ``agent_pos``, ``environment_state``, ``pixels``;
* the keys of episode arrays and training batches (LeRobot's names):
  ``observation.images.left_eye``, ``observation.state``, ``observation.gaze``, ``action``,
  ``action.gaze``, ``action_is_pad``, ...; and the frame fields (``image``, ``state``, ...)
  that ``DatasetWriter.add_frame`` takes;
* the six task names and the one function that reads a task name (:func:`resolve_task_name`);
* the camera model: pinhole intrinsics from a vertical field of view (:func:`pinhole_intrinsics`)
  and the camera description every projection reads (:func:`camera_description`);
* the image normalisation (``IMAGENET_MEAN`` / ``IMAGENET_STD``, defined in :mod:`fovit.images`).

Importing this module is free (no numpy, torch or MuJoCo): ``IMAGENET_MEAN`` / ``IMAGENET_STD``
are read from :mod:`fovit.images` on first use, so the simulator and the recorder stay light.
The conventions behind these names are written down in ``docs/workcell.md``.
"""

from __future__ import annotations

import math
import re
from typing import Any, NamedTuple

__all__ = [
    "ACTION_DIM",
    "ACTION_GAZE_KEY",
    "ACTION_IS_PAD_KEY",
    "ACTION_KEY",
    "AGENT_POS_KEY",
    "ENVIRONMENT_STATE_KEY",
    "EPISODE_INDEX_KEY",
    "FRAME_FIELDS",
    "FRAME_INDEX_KEY",
    "FRAME_KEYS",
    "GAZE_DIM",
    "GAZE_KEY",
    "GAZE_RIGHT_KEY",
    "IMAGENET_MEAN",  # noqa: F822 (module __getattr__, below)
    "IMAGENET_STD",  # noqa: F822
    "IMAGE_KEY",
    "INDEX_KEY",
    "PIXELS_KEY",
    "STAGE_KEY",
    "STATE_DIM",
    "STATE_KEY",
    "STATS_KEYS",
    "TASK_NAMES",
    "TIMESTAMP_KEY",
    "UNET_GAZE_KEY",
    "UPSTREAM_FPS",
    "Intrinsics",
    "camera_description",
    "pinhole_intrinsics",
    "resolve_task_name",
    "snake_case",
]

# --------------------------------------------------------------------------------------------------
# The environment's observation dict
AGENT_POS_KEY = "agent_pos"  # (21,) joint positions in the action layout
ENVIRONMENT_STATE_KEY = "environment_state"  # (7 * objects,) task object poses
PIXELS_KEY = "pixels"  # {camera name: (H, W, 3) uint8}

# --------------------------------------------------------------------------------------------------
# Episode arrays (per frame, leading T) and training samples / batches (leading B)
IMAGE_KEY = "observation.images.left_eye"
STATE_KEY = "observation.state"
GAZE_KEY = "observation.gaze"
GAZE_RIGHT_KEY = "observation.gaze_right"
#: The frozen gaze UNet's prediction, precomputed per frame for a Fov-UNet policy (optional).
UNET_GAZE_KEY = "observation.gaze_unet"
ACTION_KEY = "action"
#: The left-eye gaze over an action chunk (the extra action dims of Fov-Act).
ACTION_GAZE_KEY = "action.gaze"
#: (K,) bool: True where a chunk runs past its episode's end.
ACTION_IS_PAD_KEY = "action_is_pad"
STAGE_KEY = "stage"
EPISODE_INDEX_KEY = "episode_index"
FRAME_INDEX_KEY = "frame_index"
INDEX_KEY = "index"
TIMESTAMP_KEY = "timestamp"
#: The vectors whose running statistics a dataset keeps (and policies normalise with).
STATS_KEYS = (STATE_KEY, ACTION_KEY, GAZE_KEY, GAZE_RIGHT_KEY)

#: One frame's parts as ``DatasetWriter.add_frame`` takes them, and the episode array of each.
FRAME_KEYS = {
    "image": IMAGE_KEY,
    "state": STATE_KEY,
    "action": ACTION_KEY,
    "gaze": GAZE_KEY,
    "gaze_right": GAZE_RIGHT_KEY,
    "stage": STAGE_KEY,
}
FRAME_FIELDS = tuple(FRAME_KEYS)

#: The robot's joint vector: 21 actuators in the workcell's action order (two 6-joint arms with a
#: gripper each, then the 7-joint active-vision arm; ``sim.layout.ACTUATOR_NAMES``): the size of an
#: ``action`` and, in the same layout, of ``agent_pos`` / ``observation.state``.
ACTION_DIM = 21
STATE_DIM = ACTION_DIM
#: A gaze point: (x, y) in [-1, 1], image left/top at -1.
GAZE_DIM = 2

#: The rate (Hz) demonstrations are trained and policies run at: 25 Hz recordings, every third
#: frame. Task episode limits are counted in steps at this rate.
UPSTREAM_FPS = 25 / 3

# --------------------------------------------------------------------------------------------------
# Task names
#: The six AV-ALOHA simulation tasks, in the upstream benchmark's order.
TASK_NAMES = (
    "CubeTransfer",
    "PegInsertion",
    "SlotInsertion",
    "HookPackage",
    "PourTestTube",
    "ThreadNeedle",
)


def snake_case(task: str) -> str:
    """``"CubeTransfer"`` -> ``"cube_transfer"`` (the other accepted spelling of a task name)."""
    return re.sub(r"(?<!^)(?=[A-Z])", "_", task).lower()


def resolve_task_name(task: str) -> str:
    """The one place task names are read: ``"CubeTransfer"`` or ``"cube_transfer"`` ->
    ``"CubeTransfer"``.

    Every entry point that takes a task (``make``, ``AlohaEnv``, ``experts.get``, the record, train
    and eval CLIs, the benchmarks) goes through here, so all accept both spellings.

    Raises:
        TypeError: ``task`` is not a str.
        ValueError: not one of the six tasks (the message lists both spellings of each).
    """
    if not isinstance(task, str):
        raise TypeError(f"task must be a task name (str), got {type(task).__name__} {task!r}")
    for name in TASK_NAMES:
        if task in (name, snake_case(name)):
            return name
    known = ", ".join(f"{name} ({snake_case(name)})" for name in TASK_NAMES)
    raise ValueError(f"unknown task {task!r}; known tasks: {known}")


# --------------------------------------------------------------------------------------------------
# The camera model
class Intrinsics(NamedTuple):
    """Pinhole intrinsics in pixels: focal lengths and principal point."""

    fx: float
    fy: float
    cx: float
    cy: float


def pinhole_intrinsics(fovy: float, image_size: tuple[int, int]) -> Intrinsics:
    """The intrinsics of a MuJoCo camera with vertical field of view ``fovy`` (degrees).

    MuJoCo's pixels are square and its principal point is the image centre:
    f = (H / 2) / tan(fovy / 2), cx = W / 2, cy = H / 2.

    Args:
        fovy: vertical field of view in degrees.
        image_size: (H, W) in pixels.
    """
    height, width = image_size
    focal = (height / 2) / math.tan(math.radians(fovy) / 2)
    return Intrinsics(focal, focal, width / 2, height / 2)


def camera_description(
    fovy: float, image_size: tuple[int, int], position: Any, rotation: Any
) -> dict[str, Any]:
    """A camera as the env's ``info["cameras"][name]`` and ``experts.gaze.project`` describe it.

    Args:
        fovy: vertical field of view in degrees.
        image_size: (H, W) in pixels.
        position: (3,) world position of the camera.
        rotation: (3, 3) with the camera's x (image right), y (image up) and z axes in world
            coordinates as columns; MuJoCo cameras look along -z.

    Returns:
        ``{"fovy": deg, "f": px, "cx": px, "cy": px, "height": H, "width": W, "position": (3,),
        "rotation": (3, 3)}``.
    """
    intrinsics = pinhole_intrinsics(fovy, image_size)
    height, width = image_size
    return {
        "fovy": fovy,
        "f": intrinsics.fy,
        "cx": intrinsics.cx,
        "cy": intrinsics.cy,
        "height": height,
        "width": width,
        "position": position,
        "rotation": rotation,
    }


# --------------------------------------------------------------------------------------------------
# Image normalisation: fovit's (the core uses them too), read on first use so that importing this
# module does not import torch.
_FROM_FOVIT_IMAGES = ("IMAGENET_MEAN", "IMAGENET_STD")


def __getattr__(name: str) -> Any:
    if name in _FROM_FOVIT_IMAGES:
        from fovit import images

        return getattr(images, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")

"""Which LeRobot feature feeds which fovit array: :class:`KeyMap` and its command-line options."""

from __future__ import annotations

import argparse
from dataclasses import dataclass, replace

from fovit_robot import vocab

__all__ = ["KeyMap", "add_key_arguments", "key_arguments", "keys_from_args"]


@dataclass(frozen=True)
class KeyMap:
    """Which LeRobot feature feeds which fovit array.

    Attributes:
        image: the RGB camera (a "video" or "image" feature); it becomes the left-eye image.
        state: the (S,) joint state.
        action: the (A,) action.
        gaze: the (2,) gaze of that camera in [-1, 1], (-1, -1) the top-left image corner; None
            fills (0, 0), the image centre (for datasets without eye tracking).
        gaze_right: the (2,) right-eye gaze; None fills (0, 0).
        stage: an integer task-stage column; None fills 0. The default ``"stage"`` is used when
            the dataset has it and filled with 0 otherwise; any other name must exist.
    """

    image: str = vocab.IMAGE_KEY
    state: str = vocab.STATE_KEY
    action: str = vocab.ACTION_KEY
    gaze: str | None = vocab.GAZE_KEY
    gaze_right: str | None = vocab.GAZE_RIGHT_KEY
    stage: str | None = vocab.STAGE_KEY

    def to_dict(self) -> dict[str, str | None]:
        return {name: getattr(self, name) for name in vocab.FRAME_FIELDS}


def add_key_arguments(parser: argparse.ArgumentParser) -> None:
    """Add ``--image-key`` ... ``--stage-key`` (a :class:`KeyMap`) to a command line."""
    group = parser.add_argument_group(
        "LeRobot keys", "which LeRobot feature feeds which fovit array (LeRobot datasets only)"
    )
    defaults = KeyMap()
    for name, help_text in (
        ("image", "RGB camera feature used as the left-eye image"),
        ("state", "joint-state feature"),
        ("action", "action feature"),
        ("gaze", "(2,) gaze of that camera in [-1, 1]; 'none' fills the image centre"),
        ("gaze-right", "(2,) right-eye gaze; 'none' fills the image centre"),
        ("stage", "integer task-stage column; 'none' fills 0"),
    ):
        default = getattr(defaults, name.replace("-", "_"))
        group.add_argument(
            f"--{name}-key",
            default=None,
            metavar="KEY",
            help=f"{help_text} (default {default!r})",
        )


def keys_from_args(args: argparse.Namespace) -> KeyMap | None:
    """The :class:`KeyMap` given by :func:`add_key_arguments`'s options; None when none was
    given."""
    given = {}
    for name in vocab.FRAME_FIELDS:
        value = getattr(args, f"{name}_key")
        if value is not None:
            optional = name in ("gaze", "gaze_right", "stage")
            given[name] = None if optional and value.lower() == "none" else value
    return replace(KeyMap(), **given) if given else None


def key_arguments(keys: KeyMap | None) -> dict[str, str]:
    """The options of :func:`add_key_arguments` (by ``dest``: ``image_key`` ...) that give
    ``keys``: those that differ from the default :class:`KeyMap`, None written ``none``
    (:func:`keys_from_args` reads them back)."""
    if keys is None:
        return {}
    defaults = KeyMap()
    return {
        f"{name}_key": "none" if value is None else value
        for name, value in keys.to_dict().items()
        if value != getattr(defaults, name)
    }

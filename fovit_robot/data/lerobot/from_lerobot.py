"""LeRobotDataset v3.0 / v2.1 -> fovit dataset: :func:`import_lerobot`."""

from __future__ import annotations

import os
import warnings
from pathlib import Path

import numpy as np

from fovit_robot import vocab
from fovit_robot.data.lerobot.keys import KeyMap
from fovit_robot.data.lerobot.layout import (
    DEFAULT_TOLERANCE_S,
)
from fovit_robot.data.lerobot.reader import LeRobotReader

__all__ = ["import_lerobot"]


def import_lerobot(
    src: str | os.PathLike,
    out: str | os.PathLike,
    *,
    keys: KeyMap | None = None,
    task: str | None = None,
    image_codec: str = "png",
    image_size: tuple[int, int] | None = None,
    tolerance_s: float = DEFAULT_TOLERANCE_S,
    progress: bool = True,
) -> Path:
    """Convert the LeRobot dataset ``src`` (v3.0 or v2.1) into a fovit dataset in ``out``.

    Args:
        src: LeRobot root.
        out: fovit dataset folder to create (must not exist, or be an empty folder).
        keys: which LeRobot features become the image, state, action, gazes and stage.
        task: fovit task name; default the dataset's task string (its first one when several).
        image_codec: "png" (lossless), "jpeg" or "raw", as in :class:`DatasetWriter`.
        image_size: (H, W) to resize frames to (area filter when shrinking); None keeps them.
        tolerance_s: see :class:`LeRobotReader`.
        progress: show a progress bar.

    Returns:
        ``out`` as a Path. Each episode's index entry records its LeRobot ``episode_index`` and
        tasks; ``meta.json``'s info records the source and the key mapping.

    Raises:
        FileExistsError: ``out`` exists and is not empty.
        LeRobotFormatError: see :class:`LeRobotReader` and :meth:`LeRobotReader.read_episode`.
    """
    from fovit.images import resize
    from fovit.utils import atomic_directory
    from fovit_robot.data.progress import episode_bar
    from fovit_robot.data.recorder import DatasetWriter

    reader = LeRobotReader(src, keys, tolerance_s=tolerance_s)
    if image_size is not None:
        if len(image_size) != 2 or not all(int(s) > 0 for s in image_size):
            raise ValueError(f"image_size must be (H, W) positive ints, got {image_size!r}")
        image_size = (int(image_size[0]), int(image_size[1]))
    bar = episode_bar(reader.num_episodes, "importing from LeRobot", progress)
    with atomic_directory(out) as staging, bar:
        writer = DatasetWriter(
            staging,
            task=task or reader.task,
            fps=reader.fps,
            image_codec=image_codec,
            info={"lerobot": reader.source_info()},
        )
        with writer:
            for position, arrays in enumerate(reader.episodes()):
                episode = reader._episodes[position]
                for key in (vocab.GAZE_KEY, vocab.GAZE_RIGHT_KEY):
                    peak = float(np.abs(arrays[key]).max())
                    if peak > 1.0 + 1e-3:
                        warnings.warn(
                            f"{src}: episode {episode.index}: gaze {key!r} reaches {peak:.3g}; "
                            "fovit expects [-1, 1] image coordinates",
                            stacklevel=2,
                        )
                writer.start_episode(
                    None, lerobot_episode_index=episode.index, lerobot_tasks=episode.tasks
                )
                for t in range(len(arrays[vocab.STATE_KEY])):
                    image = arrays[vocab.IMAGE_KEY][t]
                    writer.add_frame(
                        image=image if image_size is None else resize(image, image_size),
                        state=arrays[vocab.STATE_KEY][t],
                        action=arrays[vocab.ACTION_KEY][t],
                        gaze=arrays[vocab.GAZE_KEY][t],
                        gaze_right=arrays[vocab.GAZE_RIGHT_KEY][t],
                        stage=int(arrays[vocab.STAGE_KEY][t]),
                        timestamp=float(arrays[vocab.TIMESTAMP_KEY][t]),
                    )
                writer.end_episode(success=True)
                bar.update(items=len(arrays[vocab.STATE_KEY]))
    return Path(out)

"""LeRobotDataset in and out: export a fovit dataset as LeRobot v3.0, read LeRobot v3.0 and v2.1.

The commands::

    python -m fovit_robot.data.lerobot export data/cube data/cube_lerobot [--codec lossless]
    python -m fovit_robot.data.lerobot import data/cube_lerobot data/cube_again
    python -m fovit_robot.data.lerobot import paper_ds data/paper \\
        --image-key observation.images.zed_cam_left --gaze-key left_eye --gaze-right-key right_eye
    python -m fovit_robot.data.lerobot keys paper_ds      # what a dataset holds

:class:`~fovit_robot.data.lerobot.LeRobotReader` reads a LeRobot root into fovit's per-episode
arrays (the keys of :mod:`fovit_robot.data.format`); :class:`fovit_robot.data.EpisodeDataset` and
``python -m fovit_robot.train --data`` use it to train on a LeRobot root directly. Which LeRobot
key feeds which fovit key is a :class:`~fovit_robot.data.lerobot.KeyMap`; a key that is not in the
dataset is an error that lists the keys the dataset has.

Parquet is read and written with pyarrow, video with PyAV (the optional extra
``fovit[lerobot]``); both are imported on first use. The layout written and read, and where each
fact about it comes from, is in ``docs/lerobot.md``. Output folders are built under a temporary
name beside ``OUT`` and renamed at the end: an interrupted or failed run leaves no ``OUT``.
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

from fovit_robot.data import format as fmt
from fovit_robot.data.lerobot.from_lerobot import import_lerobot
from fovit_robot.data.lerobot.keys import add_key_arguments, keys_from_args
from fovit_robot.data.lerobot.layout import (
    CODEBASE_VERSION,
    DEFAULT_CHUNK_SIZE,
    DEFAULT_DATA_FILE_SIZE_IN_MB,
    DEFAULT_TOLERANCE_S,
    DEFAULT_VIDEO_FILE_SIZE_IN_MB,
    INFO_PATH,
    LeRobotFormatError,
)
from fovit_robot.data.lerobot.tables import (
    read_json,
)
from fovit_robot.data.lerobot.to_lerobot import export_lerobot
from fovit_robot.data.lerobot.video import (
    VIDEO_CODECS,
)

__all__ = ["main"]


def _describe(root: str | os.PathLike) -> str:
    """A short listing of a LeRobot dataset's features (for ``keys``)."""
    info = read_json(Path(root) / INFO_PATH)
    lines = [
        f"{root}: LeRobot {info.get('codebase_version')}, {info.get('total_episodes')} episodes, "
        f"{info.get('total_frames')} frames at {info.get('fps')} fps"
    ]
    for key, feature in info.get("features", {}).items():
        lines.append(f"  {key}: {feature.get('dtype')} {feature.get('shape')}")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m fovit_robot.data.lerobot",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    commands = parser.add_subparsers(dest="command", required=True)
    export = commands.add_parser("export", help="fovit dataset -> LeRobotDataset v3.0")
    export.add_argument("src", help="fovit dataset folder")
    export.add_argument("out", help="LeRobot root to create")
    export.add_argument(
        "--codec",
        default="av1",
        choices=sorted(VIDEO_CODECS),
        help="video codec: av1 (LeRobot's default settings), h264, lossless (default av1)",
    )
    export.add_argument("--robot-type", default=None)
    export.add_argument("--chunks-size", type=int, default=DEFAULT_CHUNK_SIZE)
    export.add_argument("--data-files-size-mb", type=float, default=DEFAULT_DATA_FILE_SIZE_IN_MB)
    export.add_argument("--video-files-size-mb", type=float, default=DEFAULT_VIDEO_FILE_SIZE_IN_MB)
    export.add_argument("--no-progress", action="store_true")

    importer = commands.add_parser("import", help="LeRobotDataset v3.0 / v2.1 -> fovit dataset")
    importer.add_argument("src", help="LeRobot root (holding meta/info.json)")
    importer.add_argument("out", help="fovit dataset folder to create")
    add_key_arguments(importer)
    importer.add_argument("--task", default=None, help="fovit task name (default: the dataset's)")
    importer.add_argument("--image-codec", default="png", choices=fmt.IMAGE_CODECS)
    importer.add_argument("--image-size", type=int, nargs=2, default=None, metavar=("H", "W"))
    importer.add_argument("--tolerance-s", type=float, default=DEFAULT_TOLERANCE_S)
    importer.add_argument("--no-progress", action="store_true")

    describe = commands.add_parser("keys", help="list the features of a LeRobot dataset")
    describe.add_argument("src", help="LeRobot root")
    args = parser.parse_args(argv)
    try:
        if args.command == "export":
            path = export_lerobot(
                args.src, args.out, codec=args.codec, robot_type=args.robot_type,
                chunks_size=args.chunks_size, data_files_size_in_mb=args.data_files_size_mb,
                video_files_size_in_mb=args.video_files_size_mb, progress=not args.no_progress,
            )  # fmt: skip
            print(f"wrote LeRobotDataset {CODEBASE_VERSION} to {path}")
        elif args.command == "import":
            path = import_lerobot(
                args.src, args.out, keys=keys_from_args(args), task=args.task,
                image_codec=args.image_codec, image_size=args.image_size,
                tolerance_s=args.tolerance_s, progress=not args.no_progress,
            )  # fmt: skip
            print(f"wrote fovit dataset to {path}")
        else:
            print(_describe(args.src))
    except (LeRobotFormatError, FileExistsError, ValueError) as error:
        print(f"error: {error}", file=sys.stderr)
        return 2
    return 0

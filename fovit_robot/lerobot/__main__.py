"""``python -m fovit_robot.lerobot convert SRC DST``: see :mod:`fovit_robot.lerobot.convert`."""

from __future__ import annotations

import argparse
import sys


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m fovit_robot.lerobot",
        description="fovit's policies in LeRobot: convert between the two formats.",
    )
    commands = parser.add_subparsers(dest="command", required=True)
    convert = commands.add_parser(
        "convert",
        help="a fovit policy file -> a LeRobot pretrained_model folder, or the reverse",
        description="SRC a fovit policy (file or training run folder) writes the LeRobot folder "
        "DST; SRC a LeRobot folder of --policy.type=fovit writes the fovit policy file DST.",
    )
    convert.add_argument("source", metavar="SRC")
    convert.add_argument("target", metavar="DST")
    args = parser.parse_args(argv)
    from fovit.cli import run_command

    def run() -> int:
        from fovit_robot.lerobot.convert import convert as convert_policy

        print(f"convert: wrote {convert_policy(args.source, args.target)}")
        return 0

    return run_command("python -m fovit_robot.lerobot", run)


if __name__ == "__main__":
    sys.exit(main())

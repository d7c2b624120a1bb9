"""``python -m fovit_robot.gaze train|eval``: train a GazeUNet, or print its held-out gaze error."""

from __future__ import annotations

import argparse
import logging
import sys
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from fovit_robot.gaze.train import GazeTrainConfig


def _channels(text: str) -> tuple[int, ...]:
    try:
        values = tuple(int(v) for v in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected 5 comma-separated ints, got {text!r}") from None
    if len(values) != 5 or min(values) < 1:
        raise argparse.ArgumentTypeError(f"expected 5 positive comma-separated ints, got {text!r}")
    return values


def build_parser() -> argparse.ArgumentParser:
    from fovit.cli import OneLineArgumentParser

    parser = OneLineArgumentParser(prog="python -m fovit_robot.gaze", description=__doc__)
    sub = parser.add_subparsers(dest="command", required=True)
    train = sub.add_parser("train", help="train a GazeUNet on a recorded dataset")
    train.add_argument(
        "--data",
        required=True,
        help="dataset folder (python -m fovit_robot.record) or a LeRobot dataset root",
    )
    train.add_argument("--steps", type=int, required=True, help="optimizer steps")
    train.add_argument("--out", required=True, help="run directory")
    train.add_argument("--batch", type=int, default=64, help="batch size (default 64)")
    train.add_argument("--lr", type=float, default=1e-4, help="Adam learning rate (default 1e-4)")
    train.add_argument("--betas", type=float, nargs=2, default=(0.9, 0.999), metavar=("B1", "B2"),
                       help="Adam's betas (default 0.9 0.999)")  # fmt: skip
    train.add_argument("--weight-decay", type=float, default=0.0, help="Adam's (default 0)")
    train.add_argument(
        "--pretrained", default=None, help="torchvision-format ResNet18 state dict file"
    )
    train.add_argument(
        "--decoder-channels",
        type=_channels,
        default=(256, 128, 64, 32, 16),
        help="five decoder widths, coarse to fine (default 256,128,64,32,16)",
    )
    train.add_argument("--input-size", type=int, nargs=2, default=(120, 160), metavar=("H", "W"),
                       help="UNet input size (default 120 160)")  # fmt: skip
    train.add_argument(
        "--val-fraction", type=float, default=0.1, help="episodes held out (default 0.1)"
    )
    train.add_argument(
        "--heatmap-loss", type=float, default=0.0, metavar="W",
        help="weight of the auxiliary heatmap cross-entropy against a Gaussian at the gaze "
        "(default 0: MSE on the gaze only; 1e-3 finds small objects much sooner)",
    )  # fmt: skip
    train.add_argument(
        "--heatmap-sigma", type=float, default=2.0, help="its Gaussian's width in UNet pixels"
    )
    train.add_argument(
        "--checkpoint-every", type=int, default=500, help="steps between checkpoints"
    )
    train.add_argument("--seed", type=int, default=0)
    train.add_argument("--workers", type=int, default=0, help="DataLoader worker processes")
    train.add_argument("--device", default=None, help="cpu or cuda (default: cuda when available)")
    train.add_argument("--resume", action="store_true", help="continue the run in --out")
    evaluate = sub.add_parser("eval", help="mean gaze error in pixels on the held-out episodes")
    evaluate.add_argument("run", help="gaze run directory")
    evaluate.add_argument(
        "--data", default=None, help="dataset folder (default: the training data)"
    )
    evaluate.add_argument("--device", default="cpu")
    from fovit_robot.data.lerobot import add_key_arguments

    add_key_arguments(train)
    add_key_arguments(evaluate)
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(message)s")
    from fovit.cli import run_command

    return run_command("python -m fovit_robot.gaze", lambda: _run(args))


# GazeTrainConfig fields whose option has another name (the rest are --field-name).
FLAGS = {"batch_size": "--batch", "num_workers": "--workers"}


def train_command(cfg: GazeTrainConfig) -> list[str]:
    """The ``python -m fovit_robot.gaze train`` line that trains as ``cfg`` says (what a caller
    of :func:`~fovit_robot.gaze.train.train_gaze` logs; :func:`train_config` of its parse gives
    ``cfg`` back)."""
    from fovit.cli import config_command
    from fovit_robot.data.lerobot import key_arguments

    return config_command(
        build_parser(), cfg, FLAGS, command="train", expand={"data_keys": key_arguments}
    )


def train_config(args: argparse.Namespace) -> GazeTrainConfig:
    """The GazeTrainConfig of ``train``'s parsed options (validated: a bad value raises)."""
    from fovit_robot.data.lerobot import keys_from_args
    from fovit_robot.gaze.train import GazeTrainConfig

    return GazeTrainConfig(
        data=args.data, out=args.out, steps=args.steps, data_keys=keys_from_args(args),
        batch_size=args.batch, lr=args.lr, betas=tuple(args.betas),
        weight_decay=args.weight_decay, heatmap_loss=args.heatmap_loss,
        heatmap_sigma=args.heatmap_sigma, pretrained=args.pretrained,
        decoder_channels=args.decoder_channels, input_size=tuple(args.input_size),
        seed=args.seed, val_fraction=args.val_fraction,
        checkpoint_every=args.checkpoint_every, num_workers=args.workers,
        device=args.device, resume=args.resume,
    )  # fmt: skip


def _run(args: argparse.Namespace) -> int:
    from fovit_robot.data.lerobot import keys_from_args
    from fovit_robot.gaze.train import evaluate_gaze_run, train_gaze

    if args.command == "train":
        from fovit.cli import check_input, check_output_folder, checked_config

        config = checked_config(lambda: train_config(args), FLAGS)  # every value, before any work
        check_output_folder(config.out, "--out")
        check_input(config.data, "--data", "a dataset folder or a LeRobot root")
        check_input(config.pretrained, "--pretrained", "a ResNet18 state dict file")
        train_gaze(config)
        return 0
    result = evaluate_gaze_run(
        args.run, args.data, device=args.device, data_keys=keys_from_args(args)
    )
    height, width = result["image_hw"]
    print(
        f"mean gaze error: {result['mean_px']:.2f} px (median {result['median_px']:.2f} px) "
        f"at {width}x{height} "
        f"over {result['frames']} frames of {len(result['episodes'])} held-out episodes; "
        f"always-centre baseline {result['centre_mean_px']:.2f} px"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())

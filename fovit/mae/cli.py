"""``python -m fovit.mae``: train, eval, export, show."""

from __future__ import annotations

import argparse
import dataclasses
import json
from collections.abc import Sequence

from fovit import training
from fovit.mae.config import TrainConfig
from fovit.mae.engine import describe_eval, eval_dataset, evaluate_both, train
from fovit.mae.figure import reconstruction_figure
from fovit.mae.io import export_encoder, load_mae, run_config

__all__ = ["main", "train_command"]


def _parser() -> argparse.ArgumentParser:
    from fovit.cli import OneLineArgumentParser, add_time_budget_arguments

    parser = OneLineArgumentParser(
        prog="python -m fovit.mae",
        description="MAE pretraining of foveated ViTs: train, export the encoder, show "
        "reconstructions.",
    )
    commands = parser.add_subparsers(dest="command", required=True)
    defaults = TrainConfig(out="RUN")  # only read for the option defaults

    t = commands.add_parser(
        "train",
        help="pretrain (single process, or under torchrun for several GPUs/nodes)",
        description="Pretrain an MAE. Multi-GPU/multi-node: torchrun --nproc-per-node N -m "
        "fovit.mae train ... (--batch is per process; lr = blr * batch * world_size / 256).",
    )
    t.add_argument("--out", required=True, help="run folder: config.json, log.jsonl, checkpoints/")
    t.add_argument("--pattern", default=defaults.pattern, help="pattern name or .json file")
    t.add_argument("--data", default=defaults.data, help="image folder, or 'synthetic'")
    t.add_argument("--size", default=defaults.size, help="vit_tiny | vit_small | vit_base")
    t.add_argument("--depth", type=int, default=None, help="encoder blocks (default: the size's)")
    t.add_argument("--epochs", type=int, default=defaults.epochs)
    t.add_argument(
        "--steps", type=int, default=None, help="total optimizer steps (overrides --epochs)"
    )
    t.add_argument("--batch", type=int, default=defaults.batch, help="images per process per step")
    t.add_argument("--blr", type=float, default=defaults.blr, help="base lr for batch 256")
    t.add_argument("--lr", type=float, default=None, help="absolute lr (overrides --blr)")
    t.add_argument("--min-lr-ratio", type=float, default=defaults.min_lr_ratio)
    t.add_argument(
        "--warmup-epochs", type=float, default=None, help="default: 5%% of the steps (MAE 40/800)"
    )
    t.add_argument("--weight-decay", type=float, default=defaults.weight_decay)
    t.add_argument("--betas", type=float, nargs=2, default=defaults.betas, metavar=("B1", "B2"),
                   help="AdamW's betas (default %(default)s)")  # fmt: skip
    t.add_argument("--clip-grad", type=float, default=None)
    t.add_argument("--mask-ratio", type=float, default=defaults.mask_ratio)
    t.add_argument("--gaze-std", type=float, default=defaults.gaze_std)
    t.add_argument(
        "--norm-pix-loss", action=argparse.BooleanOptionalAction, default=defaults.norm_pix_loss
    )
    t.add_argument("--decoder-width", type=int, default=defaults.decoder_width)
    t.add_argument("--decoder-depth", type=int, default=defaults.decoder_depth)
    t.add_argument("--decoder-heads", type=int, default=defaults.decoder_heads)
    t.add_argument("--drop-path", type=float, default=defaults.drop_path)
    t.add_argument("--image-size", type=int, default=None, help="square crops; default: canvas")
    t.add_argument("--synthetic-images", type=int, default=defaults.synthetic_images)
    t.add_argument("--workers", type=int, default=defaults.workers, help="data loader processes")
    t.add_argument(
        "--save-every", type=int, default=defaults.save_every, help="steps (0: end only)"
    )
    t.add_argument("--keep", type=int, default=defaults.keep, help="checkpoints to keep")
    t.add_argument("--log-every", type=int, default=defaults.log_every, help="steps per log line")
    t.add_argument(
        "--eval-images",
        type=int,
        default=defaults.eval_images,
        help="held-out images for a final loss-vs-baseline evaluation (0: none)",
    )
    t.add_argument("--seed", type=int, default=defaults.seed)
    t.add_argument("--device", default=None, help="cpu | cuda (default: cuda when available)")
    t.add_argument("--threads", type=int, default=None, help="torch CPU threads per process")
    t.add_argument("--amp", action=argparse.BooleanOptionalAction, default=defaults.amp)
    t.add_argument("--resume", action="store_true", help="continue the run's newest checkpoint")
    add_time_budget_arguments(
        t,
        limit_dest="time_limit_min",
        limit_help="stop after MIN minutes of optimisation (on --time-clock)",
        schedule_help="cosine over the steps, or over --time-limit (compute-matched runs)",
    )
    t.add_argument(
        "--init",
        default=None,
        metavar="PATH",
        help="start from pretrained weights: an MAE run or checkpoint (encoder and decoder), an "
        "encoder (fovit.mae export) or a timm ViT checkpoint (.safetensors/.pth); weights on a "
        "uniform grid are resampled onto --pattern",
    )

    v = commands.add_parser(
        "eval", help="masked-token loss vs context-free baselines on held-out images"
    )
    v.add_argument("run", help="run folder or checkpoint file")
    v.add_argument("--data", default=None, help="image folder (default: the run's own data)")
    v.add_argument("--images", type=int, default=256, help="how many images")
    v.add_argument("--seed", type=int, default=0, help="mask seed")

    e = commands.add_parser("export", help="write the encoder alone (for create_vit(weights=...))")
    e.add_argument("run", help="run folder or checkpoint file")
    e.add_argument("--out", required=True, help="encoder file, e.g. encoder.safetensors")
    e.add_argument(
        "--pattern",
        default=None,
        help="move an MAE trained on a uniform grid onto this pattern first (name or .json)",
    )

    s = commands.add_parser("show", help="PNG: input | visible tokens | reconstruction | tokens")
    s.add_argument("run", help="run folder or checkpoint file")
    s.add_argument("--image", default=None, help="input image (default: a synthetic one)")
    s.add_argument("--out", required=True, help="output PNG")
    s.add_argument("--gaze", type=float, nargs=2, default=(0.0, 0.0), metavar=("X", "Y"))
    s.add_argument("--seed", type=int, default=0, help="mask seed")
    return parser


def train_command(cfg: TrainConfig) -> list[str]:
    """The ``python -m fovit.mae train`` line that trains as ``cfg`` says (what a caller of
    :func:`fovit.mae.train` logs; ``TrainConfig(**options)`` of its parse gives ``cfg`` back)."""
    from fovit.cli import config_command

    return config_command(_parser(), cfg, command="train")


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of ``python -m fovit.mae`` (bad files and run folders: one line, exit 2)."""
    from fovit.cli import run_command

    args = _parser().parse_args(argv)
    return run_command("python -m fovit.mae", lambda: _run(args))


def _run(args: argparse.Namespace) -> int:
    from fovit.cli import (
        UsageError,
        check_input,
        check_output_file,
        check_output_folder,
        checked_config,
    )

    if args.command == "train":
        options = {k: v for k, v in vars(args).items() if k != "command"}
        config = checked_config(lambda: TrainConfig(**options))  # every value, before any work
        check_output_folder(config.out, "--out")
        check_input(config.init, "--init", "an MAE run, a ViT file or a timm checkpoint")
        if config.data != "synthetic":
            check_input(config.data, "--data", "an image folder or 'synthetic'")
        result = train(config)
        if training.is_main_process():
            print(
                f"done: {result['step']} steps, loss {result['loss']:.4f}; checkpoint "
                f"{result['checkpoint']}"
            )
        return 0
    if getattr(args, "images", 1) < 1:
        raise UsageError(f"--images must be an int >= 1, got {args.images}")
    check_input(args.run, "run", "an MAE run folder or checkpoint file")
    check_output_file(getattr(args, "out", None), "--out")
    if args.command == "eval":
        model = load_mae(args.run)
        settings = run_config(args.run)
        if args.data is not None:
            settings = dataclasses.replace(settings, data=args.data)
        dataset = eval_dataset(settings, model.pattern, args.images)
        result = evaluate_both(model, dataset, args.seed)
        print(describe_eval(result, len(dataset)))
        print(json.dumps(result))
        return 0
    if args.command == "export":
        path = export_encoder(args.run, args.out, pattern=args.pattern)
        print(f"wrote encoder {path}")
        return 0
    # show
    from fovit import images

    mae = load_mae(args.run)
    size = mae.pattern.canvas
    if args.image is None:
        picture = images.SyntheticImages(1, size, seed=12345).image(0)
    else:
        picture = images.read_image(args.image)
    figure = reconstruction_figure(
        mae, images.EvalTransform(size)(picture), gaze=args.gaze, seed=args.seed
    )
    images.write_image(args.out, figure)
    print(f"wrote {args.out}")
    return 0

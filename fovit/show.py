"""Picture a pattern at a gaze.

``python -m fovit.show --pattern foveated --image IN.png --gaze 0.2 -0.1 --out OUT.png``

Writes the input with the pattern's boxes drawn at the gaze next to what the ViT sees (every token
upsampled back into its box). Without ``--image`` it draws on a generated test picture.
"""

from __future__ import annotations

import argparse
import math
import sys
from collections.abc import Sequence

from fovit.patterns import get_pattern, list_patterns


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="python -m fovit.show",
        description="Draw a pattern over an image at a gaze, next to what the ViT sees.",
    )
    parser.add_argument(
        "--pattern", default="foveated", help=f"pattern name ({', '.join(list_patterns())})"
    )
    parser.add_argument("--image", default=None, help="input image file (default: generated)")
    parser.add_argument(
        "--gaze",
        nargs=2,
        type=float,
        default=(0.0, 0.0),
        metavar=("X", "Y"),
        help="gaze in [-1, 1], x right, y down (default: 0 0, the centre)",
    )
    parser.add_argument("--out", default="foveation.png", help="output PNG (default: %(default)s)")
    parser.add_argument("--scale", type=float, default=1.0, help="canvas pixels per image pixel")
    parser.add_argument("--subpixel", action="store_true", help="sub-pixel (bilinear) foveation")
    parser.add_argument(
        "--size",
        nargs=2,
        type=int,
        default=(240, 320),
        metavar=("H", "W"),
        help="size of the generated image (default: 240 320)",
    )
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Run the CLI; returns the exit status."""
    args = _parser().parse_args(argv)
    from fovit import viz

    try:
        pattern = get_pattern(args.pattern)
        if not all(math.isfinite(g) for g in args.gaze):
            raise ValueError(f"--gaze must be finite, got {args.gaze}")
        if args.image is None:
            height, width = args.size
            if height < 1 or width < 1:
                raise ValueError(f"--size must be positive, got {args.size}")
            image = viz.demo_image(height, width)
        else:
            image = viz.read_image(args.image)
        figure = viz.foveation_figure(image, pattern, args.gaze, args.scale, args.subpixel)
        path = viz.save_png(figure, args.out)
    except (ValueError, FileNotFoundError, TypeError) as error:
        print(f"fovit.show: error: {error}", file=sys.stderr)
        return 2
    print(f"wrote {path} ({figure.shape[1]}x{figure.shape[0]})")
    return 0


if __name__ == "__main__":
    sys.exit(main())

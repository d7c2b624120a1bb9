"""How large CubeTransfer's cube is in the policy's view, and in its foveal tokens.

    python benchmarks/cube_in_view.py                    # this checkout's workcell
    PYTHONPATH=OLD_CHECKOUT python benchmarks/cube_in_view.py --label v1   # another fovit's
    python benchmarks/cube_in_view.py --frame view.png    # and the first seed's view, annotated
    python benchmarks/cube_in_view.py --padding-of views.jsonl   # tokens off the image, per line

For the evaluation seeds (100000.. by default) the left eye is rendered at reset (240 x 320, as the
policies see it) and the red cube is found by colour (red well above green and blue; it is the
only saturated red object when distractors are off). Printed: the cube's visible area and bounding
box in pixels, its centre, and what share of the foveated pattern's innermost ring it fills with
the gaze on it (the fovea's four 16 x 16 tokens span 32 x 32 image pixels at the policy's native
scale, the next ring's 32-px boxes pool 2:1); and how many image pixels one centimetre of the
cube's position moves it, across the table (x) and in depth (y), fitted over the seeds from the
cube's true position (``environment_state``): what the policy reads the grasp target from.
``--padding-of`` reads results written with ``--json`` (by any checkout: they hold each seed's cube
centre) and says, with this checkout's ``Foveator``, how much of each ring of the foveated pattern
falls outside the image when the gaze is on the cube: padding, not picture.
Only the simulator's public API is used, so the same script measures an older fovit checkout
(put it on ``PYTHONPATH``).
"""

from __future__ import annotations

import argparse
import json
import os
import statistics

import numpy as np

os.environ.setdefault("MUJOCO_GL", "egl")

FOVEA_PX = 32  # the foveated pattern's innermost level: 2 x 2 tokens of 16 px, unpooled


def cube_pixels(image: np.ndarray) -> np.ndarray:
    """(H, W) mask of saturated red pixels."""
    rgb = image.astype(np.int32)
    red, green, blue = rgb[..., 0], rgb[..., 1], rgb[..., 2]
    return (red > 90) & (red > 2 * green + 20) & (red > 2 * blue + 20)


def measure(seeds: list[int]) -> dict[str, float]:
    from fovit_robot import make

    env = make("CubeTransfer", cameras=("left_eye",), image_size=(240, 320))
    areas, widths, heights, centres, positions = [], [], [], [], []
    contrasts, textures = [], []
    for seed in seeds:
        observation, _ = env.reset(seed=seed)
        image = observation["pixels"]["left_eye"]
        mask = cube_pixels(image)
        rows, cols = np.nonzero(mask)
        if rows.size == 0:
            continue
        positions.append(np.asarray(observation["environment_state"][:2], dtype=np.float64))
        areas.append(int(mask.sum()))
        heights.append(int(rows.max() - rows.min() + 1))
        widths.append(int(cols.max() - cols.min() + 1))
        centres.append((float(cols.mean()), float(rows.mean())))
        # Within the fovea around the cube: how far the cube's mean colour is from the rest's, and
        # how much the rest varies (a plain table vs a textured one).
        v, u, half = int(rows.mean()), int(cols.mean()), FOVEA_PX // 2
        window = (slice(max(v - half, 0), v + half), slice(max(u - half, 0), u + half))
        rest = image[window][~mask[window]].astype(np.float64)
        contrasts.append(float(np.linalg.norm(image[mask].mean(0) - rest.mean(0))))
        textures.append(float(rest.std(0).mean()))
    env.close()
    side = statistics.mean(np.sqrt(areas))
    xy = np.stack(positions) * 100.0  # cm
    design = np.column_stack([xy, np.ones(len(xy))])
    image = np.asarray(centres)  # (u, v) pixels
    slope = np.linalg.lstsq(design, image, rcond=None)[0]  # rows: d/dx, d/dy, offset
    return {
        "seeds": len(seeds),
        "found": len(areas),
        "area_px": statistics.mean(areas),
        "bbox_w_px": statistics.mean(widths),
        "bbox_h_px": statistics.mean(heights),
        "side_px": side,  # sqrt of the area: the side of a square of the same area
        "centre_x_px": statistics.mean(c[0] for c in centres),
        "centre_y_px": statistics.mean(c[1] for c in centres),
        "fovea_share": statistics.mean(areas) / FOVEA_PX**2,
        "fovea_tokens_covered": statistics.mean(areas) / 16**2,
        # image pixels moved per cm of the cube's position: |d(u, v)/dx| and |d(u, v)/dy|
        "px_per_cm_x": float(np.hypot(*slope[0])),
        "px_per_cm_y": float(np.hypot(*slope[1])),
        "contrast_rgb": statistics.mean(contrasts),  # |mean cube RGB - mean fovea rest RGB|
        "fovea_rest_std": statistics.mean(textures),  # per-channel std of the rest, 0-255
        "centres": [[round(u, 2), round(v, 2)] for u, v in centres],
    }


def fovea_padding(centres: list[list[float]], image_hw: tuple[int, int] = (240, 320)) -> dict:
    """Share of the foveated pattern's token area outside the image, with the gaze on each centre.

    Args:
        centres: (S, 2) ``(u, v)`` pixel centres of the cube, one per seed.
        image_hw: the view's ``(H, W)``.

    Returns:
        ``{"padded_share": mean over tokens and seeds, "tokens_padded": tokens with any padding,
        "tokens_all_padding": tokens wholly outside, "by_box_size": {side: padded share}}``.
    """
    import torch

    import fovit

    height, width = image_hw
    uv = torch.tensor(centres, dtype=torch.float64)
    gaze = torch.stack([(uv[:, 0] + 0.5) / width, (uv[:, 1] + 0.5) / height], -1) * 2 - 1
    boxes = fovit.Foveator(fovit.get_pattern("foveated")).image_boxes(image_hw, gaze.float())
    y0, x0, y1, x1 = boxes.double().unbind(-1)  # (S, N)
    inside = (y1.clamp(0, height) - y0.clamp(0, height)).clamp(min=0) * (
        x1.clamp(0, width) - x0.clamp(0, width)
    ).clamp(min=0)
    padded = 1 - inside / ((y1 - y0) * (x1 - x0))
    sides = (y1 - y0)[0].round()
    return {
        "padded_share": float(padded.mean()),
        "tokens_padded": float((padded > 0).sum(-1).double().mean()),
        "tokens_all_padding": float((padded >= 1).sum(-1).double().mean()),
        "by_box_size": {int(s): float(padded[:, sides == s].mean()) for s in sides.unique()},
    }


def save_frame(seed: int, path: str) -> None:
    """Write the left eye's view at reset of ``seed`` (240 x 320 PNG), the cube outlined in green
    and the 32 x 32 px fovea drawn in yellow around the cube's centre, as a gaze on it would see."""
    import cv2

    from fovit_robot import make

    env = make("CubeTransfer", cameras=("left_eye",), image_size=(240, 320))
    observation, _ = env.reset(seed=seed)
    env.close()
    image = np.ascontiguousarray(observation["pixels"]["left_eye"])
    rows, cols = np.nonzero(cube_pixels(image))
    if rows.size:
        cv2.rectangle(image, (int(cols.min()) - 1, int(rows.min()) - 1),
                      (int(cols.max()) + 1, int(rows.max()) + 1), (0, 255, 0), 1)  # fmt: skip
        u, v = int(round(cols.mean())), int(round(rows.mean()))
        half = FOVEA_PX // 2
        cv2.rectangle(image, (u - half, v - half), (u + half - 1, v + half - 1), (255, 255, 0), 1)
    from fovit.utils import atomic_write_bytes

    encoded, png = cv2.imencode(".png", cv2.cvtColor(image, cv2.COLOR_RGB2BGR))
    if not encoded:
        raise SystemExit(f"--frame: could not encode the view of seed {seed} as PNG")
    atomic_write_bytes(png.tobytes(), path)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--seeds", type=int, default=50)
    parser.add_argument("--seed-base", type=int, default=100_000)
    parser.add_argument("--label", default=None, help="name of this checkout in the output")
    parser.add_argument("--json", default=None, help="append the result to this JSON-lines file")
    parser.add_argument("--frame", default=None, help="also write the first seed's view (PNG)")
    parser.add_argument(
        "--padding-of", default=None, metavar="JSONL", help="only report the fovea's padding"
    )
    args = parser.parse_args()
    if args.padding_of:
        with open(args.padding_of) as stream:
            for line in stream:
                result = json.loads(line)
                if "centres" not in result:
                    raise SystemExit(f"{args.padding_of}: {result['label']!r} has no 'centres'")
                pad = fovea_padding(result["centres"])
                sizes = ", ".join(f"{s} px {100 * v:.0f}%" for s, v in pad["by_box_size"].items())
                print(
                    f"{result['label']}: {100 * pad['padded_share']:.0f}% of the 20 tokens' area "
                    f"is padding ({sizes}); {pad['tokens_padded']:.1f} tokens hold some, "
                    f"{pad['tokens_all_padding']:.1f} nothing else"
                )
        return
    import fovit_robot

    result = measure([args.seed_base + i for i in range(args.seeds)])
    label = args.label or os.path.dirname(fovit_robot.__file__)
    print(
        f"{label}: cube in {result['found']}/{result['seeds']} views; area "
        f"{result['area_px']:.0f} px ({result['side_px']:.1f} px a side), bounding box "
        f"{result['bbox_w_px']:.1f} x {result['bbox_h_px']:.1f} px at "
        f"({result['centre_x_px']:.0f}, {result['centre_y_px']:.0f}); "
        f"{100 * result['fovea_share']:.0f}% of the 32 x 32 px fovea, "
        f"{result['fovea_tokens_covered']:.2f} foveal tokens' worth of pixels; 1 cm moves it "
        f"{result['px_per_cm_x']:.2f} px across the table (x), {result['px_per_cm_y']:.2f} px "
        f"in depth (y); in the fovea the cube's colour is {result['contrast_rgb']:.0f} (RGB "
        f"distance) from the rest's, which varies by {result['fovea_rest_std']:.1f}"
    )
    if args.frame:
        save_frame(args.seed_base, args.frame)
    if args.json:
        with open(args.json, "a") as stream:
            stream.write(json.dumps({"label": label, **result}) + "\n")


if __name__ == "__main__":
    main()

"""A tour of the six simulated AV-ALOHA tasks: the left eye's view at reset.

Writes, into ``--out``:

* ``left_eye_seed<S>.png``: one row per task, the left-eye frame at ``reset(seed=S)`` with the
  task's name in its corner (the layout of a side-by-side comparison with another simulator);
* ``before_after.png`` when ``--before`` names such a column from an earlier version of the
  workcell: that column on the left, this one on the right;
* one PNG per task and condition (standard, distractors, random lighting) and ``tour.png``, a
  contact sheet of them.

    python examples/sim_tour.py --out sim_tour --seed 0
    python examples/sim_tour.py --out sim_tour --before old_tour/left_eye_seed0.png
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import cv2
import numpy as np

import fovit_robot
from fovit.utils import atomic_write_bytes

CONDITIONS = {
    "standard": {},
    "distractors": {"distractors": True},
    "random_light": {"lighting": "random"},
}


def write_png(image: np.ndarray, path: Path) -> None:
    """Write an RGB image (H, W, 3) uint8 as PNG (temporary file, then rename)."""
    ok, data = cv2.imencode(".png", np.ascontiguousarray(image[:, :, ::-1]))
    if not ok:
        raise RuntimeError(f"PNG encoding failed for {path}")
    atomic_write_bytes(data.tobytes(), path)


def read_png(path: Path) -> np.ndarray:
    """Read a PNG as RGB (H, W, 3) uint8.

    Raises:
        FileNotFoundError: the file is missing or is not an image OpenCV can read.
    """
    image = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if image is None:
        raise FileNotFoundError(f"cannot read an image from {path}")
    return image[:, :, ::-1]


def label(image: np.ndarray, text: str) -> np.ndarray:
    """A copy of ``image`` with ``text`` in its top-left corner."""
    out = np.ascontiguousarray(image.copy())
    cv2.putText(out, text, (6, 16), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (255, 255, 255), 1, cv2.LINE_AA)
    return out


def before_after(before: np.ndarray, after: np.ndarray, gap: int = 4) -> np.ndarray:
    """``before`` (H, W, 3) and ``after`` (H, W', 3) side by side with a white gap between.

    Raises:
        ValueError: the two pictures differ in height (they must hold the same rows).
    """
    if before.shape[0] != after.shape[0]:
        raise ValueError(
            f"--before picture is {before.shape[0]} px tall, this tour's column is "
            f"{after.shape[0]} px: render both with the same tasks and --height"
        )
    spacer = np.full((after.shape[0], gap, 3), 255, np.uint8)
    return np.concatenate([before, spacer, after], axis=1)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--out", type=Path, default=Path("sim_tour"), help="output folder")
    parser.add_argument("--seed", type=int, default=0, help="reset seed (same layout everywhere)")
    parser.add_argument("--height", type=int, default=240)
    parser.add_argument("--width", type=int, default=320)
    parser.add_argument("--camera", default="left_eye", help="camera to render")
    parser.add_argument(
        "--before", type=Path, default=None, help="an earlier left_eye_seed<S>.png to compare with"
    )
    args = parser.parse_args()

    rows, column = [], []
    tasks = fovit_robot.list_tasks()
    for i, task in enumerate(tasks, 1):
        start = time.perf_counter()
        env = fovit_robot.make(task, cameras=(args.camera,), image_size=(args.height, args.width))
        row = []
        for condition, options in CONDITIONS.items():
            obs, _ = env.reset(seed=args.seed, options=options)
            image = obs["pixels"][args.camera]
            write_png(image, args.out / f"{task}_{condition}.png")
            row.append(label(image, f"{task} {condition}"))
            if condition == "standard":
                column.append(label(image, task))
        env.close()
        rows.append(np.concatenate(row, axis=1))
        seconds = time.perf_counter() - start
        print(f"[{i}/{len(tasks)}] {task}: {len(CONDITIONS)} PNGs in {seconds:.1f} s")
    write_png(np.concatenate(rows, axis=0), args.out / "tour.png")
    column_image = np.concatenate(column, axis=0)
    column_path = args.out / f"{args.camera}_seed{args.seed}.png"
    write_png(column_image, column_path)
    print(
        f"wrote {len(tasks) * len(CONDITIONS)} PNGs, tour.png and {column_path.name} to {args.out}/"
    )
    if args.before is not None:
        write_png(before_after(read_png(args.before), column_image), args.out / "before_after.png")
        print(f"wrote {args.out / 'before_after.png'} ({args.before} left, this tour right)")


if __name__ == "__main__":
    main()

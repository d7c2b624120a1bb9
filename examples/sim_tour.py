"""A tour of the six simulated AV-ALOHA tasks: the left eye's view at reset, with and without
distractors (and with random lighting), one PNG per task and condition, plus a contact sheet.

    python examples/sim_tour.py --out sim_tour --seed 0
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


def label(image: np.ndarray, text: str) -> np.ndarray:
    """A copy of ``image`` with ``text`` in its top-left corner."""
    out = image.copy()
    cv2.putText(out, text, (6, 16), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (255, 255, 255), 1, cv2.LINE_AA)
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--out", type=Path, default=Path("sim_tour"), help="output folder")
    parser.add_argument("--seed", type=int, default=0, help="reset seed (same layout everywhere)")
    parser.add_argument("--height", type=int, default=240)
    parser.add_argument("--width", type=int, default=320)
    parser.add_argument("--camera", default="left_eye", help="camera to render")
    args = parser.parse_args()

    rows = []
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
        env.close()
        rows.append(np.concatenate(row, axis=1))
        seconds = time.perf_counter() - start
        print(f"[{i}/{len(tasks)}] {task}: {len(CONDITIONS)} PNGs in {seconds:.1f} s")
    write_png(np.concatenate(rows, axis=0), args.out / "tour.png")
    print(f"wrote {len(tasks) * len(CONDITIONS)} PNGs and tour.png to {args.out}/")


if __name__ == "__main__":
    main()

"""Contact sheets of scripted-expert episodes: left-eye frames with the synthetic gaze drawn.

One PNG per task: a grid of evenly spaced frames of one episode, each labelled with the step, the
expert's phase and the task stage; the left-eye gaze is a green ring (the right eye's gaze,
projected in the right image, is not drawn).

    python examples/expert_contact_sheets.py --out contact_sheets            # every task
    python examples/expert_contact_sheets.py --tasks CubeTransfer --seed 3 --distractors
"""

from __future__ import annotations

import argparse
import os
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")

import cv2
import numpy as np


def draw_gaze(image: np.ndarray, gaze: np.ndarray, label: str) -> np.ndarray:
    """A copy of ``image`` (H, W, 3) uint8 with a ring at ``gaze`` (2,) in [-1, 1] and a label."""
    out = image.copy()
    height, width = out.shape[:2]
    u = int(round((gaze[0] + 1) / 2 * width))
    v = int(round((gaze[1] + 1) / 2 * height))
    cv2.circle(out, (u, v), 9, (0, 0, 0), 3, cv2.LINE_AA)
    cv2.circle(out, (u, v), 9, (40, 255, 40), 1, cv2.LINE_AA)
    cv2.circle(out, (u, v), 1, (40, 255, 40), -1)
    cv2.rectangle(out, (0, 0), (width, 16), (0, 0, 0), -1)
    cv2.putText(out, label, (3, 12), cv2.FONT_HERSHEY_SIMPLEX, 0.38, (255, 255, 255), 1)
    return out


def contact_sheet(task: str, seed: int, distractors: bool, frames: int, columns: int) -> tuple:
    """Roll the expert of ``task`` out once; returns (sheet (H, W, 3) uint8, EpisodeResult)."""
    import fovit_robot
    from fovit_robot import experts

    env = fovit_robot.make(task, cameras=("left_eye",), distractors=distractors)
    expert = experts.get(task, fps=env.fps)
    shots: list[tuple[np.ndarray, np.ndarray, str]] = []

    def keep(observation, info, action, gaze, gaze_right) -> None:
        label = f"t={len(shots)} {expert.phase} s={info['stage']} look={expert.look}"
        shots.append((observation["pixels"]["left_eye"], gaze, label))

    result = experts.run_episode(env, expert, seed, on_step=keep)
    env.close()
    picks = np.unique(np.linspace(0, len(shots) - 1, frames).round().astype(int))
    tiles = [draw_gaze(*shots[i]) for i in picks]
    while len(tiles) % columns:
        tiles.append(np.zeros_like(tiles[0]))
    rows = [np.concatenate(tiles[i : i + columns], axis=1) for i in range(0, len(tiles), columns)]
    return np.concatenate(rows, axis=0), result


def main() -> None:
    from fovit.viz import save_png
    from fovit_robot import experts

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--tasks", nargs="*", default=None, help="default: every task")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--distractors", action="store_true")
    parser.add_argument("--frames", type=int, default=12, help="frames per sheet")
    parser.add_argument("--columns", type=int, default=4)
    parser.add_argument("--out", default="contact_sheets", help="output folder")
    args = parser.parse_args()
    tasks = args.tasks or experts.list_experts()
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    for task in tasks:
        name = experts.resolve_task_name(task)
        sheet, result = contact_sheet(name, args.seed, args.distractors, args.frames, args.columns)
        suffix = "_distractors" if args.distractors else ""
        path = save_png(sheet, out / f"{name}_seed{args.seed}{suffix}.png")
        print(f"{name}: success={result.success} steps={result.steps} -> {path}")


if __name__ == "__main__":
    main()

"""Simulation speed: environment steps per second per task, with one left-eye render per step.

Each step runs at 8.33 Hz (3 control ticks of 0.04 s = 60 physics steps of 2 ms) and renders the
240x320 left eye, on the CPU (Mesa llvmpipe through EGL here). The arms follow a slow sinusoidal
motion about the home pose so the step includes real arm dynamics. Physics and rendering are also
timed separately, and a second table compares render settings side by side in the same run.

    python benchmarks/sim_speed.py                 # all tasks, 60 steps each
    python benchmarks/sim_speed.py --steps 200 --json sim_speed.json
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time
from pathlib import Path

import numpy as np

import fovit_robot


def wiggle_actions(env, steps: int) -> np.ndarray:
    """(steps, 21) smooth joint targets around the home pose (grippers opening and closing)."""
    t = np.arange(steps)[:, None] * (1 / env.fps)
    phase = np.arange(21)[None, :]
    actions = env.home_action()[None, :] + 0.15 * np.sin(2 * np.pi * 0.3 * t + phase)
    actions[:, [6, 13]] = 0.5 + 0.5 * np.sin(2 * np.pi * 0.2 * t)
    return actions


def time_task(task: str, steps: int, size: tuple[int, int], repeats: int) -> dict[str, float]:
    """Best-of-``repeats`` timings of one task: steps/s with a render, ms physics and ms render."""
    env = fovit_robot.make(task, cameras=("left_eye",), image_size=size)
    physics_only = fovit_robot.make(task, cameras=())
    actions = wiggle_actions(env, steps)
    best = {"steps_per_s": 0.0, "physics_ms": np.inf, "render_ms": np.inf}
    for _ in range(repeats):
        env.reset(seed=0)
        env.step(actions[0])  # warm-up (renderer creation, caches)
        start = time.perf_counter()
        for action in actions:
            env.step(action)
        best["steps_per_s"] = max(best["steps_per_s"], steps / (time.perf_counter() - start))

        physics_only.reset(seed=0)  # the same steps without rendering
        start = time.perf_counter()
        for action in actions:
            physics_only.step(action)
        best["physics_ms"] = min(best["physics_ms"], 1e3 * (time.perf_counter() - start) / steps)

        start = time.perf_counter()
        for _ in range(steps):
            env.render_camera("left_eye")
        best["render_ms"] = min(best["render_ms"], 1e3 * (time.perf_counter() - start) / steps)
    env.close()
    return best


def time_render_settings(size: tuple[int, int], frames: int, repeats: int) -> dict[str, float]:
    """ms per left-eye frame of CubeTransfer under different render settings, side by side."""
    settings = {
        "default (no MSAA, no shadows)": {},
        "antialias=True (4x MSAA)": {"antialias": True},
        "shadows=True": {"shadows": True},
    }
    envs = {
        name: fovit_robot.make("CubeTransfer", image_size=size, **kw)
        for name, kw in settings.items()
    }
    for env in envs.values():
        env.reset(seed=0)
        env.render_camera("left_eye")
    best = dict.fromkeys(envs, np.inf)
    for _ in range(repeats):  # interleaved so load changes hit every setting alike
        for name, env in envs.items():
            start = time.perf_counter()
            for _ in range(frames):
                env.render_camera("left_eye")
            best[name] = min(best[name], 1e3 * (time.perf_counter() - start) / frames)
    for env in envs.values():
        env.close()
    return best


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--steps", type=int, default=60, help="environment steps per task")
    parser.add_argument("--repeats", type=int, default=3, help="best of this many runs")
    parser.add_argument("--height", type=int, default=240)
    parser.add_argument("--width", type=int, default=320)
    parser.add_argument("--tasks", nargs="*", default=None, help="default: all")
    parser.add_argument("--json", type=Path, default=None, help="also write the results here")
    args = parser.parse_args()
    size = (args.height, args.width)
    try:  # CubeTransfer or cube_transfer
        tasks = [fovit_robot.resolve_task_name(t) for t in args.tasks or fovit_robot.list_tasks()]
    except (TypeError, ValueError) as error:
        parser.error(str(error))

    print(
        f"MUJOCO_GL={os.environ.get('MUJOCO_GL')} cpus={os.cpu_count()} "
        f"{platform.processor() or platform.machine()} load={os.getloadavg()[0]:.1f}"
    )
    print(f"8.33 Hz steps with one {size[0]}x{size[1]} left-eye render, best of {args.repeats}")
    print(f"{'task':<15}{'steps/s':>9}{'physics ms':>12}{'render ms':>11}")
    results: dict[str, dict] = {"tasks": {}, "render_settings": {}}
    for i, task in enumerate(tasks, 1):
        r = time_task(task, args.steps, size, args.repeats)
        results["tasks"][task] = r
        print(
            f"{task:<15}{r['steps_per_s']:>9.1f}{r['physics_ms']:>12.1f}{r['render_ms']:>11.1f}"
            f"   [{i}/{len(tasks)}]"
        )
    rates = [r["steps_per_s"] for r in results["tasks"].values()]
    print(f"{'min over tasks':<15}{min(rates):>9.1f}")

    print(f"\nrender settings, CubeTransfer left eye {size[0]}x{size[1]} (ms/frame, side by side)")
    settings = time_render_settings(size, frames=max(10, args.steps // 2), repeats=args.repeats)
    base = next(iter(settings.values()))
    for name, ms in settings.items():
        print(f"  {name:<32}{ms:>7.1f} ms  x{ms / base:.1f}")
    results["render_settings"] = settings
    if args.json is not None:
        from fovit.utils import atomic_write_text

        atomic_write_text(json.dumps(results, indent=2), args.json)
        print(f"wrote {args.json}")


if __name__ == "__main__":
    main()

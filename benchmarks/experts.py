"""Scripted-expert success table: every task, standard and with distractors, N seeds each.

Runs without rendering (success does not depend on images; the head and gaze are still computed),
episodes spread over worker processes. Seeds are 0..N-1 in both conditions (so the object layouts
match: the distractor draw does not change the layout of a seed).

    python benchmarks/experts.py                       # 6 tasks x 2 conditions x 50 seeds
    python benchmarks/experts.py --tasks CubeTransfer PegInsertion --seeds 20 --workers 2
    python benchmarks/experts.py --json expert_success.json --failures
"""

from __future__ import annotations

import argparse
import json
import os
import time
from collections import defaultdict

from fovit.utils import atomic_write_text

os.environ.setdefault("MUJOCO_GL", "egl")

_CACHE: dict = {}


def _init() -> None:
    import torch

    torch.set_num_threads(1)


def _episode(job: tuple[str, bool, int]) -> dict:
    import fovit_robot
    from fovit_robot import experts

    task, distractors, seed = job
    key = (task, distractors)
    if key not in _CACHE:
        env = fovit_robot.make(task, cameras=(), distractors=distractors)
        _CACHE[key] = (env, experts.get(task, fps=env.fps))
    env, expert = _CACHE[key]
    start = time.perf_counter()
    result = experts.run_episode(env, expert, seed)
    return {
        "task": task,
        "distractors": distractors,
        "seed": seed,
        "success": result.success,
        "steps": result.steps,
        "max_stage": result.max_stage,
        "seconds": time.perf_counter() - start,
    }


def main() -> None:
    from fovit.training import ProgressBar
    from fovit_robot import experts

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--tasks", nargs="*", default=None, help="default: every expert")
    parser.add_argument("--seeds", type=int, default=50)
    parser.add_argument("--first-seed", type=int, default=0)
    parser.add_argument(
        "--conditions",
        nargs="*",
        default=["standard", "distractors"],
        choices=["standard", "distractors"],
    )
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--json", default=None, help="also write every episode's result here")
    parser.add_argument("--failures", action="store_true", help="list failed seeds")
    args = parser.parse_args()
    try:  # CubeTransfer or cube_transfer
        tasks = [experts.resolve_task_name(t) for t in (args.tasks or experts.list_experts())]
    except (TypeError, ValueError) as error:
        parser.error(str(error))
    jobs = [
        (task, condition == "distractors", seed)
        for task in tasks
        for condition in args.conditions
        for seed in range(args.first_seed, args.first_seed + args.seeds)
    ]
    start = time.perf_counter()
    results = []
    bar = ProgressBar(len(jobs), desc="expert episodes", unit="ep", item_unit="steps")
    with bar:
        if args.workers > 1:
            import multiprocessing

            context = multiprocessing.get_context("spawn")
            with context.Pool(args.workers, initializer=_init) as pool:
                for result in pool.imap_unordered(_episode, jobs):
                    results.append(result)
                    bar.update(items=result["steps"])
        else:
            _init()
            for job in jobs:
                results.append(_episode(job))
                bar.update(items=results[-1]["steps"])
    wall = time.perf_counter() - start

    table: dict = defaultdict(list)
    for result in results:
        table[(result["task"], result["distractors"])].append(result)
    header = f"{'task':<15}" + "".join(f"{c:>22}" for c in args.conditions) + f"{'steps':>8}"
    print(
        f"\nScripted-expert success, {args.seeds} seeds per condition (seeds {args.first_seed}..)"
    )
    print(header)
    print("-" * len(header))
    for task in tasks:
        row = f"{task:<15}"
        steps = []
        for condition in args.conditions:
            episodes = table[(task, condition == "distractors")]
            wins = sum(e["success"] for e in episodes)
            row += f"{wins:>10}/{len(episodes):<3} = {100 * wins / max(1, len(episodes)):5.1f}%"
            steps += [e["steps"] for e in episodes if e["success"]]
        row += f"{sum(steps) / max(1, len(steps)):8.1f}"
        print(row)
    total_steps = sum(r["steps"] for r in results)
    episode_seconds = sum(r["seconds"] for r in results)
    print(
        f"\n{len(results)} episodes, {total_steps} env steps in {wall:.0f} s wall "
        f"({args.workers} workers); {1e3 * episode_seconds / max(1, total_steps):.1f} ms per "
        "step per worker (physics + IK + gaze, no rendering)"
    )
    if args.failures:
        for (task, distractors), episodes in sorted(table.items()):
            failed = sorted((e["seed"], e["max_stage"]) for e in episodes if not e["success"])
            if failed:
                label = "distractors" if distractors else "standard"
                print(f"failed {task} {label}: (seed, max stage) {failed}")
    if args.json:
        atomic_write_text(json.dumps(results, indent=1) + "\n", args.json)


if __name__ == "__main__":
    main()

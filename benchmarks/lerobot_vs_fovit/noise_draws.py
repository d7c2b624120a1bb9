"""One policy, the same 50 start states, other draws of the flow noise.

    python benchmarks/lerobot_vs_fovit/noise_draws.py POLICY global 1000000 2000000 > draws.jsonl

``python -m fovit_robot.eval`` seeds each episode's flow noise with the episode seed;
``lerobot-eval`` calls ``policy.reset()`` without one, so the noise comes from torch's generator,
which it seeds once (``--seed``). ``global`` evaluates as lerobot-eval does (torch seeded with
100000 once); an integer N seeds episode i's noise with 100000 + i + N. Everything else is
``fovit_robot.eval``'s own episode loop. Prints one JSON line per draw.
"""

from __future__ import annotations

import json
import sys

import torch

from fovit_robot.eval import DEFAULT_SEED_BASE, run_episode, wilson_interval
from fovit_robot.policy import GazePolicy, PolicyRollout
from fovit_robot.sim.env import AlohaEnv


def draw(path: str, mode: str, episodes: int = 50) -> dict:
    rollout = PolicyRollout(GazePolicy.load(path).eval())
    reset = rollout.reset
    if mode == "global":
        torch.manual_seed(DEFAULT_SEED_BASE)
        rollout.reset = lambda seed=None: reset(None)  # type: ignore[method-assign]
    else:
        offset = int(mode)
        rollout.reset = lambda seed=None: reset(None if seed is None else seed + offset)  # type: ignore[method-assign]
    env = AlohaEnv("CubeTransfer")
    wins = [
        bool(run_episode(rollout, env, DEFAULT_SEED_BASE + i)[0].success) for i in range(episodes)
    ]
    env.close()
    low, high = wilson_interval(sum(wins), episodes)
    return {"policy": path, "noise": mode, "episodes": episodes, "successes": sum(wins),
            "ci_low": low, "ci_high": high, "wins": wins}  # fmt: skip


if __name__ == "__main__":
    if len(sys.argv) < 3:
        raise SystemExit(__doc__)
    torch.set_num_threads(1)
    for mode in sys.argv[2:]:
        print(json.dumps(draw(sys.argv[1], mode)), flush=True)

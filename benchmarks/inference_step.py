"""Policy inference on one CPU thread: an action chunk, a control step, and evaluation throughput.

    python benchmarks/inference_step.py                      # all four variants
    python benchmarks/inference_step.py --variants fov-act --episodes 0   # no simulator
    python benchmarks/inference_step.py --batch 1 8          # chunk cost at several batch sizes

Per variant (``cpu`` preset, untrained weights: the cost does not depend on them), on this process's
CPU clock, alternating between the two:

- **baseline**: the policy as it was before the throughput work (fovit 41404b9): ImageNet
  normalisation in two passes over the frame, and the flow transformer projecting the image
  tokens' cross-attention keys and values again at each of the 8 Euler steps;
- **optimised**: the policy as it is.

Printed: ms per action chunk (``predict_chunk``: foveation, ViT, Q-Former and 8 Euler steps of the
flow transformer) at each batch size, split into encoding and flow sampling; ms per control step of
``select_action`` (a new chunk every ``config.replan_every`` steps, temporal ensembling); and, with
``--episodes N`` (needs the simulator), CubeTransfer episodes per CPU-minute of
:func:`fovit_robot.eval.evaluate_policy` with its simulator step time.
"""

from __future__ import annotations

import argparse
import os
import statistics
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import torch

from fovit_robot.policy import GazePolicy, PolicyRollout, make_config
from fovit_robot.policy.modeling import observation_to_batch

VARIANTS = ("fine", "coarse", "fov-act", "fov-unet")
CLOCK = time.process_time


def _policy(variant: str, baseline: bool) -> GazePolicy:
    config = make_config(variant, "cpu")
    torch.manual_seed(0)
    unet = None
    if config.gaze_source == "unet":
        from fovit_robot.gaze import GazeUNet

        unet = GazeUNet(decoder_channels=(64, 32, 16, 16, 8))
    policy = GazePolicy(config, gaze_model=unet).eval()
    if baseline:  # two-pass normalisation; the image tokens projected again at every Euler step
        mean, std = -policy.image_shift / policy.image_scale, 1.0 / policy.image_scale
        policy._normalized_images = lambda batch: (policy._raw_images(batch) - mean) / std
        policy.flow.project_image_tokens = lambda tokens: None
    return policy


def _observation(rng: np.random.Generator) -> dict:
    return {
        "agent_pos": rng.uniform(-0.5, 0.5, 21).astype(np.float32),
        "pixels": {"left_eye": rng.integers(0, 256, (240, 320, 3), dtype=np.uint8)},
    }


def _median_ms(functions: dict[str, Callable[[], object]], repeats: int) -> dict[str, float]:
    """Median CPU ms of each function, calls alternating, after one untimed call each."""
    times: dict[str, list[float]] = {name: [] for name in functions}
    for round_ in range(repeats + 1):
        for name, function in functions.items():
            start = CLOCK()
            function()
            if round_:
                times[name].append(CLOCK() - start)
    return {name: 1e3 * statistics.median(values) for name, values in times.items()}


def chunk_costs(variant: str, batch_sizes: list[int], repeats: int) -> dict[str, dict]:
    policies = {"baseline": _policy(variant, True), "optimised": _policy(variant, False)}
    rng = np.random.default_rng(0)
    rows: dict[str, dict] = {}
    for size in batch_sizes:
        observations = [_observation(rng) for _ in range(size)]
        config = policies["optimised"].config
        singles = [
            observation_to_batch(o, config.image_key, "cpu", config.state_key) for o in observations
        ]
        batch = {k: torch.cat([s[k] for s in singles]) for k in singles[0]}
        timed: dict[str, Callable[[], object]] = {
            name: (lambda p=policy, b=batch: p.predict_chunk(b))
            for name, policy in policies.items()
        }
        encode = torch.no_grad()(policies["optimised"].encode)
        timed["optimised encode"] = lambda b=batch, e=encode: e(b)
        rows[f"batch {size}"] = _median_ms(timed, repeats)
    steps = {}
    for name, policy in policies.items():
        rollout = PolicyRollout(policy)
        rollout.reset(seed=0)
        config, observation = policy.config, _observation(rng)

        def control_step(rollout=rollout, config=config, observation=observation) -> None:
            batch = observation_to_batch(observation, config.image_key, "cpu", config.state_key)
            rollout.select_action(batch)

        control_step()
        start = CLOCK()
        count = 4 * policy.config.replan_every
        for _ in range(count):
            control_step()
        steps[name] = 1e3 * (CLOCK() - start) / count
    rows["select_action"] = steps
    return rows


def episodes_per_cpu_minute(variant: str, episodes: int) -> dict[str, float]:
    os.environ.setdefault("MUJOCO_GL", "egl")
    from fovit_robot.eval import evaluate_policy
    from fovit_robot.sim import make

    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "policy.safetensors"
        _policy(variant, False).save(path)
        start = CLOCK()
        result = evaluate_policy(path, "CubeTransfer", episodes=episodes, progress=False)
        seconds = CLOCK() - start
    env = make("CubeTransfer")
    observation, _ = env.reset(seed=0)
    start = CLOCK()
    for _ in range(20):
        observation, *_ = env.step(observation["agent_pos"])
    env_ms = 1e3 * (CLOCK() - start) / 20
    env.close()
    steps = result.summary().get("mean_steps", float("nan")) * episodes
    return {
        "episodes_per_cpu_min": episodes / (seconds / 60),
        "ms_per_env_step_total": 1e3 * seconds / steps,
        "ms_per_sim_step": env_ms,
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--variants", nargs="+", default=list(VARIANTS), choices=VARIANTS)
    parser.add_argument("--batch", nargs="+", type=int, default=[1, 8])
    parser.add_argument("--repeats", type=int, default=10)
    parser.add_argument("--episodes", type=int, default=2, help="0: skip the simulator")
    args = parser.parse_args()
    torch.set_num_threads(1)
    print(f"torch {torch.__version__}, 1 thread, process CPU time (median of {args.repeats})")
    for variant in args.variants:
        rows = chunk_costs(variant, args.batch, args.repeats)
        print(f"\n{variant}")
        for label, values in rows.items():
            what = "ms per control step" if label == "select_action" else "ms per chunk"
            parts = ", ".join(f"{name} {ms:.1f}" for name, ms in values.items())
            print(f"  {label:14s} {what}: {parts}")
        if args.episodes:
            found = episodes_per_cpu_minute(variant, args.episodes)
            print(
                f"  evaluation: {found['episodes_per_cpu_min']:.1f} CubeTransfer episodes per "
                f"CPU-minute ({found['ms_per_env_step_total']:.0f} ms per control step, of which "
                f"the simulator {found['ms_per_sim_step']:.0f} ms)"
            )


if __name__ == "__main__":
    main()

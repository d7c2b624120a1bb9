"""Evaluate a trained policy in the simulator.

``python -m fovit_robot.eval RUN --episodes 50 [--distractors] [--video OUT.mp4] [--workers 2]``

Episode ``i`` resets the environment with seed ``seed_base + i`` (default base 100000, disjoint from
the recording seeds 0, 1, ...), so every policy meets the same start states. Prints the success
rate with a 95% Wilson interval and the fraction of episodes that reached each task stage;
``--video`` writes the left-eye view of the first episodes with the gaze and the foveation pattern
drawn. Several environments run in parallel processes with ``--workers``.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from fovit.files import read_json
from fovit_robot.vocab import PIXELS_KEY, resolve_task_name

if TYPE_CHECKING:
    import torch

DEFAULT_SEED_BASE = 100_000


def wilson_interval(successes: int, trials: int, z: float = 1.959964) -> tuple[float, float]:
    """95% (by default) Wilson score interval of a binomial proportion.

    Raises:
        ValueError: trials < 1 or successes outside [0, trials].
    """
    if trials < 1 or not 0 <= successes <= trials:
        raise ValueError(
            f"wilson_interval: need 0 <= successes <= trials >= 1, got {successes}/{trials}"
        )
    p = successes / trials
    denominator = 1 + z * z / trials
    centre = (p + z * z / (2 * trials)) / denominator
    half = z * math.sqrt(p * (1 - p) / trials + z * z / (4 * trials * trials)) / denominator
    return max(0.0, centre - half), min(1.0, centre + half)


@dataclass
class EpisodeResult:
    """One evaluation episode: its seed, success, the highest stage reached and its length."""

    seed: int
    success: bool
    max_stage: int
    steps: int


@dataclass
class EvalResult:
    """All episodes of one evaluation."""

    task: str
    distractors: bool
    max_reward: int
    episodes: list[EpisodeResult] = field(default_factory=list)

    @property
    def successes(self) -> int:
        return sum(e.success for e in self.episodes)

    @property
    def success_rate(self) -> float:
        return self.successes / len(self.episodes) if self.episodes else float("nan")

    def stage_rates(self) -> list[float]:
        """Fraction of episodes that reached stage >= k, for k = 1 .. max_reward."""
        n = max(1, len(self.episodes))
        return [
            sum(e.max_stage >= k for e in self.episodes) / n for k in range(1, self.max_reward + 1)
        ]

    def summary(self) -> dict[str, Any]:
        """JSON-friendly figures: success rate, its 95% interval, per-stage rates, mean length."""
        low, high = wilson_interval(self.successes, len(self.episodes))
        return {
            "task": self.task,
            "distractors": self.distractors,
            "episodes": len(self.episodes),
            "successes": self.successes,
            "success_rate": self.success_rate,
            "ci_low": low,
            "ci_high": high,
            "stage_rates": self.stage_rates(),
            "mean_steps": float(np.mean([e.steps for e in self.episodes])),
        }

    def format(self) -> str:
        s = self.summary()
        stages = "  ".join(f"stage>={k}: {r:.0%}" for k, r in enumerate(s["stage_rates"], start=1))
        return (
            f"{s['task']}{' (distractors)' if s['distractors'] else ''}: success "
            f"{s['successes']}/{s['episodes']} = {s['success_rate']:.1%} "
            f"(95% Wilson interval {s['ci_low']:.1%} .. {s['ci_high']:.1%})\n  {stages}"
        )


# ------------------------------------------------------------------------------ one episode


def policy_view_boxes(
    frame_hw: tuple[int, int],
    foveator: Any,
    gaze: torch.Tensor | None,
    input_hw: tuple[int, int] | None = None,
) -> np.ndarray:
    """Where the tokens the policy's ViT cut lie in an env frame.

    Args:
        frame_hw: ``(H, W)`` of the frame.
        foveator: the ViT's :class:`fovit.Foveator` (``policy.vit.foveator``: its pattern, scale
            and sub-pixel setting).
        gaze: (1, 2) or (2,) foveation centre the policy used (``PolicyRollout.last_gaze``);
            None is the centre.
        input_hw: the size the policy resizes frames to before its ViT (``config.image_size``);
            None when it takes them as they are.

    Returns:
        (N, 4) float64 ``(y0, x0, y1, x1)`` in frame pixels.
    """
    from fovit import viz

    input_hw = tuple(frame_hw) if input_hw is None else tuple(input_hw)
    boxes = viz.image_boxes(foveator, input_hw, gaze)
    to_frame = np.array([frame_hw[0] / input_hw[0], frame_hw[1] / input_hw[1]] * 2)
    return boxes * to_frame


def draw_overlay(
    image: np.ndarray,
    foveator: Any,
    gaze: torch.Tensor | None,
    input_hw: tuple[int, int] | None = None,
) -> np.ndarray:
    """The frame (H, W, 3) uint8 with the boxes of the policy's tokens and its gaze drawn on it
    (arguments as :func:`policy_view_boxes`)."""
    from fovit import viz

    boxes = policy_view_boxes(image.shape[:2], foveator, gaze, input_hw)
    return viz.draw_boxes(image, boxes, foveator.pattern.levels, gaze)


def run_episode(
    rollout: Any,
    env: Any,
    seed: int,
    distractors: bool = False,
    record: bool = False,
) -> tuple[EpisodeResult, list[np.ndarray]]:
    """Roll one seeded episode out; returns its result and (if ``record``) the annotated frames.

    Args:
        rollout: a :class:`fovit_robot.policy.PolicyRollout` of the policy (one environment).
        env: the task's environment.
    """
    from fovit_robot.policy import observation_to_batch

    policy = rollout.policy
    config = policy.config
    device = next(policy.parameters()).device
    camera = config.image_key.rsplit(".", 1)[-1]
    foveator, input_hw = policy.vit.foveator, config.image_size  # what the ViT cut
    observation, info = env.reset(seed=int(seed), options={"distractors": distractors})
    rollout.reset(seed=int(seed))
    frames: list[np.ndarray] = []
    gaze = None
    max_stage, steps, success = int(info.get("stage", 0)), 0, bool(info.get("is_success", False))
    while not success:
        batch = observation_to_batch(observation, config.image_key, device, config.state_key)
        action = rollout.select_action(batch)[0].cpu().numpy().astype(np.float32)
        if record:
            gaze = None if rollout.last_gaze is None else rollout.last_gaze[:1].cpu()
            frames.append(draw_overlay(observation[PIXELS_KEY][camera], foveator, gaze, input_hw))
        observation, reward, terminated, truncated, info = env.step(action)
        steps += 1
        max_stage = max(max_stage, int(info["stage"]))
        success = bool(info["is_success"])
        if terminated or truncated:
            break
    if record:
        frames.append(draw_overlay(observation[PIXELS_KEY][camera], foveator, gaze, input_hw))
    return EpisodeResult(int(seed), success, max_stage, steps), frames


# ----------------------------------------------------------------------------------- workers

_WORKER: dict[str, Any] = {}


def _worker_init(policy_path: str, task: str, env_kwargs: dict[str, Any], threads: int) -> None:
    import torch

    from fovit_robot import make
    from fovit_robot.policy import GazePolicy, PolicyRollout

    torch.set_num_threads(threads)
    _WORKER["rollout"] = PolicyRollout(GazePolicy.load(policy_path).eval())
    _WORKER["env"] = make(task, **env_kwargs)


def _worker_episode(seed: int, distractors: bool, record: bool) -> tuple[EpisodeResult, list]:
    return run_episode(_WORKER["rollout"], _WORKER["env"], seed, distractors, record)


def evaluate_policy(
    policy: str | os.PathLike,
    task: str | None,
    episodes: int = 50,
    *,
    distractors: bool = False,
    workers: int = 1,
    seed_base: int = DEFAULT_SEED_BASE,
    video: str | os.PathLike | None = None,
    video_episodes: int = 1,
    max_steps: int | None = None,
    progress: bool = True,
) -> EvalResult:
    """Evaluate a saved policy on ``episodes`` seeded episodes.

    Args:
        policy: a policy file (``policy.safetensors`` / ``best.safetensors``) or a training run
            directory.
        task: simulator task (``CubeTransfer`` or ``cube_transfer``); None: the task of the run's
            dataset (from the run's ``run.json``).
        episodes: number of episodes; episode i uses seed ``seed_base + i``.
        distractors: add the distractor objects.
        workers: parallel environment processes (1: in this process).
        video: optional mp4 path for the first ``video_episodes`` episodes.
        max_steps: episode limit; default the task's (50 steps for CubeTransfer).
        progress: show a progress bar.

    Raises:
        ValueError: bad arguments.
        FileNotFoundError: no policy there.
        fovit.checkpoint.CheckpointError: not an intact policy file (nothing in it is executed).
        ImportError: the simulator's dependencies are missing.
    """
    from fovit.training import ProgressBar

    if isinstance(episodes, bool) or not isinstance(episodes, int) or episodes < 1:
        raise ValueError(f"evaluate_policy: episodes must be a positive int, got {episodes!r}")
    if isinstance(workers, bool) or not isinstance(workers, int) or workers < 1:
        raise ValueError(f"evaluate_policy: workers must be a positive int, got {workers!r}")
    if max_steps is not None and (
        isinstance(max_steps, bool) or not isinstance(max_steps, int) or max_steps < 1
    ):
        raise ValueError(
            f"evaluate_policy: max_steps must be None or an int >= 1, got {max_steps!r}"
        )
    if isinstance(seed_base, bool) or not isinstance(seed_base, int) or seed_base < 0:
        raise ValueError(f"evaluate_policy: seed_base must be an int >= 0, got {seed_base!r}")
    if task is not None:
        task = resolve_task_name(task)  # a ValueError naming the known tasks, before any work
    if video is not None:
        from fovit.cli import check_output_file

        check_output_file(video, "video")
    from fovit_robot.policy import GazePolicy
    from fovit_robot.policy.modeling import policy_file

    path = Path(policy_file(policy))
    probe = GazePolicy.load(path)  # verified before anything else reads the run
    task = resolve_task_name(_task_of_run(policy) if task is None else task)
    camera = probe.config.image_key.rsplit(".", 1)[-1]
    env_kwargs = {
        "cameras": (camera,),
        "image_size": tuple(probe.config.image_size),
        "max_episode_steps": max_steps,
    }
    seeds = [seed_base + i for i in range(episodes)]
    record = set(seeds[: video_episodes if video else 0])
    result: EvalResult | None = None
    frames: dict[int, list[np.ndarray]] = {}
    bar = ProgressBar(episodes, desc=f"eval {task}", unit="ep", enabled=None if progress else False)

    def collect(outcome: EpisodeResult, episode_frames: list) -> None:
        result.episodes.append(outcome)
        if episode_frames:
            frames[outcome.seed] = episode_frames
        bar.update(1, success=f"{result.successes}/{len(result.episodes)}")

    if workers == 1:
        import torch

        from fovit_robot import make

        env = make(task, **env_kwargs)
        result = EvalResult(task, distractors, int(env.task.max_reward))
        from fovit_robot.policy import PolicyRollout

        rollout = PolicyRollout(probe.eval())
        with torch.no_grad():
            for seed in seeds:
                collect(*run_episode(rollout, env, seed, distractors, seed in record))
        env.close()
    else:
        import multiprocessing
        from concurrent.futures import ProcessPoolExecutor, as_completed

        from fovit_robot import make

        probe_env = make(task, cameras=())
        result = EvalResult(task, distractors, int(probe_env.task.max_reward))
        probe_env.close()
        del probe
        threads = max(1, (os.cpu_count() or 1) // workers)
        context = multiprocessing.get_context("spawn")
        with ProcessPoolExecutor(
            workers, mp_context=context, initializer=_worker_init,
            initargs=(str(path), task, env_kwargs, threads),
        ) as pool:  # fmt: skip
            futures = [pool.submit(_worker_episode, s, distractors, s in record) for s in seeds]
            for future in as_completed(futures):
                collect(*future.result())
    bar.close()
    result.episodes.sort(key=lambda e: e.seed)
    if video:
        write_video([f for s in sorted(frames) for f in frames[s]], video)
    return result


def write_video(frames: Sequence[np.ndarray], path: str | os.PathLike, fps: float = 8.33) -> Path:
    """Write RGB frames (H, W, 3) uint8 to an mp4 (OpenCV, mp4v): a unique temporary name beside
    ``path``, then renamed (``fovit.utils.atomic_path``), so two evaluations never collide."""
    import cv2

    from fovit.utils import atomic_path

    if not frames:
        raise ValueError("write_video: no frames")
    path = Path(path)
    height, width = frames[0].shape[:2]
    with atomic_path(path) as temporary:
        fourcc = cv2.VideoWriter_fourcc(*"mp4v")
        writer = cv2.VideoWriter(str(temporary), fourcc, fps, (width, height))
        if not writer.isOpened():
            raise RuntimeError(f"write_video: OpenCV cannot write {path} (no mp4v encoder?)")
        try:
            for frame in frames:
                writer.write(cv2.cvtColor(np.ascontiguousarray(frame), cv2.COLOR_RGB2BGR))
        finally:
            writer.release()
    return path


def build_parser() -> argparse.ArgumentParser:
    """The options of ``python -m fovit_robot.eval``."""
    from fovit.cli import OneLineArgumentParser

    parser = OneLineArgumentParser(
        prog="python -m fovit_robot.eval",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument("run", help="training run directory or policy file")
    parser.add_argument("--task", default=None, help="default: the task of the run's dataset")
    parser.add_argument("--episodes", type=int, default=50)
    parser.add_argument("--distractors", action="store_true")
    parser.add_argument("--workers", type=int, default=1, help="parallel environment processes")
    parser.add_argument("--seed-base", type=int, default=DEFAULT_SEED_BASE)
    parser.add_argument("--video", default=None, help="mp4 of the first episode(s)")
    parser.add_argument("--video-episodes", type=int, default=1)
    parser.add_argument("--max-steps", type=int, default=None, help="default: the task's limit")
    parser.add_argument("--json", default=None, help="also write the summary to this JSON file")
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    from fovit.cli import run_command

    return run_command("python -m fovit_robot.eval", lambda: _run(args))


def _check_arguments(args: argparse.Namespace) -> None:
    """Every option, before the policy is loaded or an episode rolled out.

    Raises:
        fovit.cli.UsageError: naming the option, its value and what was expected.
    """
    from fovit.cli import UsageError, check_input, check_output_file

    for option, value, minimum in (
        ("--episodes", args.episodes, 1),
        ("--workers", args.workers, 1),
        ("--video-episodes", args.video_episodes, 1),
        ("--seed-base", args.seed_base, 0),
        ("--max-steps", args.max_steps, 1),
    ):
        if value is not None and value < minimum:
            raise UsageError(f"{option} must be an int >= {minimum}, got {value}")
    if args.task is not None:
        try:
            resolve_task_name(args.task)
        except ValueError as error:
            raise UsageError(f"--task: {error}") from None
    check_input(args.run, "run", "a training run folder or a policy file")
    check_output_file(args.json, "--json")
    check_output_file(args.video, "--video")


def _run(args: argparse.Namespace) -> int:
    _check_arguments(args)
    result = evaluate_policy(
        args.run, args.task, args.episodes, distractors=args.distractors, workers=args.workers,
        seed_base=args.seed_base, video=args.video, video_episodes=args.video_episodes,
        max_steps=args.max_steps,
    )  # fmt: skip
    print(result.format())
    if args.json:
        write_json(result, args.json)
    return 0


def write_json(result: EvalResult, path: str | os.PathLike) -> None:
    """Write ``result``'s summary and its episodes (``per_episode``) to the JSON file ``path``
    (what ``--json`` writes)."""
    from fovit.utils import atomic_write_text

    payload = {**result.summary(), "per_episode": [asdict(e) for e in result.episodes]}
    atomic_write_text(json.dumps(payload, indent=2), path)


def _task_of_run(run: str | os.PathLike) -> str:
    path = Path(run)
    run_file = (path if path.is_dir() else path.parent) / "run.json"
    if not run_file.exists():
        raise FileNotFoundError(f"{str(run_file)!r} not found: pass --task to say what to evaluate")
    run_info = read_json(run_file, "a training run's run.json")
    if isinstance(run_info, dict) and isinstance(run_info.get("task"), str):
        return run_info["task"]
    if not isinstance(run_info, dict) or not isinstance(run_info.get("data"), str):
        raise FileNotFoundError(
            f"{str(run_file)!r} records neither the task nor the data: pass --task to say what "
            "to evaluate"
        )
    from fovit_robot.data import read_dataset_meta  # runs written before "task" was recorded

    return read_dataset_meta(run_info["data"]).task


if __name__ == "__main__":
    sys.exit(main())

"""Record scripted-expert demonstrations into a dataset (``python -m fovit_robot.record``).

    python -m fovit_robot.record --task cube_transfer --episodes 100 --out data/cube
    python -m fovit_robot.record --task cube_transfer --episodes 100 --out data/cube --resume
    python -m fovit_robot.record --out data/cube --export-frames data/cube_frames   # PNGs for MAE

Attempt ``i`` uses env seed ``--seed + i``; only successful episodes are kept (the index remembers
the failed seeds too, so ``--resume`` continues after the last attempted seed until the dataset
holds ``--episodes`` episodes). Every episode is committed atomically by
``fovit_robot.data.DatasetWriter``: an interrupted run keeps every finished episode.

Every argument is checked before anything is written or rolled out (a bad one exits with status 2
and a one-line ``error: ...``). ``--resume`` appends only under the dataset's own settings: a
different task, image size, ``--distractors`` or ``--lighting`` is refused, naming each change
(``distractors False -> True``); a dataset whose ``meta.json`` was lost is re-indexed from its
verified episode files first. ``--export-frames`` without ``--episodes`` only exports, and needs an
existing dataset.

Per frame the dataset stores the left-eye image, ``agent_pos`` as the state, the expert's action,
the left and right gaze and the task stage before the step (see README "Dataset format").
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from fovit_robot.sim.options import check_image_size, check_lighting
from fovit_robot.vocab import (
    AGENT_POS_KEY,
    FRAME_FIELDS,
    PIXELS_KEY,
    UPSTREAM_FPS,
    resolve_task_name,
)

__all__ = ["RecordSummary", "main", "record"]


@dataclass
class Episode:
    """One rolled-out episode, ready to be written."""

    seed: int
    success: bool
    max_stage: int
    frames: dict[str, list[Any]]

    @property
    def num_frames(self) -> int:
        return len(self.frames["image"])


@dataclass
class RecordSummary:
    """What ``record`` did.

    Attributes:
        kept: successful episodes written in this run.
        attempts: episodes rolled out in this run.
        total_episodes: episodes in the dataset now.
        frames: frames rolled out in this run (kept or not).
        seconds: wall time of this run.
        out: the dataset directory.
    """

    kept: int
    attempts: int
    total_episodes: int
    frames: int
    seconds: float
    out: Path

    @property
    def success_rate(self) -> float:
        return self.kept / self.attempts if self.attempts else float("nan")

    @property
    def frames_per_second(self) -> float:
        return self.frames / self.seconds if self.seconds > 0 else float("nan")

    def format(self) -> str:
        rate = f"{100 * self.success_rate:.1f}%" if self.attempts else "n/a"
        return (
            f"kept {self.kept}/{self.attempts} episodes (expert success rate {rate}); dataset "
            f"{self.out} now holds {self.total_episodes} episodes; {self.frames} frames in "
            f"{self.seconds:.1f} s ({self.frames_per_second:.1f} frames/s)"
        )


# -------------------------------------------------------------------------------- rollouts
_WORKER: dict[str, Any] = {}


def _init_worker(task: str, distractors: bool, lighting: str, image_size: tuple[int, int]) -> None:
    import torch

    import fovit_robot
    from fovit_robot import experts

    torch.set_num_threads(1)  # tiny IK solves: threads only add overhead
    env = fovit_robot.make(
        task,
        cameras=("left_eye",),
        image_size=image_size,
        distractors=distractors,
        lighting=lighting,
    )
    _WORKER["env"] = env
    _WORKER["expert"] = experts.get(task, fps=env.fps, image_size=image_size)


def _rollout(seed: int) -> Episode:
    from fovit_robot.experts import run_episode

    env, expert = _WORKER["env"], _WORKER["expert"]
    frames: dict[str, list[Any]] = {field: [] for field in FRAME_FIELDS}

    def keep(observation, info, action, gaze, gaze_right) -> None:
        frames["image"].append(observation[PIXELS_KEY]["left_eye"])
        frames["state"].append(np.asarray(observation[AGENT_POS_KEY], dtype=np.float32))
        frames["action"].append(np.asarray(action, dtype=np.float32))
        frames["gaze"].append(np.asarray(gaze, dtype=np.float32))
        frames["gaze_right"].append(np.asarray(gaze_right, dtype=np.float32))
        frames["stage"].append(int(info["stage"]))

    result = run_episode(env, expert, seed, on_step=keep)
    return Episode(seed, result.success, result.max_stage, frames)


def _episodes(seeds: Iterator[int], workers: int, init_args: tuple) -> Iterator[Episode]:
    if workers <= 1:
        import torch

        threads = torch.get_num_threads()
        try:
            _init_worker(*init_args)
            for seed in seeds:
                yield _rollout(seed)
        finally:
            torch.set_num_threads(threads)
            env = _WORKER.pop("env", None)  # absent when building it failed: keep that error
            if env is not None:
                env.close()
            _WORKER.clear()
        return
    import multiprocessing

    context = multiprocessing.get_context("spawn")  # no inherited GL or torch thread state
    with context.Pool(workers, initializer=_init_worker, initargs=init_args) as pool:
        yield from pool.imap(_rollout, seeds)


# -------------------------------------------------------------------------------- recording
def record(
    task: str,
    episodes: int,
    out: str | os.PathLike,
    *,
    seed: int = 0,
    distractors: bool = False,
    lighting: str = "default",
    resume: bool = False,
    image_size: tuple[int, int] = (240, 320),
    max_attempts: int | None = None,
    workers: int = 1,
    progress: bool = True,
) -> RecordSummary:
    """Roll the task's expert out until ``out`` holds ``episodes`` successful episodes.

    Args:
        task: task name (``"CubeTransfer"`` or ``"cube_transfer"``).
        episodes: episodes the dataset should hold at the end.
        out: dataset directory.
        seed: env seed of the first attempt; attempt i uses ``seed + i``.
        distractors: place the distractor objects.
        lighting: "default" or "random".
        resume: append to an existing dataset, continuing after its last attempted seed.
        image_size: (H, W) of the recorded left-eye images.
        max_attempts: give up after this many attempts in this run (default 2 * missing + 10).
        workers: parallel rollout processes (episodes are still written in seed order).
        progress: show a progress bar.

    Returns:
        A ``RecordSummary``.
    """
    from fovit_robot.data import DatasetWriter
    from fovit_robot.data.progress import episode_bar

    # everything is checked before the dataset is opened: a bad argument writes nothing
    name = resolve_task_name(task)
    _check_int(episodes, "episodes", 0)
    _check_int(seed, "seed", 0)
    _check_int(workers, "workers", 1)
    if max_attempts is not None:
        _check_int(max_attempts, "max_attempts", 1)
    if not isinstance(distractors, bool):
        raise TypeError(f"distractors must be a bool, got {distractors!r}")
    check_lighting(lighting)
    height, width = check_image_size(image_size)

    # the recording conditions: a resume must keep them (DatasetWriter names any change)
    info = {
        "expert": f"fovit_robot.experts ({name})",
        "distractors": distractors,
        "lighting": lighting,
    }
    start = time.monotonic()
    with DatasetWriter(
        out, task=name, fps=UPSTREAM_FPS, resume=resume, info=info, image_size=(height, width)
    ) as writer:
        attempted = [s for s in writer.attempted_seeds if s is not None]
        next_seed = max(seed, max(attempted) + 1) if attempted else seed
        missing = max(0, episodes - writer.num_episodes)
        limit = 2 * missing + 10 if max_attempts is None else int(max_attempts)
        kept = attempts = frames = 0
        bar = episode_bar(
            episodes, f"record {name}", progress, initial=min(writer.num_episodes, episodes)
        )
        if missing:
            seeds = iter(range(next_seed, next_seed + limit))
            init_args = (name, distractors, lighting, (height, width))
            stream = _episodes(seeds, workers, init_args)
            with bar:
                for episode in stream:
                    attempts += 1
                    frames += episode.num_frames
                    writer.start_episode(episode.seed, distractors=distractors, lighting=lighting)
                    for t in range(episode.num_frames):
                        writer.add_frame(**{f: episode.frames[f][t] for f in FRAME_FIELDS})
                    entry = writer.end_episode(episode.success, max_stage=episode.max_stage)
                    kept += entry is not None
                    bar.update(
                        int(entry is not None),
                        items=episode.num_frames,
                        ok=f"{kept}/{attempts}",
                    )
                    if kept >= missing or attempts >= limit:
                        break
                stream.close()
        total = writer.num_episodes
    return RecordSummary(kept, attempts, total, frames, time.monotonic() - start, Path(out))


def _check_int(value: Any, name: str, minimum: int) -> int:
    if isinstance(value, bool) or not isinstance(value, int | np.integer):
        raise TypeError(f"{name} must be an int >= {minimum}, got {value!r}")
    if value < minimum:
        raise ValueError(f"{name} must be an int >= {minimum}, got {value!r}")
    return int(value)


def _parser() -> argparse.ArgumentParser:
    from fovit.cli import OneLineArgumentParser  # imports torch: not for `import record`

    parser = OneLineArgumentParser(
        prog="python -m fovit_robot.record",
        description="Record scripted-expert demonstrations (with synthetic gaze) into a dataset.",
        error_format="error: {message} (see {prog} --help)",  # like the checks in main()
    )
    parser.add_argument("--task", default="cube_transfer", help="e.g. cube_transfer")
    parser.add_argument(
        "--episodes",
        type=int,
        default=None,
        help="successful episodes the dataset should hold (default 100; 0 with --export-frames "
        "only exports)",
    )
    parser.add_argument("--out", required=True, help="dataset directory, e.g. data/cube")
    parser.add_argument("--seed", type=int, default=0, help="env seed of the first episode")
    parser.add_argument("--distractors", action="store_true")
    parser.add_argument("--lighting", choices=("default", "random"), default="default")
    parser.add_argument("--resume", action="store_true", help="append to an existing dataset")
    parser.add_argument("--image-size", type=int, nargs=2, default=(240, 320), metavar=("H", "W"))
    parser.add_argument("--max-attempts", type=int, default=None)
    parser.add_argument("--workers", type=int, default=1, help="parallel rollout processes")
    parser.add_argument(
        "--export-frames", default=None, metavar="DIR", help="also write the frames as PNGs"
    )
    parser.add_argument("--export-stride", type=int, default=1, help="every n-th frame")
    parser.add_argument("--no-progress", action="store_true")
    return parser


def _check_arguments(args: argparse.Namespace) -> int:
    """The episodes to record; raises ValueError for a bad combination of arguments."""
    episodes = args.episodes
    if episodes is not None and episodes < 0:
        raise ValueError(f"--episodes must be >= 0, got {episodes}")
    if args.export_stride < 1:
        raise ValueError(f"--export-stride must be >= 1, got {args.export_stride}")
    _check_folder(args.out, "--out")
    index = Path(args.out, "meta.json")
    if index.exists() and not index.is_file():
        raise ValueError(f"{index} is not a file (expected the dataset's index, meta.json)")
    if args.export_frames:
        _check_folder(args.export_frames, "--export-frames")
    has_dataset = Path(args.out, "meta.json").is_file()
    if args.export_frames:
        if not episodes and not has_dataset:  # export only, from nothing
            raise ValueError(
                f"--export-frames: no dataset at {args.out} (no meta.json); record one first "
                "with --episodes N"
            )
        if Path(args.export_frames).resolve() == Path(args.out).resolve():
            raise ValueError("--export-frames must be another folder than --out")
        if episodes is None:
            return 0
    if episodes is None:
        return 100
    if episodes == 0 and not args.export_frames:
        raise ValueError("--episodes 0 records nothing; give a positive count (or --export-frames)")
    return episodes


def _check_folder(path: str, option: str) -> None:
    """An output folder option names no file (nor a path under one)."""
    target = Path(path)
    for folder in (target, *target.parents):
        if folder.exists():
            if not folder.is_dir():
                where = "is a file" if folder == target else f"is inside the file {str(folder)!r}"
                raise ValueError(f"{option} {path!r} {where}; expected a folder")
            return


def main(argv: Sequence[str] | None = None) -> int:
    """Command-line entry point; returns the exit status."""
    from fovit.files import FolderInUseError

    args = _parser().parse_args(argv)
    try:
        episodes = _check_arguments(args)
    except ValueError as error:
        print(f"error: {error}", file=sys.stderr)
        return 2
    status = 0
    if episodes > 0:
        try:
            summary = record(
                args.task,
                episodes,
                args.out,
                seed=args.seed,
                distractors=args.distractors,
                lighting=args.lighting,
                resume=args.resume,
                image_size=tuple(args.image_size),
                max_attempts=args.max_attempts,
                workers=args.workers,
                progress=not args.no_progress,
            )
        except (FileExistsError, FolderInUseError, TypeError, ValueError) as error:  # bad
            print(f"error: {error}", file=sys.stderr)  # arguments, or a dataset that is not to
            return 2  # be appended to as asked (damaged, changed, or another writer's now)
        print(summary.format())
        if summary.total_episodes < episodes:
            print(
                f"error: only {summary.total_episodes} of {episodes} episodes after "
                f"{summary.attempts} attempts; rerun with --resume to continue",
                file=sys.stderr,
            )
            status = 1
    if args.export_frames:
        from fovit_robot.data import export_frames

        try:
            written = export_frames(
                args.out,
                args.export_frames,
                stride=args.export_stride,
                progress=not args.no_progress,
            )
        except ValueError as error:  # a corrupt episode, named
            print(f"error: {error}", file=sys.stderr)
            return 1
        print(f"wrote {len(written)} frames to {args.export_frames}")
    return status


if __name__ == "__main__":
    sys.exit(main())

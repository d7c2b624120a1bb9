"""The paper's Table III at CPU scale: a resumable grid of tasks x variants x conditions.

``python -m fovit_robot.experiment --tasks CubeTransfer ThreadNeedle HookPackage --variants fine
coarse fov-act fov-unet --budget-cpu-min 45 --out ~/runs/table3``

Per task the demonstrations are recorded once (seeds 0, 1, ..., as ``fovit_robot.record`` does)
and the task's gaze UNet is trained once (for fov-unet; its cost is reported apart, as the paper
does). Every variant then trains on the same data under the same budget of CPU minutes
(compute-matched: ``--time-clock cpu`` with a cosine schedule that spans the budget, so each
variant ends its schedule however many steps it reaches), and its final EMA policy is evaluated on
the same seeded episodes, standard and with distractors.

Every piece of work is a *stage* run in its own process with one thread (``--jobs`` of them at a
time, one per core): a process of its own keeps each stage's CPU time (its budget's clock, and
the ``cpu_s`` of its record) and its thread settings apart from the others'. The process calls
the stages' functions with their typed configs (:func:`fovit_robot.record.record`,
:func:`~fovit_robot.gaze.train.train_gaze`, :func:`fovit.mae.train`,
:func:`~fovit_robot.train.train_policy`, :func:`~fovit_robot.eval.evaluate_policy`); the command
line equivalent to each call is printed into the stage's log and kept in its record. A finished
stage writes ``stages/<stage>.json`` and is never recomputed; an interrupted grid continues where
it stopped (recording, gaze and policy training resume from their last checkpoint). Layout of
``--out``::

    experiment.json               settings; a changed setting is refused on resume
    <Task>/data/                  demonstrations
    <Task>/gaze/                  gaze UNet run (fov-unet)
    <Task>/<variant>/train/       policy run
    <Task>/<variant>/eval_<condition>.json
    <Task>/<variant>/<arm>/...    the same for another arm of the cell (below)
    pretraining/                  MAE pretraining (frames of all six tasks, one MAE per pattern)
    stages/<stage>.json           per finished stage: CPU and wall seconds, code revision, result,
                                  the equivalent commands
    logs/<stage>.log              what the stage printed
    results/table3.{json,md,png}  rebuilt whenever a stage finishes
    log.txt

Besides each cell's default *arm* (training seed 0, ViT from scratch, the grid's budget) a grid
can train more arms of the same cells: ``seed1``, ``seed2``, ... (``--seed-tasks``,
``--extra-seeds``: the seed-to-seed spread), ``mae`` (``--mae-tasks``: the ViT starts from an
MAE-pretrained encoder of the variant's pattern and trains at ``--vit-lr-pretrained``, the paper's
"With MAE Pretraining" columns; the encoders are pretrained once per pattern on frames of all six
tasks recorded with random lighting at seeds ``--mae-seed-base``.., under one CPU budget each,
``--mae-budget-cpu-min``) and ``matched`` (``--matched-task``: ``fine`` trained for
``--matched-budget-cpu-min`` and ``fov-unet`` for exactly the steps ``fine`` reached, so that
"costs more per step" and "learns less per step" come apart).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import resource
import shlex
import subprocess
import sys
import time
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from fovit.files import read_json

CONDITIONS = ("standard", "distractors")
VARIANTS = ("fine", "coarse", "fov-act", "fov-unet")
DEFAULT_TASKS = ("CubeTransfer", "ThreadNeedle", "HookPackage")
# Demonstrations per task in the paper's datasets: 200 for CubeTransfer and ThreadNeedle, 100 else.
PAPER_DEMOS = {"CubeTransfer": 200, "ThreadNeedle": 200}
VALIDATION_SEED_BASE = 200_000  # for tuning; disjoint from recording (0..) and reporting seeds
PRETRAINING = "pretraining"  # the "task" of the grid-wide MAE stages
PATTERN_OF = {"fine": "fine", "coarse": "coarse", "fov-act": "foveated", "fov-unet": "foveated"}
ARM_MAE, ARM_MATCHED = "mae", "matched"
MATCHED_VARIANTS = ("fine", "fov-unet")  # fine trains for the budget; fov-unet for fine's steps
# MAE pretraining on the grid's frames: vit_tiny with a small decoder (one CPU thread); the
# fovit.mae.TrainConfig fields besides the run's own (out, pattern, data, budget).
MAE_SETTINGS: dict[str, Any] = {
    "size": "vit_tiny", "decoder_width": 128, "decoder_depth": 2, "decoder_heads": 4,
    "batch": 16, "lr": 5e-4, "workers": 0, "threads": 1, "device": "cpu", "seed": 0,
    "save_every": 200, "keep": 1, "log_every": 50, "eval_images": 0,
}  # fmt: skip

# "Look, Focus, Act", Table III, no pretraining: success % (fine, coarse, fov-act, fov-unet).
PAPER_TABLE3: dict[str, dict[str, tuple[int, int, int, int]]] = {
    "CubeTransfer": {"standard": (72, 98, 68, 100), "distractors": (46, 76, 68, 66)},
    "ThreadNeedle": {"standard": (57, 48, 62, 74), "distractors": (24, 32, 56, 56)},
    "HookPackage": {"standard": (28, 18, 12, 56), "distractors": (32, 24, 14, 54)},
    "PegInsertion": {"standard": (26, 32, 26, 32), "distractors": (12, 18, 26, 28)},
    "SlotInsertion": {"standard": (56, 57, 60, 60), "distractors": (54, 44, 56, 52)},
    "PourTestTube": {"standard": (34, 60, 78, 84), "distractors": (12, 30, 68, 38)},
}
# The same table, "With MAE Pretraining" columns.
PAPER_TABLE3_MAE: dict[str, dict[str, tuple[int, int, int, int]]] = {
    "CubeTransfer": {"standard": (100, 100, 90, 100), "distractors": (66, 36, 68, 60)},
    "ThreadNeedle": {"standard": (84, 66, 74, 92), "distractors": (48, 40, 68, 70)},
    "HookPackage": {"standard": (68, 56, 30, 57), "distractors": (52, 30, 28, 57)},
    "PegInsertion": {"standard": (40, 32, 38, 32), "distractors": (10, 22, 34, 22)},
    "SlotInsertion": {"standard": (57, 66, 64, 70), "distractors": (64, 54, 57, 64)},
    "PourTestTube": {"standard": (68, 78, 80, 92), "distractors": (32, 34, 46, 30)},
}


@dataclass(frozen=True)
class ExperimentConfig:
    """Settings every cell of the grid shares (stored in ``experiment.json``).

    Attributes:
        budget_cpu_min: CPU minutes of policy optimisation per variant (one thread).
        demos: demonstrations per task; 0 takes the paper's count (200 CubeTransfer and
            ThreadNeedle, 100 for the others).
        image_size: (H, W) of the recorded frames.
        gaze_steps: optimizer steps of the gaze UNet.
        gaze_batch: batch size of the gaze UNet.
        gaze_lr: its learning rate.
        preset: policy size preset (``cpu`` or ``paper``).
        batch: policy batch size.
        lr: policy learning rate (the ViT's too: no pretraining).
        warmup: warm-up steps of the policy schedule.
        policy_overrides: PolicyConfig fields set for every variant (``KEY=VALUE`` strings).
        eval_episodes: episodes per evaluation; episode i uses seed ``eval_seed_base + i``.
        eval_seed_base: first evaluation seed (the same for every variant and condition).
        eval_max_steps: episode limit; 0 keeps the task's.
        checkpoint_every: policy checkpoint interval in steps.
        seed_tasks: tasks whose cells also train with each of ``extra_seeds``.
        extra_seeds: training seeds besides 0 (arms ``seed1``, ...).
        mae_tasks: tasks whose cells also train from MAE-pretrained encoders (arm ``mae``).
        mae_budget_cpu_min: CPU minutes of MAE pretraining per pattern (one thread).
        mae_frame_episodes: episodes per task recorded (random lighting) for MAE's frames.
        mae_frame_stride: every this-many-th frame of them goes to MAE.
        mae_seed_base: first seed of those episodes (disjoint from recording and evaluation).
        vit_lr_pretrained: the ViT's learning rate when it starts pretrained (paper: 1e-5).
        matched_task: task of the step-matched cell ('' for none).
        matched_budget_cpu_min: CPU minutes of ``fine`` in the step-matched cell.
    """

    budget_cpu_min: float = 45.0
    demos: int = 0
    image_size: tuple[int, int] = (240, 320)
    gaze_steps: int = 500
    gaze_batch: int = 16
    gaze_lr: float = 6e-4
    preset: str = "cpu"
    batch: int = 32
    lr: float = 3e-4
    warmup: int = 100
    policy_overrides: tuple[str, ...] = ()
    eval_episodes: int = 50
    eval_seed_base: int = 100_000
    eval_max_steps: int = 0
    checkpoint_every: int = 100
    seed_tasks: tuple[str, ...] = ()
    extra_seeds: tuple[int, ...] = ()
    mae_tasks: tuple[str, ...] = ()
    mae_budget_cpu_min: float = 60.0
    mae_frame_episodes: int = 20
    mae_frame_stride: int = 2
    mae_seed_base: int = 300_000
    vit_lr_pretrained: float = 1e-5
    matched_task: str = ""
    matched_budget_cpu_min: float = 120.0

    def __post_init__(self) -> None:
        if not self.budget_cpu_min > 0:
            raise ValueError(f"budget_cpu_min must be > 0, got {self.budget_cpu_min}")
        positive = ("gaze_steps", "gaze_batch", "batch", "eval_episodes", "checkpoint_every")
        for name in positive:
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise ValueError(f"{name} must be a positive int, got {value!r}")
        for name in ("demos", "warmup", "eval_max_steps", "eval_seed_base"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < 0:
                raise ValueError(f"{name} must be an int >= 0, got {value!r}")
        if len(self.image_size) != 2 or min(self.image_size) < 16:
            raise ValueError(f"image_size must be (H, W) >= 16, got {self.image_size}")
        for name in ("gaze_lr", "lr"):
            if not getattr(self, name) > 0:
                raise ValueError(f"{name} must be > 0, got {getattr(self, name)}")
        if self.preset not in ("cpu", "paper"):
            raise ValueError(f"preset must be 'cpu' or 'paper', got {self.preset!r}")
        for name in ("mae_frame_episodes", "mae_frame_stride"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise ValueError(f"{name} must be a positive int, got {value!r}")
        if any(isinstance(s, bool) or not isinstance(s, int) or s < 1 for s in self.extra_seeds):
            raise ValueError(f"extra_seeds must be ints >= 1 (seed 0 is the default arm), got "
                             f"{list(self.extra_seeds)}")  # fmt: skip
        if len(set(self.extra_seeds)) != len(self.extra_seeds):
            raise ValueError(f"extra_seeds must not repeat a seed, got {list(self.extra_seeds)}")
        for name in ("mae_budget_cpu_min", "matched_budget_cpu_min", "vit_lr_pretrained"):
            if not getattr(self, name) > 0:
                raise ValueError(f"{name} must be > 0, got {getattr(self, name)}")
        if self.mae_seed_base < self.eval_seed_base + self.eval_episodes and (
            self.mae_seed_base + 10_000 > self.eval_seed_base
        ):
            raise ValueError(
                f"mae_seed_base {self.mae_seed_base} overlaps the evaluation seeds "
                f"{self.eval_seed_base}..{self.eval_seed_base + self.eval_episodes - 1}"
            )

    def demos_for(self, task: str) -> int:
        return self.demos or PAPER_DEMOS.get(task, 100)

    def to_dict(self) -> dict[str, Any]:
        d = dataclasses.asdict(self)
        for name in ("image_size", "policy_overrides", "seed_tasks", "extra_seeds", "mae_tasks"):
            d[name] = list(getattr(self, name))
        return d

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> ExperimentConfig:
        known = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(d) - known)
        if unknown:
            raise ValueError(f"experiment.json: unknown settings {unknown}")
        d = dict(d)
        for name in ("image_size", "policy_overrides", "seed_tasks", "extra_seeds", "mae_tasks"):
            if name in d:
                d[name] = tuple(d[name])
        return cls(**d)

    def arms(self, task: str) -> list[str]:
        """The arms of ``task``'s cells, the default ``""`` first."""
        arms = [""]
        if task in self.seed_tasks:
            arms += [f"seed{seed}" for seed in self.extra_seeds]
        if task == self.matched_task:
            arms.append(ARM_MATCHED)
        if task in self.mae_tasks:
            arms.append(ARM_MAE)
        return arms


@dataclass(frozen=True)
class Stage:
    """One unit of work: ``kind`` on ``task`` (and ``variant`` / ``condition`` / ``arm``), after
    ``deps``. The MAE stages have the task :data:`PRETRAINING` and the pattern as ``variant``."""

    kind: str  # record | gaze | frames | mae | train | eval
    task: str
    variant: str = ""
    condition: str = ""
    arm: str = ""
    deps: tuple[str, ...] = field(default=(), compare=False)

    @property
    def id(self) -> str:
        parts = (self.kind, self.task, self.variant, self.arm, self.condition)
        return ".".join(p for p in parts if p)


def _arm_seed(arm: str) -> int:
    return int(arm[len("seed") :]) if arm.startswith("seed") else 0


def _cell(task: str, variant: str, arm: str, deps: tuple[str, ...]) -> list[Stage]:
    """A cell's training stage and its evaluations."""
    train = Stage("train", task, variant, arm=arm, deps=deps)
    evals = [Stage("eval", task, variant, c, arm, deps=(train.id,)) for c in CONDITIONS]
    return [train, *evals]


def plan_stages(
    tasks: Sequence[str], variants: Sequence[str], config: ExperimentConfig | None = None
) -> list[Stage]:
    """Every stage of the grid, in priority order: task by task, each task's default cells first,
    then its other arms; the MAE pretraining right after the first task's default cells (its
    arms wait for it while the rest goes on)."""
    config = config or ExperimentConfig()
    stages: list[Stage] = []
    encoders: dict[str, str] = {}
    for index, task in enumerate(tasks):
        record = Stage("record", task)
        stages.append(record)
        needs = {variant: (record.id,) for variant in variants}
        if "fov-unet" in variants:
            gaze = Stage("gaze", task, deps=(record.id,))
            stages.append(gaze)
            needs["fov-unet"] = (record.id, gaze.id)
        for variant in variants:
            stages += _cell(task, variant, "", needs[variant])
        if index == 0 and any(t in config.mae_tasks for t in tasks):
            frames = Stage("frames", PRETRAINING)
            stages.append(frames)
            for pattern in dict.fromkeys(PATTERN_OF[v] for v in variants):
                encoder = Stage("mae", PRETRAINING, pattern, deps=(frames.id,))
                stages.append(encoder)
                encoders[pattern] = encoder.id
        for arm in config.arms(task)[1:]:
            if arm == ARM_MATCHED:
                if all(v in variants for v in MATCHED_VARIANTS):
                    fine = _cell(task, "fine", arm, needs["fine"])
                    stages += fine
                    stages += _cell(task, "fov-unet", arm, (*needs["fov-unet"], fine[0].id))
            elif arm == ARM_MAE:
                for variant in variants:
                    stages += _cell(
                        task, variant, arm, (*needs[variant], encoders[PATTERN_OF[variant]])
                    )
            else:
                for variant in variants:
                    stages += _cell(task, variant, arm, needs[variant])
    return stages


class Experiment:
    """A grid rooted at ``out``; see the module docstring for its layout.

    Args:
        out: the grid folder.
        config: the settings every cell shares.
        publish: a folder (e.g. ``docs/results``) that receives a copy of ``results/table3.*``
            each time a stage finishes, so every finished cell can be committed at once.
    """

    def __init__(
        self,
        out: str | os.PathLike,
        config: ExperimentConfig,
        publish: str | os.PathLike | None = None,
    ) -> None:
        self.out = Path(out)
        self.config = config
        self.publish = None if publish is None else Path(publish)
        self._commands: list[str] = []  # the stage's calls as command lines (run_stage)

    # ------------------------------------------------------------------------------ layout
    def data_dir(self, task: str) -> Path:
        return self.out / task / "data"

    def gaze_dir(self, task: str) -> Path:
        return self.out / task / "gaze"

    def cell_dir(self, task: str, variant: str, arm: str = "") -> Path:
        return self.out / task / variant / arm if arm else self.out / task / variant

    def train_dir(self, task: str, variant: str, arm: str = "") -> Path:
        return self.cell_dir(task, variant, arm) / "train"

    def eval_file(self, task: str, variant: str, condition: str, arm: str = "") -> Path:
        return self.cell_dir(task, variant, arm) / f"eval_{condition}.json"

    def frames_dir(self) -> Path:
        return self.out / PRETRAINING / "frames"

    def mae_dir(self, pattern: str) -> Path:
        return self.out / PRETRAINING / "mae" / pattern

    def encoder_file(self, pattern: str) -> Path:
        return self.mae_dir(pattern) / "encoder.safetensors"

    def stage_file(self, stage_id: str) -> Path:
        return self.out / "stages" / f"{stage_id}.json"

    def results_dir(self) -> Path:
        return self.out / "results"

    def is_done(self, stage_id: str) -> bool:
        return self.stage_file(stage_id).exists()

    def stage_record(self, stage_id: str) -> dict[str, Any] | None:
        path = self.stage_file(stage_id)
        return read_json(path) if path.exists() else None

    # ------------------------------------------------------------------------------ settings
    def open(self) -> None:
        """Create ``out`` or check that its stored settings equal ``config``.

        Raises:
            ValueError: ``out`` holds a grid with other settings (each change is named).
        """
        from fovit.utils import atomic_write_text

        settings = self.out / "experiment.json"
        if settings.exists():
            stored = read_json(settings)
            if stored.get("kind") != "fovit_experiment":
                raise ValueError(f"{settings} is not a fovit experiment's settings file")
            old = ExperimentConfig.from_dict(stored["config"]).to_dict()
            new = self.config.to_dict()
            changed = [f"{k}: {old[k]!r} -> {new[k]!r}" for k in new if old[k] != new[k]]
            if changed:
                raise ValueError(
                    f"{self.out} holds a grid with other settings; finished cells would not be "
                    f"comparable. Changed: {'; '.join(changed)}. Use another --out, or the stored "
                    "settings."
                )
            return
        self.out.mkdir(parents=True, exist_ok=True)
        blob = {"kind": "fovit_experiment", "version": 1, "config": self.config.to_dict()}
        atomic_write_text(json.dumps(blob, indent=2), settings)

    # ------------------------------------------------------------------------------ stages
    def run_stage(self, stage: Stage) -> dict[str, Any]:
        """Run one stage in this process (resuming its own work) and write its record.

        The record holds the stage's CPU and wall seconds (this process and its children), its
        peak memory, the code revision, the result, and the command line equivalent to each call
        the stage made (``commands``; also printed, into the stage's log)."""
        from fovit.utils import atomic_write_text

        wall = time.monotonic()
        self._commands = []
        result = getattr(self, f"_stage_{stage.kind}")(stage)
        usage = [resource.getrusage(w) for w in (resource.RUSAGE_SELF, resource.RUSAGE_CHILDREN)]
        record = {
            "stage": stage.id,
            "cpu_s": sum(u.ru_utime + u.ru_stime for u in usage),
            "wall_s": time.monotonic() - wall,
            "peak_rss_mib": max(u.ru_maxrss for u in usage) / 1024,
            "code_revision": code_revision(),
            "result": result,
            "commands": self._commands,
        }
        atomic_write_text(json.dumps(record, indent=2), self.stage_file(stage.id))
        return record

    def _call(self, command: list[str], function: Any, *args: Any, **kwargs: Any) -> Any:
        """``function(*args, **kwargs)``, its equivalent ``command`` printed and kept first."""
        line = shlex.join(command)
        self._commands.append(line)
        print(f"$ {line}", flush=True)
        return function(*args, **kwargs)

    def record_arguments(self, task: str, out: Path, **conditions: Any) -> dict[str, Any]:
        """The :func:`fovit_robot.record.record` arguments of a recording into ``out`` (resumed
        when it holds a dataset); ``conditions``: its seed, episodes, lighting."""
        return {
            "task": task, "out": out, "image_size": tuple(self.config.image_size),
            "progress": False, "resume": (out / "meta.json").exists(), **conditions,
        }  # fmt: skip

    def _record(self, arguments: dict[str, Any]) -> None:
        from fovit.cli import command_line
        from fovit_robot import record

        flags = {"progress": "--no-progress"}
        command = command_line(record._parser(), arguments, flags)
        summary = self._call(command, record.record, **arguments)
        print(summary.format(), flush=True)
        if summary.total_episodes < arguments["episodes"]:
            raise RuntimeError(
                f"record: only {summary.total_episodes} of {arguments['episodes']} episodes after "
                f"{summary.attempts} attempts: {shlex.join(command)}"
            )

    def _stage_record(self, stage: Stage) -> dict[str, Any]:
        from fovit_robot.data import read_meta

        data = self.data_dir(stage.task)
        episodes = self.config.demos_for(stage.task)
        self._record(self.record_arguments(stage.task, data, episodes=episodes, seed=0))
        meta = read_meta(data)
        return {"episodes": meta.num_episodes, "frames": meta.num_frames}

    def gaze_config(self, task: str) -> Any:
        """The :class:`~fovit_robot.gaze.train.GazeTrainConfig` of ``task``'s gaze UNet."""
        from fovit_robot.gaze.train import GazeTrainConfig

        run, c = self.gaze_dir(task), self.config
        return GazeTrainConfig(
            data=str(self.data_dir(task)), out=str(run), steps=c.gaze_steps,
            batch_size=c.gaze_batch, lr=c.gaze_lr, decoder_channels=(64, 32, 16, 16, 8),
            heatmap_loss=1e-3, checkpoint_every=50, resume=(run / "run.json").exists(),
        )  # fmt: skip

    def _stage_gaze(self, stage: Stage) -> dict[str, Any]:
        from fovit_robot.gaze.__main__ import train_command
        from fovit_robot.gaze.train import evaluate_gaze_run, train_gaze

        cfg = self.gaze_config(stage.task)
        self._call(train_command(cfg), train_gaze, cfg)
        errors = evaluate_gaze_run(cfg.out)
        keep = ("mean_px", "median_px", "centre_mean_px", "frames", "image_hw")
        return {"steps": cfg.steps, **{k: errors[k] for k in keep if k in errors}}

    def _stage_frames(self, stage: Stage) -> dict[str, Any]:
        """Frames for MAE: episodes of every task with random lighting, every n-th frame."""
        from fovit_robot import list_tasks
        from fovit_robot.data.export import export_frames

        c = self.config
        frames = 0
        for task in list_tasks():
            data = self.out / PRETRAINING / "data" / task
            self._record(self.record_arguments(
                task, data, episodes=c.mae_frame_episodes, seed=c.mae_seed_base,
                lighting="random",
            ))  # fmt: skip
            frames += len(
                export_frames(data, self.frames_dir(), stride=c.mae_frame_stride, progress=False)
            )
        return {"frames": frames, "tasks": list_tasks(), "episodes_per_task": c.mae_frame_episodes}

    def mae_config(self, pattern: str) -> Any:
        """The :class:`fovit.mae.TrainConfig` of ``pattern``'s MAE: :data:`MAE_SETTINGS` for
        ``mae_budget_cpu_min`` of CPU time, its schedule spanning the budget."""
        from fovit.mae import TrainConfig

        run = self.mae_dir(pattern)
        return TrainConfig(
            out=str(run), pattern=pattern, data=str(self.frames_dir()), **MAE_SETTINGS,
            steps=1_000_000, time_limit_min=self.config.mae_budget_cpu_min, time_clock="cpu",
            schedule="time", resume=(run / "config.json").exists(),
        )  # fmt: skip

    def _stage_mae(self, stage: Stage) -> dict[str, Any]:
        """One MAE per pattern on the frames, for ``mae_budget_cpu_min``; its encoder exported."""
        from fovit.cli import command_line
        from fovit.mae import export_encoder, train
        from fovit.mae.cli import _parser, train_command
        from fovit.training import read_jsonl

        run, encoder = self.mae_dir(stage.variant), self.encoder_file(stage.variant)
        if not encoder.exists():
            cfg = self.mae_config(stage.variant)
            self._call(train_command(cfg), train, cfg)
            export = command_line(_parser(), {"run": run, "out": encoder}, command="export")
            self._call(export, export_encoder, run, encoder)
        last = [r for r in read_jsonl(run / "log.jsonl") if "loss" in r][-1]
        return {
            "pattern": stage.variant,
            "steps": int(last["step"]),
            "cpu_minutes": float(last["train_s"]) / 60,
            "final_loss": float(last["loss"]),
            "baseline": float(last["baseline"]),
        }

    def policy_config(self, stage: Stage) -> Any:
        """The :class:`~fovit_robot.train.PolicyTrainConfig` of a training stage: the grid's CPU
        budget (the matched arm's for its ``fine``) ends the run and its schedule spans it; the
        matched arm's ``fov-unet`` trains for the steps its ``fine`` reached instead. It always
        resumes (or starts) the run in the cell's folder."""
        from fovit_robot.train import PolicyTrainConfig, parse_overrides

        c = self.config
        if stage.arm == ARM_MATCHED and stage.variant != "fine":  # fine's steps, no time limit
            fine = self.stage_record(f"train.{stage.task}.fine.{ARM_MATCHED}")
            length = {"steps": fine["result"]["steps"], "schedule": "steps"}
        else:  # the steps only bound the run
            budget = c.matched_budget_cpu_min if stage.arm == ARM_MATCHED else c.budget_cpu_min
            length = {"steps": 1_000_000, "time_limit_min": budget, "schedule": "time"}
        pretrained = {}
        if stage.arm == ARM_MAE:
            encoder = self.encoder_file(PATTERN_OF[stage.variant])
            pretrained = {"vit_weights": str(encoder), "vit_lr": c.vit_lr_pretrained}
        gaze = str(self.gaze_dir(stage.task)) if stage.variant == "fov-unet" else None
        return PolicyTrainConfig(
            data=str(self.data_dir(stage.task)), policy=stage.variant,
            out=str(self.train_dir(stage.task, stage.variant, stage.arm)), preset=c.preset,
            batch_size=c.batch, lr=c.lr, warmup=c.warmup, time_clock="cpu",
            checkpoint_every=c.checkpoint_every, seed=_arm_seed(stage.arm), gaze_model=gaze,
            overrides=parse_overrides(c.policy_overrides), resume=True, **length, **pretrained,
        )  # fmt: skip

    def _stage_train(self, stage: Stage) -> dict[str, Any]:
        from fovit.training import read_jsonl
        from fovit_robot import train

        cfg = self.policy_config(stage)
        run = Path(cfg.out)
        if not (run / train.POLICY_FILE).exists():  # the final export: the run is finished
            self._call(train.train_command(cfg), train.train_policy, cfg)
        rows = [r for r in read_jsonl(run / "log.jsonl") if "train_s" in r]
        last = rows[-1]
        run_info = read_json(run / "run.json")
        return {
            "steps": int(last["step"]),
            "cpu_minutes": float(last["train_s"]) / 60,
            "ms_per_step": 1000 * float(last["train_s"]) / max(1, int(last["step"])),
            "final_loss": float(last["loss"]),
            "params_m": run_info.get("params_m"),
            "train_seed": _arm_seed(stage.arm),
            "budget_cpu_min": cfg.time_limit_min,
            "precision": run_info.get("precision", "fp32"),
        }

    def _stage_eval(self, stage: Stage) -> dict[str, Any]:
        from fovit.cli import command_line
        from fovit_robot import eval as evaluation

        c = self.config
        target = self.eval_file(stage.task, stage.variant, stage.condition, stage.arm)
        arguments = {
            "policy": self.train_dir(stage.task, stage.variant, stage.arm), "task": stage.task,
            "episodes": c.eval_episodes, "seed_base": c.eval_seed_base,
            "distractors": stage.condition == "distractors",
            "max_steps": c.eval_max_steps or None,
        }  # fmt: skip
        command = command_line(
            evaluation.build_parser(), {**arguments, "json": target}, {"policy": "run"}
        )
        result = self._call(command, evaluation.evaluate_policy, **arguments)
        print(result.format(), flush=True)
        evaluation.write_json(result, target)
        return read_json(target)

    # ------------------------------------------------------------------------------ results
    def rows(self, tasks: Iterable[str], variants: Iterable[str]) -> list[dict[str, Any]]:
        """One row per finished (task, variant, arm, condition) cell."""
        rows = []
        planned = {
            (s.task, s.variant, s.arm)
            for s in plan_stages(list(tasks), list(variants), self.config)
            if s.kind == "train"
        }
        for task in tasks:
            gaze = self.stage_record(f"gaze.{task}")
            for variant in variants:
                for arm in self.config.arms(task):
                    if (task, variant, arm) not in planned:
                        continue
                    suffix = f".{arm}" if arm else ""
                    train = self.stage_record(f"train.{task}.{variant}{suffix}")
                    for condition in CONDITIONS:
                        evaluation = self.stage_record(f"eval.{task}.{variant}{suffix}.{condition}")
                        if train is None or evaluation is None:
                            continue
                        t, e = train["result"], evaluation["result"]
                        row = {
                            "task": task,
                            "variant": variant,
                            "condition": condition,
                            "arm": arm,
                            "pretraining": "mae" if arm == ARM_MAE else "none",
                            "train_seed": t.get("train_seed", _arm_seed(arm)),
                            "code_revision": train.get("code_revision"),
                            "episodes": e["episodes"],
                            "successes": e["successes"],
                            "success_rate": e["success_rate"],
                            "ci_low": e["ci_low"],
                            "ci_high": e["ci_high"],
                            "stage_rates": e["stage_rates"],
                            "mean_episode_steps": e["mean_steps"],
                            "cpu_minutes": t["cpu_minutes"],
                            "steps": t["steps"],
                            "ms_per_step": t["ms_per_step"],
                            "train_peak_rss_mib": train["peak_rss_mib"],
                            "train_stage_cpu_minutes": train["cpu_s"] / 60,
                            "eval_cpu_minutes": evaluation["cpu_s"] / 60,
                            "paper_success_rate": _paper(task, variant, condition, arm == ARM_MAE),
                        }
                        if t.get("budget_cpu_min") is not None:
                            row["budget_cpu_min"] = t["budget_cpu_min"]
                        if arm == ARM_MAE:
                            mae = self.stage_record(f"mae.{PRETRAINING}.{PATTERN_OF[variant]}")
                            if mae is not None:
                                row["mae_cpu_minutes"] = mae["result"]["cpu_minutes"]
                                row["mae_steps"] = mae["result"]["steps"]
                        if variant == "fov-unet" and gaze is not None:
                            row["gaze_unet_cpu_minutes"] = gaze["cpu_s"] / 60
                            row["gaze_unet_error_px"] = gaze["result"].get("mean_px")
                        rows.append(row)
        return rows

    def write_results(self, tasks: Sequence[str], variants: Sequence[str]) -> list[Path]:
        """``results/table3.json``, ``table3.md`` and ``table3.png`` from the finished cells."""

        rows = self.rows(tasks, variants)
        paths = self._write_tables(self.results_dir(), rows, tasks, variants)
        if self.publish is not None:
            kept, tasks, variants = self._published_elsewhere(tasks, variants)
            self._write_tables(self.publish, kept + rows, tasks, variants)
        return paths

    def _write_tables(
        self, folder: Path, rows: list[dict[str, Any]], tasks: Sequence[str],
        variants: Sequence[str],
    ) -> list[Path]:  # fmt: skip
        from fovit.utils import atomic_write_text

        blob = {"settings": self.config.to_dict(), "tasks": list(tasks),
                "variants": list(variants), "rows": rows}  # fmt: skip
        paths = [atomic_write_text(json.dumps(blob, indent=2), folder / "table3.json")]
        paths.append(atomic_write_text(format_markdown(rows, tasks, variants, self.config),
                                       folder / "table3.md"))  # fmt: skip
        default = [r for r in rows if not r.get("arm")]
        if default:
            paths.append(plot_table(default, tasks, variants, folder / "table3.png"))
        return paths

    def published_settings(self) -> dict[str, Any] | None:
        """The settings of the results already in ``publish``, or None if there are none."""
        if self.publish is None:
            return None
        path = self.publish / "table3.json"
        return read_json(path).get("settings") if path.exists() else None

    def _published_elsewhere(
        self, tasks: Sequence[str], variants: Sequence[str]
    ) -> tuple[list[dict[str, Any]], list[str], list[str]]:
        """Rows of tasks this grid does not run that ``publish`` already holds (a later grid may
        run only new tasks into a new folder), and the union of tasks and variants."""
        path = self.publish / "table3.json"
        if not path.exists():
            return [], list(tasks), list(variants)
        old = read_json(path)
        kept = [row for row in old.get("rows", []) if row["task"] not in tasks]
        old_tasks = [task for task in old.get("tasks", []) if task not in tasks]
        extra = [v for v in old.get("variants", []) if v not in variants]
        return kept, [*old_tasks, *tasks], [*variants, *extra]


def _paper(task: str, variant: str, condition: str, mae: bool = False) -> float | None:
    values = (PAPER_TABLE3_MAE if mae else PAPER_TABLE3).get(task, {}).get(condition)
    return None if values is None else values[VARIANTS.index(variant)] / 100


def code_revision() -> str | None:
    """The git commit of the fovit code this process runs (``+dirty`` with uncommitted changes to
    tracked files), or None outside a git checkout."""
    root = Path(__file__).resolve().parent.parent
    try:
        commit = subprocess.run(
            ["git", "-C", str(root), "rev-parse", "HEAD"], capture_output=True, text=True,
            timeout=30, check=True,
        ).stdout.strip()  # fmt: skip
        changed = subprocess.run(
            ["git", "-C", str(root), "status", "--porcelain", "--untracked-files=no"],
            capture_output=True, text=True, timeout=30, check=True,
        ).stdout.strip()  # fmt: skip
    except (OSError, subprocess.SubprocessError):
        return None
    return commit + ("+dirty" if changed else "")


def format_markdown(
    rows: list[dict[str, Any]], tasks: Sequence[str], variants: Sequence[str],
    config: ExperimentConfig,
) -> str:  # fmt: skip
    """Success % per task and condition, ours with its 95% Wilson interval beside the paper's;
    then the other arms (training seeds, MAE pretraining, the step-matched cell) where run."""
    arms = rows
    rows = [r for r in rows if not r.get("arm")]  # the default arm: the table itself
    by_key = {(r["task"], r["variant"], r["condition"]): r for r in rows}
    lines = [
        "# Table III at CPU scale",
        "",
        f"Success % over {config.eval_episodes} seeded episodes (seeds {config.eval_seed_base}.. , "
        "the same for every variant), final EMA checkpoint, one training seed per cell, "
        f"{config.budget_cpu_min:g} CPU-minutes of policy training per variant (one thread). "
        "Ours [95% Wilson interval] (paper, no pretraining). `-` = not run yet.",
        "",
        "| task | condition | " + " | ".join(variants) + " |",
        "|---|---|" + "---|" * len(variants),
    ]
    for task in tasks:
        for condition in CONDITIONS:
            cells = []
            for variant in variants:
                row = by_key.get((task, variant, condition))
                paper = _paper(task, variant, condition)
                paper_text = "" if paper is None else f" ({paper:.0%})"
                if row is None:
                    cells.append(f"-{paper_text}")
                else:
                    cells.append(
                        f"**{row['success_rate']:.0%}** [{row['ci_low']:.0%}, {row['ci_high']:.0%}]"
                        f"{paper_text}"
                    )
            lines.append(f"| {task} | {condition} | " + " | ".join(cells) + " |")
    lines += ["", "Training per cell: steps reached in the budget, CPU ms per step.", ""]
    lines += ["| task | " + " | ".join(variants) + " |", "|---|" + "---|" * len(variants)]
    for task in tasks:
        cells = []
        for variant in variants:
            row = by_key.get((task, variant, "standard")) or by_key.get(
                (task, variant, "distractors")
            )
            cells.append(
                "-" if row is None else f"{row['steps']} steps, {row['ms_per_step']:.0f} ms"
            )
        lines.append(f"| {task} | " + " | ".join(cells) + " |")
    gaze_rows = [r for r in rows if "gaze_unet_cpu_minutes" in r and r["condition"] == "standard"]
    if gaze_rows:
        lines += ["", "Gaze UNet per task (trained once, outside the policy budget):", ""]
        lines += ["| task | CPU minutes | held-out error (px) |", "|---|---|---|"]
        for r in gaze_rows:
            error = r.get("gaze_unet_error_px")
            lines.append(f"| {r['task']} | {r['gaze_unet_cpu_minutes']:.1f} | "
                         f"{'-' if error is None else f'{error:.1f}'} |")  # fmt: skip
    lines += _arm_sections(arms, tasks, variants, config)
    return "\n".join(lines) + "\n"


def _cell_text(row: dict[str, Any] | None) -> str:
    if row is None:
        return "-"
    return f"{row['success_rate']:.0%} [{row['ci_low']:.0%}, {row['ci_high']:.0%}]"


def _arm_sections(
    rows: list[dict[str, Any]], tasks: Sequence[str], variants: Sequence[str],
    config: ExperimentConfig,
) -> list[str]:  # fmt: skip
    """Markdown for the arms besides the default: seeds, MAE pretraining, step-matched."""
    by_key = {(r["task"], r["variant"], r.get("arm", ""), r["condition"]): r for r in rows}
    lines: list[str] = []
    seed_tasks = [t for t in tasks if t in config.seed_tasks and config.extra_seeds]
    if seed_tasks:
        seeds = [0, *config.extra_seeds]
        lines += ["", "## Training seeds", "",
                  f"Success % per training seed ({', '.join(map(str, seeds))}; the data, the "
                  "evaluation seeds and everything else the same), their mean and range.", "",
                  "| task | condition | variant | " + " | ".join(f"seed {s}" for s in seeds)
                  + " | mean | range |",
                  "|---|---|---|" + "---|" * (len(seeds) + 2)]  # fmt: skip
        for task in seed_tasks:
            for condition in CONDITIONS:
                for variant in variants:
                    found = [by_key.get((task, variant, f"seed{s}" if s else "", condition))
                             for s in seeds]  # fmt: skip
                    rates = [r["success_rate"] for r in found if r is not None]
                    summary = (
                        f"{sum(rates) / len(rates):.0%} | {min(rates):.0%}-{max(rates):.0%}"
                        if len(rates) == len(seeds) else "- | -"
                    )  # fmt: skip
                    cells = " | ".join(_cell_text(r) for r in found)
                    lines.append(f"| {task} | {condition} | {variant} | {cells} | {summary} |")
    mae_tasks = [t for t in tasks if t in config.mae_tasks]
    if mae_tasks:
        lines += ["", "## With MAE pretraining", "",
                  f"The ViT starts from an MAE encoder of its pattern (pretrained once per pattern "
                  f"for {config.mae_budget_cpu_min:g} CPU-minutes on frames of all six tasks, "
                  f"random lighting) and trains at lr {config.vit_lr_pretrained:g}; everything "
                  "else as in the table above. Ours [95% Wilson] (paper, with MAE pretraining); "
                  "no pretraining beside it.", "",
                  "| task | condition | " + " | ".join(variants) + " |",
                  "|---|---|" + "---|" * len(variants)]  # fmt: skip
        for task in mae_tasks:
            for condition in CONDITIONS:
                cells = []
                for variant in variants:
                    row = by_key.get((task, variant, ARM_MAE, condition))
                    scratch = by_key.get((task, variant, "", condition))
                    paper = _paper(task, variant, condition, mae=True)
                    text = _cell_text(row) + ("" if paper is None else f" ({paper:.0%})")
                    if scratch is not None:
                        text += f"; none: {scratch['success_rate']:.0%}"
                    cells.append(text)
                lines.append(f"| {task} | {condition} | " + " | ".join(cells) + " |")
        costs = {r["variant"]: r for r in rows if r.get("arm") == ARM_MAE and "mae_steps" in r}
        if costs:
            lines += ["", "MAE pretraining (outside the policy budget): "
                      + "; ".join(f"{PATTERN_OF[v]} {r['mae_steps']} steps in "
                                  f"{r['mae_cpu_minutes']:.0f} CPU-min"
                                  for v, r in costs.items() if v != "fov-act") + "."]  # fmt: skip
    if config.matched_task in tasks:
        task = config.matched_task
        lines += ["", "## Step-matched", "",
                  f"{task}: fine for {config.matched_budget_cpu_min:g} CPU-minutes, fov-unet for "
                  "exactly the steps fine reached (cosine over those steps); fov-unet's "
                  f"{config.budget_cpu_min:g}-minute cell beside them.", "",
                  "| cell | steps | CPU-min | standard | distractors |",
                  "|---|---|---|---|---|"]  # fmt: skip
        for label, variant, arm in (("fine, long budget", "fine", ARM_MATCHED),
                                    ("fov-unet, fine's steps", "fov-unet", ARM_MATCHED),
                                    ("fov-unet, the table's cell", "fov-unet", "")):  # fmt: skip
            found = [by_key.get((task, variant, arm, c)) for c in CONDITIONS]
            first = next((r for r in found if r is not None), None)
            steps = "-" if first is None else str(first["steps"])
            minutes = "-" if first is None else f"{first['cpu_minutes']:.0f}"
            lines.append(f"| {label} | {steps} | {minutes} | "
                         + " | ".join(_cell_text(r) for r in found) + " |")  # fmt: skip
    return lines


def plot_table(
    rows: list[dict[str, Any]], tasks: Sequence[str], variants: Sequence[str], path: Path
) -> Path:
    """Grouped bars: one panel per task, standard and distractors, a bar per variant with its
    Wilson interval and its success % written above it (a 0% bar is otherwise invisible), the
    paper's value as a black tick; cells not run yet have a tick and no bar."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.lines import Line2D
    from matplotlib.patches import Patch

    from fovit.utils import atomic_write_bytes

    by_key = {(r["task"], r["variant"], r["condition"]): r for r in rows}
    colours = {"fine": "#4c72b0", "coarse": "#8172b2", "fov-act": "#dd8452", "fov-unet": "#c44e52"}
    figure, axes = plt.subplots(1, len(tasks), figsize=(3.6 * len(tasks), 3.7), squeeze=False)
    width = 0.8 / len(variants)
    for ax, task in zip(axes[0], tasks, strict=True):
        for i, variant in enumerate(variants):
            for j, condition in enumerate(CONDITIONS):
                x = j + (i - (len(variants) - 1) / 2) * width
                row = by_key.get((task, variant, condition))
                if row is not None:
                    rate = row["success_rate"]
                    err = [[rate - row["ci_low"]], [row["ci_high"] - rate]]
                    ax.bar(x, rate, width, color=colours.get(variant), yerr=err, capsize=2)
                    ax.text(x, row["ci_high"] + 0.02, f"{rate:.0%}".rstrip("%"), ha="center",
                            va="bottom", fontsize=6.5)  # fmt: skip
                paper = _paper(task, variant, condition)
                if paper is not None:
                    ax.plot([x - width / 2, x + width / 2], [paper, paper], color="black", lw=1.5)
        ax.set_xticks(range(len(CONDITIONS)), CONDITIONS)
        ax.set_ylim(0, 1.1)
        ax.set_title(task)
        ax.grid(axis="y", alpha=0.3)
    axes[0][0].set_ylabel("success rate")
    handles = [Patch(color=colours.get(v), label=v) for v in variants]
    handles.append(Line2D([], [], color="black", lw=1.5, label="paper"))
    figure.legend(handles=handles, loc="lower center", ncol=len(handles), fontsize=8,
                  frameon=False)  # fmt: skip
    figure.tight_layout(rect=(0, 0.07, 1, 1))
    import io

    buffer = io.BytesIO()
    figure.savefig(buffer, format="png", dpi=110)
    plt.close(figure)
    return atomic_write_bytes(buffer.getvalue(), path)


# ---------------------------------------------------------------------------------- scheduler


def run_grid(
    experiment: Experiment,
    tasks: Sequence[str],
    variants: Sequence[str],
    jobs: int = 2,
    log: Any = None,
) -> list[dict[str, Any]]:
    """Run every unfinished stage, ``jobs`` processes at a time, dependencies first.

    Returns:
        The result rows of all finished cells.

    Raises:
        RuntimeError: a stage failed (the others already running are finished first).
    """
    stages = plan_stages(tasks, variants, experiment.config)
    pending = [s for s in stages if not experiment.is_done(s.id)]
    say = _logger(experiment.out / "log.txt", log)
    say(f"{len(stages) - len(pending)}/{len(stages)} stages done; {len(pending)} to run, "
        f"{jobs} at a time")  # fmt: skip
    running: dict[str, tuple[subprocess.Popen, float, Stage]] = {}
    failed: list[str] = []
    from fovit.training.environment import recommended_environment

    env = dict(  # one thread a stage; glibc keeps freed tensors on the heap
        recommended_environment(), OMP_NUM_THREADS="1", MKL_NUM_THREADS="1"
    )
    while pending or running:
        ready = [
            s
            for s in pending
            if all(experiment.is_done(d) for d in s.deps) and s.id not in running and not failed
        ]
        while ready and len(running) < jobs:
            stage = ready.pop(0)
            pending.remove(stage)
            log_path = experiment.out / "logs" / f"{stage.id}.log"
            log_path.parent.mkdir(parents=True, exist_ok=True)
            with open(log_path, "ab") as stream:
                command = [sys.executable, "-m", "fovit_robot.experiment", "_stage",
                           str(experiment.out), stage.kind, stage.task, stage.variant,
                           stage.condition, stage.arm]  # fmt: skip
                process = subprocess.Popen(command, stdout=stream, stderr=subprocess.STDOUT,
                                           env=env)  # fmt: skip
            running[stage.id] = (process, time.monotonic(), stage)
            say(f"start {stage.id} (log: {log_path})")
        if not running:
            if failed or pending:
                break
            continue
        time.sleep(1.0)
        for stage_id, (process, started, _stage) in list(running.items()):
            if process.poll() is None:
                continue
            del running[stage_id]
            minutes = (time.monotonic() - started) / 60
            if process.returncode == 0 and experiment.is_done(stage_id):
                say(f"done  {stage_id} in {minutes:.1f} min wall")
                experiment.write_results(tasks, variants)
            else:
                failed.append(stage_id)
                say(f"FAILED {stage_id} (exit {process.returncode}); see logs/{stage_id}.log")
    if failed:
        raise RuntimeError(f"stages failed: {', '.join(failed)}; rerun to retry them")
    experiment.write_results(tasks, variants)
    return experiment.rows(tasks, variants)


def _logger(path: Path, stream: Any) -> Any:
    path.parent.mkdir(parents=True, exist_ok=True)

    def say(message: str) -> None:
        line = f"{time.strftime('%Y-%m-%d %H:%M:%S')} {message}"
        with open(path, "a") as handle:
            handle.write(line + "\n")
        if stream is not None:
            print(line, file=stream, flush=True)

    return say


# ---------------------------------------------------------------------------------------- CLI


def _stage_main(argv: list[str]) -> int:
    """Child process: ``_stage OUT KIND TASK VARIANT CONDITION [ARM]``; the grid's settings come
    from ``OUT/experiment.json``."""
    import logging

    import torch

    torch.set_num_threads(1)
    logging.basicConfig(level=logging.INFO, format="%(message)s")  # as the stages' commands do
    out, kind, task, variant, condition, *arm = argv
    stored = read_json(Path(out) / "experiment.json", "an experiment grid's experiment.json")
    experiment = Experiment(out, ExperimentConfig.from_dict(stored["config"]))
    record = experiment.run_stage(Stage(kind, task, variant, condition, arm[0] if arm else ""))
    print(json.dumps(record), flush=True)
    return 0


def build_parser() -> argparse.ArgumentParser:
    defaults = ExperimentConfig()
    parser = argparse.ArgumentParser(
        prog="python -m fovit_robot.experiment",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument("--out", required=True, help="grid folder (keep it outside the repo)")
    parser.add_argument("--tasks", nargs="+", default=list(DEFAULT_TASKS))
    parser.add_argument("--variants", nargs="+", default=list(VARIANTS), choices=VARIANTS)
    parser.add_argument("--budget-cpu-min", type=float, default=defaults.budget_cpu_min)
    parser.add_argument("--jobs", type=int, default=2, help="stages at a time (one per core)")
    parser.add_argument(
        "--demos",
        type=int,
        default=defaults.demos,
        help="demonstrations per task (0: 200 CubeTransfer/ThreadNeedle, 100 else)",
    )
    parser.add_argument(
        "--image-size", type=int, nargs=2, default=defaults.image_size, metavar=("H", "W")
    )
    parser.add_argument("--gaze-steps", type=int, default=defaults.gaze_steps)
    parser.add_argument("--batch", type=int, default=defaults.batch)
    parser.add_argument("--lr", type=float, default=defaults.lr)
    parser.add_argument("--warmup", type=int, default=defaults.warmup)
    parser.add_argument("--preset", default=defaults.preset, choices=("cpu", "paper"))
    parser.add_argument(
        "--set",
        nargs="*",
        default=[],
        metavar="KEY=VALUE",
        help="PolicyConfig fields for every variant, e.g. depth=2",
    )
    parser.add_argument("--eval-episodes", type=int, default=defaults.eval_episodes)
    parser.add_argument("--eval-seed-base", type=int, default=defaults.eval_seed_base)
    parser.add_argument(
        "--eval-max-steps", type=int, default=defaults.eval_max_steps, help="0: the task's limit"
    )
    parser.add_argument("--checkpoint-every", type=int, default=defaults.checkpoint_every)
    arms = parser.add_argument_group("more arms of the cells (see above)")
    arms.add_argument(
        "--seed-tasks",
        nargs="*",
        default=[],
        metavar="TASK",
        help="tasks whose cells also train with each of --extra-seeds",
    )
    arms.add_argument(
        "--extra-seeds",
        nargs="*",
        type=int,
        default=[],
        metavar="SEED",
        help="training seeds besides 0, e.g. 1 2",
    )
    arms.add_argument(
        "--mae-tasks",
        nargs="*",
        default=[],
        metavar="TASK",
        help="tasks whose cells also train from MAE-pretrained encoders",
    )
    arms.add_argument(
        "--mae-budget-cpu-min",
        type=float,
        default=defaults.mae_budget_cpu_min,
        help="CPU minutes of MAE pretraining per pattern",
    )
    arms.add_argument(
        "--mae-frame-episodes",
        type=int,
        default=defaults.mae_frame_episodes,
        help="episodes per task (random lighting) recorded for MAE's frames",
    )
    arms.add_argument(
        "--vit-lr-pretrained",
        type=float,
        default=defaults.vit_lr_pretrained,
        help="ViT learning rate when it starts pretrained",
    )
    arms.add_argument(
        "--matched-task",
        default="",
        metavar="TASK",
        help="fine for --matched-budget-cpu-min, fov-unet for fine's steps",
    )
    arms.add_argument("--matched-budget-cpu-min", type=float,
                      default=defaults.matched_budget_cpu_min)  # fmt: skip
    parser.add_argument(
        "--results",
        default=None,
        help="also write table3.{json,md,png} into this folder (e.g. docs/results) each time a "
        "stage finishes, keeping the rows of other tasks it already holds (same settings only)",
    )
    parser.add_argument("--plan", action="store_true", help="list the stages and their state")
    return parser  # fmt: skip


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv[:1] == ["_stage"]:
        return _stage_main(argv[1:])
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        from fovit_robot import resolve_task_name

        tasks = [resolve_task_name(t) for t in args.tasks]
        seed_tasks = tuple(resolve_task_name(t) for t in args.seed_tasks)
        mae_tasks = tuple(resolve_task_name(t) for t in args.mae_tasks)
        matched_task = resolve_task_name(args.matched_task) if args.matched_task else ""
        for name, chosen in (
            ("--seed-tasks", seed_tasks),
            ("--mae-tasks", mae_tasks),
            ("--matched-task", (matched_task,) if matched_task else ()),
        ):
            outside = [t for t in chosen if t not in tasks]
            if outside:
                raise ValueError(f"{name} {outside} are not among --tasks {tasks}")  # fmt: skip
        if len(set(tasks)) != len(tasks) or len(set(args.variants)) != len(args.variants):
            raise ValueError("--tasks and --variants must not repeat a name")
        if args.jobs < 1:
            raise ValueError(f"--jobs must be >= 1, got {args.jobs}")
        config = ExperimentConfig(
            budget_cpu_min=args.budget_cpu_min, demos=args.demos,
            image_size=tuple(args.image_size), gaze_steps=args.gaze_steps, batch=args.batch,
            lr=args.lr, warmup=args.warmup, preset=args.preset,
            policy_overrides=tuple(args.set), eval_episodes=args.eval_episodes,
            eval_seed_base=args.eval_seed_base, eval_max_steps=args.eval_max_steps,
            checkpoint_every=args.checkpoint_every, seed_tasks=seed_tasks,
            extra_seeds=tuple(args.extra_seeds), mae_tasks=mae_tasks,
            mae_budget_cpu_min=args.mae_budget_cpu_min,
            mae_frame_episodes=args.mae_frame_episodes,
            vit_lr_pretrained=args.vit_lr_pretrained, matched_task=matched_task,
            matched_budget_cpu_min=args.matched_budget_cpu_min,
        )  # fmt: skip
        experiment = Experiment(args.out, config, publish=args.results)
        published = experiment.published_settings()
        if published is not None and published != config.to_dict():
            raise ValueError(
                f"{args.results}/table3.json holds results of a grid with other settings; "
                "publish into another folder (or run with the same settings)"
            )
        experiment.open()
    except ValueError as error:
        parser.exit(2, f"{parser.prog}: error: {error}\n")
    if args.plan:
        for stage in plan_stages(tasks, args.variants, config):
            state = "done" if experiment.is_done(stage.id) else "todo"
            print(f"{state}  {stage.id}")
        return 0
    try:
        run_grid(experiment, tasks, args.variants, jobs=args.jobs, log=sys.stdout)
    except RuntimeError as error:
        print(f"{parser.prog}: {error}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())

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
time, one per core). A finished stage writes ``stages/<stage>.json`` and is never recomputed; an
interrupted grid continues where it stopped (recording, gaze and policy training resume from their
last checkpoint). Layout of ``--out``::

    experiment.json               settings; a changed setting is refused on resume
    <Task>/data/                  demonstrations
    <Task>/gaze/                  gaze UNet run (fov-unet)
    <Task>/<variant>/train/       policy run
    <Task>/<variant>/eval_<condition>.json
    stages/<stage>.json           per finished stage: CPU and wall seconds, result
    results/table3.{json,md,png}  rebuilt whenever a stage finishes
    log.txt
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import resource
import subprocess
import sys
import time
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

CONDITIONS = ("standard", "distractors")
VARIANTS = ("fine", "coarse", "fov-act", "fov-unet")
DEFAULT_TASKS = ("CubeTransfer", "ThreadNeedle", "HookPackage")
# Demonstrations per task in the paper's datasets: 200 for CubeTransfer and ThreadNeedle, 100 else.
PAPER_DEMOS = {"CubeTransfer": 200, "ThreadNeedle": 200}
VALIDATION_SEED_BASE = 200_000  # for tuning; disjoint from recording (0..) and reporting seeds

# "Look, Focus, Act", Table III, no pretraining: success % (fine, coarse, fov-act, fov-unet).
PAPER_TABLE3: dict[str, dict[str, tuple[int, int, int, int]]] = {
    "CubeTransfer": {"standard": (72, 98, 68, 100), "distractors": (46, 76, 68, 66)},
    "ThreadNeedle": {"standard": (57, 48, 62, 74), "distractors": (24, 32, 56, 56)},
    "HookPackage": {"standard": (28, 18, 12, 56), "distractors": (32, 24, 14, 54)},
    "PegInsertion": {"standard": (26, 32, 26, 32), "distractors": (12, 18, 26, 28)},
    "SlotInsertion": {"standard": (56, 57, 60, 60), "distractors": (54, 44, 56, 52)},
    "PourTestTube": {"standard": (34, 60, 78, 84), "distractors": (12, 30, 68, 38)},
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

    def demos_for(self, task: str) -> int:
        return self.demos or PAPER_DEMOS.get(task, 100)

    def to_dict(self) -> dict[str, Any]:
        d = dataclasses.asdict(self)
        d["image_size"] = list(self.image_size)
        d["policy_overrides"] = list(self.policy_overrides)
        return d

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> ExperimentConfig:
        known = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(d) - known)
        if unknown:
            raise ValueError(f"experiment.json: unknown settings {unknown}")
        d = dict(d)
        if "image_size" in d:
            d["image_size"] = tuple(d["image_size"])
        if "policy_overrides" in d:
            d["policy_overrides"] = tuple(d["policy_overrides"])
        return cls(**d)


@dataclass(frozen=True)
class Stage:
    """One unit of work: ``kind`` on ``task`` (and ``variant`` / ``condition``), after ``deps``."""

    kind: str  # record | gaze | train | eval
    task: str
    variant: str = ""
    condition: str = ""
    deps: tuple[str, ...] = field(default=(), compare=False)

    @property
    def id(self) -> str:
        return ".".join(p for p in (self.kind, self.task, self.variant, self.condition) if p)


def plan_stages(tasks: Sequence[str], variants: Sequence[str]) -> list[Stage]:
    """Every stage of the grid, in priority order (task by task, cells in the given order)."""
    stages: list[Stage] = []
    for task in tasks:
        record = Stage("record", task)
        stages.append(record)
        gaze = None
        if "fov-unet" in variants:
            gaze = Stage("gaze", task, deps=(record.id,))
            stages.append(gaze)
        for variant in variants:
            deps = (record.id,) + ((gaze.id,) if variant == "fov-unet" and gaze else ())
            train = Stage("train", task, variant, deps=deps)
            stages.append(train)
            for condition in CONDITIONS:
                stages.append(Stage("eval", task, variant, condition, deps=(train.id,)))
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

    # ------------------------------------------------------------------------------ layout
    def data_dir(self, task: str) -> Path:
        return self.out / task / "data"

    def gaze_dir(self, task: str) -> Path:
        return self.out / task / "gaze"

    def train_dir(self, task: str, variant: str) -> Path:
        return self.out / task / variant / "train"

    def eval_file(self, task: str, variant: str, condition: str) -> Path:
        return self.out / task / variant / f"eval_{condition}.json"

    def stage_file(self, stage_id: str) -> Path:
        return self.out / "stages" / f"{stage_id}.json"

    def results_dir(self) -> Path:
        return self.out / "results"

    def is_done(self, stage_id: str) -> bool:
        return self.stage_file(stage_id).exists()

    def stage_record(self, stage_id: str) -> dict[str, Any] | None:
        path = self.stage_file(stage_id)
        return json.loads(path.read_text()) if path.exists() else None

    # ------------------------------------------------------------------------------ settings
    def open(self) -> None:
        """Create ``out`` or check that its stored settings equal ``config``.

        Raises:
            ValueError: ``out`` holds a grid with other settings (each change is named).
        """
        from fovit.utils import atomic_write_text

        settings = self.out / "experiment.json"
        if settings.exists():
            stored = json.loads(settings.read_text())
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
        """Run one stage in this process (resuming its own work) and write its record."""
        from fovit.utils import atomic_write_text

        wall = time.monotonic()
        result = getattr(self, f"_stage_{stage.kind}")(stage)
        usage = [resource.getrusage(w) for w in (resource.RUSAGE_SELF, resource.RUSAGE_CHILDREN)]
        record = {
            "stage": stage.id,
            "cpu_s": sum(u.ru_utime + u.ru_stime for u in usage),
            "wall_s": time.monotonic() - wall,
            "peak_rss_mib": max(u.ru_maxrss for u in usage) / 1024,
            "result": result,
        }
        atomic_write_text(json.dumps(record, indent=2), self.stage_file(stage.id))
        return record

    def _stage_record(self, stage: Stage) -> dict[str, Any]:
        from fovit_robot import record

        data = self.data_dir(stage.task)
        h, w = self.config.image_size
        argv = ["--task", stage.task, "--episodes", str(self.config.demos_for(stage.task))]
        argv += ["--out", str(data), "--seed", "0", "--image-size", str(h), str(w)]
        argv += ["--no-progress"] + (["--resume"] if (data / "meta.json").exists() else [])
        _call(record.main, argv, "record")
        from fovit_robot.data import read_meta

        meta = read_meta(data)
        return {"episodes": meta.num_episodes, "frames": meta.num_frames}

    def _stage_gaze(self, stage: Stage) -> dict[str, Any]:
        from fovit_robot.gaze.__main__ import main as gaze_main
        from fovit_robot.gaze.train import evaluate_gaze_run

        run = self.gaze_dir(stage.task)
        c = self.config
        argv = ["train", "--data", str(self.data_dir(stage.task)), "--out", str(run)]
        argv += ["--steps", str(c.gaze_steps), "--batch", str(c.gaze_batch), "--lr", str(c.gaze_lr)]
        argv += ["--decoder-channels", "64,32,16,16,8", "--heatmap-loss", "1e-3"]
        argv += ["--checkpoint-every", "50"] + (["--resume"] if (run / "run.json").exists() else [])
        _call(gaze_main, argv, "gaze train")
        errors = evaluate_gaze_run(run)
        keep = ("mean_px", "median_px", "centre_mean_px", "frames", "image_hw")
        return {"steps": c.gaze_steps, **{k: errors[k] for k in keep if k in errors}}

    def _stage_train(self, stage: Stage) -> dict[str, Any]:
        from fovit.training import read_jsonl
        from fovit_robot import train

        c = self.config
        run = self.train_dir(stage.task, stage.variant)
        # The step count only bounds the run: the CPU budget ends it, and the schedule spans it.
        argv = ["--data", str(self.data_dir(stage.task)), "--policy", stage.variant]
        argv += ["--out", str(run), "--preset", c.preset, "--batch", str(c.batch)]
        argv += ["--lr", str(c.lr), "--warmup", str(c.warmup), "--steps", "1000000"]
        argv += ["--time-limit", str(c.budget_cpu_min), "--time-clock", "cpu"]
        argv += ["--schedule", "time", "--checkpoint-every", str(c.checkpoint_every)]
        if stage.variant == "fov-unet":
            argv += ["--gaze-model", str(self.gaze_dir(stage.task))]
        if c.policy_overrides:
            argv += ["--set", *c.policy_overrides]
        if not (run / train.POLICY_FILE).exists():  # the final export: the run is finished
            _call(train.main, [*argv, "--resume"], "train")  # resumes, or starts a new run
        rows = [r for r in read_jsonl(run / "log.jsonl") if "train_s" in r]
        last = rows[-1]
        run_info = json.loads((run / "run.json").read_text())
        return {
            "steps": int(last["step"]),
            "cpu_minutes": float(last["train_s"]) / 60,
            "ms_per_step": 1000 * float(last["train_s"]) / max(1, int(last["step"])),
            "final_loss": float(last["loss"]),
            "params_m": run_info.get("params_m"),
        }

    def _stage_eval(self, stage: Stage) -> dict[str, Any]:
        from fovit_robot import eval as evaluation

        c = self.config
        target = self.eval_file(stage.task, stage.variant, stage.condition)
        argv = [str(self.train_dir(stage.task, stage.variant)), "--task", stage.task]
        argv += ["--episodes", str(c.eval_episodes), "--seed-base", str(c.eval_seed_base)]
        argv += ["--json", str(target)]
        argv += ["--distractors"] if stage.condition == "distractors" else []
        argv += ["--max-steps", str(c.eval_max_steps)] if c.eval_max_steps else []
        _call(evaluation.main, argv, "eval")
        return json.loads(target.read_text())

    # ------------------------------------------------------------------------------ results
    def rows(self, tasks: Iterable[str], variants: Iterable[str]) -> list[dict[str, Any]]:
        """One row per finished (task, variant, condition) cell."""
        rows = []
        for task in tasks:
            gaze = self.stage_record(f"gaze.{task}")
            for variant in variants:
                train = self.stage_record(f"train.{task}.{variant}")
                for condition in CONDITIONS:
                    evaluation = self.stage_record(f"eval.{task}.{variant}.{condition}")
                    if train is None or evaluation is None:
                        continue
                    t, e = train["result"], evaluation["result"]
                    row = {
                        "task": task,
                        "variant": variant,
                        "condition": condition,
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
                        "paper_success_rate": _paper(task, variant, condition),
                    }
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
        if rows:
            paths.append(plot_table(rows, tasks, variants, folder / "table3.png"))
        return paths

    def published_settings(self) -> dict[str, Any] | None:
        """The settings of the results already in ``publish``, or None if there are none."""
        if self.publish is None:
            return None
        path = self.publish / "table3.json"
        return json.loads(path.read_text()).get("settings") if path.exists() else None

    def _published_elsewhere(
        self, tasks: Sequence[str], variants: Sequence[str]
    ) -> tuple[list[dict[str, Any]], list[str], list[str]]:
        """Rows of tasks this grid does not run that ``publish`` already holds (a later grid may
        run only new tasks into a new folder), and the union of tasks and variants."""
        path = self.publish / "table3.json"
        if not path.exists():
            return [], list(tasks), list(variants)
        old = json.loads(path.read_text())
        kept = [row for row in old.get("rows", []) if row["task"] not in tasks]
        old_tasks = [task for task in old.get("tasks", []) if task not in tasks]
        extra = [v for v in old.get("variants", []) if v not in variants]
        return kept, [*old_tasks, *tasks], [*variants, *extra]


def _paper(task: str, variant: str, condition: str) -> float | None:
    values = PAPER_TABLE3.get(task, {}).get(condition)
    return None if values is None else values[VARIANTS.index(variant)] / 100


def _call(main: Any, argv: list[str], what: str) -> None:
    code = main(argv)
    if code not in (0, None):
        raise RuntimeError(f"{what} exited with {code}: {' '.join(argv)}")


def format_markdown(
    rows: list[dict[str, Any]], tasks: Sequence[str], variants: Sequence[str],
    config: ExperimentConfig,
) -> str:  # fmt: skip
    """Success % per task and condition, ours with its 95% Wilson interval beside the paper's."""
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
    return "\n".join(lines) + "\n"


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
    stages = plan_stages(tasks, variants)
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
                           stage.condition]  # fmt: skip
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
    """Child process: ``_stage OUT KIND TASK VARIANT CONDITION``."""
    import torch

    torch.set_num_threads(1)
    out, kind, task, variant, condition = argv
    stored = json.loads((Path(out) / "experiment.json").read_text())
    experiment = Experiment(out, ExperimentConfig.from_dict(stored["config"]))
    record = experiment.run_stage(Stage(kind, task, variant, condition))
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
            checkpoint_every=args.checkpoint_every,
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
        for stage in plan_stages(tasks, args.variants):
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

"""The settings of an MAE pretraining run (``python -m fovit.mae train``'s options)."""

from __future__ import annotations

import dataclasses

from fovit.training import RunConfig

__all__ = ["TrainConfig"]


@dataclasses.dataclass
class TrainConfig(RunConfig):
    """Settings of an MAE pretraining run (the ``train`` command's options).

    ``batch`` is per process; the effective batch is ``batch * world_size`` and, unless ``lr`` is
    given, the learning rate is ``blr * effective_batch / 256`` (MAE's rule).

    The optimizer is AdamW with ``betas`` and ``weight_decay`` (MAE's 0.9, 0.95 and 0.05); biases,
    norms, positional embeddings, registers and the mask token take no weight decay (the models
    declare them, :func:`fovit.training.param_groups`).

    ``time_limit_min`` stops the run once that many minutes of optimisation have passed on
    ``time_clock`` (``wall``, or ``cpu``: this process's CPU time); with ``schedule="time"`` the
    warm-up + cosine spans that budget instead of the steps (which then only bound the run), so
    patterns of different cost per step all finish their schedule at the same compute.
    """

    out: str
    pattern: str = "foveated"
    data: str = "synthetic"
    size: str = "vit_base"
    depth: int | None = None
    epochs: int = 10
    steps: int | None = None
    batch: int = 64
    blr: float = 1.5e-4
    lr: float | None = None
    min_lr_ratio: float = 0.0
    warmup_epochs: float | None = None
    weight_decay: float = 0.05
    betas: tuple[float, float] = (0.9, 0.95)
    clip_grad: float | None = None
    mask_ratio: float = 0.75
    gaze_std: float = 0.25
    norm_pix_loss: bool = True
    decoder_width: int = 512
    decoder_depth: int = 8
    decoder_heads: int = 16
    drop_path: float = 0.0
    image_size: int | None = None
    synthetic_images: int = 5000
    workers: int = 2
    save_every: int = 500
    keep: int = 2
    log_every: int = 10
    eval_images: int = 0
    seed: int = 0
    device: str | None = None
    threads: int | None = None
    amp: bool = True
    resume: bool = False
    init: str | None = None
    time_limit_min: float | None = None
    time_clock: str = "wall"
    schedule: str = "steps"

    def __post_init__(self) -> None:
        self.check_path("out")
        self.check_path("data")
        self.check_instance("size", str)
        self.check_int("depth", minimum=1, optional=True)
        positive = ("epochs", "batch", "log_every", "synthetic_images", "decoder_width",
                    "decoder_depth", "decoder_heads", "keep")  # fmt: skip
        for name in positive:
            self.check_int(name, minimum=1)
        self.check_int("steps", minimum=1, optional=True)
        for name in ("save_every", "workers", "eval_images", "seed"):
            self.check_int(name, minimum=0)
        self.check_int("image_size", minimum=1, optional=True)
        self.check_int("threads", minimum=1, optional=True)
        self.check_number("blr", above=0.0)
        self.check_number("lr", above=0.0, optional=True)
        self.check_number("min_lr_ratio", minimum=0.0)
        self.check_number("warmup_epochs", minimum=0.0, optional=True)
        self.check_number("weight_decay", minimum=0.0)
        self.check_betas("betas")
        self.check_number("clip_grad", above=0.0, optional=True)
        self.check_number("mask_ratio", above=0.0, below=1.0)
        self.check_number("gaze_std", minimum=0.0)
        self.check_number("drop_path", minimum=0.0, below=1.0)
        self.check_device("device")
        for name in ("norm_pix_loss", "amp", "resume"):
            self.check_bool(name)
        self.check_path("init", optional=True)
        self.check_number("time_limit_min", above=0.0, optional=True)
        self.check_choice("time_clock", ("wall", "cpu"))
        self.check_choice("schedule", ("steps", "time"))
        if self.schedule == "time" and not self.time_limit_min:
            raise ValueError(
                "TrainConfig: schedule 'time' needs a time limit (time_limit_min, --time-limit)"
            )

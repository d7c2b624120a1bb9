"""Draw ``docs/architecture.png``: the modules and the path image -> tokens -> features -> actions.

    python docs/architecture.py [--out docs/architecture.png]

The boxes name real modules (``fovit.foveate``, ``fovit_robot.policy.flow``, ...); the top row is
the data flow of one policy step, the panels below are the two packages and which way they import.
"""

from __future__ import annotations

import argparse
import textwrap
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
from matplotlib.patches import FancyArrowPatch, FancyBboxPatch  # noqa: E402

CORE = "#dbe9f6"  # fovit
ROBOT = "#fde9d0"  # fovit_robot
DATA = "#f2f2f2"  # tensors


# One line a module: its name in the package, then what it holds (wrapped into the box).
CORE_MODULES = """
patterns | Pattern, rings/grid, registry of named patterns
foveate | Foveator -> Tokens
vit | FoveatedViT, ViTConfig, sizes
layers | attention, MLP, pre-norm Block
mae/ | MAE pretraining: model, config, io, engine, figure, cli
factory, timm | create_vit, load_vit; from_timm / to_timm
training/ | RunConfig, RunFolder, checkpoints, loader, schedules, EMA, AMP
profile/ | FLOPs, memory, timing, tables; workloads (plugins)
checkpoint | safetensors + JSON, checksummed, no pickle
registry | Registry: named things of one kind
images, viz, show | image folders, pictures
cli, utils | one-line errors, atomic writes
"""
ROBOT_MODULES = """
vocab | keys, task names, camera model, fps, ImageNet constants
sim/ | mjcf, layout, arms, workcell, tasks/, env (gymnasium)
experts/ | scripted demos with human-like gaze
record | experts -> datasets
data/ | format, recorder, dataset, sync, lerobot/
gaze/ | GazeUNet + spatial softmax, its trainer
policy/ | config, modeling, qformer, flow, ensemble
train | PolicyTrainConfig, train_policy
eval | rollouts, success, videos
experiment | the Table III grid
kinematics | chains, IK, AV-arm look-at
curves | success over training
"""


def _table(text: str) -> list[tuple[str, str]]:
    """(name, wrapped description) of each line of a module table."""
    rows = [line.split(" | ") for line in text.strip().splitlines()]
    return [(name, textwrap.fill(body, 22, break_on_hyphens=False)) for name, body in rows]


def box(ax, x, y, w, h, title, body="", color=CORE, size=9):
    """A rounded box with a bold title line and smaller lines under it; returns its centre."""
    ax.add_patch(
        FancyBboxPatch(
            (x, y), w, h, boxstyle="round,pad=0,rounding_size=0.012", fc=color, ec="#555555"
        )
    )
    if body:
        ax.text(x + w / 2, y + h - 0.018, title, ha="center", va="top", fontsize=size,
                weight="bold", family="monospace")  # fmt: skip
        ax.text(x + w / 2, y + h - 0.05, body, ha="center", va="top", fontsize=size - 1.5,
                linespacing=1.25)  # fmt: skip
    else:
        ax.text(x + w / 2, y + h / 2, title, ha="center", va="center", fontsize=size,
                weight="bold", family="monospace")  # fmt: skip
    return x + w / 2, y + h / 2


def arrow(ax, start, end, text="", color="#333333", style="-|>", rad=0.0, size=8):
    curve = f"arc3,rad={rad}"
    patch = FancyArrowPatch(start, end, arrowstyle=style, mutation_scale=12, color=color, lw=1.2,
                            connectionstyle=curve, shrinkA=2, shrinkB=2)  # fmt: skip
    ax.add_patch(patch)
    if text:
        mid = ((start[0] + end[0]) / 2, (start[1] + end[1]) / 2 + 0.008)
        ax.text(*mid, text, ha="center", va="bottom", fontsize=size, color=color)


def data_flow(ax):
    """Top row: one policy step, tensor shapes on the arrows."""
    y, h = 0.80, 0.13
    ax.text(0.01, 0.965, "One policy step: image -> tokens -> features -> actions", fontsize=12,
            weight="bold", va="top")  # fmt: skip
    frame = box(ax, 0.01, y, 0.08, h, "frame", "camera image\n(B, 3, H, W)\nImageNet norm", DATA)
    tokens = box(ax, 0.125, y, 0.155, h, "fovit.foveate",
                 "Foveator(pattern)(image, gaze)\npattern: fovit.patterns\n"
                 "shift-and-pad, area-average", CORE)  # fmt: skip
    vit = box(ax, 0.365, y, 0.15, h, "fovit.vit",
              "FoveatedViT: embed + pos-embed\n+ registers + pre-norm blocks\n(fovit.layers, SDPA)",
              CORE)  # fmt: skip
    qformer = box(ax, 0.59, y, 0.14, h, "policy.qformer",
                  "Q-Former: 16 queries,\nmasked cross-attention\n+ proprio MLP (state)",
                  ROBOT)  # fmt: skip
    flow = box(ax, 0.80, y, 0.19, h, "policy.flow",
               "FlowTransformer (AdaLN-Zero)\nflow matching, 8 Euler steps\n"
               "-> action chunk (B, 16, A)", ROBOT)  # fmt: skip
    arrow(ax, (0.09, frame[1]), (0.125, tokens[1]))
    arrow(ax, (0.28, tokens[1]), (0.365, vit[1]), "Tokens\n(B,N,C,p,p)\nvalid (B,N)", size=7.5)
    arrow(ax, (0.515, vit[1]), (0.59, qformer[1]), "features\n(B,N,D)", size=7.5)
    arrow(ax, (0.73, qformer[1]), (0.80, flow[1]), "c_img\n(B,16,D')", size=7.5)
    gaze = box(ax, 0.125, 0.665, 0.39, 0.07, "gaze (B, 2) in [-1, 1]",
               "fov-unet: GazeUNet (fovit_robot.gaze.unet)  |  fov-act: the policy's last plan  |"
               "  fine / coarse: centre", DATA, size=8.5)  # fmt: skip
    arrow(ax, (0.2, 0.735), (0.2, y), color="#1f5fa8")
    arrow(ax, (0.89, y), (0.515, 0.70), "fov-act: gaze dims of the plan", color="#1f5fa8", rad=-0.1)
    ax.text(0.60, 0.655, "GazePolicy (fovit_robot.policy.modeling); the variant\n"
            "(fovit_robot.policy.config) names the pattern and the gaze source", fontsize=8,
            va="center", color="#7a4b00")  # fmt: skip
    del gaze


def packages(ax):
    """Bottom: the two packages' modules; fovit_robot imports fovit, never the reverse."""
    ax.add_patch(FancyBboxPatch((0.01, 0.03), 0.40, 0.58, boxstyle="round,pad=0.005", fc="white",
                                ec=CORE, lw=3))  # fmt: skip
    ax.add_patch(FancyBboxPatch((0.45, 0.03), 0.54, 0.58, boxstyle="round,pad=0.005", fc="white",
                                ec="#f0b46a", lw=3))  # fmt: skip
    core_title = "fovit (core: torch, numpy, opencv, safetensors, tqdm)"
    ax.text(0.02, 0.595, core_title, fontsize=11, weight="bold", va="top")
    ax.text(0.46, 0.595, "fovit_robot (add-on: MuJoCo, gymnasium, ...)", fontsize=11,
            weight="bold", va="top")  # fmt: skip
    for i, (name, body) in enumerate(_table(CORE_MODULES)):
        col, row = i % 3, i // 3
        box(ax, 0.02 + col * 0.13, 0.44 - row * 0.128, 0.12, 0.105, name, body, CORE, size=8.5)
    for i, (name, body) in enumerate(_table(ROBOT_MODULES)):
        col, row = i % 4, i // 4
        box(ax, 0.465 + col * 0.13, 0.44 - row * 0.128, 0.12, 0.105, name, body, ROBOT, size=8.5)
    pipeline = "sim + experts -> record -> data -> gaze/ + train (policy/) -> eval"
    ax.text(0.46, 0.055, f"pipeline: {pipeline};  every trainer runs on fovit.training",
            fontsize=8.5, color="#7a4b00")  # fmt: skip
    arrow(ax, (0.45, 0.33), (0.41, 0.33), "imports", color="#7a4b00")
    ax.text(0.43, 0.30, "never the\nreverse;\nplugs in by\nentry point", fontsize=7.5,
            ha="center", va="top", color="#7a4b00")  # fmt: skip


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", default=str(Path(__file__).with_name("architecture.png")))
    args = parser.parse_args(argv)
    fig = plt.figure(figsize=(15, 8.5), dpi=100)
    ax = fig.add_axes((0, 0, 1, 1))
    ax.set_xlim(0, 1)
    ax.set_ylim(0, 1)
    ax.axis("off")
    data_flow(ax)
    packages(ax)
    fig.savefig(args.out, dpi=100)
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

"""Procedural textures of the workcell, generated with numpy (no image files).

MJCF can only load texture images from files or make MuJoCo's builtin patterns (flat, checker,
gradient), so the workcell declares each procedural texture as a flat builtin texture of the
right size and colour (``texture_assets``), and ``paint_textures`` overwrites its pixels in the
compiled ``mujoco.MjModel`` before a renderer uploads them. A model compiled without painting still
renders, with the flat base colour.

Textures depend on nothing but their fixed seed: every model gets the same pixels, so renders stay
deterministic by the episode seed.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass
from typing import Any

import numpy as np

__all__ = ["TABLE_TEXTURE", "ProceduralTexture", "paint_textures", "wood_grain"]


def _smooth_noise(
    rng: np.random.Generator, shape: tuple[int, int], cells: tuple[int, int]
) -> np.ndarray:
    """Value noise (H, W) in [0, 1]: a (cells) lattice of uniform values, bicubically smoothed.

    The lattice wraps around in both directions, so the noise tiles seamlessly.
    """
    height, width = shape
    lattice = rng.random((cells[0], cells[1]))
    y = np.arange(height) * cells[0] / height
    x = np.arange(width) * cells[1] / width
    y0, x0 = np.floor(y).astype(int), np.floor(x).astype(int)
    ty, tx = y - y0, x - x0
    ty, tx = ty * ty * (3 - 2 * ty), tx * tx * (3 - 2 * tx)  # smoothstep fade
    y1, x1 = (y0 + 1) % cells[0], (x0 + 1) % cells[1]
    top = lattice[y0][:, x0] * (1 - tx) + lattice[y0][:, x1] * tx
    bottom = lattice[y1][:, x0] * (1 - tx) + lattice[y1][:, x1] * tx
    return top * (1 - ty)[:, None] + bottom * ty[:, None]


def _fractal_noise(
    rng: np.random.Generator, shape: tuple[int, int], cells: tuple[int, int], octaves: int
) -> np.ndarray:
    """Sum of ``octaves`` value-noise layers, each twice as fine and half as strong: (H, W)."""
    total = np.zeros(shape)
    weight_sum = 0.0
    for octave in range(octaves):
        weight = 0.5**octave
        scale = 2**octave
        total += weight * _smooth_noise(rng, shape, (cells[0] * scale, cells[1] * scale))
        weight_sum += weight
    return total / weight_sum


def wood_grain(
    height: int,
    width: int,
    seed: int = 0,
    base: tuple[float, float, float] = (0.76, 0.6, 0.42),
    dark: tuple[float, float, float] = (0.6, 0.44, 0.29),
    planks: int = 5,
) -> np.ndarray:
    """A wood-grain table top: ``planks`` boards along the image's x, each with its own grain.

    Each board's grain is a stack of wavy streaks along x: a sine across the board whose phase is
    warped by smooth noise (so the streaks waver and pinch), sharpened into darker late-wood
    lines, over fine fibre noise and broad light / dark blotches. Boards differ in tint and are
    separated by a thin dark seam.

    Args:
        height: texture rows (the boards are stacked along this axis).
        width: texture columns (the grain runs along this axis).
        seed: the generator seed (the same seed gives the same pixels).
        base: light wood colour (RGB in [0, 1]).
        dark: colour of the darkest grain lines.
        planks: number of boards across the height.

    Returns:
        (height, width, 3) uint8 RGB.

    Raises:
        ValueError: a size or the plank count is not positive.
    """
    if height < 1 or width < 1 or planks < 1:
        raise ValueError(f"height, width and planks must be >= 1, got {height}, {width}, {planks}")
    rng = np.random.default_rng(seed)
    shape = (height, width)
    rows = np.arange(height)[:, None] / height  # 0..1 across the boards
    board = np.minimum((rows * planks).astype(int), planks - 1)
    within = rows * planks - board  # 0..1 across one board
    warp = _fractal_noise(rng, shape, (6, 4), octaves=3)  # streak wavering, slow along x
    blotches = _fractal_noise(rng, shape, (5, 8), octaves=2)
    fibres = _fractal_noise(rng, shape, (160, 12), octaves=2)  # fine, stretched along x

    streaks = rng.uniform(5.0, 9.0, size=planks)[board]  # streaks across one board
    phase = rng.uniform(0.0, 1.0, size=planks)[board]
    tint = rng.uniform(-0.08, 0.08, size=planks)[board]
    wave = np.sin(2 * np.pi * (streaks * within + phase + 1.5 * warp))
    late_wood = ((wave + 1) / 2) ** 4  # narrow dark lines, wide light bands
    grain = 0.55 * late_wood + 0.35 * (blotches - 0.5) + 0.25 * (fibres - 0.5) + tint + 0.15

    amount = np.clip(grain, 0.0, 1.0)[..., None]
    colour = np.asarray(base) * (1 - amount) + np.asarray(dark) * amount
    seam = np.minimum(within, 1 - within) * height / planks < 1.0  # one texel between boards
    colour[np.broadcast_to(seam, shape)] *= 0.75
    return np.clip(np.rint(colour * 255), 0, 255).astype(np.uint8)


@dataclass(frozen=True)
class ProceduralTexture:
    """A texture the workcell declares in MJCF and ``paint_textures`` fills in.

    Attributes:
        name: MJCF texture name.
        height: rows.
        width: columns.
        seed: generator seed.
        base_rgb: the flat colour MJCF declares (what an unpainted model shows).
    """

    name: str
    height: int
    width: int
    seed: int
    base_rgb: tuple[float, float, float]

    def pixels(self) -> np.ndarray:
        """(height, width, 3) uint8 RGB of the texture (computed once, read-only)."""
        return _wood_pixels(self.height, self.width, self.seed, self.base_rgb)


@functools.lru_cache(maxsize=4)
def _wood_pixels(
    height: int, width: int, seed: int, base: tuple[float, float, float]
) -> np.ndarray:
    pixels = wood_grain(height, width, seed, base=base)
    pixels.flags.writeable = False
    return pixels


#: The table top: 5 boards along x, 1024 x 640 texels for the 1.21 x 0.76 m top (1.2 mm/texel).
TABLE_TEXTURE = ProceduralTexture("table_wood", 640, 1024, seed=13, base_rgb=(0.76, 0.6, 0.42))
PROCEDURAL_TEXTURES = (TABLE_TEXTURE,)


def paint_textures(mujoco: Any, model: Any) -> None:
    """Write every procedural texture's pixels into a compiled model (in place).

    Call it before the first renderer is created for ``model`` (textures are uploaded then).

    Args:
        mujoco: the ``mujoco`` module.
        model: an ``MjModel`` compiled from ``build_mjcf``.

    Raises:
        ValueError: the model lacks one of the textures or has it with another size.
    """
    for texture in PROCEDURAL_TEXTURES:
        index = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_TEXTURE, texture.name)
        if index < 0:
            raise ValueError(f"the model has no texture named {texture.name!r}")
        shape = (int(model.tex_height[index]), int(model.tex_width[index]))
        channels = int(model.tex_nchannel[index])
        if shape != (texture.height, texture.width) or channels != 3:
            raise ValueError(
                f"texture {texture.name!r} is {shape} x {channels} channels in the model, "
                f"expected {(texture.height, texture.width)} x 3"
            )
        start = int(model.tex_adr[index])
        size = texture.height * texture.width * 3
        model.tex_data[start : start + size] = texture.pixels().reshape(-1)

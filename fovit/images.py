"""Images for pretraining: an image-folder dataset, MAE augmentations and a synthetic image
generator.

Images travel as ``(H, W, 3) uint8`` RGB numpy arrays until the transform turns them into normalised
``(3, H, W) float32`` tensors (ImageNet mean/std, so 0 is the mean colour: the value the Foveator
pads with). opencv reads and writes files; no torchvision.

Randomness is per sample: a dataset item ``i`` in epoch ``e`` is augmented with
``fovit.training.sample_rng(seed, e, i)``, so it is the same in any worker and after a resume.
"""

from __future__ import annotations

import math
import os
import warnings
from collections.abc import Callable, Sequence
from pathlib import Path

import cv2
import numpy as np
import torch
from torch import Tensor
from torch.utils.data import Dataset

from fovit.training import sample_rng
from fovit.utils import atomic_write_bytes
from fovit.viz import read_image  # (H, W, 3) uint8 RGB; FileNotFoundError / ValueError

__all__ = [
    "IMAGE_EXTENSIONS",
    "IMAGENET_MEAN",
    "IMAGENET_STD",
    "read_image",
    "write_image",
    "to_tensor",
    "to_uint8",
    "resize",
    "random_resized_crop",
    "resize_center_crop",
    "TrainTransform",
    "EvalTransform",
    "find_images",
    "ImageFolder",
    "generate_image",
    "SyntheticImages",
    "write_synthetic_images",
]

IMAGE_EXTENSIONS = (".png", ".jpg", ".jpeg")
IMAGENET_MEAN = (0.485, 0.456, 0.406)
IMAGENET_STD = (0.229, 0.224, 0.225)

Size = tuple[int, int]
Transform = Callable[[np.ndarray, np.random.Generator], Tensor]

# Stream ids that keep per-image generation and per-epoch augmentation draws independent.
_GENERATE_STREAM = 0
_AUGMENT_STREAM = 1


def _as_size(size: int | Sequence[int], what: str = "size") -> Size:
    if isinstance(size, (int, np.integer)) and not isinstance(size, bool):
        size = (int(size), int(size))
    if (
        not isinstance(size, (tuple, list))
        or len(size) != 2
        or not all(isinstance(s, (int, np.integer)) and not isinstance(s, bool) for s in size)
        or min(size) < 1
    ):
        raise ValueError(f"{what} must be a positive int or (height, width) of ints, got {size!r}")
    return int(size[0]), int(size[1])


# --------------------------------------------------------------------------------------------------
# Files and conversions
# --------------------------------------------------------------------------------------------------


def write_image(path: str | os.PathLike, image: np.ndarray) -> Path:
    """Write ``(H, W, 3) uint8`` RGB or ``(H, W)`` grey atomically, as PNG/JPEG by the suffix."""
    path = Path(path)
    if not isinstance(image, np.ndarray) or image.dtype != np.uint8 or image.ndim not in (2, 3):
        raise TypeError(
            "write_image expects an (H, W, 3) or (H, W) uint8 array, got "
            f"{getattr(image, 'dtype', type(image).__name__)} "
            f"of shape {getattr(image, 'shape', None)}"
        )
    if image.ndim == 3 and image.shape[2] != 3:
        raise ValueError(f"write_image expects 3 channels (RGB), got shape {image.shape}")
    if path.suffix.lower() not in IMAGE_EXTENSIONS:
        raise ValueError(f"image path must end in one of {IMAGE_EXTENSIONS}, got {str(path)!r}")
    bgr = cv2.cvtColor(image, cv2.COLOR_RGB2BGR) if image.ndim == 3 else image
    ok, encoded = cv2.imencode(path.suffix.lower(), bgr)
    if not ok:
        raise ValueError(
            f"opencv could not encode an image of shape {image.shape} as {path.suffix}"
        )
    return atomic_write_bytes(encoded.tobytes(), path)


def to_tensor(
    image: np.ndarray,
    mean: Sequence[float] = IMAGENET_MEAN,
    std: Sequence[float] = IMAGENET_STD,
) -> Tensor:
    """``(H, W, 3) uint8`` RGB -> normalised ``(3, H, W) float32``."""
    if not isinstance(image, np.ndarray) or image.ndim != 3 or image.shape[2] != len(mean):
        raise ValueError(
            f"to_tensor expects an (H, W, {len(mean)}) array, got {getattr(image, 'shape', image)}"
        )
    # numpy on the (H, W, C) layout, one transpose at the end: much faster than strided torch ops
    scale = 1.0 / (255.0 * np.asarray(std, np.float32))
    offset = np.asarray(mean, np.float32) / np.asarray(std, np.float32)
    pixels = image.astype(np.float32) * scale - offset
    return torch.from_numpy(np.ascontiguousarray(pixels.transpose(2, 0, 1)))


def to_uint8(
    image: Tensor,
    mean: Sequence[float] = IMAGENET_MEAN,
    std: Sequence[float] = IMAGENET_STD,
) -> np.ndarray:
    """Normalised ``(3, H, W)`` float -> ``(H, W, 3) uint8`` RGB (clipped)."""
    if not isinstance(image, Tensor) or image.ndim != 3 or image.shape[0] != len(mean):
        raise ValueError(
            f"to_uint8 expects a ({len(mean)}, H, W) tensor, got {getattr(image, 'shape', image)}"
        )
    mean_t = torch.tensor(mean, dtype=torch.float32, device=image.device).view(-1, 1, 1)
    std_t = torch.tensor(std, dtype=torch.float32, device=image.device).view(-1, 1, 1)
    pixels = (image.detach().float() * std_t + mean_t).clamp(0, 1).mul(255).round()
    return pixels.to(torch.uint8).permute(1, 2, 0).cpu().numpy()


def resize(image: np.ndarray, size: Size) -> np.ndarray:
    """Resize an image: area averaging when it shrinks on both axes, bilinear otherwise.

    Args:
        image: (H, W) or (H, W, C) array, any dtype OpenCV resizes (uint8, float32).
        size: (height, width) of the result.

    Returns:
        (height, width[, C]) array of ``image``'s dtype; ``image`` itself when it has that size.
    """
    height, width = size
    if image.shape[0] == height and image.shape[1] == width:
        return image
    shrinking = height <= image.shape[0] and width <= image.shape[1]
    interpolation = cv2.INTER_AREA if shrinking else cv2.INTER_LINEAR
    return cv2.resize(image, (width, height), interpolation=interpolation)


# --------------------------------------------------------------------------------------------------
# Augmentation
# --------------------------------------------------------------------------------------------------


def random_resized_crop(
    image: np.ndarray,
    size: int | Sequence[int],
    rng: np.random.Generator,
    scale: tuple[float, float] = (0.2, 1.0),
    ratio: tuple[float, float] = (3 / 4, 4 / 3),
) -> np.ndarray:
    """Crop a random area fraction in ``scale`` with a random aspect in ``ratio``, resized to
    ``size``.

    The algorithm of torchvision's RandomResizedCrop (ten tries, then a centre crop), except that
    the aspect range is relative to the output's aspect: ratio 1 never distorts, also for
    non-square outputs.

    Args:
        image: (H, W, C) uint8.
        size: output (height, width) or one int for a square.
        rng: numpy generator (e.g. ``sample_rng(seed, epoch, index)``).
        scale: range of the crop's area as a fraction of the image's.
        ratio: range of the crop's (width / height) relative to the output's width / height.

    Returns:
        (height, width, C) uint8.
    """
    out_h, out_w = _as_size(size)
    if not 0 < scale[0] <= scale[1] <= 1:
        raise ValueError(f"scale must satisfy 0 < low <= high <= 1, got {scale}")
    if not 0 < ratio[0] <= ratio[1]:
        raise ValueError(f"ratio must satisfy 0 < low <= high, got {ratio}")
    height, width = image.shape[:2]
    area = height * width
    out_aspect = out_w / out_h
    log_ratio = (math.log(ratio[0] * out_aspect), math.log(ratio[1] * out_aspect))
    for _ in range(10):
        target_area = area * rng.uniform(scale[0], scale[1])
        aspect = math.exp(rng.uniform(*log_ratio))
        crop_w = int(round(math.sqrt(target_area * aspect)))
        crop_h = int(round(math.sqrt(target_area / aspect)))
        if 0 < crop_w <= width and 0 < crop_h <= height:
            top = int(rng.integers(0, height - crop_h + 1))
            left = int(rng.integers(0, width - crop_w + 1))
            return resize(image[top : top + crop_h, left : left + crop_w], (out_h, out_w))
    # fallback: the largest centred crop with the output's aspect
    return resize_center_crop(image, (out_h, out_w))


def resize_center_crop(image: np.ndarray, size: int | Sequence[int]) -> np.ndarray:
    """Largest centred crop with the aspect of ``size``, resized to ``size`` (no distortion).

    Args:
        image: (H, W, C) uint8.
        size: output (height, width) or one int.

    Returns:
        (height, width, C) uint8.
    """
    out_h, out_w = _as_size(size)
    height, width = image.shape[:2]
    crop_w = min(width, int(round(height * out_w / out_h)))
    crop_h = min(height, int(round(width * out_h / out_w)))
    top = (height - crop_h) // 2
    left = (width - crop_w) // 2
    return resize(image[top : top + crop_h, left : left + crop_w], (out_h, out_w))


class TrainTransform:
    """MAE augmentation: RandomResizedCrop (area ``scale``) + horizontal flip + normalisation.

    Args:
        size: output (height, width), normally the pattern's canvas.
        scale: crop area range (MAE: 0.2 .. 1).
        ratio: crop aspect range relative to the output aspect.
        flip_prob: probability of a horizontal flip.
        mean, std: per-channel normalisation.

    Call: ``transform(image (H, W, 3) uint8, rng) -> (3, height, width) float32``.
    """

    def __init__(
        self,
        size: int | Sequence[int],
        scale: tuple[float, float] = (0.2, 1.0),
        ratio: tuple[float, float] = (3 / 4, 4 / 3),
        flip_prob: float = 0.5,
        mean: Sequence[float] = IMAGENET_MEAN,
        std: Sequence[float] = IMAGENET_STD,
    ) -> None:
        self.size = _as_size(size)
        if not 0.0 <= flip_prob <= 1.0:
            raise ValueError(f"flip_prob must be in [0, 1], got {flip_prob}")
        self.scale, self.ratio, self.flip_prob = tuple(scale), tuple(ratio), flip_prob
        self.mean, self.std = tuple(mean), tuple(std)

    def __call__(self, image: np.ndarray, rng: np.random.Generator) -> Tensor:
        crop = random_resized_crop(image, self.size, rng, self.scale, self.ratio)
        if rng.uniform() < self.flip_prob:
            crop = crop[:, ::-1]
        return to_tensor(crop, self.mean, self.std)


class EvalTransform:
    """Deterministic resize + centre crop to ``size`` and normalisation (the rng is ignored)."""

    def __init__(
        self,
        size: int | Sequence[int],
        mean: Sequence[float] = IMAGENET_MEAN,
        std: Sequence[float] = IMAGENET_STD,
    ) -> None:
        self.size = _as_size(size)
        self.mean, self.std = tuple(mean), tuple(std)

    def __call__(self, image: np.ndarray, rng: np.random.Generator | None = None) -> Tensor:
        return to_tensor(resize_center_crop(image, self.size), self.mean, self.std)


# --------------------------------------------------------------------------------------------------
# Image folder
# --------------------------------------------------------------------------------------------------


def find_images(root: str | os.PathLike) -> list[Path]:
    """All PNG/JPEG files under ``root`` (recursive, sorted, suffix case ignored).

    Raises:
        FileNotFoundError: ``root`` does not exist.
        ValueError: ``root`` is not a folder or holds no PNG/JPEG file.
    """
    root = Path(root)
    if not root.exists():
        raise FileNotFoundError(f"data folder {str(root)!r} does not exist")
    if not root.is_dir():
        raise ValueError(f"data folder {str(root)!r} is not a folder")
    files = sorted(
        path
        for path in root.rglob("*")
        if path.suffix.lower() in IMAGE_EXTENSIONS and path.is_file()
    )
    if not files:
        raise ValueError(
            f"data folder {str(root)!r} holds no images (looked recursively for {IMAGE_EXTENSIONS})"
        )
    return files


class ImageFolder(Dataset):
    """Every PNG/JPEG under a folder (recursive), augmented per sample.

    Files opencv cannot read are skipped with one warning and listed in ``skipped`` (path, reason).
    ``verify="header"`` (default) checks each file's signature at construction, which is quick;
    ``verify="decode"`` decodes every file once (slow for big folders, catches truncated files up
    front). A file that still fails to decode during training is replaced by the next readable one,
    with a warning, and counted in ``decode_failures`` (per process).

    Args:
        root: the folder.
        transform: ``(image uint8 (H, W, 3), rng) -> tensor``, e.g. :class:`TrainTransform` (files
            differ in size, so one is required to batch them).
        seed: base seed of the per-sample augmentation.
        verify: "header" or "decode".

    Items: ``transform(image, sample_rng(seed, 1, epoch, index))``, e.g. (3, H, W) float32.
    """

    def __init__(
        self,
        root: str | os.PathLike,
        transform: Transform,
        seed: int = 0,
        verify: str = "header",
    ) -> None:
        if verify not in ("header", "decode"):
            raise ValueError(f"verify must be 'header' or 'decode', got {verify!r}")
        if not callable(transform):
            raise TypeError(f"transform must be callable, got {type(transform).__name__}")
        self.root = Path(root)
        self.transform = transform
        self.seed = seed
        self.epoch = 0
        self.decode_failures = 0
        candidates = find_images(self.root)
        self.files: list[Path] = []
        self.skipped: list[tuple[Path, str]] = []
        for path in candidates:
            reason = self._check(path, verify)
            if reason is None:
                self.files.append(path)
            else:
                self.skipped.append((path, reason))
        if self.skipped:
            shown = ", ".join(str(p.relative_to(self.root)) for p, _ in self.skipped[:5])
            more = f" and {len(self.skipped) - 5} more" if len(self.skipped) > 5 else ""
            warnings.warn(
                f"skipped {len(self.skipped)} of {len(candidates)} image files under "
                f"{str(self.root)!r} that opencv cannot read: {shown}{more}",
                stacklevel=2,
            )
        if not self.files:
            raise ValueError(
                f"data folder {str(self.root)!r}: none of its {len(candidates)} image files "
                "is readable"
            )

    @staticmethod
    def _check(path: Path, verify: str) -> str | None:
        try:
            if path.stat().st_size == 0:
                return "empty file"
            if verify == "decode":
                read_image(path)
            elif not cv2.haveImageReader(str(path)):
                return "not a PNG/JPEG opencv can decode"
        except (OSError, ValueError) as err:
            return str(err)
        return None

    def __len__(self) -> int:
        return len(self.files)

    def set_epoch(self, epoch: int) -> None:
        """Use epoch ``epoch``'s augmentation draws."""
        self.epoch = int(epoch)

    def __getitem__(self, index: int) -> Tensor:
        for attempt in range(len(self.files)):
            path = self.files[(index + attempt) % len(self.files)]
            try:
                image = read_image(path)
            except (OSError, ValueError) as err:
                self.decode_failures += 1
                warnings.warn(f"{err}; using the next image instead", stacklevel=2)
                continue
            return self.transform(image, sample_rng(self.seed, _AUGMENT_STREAM, self.epoch, index))
        raise ValueError(f"no image under {str(self.root)!r} could be decoded")


# --------------------------------------------------------------------------------------------------
# Synthetic images
# --------------------------------------------------------------------------------------------------


def _random_color(rng: np.random.Generator) -> tuple[int, int, int]:
    return tuple(int(c) for c in rng.integers(0, 256, size=3))


def _background(rng: np.random.Generator, height: int, width: int) -> np.ndarray:
    """Linear or radial two-colour gradient plus smooth colour noise, float (H, W, 3)."""
    ys = np.linspace(0, 1, height, dtype=np.float32)[:, None]
    xs = np.linspace(0, 1, width, dtype=np.float32)[None, :]
    if rng.uniform() < 0.6:
        angle = rng.uniform(0, 2 * math.pi)
        t = xs * math.cos(angle) + ys * math.sin(angle)
    else:
        cy, cx = rng.uniform(0, 1, size=2)
        t = np.sqrt((ys - cy) ** 2 + (xs - cx) ** 2)
    t = (t - t.min()) / max(float(t.max() - t.min()), 1e-6)
    c0 = np.array(_random_color(rng), np.float32)
    c1 = np.array(_random_color(rng), np.float32)
    image = c0 + t[..., None] * (c1 - c0)
    grid = rng.normal(0, 25, size=(int(rng.integers(2, 6)), int(rng.integers(2, 6)), 3))
    image += cv2.resize(grid.astype(np.float32), (width, height), interpolation=cv2.INTER_CUBIC)
    return image


def _texture(rng: np.random.Generator, region: tuple[slice, slice]) -> np.ndarray:
    """Stripes, checkerboard, dots or blurred noise over ``region`` (rows, cols), float (h, w, 3).

    Coordinates are absolute, so the texture does not depend on how large the region is.
    """
    rows, cols = region
    ys, xs = np.mgrid[rows, cols].astype(np.float32)
    c0 = np.array(_random_color(rng), np.float32)
    c1 = np.array(_random_color(rng), np.float32)
    kind = int(rng.integers(0, 4))
    period = rng.uniform(6, 40)
    if kind == 0:  # stripes at a random angle
        angle = rng.uniform(0, math.pi)
        t = 0.5 + 0.5 * np.sin(2 * math.pi * (xs * math.cos(angle) + ys * math.sin(angle)) / period)
    elif kind == 1:  # checkerboard
        t = ((np.floor(xs / period) + np.floor(ys / period)) % 2).astype(np.float32)
    elif kind == 2:  # dots
        t = ((np.sin(2 * math.pi * xs / period) * np.sin(2 * math.pi * ys / period)) > 0.5).astype(
            np.float32
        )
    else:  # blurred noise
        noise = rng.uniform(0, 1, size=xs.shape).astype(np.float32)
        t = cv2.GaussianBlur(noise, (0, 0), rng.uniform(1.0, 4.0))
        t = (t - t.min()) / max(float(t.max() - t.min()), 1e-6)
    return c0 + t[..., None] * (c1 - c0)


def _paint(
    image: np.ndarray, mask: np.ndarray, fill: Callable[[tuple[slice, slice]], object]
) -> None:
    """Blend ``fill(region)`` (an (h, w, 3) array or a colour) into ``image`` by ``mask``, in place.

    Only the mask's bounding box is touched (the speed of the generator depends on it).
    """
    left, top, width, height = cv2.boundingRect(mask)
    if width == 0 or height == 0:
        return
    region = (slice(top, top + height), slice(left, left + width))
    alpha = mask[region].astype(np.float32)[..., None] * (1.0 / 255.0)
    patch = image[region]
    patch += (np.asarray(fill(region), np.float32) - patch) * alpha


def _shape_mask(rng: np.random.Generator, height: int, width: int) -> np.ndarray:
    """A random filled shape as a uint8 (H, W) mask (255 inside, anti-aliased edges)."""
    mask = np.zeros((height, width), np.uint8)
    side = min(height, width)
    cx, cy = int(rng.integers(0, width)), int(rng.integers(0, height))
    radius = int(rng.uniform(0.05, 0.3) * side) + 1
    kind = int(rng.integers(0, 5))
    if kind == 0:
        cv2.circle(mask, (cx, cy), radius, 255, -1, cv2.LINE_AA)
    elif kind == 1:
        axes = (radius, int(radius * rng.uniform(0.3, 1.0)) + 1)
        cv2.ellipse(mask, (cx, cy), axes, rng.uniform(0, 180), 0, 360, 255, -1, cv2.LINE_AA)
    elif kind == 2:
        size = (2 * radius, int(2 * radius * rng.uniform(0.3, 1.0)) + 1)
        corners = cv2.boxPoints(((cx, cy), size, rng.uniform(0, 180)))
        cv2.fillPoly(mask, [np.round(corners).astype(np.int32)], 255, cv2.LINE_AA)
    elif kind == 3:
        count = int(rng.integers(3, 7))
        angles = np.sort(rng.uniform(0, 2 * math.pi, size=count))
        radii = radius * rng.uniform(0.5, 1.0, size=count)
        points = np.stack([cx + radii * np.cos(angles), cy + radii * np.sin(angles)], 1)
        cv2.fillPoly(mask, [np.round(points).astype(np.int32)], 255, cv2.LINE_AA)
    else:
        end = (int(rng.integers(0, width)), int(rng.integers(0, height)))
        cv2.line(mask, (cx, cy), end, 255, max(2, radius // 4), cv2.LINE_AA)
    return mask


def generate_image(rng: np.random.Generator, size: int | Sequence[int] = (288, 288)) -> np.ndarray:
    """One synthetic image: a gradient background, textured regions and random shapes.

    Args:
        rng: numpy generator; the image is a deterministic function of its state.
        size: (height, width) or one int.

    Returns:
        (height, width, 3) uint8 RGB.
    """
    height, width = _as_size(size)
    image = _background(rng, height, width)
    for _ in range(int(rng.integers(0, 3))):  # textured regions
        _paint(image, _shape_mask(rng, height, width), lambda region: _texture(rng, region))
    for _ in range(int(rng.integers(3, 11))):  # plain or textured shapes, some outlined
        mask = _shape_mask(rng, height, width)
        if rng.uniform() < 0.25:
            _paint(image, mask, lambda region: _texture(rng, region))
        else:
            color = _random_color(rng)
            _paint(image, mask, lambda region, color=color: color)
        if rng.uniform() < 0.3:
            contours, _ = cv2.findContours(mask, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
            outline = np.zeros_like(mask)
            cv2.drawContours(outline, contours, -1, 255, int(rng.integers(1, 4)), cv2.LINE_AA)
            color = _random_color(rng)
            _paint(image, outline, lambda region, color=color: color)
    return np.clip(image, 0, 255).round().astype(np.uint8)


class SyntheticImages(Dataset):
    """``num_images`` generated images (deterministic by ``seed``), augmented per sample.

    Image ``i`` is ``generate_image(sample_rng(seed, 0, i), image_size)``; the item is
    ``transform(image, sample_rng(seed, 1, epoch, i))``, or the raw image as a normalised tensor
    when ``transform`` is None.

    Args:
        num_images: dataset length.
        image_size: (height, width) of the generated images.
        transform: as for :class:`ImageFolder`, or None.
        seed: base seed.
    """

    def __init__(
        self,
        num_images: int,
        image_size: int | Sequence[int] = (288, 288),
        transform: Transform | None = None,
        seed: int = 0,
    ) -> None:
        if isinstance(num_images, bool) or not isinstance(num_images, int) or num_images < 1:
            raise ValueError(f"num_images must be a positive int, got {num_images!r}")
        self.num_images = num_images
        self.image_size = _as_size(image_size, "image_size")
        self.transform = transform
        self.seed = seed
        self.epoch = 0

    def __len__(self) -> int:
        return self.num_images

    def set_epoch(self, epoch: int) -> None:
        """Use epoch ``epoch``'s augmentation draws."""
        self.epoch = int(epoch)

    def image(self, index: int) -> np.ndarray:
        """The raw generated image ``index``, (H, W, 3) uint8."""
        if not 0 <= index < self.num_images:
            raise IndexError(f"index {index} out of range for {self.num_images} images")
        return generate_image(sample_rng(self.seed, _GENERATE_STREAM, index), self.image_size)

    def __getitem__(self, index: int) -> Tensor:
        image = self.image(index)
        if self.transform is None:
            return to_tensor(image)
        return self.transform(image, sample_rng(self.seed, _AUGMENT_STREAM, self.epoch, index))


def write_synthetic_images(
    folder: str | os.PathLike,
    num_images: int,
    image_size: int | Sequence[int] = (288, 288),
    seed: int = 0,
    suffix: str = ".png",
) -> list[Path]:
    """Write ``num_images`` generated images to ``folder`` as ``synthetic_00000.png`` etc.

    Returns:
        The written paths, in index order.
    """
    dataset = SyntheticImages(num_images, image_size, seed=seed)
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    return [
        write_image(folder / f"synthetic_{i:05d}{suffix}", dataset.image(i))
        for i in range(num_images)
    ]

"""GazeUNet: a UNet with a ResNet18 encoder and a spatial-softmax gaze readout.

The encoder's module names follow torchvision's ``resnet18`` (``conv1``, ``bn1``,
``layer1.0.conv1``, ``layer1.0.downsample.0``, ...), so a torchvision ImageNet state dict saved to a
local file loads into it (``fc.*`` is ignored: the classifier has no place in a UNet). torchvision
itself is not needed.

Gaze convention (the same as fovit's): (x, y) in [-1, 1], top-left origin, x right, y down; (-1, -1)
is the top-left corner of the image, so pixel column j has its centre at x = (2 j + 1) / W - 1.
"""

from __future__ import annotations

import logging
import numbers
import os
from collections.abc import Mapping, Sequence
from typing import Any

import torch
import torch.nn.functional as F
from torch import nn

from fovit import checkpoint
from fovit_robot.vocab import IMAGENET_MEAN, IMAGENET_STD

logger = logging.getLogger(__name__)
DEFAULT_INPUT_SIZE = (120, 160)
DEFAULT_DECODER_CHANNELS = (256, 128, 64, 32, 16)


MAX_INPUT_SIDE = 4096
"""Largest side of the UNet's input (the paper's is 120 x 160)."""
MAX_DECODER_CHANNELS = 1 << 16
"""Widest decoder stage (like :data:`fovit.vit.MAX_CONFIG_INT`): beyond it a width is a typo."""


def _ints(value: Any, name: str, length: int, low: int, high: int, shape: str) -> tuple[int, ...]:
    """``value`` as ``length`` ints in [low, high] (numpy ints too; bools and floats refused)."""
    if isinstance(value, (str, bytes)) or not isinstance(value, Sequence):
        raise TypeError(f"GazeUNet: {name} must be {length} ints ({shape}), got {value!r}")
    items = tuple(value)
    if any(isinstance(v, bool) or not isinstance(v, numbers.Integral) for v in items):
        raise TypeError(f"GazeUNet: {name} must be {length} ints ({shape}), got {value!r}")
    if len(items) != length or not all(low <= v <= high for v in items):
        raise ValueError(
            f"GazeUNet: {name} must be {length} ints in [{low}, {high}] ({shape}), got {value!r}"
        )
    return tuple(int(v) for v in items)


class BasicBlock(nn.Module):
    """ResNet basic block (two 3x3 convolutions), named as in torchvision."""

    def __init__(self, in_channels: int, channels: int, stride: int = 1) -> None:
        super().__init__()
        self.conv1 = nn.Conv2d(in_channels, channels, 3, stride, 1, bias=False)
        self.bn1 = nn.BatchNorm2d(channels)
        self.relu = nn.ReLU(inplace=True)
        self.conv2 = nn.Conv2d(channels, channels, 3, 1, 1, bias=False)
        self.bn2 = nn.BatchNorm2d(channels)
        self.downsample: nn.Module | None = None
        if stride != 1 or in_channels != channels:
            self.downsample = nn.Sequential(
                nn.Conv2d(in_channels, channels, 1, stride, bias=False), nn.BatchNorm2d(channels)
            )

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        identity = x if self.downsample is None else self.downsample(x)
        out = self.relu(self.bn1(self.conv1(x)))
        out = self.bn2(self.conv2(out))
        return self.relu(out + identity)


class ResNet18Encoder(nn.Module):
    """ResNet18 trunk returning the five feature maps a UNet needs.

    Strides 2, 4, 8, 16, 32 with 64, 64, 128, 256, 512 channels.
    """

    channels = (64, 64, 128, 256, 512)

    def __init__(self) -> None:
        super().__init__()
        self.conv1 = nn.Conv2d(3, 64, 7, 2, 3, bias=False)
        self.bn1 = nn.BatchNorm2d(64)
        self.relu = nn.ReLU(inplace=True)
        self.maxpool = nn.MaxPool2d(3, 2, 1)
        self.layer1 = nn.Sequential(BasicBlock(64, 64), BasicBlock(64, 64))
        self.layer2 = nn.Sequential(BasicBlock(64, 128, 2), BasicBlock(128, 128))
        self.layer3 = nn.Sequential(BasicBlock(128, 256, 2), BasicBlock(256, 256))
        self.layer4 = nn.Sequential(BasicBlock(256, 512, 2), BasicBlock(512, 512))
        for module in self.modules():
            if isinstance(module, nn.Conv2d):
                nn.init.kaiming_normal_(module.weight, mode="fan_out", nonlinearity="relu")
        # Zero-init the last BN of each residual branch: every block starts close to identity.
        for module in self.modules():
            if isinstance(module, BasicBlock):
                nn.init.zeros_(module.bn2.weight)

    def forward(self, x: torch.Tensor) -> list[torch.Tensor]:
        """Args: x: (B, 3, H, W) normalised. Returns the five feature maps, finest first."""
        f1 = self.relu(self.bn1(self.conv1(x)))
        f2 = self.layer1(self.maxpool(f1))
        f3 = self.layer2(f2)
        f4 = self.layer3(f3)
        f5 = self.layer4(f4)
        return [f1, f2, f3, f4, f5]


def _conv_bn_relu(in_channels: int, out_channels: int) -> nn.Sequential:
    return nn.Sequential(
        nn.Conv2d(in_channels, out_channels, 3, 1, 1, bias=False),
        nn.BatchNorm2d(out_channels),
        nn.ReLU(inplace=True),
    )


class DecoderBlock(nn.Module):
    """Upsample to the skip's size, concatenate the skip, two conv-BN-ReLU."""

    def __init__(self, in_channels: int, skip_channels: int, out_channels: int) -> None:
        super().__init__()
        self.conv1 = _conv_bn_relu(in_channels + skip_channels, out_channels)
        self.conv2 = _conv_bn_relu(out_channels, out_channels)

    def forward(
        self, x: torch.Tensor, size: tuple[int, int], skip: torch.Tensor | None
    ) -> torch.Tensor:
        x = F.interpolate(x, size=size, mode="nearest")
        if skip is not None:
            x = torch.cat([x, skip], dim=1)
        return self.conv2(self.conv1(x))


def pixel_centres(
    size: int, device: torch.device, dtype: torch.dtype = torch.float32
) -> torch.Tensor:
    """(size,) normalised coordinates of pixel centres along one axis: (2 j + 1) / size - 1."""
    return (2 * torch.arange(size, device=device, dtype=dtype) + 1) / size - 1


def heatmap_cross_entropy(
    heatmap: torch.Tensor, gaze: torch.Tensor, sigma: float = 2.0
) -> torch.Tensor:
    """Cross-entropy between softmax(heatmap) and a Gaussian bump at the target gaze.

    An auxiliary loss: the MSE on the spatial-softmax gaze alone teaches a from-scratch UNet to
    find a small object slowly, because at first the softmax is nearly uniform and only the few
    pixels on the object carry that signal; this term pushes those pixels' logits up directly.

    Args:
        heatmap: (B, 1, h, w) logits.
        gaze: (B, 2) target (x, y) in [-1, 1].
        sigma: bump width in heatmap pixels.

    Returns:
        scalar, mean over the batch.
    """
    batch, _, height, width = heatmap.shape
    xs = pixel_centres(width, heatmap.device)
    ys = pixel_centres(height, heatmap.device)
    dx = (xs.view(1, 1, width) - gaze[:, 0].float().view(batch, 1, 1)) * (width / 2)
    dy = (ys.view(1, height, 1) - gaze[:, 1].float().view(batch, 1, 1)) * (height / 2)
    target = torch.exp(-(dx.square() + dy.square()) / (2 * sigma**2)).reshape(batch, -1)
    target = target / target.sum(dim=-1, keepdim=True).clamp_min(1e-12)
    log_probs = heatmap.float().reshape(batch, -1).log_softmax(dim=-1)
    return -(target * log_probs).sum(dim=-1).mean()


def spatial_softmax(heatmap: torch.Tensor) -> torch.Tensor:
    """Expected (x, y) of a softmax over all pixels (no temperature).

    Args:
        heatmap: (B, 1, H, W) or (B, H, W) logits.

    Returns:
        (B, 2) gaze (x, y) in [-1, 1], pixel centres at (2 j + 1) / W - 1.
    """
    if heatmap.dim() == 4:
        if heatmap.shape[1] != 1:
            raise ValueError(
                f"spatial_softmax: expected 1 channel, got shape {tuple(heatmap.shape)}"
            )
        heatmap = heatmap[:, 0]
    if heatmap.dim() != 3:
        raise ValueError(f"spatial_softmax: expected (B, 1, H, W), got {tuple(heatmap.shape)}")
    batch, height, width = heatmap.shape
    probs = heatmap.float().reshape(batch, -1).softmax(dim=-1).reshape(batch, height, width)
    xs = pixel_centres(width, heatmap.device, probs.dtype)
    ys = pixel_centres(height, heatmap.device, probs.dtype)
    x = (probs.sum(dim=1) * xs).sum(dim=-1)
    y = (probs.sum(dim=2) * ys).sum(dim=-1)
    return torch.stack([x, y], dim=-1)


class GazeUNet(nn.Module):
    """Gaze predictor: image -> heatmap -> spatial softmax -> (x, y) in [-1, 1].

    Frames of any size are resized to ``input_size`` inside and normalised with ImageNet statistics,
    so callers pass plain RGB in [0, 1] (float) or [0, 255] (uint8).

    Args:
        input_size: (H, W) the UNet runs at; 120x160 as in the paper.
        decoder_channels: output channels of the five decoder stages (coarse to fine).
        pretrained: optional path to a torchvision-format ResNet18 state dict: a safetensors file,
            or a ``.pt`` of plain tensors (e.g. a torchvision ResNet18's ImageNet ``state_dict()``
            as PyTorch saves it), read without running code.
    """

    def __init__(
        self,
        input_size: Sequence[int] = DEFAULT_INPUT_SIZE,
        decoder_channels: Sequence[int] = DEFAULT_DECODER_CHANNELS,
        pretrained: str | os.PathLike | None = None,
    ) -> None:
        super().__init__()
        input_size = _ints(input_size, "input_size", 2, 32, MAX_INPUT_SIDE, "H, W")
        decoder_channels = _ints(
            decoder_channels, "decoder_channels", 5, 1, MAX_DECODER_CHANNELS, "coarse to fine"
        )
        self.input_size = input_size
        self.decoder_channels = decoder_channels
        self.encoder = ResNet18Encoder()
        skips = (256, 128, 64, 64, 0)  # layer3, layer2, layer1, conv1, none (full resolution)
        in_channels = (512, *decoder_channels[:-1])
        self.decoder = nn.ModuleList(
            DecoderBlock(i, s, o)
            for i, s, o in zip(in_channels, skips, decoder_channels, strict=True)
        )
        self.head = nn.Conv2d(decoder_channels[-1], 1, 3, 1, 1)
        self.register_buffer("mean", torch.tensor(IMAGENET_MEAN).view(1, 3, 1, 1), persistent=False)
        self.register_buffer("std", torch.tensor(IMAGENET_STD).view(1, 3, 1, 1), persistent=False)
        self._frozen = False
        if pretrained is not None:
            self.load_resnet18_weights(pretrained)

    @classmethod
    def from_config(cls, config: Mapping[str, Any]) -> GazeUNet:
        """The UNet of a :meth:`config` dict (e.g. read from a file); unknown keys are named.

        Raises:
            ValueError: a key that is not ``input_size`` / ``decoder_channels``, or a bad value.
            TypeError: ``config`` is not a mapping, or a value of the wrong type.
        """
        if not isinstance(config, Mapping):
            raise TypeError(f"GazeUNet config must be a mapping, got {type(config).__name__}")
        known = ("input_size", "decoder_channels")
        unknown = sorted(set(config) - set(known))
        if unknown:
            raise ValueError(f"unknown GazeUNet config keys {unknown}; known: {list(known)}")
        return cls(**dict(config))

    def config(self) -> dict:
        """Constructor arguments that rebuild this architecture (weights not included)."""
        return {
            "input_size": list(self.input_size),
            "decoder_channels": list(self.decoder_channels),
        }

    def load_resnet18_weights(self, path: str | os.PathLike) -> None:
        """Load a torchvision-format ResNet18 state dict into the encoder (``fc.*`` is ignored).

        Raises:
            FileNotFoundError: the file does not exist.
            ValueError: the file is not a ResNet18 state dict (missing or mis-shaped tensors;
                :class:`fovit.checkpoint.CheckpointError` when it cannot be read safely).
        """
        if not os.path.isfile(path):
            raise FileNotFoundError(f"GazeUNet: ResNet18 weights file not found: {path}")
        state = checkpoint.read_state_dict(
            path, expected="a torchvision-format ResNet18 state dict"
        )
        encoder_state = {k: v for k, v in state.items() if not k.startswith("fc.")}
        expected = self.encoder.state_dict()
        missing = sorted(set(expected) - set(encoder_state))
        unexpected = sorted(set(encoder_state) - set(expected))
        if missing or unexpected:
            raise ValueError(
                f"GazeUNet: {path} is not a torchvision resnet18 state dict: "
                f"missing {missing[:5]}{'...' if len(missing) > 5 else ''}, "
                f"unexpected {unexpected[:5]}{'...' if len(unexpected) > 5 else ''}"
            )
        for key, value in encoder_state.items():
            if value.shape != expected[key].shape:
                raise ValueError(
                    f"GazeUNet: {path}: {key} has shape {tuple(value.shape)}, "
                    f"expected {tuple(expected[key].shape)}"
                )
        self.encoder.load_state_dict(encoder_state)
        logger.info(
            "GazeUNet: loaded ResNet18 encoder weights (%d tensors) from %s",
            len(encoder_state),
            path,
        )

    def freeze(self) -> GazeUNet:
        """No gradients; eval mode whatever train() says (BatchNorm statistics never drift)."""
        self._frozen = True
        for parameter in self.parameters():
            parameter.requires_grad_(False)
        return self.train(False)

    @property
    def frozen(self) -> bool:
        return self._frozen

    def train(self, mode: bool = True) -> GazeUNet:
        return super().train(False if self._frozen else mode)

    def preprocess(self, images: torch.Tensor) -> torch.Tensor:
        """(B, 3, H, W) uint8 or float in [0, 1] -> ``(B, 3, *input_size)``, ImageNet-normalised."""
        if images.dim() != 4 or images.shape[1] != 3:
            raise ValueError(f"GazeUNet: expected images (B, 3, H, W), got {tuple(images.shape)}")
        x = images.float() / 255.0 if images.dtype == torch.uint8 else images.float()
        if tuple(x.shape[-2:]) != self.input_size:
            x = F.interpolate(
                x, size=self.input_size, mode="bilinear", antialias=True, align_corners=False
            )
        return (x - self.mean) / self.std

    def heatmap(self, images: torch.Tensor) -> torch.Tensor:
        """Args: images (B, 3, H, W). Returns ``(B, 1, *input_size)`` heatmap logits."""
        features = self.encoder(self.preprocess(images))
        skips = [features[3], features[2], features[1], features[0], None]
        x = features[4]
        for block, skip in zip(self.decoder, skips, strict=True):
            size = self.input_size if skip is None else tuple(skip.shape[-2:])
            x = block(x, size, skip)
        return self.head(x)

    def forward(
        self, images: torch.Tensor, return_heatmap: bool = False
    ) -> torch.Tensor | tuple[torch.Tensor, torch.Tensor]:
        """Args: images (B, 3, H, W) RGB, uint8 or float in [0, 1].

        Returns:
            (B, 2) gaze in [-1, 1]; with ``return_heatmap`` also the (B, 1, h, w) logits.
        """
        heatmap = self.heatmap(images)
        gaze = spatial_softmax(heatmap)
        return (gaze, heatmap) if return_heatmap else gaze


GAZE_FILE = "gaze.safetensors"  # the export of a gaze training run
LEGACY_GAZE_FILE = "gaze.pt"  # what older fovit versions wrote


def save_gaze_model(model: GazeUNet, path: str | os.PathLike, extra: dict | None = None) -> None:
    """Write a self-describing gaze file atomically, in fovit's checkpoint format.

    A safetensors file (:mod:`fovit.checkpoint`) with the state dict's tensors and, as JSON, the
    constructor config and ``extra`` (e.g. held-out errors), checksummed.
    """
    GAZE_UNET_CHECKPOINT.save(path, model.state_dict(), {**(extra or {}), "config": model.config()})


#: Gaze UNet files in fovit's checkpoint format (:mod:`fovit.checkpoint`).
GAZE_UNET_CHECKPOINT = checkpoint.FileKind(
    kind="gaze_unet",
    expected="a GazeUNet written by save_gaze_model() or `python -m fovit_robot.gaze train`",
    recreate="Re-create it with this fovit: `python -m fovit_robot.gaze train ... --resume` on its "
    f"run exports {GAZE_FILE} again from the run's checkpoints.",
    legacy=checkpoint.tagged_legacy("gaze_unet"),
    what="GazeUNet",
)
FILE_KIND = GAZE_UNET_CHECKPOINT.kind


def gaze_model_file(path: str | os.PathLike) -> str:
    """The gaze file of ``path``: itself, or a run directory's export (its old ``gaze.pt`` when
    it has no ``gaze.safetensors``)."""
    from fovit.training import exported_file

    return exported_file(
        path,
        (GAZE_FILE, LEGACY_GAZE_FILE),
        "expected a gaze file, or a run folder: `python -m fovit_robot.gaze train` exports it",
    )


def load_gaze_model(path: str | os.PathLike) -> GazeUNet:
    """Load a GazeUNet from a file written by ``save_gaze_model`` or a gaze training run directory.

    A run directory resolves to its ``gaze.safetensors`` export. Nothing in the file is executed:
    old ``gaze.pt`` files are read with ``torch.load(weights_only=True)``.

    Raises:
        FileNotFoundError: no such file.
        fovit.checkpoint.CheckpointError: not an intact gaze file (the message names the file and
            what it is).
    """
    path = gaze_model_file(path)
    stored = GAZE_UNET_CHECKPOINT.load(path)
    config = GAZE_UNET_CHECKPOINT.meta_dict(stored, "config")
    return GAZE_UNET_CHECKPOINT.build(stored, lambda: GazeUNet.from_config(config)).eval()

"""Masked-autoencoder pretraining for a ViT over any token pattern, and its command line.

The encoder sees a random subset of each image's foveated tokens; a light decoder predicts the
pixels of the others. Differences from the reference MAE (facebookresearch/mae) and from GIAVA's
upstream code:

- Validity. With gaze-centred foveation some tokens come (partly or wholly) from outside the image
  and are zero padding. Only tokens with some pixels inside the image can be kept visible, only
  such tokens enter the loss, and inside a token the loss and the per-token normalisation weigh
  each pixel by its in-image fraction, so padding never enters the loss (upstream trains on
  padding).
- Keep count. A sample keeps ``round((1 - mask_ratio) * n_valid)`` of its ``n_valid`` tokens, at
  least 1 and at most ``n_valid - 1`` (so something is left to predict); with every token valid
  that is the usual ``round((1 - mask_ratio) * N)``: 5 of 20 for the foveated pattern, 81 of 324
  for fine. Batches keep a fixed width ``K = round((1 - mask_ratio) * N)``; slots beyond a sample's
  own keep count are masked out of attention. A sample with a single valid token keeps it and adds
  nothing to the loss; a sample with none keeps nothing (the encoder attends only to its registers).
- Gaze jitter. In training each sample is foveated at a gaze drawn from N(0, gaze_std^2) (clipped to
  [-1, 1]), so the encoder learns shifted, padded inputs before a policy moves the gaze.
- Targets are each token's ``p x p`` area-resampled pixels as the Foveator cuts them (normalised
  per token when ``norm_pix_loss``); masking and jitter draw from the device's generator, with no
  host round trip.

Command line (``python -m fovit.mae --help``): ``train`` (single process or torchrun), ``export``
(the encoder for ``fovit.create_vit(..., weights=...)``) and ``show`` (input | visible tokens |
reconstruction | all tokens).

Modules, one idea each (as the reference MAE splits model / engine / main): :mod:`.model` (the
MAE), :mod:`.config` (``TrainConfig``, a :class:`fovit.training.RunConfig`), :mod:`.io` (load,
transfer onto another pattern, export, ``--init``), :mod:`.engine` (data, held-out evaluation,
the training loop), :mod:`.figure` (reconstruction figure) and :mod:`.cli`. Every public name is
importable from ``fovit.mae``.
"""

from __future__ import annotations

from fovit.mae.cli import main
from fovit.mae.config import TrainConfig
from fovit.mae.engine import RESUME_RULES, build_dataset, evaluate, train
from fovit.mae.figure import reconstruction_figure
from fovit.mae.io import export_encoder, initial_mae, load_mae, transfer_mae
from fovit.mae.model import MAE, MAEOutput, resolve_pattern

__all__ = [
    "MAE",
    "MAEOutput",
    "TrainConfig",
    "RESUME_RULES",
    "train",
    "build_dataset",
    "evaluate",
    "load_mae",
    "export_encoder",
    "initial_mae",
    "transfer_mae",
    "reconstruction_figure",
    "resolve_pattern",
    "main",
]

"""The ``policy`` workload of ``python -m fovit.profile`` (the paper's Table I).

Rows are ``VARIANT:train`` (forward, backward and AdamW step on a batch, with fp16 autocast and a
GradScaler on CUDA, as in training) and ``VARIANT:infer`` (``predict_chunk``: the encoder once and
``flow_steps`` = 8 Euler steps of the flow transformer; for fov-unet the GazeUNet too). ``--model
vit_base`` profiles the ``paper`` preset; other sizes the ``cpu`` preset with that ViT.

``python -m fovit.profile --what policy --batch 64`` prints all eight rows; pass e.g.
``fine:train fov-act:train`` as patterns for a subset. ``fovit.profile`` finds this module through
the ``fovit.profile.workloads`` entry point in ``pyproject.toml`` (:func:`register`).
"""

from __future__ import annotations

from typing import Any

import torch

from fovit_robot.policy.config import POLICY_VARIANTS, make_config
from fovit_robot.vocab import ACTION_GAZE_KEY, ACTION_IS_PAD_KEY, ACTION_KEY, GAZE_KEY

MODES = ("train", "infer")
DEFAULT_ITEMS = tuple(f"{v}:{m}" for m in MODES for v in ("fine", "coarse", "fov-act", "fov-unet"))


def parse_item(item: Any) -> tuple[str, str]:
    """``"fov-act:train"`` -> ("fov-act", "train"); a bare variant means ``train``."""
    if not isinstance(item, str):
        raise TypeError(f"policy workload: expected 'VARIANT:MODE', got {type(item).__name__}")
    variant, _, mode = item.partition(":")
    mode = mode or "train"
    if variant not in POLICY_VARIANTS or mode not in MODES:
        raise ValueError(
            f"policy workload: expected VARIANT:MODE with VARIANT one of "
            f"{', '.join(POLICY_VARIANTS)} and MODE one of {', '.join(MODES)}, got {item!r}"
        )
    return variant, mode


def fake_batch(config, batch: int, device: torch.device, seed: int = 0) -> dict[str, torch.Tensor]:
    """A training batch of random data shaped like the recorded dataset's samples."""

    height, width = config.image_size
    k = config.chunk_size
    if device.type == "meta":
        make = lambda *shape: torch.empty(shape, device="meta")  # noqa: E731
    else:
        generator = torch.Generator().manual_seed(seed)
        make = lambda *shape: torch.rand(shape, generator=generator).to(device)  # noqa: E731
    return {
        config.image_key: make(batch, 3, height, width),
        config.state_key: make(batch, config.state_dim),
        GAZE_KEY: make(batch, 2) * 2 - 1,
        ACTION_KEY: make(batch, k, config.action_dim),
        ACTION_GAZE_KEY: make(batch, k, 2) * 2 - 1,
        ACTION_IS_PAD_KEY: torch.zeros(batch, k, dtype=torch.bool, device=device),
    }


def build_policy_workload(spec):
    """``fovit.profile`` builder: a GazePolicy training step or chunk prediction."""
    from fovit import profile, training
    from fovit_robot.policy.modeling import GazePolicy

    variant, mode = parse_item(spec.item)
    if spec.model == "vit_base":
        config = make_config(variant, "paper")
    else:
        config = make_config(variant, "cpu", vit=spec.model)
    device = spec.device
    torch.manual_seed(spec.seed)
    if device.type == "meta":
        with torch.device("meta"):
            policy = GazePolicy(config)
    else:
        policy = GazePolicy(config).to(device=device, dtype=spec.dtype)
    batch = fake_batch(config, spec.batch, device, spec.seed)
    trainable = [p for p in policy.parameters() if p.requires_grad]
    params = sum(p.numel() for p in trainable)
    resident: list[Any] = [policy, batch]

    if mode == "train":
        policy.train()
        counting = device.type == "meta"
        optimizer = None if counting else torch.optim.AdamW(trainable, lr=1e-4)
        scaler = None if counting else training.grad_scaler(device)
        resident.append(optimizer)

        def step() -> torch.Tensor:
            with training.autocast(device):
                loss, _ = policy.compute_loss(batch)
            if optimizer is None:
                loss.backward()
            else:
                scaler.scale(loss).backward()
                scaler.unscale_(optimizer)
                torch.nn.utils.clip_grad_norm_(trainable, 1.0)
                scaler.step(optimizer)
                scaler.update()
            policy.zero_grad(set_to_none=True)
            return loss.detach()

    else:
        policy.eval()

        def step() -> torch.Tensor:
            with training.autocast(device):
                return policy.predict_chunk(batch)

    return profile.Workload(
        step=step,
        tokens=policy.vit.pattern.num_tokens,
        params=params,
        images=spec.batch,
        inference=mode == "infer",
        resident=resident,
    )


def register() -> None:
    """Register the ``policy`` workload with ``fovit.profile`` (idempotent).

    The ``fovit.profile.workloads`` entry point of this package (``pyproject.toml``) names this
    function: ``fovit.profile`` calls it the first time ``--what policy`` is asked for.
    """
    from fovit import profile

    profile.register_workload(
        "policy",
        build_policy_workload,
        description="GazePolicy training step / chunk inference (paper Table I)",
        default_items=DEFAULT_ITEMS,
        overwrite=True,
    )

"""The workloads fovit itself provides: ``vit`` (paper Table II), ``train`` and ``foveate``.

Registered when :mod:`fovit.profile` is imported.
"""

from __future__ import annotations

from typing import Any

import torch

from fovit.profile.workloads import Workload, WorkloadSpec, register_workload

__all__ = ["build_foveate", "build_vit_forward", "build_vit_train"]


def _num_params(module: torch.nn.Module) -> int:
    return sum(p.numel() for p in module.parameters() if p.requires_grad)


def _make_vit(spec: WorkloadSpec, **options: Any) -> torch.nn.Module:
    import fovit

    kwargs = dict(
        pattern=spec.pattern,
        num_registers=spec.num_registers,
        final_norm=spec.final_norm,
        **options,
    )
    torch.manual_seed(spec.seed)
    if spec.device.type == "meta":
        try:  # no weight init; a ViT whose constructor needs real tensors is built on CPU below
            with torch.device("meta"):
                return fovit.create_vit(spec.model, **kwargs)
        except (RuntimeError, NotImplementedError, TypeError):
            pass
    return fovit.create_vit(spec.model, **kwargs).to(device=spec.device, dtype=spec.dtype)


def _token_inputs(spec: WorkloadSpec) -> tuple[torch.Tensor, torch.Tensor]:
    """Pre-cut tokens as the Foveator returns them, all valid: (B, N, 3, p, p), (B, N) bool."""
    pattern = spec.pattern
    shape = (spec.batch, pattern.num_tokens, 3, pattern.token_size, pattern.token_size)
    generator = torch.Generator().manual_seed(spec.seed)
    if spec.device.type == "meta":
        patches = torch.empty(shape, device="meta", dtype=spec.dtype)
    else:
        patches = torch.randn(shape, generator=generator).to(spec.device, spec.dtype)
    key_valid = torch.ones(spec.batch, pattern.num_tokens, dtype=torch.bool, device=spec.device)
    return patches, key_valid


def build_vit_forward(spec: WorkloadSpec) -> Workload:
    """Table II: patch embedding + blocks on pre-cut tokens, with the key-padding mask the policy
    encoder passes (here every token valid, as for a centred gaze)."""
    vit = _make_vit(spec).eval()
    patches, key_valid = _token_inputs(spec)

    def step() -> torch.Tensor:
        features, _ = vit.encode(vit.embed_tokens(patches), key_valid)
        return features

    return Workload(
        step=step,
        tokens=spec.pattern.num_tokens,
        params=_num_params(vit),
        images=spec.batch,
        resident=[vit, patches, key_valid],
    )


def build_vit_train(spec: WorkloadSpec) -> Workload:
    """One training step of the encoder: forward, mean-square loss, backward, AdamW step."""
    vit = _make_vit(spec).train()
    patches, key_valid = _token_inputs(spec)
    counting = spec.device.type == "meta"
    optimizer = None if counting else torch.optim.AdamW(vit.parameters(), lr=1e-4)

    def step() -> torch.Tensor:
        features, _ = vit.encode(vit.embed_tokens(patches), key_valid)
        loss = features.float().square().mean()
        loss.backward()
        if optimizer is not None:  # the optimizer's elementwise update is not counted as FLOPs
            optimizer.step()
        # set_to_none between steps: gradients count as memory of the step, not as resident memory
        vit.zero_grad(set_to_none=True)
        return loss.detach()

    return Workload(
        step=step,
        tokens=spec.pattern.num_tokens,
        params=_num_params(vit),
        images=spec.batch,
        inference=False,
        resident=[vit, optimizer, patches, key_valid],
    )


def build_foveate(spec: WorkloadSpec) -> Workload:
    """The tokenizer: a batch of images and per-sample gaze in [-0.5, 0.5] -> Tokens."""
    import fovit

    pattern = spec.pattern
    foveator = fovit.Foveator(pattern).to(spec.device)
    height, width = spec.image_size or pattern.canvas
    generator = torch.Generator().manual_seed(spec.seed)
    images = torch.rand(spec.batch, 3, height, width, generator=generator)
    gaze = torch.empty(spec.batch, 2).uniform_(-0.5, 0.5, generator=generator)
    images, gaze = images.to(spec.device, spec.dtype), gaze.to(spec.device, spec.dtype)

    def step() -> Any:
        return foveator(images, gaze)

    return Workload(
        step=step,
        tokens=pattern.num_tokens,
        params=_num_params(foveator),
        images=spec.batch,
        resident=[foveator, images, gaze],
    )


register_workload("vit", build_vit_forward, description="ViT encoder forward on pre-cut tokens")
register_workload("foveate", build_foveate, description="Foveator: images + gaze -> tokens")
register_workload("train", build_vit_train, description="ViT encoder forward+backward+AdamW step")

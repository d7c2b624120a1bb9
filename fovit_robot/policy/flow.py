"""Flow transformer (AdaLN-Zero blocks) and conditional flow matching.

Path and target (sigma 0): x_t = (1 - t) z0 + t A with z0 ~ N(0, I), t ~ U(0, 1), velocity target
A - z0; t = 0 is noise and t = 1 data. Sampling integrates dx/dt = v(x_t, t) with Euler steps from
t = 0 to 1.
"""

from __future__ import annotations

import math

import torch
from torch import nn

from fovit.layers import Attention, CrossAttention, Mlp


def modulate(x: torch.Tensor, shift: torch.Tensor, scale: torch.Tensor) -> torch.Tensor:
    """AdaLN modulation. x (B, L, D); shift, scale (B, D)."""
    return x * (1 + scale.unsqueeze(1)) + shift.unsqueeze(1)


class TimestepEmbedding(nn.Module):
    """t in [0, 1] -> (B, dim): sinusoid of (scale * t), then Linear -> Mish -> Linear.

    The scale (1000 by default) matters: the sinusoid's frequencies run from 1 to 1/10000, so an
    unscaled t in [0, 1] barely moves most features and the embedding is nearly constant.
    """

    def __init__(
        self, dim: int, frequency_dim: int = 256, hidden_dim: int = 1024, scale: float = 1000.0
    ):
        super().__init__()
        self.frequency_dim = frequency_dim
        self.scale = scale
        self.mlp = nn.Sequential(
            nn.Linear(frequency_dim, hidden_dim), nn.Mish(), nn.Linear(hidden_dim, dim)
        )
        half = frequency_dim // 2
        freqs = torch.exp(-math.log(10000.0) * torch.arange(half, dtype=torch.float32) / half)
        self.register_buffer("freqs", freqs, persistent=False)

    def sinusoid(self, t: torch.Tensor) -> torch.Tensor:
        """(B,) -> (B, frequency_dim) [cos | sin] features of scale * t."""
        angles = (self.scale * t.float()).unsqueeze(-1) * self.freqs
        return torch.cat([torch.cos(angles), torch.sin(angles)], dim=-1)

    def forward(self, t: torch.Tensor) -> torch.Tensor:
        return self.mlp(self.sinusoid(t))


class AdaLNZeroBlock(nn.Module):
    """DiT-style block: modulated, gated self-attention and MLP, plus cross-attention to the image.

    Six modulation vectors (shift, scale, gate for attention and MLP) come from one SiLU -> Linear
    of the conditioning vector, zero-initialised; the cross-attention's output projection is
    zero-initialised too, so the whole block starts as the identity.
    """

    def __init__(
        self, dim: int, num_heads: int, mlp_ratio: float = 4.0, dropout: float = 0.0
    ) -> None:
        super().__init__()
        self.norm1 = nn.LayerNorm(dim, elementwise_affine=False, eps=1e-6)
        self.attn = Attention(dim, num_heads, proj_drop=dropout)
        self.norm_cross = nn.LayerNorm(dim)
        self.cross_attn = CrossAttention(dim, num_heads, proj_drop=dropout)
        self.norm2 = nn.LayerNorm(dim, elementwise_affine=False, eps=1e-6)
        self.mlp = Mlp(dim, int(dim * mlp_ratio), act=nn.GELU, drop=dropout)
        self.modulation = nn.Sequential(nn.SiLU(), nn.Linear(dim, 6 * dim))
        nn.init.zeros_(self.modulation[1].weight)
        nn.init.zeros_(self.modulation[1].bias)
        _zero_output_projection(self.cross_attn)

    def forward(
        self,
        x: torch.Tensor,
        cond: torch.Tensor,
        context: torch.Tensor,
        context_mask: torch.Tensor | None,
        context_kv: torch.Tensor | None = None,
    ) -> torch.Tensor:
        """Args: x (B, L, D), cond (B, D), context (B, M, D), context_mask (B, M) bool or None,
        context_kv: ``cross_attn.project_context(context)`` or None."""
        shift_attn, scale_attn, gate_attn, shift_mlp, scale_mlp, gate_mlp = self.modulation(
            cond
        ).chunk(6, -1)
        x = x + gate_attn.unsqueeze(1) * self.attn(modulate(self.norm1(x), shift_attn, scale_attn))
        x = x + self.cross_attn(
            self.norm_cross(x), context, key_mask=context_mask, context_kv=context_kv
        )
        x = x + gate_mlp.unsqueeze(1) * self.mlp(modulate(self.norm2(x), shift_mlp, scale_mlp))
        return x


class FinalLayer(nn.Module):
    """Modulated LayerNorm -> Linear to the output size; modulation and Linear zero-initialised."""

    def __init__(self, dim: int, out_dim: int) -> None:
        super().__init__()
        self.norm = nn.LayerNorm(dim, elementwise_affine=False, eps=1e-6)
        self.modulation = nn.Sequential(nn.SiLU(), nn.Linear(dim, 2 * dim))
        self.linear = nn.Linear(dim, out_dim)
        for layer in (self.modulation[1], self.linear):
            nn.init.zeros_(layer.weight)
            nn.init.zeros_(layer.bias)

    def forward(self, x: torch.Tensor, cond: torch.Tensor) -> torch.Tensor:
        shift, scale = self.modulation(cond).chunk(2, dim=-1)
        return self.linear(modulate(self.norm(x), shift, scale))


def _zero_output_projection(module: nn.Module) -> None:
    proj = getattr(module, "proj", None)
    if not isinstance(proj, nn.Linear):
        linears = [m for m in module.modules() if isinstance(m, nn.Linear)]
        if not linears:
            raise TypeError(f"cannot find the output projection of {type(module).__name__}")
        proj = linears[-1]
    nn.init.zeros_(proj.weight)
    if proj.bias is not None:
        nn.init.zeros_(proj.bias)


class FlowTransformer(nn.Module):
    """Velocity field v(x_t, t | proprio token, image tokens) over an action chunk.

    Args:
        action_dim: A, per-step size of the flow target.
        chunk_size: K.
        dim: width.
        depth: number of AdaLN-Zero blocks.
        num_heads: attention heads.
        mlp_ratio: MLP hidden / width.
        dropout: dropout in attention projections and MLPs.
        timestep_dim, timestep_hidden, timestep_scale: see TimestepEmbedding.
    """

    def __init__(
        self,
        action_dim: int,
        chunk_size: int,
        dim: int,
        depth: int,
        num_heads: int,
        mlp_ratio: float = 4.0,
        dropout: float = 0.0,
        timestep_dim: int = 256,
        timestep_hidden: int = 1024,
        timestep_scale: float = 1000.0,
    ) -> None:
        super().__init__()
        self.action_dim = action_dim
        self.chunk_size = chunk_size
        self.action_in = nn.Linear(action_dim, dim)
        self.pos_embed = nn.Parameter(
            torch.zeros(1, chunk_size + 1, dim)
        )  # K actions + 1 proprio token
        nn.init.trunc_normal_(self.pos_embed, std=0.02)
        self.time_embed = TimestepEmbedding(dim, timestep_dim, timestep_hidden, timestep_scale)
        self.blocks = nn.ModuleList(
            AdaLNZeroBlock(dim, num_heads, mlp_ratio, dropout) for _ in range(depth)
        )
        self.final = FinalLayer(dim, action_dim)

    def no_weight_decay(self) -> set[str]:
        """Exempt from weight decay under the standard rule (:func:`fovit.training.param_groups`):
        the positional embedding."""
        return {"pos_embed"}

    def forward(
        self,
        x_t: torch.Tensor,
        t: torch.Tensor,
        proprio_token: torch.Tensor,
        image_tokens: torch.Tensor,
        image_mask: torch.Tensor | None = None,
        image_kv: list[torch.Tensor] | None = None,
    ) -> torch.Tensor:
        """Args:
            x_t: (B, K, A) noisy chunk.
            t: (B,) flow time in [0, 1].
            proprio_token: (B, 1, D).
            image_tokens: (B, M, D) conditioning tokens (from the Q-Former).
            image_mask: (B, M) bool or None.
            image_kv: :meth:`project_image_tokens` of ``image_tokens`` (the same velocity field
                is evaluated at every Euler step), or None.

        Returns:
            (B, K, A) velocity.
        """
        cond = self.time_embed(t)
        x = torch.cat([self.action_in(x_t), proprio_token], dim=1) + self.pos_embed
        for index, block in enumerate(self.blocks):
            kv = None if image_kv is None else image_kv[index]
            x = block(x, cond, image_tokens, image_mask, kv)
        return self.final(x[:, : self.chunk_size], cond)

    def project_image_tokens(self, image_tokens: torch.Tensor) -> list[torch.Tensor]:
        """Every block's cross-attention keys and values of ``image_tokens`` (B, M, D), computed
        once for all the Euler steps of a sample (pass them as ``image_kv``)."""
        return [block.cross_attn.project_context(image_tokens) for block in self.blocks]


def flow_matching_loss(
    velocity_fn,
    actions: torch.Tensor,
    is_pad: torch.Tensor | None = None,
    dim_weights: torch.Tensor | None = None,
    generator: torch.Generator | None = None,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Conditional flow matching loss on a linear path.

    Args:
        velocity_fn: callable (x_t (B, K, A), t (B,)) -> (B, K, A) velocity.
        actions: (B, K, A) normalised targets.
        is_pad: (B, K) bool, True for padded chunk steps (left out of the loss); None = none.
        dim_weights: (A,) weight per dim (e.g. the gaze dims); None = all 1.
        generator: optional RNG for z0 and t.

    Returns:
        ``(loss, per_dim)``:

        - loss: scalar, mean over valid steps of the weighted per-dim squared error (mean over
          dims).
        - per_dim: (A,) unweighted squared error per dim over valid steps (for logging).
    """
    batch = actions.shape[0]
    z0 = torch.randn(actions.shape, generator=generator, device=actions.device, dtype=actions.dtype)
    t = torch.rand(batch, generator=generator, device=actions.device, dtype=actions.dtype)
    tt = t.view(batch, 1, 1)
    x_t = (1 - tt) * z0 + tt * actions
    error = (velocity_fn(x_t, t).float() - (actions - z0).float()).square()  # (B, K, A)
    valid = (
        torch.ones(error.shape[:2], device=error.device) if is_pad is None else (~is_pad).float()
    )
    denominator = valid.sum().clamp_min(1.0)
    per_dim = (error * valid.unsqueeze(-1)).sum(dim=(0, 1)) / denominator
    weights = torch.ones_like(per_dim) if dim_weights is None else dim_weights.to(per_dim)
    loss = (per_dim * weights).mean()
    return loss, per_dim.detach()


@torch.no_grad()
def euler_sample(
    velocity_fn,
    shape: tuple[int, ...],
    steps: int,
    device: torch.device,
    dtype: torch.dtype = torch.float32,
    generator: torch.Generator | None = None,
) -> torch.Tensor:
    """Integrate the flow from z0 ~ N(0, I) at t = 0 to t = 1 with ``steps`` Euler steps.

    Args:
        velocity_fn: callable (x_t (B, K, A), t (B,)) -> (B, K, A).
        shape: (B, K, A).
        steps: number of Euler steps.

    Returns:
        (B, K, A) samples.
    """
    x = torch.randn(shape, generator=generator, device=device, dtype=dtype)
    dt = 1.0 / steps
    for i in range(steps):
        t = torch.full((shape[0],), i * dt, device=device, dtype=dtype)
        x = x + dt * velocity_fn(x, t)
    return x

"""Q-Former: a few learned queries pool a variable set of image tokens into a fixed set.

Layer 0 is cross-attention only; every later layer is self-attention -> cross-attention -> MLP, all
pre-norm with residuals. A learned positional embedding per token slot is added to the image tokens
the queries attend to, and invalid tokens (outside the image) are masked out of every
cross-attention.
"""

from __future__ import annotations

import torch
from torch import nn

from fovit.layers import Attention, CrossAttention, Mlp


class QFormerLayer(nn.Module):
    """One Q-Former layer; ``self_attention=False`` gives the cross-attention-only first layer."""

    def __init__(
        self, dim: int, num_heads: int, mlp_ratio: float, dropout: float, self_attention: bool
    ) -> None:
        super().__init__()
        self.self_attention = self_attention
        if self_attention:
            self.norm_self = nn.LayerNorm(dim)
            self.attn = Attention(dim, num_heads, proj_drop=dropout)
        self.norm_query = nn.LayerNorm(dim)
        self.norm_context = nn.LayerNorm(dim)
        self.cross_attn = CrossAttention(dim, num_heads, proj_drop=dropout)
        if self_attention:
            self.norm_mlp = nn.LayerNorm(dim)
            self.mlp = Mlp(dim, int(dim * mlp_ratio), drop=dropout)

    def forward(
        self, queries: torch.Tensor, context: torch.Tensor, key_mask: torch.Tensor
    ) -> torch.Tensor:
        """Args: queries (B, Q, D), context (B, N, D), key_mask (B, N) bool True = attend."""
        if self.self_attention:
            queries = queries + self.attn(self.norm_self(queries))
        queries = queries + self.cross_attn(
            self.norm_query(queries), self.norm_context(context), key_mask=key_mask
        )
        if self.self_attention:
            queries = queries + self.mlp(self.norm_mlp(queries))
        return queries


class QFormer(nn.Module):
    """Pool (B, N, in_dim) tokens into (B, num_queries, dim) conditioning tokens.

    Args:
        in_dim: width of the incoming tokens (the ViT width); projected to ``dim`` by a Linear.
        dim: output width.
        num_tokens: N, token slots of the pattern (one positional embedding each).
        num_queries: learned queries (16 in the paper).
        num_layers: layers, the first cross-attention only (4 in the paper).
        num_heads: attention heads.
        mlp_ratio: MLP hidden size / dim.
        dropout: dropout in projections and MLPs.
    """

    def __init__(
        self,
        in_dim: int,
        dim: int,
        num_tokens: int,
        num_queries: int = 16,
        num_layers: int = 4,
        num_heads: int = 8,
        mlp_ratio: float = 4.0,
        dropout: float = 0.0,
    ) -> None:
        super().__init__()
        self.input_proj = nn.Linear(in_dim, dim)
        self.queries = nn.Parameter(torch.zeros(1, num_queries, dim))
        self.key_pos_embed = nn.Parameter(torch.zeros(1, num_tokens, dim))
        nn.init.trunc_normal_(self.queries, std=0.02)
        nn.init.trunc_normal_(self.key_pos_embed, std=0.02)
        self.layers = nn.ModuleList(
            QFormerLayer(dim, num_heads, mlp_ratio, dropout, self_attention=i > 0)
            for i in range(num_layers)
        )
        self.norm = nn.LayerNorm(dim)

    def no_weight_decay(self) -> set[str]:
        """Exempt from weight decay under the standard rule (:func:`fovit.training.param_groups`):
        the queries and the keys' positional embedding."""
        return {"queries", "key_pos_embed"}

    def forward(self, tokens: torch.Tensor, valid: torch.Tensor | None = None) -> torch.Tensor:
        """Args:
            tokens: (B, N, in_dim) image features.
            valid: (B, N) bool (or float > 0), True where a token may be attended; None = all.

        Returns:
            (B, num_queries, dim) pooled tokens.
        """
        batch, num_tokens, _ = tokens.shape
        if num_tokens != self.key_pos_embed.shape[1]:
            raise ValueError(
                f"QFormer: got {num_tokens} tokens, built for {self.key_pos_embed.shape[1]}"
            )
        if valid is None:
            key_mask = torch.ones(batch, num_tokens, dtype=torch.bool, device=tokens.device)
        else:
            key_mask = valid > 0 if valid.dtype != torch.bool else valid
            # A sample with no valid token would make softmax NaN: let it attend everything instead.
            key_mask = key_mask | ~key_mask.any(dim=-1, keepdim=True)
        context = self.input_proj(tokens) + self.key_pos_embed
        queries = self.queries.repeat(batch, 1, 1)  # not a view: a view of a parameter taken
        # under inference_mode still "requires grad", which trips autograd hooks (FlopCounterMode)
        for layer in self.layers:
            queries = layer(queries, context, key_mask)
        return self.norm(queries)

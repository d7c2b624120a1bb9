"""Transformer layers shared by the ViT, the MAE decoder and fovit_robot.

All attention goes through ``F.scaled_dot_product_attention``. A ``key_mask`` is a (B, M) bool
tensor, True where a key may be attended to; None means every key is attendable (SDPA then gets no
mask, which is faster). Callers must leave at least one attendable key per sample (the ViT's
register tokens always are), otherwise the softmax over an empty set gives NaN.
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import Tensor, nn

__all__ = [
    "Attention",
    "CrossAttention",
    "Mlp",
    "DropPath",
    "LayerScale",
    "Block",
    "attention_mask",
    "trunc_normal_",
]


@torch.no_grad()
def trunc_normal_(tensor: Tensor, std: float = 0.02, bound: float = 2.0) -> Tensor:
    """Fill ``tensor`` in place from N(0, std^2) truncated to ``[-bound * std, bound * std]``.

    Inverse-CDF sampling with no data-dependent steps, so it also runs on meta and fake tensors
    (``nn.init.trunc_normal_`` rejection-samples, which needs real data).
    """
    low = 0.5 * (1 + math.erf(-bound / math.sqrt(2)))
    high = 0.5 * (1 + math.erf(bound / math.sqrt(2)))
    tensor.uniform_(2 * low - 1, 2 * high - 1).erfinv_()
    return tensor.mul_(std * math.sqrt(2)).clamp_(-bound * std, bound * std)


def attention_mask(key_mask: Tensor | None, batch: int, num_keys: int) -> Tensor | None:
    """Turn a (B, M) bool key mask into SDPA's broadcastable (B, 1, 1, M) boolean ``attn_mask``.

    Raises:
        ValueError: if the mask's shape is not (batch, num_keys) or its dtype is not bool.
    """
    if key_mask is None:
        return None
    if key_mask.dtype != torch.bool:
        raise TypeError(
            f"key_mask must be a bool tensor (True = attend), got dtype {key_mask.dtype}"
        )
    if tuple(key_mask.shape) != (batch, num_keys):
        raise ValueError(
            f"key_mask must have shape (B, M) = ({batch}, {num_keys}), got {tuple(key_mask.shape)}"
        )
    return key_mask[:, None, None, :]


def _cpu_autocast_enabled() -> bool:
    try:
        return torch.is_autocast_enabled("cpu")
    except TypeError:  # torch < 2.4
        return torch.is_autocast_cpu_enabled()


def _attend(q: Tensor, k: Tensor, v: Tensor, key_mask: Tensor | None, dropout_p: float) -> Tensor:
    """SDPA of queries (B, heads, L, hd) over keys and values (B, heads, M, hd) with an optional
    (B, M) key mask; returns the heads side by side, (B, L, heads * hd).

    Under CPU autocast (bf16) attention itself runs in fp32: bf16 SDPA backward is slower than
    fp32 on CPUs, and at tens of tokens attention is a small share of the FLOPs (the projections
    around it stay in bf16).
    """
    batch, heads, length, head_dim = q.shape
    mask = attention_mask(key_mask, batch, k.shape[2])
    if q.device.type == "cpu" and _cpu_autocast_enabled():
        with torch.autocast("cpu", enabled=False):
            out = F.scaled_dot_product_attention(
                q.float(), k.float(), v.float(), attn_mask=mask, dropout_p=dropout_p
            )
    else:
        out = F.scaled_dot_product_attention(q, k, v, attn_mask=mask, dropout_p=dropout_p)
    return out.transpose(1, 2).reshape(batch, length, heads * head_dim)


def _check_heads(dim: int, num_heads: int) -> None:
    if num_heads <= 0 or dim % num_heads:
        raise ValueError(f"dim {dim} must be a positive multiple of num_heads {num_heads}")


class Attention(nn.Module):
    """Multi-head self-attention.

    Args:
        dim: token width D.
        num_heads: heads; must divide ``dim``.
        qkv_bias: bias on the query/key/value projection.
        attn_drop: dropout on attention weights (training only).
        proj_drop: dropout after the output projection.

    Forward:
        x: (B, M, D); key_mask: (B, M) bool or None.

    Returns:
        (B, M, D).
    """

    def __init__(
        self,
        dim: int,
        num_heads: int,
        qkv_bias: bool = True,
        attn_drop: float = 0.0,
        proj_drop: float = 0.0,
    ) -> None:
        super().__init__()
        _check_heads(dim, num_heads)
        self.num_heads = num_heads
        self.head_dim = dim // num_heads
        self.qkv = nn.Linear(dim, 3 * dim, bias=qkv_bias)
        self.attn_drop = attn_drop
        self.proj = nn.Linear(dim, dim)
        self.proj_drop = nn.Dropout(proj_drop)

    def forward(self, x: Tensor, key_mask: Tensor | None = None) -> Tensor:
        batch, tokens, _ = x.shape
        qkv = self.qkv(x).view(batch, tokens, 3, self.num_heads, self.head_dim)
        q, k, v = qkv.permute(2, 0, 3, 1, 4).unbind(0)  # each (B, heads, M, head_dim)
        out = _attend(q, k, v, key_mask, self.attn_drop if self.training else 0.0)
        return self.proj_drop(self.proj(out))


class CrossAttention(nn.Module):
    """Multi-head attention from queries ``x`` to a context.

    Args:
        dim: query width D (and output width).
        num_heads: heads; must divide ``dim``.
        kv_dim: context width (default ``dim``).
        qkv_bias: bias on the projections.
        attn_drop: dropout on attention weights (training only).
        proj_drop: dropout after the output projection.

    Forward:
        x: (B, Q, D); context: (B, M, kv_dim); key_mask: (B, M) bool or None; context_kv:
        :meth:`project_context` of ``context``, or None to project it here.

    Returns:
        (B, Q, D).
    """

    def __init__(
        self,
        dim: int,
        num_heads: int,
        kv_dim: int | None = None,
        qkv_bias: bool = True,
        attn_drop: float = 0.0,
        proj_drop: float = 0.0,
    ) -> None:
        super().__init__()
        _check_heads(dim, num_heads)
        kv_dim = dim if kv_dim is None else kv_dim
        self.num_heads = num_heads
        self.head_dim = dim // num_heads
        self.q = nn.Linear(dim, dim, bias=qkv_bias)
        self.kv = nn.Linear(kv_dim, 2 * dim, bias=qkv_bias)
        self.attn_drop = attn_drop
        self.proj = nn.Linear(dim, dim)
        self.proj_drop = nn.Dropout(proj_drop)

    def project_context(self, context: Tensor) -> Tensor:
        """Keys and values of a context, (2, B, heads, M, head_dim): pass them as ``context_kv``
        to attend to the same context again without projecting it again (e.g. over the Euler
        steps of a flow sampler)."""
        batch, keys, _ = context.shape
        kv = self.kv(context).view(batch, keys, 2, self.num_heads, self.head_dim)
        return kv.permute(2, 0, 3, 1, 4)

    def forward(
        self,
        x: Tensor,
        context: Tensor,
        key_mask: Tensor | None = None,
        context_kv: Tensor | None = None,
    ) -> Tensor:
        batch, queries, _ = x.shape
        q = self.q(x).view(batch, queries, self.num_heads, self.head_dim).transpose(1, 2)
        k, v = (self.project_context(context) if context_kv is None else context_kv).unbind(0)
        out = _attend(q, k, v, key_mask, self.attn_drop if self.training else 0.0)
        return self.proj_drop(self.proj(out))


class Mlp(nn.Module):
    """Two-layer perceptron ``Linear -> act -> drop -> Linear -> drop``.

    Args:
        dim: input width.
        hidden_dim: hidden width.
        act: activation module class.
        drop: dropout probability.
        out_dim: output width (default ``dim``).

    Forward:
        x: (..., dim) -> (..., out_dim).
    """

    def __init__(
        self,
        dim: int,
        hidden_dim: int,
        act: type[nn.Module] = nn.GELU,
        drop: float = 0.0,
        out_dim: int | None = None,
    ) -> None:
        super().__init__()
        self.fc1 = nn.Linear(dim, hidden_dim)
        self.act = act()
        self.fc2 = nn.Linear(hidden_dim, dim if out_dim is None else out_dim)
        self.drop = nn.Dropout(drop)

    def forward(self, x: Tensor) -> Tensor:
        return self.drop(self.fc2(self.drop(self.act(self.fc1(x)))))


class DropPath(nn.Module):
    """Stochastic depth: in training, zero a sample's residual branch with probability ``p``.

    Surviving samples are scaled by ``1 / (1 - p)``; in eval mode this is the identity.
    """

    def __init__(self, p: float = 0.0) -> None:
        super().__init__()
        if not 0.0 <= p < 1.0:
            raise ValueError(f"drop-path probability must be in [0, 1), got {p}")
        self.p = p

    def forward(self, x: Tensor) -> Tensor:
        if self.p == 0.0 or not self.training:
            return x
        keep = 1.0 - self.p
        shape = (x.shape[0],) + (1,) * (x.ndim - 1)
        return x * x.new_empty(shape).bernoulli_(keep).div_(keep)

    def extra_repr(self) -> str:
        return f"p={self.p}"


class LayerScale(nn.Module):
    """Learned per-channel scale of a residual branch (CaiT; DINOv2 uses it): ``x * gamma``.

    Args:
        dim: channels D.
        init_value: initial value of every entry of ``gamma`` (e.g. 1e-5).

    Forward:
        x: (..., D) -> (..., D).
    """

    def __init__(self, dim: int, init_value: float = 1e-5) -> None:
        super().__init__()
        self.init_value = float(init_value)
        self.gamma = nn.Parameter(torch.full((dim,), self.init_value))

    def reset_parameters(self) -> None:
        nn.init.constant_(self.gamma, self.init_value)

    def forward(self, x: Tensor) -> Tensor:
        return x * self.gamma

    def extra_repr(self) -> str:
        return f"init_value={self.init_value}"


class Block(nn.Module):
    """Pre-norm transformer block: ``x + drop_path(ls(attn(norm(x))))``, then the same with an MLP.

    Args:
        dim: token width D.
        num_heads: attention heads.
        mlp_ratio: MLP hidden width as a multiple of ``dim``.
        drop_path: stochastic-depth probability of both residual branches.
        qkv_bias: bias on the qkv projection.
        attn_drop: attention-weight dropout.
        proj_drop: dropout after projections and in the MLP.
        act: MLP activation class.
        norm_eps: LayerNorm epsilon.
        layer_scale: initial value of a :class:`LayerScale` on both residual branches; None (the
            default) scales nothing and adds no parameters.

    Forward:
        x: (B, M, D); key_mask: (B, M) bool or None. Returns (B, M, D).
    """

    def __init__(
        self,
        dim: int,
        num_heads: int,
        mlp_ratio: float = 4.0,
        drop_path: float = 0.0,
        qkv_bias: bool = True,
        attn_drop: float = 0.0,
        proj_drop: float = 0.0,
        act: type[nn.Module] = nn.GELU,
        norm_eps: float = 1e-6,
        layer_scale: float | None = None,
    ) -> None:
        super().__init__()
        self.norm1 = nn.LayerNorm(dim, eps=norm_eps)
        self.attn = Attention(dim, num_heads, qkv_bias, attn_drop, proj_drop)
        self.ls1 = nn.Identity() if layer_scale is None else LayerScale(dim, layer_scale)
        self.drop_path1 = DropPath(drop_path)
        self.norm2 = nn.LayerNorm(dim, eps=norm_eps)
        self.mlp = Mlp(dim, int(dim * mlp_ratio), act=act, drop=proj_drop)
        self.ls2 = nn.Identity() if layer_scale is None else LayerScale(dim, layer_scale)
        self.drop_path2 = DropPath(drop_path)

    def forward(self, x: Tensor, key_mask: Tensor | None = None) -> Tensor:
        x = x + self.drop_path1(self.ls1(self.attn(self.norm1(x), key_mask)))
        return x + self.drop_path2(self.ls2(self.mlp(self.norm2(x))))

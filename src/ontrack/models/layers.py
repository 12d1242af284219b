"""Masked attention building blocks shared by the models.

All blocks are pre-norm (LayerNorm before each sub-layer, residual around it) and take boolean
*validity* masks (``True`` = a real token), never additive masks. A query whose keys are all
padding gets a zero attention output (its residual stream passes through unchanged) and zero,
finite gradients; padded keys never influence any query. This is what makes the models invariant
to appended padding.
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import Tensor, nn


class MultiHeadAttention(nn.Module):
    """Multi-head scaled dot-product attention with a key validity mask.

    Args:
        d_model: width of queries, keys and values.
        num_heads: number of heads; must divide ``d_model``.
        dropout: dropout on the attention weights (training only). Any value > 0 makes PyTorch
            fall back from the fused attention kernel to the explicit ``(Q, K)`` weight matrix,
            several times slower and larger on CPU, so the models default it to 0 and use
            dropout on the residual branches instead.
    """

    def __init__(self, d_model: int, num_heads: int, dropout: float = 0.0) -> None:
        super().__init__()
        if d_model % num_heads != 0:
            raise ValueError(f"num_heads ({num_heads}) must divide d_model ({d_model})")
        self.num_heads = num_heads
        self.dropout = dropout
        self.q_proj = nn.Linear(d_model, d_model)
        self.k_proj = nn.Linear(d_model, d_model)
        self.v_proj = nn.Linear(d_model, d_model)
        self.out_proj = nn.Linear(d_model, d_model)

    def forward(self, query: Tensor, key: Tensor, key_valid: Tensor | None = None) -> Tensor:
        """Attend from ``query`` to ``key`` (keys double as values).

        Args:
            query: ``(..., Q, D)``.
            key: ``(..., K, D)`` with the same leading dims.
            key_valid: ``(..., K)`` bool, ``True`` for real keys; ``None`` = all real.

        Returns:
            ``(..., Q, D)``; exactly zero for queries with no valid key.
        """
        lead = query.shape[:-2]
        q_len, k_len, width = query.shape[-2], key.shape[-2], query.shape[-1]
        h = self.num_heads
        q = self.q_proj(query).reshape(-1, q_len, h, width // h).transpose(1, 2)
        k = self.k_proj(key).reshape(-1, k_len, h, width // h).transpose(1, 2)
        v = self.v_proj(key).reshape(-1, k_len, h, width // h).transpose(1, 2)
        mask: Tensor | None = None
        any_valid: Tensor | None = None
        if key_valid is not None:
            valid = key_valid.reshape(-1, k_len)
            any_valid = valid.any(dim=-1)
            # Rows without any valid key attend to everything (finite, gradient-safe) and are
            # zeroed below, so padding never produces NaN.
            valid = valid | ~any_valid[:, None]
            mask = valid[:, None, None, :]
        out = F.scaled_dot_product_attention(
            q, k, v, attn_mask=mask, dropout_p=self.dropout if self.training else 0.0
        )
        out = out.transpose(1, 2).reshape(-1, q_len, width)
        result: Tensor = self.out_proj(out)
        if any_valid is not None:
            result = result * any_valid[:, None, None].to(result.dtype)
        return result.reshape(*lead, q_len, width)


class FeedForward(nn.Module):
    """Pre-norm position-wise MLP ``Linear -> ReLU -> Dropout -> Linear`` with a residual.

    Args:
        d_model: token width.
        d_ff: hidden width.
        dropout: dropout rate.
    """

    def __init__(self, d_model: int, d_ff: int, dropout: float = 0.0) -> None:
        super().__init__()
        self.norm = nn.LayerNorm(d_model)
        self.net = nn.Sequential(
            nn.Linear(d_model, d_ff),
            nn.ReLU(),
            nn.Dropout(dropout),
            nn.Linear(d_ff, d_model),
            nn.Dropout(dropout),
        )

    def forward(self, x: Tensor) -> Tensor:
        """``(..., D) -> (..., D)``."""
        out: Tensor = x + self.net(self.norm(x))
        return out


class AttentionBlock(nn.Module):
    """Pre-norm residual attention sub-layer: ``x + Dropout(Attn(LN(x), LN(memory)))``.

    With ``memory=None`` it is self-attention. ``memory`` is normalised by its own LayerNorm.

    Args:
        d_model: token width.
        num_heads: attention heads.
        dropout: dropout rate of the residual branch.
        cross: whether the block attends to a separate memory (adds its LayerNorm).
        attention_dropout: dropout on the attention weights (see :class:`MultiHeadAttention`).
    """

    def __init__(
        self,
        d_model: int,
        num_heads: int,
        dropout: float = 0.0,
        cross: bool = False,
        attention_dropout: float = 0.0,
    ) -> None:
        super().__init__()
        self.norm = nn.LayerNorm(d_model)
        self.memory_norm = nn.LayerNorm(d_model) if cross else None
        self.attention = MultiHeadAttention(d_model, num_heads, attention_dropout)
        self.drop = nn.Dropout(dropout)

    def forward(
        self, x: Tensor, valid: Tensor | None = None, memory: Tensor | None = None
    ) -> Tensor:
        """Update ``x``.

        Args:
            x: ``(..., Q, D)`` queries (the residual stream).
            valid: ``(..., K)`` validity of the keys (of ``x`` itself for self-attention).
            memory: ``(..., K, D)`` keys/values for cross-attention; ``None`` = self-attention.

        Returns:
            ``(..., Q, D)``.
        """
        q = self.norm(x)
        if memory is None:
            kv = q
        else:
            if self.memory_norm is None:
                raise ValueError("memory given to a self-attention block")
            kv = self.memory_norm(memory)
        out: Tensor = x + self.drop(self.attention(q, kv, valid))
        return out


class TransformerLayer(nn.Module):
    """Self-attention, optional cross-attentions, then a feed-forward sub-layer (all pre-norm).

    Args:
        d_model: token width.
        num_heads: attention heads.
        d_ff: feed-forward hidden width.
        dropout: dropout rate.
        num_memories: number of cross-attention sub-layers (each to its own memory).
        self_attention: whether to include the self-attention sub-layer.
        attention_dropout: dropout on the attention weights (see :class:`MultiHeadAttention`).
    """

    def __init__(
        self,
        d_model: int,
        num_heads: int,
        d_ff: int,
        dropout: float = 0.0,
        num_memories: int = 0,
        self_attention: bool = True,
        attention_dropout: float = 0.0,
    ) -> None:
        super().__init__()
        ad = attention_dropout
        self.self_block = (
            AttentionBlock(d_model, num_heads, dropout, attention_dropout=ad)
            if self_attention
            else None
        )
        self.cross_blocks = nn.ModuleList(
            AttentionBlock(d_model, num_heads, dropout, cross=True, attention_dropout=ad)
            for _ in range(num_memories)
        )
        self.ff = FeedForward(d_model, d_ff, dropout)

    def forward(
        self,
        x: Tensor,
        valid: Tensor | None = None,
        memories: tuple[tuple[Tensor, Tensor | None], ...] = (),
    ) -> Tensor:
        """Update ``x``.

        Args:
            x: ``(..., Q, D)`` tokens.
            valid: ``(..., Q)`` validity of ``x`` as keys of the self-attention.
            memories: ``(memory (..., K_i, D), memory_valid (..., K_i) or None)`` per
                cross-attention sub-layer, in order.

        Returns:
            ``(..., Q, D)``.
        """
        if len(memories) != len(self.cross_blocks):
            raise ValueError(f"expected {len(self.cross_blocks)} memories, got {len(memories)}")
        if self.self_block is not None:
            x = self.self_block(x, valid)
        for block, (memory, memory_valid) in zip(self.cross_blocks, memories, strict=True):
            x = block(x, memory_valid, memory)
        out: Tensor = self.ff(x)
        return out


class PolylineEncoder(nn.Module):
    """PointNet-style polyline encoder: per-point MLP, masked max-pool, output MLP.

    Args:
        in_features: per-point feature width.
        d_model: output width.
        hidden: hidden width of the point MLP (default ``d_model``).
    """

    def __init__(self, in_features: int, d_model: int, hidden: int | None = None) -> None:
        super().__init__()
        hidden = hidden or d_model
        self.point_mlp = nn.Sequential(
            nn.Linear(in_features, hidden),
            nn.LayerNorm(hidden),
            nn.ReLU(),
            nn.Linear(hidden, hidden),
        )
        self.out_mlp = nn.Sequential(nn.ReLU(), nn.Linear(hidden, d_model))

    def forward(self, points: Tensor, valid: Tensor) -> tuple[Tensor, Tensor]:
        """Encode each polyline to one token.

        Args:
            points: ``(..., S, F)`` point features.
            valid: ``(..., S)`` bool point validity.

        Returns:
            ``(tokens (..., D), token_valid (...))``: a polyline is valid when it has at least
            one valid point; invalid polylines get zero tokens.
        """
        h = self.point_mlp(points)
        neg = torch.finfo(h.dtype).min
        h = h.masked_fill(~valid[..., None], neg).amax(dim=-2)
        token_valid = valid.any(dim=-1)
        h = torch.where(token_valid[..., None], h, torch.zeros_like(h))
        tokens: Tensor = self.out_mlp(h)
        tokens = tokens * token_valid[..., None].to(tokens.dtype)
        return tokens, token_valid


def sinusoidal_encoding(
    length: int, d_model: int, *, dtype: torch.dtype, device: torch.device
) -> Tensor:
    """The fixed sine/cosine positional encoding of Vaswani et al.

    Args:
        length: number of positions ``P``.
        d_model: width ``D`` (even).
        dtype: floating dtype of the result.
        device: device of the result.

    Returns:
        ``(P, D)``.
    """
    position = torch.arange(length, device=device, dtype=torch.float64)[:, None]
    freq = torch.exp(
        torch.arange(0, d_model, 2, device=device, dtype=torch.float64)
        * (-math.log(10000.0) / d_model)
    )
    enc = torch.zeros(length, d_model, device=device, dtype=torch.float64)
    enc[:, 0::2] = torch.sin(position * freq)
    enc[:, 1::2] = torch.cos(position * freq)[:, : d_model // 2]
    return enc.to(dtype)

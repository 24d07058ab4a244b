"""A small causal GPT (pre-LayerNorm, nanoGPT-style) shared by DT, MO-DT and MO-TRDT.

Modules are defined bottom-up: attention -> MLP -> block -> transformer, all sized by one
:class:`TransformerConfig`. Two extras serve the rest of the package:

- a key/value cache, so that ``predict`` can append the one or two tokens of the action it just took
  (to read the next-return prediction) without recomputing the whole context;
- optional capture of the attention weights, for the attention maps of the paper's Fig. 1-3.

Attention runs through ``scaled_dot_product_attention``; training on a CPU takes the written-out
kernels of :mod:`sb3_modt.common.kernels` instead (same math, fewer passes), chosen in one place,
:meth:`CausalSelfAttention.forward`.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch as th
import torch.nn.functional as F
from torch import nn

from sb3_modt.common import kernels
from sb3_modt.common.kernels import dropout, dropout_add, gather_positions

ACTIVATIONS: dict[str, type[nn.Module]] = {"relu": nn.ReLU, "gelu": nn.GELU, "silu": nn.SiLU, "tanh": nn.Tanh}

# One (keys, values) pair per block, each (B, nh, T, hs).
KVCache = list[tuple[th.Tensor, th.Tensor]]


@dataclass
class TransformerConfig:
    """Size of the transformer (paper appendix: 256 / 4 layers / 4 heads, dropout 0.1, ReLU)."""

    embed_dim: int = 256
    n_layer: int = 4
    n_head: int = 4
    dropout: float = 0.1
    activation: str = "relu"

    def __post_init__(self) -> None:
        if self.embed_dim % self.n_head != 0:
            raise ValueError(f"embed_dim ({self.embed_dim}) must be divisible by n_head ({self.n_head})")
        if self.activation not in ACTIVATIONS:
            raise ValueError(f"activation: {self.activation!r} is not one of {sorted(ACTIVATIONS)}")


def gpt2_init(module: nn.Module) -> None:
    """GPT-2's initialisation of one module: linear and embedding weights N(0, 0.02), biases 0."""
    if isinstance(module, (nn.Linear, nn.Embedding)):
        nn.init.normal_(module.weight, mean=0.0, std=0.02)
    if isinstance(module, nn.Linear) and module.bias is not None:
        nn.init.zeros_(module.bias)


class CausalSelfAttention(nn.Module):
    def __init__(self, config: TransformerConfig) -> None:
        super().__init__()
        self.n_head = config.n_head
        self.qkv = nn.Linear(config.embed_dim, 3 * config.embed_dim)
        self.proj = nn.Linear(config.embed_dim, config.embed_dim)
        self.dropout = config.dropout
        # When a list, forward() appends this block's head-wise attention weights (B, nh, T, T) to it.
        self.capture: list[th.Tensor] | None = None

    def forward(
        self,
        x: th.Tensor,
        past: tuple[th.Tensor, th.Tensor] | None = None,
        attn_mask: th.Tensor | None = None,
        query: th.Tensor | None = None,
    ) -> tuple[th.Tensor, tuple[th.Tensor, th.Tensor]]:
        """Attention output before the residual dropout (the block applies it fused with the residual add).

        With ``query`` (positions as :func:`~sb3_modt.common.kernels.gather_positions` takes them) only
        those tokens attend, each to the keys up to it: (B, Q, C) out, while keys and values of every
        token still go to the cache.
        """
        if query is not None:
            return self._attend_at(x, query)
        batch, length, channels = x.shape
        p = self.dropout if self.training else 0.0
        written_out = kernels.writes_out_attention(x, self.training) and past is None and attn_mask is None
        written_out = written_out and self.capture is None
        qkv = self.qkv(x).view(batch, length, 3, self.n_head, -1).permute(2, 0, 3, 1, 4)  # (3, B, nh, T, hs)
        if written_out:
            qkv = qkv.contiguous()  # one copy makes q, k and v head-major for the batched matmuls
        q, k, v = qkv.unbind(0)  # (B, nh, T, hs)
        if past is not None:
            k = th.cat([past[0], k], dim=2)  # (B, nh, T_past + T, hs)
            v = th.cat([past[1], v], dim=2)
        if self.capture is not None:
            y, weights = kernels.explicit_attention(q, k, v, attn_mask)
            self.capture.append(weights.detach().float().cpu())
        elif written_out:
            y = kernels.attention_with_dropout(q, k, v, p, kernels.causal_bias(length, x.device, q.dtype))
        else:
            # Without a cache or a mask the sequence is square: the plain causal kernel is the fastest path.
            causal = past is None and attn_mask is None
            y = F.scaled_dot_product_attention(q, k, v, attn_mask=attn_mask, dropout_p=p, is_causal=causal)
        y = y.transpose(1, 2).reshape(batch, length, channels)  # (B, T, C)
        return self.proj(y), (k, v)

    def _attend_at(self, x: th.Tensor, positions: th.Tensor) -> tuple[th.Tensor, tuple[th.Tensor, th.Tensor]]:
        """Queries at ``positions`` only, keys and values of all tokens (the last block, when only some
        hidden states are read: one token per row in ``act``, the loss's token types in training)."""
        batch, length, channels = x.shape
        kv = kernels.linear_slice(self.qkv, x, channels, 3 * channels).view(batch, length, 2, self.n_head, -1)
        at = gather_positions(x, positions)  # (B, Q, C)
        n_query = at.shape[1]
        q = kernels.linear_slice(self.qkv, at, 0, channels).view(batch, n_query, self.n_head, -1).transpose(1, 2)
        visible = th.arange(length, device=x.device) <= positions[..., None]  # (Q, T) or (B, Q, T)
        p = self.dropout if self.training else 0.0
        if kernels.writes_out_attention(x, self.training) and positions.dim() == 1:
            k, v = kv.permute(2, 0, 3, 1, 4).contiguous().unbind(0)  # head-major for the batched matmuls
            y = kernels.attention_with_dropout(q.contiguous(), k, v, p, kernels.visible_bias(visible, q.dtype))
        else:
            k, v = kv.permute(2, 0, 3, 1, 4).unbind(0)  # (B, nh, T, hs)
            mask = visible if visible.dim() == 2 else visible[:, None]
            y = F.scaled_dot_product_attention(q, k, v, attn_mask=mask, dropout_p=p)  # (B, nh, Q, hs)
        return self.proj(y.transpose(1, 2).reshape(batch, n_query, channels)), (k, v)


class MLP(nn.Module):
    """Position-wise feed-forward net; its output dropout is applied by the block, fused with the residual add."""

    def __init__(self, config: TransformerConfig) -> None:
        super().__init__()
        self.net = nn.Sequential(
            nn.Linear(config.embed_dim, 4 * config.embed_dim),
            ACTIVATIONS[config.activation](),
            nn.Linear(4 * config.embed_dim, config.embed_dim),
        )

    def forward(self, x: th.Tensor) -> th.Tensor:
        first, activation, second = self.net
        return second(kernels.activate(activation, first(x)))  # (B, T, C) via (B, T, 4C)


class Block(nn.Module):
    def __init__(self, config: TransformerConfig) -> None:
        super().__init__()
        self.ln_1 = nn.LayerNorm(config.embed_dim)
        self.attn = CausalSelfAttention(config)
        self.ln_2 = nn.LayerNorm(config.embed_dim)
        self.mlp = MLP(config)
        self.dropout = config.dropout

    def forward(
        self,
        x: th.Tensor,
        past: tuple[th.Tensor, th.Tensor] | None = None,
        attn_mask: th.Tensor | None = None,
        query: th.Tensor | None = None,
    ) -> tuple[th.Tensor, tuple[th.Tensor, th.Tensor]]:
        attended, kv = self.attn(self.ln_1(x), past, attn_mask, query)  # (B, T, C), or (B, Q, C) with query
        if query is not None:
            x = gather_positions(x, query)  # the residual stream at the queried tokens
        x = dropout_add(x, attended, self.dropout, self.training)  # x + dropout(attn(ln_1(x)))
        return dropout_add(x, self.mlp(self.ln_2(x)), self.dropout, self.training), kv  # x + dropout(mlp(ln_2(x)))


class CausalTransformer(nn.Module):
    """A stack of causal blocks over already-embedded tokens; no positional embedding of its own."""

    def __init__(self, config: TransformerConfig) -> None:
        super().__init__()
        self.config = config
        self.blocks = nn.ModuleList([Block(config) for _ in range(config.n_layer)])
        self.ln_f = nn.LayerNorm(config.embed_dim)
        self.apply(gpt2_init)
        # GPT-2's scaled init of the residual projections keeps the residual stream's variance in check.
        for name, parameter in self.named_parameters():
            if name.endswith("proj.weight") or name.endswith("net.2.weight"):
                nn.init.normal_(parameter, mean=0.0, std=0.02 / (2 * config.n_layer) ** 0.5)

    def forward(
        self,
        tokens: th.Tensor,
        past: KVCache | None = None,
        attn_mask: th.Tensor | None = None,
        query: th.Tensor | None = None,
    ) -> tuple[th.Tensor, KVCache]:
        """``tokens`` (B, T, C) -> hidden states (B, T, C) and the per-block key/value cache.

        With ``past`` the tokens continue a cached sequence; ``attn_mask`` (B, 1, T, T_past + T), True
        where attention is allowed, must then say which cached keys each new token may see.

        With ``query`` (no ``past``) only the hidden states at those positions are returned: (B, Q)
        positions per row, or (Q,) the same for every row, give (B, Q, C). The last block then runs its
        attention queries, MLP and final norm on those tokens alone (no later token can change them), and
        still caches every token's keys and values: ``act`` reads one token per row, and training the
        token types its loss reads (DT's action head reads only the ``s_t`` tokens).
        """
        x = dropout(tokens, self.config.dropout, self.training)
        cache: KVCache = []
        last = len(self.blocks) - 1
        for index, block in enumerate(self.blocks):
            x, kv = block(x, None if past is None else past[index], attn_mask, query if index == last else None)
            cache.append(kv)
        return self.ln_f(x), cache

    def capture_attention(self, enabled: bool) -> list[list[th.Tensor]]:
        """Start (or stop) recording attention weights; returns one list per block that fills on forward."""
        records: list[list[th.Tensor]] = []
        for attention in self.modules():  # block by block
            if isinstance(attention, CausalSelfAttention):
                record: list[th.Tensor] = []
                attention.capture = record if enabled else None
                records.append(record)
        return records

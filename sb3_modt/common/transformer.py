"""A small causal GPT (pre-LayerNorm, nanoGPT-style) shared by DT, MO-DT and MO-TRDT.

Attention runs through ``scaled_dot_product_attention`` (fused kernels on CPU and CUDA). Two extras
serve the rest of the package:

- a key/value cache, so that ``predict`` can append the one or two tokens of the action it just took
  (to read the next-return prediction) without recomputing the whole context;
- optional capture of the attention weights, for the attention maps of the paper's Fig. 1-3.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch as th
import torch.nn.functional as F
from torch import nn

ACTIVATIONS: dict[str, type[nn.Module]] = {"relu": nn.ReLU, "gelu": nn.GELU, "silu": nn.SiLU, "tanh": nn.Tanh}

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


class CausalSelfAttention(nn.Module):
    def __init__(self, config: TransformerConfig) -> None:
        super().__init__()
        self.n_head = config.n_head
        self.qkv = nn.Linear(config.embed_dim, 3 * config.embed_dim)
        self.proj = nn.Linear(config.embed_dim, config.embed_dim)
        self.dropout = config.dropout
        self.resid_dropout = nn.Dropout(config.dropout)
        # When a list, forward() appends this block's head-wise attention weights (B, nh, T, T) to it.
        self.capture: list[th.Tensor] | None = None

    def forward(
        self, x: th.Tensor, past: tuple[th.Tensor, th.Tensor] | None = None, attn_mask: th.Tensor | None = None
    ) -> tuple[th.Tensor, tuple[th.Tensor, th.Tensor]]:
        batch, length, channels = x.shape
        q, k, v = self.qkv(x).split(channels, dim=2)
        q = q.view(batch, length, self.n_head, -1).transpose(1, 2)  # (B, nh, T, hs)
        k = k.view(batch, length, self.n_head, -1).transpose(1, 2)  # (B, nh, T, hs)
        v = v.view(batch, length, self.n_head, -1).transpose(1, 2)  # (B, nh, T, hs)
        if past is not None:
            k = th.cat([past[0], k], dim=2)  # (B, nh, T_past + T, hs)
            v = th.cat([past[1], v], dim=2)
        dropout = self.dropout if self.training else 0.0
        if self.capture is not None:
            y = self._attend_explicitly(q, k, v, attn_mask)
        elif attn_mask is None:
            # Without a cache the sequence is square: the plain causal kernel is the fastest path.
            y = F.scaled_dot_product_attention(q, k, v, dropout_p=dropout, is_causal=past is None)
        else:
            y = F.scaled_dot_product_attention(q, k, v, attn_mask=attn_mask, dropout_p=dropout)
        y = y.transpose(1, 2).reshape(batch, length, channels)  # (B, T, C)
        return self.resid_dropout(self.proj(y)), (k, v)

    def _attend_explicitly(
        self, q: th.Tensor, k: th.Tensor, v: th.Tensor, attn_mask: th.Tensor | None
    ) -> th.Tensor:
        scores = (q @ k.transpose(-2, -1)) * q.shape[-1] ** -0.5  # (B, nh, T, T_k)
        if attn_mask is None:
            attn_mask = th.ones(q.shape[-2], k.shape[-2], dtype=th.bool, device=q.device).tril(k.shape[-2] - q.shape[-2])
        scores = scores.masked_fill(~attn_mask, float("-inf"))
        weights = scores.softmax(dim=-1)
        assert self.capture is not None
        self.capture.append(weights.detach().float().cpu())
        return weights @ v


class MLP(nn.Module):
    def __init__(self, config: TransformerConfig) -> None:
        super().__init__()
        self.net = nn.Sequential(
            nn.Linear(config.embed_dim, 4 * config.embed_dim),
            ACTIVATIONS[config.activation](),
            nn.Linear(4 * config.embed_dim, config.embed_dim),
            nn.Dropout(config.dropout),
        )

    def forward(self, x: th.Tensor) -> th.Tensor:
        return self.net(x)


class Block(nn.Module):
    def __init__(self, config: TransformerConfig) -> None:
        super().__init__()
        self.ln_1 = nn.LayerNorm(config.embed_dim)
        self.attn = CausalSelfAttention(config)
        self.ln_2 = nn.LayerNorm(config.embed_dim)
        self.mlp = MLP(config)

    def forward(
        self, x: th.Tensor, past: tuple[th.Tensor, th.Tensor] | None = None, attn_mask: th.Tensor | None = None
    ) -> tuple[th.Tensor, tuple[th.Tensor, th.Tensor]]:
        attended, kv = self.attn(self.ln_1(x), past, attn_mask)
        x = x + attended
        return x + self.mlp(self.ln_2(x)), kv


class CausalTransformer(nn.Module):
    """A stack of causal blocks over already-embedded tokens; no positional embedding of its own."""

    def __init__(self, config: TransformerConfig) -> None:
        super().__init__()
        self.config = config
        self.drop = nn.Dropout(config.dropout)
        self.blocks = nn.ModuleList([Block(config) for _ in range(config.n_layer)])
        self.ln_f = nn.LayerNorm(config.embed_dim)
        self.apply(self._init_weights)
        # GPT-2's scaled init of the residual projections keeps the residual stream's variance in check.
        for name, parameter in self.named_parameters():
            if name.endswith("proj.weight") or name.endswith("net.2.weight"):
                nn.init.normal_(parameter, mean=0.0, std=0.02 / (2 * config.n_layer) ** 0.5)

    @staticmethod
    def _init_weights(module: nn.Module) -> None:
        if isinstance(module, nn.Linear):
            nn.init.normal_(module.weight, mean=0.0, std=0.02)
            if module.bias is not None:
                nn.init.zeros_(module.bias)

    def forward(
        self, tokens: th.Tensor, past: KVCache | None = None, attn_mask: th.Tensor | None = None
    ) -> tuple[th.Tensor, KVCache]:
        """``tokens`` (B, T, C) -> hidden states (B, T, C) and the per-block key/value cache.

        With ``past`` the tokens continue a cached sequence; ``attn_mask`` (B, 1, T, T_past + T), True
        where attention is allowed, must then say which cached keys each new token may see.
        """
        x = self.drop(tokens)
        cache: KVCache = []
        for index, block in enumerate(self.blocks):
            x, kv = block(x, None if past is None else past[index], attn_mask)
            cache.append(kv)
        return self.ln_f(x), cache

    def capture_attention(self, enabled: bool) -> list[list[th.Tensor]]:
        """Start (or stop) recording attention weights; returns one list per block that fills on forward."""
        records: list[list[th.Tensor]] = []
        for block in self.blocks:
            block.attn.capture = [] if enabled else None
            records.append(block.attn.capture if enabled else [])
        return records

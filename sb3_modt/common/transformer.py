"""A small causal GPT (pre-LayerNorm, nanoGPT-style) shared by DT, MO-DT and MO-TRDT.

Attention runs through ``scaled_dot_product_attention`` (fused kernels on CPU and CUDA). Two extras
serve the rest of the package:

- a key/value cache, so that ``predict`` can append the one or two tokens of the action it just took
  (to read the next-return prediction) without recomputing the whole context;
- optional capture of the attention weights, for the attention maps of the paper's Fig. 1-3.

Training on a CPU spends much of an update outside the matrix products: ``F.dropout`` draws one
Bernoulli variate per element from a serial generator, and attention with dropout leaves the fused
SDPA kernel for PyTorch's composite path (extra mask, scaling and NaN-guard passes). So, on CPU, dropout
masks come from 16-bit lanes of 64-bit random words (4x fewer draws), written straight in the
activations' dtype; the rescale is folded into the residual add (one ``addcmul``); and training
attention is written out as two ``baddbmm`` (scale and causal bias in the first, the dropout rescale
in the second), which on CPU also beats SDPA's causal kernel for bf16 without dropout. Same
distributions, same math; CUDA and inference keep PyTorch's own kernels.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch as th
import torch.nn.functional as F
from torch import nn

ACTIVATIONS: dict[str, type[nn.Module]] = {"relu": nn.ReLU, "gelu": nn.GELU, "silu": nn.SiLU, "tanh": nn.Tanh}

KVCache = list[tuple[th.Tensor, th.Tensor]]


def keep_mask(like: th.Tensor, p: float) -> th.Tensor:
    """A Bernoulli(1 - p) mask of 1s and 0s, shaped like ``like`` and in its dtype, from the torch generator.

    Each 64-bit random word gives four 16-bit lanes, so the drop probability is ``p`` rounded to a
    multiple of 2^-16 (0.1 -> 0.100006); ``bernoulli_`` on CPU draws one word per element, serially.
    The comparison writes the mask straight in ``like``'s dtype: a bool mask converted afterwards costs
    a slow extra pass.
    """
    n = like.numel()
    words = th.empty((n + 3) // 4, dtype=th.int64, device=like.device).random_(-(2**63), None)
    lanes = words.view(th.int16)[:n].view(like.shape)
    return th.ge(lanes, round(p * 65536) - 32768, out=th.empty_like(like, memory_format=th.contiguous_format))


def dropout_add(residual: th.Tensor, x: th.Tensor, p: float, training: bool) -> th.Tensor:
    """``residual + dropout(x)``; on CPU one ``addcmul`` applies the mask, the ``1 / (1 - p)`` rescale and the add."""
    if not training or p == 0.0:
        return residual + x
    if x.device.type != "cpu":
        return residual + F.dropout(x, p, training=True)
    return th.addcmul(residual, x, keep_mask(x, p), value=1.0 / (1.0 - p))


def dropout(x: th.Tensor, p: float, training: bool) -> th.Tensor:
    """``F.dropout`` with :func:`keep_mask` on CPU."""
    if not training or p == 0.0:
        return x
    if x.device.type != "cpu":
        return F.dropout(x, p, training=True)
    return x * keep_mask(x, p).mul_(1.0 / (1.0 - p))


def gather_positions(x: th.Tensor, positions: th.Tensor) -> th.Tensor:
    """``x`` (B, T, C) at ``positions``: (B, Q) per row, or (Q,) the same for every row -> (B, Q, C)."""
    if positions.dim() == 1:
        return x[:, positions]
    return x[th.arange(len(x), device=x.device)[:, None], positions]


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
        # When a list, forward() appends this block's head-wise attention weights (B, nh, T, T) to it.
        self.capture: list[th.Tensor] | None = None
        self._causal_bias: th.Tensor | None = None

    def forward(
        self,
        x: th.Tensor,
        past: tuple[th.Tensor, th.Tensor] | None = None,
        attn_mask: th.Tensor | None = None,
        query: th.Tensor | None = None,
    ) -> tuple[th.Tensor, tuple[th.Tensor, th.Tensor]]:
        """Attention output before the residual dropout (the block applies it fused with the residual add).

        With ``query`` (positions as :func:`gather_positions` takes them) only those tokens attend, each
        to the keys up to it: (B, Q, C) out, while keys and values of every token still go to the cache.
        """
        batch, length, channels = x.shape
        if query is not None:
            return self._attend_at(x, query)
        dropout = self.dropout if self.training else 0.0
        # Training on CPU: the explicit path also beats SDPA's causal kernel for bf16 without dropout.
        fused = self.training and past is None and attn_mask is None and x.device.type == "cpu" and self.capture is None
        qkv = self.qkv(x).view(batch, length, 3, self.n_head, -1).permute(2, 0, 3, 1, 4)  # (3, B, nh, T, hs)
        if fused:
            qkv = qkv.contiguous()  # one copy makes q, k and v head-major for the batched matmuls
        q, k, v = qkv.unbind(0)
        if past is not None:
            k = th.cat([past[0], k], dim=2)  # (B, nh, T_past + T, hs)
            v = th.cat([past[1], v], dim=2)
        if self.capture is not None:
            y = self._attend_explicitly(q, k, v, attn_mask)
        elif fused:
            y = self._attend_with_dropout(q, k, v, dropout)
        elif attn_mask is None:
            # Without a cache the sequence is square: the plain causal kernel is the fastest path.
            y = F.scaled_dot_product_attention(q, k, v, dropout_p=dropout, is_causal=past is None)
        else:
            y = F.scaled_dot_product_attention(q, k, v, attn_mask=attn_mask, dropout_p=dropout)
        y = y.transpose(1, 2).reshape(batch, length, channels)  # (B, T, C)
        return self.proj(y), (k, v)

    def _attend_at(self, x: th.Tensor, positions: th.Tensor) -> tuple[th.Tensor, tuple[th.Tensor, th.Tensor]]:
        """Queries at ``positions`` only, keys and values of all tokens (the last block, when only some
        hidden states are read: one token per row in ``act``, the loss's token types in training)."""
        batch, length, channels = x.shape
        kv = self._project(x, channels, 3 * channels).view(batch, length, 2, self.n_head, -1)
        at = gather_positions(x, positions)  # (B, Q, C)
        n_query = at.shape[1]
        q = self._project(at, 0, channels).view(batch, n_query, self.n_head, -1).transpose(1, 2)  # (B, nh, Q, hs)
        visible = th.arange(length, device=x.device) <= positions[..., None]  # (Q, T) or (B, Q, T)
        dropout = self.dropout if self.training else 0.0
        if self.training and positions.dim() == 1 and x.device.type == "cpu":
            k, v = kv.permute(2, 0, 3, 1, 4).contiguous().unbind(0)  # head-major for the batched matmuls
            bias = th.zeros(visible.shape, device=x.device, dtype=q.dtype).masked_fill_(~visible, float("-inf"))
            y = self._attend_with_dropout(q.contiguous(), k, v, dropout, bias)
        else:
            k, v = kv.permute(2, 0, 3, 1, 4).unbind(0)  # (B, nh, T, hs)
            mask = visible if visible.dim() == 2 else visible[:, None]
            y = F.scaled_dot_product_attention(q, k, v, attn_mask=mask, dropout_p=dropout)  # (B, nh, Q, hs)
        return self.proj(y.transpose(1, 2).reshape(batch, n_query, channels)), (k, v)

    def _project(self, x: th.Tensor, start: int, stop: int) -> th.Tensor:
        """Output features ``start:stop`` of the fused q/k/v projection (an inference copy's layer has its own)."""
        project = getattr(self.qkv, "project", None)
        if project is not None:
            return project(x, start, stop)
        return F.linear(x, self.qkv.weight[start:stop], self.qkv.bias[start:stop])

    def _attend_with_dropout(
        self, q: th.Tensor, k: th.Tensor, v: th.Tensor, p: float, bias: th.Tensor | None = None
    ) -> th.Tensor:
        """Attention with dropout ``p`` (0 allowed) on the weights, as SDPA's composite path computes it.

        ``bias`` (T_q, T_k) is added to the scores; by default the causal mask of a square sequence.
        """
        batch, heads, n_query, size = q.shape
        n_key = k.shape[2]
        q3 = q.reshape(batch * heads, n_query, size)
        k3, v3 = (t.reshape(batch * heads, n_key, size) for t in (k, v))  # (B * nh, T, hs)
        if bias is None:
            bias = self.causal_bias(n_key, q.device, q.dtype)
        scores = th.baddbmm(bias, q3, k3.transpose(1, 2), alpha=size**-0.5)
        weights = scores.softmax(dim=-1)  # (B * nh, T_q, T_k)
        dropped = weights * keep_mask(weights, p) if p > 0.0 else weights
        y = th.baddbmm(v3.new_zeros(()), dropped, v3, beta=0.0, alpha=1.0 / (1.0 - p))  # (B * nh, T_q, hs)
        return y.view(batch, heads, n_query, size)

    def causal_bias(self, length: int, device: th.device, dtype: th.dtype) -> th.Tensor:
        """(T, T) additive mask: 0 on and below the diagonal, -inf above (cached per length, device, dtype)."""
        bias = self._causal_bias
        if bias is None or bias.shape[0] != length or bias.device != device or bias.dtype != dtype:
            bias = th.full((length, length), float("-inf"), device=device, dtype=dtype).triu(1)
            self._causal_bias = bias
        return bias

    def _attend_explicitly(self, q: th.Tensor, k: th.Tensor, v: th.Tensor, attn_mask: th.Tensor | None) -> th.Tensor:
        scores = (q @ k.transpose(-2, -1)) * q.shape[-1] ** -0.5  # (B, nh, T, T_k)
        if attn_mask is None:
            attn_mask = th.ones(q.shape[-2], k.shape[-2], dtype=th.bool, device=q.device).tril(
                k.shape[-2] - q.shape[-2]
            )
        scores = scores.masked_fill(~attn_mask, float("-inf"))
        weights = scores.softmax(dim=-1)
        assert self.capture is not None
        self.capture.append(weights.detach().float().cpu())
        return weights @ v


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
        hidden = first(x)
        if isinstance(activation, nn.ReLU) and not th.is_grad_enabled():
            return second(hidden.relu_())  # inference: no fresh (B, T, 4C) buffer (in training, out of place is faster)
        return second(activation(hidden))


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
        attended, kv = self.attn(self.ln_1(x), past, attn_mask, query)
        if query is not None:
            x = gather_positions(x, query)  # (B, Q, C): the residual stream there
        x = dropout_add(x, attended, self.dropout, self.training)
        return dropout_add(x, self.mlp(self.ln_2(x)), self.dropout, self.training), kv


class CausalTransformer(nn.Module):
    """A stack of causal blocks over already-embedded tokens; no positional embedding of its own."""

    def __init__(self, config: TransformerConfig) -> None:
        super().__init__()
        self.config = config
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
        for block in self.blocks:
            block.attn.capture = [] if enabled else None
            records.append(block.attn.capture if enabled else [])
        return records

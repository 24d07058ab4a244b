"""A small causal GPT (pre-LayerNorm, nanoGPT-style) shared by DT, MO-DT and MO-TRDT.

Config -> attention -> MLP -> block -> transformer. A key/value cache lets ``predict`` append the
tokens of the action it just took (to read the next return) without recomputing the context, and a
``query`` of positions runs the last block on the tokens that are read. Every speed trick sits behind one
call of :mod:`sb3_modt.common.kernels`; attention maps are recorded by hooks (:mod:`sb3_modt.attention`).
"""

from __future__ import annotations

from dataclasses import dataclass

from torch import Tensor, nn

from sb3_modt.common import kernels
from sb3_modt.common.kernels import at_positions, dropout, dropout_add

ACTIVATIONS: dict[str, type[nn.Module]] = {"relu": nn.ReLU, "gelu": nn.GELU, "silu": nn.SiLU, "tanh": nn.Tanh}

KV = tuple[Tensor, Tensor]  # one block's keys and values, each (B, nh, T, hs)
KVCache = list[KV]
MaybeTensor = Tensor | None  # an attention mask or query positions, when given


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
        self.attn_dropout = nn.Dropout(config.dropout)

    def forward(
        self, x: Tensor, past: KV | None = None, attn_mask: MaybeTensor = None, query: MaybeTensor = None
    ) -> tuple[Tensor, KV]:
        """Attention before the residual dropout, and the keys and values; with ``query`` (positions) only
        those tokens attend: (B, Q, C) out, the keys and values of every token still cached."""
        batch, length, channels = x.shape
        p = self.attn_dropout.p if self.training else 0.0
        if query is None:
            qkv = self.qkv(x).view(batch, length, 3, self.n_head, -1).permute(2, 0, 3, 1, 4)  # (3, B, nh, T, hs)
            y, kv = kernels.self_attention(qkv, p, self.training, past, attn_mask)  # (B, nh, T, hs)
        else:  # the last block, when only some hidden states are read
            y, kv = kernels.attention_at(self.qkv, x, query, self.n_head, p, self.training)  # (B, nh, Q, hs)
        return self.proj(y.transpose(1, 2).reshape(batch, y.shape[2], channels)), kv


class MLP(nn.Module):
    """Position-wise feed-forward net; its output dropout is applied by the block, fused with the residual add."""

    def __init__(self, config: TransformerConfig) -> None:
        super().__init__()
        self.net = nn.Sequential(
            nn.Linear(config.embed_dim, 4 * config.embed_dim),
            ACTIVATIONS[config.activation](),
            nn.Linear(4 * config.embed_dim, config.embed_dim),
        )

    def forward(self, x: Tensor) -> Tensor:
        first, activation, second = self.net
        return second(kernels.activate(activation, first(x)))  # (B, T, C) via (B, T, 4C)


class Block(nn.Module):
    def __init__(self, config: TransformerConfig) -> None:
        super().__init__()
        self.ln_1 = nn.LayerNorm(config.embed_dim)
        self.attn = CausalSelfAttention(config)
        self.ln_2 = nn.LayerNorm(config.embed_dim)
        self.mlp = MLP(config)
        self.resid_dropout = nn.Dropout(config.dropout)

    def forward(
        self, x: Tensor, past: KV | None = None, attn_mask: MaybeTensor = None, query: MaybeTensor = None
    ) -> tuple[Tensor, KV]:
        attended, kv = self.attn(self.ln_1(x), past, attn_mask, query)  # (B, T, C), or (B, Q, C) with query
        x = dropout_add(at_positions(x, query), attended, self.resid_dropout)  # x + dropout(attn(ln_1(x)))
        return dropout_add(x, self.mlp(self.ln_2(x)), self.resid_dropout), kv  # x + dropout(mlp(ln_2(x)))


class CausalTransformer(nn.Module):
    """A stack of causal blocks over already-embedded tokens; no positional embedding of its own."""

    def __init__(self, config: TransformerConfig) -> None:
        super().__init__()
        self.config = config
        self.embed_dropout = nn.Dropout(config.dropout)
        self.blocks = nn.ModuleList([Block(config) for _ in range(config.n_layer)])
        self.ln_f = nn.LayerNorm(config.embed_dim)
        self.apply(gpt2_init)
        for name, parameter in self.named_parameters():  # GPT-2's scaled init of the residual projections
            if name.endswith(("proj.weight", "net.2.weight")):
                nn.init.normal_(parameter, mean=0.0, std=0.02 / (2 * config.n_layer) ** 0.5)

    def forward(
        self, tokens: Tensor, past: KVCache | None = None, attn_mask: MaybeTensor = None, query: MaybeTensor = None
    ) -> tuple[Tensor, KVCache]:
        """``tokens`` (B, T, C) -> hidden states (B, T, C) and the per-block key/value cache.

        With ``past`` the tokens continue a cached sequence, and ``attn_mask`` (B, 1, T, T_past + T), True
        where attention is allowed, says which cached keys each new token sees. With ``query`` (no
        ``past``), positions (B, Q) per row or (Q,) for all, only those hidden states are returned (B, Q, C):
        the last block runs its queries, MLP and final norm on those tokens alone, caching every token.
        """
        x = dropout(tokens, self.embed_dropout)
        cache: KVCache = []
        last = len(self.blocks) - 1
        for index, block in enumerate(self.blocks):
            x, kv = block(x, None if past is None else past[index], attn_mask, query if index == last else None)
            cache.append(kv)
        return self.ln_f(x), cache

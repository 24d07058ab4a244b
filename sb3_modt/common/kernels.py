"""CPU speed kernels of the transformer, each a drop-in for a line of plain PyTorch.

:mod:`sb3_modt.common.transformer` reads as the model; this module holds what makes training on a CPU
fast. An update there spends much of its time outside the matrix products: ``F.dropout`` draws one
Bernoulli variate per element from a serial generator, and attention with dropout leaves the fused
SDPA kernel for PyTorch's composite path (extra mask, scaling and NaN-guard passes). So, on CPU:

- dropout masks come from 16-bit lanes of 64-bit random words (4x fewer draws), written straight in
  the activations' dtype (:func:`keep_mask`), and the rescale is folded into the residual add
  (:func:`dropout_add`, one ``addcmul``);
- training attention is written out as two ``baddbmm`` (:func:`attention_with_dropout`: scale and
  causal bias in the first, the dropout rescale in the second), which on CPU also beats SDPA's causal
  kernel for bf16 without dropout.

Same distributions, same math; CUDA and inference keep PyTorch's own kernels. The model reaches them
through one call per concept (:func:`self_attention`, :func:`attention_at`, :func:`dropout_add`,
:func:`at_positions`). Each function has a test that compares it with the plain math
(``tests/test_perf_paths.py``, ``tests/test_transformer.py``).
"""

from __future__ import annotations

import functools

import torch as th
import torch.nn.functional as F
from torch import nn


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


def dropout(x: th.Tensor, module: nn.Dropout) -> th.Tensor:
    """``module(x)`` (an ``nn.Dropout``), with :func:`keep_mask` on CPU."""
    p = module.p
    if not module.training or p == 0.0:
        return x
    if x.device.type != "cpu":
        return F.dropout(x, p, training=True)
    return x * keep_mask(x, p).mul_(1.0 / (1.0 - p))


def dropout_add(residual: th.Tensor, x: th.Tensor, module: nn.Dropout) -> th.Tensor:
    """``residual + module(x)`` (an ``nn.Dropout``); on CPU one ``addcmul`` applies the mask, the ``1 / (1 - p)``
    rescale and the add."""
    p = module.p
    if not module.training or p == 0.0:
        return residual + x
    if x.device.type != "cpu":
        return residual + F.dropout(x, p, training=True)
    return th.addcmul(residual, x, keep_mask(x, p), value=1.0 / (1.0 - p))


def activate(activation: nn.Module, hidden: th.Tensor) -> th.Tensor:
    """``activation(hidden)``; a ReLU outside autograd works in place (no fresh (B, T, 4C) buffer).

    In training the out-of-place ReLU is faster, and autograd needs its input.
    """
    if isinstance(activation, nn.ReLU) and not th.is_grad_enabled():
        return hidden.relu_()
    return activation(hidden)


def at_positions(x: th.Tensor, positions: th.Tensor | None) -> th.Tensor:
    """``x`` (B, T, C), or with ``positions`` only the tokens there (:func:`gather_positions`)."""
    return x if positions is None else gather_positions(x, positions)


def gather_positions(x: th.Tensor, positions: th.Tensor) -> th.Tensor:
    """``x`` (B, T, C) at ``positions``: (B, Q) per row, or (Q,) the same for every row -> (B, Q, C)."""
    if positions.dim() == 1:
        return x[:, positions]
    return th.gather(x, 1, positions.unsqueeze(-1).expand(-1, -1, x.shape[-1]))


def linear_slice(layer: nn.Linear, x: th.Tensor, start: int, stop: int) -> th.Tensor:
    """Output features ``start:stop`` of ``layer`` on ``x`` (the query, or the keys and values, of a fused
    q/k/v projection); an inference copy's layer (:mod:`sb3_modt.common.inference`) has its own."""
    project = getattr(layer, "project", None)
    if project is not None:
        return project(x, start, stop)
    return F.linear(x, layer.weight[start:stop], layer.bias[start:stop])


def writes_out_attention(x: th.Tensor, training: bool) -> bool:
    """Whether :func:`attention_with_dropout` beats ``scaled_dot_product_attention`` here: training on CPU."""
    return training and x.device.type == "cpu"


@functools.lru_cache(maxsize=16)
def causal_bias(length: int, device: th.device, dtype: th.dtype) -> th.Tensor:
    """(T, T) additive mask: 0 on and below the diagonal, -inf above (cached per length, device and dtype)."""
    return th.full((length, length), float("-inf"), device=device, dtype=dtype).triu(1)


def visible_bias(visible: th.Tensor, dtype: th.dtype) -> th.Tensor:
    """An additive mask from a boolean one: 0 where ``visible``, -inf elsewhere."""
    return th.zeros(visible.shape, device=visible.device, dtype=dtype).masked_fill_(~visible, float("-inf"))


def attention_with_dropout(q: th.Tensor, k: th.Tensor, v: th.Tensor, p: float, bias: th.Tensor) -> th.Tensor:
    """Attention with dropout ``p`` (0 allowed) on the weights, as SDPA's composite path computes it.

    ``q`` (B, nh, T_q, hs), ``k`` and ``v`` (B, nh, T_k, hs), head-major (contiguous: the reshapes below
    are then views); ``bias`` (T_q, T_k) is added to the scores (:func:`causal_bias`, :func:`visible_bias`).
    """
    batch, heads, n_query, size = q.shape
    n_key = k.shape[2]
    q3 = q.reshape(batch * heads, n_query, size)
    k3, v3 = (t.reshape(batch * heads, n_key, size) for t in (k, v))  # (B * nh, T_k, hs)
    scores = th.baddbmm(bias, q3, k3.transpose(1, 2), alpha=size**-0.5)
    weights = scores.softmax(dim=-1)  # (B * nh, T_q, T_k)
    dropped = weights * keep_mask(weights, p) if p > 0.0 else weights
    y = th.baddbmm(v3.new_zeros(()), dropped, v3, beta=0.0, alpha=1.0 / (1.0 - p))  # (B * nh, T_q, hs)
    return y.view(batch, heads, n_query, size)


def explicit_attention(
    q: th.Tensor, k: th.Tensor, v: th.Tensor, attn_mask: th.Tensor | None
) -> tuple[th.Tensor, th.Tensor]:
    """Attention in plain math, returning the output (B, nh, T, hs) and the weights (B, nh, T, T_k).

    The weights are what the attention maps record; without ``attn_mask`` the new tokens attend
    causally, each to every cached key and to the new ones up to it.
    """
    scores = (q @ k.transpose(-2, -1)) * q.shape[-1] ** -0.5  # (B, nh, T, T_k)
    if attn_mask is None:
        attn_mask = th.ones(q.shape[-2], k.shape[-2], dtype=th.bool, device=q.device).tril(k.shape[-2] - q.shape[-2])
    weights = scores.masked_fill(~attn_mask, float("-inf")).softmax(dim=-1)
    return weights @ v, weights


def self_attention(
    qkv: th.Tensor,
    p: float,
    training: bool,
    past: tuple[th.Tensor, th.Tensor] | None = None,
    attn_mask: th.Tensor | None = None,
) -> tuple[th.Tensor, tuple[th.Tensor, th.Tensor]]:
    """Causal attention of a fused projection ``qkv`` (3, B, nh, T, hs): the output (B, nh, T, hs) and the
    keys and values (B, nh, T_past + T, hs), the cached ``past`` ones in front.

    Training on a CPU takes :func:`attention_with_dropout`; otherwise ``scaled_dot_product_attention``
    (its plain causal kernel where the sequence is square: no cache, no mask). With ``past``,
    ``attn_mask`` (B, 1, T, T_past + T), True where attention is allowed, says which keys each new token sees.
    """
    if writes_out_attention(qkv, training) and past is None and attn_mask is None:
        q, k, v = qkv.contiguous().unbind(0)  # one copy makes q, k and v head-major for the batched matmuls
        return attention_with_dropout(q, k, v, p, causal_bias(q.shape[2], q.device, q.dtype)), (k, v)
    q, k, v = qkv.unbind(0)
    if past is not None:
        k, v = th.cat([past[0], k], dim=2), th.cat([past[1], v], dim=2)
    causal = past is None and attn_mask is None
    return F.scaled_dot_product_attention(q, k, v, attn_mask=attn_mask, dropout_p=p, is_causal=causal), (k, v)


def attention_at(
    qkv: nn.Linear, x: th.Tensor, positions: th.Tensor, n_head: int, p: float, training: bool
) -> tuple[th.Tensor, tuple[th.Tensor, th.Tensor]]:
    """Causal attention of the tokens of ``x`` (B, T, C) at ``positions`` ((Q,), or (B, Q) per row) alone, each
    to the keys up to it, through the fused q/k/v projection ``qkv``: the output (B, nh, Q, hs) and the
    keys and values (B, nh, T, hs) of every token (only the queries are projected at ``positions``)."""
    batch, length, channels = x.shape
    at = gather_positions(x, positions)  # (B, Q, C)
    q = linear_slice(qkv, at, 0, channels).view(batch, at.shape[1], n_head, -1).transpose(1, 2)  # (B, nh, Q, hs)
    kv = linear_slice(qkv, x, channels, 3 * channels).view(batch, length, 2, n_head, -1)
    visible = th.arange(length, device=x.device) <= positions[..., None]  # (Q, T) or (B, Q, T)
    if writes_out_attention(kv, training) and positions.dim() == 1:
        k, v = kv.permute(2, 0, 3, 1, 4).contiguous().unbind(0)  # head-major for the batched matmuls
        return attention_with_dropout(q.contiguous(), k, v, p, visible_bias(visible, q.dtype)), (k, v)
    k, v = kv.permute(2, 0, 3, 1, 4).unbind(0)  # (B, nh, T, hs)
    mask = visible if visible.dim() == 2 else visible[:, None]
    return F.scaled_dot_product_attention(q, k, v, attn_mask=mask, dropout_p=p), (k, v)

"""Prediction heads: each maps hidden states to a distribution and scores a target under it.

Every head exposes ``loss(hidden, target, mask)`` (mean over the unmasked steps of the per-step loss)
and ``mode(hidden)`` (the point prediction used at inference).
"""

from __future__ import annotations

import math

import torch as th
import torch.nn.functional as F
from torch import nn

LOG_STD_MIN, LOG_STD_MAX = -5.0, 2.0
# atanh(+-1) is infinite: dataset actions are pulled this far inside [-1, 1] before the
# tanh-squashed log-likelihood (a pitfall of tanh-Gaussian policies trained on clipped data).
ACTION_EPS = 1e-6
_HALF_LOG_2PI = 0.5 * math.log(2.0 * math.pi)


def masked_mean(per_step: th.Tensor, mask: th.Tensor) -> th.Tensor:
    """Mean of ``per_step`` (B, K) over the True entries of ``mask`` (B, K)."""
    maskf = mask.to(per_step.dtype)
    return (per_step * maskf).sum() / maskf.sum().clamp(min=1.0)


class GaussianHead(nn.Module):
    """Diagonal Gaussian, trained by negative log-likelihood summed over dimensions.

    :param squash: pass the Gaussian through ``tanh`` (actions in ``[-1, 1]``), with the change of
        variables in the likelihood
    """

    def __init__(self, embed_dim: int, dim: int, squash: bool = False) -> None:
        super().__init__()
        self.linear = nn.Linear(embed_dim, 2 * dim)
        self.squash = squash

    def forward(self, hidden: th.Tensor) -> tuple[th.Tensor, th.Tensor]:
        mean, log_std = self.linear(hidden).float().chunk(2, dim=-1)
        return mean, log_std.clamp(LOG_STD_MIN, LOG_STD_MAX)

    def log_prob(self, hidden: th.Tensor, target: th.Tensor) -> th.Tensor:
        mean, log_std = self(hidden)
        target = target.float()
        if self.squash:
            target = target.clamp(-1.0 + ACTION_EPS, 1.0 - ACTION_EPS)
            pre_tanh = th.atanh(target)
            log_jacobian = th.log1p(-target.pow(2) + ACTION_EPS)
        else:
            pre_tanh, log_jacobian = target, th.zeros_like(target)
        z = (pre_tanh - mean) * th.exp(-log_std)
        return (-0.5 * z.pow(2) - log_std - _HALF_LOG_2PI - log_jacobian).sum(dim=-1)  # (B, K)

    def loss(self, hidden: th.Tensor, target: th.Tensor, mask: th.Tensor) -> th.Tensor:
        return masked_mean(-self.log_prob(hidden, target), mask)

    def mode(self, hidden: th.Tensor) -> th.Tensor:
        mean, _ = self(hidden)
        return th.tanh(mean) if self.squash else mean

    def sample(self, hidden: th.Tensor) -> th.Tensor:
        mean, log_std = self(hidden)
        draw = mean + th.randn_like(mean) * log_std.exp()
        return th.tanh(draw) if self.squash else draw


class DeterministicHead(nn.Module):
    """A linear point prediction trained by mean squared error (DT's action head; Fig. 4a's ablation)."""

    def __init__(self, embed_dim: int, dim: int, squash: bool = False) -> None:
        super().__init__()
        self.linear = nn.Linear(embed_dim, dim)
        self.squash = squash

    def mode(self, hidden: th.Tensor) -> th.Tensor:
        out = self.linear(hidden).float()
        return th.tanh(out) if self.squash else out

    sample = mode

    def loss(self, hidden: th.Tensor, target: th.Tensor, mask: th.Tensor) -> th.Tensor:
        return masked_mean((self.mode(hidden) - target.float()).pow(2).mean(dim=-1), mask)


class BernoulliHead(nn.Module):
    """Independent Bernoulli bits (MO-TRDT's ordinal region code), trained by binary cross-entropy.

    The per-step loss is the negative log-likelihood of the whole code, i.e. the BCE summed over bits.
    """

    def __init__(self, embed_dim: int, dim: int) -> None:
        super().__init__()
        self.linear = nn.Linear(embed_dim, dim)

    def logits(self, hidden: th.Tensor) -> th.Tensor:
        return self.linear(hidden).float()

    def loss(self, hidden: th.Tensor, target: th.Tensor, mask: th.Tensor) -> th.Tensor:
        bce = F.binary_cross_entropy_with_logits(self.logits(hidden), target.float(), reduction="none")
        return masked_mean(bce.sum(dim=-1), mask)

    def mode(self, hidden: th.Tensor) -> th.Tensor:
        """Bits thresholded at probability 0.5 (the paper's inference rule)."""
        return (self.logits(hidden) > 0.0).float()


def make_head(kind: str, embed_dim: int, dim: int, squash: bool = False) -> GaussianHead | DeterministicHead:
    """``"gaussian"`` or ``"deterministic"``, the two kinds the paper compares."""
    if kind == "gaussian":
        return GaussianHead(embed_dim, dim, squash=squash)
    if kind == "deterministic":
        return DeterministicHead(embed_dim, dim, squash=squash)
    raise ValueError(f"head: {kind!r} is not 'gaussian' or 'deterministic'")

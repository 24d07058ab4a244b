"""Prediction heads: each maps hidden states to a distribution and scores a target under it.

Every head exposes ``loss(hidden, target, mask)`` (mean over the unmasked steps of the per-step loss)
and ``mode(hidden)`` (the point prediction used at inference).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import torch as th
import torch.nn.functional as F
from torch import nn

LOG_STD_MIN, LOG_STD_MAX = -5.0, 2.0
# atanh(+-1) is infinite: under the tanh likelihood, dataset actions are pulled this far inside [-1, 1]
# (a pitfall of tanh-Gaussian policies trained on clipped data: +-1 becomes a pre-tanh target of +-7.25).
ACTION_EPS = 1e-6
# Scaled actions within this distance of +-1 count as lying on the bound (the censored likelihood).
BOUND_TOL = 1e-6
_HALF_LOG_2PI = 0.5 * math.log(2.0 * math.pi)
LIKELIHOODS = ("gaussian", "tanh", "censored")
REDUCTIONS = ("sum", "mean")


def masked_mean(per_step: th.Tensor, mask: th.Tensor) -> th.Tensor:
    """Mean of ``per_step`` (B, K) over the True entries of ``mask`` (B, K)."""
    maskf = mask.to(per_step.dtype)
    return (per_step * maskf).sum() / maskf.sum().clamp(min=1.0)


def _check_choice(name: str, value: str, choices: tuple[str, ...]) -> None:
    if value not in choices:
        raise ValueError(f"{name}: {value!r} is not one of {choices}")


class GaussianHead(nn.Module):
    """Diagonal Gaussian, trained by negative log-likelihood.

    :param likelihood: how a target is scored (actions are modelled in ``[-1, 1]``):

        - ``"gaussian"``: the plain ``N(mu, sigma)`` density (the paper's policy and its state and
          return heads); a sampled action is clipped to the bounds when acting;
        - ``"tanh"``: the Gaussian passed through ``tanh``, with the change of variables (online-dt's
          policy); targets on +-1 are pulled ``ACTION_EPS`` inside first;
        - ``"censored"``: as ``"gaussian"`` inside the bounds, and a target on a bound scores the
          Gaussian mass beyond it (``P(x >= 1)``): the likelihood of a Gaussian policy whose samples
          the env clipped, finite and smooth at +-1.
    :param reduction: ``"sum"`` (the log-density of the vector) or ``"mean"`` (per dimension) of the
        per-dimension negative log-likelihoods
    :param log_std_min: lower bound of ``log sigma`` (a hard clamp: below it ``sigma`` gets no gradient)
    :param log_std_max: upper bound of ``log sigma``
    """

    def __init__(
        self,
        embed_dim: int,
        dim: int,
        likelihood: str = "gaussian",
        reduction: str = "sum",
        log_std_min: float = LOG_STD_MIN,
        log_std_max: float = LOG_STD_MAX,
    ) -> None:
        super().__init__()
        _check_choice("likelihood", likelihood, LIKELIHOODS)
        _check_choice("reduction", reduction, REDUCTIONS)
        if not log_std_min < log_std_max:
            raise ValueError(f"log_std_min: {log_std_min} must be below log_std_max ({log_std_max})")
        self.linear = nn.Linear(embed_dim, 2 * dim)
        self.likelihood, self.reduction = likelihood, reduction
        self.log_std_min, self.log_std_max = log_std_min, log_std_max

    def forward(self, hidden: th.Tensor) -> tuple[th.Tensor, th.Tensor]:
        mean, log_std = self.linear(hidden).float().chunk(2, dim=-1)
        return mean, log_std.clamp(self.log_std_min, self.log_std_max)

    def log_prob(self, hidden: th.Tensor, target: th.Tensor) -> th.Tensor:
        """Per-dimension log-likelihood of ``target`` (B, K, dim)."""
        mean, log_std = self(hidden)
        target = target.float()
        if self.likelihood == "tanh":
            target = target.clamp(-1.0 + ACTION_EPS, 1.0 - ACTION_EPS)
            z = (th.atanh(target) - mean) * th.exp(-log_std)
            return -0.5 * z.pow(2) - log_std - _HALF_LOG_2PI - th.log1p(-target.pow(2) + ACTION_EPS)
        z = (target - mean) * th.exp(-log_std)
        density = -0.5 * z.pow(2) - log_std - _HALF_LOG_2PI
        if self.likelihood == "gaussian":
            return density
        # Censored: log P(x >= 1) = log Phi((mu - 1) / sigma) on the upper bound, log Phi((-1 - mu) / sigma)
        # on the lower one; both from the same z as the density (z = (target - mu) / sigma).
        upper, lower = target >= 1.0 - BOUND_TOL, target <= -1.0 + BOUND_TOL
        tail = th.special.log_ndtr(th.where(upper, -z, z))
        return th.where(upper | lower, tail, density)

    def nll(self, hidden: th.Tensor, target: th.Tensor) -> th.Tensor:
        """Per-step negative log-likelihood (B, K), reduced over dimensions."""
        per_dim = -self.log_prob(hidden, target)
        return per_dim.sum(dim=-1) if self.reduction == "sum" else per_dim.mean(dim=-1)

    def loss(self, hidden: th.Tensor, target: th.Tensor, mask: th.Tensor) -> th.Tensor:
        return masked_mean(self.nll(hidden, target), mask)

    def _bound(self, x: th.Tensor) -> th.Tensor:
        return th.tanh(x) if self.likelihood == "tanh" else x

    def mode(self, hidden: th.Tensor) -> th.Tensor:
        mean, _ = self(hidden)
        return self._bound(mean)

    def entropy(self, hidden: th.Tensor) -> th.Tensor:
        """The action distribution's entropy per step (B, K), reduced over dimensions as the NLL is.

        The Gaussian's in closed form; through ``tanh`` it is that minus ``E[log(1 - tanh(u)^2)]``'s
        absolute value, estimated from one reparameterized draw ``u`` (gradients flow through it)."""
        mean, log_std = self(hidden)
        per_dim = log_std + 0.5 * math.log(2 * math.pi * math.e)
        if self.likelihood == "tanh":
            drawn = mean + th.randn_like(mean) * log_std.exp()
            per_dim = per_dim + th.log1p(-th.tanh(drawn).pow(2) + ACTION_EPS)
        return per_dim.sum(dim=-1) if self.reduction == "sum" else per_dim.mean(dim=-1)

    def sample(self, hidden: th.Tensor, noise: th.Tensor | None = None) -> th.Tensor:
        """A draw of the head's distribution; ``noise`` is the standard normal draw to use (default: a fresh one)."""
        mean, log_std = self(hidden)
        noise = th.randn_like(mean) if noise is None else noise
        return self._bound(mean + noise * log_std.exp())


class DeterministicHead(nn.Module):
    """A linear point prediction trained by mean squared error (DT's action head; Fig. 4a's ablation)."""

    def __init__(self, embed_dim: int, dim: int, squash: bool = False) -> None:
        super().__init__()
        self.linear = nn.Linear(embed_dim, dim)
        self.squash = squash

    def mode(self, hidden: th.Tensor) -> th.Tensor:
        out = self.linear(hidden).float()
        return th.tanh(out) if self.squash else out

    def sample(self, hidden: th.Tensor, noise: th.Tensor | None = None) -> th.Tensor:
        """The point prediction: a deterministic head has nothing to draw."""
        return self.mode(hidden)

    def loss(self, hidden: th.Tensor, target: th.Tensor, mask: th.Tensor) -> th.Tensor:
        return masked_mean((self.mode(hidden) - target.float()).pow(2).mean(dim=-1), mask)


class BernoulliHead(nn.Module):
    """Independent Bernoulli bits (MO-TRDT's ordinal region code), trained by binary cross-entropy.

    The per-step loss is the negative log-likelihood of the whole code, i.e. the BCE summed over bits
    (``reduction="sum"``), or its mean over bits (``"mean"``).
    """

    def __init__(self, embed_dim: int, dim: int, reduction: str = "sum") -> None:
        super().__init__()
        _check_choice("reduction", reduction, REDUCTIONS)
        self.linear = nn.Linear(embed_dim, dim)
        self.reduction = reduction

    def logits(self, hidden: th.Tensor) -> th.Tensor:
        return self.linear(hidden).float()

    def loss(self, hidden: th.Tensor, target: th.Tensor, mask: th.Tensor) -> th.Tensor:
        bce = F.binary_cross_entropy_with_logits(self.logits(hidden), target.float(), reduction="none")
        return masked_mean(bce.sum(dim=-1) if self.reduction == "sum" else bce.mean(dim=-1), mask)

    def mode(self, hidden: th.Tensor) -> th.Tensor:
        """Bits thresholded at probability 0.5 (the paper's inference rule)."""
        return (self.logits(hidden) > 0.0).float()


class CategoricalHead(nn.Module):
    """One categorical distribution per entry of a discrete action (``Discrete``: one entry, ``MultiDiscrete``:
    one per entry), trained by cross-entropy: the negative log-likelihood of the dataset's action.

    Its targets and its draws are one-hot codes side by side, width ``sum(nvec)``
    (:mod:`sb3_modt.common.actions`). A draw is the Gumbel-max trick, ``argmax(logits + noise)`` with
    standard Gumbel ``noise``, so that zero noise gives the mode and an exported graph samples from a
    noise input as the Gaussian head does.

    :param nvec: the number of choices of each entry
    :param reduction: ``"sum"`` (the log-likelihood of the whole action) or ``"mean"`` of the entries' NLLs
    """

    def __init__(self, embed_dim: int, nvec: Sequence[int], reduction: str = "sum") -> None:
        super().__init__()
        _check_choice("reduction", reduction, REDUCTIONS)
        self.nvec = tuple(int(n) for n in nvec)
        self.linear = nn.Linear(embed_dim, sum(self.nvec))
        self.reduction = reduction

    def logits(self, hidden: th.Tensor) -> th.Tensor:
        """The entries' logits side by side (..., sum(nvec))."""
        return self.linear(hidden).float()

    def nll(self, hidden: th.Tensor, target: th.Tensor) -> th.Tensor:
        """Per-step cross-entropy (B, K) of the one-hot ``target`` (B, K, sum(nvec)), reduced over entries."""
        entries = zip(self.logits(hidden).split(self.nvec, dim=-1), target.float().split(self.nvec, dim=-1))
        per_entry = th.stack([-(code * F.log_softmax(logits, dim=-1)).sum(dim=-1) for logits, code in entries], -1)
        return per_entry.sum(dim=-1) if self.reduction == "sum" else per_entry.mean(dim=-1)

    def loss(self, hidden: th.Tensor, target: th.Tensor, mask: th.Tensor) -> th.Tensor:
        return masked_mean(self.nll(hidden, target), mask)

    def _one_hot(self, scores: th.Tensor) -> th.Tensor:
        """The one-hot code of each entry's highest score."""
        parts = scores.split(self.nvec, dim=-1)
        return th.cat([F.one_hot(part.argmax(dim=-1), n) for part, n in zip(parts, self.nvec)], dim=-1).float()

    def mode(self, hidden: th.Tensor) -> th.Tensor:
        """Each entry's most likely choice (argmax of the logits), one-hot."""
        return self._one_hot(self.logits(hidden))

    def sample(self, hidden: th.Tensor, noise: th.Tensor | None = None) -> th.Tensor:
        """A draw, one-hot; ``noise`` is the standard Gumbel draw to use (default: a fresh one)."""
        logits = self.logits(hidden)
        noise = -th.empty_like(logits).exponential_().log() if noise is None else noise
        return self._one_hot(logits + noise)

    def index(self, coded: th.Tensor) -> th.Tensor:
        """Each entry's index (..., len(nvec)) in a one-hot code (..., sum(nvec))."""
        return th.stack([part.argmax(dim=-1) for part in coded.split(self.nvec, dim=-1)], dim=-1)


def make_head(
    kind: str, embed_dim: int, dim: int, squash: bool = False, **gaussian: Any
) -> GaussianHead | DeterministicHead:
    """``"gaussian"`` or ``"deterministic"``, the two kinds the paper compares.

    :param squash: a deterministic head's output through ``tanh`` (DT's action head)
    :param gaussian: keyword arguments of :class:`GaussianHead`
    """
    if kind == "gaussian":
        return GaussianHead(embed_dim, dim, **gaussian)
    if kind == "deterministic":
        return DeterministicHead(embed_dim, dim, squash=squash)
    raise ValueError(f"head: {kind!r} is not 'gaussian' or 'deterministic'")

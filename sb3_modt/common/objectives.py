"""A multi-objective loss as data: one row per objective, which the training step loops over.

A row names the objective (logged as ``train/<name>``), the token of step ``t`` whose hidden state it
reads (``"return"``, ``"state"`` or ``"action"``: ``g_t``, ``s_t``, ``a_t``), the policy's head that
scores it and the target it scores, with the mask of the steps that count. The algorithm pairs its
rows with ``loss_weights`` in order (row ``i`` with ``λ_i``) and minimizes ``Σ λ_i J_i`` over the
positive weights: the paper's linear scalarization. MO-DT's table is in :mod:`sb3_modt.modt.modt`;
MO-TRDT adds its ``J_3`` as one row.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING

import torch as th

if TYPE_CHECKING:
    from sb3_modt.common.policies import TransformerPolicy

Batch = dict[str, th.Tensor]
# (policy, batch) -> (target (B, K, dim), mask (B, K) of the steps that count)
Target = Callable[["TransformerPolicy", Batch], tuple[th.Tensor, th.Tensor]]


@dataclass(frozen=True)
class Objective:
    """One term ``J_i`` of the loss: ``head`` on the hidden state at ``token``, scored against ``target``."""

    name: str
    token: str
    head: str
    target: Target

    def loss(self, policy: TransformerPolicy, hidden: th.Tensor, batch: Batch) -> th.Tensor:
        """The head's masked mean loss (NLL, BCE or MSE) of the target, from ``hidden`` (B, K, C)."""
        return getattr(policy, self.head).loss(hidden, *self.target(policy, batch))

"""MO-DT's loss in one file: the objective rows, their targets, the λ-weighted sum, the gradient measures.

A window batch is prepared once by the policy (:meth:`~sb3_modt.common.policies.TransformerPolicy.prepare`:
observations normalized, returns scaled), the transformer gives the hidden state of each token, and each
row scores its head on the hidden state of the last token its target may depend on (paper §4, causal
order inside a step):

==========  ============  =====  ===============  ==========  =============================================
paper       row           token  head             target      what it models
==========  ============  =====  ===============  ==========  =============================================
``J_DT``    action_nll    s_t    action_head      a_t         ``-log π(a_t | g_≤t, s_≤t, a_<t)``
``J_1``     state_nll     a_t    state_head       s_{t+1}     ``-log ρ(s_{t+1} | g_≤t, s_≤t, a_≤t)``
``J_2``     return_nll    a_t    return_head      g_{t+1}     ``-log φ(g_{t+1} | g_≤t, s_≤t, a_≤t)``
``J_3``     region_bce    s_t    region_head      ā_t         MO-TRDT: ``-log ξ(ā_t | g_≤t, s_≤t, ā_<t, a_<t)``
==========  ============  =====  ===============  ==========  =============================================

The algorithm pairs the rows with ``loss_weights`` in order and minimizes ``Σ λ_i J_i`` over the positive
weights (:func:`weighted_loss`, the paper's linear scalarization); the auxiliary rows (all but ``J_DT``)
reach the shared layers as ``aux_gradient`` and ``aux_anneal_updates`` say (:mod:`~sb3_modt.common.aux_gradients`).
"""

from __future__ import annotations

from collections.abc import Callable, Collection, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING

import torch as th
from torch import nn

from sb3_modt.common.aux_gradients import Grads, group_agreement, scale_gradient

if TYPE_CHECKING:
    from sb3_modt.common.policies import TransformerPolicy

Batch = dict[str, th.Tensor]
# prepared batch -> (target (B, K, dim), mask (B, K) of the steps that count)
Target = Callable[[Batch], tuple[th.Tensor, th.Tensor]]
# The primary objective; every other row is auxiliary.
ACTION_OBJECTIVE = "action_nll"


# ---------------------------------------------------------------------- targets, over a prepared batch
def action_target(batch: Batch) -> tuple[th.Tensor, th.Tensor]:
    return batch["actions"], batch["mask"]


def next_state_target(batch: Batch) -> tuple[th.Tensor, th.Tensor]:
    return batch["next_observations"], batch["next_mask"]


def state_target(batch: Batch) -> tuple[th.Tensor, th.Tensor]:
    """``s_t`` (``state_from="return"``) where the window holds step ``t - 1``: its first step has no history."""
    mask = batch["mask"].clone()
    mask[:, 0] = False
    return batch["observations"], mask


def next_return_target(batch: Batch) -> tuple[th.Tensor, th.Tensor]:
    return batch["next_returns"].unsqueeze(-1), batch["mask"]


def region_target(batch: Batch) -> tuple[th.Tensor, th.Tensor]:
    return batch["regions"], batch["mask"]


# ---------------------------------------------------------------------- the rows
@dataclass(frozen=True)
class Objective:
    """One term ``J_i`` of the loss: ``head`` on the hidden state at ``token``, scored against ``target``."""

    name: str
    token: str
    head: str
    target: Target

    def loss(self, policy: TransformerPolicy, hidden: th.Tensor, batch: Batch) -> th.Tensor:
        """The head's masked mean loss (NLL, BCE or MSE) of the target, from ``hidden`` (B, K, C)."""
        return getattr(policy, self.head).loss(hidden, *self.target(batch))  # type: ignore[no-any-return]


# fmt: off
MODT_OBJECTIVES = (  # in the order of loss_weights (λ0, λ1, λ2)
    Objective("action_nll", "state",  "action_head", action_target),       # J_DT
    Objective("state_nll",  "action", "state_head",  next_state_target),   # J_1
    Objective("return_nll", "action", "return_head", next_return_target),  # J_2
)
REGION_OBJECTIVE = Objective("region_bce", "state", "region_head", region_target)  # J_3, MO-TRDT's λ3
# state_from="return", a deviation: J_1 predicts s_t at the g_t token, which also sees g_{t-1} - g_t = r_{t-1}.
STATE_FROM_RETURN = Objective("state_nll", "return", "state_head", state_target)
# fmt: on


def weighted_loss(
    policy: TransformerPolicy,
    table: Sequence[tuple[Objective, float]],
    hidden: dict[str, th.Tensor],
    batch: Batch,
    aux_weight: float = 1.0,
    attached: Collection[str] = (),
) -> tuple[th.Tensor, dict[str, th.Tensor]]:
    """``Σ λ_i J_i`` over the rows of ``table`` with a positive weight, and each unweighted ``J_i`` by name.

    :param hidden: each row's hidden states (B, K, C), by row name
    :param aux_weight: the factor on the auxiliary rows' gradient into the shared layers (their heads get
        their whole gradient; 0: the heads learn on detached features)
    :param attached: auxiliary rows whose whole gradient reaches the shared layers, as the action objective's does
    """
    weighted = [(row, weight) for row, weight in table if weight > 0]
    terms = {
        row.name: row.loss(
            policy,
            hidden[row.name]
            if row.name == ACTION_OBJECTIVE or row.name in attached
            else scale_gradient(hidden[row.name], aux_weight),
            batch,
        )
        for row, _ in weighted
    }
    return sum(weight * terms[row.name] for row, weight in weighted), terms  # type: ignore[return-value]


def action_and_aux(weights: dict[str, float], terms: dict[str, th.Tensor]) -> tuple[th.Tensor, th.Tensor]:
    """The weighted action objective ``λ0 J_DT`` and the weighted sum of the auxiliary ones."""
    aux = sum(weights[name] * term for name, term in terms.items() if name != ACTION_OBJECTIVE and name in weights)
    return weights[ACTION_OBJECTIVE] * terms[ACTION_OBJECTIVE], aux  # type: ignore[return-value]


# ---------------------------------------------------------------------- gradient measures
def objective_gradients(
    weights: dict[str, float], terms: dict[str, th.Tensor], shared: Sequence[nn.Parameter]
) -> dict[str, Grads]:
    """Each weighted objective's gradient of the shared parameters, alone (one backward pass each, the graph
    kept); every measure below is read from these. ``terms`` are the unweighted objectives of one forward
    pass, still attached to the graph."""
    return {
        name: th.autograd.grad(weights[name] * term, list(shared), retain_graph=True, allow_unused=True)
        for name, term in terms.items()
        if name in weights  # the objectives; online fine-tuning's entropy term is logged beside them
    }


def grads_norm(grads: Grads) -> float:
    """The norm of a gradient given tensor by tensor (``None``: no gradient)."""
    return float(sum((g.float().pow(2).sum() for g in grads if g is not None), th.zeros(())).sqrt())


def objective_grad_norms(
    weights: dict[str, float], terms: dict[str, th.Tensor], shared: Sequence[nn.Parameter]
) -> dict[str, float]:
    """The norm of the gradient each weighted objective sends into the shared layers.

    The shared layers are every parameter but the heads' (embeddings, transformer): where the
    objectives compete. A Gaussian NLL's gradient grows as ``1 / sigma`` as its head grows sure, so an
    objective with a near-deterministic target can take over the shared layers whatever its λ.
    """
    return {name: grads_norm(grads) for name, grads in objective_gradients(weights, terms, shared).items()}


def gradient_groups(names: Sequence[str], grads: dict[str, Grads]) -> dict[str, dict[str, float]]:
    """Per parameter group of the shared layers (each embedding, each block's attention and MLP, the final
    norm), the cosine of the action objective's gradient with the auxiliary objectives' and its share of
    the two (:func:`~sb3_modt.common.aux_gradients.group_agreement`), from :func:`objective_gradients` of the
    parameters ``names``. Empty without an auxiliary objective."""
    if ACTION_OBJECTIVE not in grads or len(grads) < 2:
        return {}
    aux: list[th.Tensor | None] = []  # the weighted auxiliary objectives' gradient, tensor by tensor
    for parts in zip(*(per_tensor for name, per_tensor in grads.items() if name != ACTION_OBJECTIVE)):
        present = [g for g in parts if g is not None]
        aux.append(sum(present[1:], present[0]) if present else None)
    return group_agreement(names, grads[ACTION_OBJECTIVE], aux)


def gradient_report(
    weights: dict[str, float], terms: dict[str, th.Tensor], named_shared: Sequence[tuple[str, nn.Parameter]]
) -> tuple[dict[str, float], dict[str, dict[str, float]]]:
    """:func:`objective_grad_norms` and :func:`gradient_groups` from one backward pass per objective."""
    names, shared = zip(*named_shared, strict=True)
    grads = objective_gradients(weights, terms, shared)
    return {name: grads_norm(per_tensor) for name, per_tensor in grads.items()}, gradient_groups(names, grads)


def gradient_measures(
    weights: dict[str, float], terms: dict[str, th.Tensor], named_shared: Sequence[tuple[str, nn.Parameter]]
) -> dict[str, float]:
    """What training logs every ``grad_norm_interval`` updates, by logger key below ``train/``:
    ``grad_norm/<objective>``, ``grad_share/<objective>``, ``grad_cos/<group>``, ``grad_action_share/<group>``."""
    norms, groups = gradient_report(weights, terms, named_shared)
    total = sum(norms.values()) or 1.0
    measures = {f"grad_norm/{name}": value for name, value in norms.items()}
    measures.update({f"grad_share/{name}": value / total for name, value in norms.items()})
    for group, values in groups.items():
        measures[f"grad_cos/{group}"] = values["cos"]
        measures[f"grad_action_share/{group}"] = values["action_share"]
    return measures


# Logger keys of the measures: logged as measured, once per window, not averaged over the window's updates.
MEASURE_PREFIXES = ("grad_norm/", "grad_share/", "grad_cos/", "grad_action_share/")

"""How the auxiliary objectives' gradients reach the shared layers (embeddings and transformer).

The paper trains MO-DT and MO-TRDT by linear scalarization: one backward pass of ``Σ λ_i J_i``, so on
every shared tensor the auxiliary objectives (``J_1`` state, ``J_2`` return, MO-TRDT's ``J_3`` region)
add their gradient to the action objective's (``J_DT``) whatever the angle between the two. The rules
here keep the action objective first; each is an option of :class:`~sb3_modt.MODT` (``aux_gradient``):

=========================  ====================================================================================
rule                       the shared layers' gradient (``g_a``: the action objective's, ``g_x``: the weighted
                           sum of the auxiliary ones; the heads always get their own objective's gradient)
=========================  ====================================================================================
``linear``                 ``g_a + g_x`` (the paper's linear scalarization; one backward pass)
``detached``               ``g_a``: the auxiliary heads learn on detached features (one backward pass); MO-DT's
                           default, measured over mini9 (README, "Do the state and return objectives help here?")
``detached_state_return``  MO-TRDT only: ``g_a + g_3``, the region objective's gradient ``g_3`` kept, the
                           state and return heads on detached features (one backward pass): the region code is
                           a coarsening of the action (§4.2), an objective of the action side, not of the env
``no_embeddings``          ``g_a + g_x``, but ``g_a`` alone on the return and action embeddings (the inputs
                           the auxiliary objectives otherwise own)
``project``                ``g_a + g_x'`` per tensor, ``g_x'`` = ``g_x`` less its component against ``g_a`` where
                           they conflict (asymmetric PCGrad: Yu et al., 2020, https://arxiv.org/abs/2001.06782)
``gate``                   ``g_a + g_x`` per tensor where ``cos(g_a, g_x) >= 0``, ``g_a`` elsewhere (Du et al.,
                           2018, "Adapting auxiliary losses using gradient similarity", https://arxiv.org/abs/1812.02224)
``upgrad``                 torchjd's UPGrad aggregation of the two gradients over all shared layers, preferences
                           (1, 1) so that agreeing gradients are summed (Quinton and Rey, 2024, "Jacobian descent
                           for multi-objective optimization", https://arxiv.org/abs/2406.16232)
=========================  ====================================================================================

Every rule but ``linear`` and the two detached ones needs ``g_a`` and ``g_x`` apart: two backward passes
through the transformer instead of one (``benchmarks/performance/aux_gradient_cost.py`` measures the cost).
"""

from __future__ import annotations

from collections.abc import Sequence

import torch as th

AUX_GRADIENTS = ("linear", "detached", "detached_state_return", "no_embeddings", "project", "gate", "upgrad")
# The rules under which the detached rows send no gradient into the shared layers (one backward pass).
DETACHED = ("detached", "detached_state_return")
# The rows besides the action objective whose whole gradient a rule keeps on the shared layers.
ATTACHED_ROWS: dict[str, tuple[str, ...]] = {"detached_state_return": ("region_bce",)}
# The rules that need the action's and the auxiliary objectives' gradients apart (two backward passes).
SEPARATING = ("no_embeddings", "project", "gate", "upgrad")
# The input embeddings that "no_embeddings" keeps for the action objective alone.
PROTECTED_EMBEDDINGS = ("embed_return.", "embed_action.")

Grads = Sequence[th.Tensor | None]


class _ScaleGradient(th.autograd.Function):
    @staticmethod
    def forward(ctx: th.autograd.function.FunctionCtx, x: th.Tensor, weight: float) -> th.Tensor:  # type: ignore[override]
        ctx.weight = weight  # type: ignore[attr-defined]
        return x.view_as(x)

    @staticmethod
    def backward(ctx: th.autograd.function.FunctionCtx, grad: th.Tensor) -> tuple[th.Tensor, None]:  # type: ignore[override]
        return grad * ctx.weight, None  # type: ignore[attr-defined]


def scale_gradient(x: th.Tensor, weight: float) -> th.Tensor:
    """``x`` unchanged forward; its gradient multiplied by ``weight`` backward (0: detached, 1: as is)."""
    if weight == 1.0:
        return x
    if weight == 0.0:
        return x.detach()
    return _ScaleGradient.apply(x, weight)  # type: ignore[no-any-return]


def anneal_weight(n_updates: int, anneal_updates: int) -> float:
    """The auxiliary objectives' weight on the shared layers after ``n_updates``: from 1 down to 0 in a
    straight line over ``anneal_updates`` updates (0: never annealed, always 1)."""
    if anneal_updates <= 0:
        return 1.0
    return max(0.0, 1.0 - n_updates / anneal_updates)


def _dot(a: th.Tensor, b: th.Tensor) -> th.Tensor:
    return (a.float() * b.float()).sum()


def combine(rule: str, names: Sequence[str], main: Grads, aux: Grads) -> list[th.Tensor | None]:
    """The shared layers' gradient under ``rule``, tensor by tensor (``None``: no gradient).

    :param rule: one of :data:`SEPARATING`
    :param names: the shared parameters' names (``embed_return.weight``...), in the order of the gradients
    :param main: the action objective's gradient of each shared parameter (``g_a``)
    :param aux: the weighted auxiliary objectives' gradient of each (``g_x``)
    """
    if rule == "upgrad":
        return _upgrad(main, aux)
    combined: list[th.Tensor | None] = []
    for name, g_a, g_x in zip(names, main, aux, strict=True):
        if g_a is None or g_x is None:  # one gradient alone: nothing to reconcile
            protected = rule == "no_embeddings" and name.startswith(PROTECTED_EMBEDDINGS)
            combined.append(g_a if g_x is None or protected else g_x)
            continue
        if rule == "no_embeddings":
            combined.append(g_a if name.startswith(PROTECTED_EMBEDDINGS) else g_a + g_x)
            continue
        dot = _dot(g_a, g_x)
        if dot >= 0:
            combined.append(g_a + g_x)
        elif rule == "gate":
            combined.append(g_a.clone())
        else:  # project: g_x less its component along g_a (which points against g_a)
            combined.append(g_a + g_x - (dot / _dot(g_a, g_a).clamp_min(1e-30)).to(g_x.dtype) * g_a)
    return combined


def _upgrad(main: Grads, aux: Grads) -> list[th.Tensor | None]:
    """torchjd's UPGrad over the 2 x P Jacobian of the shared parameters (rows: action, auxiliary)."""
    from torchjd.aggregation import UPGrad

    present = [i for i, (a, x) in enumerate(zip(main, aux, strict=True)) if a is not None or x is not None]
    if not present:
        return [None] * len(main)
    like: list[th.Tensor] = []  # each present parameter's shape, from whichever gradient it has
    for i in present:
        like.append(main[i] if main[i] is not None else aux[i])  # type: ignore[arg-type]

    def flat(grads: Grads) -> th.Tensor:
        parts = [grads[i] if grads[i] is not None else th.zeros_like(ref) for i, ref in zip(present, like, strict=True)]
        return th.cat([part.reshape(-1) for part in parts])  # type: ignore[union-attr]

    # Preferences (1, 1): where the two agree UPGrad gives their sum, the linear rule's step, not its mean.
    aggregated = UPGrad(pref_vector=th.ones(2))(th.stack([flat(main), flat(aux)]))  # (P,)
    combined: list[th.Tensor | None] = [None] * len(main)
    offset = 0
    for i, ref in zip(present, like, strict=True):
        combined[i] = aggregated[offset : offset + ref.numel()].view_as(ref)
        offset += ref.numel()
    return combined


# ---------------------------------------------------------------------- diagnostics
def parameter_group(name: str) -> str:
    """The group a shared parameter belongs to in the diagnostics: each embedding, each block's attention
    (with its LayerNorm) and MLP (with its LayerNorm), the final norm."""
    parts = name.split(".")
    if parts[0] == "transformer":
        if parts[1] == "blocks":
            part = {"ln_1": "attn", "attn": "attn", "ln_2": "mlp", "mlp": "mlp"}[parts[3]]
            return f"block{parts[2]}.{part}"
        return parts[1]  # ln_f
    return parts[0]  # embed_return, embed_state, embed_ln...


def group_agreement(names: Sequence[str], main: Grads, aux: Grads) -> dict[str, dict[str, float]]:
    """Per parameter group, how the action objective's gradient and the auxiliary ones' meet.

    :return: group -> ``action_share`` (``|g_a| / (|g_a| + |g_x|)``, the action objective's share of the
        two gradients' norms) and ``cos`` (the cosine of ``g_a`` and ``g_x``; 0 where either is 0)
    """
    sums: dict[str, list[float]] = {}  # group -> [g_a.g_a, g_x.g_x, g_a.g_x]
    for name, g_a, g_x in zip(names, main, aux, strict=True):
        acc = sums.setdefault(parameter_group(name), [0.0, 0.0, 0.0])
        if g_a is not None:
            acc[0] += float(_dot(g_a, g_a))
        if g_x is not None:
            acc[1] += float(_dot(g_x, g_x))
        if g_a is not None and g_x is not None:
            acc[2] += float(_dot(g_a, g_x))
    measures = {}
    for group, (aa, xx, ax) in sums.items():
        norm_a, norm_x = aa**0.5, xx**0.5
        measures[group] = {
            "action_share": norm_a / (norm_a + norm_x) if norm_a + norm_x > 0 else 0.0,
            "cos": ax / (norm_a * norm_x) if norm_a * norm_x > 0 else 0.0,
        }
    return measures

"""MO-TRDT, the Trust Region Decision Transformer: MO-DT plus action-region tokens and their head.

Paper §4.2. Each step is tokenized ``(g_t, s_t, ā_t, a_t)``, where ``ā_t`` is the ordinal code of the
uniform bin holding each dimension of ``a_t``. The action is read from the ``s_t`` token, before ``ā_t``,
so it is never conditioned on its own region and inference never queries the region head: after acting,
the region of the executed action is appended to the context.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any, ClassVar

import torch as th
from stable_baselines3.common.type_aliases import GymEnv

from sb3_modt.common.policies import TransformerPolicy
from sb3_modt.data.dataset import TrajectoryDataset
from sb3_modt.modt.modt import MODT


class MOTRDT(MODT):
    """Multi-Objective Trust Region Decision Transformer (MO-TRDT).

    Same arguments as :class:`~sb3_modt.MODT`, plus:

    :param n_bins: bins ``b`` per action dimension (3 in the paper)
    :param loss_weights: ``(λ0, λ1, λ2, λ3)`` of ``J_DT``, ``J_1``, ``J_2`` and ``J_3`` (regions); 1/4 each
    """

    n_loss_terms: ClassVar[int] = 4

    def __init__(
        self,
        policy: str | type[TransformerPolicy],
        env: GymEnv | str | None = None,
        dataset: TrajectoryDataset | None = None,
        *,
        n_bins: int = 3,
        loss_weights: Sequence[float] = (0.25, 0.25, 0.25, 0.25),
        **kwargs: Any,
    ) -> None:
        if n_bins < 2:
            raise ValueError(f"n_bins: MO-TRDT needs at least 2 bins per action dimension, got {n_bins}")
        self._n_bins = n_bins
        super().__init__(policy, env, dataset, loss_weights=loss_weights, **kwargs)

    @property
    def n_bins(self) -> int:  # type: ignore[override]
        return self._n_bins

    def _term_tokens(self) -> dict[str, int]:
        # ā_t is read where a_t is, at the s_t token, before either is seen.
        return {**super()._term_tokens(), "region_bce": self.policy.state_token}

    def _objectives(self, hidden: dict[str, th.Tensor], batch: dict[str, th.Tensor]) -> dict[str, th.Tensor]:
        terms = super()._objectives(hidden, batch)
        if "region_bce" in hidden:
            # J_3: -log ξ(ā_t | g_<=t, s_<=t, ā_<t, a_<t): BCE of the ordinal code, read at the s_t token.
            region_head = self.policy.region_head
            assert region_head is not None
            terms["region_bce"] = region_head.loss(hidden["region_bce"], batch["regions"], batch["mask"])
        return terms

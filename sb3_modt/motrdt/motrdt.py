"""MO-TRDT, the Trust Region Decision Transformer: MO-DT plus action-region tokens and their head.

Paper §4.2. Each step is tokenized ``(g_t, s_t, ā_t, a_t)``, where ``ā_t`` is the ordinal code of the
uniform bin holding each dimension of ``a_t``. The action is read from the ``s_t`` token, before ``ā_t``,
so it is never conditioned on its own region and inference never queries the region head: after acting,
the region of the executed action is appended to the context. Regions are bins of continuous dimensions,
so MO-TRDT takes Box actions only (``action_space_refusal`` says why).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any, ClassVar

from gymnasium import spaces
from stable_baselines3.common.type_aliases import GymEnv

from sb3_modt.common.objectives import REGION_OBJECTIVE, Objective
from sb3_modt.common.policies import TransformerPolicy
from sb3_modt.data.dataset import TrajectoryDataset
from sb3_modt.modt.modt import MODT


class MOTRDT(MODT):
    """Multi-Objective Trust Region Decision Transformer (MO-TRDT).

    Paper: https://arxiv.org/abs/2308.16379 (§4.2: action space regions as extra tokens and the J_3 objective)

    Same arguments as :class:`~sb3_modt.MODT`, plus:

    :param n_bins: bins ``b`` per action dimension (3 in the paper)
    :param loss_weights: ``(λ0, λ1, λ2, λ3)`` of ``J_DT``, ``J_1``, ``J_2`` and ``J_3`` (regions); 1/4 each
    :param aux_gradient: as :class:`~sb3_modt.MODT`'s; MO-TRDT's default stays the paper's ``"linear"``:
        over mini9 its ``"detached"`` holds hopper-medium-expert but is 1.7 IQM points below ODT-O, short of
        the bar for moving a default (README, "Do the state and return objectives help here?")
    """

    # J_3: -log ξ(ā_t | g_<=t, s_<=t, ā_<t, a_<t), the BCE of the ordinal region code, read where the
    # action is (the s_t token, before ā_t or a_t is seen): weighted by λ3.
    objectives: ClassVar[tuple[Objective, ...]] = (*MODT.objectives, REGION_OBJECTIVE)
    supported_action_spaces: ClassVar[tuple[type[spaces.Space], ...]] = (spaces.Box,)
    action_space_refusal: ClassVar[str] = (
        "MO-TRDT's action regions are uniform bins of each continuous action dimension; for a discrete action "
        "every choice would be its own region, so the region objective J_3 would duplicate the action "
        "objective J_DT: use MODT for discrete actions"
    )

    def __init__(
        self,
        policy: str | type[TransformerPolicy],
        env: GymEnv | str | None = None,
        dataset: TrajectoryDataset | None = None,
        *,
        n_bins: int = 3,
        loss_weights: Sequence[float] = (0.25, 0.25, 0.25, 0.25),
        aux_gradient: str = "linear",
        **kwargs: Any,
    ) -> None:
        if n_bins < 2:
            raise ValueError(f"n_bins: MO-TRDT needs at least 2 bins per action dimension, got {n_bins}")
        self._n_bins = n_bins
        super().__init__(policy, env, dataset, loss_weights=loss_weights, aux_gradient=aux_gradient, **kwargs)

    @property
    def n_bins(self) -> int:  # type: ignore[override]
        return self._n_bins

"""CQL, Conservative Q-Learning (Kumar et al., 2020), on torchrl's ``CQLLoss``: a baseline of the paper."""

from __future__ import annotations

from typing import Any, ClassVar

import torch as th
from stable_baselines3.common.type_aliases import GymEnv

from sb3_modt.common.value_based import OfflineRLPolicy, _ValueBasedAlgorithm
from sb3_modt.data.dataset import TrajectoryDataset


class CQL(_ValueBasedAlgorithm):
    """Conservative Q-Learning (Kumar, Zhou, Tucker and Levine, 2020), the SAC-based CQL(H), on torchrl's
    ``CQLLoss``.

    Paper: https://arxiv.org/abs/2006.04779

    The defaults are the paper's Gym-MuJoCo settings; where torchrl's ``CQLLoss`` defaults differ, this
    class passes the paper's value:

    ==============================  ==========================  ======================
    setting                         CQL paper (Gym-MuJoCo)      torchrl ``CQLLoss``
    ==============================  ==========================  ======================
    ``min_q_weight`` (alpha)        5.0                         1.0
    ``with_lagrange``               False                       False
    ``lagrange_thresh`` (tau)       10.0 (only with Lagrange)   0.0
    Q regression                    ``"l2"``                    ``"smooth_l1"``
    ``temperature``                 1.0                         1.0
    ``num_random`` actions          10                          10
    ``max_q_backup``                False                       False
    ``deterministic_backup``        True                        True
    SAC entropy ``alpha_init``      1.0, auto-tuned             1.0, auto-tuned
    target entropy                  -dim(A)                     ``"auto"`` (-dim(A))
    ==============================  ==========================  ======================

    and the paper's training set-up: Adam, learning rate 3e-4 for the Q-functions, 1e-4 for the actor and
    for SAC's entropy temperature, batch 256, discount 0.99, target Q-functions by Polyak averaging with
    ``tau=0.005``, MLPs of 3 x 256 ReLU units, a tanh-squashed Gaussian actor (log std in [-20, 2], SAC's),
    no gradient clipping, no
    reward scaling, and 1e6 updates (the zoo config's ``default``). With ``with_lagrange=True`` the
    conservative weight is tuned so that the CQL gap stays at ``lagrange_thresh``.

    :param policy: ``"MlpPolicy"``
    :param env: optional evaluation env
    :param dataset: the offline trajectories
    :param min_q_weight: the conservative penalty's weight (alpha in the paper)
    :param with_lagrange: tune that weight by dual descent (CQL-Lagrange)
    :param lagrange_thresh: the Lagrange version's threshold (tau in the paper)
    :param temperature: temperature of the log-sum-exp over actions
    :param num_random: sampled actions per state in the penalty
    :param max_q_backup: back up the max over sampled next actions
    :param deterministic_backup: no entropy term in the Q target
    :param alpha_init: SAC's initial entropy temperature
    :param loss_function: ``"l2"``, ``"l1"`` or ``"smooth_l1"``, of the Q regression
    :param learning_rate: Adam learning rate of the Q-functions (a float or ``"lin_<x>"``)
    :param actor_learning_rate: Adam learning rate of the actor
    :param alpha_learning_rate: Adam learning rate of the entropy temperature (and the Lagrange weight)
    :param gamma: discount
    :param tau: Polyak rate of the target Q-functions
    :param reward_normalization: ``"iql"`` or None (the paper's)
    :param batch_size: transitions per update
    :param warmup_steps: linear warmup of the Q learning rate, in updates
    :param weight_decay: weight decay
    :param max_grad_norm: per-network gradient-norm clip, or None (the paper's)
    :param precision: ``"fp32"`` or ``"bf16"``
    :param policy_kwargs: :class:`OfflineRLPolicy`'s ``net_arch``, ``activation``, ``num_qvalue_nets``...
    :param tensorboard_log: tensorboard folder
    :param verbose: verbosity
    :param seed: random seed
    :param device: torch device
    :param _init_setup_model: build the networks now
    """

    _loss_name = "cql"
    default_policy_kwargs: ClassVar[dict[str, Any]] = {
        "state_dependent_std": True,
        "tanh_squash": True,
        "log_std_bounds": [-20.0, 2.0],
        "net_arch": [256, 256, 256],
    }
    _terms = ("loss_actor", "loss_qvalue", "loss_cql", "loss_alpha", "loss_alpha_prime")

    def __init__(
        self,
        policy: str | type[OfflineRLPolicy],
        env: GymEnv | str | None = None,
        dataset: TrajectoryDataset | None = None,
        min_q_weight: float = 5.0,
        with_lagrange: bool = False,
        lagrange_thresh: float = 10.0,
        temperature: float = 1.0,
        num_random: int = 10,
        max_q_backup: bool = False,
        deterministic_backup: bool = True,
        alpha_init: float = 1.0,
        loss_function: str = "l2",
        learning_rate: float | str = 3e-4,
        actor_learning_rate: float = 1e-4,
        alpha_learning_rate: float = 1e-4,
        gamma: float = 0.99,
        tau: float = 0.005,
        reward_normalization: str | None = None,
        batch_size: int = 256,
        warmup_steps: int = 0,
        weight_decay: float = 0.0,
        max_grad_norm: float | None = None,
        precision: str = "fp32",
        policy_kwargs: dict[str, Any] | None = None,
        tensorboard_log: str | None = None,
        verbose: int = 0,
        seed: int | None = None,
        device: th.device | str = "auto",
        _init_setup_model: bool = True,
    ) -> None:
        self.min_q_weight = min_q_weight
        self.with_lagrange = with_lagrange
        self.lagrange_thresh = lagrange_thresh
        self.temperature = temperature
        self.num_random = num_random
        self.max_q_backup = max_q_backup
        self.deterministic_backup = deterministic_backup
        self.alpha_init = alpha_init
        self.loss_function = loss_function
        self.actor_learning_rate, self.alpha_learning_rate = actor_learning_rate, alpha_learning_rate
        self.gamma, self.tau, self.reward_normalization = gamma, tau, reward_normalization
        super().__init__(
            policy, env, dataset, learning_rate, batch_size, warmup_steps, weight_decay, max_grad_norm, precision,
            policy_kwargs, tensorboard_log, verbose, seed, device, _init_setup_model,
        )  # fmt: skip
        if _init_setup_model:
            self._setup_model()

    def _loss_kwargs(self) -> dict[str, Any]:
        return {
            "min_q_weight": self.min_q_weight,
            "with_lagrange": self.with_lagrange,
            "lagrange_thresh": self.lagrange_thresh,
            "temperature": self.temperature,
            "num_random": self.num_random,
            "max_q_backup": self.max_q_backup,
            "deterministic_backup": self.deterministic_backup,
            "alpha_init": self.alpha_init,
            "loss_function": self.loss_function,
        }

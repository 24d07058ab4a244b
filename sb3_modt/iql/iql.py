"""IQL, Implicit Q-Learning (Kostrikov et al., 2022), on torchrl's ``IQLLoss``: a baseline of the paper."""

from __future__ import annotations

import math
from typing import Any, ClassVar

import numpy as np
import torch as th
from stable_baselines3.common.type_aliases import GymEnv

from sb3_modt.common.value_based import OfflineRLPolicy, _ValueBasedAlgorithm
from sb3_modt.data.dataset import TrajectoryDataset


class IQL(_ValueBasedAlgorithm):
    """Implicit Q-Learning (Kostrikov, Nair and Levine, 2022) on torchrl's ``IQLLoss``.

    Paper: https://arxiv.org/abs/2110.06169

    The defaults are the paper's MuJoCo locomotion settings; where torchrl's ``IQLLoss`` defaults differ,
    this class passes the paper's value:

    ============================  ==================  =========================
    setting                       IQL paper (MuJoCo)  torchrl ``IQLLoss``
    ============================  ==================  =========================
    ``expectile`` (tau)           0.7                 0.5
    ``temperature`` (beta)        3.0                 1.0
    Q regression                  ``"l2"``            ``"smooth_l1"``
    discount ``gamma`` (TD(0))    0.99                0.99
    Q-functions                   2 (minimum)         2
    advantage weight clip         100                 100 (fixed in torchrl)
    ============================  ==================  =========================

    and the paper's training set-up: Adam with learning rate 3e-4 for every network, the actor's decayed
    to 0 on a cosine over ``learn()`` (``actor_lr_schedule="cosine"``), batch 256, target Q-functions by
    Polyak averaging with ``tau=0.005``, MLPs of 2 x 256 ReLU units, a Gaussian actor with a tanh mean
    and a state-independent std (log std in [-10, 2], the paper's code), no gradient clipping, rewards scaled
    by 1000 / (max - min episode return)
    (``reward_normalization="iql"``), and 1e6 updates (the zoo config's ``default``). Observations are
    standardized by the dataset's mean and std (as for every sb3-modt algorithm).

    :param policy: ``"MlpPolicy"``
    :param env: optional evaluation env
    :param dataset: the offline trajectories
    :param expectile: the expectile of the value regression (tau in the paper)
    :param temperature: inverse temperature of the advantage-weighted actor loss (beta)
    :param loss_function: ``"l2"``, ``"l1"`` or ``"smooth_l1"`` (torchrl's names), of the Q regression
    :param learning_rate: Adam learning rate of the Q- and value functions (a float or ``"lin_<x>"``)
    :param actor_learning_rate: Adam learning rate of the actor
    :param actor_lr_schedule: ``"cosine"`` (decay to 0 over ``learn()``, the paper's) or ``"constant"``
    :param gamma: discount
    :param tau: Polyak rate of the target Q-functions
    :param reward_normalization: ``"iql"`` (1000 / return spread) or None
    :param batch_size: transitions per update
    :param warmup_steps: linear warmup of the Q- and value learning rate, in updates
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

    _loss_name = "iql"
    default_policy_kwargs: ClassVar[dict[str, Any]] = {
        "state_dependent_std": False,
        "tanh_squash": False,
        "log_std_bounds": [-10.0, 2.0],
    }
    _terms = ("loss_actor", "loss_qvalue", "loss_value")

    def __init__(
        self,
        policy: str | type[OfflineRLPolicy],
        env: GymEnv | str | None = None,
        dataset: TrajectoryDataset | None = None,
        expectile: float = 0.7,
        temperature: float = 3.0,
        loss_function: str = "l2",
        learning_rate: float | str = 3e-4,
        actor_learning_rate: float = 3e-4,
        actor_lr_schedule: str = "cosine",
        gamma: float = 0.99,
        tau: float = 0.005,
        reward_normalization: str | None = "iql",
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
        if actor_lr_schedule not in ("cosine", "constant"):
            raise ValueError(f"actor_lr_schedule: {actor_lr_schedule!r} is neither 'cosine' nor 'constant'")
        self.expectile = expectile
        self.temperature = temperature
        self.loss_function = loss_function
        self.actor_lr_schedule = actor_lr_schedule
        self.actor_learning_rate = actor_learning_rate
        self.gamma, self.tau, self.reward_normalization = gamma, tau, reward_normalization
        super().__init__(
            policy, env, dataset, learning_rate, batch_size, warmup_steps, weight_decay, max_grad_norm, precision,
            policy_kwargs, tensorboard_log, verbose, seed, device, _init_setup_model,
        )  # fmt: skip
        if _init_setup_model:
            self._setup_model()

    def _loss_kwargs(self) -> dict[str, Any]:
        return {"expectile": self.expectile, "temperature": self.temperature, "loss_function": self.loss_function}

    def _actor_learning_rate(self) -> float:
        if self.actor_lr_schedule == "constant":
            return self.actor_learning_rate
        done = 1.0 - self._current_progress_remaining
        return self.actor_learning_rate * 0.5 * (1.0 + math.cos(math.pi * done))

    def state_value(self, observation: np.ndarray) -> np.ndarray:
        """``V(s)`` for one observation or a batch, in the training rewards' units (scaled by ``reward_scale``)."""
        obs, single = self._check_observation(observation)
        with th.no_grad():
            values = self.policy.state_value(th.from_numpy(obs).to(self.device)).cpu().numpy()
        return values[0] if single else values

"""Behaviour cloning and %BC, the paper's non-transformer baselines, in the same offline framework.

BC regresses the dataset's actions on its states with an MLP (MSE, tanh output); a discrete action is
classified instead (a categorical head, cross-entropy). %BC (Chen et al., 2021) does the same on the
highest-return fraction of the trajectories: the paper's 10%BC is ``BC(..., top_fraction=0.1)``.
"""

from __future__ import annotations

from typing import Any, ClassVar

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.policies import BasePolicy
from stable_baselines3.common.torch_layers import BaseFeaturesExtractor
from stable_baselines3.common.type_aliases import GymEnv, Schedule
from torch import nn

from sb3_modt.common.actions import ActionCoding
from sb3_modt.common.extractors import MultiInputExtractor, NatureCNN, extract_features
from sb3_modt.common.heads import CategoricalHead, masked_mean
from sb3_modt.common.observations import ObservationCoding, take
from sb3_modt.common.offline_algorithm import OfflineAlgorithm
from sb3_modt.common.policies import make_features_extractor
from sb3_modt.common.transformer import ACTIVATIONS
from sb3_modt.data.dataset import TrajectoryDataset


class BCPolicy(BasePolicy):
    """An MLP from normalized states to actions in ``[-1, 1]`` (Box, a tanh output), or to a categorical
    distribution over a discrete action (:class:`~sb3_modt.common.heads.CategoricalHead` after the hidden layers).
    Image and Dict observations reach the MLP through an SB3 features extractor, as in SB3's policies.

    :param observation_space: observation space
    :param action_space: Box, Discrete or MultiDiscrete action space
    :param lr_schedule: learning-rate schedule
    :param net_arch: hidden layer widths
    :param activation: nonlinearity
    :param dropout: dropout after each hidden layer
    :param state_mean: dataset mean of the observations
    :param state_std: dataset standard deviation of the observations
    :param features_extractor_class: SB3 features extractor of image and Dict observations (default as
        :mod:`sb3_modt.common.extractors` says); for a flat Box, None feeds the normalized vector to the MLP
    :param features_extractor_kwargs: its keyword arguments
    :param normalize_images: SB3's: scale uint8 frames by 1/255 before the extractor
    :param optimizer_class: optimizer (Adam)
    :param optimizer_kwargs: its keyword arguments
    """

    # buffers (register_buffer)
    state_mean: th.Tensor
    state_std: th.Tensor
    features_extractor: BaseFeaturesExtractor | None  # type: ignore[assignment]

    def __init__(
        self,
        observation_space: spaces.Space,
        action_space: spaces.Box | spaces.Discrete | spaces.MultiDiscrete,
        lr_schedule: Schedule,
        net_arch: list[int] | tuple[int, ...] = (256, 256),
        activation: str = "relu",
        dropout: float = 0.1,
        state_mean: Any = None,
        state_std: Any = None,
        features_extractor_class: type[BaseFeaturesExtractor] | str | None = None,
        features_extractor_kwargs: dict[str, Any] | None = None,
        normalize_images: bool = True,
        optimizer_class: type[th.optim.Optimizer] = th.optim.Adam,
        optimizer_kwargs: dict[str, Any] | None = None,
    ) -> None:
        super().__init__(
            observation_space,
            action_space,
            features_extractor_kwargs=features_extractor_kwargs,
            normalize_images=normalize_images,
            optimizer_class=optimizer_class,
            optimizer_kwargs=optimizer_kwargs,
            squash_output=True,
        )
        self.observation_coding = ObservationCoding.from_space(observation_space)
        obs_dim = self.observation_coding.obs_dim
        self.action_coding = ActionCoding.from_space(action_space)
        self._kwargs = {"net_arch": list(net_arch), "activation": activation, "dropout": dropout}
        self.register_buffer(
            "state_mean", th.as_tensor(np.zeros(obs_dim) if state_mean is None else state_mean, dtype=th.float32)
        )
        self.register_buffer(
            "state_std", th.as_tensor(np.ones(obs_dim) if state_std is None else state_std, dtype=th.float32)
        )
        self.features_extractor, width = make_features_extractor(
            observation_space, self.observation_coding, features_extractor_class, self.features_extractor_kwargs,
            self.default_features_extractor,
        )  # fmt: skip
        layers: list[nn.Module] = []
        for hidden in net_arch:
            layers += [nn.Linear(width, hidden), ACTIVATIONS[activation](), nn.Dropout(dropout)]
            width = hidden
        self.action_head: CategoricalHead | None = None
        if self.action_coding.discrete:
            self.action_head = CategoricalHead(width, self.action_coding.nvec)
        else:
            layers += [nn.Linear(width, self.action_coding.width), nn.Tanh()]
        self.net = nn.Sequential(*layers)
        self.optimizer = self.optimizer_class(self.parameters(), lr=lr_schedule(1), **self.optimizer_kwargs)  # type: ignore[call-arg]

    # The extractor of image and Dict observations when policy_kwargs name none (the aliases' SB3 defaults).
    default_features_extractor: type[BaseFeaturesExtractor] | None = None

    def _get_constructor_parameters(self) -> dict[str, Any]:
        return {**super()._get_constructor_parameters(), **self._kwargs}

    def features(self, observations: Any) -> th.Tensor:
        """The MLP's output: Box actions in ``[-1, 1]``, or the last hidden layer that the categorical head reads.
        Its input: the normalized flat vector, or the features extractor's features of frames and Dict entries."""
        if self.observation_coding.flat:
            observations = (observations - self.state_mean) / self.state_std
        if self.features_extractor is not None:
            dtype = self.state_mean.dtype
            observations = extract_features(
                self.features_extractor, self.observation_space, observations, self.normalize_images, dtype
            )
        return self.net(observations)  # type: ignore[no-any-return]

    def forward(self, observations: Any, deterministic: bool = True) -> th.Tensor:  # type: ignore[override]
        """Coded actions (:mod:`sb3_modt.common.actions`): Box actions in ``[-1, 1]``; a discrete action's one-hot
        code, the most likely one or (``deterministic=False``) a draw."""
        features = self.features(observations)
        if self.action_head is None:
            return features
        return self.action_head.mode(features) if deterministic else self.action_head.sample(features)

    def _predict(self, observation: th.Tensor, deterministic: bool = True) -> th.Tensor:  # type: ignore[override]
        return self(observation.float() if self.observation_coding.flat else observation, deterministic)


class BCCnnPolicy(BCPolicy):
    """:class:`BCPolicy` whose default extractor is SB3's ``NatureCNN`` (the ``"CnnPolicy"`` alias)."""

    default_features_extractor = NatureCNN


class BCMultiInputPolicy(BCPolicy):
    """:class:`BCPolicy` whose default extractor is :class:`~sb3_modt.common.extractors.MultiInputExtractor`, SB3's
    ``CombinedExtractor`` (the ``"MultiInputPolicy"`` alias, for Dict observations)."""

    default_features_extractor = MultiInputExtractor


class BC(OfflineAlgorithm):
    """Behaviour cloning (BC) and its filtered variant %BC.

    %BC as in the Decision Transformer paper (Chen et al., 2021, https://arxiv.org/abs/2106.01345): BC on
    the highest-return trajectories only.

    :param policy: ``"MlpPolicy"`` (``"CnnPolicy"`` and ``"MultiInputPolicy"``: the same MLP behind SB3's NatureCNN
        or combined extractor, as in SB3)
    :param env: optional evaluation env
    :param dataset: the offline trajectories
    :param top_fraction: train only on this fraction of highest-return trajectories (0.1 for 10%BC)
    :param learning_rate: Adam learning rate
    :param batch_size: transitions per update
    :param warmup_steps: linear learning-rate warmup, in updates
    :param weight_decay: weight decay
    :param max_grad_norm: gradient-norm clip
    :param precision: ``"fp32"`` or ``"bf16"``
    :param policy_kwargs: ``net_arch``, ``activation``, ``dropout``
    :param tensorboard_log: tensorboard folder
    :param verbose: verbosity
    :param seed: random seed
    :param device: torch device
    :param _init_setup_model: build the network now
    """

    policy_aliases: ClassVar[dict[str, type[BasePolicy]]] = {
        "MlpPolicy": BCPolicy, "CnnPolicy": BCCnnPolicy, "MultiInputPolicy": BCMultiInputPolicy,
    }  # fmt: skip
    policy: BCPolicy
    policy_class: type[BCPolicy]

    def __init__(
        self,
        policy: str | type[BCPolicy],
        env: GymEnv | str | None = None,
        dataset: TrajectoryDataset | None = None,
        top_fraction: float | None = None,
        learning_rate: float | str = 1e-4,
        batch_size: int = 256,
        warmup_steps: int = 0,
        weight_decay: float = 1e-4,
        max_grad_norm: float = 0.25,
        precision: str = "fp32",
        policy_kwargs: dict[str, Any] | None = None,
        tensorboard_log: str | None = None,
        verbose: int = 0,
        seed: int | None = None,
        device: th.device | str = "auto",
        _init_setup_model: bool = True,
    ) -> None:
        self.top_fraction = top_fraction
        super().__init__(
            policy, env=env, dataset=dataset, learning_rate=learning_rate, batch_size=batch_size,
            warmup_steps=warmup_steps, weight_decay=weight_decay, max_grad_norm=max_grad_norm, precision=precision,
            policy_kwargs=policy_kwargs, tensorboard_log=tensorboard_log, verbose=verbose, seed=seed, device=device,
            _init_setup_model=_init_setup_model,
        )  # fmt: skip
        if _init_setup_model:
            self._setup_model()

    def _select_training_data(self, dataset: TrajectoryDataset) -> TrajectoryDataset:
        return dataset if self.top_fraction is None else dataset.top_fraction(self.top_fraction)

    def _make_policy(self) -> BCPolicy:
        kwargs = self._policy_kwargs_with_data()
        return self.policy_class(self.observation_space, self.action_space, self.lr_schedule, **kwargs)

    def _loss_terms(self, batch: dict[str, th.Tensor]) -> tuple[th.Tensor, dict[str, th.Tensor]]:
        """The MSE of the Box actions, or the cross-entropy of the discrete ones (one-hot targets)."""
        head = self.policy.action_head
        observations = take(batch["observations"], (slice(None), 0))  # the window's one step
        if head is not None:
            features = self.policy.features(observations)  # (B, hidden)
            action_nll = head.loss(features, batch["actions"][:, 0], batch["mask"][:, 0])
            return action_nll, {"action_nll": action_nll}
        predicted = self.policy(observations)  # (B, act_dim)
        action_mse = masked_mean((predicted - batch["actions"][:, 0]).pow(2).mean(dim=-1, keepdim=True), batch["mask"])
        return action_mse, {"action_mse": action_mse}

    def predict(  # type: ignore[override]
        self,
        observation: np.ndarray,
        state: Any = None,
        episode_start: np.ndarray | None = None,
        deterministic: bool = True,
        reward: Any = None,
    ) -> tuple[np.ndarray, None]:
        """Actions for one observation or a batch; BC is memoryless, so ``state`` stays None.

        ``deterministic`` matters for a discrete action only (the most likely one, or a draw); a Box action is
        the MLP's point prediction.
        """
        with th.inference_mode():
            return self._predict_memoryless(observation, lambda obs: self.policy(obs, deterministic))

"""The parts IQL and CQL (the paper's value-based baselines, :mod:`sb3_modt.iql`, :mod:`sb3_modt.cql`) share.

The losses, the target networks' soft update and the distributions are torchrl's (``IQLLoss``,
``CQLLoss``, ``SoftUpdate``, ``TanhNormal``); this module holds their MLP parts, the policy
(:class:`OfflineRLPolicy`) and the base that wires a torchrl loss to the dataset, the update loop,
``predict`` and the JSON-only model files of :class:`~sb3_modt.common.offline_algorithm.OfflineAlgorithm`.
torchrl is an optional dependency (``pip install "sb3-modt[baselines]"``): it is imported when a model is
built, so that importing sb3_modt never needs it.

The defaults are the papers' MuJoCo settings, not torchrl's, which differ (see each class).
"""

from __future__ import annotations

from typing import Any, ClassVar

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.policies import BasePolicy
from stable_baselines3.common.type_aliases import GymEnv, Schedule
from torch import nn

from sb3_modt.common.actions import ActionCoding
from sb3_modt.common.offline_algorithm import OfflineAlgorithm
from sb3_modt.common.transformer import ACTIVATIONS
from sb3_modt.data.dataset import TrajectoryDataset, WindowSampler

# Dataset actions are scaled to [-1, 1]; a tanh-squashed likelihood needs them strictly inside.
_ACTION_EDGE = 1.0 - 1e-5
_NETWORKS = ("actor", "qvalue", "value", "alpha")


def _torchrl() -> Any:
    try:
        import torchrl.modules
        import torchrl.objectives
    except ImportError as error:  # pragma: no cover - depends on the environment
        raise ImportError('IQL and CQL need torchrl: pip install "sb3-modt[baselines]" (torchrl 0.15)') from error
    import torchrl

    return torchrl


def _mlp(in_dim: int, out_dim: int, net_arch: list[int], activation: str) -> nn.Sequential:
    layers: list[nn.Module] = []
    width = in_dim
    for hidden in net_arch:
        layers += [nn.Linear(width, hidden), ACTIVATIONS[activation]()]
        width = hidden
    layers.append(nn.Linear(width, out_dim))
    return nn.Sequential(*layers)


class _QNetwork(nn.Module):
    def __init__(self, net: nn.Module) -> None:
        super().__init__()
        self.net = net

    def forward(self, observation: th.Tensor, action: th.Tensor) -> th.Tensor:
        return self.net(th.cat([observation, action], dim=-1))


class _GaussianHead(nn.Module):
    """``loc`` (tanh of the MLP's output when ``tanh_mean``) and ``scale``, either from the MLP
    (state-dependent, SAC's/CQL's) or a learned vector (state-independent, IQL's)."""

    def __init__(
        self, net: nn.Module, act_dim: int, state_dependent_std: bool, tanh_mean: bool, log_std_bounds: list[float]
    ) -> None:
        super().__init__()
        self.net, self.act_dim = net, act_dim
        self.state_dependent_std, self.tanh_mean = state_dependent_std, tanh_mean
        self.log_std_min, self.log_std_max = (float(b) for b in log_std_bounds)
        if not state_dependent_std:
            self.log_std = nn.Parameter(th.zeros(act_dim))

    def forward(self, observation: th.Tensor) -> tuple[th.Tensor, th.Tensor]:
        out = self.net(observation)
        if self.state_dependent_std:
            loc, log_std = out[..., : self.act_dim], out[..., self.act_dim :]
        else:
            loc, log_std = out, self.log_std.expand_as(out)
        if self.tanh_mean:
            loc = th.tanh(loc)
        return loc, log_std.clamp(self.log_std_min, self.log_std_max).exp()


class _OptimizerSet:
    """One optimizer per network (actor, Q-functions, value, temperature), seen by the base class as one:
    ``param_groups`` are all of theirs, ``state_dict`` holds each under its name."""

    def __init__(self, optimizers: dict[str, th.optim.Optimizer]) -> None:
        self.optimizers = optimizers

    @property
    def param_groups(self) -> list[dict[str, Any]]:
        return [group for optimizer in self.optimizers.values() for group in optimizer.param_groups]

    def zero_grad(self, set_to_none: bool = True) -> None:
        for optimizer in self.optimizers.values():
            optimizer.zero_grad(set_to_none=set_to_none)

    def step(self) -> None:
        for optimizer in self.optimizers.values():
            optimizer.step()

    def state_dict(self) -> dict[str, Any]:
        return {name: optimizer.state_dict() for name, optimizer in self.optimizers.items()}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        if set(state) != set(self.optimizers):
            raise ValueError(f"optimizer state for {sorted(state)}, expected {sorted(self.optimizers)}")
        for name, optimizer in self.optimizers.items():
            optimizer.load_state_dict(state[name])


class OfflineRLPolicy(BasePolicy):
    """An actor, Q-functions and (IQL) a state-value function, held by a torchrl loss module.

    :param observation_space: observation space
    :param action_space: Box action space
    :param lr_schedule: learning-rate schedule (of the Q-functions and the value function)
    :param loss: ``"iql"`` or ``"cql"`` (set by the algorithm)
    :param loss_kwargs: keyword arguments of torchrl's loss (set by the algorithm)
    :param net_arch: hidden layer widths of every network
    :param activation: nonlinearity
    :param state_dependent_std: the actor's std from the network (CQL, SAC-style) or a learned vector (IQL)
    :param tanh_squash: a tanh-squashed Gaussian (CQL) or a Gaussian with a tanh mean (IQL)
    :param log_std_bounds: the clip of the actor's log std (IQL's code: [-10, 2]; SAC's, as in CQL's: [-20, 2])
    :param num_qvalue_nets: Q-functions (the minimum of them is used)
    :param state_mean: dataset mean of the observations
    :param state_std: dataset standard deviation of the observations
    :param reward_scale: factor applied to the rewards in training
    :param optimizer_class: optimizer (Adam)
    :param optimizer_kwargs: its keyword arguments
    """

    optimizer: _OptimizerSet  # type: ignore[assignment]  # one per network, seen as one
    # buffers (register_buffer)
    state_mean: th.Tensor
    state_std: th.Tensor
    reward_scale: th.Tensor

    def __init__(
        self,
        observation_space: spaces.Space,
        action_space: spaces.Box,
        lr_schedule: Schedule,
        loss: str = "iql",
        loss_kwargs: dict[str, Any] | None = None,
        net_arch: list[int] | tuple[int, ...] = (256, 256),
        activation: str = "relu",
        state_dependent_std: bool = False,
        tanh_squash: bool = False,
        log_std_bounds: list[float] | tuple[float, float] = (-5.0, 2.0),
        num_qvalue_nets: int = 2,
        state_mean: Any = None,
        state_std: Any = None,
        reward_scale: float = 1.0,
        optimizer_class: type[th.optim.Optimizer] = th.optim.Adam,
        optimizer_kwargs: dict[str, Any] | None = None,
    ) -> None:
        super().__init__(
            observation_space,
            action_space,
            optimizer_class=optimizer_class,
            optimizer_kwargs=optimizer_kwargs,
            squash_output=True,
        )
        _torchrl()
        from tensordict.nn import TensorDictModule
        from torchrl.data import Bounded
        from torchrl.modules import IndependentNormal, ProbabilisticActor, TanhNormal, ValueOperator
        from torchrl.objectives import CQLLoss, IQLLoss

        if loss not in ("iql", "cql"):
            raise ValueError(f"loss: {loss!r} is neither 'iql' nor 'cql'")
        obs_dim, act_dim = int(np.prod(observation_space.shape or ())), int(np.prod(action_space.shape))
        self.action_coding = ActionCoding.from_space(action_space)  # how predict() unscales the actions
        net_arch = list(net_arch)
        self._kwargs = {
            "loss": loss, "loss_kwargs": dict(loss_kwargs or {}), "net_arch": net_arch, "activation": activation,
            "state_dependent_std": state_dependent_std, "tanh_squash": tanh_squash,
            "log_std_bounds": list(log_std_bounds), "num_qvalue_nets": num_qvalue_nets,
        }  # fmt: skip
        self.register_buffer(
            "state_mean", th.as_tensor(np.zeros(obs_dim) if state_mean is None else state_mean, dtype=th.float32)
        )
        self.register_buffer(
            "state_std", th.as_tensor(np.ones(obs_dim) if state_std is None else state_std, dtype=th.float32)
        )
        self.register_buffer("reward_scale", th.tensor(float(reward_scale)))
        head = _GaussianHead(
            _mlp(obs_dim, act_dim * (2 if state_dependent_std else 1), net_arch, activation),
            act_dim,
            state_dependent_std=state_dependent_std,
            tanh_mean=not tanh_squash,
            log_std_bounds=list(log_std_bounds),
        )
        spec = Bounded(low=-th.ones(act_dim), high=th.ones(act_dim), shape=(act_dim,))
        actor = ProbabilisticActor(
            TensorDictModule(head, in_keys=["observation"], out_keys=["loc", "scale"]),
            in_keys=["loc", "scale"],
            spec=spec,
            distribution_class=TanhNormal if tanh_squash else IndependentNormal,
            distribution_kwargs={"low": -1.0, "high": 1.0} if tanh_squash else {},
            return_log_prob=tanh_squash,
        )
        qvalue = ValueOperator(
            _QNetwork(_mlp(obs_dim + act_dim, 1, net_arch, activation)), in_keys=["observation", "action"]
        )
        kwargs = dict(loss_kwargs or {})
        gamma = kwargs.pop("gamma", 0.99)
        if loss == "iql":
            value = ValueOperator(_mlp(obs_dim, 1, net_arch, activation), in_keys=["observation"])
            self.loss_module = IQLLoss(actor, qvalue, value, num_qvalue_nets=num_qvalue_nets, **kwargs)
        else:
            self.loss_module = CQLLoss(actor, qvalue, action_spec=spec, **kwargs)
        self.loss_module.make_value_estimator(gamma=gamma)
        self.actor = actor  # shares its parameters with the loss module's actor_network_params
        self.optimizer = self._make_optimizers(lr_schedule(1))

    def _network_parameters(self) -> dict[str, list[nn.Parameter]]:
        loss = self.loss_module
        groups = {
            "actor": list(loss.actor_network_params.values(True, True)),
            "qvalue": list(loss.qvalue_network_params.values(True, True)),
        }
        if hasattr(loss, "value_network_params"):
            groups["value"] = list(loss.value_network_params.values(True, True))
        alphas = [getattr(loss, name) for name in ("log_alpha", "log_alpha_prime") if hasattr(loss, name)]
        alphas = [p for p in alphas if isinstance(p, nn.Parameter)]
        if alphas:
            groups["alpha"] = alphas
        return groups

    def _make_optimizers(self, learning_rate: float) -> _OptimizerSet:
        return _OptimizerSet(
            {
                name: self.optimizer_class(params, lr=learning_rate, **self.optimizer_kwargs)  # type: ignore[call-arg]
                for name, params in self._network_parameters().items()
            }
        )

    def state_dict(self, *args: Any, **kwargs: Any) -> dict[str, Any]:  # type: ignore[override]
        # The actor module's parameters are the loss module's: stored once, under the loss module.
        state = super().state_dict(*args, **kwargs)
        return {key: value for key, value in state.items() if not key.startswith("actor.")}

    def load_state_dict(self, state_dict: dict[str, Any], strict: bool = True, assign: bool = False) -> Any:  # type: ignore[override]
        missing = [key for key in super().state_dict() if key.startswith("actor.")]
        result = super().load_state_dict(state_dict, strict=False, assign=assign)
        if strict:
            absent = [key for key in result.missing_keys if key not in missing]
            if absent or result.unexpected_keys:
                raise RuntimeError(
                    f"Error(s) in loading state_dict: missing {absent}, unexpected {result.unexpected_keys}"
                )
        return result

    def _get_constructor_parameters(self) -> dict[str, Any]:
        return {**super()._get_constructor_parameters(), **self._kwargs}

    def normalize(self, observations: th.Tensor) -> th.Tensor:
        return (observations.float() - self.state_mean) / self.state_std

    def forward(self, observations: th.Tensor, deterministic: bool = True) -> th.Tensor:  # type: ignore[override]
        """Actions in ``[-1, 1]``: the distribution's mode (``deterministic``) or a sample."""
        from tensordict import TensorDict
        from torchrl.envs.utils import ExplorationType, set_exploration_type

        obs = self.normalize(observations)
        td = TensorDict({"observation": obs}, batch_size=obs.shape[:1])
        mode = ExplorationType.DETERMINISTIC if deterministic else ExplorationType.RANDOM
        with set_exploration_type(mode):
            action = self.actor(td)["action"]
        return action.clamp(-1.0, 1.0)

    def _predict(self, observation: th.Tensor, deterministic: bool = True) -> th.Tensor:  # type: ignore[override]
        return self(observation, deterministic=deterministic)

    def state_value(self, observations: th.Tensor) -> th.Tensor:
        """IQL's ``V(s)`` (in the scaled rewards' units), shape ``(n,)``."""
        from tensordict import TensorDict

        loss = self.loss_module
        td = TensorDict({"observation": self.normalize(observations)}, batch_size=observations.shape[:1])
        with loss.value_network_params.to_module(loss.value_network):
            return loss.value_network(td)["state_value"].squeeze(-1)

    def q_values(self, observations: th.Tensor, actions: th.Tensor) -> th.Tensor:
        """The minimum over the Q-functions of ``Q(s, a)``, ``a`` in ``[-1, 1]``, shape ``(n,)``."""
        loss = self.loss_module
        obs = self.normalize(observations)
        values = []
        for i in range(loss.num_qvalue_nets):
            params = loss.qvalue_network_params[i]
            with params.to_module(loss.qvalue_network):
                values.append(loss.qvalue_network.module(obs, actions.float()).squeeze(-1))
        return th.stack(values).min(0).values


class _ValueBasedAlgorithm(OfflineAlgorithm):
    """What IQL and CQL share: (s, a, r, s', done) batches, one optimizer per network, target updates."""

    policy_aliases: ClassVar[dict[str, type[BasePolicy]]] = {"MlpPolicy": OfflineRLPolicy}
    policy: OfflineRLPolicy
    policy_class: type[OfflineRLPolicy]
    _loss_name: ClassVar[str] = ""
    default_policy_kwargs: ClassVar[dict[str, Any]] = {}
    _terms: ClassVar[tuple[str, ...]] = ()
    action_space: spaces.Box
    supported_action_spaces: ClassVar[tuple[type[spaces.Space], ...]] = (spaces.Box,)
    observation_kinds: ClassVar[tuple[str, ...]] = ("vector",)
    action_space_refusal: ClassVar[str] = (
        "its actor is a Gaussian over continuous actions; torchrl ships DiscreteIQLLoss and DiscreteCQLLoss "
        "(Q-values per action), which sb3-modt does not wire yet: use BC, DT, ODTO or MODT for discrete actions"
    )
    # Set by the subclass before the base constructor runs.
    actor_learning_rate: float
    gamma: float
    tau: float
    reward_normalization: str | None

    def __init__(
        self,
        policy: str | type[OfflineRLPolicy],
        env: GymEnv | str | None,
        dataset: TrajectoryDataset | None,
        learning_rate: float | str,
        batch_size: int,
        warmup_steps: int,
        weight_decay: float,
        max_grad_norm: float | None,
        precision: str,
        policy_kwargs: dict[str, Any] | None,
        tensorboard_log: str | None,
        verbose: int,
        seed: int | None,
        device: th.device | str,
        _init_setup_model: bool,
    ) -> None:
        # The subclass has set actor_learning_rate, gamma, tau, reward_normalization (and its loss's settings).
        if self.reward_normalization not in (None, "iql"):
            raise ValueError(f"reward_normalization: {self.reward_normalization!r} is neither None nor 'iql'")
        super().__init__(
            policy, env=env, dataset=dataset, learning_rate=learning_rate, batch_size=batch_size,
            warmup_steps=warmup_steps, weight_decay=weight_decay, max_grad_norm=max_grad_norm,  # type: ignore[arg-type]
            precision=precision, policy_kwargs={**self.default_policy_kwargs, **(policy_kwargs or {})},
            tensorboard_log=tensorboard_log, verbose=verbose, seed=seed, device=device,
            _init_setup_model=_init_setup_model,
        )  # fmt: skip

    def _loss_kwargs(self) -> dict[str, Any]:
        raise NotImplementedError

    def _reward_scale(self) -> float:
        """IQL's MuJoCo normalization: rewards times 1000 / (max - min episode return)."""
        if self.reward_normalization != "iql" or self.dataset is None:
            return 1.0
        returns = self.dataset.episode_returns
        spread = float(returns.max() - returns.min()) if len(returns) else 0.0
        return 1000.0 / spread if spread > 0 else 1.0

    def _make_policy(self) -> OfflineRLPolicy:
        kwargs = self._policy_kwargs_with_data()
        if self.dataset is not None:
            kwargs.setdefault("reward_scale", self._reward_scale())
        kwargs.update(loss=self._loss_name, loss_kwargs={**self._loss_kwargs(), "gamma": self.gamma})
        return self.policy_class(self.observation_space, self.action_space, self.lr_schedule, **kwargs)

    def _setup_model(self) -> None:
        super()._setup_model()
        from torchrl.objectives import SoftUpdate

        self._target_update = SoftUpdate(self.policy.loss_module, tau=self.tau)

    def _make_sampler(self, dataset: TrajectoryDataset) -> WindowSampler:
        return WindowSampler(dataset, context_len=1, seed=self.seed, with_terminals=True)

    def _check_declared_size(self, state_dict: dict[str, Any], name: str) -> None:
        # torchrl's loss modules cannot be built on the meta device; compare the size declared by the
        # settings with the file's from the layer widths instead, before anything is allocated.
        stored = sum(t.numel() for t in state_dict.values() if isinstance(t, th.Tensor))
        kwargs = self.policy_kwargs
        obs_dim, act_dim = int(np.prod(self.observation_space.shape or ())), int(np.prod(self.action_space.shape or ()))
        widths = [int(w) for w in kwargs.get("net_arch", (256, 256))]
        declared = 0
        for in_dim in (obs_dim, obs_dim + act_dim):
            previous = in_dim
            for width in widths:
                declared += previous * width + width
                previous = width
        if declared > stored:
            raise ValueError(
                f"{name}: the settings declare networks of at least {declared} weights, but policy.pth holds only "
                f"{stored}; the file is corrupt or its settings were altered"
            )

    # ------------------------------------------------------------------ training
    def _tensordict(self, batch: dict[str, th.Tensor]) -> Any:
        from tensordict import TensorDict

        known = batch["next_mask"][:, 0] | batch["terminals"][:, 0]  # s' is known, or not needed
        policy = self.policy
        obs = policy.normalize(batch["observations"][known, 0])
        next_obs = policy.normalize(batch["next_observations"][known, 0])
        terminated = batch["terminals"][known, 0, None]
        n = obs.shape[0]
        return TensorDict(
            {
                "observation": obs,
                "action": batch["actions"][known, 0].clamp(-_ACTION_EDGE, _ACTION_EDGE),
                "next": {
                    "observation": next_obs,
                    "reward": batch["rewards"][known, 0, None] * policy.reward_scale,
                    "done": terminated,
                    "terminated": terminated,
                },
            },
            batch_size=[n],
        )

    def _loss_terms(self, batch: dict[str, th.Tensor]) -> tuple[th.Tensor, dict[str, th.Tensor]]:
        """The sum of torchrl's loss terms (each network's gradient comes from its own term) and the terms."""
        out = self.policy.loss_module(self._tensordict(batch))
        terms = {name: out[name] for name in self._terms if name in out.keys()}
        total = sum(terms.values())
        extras = {name: out[name].detach() for name in ("entropy", "alpha", "alpha_prime") if name in out.keys()}
        return total, {**terms, **extras}  # type: ignore[return-value]

    def _learning_rates(self) -> dict[str, float]:
        base = self._current_learning_rate()
        return {
            "actor": self._actor_learning_rate(),
            "qvalue": base,
            "value": base,
            "alpha": getattr(self, "alpha_learning_rate", 0.0),
        }

    def _actor_learning_rate(self) -> float:
        return self.actor_learning_rate

    # One update of every network per step: torchrl's loss terms, each network's own Adam step (at its own
    # learning rate, clipped on its own), then the target Q-functions' soft update (``tau``).
    def _apply_learning_rates(self, rates: dict[str, float]) -> None:
        for name, optimizer in self.policy.optimizer.optimizers.items():
            for group in optimizer.param_groups:
                group["lr"] = rates[name]

    def _logged_learning_rates(self, rates: dict[str, float]) -> dict[str, float]:
        return {"learning_rate": rates["qvalue"], "actor_learning_rate": rates["actor"]}

    def _clip_gradients(self) -> None:
        if self.max_grad_norm is not None:
            for params in self.policy._network_parameters().values():
                th.nn.utils.clip_grad_norm_(params, self.max_grad_norm)

    def _after_update(self) -> None:
        self._target_update.step()

    # ------------------------------------------------------------------ acting
    def predict(  # type: ignore[override]
        self,
        observation: np.ndarray,
        state: Any = None,
        episode_start: np.ndarray | None = None,
        deterministic: bool = True,
        reward: Any = None,
    ) -> tuple[np.ndarray, None]:
        """Actions for one observation or a batch (the policy's mode when ``deterministic``); ``state`` stays None."""
        with th.no_grad():
            return self._predict_memoryless(observation, lambda obs: self.policy(obs, deterministic=deterministic))

    def q_value(self, observation: np.ndarray, action: np.ndarray) -> np.ndarray:
        """``min_i Q_i(s, a)`` for env-unit actions, in the training rewards' units."""
        obs, single = self._check_observation(observation)
        low, high = self.action_space.low, self.action_space.high
        scaled = (2.0 * (np.asarray(action, dtype=np.float32).reshape(len(obs), -1) - low) / (high - low) - 1.0).astype(
            np.float32
        )
        with th.no_grad():
            values = (
                self.policy.q_values(th.from_numpy(obs).to(self.device), th.from_numpy(scaled).to(self.device))
                .cpu()
                .numpy()
            )
        return values[0] if single else values

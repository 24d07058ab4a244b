"""``OfflineAlgorithm``: a Stable-Baselines3 ``BaseAlgorithm`` trained from a dataset, not an env.

It keeps SB3's contracts (``learn`` / ``predict`` / ``save`` / ``load``, callbacks, the logger, the
progress bar) and changes what offline training must change:

- the spaces come from the dataset when no env is given (``BaseAlgorithm`` only reads them from an env);
- a "timestep" is one gradient update, so ``learn(total_timesteps)`` counts updates and callbacks fire
  once per update;
- the model file holds JSON and tensors only: spaces, schedules and settings are written as plain data
  and ``load`` never unpickles, unless the caller opts in for a file made by other SB3 tools (the file
  format and its checks are :mod:`sb3_modt.common.save_util`'s).

Subclasses supply the policy and the loss: ``_make_policy()`` and ``_loss_terms(batch)``.
"""

from __future__ import annotations

import io
import json
import pathlib
import re
import time
import warnings
from collections import defaultdict, deque
from collections.abc import Callable
from typing import Any, ClassVar, TypeVar, cast

import numpy as np
import stable_baselines3
import torch as th
from gymnasium import spaces
from stable_baselines3.common.base_class import BaseAlgorithm, maybe_make_env
from stable_baselines3.common.callbacks import BaseCallback, CallbackList, StopTrainingOnMaxEpisodes
from stable_baselines3.common.policies import BasePolicy
from stable_baselines3.common.preprocessing import is_image_space
from stable_baselines3.common.type_aliases import GymEnv, MaybeCallback
from stable_baselines3.common.utils import configure_logger, get_system_info
from stable_baselines3.common.vec_env import VecEnv

from sb3_modt.common.actions import ActionCoding
from sb3_modt.common.extractors import channel_first, features_extractor_kwargs_json
from sb3_modt.common.objectives import MEASURE_PREFIXES
from sb3_modt.common.observations import SUPPORTED_OBSERVATIONS, ObservationCoding, Observations
from sb3_modt.common.save_util import (
    FORMAT_VERSION,
    make_lr_schedule,
    package_version,
    read_model,
    space_from_json,
    space_to_json,
    tensor_bytes,
    write_model,
)
from sb3_modt.common.signatures import constructor_parameters
from sb3_modt.data.dataset import TrajectoryDataset, WindowBatch, WindowSampler

SelfOfflineAlgorithm = TypeVar("SelfOfflineAlgorithm", bound="OfflineAlgorithm")

PRECISIONS = ("fp32", "bf16")


def native_cpu_bf16() -> bool:
    """Whether this CPU has bf16 instructions (AVX-512 BF16 or AMX), without which bf16 is emulated."""
    return bool(th.cpu._is_avx512_bf16_supported() or th.cpu._is_amx_tile_supported())


class _UpdateCounterEnv:
    """Stands in for ``training_env`` while ``learn`` runs: one callback step is one update (``num_envs = 1``),
    however many envs the model's evaluation env has; other attributes are the evaluation env's."""

    num_envs = 1

    def __init__(self, env: VecEnv | None = None) -> None:
        self._env = env

    def __getattr__(self, name: str) -> Any:
        env = self.__dict__.get("_env")
        if env is None or name.startswith("__"):
            raise AttributeError(
                f"training_env: offline training steps no env, and this model has none attached (no {name!r})"
            )
        return getattr(env, name)


def _callback_tree(callback: Any) -> list[Any]:
    """``callback`` and every callback nested in it (lists, and the children of event callbacks)."""
    if callback is None:
        return []
    if isinstance(callback, (list, tuple)):
        return [c for item in callback for c in _callback_tree(item)]
    found = [callback]
    if isinstance(callback, CallbackList):
        found += _callback_tree(callback.callbacks)
    for child in ("callback", "callback_on_new_best", "callback_after_eval"):
        nested = getattr(callback, child, None)
        if isinstance(nested, BaseCallback):
            found += _callback_tree(nested)
    return found


def _refuse_episode_callbacks(callback: MaybeCallback) -> None:
    """Offline training steps no env, so a callback that counts episodes would never see one."""
    for item in _callback_tree(callback):
        if isinstance(item, StopTrainingOnMaxEpisodes):
            raise ValueError(
                "callback: StopTrainingOnMaxEpisodes counts env episodes, and offline training has none (a step "
                "is one gradient update); set the number of updates with learn(total_timesteps=...), or stop "
                "on evaluations with EvalCallback(callback_after_eval=StopTrainingOnNoModelImprovement(...))"
            )


# The action spaces an algorithm can be given, and how check_spaces names each in its messages.
ACTION_SPACES: tuple[type[spaces.Space], ...] = (spaces.Box, spaces.Discrete, spaces.MultiDiscrete)
# The kinds of observations (sb3_modt.common.observations) an algorithm can be given.
OBSERVATION_KINDS = ("vector", "image", "dict")
_ACTION_NAMES = {spaces.Box: "Box (finite bounds)", spaces.Discrete: "Discrete", spaces.MultiDiscrete: "MultiDiscrete"}


def check_spaces(
    where: str,
    observation_space: spaces.Space,
    action_space: spaces.Space,
    algorithm: str = "sb3-modt",
    supported_actions: tuple[type[spaces.Space], ...] = ACTION_SPACES,
    refusal: str = "",
    observation_kinds: tuple[str, ...] = OBSERVATION_KINDS,
) -> None:
    """Refuse, naming the space and listing what is supported, what ``algorithm`` cannot train on: the observations
    of ``observation_kinds`` (:mod:`sb3_modt.common.observations`: flat Box vectors, frames, Dicts of them) and the
    actions of ``supported_actions`` (Box with finite bounds, Discrete, MultiDiscrete with a flat ``nvec``);
    ``refusal`` says why a kind of :data:`ACTION_SPACES` is left out."""
    kinds = [_ACTION_NAMES[kind] for kind in supported_actions]
    actions = kinds[0] if len(kinds) == 1 else f"{', '.join(kinds[:-1])} or {kinds[-1]}"
    observations = SUPPORTED_OBSERVATIONS if len(observation_kinds) > 1 else "flat Box (shape (n,))"
    supported = f"{algorithm} supports {observations} observations and {actions} actions"
    try:
        kind = ObservationCoding.from_space(observation_space).kind
    except ValueError:
        raise ValueError(f"{where}: observation space {observation_space} is not supported; {supported}") from None
    if kind not in observation_kinds:
        why = f" by {algorithm} (its networks take flat vectors)" if kind != "vector" else ""
        raise ValueError(f"{where}: observation space {observation_space} is not supported{why}; {supported}")
    if not isinstance(action_space, supported_actions):
        why = f" by {algorithm} ({refusal})" if refusal and isinstance(action_space, ACTION_SPACES) else ""
        raise ValueError(f"{where}: action space {action_space} is not supported{why}; {supported}")
    try:
        ActionCoding.from_space(action_space)
    except ValueError as error:
        raise ValueError(f"{where}: {str(error).partition('; supported')[0]}; {supported}") from error


def spaces_match(mine: spaces.Space, theirs: spaces.Space) -> bool:
    """Whether two spaces are the same as a user means it: same kind, shape and (Box) bounds, whatever the
    dtype (Gymnasium's MuJoCo envs declare float64 observations, datasets hold float32); an SB3 image in the
    other channel order matches (SB3's ``VecTransposeImage`` of a channel-last env), a Dict key by key."""
    if isinstance(mine, spaces.Dict) and isinstance(theirs, spaces.Dict):
        return list(mine.spaces) == list(theirs.spaces) and all(
            spaces_match(mine[key], theirs[key]) for key in mine.spaces
        )
    if isinstance(mine, spaces.Box) and isinstance(theirs, spaces.Box) and mine.shape != theirs.shape:
        same_frames = channel_first(mine).shape == channel_first(theirs).shape
        return is_image_space(mine) and is_image_space(theirs) and same_frames
    if type(mine) is not type(theirs) or mine.shape != theirs.shape:
        return False
    if isinstance(mine, spaces.Box):
        assert isinstance(theirs, spaces.Box)
        return all(
            np.allclose(np.asarray(a, dtype=np.float64), b, rtol=1e-6, atol=0)
            for a, b in ((mine.low, theirs.low), (mine.high, theirs.high))
        )
    return mine == theirs


# ---------------------------------------------------------------------- the algorithm
class OfflineAlgorithm(BaseAlgorithm):
    """Base of every sb3-modt algorithm: spaces from the data, an update loop, JSON-only model files.

    :param policy: the policy class or its alias
    :param env: optional evaluation env (its spaces must match the dataset's)
    :param dataset: the offline trajectories; needed to train, not to act
    :param learning_rate: a float, or ``"lin_<x>"`` for a linear decay to 0
    :param batch_size: windows per update
    :param warmup_steps: linear learning-rate warmup, in updates
    :param weight_decay: optimizer weight decay
    :param max_grad_norm: gradient-norm clip
    :param precision: ``"fp32"`` or ``"bf16"`` (on CPUs with AVX-512 BF16 / AMX, or CUDA): training runs
        under bf16 autocast; the transformer algorithms also ``predict`` on a bf16 copy of the weights
        (refreshed when they change; ``model.precision = "fp32"`` acts in fp32 after bf16 training)
    :param policy_kwargs: keyword arguments of the policy
    :param tensorboard_log: tensorboard folder, or None
    :param verbose: 0 silent, 1 training information
    :param seed: seed of the parameters, the sampler and dropout
    :param device: ``"auto"``, ``"cpu"``, ``"cuda"``...
    :param _init_setup_model: build the networks now (``load`` builds them itself)
    """

    policy: BasePolicy
    observation_space: spaces.Space
    action_space: spaces.Box | spaces.Discrete | spaces.MultiDiscrete
    # The action spaces this algorithm trains on (SB3's supported_action_spaces), and why it refuses the other
    # kinds of ACTION_SPACES: check_spaces refuses the rest at construction, naming the space.
    supported_action_spaces: ClassVar[tuple[type[spaces.Space], ...]] = ACTION_SPACES
    action_space_refusal: ClassVar[str] = ""
    # The kinds of observations it trains on (sb3_modt.common.observations): flat vectors, frames, Dicts.
    observation_kinds: ClassVar[tuple[str, ...]] = OBSERVATION_KINDS
    # Settings added after a release with a new default, and the value files written before hold.
    _settings_of_older_files: ClassVar[dict[str, Any]] = {}
    # Updates between two measures of each objective's gradient norm (0: never; multi-objective algorithms).
    grad_norm_interval: int = 0
    # Names of the constructor arguments that are not settings (not written to the model file).
    _not_settings: ClassVar[tuple[str, ...]] = (
        "self", "policy", "env", "dataset", "device", "_init_setup_model", "tensorboard_log", "verbose",
        "policy_kwargs",
    )  # fmt: skip

    def __init__(
        self,
        policy: str | type,
        env: GymEnv | str | None = None,
        dataset: TrajectoryDataset | None = None,
        learning_rate: float | str = 1e-4,
        batch_size: int = 256,
        warmup_steps: int = 10_000,
        weight_decay: float = 1e-3,
        max_grad_norm: float = 0.25,
        precision: str = "fp32",
        policy_kwargs: dict[str, Any] | None = None,
        tensorboard_log: str | None = None,
        verbose: int = 0,
        seed: int | None = None,
        device: th.device | str = "auto",
        _init_setup_model: bool = True,
    ) -> None:
        if isinstance(env, str):  # made here, as SB3 would make it, so that its spaces are checked first
            env = maybe_make_env(env, verbose)
        if env is not None:  # before SB3 wraps it (image transpose, its asserts)
            self._check_spaces("env", env.observation_space, env.action_space)
        super().__init__(
            policy=policy,  # type: ignore[arg-type]
            env=env,
            learning_rate=learning_rate,  # type: ignore[arg-type]
            policy_kwargs=policy_kwargs,
            tensorboard_log=tensorboard_log,
            verbose=verbose,
            device=device,
            support_multi_env=True,
            seed=seed,
            supported_action_spaces=self.supported_action_spaces,
        )
        if precision not in PRECISIONS:
            raise ValueError(f"precision: {precision!r} is not one of {PRECISIONS}")
        self.dataset = dataset
        self.batch_size = batch_size
        self.warmup_steps = warmup_steps
        self.weight_decay = weight_decay
        self.max_grad_norm = max_grad_norm
        self.precision = precision
        if precision == "bf16" and self.device.type == "cpu" and not native_cpu_bf16():
            warnings.warn(
                "precision='bf16' on a CPU without bf16 instructions (AVX-512 BF16 or AMX): its matrix products "
                "are emulated, slower than fp32 (predict about 5x on a Zen 2 EPYC; README, Performance)",
                UserWarning,
                stacklevel=2,
            )
        self.dataset_info: dict[str, Any] = {}
        self.sampler: WindowSampler | None = None
        if dataset is not None:
            self._adopt_dataset(dataset)
        elif env is None and _init_setup_model:
            raise ValueError("dataset: give a dataset (to train) or an env (to act), got neither")

    # ------------------------------------------------------------------ set-up
    @classmethod
    def _check_spaces(cls, where: str, observation_space: spaces.Space, action_space: spaces.Space) -> None:
        """:func:`check_spaces` with this algorithm's supported action spaces and its reason for the others."""
        check_spaces(
            where, observation_space, action_space, cls.__name__, cls.supported_action_spaces, cls.action_space_refusal,
            cls.observation_kinds,
        )  # fmt: skip

    def _adopt_dataset(self, dataset: TrajectoryDataset) -> None:
        if not isinstance(dataset, TrajectoryDataset):
            raise ValueError(f"dataset: expected a TrajectoryDataset, got {type(dataset).__name__}")
        self._check_spaces("dataset", dataset.observation_space, dataset.action_space)
        dataset = self._select_training_data(dataset)
        # The spaces the data must fit: the env's, or those of a model already built (loaded, or given data before).
        holder = "the env's" if self.env is not None else "the model's"
        fitted = self.env if self.env is not None else self if getattr(self, "observation_space", None) else None
        if fitted is not None:
            if isinstance(fitted.observation_space, spaces.Dict) or isinstance(dataset.observation_space, spaces.Dict):
                if not spaces_match(fitted.observation_space, dataset.observation_space):
                    raise ValueError(
                        f"dataset: observation space {dataset.observation_space} of dataset {dataset.name!r} does not "
                        f"match {holder} {fitted.observation_space}"
                    )
            for what, space, data_space in (
                ("observation", fitted.observation_space, dataset.observation_space),
                ("action", fitted.action_space, dataset.action_space),
            ):
                if space.shape != data_space.shape and not (what == "observation" and spaces_match(space, data_space)):
                    raise ValueError(
                        f"dataset: {what} shape {data_space.shape} of dataset {dataset.name!r} does not match "
                        f"{holder} {what} shape {space.shape}"
                    )
        if self.env is not None:
            action_space = self.env.action_space
        elif fitted is not None:
            action_space = self.action_space
        else:
            action_space = dataset.action_space
            self.observation_space = dataset.observation_space
            self.action_space = action_space
            self.n_envs = 1
        self.dataset_info = {
            "name": dataset.name,
            "env_id": dataset.env_id,
            "ref_min_score": dataset.ref_min_score,
            "ref_max_score": dataset.ref_max_score,
        }
        data_space = dataset.action_space
        if type(data_space) is not type(action_space):
            raise ValueError(
                f"dataset: action space {data_space} of dataset {dataset.name!r} is not of the kind of {holder} "
                f"{action_space}"
            )
        if isinstance(data_space, spaces.Box):
            box = cast(spaces.Box, action_space)
            if not (np.allclose(data_space.low, box.low) and np.allclose(data_space.high, box.high)):
                raise ValueError(
                    f"dataset: action bounds [{data_space.low.tolist()}, "
                    f"{data_space.high.tolist()}] of dataset {dataset.name!r} differ from {holder} "
                    f"[{box.low.tolist()}, {box.high.tolist()}]"
                )
        elif data_space != action_space:
            raise ValueError(f"dataset: action space {data_space} of dataset {dataset.name!r} differs from {holder} "
                             f"{action_space}")  # fmt: skip
        self.dataset = dataset

    @property
    def compute_dtype(self) -> th.dtype:
        """``torch.bfloat16`` when ``precision="bf16"``: training autocasts to it, ``predict`` acts on bf16 weights."""
        return th.bfloat16 if self.precision == "bf16" else th.float32

    @property
    def env_id(self) -> str | None:
        if self.env is not None and self.env.get_attr("spec")[0] is not None:
            return self.env.get_attr("spec")[0].id
        return self.dataset_info.get("env_id")

    def _setup_model(self) -> None:
        self.lr_schedule = make_lr_schedule(self.learning_rate)
        self.set_random_seed(self.seed)
        self.policy = self._make_policy().to(self.device)
        self._torch_rng_state = th.get_rng_state()
        for group in self.policy.optimizer.param_groups:
            group["weight_decay"] = self.weight_decay
        if self.dataset is not None:
            self.sampler = self._make_sampler(self.dataset)

    def set_random_seed(self, seed: int | None = None) -> None:
        """Seed Python, NumPy, torch and the env as SB3 does, and this model's own random streams.

        The window sampler's generator and the torch state that dropout draws from belong to the model
        (so that two models in one process do not disturb each other); they are reseeded too, so that a
        call after construction changes what training does from then on. The parameters already built
        are left as they are.
        """
        super().set_random_seed(seed)
        if seed is None:
            return
        self.seed = seed
        sampler = getattr(self, "sampler", None)
        if sampler is not None:
            sampler.rng = np.random.default_rng(seed)
        self._pending_sampler_rng = None  # a loaded sampler position gives way to the new seed
        if hasattr(self, "_torch_rng_state"):
            self._torch_rng_state = th.get_rng_state()  # just seeded with `seed`

    def _make_policy(self) -> BasePolicy:
        raise NotImplementedError

    def _policy_kwargs_with_data(self) -> dict[str, Any]:
        """``policy_kwargs``, plus the dataset's observation mean and std (for the policy's normalization)
        where they do not set them."""
        kwargs = dict(self.policy_kwargs)
        if self.dataset is not None and self.dataset.state_mean is not None:  # flat vectors only
            kwargs.setdefault("state_mean", self.dataset.state_mean)
            kwargs.setdefault("state_std", self.dataset.state_std)
        return kwargs

    def _select_training_data(self, dataset: TrajectoryDataset) -> TrajectoryDataset:
        """The part of ``dataset`` this algorithm trains on: all of it (%BC keeps its top fraction).

        Applied wherever a dataset is attached (constructor, ``load(dataset=...)``, ``set_dataset``), so a
        loaded model trains on the same data as the one that was saved.
        """
        return dataset

    def _make_sampler(self, dataset: TrajectoryDataset) -> WindowSampler:
        return WindowSampler(dataset, context_len=1, seed=self.seed, with_next_observations=False)

    def _loss_terms(self, batch: dict[str, th.Tensor]) -> tuple[th.Tensor, dict[str, th.Tensor]]:
        """The weighted total loss and its named terms for one batch."""
        raise NotImplementedError

    def set_dataset(self, dataset: TrajectoryDataset) -> None:
        """Attach (or replace) the training data, e.g. after ``load`` to continue training."""
        self._adopt_dataset(dataset)
        assert self.dataset is not None  # the adopted one (BC's top fraction)
        self.sampler = self._make_sampler(self.dataset)
        self._restore_sampler_rng()  # a model loaded without data continues where its sampler stopped

    # ------------------------------------------------------------------ training
    def _current_learning_rate(self) -> float:
        warmup = min(1.0, (self._n_updates + 1) / self.warmup_steps) if self.warmup_steps > 0 else 1.0
        return self.lr_schedule(self._current_progress_remaining) * warmup

    def _batch_to_tensors(self, batch: WindowBatch) -> dict[str, Any]:
        """The batch's arrays as tensors on the device (a Dict observation's: a dict of them, key by key)."""
        move = lambda array: th.from_numpy(array).to(self.device, non_blocking=True)  # noqa: E731
        return {
            key: {name: move(array) for name, array in value.items()} if isinstance(value, dict) else move(value)
            for key, value in vars(batch).items()
            if value is not None
        }

    def train(self, gradient_steps: int = 1) -> dict[str, float]:
        """Run ``gradient_steps`` updates (no callbacks); returns the mean of each loss term, the learning
        rate(s), and where the last ``grad_norm_interval`` measure fell in these updates, its values
        (:data:`~sb3_modt.common.objectives.MEASURE_PREFIXES`)."""
        if self.sampler is None:
            raise ValueError("dataset: this model has no dataset to train on; pass dataset= or call set_dataset()")
        # Dropout draws from the model's own torch generator state, so that two models in one process
        # (or a model saved and loaded mid-run) follow the same random stream as one run alone.
        with th.random.fork_rng(devices=[]):
            th.set_rng_state(self._torch_rng_state)
            means = self._train(gradient_steps)
            self._torch_rng_state = th.get_rng_state()
        return means

    def _train(self, gradient_steps: int) -> dict[str, float]:
        self.policy.set_training_mode(True)
        totals: dict[str, float] = defaultdict(float)
        autocast = th.autocast(device_type=self.device.type, dtype=th.bfloat16, enabled=self.precision == "bf16")
        rates = self._learning_rates()
        measures: dict[str, float] = {}
        for _ in range(gradient_steps):
            rates = self._learning_rates()
            self._apply_learning_rates(rates)
            batch = self._batch_to_tensors(self.sampler.sample(self.batch_size))  # type: ignore[union-attr]
            with autocast:
                loss, terms = self._loss_terms(batch)
            if not th.isfinite(loss):
                bad = [name for name, value in terms.items() if not th.isfinite(value)]
                raise FloatingPointError(
                    f"non-finite loss at update {self._n_updates + 1}: term(s) {bad or ['loss']} "
                    f"({ {k: float(v) for k, v in terms.items()} }); no weight was changed"
                )
            if self.grad_norm_interval and (self._n_updates + 1) % self.grad_norm_interval == 0 and len(terms) > 1:
                measures = self.gradient_measures(terms)
            self.policy.optimizer.zero_grad(set_to_none=True)
            self._backward(loss, terms)
            self._clip_gradients()
            self.policy.optimizer.step()
            self._after_update()
            self._n_updates += 1
            totals["loss"] += float(loss.detach())
            for name, value in terms.items():
                totals[name] += float(value.detach())
        means = {name: value / max(gradient_steps, 1) for name, value in totals.items()}
        means.update(self._logged_learning_rates(rates))
        return {**means, **measures}

    # The update's steps that an algorithm with several optimizers or target networks changes.
    def _learning_rates(self) -> dict[str, float]:
        """The learning rate of each optimizer for the next update."""
        return {"learning_rate": self._current_learning_rate()}

    def _apply_learning_rates(self, rates: dict[str, float]) -> None:
        for group in self.policy.optimizer.param_groups:
            group["lr"] = rates["learning_rate"]

    def _logged_learning_rates(self, rates: dict[str, float]) -> dict[str, float]:
        """What ``train`` reports of ``rates`` (``train/learning_rate``...)."""
        return rates

    def _clip_gradients(self) -> None:
        th.nn.utils.clip_grad_norm_(self.policy.parameters(), self.max_grad_norm)

    def _after_update(self) -> None:
        """Called after each optimizer step (target networks' updates)."""

    def _setup_learn(
        self,
        total_timesteps: int,
        callback: MaybeCallback = None,
        reset_num_timesteps: bool = True,
        tb_log_name: str | None = None,
        progress_bar: bool = False,
        online: bool = False,
    ) -> tuple[int, BaseCallback]:
        """SB3's set-up without the env reset: offline training never steps an env.

        The tensorboard run folder is ``<algorithm>_<n>`` (``MODT_1``) as SB3's algorithms name theirs, unless
        ``learn`` is given a ``tb_log_name`` (``"run"`` gives ``run_1``). ``online`` (``learn_online``: the
        rollouts step ``self.env``) keeps SB3's episode statistics and gives the callbacks the real env.
        """
        if tb_log_name is None:
            tb_log_name = type(self).__name__ + ("_online" if online else "")
        self.start_time = time.time_ns()
        if online and (reset_num_timesteps or self.ep_info_buffer is None):
            self.ep_info_buffer = deque(maxlen=self._stats_window_size)
            self.ep_success_buffer = deque(maxlen=self._stats_window_size)
        if reset_num_timesteps:
            self.num_timesteps = 0
        else:
            total_timesteps += self.num_timesteps
        self._total_timesteps = total_timesteps
        self._num_timesteps_at_start = self.num_timesteps
        if not self._custom_logger:
            self._logger = configure_logger(self.verbose, self.tensorboard_log, tb_log_name, reset_num_timesteps)
        if online:  # one callback call per env step, num_envs steps each, as in SB3's online algorithms
            self._learning = False
            return total_timesteps, self._init_callback(callback, progress_bar)
        _refuse_episode_callbacks(callback)
        self._learning = True
        with warnings.catch_warnings():
            # EvalCallback compares the training env's type with its eval env's; offline training has no
            # training env (a stand-in counts the updates), so the warning would fire on every offline run.
            warnings.filterwarnings("ignore", message="Training and eval env are not of the same type")
            callback = self._init_callback(callback, progress_bar)
        return total_timesteps, callback

    def learn(
        self: SelfOfflineAlgorithm,
        total_timesteps: int,
        callback: MaybeCallback = None,
        log_interval: int | None = 100,
        tb_log_name: str | None = None,
        reset_num_timesteps: bool = True,
        progress_bar: bool = False,
    ) -> SelfOfflineAlgorithm:
        """Train for ``total_timesteps`` gradient updates.

        :param total_timesteps: number of gradient updates
        :param callback: SB3 callback(s), called once per update
        :param log_interval: updates between two logger dumps
        :param tb_log_name: name of the tensorboard run (default: the algorithm's, as SB3's ``MODT_1``)
        :param reset_num_timesteps: False continues the step count and the learning-rate schedule
        :param progress_bar: show a progress bar over updates

        Process-wide settings are left to the caller: the ``sb3-modt`` commands and the benchmark workers
        call :func:`sb3_modt.common.allocator.keep_freed_memory` (a script may too).
        """
        if self.sampler is None:
            raise ValueError("dataset: this model has no dataset to train on; pass dataset= or call set_dataset()")
        self._learning = False
        total_timesteps, callback = self._setup_learn(
            total_timesteps, callback, reset_num_timesteps, tb_log_name, progress_bar
        )
        callback.on_training_start(locals(), globals())
        window: dict[str, float] = defaultdict(float)
        measures: dict[str, float] = {}  # the last gradient measure of the window, logged as measured
        window_start, window_updates = time.perf_counter(), 0
        while self.num_timesteps < total_timesteps:
            self._update_current_progress_remaining(self.num_timesteps, total_timesteps)
            for name, value in self.train(1).items():
                if name.startswith(MEASURE_PREFIXES):
                    measures[name] = value
                else:
                    window[name] += value
            self.num_timesteps += 1
            window_updates += 1
            callback.update_locals(locals())
            if not callback.on_step():
                break
            if log_interval and log_interval > 0 and self.num_timesteps % log_interval == 0:
                elapsed = time.perf_counter() - window_start
                self._dump_logs(window, window_updates, elapsed, measures)
                window, window_start, window_updates = defaultdict(float), time.perf_counter(), 0
                measures = {}
        callback.on_training_end()
        self._learning = False
        return self

    def set_env(self, env: GymEnv, force_reset: bool = True) -> None:
        """Attach ``env`` (as SB3's ``set_env``), its spaces compared by kind, shape and bounds, not dtype; any
        number of envs (``predict`` acts on any batch)."""
        env = self._wrap_env(env, self.verbose)  # type: ignore[arg-type]
        self._check_env_spaces(env)
        self.n_envs, self.env = env.num_envs, env
        if force_reset:
            self._last_obs = None  # type: ignore[assignment]

    def get_env(self) -> VecEnv | None:
        """The env; while ``learn`` runs, a stand-in with ``num_envs = 1`` (its other attributes are the env's)
        so that SB3 callbacks (progress bar, checkpoints, evaluations) count one step per gradient update,
        not one per evaluation env."""
        if getattr(self, "_learning", False):
            return cast(VecEnv, _UpdateCounterEnv(self.env))  # a VecEnv to the callbacks
        return self.env

    def _backward(self, loss: th.Tensor, terms: dict[str, th.Tensor]) -> None:
        """Fill the parameters' gradients for one update (multi-objective algorithms may combine the terms')."""
        loss.backward()

    def gradient_measures(self, terms: dict[str, th.Tensor]) -> dict[str, float]:
        """The gradient diagnostics logged below ``train/`` (multi-objective algorithms)."""
        raise NotImplementedError(f"{type(self).__name__} has a single objective")

    def _dump_logs(
        self, window: dict[str, float], updates: int, elapsed: float, measures: dict[str, float] | None = None
    ) -> None:
        for name, value in window.items():
            self.logger.record(f"train/{name}", value / max(updates, 1))
        for name, value in (measures or {}).items():
            self.logger.record(f"train/{name}", value)
        self.logger.record("train/n_updates", self._n_updates)
        self.logger.record("time/updates_per_s", updates / max(elapsed, 1e-9))
        self.logger.record("time/total_timesteps", self.num_timesteps, exclude="tensorboard")
        self.logger.dump(step=self.num_timesteps)

    # ------------------------------------------------------------------ inference helpers
    def _check_observation(self, observation: Any) -> tuple[Observations, bool]:
        """As float32 (n, obs_dim) (frames: (n, *shape) in their dtype; a Dict: each key's), and whether a single
        observation was given (:meth:`ObservationCoding.check`)."""
        coding = self.__dict__.get("_observation_coding")
        if coding is None or coding[0] is not self.observation_space:
            coding = (self.observation_space, ObservationCoding.from_space(self.observation_space))
            self.__dict__["_observation_coding"] = coding
        return coding[1].check(observation)  # type: ignore[no-any-return]

    def _observation_tensors(self, obs: Observations) -> th.Tensor | dict[str, th.Tensor]:
        """Checked observations (:meth:`_check_observation`) as tensors on the model's device."""
        if isinstance(obs, dict):
            return {key: th.from_numpy(array).to(self.device) for key, array in obs.items()}
        return th.from_numpy(obs).to(self.device)

    def _predict_memoryless(self, observation: Any, act: Callable[[Any], th.Tensor]) -> tuple[np.ndarray, None]:
        """``predict`` of a policy without context: ``act`` maps observations (n, obs_dim) to coded actions (in
        ``[-1, 1]``, or one-hot: :mod:`sb3_modt.common.actions`)."""
        obs, single = self._check_observation(observation)
        if self.policy.training:  # a walk over every module: not on each call
            self.policy.set_training_mode(False)
        scaled = act(self._observation_tensors(obs)).cpu().numpy()
        actions = self._unscale_action(scaled)
        return (actions[0] if single else actions), None

    def _unscale_action(self, scaled: np.ndarray) -> np.ndarray:
        """The network's coded actions (n, act_dim) as the env's (:meth:`ActionCoding.decode`)."""
        coding: ActionCoding = self.policy.action_coding  # type: ignore[assignment]
        return coding.decode(scaled)

    # ------------------------------------------------------------------ save / load
    def _settings(self) -> dict[str, Any]:
        """The constructor's arguments as this model holds them, for the model file (plain data)."""
        settings = {}
        for name in constructor_parameters(type(self)):
            if name in self._not_settings or name.startswith("_") or not hasattr(self, name):
                continue
            value = getattr(self, name)
            if isinstance(value, tuple):
                value = list(value)
            settings[name] = value
        return settings

    def _json_data(self) -> dict[str, Any]:
        policy_kwargs = features_extractor_kwargs_json(dict(self.policy_kwargs))
        for key in ("state_mean", "state_std"):
            policy_kwargs.pop(key, None)  # restored from the policy's buffers
        data = {
            "format": "sb3-modt",
            "format_version": FORMAT_VERSION,
            "algorithm": type(self).__name__,
            "sb3_modt_version": package_version(),
            "policy_class": next(
                (alias for alias, cls in self.policy_aliases.items() if cls is self.policy_class),
                self.policy_class.__name__,
            ),
            "settings": self._settings(),
            "policy_kwargs": policy_kwargs,
            "observation_space": space_to_json(self.observation_space),
            "action_space": space_to_json(self.action_space),
            "num_timesteps": int(self.num_timesteps),
            "n_updates": int(self._n_updates),
            "dataset_info": self.dataset_info,
            "sampler_rng": (
                self.sampler.rng.bit_generator.state if self.sampler else getattr(self, "_pending_sampler_rng", None)
            ),
        }
        try:
            json.dumps(data)
        except TypeError as error:
            raise ValueError(
                f"save: a setting cannot be written as plain data ({error}); settings={data['settings']}"
            ) from error
        return data

    def save(  # type: ignore[override]
        self, path: str | pathlib.Path | io.BufferedIOBase, include_optimizer: bool = True
    ) -> None:
        """Write the model as a zip of JSON and tensors (SB3's layout); atomically when ``path`` is a file.

        :param path: file path (``.zip`` is added when missing) or a writable binary file object
        :param include_optimizer: also store the optimizer and the RNG states (the sampler's state is always
            stored), so that ``learn(..., reset_num_timesteps=False)`` after ``load`` continues exactly, as
            after SB3's own files (which always hold the optimizer; SB3's ``CheckpointCallback`` calls
            ``save(path)``); False writes a smaller file for acting only
        """
        entries = {
            "data": json.dumps(self._json_data(), indent=2).encode(),
            "policy.pth": tensor_bytes(self.policy.state_dict()),
            "_stable_baselines3_version": stable_baselines3.__version__.encode(),
            "system_info.txt": get_system_info(print_info=False)[1].encode(),
        }
        if include_optimizer:
            entries["policy.optimizer.pth"] = tensor_bytes(self.policy.optimizer.state_dict())
            entries["pytorch_variables.pth"] = tensor_bytes({"torch_rng_state": self._torch_rng_state})
        write_model(path, entries)

    @classmethod
    def load(  # type: ignore[override]
        cls: type[SelfOfflineAlgorithm],
        path: str | pathlib.Path | io.BufferedIOBase,
        env: GymEnv | None = None,
        device: th.device | str = "auto",
        dataset: TrajectoryDataset | None = None,
        allow_pickle: bool = False,
        custom_objects: dict[str, Any] | None = None,
        print_system_info: bool = False,
        force_reset: bool = True,
        **kwargs: Any,
    ) -> SelfOfflineAlgorithm:
        """Load a model saved by :meth:`save`; never unpickles unless ``allow_pickle=True``.

        :param path: the zip file
        :param env: optional env to attach (spaces must match)
        :param device: where to put the networks
        :param dataset: optional dataset to continue training on
        :param allow_pickle: accept a file whose ``data`` holds cloudpickled objects (made by plain SB3
            tools) and hand it to SB3's own loader; only for files you trust, loading them can run code
        :param custom_objects: as SB3's: entries that replace the file's own, here its settings (and
            ``policy_kwargs``); names the file does not hold are ignored, as SB3 ignores them
        :param print_system_info: print the system the file was saved on and this one (SB3's)
        :param force_reset: accepted for SB3's tools; offline training never resets an env
        :param kwargs: settings to override
        """
        file = read_model(path, cls.__name__, allow_pickle)
        if file.from_sb3:
            cls._check_sb3_policy(file.data, file.name)
            return super().load(  # type: ignore[misc,no-any-return]
                file.path, env=env, device=device, custom_objects=custom_objects,
                print_system_info=print_system_info, force_reset=force_reset, **kwargs,
            )  # fmt: skip
        name, data, stored = file.name, file.data, file.tensors
        if print_system_info:
            print("== CURRENT SYSTEM INFO ==")
            get_system_info()
            print(f"== SAVED MODEL SYSTEM INFO ==\n{file.system_info or '(not in the file)'}")
        replaced = {key: value for key, value in (custom_objects or {}).items() if key in data["settings"]}
        if custom_objects and "policy_kwargs" in custom_objects:
            data = {**data, "policy_kwargs": custom_objects["policy_kwargs"]}
        try:
            # A file made before a setting existed was made with that setting's behaviour of the time.
            settings = {**cls._settings_of_older_files, **data["settings"], **replaced, **kwargs}
            model = cls(
                policy=data["policy_class"],
                env=env,
                device=device,
                policy_kwargs=data["policy_kwargs"],
                _init_setup_model=False,
                **settings,
            )
            model.observation_space = space_from_json(data["observation_space"])
            model.action_space = space_from_json(data["action_space"])  # type: ignore[assignment]
            if env is None:
                model.n_envs = 1
            else:
                model._check_env_spaces(model.env, name)  # type: ignore[arg-type]
            model.dataset_info = dict(data.get("dataset_info") or {})
            if dataset is not None:
                model._adopt_dataset(dataset)
            model._check_declared_size(stored["policy.pth"], name)
            model._setup_model()
            model.num_timesteps = int(data.get("num_timesteps", 0))
            model._n_updates = int(data.get("n_updates", 0))
        except (KeyError, TypeError, ValueError, AttributeError, AssertionError) as error:
            if name in str(error):
                message = str(error)
            elif str(error).startswith(("dataset:", "env:")):  # the data or env given does not fit the file
                message = f"{name}: {error}"
            else:
                message = f"{name}: incompatible model file ({error!r})"
            raise ValueError(message) from error

        try:
            model.policy.load_state_dict(stored["policy.pth"])
            if "policy.optimizer.pth" in stored:
                model.policy.optimizer.load_state_dict(stored["policy.optimizer.pth"])
            if "pytorch_variables.pth" in stored:
                model._torch_rng_state = stored["pytorch_variables.pth"]["torch_rng_state"].cpu()
        except (RuntimeError, KeyError, ValueError, TypeError, AttributeError, IndexError) as error:
            raise ValueError(
                f"{name}: the stored tensors do not fit a {cls.__name__} with these settings ({error})"
            ) from error
        try:
            model._restore_extra(data)
        except (KeyError, TypeError, ValueError) as error:
            raise ValueError(f"{name}: the stored {type(model).__name__} state is not readable ({error!r})") from error
        # The sampler's position: applied now, or kept until set_dataset() attaches the data.
        model._pending_sampler_rng = data.get("sampler_rng")
        try:
            model._restore_sampler_rng()
        except (TypeError, ValueError, KeyError) as error:
            raise ValueError(f"{name}: the stored sampler state is not a NumPy generator state ({error!r})") from error
        return model

    def set_parameters(
        self,
        load_path_or_dict: str | pathlib.Path | io.BufferedIOBase | dict[str, Any],
        exact_match: bool = True,
        device: th.device | str = "auto",
    ) -> None:
        """Load the weights (and the optimizer's state, where the file holds it) of a file saved by :meth:`save`,
        or of a dict ``{"policy": state_dict, "policy.optimizer": state_dict}`` (SB3's ``get_parameters``).

        :param load_path_or_dict: the zip file, or the dict
        :param exact_match: the policy's state dict must match key for key (``"policy"`` must be given)
        :param device: unused: the weights go where the policy is
        """
        if isinstance(load_path_or_dict, dict):
            params, name = load_path_or_dict, "load_path_or_dict"
        else:
            file = read_model(load_path_or_dict, type(self).__name__)
            if file.from_sb3:
                super().set_parameters(file.path, exact_match=exact_match, device=device)  # type: ignore[arg-type]
                return
            name = file.name
            params = {entry.removesuffix(".pth"): tensors for entry, tensors in file.tensors.items()}
            params.pop("pytorch_variables", None)
        unknown = sorted(set(params) - {"policy", "policy.optimizer"})
        if unknown or (exact_match and "policy" not in params):
            raise ValueError(f"{name}: expected 'policy' and optionally 'policy.optimizer', got {sorted(params)}")
        try:
            if "policy" in params:
                self.policy.load_state_dict(params["policy"], strict=exact_match)
            if "policy.optimizer" in params:
                self.policy.optimizer.load_state_dict(params["policy.optimizer"])
        except (RuntimeError, KeyError, ValueError) as error:
            raise ValueError(f"{name}: the weights do not fit this {type(self).__name__} ({error})") from error

    @classmethod
    def _check_sb3_policy(cls, data: dict[str, Any], name: str) -> None:
        """Refuse a plain SB3 file whose policy is none of this algorithm's (a PPO or SAC model), by name."""
        policy = data.get("policy_class")
        if not isinstance(policy, dict):
            return
        found = re.search(r"<function (\w+)\.__init__", str(policy.get("__init__", "")))
        ours = {alias.__name__ for alias in cls.policy_aliases.values()}
        if found is not None and found.group(1) not in ours:
            raise ValueError(
                f"{name}: this file holds a model with the policy {policy.get('__module__')}.{found.group(1)} (made by "
                f"another SB3 algorithm), not a {cls.__name__}, whose policies are {sorted(ours)}"
            )

    def _restore_extra(self, data: dict[str, Any]) -> None:
        """Restore what a subclass added to :meth:`_json_data` (nothing here)."""

    def _restore_sampler_rng(self) -> None:
        pending = getattr(self, "_pending_sampler_rng", None)
        if self.sampler is not None and pending is not None:
            self.sampler.rng.bit_generator.state = pending
            self._pending_sampler_rng = None

    def _check_declared_size(self, state_dict: dict[str, Any], name: str) -> None:
        """Refuse settings that declare a policy larger than the file's weights, before allocating it.

        The policy is first built on the ``meta`` device (shapes only, no memory), so a file whose settings
        ask for a huge network fails here instead of exhausting memory.
        """
        stored_bytes = sum(t.numel() * t.element_size() for t in state_dict.values() if isinstance(t, th.Tensor))
        self.lr_schedule = make_lr_schedule(self.learning_rate)
        with th.device("meta"):
            declared = sum(t.numel() * t.element_size() for t in self._make_policy().state_dict().values())
        if declared > stored_bytes:
            raise ValueError(
                f"{name}: the settings declare a policy of {declared} bytes of weights, but policy.pth holds only "
                f"{stored_bytes} bytes of tensors; the file is corrupt or its settings were altered"
            )

    def _check_env_spaces(self, env: VecEnv, name: str | None = None) -> None:
        """Refuse ``env`` unless its spaces match the model's by kind, shape and bounds (:func:`spaces_match`);
        ``load(env=...)`` and ``set_env`` share this rule (``name``: the model file, for the message)."""
        for what, mine, theirs in (
            ("observation", self.observation_space, env.observation_space),
            ("action", self.action_space, env.action_space),
        ):
            if not spaces_match(mine, theirs):
                where = f" ({name})" if name else ""
                raise ValueError(f"env: {what} space {theirs} does not match the model's {mine}{where}")

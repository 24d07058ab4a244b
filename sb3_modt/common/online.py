"""Online fine-tuning after offline training: the Online Decision Transformer's procedure.

Zheng, Zhang and Grover, "Online Decision Transformer" (ICML 2022, https://arxiv.org/abs/2202.05607),
read in the paper and written here in this package's terms:

1. a **trajectory buffer** holds the ``buffer_size`` most recent trajectories; before the first rollout
   it is filled with the offline data's best ones (highest return first to stay);
2. each round **rolls out** the stochastic policy (a sample of the action head, not its mode) in the
   env(s), prompted with an online target return, from a seeded reset of every env until
   ``episodes_per_rollout`` episodes end (ODT's rounds: one episode per env by default; an episode still
   running when the round's count is reached is dropped);
3. every collected trajectory enters the buffer **relabelled in hindsight**: its returns-to-go are the
   returns it achieved (the buffer stores rewards; :class:`~sb3_modt.data.TrajectoryDataset` computes
   ``g_t`` from them), never the prompts it was played with;
4. the model then trains ``updates_per_rollout`` updates on windows of the buffer, its action objective
   regularized by the policy's entropy with a learned **temperature** (a dual variable keeping the
   entropy above ``target_entropy``, by default ``-dim(A)``), which the offline objective lacks.

**Exact resume.** Nothing but the rollouts changes while a round collects, and the rollouts draw from
streams of their own (the reset seeds and the action noise), so a model saved at any step of a round
(``CheckpointCallback``) holds everything the round started from: loaded with its buffer
(:meth:`~sb3_modt.MODT.load_replay_buffer`), ``learn_online(..., reset_num_timesteps=False)`` replays
that round from its start and goes on as the uninterrupted run did (on CPU; CUDA's generators are not
saved).

For MO-DT and MO-TRDT the same windows train every objective: the state and return heads learn the
env's own transitions and the achieved returns, and rollouts act as ``return_mode`` says (MO-DT's
default, ``"predicted"``: the next prompt is the return head's prediction, §4.3).
"""

from __future__ import annotations

import base64
import dataclasses
import difflib
import math
import sys
import time
import warnings
from collections import deque
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import torch as th
from gymnasium import spaces

from sb3_modt.common.aux_gradients import AUX_GRADIENTS, SEPARATING
from sb3_modt.data.dataset import TrajectoryDataset
from sb3_modt.files import PathLike, atomic_write


@dataclass
class OnlineSettings:
    """The online phase's settings (ODT's names in brackets; its MuJoCo values as defaults where it gives one).

    :param target_return: the return rollouts are prompted with (ODT's online RTG; default: the model's
        ``target_return``)
    :param buffer_size: trajectories the buffer keeps (ODT's replay size: 1000)
    :param updates_per_rollout: gradient updates after each rollout (ODT: 300)
    :param episodes_per_rollout: episodes a rollout collects over the envs (default: one per env, as ODT's
        rounds do)
    :param init_temperature: the temperature before fine-tuning (ODT: 0.1)
    :param temperature_lr: Adam's learning rate for the log temperature (ODT: 1e-4)
    :param target_entropy: the entropy floor (default ``-dim(A)``, per dimension ``-1`` when the action
        likelihood is averaged over dimensions)
    """

    target_return: float | None = None
    buffer_size: int = 1000
    updates_per_rollout: int = 300
    episodes_per_rollout: int | None = None
    init_temperature: float = 0.1
    temperature_lr: float = 1e-4
    target_entropy: float | None = None

    def __post_init__(self) -> None:
        for name in ("buffer_size", "updates_per_rollout", "episodes_per_rollout"):
            if getattr(self, name) is not None and int(getattr(self, name)) < 1:
                raise ValueError(f"{name}: expected a number >= 1, got {getattr(self, name)}")
        if not self.init_temperature > 0:
            raise ValueError(f"init_temperature: expected a positive number, got {self.init_temperature}")
        if not self.temperature_lr > 0:
            raise ValueError(f"temperature_lr: expected a positive number, got {self.temperature_lr}")


def settings_problem(value: Mapping[str, Any]) -> tuple[str | None, str | None]:
    """``(key, problem)`` of the first thing wrong in a mapping of :class:`OnlineSettings` keywords (a config's
    ``online_kwargs``, a suite's ``online.settings``), else ``(None, None)``."""
    known = [f.name for f in dataclasses.fields(OnlineSettings)]
    for key in value:
        if key not in known:
            close = difflib.get_close_matches(str(key), known, n=1)
            hint = f" (did you mean {close[0]!r}?)" if close else ""
            return str(key), f"unknown online setting{hint}; known: {known}"
    try:
        OnlineSettings(**value)
    except (TypeError, ValueError) as error:
        sub_key, sep, problem = str(error).partition(": ")
        return (sub_key, problem) if sep and sub_key in known else (None, str(error))
    return None, None


def fine_tuning_problem(
    action_head: str, aux_gradient: str, action_space: Any = None, observation_space: Any = None
) -> str | None:
    """Why a transformer with this action head and auxiliary-gradient rule (and ``action_space`` and
    ``observation_space``, where known) cannot fine-tune online, else None: ODT's entropy term needs the
    Gaussian head over Box actions, and it is added to one summed loss; the trajectory buffer holds flat vectors."""
    if observation_space is not None and not (
        isinstance(observation_space, spaces.Box) and len(observation_space.shape) == 1
    ):
        return (
            f"observation_space: online fine-tuning's trajectory buffer holds flat float32 vectors, not "
            f"{observation_space}; train image and Dict observations offline with learn()"
        )
    if action_space is not None and not isinstance(action_space, spaces.Box):
        return (
            f"action_space: online fine-tuning (ODT) needs Box actions, not {action_space}: its entropy bonus and "
            "target entropy are those of a Gaussian over continuous dimensions; train discrete actions offline "
            "with learn()"
        )
    if aux_gradient in SEPARATING:
        supported = ", ".join(repr(rule) for rule in AUX_GRADIENTS if rule not in SEPARATING)
        return (
            f"aux_gradient: {aux_gradient!r} separates the objectives' gradients; online fine-tuning adds "
            f"its entropy term to the summed loss and supports {supported}"
        )
    if action_head != "gaussian":
        return f"action_head: {action_head!r} has no entropy; online fine-tuning (ODT) needs the Gaussian head"
    return None


class TrajectoryBuffer:
    """The ``capacity`` most recent trajectories (dicts of ``observations``, ``actions``, ``rewards``,
    ``terminated`` and optionally ``next_observations``), the oldest dropped first."""

    def __init__(self, capacity: int) -> None:
        if capacity < 1:
            raise ValueError(f"buffer_size: expected a number >= 1, got {capacity}")
        self.trajectories: deque[dict[str, Any]] = deque(maxlen=capacity)

    def __len__(self) -> int:
        return len(self.trajectories)

    @classmethod
    def seeded(cls, dataset: TrajectoryDataset, capacity: int) -> TrajectoryBuffer:
        """A buffer holding ``dataset``'s ``capacity`` highest-return trajectories, the lowest-return one oldest
        (so the first online trajectories replace the worst offline ones)."""
        buffer = cls(capacity)
        best = np.argsort(-dataset.episode_returns.astype(np.float64), kind="stable")[:capacity]
        for index in best[::-1]:
            episode = dataset.episode(int(index))
            buffer.add(
                {
                    "observations": episode.observations,
                    "actions": episode.actions,
                    "rewards": episode.rewards,
                    "terminated": bool(episode.terminated),
                }
            )
        return buffer

    def add(self, trajectory: dict[str, Any]) -> None:
        self.trajectories.append(trajectory)

    def extend(self, trajectories: Iterable[dict[str, Any]]) -> None:
        for trajectory in trajectories:
            self.add(trajectory)

    def save(self, path: PathLike) -> None:
        """Write the trajectories, oldest first, to one ``.npz`` file (atomically)."""
        if not self.trajectories:
            raise ValueError("buffer: there is no trajectory to save")
        trajectories = list(self.trajectories)
        arrays: dict[str, Any] = {
            key: np.concatenate([t[key] for t in trajectories]) for key in ("observations", "actions", "rewards")
        }
        arrays["lengths"] = np.asarray([len(t["rewards"]) for t in trajectories], dtype=np.int64)
        arrays["terminated"] = np.asarray([bool(t.get("terminated", False)) for t in trajectories])
        arrays["capacity"] = np.asarray(self.trajectories.maxlen, dtype=np.int64)
        atomic_write(path, lambda handle: np.savez_compressed(handle, **arrays))

    @classmethod
    def load(cls, path: PathLike) -> TrajectoryBuffer:
        """A buffer as :meth:`save` wrote it."""
        try:
            with np.load(path) as stored:
                arrays = {key: stored[key] for key in stored.files}
        except (OSError, ValueError) as error:
            raise ValueError(f"{path}: cannot read a trajectory buffer ({error})") from error
        needed = {"observations", "actions", "rewards", "lengths", "terminated", "capacity"}
        if not needed <= set(arrays):
            raise ValueError(f"{path}: not a trajectory buffer (missing {sorted(needed - set(arrays))})")
        buffer = cls(int(arrays["capacity"]))
        ends = np.cumsum(arrays["lengths"])
        for start, end, terminated in zip(ends - arrays["lengths"], ends, arrays["terminated"], strict=True):
            buffer.add({key: arrays[key][start:end] for key in ("observations", "actions", "rewards")}
                       | {"terminated": bool(terminated)})  # fmt: skip
        return buffer

    def dataset(self, like: TrajectoryDataset) -> TrajectoryDataset:
        """The buffer as a dataset with ``like``'s spaces, env and reference scores; returns-to-go from the
        stored rewards (hindsight relabelling)."""
        if not self.trajectories:
            raise ValueError("buffer: no trajectory to train on")
        return TrajectoryDataset.from_episodes(
            self.trajectories,
            observation_space=like.observation_space,
            action_space=like.action_space,
            env_id=like.env_id,
            name=f"{like.name}+online",
            ref_min_score=like.ref_min_score,
            ref_max_score=like.ref_max_score,
        )


@dataclass
class Temperature:
    """ODT's learned entropy temperature: ``log T`` trained by Adam to keep the policy's entropy at
    ``target`` or above (the dual of the constraint ``H >= target``)."""

    init: float
    lr: float
    target: float
    log_value: th.Tensor = field(init=False)
    optimizer: th.optim.Adam = field(init=False)

    def __post_init__(self) -> None:
        self.log_value = th.tensor(math.log(self.init), requires_grad=True)
        self.optimizer = th.optim.Adam([self.log_value], lr=self.lr, betas=(0.9, 0.999))

    @property
    def value(self) -> float:
        return float(self.log_value.detach().exp())

    def update(self, entropy: th.Tensor) -> None:
        """One Adam step on ``T * (H - target)``: the temperature rises while the entropy is below the target."""
        loss = self.log_value.exp() * (float(entropy.detach()) - self.target)
        self.optimizer.zero_grad(set_to_none=True)
        loss.backward()
        self.optimizer.step()

    def state(self) -> dict[str, Any]:
        """Plain data for the model file."""
        opt = self.optimizer.state_dict()
        per_param = opt["state"].get(0, {})
        return {
            "init": self.init,
            "lr": self.lr,
            "target": self.target,
            "log_value": float(self.log_value.detach()),
            "adam": {key: float(value) for key, value in per_param.items()},
        }

    @classmethod
    def from_state(cls, state: dict[str, Any]) -> Temperature:
        temperature = cls(float(state["init"]), float(state["lr"]), float(state["target"]))
        with th.no_grad():
            temperature.log_value.fill_(float(state["log_value"]))
        adam = state.get("adam") or {}
        if adam:
            opt = temperature.optimizer.state_dict()
            opt["state"] = {0: {key: th.tensor(value) for key, value in adam.items()}}
            temperature.optimizer.load_state_dict(opt)
        return temperature


def _empty_episode() -> dict[str, list[Any]]:
    return {"observations": [], "actions": [], "rewards": []}


@dataclass
class Rollouts:
    """Rounds of a model's sampled actions in a VecEnv; each round starts from a (seeded) reset of every env."""

    env: Any
    context: Any  # the DecisionContext predict carries; its target return is the online prompt

    def collect(
        self, model: Any, n_episodes: int, on_step: Any, seed: int | None = None, noise: th.Tensor | None = None
    ) -> tuple[list[dict[str, Any]], th.Tensor]:
        """Reset the envs (with ``seed``, as ``VecEnv.seed`` spreads it) and step them until ``n_episodes``
        episodes end, or ``on_step(infos, dones)`` (called after every env step: SB3's callbacks) returns
        False. The actions' noise comes from the torch generator state ``noise`` (default: the global one's)
        and nothing else; returns the finished episodes (actions as the env took them, rewards as achieved)
        and the noise state after the round."""
        n = self.env.num_envs
        if seed is not None:
            self.env.seed(seed)
        observations, rewards = self.env.reset(), np.zeros(n, dtype=np.float32)
        episode_start, running = np.ones(n, dtype=bool), [_empty_episode() for _ in range(n)]
        noise = th.get_rng_state() if noise is None else noise
        finished: list[dict[str, Any]] = []
        while len(finished) < n_episodes:
            with th.random.fork_rng(devices=[]):  # the callbacks' draws do not move the actions' stream
                th.set_rng_state(noise)
                actions, self.context = model.predict(
                    observations, state=self.context, episode_start=episode_start, deterministic=False, reward=rewards
                )
                noise = th.get_rng_state()
            next_observations, step_rewards, dones, infos = self.env.step(actions)
            for i in range(n):
                running[i]["observations"].append(np.asarray(observations[i], dtype=np.float32))
                running[i]["actions"].append(np.asarray(actions[i], dtype=np.float32))
                running[i]["rewards"].append(float(step_rewards[i]))
            for i in map(int, np.flatnonzero(dones)):
                episode = running[i]
                finished.append(
                    {
                        "observations": np.stack(episode["observations"]),
                        "actions": np.stack(episode["actions"]),
                        "rewards": np.asarray(episode["rewards"], dtype=np.float32),
                        "terminated": not bool(infos[i].get("TimeLimit.truncated", False)),
                    }
                )
                running[i] = _empty_episode()
            observations, rewards = next_observations, np.asarray(step_rewards, dtype=np.float32)
            episode_start = np.asarray(dones, dtype=bool)
            if not on_step(infos, dones):
                break
        return finished[:n_episodes], noise


def _tensor_text(tensor: th.Tensor) -> str:
    return base64.b64encode(tensor.numpy().tobytes()).decode()


def _text_tensor(text: str) -> th.Tensor:
    return th.from_numpy(np.frombuffer(base64.b64decode(text), dtype=np.uint8).copy())


@dataclass
class OnlineState:
    """What a model holds while it fine-tunes online. Saved with it: the settings, the temperature, and the
    round in progress as it started (its first env step, the reset seeds' generator and the actions' noise
    state), so that a model saved mid-round resumes at that round's start; the buffer is saved apart
    (:meth:`TrajectoryBuffer.save`)."""

    settings: OnlineSettings
    temperature: Temperature
    seeds: np.random.Generator = field(default_factory=np.random.default_rng)
    noise: th.Tensor = field(default_factory=th.get_rng_state)
    round_start: dict[str, Any] | None = None
    buffer: TrajectoryBuffer | None = None
    rollouts: Rollouts | None = None
    last_entropy: th.Tensor | None = None
    resume_at: int | None = None  # loaded mid-round: the env step the round started at

    def begin_round(self, num_timesteps: int) -> int:
        """Record the round's starting point; returns its reset seed."""
        self.round_start = {
            "num_timesteps": int(num_timesteps),
            "seeds": self.seeds.bit_generator.state,
            "noise": _tensor_text(self.noise),
        }
        return int(self.seeds.integers(2**31 - 1))

    def to_json(self) -> dict[str, Any]:
        return {
            "settings": dataclasses.asdict(self.settings),
            "temperature": self.temperature.state(),
            "round_start": self.round_start,
        }

    @classmethod
    def from_json(cls, data: dict[str, Any]) -> OnlineState:
        state = cls(OnlineSettings(**data["settings"]), Temperature.from_state(data["temperature"]))
        started = data.get("round_start")
        if started is not None:  # go back to the start of the round the model was saved in
            state.seeds.bit_generator.state = started["seeds"]
            state.noise, state.resume_at = _text_tensor(started["noise"]), int(started["num_timesteps"])
        return state


def finetune(
    model: Any,
    total_timesteps: int,
    env: Any,
    callback: Any = None,
    log_interval: int = 1,
    tb_log_name: str | None = None,
    reset_num_timesteps: bool = True,
    progress_bar: bool = False,
) -> None:
    """The online loop of :meth:`sb3_modt.MODT.learn_online` (its docstring says what each argument does)."""
    online: OnlineState = model._online
    settings = online.settings
    if online.buffer is None:
        if online.resume_at is not None:
            warnings.warn(
                "resuming online fine-tuning without its trajectory buffer (load_replay_buffer): the buffer "
                "restarts from the offline data's best trajectories, so the run differs from the interrupted one",
                stacklevel=3,
            )
        online.buffer = TrajectoryBuffer.seeded(model.dataset, settings.buffer_size)
    if online.rollouts is None or online.rollouts.env is not env:
        target = settings.target_return if settings.target_return is not None else model.target_return
        context = model.policy.new_context(env.num_envs, float(target), model.eval_context_len)
        online.rollouts = Rollouts(env, context)
    model.env, model.n_envs = env, env.num_envs
    replayed = 0
    if online.resume_at is not None and not reset_num_timesteps:
        replayed = model.num_timesteps - online.resume_at  # the steps of the interrupted round, taken again
        model.num_timesteps = online.resume_at
    online.resume_at = None
    total_timesteps, callback = model._setup_learn(
        total_timesteps + replayed, callback, reset_num_timesteps, tb_log_name, progress_bar, online=True
    )
    callback.on_training_start(locals(), globals())
    n_episodes = settings.episodes_per_rollout or env.num_envs
    rounds, stop = 0, False

    def on_step(infos: list[dict[str, Any]], dones: np.ndarray) -> bool:
        nonlocal stop
        model.num_timesteps += env.num_envs
        callback.update_locals({"infos": infos, "dones": dones})
        if not callback.on_step():
            stop = True
        return not stop and model.num_timesteps < total_timesteps

    while model.num_timesteps < total_timesteps and not stop:
        model._update_current_progress_remaining(model.num_timesteps, total_timesteps)
        seed = online.begin_round(model.num_timesteps)
        episodes, online.noise = online.rollouts.collect(model, n_episodes, on_step, seed, online.noise)
        if not episodes:
            break
        online.buffer.extend(episodes)
        model.ep_info_buffer.extend(
            {"r": float(np.sum(e["rewards"], dtype=np.float64)), "l": len(e["rewards"])} for e in episodes
        )
        rng = model.sampler.rng if model.sampler is not None else None
        model.sampler = model._make_sampler(online.buffer.dataset(model.dataset))
        if rng is not None:
            model.sampler.rng = rng  # one random stream across rounds
        started = time.perf_counter()
        window: dict[str, float] = {}
        for _ in range(settings.updates_per_rollout):
            for key, value in model.train(1).items():
                window[key] = window.get(key, 0.0) + value
        rounds += 1
        if log_interval and rounds % log_interval == 0:
            _log_round(model, window, settings.updates_per_rollout, time.perf_counter() - started, online)
    callback.on_training_end()


def _log_round(model: Any, window: dict[str, float], updates: int, elapsed: float, online: OnlineState) -> None:
    from stable_baselines3.common.utils import safe_mean

    logger = model.logger
    if model.ep_info_buffer:
        logger.record("rollout/ep_rew_mean", safe_mean([info["r"] for info in model.ep_info_buffer]))
        logger.record("rollout/ep_len_mean", safe_mean([info["l"] for info in model.ep_info_buffer]))
    seconds = max((time.time_ns() - model.start_time) / 1e9, sys.float_info.epsilon)
    logger.record("time/fps", int((model.num_timesteps - model._num_timesteps_at_start) / seconds))
    logger.record("time/total_timesteps", model.num_timesteps, exclude="tensorboard")
    for key, value in window.items():
        logger.record(f"train/{key}", value / updates)
    logger.record("train/temperature", online.temperature.value)
    logger.record("train/n_updates", model._n_updates)
    logger.record("time/updates_per_s", updates / max(elapsed, 1e-9))
    logger.record("rollout/buffer_trajectories", len(online.buffer or ()))
    logger.dump(step=model.num_timesteps)

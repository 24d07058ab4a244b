"""Online fine-tuning after offline training: the Online Decision Transformer's procedure.

Zheng, Zhang and Grover, "Online Decision Transformer" (ICML 2022, https://arxiv.org/abs/2202.05607),
read in the paper and written here in this package's terms:

1. a **trajectory buffer** holds the ``buffer_size`` most recent trajectories; before the first rollout
   it is filled with the offline data's best ones (highest return first to stay);
2. each round **rolls out** the stochastic policy (a sample of the action head, not its mode) in the
   env(s), prompted with an online target return, until ``episodes_per_rollout`` episodes end;
3. every collected trajectory enters the buffer **relabelled in hindsight**: its returns-to-go are the
   returns it achieved (the buffer stores rewards; :class:`~sb3_modt.data.TrajectoryDataset` computes
   ``g_t`` from them), never the prompts it was played with;
4. the model then trains ``updates_per_rollout`` updates on windows of the buffer, its action objective
   regularized by the policy's entropy with a learned **temperature** (a dual variable keeping the
   entropy above ``target_entropy``, by default ``-dim(A)``), which the offline objective lacks.

For MO-DT and MO-TRDT the same windows train every objective: the state and return heads learn the
env's own transitions and the achieved returns, and rollouts act as ``return_mode`` says (MO-DT's
default, ``"predicted"``: the next prompt is the return head's prediction, §4.3).
"""

from __future__ import annotations

import dataclasses
import math
import sys
import time
from collections import deque
from collections.abc import Iterable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import torch as th

from sb3_modt.data.dataset import TrajectoryDataset


@dataclass
class OnlineSettings:
    """The online phase's settings (ODT's names in brackets; its MuJoCo values as defaults where it gives one).

    :param target_return: the return rollouts are prompted with (ODT's online RTG; default: the model's
        ``target_return``)
    :param buffer_size: trajectories the buffer keeps (ODT's replay size: 1000)
    :param updates_per_rollout: gradient updates after each rollout (ODT: 300)
    :param episodes_per_rollout: episodes a rollout collects over the envs (ODT: 1)
    :param init_temperature: the temperature before fine-tuning (ODT: 0.1)
    :param temperature_lr: Adam's learning rate for the log temperature (ODT: 1e-4)
    :param target_entropy: the entropy floor (default ``-dim(A)``, per dimension ``-1`` when the action
        likelihood is averaged over dimensions)
    """

    target_return: float | None = None
    buffer_size: int = 1000
    updates_per_rollout: int = 300
    episodes_per_rollout: int = 1
    init_temperature: float = 0.1
    temperature_lr: float = 1e-4
    target_entropy: float | None = None

    def __post_init__(self) -> None:
        for name in ("buffer_size", "updates_per_rollout", "episodes_per_rollout"):
            if int(getattr(self, name)) < 1:
                raise ValueError(f"{name}: expected a number >= 1, got {getattr(self, name)}")
        if not self.init_temperature > 0:
            raise ValueError(f"init_temperature: expected a positive number, got {self.init_temperature}")
        if not self.temperature_lr > 0:
            raise ValueError(f"temperature_lr: expected a positive number, got {self.temperature_lr}")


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
    """Rollouts of a model's sampled actions in a VecEnv, carried from one round to the next: the episodes
    still running when a round ends go on in the next one (the env is not reset between rounds)."""

    env: Any
    context: Any  # the DecisionContext predict carries; its target return is the online prompt
    observations: np.ndarray | None = None
    episode_start: np.ndarray | None = None
    rewards: np.ndarray | None = None
    running: list[dict[str, list[Any]]] = field(default_factory=list)

    def collect(self, model: Any, n_episodes: int, on_step: Any) -> list[dict[str, Any]]:
        """Step the envs until ``n_episodes`` episodes end, or ``on_step(infos, dones)`` (called after every
        env step: SB3's callbacks) returns False. Returns the finished episodes, actions as the env took
        them and rewards as achieved."""
        n = self.env.num_envs
        if self.observations is None:
            self.observations = self.env.reset()
            self.episode_start, self.rewards = np.ones(n, dtype=bool), np.zeros(n, dtype=np.float32)
            self.running = [_empty_episode() for _ in range(n)]
        finished: list[dict[str, Any]] = []
        while len(finished) < n_episodes:
            actions, self.context = model.predict(
                self.observations,
                state=self.context,
                episode_start=self.episode_start,
                deterministic=False,
                reward=self.rewards,
            )
            next_observations, rewards, dones, infos = self.env.step(actions)
            for i in range(n):
                self.running[i]["observations"].append(np.asarray(self.observations[i], dtype=np.float32))
                self.running[i]["actions"].append(np.asarray(actions[i], dtype=np.float32))
                self.running[i]["rewards"].append(float(rewards[i]))
            for i in map(int, np.flatnonzero(dones)):
                episode = self.running[i]
                finished.append(
                    {
                        "observations": np.stack(episode["observations"]),
                        "actions": np.stack(episode["actions"]),
                        "rewards": np.asarray(episode["rewards"], dtype=np.float32),
                        "terminated": not bool(infos[i].get("TimeLimit.truncated", False)),
                    }
                )
                self.running[i] = _empty_episode()
            self.observations, self.rewards = next_observations, np.asarray(rewards, dtype=np.float32)
            self.episode_start = np.asarray(dones, dtype=bool)
            if not on_step(infos, dones):
                break
        return finished


@dataclass
class OnlineState:
    """What a model holds while it fine-tunes online (saved with it: settings and temperature)."""

    settings: OnlineSettings
    temperature: Temperature
    buffer: TrajectoryBuffer | None = None
    rollouts: Rollouts | None = None
    last_entropy: th.Tensor | None = None

    def to_json(self) -> dict[str, Any]:
        return {"settings": dataclasses.asdict(self.settings), "temperature": self.temperature.state()}

    @classmethod
    def from_json(cls, data: dict[str, Any]) -> OnlineState:
        return cls(OnlineSettings(**data["settings"]), Temperature.from_state(data["temperature"]))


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
        online.buffer = TrajectoryBuffer.seeded(model.dataset, settings.buffer_size)
    if online.rollouts is None or online.rollouts.env is not env:
        target = settings.target_return if settings.target_return is not None else model.target_return
        context = model.policy.new_context(env.num_envs, float(target), model.eval_context_len)
        online.rollouts = Rollouts(env, context)
    model.env, model.n_envs = env, env.num_envs
    total_timesteps, callback = model._setup_learn(
        total_timesteps, callback, reset_num_timesteps, tb_log_name, progress_bar, online=True
    )
    callback.on_training_start(locals(), globals())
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
        episodes = online.rollouts.collect(model, settings.episodes_per_rollout, on_step)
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

"""The per-env inference context that ``predict()`` carries as its ``state``, and the rules of one acting step.

Stable-Baselines3's recurrent convention: ``predict(obs, state, episode_start)`` returns
``(actions, state)`` and the caller hands ``state`` back on the next call. Here the state is the last
``context_len`` steps of every env, held in preallocated arrays that are updated in place.

One step, the same for a model's ``predict`` and the torch-free ``OnnxPolicy.predict``::

    starts = episode_starts(episode_start, n_envs)        # or all True for a new context
    slot = context.begin(observations, starts, reward, ...)  # DT's g - r, resets, bounds, push
    actions, regions, next_return = <the network>(context, slot)   # reads the context, never writes it
    context.record(slot, actions, regions, next_return)      # what was done, and the next return

This module needs numpy only.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from sb3_modt.common.observations import ObservationCoding, Observations, check_observation, each, put

__all__ = ["DecisionContext", "check_observation", "check_state", "episode_starts", "per_env"]


def per_env(name: str, value: Any, n_envs: int, dtype: Any) -> np.ndarray:
    """``value`` as one entry per env (a scalar serves them all), or an error naming the argument ``name``."""
    array = np.asarray(value, dtype=dtype).reshape(-1)
    if array.size == 1:
        return np.full(n_envs, array[0], dtype=dtype)
    if array.size != n_envs:
        raise ValueError(f"{name}: expected one value per env ({n_envs}), got shape {np.shape(value)}")
    return array


def episode_starts(episode_start: Any, n_envs: int) -> np.ndarray:
    """``predict``'s ``episode_start`` as ``(n_envs,)`` booleans (None: no episode starts)."""
    return (
        np.zeros(n_envs, dtype=bool) if episode_start is None else per_env("episode_start", episode_start, n_envs, bool)
    )


@dataclass
class DecisionContext:
    """Last ``K`` steps of ``n_envs`` episodes, left-aligned: row ``i`` holds ``length[i]`` steps.

    All quantities are stored as the network sees them: observations normalized (flat vectors; frames and
    Dict entries raw, in their dtype: :mod:`sb3_modt.common.observations`), returns scaled by ``reward_scale``,
    actions coded (scaled to ``[-1, 1]``, or one-hot: :mod:`sb3_modt.common.actions`).
    """

    observations: Observations  # (n, K, obs_dim); an image (n, K, *shape), a Dict one array per key
    returns: np.ndarray  # (n, K)
    actions: np.ndarray  # (n, K, act_dim)
    regions: np.ndarray | None  # (n, K, n_bins * act_dim)
    timesteps: np.ndarray  # (n, K) int64
    length: np.ndarray  # (n,) steps held, 0..K
    episode_step: np.ndarray  # (n,) steps taken in the current episode
    next_return: np.ndarray  # (n,) scaled return-to-go to condition the next step on
    target_return: float  # scaled initial return prompt

    @classmethod
    def empty(
        cls,
        n_envs: int,
        context_len: int,
        obs_dim: int,
        act_dim: int,
        region_dim: int | None,
        target_return: float,
        observation_coding: ObservationCoding | None = None,
    ) -> DecisionContext:
        """An empty context; ``observation_coding`` (default: flat vectors of ``obs_dim``) lays out its observations."""
        flat = observation_coding is None or observation_coding.flat
        return cls(
            observations=(
                np.zeros((n_envs, context_len, obs_dim), dtype=np.float32)
                if flat
                else observation_coding.zeros((n_envs, context_len))  # type: ignore[union-attr]
            ),
            returns=np.zeros((n_envs, context_len), dtype=np.float32),
            actions=np.zeros((n_envs, context_len, act_dim), dtype=np.float32),
            regions=None if region_dim is None else np.zeros((n_envs, context_len, region_dim), dtype=np.float32),
            timesteps=np.zeros((n_envs, context_len), dtype=np.int64),
            length=np.zeros(n_envs, dtype=np.int64),
            episode_step=np.zeros(n_envs, dtype=np.int64),
            next_return=np.full(n_envs, target_return, dtype=np.float32),
            target_return=target_return,
        )

    @property
    def n_envs(self) -> int:
        return len(self.length)

    @property
    def context_len(self) -> int:
        return self.returns.shape[1]

    def begin(
        self,
        observations: Observations,
        starts: np.ndarray,
        reward: Any,
        reward_scale: float | None,
        max_timestep: int,
        input_limit: float,
    ) -> np.ndarray:
        """Begin a step in every row; returns each row's slot (the step's index in the row).

        :param observations: (n, obs_dim), as the network reads them (frames and Dict entries: as stored)
        :param starts: (n,) True where an episode starts: the row is emptied and conditions on the target return
        :param reward: the reward of the previous step (a scalar or one per env) when ``reward_scale`` is
            given: DT's ``g_{t+1} = g_t - r_t`` for the continuing rows
        :param reward_scale: the returns' scale for that subtraction; None where the return comes from the
            model (``record(next_return=...)``, MO-DT's §4.3)
        :param max_timestep: largest episode step the timestep embedding knows
        :param input_limit: bound on the return fed to the network (far outside the data it means nothing,
            and float32 LayerNorm would overflow)
        """
        if reward_scale is not None:
            self._subtract_rewards(starts, reward, reward_scale)
        self.reset(starts)
        np.clip(self.next_return, -input_limit, input_limit, out=self.next_return)
        return self.push(observations, max_timestep)

    def record(
        self,
        slot: np.ndarray,
        actions: np.ndarray,
        regions: np.ndarray | None = None,
        next_return: np.ndarray | None = None,
    ) -> None:
        """Record the step's executed actions (coded as the network reads them), their region codes (MO-TRDT), and the
        return the next step conditions on where the model predicted it."""
        rows = np.arange(self.n_envs)
        self.actions[rows, slot] = actions
        if self.regions is not None and regions is not None:
            self.regions[rows, slot] = regions
        if next_return is not None:
            self.next_return = np.asarray(next_return, dtype=np.float32).reshape(self.n_envs)

    def _subtract_rewards(self, starts: np.ndarray, reward: Any, reward_scale: float) -> None:
        continuing = ~starts & (self.length > 0)
        if not continuing.any():
            return
        if reward is None:
            raise ValueError(
                "reward: return_mode='subtract' computes g_{t+1} = g_t - r_t, so predict() needs reward= (the reward "
                "of the previous step); sb3_modt.evaluation.evaluate passes it, or use return_mode='predicted'"
            )
        rewards = per_env("reward", reward, self.n_envs, np.float32)
        last = self.returns[np.arange(self.n_envs), np.maximum(self.length - 1, 0)]
        self.next_return = np.where(continuing, last - rewards * reward_scale, self.next_return).astype(np.float32)

    def reset(self, rows: np.ndarray) -> None:
        """Start new episodes in the rows where ``rows`` is True."""
        self.length[rows] = 0
        self.episode_step[rows] = 0
        self.next_return[rows] = self.target_return

    def push(self, observations: Observations, max_timestep: int) -> np.ndarray:
        """Append a step (observation and the pending return) to every row; returns each row's slot.

        A full row slides left by one step first, dropping its oldest step.
        """
        full = self.length == self.context_len
        if full.any():
            for array in (*each(self.observations), self.returns, self.actions, self.regions, self.timesteps):
                if array is not None:
                    array[full, :-1] = array[full, 1:]
        self.length = np.minimum(self.length + 1, self.context_len)
        slot = self.length - 1
        rows = np.arange(self.n_envs)
        put(self.observations, (rows, slot), observations)
        self.returns[rows, slot] = self.next_return
        self.timesteps[rows, slot] = np.minimum(self.episode_step, max_timestep)
        self.actions[rows, slot] = 0.0
        if self.regions is not None:
            self.regions[rows, slot] = 0.0
        self.episode_step += 1
        return slot


def check_state(state: Any, n_envs: int, kind: type[DecisionContext] = DecisionContext) -> None:
    """Refuse a ``state`` that is not the context ``predict()`` returned (of ``kind``) for ``n_envs`` envs."""
    if not isinstance(state, kind):
        raise ValueError(f"state: expected the context returned by the previous predict(), got {state!r:.80}")
    if state.n_envs != n_envs:
        raise ValueError(
            f"state: the context holds {state.n_envs} env(s), but observation holds {n_envs}; pass the state "
            "predict() returned for these envs (or None to start new episodes)"
        )

"""The per-env inference context that ``predict()`` carries as its ``state``.

Stable-Baselines3's recurrent convention: ``predict(obs, state, episode_start)`` returns
``(actions, state)`` and the caller hands ``state`` back on the next call. Here the state is the last
``context_len`` steps of every env, held in preallocated arrays that are updated in place.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np


def check_observation(observation: Any, shape: tuple[int, ...]) -> tuple[np.ndarray, bool]:
    """``observation`` as float32 (n, obs_dim), and whether a single observation was given.

    One observation of ``shape`` or a batch ``(n_envs, *shape)``; anything else, or a non-finite value,
    is refused naming the shapes or the rows. Shared by the models' ``predict`` and the torch-free
    ``OnnxPolicy``.
    """
    obs = np.asarray(observation, dtype=np.float32)
    if obs.shape == shape:
        obs, single = obs[None], True
    elif obs.shape[1:] == shape and obs.ndim == len(shape) + 1:
        single = False
    else:
        raise ValueError(
            f"observation: shape {obs.shape} matches neither the observation space {shape} "
            f"nor a batch (n_envs, {', '.join(map(str, shape))})"
        )
    obs = obs.reshape(len(obs), -1)
    if not np.all(np.isfinite(obs)):
        rows = np.flatnonzero(~np.isfinite(obs).all(axis=1)).tolist()
        raise ValueError(f"observation: contains non-finite values (rows {rows})")
    return obs, single


@dataclass
class DecisionContext:
    """Last ``K`` steps of ``n_envs`` episodes, left-aligned: row ``i`` holds ``length[i]`` steps.

    All quantities are stored as the network sees them: observations normalized, returns scaled by
    ``reward_scale``, actions scaled to ``[-1, 1]``.
    """

    observations: np.ndarray  # (n, K, obs_dim)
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
        cls, n_envs: int, context_len: int, obs_dim: int, act_dim: int, region_dim: int | None, target_return: float
    ) -> DecisionContext:
        return cls(
            observations=np.zeros((n_envs, context_len, obs_dim), dtype=np.float32),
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

    def reset(self, rows: np.ndarray) -> None:
        """Start new episodes in the rows where ``rows`` is True."""
        self.length[rows] = 0
        self.episode_step[rows] = 0
        self.next_return[rows] = self.target_return

    def push(self, observations: np.ndarray, max_timestep: int) -> np.ndarray:
        """Append a step (observation and the pending return) to every row; returns each row's slot.

        A full row slides left by one step first, dropping its oldest step.
        """
        full = self.length == self.context_len
        if full.any():
            for array in (self.observations, self.returns, self.actions, self.regions, self.timesteps):
                if array is not None:
                    array[full, :-1] = array[full, 1:]
        self.length = np.minimum(self.length + 1, self.context_len)
        slot = self.length - 1
        rows = np.arange(self.n_envs)
        self.observations[rows, slot] = observations
        self.returns[rows, slot] = self.next_return
        self.timesteps[rows, slot] = np.minimum(self.episode_step, max_timestep)
        self.actions[rows, slot] = 0.0
        if self.regions is not None:
            self.regions[rows, slot] = 0.0
        self.episode_step += 1
        return slot

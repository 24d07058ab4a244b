"""Rollouts: ``steps`` transitions of a fixed policy (uniform random, or a checkpoint) on one env."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import gymnasium as gym
import numpy as np
from tqdm.auto import tqdm

from sb3_modt.data.collect.behaviour import (
    TD3_COLLECTION_NOISE,
    _TrainingRun,
    is_discrete,
    observation_packer,
    stored_actions,
)


def rollout(
    env_id: str,
    steps: int,
    seed: int,
    policy: Callable[[np.ndarray], np.ndarray] | None = None,
    desc: str = "collect",
    progress: bool = True,
) -> dict[str, np.ndarray]:
    """``steps`` transitions of one env, episodes back to back (the last one cut off with neither flag).

    :param policy: maps an observation to an action; None samples uniform random actions

    Dict observations are returned packed into float32 rows
    (:class:`~sb3_modt.data.collect.behaviour.PackedObservations`), as the training run records them; the
    policy is given the env's own observation.
    """
    env = gym.make(env_id)
    packer = observation_packer(env_id, env.observation_space)
    flat = np.ravel if packer is None else packer.pack
    space = env.action_space
    discrete = is_discrete(space)
    if not (discrete or isinstance(space, gym.spaces.Box)):
        raise ValueError(f"{env_id}: D4RL-style collection needs a Box or discrete action space, got {space}")
    space.seed(seed)
    obs_dim = int(np.prod(env.observation_space.shape)) if packer is None else packer.dim  # type: ignore[arg-type]
    observations = np.empty((steps, obs_dim), dtype=np.float32)
    next_observations = np.empty((steps, obs_dim), dtype=np.float32)
    # Box: float32 (steps, act_dim); Discrete: int64 (steps, 1); MultiDiscrete: int64 (steps, entries)
    actions = stored_actions(np.zeros((steps, *(space.shape or ()))), steps, space)
    rewards = np.empty(steps, dtype=np.float32)
    terminals = np.zeros(steps, dtype=bool)
    timeouts = np.zeros(steps, dtype=bool)
    obs, _ = env.reset(seed=seed)
    for t in tqdm(range(steps), desc=desc, unit="step", disable=not progress, mininterval=1.0):
        action = space.sample() if policy is None else policy(obs)
        if discrete:
            action = np.asarray(action, dtype=np.int64).reshape(space.shape)
        else:
            action = np.clip(np.asarray(action, dtype=np.float32).reshape(space.shape), space.low, space.high)  # type: ignore[attr-defined]
        next_obs, reward, terminated, truncated, _ = env.step(action)
        observations[t], actions[t], rewards[t], next_observations[t] = (
            flat(obs),
            np.ravel(action),
            reward,
            flat(next_obs),
        )
        terminals[t], timeouts[t] = terminated, truncated and not terminated
        obs = env.reset()[0] if terminated or truncated else next_obs
    env.close()
    return {
        "observations": observations,
        "actions": actions,
        "rewards": rewards,
        "terminals": terminals,
        "timeouts": timeouts,
        "next_observations": next_observations,
    }


def _policy_fn(run: _TrainingRun, model: Any, seed: int) -> Callable[[np.ndarray], np.ndarray]:
    """Actions sampled from the checkpoint's stochastic policy (TD3: deterministic plus Gaussian noise)."""
    model.set_random_seed(seed)
    if run.algo != "td3":
        return lambda obs: run.executed_actions(model.predict(obs, deterministic=False)[0])
    rng = np.random.default_rng(seed)
    noise_scale = TD3_COLLECTION_NOISE * (model.action_space.high - model.action_space.low) / 2

    def act_with_noise(obs: np.ndarray) -> np.ndarray:
        action, _ = model.predict(obs, deterministic=True)
        return run.executed_actions(action + noise_scale * rng.standard_normal(action.shape))

    return act_with_noise

"""Rollouts: ``steps`` transitions of a fixed policy (uniform random, or a checkpoint) on one env."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import gymnasium as gym
import numpy as np
from tqdm.auto import tqdm

from sb3_modt.data.collect.behaviour import TD3_COLLECTION_NOISE, _TrainingRun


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
    """
    env = gym.make(env_id)
    if not isinstance(env.action_space, gym.spaces.Box):
        raise ValueError(f"{env_id}: D4RL-style collection needs a Box action space, got {env.action_space}")
    env.action_space.seed(seed)
    obs_dim = int(np.prod(env.observation_space.shape))  # type: ignore[arg-type]
    act_dim = int(np.prod(env.action_space.shape))
    observations = np.empty((steps, obs_dim), dtype=np.float32)
    next_observations = np.empty((steps, obs_dim), dtype=np.float32)
    actions = np.empty((steps, act_dim), dtype=np.float32)
    rewards = np.empty(steps, dtype=np.float32)
    terminals = np.zeros(steps, dtype=bool)
    timeouts = np.zeros(steps, dtype=bool)
    obs, _ = env.reset(seed=seed)
    for t in tqdm(range(steps), desc=desc, unit="step", disable=not progress, mininterval=1.0):
        action = env.action_space.sample() if policy is None else policy(obs)
        action = np.clip(
            np.asarray(action, dtype=np.float32).reshape(env.action_space.shape),
            env.action_space.low,
            env.action_space.high,
        )
        next_obs, reward, terminated, truncated, _ = env.step(action)
        observations[t], actions[t], rewards[t], next_observations[t] = (
            np.ravel(obs),
            np.ravel(action),
            reward,
            np.ravel(next_obs),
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

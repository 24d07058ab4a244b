"""Vectorized evaluation: many episodes over ``n_envs`` envs with one batched ``predict`` per step.

Unlike SB3's ``evaluate_policy``, the reward of each step is handed back to ``predict`` so that
models that subtract rewards from the return-to-go (DT, ODT-O) can be evaluated too, and the result
carries D4RL-normalized scores. Frames reach the model as SB3 hands them to its own models: stacked by
``VecFrameStack`` (``frame_stack=4`` for Atari's 84 x 84 x 4), a channel-last env transposed by
``VecTransposeImage`` where the model's frames are channel-first.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Any

import gymnasium as gym
import numpy as np
from stable_baselines3.common.callbacks import EvalCallback
from stable_baselines3.common.preprocessing import is_image_space
from stable_baselines3.common.vec_env import DummyVecEnv, VecEnv, VecFrameStack, VecTransposeImage

from sb3_modt.common.extractors import channel_first, needs_transpose
from sb3_modt.data.scores import normalized_score
from sb3_modt.files import atomic_write


@dataclass
class EvaluationResult:
    """Returns and lengths of the evaluated episodes, and their normalized scores when known."""

    returns: np.ndarray
    lengths: np.ndarray
    normalized: np.ndarray | None
    wall_time: float
    env_steps: int
    extra: dict[str, Any] = field(default_factory=dict)

    @property
    def mean_return(self) -> float:
        return float(np.mean(self.returns))

    @property
    def std_return(self) -> float:
        return float(np.std(self.returns))

    @property
    def mean_normalized(self) -> float:
        return float("nan") if self.normalized is None else float(np.mean(self.normalized))

    @property
    def steps_per_second(self) -> float:
        return self.env_steps / max(self.wall_time, 1e-9)


def make_vec_env(env_id: str, n_envs: int, seed: int | None = None, frame_stack: int = 1, **env_kwargs: Any) -> VecEnv:
    """A ``DummyVecEnv`` of ``n_envs`` copies of ``env_id`` (MuJoCo steps are fast; processes would cost more),
    its last ``frame_stack`` observations stacked by SB3's ``VecFrameStack`` where ``frame_stack > 1``."""
    vec_env: VecEnv = DummyVecEnv([lambda: gym.make(env_id, **env_kwargs) for _ in range(n_envs)])
    if seed is not None:
        vec_env.seed(seed)
    if frame_stack > 1:
        vec_env = VecFrameStack(vec_env, frame_stack)
    return vec_env


def as_model_sees_it(model: Any, env: VecEnv) -> VecEnv:
    """``env`` with SB3's ``VecTransposeImage`` where its frames are channel-last and ``model``'s channel-first (as
    SB3 wraps a channel-last env for its own models); an env whose observations fit no layout of the model's is
    refused, naming both (and the frame stack that would make them fit)."""
    mine = getattr(model, "observation_space", None)
    theirs = env.observation_space
    if not isinstance(mine, gym.spaces.Box) or not isinstance(theirs, gym.spaces.Box) or mine.shape == theirs.shape:
        return env
    if is_image_space(mine) and is_image_space(theirs) and channel_first(mine).shape == channel_first(theirs).shape:
        # The other channel order: SB3's wrapper where the env's is channel-last, else predict transposes it.
        return VecTransposeImage(env) if needs_transpose(theirs) and not needs_transpose(mine) else env
    hint = ""
    if len(mine.shape) == len(theirs.shape) == 3:
        differ = [(a, b) for a, b in zip(mine.shape, theirs.shape, strict=True) if a != b]
        if len(differ) == 1 and differ[0][0] % differ[0][1] == 0:
            stack = differ[0][0] // differ[0][1]
            hint = f"; the model's frames are {stack} stacked frames of the env's: pass frame_stack={stack}"
    raise ValueError(f"env: observation space {theirs} does not fit the model's {mine}{hint}")


def _score_reference(model: Any, env_id: str | None) -> Any:
    """What ``normalized_score`` should look up: the model's dataset (its own references) or the env id."""
    info = getattr(model, "dataset_info", {}) or {}
    if info.get("ref_min_score") is not None and info.get("ref_max_score") is not None:

        class _Refs:
            ref_min_score = info["ref_min_score"]
            ref_max_score = info["ref_max_score"]

        return _Refs
    return env_id or info.get("env_id") or info.get("name")


def evaluate(
    model: Any,
    env: str | VecEnv | None = None,
    n_episodes: int = 10,
    n_envs: int = 8,
    deterministic: bool = True,
    seed: int | None = None,
    frame_stack: int = 1,
) -> EvaluationResult:
    """Run ``n_episodes`` full episodes of ``model`` and return their returns and normalized scores.

    Episodes are split evenly over the envs (as in SB3's ``evaluate_policy``), so that short episodes
    in one env do not bias the sample.

    :param model: a trained sb3-modt algorithm (or anything with SB3's ``predict``)
    :param env: a VecEnv, an env id, or None for the model's dataset env
    :param n_episodes: episodes to run
    :param n_envs: envs to run in parallel when ``env`` is an id
    :param deterministic: act with the mode of the action distribution
    :param seed: seed of the envs' resets
    :param frame_stack: stack this many observations with SB3's ``VecFrameStack`` (the model was trained on
        stacked frames, as Atari's 84 x 84 x 4); a given VecEnv is wrapped too
    """
    if n_episodes < 1:
        raise ValueError(f"n_episodes: must be >= 1, got {n_episodes}")
    env_id = None
    if env is None:
        env = model.env_id
        if env is None:
            raise ValueError("env: the model's dataset names no env; pass env= (an env id or a VecEnv)")
    if isinstance(env, str):
        vec_env = make_vec_env(env, min(n_envs, n_episodes), seed=seed, frame_stack=frame_stack)
        try:  # the VecEnv made here is closed here, also when an episode fails
            return evaluate(model, vec_env, n_episodes=n_episodes, deterministic=deterministic)
        finally:
            vec_env.close()
    else:
        if frame_stack > 1:
            env = VecFrameStack(env, frame_stack)
        env = as_model_sees_it(model, env)
        specs = env.get_attr("spec")
        env_id = specs[0].id if specs and specs[0] is not None else None
        if seed is not None:
            env.seed(seed)
    n = env.num_envs
    targets = np.array([(n_episodes + i) // n for i in range(n)], dtype=np.int64)
    counts = np.zeros(n, dtype=np.int64)
    current_returns = np.zeros(n)
    current_lengths = np.zeros(n, dtype=np.int64)
    returns: list[float] = []
    lengths: list[int] = []
    observations = env.reset()
    state, episode_start, rewards = None, np.ones(n, dtype=bool), np.zeros(n, dtype=np.float32)
    start, steps = time.perf_counter(), 0
    while (counts < targets).any():
        actions, state = model.predict(
            observations, state=state, episode_start=episode_start, deterministic=deterministic, reward=rewards
        )
        observations, rewards, dones, _ = env.step(actions)
        steps += n
        current_returns += rewards
        current_lengths += 1
        for i in np.flatnonzero(dones):
            if counts[i] < targets[i]:
                returns.append(float(current_returns[i]))
                lengths.append(int(current_lengths[i]))
                counts[i] += 1
            current_returns[i] = 0.0
            current_lengths[i] = 0
        episode_start = np.asarray(dones, dtype=bool)
    wall = time.perf_counter() - start
    returns_arr = np.asarray(returns)
    try:
        normalized = np.asarray(normalized_score(_score_reference(model, env_id), returns_arr))
    except ValueError:
        normalized = None
    return EvaluationResult(returns_arr, np.asarray(lengths), normalized, wall, steps)


class OfflineEvalCallback(EvalCallback):
    """SB3's ``EvalCallback`` evaluated with :func:`evaluate`: rewards reach ``predict`` (DT works) and the
    normalized score is logged as ``eval/normalized_score`` and stored in ``evaluations.npz``.

    Takes ``EvalCallback``'s arguments; ``eval_freq`` counts gradient updates.
    """

    def _on_step(self) -> bool:
        if not (self.eval_freq > 0 and self.n_calls % self.eval_freq == 0):
            return True
        result = evaluate(self.model, self.eval_env, n_episodes=self.n_eval_episodes, deterministic=self.deterministic)
        self.evaluations_timesteps.append(self.num_timesteps)
        self.evaluations_results.append(result.returns.tolist())
        self.evaluations_length.append(result.lengths.tolist())
        normalized = getattr(self, "evaluations_normalized", [])
        normalized.append(result.mean_normalized)
        self.evaluations_normalized = normalized
        if self.log_path is not None:
            arrays = dict(
                timesteps=self.evaluations_timesteps,
                results=self.evaluations_results,
                ep_lengths=self.evaluations_length,
                normalized_scores=self.evaluations_normalized,
            )
            target = self.log_path if self.log_path.endswith(".npz") else f"{self.log_path}.npz"  # as np.savez names it
            atomic_write(target, lambda handle: np.savez(handle, **arrays))  # type: ignore[arg-type]
        self.last_mean_reward = result.mean_return
        self.logger.record("eval/mean_reward", result.mean_return)
        self.logger.record("eval/std_reward", result.std_return)
        self.logger.record("eval/mean_ep_length", float(np.mean(result.lengths)))
        if np.isfinite(result.mean_normalized):  # envs without reference scores have none
            self.logger.record("eval/normalized_score", result.mean_normalized)
        self.logger.dump(self.num_timesteps)
        continue_training = True
        if result.mean_return > self.best_mean_reward:
            self.best_mean_reward = result.mean_return
            if self.best_model_save_path is not None:
                self.model.save(f"{self.best_model_save_path}/best_model")
            if self.callback_on_new_best is not None:
                continue_training = self.callback_on_new_best.on_step()
        if self.callback is not None:
            continue_training = continue_training and self._on_event()
        return continue_training

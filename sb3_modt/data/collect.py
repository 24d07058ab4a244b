"""D4RL-style dataset collection on any Gymnasium environment with a Box action space.

The recipe follows D4RL (Fu et al. 2020, section 5): train one behaviour policy, evaluate it
periodically, keep checkpoints, then roll out fixed policies to make the levels:

``random``
    uniform random actions;
``medium``
    the first checkpoint whose evaluation reaches about a third of the expert level (D4RL-normalized,
    ``medium_threshold``), confirmed by a longer evaluation, with actions sampled from its stochastic policy;
``medium-replay``
    every transition the behaviour policy generated during training up to the medium checkpoint
    (D4RL's replay buffer; for PPO the recorded rollouts), thinned evenly in time to ``steps`` when longer;
``expert``
    the best checkpoint (the highest of the top few checkpoints re-evaluated at length);
``medium-expert``
    the medium and expert datasets concatenated: its card names the two parts, which are stored once.

One training run serves every level of an ``(env, algo, seed)``: it lives in
``work_dir/<env>-<algo>-seed<seed>/`` (``state.json``, ``checkpoints/``, ``transitions/``, the latest
replay buffer for off-policy algorithms) and a killed run resumes from its last checkpoint. Datasets
are written atomically by :func:`sb3_modt.data.storage.save_dataset`, so an interrupted collection
never leaves a half-written dataset. The same command and seed reproduce the same dataset on the same
machine when training runs uninterrupted (a resumed run re-seeds at the checkpoint, so its later
checkpoints differ from an uninterrupted run's).

SAC is the default behaviour algorithm, as in D4RL. The embedded datasets use PPO, because SB3's SAC
runs at about 66 environment steps per second on the 2-core development machine (see
``benchmarks/make_embedded.sh``).
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import platform
import shlex
import sys
import tempfile
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.off_policy_algorithm import OffPolicyAlgorithm
from tqdm.auto import tqdm

from sb3_modt.data.scores import env_family, normalized_score, reference_scores
from sb3_modt.data.storage import card_path_for, dataset_stats, load_arrays, save_concatenation_card, save_dataset

logger = logging.getLogger(__name__)

LEVELS = ("random", "medium", "medium-replay", "expert", "medium-expert")
ALGOS = ("sac", "td3", "ppo")

# Constructor defaults per behaviour algorithm (SB3 defaults otherwise). PPO follows the measured
# recipe of REFERENCE §7 (8 envs, n_steps 512, batch 64); the off-policy ones D4RL's single env.
DEFAULT_ALGO_KWARGS: dict[str, dict[str, Any]] = {
    "ppo": {"n_steps": 512, "batch_size": 64},
    "sac": {"learning_starts": 10_000},
    "td3": {"learning_starts": 10_000},
}
DEFAULT_N_ENVS = {"ppo": 8, "sac": 1, "td3": 1}
TD3_COLLECTION_NOISE = 0.1  # TD3's policy is deterministic: D4RL-style datasets add its Gaussian exploration noise


# ---------------------------------------------------------------------------------------------- helpers
def _atomic_write_json(path: Path, payload: Any) -> None:
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "w") as handle:
            json.dump(payload, handle, indent=2, sort_keys=False)
            handle.flush()
            os.fsync(handle.fileno())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def _algo_class(algo: str) -> Any:
    from stable_baselines3 import PPO, SAC, TD3

    classes = {"ppo": PPO, "sac": SAC, "td3": TD3}
    if algo not in classes:
        raise ValueError(f"algo: expected one of {ALGOS}, got {algo!r}")
    return classes[algo]


def actions_on_bounds_fraction(actions: np.ndarray, low: Sequence[float], high: Sequence[float]) -> float:
    """Fraction of the action entries that lie exactly on a bound of the action space (clipped actions).

    D4RL's tanh-squashed SAC data sits inside the bounds; a clipped Gaussian policy (PPO) puts a third of
    its Hopper actions on them, which a likelihood over the open interval cannot fit.
    """
    actions = np.asarray(actions)
    on_bounds = (actions <= np.asarray(low, dtype=actions.dtype)) | (actions >= np.asarray(high, dtype=actions.dtype))
    return float(on_bounds.mean()) if actions.size else 0.0


def default_prefix(env_id: str) -> str:
    """``"hopper"`` for ``"Hopper-v5"``: the file-name prefix of an env's datasets."""
    return env_id.split(":")[-1].split("/")[-1].rsplit("-v", 1)[0].lower()


def run_dir_for(work_dir: str | os.PathLike[str], env_id: str, algo: str, seed: int) -> Path:
    """The folder of the behaviour-policy training run that serves every level of ``(env, algo, seed)``."""
    safe_env = env_id.replace("/", "_").replace(":", "_")
    return Path(work_dir) / f"{safe_env}-{algo}-seed{seed}"


def _score_fn(env_id: str, random_return: float, best_return: float) -> tuple[Callable[[float], float], str]:
    """Maps a return to a 0-100 level score: D4RL-normalized when D4RL has the env family, else
    relative to this run's random policy (0) and best checkpoint (100)."""
    try:
        reference_scores(env_id)
        return (lambda value: float(normalized_score(env_id, value))), "d4rl"
    except ValueError:
        span = max(best_return - random_return, 1e-8)
        return (lambda value: 100.0 * (value - random_return) / span), "run-relative"


# ---------------------------------------------------------------------------------------------- training
class _RecordAndCheckpoint(BaseCallback):
    """SB3 callback that records every transition the behaviour policy generates, and every
    ``eval_freq`` steps evaluates the policy, saves a checkpoint and flushes the transitions."""

    def __init__(self, run: _TrainingRun, progress: tqdm) -> None:
        super().__init__()
        self.run = run
        self.progress = progress
        self.pending: dict[str, np.ndarray] | None = None
        self._reset_buffers()

    def _reset_buffers(self) -> None:
        self.obs: list[np.ndarray] = []
        self.actions: list[np.ndarray] = []
        self.rewards: list[np.ndarray] = []
        self.terminated: list[np.ndarray] = []
        self.truncated: list[np.ndarray] = []
        self.terminal_obs: list[np.ndarray] = []
        self.next_obs_last: np.ndarray | None = None

    def _on_step(self) -> bool:
        obs = np.asarray(self.model._last_obs, dtype=np.float32)  # (n_envs, obs_dim), before the step
        actions = self.locals.get("clipped_actions", self.locals.get("actions"))
        dones = np.asarray(self.locals["dones"], dtype=bool)
        infos = self.locals["infos"]
        truncated = np.array([bool(info.get("TimeLimit.truncated", False)) for info in infos]) & dones
        self.obs.append(obs.copy())
        self.actions.append(np.asarray(actions, dtype=np.float32).reshape(len(dones), -1).copy())
        self.rewards.append(np.asarray(self.locals["rewards"], dtype=np.float32).copy())
        self.terminated.append(dones & ~truncated)
        self.truncated.append(truncated)
        for index in np.flatnonzero(dones):
            self.terminal_obs.append(np.asarray(infos[index]["terminal_observation"], dtype=np.float32))
        self.next_obs_last = np.asarray(self.locals["new_obs"], dtype=np.float32).copy()
        self.progress.update(len(dones))
        # PPO finishes its last rollout past the goal: those steps are neither checkpointed nor kept.
        due = self.pending is None and self.run.trained_steps < self.run.train_goal
        if due and self.num_timesteps >= self.run.next_checkpoint_step():
            self.pending = self._flush()
            if not isinstance(self.model, OffPolicyAlgorithm):
                self._checkpoint()
        return True

    def _on_rollout_end(self) -> None:
        # Off-policy algorithms store a transition in their replay buffer after this callback's
        # _on_step: their checkpoint waits for the end of the rollout (one step by default) so that
        # the saved buffer holds the checkpoint's last transition too.
        if self.pending is not None:
            self._checkpoint()

    def _checkpoint(self) -> None:
        chunk, self.pending = self.pending, None
        self.run.checkpoint(self.model, chunk)

    def _flush(self) -> dict[str, np.ndarray]:
        obs_dim = self.obs[0].shape[1]
        chunk = {
            "observations": np.stack(self.obs),  # (T, n_envs, obs_dim)
            "actions": np.stack(self.actions),  # (T, n_envs, act_dim)
            "rewards": np.stack(self.rewards),  # (T, n_envs)
            "terminated": np.stack(self.terminated),  # (T, n_envs)
            "truncated": np.stack(self.truncated),  # (T, n_envs)
            # terminal observations of the done entries, in (t, env) row-major order
            "terminal_observations": np.asarray(self.terminal_obs, dtype=np.float32).reshape(-1, obs_dim),
            "next_observations_last": self.next_obs_last,  # (n_envs, obs_dim)
        }
        self._reset_buffers()
        return chunk


class _TrainingRun:
    """The resumable behaviour-policy training of one ``(env, algo, seed)``."""

    def __init__(
        self,
        env_id: str,
        algo: str,
        seed: int,
        work_dir: str | os.PathLike[str],
        eval_freq: int,
        eval_episodes: int,
        n_envs: int | None = None,
        algo_kwargs: dict[str, Any] | None = None,
    ) -> None:
        self.env_id = env_id
        self.algo = algo
        self.seed = seed
        self.dir = run_dir_for(work_dir, env_id, algo, seed)
        self.eval_freq = eval_freq
        self.eval_episodes = eval_episodes
        self.n_envs = n_envs or DEFAULT_N_ENVS[algo]
        self.algo_kwargs = {**DEFAULT_ALGO_KWARGS[algo], **(algo_kwargs or {})}
        self.state_path = self.dir / "state.json"
        self.state: dict[str, Any] = self._load_state()
        self.resumed_at: int | None = None
        self.train_goal = self.trained_steps

    # -------------------------------------------------------------- state
    def _load_state(self) -> dict[str, Any]:
        if self.state_path.exists():
            state = json.loads(self.state_path.read_text())
            for key, value in (
                ("env_id", self.env_id),
                ("algo", self.algo),
                ("seed", self.seed),
                ("n_envs", self.n_envs),
            ):
                if state.get(key) != value:
                    raise ValueError(f"{self.state_path}: run was made with {key}={state.get(key)!r}, not {value!r}")
            if state.get("algo_kwargs") != self.algo_kwargs:
                raise ValueError(
                    f"{self.state_path}: run was made with algo_kwargs={state.get('algo_kwargs')}, "
                    f"not {self.algo_kwargs}; "
                    "use another work_dir or seed"
                )
            return state
        return {
            "env_id": self.env_id,
            "algo": self.algo,
            "seed": self.seed,
            "n_envs": self.n_envs,
            "algo_kwargs": self.algo_kwargs,
            "eval_freq": self.eval_freq,
            "eval_episodes": self.eval_episodes,
            "checkpoints": [],
            "confirmations": {},
        }

    def save_state(self) -> None:
        self.dir.mkdir(parents=True, exist_ok=True)
        _atomic_write_json(self.state_path, self.state)

    @property
    def checkpoints(self) -> list[dict[str, Any]]:
        return self.state["checkpoints"]

    @property
    def trained_steps(self) -> int:
        return self.checkpoints[-1]["step"] if self.checkpoints else 0

    def next_checkpoint_step(self) -> int:
        return min(self.trained_steps + self.eval_freq, self.train_goal)

    # -------------------------------------------------------------- envs and evaluation
    def make_env(self, n_envs: int, seed: int) -> Any:
        from stable_baselines3.common.env_util import make_vec_env

        return make_vec_env(self.env_id, n_envs=n_envs, seed=seed)

    def evaluate(self, model: Any, episodes: int, seed: int) -> list[float]:
        """Returns of ``episodes`` episodes with actions sampled from the stochastic policy."""
        from stable_baselines3.common.evaluation import evaluate_policy

        env = self.make_env(min(episodes, 10), seed)
        try:
            if self.algo == "td3":
                returns = _evaluate_noisy(model, env, episodes, seed)
            else:
                returns, _ = evaluate_policy(
                    model, env, n_eval_episodes=episodes, deterministic=False, return_episode_rewards=True
                )
        finally:
            env.close()
        return [float(value) for value in returns]

    # -------------------------------------------------------------- checkpoints
    def checkpoint(self, model: Any, chunk: dict[str, np.ndarray]) -> None:
        step = self.trained_steps + int(np.prod(chunk["rewards"].shape))
        returns = self.evaluate(model, self.eval_episodes, seed=self.seed + 1_000_003 + step)
        (self.dir / "checkpoints").mkdir(parents=True, exist_ok=True)
        (self.dir / "transitions").mkdir(parents=True, exist_ok=True)
        model_rel = f"checkpoints/model_{step:09d}.zip"
        chunk_rel = f"transitions/chunk_{step:09d}.npz"
        tmp_model = self.dir / f"checkpoints/.tmp_model_{step:09d}.zip"
        model.save(tmp_model)
        os.replace(tmp_model, self.dir / model_rel)
        fd, tmp_chunk = tempfile.mkstemp(dir=self.dir / "transitions", suffix=".tmp")
        with os.fdopen(fd, "wb") as handle:
            np.savez(handle, **chunk)
        os.replace(tmp_chunk, self.dir / chunk_rel)
        if hasattr(model, "replay_buffer") and model.replay_buffer is not None:
            tmp_buffer = self.dir / ".tmp_replay_buffer.pkl"
            model.save_replay_buffer(tmp_buffer)
            os.replace(tmp_buffer, self.dir / "replay_buffer.pkl")
        entry = {
            "step": step,
            "model": model_rel,
            "transitions": chunk_rel,
            "resumed_before": self.resumed_at is not None and self.resumed_at == self.trained_steps,
            "eval_returns": returns,
            "eval_mean": float(np.mean(returns)),
            "eval_std": float(np.std(returns)),
            "wall_time": time.time(),
        }
        self.checkpoints.append(entry)
        self.save_state()  # last: the checkpoint exists only once the state names it
        logger.info(
            "%s step %d: eval return %.1f ± %.1f (%d episodes)",
            self.dir.name,
            step,
            entry["eval_mean"],
            entry["eval_std"],
            len(returns),
        )

    def _drop_stale_files(self) -> None:
        """Remove files of checkpoints that a killed run wrote but never recorded in the state."""
        known = {c["model"] for c in self.checkpoints} | {c["transitions"] for c in self.checkpoints}
        for folder in ("checkpoints", "transitions"):
            for path in (self.dir / folder).glob("*"):
                if f"{folder}/{path.name}" not in known:
                    path.unlink()

    # -------------------------------------------------------------- training
    def train(self, train_steps: int, progress: bool = True) -> None:
        """Train (or resume training) until ``train_steps`` environment steps are checkpointed."""
        import torch

        torch.set_num_threads(1)
        if train_steps % self.n_envs or self.eval_freq % self.n_envs:
            raise ValueError(
                f"train_steps ({train_steps}) and eval_freq ({self.eval_freq}) "
                f"must be multiples of n_envs ({self.n_envs})"
            )
        self.train_goal = train_steps
        if self.trained_steps >= train_steps:
            return
        self.dir.mkdir(parents=True, exist_ok=True)
        self._drop_stale_files()
        cls = _algo_class(self.algo)
        if self.checkpoints:
            self.resumed_at = self.trained_steps
            last = self.checkpoints[-1]
            env = self.make_env(self.n_envs, seed=self.seed + 7919 * (1 + self.trained_steps))
            model = cls.load(self.dir / last["model"], env=env, device="cpu")
            model.set_random_seed(self.seed + self.trained_steps)
            buffer_path = self.dir / "replay_buffer.pkl"
            if hasattr(model, "replay_buffer") and buffer_path.exists():
                model.load_replay_buffer(buffer_path)
            logger.info("%s: resuming from checkpoint at step %d", self.dir.name, self.trained_steps)
        else:
            env = self.make_env(self.n_envs, seed=self.seed)
            kwargs = dict(self.algo_kwargs)
            if self.algo == "td3" and "action_noise" not in kwargs:
                from stable_baselines3.common.noise import NormalActionNoise

                n_actions = int(np.prod(env.action_space.shape))
                kwargs["action_noise"] = NormalActionNoise(
                    np.zeros(n_actions), TD3_COLLECTION_NOISE * np.ones(n_actions)
                )
            if self.algo in ("sac", "td3"):
                # SB3's default size, grown so that the first run's history never wraps (D4RL kept all of it)
                kwargs.setdefault("buffer_size", max(1_000_000, train_steps))
            model = cls("MlpPolicy", env, seed=self.seed, device="cpu", verbose=0, **kwargs)
        self.save_state()
        bar = tqdm(
            total=train_steps,
            initial=self.trained_steps,
            desc=f"train {self.algo} {self.env_id}",
            unit="step",
            disable=not progress,
        )
        try:
            callback = _RecordAndCheckpoint(self, bar)
            model.learn(total_timesteps=train_steps - self.trained_steps, callback=callback, reset_num_timesteps=False)
        finally:
            bar.close()
            env.close()
        if self.trained_steps < train_steps:
            raise RuntimeError(f"{self.dir}: training stopped at step {self.trained_steps} before {train_steps}")

    def load_model(self, checkpoint: dict[str, Any]) -> Any:
        return _algo_class(self.algo).load(self.dir / checkpoint["model"], device="cpu")


def _evaluate_noisy(model: Any, env: Any, episodes: int, seed: int) -> list[float]:
    """Episode returns of a deterministic policy plus TD3's Gaussian collection noise, on a VecEnv."""
    rng = np.random.default_rng(seed)
    low, high = env.action_space.low, env.action_space.high
    targets = np.array([(episodes + i) // env.num_envs for i in range(env.num_envs)])
    counts = np.zeros(env.num_envs, dtype=int)
    current = np.zeros(env.num_envs)
    returns: list[float] = []
    obs = env.reset()
    while (counts < targets).any():
        actions, _ = model.predict(obs, deterministic=True)
        actions = np.clip(
            actions + TD3_COLLECTION_NOISE * (high - low) / 2 * rng.standard_normal(actions.shape), low, high
        )
        obs, rewards, dones, _ = env.step(actions)
        current += rewards
        for index in np.flatnonzero(dones):
            if counts[index] < targets[index]:
                returns.append(float(current[index]))
                counts[index] += 1
            current[index] = 0.0
    return returns


# ---------------------------------------------------------------------------------------------- level selection
def _confirm(run: _TrainingRun, checkpoint: dict[str, Any], episodes: int) -> dict[str, Any]:
    """A longer evaluation of a checkpoint (cached in the run's state): levels are picked on more than one
    noisy reading."""
    key = str(checkpoint["step"])
    cached = run.state["confirmations"].get(key)
    if cached is None or len(cached["returns"]) < episodes:
        returns = run.evaluate(run.load_model(checkpoint), episodes, seed=run.seed + 2_000_003 + checkpoint["step"])
        cached = {"returns": returns, "mean": float(np.mean(returns)), "std": float(np.std(returns))}
        run.state["confirmations"][key] = cached
        run.save_state()
    return cached


def _random_return(run: _TrainingRun, episodes: int) -> float:
    """Mean return of uniform random actions (cached): the 0 of the run-relative level scale."""
    if "random_return" not in run.state:
        env = gym.make(run.env_id)
        env.action_space.seed(run.seed)
        returns = []
        for episode in range(episodes):
            env.reset(seed=run.seed + 3_000_017 + episode)
            total, done = 0.0, False
            while not done:
                _, reward, terminated, truncated, _ = env.step(env.action_space.sample())
                total += float(reward)
                done = terminated or truncated
            returns.append(total)
        env.close()
        run.state["random_return"] = float(np.mean(returns))
        run.save_state()
    return float(run.state["random_return"])


def select_checkpoints(
    run: _TrainingRun,
    medium_threshold: float = 100.0 / 3.0,
    medium_max_threshold: float = 70.0,
    confirm_episodes: int = 30,
    expert_candidates: int = 3,
    max_step: int | None = None,
) -> dict[str, dict[str, Any]]:
    """Pick the medium and expert checkpoints of a finished training run.

    medium: the first checkpoint whose periodic evaluation scores at least ``medium_threshold`` and whose
    longer confirmation evaluation (``confirm_episodes``) lands in ``[medium_threshold, medium_max_threshold]``;
    expert: of the ``expert_candidates`` best periodic evaluations, the best confirmed one. Scores are
    D4RL-normalized where D4RL has the env family, else relative to this run's random and best returns.
    Only checkpoints up to ``max_step`` count (a run trained further serves a shorter budget too).
    Returns ``{"medium": ..., "expert": ...}``, each the checkpoint entry plus ``confirm`` and ``score``.
    """
    checkpoints = [c for c in run.checkpoints if max_step is None or c["step"] <= max_step]
    if not checkpoints:
        raise ValueError(f"{run.dir}: no checkpoints; train the behaviour policy first")
    by_eval = sorted(checkpoints, key=lambda c: (-c["eval_mean"], c["step"]))
    expert_confirmed = [(c, _confirm(run, c, confirm_episodes)) for c in by_eval[:expert_candidates]]
    expert, expert_confirm = max(expert_confirmed, key=lambda pair: (pair[1]["mean"], -pair[0]["step"]))
    score, scale = _score_fn(run.env_id, _random_return(run, confirm_episodes), expert_confirm["mean"])
    medium = None
    for checkpoint in checkpoints:
        if score(checkpoint["eval_mean"]) < medium_threshold:
            continue
        confirm = _confirm(run, checkpoint, confirm_episodes)
        if medium_threshold <= score(confirm["mean"]) <= medium_max_threshold:
            medium = (checkpoint, confirm)
            break
        if score(confirm["mean"]) > medium_max_threshold:
            break
    if medium is None:
        raise ValueError(
            f"{run.dir}: no checkpoint's confirmed evaluation lies in the medium band "
            f"[{medium_threshold:.1f}, {medium_max_threshold:.1f}] ({scale} scores): evaluate more often "
            "(--eval-freq) or widen the band (--medium-threshold, --medium-max-threshold)"
        )
    chosen = {"medium": medium, "expert": (expert, expert_confirm)}
    return {
        level: {**checkpoint, "confirm": confirm, "score": score(confirm["mean"]), "score_scale": scale}
        for level, (checkpoint, confirm) in chosen.items()
    }


# ---------------------------------------------------------------------------------------------- rollouts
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
    obs_dim = int(np.prod(env.observation_space.shape))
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
    rng = np.random.default_rng(seed)
    space = model.action_space
    scale = (space.high - space.low) / 2

    def act(obs: np.ndarray) -> np.ndarray:
        action, _ = model.predict(obs, deterministic=run.algo == "td3")
        if run.algo == "td3":
            action = action + TD3_COLLECTION_NOISE * scale * rng.standard_normal(action.shape)
        return action

    return act


def replay_transitions(run: _TrainingRun, up_to_step: int) -> dict[str, np.ndarray]:
    """Every transition recorded during training up to a checkpoint, as episodes ordered by their end.

    Episodes still running at a resume point or at ``up_to_step`` were cut off there: they end with
    ``timeouts`` (the flag of every non-terminal episode end), so no transition is left out.
    """
    chunks = [c for c in run.checkpoints if c["step"] <= up_to_step]
    if not chunks or chunks[-1]["step"] != up_to_step:
        raise ValueError(f"{run.dir}: no checkpoint at step {up_to_step}")
    segments: list[tuple[int, int, dict[str, np.ndarray]]] = []  # (end time, env, episode arrays)
    open_episodes: dict[int, dict[str, list[np.ndarray]]] = {}
    clock = 0
    for entry in chunks:
        with np.load(run.dir / entry["transitions"]) as archive:
            chunk = {key: archive[key] for key in archive.files}
        if entry.get("resumed_before"):
            segments += _close_cut_episodes(open_episodes, clock)
            open_episodes = {}
        length, n_envs = chunk["rewards"].shape
        done = chunk["terminated"] | chunk["truncated"]
        terminal_rows = iter(chunk["terminal_observations"])
        terminal_of = {}
        for t, env_index in zip(*np.nonzero(done)):
            terminal_of[(int(t), int(env_index))] = next(terminal_rows)
        for env_index in range(n_envs):
            obs = chunk["observations"][:, env_index]
            following = np.concatenate([obs[1:], chunk["next_observations_last"][env_index][None]])
            for (t, e), terminal_obs in terminal_of.items():
                if e == env_index:
                    following[t] = terminal_obs
            ends = np.flatnonzero(done[:, env_index]) + 1
            start = 0
            for end in list(ends) + ([length] if not len(ends) or ends[-1] != length else []):
                piece = {
                    "observations": [obs[start:end]],
                    "actions": [chunk["actions"][start:end, env_index]],
                    "rewards": [chunk["rewards"][start:end, env_index]],
                    "terminals": [chunk["terminated"][start:end, env_index].copy()],
                    "timeouts": [chunk["truncated"][start:end, env_index].copy()],
                    "next_observations": [following[start:end]],
                }
                episode = open_episodes.setdefault(env_index, {key: [] for key in piece})
                for key, value in piece.items():
                    episode[key].extend(value)
                if done[end - 1, env_index]:
                    segments.append((clock + end, env_index, {k: np.concatenate(v) for k, v in episode.items()}))
                    del open_episodes[env_index]
                start = end
        clock += length
    segments += _close_cut_episodes(open_episodes, clock)
    segments.sort(key=lambda item: (item[0], item[1]))
    return {key: np.concatenate([episode[key] for _, _, episode in segments]) for key in segments[0][2]}


def _close_cut_episodes(
    open_episodes: dict[int, dict[str, list[np.ndarray]]], clock: int
) -> list[tuple[int, int, dict[str, np.ndarray]]]:
    closed = []
    for env_index, episode in open_episodes.items():
        arrays = {key: np.concatenate(value) for key, value in episode.items()}
        arrays["timeouts"][-1] = True  # cut off by an interruption or by the checkpoint
        closed.append((clock, env_index, arrays))
    return closed


def thin_episodes(arrays: dict[str, np.ndarray], max_steps: int) -> tuple[dict[str, np.ndarray], int]:
    """Keep whole episodes evenly spread in time so that about ``max_steps`` transitions remain."""
    total = len(arrays["rewards"])
    if total <= max_steps:
        return arrays, len(episode_ends_of(arrays))
    ends = episode_ends_of(arrays)
    starts = np.concatenate([[0], ends[:-1]])
    ratio, target, kept, rows = max_steps / total, 0.0, 0, []
    for start, end in zip(starts, ends):
        target += (end - start) * ratio
        if kept + (end - start) / 2 <= target:
            rows.append(np.arange(start, end))
            kept += end - start
    index = np.concatenate(rows)
    return {key: value[index] for key, value in arrays.items()}, len(rows)


def episode_ends_of(arrays: dict[str, np.ndarray]) -> np.ndarray:
    from sb3_modt.data.storage import episode_ends

    return episode_ends(arrays["terminals"], arrays["timeouts"])


# ---------------------------------------------------------------------------------------------- cards
def _versions() -> dict[str, str]:
    import gymnasium
    import mujoco
    import stable_baselines3
    import torch

    return {
        "python": platform.python_version(),
        "numpy": np.__version__,
        "gymnasium": gymnasium.__version__,
        "mujoco": mujoco.__version__,
        "stable_baselines3": stable_baselines3.__version__,
        "torch": torch.__version__,
        "platform": platform.platform(),
    }


def _score_fields(env_id: str, mean_return: float) -> dict[str, Any]:
    """D4RL-normalized fields of a card, when D4RL has reference scores for the env family."""
    try:
        low, high = reference_scores(env_id)
    except ValueError:
        return {}
    return {
        "d4rl_normalized_return_mean": float(normalized_score(env_id, mean_return)),
        "ref_min_score": low,
        "ref_max_score": high,
        "ref_scores_note": (
            f"D4RL reference returns of the {env_family(env_id)} family ({low}, {high}) were measured on the older "
            "v2 MuJoCo environments; normalized scores on Gymnasium v5 are an approximation"
        ),
    }


def _command(options: dict[str, Any]) -> str:
    flags = []
    for key, value in options.items():
        if value is None or value is False:
            continue
        flag = "--" + key.replace("_", "-")
        text = str(value)
        # argparse reads "--suffix -mini" as two options: a value starting with "-" is attached with "="
        flags.append(
            flag
            if value is True
            else f"{flag}={shlex.quote(text)}"
            if text.startswith("-")
            else f"{flag} {shlex.quote(text)}"
        )
    return "sb3-modt collect " + " ".join(flags)


def _checkpoint_summary(run: _TrainingRun, chosen: dict[str, Any]) -> dict[str, Any]:
    return {
        "checkpoint_step": chosen["step"],
        "periodic_eval_return_mean": chosen["eval_mean"],
        "periodic_eval_episodes": len(chosen["eval_returns"]),
        "eval_return_mean": chosen["confirm"]["mean"],
        "eval_return_std": chosen["confirm"]["std"],
        "eval_episodes": len(chosen["confirm"]["returns"]),
        "eval_actions": "sampled from the stochastic policy"
        if run.algo != "td3"
        else "deterministic plus N(0, 0.1) noise",
        "level_score": chosen["score"],
        "level_score_scale": chosen["score_scale"],
        **{
            f"eval_{k}": v
            for k, v in _score_fields(run.env_id, chosen["confirm"]["mean"]).items()
            if k.startswith("d4rl")
        },
    }


# ---------------------------------------------------------------------------------------------- collection
def collect(
    env_id: str,
    level: str,
    steps: int = 100_000,
    seed: int = 0,
    out: str | os.PathLike[str] = ".",
    algo: str = "sac",
    train_steps: int = 1_000_000,
    medium_threshold: float = 100.0 / 3.0,
    medium_max_threshold: float = 70.0,
    work_dir: str | os.PathLike[str] = "collect_work",
    eval_freq: int | None = None,
    eval_episodes: int = 10,
    confirm_episodes: int = 30,
    n_envs: int | None = None,
    algo_kwargs: dict[str, Any] | None = None,
    prefix: str | None = None,
    suffix: str = "",
    progress: bool = True,
    overwrite: bool = False,
    note: str | None = None,
) -> Path:
    """Collect one D4RL-style level of ``env_id`` and write it to ``out``; returns the card path.

    The file stem is ``<prefix>-<level><suffix>`` (e.g. ``hopper-medium-mini``). An existing dataset made
    by the same command is kept (``overwrite=True`` remakes it), so levels can be collected one by one.

    :param env_id: a Gymnasium id with a Box action space, e.g. ``"Hopper-v5"``
    :param level: one of ``random``, ``medium``, ``medium-replay``, ``expert``, ``medium-expert``
    :param steps: transitions per level (medium-replay: at most this many, thinned evenly in time)
    :param seed: seeds training, evaluation and collection
    :param out: folder of the datasets
    :param algo: behaviour algorithm, ``sac`` (D4RL's), ``td3`` or ``ppo``
    :param train_steps: environment steps of behaviour-policy training
    :param medium_threshold: lowest level score (D4RL-normalized) of the medium checkpoint, about a third of expert
    :param medium_max_threshold: highest level score of the medium checkpoint
    :param work_dir: where the resumable training run (checkpoints, recorded transitions) lives
    :param eval_freq: steps between checkpoints; default ``train_steps / 40``
    :param eval_episodes: episodes of each periodic evaluation (at least 10 is advised)
    :param confirm_episodes: episodes of the longer evaluation that confirms the medium and expert checkpoints
    :param n_envs: training envs (default 8 for PPO, 1 for SAC/TD3)
    :param algo_kwargs: extra constructor arguments of the behaviour algorithm
    :param prefix: file-name prefix, default from the env id (``hopper``)
    :param suffix: file-name suffix, e.g. ``-mini``
    :param progress: show tqdm progress bars
    :param overwrite: remake the dataset even if the same command already made it
    :param note: a free-text note written in the card (e.g. why this recipe deviates from D4RL's)
    """
    import torch

    torch.set_num_threads(1)
    if level not in LEVELS:
        raise ValueError(f"level: expected one of {LEVELS}, got {level!r}")
    if algo not in ALGOS:
        raise ValueError(f"algo: expected one of {ALGOS}, got {algo!r}")
    n_envs = n_envs or DEFAULT_N_ENVS[algo]
    if eval_freq is None:
        eval_freq = max(n_envs, (train_steps // 40) // n_envs * n_envs)
    prefix = prefix or default_prefix(env_id)
    out = Path(out)
    stem = out / f"{prefix}-{level}{suffix}"
    options: dict[str, Any] = {
        "env": env_id,
        "level": level,
        "steps": steps,
        "seed": seed,
        "out": str(out),
        "algo": algo,
        "train_steps": train_steps,
        "medium_threshold": round(medium_threshold, 4),
        "medium_max_threshold": medium_max_threshold,
        "eval_freq": eval_freq,
        "eval_episodes": eval_episodes,
        "confirm_episodes": confirm_episodes,
        "n_envs": n_envs,
        "prefix": prefix,
        "suffix": suffix or None,
        "work_dir": str(work_dir),
        "note": note,
    }
    if algo_kwargs:
        options["algo_kwargs"] = json.dumps(algo_kwargs, sort_keys=True)
    command = _command(options)
    card_path = card_path_for(stem)
    if card_path.exists() and not overwrite:
        try:
            existing = json.loads(card_path.read_text())
        except json.JSONDecodeError:
            existing = {}
        if existing.get("collection_options") == _comparable(options):
            logger.info("%s: already made by the same command, kept", card_path)
            return card_path

    card: dict[str, Any] = {
        "name": stem.name,
        "env_id": env_id,
        "env_version": gym.spec(env_id).version,
        "level": level,
        "seed": seed,
        "collection_steps": steps,
        "versions": _versions(),
        "command": command,
        "collection_options": _comparable(options),
    }
    if note:
        card["note"] = note
    spec_env = gym.make(env_id)
    card["action_low"] = np.asarray(spec_env.action_space.low, dtype=np.float32).tolist()
    card["action_high"] = np.asarray(spec_env.action_space.high, dtype=np.float32).tolist()
    spec_env.close()

    if level == "medium-expert":
        shared = {k: v for k, v in locals().items() if k in _COLLECT_ARGS and k not in ("level", "overwrite")}
        parts = [collect(level=part, overwrite=False, **shared) for part in ("medium", "expert")]
        arrays, _ = load_arrays_of(parts)
        part_cards = [json.loads(p.read_text()) for p in parts]
        card.update(
            behaviour_algo=algo,
            behaviour_policy={part["level"]: part["behaviour_policy"] for part in part_cards},
            **dataset_stats(arrays["rewards"], arrays["terminals"], arrays["timeouts"]),
            actions_on_bounds_fraction=actions_on_bounds_fraction(
                arrays["actions"], card["action_low"], card["action_high"]
            ),
        )
        card.update(_score_fields(env_id, card["return_mean"]))
        return save_concatenation_card(card_path, parts, card)

    run = None
    if level == "random":
        arrays = rollout(env_id, steps, seed + 10_000, policy=None, desc=f"collect {stem.name}", progress=progress)
        card["behaviour_policy"] = {"policy": "uniform random actions"}
    else:
        run = _TrainingRun(
            env_id, algo, seed, work_dir, eval_freq, eval_episodes, n_envs=n_envs, algo_kwargs=algo_kwargs
        )
        run.train(train_steps, progress=progress)
        chosen = select_checkpoints(run, medium_threshold, medium_max_threshold, confirm_episodes, max_step=train_steps)
        if level == "medium-replay":
            medium = chosen["medium"]
            replay = replay_transitions(run, medium["step"])
            total_episodes = len(episode_ends_of(replay))
            arrays, kept = thin_episodes(replay, steps)
            card["behaviour_policy"] = {
                "policy": f"every policy of the {algo} training run up to the medium checkpoint",
                "replay_transitions_total": len(replay["rewards"]),
                "replay_episodes_total": int(total_episodes),
                "thinned": bool(len(arrays["rewards"]) < len(replay["rewards"])),
                "medium": _checkpoint_summary(run, medium),
            }
        else:
            chosen_level = chosen[level]
            model = run.load_model(chosen_level)
            level_seed = seed + 10_000 * (LEVELS.index(level) + 1)
            arrays = rollout(
                env_id,
                steps,
                level_seed,
                policy=_policy_fn(run, model, level_seed),
                desc=f"collect {stem.name}",
                progress=progress,
            )
            card["behaviour_policy"] = {"policy": f"{algo} checkpoint", **_checkpoint_summary(run, chosen_level)}
        card["behaviour_algo"] = algo
        card["behaviour_algo_kwargs"] = run.algo_kwargs
        card["behaviour_n_envs"] = run.n_envs
        card["behaviour_train_steps"] = train_steps
        card["behaviour_checkpoints"] = [
            {"step": c["step"], "eval_return_mean": round(c["eval_mean"], 2), "eval_episodes": len(c["eval_returns"])}
            for c in run.checkpoints
            if c["step"] <= train_steps
        ]
    card.update(dataset_stats(arrays["rewards"], arrays["terminals"], arrays["timeouts"]))
    card["actions_on_bounds_fraction"] = actions_on_bounds_fraction(
        arrays["actions"], card["action_low"], card["action_high"]
    )
    card.update(_score_fields(env_id, card["return_mean"]))
    if level == "random":
        card["behaviour_policy"]["eval_return_mean"] = card["return_mean"]
    path = save_dataset(card_path, arrays, card)
    logger.info(
        "%s: %d transitions, %d episodes, return %.1f",
        path,
        card["n_transitions"],
        card["n_episodes"],
        card["return_mean"],
    )
    return path


_COLLECT_ARGS = (
    "env_id",
    "steps",
    "seed",
    "out",
    "algo",
    "train_steps",
    "medium_threshold",
    "medium_max_threshold",
    "work_dir",
    "eval_freq",
    "eval_episodes",
    "confirm_episodes",
    "n_envs",
    "algo_kwargs",
    "prefix",
    "suffix",
    "progress",
    "note",
)


def _comparable(options: dict[str, Any]) -> dict[str, Any]:
    """The options that define a dataset's content (not where the work dir lives)."""
    return {k: v for k, v in options.items() if k not in ("work_dir", "out")}


def load_arrays_of(parts: Sequence[Path]) -> tuple[dict[str, np.ndarray], list[dict[str, Any]]]:
    loaded = [load_arrays(part) for part in parts]
    arrays = {}
    for key in loaded[0][0]:
        pieces = []
        for part_arrays, _ in loaded:
            value = part_arrays[key]
            if key == "timeouts" and not (part_arrays["terminals"][-1] or value[-1]):
                value = value.copy()
                value[-1] = True
            pieces.append(value)
        arrays[key] = np.concatenate(pieces)
    return arrays, [card for _, card in loaded]


# ---------------------------------------------------------------------------------------------- Minari
def export_minari(path_or_card: str | os.PathLike[str], dataset_id: str) -> str:
    """Write a package-format dataset as a Minari dataset (``minari.create_dataset_from_buffers``,
    no jax needed) under ``$MINARI_DATASETS_PATH`` so that Minari tools can read it; returns its id.

    :param path_or_card: the dataset's card, data file or stem
    :param dataset_id: a Minari id such as ``"sb3-modt/hopper/medium-mini-v0"``
    """
    try:
        import minari
        from minari.data_collector import EpisodeBuffer
    except ImportError as error:
        raise ImportError("Minari export needs the optional packages: pip install 'sb3-modt[minari]'") from error
    arrays, card = load_arrays(path_or_card)
    ends = episode_ends_of(arrays)
    starts = np.concatenate([[0], ends[:-1]])
    buffers = []
    for index, (start, end) in enumerate(zip(starts, ends)):
        observations = np.concatenate([arrays["observations"][start:end], arrays["next_observations"][end - 1 : end]])
        terminations = arrays["terminals"][start:end].copy()
        truncations = arrays["timeouts"][start:end].copy()
        truncations[-1] = not terminations[-1]  # a cut-off episode is a truncation for Minari
        buffers.append(
            EpisodeBuffer(
                id=index,
                observations=observations,
                actions=arrays["actions"][start:end],
                rewards=arrays["rewards"][start:end],
                terminations=terminations,
                truncations=truncations,
            )
        )
    env_id = card["env_id"]
    minari.create_dataset_from_buffers(
        dataset_id,
        buffers,
        env=env_id,
        eval_env=env_id,
        algorithm_name=str(card.get("behaviour_algo", "random")),
        author="sb3-modt collect",
        ref_min_score=card.get("ref_min_score"),
        ref_max_score=card.get("ref_max_score"),
        description=f"{card['name']}: {card.get('command', '')}",
    )
    return dataset_id


# ---------------------------------------------------------------------------------------------- CLI
def configure_parser(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--env", default="Hopper-v5", help="Gymnasium env id with a Box action space")
    parser.add_argument("--level", default="medium", choices=(*LEVELS, "all"), help="D4RL level, or all of them")
    parser.add_argument("--steps", type=int, default=100_000, help="transitions per level")
    parser.add_argument(
        "--seed",
        type=int,
        default=0,
        help="seed of the behaviour-policy training, its evaluations and the collected episodes; one training "
        "run (<work dir>/<env>-<algo>-seed<seed>) serves every level of a seed",
    )
    parser.add_argument("--out", default="datasets", help="folder of the datasets")
    parser.add_argument("--algo", default="sac", choices=ALGOS, help="behaviour algorithm (D4RL used SAC)")
    parser.add_argument("--train-steps", type=int, default=1_000_000, help="behaviour-policy training steps")
    parser.add_argument(
        "--medium-threshold", type=float, default=100.0 / 3.0, help="lowest D4RL-normalized eval of medium"
    )
    parser.add_argument(
        "--medium-max-threshold", type=float, default=70.0, help="highest D4RL-normalized eval of medium"
    )
    parser.add_argument(
        "--eval-freq", type=int, default=None, help="steps between checkpoints (default train-steps/40)"
    )
    parser.add_argument("--eval-episodes", type=int, default=10, help="episodes per periodic evaluation")
    parser.add_argument("--confirm-episodes", type=int, default=30, help="episodes of the confirming evaluation")
    parser.add_argument("--n-envs", type=int, default=None, help="training envs (PPO 8, SAC/TD3 1)")
    parser.add_argument(
        "--algo-kwargs", type=json.loads, default=None, help="JSON constructor arguments, e.g. '{\"n_steps\": 512}'"
    )
    parser.add_argument("--prefix", default=None, help="file-name prefix (default from the env id)")
    parser.add_argument("--suffix", default="", help="file-name suffix, e.g. -mini")
    parser.add_argument("--work-dir", default="collect_work", help="resumable training runs live here")
    parser.add_argument("--overwrite", action="store_true", help="remake datasets that already exist")
    parser.add_argument("--note", default=None, help="free-text note written in each dataset card")
    parser.add_argument("--no-progress", action="store_true", help="hide progress bars")
    parser.add_argument(
        "--minari", action="store_true", help="also write each level as a Minari dataset (sb3-modt/<prefix>/<level>-v0)"
    )


def main(args: argparse.Namespace) -> int:
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s: %(message)s")
    levels = LEVELS if args.level == "all" else (args.level,)
    for level in levels:
        path = collect(
            args.env,
            level,
            steps=args.steps,
            seed=args.seed,
            out=args.out,
            algo=args.algo,
            train_steps=args.train_steps,
            medium_threshold=args.medium_threshold,
            medium_max_threshold=args.medium_max_threshold,
            work_dir=args.work_dir,
            eval_freq=args.eval_freq,
            eval_episodes=args.eval_episodes,
            confirm_episodes=args.confirm_episodes,
            n_envs=args.n_envs,
            algo_kwargs=args.algo_kwargs,
            prefix=args.prefix,
            suffix=args.suffix,
            progress=not args.no_progress,
            overwrite=args.overwrite,
            note=args.note,
        )
        card = json.loads(path.read_text())
        normalized = card.get("d4rl_normalized_return_mean")
        print(
            f"{card['name']}: {card['n_transitions']} transitions, {card['n_episodes']} episodes, "
            f"return {card['return_mean']:.1f} ± {card['return_std']:.1f}"
            + (f", D4RL-normalized {normalized:.1f}" if normalized is not None else "")
            + f" -> {path}"
        )
        if args.minari:
            prefix = args.prefix or default_prefix(args.env)
            print(f"minari: {export_minari(path, f'sb3-modt/{prefix}/{level}{args.suffix}-v0')}")
    return 0


if __name__ == "__main__":
    from sb3_modt.cli import main as cli_main

    sys.exit(cli_main(["collect", *sys.argv[1:]]))

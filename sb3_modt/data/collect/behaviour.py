"""The behaviour-policy training run: one resumable SB3 training of an ``(env, algo, seed)``.

The run lives in ``work_dir/<env>-<algo>-seed<seed>/``: ``state.json`` (settings, the checkpoints and
their evaluations, cached confirmations), ``checkpoints/model_<step>.zip``, ``transitions/chunk_<step>.npz``
(every transition generated since the previous checkpoint) and, for off-policy algorithms, the latest
``replay_buffer.pkl``. A checkpoint exists once ``state.json`` names it, so a killed run resumes from
its last named checkpoint and drops the files written after it.
"""

from __future__ import annotations

import json
import logging
import os
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import torch as th
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.off_policy_algorithm import OffPolicyAlgorithm
from stable_baselines3.common.preprocessing import is_image_space
from stable_baselines3.common.torch_layers import BaseFeaturesExtractor
from stable_baselines3.common.vec_env import VecTransposeImage, unwrap_vec_wrapper
from tqdm.auto import tqdm

from sb3_modt.files import atomic_write, atomic_write_json

logger = logging.getLogger("sb3_modt.data.collect")

ALGOS = ("sac", "td3", "ppo", "ppo_tanh")

# Constructor defaults per behaviour algorithm (SB3 defaults otherwise). PPO follows the measured
# recipe (8 envs, n_steps 512, batch 64; README, The embedded datasets); the off-policy ones D4RL's single env.
DEFAULT_ALGO_KWARGS: dict[str, dict[str, Any]] = {
    "ppo": {"n_steps": 512, "batch_size": 64},
    "ppo_tanh": {"n_steps": 512, "batch_size": 64},
    "sac": {"learning_starts": 10_000},
    "td3": {"learning_starts": 10_000},
}
DEFAULT_N_ENVS = {"ppo": 8, "ppo_tanh": 8, "sac": 1, "td3": 1}
# ``ppo_tanh``: PPO whose Gaussian acts through tanh, a = low + (tanh(u) + 1) (high - low) / 2, as SAC's
# and D4RL's policies do: its actions lie inside the bounds where a clipped Gaussian (``ppo``) puts
# many exactly on them. The tanh is part of the training envs, so PPO itself is unchanged.
SQUASHED = ("ppo_tanh",)
RAW_BOUND = 10.0
# The behaviour algorithms that act in a Discrete or MultiDiscrete action space (SB3's PPO does, its SAC
# and TD3 do not; ppo_tanh squashes a Box).
DISCRETE_ALGOS = ("ppo",)


def is_discrete(space: gym.spaces.Space) -> bool:  # type: ignore[type-arg]
    return isinstance(space, (gym.spaces.Discrete, gym.spaces.MultiDiscrete))


def check_algo_fits(algo: str, env_id: str, space: gym.spaces.Space) -> None:  # type: ignore[type-arg]
    """Refuse, before anything is trained, an action space the behaviour algorithm cannot act in."""
    if is_discrete(space):
        if algo not in DISCRETE_ALGOS:
            raise ValueError(
                f"{env_id} has a {space} action space, which --algo {algo} cannot act in; "
                f"discrete actions are collected with --algo {' or '.join(DISCRETE_ALGOS)}"
            )
        if isinstance(space, gym.spaces.MultiDiscrete) and space.nvec.ndim != 1:
            raise ValueError(f"{env_id}: a MultiDiscrete action space needs a flat nvec, got {space}")
    elif not isinstance(space, gym.spaces.Box):
        raise ValueError(f"{env_id} has a {space} action space; collect needs Box, Discrete or MultiDiscrete actions")


class PackedObservations:
    """Frames or Dict observations as one float32 row a step in the collector's buffers (a frame raveled; a Dict's
    keys each raveled, in the space's key order), so that recording, replay and thinning handle them as they
    handle vectors; :meth:`unpack` gives the frames, or each key's array, back in their dtype and shape before a
    dataset is saved. Exact for the values such spaces hold: uint8 images, 0/1 frames, integer entries below
    2**24 (MiniGrid's image and direction, MinAtar's and Atari's frames).

    :param space: an image Box (2 or more dimensions), or a Dict of Box, Discrete, MultiDiscrete and MultiBinary
        entries (no Text: drop it first)
    """

    def __init__(self, space: gym.spaces.Dict | gym.spaces.Box) -> None:
        from sb3_modt.common.observations import ObservationCoding

        self.space = space
        self.entries = ObservationCoding.from_space(space).entries
        parts = space.spaces if isinstance(space, gym.spaces.Dict) else {"": space}
        for entry in self.entries:
            sub = parts[entry.key]
            if np.issubdtype(entry.dtype, np.integer) and isinstance(sub, gym.spaces.Box):
                if max(abs(float(np.min(sub.low))), float(np.max(sub.high))) >= 2**24:
                    name = f"observation key {entry.key!r}" if entry.key else "the observations"
                    raise ValueError(f"{name}: integers beyond 2**24 ({sub}) cannot be collected")
        self.sizes = [int(np.prod(entry.shape)) for entry in self.entries]
        self.dim = sum(self.sizes)

    def _parts(self, observation: Any) -> list[np.ndarray]:
        if isinstance(self.space, gym.spaces.Dict):
            return [np.asarray(observation[entry.key]) for entry in self.entries]
        return [np.asarray(observation)]

    def pack(self, observation: Any) -> np.ndarray:
        """float32 ``(n, dim)`` of a batch of observations (frames ``(n, *shape)``, or ``{key: (n, *shape)}``),
        or ``(dim,)`` of one."""
        parts = self._parts(observation)
        single = parts[0].shape == self.entries[0].shape
        rows = [part.astype(np.float32).reshape(-1 if not single else 1, size) for part, size in zip(parts, self.sizes)]
        packed = np.concatenate(rows, axis=1)
        return packed[0] if single else packed

    def unpack(self, packed: np.ndarray) -> np.ndarray | dict[str, np.ndarray]:
        """The frames ``(n, *shape)``, or each key's array, in the stored dtype, from rows of :meth:`pack`."""
        out, start = {}, 0
        for entry, size in zip(self.entries, self.sizes):
            values = packed[:, start : start + size].reshape(len(packed), *entry.shape)
            out[entry.key] = values.astype(entry.dtype)
            start += size
        return out if isinstance(self.space, gym.spaces.Dict) else out[""]


def observation_packer(env_id: str, space: gym.spaces.Space) -> PackedObservations | None:  # type: ignore[type-arg]
    """The packing of frames (a Box of 2 or more dimensions) or of a Dict observation space, None for a flat Box;
    a Dict entry it cannot hold is refused, naming it."""
    if isinstance(space, gym.spaces.Box) and len(space.shape) < 2:
        return None
    if not isinstance(space, (gym.spaces.Dict, gym.spaces.Box)):
        raise ValueError(f"{env_id}: collection needs a Box or Dict observation space, got {space}")
    entries = (gym.spaces.Box, gym.spaces.Discrete, gym.spaces.MultiDiscrete, gym.spaces.MultiBinary)
    other = [key for key, sub in getattr(space, "spaces", {}).items() if not isinstance(sub, entries)]
    if other:
        raise ValueError(
            f"{env_id}: the observation key {other[0]!r} is a {type(space.spaces[other[0]]).__name__} space, which has "  # type: ignore[union-attr]
            "no array layout (a Dict's entries may be Box, Discrete, MultiDiscrete or MultiBinary); drop it with a "
            "wrapper (MiniGrid's Text mission: sb3_modt.envs.DropMission, or the ids it registers, e.g. "
            "'sb3_modt.envs:MiniGrid-DoorKey-5x5-NoMission-v0')"
        )
    try:
        return PackedObservations(space)
    except ValueError as error:
        raise ValueError(f"{env_id}: {error}") from None


def stored_actions(actions: Any, rows: int, space: gym.spaces.Space) -> np.ndarray:  # type: ignore[type-arg]
    """Actions as the datasets store them: float32 ``(rows, act_dim)`` for a Box, int64 ``(rows, entries)``
    for a discrete space (one column for ``Discrete``)."""
    if is_discrete(space):
        return np.asarray(actions, dtype=np.int64).reshape(rows, -1).copy()
    return np.asarray(actions, dtype=np.float32).reshape(rows, -1).copy()


def squash_actions(raw: np.ndarray, low: np.ndarray, high: np.ndarray) -> np.ndarray:
    """The env action of a ``ppo_tanh`` policy output (float64 tanh, then float32: on a bound only
    where tanh rounds to 1 in float32, |u| > 9)."""
    squashed = np.tanh(np.asarray(raw, dtype=np.float64))
    return (low + (squashed + 1.0) * (high - low) / 2.0).astype(np.float32)


class TanhActions(gym.ActionWrapper):  # type: ignore[type-arg]
    """Exposes the action space ``[-RAW_BOUND, RAW_BOUND]``; applies :func:`squash_actions` on the way in."""

    def __init__(self, env: gym.Env) -> None:  # type: ignore[type-arg]
        super().__init__(env)
        space = env.action_space
        if not (isinstance(space, gym.spaces.Box) and np.isfinite(space.low).all() and np.isfinite(space.high).all()):
            raise ValueError(f"ppo_tanh: needs a Box action space with finite bounds, got {space}")
        self.low, self.high = space.low.astype(np.float64), space.high.astype(np.float64)
        # SB3 asks for finite bounds; beyond +-10, tanh is 1 in float32 anyway, so the clip changes nothing.
        self.action_space = gym.spaces.Box(-RAW_BOUND, RAW_BOUND, shape=space.shape, dtype=np.float32)

    def action(self, action: np.ndarray) -> np.ndarray:
        return squash_actions(action, self.low, self.high)


class RunningObsNormalizer(BaseFeaturesExtractor):
    """The policy's input layer: ``clip((obs - mean) / sqrt(var + 1e-8), -10, 10)``, as rl-zoo's
    ``normalize: true`` (VecNormalize) gives PPO on HalfCheetah, but inside the network.

    The statistics are buffers of the model, so a saved checkpoint acts on raw observations wherever it
    runs (periodic evaluation, confirmation, the rollouts of a level) and the collector records the
    env's own observations. They change only through :meth:`observe`, which the collector calls once per
    training step with the observations the policy acted on; evaluations leave them alone.
    Enabled by ``"normalize_observations": true`` in the behaviour algorithm's arguments.
    """

    CLIP = 10.0
    mean: th.Tensor
    var: th.Tensor
    count: th.Tensor

    def __init__(self, observation_space: gym.spaces.Box) -> None:
        size = int(np.prod(observation_space.shape))  # type: ignore[arg-type]
        super().__init__(observation_space, features_dim=size)
        self.register_buffer("mean", th.zeros(size, dtype=th.float64))
        self.register_buffer("var", th.ones(size, dtype=th.float64))
        self.register_buffer("count", th.tensor(1e-4, dtype=th.float64))

    def forward(self, observations: th.Tensor) -> th.Tensor:
        flat = observations.flatten(1)
        scaled = (flat.double() - self.mean) / th.sqrt(self.var + 1e-8)
        return scaled.clamp(-self.CLIP, self.CLIP).to(flat.dtype)

    @th.no_grad()
    def observe(self, observations: np.ndarray) -> None:
        """Merge a batch ``(n, obs_dim)`` into the running mean and variance (Chan et al.'s parallel update)."""
        batch = th.as_tensor(np.asarray(observations), dtype=th.float64, device=self.mean.device).flatten(1)
        n = float(batch.shape[0])
        batch_mean, batch_var = batch.mean(0), batch.var(0, unbiased=False)
        total = self.count + n
        delta = batch_mean - self.mean
        self.var.copy_((self.var * self.count + batch_var * n + delta.square() * self.count * n / total) / total)
        self.mean.add_(delta * n / total)
        self.count.copy_(total)


def _normalizers(model: Any) -> list[RunningObsNormalizer]:
    return [module for module in model.policy.modules() if isinstance(module, RunningObsNormalizer)]


ACTIVATIONS = {"relu": th.nn.ReLU, "tanh": th.nn.Tanh, "elu": th.nn.ELU}


def _constructor_kwargs(algo_kwargs: dict[str, Any]) -> dict[str, Any]:
    """The JSON-friendly behaviour arguments as SB3 takes them: ``normalize_observations`` becomes the
    policy's :class:`RunningObsNormalizer`, ``policy_kwargs.activation_fn`` a name (``"relu"``) its class."""
    kwargs = dict(algo_kwargs)
    policy_kwargs = dict(kwargs.pop("policy_kwargs", None) or {})
    if kwargs.pop("normalize_observations", False):
        policy_kwargs["features_extractor_class"] = RunningObsNormalizer
    activation = policy_kwargs.get("activation_fn")
    if isinstance(activation, str):
        if activation not in ACTIVATIONS:
            raise ValueError(
                f"algo_kwargs: policy_kwargs.activation_fn must be one of {sorted(ACTIVATIONS)}, got {activation!r}"
            )
        policy_kwargs["activation_fn"] = ACTIVATIONS[activation]
    if policy_kwargs:
        kwargs["policy_kwargs"] = policy_kwargs
    return kwargs


TD3_COLLECTION_NOISE = 0.1  # TD3's policy is deterministic: D4RL-style datasets add its Gaussian exploration noise


def _algo_class(algo: str) -> Any:
    from stable_baselines3 import PPO, SAC, TD3

    classes = {"ppo": PPO, "ppo_tanh": PPO, "sac": SAC, "td3": TD3}
    if algo not in classes:
        raise ValueError(f"algo: expected one of {ALGOS}, got {algo!r}")
    return classes[algo]


def run_dir_for(work_dir: str | os.PathLike[str], env_id: str, algo: str, seed: int) -> Path:
    """The folder of the behaviour-policy training run that serves every level of ``(env, algo, seed)``."""
    safe_env = env_id.replace("/", "_").replace(":", "_")
    return Path(work_dir) / f"{safe_env}-{algo}-seed{seed}"


def _save_through_path(target: Path, save: Callable[[Path], object]) -> None:
    """Atomic write for SB3's writers that take a path, not a handle (``save``, ``save_replay_buffer``):
    they write a temporary file beside ``target`` (same suffix, so SB3 adds none), which is flushed to
    disk and renamed onto ``target``. Handles go through :func:`sb3_modt.files.atomic_write`."""
    temporary = target.with_name(f".tmp_{target.name}")
    try:
        save(temporary)
        with open(temporary, "rb+") as handle:
            os.fsync(handle.fileno())
        os.replace(temporary, target)
    except BaseException:
        temporary.unlink(missing_ok=True)
        raise


def _channel_last(image: Any) -> np.ndarray:
    """Undo ``VecTransposeImage.transpose_image``: ``(C, H, W)`` -> ``(H, W, C)``, batched or not."""
    image = np.asarray(image)
    return np.transpose(image, (1, 2, 0) if image.ndim == 3 else (0, 2, 3, 1))


class _RecordAndCheckpoint(BaseCallback):
    """SB3 callback that records every transition the behaviour policy generates, and every
    ``eval_freq`` steps evaluates the policy, saves a checkpoint and flushes the transitions."""

    def __init__(self, run: _TrainingRun, progress: tqdm) -> None:
        super().__init__()
        self.run = run
        self.progress = progress
        self.pending: dict[str, np.ndarray] | None = None
        self.normalizers: list[RunningObsNormalizer] = []
        self.transposer: VecTransposeImage | None = None
        self._reset_buffers()

    def _init_callback(self) -> None:
        self.normalizers = _normalizers(self.model)
        env = self.model.get_env()
        found = unwrap_vec_wrapper(env, VecTransposeImage) if env is not None else None
        self.transposer = found if isinstance(found, VecTransposeImage) else None

    def _reset_buffers(self) -> None:
        self.obs: list[np.ndarray] = []
        self.actions: list[np.ndarray] = []
        self.rewards: list[np.ndarray] = []
        self.terminated: list[np.ndarray] = []
        self.truncated: list[np.ndarray] = []
        self.terminal_obs: list[np.ndarray] = []
        self.next_obs_last: np.ndarray | None = None

    def _flat(self, observation: Any) -> np.ndarray:
        """float32 rows of observations in the env's own layout: as they are for a Box, packed for a Dict
        (:class:`PackedObservations`)."""
        packer, observation = self.run.packer, self._env_layout(observation)
        return np.asarray(observation if packer is None else packer.pack(observation), dtype=np.float32)

    def _env_layout(self, observation: Any) -> Any:
        """``observation`` as the env returns it. SB3 wraps the learner's env in ``VecTransposeImage`` where
        the observations hold a channel-last uint8 image (MiniGrid's view), so what the learner sees (its last,
        new and terminal observations) is channel-first; the datasets keep the env's layout, as the levels
        rolled out from the env do."""
        transposer = self.transposer
        if transposer is None or transposer.skip:
            return observation
        if isinstance(observation, dict):
            keys = transposer.image_space_keys
            return {key: _channel_last(value) if key in keys else value for key, value in observation.items()}
        return _channel_last(observation)

    def _on_step(self) -> bool:
        obs = self._flat(self.model._last_obs)  # (n_envs, obs_dim), before the step
        actions = self.run.executed_actions(self.locals.get("clipped_actions", self.locals.get("actions")))
        dones = np.asarray(self.locals["dones"], dtype=bool)
        infos = self.locals["infos"]
        truncated = np.array([bool(info.get("TimeLimit.truncated", False)) for info in infos]) & dones
        self.obs.append(obs.copy())
        for normalizer in self.normalizers:
            normalizer.observe(obs)
        self.actions.append(stored_actions(actions, len(dones), self.model.action_space))
        self.rewards.append(np.asarray(self.locals["rewards"], dtype=np.float32).copy())
        self.terminated.append(dones & ~truncated)
        self.truncated.append(truncated)
        for index in np.flatnonzero(dones):
            self.terminal_obs.append(self._flat(infos[index]["terminal_observation"]))
        self.next_obs_last = self._flat(self.locals["new_obs"]).copy()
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
        assert chunk is not None  # set by _on_step before either caller runs
        self.run.checkpoint(self.model, chunk)

    def _flush(self) -> dict[str, np.ndarray]:
        obs_dim = self.obs[0].shape[1]
        assert self.next_obs_last is not None  # set by every _on_step
        chunk = {
            "observations": np.stack(self.obs),  # (T, n_envs, obs_dim)
            "actions": np.stack(self.actions),  # (T, n_envs, act_dim), int64 entries for discrete actions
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
        self._bounds: tuple[np.ndarray, np.ndarray] | None = None  # the env's action bounds (ppo_tanh)
        self.seed = seed
        self.dir = run_dir_for(work_dir, env_id, algo, seed)
        self.eval_freq = eval_freq
        self.eval_episodes = eval_episodes
        self.n_envs = n_envs or DEFAULT_N_ENVS[algo]
        self.algo_kwargs = {**DEFAULT_ALGO_KWARGS[algo], **(algo_kwargs or {})}
        self._packer: tuple[PackedObservations | None] | None = None
        self.state_path = self.dir / "state.json"
        self.state: dict[str, Any] = self._load_state()
        self.resumed_at: int | None = None
        self.train_goal = self.trained_steps

    @property
    def packer(self) -> PackedObservations | None:
        """How the run's Dict observations are packed into rows (None for a Box), from the env's space."""
        if self._packer is None:
            spec_env = gym.make(self.env_id)
            self._packer = (observation_packer(self.env_id, spec_env.observation_space),)
            spec_env.close()
        return self._packer[0]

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
        atomic_write_json(self.state_path, self.state)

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

        wrapper = TanhActions if self.algo in SQUASHED else None
        return make_vec_env(self.env_id, n_envs=n_envs, seed=seed, wrapper_class=wrapper)

    def executed_actions(self, actions: Any) -> np.ndarray:
        """What the env executed for the policy's ``actions`` (the squashed ones for ``ppo_tanh``)."""
        if self.algo not in SQUASHED:
            return np.asarray(actions)
        if self._bounds is None:
            env = TanhActions(gym.make(self.env_id))  # checks the space is a bounded Box
            self._bounds = (env.low, env.high)
            env.close()
        return squash_actions(actions, *self._bounds)

    def evaluate(self, model: Any, episodes: int, seed: int) -> list[float]:
        """Returns of ``episodes`` episodes with actions sampled from the stochastic policy."""
        from stable_baselines3.common.evaluation import evaluate_policy

        env = self.make_env(min(episodes, 10), seed)
        try:
            if self.algo == "td3":
                returns: list[float] = _evaluate_noisy(model, env, episodes, seed)
            else:
                returns, _ = evaluate_policy(  # type: ignore[assignment]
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
        model_rel = f"checkpoints/model_{step:09d}.zip"
        chunk_rel = f"transitions/chunk_{step:09d}.npz"
        _save_through_path(self.dir / model_rel, model.save)
        atomic_write(self.dir / chunk_rel, lambda handle: np.savez(handle, **chunk))  # type: ignore[arg-type]
        if hasattr(model, "replay_buffer") and model.replay_buffer is not None:
            _save_through_path(self.dir / "replay_buffer.pkl", model.save_replay_buffer)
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
        """Train (or resume training) until ``train_steps`` environment steps are checkpointed.

        PyTorch runs on the process's thread count: ``sb3-modt collect`` sets it to one.
        """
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
        model, env = self._resume_model() if self.checkpoints else self._new_model(train_steps)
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

    def _resume_model(self) -> tuple[Any, Any]:
        """The last checkpoint's model (and replay buffer) on fresh envs, re-seeded at the checkpoint."""
        self.resumed_at = self.trained_steps
        env = self.make_env(self.n_envs, seed=self.seed + 7919 * (1 + self.trained_steps))
        model = _algo_class(self.algo).load(self.dir / self.checkpoints[-1]["model"], env=env, device="cpu")
        model.set_random_seed(self.seed + self.trained_steps)
        buffer_path = self.dir / "replay_buffer.pkl"
        if hasattr(model, "replay_buffer") and buffer_path.exists():
            model.load_replay_buffer(buffer_path)
        logger.info("%s: resuming from checkpoint at step %d", self.dir.name, self.trained_steps)
        return model, env

    def _new_model(self, train_steps: int) -> tuple[Any, Any]:
        env = self.make_env(self.n_envs, seed=self.seed)
        kwargs = _constructor_kwargs(self.algo_kwargs)
        if self.algo == "td3" and "action_noise" not in kwargs:
            from stable_baselines3.common.noise import NormalActionNoise

            n_actions = int(np.prod(env.action_space.shape))
            kwargs["action_noise"] = NormalActionNoise(np.zeros(n_actions), TD3_COLLECTION_NOISE * np.ones(n_actions))
        if self.algo in ("sac", "td3"):
            # SB3's default size, grown so that the first run's history never wraps (D4RL kept all of it)
            kwargs.setdefault("buffer_size", max(1_000_000, train_steps))
        policy = "MlpPolicy"
        if isinstance(self.packer.space if self.packer else None, gym.spaces.Box):
            # Frames: SB3's CnnPolicy (NatureCNN) where its convolutions fit an image (Atari's 84 x 84), else SB3
            # flattens them (MinAtar's 10 x 10 x n of 0/1, whose channels SB3 would not transpose for a CNN).
            from sb3_modt.common.extractors import NATURE_CNN_MIN_SIDE, channel_first

            space = channel_first(env.observation_space)  # as SB3's VecTransposeImage will give it
            if is_image_space(space) and min(space.shape[1:]) >= NATURE_CNN_MIN_SIDE:  # type: ignore[index]
                policy = "CnnPolicy"
        elif self.packer is not None:
            # SB3's CombinedExtractor gives every image NatureCNN, whose convolutions need 36 pixels a side:
            # MiniGrid's 7 x 7 view gets the small MinAtarCNN of this package's MultiInputExtractor instead.
            from sb3_modt.common.extractors import MultiInputExtractor

            policy = "MultiInputPolicy"
            kwargs["policy_kwargs"] = {
                "features_extractor_class": MultiInputExtractor,
                **kwargs.get("policy_kwargs", {}),
            }
        model = _algo_class(self.algo)(policy, env, seed=self.seed, device="cpu", verbose=0, **kwargs)
        return model, env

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

"""``collect()``: one D4RL-style level, from its training run and checkpoints to its card and data file."""

from __future__ import annotations

import json
import logging
import os
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

from sb3_modt.data.collect.behaviour import (
    ALGOS,
    DEFAULT_N_ENVS,
    _TrainingRun,
    check_algo_fits,
    is_discrete,
    observation_packer,
)
from sb3_modt.data.collect.cards import (
    _behaviour_fields,
    _checkpoint_summary,
    _command,
    _comparable,
    _data_fields,
    _reference_fields,
    _versions,
)
from sb3_modt.data.collect.levels import LEVELS, select_checkpoints
from sb3_modt.data.collect.replay import episode_ends_of, replay_transitions, thin_episodes
from sb3_modt.data.collect.rollouts import _policy_fn, rollout
from sb3_modt.data.storage import (
    _joined,
    card_path_for,
    discrete_space_to_json,
    load_arrays,
    save_concatenation_card,
    save_dataset,
)
from sb3_modt.envs import env_spec

logger = logging.getLogger("sb3_modt.data.collect")


def default_prefix(env_id: str) -> str:
    """``"hopper"`` for ``"Hopper-v5"``: the file-name prefix of an env's datasets."""
    return env_id.split(":")[-1].split("/")[-1].rsplit("-v", 1)[0].lower()


@dataclass(frozen=True)
class _Settings:
    """The resolved arguments of a :func:`collect` call, shared by every level of one command."""

    env_id: str
    steps: int
    seed: int
    out: Path
    algo: str
    train_steps: int
    medium_threshold: float
    medium_max_threshold: float
    work_dir: str | os.PathLike[str]
    eval_freq: int
    eval_episodes: int
    confirm_episodes: int
    n_envs: int
    algo_kwargs: dict[str, Any] | None
    prefix: str
    suffix: str
    progress: bool
    note: str | None

    def stem(self, level: str) -> Path:
        return self.out / f"{self.prefix}-{level}{self.suffix}"

    def options(self, level: str) -> dict[str, Any]:
        """The command's options, in the order of its flags (the card's ``command``)."""
        options: dict[str, Any] = {
            "env": self.env_id,
            "level": level,
            "steps": self.steps,
            "seed": self.seed,
            "out": str(self.out),
            "algo": self.algo,
            "train_steps": self.train_steps,
            "medium_threshold": round(self.medium_threshold, 4),
            "medium_max_threshold": self.medium_max_threshold,
            "eval_freq": self.eval_freq,
            "eval_episodes": self.eval_episodes,
            "confirm_episodes": self.confirm_episodes,
            "n_envs": self.n_envs,
            "prefix": self.prefix,
            "suffix": self.suffix or None,
            "work_dir": str(self.work_dir),
            "note": self.note,
        }
        if self.algo_kwargs:
            options["algo_kwargs"] = json.dumps(self.algo_kwargs, sort_keys=True)
        return options

    def training_run(self) -> _TrainingRun:
        return _TrainingRun(
            self.env_id,
            self.algo,
            self.seed,
            self.work_dir,
            self.eval_freq,
            self.eval_episodes,
            n_envs=self.n_envs,
            algo_kwargs=self.algo_kwargs,
        )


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
    PyTorch runs on the process's thread count, which changes its floating-point sums: the same arguments
    reproduce the same dataset at the same thread count (``sb3-modt collect`` runs on one thread).

    :param env_id: a Gymnasium id with a Box action space, e.g. ``"Hopper-v5"``, or a Discrete / MultiDiscrete
        one collected with ``algo="ppo"``, e.g. ``"LunarLander-v3"``
    :param level: one of ``random``, ``medium``, ``medium-replay``, ``expert``, ``medium-expert``
    :param steps: transitions per level (medium-replay: at most this many, thinned evenly in time)
    :param seed: seeds training, evaluation and collection
    :param out: folder of the datasets
    :param algo: behaviour algorithm, ``sac`` (D4RL's), ``td3``, ``ppo`` or ``ppo_tanh``; discrete actions: ``ppo``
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
    if level not in LEVELS:
        raise ValueError(f"level: expected one of {LEVELS}, got {level!r}")
    if algo not in ALGOS:
        raise ValueError(f"algo: expected one of {ALGOS}, got {algo!r}")
    spec_env = gym.make(env_id)
    check_algo_fits(algo, env_id, spec_env.action_space)
    observation_packer(env_id, spec_env.observation_space)  # a Text entry (MiniGrid's mission) is refused first
    spec_env.close()
    n_envs = n_envs or DEFAULT_N_ENVS[algo]
    settings = _Settings(
        env_id=env_id,
        steps=steps,
        seed=seed,
        out=Path(out),
        algo=algo,
        train_steps=train_steps,
        medium_threshold=medium_threshold,
        medium_max_threshold=medium_max_threshold,
        work_dir=work_dir,
        eval_freq=max(n_envs, (train_steps // 40) // n_envs * n_envs) if eval_freq is None else eval_freq,
        eval_episodes=eval_episodes,
        confirm_episodes=confirm_episodes,
        n_envs=n_envs,
        algo_kwargs=algo_kwargs,
        prefix=prefix or default_prefix(env_id),
        suffix=suffix,
        progress=progress,
        note=note,
    )
    return _collect_level(settings, level, overwrite)


def _collect_level(settings: _Settings, level: str, overwrite: bool) -> Path:
    options = settings.options(level)
    card_path = card_path_for(settings.stem(level))
    if not overwrite and _made_by(card_path, options):
        logger.info("%s: already made by the same command, kept", card_path)
        return card_path
    card = _card_header(settings, level, options)
    if level == "medium-expert":
        return _save_medium_expert(settings, card_path, card)
    if level == "random":
        arrays = _random_level(settings, card)
    else:
        arrays = _trained_level(settings, level, card)
    card.update(_data_fields(settings.env_id, arrays, card))
    packer = observation_packer(settings.env_id, _observation_space(settings.env_id))
    if packer is not None:  # frames, or each key of a Dict observation, back in their own shape and dtype
        for key in ("observations", "next_observations"):
            arrays[key] = packer.unpack(arrays[key])  # type: ignore[assignment]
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


def _made_by(card_path: Path, options: dict[str, Any]) -> bool:
    """Whether the card at ``card_path`` records a collection with the same content-defining options."""
    if not card_path.exists():
        return False
    try:
        existing = json.loads(card_path.read_text())
    except json.JSONDecodeError:
        existing = {}
    return bool(existing.get("collection_options") == _comparable(options))


def _card_header(settings: _Settings, level: str, options: dict[str, Any]) -> dict[str, Any]:
    """The card's provenance and the env's action bounds, before any data exists."""
    card: dict[str, Any] = {
        "name": settings.stem(level).name,
        "env_id": settings.env_id,
        "env_version": env_spec(settings.env_id).version,
        "level": level,
        "seed": settings.seed,
        "collection_steps": settings.steps,
        "versions": _versions(settings.env_id),
        "command": _command(options),
        "collection_options": _comparable(options),
    }
    if settings.note:
        card["note"] = settings.note
    spec_env = gym.make(settings.env_id)
    space, observation_space = spec_env.action_space, spec_env.observation_space
    spec_env.close()
    if observation_packer(settings.env_id, observation_space) is not None:  # frames or a Dict (a Text entry refused)
        from sb3_modt.common.save_util import space_to_json

        card["observation_space"] = space_to_json(observation_space)
    if is_discrete(space):
        card["action_space"] = discrete_space_to_json(space)  # type: ignore[arg-type]
    else:
        card["action_low"] = np.asarray(space.low, dtype=np.float32).tolist()  # type: ignore[attr-defined]
        card["action_high"] = np.asarray(space.high, dtype=np.float32).tolist()  # type: ignore[attr-defined]
    return card


def _save_medium_expert(settings: _Settings, card_path: Path, card: dict[str, Any]) -> Path:
    """The medium and expert levels (collected first if needed), declared as one concatenated dataset."""
    parts = [_collect_level(settings, part, overwrite=False) for part in ("medium", "expert")]
    arrays, _ = load_arrays_of(parts)
    part_cards = [json.loads(p.read_text()) for p in parts]
    card.update(
        behaviour_algo=settings.algo,
        behaviour_policy={part["level"]: part["behaviour_policy"] for part in part_cards},
        **{key: part_cards[0][key] for key in ("reference_returns",) if key in part_cards[0]},
        **_data_fields(settings.env_id, arrays, card),
    )
    return save_concatenation_card(card_path, parts, card)


def _observation_space(env_id: str) -> gym.spaces.Space:  # type: ignore[type-arg]
    spec_env = gym.make(env_id)
    space = spec_env.observation_space
    spec_env.close()
    return space


def _level_seed(seed: int, level: str) -> int:
    return seed + 10_000 * (LEVELS.index(level) + 1)


def _random_level(settings: _Settings, card: dict[str, Any]) -> dict[str, np.ndarray]:
    card["behaviour_policy"] = {"policy": "uniform random actions"}
    return rollout(
        settings.env_id,
        settings.steps,
        _level_seed(settings.seed, "random"),
        policy=None,
        desc=f"collect {card['name']}",
        progress=settings.progress,
    )


def _trained_level(settings: _Settings, level: str, card: dict[str, Any]) -> dict[str, np.ndarray]:
    """``medium``, ``medium-replay`` or ``expert``: train (or resume) the behaviour run, pick its checkpoints."""
    run = settings.training_run()
    run.train(settings.train_steps, progress=settings.progress)
    chosen = select_checkpoints(
        run,
        settings.medium_threshold,
        settings.medium_max_threshold,
        settings.confirm_episodes,
        max_step=settings.train_steps,
    )
    if level == "medium-replay":
        arrays = _replay_level(settings, run, chosen["medium"], card)
    else:
        arrays = _checkpoint_level(settings, run, chosen[level], level, card)
    card.update(_behaviour_fields(run, settings.train_steps), **_reference_fields(run, chosen["expert"]))
    return arrays


def _replay_level(
    settings: _Settings, run: _TrainingRun, medium: dict[str, Any], card: dict[str, Any]
) -> dict[str, np.ndarray]:
    replay = replay_transitions(run, medium["step"])
    arrays, _ = thin_episodes(replay, settings.steps)
    card["behaviour_policy"] = {
        "policy": f"every policy of the {settings.algo} training run up to the medium checkpoint",
        "replay_transitions_total": len(replay["rewards"]),
        "replay_episodes_total": len(episode_ends_of(replay)),
        "thinned": bool(len(arrays["rewards"]) < len(replay["rewards"])),
        "medium": _checkpoint_summary(run, medium),
    }
    return arrays


def _checkpoint_level(
    settings: _Settings, run: _TrainingRun, chosen: dict[str, Any], level: str, card: dict[str, Any]
) -> dict[str, np.ndarray]:
    seed = _level_seed(settings.seed, level)
    arrays = rollout(
        settings.env_id,
        settings.steps,
        seed,
        policy=_policy_fn(run, run.load_model(chosen), seed),
        desc=f"collect {card['name']}",
        progress=settings.progress,
    )
    card["behaviour_policy"] = {"policy": f"{settings.algo} checkpoint", **_checkpoint_summary(run, chosen)}
    return arrays


def load_arrays_of(parts: Sequence[Path]) -> tuple[dict[str, np.ndarray], list[dict[str, Any]]]:
    """The concatenated arrays of several datasets (each part's last episode closed) and their cards."""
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
        arrays[key] = _joined(pieces)
    return arrays, [card for _, card in loaded]

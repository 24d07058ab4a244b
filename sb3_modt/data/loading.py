"""``load_dataset``: which loader reads a source, and the check of a dataset against an env.

The top of the data layer: the format readers (:mod:`sb3_modt.data.sources`) know nothing of names,
the registry (:mod:`sb3_modt.data.registry`) finds names among their files, and this module uses both.
"""

from __future__ import annotations

import os
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
from gymnasium import spaces

from sb3_modt.common.observations import ObservationCoding
from sb3_modt.data import registry
from sb3_modt.data.dataset import TrajectoryDataset
from sb3_modt.data.sources import FILE_SUFFIXES
from sb3_modt.data.sources.arrays import D4RL_MAX_EPISODE_STEPS, dataset_from_flat_arrays, load_npz, load_package
from sb3_modt.data.sources.base import DatasetError, DatasetNotFoundError, _with_options
from sb3_modt.data.sources.buffers import _looks_like_replay_buffer, from_replay_buffer
from sb3_modt.data.sources.d4rl import HDF5_SUFFIXES, load_d4rl, load_d4rl_hdf5
from sb3_modt.data.sources.minari_datasets import load_minari, load_minari_folder
from sb3_modt.data.sources.parquet import load_parquet

PREFIXES = ("d4rl", "minari", "embedded", "cache")

# What load_dataset(source, **options) passes to the TrajectoryDataset it builds.
_DATASET_OPTIONS = ("action_space", "observation_space", "env_id", "name", "ref_min_score", "ref_max_score", "metadata")


def load_dataset(source: Any, **options: Any) -> TrajectoryDataset:
    """Load a trajectory dataset from any supported source (listed in :mod:`sb3_modt.data.sources`).

    :param source: a path, a prefixed id (``d4rl:``, ``minari:``, ``embedded:``, ``cache:``), a registry
        name, a dict of flat arrays, a list of episode dicts, an SB3 ``ReplayBuffer`` or a dataset
    :param options: ``env_id``, ``name``, ``ref_min_score``, ``ref_max_score``, ``action_space``,
        ``observation_space``, ``metadata`` override what the source says; ``env`` (an env or env id)
        checks the dataset's spaces against that env; ``max_episode_steps`` (default 1000) splits
        flat files that have no ``timeouts``; ``scaled_actions`` (SB3 replay buffers only, default True)
        says the buffer holds actions scaled to [-1, 1], as SB3's off-policy algorithms store them;
        ``drop_keys`` (Minari datasets only) loads Dict observations without these keys (MiniGrid's ``mission``,
        a Text entry that is refused otherwise)
    :return: the dataset
    """
    env = options.pop("env", None)
    max_episode_steps = options.pop("max_episode_steps", D4RL_MAX_EPISODE_STEPS)
    scaled_actions = options.pop("scaled_actions", None)
    drop_keys = options.pop("drop_keys", None)
    unknown = sorted(set(options) - set(_DATASET_OPTIONS))
    if unknown:
        raise TypeError(
            f"load_dataset: unknown option(s) {unknown}; known: "
            f"{[*_DATASET_OPTIONS, 'env', 'max_episode_steps', 'scaled_actions', 'drop_keys']}"
        )
    if drop_keys is not None:
        if not _is_minari_source(source):
            raise TypeError(f"load_dataset: drop_keys applies to Minari datasets only, not to {source!r:.80}")
        options["drop_keys"] = drop_keys
    if scaled_actions is not None and not _looks_like_replay_buffer(source):
        raise TypeError(
            f"load_dataset: scaled_actions applies to Stable-Baselines3 replay buffers only, not to a "
            f"{type(source).__name__}"
        )
    if env is not None and options.get("env_id") is None:
        env_id = _env_id(env)
        if env_id is not None:
            options["env_id"] = env_id
    dataset = _dispatch(source, max_episode_steps, options, scaled_actions)
    if env is not None:
        check_spaces(dataset, env)
    return dataset


def _is_minari_source(source: Any) -> bool:
    """A ``minari:`` id or a Minari dataset's folder."""
    if not isinstance(source, (str, os.PathLike)):
        return False
    text = os.fspath(source)
    if text.startswith("minari:"):
        return True
    path = Path(text).expanduser()
    return (path / "data" / "metadata.json").is_file() or (path / "metadata.json").is_file()


def _dispatch(
    source: Any, max_episode_steps: int | None, options: dict[str, Any], scaled_actions: bool | None = None
) -> TrajectoryDataset:
    if isinstance(source, TrajectoryDataset):
        return _with_options(source, options)
    if isinstance(source, Mapping):
        return dataset_from_flat_arrays("arrays", source, max_episode_steps=max_episode_steps, **options)
    if _looks_like_replay_buffer(source):
        return from_replay_buffer(source, scaled_actions=True if scaled_actions is None else scaled_actions, **options)
    if isinstance(source, Sequence) and not isinstance(source, (str, bytes)):
        try:
            return TrajectoryDataset.from_episodes(source, **options)
        except ValueError as error:
            raise DatasetError(f"episodes: {error}") from error
    if not isinstance(source, (str, os.PathLike)):
        raise DatasetError(
            f"load_dataset: cannot load a {type(source).__name__}; give a path, a dataset name, a dict of arrays, "
            "a list of episode dicts or a Stable-Baselines3 ReplayBuffer"
        )
    text = os.fspath(source)
    prefix, _, rest = text.partition(":")
    # One-letter prefixes are Windows drive letters, not sources.
    if rest and len(prefix) > 1 and not Path(text).exists():
        if prefix == "d4rl":
            return load_d4rl(rest, max_episode_steps=max_episode_steps, **options)
        if prefix == "minari":
            return load_minari(rest, **options)
        if prefix in ("embedded", "cache"):
            return _dispatch(registry.resolve(rest, sources=(prefix,)), max_episode_steps, options)
        raise DatasetError(
            f"{text!r}: unknown source prefix {prefix + ':'!r}; known prefixes are "
            f"{', '.join(p + ':' for p in PREFIXES)}, or give a file path ({', '.join(FILE_SUFFIXES)}) "
            "or a name listed by `sb3-modt datasets`"
        )
    path = Path(text).expanduser()
    if path.exists():
        return load_path(path, max_episode_steps=max_episode_steps, **options)
    if path.suffix in FILE_SUFFIXES:
        raise DatasetNotFoundError(f"{path}: no such file")
    return _dispatch(registry.resolve(text), max_episode_steps, options)


def load_path(
    path: str | os.PathLike, max_episode_steps: int | None = D4RL_MAX_EPISODE_STEPS, **options: Any
) -> TrajectoryDataset:
    """Load a dataset file or folder, choosing the reader by its suffix or contents."""
    path = Path(path)
    if path.is_dir():
        if (path / "data" / "metadata.json").is_file() or (path / "metadata.json").is_file():
            return load_minari_folder(path, **options)
        if any(path.rglob("*.parquet")):
            return load_parquet(path, **options)
        raise DatasetError(f"{path}: folder holds neither a Minari dataset (data/metadata.json) nor parquet files")
    if path.suffix in HDF5_SUFFIXES:
        return load_d4rl_hdf5(path, max_episode_steps=max_episode_steps, **options)
    if path.suffix == ".parquet":
        return load_parquet(path, **options)
    if path.suffix == ".npz":
        return load_npz(path, max_episode_steps=max_episode_steps, **options)
    if path.suffix == ".json":
        return load_package(path, **options)
    raise DatasetError(f"{path}: unknown file type {path.suffix!r}; supported: {', '.join(FILE_SUFFIXES)}")


def check_spaces(dataset: TrajectoryDataset, env: Any) -> None:
    """Raise a :class:`DatasetError` naming both shapes when ``dataset`` does not fit ``env``.

    :param dataset: the dataset
    :param env: a Gymnasium env, an SB3 ``VecEnv``, anything with ``observation_space`` and
        ``action_space``, or a Gymnasium env id
    """
    env_name = _env_id(env) or type(env).__name__
    if isinstance(env, str):
        import gymnasium as gym

        made = gym.make(env)
        observation_space, action_space = made.observation_space, made.action_space
        made.close()
    else:
        observation_space, action_space = env.observation_space, env.action_space
    where = f"dataset {dataset.name!r}"
    if isinstance(dataset.observation_space, spaces.Dict) or isinstance(observation_space, spaces.Dict):
        try:
            fits = ObservationCoding.from_space(dataset.observation_space).fits(
                ObservationCoding.from_space(observation_space)
            )
        except ValueError:
            fits = False
        if not fits:
            raise DatasetError(
                f"{where}: its observation space {dataset.observation_space} does not fit env {env_name!r}'s "
                f"{observation_space}"
            )
    elif tuple(observation_space.shape or ()) != tuple(dataset.observation_space.shape or ()):
        shape = tuple(dataset.observation_space.shape or ())
        raise DatasetError(
            f"{where}: observations have shape {shape} but env {env_name!r} has "
            f"observation_space of shape {observation_space.shape}"
        )
    if isinstance(action_space, (spaces.Discrete, spaces.MultiDiscrete)) or not isinstance(
        dataset.action_space, spaces.Box
    ):
        if action_space != dataset.action_space:
            raise DatasetError(
                f"{where}: its action space {dataset.action_space} differs from env {env_name!r}: {action_space}"
            )
        return
    if not isinstance(action_space, spaces.Box):
        raise DatasetError(
            f"{where}: env {env_name!r} has action_space {action_space}; supported: Box, Discrete or MultiDiscrete"
        )
    if tuple(action_space.shape) != tuple(dataset.actions.shape[1:]):
        raise DatasetError(
            f"{where}: actions have shape {tuple(dataset.actions.shape[1:])} but env {env_name!r} has "
            f"action_space of shape {action_space.shape}"
        )
    low, high = dataset.actions.min(axis=0), dataset.actions.max(axis=0)
    if np.any(low < action_space.low - 1e-5) or np.any(high > action_space.high + 1e-5):
        raise DatasetError(
            f"{where}: actions range over [{low.tolist()}, {high.tolist()}], outside the action bounds of env "
            f"{env_name!r} [{action_space.low.tolist()}, {action_space.high.tolist()}]"
        )


def _env_id(env: Any) -> str | None:
    if isinstance(env, str):
        return env
    spec = getattr(env, "spec", None)
    if spec is None and hasattr(env, "envs"):  # SB3 DummyVecEnv
        spec = getattr(env.envs[0], "spec", None)
    return getattr(spec, "id", None)

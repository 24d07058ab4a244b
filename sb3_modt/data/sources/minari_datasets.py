"""Minari datasets: by id in ``$MINARI_DATASETS_PATH`` (or ``~/.minari/datasets``), or by folder."""

from __future__ import annotations

import os
import re
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
from gymnasium import spaces

from sb3_modt.common.actions import SUPPORTED_ACTIONS
from sb3_modt.common.observations import take
from sb3_modt.data.dataset import TrajectoryDataset
from sb3_modt.data.sources.base import DatasetError, DatasetNotFoundError, _require
from sb3_modt.data.storage import _joined


def minari_root() -> Path:
    """Minari's dataset folder: ``$MINARI_DATASETS_PATH`` or ``~/.minari/datasets``."""
    return Path(os.environ.get("MINARI_DATASETS_PATH") or "~/.minari/datasets").expanduser()


def find_minari_dataset(dataset_id: str) -> str | None:
    """The local Minari id for ``dataset_id``; without ``-vN``, the highest local version."""
    root = minari_root()
    if re.search(r"-v\d+$", dataset_id):
        return dataset_id if (root / dataset_id / "data" / "metadata.json").is_file() else None
    parent = (root / dataset_id).parent
    stem = Path(dataset_id).name
    versions = []
    if parent.is_dir():
        for child in parent.iterdir():
            match = re.fullmatch(re.escape(stem) + r"-v(\d+)", child.name)
            if match and (child / "data" / "metadata.json").is_file():
                versions.append((int(match.group(1)), child.name))
    if not versions:
        return None
    return (Path(dataset_id).parent / max(versions)[1]).as_posix()


def load_minari(dataset_id: str, **options: Any) -> TrajectoryDataset:
    """Load a local Minari dataset by id through ``minari.load_dataset`` (never with ``download=True``)."""
    found = find_minari_dataset(dataset_id)
    if found is None:
        root = minari_root()
        raise DatasetNotFoundError(
            f"minari:{dataset_id}: no local Minari dataset (looked for {root / dataset_id / 'data' / 'metadata.json'}; "
            f"the folder is $MINARI_DATASETS_PATH or ~/.minari/datasets). Nothing is downloaded here: on a machine "
            f"with internet, `minari download {dataset_id}` (or `minari.download_dataset('{dataset_id}')`) fetches it; "
            "copy the resulting folder into the one above."
        )
    minari = _require_minari()
    data_path = minari_root() / found / "data"
    try:
        dataset = minari.load_dataset(found)
    except Exception as error:  # minari raises ValueError, KeyError, AssertionError, OSError...
        raise DatasetError(
            f"{data_path}: cannot open Minari dataset {found!r} ({type(error).__name__}: {error})"
        ) from error
    return _from_minari(dataset, data_path, options)


def load_minari_folder(path: str | os.PathLike, **options: Any) -> TrajectoryDataset:
    """Load a Minari dataset from its folder (the one holding ``data/``, or ``data/`` itself)."""
    minari = _require_minari()
    path = Path(path)
    data_path = path / "data" if (path / "data").is_dir() else path
    try:
        dataset = minari.MinariDataset(data_path)
    except Exception as error:  # as above
        raise DatasetError(f"{data_path}: cannot open Minari dataset ({type(error).__name__}: {error})") from error
    return _from_minari(dataset, data_path, options)


# The entries of a Dict observation that load as arrays (a Text entry, MiniGrid's mission, does not).
_DICT_ENTRIES = (spaces.Box, spaces.Discrete, spaces.MultiDiscrete, spaces.MultiBinary)


def _observation_space(data_path: Path, space: Any, drop_keys: Sequence[str]) -> spaces.Box | spaces.Dict:
    """The space observations load as: a Box as it is; a Dict (Minari's MiniGrid layout: one HDF5 group per
    episode, one array per key) without ``drop_keys``, refusing an entry that has no array layout, naming it."""
    where = data_path / "metadata.json"
    if isinstance(space, spaces.Box):
        if drop_keys:
            raise DatasetError(f"{where}: drop_keys={list(drop_keys)} given, but the observations are a {space}")
        return space
    if not isinstance(space, spaces.Dict):
        raise DatasetError(
            f"{where}: key 'observation_space' is {space}; supported: Box observations, or a Dict of "
            "Box, Discrete, MultiDiscrete and MultiBinary entries"
        )
    unknown = sorted(set(drop_keys) - set(space.spaces))
    if unknown:
        raise DatasetError(f"{where}: drop_keys names {unknown}, not keys of the observation space {space}")
    kept: dict[str, spaces.Space] = {}  # type: ignore[type-arg]
    for key, entry in space.spaces.items():
        if key in drop_keys:
            continue
        if not isinstance(entry, _DICT_ENTRIES) or (isinstance(entry, spaces.MultiDiscrete) and entry.nvec.ndim != 1):
            hint = " (MiniGrid's mission: one sentence per env family, which sb3_modt.envs drops too)"
            raise DatasetError(
                f"{where}: observation key {key!r} is {entry}, which has no array layout here; supported entries: "
                f"Box, Discrete, MultiDiscrete, MultiBinary. Load without it: load_dataset(..., drop_keys=[{key!r}])"
                + (hint if key == "mission" else "")
            )
        kept[key] = entry
    if not kept:
        raise DatasetError(f"{where}: no observation key is left once {list(drop_keys)} are dropped")
    return spaces.Dict(kept)


def _episode_observations(where: Path, key: str, observations: Any, rows: int, space: spaces.Space) -> Any:
    """An episode's ``rows`` observations: float32 ``(rows, obs_dim)`` for a vector Box, frames ``(rows, *shape)`` in
    the space's dtype for an image Box (Minari's Atari layout: uint8 stays uint8), each kept key's array for a Dict."""
    if isinstance(space, spaces.Box):
        value = np.asarray(observations)
        if len(value) != rows:
            raise DatasetError(
                f"{where}: {key}/observations has {len(value)} rows, expected {rows} "
                f"({key}/rewards has {rows - 1} steps)"
            )
        if len(space.shape) > 1:
            if value.shape[1:] != space.shape:
                raise DatasetError(
                    f"{where}: {key}/observations has frames of shape {value.shape[1:]}, but the space is {space}"
                )
            return value.astype(space.dtype, copy=False)
        return value.astype(np.float32).reshape(rows, -1)
    assert isinstance(space, spaces.Dict)
    if not isinstance(observations, dict):
        raise DatasetError(f"{where}: {key}/observations is not a group of per-key arrays, but the space is a Dict")
    arrays = {}
    for name in space.spaces:
        if name not in observations:
            raise DatasetError(f"{where}: {key}/observations has no key {name!r} (has {sorted(observations)})")
        value = np.asarray(observations[name])
        if len(value) != rows:
            raise DatasetError(
                f"{where}: {key}/observations/{name} has {len(value)} rows, expected {rows} "
                f"({key}/rewards has {rows - 1} steps)"
            )
        arrays[name] = value
    return arrays


def _from_minari(dataset: Any, data_path: Path, options: dict[str, Any]) -> TrajectoryDataset:
    where = data_path / "main_data.hdf5"
    drop_keys = options.pop("drop_keys", None) or ()
    if isinstance(drop_keys, str):
        drop_keys = (drop_keys,)
    observation_space = _observation_space(data_path, dataset.observation_space, tuple(drop_keys))
    action_space = dataset.action_space
    discrete = isinstance(action_space, (spaces.Discrete, spaces.MultiDiscrete))
    if not (discrete or isinstance(action_space, spaces.Box)):
        raise DatasetError(
            f"{data_path / 'metadata.json'}: key 'action_space' is {action_space}; supported: {SUPPORTED_ACTIONS}"
        )
    observations, next_observations, actions, rewards, lengths, terminated = [], [], [], [], [], []
    try:
        for episode in dataset.iterate_episodes():
            key = f"episode_{episode.id}"
            steps = len(episode.rewards)
            if steps == 0:
                raise DatasetError(f"{where}: {key} is empty (0 steps)")
            for field, value, rows in (
                ("actions", episode.actions, steps),
                ("terminations", episode.terminations, steps),
                ("truncations", episode.truncations, steps),
            ):
                if len(value) != rows:
                    raise DatasetError(
                        f"{where}: {key}/{field} has {len(value)} rows, expected {rows} "
                        f"({key}/rewards has {steps} steps)"
                    )
            obs = _episode_observations(where, key, episode.observations, steps + 1, observation_space)
            observations.append(take(obs, slice(None, -1)))
            next_observations.append(take(obs, slice(1, None)))
            actions.append(_episode_actions(where, key, episode.actions, steps, action_space))
            rewards.append(np.asarray(episode.rewards, dtype=np.float32).reshape(-1))
            lengths.append(steps)
            terminated.append(bool(episode.terminations[-1]))
    except DatasetError:
        raise
    except Exception as error:  # h5py/minari errors on a damaged file
        raise DatasetError(
            f"{where}: cannot read episodes, the file is truncated or corrupt ({type(error).__name__}: {error})"
        ) from error
    if not lengths:
        raise DatasetError(f"{where}: empty dataset (0 episodes)")
    metadata = dataset.storage.metadata
    env_spec = getattr(dataset, "env_spec", None)
    options.setdefault("name", dataset.id)
    options.setdefault("env_id", _env_id(getattr(env_spec, "id", None), tuple(drop_keys)))
    if options.get("ref_min_score") is None and options.get("ref_max_score") is None:
        options["ref_min_score"] = metadata.get("ref_min_score")
        options["ref_max_score"] = metadata.get("ref_max_score")
    card = {
        "source": "minari",
        "path": str(data_path),
        "minari_id": dataset.id,
        "minari_version": dataset.minari_version,
    }
    if drop_keys:
        card["dropped_observation_keys"] = list(drop_keys)
    options["metadata"] = {**card, **dict(options.get("metadata") or {})}
    options.setdefault("observation_space", observation_space)
    options.setdefault("action_space", action_space)
    try:
        return TrajectoryDataset(
            _joined(observations),
            np.concatenate(actions),
            np.concatenate(rewards),
            np.cumsum(lengths),
            np.array(terminated),
            next_observations=_joined(next_observations),
            **options,
        )
    except ValueError as error:
        raise DatasetError(f"{where}: {error}") from error


def _env_id(env_id: str | None, drop_keys: tuple[str, ...]) -> str | None:
    """The env to evaluate in: a MiniGrid id whose mission was dropped is the one :mod:`sb3_modt.envs` registers
    without it, where there is one, named with its module so that ``gymnasium.make`` finds it anywhere."""
    from sb3_modt.envs import MINIGRID_IDS, MODULE, no_mission_id

    if env_id in MINIGRID_IDS and drop_keys == ("mission",):
        return f"{MODULE}:{no_mission_id(env_id)}"
    if env_id in {no_mission_id(base) for base in MINIGRID_IDS}:  # exported by sb3-modt collect --minari
        return f"{MODULE}:{env_id}"
    return env_id


def _episode_actions(where: Path, key: str, actions: Any, steps: int, space: spaces.Space) -> np.ndarray:
    """An episode's actions: float32 ``(steps, act_dim)`` for a Box space; for a Discrete one int64 ``(steps,)``
    and for a MultiDiscrete one ``(steps, entries)``, refused when they are not whole numbers."""
    if isinstance(space, spaces.Box):
        return np.asarray(actions, dtype=np.float32).reshape(steps, -1)
    values = np.asarray(actions)
    if values.dtype.kind == "f" and not np.array_equal(values, np.round(values)):
        raise DatasetError(f"{where}: {key}/actions are not whole numbers, but the action space is {space}")
    if values.dtype.kind not in "biuf":
        raise DatasetError(f"{where}: {key}/actions have dtype {values.dtype}, expected integers for {space}")
    return values.astype(np.int64).reshape(steps, *(space.shape or ()))


def _require_minari() -> Any:
    _require("h5py", "Minari datasets", extra="minari")
    # minari 0.5.4's HDF5 storage imports Pillow without declaring it as a dependency.
    _require("PIL", "Minari datasets (minari imports Pillow without declaring it)", extra="minari", package="Pillow")
    return _require("minari", "Minari datasets", extra="minari")

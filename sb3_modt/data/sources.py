"""Loaders: every offline-RL format users already have, turned into a :class:`TrajectoryDataset`.

``load_dataset(source, **options)`` accepts

- a D4RL HDF5 file by path (``"hopper_medium-v2.hdf5"``) or by D4RL name (``"d4rl:hopper-medium-v2"``,
  looked up in ``$D4RL_DATASET_DIR`` then ``~/.d4rl/datasets`` under D4RL's own file names);
- a Minari dataset by id (``"minari:mujoco/hopper/medium-v0"``, in ``$MINARI_DATASETS_PATH`` or
  ``~/.minari/datasets``) or by the path of its folder;
- a Hugging Face ``decision_transformer_gym_replay`` parquet file (or a folder of them);
- the package's own ``.npz`` + JSON card format (:mod:`sb3_modt.data.storage`); an ``.npz`` without a
  card beside it is read as flat D4RL-style arrays;
- a name from :func:`sb3_modt.data.registry.list_datasets` (``"hopper-medium-mini"``);
- in memory: a dict of flat arrays, a list of episode dicts, a Stable-Baselines3 ``ReplayBuffer``,
  or a ``TrajectoryDataset``.

Nothing is ever downloaded and no file is ever opened for writing: a missing dataset gives an error
saying where it was looked for and how to fetch it on a machine with internet access. Every error
about a bad file names the file, the key and the problem.
"""

from __future__ import annotations

import copy
import importlib
import os
import re
import zipfile
import zlib
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
from gymnasium import spaces

from sb3_modt.data.dataset import TrajectoryDataset
from sb3_modt.data.scores import D4RL_REFERENCE_SCORES, env_family

# Keys of the flat (D4RL) layout; ``metadata/*`` and ``infos/*`` entries are not read as arrays.
REQUIRED_KEYS = ("observations", "actions", "rewards", "terminals")
OPTIONAL_KEYS = ("timeouts", "next_observations")

# D4RL's episode limit for the gym locomotion tasks, used to split files that have no ``timeouts``.
D4RL_MAX_EPISODE_STEPS = 1000

# The Gymnasium environment on which a D4RL locomotion dataset is evaluated. D4RL used gym's v2/v3
# MuJoCo envs; v5 has the same observation and action spaces, so the reference scores are an
# approximation there (REFERENCE.md §4).
D4RL_EVAL_ENVS = {"hopper": "Hopper-v5", "halfcheetah": "HalfCheetah-v5", "walker2d": "Walker2d-v5"}
_D4RL_LOCOMOTION = ("hopper", "halfcheetah", "walker2d", "ant")

PREFIXES = ("d4rl", "minari", "embedded", "cache")
HDF5_SUFFIXES = (".hdf5", ".h5")
FILE_SUFFIXES = (*HDF5_SUFFIXES, ".npz", ".json", ".parquet")

# What load_dataset(source, **options) passes to the TrajectoryDataset it builds.
_DATASET_OPTIONS = ("action_space", "observation_space", "env_id", "name", "ref_min_score", "ref_max_score", "metadata")


class DatasetError(ValueError):
    """A dataset that cannot be loaded; the message names the file (or object), the key and the problem."""


class DatasetNotFoundError(FileNotFoundError, DatasetError):
    """A dataset name or path that matches nothing on this machine; the message says where it looked."""


# ---------------------------------------------------------------------------------------------- entry point
def load_dataset(source: Any, **options: Any) -> TrajectoryDataset:
    """Load a trajectory dataset from any supported source (see the module docstring).

    :param source: a path, a prefixed id (``d4rl:``, ``minari:``, ``embedded:``, ``cache:``), a registry
        name, a dict of flat arrays, a list of episode dicts, an SB3 ``ReplayBuffer`` or a dataset
    :param options: ``env_id``, ``name``, ``ref_min_score``, ``ref_max_score``, ``action_space``,
        ``observation_space``, ``metadata`` override what the source says; ``env`` (an env or env id)
        checks the dataset's spaces against that env; ``max_episode_steps`` (default 1000) splits
        flat files that have no ``timeouts``; ``scaled_actions`` (SB3 replay buffers only, default True)
        says the buffer holds actions scaled to [-1, 1], as SB3's off-policy algorithms store them
    :return: the dataset
    """
    env = options.pop("env", None)
    max_episode_steps = options.pop("max_episode_steps", D4RL_MAX_EPISODE_STEPS)
    scaled_actions = options.pop("scaled_actions", None)
    unknown = sorted(set(options) - set(_DATASET_OPTIONS))
    if unknown:
        raise TypeError(
            f"load_dataset: unknown option(s) {unknown}; known: "
            f"{[*_DATASET_OPTIONS, 'env', 'max_episode_steps', 'scaled_actions']}"
        )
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
            from sb3_modt.data import registry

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
    from sb3_modt.data import registry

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


# ---------------------------------------------------------------------------------------------- flat arrays
def dataset_from_flat_arrays(
    where: str,
    arrays: Mapping[str, Any],
    max_episode_steps: int | None = D4RL_MAX_EPISODE_STEPS,
    **options: Any,
) -> TrajectoryDataset:
    """Build a dataset from D4RL's flat layout, checking keys and shapes first.

    :param where: the file (or ``"arrays"``) named in error messages
    :param arrays: ``observations``, ``actions``, ``rewards``, ``terminals`` and optionally ``timeouts``
        and ``next_observations``; other keys are ignored
    :param max_episode_steps: when ``timeouts`` is missing, episodes are also cut every this many steps
        (D4RL's 1000-step limit); ``None`` cuts at terminals only
    """
    present = [key for key in (*REQUIRED_KEYS, *OPTIONAL_KEYS) if key in arrays]
    check_flat_shapes(where, {key: np.shape(arrays[key]) for key in present})
    check_flat_dtypes(where, {key: np.asarray(arrays[key]).dtype for key in present})
    terminals = _flags(where, "terminals", arrays["terminals"])
    timeouts = _flags(where, "timeouts", arrays["timeouts"]) if "timeouts" in arrays else None
    if timeouts is None and max_episode_steps:
        timeouts = time_limit_timeouts(terminals, max_episode_steps)
    try:
        return TrajectoryDataset.from_arrays(
            arrays["observations"],
            arrays["actions"],
            arrays["rewards"],
            terminals,
            timeouts,
            next_observations=arrays.get("next_observations"),
            **options,
        )
    except ValueError as error:
        raise DatasetError(f"{where}: {error}") from error


def check_flat_shapes(where: str, shapes: Mapping[str, tuple[int, ...]]) -> None:
    """Raise a :class:`DatasetError` naming ``where`` and the key when the flat layout is wrong."""
    missing = [key for key in REQUIRED_KEYS if key not in shapes]
    if missing:
        raise DatasetError(f"{where}: missing required key {missing[0]!r} (found keys: {sorted(shapes)})")
    n_obs = shapes["observations"]
    if len(n_obs) not in (1, 2):
        raise DatasetError(f"{where}: key 'observations' has shape {n_obs}, expected (N, obs_dim)")
    n = n_obs[0]
    if n == 0:
        raise DatasetError(f"{where}: key 'observations' is empty (0 rows)")
    for key in ("observations", "actions", "next_observations"):
        if key in shapes and len(shapes[key]) == 2 and shapes[key][1] == 0:
            raise DatasetError(f"{where}: key {key!r} has shape {tuple(shapes[key])}: 0 values per step")
    expected = {
        "actions": "(N, act_dim)",
        "rewards": "(N,) or (N, 1)",
        "terminals": "(N,) or (N, 1)",
        "timeouts": "(N,) or (N, 1)",
        "next_observations": f"{(n, *n_obs[1:])}, like observations",
    }
    for key, shape in shapes.items():
        if key == "observations":
            continue
        if len(shape) == 0:
            raise DatasetError(f"{where}: key {key!r} is a scalar, expected shape {expected[key]}")
        if shape[0] != n:
            raise DatasetError(f"{where}: key {key!r} has {shape[0]} rows but 'observations' has {n}")
        if key == "actions":
            ok = len(shape) in (1, 2)
        elif key == "next_observations":
            ok = tuple(shape[1:]) == tuple(n_obs[1:])
        else:
            ok = len(shape) == 1 or (len(shape) == 2 and shape[1] == 1)
        if not ok:
            raise DatasetError(f"{where}: key {key!r} has shape {tuple(shape)}, expected {expected[key]}")


def check_flat_dtypes(where: str, dtypes: Mapping[str, np.dtype]) -> None:
    """Raise a :class:`DatasetError` when an array holds something other than real numbers or booleans
    (strings, complex numbers, dates, records, objects): casting those would fail late or lose data silently."""
    for key, dtype in dtypes.items():
        if np.dtype(dtype).kind not in "biuf":
            raise DatasetError(f"{where}: key {key!r} has dtype {dtype}, expected real numbers or booleans")


def check_allocation(where: str, nbytes: Mapping[str, float]) -> None:
    """Refuse arrays whose declared sizes exceed the memory available, before anything is allocated.

    A damaged or hostile file can declare any shape; reading it would otherwise exhaust memory.
    """
    total = sum(nbytes.values())
    available = _available_memory()
    if available is not None and total > available:
        largest = max(nbytes, key=nbytes.__getitem__)
        raise DatasetError(
            f"{where}: the arrays declare {total / 2**30:.1f} GiB ({largest!r}: {nbytes[largest] / 2**30:.1f} GiB), "
            f"more than the {available / 2**30:.1f} GiB of memory available; the file is corrupt or too large to load"
        )


def _available_memory() -> int | None:
    try:
        with open("/proc/meminfo") as handle:
            for line in handle:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        pass
    try:
        return int(os.sysconf("SC_PHYS_PAGES") * os.sysconf("SC_PAGE_SIZE"))
    except (ValueError, OSError, AttributeError):
        return None


def time_limit_timeouts(terminals: np.ndarray, max_episode_steps: int) -> np.ndarray:
    """Timeouts at every ``max_episode_steps``-th step since the last terminal (D4RL's fallback for v0 files)."""
    n = len(terminals)
    index = np.arange(n)
    # Start of the segment each step belongs to: one past the last terminal before it.
    starts = np.concatenate([[0], np.flatnonzero(terminals[:-1]) + 1])
    segment_start = starts[np.searchsorted(starts, index, side="right") - 1]
    return (((index - segment_start + 1) % max_episode_steps) == 0) & ~terminals


def _flags(where: str, key: str, value: Any) -> np.ndarray:
    array = np.asarray(value).reshape(-1)
    if array.dtype.kind == "f" and not np.all(np.isfinite(array)):
        row = int(np.flatnonzero(~np.isfinite(array))[0])
        raise DatasetError(f"{where}: key {key!r} has a non-finite value at row {row}: {array[row]}")
    if array.dtype.kind not in "biuf":
        raise DatasetError(f"{where}: key {key!r} has dtype {array.dtype}, expected booleans or 0/1 numbers")
    return array.astype(bool)


# ---------------------------------------------------------------------------------------------- D4RL
def d4rl_dirs() -> list[Path]:
    """Where D4RL datasets are looked for: ``$D4RL_DATASET_DIR`` (when set), then ``~/.d4rl/datasets``."""
    dirs = [Path(os.environ["D4RL_DATASET_DIR"]).expanduser()] if os.environ.get("D4RL_DATASET_DIR") else []
    return [*dirs, Path("~/.d4rl/datasets").expanduser()]


def d4rl_file_names(name: str) -> list[str]:
    """The file names D4RL saves a dataset under: the basename of its download address.

    ``hopper-medium-replay-v2`` -> ``hopper_medium_replay-v2.hdf5``; the v0 locomotion files have no
    version (``hopper_medium.hdf5``). Other D4RL families (maze2d, adroit, ...) keep their name, so
    ``<name>.hdf5`` is always tried too.
    """
    candidates = []
    match = re.fullmatch(r"([a-z0-9]+)-(.+)-v(\d+)", name)
    if match and match.group(1) in _D4RL_LOCOMOTION:
        env, kind, version = match.group(1), match.group(2).replace("-", "_"), match.group(3)
        candidates.append(f"{env}_{kind}.hdf5" if version == "0" else f"{env}_{kind}-v{version}.hdf5")
    candidates.append(f"{name}.hdf5")
    return candidates


def d4rl_name_from_file(path: str | os.PathLike) -> str:
    """Inverse of :func:`d4rl_file_names`: ``hopper_medium-v2.hdf5`` -> ``hopper-medium-v2``."""
    stem = Path(path).stem
    match = re.fullmatch(r"([a-z0-9]+)_([a-z_]+?)(-v\d+)?", stem)
    if match and match.group(1) in _D4RL_LOCOMOTION:
        return f"{match.group(1)}-{match.group(2).replace('_', '-')}{match.group(3) or '-v0'}"
    return stem


def find_d4rl_file(name: str) -> Path | None:
    """The first existing file for a D4RL name in :func:`d4rl_dirs`, or None."""
    for folder in d4rl_dirs():
        for file_name in d4rl_file_names(name):
            if (folder / file_name).is_file():
                return folder / file_name
    return None


def load_d4rl(name: str, max_episode_steps: int | None = D4RL_MAX_EPISODE_STEPS, **options: Any) -> TrajectoryDataset:
    """Load a D4RL dataset by name (``hopper-medium-v2``; without ``-vN`` the v2 file is meant)."""
    if not re.search(r"-v\d+$", name):
        name = f"{name}-v2"
    path = find_d4rl_file(name)
    if path is None:
        looked = "; ".join(f"{folder / file_name}" for folder in d4rl_dirs() for file_name in d4rl_file_names(name))
        family = env_family(name)
        minari_hint = (
            f" Minari's port (`minari download mujoco/{family}/<medium|expert|simple>-v0`) uses the v5 envs and is "
            "not score-comparable to D4RL v2."
            if family
            else ""
        )
        raise DatasetNotFoundError(
            f"d4rl:{name}: no D4RL file found (looked for {looked}). Nothing is downloaded here: on a machine with "
            f"internet, `python -c \"import gym, d4rl; gym.make('{name}').get_dataset()\"` makes the d4rl package "
            f"download it into ~/.d4rl/datasets (or $D4RL_DATASET_DIR); copy that file into one of the folders above."
            + minari_hint
        )
    options.setdefault("name", name)
    return load_d4rl_hdf5(path, max_episode_steps=max_episode_steps, **options)


def load_d4rl_hdf5(
    path: str | os.PathLike, max_episode_steps: int | None = D4RL_MAX_EPISODE_STEPS, **options: Any
) -> TrajectoryDataset:
    """Read a D4RL-layout HDF5 file (read-only); floats are read straight into float32.

    Scalars under ``metadata/`` go to ``dataset.metadata["d4rl"]``; ``infos/*`` is not read.
    """
    h5py = _require("h5py", "D4RL HDF5 files")
    path = _existing_file(path)
    try:
        handle = h5py.File(path, "r")
    except OSError as error:
        raise DatasetError(f"{path}: cannot open as HDF5, the file is truncated or corrupt ({error})") from error
    with handle:
        try:
            nodes = {key: handle[key] for key in (*REQUIRED_KEYS, *OPTIONAL_KEYS) if key in handle}
        except (OSError, KeyError, RuntimeError) as error:
            raise DatasetError(f"{path}: cannot read the file's index, it is truncated or corrupt ({error})") from error
        for key, node in nodes.items():
            if not isinstance(node, h5py.Dataset):
                raise DatasetError(f"{path}: key {key!r} is an HDF5 group, expected an array")
        try:  # a damaged header can make h5py fail on the shape, the type or the storage of an array
            shapes = {key: node.shape for key, node in nodes.items()}
            dtypes = {key: node.dtype for key, node in nodes.items()}
            stored = {key: node.id.get_storage_size() for key, node in nodes.items()}
        except (OSError, RuntimeError, TypeError, ValueError, KeyError) as error:
            raise DatasetError(f"{path}: cannot read the arrays' shapes and types, it is corrupt ({error})") from error
        check_flat_shapes(str(path), shapes)
        check_flat_dtypes(str(path), dtypes)
        # Floats are read as float32; the product in float64 cannot overflow on absurd shapes.
        declared = {
            key: float(np.prod(shape, dtype=np.float64)) * (4 if dtypes[key].kind == "f" else dtypes[key].itemsize)
            for key, shape in shapes.items()
        }
        check_allocation(str(path), declared)
        for key in nodes:
            if declared[key] and stored[key] == 0:
                raise DatasetError(f"{path}: key {key!r} declares shape {shapes[key]} but holds no data")
        arrays = {}
        for key, node in nodes.items():
            try:
                if key in ("terminals", "timeouts"):
                    arrays[key] = node[()]
                else:
                    arrays[key] = node.astype(np.float32)[()] if dtypes[key].kind == "f" else node[()]
            except (OSError, RuntimeError, TypeError, ValueError) as error:
                raise DatasetError(
                    f"{path}: key {key!r} cannot be read, the file is truncated or corrupt ({error})"
                ) from error
        metadata = _hdf5_scalars(handle, "metadata")
    name = options.pop("name", None) or d4rl_name_from_file(path)
    options.setdefault("env_id", D4RL_EVAL_ENVS.get(env_family(name) or ""))
    _d4rl_reference_scores(name, options)
    card = {"source": "d4rl", "path": str(path), "d4rl_name": name}
    if metadata:
        card["d4rl"] = metadata
    options["metadata"] = {**card, **dict(options.get("metadata") or {})}
    return dataset_from_flat_arrays(str(path), arrays, max_episode_steps=max_episode_steps, name=name, **options)


def _d4rl_reference_scores(name: str, options: dict[str, Any]) -> None:
    family = env_family(name)
    if (
        family in D4RL_REFERENCE_SCORES
        and options.get("ref_min_score") is None
        and options.get("ref_max_score") is None
    ):
        options["ref_min_score"], options["ref_max_score"] = D4RL_REFERENCE_SCORES[family]


def _hdf5_scalars(handle: Any, group: str) -> dict[str, Any]:
    """Scalar datasets under ``group`` (D4RL's ``metadata/*``), as plain Python values."""
    if group not in handle:
        return {}
    found: dict[str, Any] = {}

    def visit(key: str, node: Any) -> None:
        if getattr(node, "shape", None) == ():
            value = node[()]
            found[key] = value.decode() if isinstance(value, bytes) else np.asarray(value).item()

    try:
        handle[group].visititems(visit)
    except (OSError, KeyError, RuntimeError, TypeError, ValueError):
        pass  # metadata is provenance only: a damaged metadata group does not stop the load
    return found


# ---------------------------------------------------------------------------------------------- Minari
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


def _from_minari(dataset: Any, data_path: Path, options: dict[str, Any]) -> TrajectoryDataset:
    where = data_path / "main_data.hdf5"
    observation_space, action_space = dataset.observation_space, dataset.action_space
    for key, space in (("observation_space", observation_space), ("action_space", action_space)):
        if not isinstance(space, spaces.Box):
            raise DatasetError(f"{data_path / 'metadata.json'}: key {key!r} is {space}; only Box spaces are supported")
    observations, next_observations, actions, rewards, lengths, terminated = [], [], [], [], [], []
    try:
        for episode in dataset.iterate_episodes():
            key = f"episode_{episode.id}"
            steps = len(episode.rewards)
            if steps == 0:
                raise DatasetError(f"{where}: {key} is empty (0 steps)")
            for field, value, rows in (
                ("observations", episode.observations, steps + 1),
                ("actions", episode.actions, steps),
                ("terminations", episode.terminations, steps),
                ("truncations", episode.truncations, steps),
            ):
                if len(value) != rows:
                    raise DatasetError(
                        f"{where}: {key}/{field} has {len(value)} rows, expected {rows} "
                        f"({key}/rewards has {steps} steps)"
                    )
            obs = np.asarray(episode.observations, dtype=np.float32).reshape(steps + 1, -1)
            observations.append(obs[:-1])
            next_observations.append(obs[1:])
            actions.append(np.asarray(episode.actions, dtype=np.float32).reshape(steps, -1))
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
    options.setdefault("env_id", getattr(env_spec, "id", None))
    if options.get("ref_min_score") is None and options.get("ref_max_score") is None:
        options["ref_min_score"] = metadata.get("ref_min_score")
        options["ref_max_score"] = metadata.get("ref_max_score")
    card = {
        "source": "minari",
        "path": str(data_path),
        "minari_id": dataset.id,
        "minari_version": dataset.minari_version,
    }
    options["metadata"] = {**card, **dict(options.get("metadata") or {})}
    options.setdefault("observation_space", observation_space)
    options.setdefault("action_space", action_space)
    try:
        return TrajectoryDataset(
            np.concatenate(observations),
            np.concatenate(actions),
            np.concatenate(rewards),
            np.cumsum(lengths),
            np.array(terminated),
            next_observations=np.concatenate(next_observations),
            **options,
        )
    except ValueError as error:
        raise DatasetError(f"{where}: {error}") from error


def _require_minari() -> Any:
    _require("h5py", "Minari datasets", extra="minari")
    # minari 0.5.4's HDF5 storage imports Pillow without declaring it as a dependency.
    _require("PIL", "Minari datasets (minari imports Pillow without declaring it)", extra="minari", package="Pillow")
    return _require("minari", "Minari datasets", extra="minari")


# ---------------------------------------------------------------------------------------------- parquet
def load_parquet(path: str | os.PathLike, **options: Any) -> TrajectoryDataset:
    """Read Hugging Face's ``decision_transformer_gym_replay`` parquet layout (one row per trajectory).

    Columns ``observations`` (list of lists), ``actions`` (list of lists), ``rewards`` (list) and
    ``dones`` (list; ``terminals`` is accepted too). The layout marks no timeouts: an episode counts
    as terminated when its last ``dones`` entry is true. ``path`` may be a folder of parquet files.
    """
    _require("pyarrow", "parquet files")
    import pyarrow as pa
    import pyarrow.parquet as pq

    path = Path(path)
    files = sorted(path.rglob("*.parquet")) if path.is_dir() else [_existing_file(path)]
    tables = []
    for file in files:
        try:
            tables.append(pq.read_table(file))
        except (OSError, ValueError, pa.ArrowException) as error:
            raise DatasetError(f"{file}: cannot read as parquet, the file is truncated or corrupt ({error})") from error
    try:
        table = pa.concat_tables(tables) if len(tables) > 1 else tables[0]
    except pa.ArrowException as error:
        raise DatasetError(f"{path}: the parquet files have different columns or types ({error})") from error
    where = str(path)
    try:
        names = table.column_names
    except UnicodeDecodeError as error:
        raise DatasetError(f"{where}: a column name is not valid UTF-8, the file is corrupt ({error})") from error
    done_key = "terminals" if "terminals" in names and "dones" not in names else "dones"
    for key in ("observations", "actions", "rewards", done_key):
        if key not in names:
            raise DatasetError(f"{where}: missing required column {key!r} (found columns: {names})")
    if table.num_rows == 0:
        raise DatasetError(f"{where}: empty file (0 trajectories)")
    columns = {key: table.column(key).combine_chunks() for key in ("observations", "actions", "rewards", done_key)}
    lengths = _list_lengths(where, "observations", columns["observations"])
    for key in ("actions", "rewards", done_key):
        other = _list_lengths(where, key, columns[key])
        bad = np.flatnonzero(other != lengths)
        if len(bad):
            row = int(bad[0])
            raise DatasetError(
                f"{where}: row {row}: column {key!r} has {other[row]} steps but 'observations' has {lengths[row]}"
            )
    empty = np.flatnonzero(lengths == 0)
    if len(empty):
        raise DatasetError(f"{where}: row {int(empty[0])} is an empty trajectory (0 steps)")
    observations = _steps(where, "observations", columns["observations"])
    actions = _steps(where, "actions", columns["actions"])
    rewards = _steps(where, "rewards", columns["rewards"])
    dones = _steps(where, done_key, columns[done_key])
    if rewards.ndim != 1 or dones.ndim != 1:
        key = "rewards" if rewards.ndim != 1 else done_key
        raise DatasetError(f"{where}: column {key!r} holds lists of lists, expected one number per step")
    ends = np.cumsum(lengths)
    name = options.pop("name", None) or (
        path.parent.name if path.is_file() and path.stem.startswith("train") else path.stem
    )
    _d4rl_reference_scores(name, options)
    options.setdefault("env_id", D4RL_EVAL_ENVS.get(env_family(name) or ""))
    options["metadata"] = {"source": "parquet", "path": where, **dict(options.get("metadata") or {})}
    try:
        return TrajectoryDataset(
            observations, actions, rewards, ends, dones[ends - 1].astype(bool), name=name, **options
        )
    except ValueError as error:
        raise DatasetError(f"{where}: {error}") from error


def _list_lengths(where: str, key: str, column: Any) -> np.ndarray:
    import pyarrow as pa
    import pyarrow.compute as pc

    if (
        not pa.types.is_list(column.type)
        and not pa.types.is_large_list(column.type)
        and not pa.types.is_fixed_size_list(column.type)
    ):
        raise DatasetError(f"{where}: column {key!r} has type {column.type}, expected one list per trajectory")
    if column.null_count:
        raise DatasetError(f"{where}: column {key!r} has {column.null_count} missing (null) trajectories")
    return pc.list_value_length(column).to_numpy(zero_copy_only=False).astype(np.int64)


def _steps(where: str, key: str, column: Any) -> np.ndarray:
    """The per-step values of a list column, flattened across rows: ``(N,)`` or ``(N, dim)``."""
    import pyarrow as pa
    import pyarrow.compute as pc

    inner = column.flatten()
    if pa.types.is_list(inner.type) or pa.types.is_large_list(inner.type) or pa.types.is_fixed_size_list(inner.type):
        sizes = pc.list_value_length(inner).to_numpy(zero_copy_only=False)
        if len(sizes) and (sizes.min() != sizes.max() or inner.null_count):
            step = int(np.flatnonzero(sizes != sizes[0])[0]) if sizes.min() != sizes.max() else 0
            raise DatasetError(
                f"{where}: column {key!r}: steps have different sizes "
                f"({sizes[0]} at step 0, {sizes[step]} at step {step})"
            )
        values = inner.flatten().to_numpy(zero_copy_only=False)
        return values.reshape(len(inner), int(sizes[0]) if len(sizes) else 0)
    if inner.null_count:
        raise DatasetError(f"{where}: column {key!r} has missing (null) values")
    return inner.to_numpy(zero_copy_only=False)


# ---------------------------------------------------------------------------------------------- package format
def load_package(path: str | os.PathLike, **options: Any) -> TrajectoryDataset:
    """The package's own format, ``<stem>.npz`` plus its card ``<stem>.json`` (:mod:`sb3_modt.data.storage`)."""
    try:
        storage = importlib.import_module("sb3_modt.data.storage")
    except ImportError as error:
        raise DatasetError(f"{path}: the package's dataset format needs sb3_modt.data.storage ({error})") from error
    try:
        dataset = storage.load_package_dataset(path)
    except MemoryError as error:
        raise DatasetError(f"{path}: the data file declares arrays larger than available memory ({error})") from error
    except IndexError as error:  # storage expands next_observations before it checks the row counts
        raise DatasetError(f"{path}: the data file's arrays have inconsistent lengths ({error})") from error
    except NotImplementedError as error:  # zipfile, on a damaged compression-method field
        raise DatasetError(f"{path}: the data file is corrupt ({error})") from error
    except ValueError as error:
        message = str(error)
        raise DatasetError(message if str(Path(path).with_suffix("")) in message else f"{path}: {message}") from error
    return _with_options(dataset, options)


def load_npz(
    path: str | os.PathLike, max_episode_steps: int | None = D4RL_MAX_EPISODE_STEPS, **options: Any
) -> TrajectoryDataset:
    """An ``.npz`` with its card ``<stem>.json`` beside it is the package's own format; without a card
    it is read as flat D4RL-style arrays. Never unpickles."""
    path = _existing_file(path)
    if path.with_suffix(".json").is_file():
        return load_package(path, **options)
    try:
        with np.load(path, allow_pickle=False) as archive:
            found = list(archive.files)
            wanted = [key for key in found if key in (*REQUIRED_KEYS, *OPTIONAL_KEYS)]
            _check_npy_sizes(path, archive.zip, wanted)
            arrays = {key: archive[key] for key in wanted}
    except (OSError, ValueError, EOFError, zipfile.BadZipFile, zlib.error, NotImplementedError) as error:
        # NotImplementedError: zipfile's answer to a damaged compression-method field
        raise DatasetError(f"{path}: cannot read as .npz, the file is truncated or corrupt ({error})") from error
    options.setdefault("name", path.stem)
    options["metadata"] = {"source": "npz", "path": str(path), **dict(options.get("metadata") or {})}
    return dataset_from_flat_arrays(str(path), arrays, max_episode_steps=max_episode_steps, **options)


def _check_npy_sizes(path: Path, archive: zipfile.ZipFile, keys: Sequence[str]) -> None:
    """Each ``.npy`` member's header must declare no more data than the member holds (a damaged or hostile
    header could declare any shape, and NumPy allocates the declared size before reading)."""
    names = set(archive.namelist())
    for key in keys:
        info = archive.getinfo(f"{key}.npy" if f"{key}.npy" in names else key)
        with archive.open(info) as member:
            version = np.lib.format.read_magic(member)
            if version not in ((1, 0), (2, 0), (3, 0)):
                raise ValueError(f"key {key!r}: unknown .npy format version {version}")
            if version == (1, 0):
                shape, _, dtype = np.lib.format.read_array_header_1_0(member)
            else:
                shape, _, dtype = np.lib.format.read_array_header_2_0(member)
        declared = float(np.prod(shape, dtype=np.float64)) * dtype.itemsize
        if declared > info.file_size:
            raise ValueError(
                f"key {key!r} declares shape {shape} of {dtype} ({declared:.0f} bytes) but holds only "
                f"{info.file_size} bytes"
            )


# ---------------------------------------------------------------------------------------------- SB3 buffers
def _looks_like_replay_buffer(source: Any) -> bool:
    return all(
        hasattr(source, attr) for attr in ("observations", "actions", "rewards", "dones", "pos", "full", "buffer_size")
    )


def from_replay_buffer(buffer: Any, scaled_actions: bool = True, **options: Any) -> TrajectoryDataset:
    """Turn a Stable-Baselines3 ``ReplayBuffer`` into an offline dataset.

    SB3's off-policy algorithms (SAC, TD3, DDPG) store actions scaled to [-1, 1]
    (``OffPolicyAlgorithm._sample_action``), so by default (``scaled_actions=True``) the actions are
    mapped back to the env's bounds (the buffer's ``action_space``, or the ``action_space`` option);
    pass ``scaled_actions=False`` for a buffer filled by hand with the env's own actions.

    Each env's column is read in time order (oldest first when the ring buffer has wrapped, so its
    first episode may lack its beginning) and split at ``dones``; with ``handle_timeout_termination``
    a done flagged as a timeout ends a truncated episode, otherwise every done counts as terminal.
    With ``optimize_memory_usage`` the buffer does not keep the last next-observation of an episode,
    so ``next_observations`` is left out, and a wrapped buffer loses its oldest transition.
    """
    where = type(buffer).__name__
    if isinstance(buffer.observations, Mapping):
        raise DatasetError(f"{where}: dict observations are not supported; flatten them into a Box first")
    size = int(buffer.buffer_size) if buffer.full else int(buffer.pos)
    if size == 0:
        raise DatasetError(f"{where}: empty (0 transitions)")
    order = np.roll(np.arange(size), -int(buffer.pos)) if buffer.full else np.arange(size)
    if buffer.full and getattr(buffer, "optimize_memory_usage", False):
        # The oldest slot's observation was overwritten by the newest next-observation (SB3 skips it too).
        order, size = order[1:], size - 1
    n_envs = buffer.observations.shape[1]
    dones = buffer.dones[order].astype(bool)  # (T, n_envs)
    timeouts = (
        buffer.timeouts[order].astype(bool) & dones
        if getattr(buffer, "handle_timeout_termination", False)
        else np.zeros_like(dones)
    )
    terminals = dones & ~timeouts
    timeouts[-1] |= ~terminals[-1]  # every env's column ends an episode
    keep_next = (
        not getattr(buffer, "optimize_memory_usage", False) and getattr(buffer, "next_observations", None) is not None
    )

    def columns(array: np.ndarray, ordered: bool = False) -> np.ndarray:
        # (T, n_envs, ...) in time order -> env-major (n_envs * T, ...): each env's steps stay contiguous.
        array = array if ordered else array[order]
        return np.swapaxes(array, 0, 1).reshape(n_envs * size, *array.shape[2:])

    observations = columns(buffer.observations)
    if observations.ndim != 2:
        raise DatasetError(f"{where}: observations of shape {observations.shape[1:]} are not flat vectors")
    for attr in ("observation_space", "action_space"):
        space = getattr(buffer, attr, None)
        if isinstance(space, spaces.Box) and options.get(attr) is None:
            options[attr] = space
    actions = columns(buffer.actions).reshape(n_envs * size, -1)
    if scaled_actions:
        actions = _unscale_buffer_actions(where, actions, options.get("action_space"))
    options["metadata"] = {
        "source": "replay_buffer",
        "buffer": where,
        "actions_unscaled": bool(scaled_actions),
        **dict(options.get("metadata") or {}),
    }
    try:
        return TrajectoryDataset.from_arrays(
            observations,
            actions,
            columns(buffer.rewards),
            columns(terminals, ordered=True),
            columns(timeouts, ordered=True),
            next_observations=columns(buffer.next_observations) if keep_next else None,
            **options,
        )
    except ValueError as error:
        raise DatasetError(f"{where}: {error}") from error


def _unscale_buffer_actions(where: str, actions: np.ndarray, action_space: Any) -> np.ndarray:
    """Map actions stored scaled to [-1, 1] back to ``action_space``'s bounds (SB3's ``unscale_action``)."""
    if not isinstance(action_space, spaces.Box):
        raise DatasetError(
            f"{where}: scaled_actions=True needs a Box action_space to unscale the actions to, got {action_space}; "
            "pass action_space=... or scaled_actions=False"
        )
    low = np.asarray(action_space.low, dtype=np.float64)
    high = np.asarray(action_space.high, dtype=np.float64)
    if not (np.all(np.isfinite(low)) and np.all(np.isfinite(high))):
        raise DatasetError(
            f"{where}: scaled_actions=True needs finite action bounds to unscale to, got {action_space}; "
            "pass scaled_actions=False if the buffer holds the env's own actions"
        )
    finite = actions[np.isfinite(actions).all(axis=1)]
    if len(finite) and (finite.min() < -1.0 - 1e-5 or finite.max() > 1.0 + 1e-5):
        raise DatasetError(
            f"{where}: scaled_actions=True but the actions range over [{float(finite.min())}, {float(finite.max())}], "
            "outside [-1, 1], the range SB3's off-policy algorithms store; pass scaled_actions=False if the buffer "
            "holds the env's own actions"
        )
    unscaled = low + 0.5 * (np.clip(actions, -1.0, 1.0) + 1.0) * (high - low)
    return np.clip(unscaled, low, high).astype(np.float32)


# ---------------------------------------------------------------------------------------------- env checks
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
    if tuple(observation_space.shape or ()) != tuple(dataset.observations.shape[1:]):
        raise DatasetError(
            f"{where}: observations have shape {tuple(dataset.observations.shape[1:])} but env {env_name!r} has "
            f"observation_space of shape {observation_space.shape}"
        )
    if not isinstance(action_space, spaces.Box):
        raise DatasetError(f"{where}: env {env_name!r} has action_space {action_space}; only Box action spaces work")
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


# ---------------------------------------------------------------------------------------------- helpers
def _with_options(dataset: TrajectoryDataset, options: Mapping[str, Any]) -> TrajectoryDataset:
    """The dataset with ``options`` applied: a shallow copy for attributes, a rebuild for new spaces."""
    if not options:
        return dataset
    if options.get("action_space") is not None or options.get("observation_space") is not None:
        kwargs = {
            "action_space": dataset.action_space,
            "observation_space": dataset.observation_space,
            "env_id": dataset.env_id,
            "name": dataset.name,
            "ref_min_score": dataset.ref_min_score,
            "ref_max_score": dataset.ref_max_score,
            "metadata": dataset.metadata,
        }
        kwargs.update({key: value for key, value in options.items() if value is not None})
        return TrajectoryDataset(
            dataset.observations,
            dataset.actions,
            dataset.rewards,
            dataset.episode_ends,
            dataset.terminated,
            next_observations=dataset.next_observations,
            **kwargs,
        )
    dataset = copy.copy(dataset)  # shares the arrays; the caller's object keeps its attributes
    for key, value in options.items():
        if value is not None:
            setattr(dataset, key, dict(value) if key == "metadata" else value)
    return dataset


def _existing_file(path: str | os.PathLike) -> Path:
    path = Path(path)
    if not path.is_file():
        raise DatasetNotFoundError(f"{path}: no such file")
    if path.stat().st_size == 0:
        raise DatasetError(f"{path}: empty file (0 bytes)")
    return path


def _require(module: str, purpose: str, extra: str = "extra", package: str | None = None) -> Any:
    try:
        return importlib.import_module(module)
    except ImportError as error:
        raise ImportError(
            f"reading {purpose} needs the optional package {package or module!r}: "
            f"pip install 'sb3-modt[{extra}]' (or pip install {package or module})"
        ) from error

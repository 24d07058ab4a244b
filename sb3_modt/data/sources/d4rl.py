"""D4RL's HDF5 files: by path, or by D4RL name in ``$D4RL_DATASET_DIR`` then ``~/.d4rl/datasets``."""

from __future__ import annotations

import os
import re
from pathlib import Path
from typing import Any

import numpy as np

from sb3_modt.data.dataset import TrajectoryDataset
from sb3_modt.data.scores import D4RL_REFERENCE_SCORES, env_family
from sb3_modt.data.sources.arrays import (
    D4RL_MAX_EPISODE_STEPS,
    OBSERVATION_KEYS,
    OPTIONAL_KEYS,
    REQUIRED_KEYS,
    check_allocation,
    check_flat_dtypes,
    check_flat_shapes,
    dataset_from_flat_arrays,
    group_observation_keys,
)
from sb3_modt.data.sources.base import DatasetError, DatasetNotFoundError, _existing_file, _require

# The Gymnasium environment on which a D4RL locomotion dataset is evaluated. D4RL used gym's v2/v3
# MuJoCo envs; v5 has the same observation and action spaces, so the reference scores are an
# approximation there (README, Datasets: normalized scores).
D4RL_EVAL_ENVS = {"hopper": "Hopper-v5", "halfcheetah": "HalfCheetah-v5", "walker2d": "Walker2d-v5"}
_D4RL_LOCOMOTION = ("hopper", "halfcheetah", "walker2d", "ant")
HDF5_SUFFIXES = (".hdf5", ".h5")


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
    """Read a D4RL-layout HDF5 file (read-only); floats are read straight into float32, integer frames (uint8
    images) stay in their dtype, and an ``observations`` group of one array per entry is a Dict observation
    (``next_observations`` likewise); see :func:`~sb3_modt.data.sources.arrays.dataset_from_flat_arrays`.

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
            nodes = _array_nodes(h5py, path, handle)
        except (OSError, KeyError, RuntimeError) as error:
            raise DatasetError(f"{path}: cannot read the file's index, it is truncated or corrupt ({error})") from error
        try:  # a damaged header can make h5py fail on the shape, the type or the storage of an array
            shapes = {key: node.shape for key, node in nodes.items()}
            dtypes = {key: node.dtype for key, node in nodes.items()}
            stored = {key: node.id.get_storage_size() for key, node in nodes.items()}
        except (OSError, RuntimeError, TypeError, ValueError, KeyError) as error:
            raise DatasetError(f"{path}: cannot read the arrays' shapes and types, it is corrupt ({error})") from error
        check_flat_shapes(str(path), group_observation_keys(str(path), shapes))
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


def _array_nodes(h5py: Any, path: Path, handle: Any) -> dict[str, Any]:
    """The file's arrays of the flat layout by name; a Dict observation is an HDF5 group of one array per entry,
    named ``observations/<entry>`` here. Any other group where an array belongs is refused, naming it."""
    nodes: dict[str, Any] = {}
    for key in (*REQUIRED_KEYS, *OPTIONAL_KEYS):
        if key not in handle:
            continue
        node = handle[key]
        if isinstance(node, h5py.Group) and key in OBSERVATION_KEYS:
            if not len(node):
                raise DatasetError(f"{path}: key {key!r} is an empty HDF5 group (a Dict observation with no entry)")
            for entry, child in node.items():
                if not isinstance(child, h5py.Dataset):
                    raise DatasetError(
                        f"{path}: key '{key}/{entry}' is an HDF5 group; a Dict observation is one array per entry, "
                        "nested Dicts are not supported"
                    )
                nodes[f"{key}/{entry}"] = child
        elif not isinstance(node, h5py.Dataset):
            raise DatasetError(f"{path}: key {key!r} is an HDF5 group, expected an array")
        else:
            nodes[key] = node
    return nodes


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

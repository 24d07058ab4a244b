"""Flat D4RL-style arrays (a dict, or an ``.npz`` without a card) and the package's own ``.npz`` + card format."""

from __future__ import annotations

import os
import zipfile
import zlib
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from sb3_modt.data.dataset import TrajectoryDataset
from sb3_modt.data.sources.base import DatasetError, _existing_file, _with_options
from sb3_modt.data.storage import load_package_dataset

# Keys of the flat (D4RL) layout; ``metadata/*`` and ``infos/*`` entries are not read as arrays.
REQUIRED_KEYS = ("observations", "actions", "rewards", "terminals")
OPTIONAL_KEYS = ("timeouts", "next_observations")

# D4RL's episode limit for the gym locomotion tasks, used to split files that have no ``timeouts``.
D4RL_MAX_EPISODE_STEPS = 1000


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


def load_package(path: str | os.PathLike, **options: Any) -> TrajectoryDataset:
    """The package's own format, ``<stem>.npz`` plus its card ``<stem>.json`` (:mod:`sb3_modt.data.storage`)."""
    try:
        dataset = load_package_dataset(path)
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

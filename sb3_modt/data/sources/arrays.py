"""Flat D4RL-style arrays (a dict, or an ``.npz`` without a card) and the package's own ``.npz`` + card format."""

from __future__ import annotations

import os
import zipfile
import zlib
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
from gymnasium import spaces

from sb3_modt.data.dataset import TrajectoryDataset, frame_space
from sb3_modt.data.sources.base import DatasetError, _existing_file, _with_options
from sb3_modt.data.storage import load_package_dataset

# Keys of the flat (D4RL) layout; ``metadata/*`` and ``infos/*`` entries are not read as arrays.
REQUIRED_KEYS = ("observations", "actions", "rewards", "terminals")
OPTIONAL_KEYS = ("timeouts", "next_observations")
# The keys that may hold a Dict observation: one array per entry, as ``observations/<entry>`` in an HDF5 group
# or an ``.npz``'s member names, or as a mapping in memory.
OBSERVATION_KEYS = ("observations", "next_observations")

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
        and ``next_observations``; other keys are ignored. Observations are vectors ``(N, obs_dim)``, frames
        ``(N, *shape)`` (kept in their dtype: uint8 images stay uint8), or a Dict: a mapping of entry name to
        array, or ``observations/<entry>`` keys (an HDF5 group's or an ``.npz``'s layout). A Dict given without
        ``observation_space`` gets one from its arrays (:func:`infer_dict_space`)
    :param max_episode_steps: when ``timeouts`` is missing, episodes are also cut every this many steps
        (D4RL's 1000-step limit); ``None`` cuts at terminals only
    """
    arrays = group_observation_keys(where, arrays)
    present = [key for key in (*REQUIRED_KEYS, *OPTIONAL_KEYS) if key in arrays]
    check_flat_shapes(where, {key: _shape(arrays[key]) for key in present})
    check_flat_dtypes(where, {name: np.asarray(value).dtype for name, value in _entries(arrays, present)})
    if isinstance(arrays["observations"], Mapping) and options.get("observation_space") is None:
        options["observation_space"] = infer_dict_space(where, arrays["observations"], arrays.get("next_observations"))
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


def group_observation_keys(where: str, arrays: Mapping[str, Any]) -> dict[str, Any]:
    """``arrays`` with its ``observations/<entry>`` (and ``next_observations/<entry>``) keys gathered into one
    mapping per observation key, the layout of a Dict observation in an HDF5 group or an ``.npz``; works on
    any values (arrays, shapes, HDF5 nodes). A nested entry, or a key given both ways, is refused."""
    grouped = {name: value for name, value in arrays.items() if name.split("/", 1)[0] not in OBSERVATION_KEYS}
    for base in OBSERVATION_KEYS:
        parts = {name[len(base) + 1 :]: value for name, value in arrays.items() if name.startswith(base + "/")}
        if base in arrays and parts:
            raise DatasetError(f"{where}: key {base!r} is given both as one array and as {base}/<entry> arrays")
        nested = sorted(name for name in parts if "/" in name or not name)
        if nested:
            raise DatasetError(
                f"{where}: key '{base}/{nested[0]}' is nested; a Dict observation is one array per entry "
                f"('{base}/<entry>'), nested Dicts are not supported"
            )
        if base in arrays or parts:
            grouped[base] = parts or arrays[base]
    return grouped


def infer_dict_space(
    where: str, observations: Mapping[str, Any], following: Mapping[str, Any] | None = None
) -> spaces.Dict:
    """The ``spaces.Dict`` of a Dict observation's arrays given without one: a 1-D entry of non-negative integers
    is ``Discrete(max + 1)`` (over ``observations`` and ``following``, MiniGrid's direction), integer or boolean
    frames are a Box over their dtype's range (uint8: SB3's image), floats an unbounded float32 Box. Pass
    ``observation_space=`` where that is not what the entries are."""
    entries: dict[str, spaces.Space] = {}  # type: ignore[type-arg]
    for key, value in observations.items():
        array = np.asarray(value)
        if array.dtype.kind in "iu" and array.ndim == 1:
            values = [array, *([np.asarray(following[key])] if following is not None and key in following else [])]
            low = min((int(v.min()) for v in values if v.size), default=0)
            if low < 0:
                raise DatasetError(
                    f"{where}: key 'observations/{key}' holds negative integers ({low}); pass observation_space= "
                    "(a gymnasium spaces.Dict) to say what they are"
                )
            entries[key] = spaces.Discrete(max((int(v.max()) for v in values if v.size), default=0) + 1)
        elif array.dtype.kind in "biu":
            entries[key] = frame_space(array if array.ndim > 1 else array[:, None])
        else:
            entries[key] = spaces.Box(-np.inf, np.inf, array.shape[1:] or (1,), dtype=np.float32)
    return spaces.Dict(entries)


def _shape(value: Any) -> Any:
    """An array's shape, or a Dict observation's shapes entry by entry."""
    return {key: np.shape(entry) for key, entry in value.items()} if isinstance(value, Mapping) else np.shape(value)


def _entries(arrays: Mapping[str, Any], keys: Sequence[str]) -> list[tuple[str, Any]]:
    """``(name, array)`` for ``keys`` of ``arrays``, a Dict observation's entries as ``observations/<entry>``."""
    out: list[tuple[str, Any]] = []
    for key in keys:
        value = arrays[key]
        out += [(f"{key}/{entry}", v) for entry, v in value.items()] if isinstance(value, Mapping) else [(key, value)]
    return out


def check_flat_shapes(where: str, shapes: Mapping[str, Any]) -> None:
    """Raise a :class:`DatasetError` naming ``where`` and the key when the flat layout is wrong.

    ``shapes`` maps each key to its array's shape; a Dict observation's key maps to its entries' shapes."""
    missing = [key for key in REQUIRED_KEYS if key not in shapes]
    if missing:
        raise DatasetError(f"{where}: missing required key {missing[0]!r} (found keys: {sorted(shapes)})")
    n = _check_observation_shapes(where, shapes)
    if "actions" in shapes and len(shapes["actions"]) == 2 and shapes["actions"][1] == 0:
        raise DatasetError(f"{where}: key 'actions' has shape {tuple(shapes['actions'])}: 0 values per step")
    expected = {
        "actions": "(N, act_dim)",
        "rewards": "(N,) or (N, 1)",
        "terminals": "(N,) or (N, 1)",
        "timeouts": "(N,) or (N, 1)",
    }
    for key, shape in shapes.items():
        if key in OBSERVATION_KEYS:
            continue
        if len(shape) == 0:
            raise DatasetError(f"{where}: key {key!r} is a scalar, expected shape {expected[key]}")
        if shape[0] != n:
            raise DatasetError(f"{where}: key {key!r} has {shape[0]} rows but 'observations' has {n}")
        if key == "actions":
            ok = len(shape) in (1, 2)
        else:
            ok = len(shape) == 1 or (len(shape) == 2 and shape[1] == 1)
        if not ok:
            raise DatasetError(f"{where}: key {key!r} has shape {tuple(shape)}, expected {expected[key]}")


def _check_observation_shapes(where: str, shapes: Mapping[str, Any]) -> int:
    """Check ``observations`` (vectors, frames or a Dict's entries, all of one length) and ``next_observations``
    (the same entries and shapes); return the number of rows."""
    observed = _entries(shapes, ["observations"])
    if not observed:
        raise DatasetError(f"{where}: key 'observations' is an empty Dict (no entry)")
    first, rows = observed[0][0], observed[0][1][0] if len(observed[0][1]) else 0
    for name, shape in observed:
        if len(shape) == 0:
            raise DatasetError(f"{where}: key {name!r} has shape (), expected (N, obs_dim) or frames (N, *shape)")
        if shape[0] == 0:
            raise DatasetError(f"{where}: key {name!r} is empty (0 rows)")
        if 0 in shape[1:]:
            raise DatasetError(f"{where}: key {name!r} has shape {tuple(shape)}: 0 values per step")
        if shape[0] != rows:
            raise DatasetError(f"{where}: key {name!r} has {shape[0]} rows but {first!r} has {rows}")
    if "next_observations" in shapes:
        following = dict(_entries(shapes, ["next_observations"]))
        wanted = {name.replace("observations", "next_observations", 1): tuple(shape) for name, shape in observed}
        if sorted(following) != sorted(wanted):
            raise DatasetError(
                f"{where}: key 'next_observations' has entries {sorted(following)}, expected {sorted(wanted)} "
                "like 'observations'"
            )
        for name, shape in wanted.items():
            if tuple(following[name]) != shape:
                raise DatasetError(
                    f"{where}: key {name!r} has shape {tuple(following[name])}, expected {shape}, like observations"
                )
    return int(rows)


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
            wanted = [
                key
                for key in found
                if key in (*REQUIRED_KEYS, *OPTIONAL_KEYS) or key.split("/", 1)[0] in OBSERVATION_KEYS
            ]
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

"""Hugging Face's ``decision_transformer_gym_replay`` parquet files (one row per trajectory)."""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import numpy as np

from sb3_modt.data.dataset import TrajectoryDataset
from sb3_modt.data.scores import env_family
from sb3_modt.data.sources.arrays import infer_dict_space
from sb3_modt.data.sources.base import DatasetError, _existing_file, _require
from sb3_modt.data.sources.d4rl import D4RL_EVAL_ENVS, _d4rl_reference_scores


def load_parquet(path: str | os.PathLike, **options: Any) -> TrajectoryDataset:
    """Read Hugging Face's ``decision_transformer_gym_replay`` parquet layout (one row per trajectory).

    Columns ``observations`` (list of lists), ``actions`` (list of lists), ``rewards`` (list) and
    ``dones`` (list; ``terminals`` is accepted too). The layout marks no timeouts: an episode counts
    as terminated when its last ``dones`` entry is true. ``path`` may be a folder of parquet files.
    Integer actions (a list of integers per trajectory, or of one-integer lists) are discrete actions,
    ``Discrete(max + 1)`` unless ``action_space`` says otherwise. Observations nested deeper than a list of
    lists per trajectory are frames ``(N, *shape)`` in their column type (uint8 images stay uint8); a struct
    ``observations`` column (Hugging Face's ``Sequence`` of a dict: one list per entry) is a Dict observation,
    its space inferred from its arrays unless ``observation_space`` is given
    (:func:`~sb3_modt.data.sources.arrays.infer_dict_space`).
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
    observations, lengths = _observations(where, columns, done_key, options)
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
    import pyarrow.compute as pc

    if not _is_list(column.type):
        raise DatasetError(f"{where}: column {key!r} has type {column.type}, expected one list per trajectory")
    if column.null_count:
        raise DatasetError(f"{where}: column {key!r} has {column.null_count} missing (null) trajectories")
    return pc.list_value_length(column).to_numpy(zero_copy_only=False).astype(np.int64)


def _observations(where: str, columns: dict[str, Any], done_key: str, options: dict[str, Any]) -> tuple[Any, Any]:
    """The observations (an array, or a Dict's arrays with its space put in ``options`` unless given) and every
    trajectory's length, checking that every list column has the same number of steps per row."""
    import pyarrow as pa

    lists = {key: columns[key] for key in ("actions", "rewards", done_key)}
    if pa.types.is_struct(columns["observations"].type):  # a Dict observation: one list column per entry
        entries = _struct_entries(where, columns["observations"])
        lists = {**entries, **lists}
    else:
        lists = {"observations": columns["observations"], **lists}
    first = next(iter(lists))
    lengths = _list_lengths(where, first, lists[first])
    for key, column in lists.items():
        other = _list_lengths(where, key, column)
        bad = np.flatnonzero(other != lengths)
        if len(bad):
            row = int(bad[0])
            raise DatasetError(
                f"{where}: row {row}: column {key!r} has {other[row]} steps but {first!r} has {lengths[row]}"
            )
    empty = np.flatnonzero(lengths == 0)
    if len(empty):
        raise DatasetError(f"{where}: row {int(empty[0])} is an empty trajectory (0 steps)")
    if pa.types.is_struct(columns["observations"].type):
        observations: Any = {key.split(".", 1)[1]: _steps(where, key, entries[key]) for key in entries}
        if options.get("observation_space") is None:
            options["observation_space"] = infer_dict_space(where, observations)
    else:
        observations = _steps(where, "observations", columns["observations"])
    return observations, lengths


def _struct_entries(where: str, column: Any) -> dict[str, Any]:
    """A struct ``observations`` column's entries (Hugging Face's ``Sequence`` of a dict: one list per entry and
    trajectory), as ``observations.<entry>`` list columns."""
    if column.null_count:
        raise DatasetError(f"{where}: column 'observations' has {column.null_count} missing (null) trajectories")
    if column.type.num_fields == 0:
        raise DatasetError(f"{where}: column 'observations' is a struct with no entry")
    return {f"observations.{column.type.field(i).name}": column.field(i) for i in range(column.type.num_fields)}


def _is_list(kind: Any) -> bool:
    import pyarrow as pa

    return bool(pa.types.is_list(kind) or pa.types.is_large_list(kind) or pa.types.is_fixed_size_list(kind))


def _steps(where: str, key: str, column: Any) -> np.ndarray:
    """The per-step values of a list column, flattened across rows: ``(N,)``, ``(N, dim)`` or, for lists nested
    deeper (frames), ``(N, *shape)`` in the column's own type (uint8 stays uint8)."""
    import pyarrow as pa
    import pyarrow.compute as pc

    inner = column.flatten()
    steps, shape = len(inner), list[int]()
    while _is_list(inner.type):
        sizes = pc.list_value_length(inner).to_numpy(zero_copy_only=False)
        if len(sizes) and (sizes.min() != sizes.max() or inner.null_count):
            index = int(np.flatnonzero(sizes != sizes[0])[0]) if sizes.min() != sizes.max() else 0
            if shape:  # inside a step: a frame's rows or pixels
                raise DatasetError(
                    f"{where}: column {key!r}: the steps' values are not of one shape (lists of {sizes[0]} "
                    f"and of {sizes[index]} items at depth {len(shape) + 2})"
                )
            raise DatasetError(
                f"{where}: column {key!r}: steps have different sizes "
                f"({sizes[0]} at step 0, {sizes[index]} at step {index})"
            )
        shape.append(int(sizes[0]) if len(sizes) else 0)
        inner = inner.flatten()
    if not any(
        check(inner.type)
        for check in (pa.types.is_integer, pa.types.is_floating, pa.types.is_boolean, pa.types.is_null)
    ):
        raise DatasetError(f"{where}: column {key!r} holds {inner.type} values, expected numbers")
    if inner.null_count:
        raise DatasetError(f"{where}: column {key!r} has missing (null) values")
    return inner.to_numpy(zero_copy_only=False).reshape(steps, *shape)

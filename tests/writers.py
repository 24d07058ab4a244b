"""Test helpers that write datasets in other projects' file formats (D4RL HDF5, Hugging Face parquet, Minari).

Each writer takes the episodes to write and skips the calling test when the format's optional package
is missing.
"""

from __future__ import annotations

import warnings
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import pytest


def write_hdf5(path: Path, entries: Mapping[str, Any]) -> Path:
    """An HDF5 file holding each entry at its key (``"metadata/algorithm"`` makes the group); a tuple
    value declares an array of that shape (float32) whose data is never written."""
    h5py = pytest.importorskip("h5py")
    path.parent.mkdir(parents=True, exist_ok=True)
    with h5py.File(path, "w") as handle:
        for key, value in entries.items():
            if isinstance(value, tuple):
                handle.create_dataset(key, shape=value, dtype="f4", chunks=(1024, *value[1:]))
            else:
                handle[key] = value
    return path


def write_parquet(
    path: Path,
    arrays: Mapping[str, np.ndarray],
    lengths: Sequence[int],
    terminated: Sequence[bool],
    rows: slice = slice(None),
) -> Path:
    """Hugging Face's ``decision_transformer_gym_replay`` layout: one row per episode of flat ``arrays``
    (``lengths`` steps each, back to back), ``dones`` true only on the last step of a terminated one."""
    pa = pytest.importorskip("pyarrow")
    pq = pytest.importorskip("pyarrow.parquet")
    table: dict[str, list] = {"observations": [], "actions": [], "rewards": [], "dones": []}
    start = 0
    for length, ended in zip(lengths, terminated):
        window = slice(start, start + length)
        table["observations"].append(arrays["observations"][window].tolist())
        table["actions"].append(arrays["actions"][window].tolist())
        table["rewards"].append(arrays["rewards"][window].tolist())
        table["dones"].append([False] * (length - 1) + [bool(ended)])
        start += length
    pq.write_table(pa.table({key: values[rows] for key, values in table.items()}), path)
    return path


def write_minari(
    dataset_id: str,
    episodes: Sequence[Mapping[str, np.ndarray]],
    observation_space: Any,
    action_space: Any,
    **kwargs: Any,
) -> None:
    """A Minari dataset under ``$MINARI_DATASETS_PATH``; each episode has ``observations`` (one row more
    than its steps), ``actions``, ``rewards``, ``terminations`` and ``truncations``."""
    minari = pytest.importorskip("minari")
    pytest.importorskip("PIL")  # minari's HDF5 storage imports Pillow
    from minari.data_collector import EpisodeBuffer

    buffers = [EpisodeBuffer(id=index, **episode) for index, episode in enumerate(episodes)]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # minari warns about every missing author/description field
        minari.create_dataset_from_buffers(
            dataset_id, buffers, observation_space=observation_space, action_space=action_space, **kwargs
        )

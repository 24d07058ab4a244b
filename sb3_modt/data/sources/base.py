"""What every loader shares: the error types, the file checks, optional imports, and dataset overrides."""

from __future__ import annotations

import copy
import importlib
import os
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from sb3_modt.data.dataset import TrajectoryDataset


class DatasetError(ValueError):
    """A dataset that cannot be loaded; the message names the file (or object), the key and the problem."""


class DatasetNotFoundError(FileNotFoundError, DatasetError):
    """A dataset name or path that matches nothing on this machine; the message says where it looked."""


def _with_options(dataset: TrajectoryDataset, options: Mapping[str, Any]) -> TrajectoryDataset:
    """The dataset with ``options`` applied: a shallow copy for attributes, a rebuild for new spaces."""
    if not options:
        return dataset
    if options.get("action_space") is not None or options.get("observation_space") is not None:
        kwargs: dict[str, Any] = {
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

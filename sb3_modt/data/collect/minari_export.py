"""Minari export: a dataset in the package's format written as a Minari dataset."""

from __future__ import annotations

import os

import numpy as np

from sb3_modt.common.observations import take
from sb3_modt.data.collect.replay import episode_ends_of
from sb3_modt.data.storage import _joined, load_arrays
from sb3_modt.envs import env_spec


def export_minari(path_or_card: str | os.PathLike[str], dataset_id: str, overwrite: bool = False) -> str:
    """Write a package-format dataset as a Minari dataset (``minari.create_dataset_from_buffers``,
    no jax needed) under ``$MINARI_DATASETS_PATH`` so that Minari tools can read it; returns its id.

    :param path_or_card: the dataset's card, data file or stem
    :param dataset_id: a Minari id such as ``"sb3-modt/hopper/medium-mini-v0"``
    :param overwrite: replace a local Minari dataset of that id (Minari itself never overrides one)
    :raises ValueError: the id exists and ``overwrite`` is False
    """
    try:
        import minari
        from minari.data_collector import EpisodeBuffer
    except ImportError as error:
        raise ImportError("Minari export needs the optional packages: pip install 'sb3-modt[minari]'") from error
    if dataset_id in minari.list_local_datasets():
        if not overwrite:
            raise ValueError(f"minari: dataset {dataset_id!r} already exists; pass --overwrite to replace it")
        minari.delete_dataset(dataset_id)
    arrays, card = load_arrays(path_or_card)
    if card.get("action_space", {}).get("type") == "Discrete":
        arrays["actions"] = arrays["actions"].reshape(-1)  # Minari's Discrete actions are one integer a step
    ends = episode_ends_of(arrays)
    starts = np.concatenate([[0], ends[:-1]])
    buffers = []
    for index, (start, end) in enumerate(zip(starts, ends)):
        observations = _joined(
            [take(arrays["observations"], slice(start, end)), take(arrays["next_observations"], slice(end - 1, end))]
        )
        terminations = arrays["terminals"][start:end].copy()
        truncations = arrays["timeouts"][start:end].copy()
        truncations[-1] = not terminations[-1]  # a cut-off episode is a truncation for Minari
        buffers.append(
            EpisodeBuffer(
                id=index,
                observations=observations,
                actions=arrays["actions"][start:end],
                rewards=arrays["rewards"][start:end],
                terminations=terminations,
                truncations=truncations,
            )
        )
    # Minari reads the id with gymnasium.spec, which takes no "module:" form: the module registers it here first.
    env_id = env_spec(card["env_id"]).id
    minari.create_dataset_from_buffers(
        dataset_id,
        buffers,
        env=env_id,
        eval_env=env_id,
        algorithm_name=str(card.get("behaviour_algo", "random")),
        author="sb3-modt collect",
        ref_min_score=card.get("ref_min_score"),
        ref_max_score=card.get("ref_max_score"),
        description=f"{card['name']}: {card.get('command', '')}",
    )
    return dataset_id

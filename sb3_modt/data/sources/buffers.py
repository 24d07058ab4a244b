"""Stable-Baselines3 replay buffers, read as offline datasets."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np
from gymnasium import spaces

from sb3_modt.data.dataset import TrajectoryDataset
from sb3_modt.data.sources.base import DatasetError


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
        if space is not None and not isinstance(space, spaces.Box):
            raise DatasetError(
                f"{where}: its {attr} {space} is not supported; sb3-modt trains on flat Box observations and "
                "Box (continuous) actions"
            )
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

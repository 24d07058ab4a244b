"""Offline trajectories in memory, and the window sampler that feeds the transformers.

Episodes are stored back to back in flat arrays (D4RL's layout) with an offset table, so a batch of
windows is one fancy-indexing gather: no per-sample Python loop on the training hot path.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from gymnasium import spaces

from sb3_modt.common.actions import SUPPORTED_ACTIONS, ActionCoding
from sb3_modt.common.observations import ObservationCoding, Observations, length, put, take
from sb3_modt.data.regions import ordinal_regions

ActionSpace = spaces.Box | spaces.Discrete | spaces.MultiDiscrete
ObservationSpace = spaces.Box | spaces.Dict


@dataclass(frozen=True)
class Episode:
    """One trajectory, a read-only view into the dataset's flat arrays."""

    observations: Observations  # (T, obs_dim); frames (T, *shape) in their dtype; a Dict: each key's array
    actions: np.ndarray  # (T, act_dim); discrete: int64 (T,) or (T, entries)
    rewards: np.ndarray  # (T,)
    returns_to_go: np.ndarray  # (T,)  g_t = sum_{t' >= t} r_t'
    terminated: bool  # ended in a terminal state (False: time limit or cut off)
    next_observations: Observations | None = None  # (T, obs_dim) when the source had them

    def __len__(self) -> int:
        return len(self.rewards)

    @property
    def episode_return(self) -> float:
        return float(self.returns_to_go[0])


@dataclass
class WindowBatch:
    """A batch of ``B`` windows of ``K`` steps, right-padded, as NumPy arrays.

    ``mask[b, k]`` is True where step ``k`` of window ``b`` is real data; padded steps hold zeros.
    ``next_returns[b, k]`` is ``g_{t+1} = g_t - r_t``, the target of the next-return head.
    ``next_observations`` is ``s_{t+1}`` with ``next_mask`` telling where it is known.
    ``terminals[b, k]`` (from a sampler made with ``with_terminals=True``) is True where step ``k`` is the
    last of an episode that ended in a terminal state: no value is bootstrapped from ``s_{t+1}`` there.
    Frames and Dict entries keep their dtype (uint8 frames stay uint8: the network scales them).
    """

    observations: Observations  # (B, K, obs_dim); frames (B, K, *shape); a Dict: each key's
    actions: np.ndarray  # (B, K, act_dim), coded: scaled to [-1, 1], or one-hot (sb3_modt.common.actions)
    rewards: np.ndarray  # (B, K)
    returns_to_go: np.ndarray  # (B, K)
    next_returns: np.ndarray  # (B, K)
    next_observations: Observations | None  # (B, K, obs_dim); None from a sampler without_next_observations
    next_mask: np.ndarray  # (B, K) bool
    timesteps: np.ndarray  # (B, K) int64, step index inside the episode
    mask: np.ndarray  # (B, K) bool
    regions: np.ndarray | None = None  # (B, K, n_bins * act_dim) float32 ordinal codes (MO-TRDT)
    terminals: np.ndarray | None = None  # (B, K) bool, with ``with_terminals`` (IQL, CQL)


def _as_float_array(name: str, value: Any, ndim: int | None = None) -> np.ndarray:
    try:
        array = np.asarray(value)
        if array.dtype == object:
            raise TypeError("object array")
        array = array.astype(np.float32, copy=False)
    except (TypeError, ValueError) as error:
        raise ValueError(f"{name}: cannot be cast to float32 ({error})") from error
    if ndim is not None and array.ndim != ndim:
        raise ValueError(f"{name}: expected {ndim} dimensions, got shape {array.shape}")
    return array


def _structured(observations: Any, observation_space: Any) -> bool:
    """Whether observations are frames or a Dict (:mod:`sb3_modt.common.observations`), not flat vectors."""
    if observation_space is not None:
        return not (isinstance(observation_space, spaces.Box) and len(observation_space.shape) == 1)
    return isinstance(observations, Mapping) or np.ndim(observations) > 2


def frame_space(array: np.ndarray) -> spaces.Box:
    """The space of frames given without one: their dtype's range (uint8 0..255: SB3's image), or unbounded floats."""
    shape = array.shape[1:]
    if array.dtype == bool:
        return spaces.Box(0, 1, shape, dtype=bool)  # type: ignore[arg-type]
    if np.issubdtype(array.dtype, np.integer):
        info = np.iinfo(array.dtype)
        return spaces.Box(info.min, info.max, shape, dtype=array.dtype)  # type: ignore[arg-type]
    return spaces.Box(-np.inf, np.inf, shape, dtype=np.float32)


def _checked_observations(name: str, value: Any, space: Any) -> tuple[Observations, ObservationSpace]:
    """Frames ``(N, *shape)`` in their space's dtype, or a Dict's arrays key by key, checked against ``space``
    (inferred for frames given without one); values outside a space, or not finite, are refused."""
    if isinstance(value, Mapping):
        if not isinstance(space, spaces.Dict):
            raise ValueError(f"{name}: a dict of arrays needs its observation_space (a gymnasium spaces.Dict)")
        extra, missing = sorted(set(value) - set(space.spaces)), sorted(set(space.spaces) - set(value))
        if extra or missing:
            raise ValueError(f"{name}: keys {sorted(value)} differ from the observation space's {list(space.spaces)}")
        arrays = {key: _checked_entry(f"{name}[{key!r}]", value[key], entry) for key, entry in space.spaces.items()}
        sizes = {len(array) for array in arrays.values()}
        if len(sizes) != 1:
            raise ValueError(f"{name}: the keys hold different numbers of observations {sorted(sizes)}")
        return arrays, space
    if isinstance(space, spaces.Dict):
        raise ValueError(f"{name}: the observation space is a Dict; pass a dict of arrays, one per key")
    array = np.asarray(value)
    if array.dtype == object or array.ndim < 2:
        raise ValueError(f"{name}: expected frames (N, *shape), got {array.dtype} of shape {array.shape}")
    space = space if space is not None else frame_space(array)
    return _checked_entry(name, array, space), space


def _checked_entry(name: str, value: Any, space: spaces.Space) -> np.ndarray:
    """An entry's array ``(N, *shape)`` as stored (:class:`~sb3_modt.common.observations.ObservationEntry`)."""
    entry = ObservationCoding.from_space(spaces.Dict({"entry": space})).entries[0]
    array = np.asarray(value)
    if array.dtype == object:
        raise ValueError(f"{name}: cannot be read as an array")
    if entry.space == "Box" and len(entry.shape) == 1 and array.ndim == 1:
        array = array[:, None]
    if array.shape[1:] != entry.shape:
        raise ValueError(f"{name}: shape {array.shape} does not match the space {space} (expected (N, *{entry.shape}))")
    if np.issubdtype(array.dtype, np.floating) and not np.all(np.isfinite(array)):
        index = int(np.argwhere(~np.isfinite(array).reshape(len(array), -1).all(axis=1))[0, 0])
        raise ValueError(f"{name}: non-finite value at transition {index}")
    low, high = _entry_bounds(space)
    if len(array) and (array.min() < low or array.max() > high):
        raise ValueError(f"{name}: values range over [{array.min()}, {array.max()}], outside the space {space}")
    return np.ascontiguousarray(array, dtype=entry.dtype)


def _entry_bounds(space: spaces.Space) -> tuple[float, float]:
    """The smallest and largest value an entry of ``space`` may hold."""
    if isinstance(space, spaces.Discrete):
        return float(space.start), float(space.start + space.n - 1)
    if isinstance(space, spaces.MultiDiscrete):
        return float(space.start.min()), float((space.start + space.nvec - 1).max())
    if isinstance(space, spaces.MultiBinary):
        return 0.0, 1.0
    assert isinstance(space, spaces.Box)
    return float(np.min(space.low)), float(np.max(space.high))


def _as_vectors(observations: Any) -> np.ndarray:
    """Flat observations as float32 (N, obs_dim) (a 1-D array is one column)."""
    observations = _as_float_array("observations", observations)
    if observations.ndim == 1:
        observations = observations[:, None]
    if observations.ndim != 2:
        raise ValueError(f"observations: expected shape (N, obs_dim), got {observations.shape}")
    return observations


def _checked_arrays(
    observations: Any,
    actions: Any,
    rewards: Any,
    next_observations: Any,
    action_space: Any,
    observation_space: Any = None,
) -> tuple[Observations, np.ndarray, np.ndarray, Observations | None, ObservationSpace | None]:
    """The transition arrays as float32 (N, dim) and (N,), checked for shape, length and action kind; discrete
    actions (integers, or a Discrete / MultiDiscrete ``action_space``) as int64 (N,) or (N, entries). Frames and
    Dict observations are checked against ``observation_space`` (inferred for frames) and keep their dtype;
    the space is returned (None for flat vectors: the caller's default)."""
    structured = _structured(observations, observation_space)
    if structured:
        try:
            observations, observation_space = _checked_observations("observations", observations, observation_space)
        except ValueError as error:
            raise ValueError(f"observation_space: {error}" if "not supported" in str(error) else str(error)) from error
    else:
        observations = _as_vectors(observations)
    n = length(observations)
    if n == 0:
        raise ValueError("observations: the dataset is empty (0 transitions)")
    if action_space is not None:
        try:
            ActionCoding.from_space(action_space)  # refuses, naming it, a space sb3-modt cannot train on
        except ValueError as error:
            raise ValueError(f"action_space: {error}") from error
    raw = np.asarray(actions)
    if raw.dtype == bool:
        raise ValueError(
            f"actions: bool values look like MultiBinary actions, which sb3-modt does not support; supported: "
            f"{SUPPORTED_ACTIONS} (pass integer actions, or action_space=MultiDiscrete([2] * n))"
        )
    discrete = isinstance(action_space, (spaces.Discrete, spaces.MultiDiscrete))
    if discrete or (action_space is None and np.issubdtype(raw.dtype, np.integer)):
        actions = _as_discrete_actions(raw, action_space)
    else:
        actions = _as_float_array("actions", actions)
        if actions.ndim == 1:
            actions = actions[:, None]
    rewards = (
        _as_float_array("rewards", rewards).reshape(-1)
        if np.ndim(rewards) == 2
        else _as_float_array("rewards", rewards, ndim=1)
    )
    for key, array in (("actions", actions), ("rewards", rewards)):
        if len(array) != n:
            raise ValueError(f"{key}: length {len(array)} does not match observations length {n}")
    if next_observations is not None:
        next_observations = _checked_next(next_observations, observations, observation_space if structured else None)
    return observations, actions, rewards, next_observations, observation_space if structured else None


def _checked_next(next_observations: Any, observations: Observations, space: Any) -> Observations:
    """Next observations as the observations are stored (``space``: that of frames or a Dict, None for vectors)."""
    if space is not None:
        checked, _ = _checked_observations("next_observations", next_observations, space)
        if length(checked) != length(observations):
            raise ValueError(f"next_observations: length {length(checked)} does not match {length(observations)}")
        return checked
    vectors = _as_float_array("next_observations", next_observations)
    shape = np.shape(observations)  # type: ignore[arg-type]
    if vectors.shape != shape:
        raise ValueError(f"next_observations: shape {vectors.shape} does not match observations {shape}")
    return vectors


def _as_discrete_actions(raw: np.ndarray, action_space: Any) -> np.ndarray:
    """Discrete actions as int64: (N,) for a ``Discrete`` space (or 1-D integers, or a column of them), (N, entries)
    for a ``MultiDiscrete`` one (or 2-D integers). Float values must be whole numbers."""
    if raw.dtype == object or not (np.issubdtype(raw.dtype, np.integer) or np.issubdtype(raw.dtype, np.floating)):
        raise ValueError(f"actions: {raw.dtype} values cannot be discrete actions")
    if not np.issubdtype(raw.dtype, np.integer) and not np.all(np.isfinite(raw) & (raw == np.round(raw))):
        raise ValueError(f"actions: the action space {action_space} is discrete, but the actions are not whole numbers")
    single = isinstance(action_space, spaces.Discrete) or (action_space is None and raw.shape[1:] in ((), (1,)))
    if single and raw.ndim == 2 and raw.shape[1] == 1:
        raw = raw[:, 0]
    expected = 1 if single else 2
    if raw.ndim != expected:
        what = "(N,) or (N, 1)" if single else "(N, entries)"
        raise ValueError(f"actions: expected shape {what} for discrete actions, got {raw.shape}")
    return raw.astype(np.int64)


def _as_bool_array(name: str, value: Any, length: int) -> np.ndarray:
    try:
        array = np.asarray(value)
        if array.dtype == object:
            raise TypeError("object array")
        array = array.reshape(-1).astype(bool)
    except (TypeError, ValueError) as error:
        raise ValueError(f"{name}: cannot be cast to bool ({error})") from error
    if len(array) != length:
        raise ValueError(f"{name}: length {len(array)} does not match observations length {length}")
    return array


def _episode_actions(episode: Mapping[str, Any]) -> np.ndarray:
    """An episode's actions (T, act_dim): float32, or integers as given (discrete actions, one per row, or
    one row of entries per step)."""
    actions, length = np.asarray(episode["actions"]), len(episode["rewards"])
    if np.issubdtype(actions.dtype, np.integer):
        return actions.reshape(length) if actions.ndim == 1 else actions.reshape(length, -1)
    return actions.astype(np.float32).reshape(length, -1)


def _concatenate(parts: list[Any]) -> Observations:
    """Episodes' frames, or their Dicts' arrays key by key, back to back (in their dtype)."""
    if isinstance(parts[0], Mapping):
        return {key: np.concatenate([np.asarray(part[key]) for part in parts]) for key in parts[0]}
    return np.concatenate([np.asarray(part) for part in parts])


def _mean_std(array: np.ndarray, chunk: int = 1 << 16) -> tuple[np.ndarray, np.ndarray]:
    """Column mean and standard deviation in float64, over row chunks: no temporary the size of
    ``array`` (``array.std`` would make one, a 1M-transition file's peak memory hinges on it)."""
    mean = array.mean(axis=0, dtype=np.float64)
    squares = np.zeros_like(mean)
    for start in range(0, len(array), chunk):
        deviation = array[start : start + chunk] - mean
        squares += np.einsum("ij,ij->j", deviation, deviation)
    return mean, np.sqrt(squares / len(array))


class TrajectoryDataset:
    """Episodes of ``(observation, action, reward)`` with the statistics the algorithms need.

    Build one with :meth:`from_arrays` (flat D4RL-style arrays) or :meth:`from_episodes`; loaders for
    files live in :mod:`sb3_modt.data.sources`.

    :param observations: ``(N, obs_dim)`` observations of all episodes, back to back; frames ``(N, *shape)``
        (kept in their dtype: uint8 stays uint8), or for a ``Dict`` space a dict of such arrays, one per key
    :param actions: ``(N, act_dim)`` actions; discrete ones as integers, ``(N,)`` (or ``(N, 1)``) for a
        ``Discrete`` space and ``(N, entries)`` for a ``MultiDiscrete`` one
    :param rewards: ``(N,)`` rewards
    :param episode_ends: ``(E,)`` exclusive end index of each episode in the flat arrays
    :param terminated: ``(E,)`` whether each episode ended in a terminal state
    :param next_observations: optional ``(N, obs_dim)`` next observations
    :param action_space: the action space: Box, Discrete or MultiDiscrete. By default, for float actions a
        Box over the data's own bounds, widened to ``[-1, 1]`` when every action already lies there (the
        MuJoCo convention); for integer actions ``Discrete(max + 1)``, or ``MultiDiscrete`` of each entry's
        ``max + 1`` (pass the env's space where the data may miss its largest action)
    :param observation_space: the observation space: a Box (flat, or frames) or a Dict of Box, Discrete,
        MultiDiscrete and MultiBinary entries; by default an unbounded Box for vectors, the dtype's range for
        frames (uint8: 0..255, SB3's image); a Dict needs it
    :param env_id: the Gymnasium id of the environment that produced the data, for evaluation
    :param name: a short name for logs and tables
    :param ref_min_score: return of a random policy, for normalized scores
    :param ref_max_score: return of an expert policy, for normalized scores
    :param metadata: free-form provenance (the dataset card)
    """

    def __init__(
        self,
        observations: Observations,
        actions: np.ndarray,
        rewards: np.ndarray,
        episode_ends: np.ndarray,
        terminated: np.ndarray,
        next_observations: Observations | None = None,
        action_space: ActionSpace | None = None,
        observation_space: ObservationSpace | None = None,
        env_id: str | None = None,
        name: str | None = None,
        ref_min_score: float | None = None,
        ref_max_score: float | None = None,
        metadata: Mapping[str, Any] | None = None,
    ) -> None:
        observations, actions, rewards, next_observations, frames_space = _checked_arrays(
            observations, actions, rewards, next_observations, action_space, observation_space
        )
        structured = frames_space is not None
        n = length(observations)
        episode_ends = np.asarray(episode_ends, dtype=np.int64).reshape(-1)
        if (
            len(episode_ends) == 0
            or episode_ends[-1] != n
            or np.any(np.diff(episode_ends) <= 0)
            or episode_ends[0] <= 0
        ):
            raise ValueError(f"episode_ends: must be strictly increasing positive indices ending at {n}")
        self.episode_ends = episode_ends
        self.episode_starts = np.concatenate([[0], episode_ends[:-1]]).astype(np.int64)
        self.episode_lengths = episode_ends - self.episode_starts
        self.terminated = np.asarray(terminated, dtype=bool).reshape(-1)
        if len(self.terminated) != len(episode_ends):
            raise ValueError(f"terminated: {len(self.terminated)} flags for {len(episode_ends)} episodes")

        if not structured:  # frames and Dict entries were checked with their space
            self._check_finite("observations", observations)  # type: ignore[arg-type]
        self._check_finite("actions", actions)
        self._check_finite("rewards", rewards)
        if next_observations is not None and not structured:
            self._check_finite("next_observations", next_observations)  # type: ignore[arg-type]

        action_space = self._checked_action_space(actions, action_space)
        if frames_space is not None:
            observation_space = frames_space
        elif observation_space is None:
            observation_space = spaces.Box(-np.inf, np.inf, shape=observations.shape[1:], dtype=np.float32)  # type: ignore[union-attr]
        if not structured and observation_space.shape != observations.shape[1:]:  # type: ignore[union-attr]
            raise ValueError(
                f"observation_space: shape {observation_space.shape} does not match "
                f"observations {observations.shape[1:]}"  # type: ignore[union-attr]
            )

        self.observations = observations
        self.actions = actions
        self.rewards = rewards
        self.next_observations = next_observations
        self.action_space: ActionSpace = action_space
        self.observation_space: ObservationSpace = observation_space  # type: ignore[assignment]
        self.env_id = env_id
        self.name = name or (env_id or "dataset")
        self.ref_min_score = ref_min_score
        self.ref_max_score = ref_max_score
        self.metadata: dict[str, Any] = dict(metadata or {})

        # Returns-to-go by a reversed cumulative sum inside each episode (float64 to keep long sums exact).
        cumulative = np.cumsum(rewards[::-1], dtype=np.float64)[::-1]
        tail = np.append(cumulative, 0.0)[episode_ends]
        self.returns_to_go = (cumulative - np.repeat(tail, self.episode_lengths)).astype(np.float32)
        self.timesteps = np.arange(n, dtype=np.int64) - np.repeat(self.episode_starts, self.episode_lengths)
        # The normalization of flat vectors; frames and Dict entries are scaled as SB3 scales them, in the network.
        self.state_mean: np.ndarray | None = None
        self.state_std: np.ndarray | None = None
        if not structured:
            mean, std = _mean_std(observations)  # type: ignore[arg-type]
            self.state_mean = mean.astype(np.float32)
            self.state_std = (std + 1e-6).astype(np.float32)
        self._scaled_actions: np.ndarray | None = None
        self._regions: dict[int, np.ndarray] = {}

    # ------------------------------------------------------------------ constructors
    @classmethod
    def from_arrays(
        cls,
        observations: Any,
        actions: Any,
        rewards: Any,
        terminals: Any,
        timeouts: Any | None = None,
        next_observations: Any | None = None,
        **kwargs: Any,
    ) -> TrajectoryDataset:
        """Split flat D4RL-style arrays into episodes at ``terminals | timeouts``.

        A trailing run of steps with neither flag is kept as a truncated (not terminated) episode.
        """
        n = length(observations) if isinstance(observations, Mapping) else len(np.asarray(observations))
        terminals = _as_bool_array("terminals", terminals, n)
        timeouts = np.zeros(n, dtype=bool) if timeouts is None else _as_bool_array("timeouts", timeouts, n)
        ends = np.flatnonzero(terminals | timeouts) + 1
        if n > 0 and (len(ends) == 0 or ends[-1] != n):
            ends = np.append(ends, n)
        terminated = terminals[ends - 1] if n > 0 else np.zeros(0, dtype=bool)
        return cls(observations, actions, rewards, ends, terminated, next_observations=next_observations, **kwargs)

    @classmethod
    def from_episodes(cls, episodes: Iterable[Mapping[str, Any]], **kwargs: Any) -> TrajectoryDataset:
        """Build from a list of dicts with ``observations``, ``actions``, ``rewards`` and optionally
        ``terminated`` (bool, default False) and ``next_observations``."""
        episodes = list(episodes)
        if not episodes:
            raise ValueError("episodes: the dataset is empty (0 episodes)")
        for i, episode in enumerate(episodes):
            for key in ("observations", "actions", "rewards"):
                if key not in episode:
                    raise ValueError(f"episodes[{i}]: missing required key {key!r}")
            if len(episode["rewards"]) == 0:
                raise ValueError(f"episodes[{i}]: empty episode")
            for key in ("observations", "actions"):
                size = length(episode[key]) if isinstance(episode[key], Mapping) else len(episode[key])
                if size != len(episode["rewards"]):
                    raise ValueError(
                        f"episodes[{i}].{key}: length {size} does not match rewards length {len(episode['rewards'])}"
                    )
        lengths = np.array([len(e["rewards"]) for e in episodes])
        has_next = all("next_observations" in e for e in episodes)
        if _structured(episodes[0]["observations"], kwargs.get("observation_space")):
            return cls(
                _concatenate([e["observations"] for e in episodes]),
                np.concatenate([_episode_actions(e) for e in episodes]),
                np.concatenate([np.asarray(e["rewards"], dtype=np.float32).reshape(-1) for e in episodes]),
                np.cumsum(lengths),
                np.array([bool(e.get("terminated", False)) for e in episodes]),
                next_observations=_concatenate([e["next_observations"] for e in episodes]) if has_next else None,
                **kwargs,
            )
        return cls(
            np.concatenate(
                [np.asarray(e["observations"], dtype=np.float32).reshape(len(e["rewards"]), -1) for e in episodes]
            ),
            np.concatenate([_episode_actions(e) for e in episodes]),
            np.concatenate([np.asarray(e["rewards"], dtype=np.float32).reshape(-1) for e in episodes]),
            np.cumsum(lengths),
            np.array([bool(e.get("terminated", False)) for e in episodes]),
            next_observations=(
                np.concatenate([np.asarray(e["next_observations"], dtype=np.float32) for e in episodes])
                if has_next
                else None
            ),
            **kwargs,
        )

    # ------------------------------------------------------------------ views
    @property
    def num_episodes(self) -> int:
        return len(self.episode_ends)

    @property
    def num_transitions(self) -> int:
        return len(self.rewards)

    @property
    def episode_returns(self) -> np.ndarray:
        return self.returns_to_go[self.episode_starts]

    def normalized_episode_returns(self) -> np.ndarray:
        """Each episode's D4RL-normalized return (0: random policy, 100: expert), in float64.

        :raises ValueError: when no reference scores are known for the dataset's env
        """
        from sb3_modt.data.scores import normalized_score

        return np.asarray(normalized_score(self, self.episode_returns.astype(np.float64)), dtype=np.float64)

    def episode(self, index: int) -> Episode:
        start, end = int(self.episode_starts[index]), int(self.episode_ends[index])
        span = slice(start, end)
        return Episode(
            observations=take(self.observations, slice(start, end)),
            actions=self.actions[start:end],
            rewards=self.rewards[start:end],
            returns_to_go=self.returns_to_go[start:end],
            terminated=bool(self.terminated[index]),
            next_observations=None if self.next_observations is None else take(self.next_observations, span),
        )

    @property
    def episodes(self) -> list[Episode]:
        return [self.episode(i) for i in range(self.num_episodes)]

    def subset(self, episode_indices: Sequence[int] | np.ndarray, name: str | None = None) -> TrajectoryDataset:
        """A new dataset holding the given episodes, with the same spaces and reference scores."""
        episode_indices = np.asarray(episode_indices, dtype=np.int64)
        if len(episode_indices) == 0:
            raise ValueError("subset: no episodes selected")
        spans = zip(
            self.episode_starts[episode_indices].tolist(), self.episode_ends[episode_indices].tolist(), strict=True
        )
        rows = np.concatenate([np.arange(start, end) for start, end in spans])
        return TrajectoryDataset(
            take(self.observations, rows),
            self.actions[rows],
            self.rewards[rows],
            np.cumsum(self.episode_lengths[episode_indices]),
            self.terminated[episode_indices],
            next_observations=None if self.next_observations is None else take(self.next_observations, rows),
            action_space=self.action_space,
            observation_space=self.observation_space,
            env_id=self.env_id,
            name=name or self.name,
            ref_min_score=self.ref_min_score,
            ref_max_score=self.ref_max_score,
            metadata=self.metadata,
        )

    def top_fraction(self, fraction: float, by: str = "timesteps") -> TrajectoryDataset:
        """The highest-return episodes, for %BC (the paper's 10%BC is ``top_fraction(0.1)``).

        ``by="timesteps"`` (default) follows the Decision Transformer's %BC: episodes are taken by
        decreasing return while their total length stays within ``floor(fraction * num_transitions)``
        steps; the best episode is always kept, and the boundary episode (the first one that would
        exceed the budget) and all below it are left out. ``by="episodes"`` keeps exactly
        ``ceil(fraction * num_episodes)`` episodes (at least one). Among equal returns the earlier
        episode in the dataset comes first, so the selection is deterministic.

        :param fraction: the fraction in ``(0, 1]``
        :param by: ``"timesteps"`` or ``"episodes"``
        """
        if not 0.0 < fraction <= 1.0:
            raise ValueError(f"fraction: must be in (0, 1], got {fraction}")
        # A stable sort on the negated returns keeps dataset order among ties.
        order = np.argsort(-self.episode_returns.astype(np.float64), kind="stable")
        if by == "timesteps":
            # The 1e-9 absorbs float error in fraction * N (0.29 * 100 = 28.999999999999996).
            budget = max(1, int(np.floor(fraction * self.num_transitions + 1e-9)))
            covered = np.cumsum(self.episode_lengths[order])
            count = max(1, int(np.searchsorted(covered, budget, side="right")))
        elif by == "episodes":
            count = max(1, int(np.ceil(fraction * self.num_episodes - 1e-9)))
        else:
            raise ValueError(f"by: must be 'timesteps' or 'episodes', got {by!r}")
        keep = np.sort(order[:count])
        return self.subset(keep, name=f"{self.name}-top{fraction:g}")

    def describe(self) -> Any:
        """A one-row pandas DataFrame summarizing the dataset."""
        import pandas as pd

        returns = self.episode_returns.astype(np.float64)
        try:
            normalized = float(np.mean(self.normalized_episode_returns()))
        except ValueError:
            normalized = float("nan")
        return pd.DataFrame(
            [
                {
                    "name": self.name,
                    "env_id": self.env_id,
                    "episodes": self.num_episodes,
                    "transitions": self.num_transitions,
                    "return_mean": returns.mean(),
                    "return_std": returns.std(),
                    "return_min": returns.min(),
                    "return_max": returns.max(),
                    "normalized_mean": normalized,
                    "length_mean": float(self.episode_lengths.mean()),
                    "length_std": float(self.episode_lengths.std()),
                    "length_min": int(self.episode_lengths.min()),
                    "length_max": int(self.episode_lengths.max()),
                    "terminated": int(self.terminated.sum()),
                }
            ]
        ).set_index("name")

    def __repr__(self) -> str:
        box = isinstance(self.action_space, spaces.Box)
        actions = f"act_dim={self.actions.shape[1]}" if box else f"action_space={self.action_space}"
        shape = np.shape(self.observations) if isinstance(self.observations, np.ndarray) else ()
        observations = f"obs_dim={shape[1]}" if len(shape) == 2 else f"observation_space={self.observation_space}"
        return (
            f"TrajectoryDataset(name={self.name!r}, env_id={self.env_id!r}, episodes={self.num_episodes}, "
            f"transitions={self.num_transitions}, {observations}, {actions})"
        )

    # ------------------------------------------------------------------ training views
    @property
    def scaled_actions(self) -> np.ndarray:
        """Actions as the network reads them (:meth:`~sb3_modt.common.actions.ActionCoding.encode`): mapped
        linearly from the action-space bounds to ``[-1, 1]``, or a discrete action's one-hot code."""
        if self._scaled_actions is None:
            self._scaled_actions = ActionCoding.from_space(self.action_space).encode(self.actions)
        return self._scaled_actions

    def regions(self, n_bins: int) -> np.ndarray:
        """Ordinal action-region codes ``(N, n_bins * act_dim)`` (MO-TRDT), computed once per ``n_bins``."""
        if n_bins not in self._regions:
            self._regions[n_bins] = ordinal_regions(self.scaled_actions, n_bins)
        return self._regions[n_bins]

    def _checked_action_space(self, actions: np.ndarray, action_space: spaces.Space | None) -> ActionSpace:
        """The declared action space, checked against the actions. By default: for float actions a Box over the
        data's own bounds, widened to [-1, 1] when inside it; for integer ones ``Discrete(max + 1)`` (one per
        step) or ``MultiDiscrete(max + 1)`` per entry."""
        if action_space is None and actions.dtype == np.int64:
            if actions.min() < 0:
                raise ValueError(
                    f"actions: integer actions from {int(actions.min())} need their action_space (Discrete(n, "
                    "start=...)); pass action_space="
                )
            top = actions.max(axis=0) + 1
            action_space = spaces.Discrete(int(top)) if actions.ndim == 1 else spaces.MultiDiscrete(top)
        elif action_space is None:
            low, high = actions.min(axis=0), actions.max(axis=0)
            if low.min() >= -1.0 and high.max() <= 1.0:
                low, high = -np.ones_like(low), np.ones_like(high)
            high = np.where(high > low, high, low + 1e-6)
            action_space = spaces.Box(low=low, high=high, dtype=np.float32)
        if not isinstance(action_space, (spaces.Box, spaces.Discrete, spaces.MultiDiscrete)) or (
            action_space.shape != actions.shape[1:]
        ):
            raise ValueError(f"action_space: {action_space} does not match actions of shape {actions.shape[1:]}")
        if isinstance(action_space, spaces.Box):
            if not np.all(np.isfinite(action_space.low)) or not np.all(np.isfinite(action_space.high)):
                raise ValueError(f"action_space: bounds must be finite, got {action_space}")
            low, high = action_space.low - 1e-5, action_space.high + 1e-5
            where = f"the declared bounds [{action_space.low.tolist()}, {action_space.high.tolist()}]"
        else:
            coding = ActionCoding.from_space(action_space)
            low = np.asarray(coding.start).reshape(coding.shape)
            high = low + np.asarray(coding.nvec).reshape(coding.shape) - 1
            where = f"the action space {action_space}"
        outside = ((actions < low) | (actions > high)).reshape(len(actions), -1)
        if outside.any():
            index = int(np.argwhere(outside.any(axis=1))[0, 0])
            raise ValueError(
                f"actions: transition {index} (episode {self._episode_of(index)}) is outside {where}: "
                f"{np.asarray(actions[index]).tolist()}"
            )
        return action_space

    def _check_finite(self, key: str, array: np.ndarray) -> None:
        finite = np.isfinite(array)
        if not finite.all():
            index = int(np.argwhere(~finite.reshape(len(array), -1).all(axis=1))[0, 0])
            raise ValueError(
                f"{key}: non-finite value at transition {index} (episode {self._episode_of(index)}): "
                f"{np.asarray(array[index]).reshape(-1).tolist()}"
            )

    def _episode_of(self, index: int) -> int:
        return int(np.searchsorted(self.episode_ends, index, side="right"))


@dataclass
class WindowSampler:
    """Draws windows of ``context_len`` steps: episodes in proportion to their length, start uniform.

    Windows that run past the end of their episode are right-padded (zeros, ``mask`` False). With a
    causal transformer, right padding means a real token never attends to a padded one, so no
    attention mask is needed and no fully-masked softmax row can produce NaN.

    :param dataset: the trajectories
    :param context_len: ``K``, steps per window
    :param n_bins: when set, also return MO-TRDT's ordinal action-region codes
    :param seed: seed of the sampler's own generator (its state is saved with the model)
    :param with_terminals: also return ``terminals`` (the value-based baselines' ``done`` flags)
    :param with_next_observations: also gather ``next_observations`` of frames and Dicts (a second gather
        of as many frames; flat vectors always have them)

    Frames and Dict entries are gathered in their dtype, window by window: the dataset is never converted
    to float, and its next observations are indices into it, not a copy.
    """

    dataset: TrajectoryDataset
    context_len: int
    n_bins: int | None = None
    seed: int | None = None
    with_terminals: bool = False
    with_next_observations: bool = True
    rng: np.random.Generator = field(init=False)

    def __post_init__(self) -> None:
        if self.context_len < 1:
            raise ValueError(f"context_len: must be >= 1, got {self.context_len}")
        self.rng = np.random.default_rng(self.seed)
        data = self.dataset
        self._probabilities = data.episode_lengths / data.episode_lengths.sum()
        self._offsets = np.arange(self.context_len, dtype=np.int64)
        # Flat "next" arrays: s_{t+1} inside an episode, the stored next observation at its last step.
        n = data.num_transitions
        next_index = np.minimum(np.arange(1, n + 1), n - 1)
        self._has_next = np.ones(n, dtype=bool)
        last = data.episode_ends - 1
        self._structured = data.state_mean is None  # frames or a Dict: gathered in their dtype
        if self._structured:
            # s_{t+1} as the row that holds it; at an episode's last step, the stored next observation if any.
            self._next_rows = next_index
            self._stored_next = np.zeros(n, dtype=bool)
            if data.next_observations is not None:
                self._stored_next[last] = True
            else:
                self._has_next[last] = False
        else:
            self._next_obs = take(data.observations, next_index).copy()
            if data.next_observations is not None:
                self._next_obs[last] = data.next_observations[last]  # type: ignore[index]
            else:
                self._has_next[last] = False
        self._regions = data.regions(self.n_bins) if self.n_bins else None
        self._terminal = None
        if self.with_terminals:
            self._terminal = np.zeros(n, dtype=bool)
            self._terminal[last[data.terminated]] = True

    def sample(self, batch_size: int) -> WindowBatch:
        data = self.dataset
        episodes = self.rng.choice(data.num_episodes, size=batch_size, p=self._probabilities)
        lengths = data.episode_lengths[episodes]
        starts = (self.rng.random(batch_size) * lengths).astype(np.int64)  # uniform in [0, length)
        steps = starts[:, None] + self._offsets  # (B, K) step index inside the episode
        mask = steps < lengths[:, None]
        rows = data.episode_starts[episodes][:, None] + np.minimum(steps, lengths[:, None] - 1)  # (B, K)
        maskf = mask.astype(np.float32)
        rewards = data.rewards[rows] * maskf
        returns = data.returns_to_go[rows] * maskf
        next_mask = mask & self._has_next[rows]
        if self._structured:
            observations, next_observations = self._gather(rows, mask, next_mask)
        else:
            observations = data.observations[rows] * maskf[..., None]  # type: ignore[index]
            next_observations = self._next_obs[rows] * maskf[..., None]
        return WindowBatch(
            observations=observations,
            actions=data.scaled_actions[rows] * maskf[..., None],
            rewards=rewards,
            returns_to_go=returns,
            next_returns=returns - rewards,
            next_observations=next_observations,
            next_mask=next_mask,
            timesteps=np.where(mask, steps, 0),
            mask=mask,
            regions=None if self._regions is None else self._regions[rows] * maskf[..., None],
            terminals=None if self._terminal is None else mask & self._terminal[rows],
        )

    def _gather(
        self, rows: np.ndarray, mask: np.ndarray, next_mask: np.ndarray
    ) -> tuple[Observations, Observations | None]:
        """The windows' frames or Dict entries (B, K, ...) in their dtype, zero where padded, and the next ones."""
        data = self.dataset
        observations = take(data.observations, rows)  # fancy indexing: a copy of B * K frames, not of the data
        put(observations, ~mask, 0)
        if not self.with_next_observations:
            return observations, None
        next_observations = take(data.observations, self._next_rows[rows])
        stored = self._stored_next[rows] & mask
        if stored.any():
            put(next_observations, stored, take(data.next_observations, rows[stored]))
        put(next_observations, ~next_mask, 0)
        return observations, next_observations

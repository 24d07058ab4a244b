"""How an observation is stored, carried and fed to the network: one rule per kind of observation space.

==================================  ==========================  ==============================================
observation space                   dataset and context hold    the state token ``s_t``
==================================  ==========================  ==============================================
``Box((n,))``, ``"vector"``         float32 ``(..., n)``         ``Linear(n, C)`` of the observation normalized
                                                                 by the dataset's mean and std (the paper's)
``Box((H, W, C))`` or ``(C, H, W)``  the space's dtype (uint8)   ``Linear(features_dim, C)`` of an SB3 features
``"image"``                         ``(..., *shape)``           extractor's features (``NatureCNN``, the small
                                                                 ``MinAtarCNN``...) of SB3's ``preprocess_obs``
                                                                 (uint8 / 255), channel-first
``Dict`` of Box, Discrete,          one array per key           the same of a combined extractor (SB3's
MultiDiscrete, MultiBinary                                      ``CombinedExtractor``: one extractor per key)
``"dict"``
==================================  ==========================  ==============================================

Frames stay in their dtype everywhere an observation travels (the dataset's arrays, the window batches, the
inference context, the exported graph's inputs): a uint8 frame is a quarter of a float32 one, and SB3's
scaling happens inside the network. An SB3 image (uint8, bounds 0..255, 3-D: ``is_image_space``) is
accepted in either channel order where the model's is the other one, as SB3's ``VecTransposeImage`` and
``predict`` accept it; the network transposes a channel-last one for the extractor.

This module needs numpy only (``OnnxPolicy`` reads the observation space from the exported file's JSON).
"""

from __future__ import annotations

from collections.abc import Iterator, Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

# What ObservationCoding can code, for the error messages that refuse the rest.
SUPPORTED_OBSERVATIONS = (
    "flat Box (shape (n,)), image Box (a frame (H, W, C) or (C, H, W), stacked frames included), or Dict of Box, "
    "Discrete, MultiDiscrete and MultiBinary entries (no nested Dict, Tuple or Text)"
)
KINDS = ("vector", "image", "dict")
# Spaces a Dict entry may be (a Text entry, MiniGrid's mission, is refused: drop it with a wrapper).
_ENTRY_TYPES = ("Box", "Discrete", "MultiDiscrete", "MultiBinary")

Observations = np.ndarray | dict[str, np.ndarray]


def check_observation(observation: Any, shape: tuple[int, ...]) -> tuple[np.ndarray, bool]:
    """``observation`` as float32 (n, obs_dim), and whether a single observation was given.

    One observation of ``shape`` or a batch ``(n_envs, *shape)``; anything else, or a non-finite value,
    is refused naming the shapes or the rows. Shared by the models' ``predict`` and the torch-free
    ``OnnxPolicy``.
    """
    obs = np.asarray(observation, dtype=np.float32)
    if obs.shape == shape:
        obs, single = obs[None], True
    elif obs.shape[1:] == shape and obs.ndim == len(shape) + 1:
        single = False
    else:
        raise ValueError(
            f"observation: shape {obs.shape} matches neither the observation space {shape} "
            f"nor a batch (n_envs, {', '.join(map(str, shape))})"
        )
    obs = obs.reshape(len(obs), -1)
    if not np.all(np.isfinite(obs)):
        rows = np.flatnonzero(~np.isfinite(obs).all(axis=1)).tolist()
        raise ValueError(f"observation: contains non-finite values (rows {rows})")
    return obs, single


@dataclass(frozen=True)
class ObservationEntry:
    """One array of an observation: the whole of a Box observation, or one key of a Dict.

    :param key: the Dict key (``""`` for a Box observation)
    :param space: ``"Box"``, ``"Discrete"``, ``"MultiDiscrete"`` or ``"MultiBinary"``
    :param shape: the shape of one observation's entry (``()`` for ``Discrete``)
    :param dtype: the dtype it is stored in (a Discrete entry as int64)
    :param sb3_image: SB3's ``is_image_space``: uint8, bounds 0..255, 3-D (scaled by 1/255, either channel order)
    """

    key: str
    space: str
    shape: tuple[int, ...]
    dtype: np.dtype
    sb3_image: bool = False

    @property
    def channels_first(self) -> bool:
        """SB3's ``is_image_space_channels_first``: the smallest of the three dimensions is the channels'."""
        return bool(np.argmin(self.shape) == 0)

    @property
    def transposed_shape(self) -> tuple[int, ...] | None:
        """The shape of the other channel order of an SB3 image (``VecTransposeImage``'s), else None."""
        if not self.sb3_image:
            return None
        shape = self.shape
        other = (shape[2], shape[0], shape[1]) if not self.channels_first else (shape[1], shape[2], shape[0])
        return other if other != shape else None

    def as_stored(self, name: str, value: Any, single_shape: bool | None) -> tuple[np.ndarray, bool]:
        """``value`` as ``(n, *shape)`` in the stored dtype, and whether it was a single observation; a frame of
        the other channel order is transposed."""
        array = np.asarray(value)
        if array.dtype == object:
            raise ValueError(f"{name}: cannot be read as an array of {self.dtype}")
        shape, other = self.shape, self.transposed_shape
        if array.shape == shape or (other is not None and array.shape == other):
            array, single = array[None], True
        elif array.shape[1:] == shape or (other is not None and array.shape[1:] == other):
            single = False
        else:
            layouts = f"{shape}" + (f" (or {other})" if other is not None else "")
            raise ValueError(
                f"{name}: shape {array.shape} matches neither the observation space {layouts} nor a batch "
                f"(n_envs, {', '.join(map(str, shape))})"
            )
        if single_shape is not None and single != single_shape:
            raise ValueError(f"{name}: a single observation and a batch mixed in one Dict observation")
        if other is not None and array.shape[1:] == other:
            array = np.moveaxis(array, 1, 3) if self.channels_first is False else np.moveaxis(array, 3, 1)
        if np.issubdtype(array.dtype, np.floating) and not np.all(np.isfinite(array)):
            raise ValueError(f"{name}: contains non-finite values")
        return np.ascontiguousarray(array, dtype=self.dtype), single


@dataclass(frozen=True)
class ObservationCoding:
    """The coding of one observation space (see the module's table).

    :param kind: ``"vector"``, ``"image"`` or ``"dict"``
    :param entries: one entry for a Box observation, one per key (in the space's order) for a Dict
    """

    kind: str
    entries: tuple[ObservationEntry, ...]

    @classmethod
    def from_space(cls, space: Any) -> ObservationCoding:
        """The coding of a Gymnasium observation space; any other kind of space is refused, naming it."""
        try:
            return cls.from_json(_space_data(space))
        except ValueError:
            raise ValueError(
                f"observation space {space} is not supported; supported: {SUPPORTED_OBSERVATIONS}"
            ) from None

    @classmethod
    def from_json(cls, data: Any) -> ObservationCoding:
        """The coding of an observation space written by :func:`sb3_modt.common.save_util.space_to_json`."""
        kind = data.get("type") if isinstance(data, dict) else None
        if kind == "Box":
            entry = _entry("", data)
            return cls("vector" if len(entry.shape) == 1 else "image", (entry,))
        if kind == "Dict" and isinstance(data.get("spaces"), dict) and data["spaces"]:
            entries = tuple(_entry(str(key), value) for key, value in data["spaces"].items())
            return cls("dict", entries)
        raise ValueError(f"unsupported observation space {data!r:.80}; supported: {SUPPORTED_OBSERVATIONS}")

    @property
    def flat(self) -> bool:
        """A flat Box vector: the paper's observations, normalized by the data's statistics, no extractor."""
        return self.kind == "vector"

    @property
    def obs_dim(self) -> int:
        """A flat observation's size (the vector's length; for the others, the numbers in one observation)."""
        return sum(int(np.prod(entry.shape)) for entry in self.entries)

    @property
    def keys(self) -> tuple[str, ...]:
        return tuple(entry.key for entry in self.entries)

    def fits(self, other: ObservationCoding) -> bool:
        """Whether observations of ``other`` fit this coding: the same keys and shapes (an SB3 image's in either
        channel order)."""
        return (
            self.kind == other.kind
            and self.keys == other.keys
            and all(
                theirs.shape in (mine.shape, mine.transposed_shape) for mine, theirs in zip(self.entries, other.entries)
            )
        )

    def zeros(self, lead: tuple[int, ...]) -> Observations:
        """Zero observations of leading shape ``lead`` (the context's ``(n_envs, K)``), as stored."""
        if self.flat:
            return np.zeros((*lead, self.obs_dim), dtype=np.float32)
        arrays = {entry.key: np.zeros((*lead, *entry.shape), dtype=entry.dtype) for entry in self.entries}
        return arrays if self.kind == "dict" else arrays[""]

    def check(self, observation: Any) -> tuple[Observations, bool]:
        """``observation`` as a batch (float32 ``(n, obs_dim)`` for a vector; ``(n, *shape)`` in the stored dtype
        for an image, or for each key of a Dict), and whether a single observation was given. Shared by the
        models' ``predict`` and the torch-free ``OnnxPolicy``; anything else is refused naming the shapes."""
        if self.flat:
            return check_observation(observation, self.entries[0].shape)
        if self.kind == "image":
            return self.entries[0].as_stored("observation", observation, None)
        if not isinstance(observation, Mapping) or set(observation) < set(self.keys):
            got = sorted(observation) if isinstance(observation, Mapping) else type(observation).__name__
            raise ValueError(f"observation: expected a dict with the keys {list(self.keys)}, got {got}")
        arrays: dict[str, np.ndarray] = {}
        single: bool | None = None
        for entry in self.entries:
            arrays[entry.key], single = entry.as_stored(f"observation[{entry.key!r}]", observation[entry.key], single)
        return arrays, bool(single)


def _space_data(space: Any) -> dict[str, Any]:
    """What :func:`ObservationCoding.from_json` reads of a Gymnasium space (``space_to_json``'s layout; a Box's
    bounds as their distinct values, one value where they are one), without the model files' torch."""
    from gymnasium import spaces

    if isinstance(space, spaces.Dict):
        return {"type": "Dict", "spaces": {key: _space_data(value) for key, value in space.spaces.items()}}
    if isinstance(space, spaces.Box):
        low, high = (np.unique(bound.astype(np.float64)) for bound in (space.low, space.high))
        one = lambda values: float(values[0]) if values.size == 1 else values.tolist()  # noqa: E731
        return {
            "type": "Box",
            "shape": list(space.shape),
            "dtype": str(space.dtype),
            "low": one(low),
            "high": one(high),
        }
    if isinstance(space, spaces.Discrete):
        return {"type": "Discrete"}
    if isinstance(space, spaces.MultiDiscrete) and space.nvec.ndim == 1:
        return {"type": "MultiDiscrete", "nvec": space.nvec.tolist()}
    if isinstance(space, spaces.MultiBinary):
        return {"type": "MultiBinary", "shape": [int(n) for n in np.atleast_1d(space.n)]}
    raise ValueError(f"unsupported space {space}")


def _entry(key: str, data: Any) -> ObservationEntry:
    """One Box (of any shape), Discrete, MultiDiscrete or MultiBinary space's entry, from its JSON."""
    kind = data.get("type") if isinstance(data, dict) else None
    if kind not in _ENTRY_TYPES:
        raise ValueError(f"unsupported entry {key!r}: {data!r:.80}")
    if kind == "Discrete":
        return ObservationEntry(key, kind, (), np.dtype(np.int64))
    if kind == "MultiDiscrete":
        return ObservationEntry(key, kind, (len(data["nvec"]),), np.dtype(np.int64))
    shape = tuple(int(s) for s in data["shape"])
    if kind == "MultiBinary":
        return ObservationEntry(key, kind, shape, np.dtype(np.int8))
    dtype = np.dtype(data["dtype"])
    if len(shape) == 1 and not key:
        return ObservationEntry(key, kind, shape, np.dtype(np.float32))  # a vector: float32, as it always was
    low, high = _bounds(data["low"]), _bounds(data["high"])
    sb3_image = len(shape) == 3 and dtype == np.uint8 and low == {0.0} and high == {255.0}
    return ObservationEntry(key, kind, shape, dtype if len(shape) > 1 else np.dtype(np.float32), sb3_image)


def _bounds(values: Any) -> set[float]:
    """The distinct values of a Box bound written by ``space_to_json`` (a list, or one value for all)."""
    return {float(v) for v in (values if isinstance(values, list) else [values])}


# ---------------------------------------------------------------------- observations as stored
def each(observations: Observations) -> Iterator[np.ndarray]:
    """Every array of ``observations``: the one array, or each key's."""
    yield from observations.values() if isinstance(observations, dict) else (observations,)


def take(observations: Any, index: Any) -> Any:
    """``observations[index]`` of the one array (or tensor), or of each key's."""
    if isinstance(observations, dict):
        return {key: array[index] for key, array in observations.items()}
    return observations[index]


def put(observations: Observations, index: Any, value: Any) -> None:
    """``observations[index] = value`` for the one array, or for each key's (``value`` a dict, or one value for all)."""
    if isinstance(observations, dict):
        for key, array in observations.items():
            array[index] = value[key] if isinstance(value, dict) else value
    else:
        observations[index] = value


def length(observations: Any) -> int:
    """The number of observations held (the first axis)."""
    return len(next(each(observations)))

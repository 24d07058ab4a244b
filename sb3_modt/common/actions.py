"""How an action is fed to the network and read back: one rule per kind of action space.

=======================  =============================================  ====================================
action space             what the network reads and predicts            back to the env
=======================  =============================================  ====================================
``Box(low, high)``       the action scaled to ``[-1, 1]`` (act_dim)      ``low + (x + 1) / 2 * (high - low)``
``Discrete(n, start)``   its one-hot code (width ``n``)                 the index of the 1, plus ``start``
``MultiDiscrete(nvec)``  one one-hot code per entry, side by side       each entry's index, plus its ``start``
                         (width ``sum(nvec)``)
=======================  =============================================  ====================================

A discrete action is embedded as its one-hot code through the same linear action embedding as a Box
action, not through an ``nn.Embedding`` of its index. The two compute the same thing (a linear map of a
one-hot code is a row of its weight, plus the bias), and the one-hot code keeps the float
``(..., width)`` layout of a Box action everywhere an action travels: the window sampler's zero
padding, the inference context, the return head's input at §4.3's step and the exported graph's inputs.

The network-side name of a coded action stays "scaled" (``scaled_actions``, ``scaled_action``), as for
the Box actions it was first written for. This module needs numpy only (``OnnxPolicy`` reads the action
space from the exported file's JSON).
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass
from typing import Any

import numpy as np

# What ActionCoding can code, for the error messages that refuse the rest.
SUPPORTED_ACTIONS = "Box with finite bounds, Discrete, or MultiDiscrete with a flat nvec"
DISCRETE_KINDS = ("Discrete", "MultiDiscrete")


def _bound(values: Any, shape: tuple[int, ...]) -> np.ndarray:
    """A Box bound as ``space_to_json`` writes it (one value per entry, or one value for all) as float64."""
    if isinstance(values, list):
        return np.array([float(v) for v in values], dtype=np.float64).reshape(shape)
    return np.full(shape, float(values), dtype=np.float64)


@dataclass(frozen=True)
class ActionCoding:
    """The coding of one action space (see the module's table).

    :param kind: ``"Box"``, ``"Discrete"`` or ``"MultiDiscrete"``
    :param shape: the env's action shape (``()`` for ``Discrete``)
    :param dtype: the env's action dtype
    :param low: Box only: the lower bounds
    :param high: Box only: the upper bounds
    :param nvec: discrete only: the number of choices of each entry (``(n,)`` for ``Discrete(n)``)
    :param start: discrete only: the smallest value of each entry
    """

    kind: str
    shape: tuple[int, ...]
    dtype: np.dtype
    low: np.ndarray | None = None
    high: np.ndarray | None = None
    nvec: tuple[int, ...] = ()
    start: tuple[int, ...] = ()

    @classmethod
    def from_space(cls, space: Any) -> ActionCoding:
        """The coding of a Gymnasium action space; any other kind of space is refused, naming it."""
        from gymnasium import spaces  # here: OnnxPolicy builds its coding from JSON and needs no gymnasium

        if isinstance(space, spaces.Box):
            if not (np.all(np.isfinite(space.low)) and np.all(np.isfinite(space.high))):
                raise ValueError(f"action space {space} has infinite bounds; supported: {SUPPORTED_ACTIONS}")
            return cls("Box", tuple(space.shape), np.dtype(space.dtype), space.low, space.high)
        if isinstance(space, spaces.Discrete):
            return cls("Discrete", (), np.dtype(space.dtype), nvec=(int(space.n),), start=(int(space.start),))
        if isinstance(space, spaces.MultiDiscrete) and space.nvec.ndim == 1:
            nvec, start = tuple(int(n) for n in space.nvec), tuple(int(s) for s in space.start)
            return cls("MultiDiscrete", (len(nvec),), np.dtype(space.dtype), nvec=nvec, start=start)
        raise ValueError(f"action space {space} is not supported; supported: {SUPPORTED_ACTIONS}")

    @classmethod
    def from_json(cls, data: dict[str, Any]) -> ActionCoding:
        """The coding of an action space written by :func:`sb3_modt.common.save_util.space_to_json`."""
        kind = data.get("type") if isinstance(data, dict) else None
        dtype = np.dtype(data["dtype"]) if kind else None
        if kind == "Box":
            shape = tuple(int(s) for s in data["shape"])
            low, high = (_bound(data[key], shape).astype(dtype) for key in ("low", "high"))
            return cls("Box", shape, np.dtype(dtype), low, high)
        if kind == "Discrete":
            return cls("Discrete", (), np.dtype(dtype), nvec=(int(data["n"]),), start=(int(data["start"]),))
        if kind == "MultiDiscrete":
            nvec, start = tuple(int(n) for n in data["nvec"]), tuple(int(s) for s in data["start"])
            return cls("MultiDiscrete", (len(nvec),), np.dtype(dtype), nvec=nvec, start=start)
        raise ValueError(f"unsupported action space {data!r:.80}; supported: {SUPPORTED_ACTIONS}")

    @property
    def discrete(self) -> bool:
        return self.kind in DISCRETE_KINDS

    @property
    def width(self) -> int:
        """Width of the coded action: the Box's size, or the total number of choices."""
        return sum(self.nvec) if self.discrete else int(np.prod(self.shape))

    def encode(self, actions: np.ndarray) -> np.ndarray:
        """The env's actions ``(N, *shape)`` as the network reads them, float32 ``(N, width)``.

        Box actions are scaled to ``[-1, 1]`` and clipped there; discrete ones must lie in the space.
        """
        if not self.discrete:
            low, high = self.low, self.high
            return np.clip(2.0 * (actions - low) / (high - low) - 1.0, -1.0, 1.0).astype(np.float32)  # type: ignore[operator]
        entries = np.asarray(actions, dtype=np.int64).reshape(len(actions), len(self.nvec)) - np.asarray(self.start)
        offsets = np.cumsum((0, *self.nvec[:-1]))
        coded = np.zeros((len(actions), self.width), dtype=np.float32)
        coded[np.arange(len(actions))[:, None], entries + offsets] = 1.0
        return coded

    def decode(self, coded: np.ndarray) -> np.ndarray:
        """The network's actions ``(n, width)`` as the env's ``(n, *shape)``, in the space's dtype."""
        if not self.discrete:
            low, high = self.low, self.high
            return (low + 0.5 * (coded + 1.0) * (high - low)).astype(self.dtype)  # type: ignore[operator]
        bounds = np.cumsum((0, *self.nvec))
        entries = np.stack([coded[:, a:b].argmax(axis=1) for a, b in itertools.pairwise(bounds)], axis=1)
        return (entries + np.asarray(self.start)).reshape(len(coded), *self.shape).astype(self.dtype)

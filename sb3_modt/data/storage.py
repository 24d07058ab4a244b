"""The package's own dataset format: one compressed ``.npz`` of flat arrays plus a JSON dataset card.

A dataset ``<stem>`` is two files side by side:

``<stem>.npz`` (``np.savez_compressed``, read with ``allow_pickle=False``)
    ===============================  ==========  ================================================
    key                              dtype       shape / meaning
    ===============================  ==========  ================================================
    ``observations``                 float32     ``(N, obs_dim)``, episodes back to back
    ``actions``                      float32     ``(N, act_dim)``, the actions executed; discrete
                                     (int64)     actions: int64 ``(N, entries)`` (one column for
                                                 ``Discrete``), with the card's ``action_space``
    ``rewards``                      float32     ``(N,)``
    ``terminals``                    bool        ``(N,)``, the episode ended in a terminal state
    ``timeouts``                     bool        ``(N,)``, the episode was truncated (time limit)
    ``final_next_observations``      float32     ``(E, obs_dim)``, the next observation of each
                                                 episode's last step
    ===============================  ==========  ================================================

    A dataset of ``Dict`` observations (MiniGrid's ``image`` and ``direction``) stores each key as its own
    array in its own dtype, ``observations.<key>`` ``(N, *shape)`` and ``final_next_observations.<key>``
    ``(E, *shape)`` (an image uint8, a ``Discrete`` entry int64 ``(N,)``), in place of the two float32 arrays;
    a dataset of frames (an image ``Box``: Atari's, MinAtar's) stores ``observations`` ``(N, *shape)`` and
    ``final_next_observations`` ``(E, *shape)`` in the frames' dtype. Either card declares the space as
    ``observation_space`` (the model files' JSON layout, :func:`sb3_modt.common.save_util.space_to_json`) and
    has ``format_version`` 2.

    Episodes end where ``terminals | timeouts``; the file's last episode may end with neither flag
    (cut off by the collection budget, as in D4RL). Inside an episode the next observation of step
    ``t`` is the observation of step ``t + 1``, so only each episode's final next observation is
    stored (``E`` rows instead of ``N``): the files stay small and ``next_observations`` is rebuilt
    exactly on load.

``<stem>.json``, the dataset card
    ``format`` (``"sb3-modt-dataset"``), ``format_version``, ``name``, ``env_id``, ``data_file``,
    ``n_transitions``, ``n_episodes``, ``data_sha256`` (a hash of the array contents, checked on
    load), ``action_low``/``action_high`` (a Box) or ``action_space`` (``{"type": "Discrete", "n": 4,
    "start": 0}`` or ``{"type": "MultiDiscrete", "nvec": [...], "start": [...]}``), optional
    ``ref_min_score``/``ref_max_score``, and the provenance written by :mod:`sb3_modt.data.collect`
    (versions, algorithm, steps, seed, return statistics, behaviour-policy evaluation, the command
    that made it).

    A card may instead declare its data as the concatenation of other datasets, stored once:
    ``"concatenation_of": ["hopper-medium-mini.json", "hopper-expert-mini.json"]`` (paths relative
    to the card); such a card has no ``.npz`` of its own and loads as the parts, in order.

Writes are atomic (:func:`sb3_modt.files.atomic_write`: a temporary file in the same folder,
flushed to disk and renamed into place); the stale card is removed first and the new card written
last, so a reader that finds a card always finds the complete data it describes.
"""

from __future__ import annotations

import hashlib
import json
import os
import zipfile
import zlib
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
from gymnasium import spaces

from sb3_modt.common.observations import ObservationCoding
from sb3_modt.data.dataset import TrajectoryDataset
from sb3_modt.files import atomic_write, atomic_write_json

FORMAT = "sb3-modt-dataset"
FORMAT_VERSION = 2  # 2: Dict observations (vector datasets are still written as version 1)
EMBEDDED_DIR = Path(__file__).resolve().parent / "embedded"

# key -> (dtype, ndim) of the stored arrays
ARRAY_KEYS: dict[str, tuple[type, int]] = {
    "observations": (np.float32, 2),
    "actions": (np.float32, 2),
    "rewards": (np.float32, 1),
    "terminals": (np.bool_, 1),
    "timeouts": (np.bool_, 1),
    "final_next_observations": (np.float32, 2),
}


DISCRETE_ACTIONS = ("Discrete", "MultiDiscrete")
OBSERVATION_KEYS = ("observations", "final_next_observations")  # one array per key of a Dict observation


def _suffix(key: str) -> str:
    """The stored name's suffix of a coding entry: ``.<key>`` for a Dict's, none for frames (their key is "")."""
    return f".{key}" if key else ""


def observation_coding(card: Mapping[str, Any], where: Path) -> ObservationCoding | None:
    """The frames' or Dict observation space a card declares (its coding), None for a dataset of flat vectors."""
    data = card.get("observation_space")
    if data is None:
        return None
    try:
        coding = ObservationCoding.from_json(data)
    except (KeyError, TypeError, ValueError) as error:
        raise ValueError(f"{where}: observation_space {data!r:.120} cannot be read ({error})") from None
    if coding.kind == "vector":
        raise ValueError(
            f"{where}: observation_space is a flat Box; a card declares only frames (a Box of 2 or more dimensions) "
            "or a Dict space (flat vectors need none)"
        )
    return coding


def stored_layout(coding: ObservationCoding | None) -> dict[str, tuple[np.dtype, int]]:
    """The arrays of a data file, key -> (dtype, ndim): :data:`ARRAY_KEYS`, frames in their dtype, a Dict's
    observations split by key."""
    if coding is None:
        return {key: (np.dtype(dtype), ndim) for key, (dtype, ndim) in ARRAY_KEYS.items()}
    layout: dict[str, tuple[np.dtype, int]] = {}
    for key, (dtype, ndim) in ARRAY_KEYS.items():
        if key in OBSERVATION_KEYS:
            for entry in coding.entries:
                layout[f"{key}{_suffix(entry.key)}"] = (entry.dtype, 1 + len(entry.shape))
        else:
            layout[key] = (np.dtype(dtype), ndim)
    return layout


def _joined(parts: Sequence[Any]) -> Any:
    """Arrays (or dicts of arrays, key by key) concatenated along the first axis."""
    if isinstance(parts[0], Mapping):
        return {key: np.concatenate([part[key] for part in parts]) for key in parts[0]}
    return np.concatenate(parts)


def discrete_space_to_json(space: spaces.Discrete | spaces.MultiDiscrete) -> dict[str, Any]:
    """A card's ``action_space`` for discrete actions (:func:`discrete_space_from_card` reads it back)."""
    if isinstance(space, spaces.Discrete):
        return {"type": "Discrete", "n": int(space.n), "start": int(space.start)}
    return {"type": "MultiDiscrete", "nvec": space.nvec.tolist(), "start": space.start.tolist()}


def discrete_space_from_card(card: Mapping[str, Any], where: Path) -> spaces.Discrete | spaces.MultiDiscrete | None:
    """The discrete action space a card declares, None for a Box dataset; a malformed one is refused."""
    data = card.get("action_space")
    if data is None:
        return None
    try:
        if data["type"] == "Discrete":
            return spaces.Discrete(int(data["n"]), start=int(data.get("start", 0)))
        if data["type"] == "MultiDiscrete":
            return spaces.MultiDiscrete(np.asarray(data["nvec"], dtype=np.int64), start=np.asarray(data["start"]))
    except (KeyError, TypeError, ValueError, AssertionError) as error:
        raise ValueError(f"{where}: action_space {data!r} cannot be read ({type(error).__name__}: {error})") from None
    raise ValueError(f"{where}: action_space type {data.get('type')!r}: a card declares {DISCRETE_ACTIONS} only")


# ---------------------------------------------------------------------------------------------- paths
def card_path_for(path: str | os.PathLike[str]) -> Path:
    """The card of a dataset given its stem, its ``.npz`` or its ``.json``."""
    path = Path(path)
    if path.suffix in (".npz", ".json"):
        path = path.with_suffix("")
    return path.with_name(path.name + ".json")


def embedded_names() -> list[str]:
    """The names of the datasets shipped inside the package (``hopper-medium-mini``, ...)."""
    return sorted(path.stem for path in EMBEDDED_DIR.glob("*.json"))


def resolve_card(path_or_name: str | os.PathLike[str]) -> Path:
    """The card path for a file path, a stem, or the name of an embedded dataset."""
    card = card_path_for(path_or_name)
    if not card.exists() and isinstance(path_or_name, str) and (EMBEDDED_DIR / f"{path_or_name}.json").exists():
        card = EMBEDDED_DIR / f"{path_or_name}.json"
    return card


# ---------------------------------------------------------------------------------------------- arrays
def compact_next_observations(
    observations: np.ndarray, next_observations: np.ndarray, terminals: np.ndarray, timeouts: np.ndarray
) -> np.ndarray:
    """The final next observation of each episode, after checking the others equal the following observation."""
    ends = episode_ends(terminals, timeouts)
    inside = np.ones(len(observations), dtype=bool)
    inside[ends - 1] = False
    rows = np.flatnonzero(inside)
    if not np.array_equal(next_observations[rows], observations[rows + 1]):
        bad = int(rows[np.flatnonzero(np.any(next_observations[rows] != observations[rows + 1], axis=-1))[0]])
        raise ValueError(
            f"next_observations: row {bad} differs from observations[{bad + 1}] inside an episode; "
            "episodes must be stored back to back, each ending at terminals | timeouts"
        )
    return np.asarray(next_observations[ends - 1], dtype=np.float32)


def episode_ends(terminals: np.ndarray, timeouts: np.ndarray) -> np.ndarray:
    """Exclusive end index of each episode: at ``terminals | timeouts``, plus a trailing cut-off episode."""
    n = len(terminals)
    ends = np.flatnonzero(np.asarray(terminals, bool) | np.asarray(timeouts, bool)) + 1
    if n and (len(ends) == 0 or ends[-1] != n):
        ends = np.append(ends, n)
    return ends.astype(np.int64)


def expand_next_observations(observations: np.ndarray, final_next: np.ndarray, ends: np.ndarray) -> np.ndarray:
    """Inverse of :func:`compact_next_observations`."""
    next_observations = np.empty_like(observations)
    next_observations[:-1] = observations[1:]
    next_observations[ends - 1] = final_next
    return next_observations


def data_hash(arrays: Mapping[str, np.ndarray], layout: Mapping[str, Any] = ARRAY_KEYS) -> str:
    """SHA-256 over the stored arrays' dtypes, shapes and bytes (independent of zip timestamps), in the order
    of ``layout`` (:func:`stored_layout`)."""
    digest = hashlib.sha256()
    for key in layout:
        array = np.ascontiguousarray(arrays[key])
        digest.update(f"{key}:{array.dtype.str}:{array.shape};".encode())
        digest.update(array.tobytes())
    return digest.hexdigest()


def dataset_stats(rewards: np.ndarray, terminals: np.ndarray, timeouts: np.ndarray) -> dict[str, Any]:
    """Episode count and return statistics of flat arrays, as written in the cards."""
    ends = episode_ends(terminals, timeouts)
    starts = np.concatenate([[0], ends[:-1]])
    returns = np.add.reduceat(np.asarray(rewards, dtype=np.float64), starts) if len(ends) else np.zeros(0)
    lengths = ends - starts
    return {
        "n_transitions": len(rewards),
        "n_episodes": len(ends),
        "n_terminal_episodes": int(np.asarray(terminals, bool).sum()),
        "episode_length_mean": float(lengths.mean()) if len(lengths) else 0.0,
        "return_mean": float(returns.mean()) if len(returns) else 0.0,
        "return_std": float(returns.std()) if len(returns) else 0.0,
        "return_min": float(returns.min()) if len(returns) else 0.0,
        "return_max": float(returns.max()) if len(returns) else 0.0,
    }


def _dict_entries(name: str, value: Any, coding: ObservationCoding, rows: int | None) -> dict[str, np.ndarray]:
    """A Dict observation's arrays, one per key of ``coding`` (frames: one, under the key ""), in their stored
    dtype (a cast that changes a value is refused) and of ``rows`` rows when given."""
    if coding.kind != "dict":
        value = {"": value}
    elif not isinstance(value, Mapping) or sorted(value) != sorted(coding.keys):
        got = sorted(value) if isinstance(value, Mapping) else type(value).__name__
        raise ValueError(f"save_dataset: {name} must be a dict with the keys {sorted(coding.keys)}, got {got}")
    out = {}
    for entry in coding.entries:
        given = np.asarray(value[entry.key])
        label = f"{name}[{entry.key!r}]" if entry.key else name
        array = np.ascontiguousarray(given.astype(entry.dtype))
        if array.shape[1:] != entry.shape or (rows is not None and len(array) != rows):
            expected = (rows if rows is not None else "N", *entry.shape)
            raise ValueError(f"save_dataset: {label} has shape {given.shape}, expected {expected}")
        if not np.array_equal(array, given):
            raise ValueError(f"save_dataset: {label} holds values that {entry.dtype} cannot hold")
        out[entry.key] = array
    return out


def _prepare_dict_observations(
    arrays: Mapping[str, Any], coding: ObservationCoding, out: dict[str, np.ndarray]
) -> None:
    """Adds ``observations.<key>`` and ``final_next_observations.<key>`` to ``out`` (whose flags are set); for
    frames ``observations`` and ``final_next_observations``."""
    observations = _dict_entries("observations", arrays["observations"], coding, None)
    n = len(observations[coding.keys[0]])
    ends = episode_ends(out["terminals"], out["timeouts"])
    if "final_next_observations" in arrays:
        final = _dict_entries("final_next_observations", arrays["final_next_observations"], coding, len(ends))
    elif "next_observations" in arrays:
        following = _dict_entries("next_observations", arrays["next_observations"], coding, n)
        inside = np.ones(n, dtype=bool)
        inside[ends - 1] = False
        rows = np.flatnonzero(inside)
        for key, array in following.items():
            same = (array[rows] == observations[key][rows + 1]).reshape(len(rows), -1).all(axis=1)
            if not same.all():
                bad = int(rows[np.flatnonzero(~same)[0]])
                index = f"[{key!r}]" if key else ""
                raise ValueError(
                    f"next_observations{index}: row {bad} differs from observations{index}[{bad + 1}] inside an "
                    "episode; episodes must be stored back to back, each ending at terminals | timeouts"
                )
        final = {key: array[ends - 1] for key, array in following.items()}
    else:
        raise ValueError("save_dataset: need next_observations or final_next_observations")
    for key in coding.keys:
        out[f"observations{_suffix(key)}"] = observations[key]
        out[f"final_next_observations{_suffix(key)}"] = final[key]


def _prepare_arrays(arrays: Mapping[str, Any], coding: ObservationCoding | None = None) -> dict[str, np.ndarray]:
    missing = [key for key in ("observations", "actions", "rewards", "terminals", "timeouts") if key not in arrays]
    if missing:
        raise ValueError(f"save_dataset: missing arrays {missing}")
    if coding is not None:
        return _prepare_structured(arrays, coding)
    actions = np.asarray(arrays["actions"])
    out = {
        "observations": np.asarray(arrays["observations"], dtype=np.float32),
        # discrete actions stay integers (their card declares the action_space)
        "actions": actions.astype(np.int64 if np.issubdtype(actions.dtype, np.integer) else np.float32),
        "rewards": np.asarray(arrays["rewards"], dtype=np.float32).reshape(-1),
        "terminals": np.asarray(arrays["terminals"], dtype=bool).reshape(-1),
        "timeouts": np.asarray(arrays["timeouts"], dtype=bool).reshape(-1),
    }
    if out["observations"].ndim == 1:
        out["observations"] = out["observations"][:, None]
    if out["actions"].ndim == 1:
        out["actions"] = out["actions"][:, None]
    n = len(out["observations"])
    for key in ("actions", "rewards", "terminals", "timeouts"):
        if len(out[key]) != n:
            raise ValueError(f"save_dataset: {key} has {len(out[key])} rows, observations has {n}")
    if "final_next_observations" in arrays:
        final = np.asarray(arrays["final_next_observations"], dtype=np.float32)
    elif "next_observations" in arrays:
        final = compact_next_observations(
            out["observations"],
            np.asarray(arrays["next_observations"], dtype=np.float32),
            out["terminals"],
            out["timeouts"],
        )
    else:
        raise ValueError("save_dataset: need next_observations or final_next_observations")
    n_episodes = len(episode_ends(out["terminals"], out["timeouts"]))
    if final.shape != (n_episodes, out["observations"].shape[1]):
        raise ValueError(
            f"save_dataset: final_next_observations has shape {final.shape}, "
            f"expected {(n_episodes, out['observations'].shape[1])}"
        )
    out["final_next_observations"] = final
    return out


def _prepare_structured(arrays: Mapping[str, Any], coding: ObservationCoding) -> dict[str, np.ndarray]:
    """The stored arrays of a dataset of frames or Dict observations (:func:`stored_layout`'s keys)."""
    actions = np.asarray(arrays["actions"])
    out = {
        "actions": actions.astype(np.int64 if np.issubdtype(actions.dtype, np.integer) else np.float32),
        "rewards": np.asarray(arrays["rewards"], dtype=np.float32).reshape(-1),
        "terminals": np.asarray(arrays["terminals"], dtype=bool).reshape(-1),
        "timeouts": np.asarray(arrays["timeouts"], dtype=bool).reshape(-1),
    }
    if out["actions"].ndim == 1:
        out["actions"] = out["actions"][:, None]
    _prepare_dict_observations(arrays, coding, out)
    n = len(out[f"observations{_suffix(coding.keys[0])}"])
    for key, array in out.items():
        if not key.startswith("final_next_observations") and len(array) != n:
            raise ValueError(f"save_dataset: {key} has {len(array)} rows, observations has {n}")
    return {key: out[key] for key in stored_layout(coding)}


# ---------------------------------------------------------------------------------------------- writing
def _write_card(card_path: Path, card: Mapping[str, Any]) -> None:
    try:
        atomic_write_json(card_path, card)
    except TypeError as error:  # json_default names the type; say which card holds it
        raise TypeError(f"dataset card {card_path}: {error}") from error


def save_dataset(path: str | os.PathLike[str], arrays: Mapping[str, Any], card: Mapping[str, Any]) -> Path:
    """Write ``<stem>.npz`` and its card ``<stem>.json`` atomically; returns the card path.

    :param path: the dataset stem, or its ``.npz`` / ``.json`` path; the folder is created
    :param arrays: ``observations``, ``actions``, ``rewards``, ``terminals``, ``timeouts`` and either
        ``next_observations`` (``(N, obs_dim)``, compacted here) or ``final_next_observations``
    :param card: provenance; the format fields, sizes and the data hash are added; integer (discrete)
        actions need its ``action_space`` (:func:`discrete_space_to_json`)
    """
    card_path = card_path_for(path)
    if "observation_space" not in card and (
        isinstance(arrays["observations"], Mapping) or np.ndim(arrays["observations"]) > 2
    ):
        kind = "Dict observations" if isinstance(arrays["observations"], Mapping) else "frames"
        raise ValueError(f"save_dataset: {card_path.name}: {kind} need the card's observation_space (space_to_json)")
    coding = observation_coding(card, card_path)
    stored = _prepare_arrays(arrays, coding)
    if (stored["actions"].dtype == np.int64) != (discrete_space_from_card(card, card_path) is not None):
        raise ValueError(
            f"save_dataset: {card_path.name}: {stored['actions'].dtype} actions with the card's action_space "
            f"{card.get('action_space')}; discrete actions are integers and their card declares their action_space"
        )
    card_path.parent.mkdir(parents=True, exist_ok=True)
    data_path = card_path.with_suffix(".npz")
    layout = stored_layout(coding)
    full_card = {
        "format": FORMAT,
        "format_version": 1 if coding is None else 2,
        "name": card.get("name", card_path.stem),
        **dict(card),
        "data_file": data_path.name,
        "n_transitions": len(stored["rewards"]),
        "n_episodes": len(episode_ends(stored["terminals"], stored["timeouts"])),
        **({"observation_dim": int(stored["observations"].shape[1])} if coding is None else {}),
        "action_dim": int(stored["actions"].shape[1]),
        "data_sha256": data_hash(stored, layout),
    }
    card_path.unlink(missing_ok=True)  # a card only ever describes complete data
    atomic_write(data_path, lambda handle: np.savez_compressed(handle, **stored))  # type: ignore[arg-type]
    _write_card(card_path, full_card)
    return card_path


def save_concatenation_card(
    path: str | os.PathLike[str], parts: Sequence[str | os.PathLike[str]], card: Mapping[str, Any]
) -> Path:
    """Write a card declaring its data as the concatenation of existing datasets (no data of its own).

    :param path: the stem or ``.json`` path of the new card
    :param parts: the parts' card paths, stored relative to the new card's folder
    :param card: provenance of the combined dataset
    """
    card_path = card_path_for(path)
    card_path.parent.mkdir(parents=True, exist_ok=True)
    relative = []
    for part in parts:
        part_card = card_path_for(part)
        if not part_card.exists():
            raise ValueError(f"save_concatenation_card: part {part_card} does not exist")
        relative.append(os.path.relpath(part_card.resolve(), card_path.parent.resolve()))
    full_card = {
        "format": FORMAT,
        "format_version": 2 if "observation_space" in card else 1,
        "name": card.get("name", card_path.stem),
        **dict(card),
    }
    full_card["concatenation_of"] = relative
    _write_card(card_path, full_card)
    return card_path


# ---------------------------------------------------------------------------------------------- reading
def read_card(card_path: str | os.PathLike[str]) -> dict[str, Any]:
    """The parsed card, or a ValueError naming the file and what is wrong with it."""
    card_path = Path(card_path)
    if not card_path.exists():
        raise ValueError(f"{card_path}: dataset card not found (a dataset is <stem>.npz plus its card <stem>.json)")
    try:
        card = json.loads(card_path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as error:
        raise ValueError(f"{card_path}: dataset card is not valid JSON ({error})") from error
    if not isinstance(card, dict) or card.get("format") != FORMAT:
        raise ValueError(
            f"{card_path}: not an {FORMAT} card (format={card.get('format') if isinstance(card, dict) else None!r})"
        )
    if card.get("format_version", 0) > FORMAT_VERSION:
        raise ValueError(
            f"{card_path}: format_version {card['format_version']} is newer than this package reads ({FORMAT_VERSION})"
        )
    return card


def load_arrays(path_or_card: str | os.PathLike[str]) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
    """The flat arrays (with full ``next_observations``) and the card of a dataset, concatenations included."""
    card_path = resolve_card(path_or_card)
    if not card_path.exists() and len(Path(path_or_card).parts) == 1:
        raise ValueError(
            f"{card_path}: dataset card not found, and {str(path_or_card)!r} is not an embedded dataset "
            f"(embedded: {', '.join(embedded_names())})"
        )
    card = read_card(card_path)
    if "concatenation_of" in card:
        parts = [load_arrays(card_path.parent / part)[0] for part in card["concatenation_of"]]
        if not parts:
            raise ValueError(f"{card_path}: concatenation_of is empty")
        for part in parts:
            # A part's trailing cut-off episode must not run into the next part's first episode.
            if not (part["terminals"][-1] or part["timeouts"][-1]):
                part["timeouts"] = part["timeouts"].copy()
                part["timeouts"][-1] = True
        arrays = {key: _joined([part[key] for part in parts]) for key in parts[0]}
        return arrays, card
    data_path = card_path.parent / card.get("data_file", card_path.with_suffix(".npz").name)
    if not data_path.exists():
        raise ValueError(f"{data_path}: data file named by the card {card_path.name} not found")
    coding = observation_coding(card, card_path)
    layout = stored_layout(coding)
    try:
        with np.load(data_path, allow_pickle=False) as archive:
            files = list(getattr(archive, "files", []))
            missing = [key for key in layout if key not in files]
            stored = {} if missing else {key: archive[key] for key in layout}
    except (zipfile.BadZipFile, OSError, EOFError, ValueError, TypeError, zlib.error, AttributeError) as error:
        raise ValueError(
            f"{data_path}: corrupt or unreadable dataset file ({type(error).__name__}: {error})"
        ) from error
    if missing:
        raise ValueError(f"{data_path}: missing arrays {missing} (has {sorted(files)})")
    action_space = discrete_space_from_card(card, card_path)
    for key, (dtype, ndim) in layout.items():
        expected = np.int64 if key == "actions" and action_space is not None else dtype  # discrete: integers
        if stored[key].dtype != expected or stored[key].ndim != ndim:
            raise ValueError(
                f"{data_path}: {key} has dtype {stored[key].dtype} and shape {stored[key].shape}, "
                f"expected {np.dtype(expected)} with {ndim} dims"
                + (f" (the card declares the action space {action_space})" if key == "actions" and action_space else "")
            )
    if "data_sha256" in card and data_hash(stored, layout) != card["data_sha256"]:
        raise ValueError(f"{data_path}: contents do not match the card {card_path.name} (data_sha256 differs)")
    loaded: dict[str, Any] = {key: stored[key] for key in ("actions", "rewards", "terminals", "timeouts")}
    loaded.update(_expanded_observations(stored, coding, data_path))  # a Dict's observations: one array per key
    return loaded, card


def _expanded_observations(
    stored: Mapping[str, np.ndarray], coding: ObservationCoding | None, data_path: Path
) -> dict[str, Any]:
    """``observations`` and the rebuilt ``next_observations`` of a data file's arrays (a Dict's key by key),
    after checking their row counts."""
    ends = episode_ends(stored["terminals"], stored["timeouts"])
    n = len(stored["rewards"])
    suffixes = [""] if coding is None else [_suffix(key) for key in coding.keys]
    for suffix in suffixes:
        observations, final = stored[f"observations{suffix}"], stored[f"final_next_observations{suffix}"]
        if len(final) != len(ends):
            raise ValueError(f"{data_path}: {len(final)} final next observations{suffix} for {len(ends)} episodes")
        if len(observations) != n:
            raise ValueError(f"{data_path}: observations{suffix} has {len(observations)} rows, rewards has {n}")
    expanded = {
        suffix: expand_next_observations(
            stored[f"observations{suffix}"], stored[f"final_next_observations{suffix}"], ends
        )
        for suffix in suffixes
    }
    if coding is None or coding.kind != "dict":
        return {"observations": stored["observations"], "next_observations": expanded[""]}
    return {
        "observations": {key: stored[f"observations.{key}"] for key in coding.keys},
        "next_observations": {key: expanded[f".{key}"] for key in coding.keys},
    }


def load_package_dataset(path_or_card: str | os.PathLike[str]) -> TrajectoryDataset:
    """Load a dataset in the package's format as a :class:`TrajectoryDataset`.

    :param path_or_card: the card (``.json``), the data file (``.npz``), the stem, or the name of an
        embedded dataset such as ``"hopper-medium-mini"``
    """
    arrays, card = load_arrays(path_or_card)
    observation_space = None
    if "observation_space" in card:
        from sb3_modt.common.save_util import space_from_json

        observation_space = space_from_json(card["observation_space"])
    action_space: spaces.Space | None = discrete_space_from_card(card, resolve_card(path_or_card))
    if action_space is None and "action_low" in card and "action_high" in card:
        action_space = spaces.Box(
            low=np.asarray(card["action_low"], dtype=np.float32),
            high=np.asarray(card["action_high"], dtype=np.float32),
            dtype=np.float32,
        )
    return TrajectoryDataset.from_arrays(
        arrays["observations"],
        arrays["actions"],
        arrays["rewards"],
        arrays["terminals"],
        timeouts=arrays["timeouts"],
        next_observations=arrays["next_observations"],
        action_space=action_space,
        observation_space=observation_space,
        env_id=card.get("env_id"),
        name=card.get("name", resolve_card(path_or_card).stem),
        ref_min_score=card.get("ref_min_score"),
        ref_max_score=card.get("ref_max_score"),
        metadata=card,
    )

"""Which datasets this machine has, under which names, and the ``sb3-modt datasets`` command.

Four places are searched, in this order when a bare name is resolved:

============  =====================================================  ==============================
source        folder                                                 name given to load_dataset
============  =====================================================  ==============================
embedded      ``sb3_modt/data/embedded/`` (shipped with the package)  ``hopper-medium-mini``
cache         ``$SB3_MODT_DATA`` or ``~/.cache/sb3-modt/datasets``    ``<path inside the folder>``
d4rl          ``$D4RL_DATASET_DIR``, then ``~/.d4rl/datasets``        ``d4rl:hopper-medium-v2``
minari        ``$MINARI_DATASETS_PATH`` or ``~/.minari/datasets``     ``minari:mujoco/hopper/medium-v0``
============  =====================================================  ==============================

Listing reads directory entries, the small JSON cards and HDF5 headers only; nothing is written.
"""

from __future__ import annotations

import functools
import json
import os
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path

from sb3_modt.data.sources import (
    FILE_SUFFIXES,
    HDF5_SUFFIXES,
    DatasetNotFoundError,
    d4rl_dirs,
    d4rl_name_from_file,
    find_d4rl_file,
    find_minari_dataset,
    minari_root,
)

SOURCES = ("embedded", "cache", "d4rl", "minari")
EMBEDDED_DIR = Path(__file__).resolve().parent / "embedded"
CACHE_ENV = "SB3_MODT_DATA"
CARD_FORMAT = "sb3-modt-dataset"


@dataclass(frozen=True)
class DatasetInfo:
    """One dataset available on this machine.

    :param name: what :func:`sb3_modt.data.load_dataset` accepts for it
    :param source: ``embedded``, ``cache``, ``d4rl`` or ``minari``
    :param path: its file or folder
    :param size_bytes: bytes on disk (data and card)
    :param transitions: number of transitions when a card or metadata states it, else None
    """

    name: str
    source: str
    path: Path
    size_bytes: int
    transitions: int | None = None

    @property
    def size(self) -> str:
        """The size for humans: ``1.2 MB``."""
        value = float(self.size_bytes)
        for unit in ("B", "kB", "MB", "GB"):
            if value < 1000 or unit == "GB":
                return f"{value:.0f} {unit}" if unit == "B" else f"{value:.1f} {unit}"
            value /= 1000
        return f"{value:.1f} GB"


def cache_dir() -> Path:
    """The folder collected datasets go to: ``$SB3_MODT_DATA`` or ``~/.cache/sb3-modt/datasets``."""
    return Path(os.environ.get(CACHE_ENV) or "~/.cache/sb3-modt/datasets").expanduser()


def list_datasets(sources: Sequence[str] = SOURCES) -> list[DatasetInfo]:
    """The datasets available here: shipped, collected into the cache folder, in the D4RL and Minari folders.

    :param sources: which of ``embedded``, ``cache``, ``d4rl``, ``minari`` to search
    """
    unknown = sorted(set(sources) - set(SOURCES))
    if unknown:
        raise ValueError(f"list_datasets: unknown source(s) {unknown}; known: {list(SOURCES)}")
    found: list[DatasetInfo] = []
    if "embedded" in sources:
        found += _package_datasets(EMBEDDED_DIR, "embedded", recursive=False)
    if "cache" in sources:
        found += _package_datasets(cache_dir(), "cache", recursive=True)
    if "d4rl" in sources:
        found += _d4rl_datasets()
    if "minari" in sources:
        found += _minari_datasets()
    return found


def resolve(name: str, sources: Sequence[str] = SOURCES) -> str:
    """What :func:`sb3_modt.data.load_dataset` should load for a bare name: a path or a prefixed id.

    Embedded and cached datasets match their listed name; ``hopper-medium-v2`` also matches a D4RL
    file and ``mujoco/hopper/medium-v0`` a local Minari dataset.
    """
    for source in sources:
        if source in ("embedded", "cache"):
            folder = EMBEDDED_DIR if source == "embedded" else cache_dir()
            for info in _package_datasets(folder, source, recursive=source == "cache"):
                if info.name == name:
                    return str(info.path)
        elif source == "d4rl" and find_d4rl_file(name) is not None:
            return f"d4rl:{name}"
        elif source == "minari" and find_minari_dataset(name) is not None:
            return f"minari:{name}"
    available = sorted(info.name for info in list_datasets(sources))
    raise DatasetNotFoundError(
        f"{name!r}: no such file and no dataset of that name (searched {searched_folders(sources)}). "
        f"Available here: {available or 'none'}. `sb3-modt datasets` lists them; prefix D4RL and Minari "
        "names with d4rl: or minari: to see where they are looked for."
    )


def searched_folders(sources: Iterable[str]) -> str:
    where = {
        "embedded": [EMBEDDED_DIR],
        "cache": [cache_dir()],
        "d4rl": d4rl_dirs(),
        "minari": [minari_root()],
    }
    return "; ".join(f"{source}: {', '.join(str(p) for p in where[source])}" for source in sources)


# ---------------------------------------------------------------------------------------------- per source
def _package_datasets(folder: Path, source: str, recursive: bool) -> list[DatasetInfo]:
    """Package-format datasets (a card ``<stem>.json``) and loose data files in ``folder``."""
    if not folder.is_dir():
        return []
    files = sorted(folder.rglob("*") if recursive else folder.iterdir())
    cards = {path.with_suffix("") for path in files if path.suffix == ".json" and _card(path) is not None}
    found = []
    for path in files:
        if not path.is_file() or path.name.startswith(".") or path.suffix not in FILE_SUFFIXES:
            continue
        stem = path.with_suffix("")
        if path.suffix == ".json":
            card = _card(path)
            if card is None:
                continue
            size, transitions = _card_size(path, card), card.get("n_transitions")
        elif stem in cards:
            continue  # the data file of a card listed above
        else:
            size, transitions = path.stat().st_size, None
        name = stem.relative_to(folder).as_posix()
        found.append(DatasetInfo(name, source, path, size, int(transitions) if transitions is not None else None))
    return found


def _card_size(path: Path, card: dict) -> int:
    """Bytes of a card and its data; a concatenation card counts its parts' data."""
    size = path.stat().st_size
    for part in card.get("concatenation_of", []):
        part_path = path.parent / str(part)
        part_card = _card(part_path) if part_path.is_file() else None
        size += _card_size(part_path, part_card) if part_card is not None else 0
    data = path.parent / str(card.get("data_file", path.with_suffix(".npz").name))
    if "concatenation_of" not in card and data.is_file():
        size += data.stat().st_size
    return size


def _card(path: Path) -> dict | None:
    """The card ``path`` holds, or None; parsed once per version of the file (callers must not change it:
    a suite resolves its datasets once per run key, which read every card of the folder each time)."""
    try:
        stat = path.stat()
    except OSError:
        return None
    return _parsed_card(str(path), stat.st_ino, stat.st_size, stat.st_mtime_ns)


@functools.lru_cache(maxsize=1024)
def _parsed_card(path: str, inode: int, size: int, mtime_ns: int) -> dict | None:
    try:
        card = json.loads(Path(path).read_text())
    except (OSError, ValueError):
        return None
    return card if isinstance(card, dict) and card.get("format") == CARD_FORMAT else None


def _d4rl_datasets() -> list[DatasetInfo]:
    found, seen = [], set()
    for folder in d4rl_dirs():
        if not folder.is_dir():
            continue
        for path in sorted(folder.iterdir()):
            if path.suffix not in HDF5_SUFFIXES or not path.is_file():
                continue
            name = d4rl_name_from_file(path)
            # The first folder wins, as in resolution.
            if name not in seen and find_d4rl_file(name) == path:
                seen.add(name)
                found.append(DatasetInfo(f"d4rl:{name}", "d4rl", path, path.stat().st_size, _hdf5_rows(path)))
    return found


def _hdf5_rows(path: Path) -> int | None:
    """Rows of a D4RL file's ``rewards``, from its header (read-only); None when it cannot be read."""
    try:
        import h5py

        with h5py.File(path, "r") as handle:
            return int(handle["rewards"].shape[0])
    except (ImportError, OSError, KeyError, RuntimeError, IndexError, TypeError):
        return None


def _minari_datasets() -> list[DatasetInfo]:
    root = minari_root()
    found: list[DatasetInfo] = []
    if not root.is_dir():
        return found
    for folder, children, _ in os.walk(root):
        data = Path(folder) / "data"
        if (data / "metadata.json").is_file():
            children.clear()
            size = sum(path.stat().st_size for path in data.rglob("*") if path.is_file())
            try:
                transitions = json.loads((data / "metadata.json").read_text()).get("total_steps")
            except (OSError, ValueError, AttributeError):
                transitions = None
            dataset_id = Path(folder).relative_to(root).as_posix()
            found.append(DatasetInfo(f"minari:{dataset_id}", "minari", Path(folder), size, transitions))
        else:
            children[:] = sorted(child for child in children if not child.startswith("."))
    return found

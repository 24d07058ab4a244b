"""Writing files so that a reader never sees half of one: the one place the package does it.

Every file the package writes (models, datasets and their cards, result tables, figures, configs) goes
through :func:`atomic_write`: the bytes go to a temporary file beside the target, are flushed to disk,
and the temporary file is renamed onto the target (``os.replace`` is atomic on POSIX and Windows). A
write that fails or is interrupted leaves the old file, if any, and no temporary file behind.
"""

from __future__ import annotations

import json
import os
import tempfile
from collections.abc import Callable
from pathlib import Path
from typing import IO, Any

PathLike = str | os.PathLike[str]


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def atomic_write(target: PathLike, write: Callable[[IO[bytes]], Any]) -> Path:
    """Write ``target`` through ``write(handle)`` (a binary file object) atomically; returns the path.

    The parent folder is created if needed; the file gets the permissions of an ordinary new file
    (``0666`` less the umask), not ``mkstemp``'s ``0600``.
    """
    path = Path(target)
    path.parent.mkdir(parents=True, exist_ok=True)
    descriptor, temporary = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(descriptor, "wb") as handle:
            write(handle)
            handle.flush()
            os.fsync(handle.fileno())
        os.chmod(temporary, 0o666 & ~_umask())
        os.replace(temporary, path)
    except BaseException:
        Path(temporary).unlink(missing_ok=True)
        raise
    return path


def atomic_write_text(target: PathLike, text: str) -> Path:
    """Write ``text`` (UTF-8) to ``target`` atomically."""
    data = text.encode()
    return atomic_write(target, lambda handle: handle.write(data))


def json_default(value: Any) -> Any:
    """JSON for what the package stores besides plain types: numpy scalars and arrays, paths.

    :raises TypeError: for anything else, naming its type
    """
    if hasattr(value, "item") and getattr(value, "ndim", None) == 0:
        return value.item()
    if hasattr(value, "tolist"):
        return value.tolist()
    if isinstance(value, os.PathLike):
        return os.fspath(value)
    raise TypeError(f"{type(value).__name__} is not JSON serializable")


def atomic_write_json(target: PathLike, payload: Any, indent: int | None = 2) -> Path:
    """Write ``payload`` as JSON (numpy values and paths allowed) to ``target`` atomically."""
    text = json.dumps(payload, indent=indent, default=json_default)
    return atomic_write_text(target, text + "\n")

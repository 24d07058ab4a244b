"""The model file: a zip of JSON and tensors in SB3's layout, never a pickle.

Beside :mod:`sb3_modt.common.offline_algorithm` as SB3 keeps ``save_util.py`` beside ``base_class.py``: the
schedules and spaces written as plain JSON, the archive written atomically, and a file read back with
every check a file from elsewhere needs before any of it is trusted (its size, pickled parts, format,
version, algorithm, and tensor entries loaded with ``weights_only=True``).
"""

from __future__ import annotations

import io
import json
import pathlib
import pickle
import zipfile
import zlib
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import IO, Any

import numpy as np
import torch as th
from gymnasium import spaces

from sb3_modt.files import atomic_write

FORMAT_VERSION = 1
# The JSON part of a model file is settings and spaces: kilobytes. A larger one is refused unread.
MAX_DATA_BYTES = 64 * 2**20
TENSOR_ENTRIES = ("policy.pth", "policy.optimizer.pth", "pytorch_variables.pth")


# ---------------------------------------------------------------------- schedules and spaces as JSON
def make_lr_schedule(learning_rate: float | str | Callable[[float], float]) -> Callable[[float], float]:
    """A float is constant; ``"lin_<x>"`` decays linearly from ``x`` to 0 over ``learn()`` (rl-zoo's notation)."""
    if isinstance(learning_rate, str):
        if not learning_rate.startswith("lin_"):
            raise ValueError(f"learning_rate: {learning_rate!r} is neither a number nor 'lin_<value>'")
        initial = float(learning_rate[4:])
        return lambda progress_remaining: progress_remaining * initial
    if callable(learning_rate):
        raise ValueError("learning_rate: pass a float or 'lin_<value>' (a callable cannot be saved as plain data)")
    value = float(learning_rate)
    return lambda _: value


def _finite_or_str(values: np.ndarray) -> list[Any]:
    return [v if np.isfinite(v) else str(v) for v in values.astype(np.float64).reshape(-1).tolist()]


def space_to_json(space: spaces.Space) -> dict[str, Any]:
    """A Box, Discrete, MultiDiscrete or MultiBinary space, or a Dict of them, as plain data (:func:`space_from_json`
    reads it back). A Box of more than one dimension whose bounds are one value each (a frame's 0..255) writes
    that value once instead of one per pixel."""
    if isinstance(space, spaces.Discrete):
        return {"type": "Discrete", "n": int(space.n), "start": int(space.start), "dtype": str(space.dtype)}
    if isinstance(space, spaces.MultiDiscrete):
        return {
            "type": "MultiDiscrete",
            "nvec": space.nvec.tolist(),
            "start": space.start.tolist(),
            "dtype": str(space.dtype),
        }
    if isinstance(space, spaces.MultiBinary):
        return {"type": "MultiBinary", "shape": [int(n) for n in np.atleast_1d(space.n)]}
    if isinstance(space, spaces.Dict):
        if not all(isinstance(key, str) for key in space.spaces):
            raise ValueError(f"only Dict spaces with string keys are supported, got {space}")
        return {"type": "Dict", "spaces": {key: space_to_json(value) for key, value in space.spaces.items()}}
    if not isinstance(space, spaces.Box):
        raise ValueError(f"only Box, Discrete, MultiDiscrete, MultiBinary and Dict spaces are supported, got {space}")
    data = {
        "type": "Box",
        "shape": list(space.shape),
        "dtype": str(space.dtype),
        "low": _finite_or_str(space.low),
        "high": _finite_or_str(space.high),
    }
    if len(space.shape) > 1:
        for key in ("low", "high"):
            if len(set(map(str, data[key]))) == 1:
                data[key] = data[key][0]
    return data


def space_from_json(data: dict[str, Any]) -> spaces.Space:
    kind = data.get("type")
    if kind == "Discrete":
        return spaces.Discrete(int(data["n"]), start=int(data["start"]), dtype=str(data["dtype"]))
    if kind == "MultiDiscrete":
        return spaces.MultiDiscrete(
            np.asarray(data["nvec"], dtype=np.int64), dtype=str(data["dtype"]), start=np.asarray(data["start"])
        )
    if kind == "MultiBinary":
        sizes = [int(n) for n in data["shape"]]
        return spaces.MultiBinary(sizes[0] if len(sizes) == 1 else sizes)
    if kind == "Dict":
        return spaces.Dict({str(key): space_from_json(value) for key, value in data["spaces"].items()})
    if kind != "Box":
        raise ValueError(f"unsupported space type {kind!r}")
    shape = tuple(int(s) for s in data["shape"])
    dtype = np.dtype(data["dtype"])
    bounds = []
    for key in ("low", "high"):
        values = data[key] if isinstance(data[key], list) else [data[key]] * int(np.prod(shape))
        bounds.append(np.array([float(v) for v in values], dtype=np.float64).reshape(shape).astype(dtype))
    return spaces.Box(low=bounds[0], high=bounds[1], shape=shape, dtype=dtype)


def contains_pickle(value: Any) -> bool:
    """Whether JSON ``value`` holds SB3's cloudpickled objects (``":serialized:"`` entries)."""
    if isinstance(value, dict):
        return ":serialized:" in value or any(contains_pickle(v) for v in value.values())
    if isinstance(value, list):
        return any(contains_pickle(v) for v in value)
    return False


def package_version() -> str:
    return (pathlib.Path(__file__).parents[1] / "version.txt").read_text().strip()


# ---------------------------------------------------------------------- writing
def tensor_bytes(obj: Any) -> bytes:
    """``obj`` (tensors in dicts and lists) as ``torch.save`` writes it."""
    buffer = io.BytesIO()
    th.save(obj, buffer)
    return buffer.getvalue()


def write_model(path: str | pathlib.Path | io.BufferedIOBase, entries: dict[str, bytes]) -> None:
    """Write ``entries`` as a deflated zip; to a file atomically (``.zip`` is added when missing)."""

    def write(stream: IO[bytes] | io.BufferedIOBase) -> None:
        with zipfile.ZipFile(stream, mode="w", compression=zipfile.ZIP_DEFLATED) as archive:  # type: ignore[arg-type]
            for name, payload in entries.items():
                archive.writestr(name, payload)

    if isinstance(path, io.BufferedIOBase):
        write(path)
        return
    target = pathlib.Path(path)
    if target.suffix != ".zip":
        target = target.with_name(target.name + ".zip")
    atomic_write(target, write)


# ---------------------------------------------------------------------- reading
@dataclass
class ModelFile:
    """What :func:`read_model` found: the JSON ``data`` and the loaded tensor entries.

    ``from_sb3`` marks a file of plain SB3 tools (cloudpickled ``data``), whose reading is left to SB3's
    own loader; ``tensors`` is then empty.
    """

    path: str | pathlib.Path | io.BufferedIOBase
    name: str
    data: dict[str, Any]
    tensors: dict[str, Any] = field(default_factory=dict)
    from_sb3: bool = False
    system_info: str = ""


def _resolve(path: str | pathlib.Path | io.BufferedIOBase) -> tuple[str | pathlib.Path | io.BufferedIOBase, str]:
    """The path to open (``<path>.zip`` when only that exists) and the name errors give it."""
    if isinstance(path, io.BufferedIOBase):
        return path, "<stream>"
    if not pathlib.Path(path).exists() and pathlib.Path(f"{path}.zip").exists():
        path = f"{path}.zip"
    return path, str(path)


def _read_archive(
    path: str | pathlib.Path | io.BufferedIOBase, name: str
) -> tuple[dict[str, zipfile.ZipInfo], Any, dict[str, bytes]]:
    """The archive's entries, its ``data`` parsed as JSON, and the raw tensor entries."""
    try:
        with zipfile.ZipFile(path) as archive:  # type: ignore[arg-type]
            files = {info.filename: info for info in archive.infolist()}
            if "data" not in files:
                raise ValueError(f"{name}: not a model file (no 'data' entry), found {sorted(files)}")
            if files["data"].file_size > MAX_DATA_BYTES:
                raise ValueError(
                    f"{name}: 'data' declares {files['data'].file_size} bytes, more than a model file's settings "
                    f"can need ({MAX_DATA_BYTES}); refused unread"
                )
            data = json.loads(archive.read("data"))
            payloads = {key: archive.read(key) for key in TENSOR_ENTRIES if key in files}
            info = files.get("system_info.txt")
            if info is not None and info.file_size <= MAX_DATA_BYTES:
                payloads["system_info.txt"] = archive.read(info)
    except (zipfile.BadZipFile, EOFError, OSError, json.JSONDecodeError, UnicodeDecodeError, zlib.error) as error:
        raise ValueError(f"{name}: truncated or corrupt model file ({type(error).__name__}: {error})") from error
    except NotImplementedError as error:  # zipfile, on a damaged compression-method field
        raise ValueError(f"{name}: corrupt model file ({error})") from error
    return files, data, payloads


def _load_tensors(payloads: dict[str, bytes], name: str) -> dict[str, Any]:
    try:
        return {
            key: th.load(io.BytesIO(payload), map_location="cpu", weights_only=True)
            for key, payload in payloads.items()
            if key in TENSOR_ENTRIES
        }
    except pickle.UnpicklingError as error:
        raise ValueError(
            f"{name}: a .pth entry is not a plain tensor file: it is corrupt, or it holds objects other than "
            f"tensors, and unpickling them can run arbitrary code; refused ({str(error).splitlines()[-1][:200]})"
        ) from error
    except (RuntimeError, EOFError, ValueError, TypeError) as error:
        raise ValueError(f"{name}: a .pth entry is truncated or corrupt ({error})") from error


def read_model(path: str | pathlib.Path | io.BufferedIOBase, algorithm: str, allow_pickle: bool = False) -> ModelFile:
    """Read and check a model file of ``algorithm``; never unpickles unless ``allow_pickle=True``.

    :raises ValueError: naming the file and what is wrong with it
    """
    path, name = _resolve(path)
    files, data, payloads = _read_archive(path, name)
    if not isinstance(data, dict):
        raise ValueError(f"{name}: 'data' is not a JSON object")
    # Checked before anything else in the file is trusted, whatever format it claims.
    if contains_pickle(data) and not allow_pickle:
        raise ValueError(
            f"{name}: the file holds pickled Python objects, and loading them can run arbitrary code; "
            "sb3-modt refuses such files. Pass allow_pickle=True only for a file you trust."
        )
    if data.get("format") != "sb3-modt":
        if contains_pickle(data):
            return ModelFile(path, name, data, from_sb3=True)
        raise ValueError(f"{name}: not an sb3-modt model file")
    if data.get("format_version") != FORMAT_VERSION:
        raise ValueError(
            f"{name}: model format version {data.get('format_version')} is not supported "
            f"(this sb3-modt reads version {FORMAT_VERSION})"
        )
    if data.get("algorithm") != algorithm:
        raise ValueError(f"{name}: the file holds a {data.get('algorithm')} model, not a {algorithm}")
    if "policy.pth" not in payloads:
        raise ValueError(f"{name}: not a complete model file (no 'policy.pth' entry), found {sorted(files)}")
    tensors = _load_tensors(payloads, name)
    if not isinstance(tensors["policy.pth"], dict):
        raise ValueError(f"{name}: policy.pth holds a {type(tensors['policy.pth']).__name__}, not a state dict")
    system_info = payloads.get("system_info.txt", b"").decode("utf-8", errors="replace")
    return ModelFile(path, name, data, tensors, system_info=system_info)

"""The package's one atomic writer: complete file or the old one, never a temporary left behind."""

import json
import os
from pathlib import Path

import numpy as np
import pytest

from sb3_modt.files import atomic_write, atomic_write_json, atomic_write_text, json_default


def test_write_creates_parents_and_ordinary_permissions(tmp_path: Path) -> None:
    target = atomic_write_text(tmp_path / "a" / "b.txt", "hello")
    assert target.read_text() == "hello"
    mask = os.umask(0)
    os.umask(mask)
    assert target.stat().st_mode & 0o777 == 0o666 & ~mask


def test_failed_write_keeps_the_old_file_and_leaves_no_temporary(tmp_path: Path) -> None:
    target = tmp_path / "x.bin"
    atomic_write(target, lambda handle: handle.write(b"old"))

    def half_then_fail(handle) -> None:
        handle.write(b"new but cut")
        raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        atomic_write(target, half_then_fail)
    assert target.read_bytes() == b"old"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["x.bin"]


def test_json_handles_numpy_and_paths_and_names_other_types(tmp_path: Path) -> None:
    payload = {"a": np.float32(1.5), "b": np.arange(3), "c": Path("/x"), "d": np.array(2)}
    path = atomic_write_json(tmp_path / "p.json", payload)
    assert json.loads(path.read_text()) == {"a": 1.5, "b": [0, 1, 2], "c": "/x", "d": 2}
    with pytest.raises(TypeError, match="set is not JSON serializable"):
        json_default({1})

"""The results file of a suite, and what each row records about where it was measured.

:class:`ResultsFile` is a JSON-lines file the harness appends one row to as each run finishes (one
``write`` of a whole line, flushed to disk); on resume the rows already there are skipped, and a line cut
short by a killed harness is ignored and rewritten.
"""

from __future__ import annotations

import contextlib
import json
import logging
import os
import platform
import socket
from collections.abc import Iterable
from pathlib import Path
from typing import Any

from sb3_modt.benchmark.suite import Run
from sb3_modt.files import json_default

logger = logging.getLogger(__name__)

RESULTS_FILE = "results.jsonl"


class ResultsFile:
    """An append-only JSON-lines file of result rows.

    :param path: the file (created with its folder on the first append)
    """

    def __init__(self, path: str | os.PathLike[str]) -> None:
        self.path = Path(path)

    def rows(self) -> list[dict[str, Any]]:
        """Every complete row; a line that does not parse (a write cut short) is skipped with a warning."""
        if not self.path.is_file():
            return []
        rows = []
        for number, line in enumerate(self.path.read_text().splitlines(), start=1):
            if not line.strip():
                continue
            try:
                row = json.loads(line)
            except json.JSONDecodeError:
                logger.warning(
                    "%s:%d: skipping an incomplete row (the harness was killed while writing it)", self.path, number
                )
                continue
            if isinstance(row, dict):
                rows.append(row)
        return rows

    def finished_keys(self) -> set[str]:
        """Keys of the runs that finished successfully (failed runs are retried on resume)."""
        return {row["key"] for row in self.rows() if row.get("status") == "ok" and "key" in row}

    def append(self, row: dict[str, Any]) -> None:
        """Add one row with a single write of the whole line, flushed to disk before returning."""
        self.path.parent.mkdir(parents=True, exist_ok=True)
        line = json.dumps(row, default=_json_default, allow_nan=True) + "\n"
        descriptor = os.open(self.path, os.O_WRONLY | os.O_APPEND | os.O_CREAT, 0o644)
        try:
            # A previous writer killed mid-line left no newline: start on a fresh line.
            size = os.fstat(descriptor).st_size
            if size:
                with open(self.path, "rb") as handle:
                    handle.seek(size - 1)
                    if handle.read(1) != b"\n":
                        line = "\n" + line
            os.write(descriptor, line.encode())
            os.fsync(descriptor)
        finally:
            os.close(descriptor)


def _json_default(value: Any) -> Any:
    """Numpy values and paths as :func:`sb3_modt.files.json_default`; anything else as its text (a row
    is never lost to an odd value)."""
    try:
        return json_default(value)
    except TypeError:
        return str(value)


def machine_info(device: str = "cpu", threads: int | None = None) -> dict[str, Any]:
    """Where a row was measured: host, CPU, core count, torch version and threads, device."""
    import torch as th

    cpu = platform.processor() or platform.machine()
    with contextlib.suppress(OSError):
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    info = {
        "host": socket.gethostname(),
        "cpu": cpu,
        "cores": os.cpu_count(),
        "torch": th.__version__,
        "torch_threads": threads or th.get_num_threads(),
        "device": device,
        "python": platform.python_version(),
    }
    if device.startswith("cuda") and th.cuda.is_available():
        info["gpu"] = th.cuda.get_device_name(0)
    return info


def reuse_rows(runs: Iterable[Run], results: ResultsFile, sources: Iterable[str | os.PathLike[str]]) -> int:
    """Copy into ``results`` the finished rows of other suites' results files (folders or files) whose key is
    that of one of ``runs`` still pending: the same configuration measured once, never trained again. A copied
    row keeps every measured field, takes the run's labels (suite, column, setting) and records where it came
    from (``reused_from``: the source suite and file). Returns how many rows were copied."""
    wanted = {run.key: run for run in pending_runs(runs, results)}
    copied = 0
    for source in sources:
        path = Path(source) / RESULTS_FILE if Path(source).is_dir() else Path(source)
        if not path.is_file():
            raise FileNotFoundError(f"--reuse-from {source}: no results file at {path}")
        for row in ResultsFile(path).rows():
            run = wanted.pop(row.get("key", ""), None) if row.get("status") == "ok" else None
            if run is not None:
                results.append({**row, **run.labels(), "reused_from": {"suite": row.get("suite"), "file": str(path)}})
                copied += 1
    return copied


def pending_runs(runs: Iterable[Run], results: ResultsFile) -> list[Run]:
    """The runs with no successful row in ``results`` yet."""
    finished = results.finished_keys()
    return [run for run in runs if run.key not in finished]

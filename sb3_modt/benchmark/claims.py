"""A run in progress: its checkpoint (so that a stopped suite resumes it) and its claim (so that several
harnesses on one output folder never train the same run)."""

from __future__ import annotations

import contextlib
import json
import logging
import os
import socket
from collections.abc import Iterator, Mapping
from datetime import datetime, timezone
from pathlib import Path
from typing import Any

from sb3_modt.benchmark.suite import ONLINE, Run

logger = logging.getLogger(__name__)

MODELS_DIR = "runs"  # ignored by git (benchmarks/results/**/runs/)


def model_path(out_dir: str | os.PathLike[str], run: Run) -> Path:
    """Where a run's trained model is kept (when ``run.save_model``)."""
    safe = run.run_id.replace("/", "__").replace(":", "-").replace("%", "pct")
    return Path(out_dir) / MODELS_DIR / f"{safe}__{run.key}.zip"


def state_stem(run: Run) -> str:
    """The name of a run's checkpoint and claim files: what its key determines (dataset, class, seed) and the
    key, never its labels, so that two parts sharing a run (an ablation setting equal to the main table's
    configuration) share its claim and checkpoint instead of training it twice."""
    return f"{run.dataset.name}__{run.class_name}__seed{run.seed}__{run.key}".replace("/", "-").replace(":", "-")


def _counter(state: Mapping[str, Any]) -> str:
    """The state's name for the model's ``num_timesteps``: env steps in the online phase, else updates."""
    return "steps" if state.get("phase") == ONLINE else "updates"


class RunCheckpoint:
    """Where a run in progress keeps its state, so that a stopped suite resumes the run where it was saved
    last instead of from scratch: the model with its optimizer, random streams and sampler
    (``save(include_optimizer=True)``, which continues exactly), in the online phase its trajectory buffer
    (``save_replay_buffer``; the model file holds where the round in progress started), and a JSON of the
    scores and times so far (with ``phase: online`` in the online phase), in ``<out_dir>/runs/checkpoints/``;
    all written atomically, the JSON last.

    :param out_dir: the suite's output folder
    :param run: the run
    """

    def __init__(self, out_dir: str | os.PathLike[str], run: Run) -> None:
        stem = Path(out_dir) / MODELS_DIR / "checkpoints" / state_stem(run)
        self.model_file, self.state_file = stem.with_suffix(".zip"), stem.with_suffix(".json")
        self.buffer_file = stem.with_suffix(".buffer.npz")

    def save(self, model: Any, state: dict[str, Any]) -> None:
        from sb3_modt.files import atomic_write_json

        self.state_file.unlink(missing_ok=True)  # a model newer than its JSON is never read with it
        model.save(self.model_file, include_optimizer=True)
        if getattr(model, "replay_buffer", None) is not None:
            model.save_replay_buffer(self.buffer_file)
        atomic_write_json(self.state_file, {**state, _counter(state): model.num_timesteps}, indent=None)

    def load(self, cls: Any, dataset: Any, device: str) -> tuple[Any, dict[str, Any]] | None:
        """The model (with its buffer in the online phase) and state saved last, or None (nothing saved, or
        unreadable: the run starts over)."""
        if not (self.state_file.is_file() and self.model_file.is_file()):
            return None
        try:
            state = json.loads(self.state_file.read_text())
            model = cls.load(self.model_file, dataset=dataset, device=device)
            if state.get("phase") == ONLINE:
                model.load_replay_buffer(self.buffer_file)
        except (OSError, ValueError) as error:
            logger.warning("%s: not resumable (%s); the run starts over", self.model_file, error)
            return None
        if model.num_timesteps != state.get(_counter(state)):
            logger.warning("%s: saved at another step than its state file; the run starts over", self.model_file)
            return None
        return model, state

    def remove(self) -> None:
        for path in (self.state_file, self.model_file, self.buffer_file):
            path.unlink(missing_ok=True)


class RunClaim:
    """The mark of the process training a run, so that two harnesses on one output folder (two terminals,
    or machines sharing the folder) never train the same run: the second one skips it and goes on with
    the next. ``<out_dir>/runs/claims/<run>.json`` holds the host, process id and process start time of
    the holder; it is read and written under a lock on ``claims/.lock``. A claim whose process is gone
    (same host, no such process, or another one under a reused id) is taken over, and the run resumes
    from its checkpoint; a claim from another host stands until that host releases it (delete the file
    if that machine is gone for good).

    :param out_dir: the suite's output folder
    :param run: the run
    """

    def __init__(self, out_dir: str | os.PathLike[str], run: Run) -> None:
        folder = Path(out_dir) / MODELS_DIR / "claims"
        self.path, self.lock_path = folder / f"{state_stem(run)}.json", folder / ".lock"
        pid = os.getpid()
        self.owner = {"host": socket.gethostname(), "pid": pid, "process_started": _process_started(pid)}

    @contextlib.contextmanager
    def _locked(self) -> Iterator[None]:
        self.path.parent.mkdir(parents=True, exist_ok=True)
        with open(self.lock_path, "a") as handle:
            try:
                import fcntl
            except ImportError:  # no POSIX locks (Windows): claims still hold, their race window is open
                yield
                return
            fcntl.flock(handle, fcntl.LOCK_EX)
            try:
                yield
            finally:
                fcntl.flock(handle, fcntl.LOCK_UN)

    def _holder(self) -> dict[str, Any] | None:
        try:
            holder = json.loads(self.path.read_text())
        except (OSError, ValueError):
            return None  # no claim, or not one (written only by atomic rename, so never half of one)
        return holder if isinstance(holder, dict) else None

    def live_holder(self) -> dict[str, Any] | None:
        """The record of the live process holding the run (this one included), or None."""
        holder = self._holder()
        return holder if holder is not None and holder_alive(holder) else None

    def acquire(self) -> dict[str, Any] | None:
        """Claim the run: None when it is now this process's, else the record of the live process holding it."""
        from sb3_modt.files import atomic_write_json

        with self._locked():
            holder = self.live_holder()
            if holder is not None and not self._is_mine(holder):
                return holder
            stamp = datetime.now(timezone.utc).isoformat(timespec="seconds")
            atomic_write_json(self.path, {**self.owner, "claimed_at": stamp}, indent=None)
            return None

    def release(self) -> None:
        """Remove the claim if this process holds it."""
        with self._locked():
            holder = self._holder()
            if holder is not None and self._is_mine(holder):
                self.path.unlink(missing_ok=True)

    def _is_mine(self, holder: dict[str, Any]) -> bool:
        return all(holder.get(name) == value for name, value in self.owner.items())


def _process_started(pid: int) -> int | None:
    """When process ``pid`` started, in clock ticks since boot (Linux's ``/proc``; None elsewhere or if gone):
    with the pid it names one process even after the pid is reused."""
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
        return int(stat.rsplit(")", 1)[1].split()[19])  # field 22, counted after the command name
    except (OSError, ValueError, IndexError):
        return None


def holder_alive(holder: Mapping[str, Any]) -> bool:
    """Whether the process a claim names may still be running: on another host always (it cannot be
    checked from here), on this one when a process with its id exists and, where both are known, it
    started when the claim's did."""
    if holder.get("host") != socket.gethostname():
        return True
    pid = holder.get("pid")
    if not isinstance(pid, int) or pid <= 0:
        return False
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        pass  # it exists, under another user
    started, recorded = _process_started(pid), holder.get("process_started")
    return started is None or recorded is None or started == recorded

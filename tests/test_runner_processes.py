"""The harness's processes: a multiprocess harness stops with its workers (SIGTERM ends them all, SIGKILL of
the parent too), runs in flight report their progress, and the thread plan follows the caller's budget."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import yaml

SUITE = {
    "name": "stop",
    "seeds": 2,
    "updates": 1_000_000,  # never finishes: both runs are in flight when the harness is stopped
    "eval_episodes": 1,
    "eval_envs": 1,
    "datasets": ["hopper-medium-mini"],
    "defaults": {
        "transformer": {"batch_size": 4, "context_len": 3, "policy_kwargs": {"embed_dim": 8, "n_layer": 1, "n_head": 1}}
    },
    "algorithms": {"DT": {"class": "DT"}},
}


CLI = [sys.executable, "-c", "from sb3_modt.cli import main; main()"]


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    try:  # a zombie (exited, not yet reaped by its parent) no longer runs
        return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0] != "Z"
    except OSError:
        return False


def _wait(condition, timeout: float, what: str) -> None:
    deadline = time.monotonic() + timeout
    while not condition():
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out after {timeout} s waiting for {what}")
        time.sleep(0.2)


def _start(suite: Path, out: Path) -> tuple[subprocess.Popen, list[int]]:
    """The harness on two workers, once both workers hold a run: (the harness, the workers' pids)."""
    harness = subprocess.Popen(
        [*CLI, "benchmark", str(suite), "--workers", "2", "--threads", "1", "--out", str(out), "--no-progress"],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
    )
    claims = out / "runs" / "claims"

    def holders() -> list[int]:
        pids = []
        for path in claims.glob("*.json"):
            try:
                pids.append(json.loads(path.read_text())["pid"])
            except (OSError, ValueError, KeyError):
                pass
        return [pid for pid in pids if pid != harness.pid and _alive(pid)]

    _wait(lambda: len(holders()) == 2 or harness.poll() is not None, 180, "two workers to claim a run each")
    assert harness.poll() is None, harness.stderr.read().decode() if harness.stderr else ""
    return harness, holders()


@pytest.mark.skipif(sys.platform != "linux", reason="reads /proc")
def test_sigterm_and_a_killed_parent_leave_no_worker_training(tmp_path: Path) -> None:
    suite, out = tmp_path / "stop.yml", tmp_path / "out"
    suite.write_text(yaml.safe_dump(SUITE))

    harness, workers = _start(suite, out)
    harness.send_signal(signal.SIGTERM)
    harness.wait(timeout=30)
    _wait(lambda: not any(_alive(pid) for pid in workers), 10, f"workers {workers} to end after SIGTERM")
    assert b"Interrupted" in harness.stderr.read()  # type: ignore[union-attr]

    harness, workers = _start(suite, out)  # the claims of the stopped workers are taken over
    harness.kill()
    harness.wait(timeout=10)
    _wait(lambda: not any(_alive(pid) for pid in workers), 15, f"workers {workers} to end after their parent's SIGKILL")

    # Nothing was written as failed: the next run of the same command resumes both runs.
    assert not (out / "results.jsonl").exists()
    listed = subprocess.run(
        [*CLI, "benchmark", str(suite), "--out", str(out), "--dry-run"],
        capture_output=True,
        text=True,
        check=True,
    )
    assert "2 of 2 run(s) pending" in listed.stdout


def test_the_thread_plan_follows_omp_num_threads(monkeypatch: pytest.MonkeyPatch) -> None:
    from sb3_modt.benchmark.runner import plan_local

    monkeypatch.setattr(os, "cpu_count", lambda: 2)
    monkeypatch.delenv("OMP_NUM_THREADS", raising=False)
    assert plan_local(1) == (1, 2)
    monkeypatch.setenv("OMP_NUM_THREADS", "1")
    assert plan_local(1) == (1, 1) and plan_local(4) == (2, 1)
    assert plan_local(1, threads=2) == (1, 2)  # --threads wins


def test_a_run_in_flight_reports_its_updates_and_rate(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, caplog: pytest.LogCaptureFixture
) -> None:
    from sb3_modt.benchmark import runner
    from sb3_modt.benchmark.suite import parse_suite

    monkeypatch.setattr(runner, "PROGRESS_EVERY_S", 0.0)
    suite = parse_suite({**SUITE, "seeds": 1, "updates": 4})
    with caplog.at_level("INFO", logger=runner.__name__):
        runner.run_suite(suite, tmp_path, workers=1, threads=1, progress=False)
    lines = [m for m in caplog.messages if "updates/s" in m]
    assert lines and lines[-1].startswith("hopper-medium-mini/DT/default/seed0: 4/4 updates, ")

"""Run claims and checkpoints (sb3_modt/benchmark/claims.py): one harness per run, unreadable saves dropped."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

# Shared fixtures: pytest finds them by name in this module; the redundant alias marks the import as used.
from benchmark_helpers import tiny_data as tiny_data

from sb3_modt.benchmark import ResultsFile, parse_suite, run_suite


def _ended_process() -> int:
    """The id of a process that has exited."""
    child = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"], capture_output=True, text=True)
    return int(child.stdout)


def test_a_run_another_harness_holds_is_skipped_until_its_holder_is_gone(
    tiny_data: dict, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    import socket

    from sb3_modt.benchmark.claims import RunClaim, _process_started
    from sb3_modt.cli import main as cli

    data = {**tiny_data, "seeds": 1, "updates": 2, "ablations": {}, "attention": None}
    suite = parse_suite({**data, "datasets": tiny_data["datasets"][:1]})
    held, other = suite.main_runs()
    claim = RunClaim(tmp_path, held)
    parent = os.getppid()  # a live process on this host: another harness, as far as the runner can tell
    claim.owner = {"host": socket.gethostname(), "pid": parent, "process_started": _process_started(parent)}
    assert claim.acquire() is None
    suite_file = tmp_path / "suite.yml"
    suite_file.write_text(yaml.safe_dump({**data, "datasets": tiny_data["datasets"][:1]}))
    assert cli(["benchmark", str(suite_file), "--out", str(tmp_path), "--dry-run"]) == 0
    listed = capsys.readouterr().out.splitlines()
    assert listed[0].endswith(f"(in progress: {socket.gethostname()} pid {parent})") and "progress" not in listed[1]
    counts = run_suite(suite, tmp_path, workers=1, threads=1, progress=False)
    assert counts == {"total": 2, "skipped": 1, "ok": 1, "failed": 0}
    assert [row["key"] for row in ResultsFile(tmp_path / "results.jsonl").rows()] == [other.key]
    assert json.loads(claim.path.read_text())["pid"] == parent  # the holder's claim is left alone

    claim.path.write_text(json.dumps({"host": socket.gethostname(), "pid": _ended_process()}))
    assert run_suite(suite, tmp_path, workers=1, threads=1, progress=False)["ok"] == 1  # its holder died
    assert sorted(r["key"] for r in ResultsFile(tmp_path / "results.jsonl").rows()) == sorted([held.key, other.key])
    assert not claim.path.exists()  # released when the run ended


def test_a_claim_stands_while_its_process_may_live() -> None:
    import socket

    from sb3_modt.benchmark.claims import _process_started, holder_alive

    here, me = socket.gethostname(), os.getpid()
    assert holder_alive({"host": here, "pid": me, "process_started": _process_started(me)})
    assert holder_alive({"host": here + "-elsewhere", "pid": _ended_process()})  # cannot be checked from here
    assert not holder_alive({"host": here, "pid": _ended_process()})
    if _process_started(me) is not None:  # Linux: a reused process id is not the claim's process
        assert not holder_alive({"host": here, "pid": me, "process_started": _process_started(me) - 1})
    assert not holder_alive({"host": here, "pid": "?"})


def test_an_unreadable_checkpoint_makes_the_run_start_over(tiny_data: dict, tmp_path: Path) -> None:
    from sb3_modt.benchmark.claims import RunCheckpoint
    from sb3_modt.benchmark.runner import run_one

    data = {**tiny_data, "seeds": 1, "updates": 4, "budgets": [2, 4], "ablations": {}, "attention": None}
    (run, *_) = parse_suite({**data, "datasets": tiny_data["datasets"][:1]}).main_runs()
    clean = run_one(run)
    checkpoint = RunCheckpoint(tmp_path, run)
    checkpoint.model_file.parent.mkdir(parents=True)
    checkpoint.model_file.write_bytes(b"not a zip")
    checkpoint.state_file.write_text(json.dumps({"updates": 2, "scores": []}))
    row = run_one(run, tmp_path)
    assert row["status"] == "ok" and "resumed_at" not in row
    assert [s["return_mean"] for s in row["budget_scores"]] == [s["return_mean"] for s in clean["budget_scores"]]
    assert not checkpoint.model_file.exists() and not checkpoint.state_file.exists()


def test_two_parts_sharing_a_run_share_its_claim_and_checkpoint(tiny_data: dict, tmp_path: Path) -> None:
    import socket

    from sb3_modt.benchmark.claims import RunCheckpoint, RunClaim, _process_started

    suite = parse_suite(tiny_data)
    main = suite.main_runs()
    shared = [
        (run, other)
        for ablation in suite.ablations
        for run in suite.ablation_runs(ablation)
        for other in main
        if run.key == other.key
    ]
    assert shared  # tiny.yml has an ablation setting equal to the main configuration
    for run, other in shared:
        assert run.setting != other.setting  # the same run under two labels
        assert RunClaim(tmp_path, run).path == RunClaim(tmp_path, other).path
        assert RunCheckpoint(tmp_path, run).model_file == RunCheckpoint(tmp_path, other).model_file
        held = RunClaim(tmp_path, other)
        parent = os.getppid()  # another live harness on this host holds the main table's label...
        held.owner = {"host": socket.gethostname(), "pid": parent, "process_started": _process_started(parent)}
        assert held.acquire() is None
        assert RunClaim(tmp_path, run).acquire() == held._holder()  # ...so the ablation's is not trained again
        held.path.unlink()

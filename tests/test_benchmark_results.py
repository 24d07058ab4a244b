"""The benchmark results file (sb3_modt/benchmark/results.py): rows appended and read back."""

from __future__ import annotations

from pathlib import Path

import pytest

# Shared fixtures: pytest finds them by name in this module; the redundant alias marks the import as used.
from benchmark_helpers import tiny_data as tiny_data

from sb3_modt.benchmark import ResultsFile


def test_a_row_cut_short_by_a_kill_is_ignored_and_the_next_row_starts_a_new_line(tmp_path: Path) -> None:
    results = ResultsFile(tmp_path / "results.jsonl")
    results.append({"key": "a", "status": "ok"})
    with open(results.path, "a") as handle:
        handle.write('{"key": "b", "sta')  # killed mid-write
    results.append({"key": "c", "status": "ok"})
    assert [row["key"] for row in results.rows()] == ["a", "c"]
    assert results.finished_keys() == {"a", "c"}


def test_rows_of_another_suite_with_a_pending_runs_key_are_copied_in_with_this_suites_labels(
    tiny_data: dict, tmp_path: Path
) -> None:
    from sb3_modt.benchmark import parse_suite
    from sb3_modt.benchmark.results import reuse_rows

    suite = parse_suite(tiny_data)
    runs = suite.runs()
    other = ResultsFile(tmp_path / "other" / "results.jsonl")
    other.append({**runs[0].labels(), "suite": "elsewhere", "setting": "x", "status": "ok", "normalized_mean": 42.0})
    other.append({**runs[1].labels(), "status": "failed"})  # a failed row is not a result
    other.append({"key": "not-a-run-here", "status": "ok", "normalized_mean": 1.0})
    mine = ResultsFile(tmp_path / "mine" / "results.jsonl")
    assert reuse_rows(runs, mine, [tmp_path / "other"]) == 1
    (row,) = mine.rows()
    assert row["key"] == runs[0].key and row["normalized_mean"] == 42.0
    assert (row["suite"], row["setting"]) == (suite.name, runs[0].setting)  # this suite's labels
    assert row["reused_from"] == {"suite": "elsewhere", "file": str(other.path)}
    assert reuse_rows(runs, mine, [other.path]) == 0  # finished here now: not copied twice
    with pytest.raises(FileNotFoundError, match=r"--reuse-from .*nowhere: no results file"):
        reuse_rows(runs, mine, [tmp_path / "nowhere"])

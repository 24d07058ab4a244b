"""The benchmark results file (sb3_modt/benchmark/results.py): rows appended and read back."""

from __future__ import annotations

from pathlib import Path

from sb3_modt.benchmark import ResultsFile


def test_a_row_cut_short_by_a_kill_is_ignored_and_the_next_row_starts_a_new_line(tmp_path: Path) -> None:
    results = ResultsFile(tmp_path / "results.jsonl")
    results.append({"key": "a", "status": "ok"})
    with open(results.path, "a") as handle:
        handle.write('{"key": "b", "sta')  # killed mid-write
    results.append({"key": "c", "status": "ok"})
    assert [row["key"] for row in results.rows()] == ["a", "c"]
    assert results.finished_keys() == {"a", "c"}

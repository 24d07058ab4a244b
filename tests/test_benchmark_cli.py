"""The `sb3-modt benchmark` command (sb3_modt/cli/benchmark.py)."""

from __future__ import annotations

from pathlib import Path

# Shared fixtures: pytest finds them by name in this module; the redundant alias marks the import as used.
from benchmark_helpers import tiny_data as tiny_data

from sb3_modt.benchmark import parse_suite


def test_a_new_output_folder_trains_and_shows_the_committed_table_as_reference(tiny_data: dict, tmp_path: Path) -> None:
    from sb3_modt.cli.benchmark import DEFAULT_OUT, reference_table

    suite = parse_suite(tiny_data)
    committed = tmp_path / "committed"
    (committed / suite.name).mkdir(parents=True)
    (committed / suite.name / "table.md").write_text("| dataset | DT |\n|---|---:|\n| syn-0 | 1.0 |\n")
    text = reference_table(suite, tmp_path / "new", committed=committed)
    assert text is not None and "Reference: the committed results" in text and "| syn-0 | 1.0 |" in text
    assert reference_table(suite, committed / suite.name, committed=committed) is None  # resuming the committed one
    assert reference_table(suite, tmp_path / "new", committed=tmp_path / "nothing") is None
    assert DEFAULT_OUT == Path("results")  # not benchmarks/results: a fresh clone trains instead of re-rendering

"""The README's study block is what the committed results give (benchmarks/studies/readme_study.py)."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import pytest

SCRIPT = Path(__file__).resolve().parents[1] / "benchmarks" / "studies" / "readme_study.py"


def _script():
    spec = importlib.util.spec_from_file_location("readme_study", SCRIPT)
    module = importlib.util.module_from_spec(spec)  # type: ignore[arg-type]
    spec.loader.exec_module(module)  # type: ignore[union-attr]
    return module


@pytest.mark.parametrize("suite", ["mini9", "mini_baselines", "spaces32_lunarlander", "spaces32_minigrid"])
def test_the_readme_block_matches_the_committed_results(suite: str) -> None:
    assert _script().main([suite, "--check"]) == 0, f"run `python benchmarks/studies/readme_study.py {suite}`"


def test_the_block_goes_between_the_markers_and_nowhere_else() -> None:
    script = _script()
    readme = "intro\n<!-- study:s -->\nold\n<!-- /study:s -->\nafter\n"
    assert script.replace_block(readme, "s", "<!-- study:s -->\nnew\n<!-- /study:s -->") == (
        "intro\n<!-- study:s -->\nnew\n<!-- /study:s -->\nafter\n"
    )
    with pytest.raises(SystemExit, match=r"no <!-- study:other --> \.\.\. <!-- /study:other --> markers"):
        script.replace_block(readme, "other", "x")


def test_the_baselines_table_takes_the_studys_rows_at_its_budget() -> None:
    """IQL and CQL beside mini9 after 5,000 updates: mini9's cells there are its own table's at that budget."""
    script = _script()
    from sb3_modt.benchmark.suite import load_suite
    from sb3_modt.benchmark.tables import load_results

    suite = load_suite("mini_baselines")
    frame = load_results(script.ROOT / "benchmarks" / "results" / "mini_baselines" / "results.jsonl")
    other, updates = script.BESIDE["mini_baselines"]
    lines = script.beside_table(suite, frame, other, updates).splitlines()
    assert lines[0] == "| dataset | BC | 10%BC | DT | ODT-O | MO-DT | MO-TRDT | CQL | IQL |"
    study = (script.ROOT / "benchmarks" / "results" / other / f"table_{updates}.md").read_text().splitlines()
    for dataset in (d.name for d in suite.datasets):
        row = next(line for line in lines if line.startswith(f"| {dataset} |")).split(" | ")
        study_row = next(line for line in study if line.startswith(f"| {dataset} |")).split(" | ")
        # bold marks the best of the row, which the two extra columns can move
        assert [c.strip("* |") for c in row[1:7]] == [c.strip("* |") for c in study_row[1:7]]
        assert row[7].strip("* ") and row[8].strip("* |")  # CQL and IQL have run there


def test_the_glance_shows_the_study_blocks_differences() -> None:
    """The README's summary near the top: MO-DT's and MO-TRDT's differences to DT and ODT-O are the cells of
    the study's own difference tables (budgets.md) at the smallest and the largest budget."""
    script = _script()
    from sb3_modt.benchmark.suite import load_suite
    from sb3_modt.benchmark.tables import load_results

    suite = load_suite("mini9")
    results = script.ROOT / "benchmarks" / "results" / "mini9"
    lines = script.glance(suite, load_results(results / "results.jsonl"), results).splitlines()
    assert lines[0] == "<!-- glance:mini9 -->" and lines[-1] == "<!-- /glance:mini9 -->"
    budgets_md = (results / "budgets.md").read_text()
    for baseline in ("DT", "ODT-O"):
        table = budgets_md.split(f"| IQM - IQM({baseline}) [95% CI], P(higher) |")[1].split("\n\n")[0]
        for column, updates in ((1, 1000), (3, 5000)):
            row = next(line for line in lines if line.startswith(f"| {baseline}, after {updates:,} updates |"))
            for position, algorithm in enumerate(("MO-DT", "MO-TRDT"), start=1):
                study = next(line for line in table.splitlines() if line.startswith(f"| {algorithm} |"))
                expected = study.split(" | ")[column].rsplit(",", 1)[0]  # without P(higher)
                assert row.split(" | ")[position].strip(" |") == expected


def test_the_glance_says_whether_the_study_is_complete() -> None:
    script = _script()
    assert script.runs_phrase(251, 270) == "251 of 270 runs so far"
    assert script.runs_phrase(270, 270) == "all 270 runs"
    assert script.runs_phrase(1234, 2000) == "1,234 of 2,000 runs so far"


def test_an_own_scale_suite_shows_its_runs_raw_returns_beside_the_data_s() -> None:
    """LunarLander has no D4RL scores: its block adds each algorithm's mean raw return after the largest budget and
    the dataset's own mean episode return; a D4RL-scaled suite (mini9) has no such table."""
    from sb3_modt.benchmark.budgets import at_budget
    from sb3_modt.benchmark.suite import load_suite
    from sb3_modt.benchmark.tables import label_runs, load_results
    from sb3_modt.data import load_dataset

    script = _script()
    suite = load_suite("spaces32_lunarlander")
    frame = load_results(script.ROOT / "benchmarks" / "results" / suite.name / "results.jsonl")
    lines = script.raw_returns_table(suite, frame, 2000).splitlines()
    assert lines[0] == "| dataset | data | " + " | ".join(suite.algorithms) + " |"
    rows = at_budget(label_runs(frame, suite.main_runs()), 2000)
    datasets = [d.name for d in suite.datasets]
    assert len(lines) == 2 + len(datasets)
    for line, dataset in zip(lines[2:], datasets):
        cells = [cell.strip().strip("*") for cell in line.strip("| ").split("|")]
        assert cells[0] == dataset
        assert float(cells[1]) == pytest.approx(float(load_dataset(dataset).episode_returns.mean()), abs=0.05)
        for algorithm, cell in zip(suite.algorithms, cells[2:]):
            runs = rows[(rows["dataset"] == dataset) & (rows["algorithm"] == algorithm)]
            assert len(runs) == 5
            assert float(cell.split(" ± ")[0]) == pytest.approx(float(runs["return_mean"].mean()), abs=0.05)
    mini9 = (script.ROOT / "benchmarks" / "results" / "mini9" / "README.md").read_text()
    assert "Raw returns after" not in mini9

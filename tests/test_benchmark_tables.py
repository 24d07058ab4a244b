"""The score tables (sb3_modt/benchmark/tables.py) and the papers' reported numbers (reported.py)."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

# Shared fixtures: pytest finds them by name in this module; the redundant alias marks the import as used.
from benchmark_helpers import hand_written as hand_written

from sb3_modt.benchmark.reported import reported_scores
from sb3_modt.benchmark.tables import TOTAL, render_latex, render_markdown, score_table, table_csv


def test_table_mean_std_total_and_bold_on_a_hand_written_results_file(hand_written: pd.DataFrame) -> None:
    from sb3_modt.benchmark.tables import successful

    table = score_table(successful(hand_written), ["d1", "d2"], ["A", "B"])
    assert table.mean.loc["d1", "A"] == pytest.approx(20.0) and table.std.loc["d1", "A"] == pytest.approx(
        10.0
    )  # ddof=1
    assert table.mean.loc["d2", "B"] == pytest.approx(5.0) and table.std.loc["d2", "B"] == pytest.approx(0.0)
    # Total: sum of the per-dataset means; its std is over the per-seed totals (100, 100, 100 for A).
    assert table.mean.loc[TOTAL, "A"] == pytest.approx(100.0) and table.std.loc[TOTAL, "A"] == pytest.approx(0.0)
    assert table.mean.loc[TOTAL, "B"] == pytest.approx(55.0) and table.std.loc[TOTAL, "B"] == pytest.approx(10.0)
    assert table.count.loc["d1", "A"] == 3 and table.count.loc[TOTAL, "B"] == 3  # the failed row is not counted
    best = table.best()
    assert best.loc["d1", "B"] and not best.loc["d1", "A"] and best.loc["d2", "A"] and best.loc[TOTAL, "A"]
    markdown = render_markdown(table)
    assert "| d1 | 20.0 ± 10.0 | **50.0 ± 10.0** |" in markdown
    assert "| **Total** | **100.0 ± 0.0** | 55.0 ± 10.0 |" in markdown
    latex = render_latex(table)
    assert "\\textbf{50.0 $\\pm$ 10.0}" in latex and "\\toprule" in latex
    csv = pd.read_csv(pd.io.common.StringIO(table_csv(table)))
    assert csv.loc[(csv["dataset"] == "d2") & (csv["algorithm"] == "A"), "mean"].item() == pytest.approx(80.0)
    assert csv["best"].sum() == 3


def test_missing_cells_and_ties(hand_written: pd.DataFrame) -> None:
    frame = hand_written[
        (hand_written["status"] == "ok") & ~((hand_written["dataset"] == "d2") & (hand_written["algorithm"] == "B"))
    ]
    table = score_table(frame, ["d1", "d2"], ["A", "B"])
    assert np.isnan(table.mean.loc["d2", "B"]) and np.isnan(table.mean.loc[TOTAL, "B"])
    assert "| d2 | **80.0 ± 10.0** | - |" in render_markdown(table)
    tie = score_table(
        pd.DataFrame({"dataset": ["d"] * 2, "algorithm": ["A", "B"], "seed": [0, 0], "normalized_mean": [1.0, 1.0]})
    )
    assert tie.best().loc["d"].all()


def test_reported_numbers_are_labelled_and_total_the_papers() -> None:
    names = [
        "halfcheetah-medium",
        "hopper-medium",
        "walker2d-medium",
        "halfcheetah-medium-replay",
        "hopper-medium-replay",
        "walker2d-medium-replay",
        "halfcheetah-medium-expert",
        "hopper-medium-expert",
        "walker2d-medium-expert",
    ]
    reported = reported_scores(names, ["DT", "MO-DT", "MO-TRDT"])
    assert reported.loc[TOTAL, "DT"] == pytest.approx(672.6) and reported.loc[TOTAL, "MO-TRDT"] == pytest.approx(726.77)
    assert reported_scores(["d4rl:hopper-medium-v2"], ["DT"]).loc["d4rl:hopper-medium-v2", "DT"] == 67.6
    frame = pd.DataFrame({"dataset": ["hopper-medium"], "algorithm": ["DT"], "seed": [0], "normalized_mean": [60.0]})
    markdown = render_markdown(score_table(frame), reported=reported_scores(["hopper-medium"], ["DT"]))
    assert "DT (reported)" in markdown and "67.6" in markdown

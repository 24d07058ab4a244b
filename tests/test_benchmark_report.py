"""The rendered report (sb3_modt/benchmark/report.py) and its figures (plots.py)."""

from __future__ import annotations

import json
from pathlib import Path

import pandas as pd
import pytest

# Shared fixtures: pytest finds them by name in this module; the redundant alias marks the import as used.
from benchmark_helpers import hand_written as hand_written
from benchmark_helpers import tiny_data as tiny_data

from sb3_modt.benchmark import parse_suite, render_suite, run_suite
from sb3_modt.benchmark.tables import score_table


def test_ablation_aggregates_give_each_setting_its_iqm_and_action_gradient_share(tiny_data: dict) -> None:
    from sb3_modt.benchmark.report import render_ablation_aggregates
    from sb3_modt.benchmark.statistics import action_gradient_share
    from sb3_modt.benchmark.tables import label_runs

    suite = parse_suite(tiny_data)
    (ablation,) = suite.ablations
    runs = suite.ablation_runs(ablation)
    rows = [
        {"key": run.key, "status": "ok", "normalized_mean": 10.0 + run.seed + (5 if "b=2" in run.setting else 0),
         "grad_norms": {"action_nll": 1.0, "state_nll": 3.0 if "b=2" in run.setting else 1.0}}
        for run in runs
    ]  # fmt: skip
    frame = pd.json_normalize(rows, max_level=1)
    labelled = label_runs(frame, runs)
    assert sorted(action_gradient_share(labelled).unique()) == [0.25, 0.5]
    text = render_ablation_aggregates(labelled, suite, ablation, reps=200)
    lines = {line.split(" | ")[0].strip("| "): line for line in text.splitlines()[2:]}
    assert "25%" in lines["MO-TRDT / b=2"] and "50%" in lines["MO-TRDT / b=3"]
    assert "| 15.0 [" in lines["MO-TRDT / b=2"] and "| 10.0 [" in lines["MO-TRDT / b=3"]


def test_profile_axis_bar_labels_and_session_threads(
    hand_written: pd.DataFrame, tiny_data: dict, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    import argparse

    import matplotlib.pyplot as plt

    from sb3_modt.benchmark.plots import plot_bars, plot_performance_profile
    from sb3_modt.cli import benchmark as bench_cli

    figures = []
    close = plt.close
    monkeypatch.setattr(plt, "close", lambda figure=None: (figures.append(figure), close(figure)))
    ok = hand_written[hand_written["status"] == "ok"]
    ok = ok.assign(normalized_mean=ok["normalized_mean"] / 20)  # scores from 0.25 to 4.5
    plot_performance_profile(ok, tmp_path / "profile.png")
    low, high = figures[-1].axes[0].get_xlim()
    assert low == 0.0 and 4.5 < high < 5.0  # the scores' range, not 0..100
    plot_bars(score_table(ok, ["d1", "d2"], ["A", "B"]), tmp_path / "bars.png")
    labels = [label.get_text() for label in figures[-1].axes[0].get_xticklabels()]
    assert labels == ["d1", "d2", "Total / 2"]  # the table's Total is a sum; the bar is that sum over 2 datasets
    # sessions.jsonl: the threads each run had, not the harness's own torch count.
    suite = parse_suite(tiny_data)
    args = argparse.Namespace(backend="local", workers=1, threads=2)
    bench_cli._log_session(tmp_path, suite, args, 0.0, {"total": 4, "skipped": 0})
    args = argparse.Namespace(backend="local", workers=None, threads=1)
    bench_cli._log_session(tmp_path, suite, args, 0.0, {"total": 4, "skipped": 0})
    sessions = [json.loads(line) for line in (tmp_path / "sessions.jsonl").read_text().splitlines()]
    assert [entry["machine"]["torch_threads"] for entry in sessions] == [2, 1]


def test_a_main_table_run_alone_renders_no_empty_ablation_and_says_what_is_missing(
    tiny_data: dict, tmp_path: Path
) -> None:
    ablation = {"algorithms": ["MO-TRDT"], "settings": {"b=2": {"n_bins": 2}, "b=4": {"n_bins": 4}}}  # none is main
    data = {**tiny_data, "seeds": 1, "attention": None, "datasets": tiny_data["datasets"][:1]}
    data["ablations"] = {"n_bins": ablation}
    suite = parse_suite(data)
    run_suite(suite, tmp_path, ablations=False, workers=1, threads=1, progress=False)
    written = render_suite(suite, tmp_path, reps=50)
    assert not any(name.startswith("ablation_") for name in written)
    report = (tmp_path / "report.md").read_text()
    assert "## Ablation" not in report
    n_ablation = len(suite.ablation_runs(suite.ablations[0]))
    assert f"(main table 2 of 2; ablation n_bins 0 of {n_ablation})" in report


def test_the_report_says_which_reference_returns_normalize_the_scores() -> None:
    """Datasets with their own ref_min_score/ref_max_score (envs D4RL has no scores for) are not called D4RL's."""
    from sb3_modt.benchmark.report import score_scale
    from sb3_modt.benchmark.suite import load_suite

    assert "D4RL-normalized" in score_scale(load_suite("mini9"))
    own = score_scale(load_suite("spaces32_lunarlander"))
    assert "own reference returns" in own and "D4RL-normalized" not in own
    suite = load_suite("spaces32_lunarlander")
    suite.datasets[0].options.pop("ref_min_score")  # one dataset without them: the scores are not all its own
    assert "D4RL-normalized" in score_scale(suite)

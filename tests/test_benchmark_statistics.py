"""Aggregate statistics (sb3_modt/benchmark/statistics.py) and the comparisons at each budget (budgets.py)."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

# Shared fixtures: pytest finds them by name in this module; the redundant alias marks the import as used.
from benchmark_helpers import hand_written as hand_written

from sb3_modt.benchmark.statistics import aggregate_scores, fewest_runs, interquartile_mean, iqm_difference


def test_interquartile_mean_drops_a_quarter_at_each_end() -> None:
    assert interquartile_mean(np.array([0.0, 1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 100.0])) == pytest.approx(3.5)
    assert interquartile_mean(np.arange(10.0)) == pytest.approx(np.mean(np.arange(2, 8)))


def test_bootstrap_intervals_contain_the_estimate_and_shrink_with_more_runs(hand_written: pd.DataFrame) -> None:
    ok = hand_written[hand_written["status"] == "ok"]
    aggregates = aggregate_scores(ok, ["A", "B"], reps=2000, backend="numpy")
    for _, row in aggregates.iterrows():
        assert row["iqm_low"] <= row["iqm"] <= row["iqm_high"] and row["mean_low"] <= row["mean"] <= row["mean_high"]
    assert aggregates.loc["A", "mean"] == pytest.approx(50.0) and aggregates.loc["A", "runs"] == 6
    difference = iqm_difference(ok, "B", ["A"], reps=2000)
    assert difference.loc["A", "low"] <= difference.loc["A", "difference"] <= difference.loc["A", "high"]
    rng = np.random.default_rng(0)
    many = pd.DataFrame(
        {
            "dataset": ["d"] * 200,
            "algorithm": ["A"] * 200,
            "seed": range(200),
            "normalized_mean": rng.normal(50, 10, 200),
        }
    )
    wide = aggregate_scores(many.head(10), reps=2000, backend="numpy").iloc[0]
    narrow = aggregate_scores(many, reps=2000, backend="numpy").iloc[0]
    assert narrow["iqm_high"] - narrow["iqm_low"] < wide["iqm_high"] - wide["iqm_low"]


def test_rliable_and_the_numpy_bootstrap_agree(hand_written: pd.DataFrame) -> None:
    """Runs where rliable works (pandas < 3 with arch < 8): `.ci/rliable_check` makes such an environment."""
    from sb3_modt.benchmark import statistics

    if statistics._rliable() is None:
        reason = statistics._rliable_reason
        if os.environ.get("SB3_MODT_REQUIRE_RLIABLE"):
            pytest.fail(f"SB3_MODT_REQUIRE_RLIABLE is set, but rliable does not work here: {reason}")
        pytest.skip(f"rliable does not work here (bash .ci/rliable_check runs this test): {reason}")
    ok = hand_written[hand_written["status"] == "ok"]
    ours = aggregate_scores(ok, reps=5000, backend="numpy")
    theirs = aggregate_scores(ok, reps=5000, backend="rliable")
    assert (theirs["backend"] == "rliable").all()
    again = aggregate_scores(ok, reps=5000, backend="auto")  # seeded: the same intervals twice
    pd.testing.assert_frame_equal(again, theirs)
    np.testing.assert_allclose(ours["iqm"], theirs["iqm"])
    np.testing.assert_allclose(ours[["iqm_low", "iqm_high"]], theirs[["iqm_low", "iqm_high"]], atol=5.0)


def test_fewest_runs_counts_finished_runs_of_every_algorithm_on_every_dataset() -> None:
    """The single-run note of aggregates.md and budgets.md rests on this count: one dataset with one run of
    one algorithm is enough to print it, and a failed run (no score) is no run."""
    frame = pd.DataFrame(
        {
            "dataset": ["a", "a", "a", "a", "b", "b", "b"],
            "algorithm": ["DT", "DT", "MO-DT", "MO-DT", "DT", "DT", "MO-DT"],
            "normalized_mean": [1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0],
        }
    )
    assert fewest_runs(frame, ["a"], ["DT", "MO-DT"]) == 2
    assert fewest_runs(frame, ["a", "b"], ["DT", "MO-DT"]) == 1
    assert fewest_runs(frame, ["a", "b"], ["DT", "BC"]) == 0
    failed = frame.assign(normalized_mean=[1.0, np.nan, 3.0, 4.0, 5.0, 6.0, 7.0])
    assert fewest_runs(failed, ["a"], ["DT", "MO-DT"]) == 1


def test_aggregates_fall_back_in_one_line_when_rliable_fails_after_import(
    hand_written: pd.DataFrame, monkeypatch: pytest.MonkeyPatch, caplog: pytest.LogCaptureFixture
) -> None:
    """rliable 1.2 imports with arch >= 8 and then fails inside it; `--tables-only` crashed on that."""
    from sb3_modt.benchmark import statistics

    class Library:
        @staticmethod
        def get_interval_estimates(*args, **kwargs):
            raise TypeError("Only NumPy arrays and pandas DataFrames and Series are supported in keyword\narguments.")

    monkeypatch.setattr(statistics, "_rliable", lambda: (Library, None))
    monkeypatch.setattr(statistics, "_rliable_noted", set())
    ok = hand_written[hand_written["status"] == "ok"]
    with caplog.at_level("WARNING", logger=statistics.__name__):
        first = aggregate_scores(ok, reps=500)
        second = aggregate_scores(ok, reps=500)
    assert (first["backend"] == "numpy").all()
    pd.testing.assert_frame_equal(first, second)
    pd.testing.assert_frame_equal(first, aggregate_scores(ok, reps=500, backend="numpy"))
    (record,) = caplog.records  # one line, once, saying why
    assert "\n" not in record.getMessage() and "rliable failed (TypeError: Only NumPy arrays" in record.getMessage()
    with pytest.raises(RuntimeError, match=r"backend='rliable': rliable failed \(TypeError"):
        aggregate_scores(ok, reps=500, backend="rliable")


def test_at_budget_takes_each_rows_score_at_that_budget() -> None:
    from sb3_modt.benchmark.budgets import at_budget

    frame = pd.DataFrame(
        [
            {"key": "a", "updates": 5, "normalized_mean": 9.0, "budget_scores": [
                {"updates": 1, "normalized_mean": 1.0}, {"updates": 5, "normalized_mean": 9.0}]},
            {"key": "b", "updates": 1, "normalized_mean": 3.0, "budget_scores": None},
            {"key": "c", "updates": 5, "normalized_mean": 4.0, "budget_scores": None},
        ]
    )  # fmt: skip
    assert at_budget(frame, 1).set_index("key")["normalized_mean"].to_dict() == {"a": 1.0, "b": 3.0}
    assert at_budget(frame, 5).set_index("key")["normalized_mean"].to_dict() == {"a": 9.0, "c": 4.0}
    assert at_budget(frame, 2).empty


def test_the_gradient_balance_is_read_at_each_budget() -> None:
    from sb3_modt.benchmark.budgets import at_budget, by_budget, render_gradient_shares

    def entry(updates: int, action: float) -> dict:
        return {"updates": updates, "normalized_mean": 1.0, "grad_norms": {"action_nll": action, "state_nll": 1.0}}

    rows = [
        {"key": "a", "algorithm": "MO-DT", "updates": 5, "budget_scores": [entry(1, 1.0), entry(5, 3.0)]},
        {"key": "b", "algorithm": "MO-DT", "updates": 5, "budget_scores": [entry(1, 1 / 3), entry(5, 1.0)]},
        {"key": "c", "algorithm": "DT", "updates": 5, "budget_scores": [{"updates": 1}, {"updates": 5}]},
    ]
    for row in rows:  # as load_results flattens them: the final evaluation's norms at the top level
        row.update({f"grad_norms.{k}": v for k, v in row["budget_scores"][-1].get("grad_norms", {}).items()})
    frame = pd.DataFrame(rows)
    assert at_budget(frame, 1).set_index("key")["grad_norms.action_nll"].round(3).to_dict()["a"] == 1.0
    text = render_gradient_shares(by_budget(frame, [1, 5]), ["DT", "MO-DT"])
    assert text.splitlines()[2] == "| MO-DT | 38% (25%-50%), 2 | 62% (50%-75%), 2 |"
    assert "DT |" not in text.replace("MO-DT |", "")  # DT measures none: no row
    assert render_gradient_shares(by_budget(frame[frame["algorithm"] == "DT"], [1, 5]), ["DT"]) == ""


def test_the_difference_to_dt_is_also_given_per_environment() -> None:
    from sb3_modt.benchmark.budgets import by_budget, environment_of, render_environment_differences

    names = ("hopper-medium-mini", "halfcheetah-medium-v2", "mujoco/walker2d/medium-v0")
    assert [environment_of(n) for n in names] == ["hopper", "halfcheetah", "walker2d"]
    rows = []
    for dataset, lead in [("hopper-medium", 10.0), ("hopper-replay", 12.0), ("walker2d-medium", -20.0)]:
        for seed in range(3):
            for algorithm, score in [("DT", 50.0 + seed), ("MO-DT", 50.0 + seed + lead)]:
                rows.append({"key": f"{dataset}{algorithm}{seed}", "dataset": dataset, "algorithm": algorithm,
                             "seed": seed, "status": "ok", "updates": 5, "normalized_mean": score})  # fmt: skip
    frame = pd.DataFrame(rows)
    text = render_environment_differences(by_budget(frame, [1, 5]), ["DT", "MO-DT"], ["hopper-medium",
                                          "hopper-replay", "walker2d-medium"], "DT", reps=200)  # fmt: skip
    cells = {line.split(" | ")[0].strip("| "): line.split(" | ")[1:] for line in text.splitlines()[2:]}
    assert cells["hopper"][:2] == ["MO-DT", ""]  # no run at 1 update
    assert cells["hopper"][2].startswith("+11.0 [+") and cells["hopper"][2].endswith("1.00 (2) |")  # CI above 0
    assert cells["walker2d"][2].startswith("-20.0 [-") and cells["walker2d"][2].endswith("0.00 (1) |")
    one_env = frame[frame["dataset"].str.startswith("hopper")]
    assert render_environment_differences(by_budget(one_env, [5]), ["DT", "MO-DT"], ["hopper-medium"], "DT") == ""


def test_the_budget_report_also_compares_with_odt_o_when_the_suite_has_it(tmp_path: Path) -> None:
    from types import SimpleNamespace

    from sb3_modt.benchmark.budgets import OTHER_BASELINES, render_budgets

    lead = {"DT": 0.0, "ODT-O": 5.0, "MO-DT": 8.0}  # MO-DT 3 above ODT-O, 8 above DT, on every run
    rows = [
        {"key": f"{d}{a}{seed}", "dataset": d, "algorithm": a, "seed": seed, "status": "ok", "updates": 5,
         "normalized_mean": 40.0 + 2 * seed + lead[a]}
        for d in ("hopper-a", "walker2d-b") for a in lead for seed in range(3)
    ]  # fmt: skip
    frame = pd.DataFrame(rows)

    def report(algorithms: list[str]) -> str:
        suite = SimpleNamespace(
            name="t",
            budgets=[5],
            algorithms=algorithms,
            datasets=[SimpleNamespace(name=n) for n in ("hopper-a", "walker2d-b")],
        )
        render_budgets(suite, frame[frame["algorithm"].isin(algorithms)], tmp_path, reps=200)
        return (tmp_path / "budgets.md").read_text()

    text = report(list(lead))
    assert OTHER_BASELINES["ODT-O"] in text
    against = text.split("| IQM - IQM(ODT-O) [95% CI], P(higher) | 5 |")[1]
    assert "| MO-DT | +3.0 [" in against and "| DT | -5.0 [" in against
    assert "| MO-DT | +8.0 [" in text.split("| IQM - IQM(DT) [95% CI], P(higher) | 5 |")[1]
    # differences.csv holds both tables' differences, unrounded, for readers such as the README's summary
    long = pd.read_csv(tmp_path / "differences.csv").set_index(["baseline", "algorithm"])
    assert long.loc[("ODT-O", "MO-DT"), "difference"] == pytest.approx(3.0)
    assert long.loc[("DT", "MO-DT"), "difference"] == pytest.approx(8.0)
    assert long.loc[("ODT-O", "DT"), "difference"] == pytest.approx(-5.0)
    assert (long["updates"] == 5).all() and (long["datasets"] == 2).all()
    assert "IQM(ODT-O)" not in report(["DT", "MO-DT"])
    assert set(pd.read_csv(tmp_path / "differences.csv")["baseline"]) == {"DT"}

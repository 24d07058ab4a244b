"""The benchmark harness: suites, both backends, resume, failures, and the table math."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import yaml

from sb3_modt.benchmark import ResultsFile, parse_suite, render_suite, run_suite
from sb3_modt.benchmark.reported import reported_scores
from sb3_modt.benchmark.statistics import (
    SINGLE_RUN_NOTE,
    aggregate_scores,
    fewest_runs,
    interquartile_mean,
    iqm_difference,
)
from sb3_modt.benchmark.suite import SUITES_DIR, SuiteError, load_suite
from sb3_modt.benchmark.tables import TOTAL, load_results, render_latex, render_markdown, score_table, table_csv
from sb3_modt.cli.benchmark import attention_report

OUTPUTS = [
    "results.jsonl",
    "results.csv",
    "table.md",
    "table.tex",
    "table.csv",
    "aggregates.md",
    "aggregates.csv",
    "performance_profile.png",
    "ablation_n_bins.md",
    "ablation_n_bins.tex",
    "ablation_n_bins.csv",
    "ablation_n_bins.png",
    "attention.md",
    "attention.csv",
    "attention_DT.png",
    "attention_MO-TRDT.png",
    "report.md",
]


def write_synthetic(path: Path, seed: int, n: int = 400, episode: int = 100) -> Path:
    """Hopper-shaped random trajectories (11-d states, 3-d actions) as flat D4RL-style arrays."""
    rng = np.random.default_rng(seed)
    np.savez(
        path,
        observations=rng.normal(size=(n, 11)).astype(np.float32),
        actions=rng.uniform(-1, 1, size=(n, 3)).astype(np.float32),
        rewards=rng.uniform(0, 3, size=n).astype(np.float32),
        terminals=np.zeros(n, dtype=bool),
        timeouts=(np.arange(n) % episode) == episode - 1,
    )
    return path


@pytest.fixture(scope="module")
def tiny_data(tmp_path_factory: pytest.TempPathFactory) -> dict:
    """benchmarks/suites/tiny.yml with its two datasets replaced by synthetic ones."""
    folder = tmp_path_factory.mktemp("data")
    data = yaml.safe_load((SUITES_DIR / "tiny.yml").read_text())
    data["datasets"] = [
        {"name": f"syn-{i}", "source": str(write_synthetic(folder / f"syn-{i}.npz", i)), "env_id": "Hopper-v5"}
        for i in range(2)
    ]
    data["attention"]["dataset"] = "syn-0"
    return data


def test_tiny_suite_file_is_two_datasets_two_algorithms_two_seeds() -> None:
    suite = load_suite("tiny")
    assert len(suite.datasets) == 2 and len(suite.algorithms) == 2 and suite.seeds == [0, 1]
    assert suite.eval_episodes == 1


@pytest.mark.parametrize("name", ["tiny", "quick", "mini", "mini9", "d4rl"])
def test_committed_suites_are_valid(name: str) -> None:
    suite = load_suite(name)
    assert suite.runs()


def test_d4rl_suite_is_the_papers_grid() -> None:
    suite = load_suite("d4rl")
    assert len(suite.datasets) == 9 and len(suite.algorithms) == 8 and len(suite.seeds) == 10
    assert len(suite.main_runs()) == 720 and suite.reported == "paper"


def test_tiny_suite_runs_through_the_local_backend_and_renders_every_output(tiny_data: dict, tmp_path: Path) -> None:
    suite = parse_suite(tiny_data)
    counts = run_suite(suite, tmp_path, backend="local", workers=2, threads=1, progress=False)
    assert counts == {"total": 10, "skipped": 0, "ok": 10, "failed": 0}
    attention_report(suite, tmp_path)
    render_suite(suite, tmp_path, reps=200)
    for name in OUTPUTS:
        assert (tmp_path / name).is_file(), name
    rows = ResultsFile(tmp_path / "results.jsonl").rows()
    assert {row["status"] for row in rows} == {"ok"}
    for key in (
        "dataset",
        "algorithm",
        "seed",
        "setting",
        "return_mean",
        "return_std",
        "normalized_mean",
        "updates",
        "wall_time_s",
        "machine",
    ):
        assert key in rows[0], key
    table = (tmp_path / "table.md").read_text()
    assert "syn-0" in table and "**Total**" in table and "MO-TRDT" in table


def test_tiny_suite_runs_through_the_ray_backend(tiny_data: dict, tmp_path: Path) -> None:
    ray = pytest.importorskip("ray")
    data = dict(tiny_data, ablations={}, attention=None)
    suite = parse_suite(data)
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    try:
        counts = run_suite(suite, tmp_path, backend="ray", progress=False)
    finally:
        ray.shutdown()
    assert counts["ok"] == 8 and counts["failed"] == 0
    written = render_suite(suite, tmp_path, reps=200)
    assert {"table.md", "table.tex", "table.csv", "aggregates.md", "performance_profile.png", "report.md"} <= set(
        written
    )
    assert {row["machine"]["torch_threads"] for row in ResultsFile(tmp_path / "results.jsonl").rows()} == {1}


def test_resume_skips_finished_runs(tiny_data: dict, tmp_path: Path) -> None:
    data = dict(tiny_data, ablations={}, attention=None, seeds=1, datasets=tiny_data["datasets"][:1])
    suite = parse_suite(data)
    first = run_suite(suite, tmp_path, workers=1, progress=False)
    assert first["ok"] == 2
    before = (tmp_path / "results.jsonl").read_text()
    again = run_suite(suite, tmp_path, workers=1, progress=False)
    assert again == {"total": 2, "skipped": 2, "ok": 0, "failed": 0}
    assert (tmp_path / "results.jsonl").read_text() == before
    # One more seed: only its runs are new.
    more = run_suite(parse_suite(dict(data, seeds=2)), tmp_path, workers=1, progress=False)
    assert more == {"total": 4, "skipped": 2, "ok": 2, "failed": 0}


def test_a_row_cut_short_by_a_kill_is_ignored_and_the_next_row_starts_a_new_line(tmp_path: Path) -> None:
    results = ResultsFile(tmp_path / "results.jsonl")
    results.append({"key": "a", "status": "ok"})
    with open(results.path, "a") as handle:
        handle.write('{"key": "b", "sta')  # killed mid-write
    results.append({"key": "c", "status": "ok"})
    assert [row["key"] for row in results.rows()] == ["a", "c"]
    assert results.finished_keys() == {"a", "c"}


def test_a_failing_run_is_recorded_and_the_others_finish(tiny_data: dict, tmp_path: Path) -> None:
    data = dict(tiny_data, ablations={}, attention=None, seeds=1)
    data["datasets"] = [
        *tiny_data["datasets"][:1],
        {"name": "missing", "source": str(tmp_path / "nope.npz"), "env_id": "Hopper-v5"},
    ]
    suite = parse_suite(data)
    counts = run_suite(suite, tmp_path, workers=1, progress=False)
    assert counts["ok"] == 2 and counts["failed"] == 2
    rows = ResultsFile(tmp_path / "results.jsonl").rows()
    failed = [row for row in rows if row["status"] == "failed"]
    assert {row["dataset"] for row in failed} == {"missing"}
    assert all("nope.npz" in row["error"] and row["traceback"] for row in failed)
    # Failed runs are retried on resume; finished ones are not.
    assert run_suite(suite, tmp_path, workers=1, progress=False) == {"total": 4, "skipped": 2, "ok": 0, "failed": 2}
    # The tables show the gap, and the aggregates compare the algorithms only where all of them have runs.
    render_suite(suite, tmp_path, reps=100)
    assert "| missing | - | - |" in (tmp_path / "table.md").read_text()
    assert "every algorithm has finished so far: syn-0." in (tmp_path / "aggregates.md").read_text()
    assert "2 failed, retried on resume" in (tmp_path / "report.md").read_text()


def test_a_stopped_run_is_not_recorded_as_failed(tiny_data: dict, monkeypatch: pytest.MonkeyPatch) -> None:
    """tensordict's hooks raise a RuntimeError while a SIGTERM's KeyboardInterrupt unwinds a torchrl loss:
    that is the harness being stopped, and the run must be redone on resume, not reported as failed."""
    from sb3_modt.benchmark import runner

    class Stopped:
        def __init__(self, *args: object, **kwargs: object) -> None:
            pass

        def learn(self, *args: object, **kwargs: object) -> None:
            try:
                raise KeyboardInterrupt("signal 15")
            except KeyboardInterrupt:
                raise RuntimeError("Converting a tensordict to boolean value is not permitted") from None

    run = parse_suite(dict(tiny_data, ablations={}, attention=None, seeds=1)).runs()[0]
    monkeypatch.setattr(runner, "algorithm_classes", lambda: {run.class_name: Stopped})
    with pytest.raises(KeyboardInterrupt, match="signal 15"):
        runner.run_one(run)
    # any other error is still a failed run, recorded
    monkeypatch.setattr(Stopped, "learn", lambda self, *a, **k: (_ for _ in ()).throw(RuntimeError("boom")))
    assert runner.run_one(run)["status"] == "failed"


def test_suite_errors_name_the_key(tiny_data: dict) -> None:
    bad = dict(tiny_data, algorithms={"DT": {"class": "DT", "kwargs": {"bach_size": 3}}})
    with pytest.raises(SuiteError, match=r"algorithms\.DT.*bach_size"):
        parse_suite(bad)
    with pytest.raises(SuiteError, match=r"policy_kwargs.*n_heads"):
        parse_suite(dict(tiny_data, algorithms={"DT": {"class": "DT", "kwargs": {"policy_kwargs": {"n_heads": 1}}}}))
    with pytest.raises(SuiteError, match="unknown class"):
        parse_suite(dict(tiny_data, algorithms={"X": {"class": "PPO"}}))
    with pytest.raises(SuiteError, match="unknown key"):
        parse_suite(dict(tiny_data, sedes=3))


def test_an_ablation_setting_equal_to_the_default_reuses_the_main_run(tiny_data: dict) -> None:
    suite = parse_suite(tiny_data)
    main = {run.key for run in suite.main_runs()}
    (ablation,) = suite.ablations
    same = [run for run in suite.ablation_runs(ablation) if run.setting == "n_bins/b=3"]
    other = [run for run in suite.ablation_runs(ablation) if run.setting == "n_bins/b=2"]
    assert all(run.key in main for run in same) and not any(run.key in main for run in other)
    assert len(suite.runs()) == len(main) + len(other)


def test_a_changed_class_default_changes_the_run_keys(tiny_data: dict, monkeypatch) -> None:
    """Rows made before a release changed a default are not reused: keys hash the resolved settings."""
    import sb3_modt.benchmark.suite as suite_module

    suite = parse_suite(tiny_data)
    before = {run.run_id: run.key for run in suite.runs()}
    original = suite_module.constructor_defaults

    def changed(class_name: str) -> dict:
        defaults = original(class_name)
        return {**defaults, "nll_reduction": "sum"} if class_name == "MOTRDT" else defaults

    monkeypatch.setattr(suite_module, "constructor_defaults", changed)
    after = {run.run_id: run.key for run in suite.runs()}
    assert {i for i in before if before[i] != after[i]} == {i for i in before if "/MO-TRDT/" in i}
    # A keyword given explicitly at its default still names the same run as leaving it out.
    explicit = suite.make_run(suite.datasets[0], "MO-TRDT", 0, overrides={"nll_reduction": "sum"})
    assert explicit.key == after[explicit.run_id]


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


def test_overrides_change_the_run_keys(tiny_data: dict) -> None:
    suite = parse_suite(tiny_data)
    longer = suite.with_overrides(seeds=1, updates=7, eval_episodes=2)
    assert longer.seeds == [0] and all(run.updates == 7 and run.eval_episodes == 2 for run in longer.runs())
    assert not {run.key for run in longer.runs()} & {run.key for run in suite.runs()}


# ---------------------------------------------------------------------------------------------- table math
HAND_WRITTEN = [
    # dataset, algorithm, seed, normalized score
    ("d1", "A", 0, 10.0),
    ("d1", "A", 1, 20.0),
    ("d1", "A", 2, 30.0),
    ("d1", "B", 0, 40.0),
    ("d1", "B", 1, 50.0),
    ("d1", "B", 2, 60.0),
    ("d2", "A", 0, 90.0),
    ("d2", "A", 1, 80.0),
    ("d2", "A", 2, 70.0),
    ("d2", "B", 0, 5.0),
    ("d2", "B", 1, 5.0),
    ("d2", "B", 2, 5.0),
]


@pytest.fixture
def hand_written(tmp_path: Path) -> pd.DataFrame:
    path = tmp_path / "results.jsonl"
    lines = [
        json.dumps(
            {
                "key": f"{d}-{a}-{s}",
                "dataset": d,
                "algorithm": a,
                "seed": s,
                "setting": "default",
                "status": "ok",
                "normalized_mean": v,
            }
        )
        for d, a, s, v in HAND_WRITTEN
    ]
    lines.append(
        json.dumps({"key": "d2-B-9", "dataset": "d2", "algorithm": "B", "seed": 9, "status": "failed", "error": "boom"})
    )
    path.write_text("\n".join(lines) + "\n")
    return load_results(path)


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


def _source_copy(destination: Path) -> Path:
    """The repository's source tree without virtualenvs, results, caches or build outputs."""
    root = Path(__file__).resolve().parents[1]
    skip = shutil.ignore_patterns(
        ".git", ".venv", "build", "dist", "*.egg-info", "__pycache__", "results", "logs", ".*_cache", "collect_work"
    )
    shutil.copytree(root, destination, ignore=skip)
    return destination


def test_a_wheel_ships_the_benchmark_suites_and_finds_them_installed(tmp_path: Path, monkeypatch) -> None:
    """Installed from a wheel (no checkout), `sb3-modt benchmark quick` finds its suite (issue 15, item 6)."""
    import zipfile

    from sb3_modt.benchmark import suite as suite_module

    source = _source_copy(tmp_path / "src")
    command = [sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation", "-q", "-w"]
    done = subprocess.run([*command, str(tmp_path / "dist"), str(source)], capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    (wheel,) = (tmp_path / "dist").glob("sb3_modt-*.whl")
    shipped = Path(__file__).resolve().parents[1] / "benchmarks" / "suites"
    prefix = tmp_path / "prefix"
    with zipfile.ZipFile(wheel) as archive:
        names = {Path(name).name: name for name in archive.namelist() if "/data/share/sb3-modt/suites/" in name}
        assert set(names) == {p.name for p in shipped.glob("*.yml")} and "quick.yml" in names
        for name, member in names.items():  # what pip puts under <prefix>/share
            (prefix / "share" / "sb3-modt" / "suites").mkdir(parents=True, exist_ok=True)
            (prefix / "share" / "sb3-modt" / "suites" / name).write_bytes(archive.read(member))
    # An installed package: no checkout beside it, run from a folder without benchmarks/.
    monkeypatch.setattr(suite_module, "SUITES_DIR", tmp_path / "no-checkout")
    monkeypatch.setattr(sys, "prefix", str(prefix))
    monkeypatch.chdir(tmp_path)
    found = suite_module.find_suite("quick")
    assert found == prefix / "share" / "sb3-modt" / "suites" / "quick.yml"
    assert suite_module.load_suite("quick").name == "quick"
    with pytest.raises(suite_module.SuiteError, match=r"known suites: \['d4rl', .*'mini'"):
        suite_module.find_suite("no-such-suite")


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


def test_the_ray_backend_refuses_a_gpu_request_on_a_cluster_without_gpus(
    tiny_data: dict, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """A run asking for a GPU waited forever on a CPU-only Ray instance; it is refused before submitting."""
    ray = pytest.importorskip("ray")
    from sb3_modt.benchmark.runner import RayResourceError
    from sb3_modt.cli import main as cli

    suite = parse_suite(dict(tiny_data, ablations={}, attention=None, resources={"gpus_per_run": 0.25}))
    ray.init(num_cpus=1, num_gpus=0, include_dashboard=False, log_to_driver=False)
    try:
        with pytest.raises(RayResourceError, match=r"no node with 0\.25 GPU\(s\) .* pass --gpus-per-run 0"):
            run_suite(suite, tmp_path, backend="ray", progress=False)
        greedy = parse_suite(dict(tiny_data, ablations={}, attention=None, resources={"cpus_per_run": 4}))
        with pytest.raises(RayResourceError, match=r"no node with 4 CPU\(s\) \(at most 1 .* pass --cpus-per-run 1"):
            run_suite(greedy, tmp_path, backend="ray", progress=False)
        assert not (tmp_path / "results.jsonl").exists() or not ResultsFile(tmp_path / "results.jsonl").rows()
    finally:
        ray.shutdown()
    # The command line sets the request per run.
    suite_file = tmp_path / "gpu.yml"
    suite_file.write_text(yaml.safe_dump(dict(tiny_data, resources={"cpus_per_run": 1, "gpus_per_run": 0.25})))
    out = ["--out", str(tmp_path / "out"), "--dry-run"]
    ray_plan = [*out, "--backend", "ray", "--gpus-per-run", "0", "--cpus-per-run", "2"]
    assert cli(["benchmark", str(suite_file), *ray_plan]) == 0
    printed = capsys.readouterr().out
    assert "ray backend: one task per run, 2 CPU(s) and 0 GPU(s) each, 2 torch thread(s)" in printed
    assert "local backend" not in printed  # the plan of the backend asked for
    assert cli(["benchmark", str(suite_file), *ray_plan, "--threads", "1"]) == 0
    assert "0 GPU(s) each, 1 torch thread(s)" in capsys.readouterr().out
    assert cli(["benchmark", str(suite_file), *out, "--gpus-per-run", "-1"]) == 2
    assert "--gpus-per-run: must be >= 0, got -1" in capsys.readouterr().err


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


def test_budgets_evaluate_one_training_at_each_budget_without_changing_it(tiny_data: dict, tmp_path: Path) -> None:
    data = {**tiny_data, "seeds": 1, "updates": 6, "budgets": [2, 6], "ablations": {}, "attention": None}
    data["datasets"] = tiny_data["datasets"][:1]
    budgeted = parse_suite(data)
    plain = parse_suite({**data, "budgets": None})
    assert budgeted.runs()[0].key != plain.runs()[0].key  # a budgeted row holds more than a plain one
    run_suite(budgeted, tmp_path / "b", workers=1, threads=1, progress=False)
    run_suite(plain, tmp_path / "p", workers=1, threads=1, progress=False)
    budget_rows = {r["algorithm"]: r for r in ResultsFile(tmp_path / "b" / "results.jsonl").rows()}
    plain_rows = {r["algorithm"]: r for r in ResultsFile(tmp_path / "p" / "results.jsonl").rows()}
    for algorithm, row in budget_rows.items():
        assert row["status"] == "ok", row.get("error")
        assert [entry["updates"] for entry in row["budget_scores"]] == [2, 6]
        last = row["budget_scores"][-1]
        assert row["return_mean"] == last["return_mean"] and row["normalized_mean"] == last["normalized_mean"]
        # The evaluation after 2 updates does not disturb the training: the final score is a plain run's.
        assert last["return_mean"] == pytest.approx(plain_rows[algorithm]["return_mean"], rel=1e-6)
        assert row["budget_scores"][0]["train_time_s"] < last["train_time_s"]
    written = render_suite(budgeted, tmp_path / "b", reps=100)
    for name in ("table_2.md", "table_6.md", "budgets.md", "budgets.csv", "budget_curve.png"):
        assert name in written and written[name].is_file(), name
    report = (tmp_path / "b" / "report.md").read_text()
    assert "2 updates" in report and "IQM - IQM(DT)" in report
    budgets = (tmp_path / "b" / "budgets.md").read_text()
    assert "| datasets | 1 | 1 |" in budgets and SINGLE_RUN_NOTE in budgets  # one seed: no spread


@pytest.mark.parametrize("budgets", [[3, 6], None], ids=["budgets", "plain"])
def test_a_stopped_run_resumes_at_its_last_save_and_gives_the_uninterrupted_row(
    budgets: list[int] | None,
    tiny_data: dict,
    tmp_path: Path,
    monkeypatch: pytest.MonkeyPatch,
    caplog: pytest.LogCaptureFixture,
) -> None:
    from sb3_modt.benchmark import runner

    monkeypatch.setattr(runner, "CHECKPOINT_EVERY", 2)  # saves after 2, 3 (a budget) and 4 updates
    data = {**tiny_data, "seeds": 1, "updates": 6, "budgets": budgets, "ablations": {}, "attention": None}
    suite = parse_suite({**data, "datasets": tiny_data["datasets"][:1]})
    run_suite(suite, tmp_path / "whole", workers=1, threads=1, progress=False)
    whole = {r["algorithm"]: r for r in ResultsFile(tmp_path / "whole" / "results.jsonl").rows()}

    saved_at, save = [], runner.RunCheckpoint.save

    def save_then_stop_at_4(self, model, state) -> None:
        save(self, model, state)
        saved_at.append(model.num_timesteps)
        if model.num_timesteps == 4:
            raise KeyboardInterrupt  # the harness stopped right after a save between two budgets

    monkeypatch.setattr(runner.RunCheckpoint, "save", save_then_stop_at_4)
    with pytest.raises(KeyboardInterrupt):
        run_suite(suite, tmp_path / "parts", workers=1, threads=1, progress=False)
    assert saved_at == ([2, 3, 4] if budgets else [2, 4]) and not (tmp_path / "parts" / "results.jsonl").exists()
    folder = tmp_path / "parts" / "runs" / "checkpoints"
    assert len(list(folder.glob("*.zip"))) == len(list(folder.glob("*.json"))) == 1
    monkeypatch.setattr(runner.RunCheckpoint, "save", save)
    with caplog.at_level("INFO", logger=runner.__name__):
        run_suite(suite, tmp_path / "parts", workers=1, threads=1, progress=False)
    assert "syn-0/DT/default/seed0: resuming at update 4 of 6" in caplog.messages
    parts = {r["algorithm"]: r for r in ResultsFile(tmp_path / "parts" / "results.jsonl").rows()}
    assert not any(folder.iterdir())  # finished runs leave no checkpoint
    assert parts["DT"]["resumed_at"] == [4] and "resumed_at" not in parts["MO-TRDT"]  # DT ran first
    for algorithm, row in parts.items():
        assert row["status"] == "ok", row.get("error")
        assert row["return_mean"] == whole[algorithm]["return_mean"]
        assert row.get("grad_norms") == whole[algorithm].get("grad_norms")
        for ours, theirs in zip(row.get("budget_scores", []), whole[algorithm].get("budget_scores", []), strict=True):
            assert (ours["updates"], ours["return_mean"]) == (theirs["updates"], theirs["return_mean"])
            assert ours.get("grad_norms") == theirs.get("grad_norms")
        assert row["cpu_time_s"] > row["train_time_s"] > 0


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


def test_a_run_finished_by_another_harness_since_the_plan_is_not_trained_again(tiny_data: dict, tmp_path: Path) -> None:
    from sb3_modt.benchmark.claims import RunClaim
    from sb3_modt.benchmark.runner import run_one

    data = {**tiny_data, "seeds": 1, "updates": 2, "ablations": {}, "attention": None}
    (run, *_) = parse_suite({**data, "datasets": tiny_data["datasets"][:1]}).main_runs()
    ResultsFile(tmp_path / "results.jsonl").append({"key": run.key, "status": "ok", "normalized_mean": 1.0})
    row = run_one(run, tmp_path)
    assert row["status"] == "skipped" and row["holder"] == {"finished": True} and "train_time_s" not in row
    assert not RunClaim(tmp_path, run).path.exists()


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


def test_budgets_must_ascend_and_end_at_the_updates(tiny_data: dict) -> None:
    with pytest.raises(SuiteError, match="budgets: expected distinct update counts in ascending order"):
        parse_suite({**tiny_data, "budgets": [5, 2]})
    with pytest.raises(SuiteError, match=r"the last budget \(4\) must equal updates \(5\)"):
        parse_suite({**tiny_data, "budgets": [2, 4]})
    without_updates = {key: value for key, value in tiny_data.items() if key != "updates"}
    suite = parse_suite({**without_updates, "budgets": [2, 4]})
    assert suite.updates == 4 and suite.with_overrides(updates=3).budgets == [2, 3]


def test_mini9_suite_is_the_papers_grid_on_embedded_data_at_three_budgets() -> None:
    suite = load_suite("mini9")
    envs = {name.split("-")[0] for name in (d.name for d in suite.datasets)}
    assert envs == {"hopper", "walker2d", "halfcheetah"} and len(suite.datasets) == 9
    assert set(suite.algorithms) == {"BC", "10%BC", "DT", "ODT-O", "MO-DT", "MO-TRDT"}
    assert len(suite.seeds) >= 5 and len(suite.budgets) >= 3 and suite.eval_episodes >= 20
    assert all(run.budgets == tuple(suite.budgets) for run in suite.runs())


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


def test_a_dataset_subset_runs_the_same_runs_under_the_same_keys(tiny_data: dict) -> None:
    suite = parse_suite(tiny_data)
    subset = suite.with_overrides(datasets=["syn-1"])
    assert [d.name for d in subset.datasets] == ["syn-1"] and subset.attention is None  # its dataset left out
    assert {r.key for r in subset.runs()} <= {r.key for r in suite.runs()}
    assert {r.dataset.name for r in subset.runs()} == {"syn-1"}
    with pytest.raises(SuiteError, match=r"--datasets: \['nope'\] are not datasets of suite tiny"):
        suite.with_overrides(datasets=["nope"])


def test_a_dataset_made_again_under_the_same_name_gets_new_run_keys(tiny_data: dict, tmp_path: Path) -> None:
    path = write_synthetic(tmp_path / "again.npz", seed=0)
    data = {**tiny_data, "datasets": [{"name": "again", "source": str(path), "env_id": "Hopper-v5"}], "attention": None}
    before = {r.key for r in parse_suite(data).runs()}
    assert before == {r.key for r in parse_suite(data).runs()}  # stable while the file is the same
    write_synthetic(path, seed=1)  # the same name and path, other data
    assert before.isdisjoint({r.key for r in parse_suite(data).runs()})


def test_only_runs_the_named_parts_of_a_suite(
    tiny_data: dict, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """``--only n_bins`` adds one ablation to a results folder; the main table's runs it shares are not trained
    twice, and a name that is not a part of the suite is an error that lists the parts."""
    from sb3_modt.cli import main as cli

    data = {**tiny_data, "seeds": 1, "attention": None}
    suite = parse_suite(data)
    assert suite.parts() == ["main", "n_bins"]
    assert [r.key for r in suite.runs(only=["main"])] == [r.key for r in suite.runs(ablations=False)]
    assert {r.key for r in suite.runs(only=["n_bins", "main"])} == {r.key for r in suite.runs()}
    counts = run_suite(suite, tmp_path / "out", workers=1, threads=1, progress=False, only=["n_bins"])
    assert counts == {"total": 4, "skipped": 0, "ok": 4, "failed": 0}
    rows = ResultsFile(tmp_path / "out" / "results.jsonl").rows()
    assert {(row["dataset"], row["setting"]) for row in rows} == {
        (d["name"], f"n_bins/{b}") for d in tiny_data["datasets"] for b in ("b=3", "b=2")
    }
    # b=3 is MO-TRDT's default: the main table finds those two runs done and trains only the other two
    counts = run_suite(suite, tmp_path / "out", workers=1, threads=1, progress=False, only=["main"])
    assert counts == {"total": 4, "skipped": 2, "ok": 2, "failed": 0}
    with pytest.raises(
        SuiteError, match=r"--only: \['nope'\] are not parts of suite tiny; its parts are \['main', 'n_bins'\]"
    ):
        suite.runs(only=["nope"])
    with pytest.raises(SuiteError, match=r"--only: \[\] selects nothing"):
        suite.runs(only=[])
    with pytest.raises(SuiteError, match="'main' names the main table"):
        parse_suite({**data, "ablations": {"main": tiny_data["ablations"]["n_bins"]}})

    suite_file = tmp_path / "tiny.yml"
    suite_file.write_text(yaml.safe_dump(data))
    dry = ["benchmark", str(suite_file), "--out", str(tmp_path / "fresh"), "--dry-run"]
    assert cli([*dry, "--only", "n_bins"]) == 0
    listed = capsys.readouterr().out
    assert "4 of 4 run(s) pending" in listed and "/DT/" not in listed and "/default/" not in listed
    assert cli([*dry, "--only", "main", "--no-ablations"]) == 2
    assert "--only and --no-ablations: give one" in capsys.readouterr().err
    assert cli([*dry, "--only", "nope"]) == 2
    assert "its parts are ['main', 'n_bins']" in capsys.readouterr().err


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

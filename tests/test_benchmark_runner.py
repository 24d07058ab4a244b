"""The benchmark runner (sb3_modt/benchmark/runner.py): both backends, resume, failures, stops and budgets."""

from __future__ import annotations

from pathlib import Path

import pytest
import yaml

# Shared fixtures: pytest finds them by name in this module; the redundant alias marks the import as used.
from benchmark_helpers import tiny_data as tiny_data

from sb3_modt.benchmark import ResultsFile, parse_suite, render_suite, run_suite
from sb3_modt.benchmark.statistics import SINGLE_RUN_NOTE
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


def test_a_run_finished_by_another_harness_since_the_plan_is_not_trained_again(tiny_data: dict, tmp_path: Path) -> None:
    from sb3_modt.benchmark.claims import RunClaim
    from sb3_modt.benchmark.runner import run_one

    data = {**tiny_data, "seeds": 1, "updates": 2, "ablations": {}, "attention": None}
    (run, *_) = parse_suite({**data, "datasets": tiny_data["datasets"][:1]}).main_runs()
    ResultsFile(tmp_path / "results.jsonl").append({"key": run.key, "status": "ok", "normalized_mean": 1.0})
    row = run_one(run, tmp_path)
    assert row["status"] == "skipped" and row["holder"] == {"finished": True} and "train_time_s" not in row
    assert not RunClaim(tmp_path, run).path.exists()

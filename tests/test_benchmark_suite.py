"""Benchmark suites (sb3_modt/benchmark/suite.py): the committed files, validation, run keys and run selections."""

from __future__ import annotations

import shutil
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

# Shared fixtures: pytest finds them by name in this module; the redundant alias marks the import as used.
from benchmark_helpers import tiny_data as tiny_data
from benchmark_helpers import write_synthetic

from sb3_modt.benchmark import ResultsFile, parse_suite, run_suite
from sb3_modt.benchmark.suite import SuiteError, load_suite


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


def test_overrides_change_the_run_keys(tiny_data: dict) -> None:
    suite = parse_suite(tiny_data)
    longer = suite.with_overrides(seeds=1, updates=7, eval_episodes=2)
    assert longer.seeds == [0] and all(run.updates == 7 and run.eval_episodes == 2 for run in longer.runs())
    assert not {run.key for run in longer.runs()} & {run.key for run in suite.runs()}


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

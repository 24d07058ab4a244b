"""benchmarks/studies/target30.py: issue 30's hopper-medium-expert gate per configuration."""

from __future__ import annotations

import importlib.util
import json
import sys
from pathlib import Path

import pytest

SCRIPT = Path(__file__).resolve().parents[1] / "benchmarks" / "studies" / "target30.py"


def _script():
    spec = importlib.util.spec_from_file_location("target30", SCRIPT)
    module = importlib.util.module_from_spec(spec)  # type: ignore[arg-type]
    sys.modules["target30"] = module  # its dataclass looks its module up
    spec.loader.exec_module(module)  # type: ignore[union-attr]
    return module


def test_the_verdicts_follow_the_gate() -> None:
    script = _script()
    make = script.Configuration
    assert make("MODT", scores={0: 108.0, 4: 33.9}).verdict() == "out: seed 4 33.9"  # one seed decides
    assert make("MODT", scores={0: 95.6}).verdict() == "open"
    assert make("MODT", scores=dict.fromkeys(range(5), 90.0)).verdict() == "out: mean 90.0"
    assert make("MODT", scores={0: 81.0, 1: 110.0, 2: 110.0, 3: 110.0, 4: 110.0}).verdict() == "meets"
    assert make("MODT").verdict() == "no runs"


def test_a_reused_row_is_one_configuration_with_its_source() -> None:
    """screen30's init/chen runs are mini9's rows of the paper's sum copied by key: one configuration, each seed
    once; mini9's main MO-DT column is MODT's default, the `detached` rows."""
    script = _script()
    configurations = script.gather(["mini9", "screen30"])
    linear = [c for c in configurations if "mini9: aux_gradient/linear (paper)" in c.labels and c.class_name == "MODT"]
    assert len(linear) == 1 and "screen30: init/chen" in linear[0].labels
    assert sorted(linear[0].scores) == [0, 1, 2, 3, 4]
    default = next(c for c in configurations if "mini9: MO-DT" in c.labels)
    assert "mini9: aux_gradient/detached" in default.labels and "screen30: init/chen" not in default.labels
    odto = next(c for c in configurations if "mini9: ODT-O" in c.labels)
    assert odto.verdict() == "meets"  # mini9's ODT-O: 106.6 to 108.6 on its five seeds


def _fake_results(tmp_path: Path, shift: float, pairs: set[tuple[str, int]] | None) -> Path:
    """mini9's ODT-O and DT rows, and MO-DT / detached rows that are ODT-O's scores plus ``shift`` on ``pairs``
    (every pair when None)."""
    from screen_compare import rows_by_key

    from sb3_modt.benchmark.suite import load_suite

    suite = load_suite("mini9")
    real = rows_by_key(Path(__file__).resolve().parents[1] / "benchmarks" / "results" / "mini9" / "results.jsonl")
    main = {(r.dataset.name, r.algorithm, r.seed): r for r in suite.main_runs()}
    lines = [real[r.key] for r in main.values() if r.algorithm in ("ODT-O", "DT")]
    ablation = next(a for a in suite.ablations if a.name == "aux_gradient")
    for run in suite.ablation_runs(ablation):
        if run.algorithm != "MO-DT" or run.setting != "aux_gradient/detached":
            continue
        if pairs is not None and (run.dataset.name, run.seed) not in pairs:
            continue
        odto = real[main[(run.dataset.name, "ODT-O", run.seed)].key]
        score = odto["normalized_mean"] + shift
        lines.append({**odto, "key": run.key, "algorithm": "MO-DT", "setting": run.setting, "normalized_mean": score,
                      "budget_scores": [{"updates": 5000, "normalized_mean": score}]})  # fmt: skip
    path = tmp_path / "results.jsonl"
    path.write_text("".join(json.dumps(line) + "\n" for line in lines))
    return path


def test_the_whole_target_compares_a_partial_column_on_its_own_pairs(tmp_path: Path) -> None:
    """Two points above ODT-O on three (dataset, seed) pairs: +2.0 exactly against ODT-O on those pairs (not on
    its 45 runs), and open while runs are missing."""
    script = _script()
    pairs = {("hopper-medium-expert-mini", 0), ("hopper-medium-expert-mini", 1), ("walker2d-medium-mini", 0)}
    target = script.whole_target(results=_fake_results(tmp_path, 2.0, pairs), reps=200)
    detached = next(t for t in target if t.column == "MO-DT / detached")
    assert (detached.runs, detached.expected, detached.datasets) == (3, 45, 2)
    assert abs(detached.differences["ODT-O"][0] - 2.0) < 1e-9
    assert detached.verdict() == "open"
    assert next(t for t in target if t.column == "MO-TRDT / detached").verdict() == "no runs"


def test_the_whole_target_rules_out_a_finished_column_below_odt_o(tmp_path: Path) -> None:
    script = _script()
    target = script.whole_target(results=_fake_results(tmp_path, -1.0, None), reps=200)
    detached = next(t for t in target if t.column == "MO-DT / detached")
    assert detached.runs == detached.expected == 45
    assert abs(detached.differences["ODT-O"][0] + 1.0) < 1e-9
    assert detached.verdict() == "out: ODT-O -1.0"
    header, rows = script.whole_table(target)
    assert header[4].startswith("IQM - IQM(ODT-O)") and rows[1][-1] == "out: ODT-O -1.0"


def test_the_whole_target_on_chosen_seeds_counts_their_runs_and_stays_open(tmp_path: Path) -> None:
    script = _script()
    target = script.whole_target(results=_fake_results(tmp_path, -1.0, None), reps=200, seeds={0})
    detached = next(t for t in target if t.column == "MO-DT / detached")
    assert (detached.runs, detached.datasets) == (9, 9)  # seed 0 on each dataset, of the column's 45
    assert abs(detached.differences["ODT-O"][0] + 1.0) < 1e-9
    assert detached.verdict() == "open (so far below ODT-O -1.0)"


def test_an_ablation_column_is_a_baseline_and_dt_s_must_be_beaten(tmp_path: Path) -> None:
    """The strongest DT (dt_init's GPT-2 column) as a baseline: read from the ablation's rows on the column's own
    pairs, and a DT baseline not beaten rules the column out even where ODT-O is beaten."""
    from sb3_modt.benchmark.suite import load_suite

    script = _script()
    path = _fake_results(tmp_path, 2.0, None)
    suite = load_suite("mini9")
    lines = [json.loads(line) for line in path.read_text().splitlines()]
    odto = {(r["dataset"], r["seed"]): r for r in lines if r["algorithm"] == "ODT-O"}
    ablation = next(a for a in suite.ablations if a.name == "dt_init")
    for run in suite.ablation_runs(ablation):
        if run.setting.endswith("GPT-2's"):  # three points above ODT-O: one above MO-DT / detached
            score = odto[(run.dataset.name, run.seed)]["normalized_mean"] + 3.0
            lines.append({**odto[(run.dataset.name, run.seed)], "key": run.key, "algorithm": "DT",
                          "setting": run.setting, "normalized_mean": score,
                          "budget_scores": [{"updates": 5000, "normalized_mean": score}]})  # fmt: skip
    path.write_text("".join(json.dumps(line) + "\n" for line in lines))
    target = script.whole_target(results=path, reps=200, baselines=("ODT-O", "dt_init:DT / GPT-2's"))
    detached = next(t for t in target if t.column == "MO-DT / detached")
    assert abs(detached.differences["ODT-O"][0] - 2.0) < 1e-9
    assert abs(detached.differences["DT / GPT-2's"][0] + 1.0) < 1e-9
    assert detached.verdict() == "out: DT / GPT-2's -1.0"
    with pytest.raises(SystemExit, match=r"nobody's.*DT / GPT-2's"):
        script.whole_target(results=path, reps=200, baselines=("dt_init:DT / nobody's",))
    with pytest.raises(SystemExit, match="no ablation 'dt_nothing'"):
        script.whole_target(results=path, reps=200, baselines=("dt_nothing:DT / GPT-2's",))

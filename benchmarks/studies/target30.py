"""Issue 30's hopper-medium-expert gate, checked for every configuration measured there so far.

Issue 30's target asks, after 5,000 updates over mini9 (5 seeds), for MO-DT and MO-TRDT at or above
ODT-O's IQM, above DT's, and on hopper-medium-expert-mini a mean of at least 95 with no seed below 80.
The last part is necessary for the whole, and it is the cheapest to test: one seed below 80 on that
dataset rules a configuration out before it is run on the other eight. This script gathers every run on
hopper-medium-expert-mini of the suites named (their main tables and ablations; a run two parts share is
one configuration), groups them by configuration (class and keywords, whatever their label), and prints
per configuration the score of each seed at the last budget, the mean, the worst seed and the verdict
(a run copied from one suite into another by its key is the same run; costs per update are
``benchmarks/performance/aux_gradient_cost.py``'s, measured side by side, not the studies' loaded ones):

- ``meets``: at least 5 seeds, mean >= 95 and no seed below 80;
- ``out: seed s 33.9``: a seed below 80 (decided whatever the number of seeds);
- ``out: mean 90.1``: 5 seeds or more, none below 80, mean below 95;
- ``open``: fewer than 5 seeds, none below 80 yet.

The whole target (``--whole``) is read from one ablation of mini9 (by default ``aux_gradient``, the remedy
that meets the gate, beside the paper's linear rule): per column, IQM over the runs finished so far,
IQM - IQM(ODT-O) and IQM - IQM(DT) with 95% stratified-bootstrap CIs, each baseline taken from mini9's
main table on the same (dataset, seed) pairs only (so a half-finished column is compared like with like),
the hopper-medium-expert gate, and the verdict: ``meets`` when every run is finished, both differences
are at or above 0 (DT's above) and the gate is met; ``open`` while runs are missing and nothing failed.

    python benchmarks/studies/target30.py                       # mini9 and screen30
    python benchmarks/studies/target30.py --markdown
    python benchmarks/studies/target30.py --whole --markdown    # mini9's aux_gradient ablation
    python benchmarks/studies/target30.py --whole --markdown --baselines "ODT-O,DT,dt_init:DT / GPT-2's"
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
from dataclasses import dataclass, field
from pathlib import Path

import pandas as pd

from sb3_modt.benchmark.report import ablation_rows
from sb3_modt.benchmark.statistics import interquartile_mean, iqm_difference
from sb3_modt.benchmark.suite import Run, load_suite
from sb3_modt.benchmark.tables import label_runs, load_results

sys.path.insert(0, str(Path(__file__).resolve().parent))
from screen_compare import rows_by_key

ROOT = Path(__file__).resolve().parents[2]
DATASET = "hopper-medium-expert-mini"
GATE_MEAN, GATE_WORST, GATE_SEEDS = 95.0, 80.0, 5


@dataclass
class Configuration:
    """One class with one set of keywords on the dataset, and the finished runs of it by seed."""

    class_name: str
    labels: list[str] = field(default_factory=list)
    scores: dict[int, float] = field(default_factory=dict)

    def verdict(self) -> str:
        if not self.scores:
            return "no runs"
        worst_seed = min(self.scores, key=self.scores.__getitem__)
        if self.scores[worst_seed] < GATE_WORST:
            return f"out: seed {worst_seed} {self.scores[worst_seed]:.1f}"
        if len(self.scores) < GATE_SEEDS:
            return "open"
        mean = statistics.fmean(self.scores.values())
        return "meets" if mean >= GATE_MEAN else f"out: mean {mean:.1f}"


def _labelled_runs(suite_name: str) -> list[tuple[str, Run]]:
    """Every run of the suite on :data:`DATASET` with its label, ``suite: part/setting``."""
    suite = load_suite(suite_name)
    runs = [("main", run) for run in suite.main_runs()]
    runs += [(ablation.name, run) for ablation in suite.ablations for run in suite.ablation_runs(ablation)]
    return [
        (f"{suite_name}: {run.algorithm if part == 'main' else run.setting}", run)
        for part, run in runs
        if run.dataset.name == DATASET
    ]


def gather(suite_names: list[str]) -> list[Configuration]:
    """The configurations run on :data:`DATASET` in ``suite_names``, in the order first met."""
    by_settings: dict[str, Configuration] = {}  # class and keywords -> configuration
    by_key: dict[str, Configuration] = {}  # run key -> configuration (a reused row joins its source's)
    configurations: list[Configuration] = []
    for suite_name in suite_names:
        path = ROOT / "benchmarks" / "results" / suite_name / "results.jsonl"
        rows = rows_by_key(path) if path.exists() else {}
        for label, run in _labelled_runs(suite_name):
            identity = json.dumps([run.class_name, run.kwargs], sort_keys=True, default=str)
            configuration = by_key.get(run.key) or by_settings.get(identity)
            if configuration is None:
                configuration = Configuration(run.class_name)
                configurations.append(configuration)
            by_settings[identity] = by_key[run.key] = configuration
            if label not in configuration.labels:
                configuration.labels.append(label)
            row = rows.get(run.key)
            if row is None or run.seed in configuration.scores:
                continue
            last = (row.get("budget_scores") or [row])[-1]
            configuration.scores[run.seed] = float(last["normalized_mean"])
    return configurations


def table(configurations: list[Configuration]) -> tuple[list[str], list[list[str]]]:
    header = ["configuration", "class", "seeds: score", "mean", "worst", "verdict"]
    rows = []
    for c in configurations:
        if not c.scores:
            continue
        seeds = ", ".join(f"{seed}: {score:.1f}" for seed, score in sorted(c.scores.items()))
        rows.append([
            "; ".join(c.labels), c.class_name, seeds, f"{statistics.fmean(c.scores.values()):.1f}",
            f"{min(c.scores.values()):.1f}", c.verdict(),
        ])  # fmt: skip
    return header, rows


@dataclass
class TargetRow:
    """Issue 30's whole target for one column of the ablation: ``differences`` maps a baseline to
    ``(IQM - IQM(baseline), CI low, CI high)`` on the column's own (dataset, seed) pairs."""

    column: str
    runs: int
    expected: int
    datasets: int
    iqm: float = float("nan")
    differences: dict[str, tuple[float, float, float]] = field(default_factory=dict)
    gate: Configuration | None = None

    def verdict(self) -> str:
        if not self.runs:
            return "no runs"
        gate = self.gate.verdict() if self.gate is not None else "no runs"
        if gate.startswith("out"):
            return f"out: gate {gate[5:]}"
        # DT's baselines (Chen's in the main table, an ablation's "DT / ..." column) must be beaten, ODT-O's matched
        below = [
            f"{name} {d[0]:+.1f}"
            for name, d in self.differences.items()
            if d[0] < 0 or (name.startswith("DT") and d[0] <= 0)
        ]
        if self.runs < self.expected or gate == "open":
            return "open" + (f" (so far below {', '.join(below)})" if below else "")
        if below:
            return f"out: {', '.join(below)}"
        return "meets" if gate == "meets" else f"out: gate {gate}"


def _ablation(suite, name: str):
    """The suite's ablation ``name``; an unknown name exits with the names there are."""
    ablation = next((a for a in suite.ablations if a.name == name), None)
    if ablation is None:
        raise SystemExit(f"{suite.name} has no ablation {name!r}: {[a.name for a in suite.ablations]}")
    return ablation


def _ablation_baseline(frame: pd.DataFrame, suite, spec: str) -> pd.DataFrame:
    """The rows of the baseline ``"<ablation>:<column>"`` (e.g. ``"dt_init:DT / GPT-2's"``, the strongest DT),
    labelled by the column's name."""
    name, column = spec.split(":", 1)
    ablation = _ablation(suite, name)
    rows, columns, _ = ablation_rows(label_runs(frame, suite.ablation_runs(ablation)), suite, ablation)
    if column not in columns:
        raise SystemExit(f"baseline {spec!r}: ablation {name!r} has no column {column!r}: {columns}")
    return rows[rows["column"] == column]


def whole_target(
    suite_name: str = "mini9",
    ablation_name: str = "aux_gradient",
    baselines: tuple[str, ...] = ("ODT-O", "DT"),
    results: Path | None = None,
    reps: int = 5000,
    seeds: set[int] | None = None,
) -> list[TargetRow]:
    """The whole target for each column of ``ablation_name`` (see the module's docstring); with ``seeds``,
    on those seeds' runs alone (while a column is running, its first seeds weigh every dataset alike)."""
    suite = load_suite(suite_name)
    frame = load_results(results or ROOT / "benchmarks" / "results" / suite_name / "results.jsonl")
    ablation = _ablation(suite, ablation_name)
    rows, columns, datasets = ablation_rows(label_runs(frame, suite.ablation_runs(ablation)), suite, ablation)
    main = label_runs(frame, suite.main_runs())
    main = main[main["algorithm"].isin(baselines)].assign(column=lambda f: f["algorithm"])
    main = pd.concat([main, *(_ablation_baseline(frame, suite, b) for b in baselines if ":" in b)], ignore_index=True)
    baselines = tuple(b.split(":", 1)[-1] for b in baselines)
    expected = len(suite.ablation_runs(ablation)) // max(len(columns), 1)
    if seeds is not None:  # the verdicts stay open: the column's other seeds are still to count
        rows, main = rows[rows["seed"].isin(seeds)], main[main["seed"].isin(seeds)]
    target = []
    for column in columns:
        own = rows[(rows["column"] == column) & rows["normalized_mean"].notna()]
        row = TargetRow(column, len(own), expected, own["dataset"].nunique())
        target.append(row)
        if own.empty:
            continue
        row.iqm = float(interquartile_mean(own["normalized_mean"].to_numpy(dtype=float)))
        pairs = set(zip(own["dataset"], own["seed"]))
        same_pairs = main[[pair in pairs for pair in zip(main["dataset"], main["seed"])]]
        present = [d for d in datasets if d in set(own["dataset"])]
        both = pd.concat([own, same_pairs], ignore_index=True)
        for baseline in baselines:
            difference = iqm_difference(both, baseline, [column], present, reps=reps, column="column")
            if column in difference.index:
                d = difference.loc[column]
                row.differences[baseline] = (float(d["difference"]), float(d["low"]), float(d["high"]))
        gate = own[own["dataset"] == DATASET]
        row.gate = Configuration(column, [column], dict(zip(gate["seed"], gate["normalized_mean"].astype(float))))
    return target


def whole_table(target: list[TargetRow]) -> tuple[list[str], list[list[str]]]:
    baselines = list(dict.fromkeys(name for row in target for name in row.differences))
    header = ["column", "runs", "datasets", "IQM", *(f"IQM - IQM({b}) [95% CI]" for b in baselines)]
    header += [f"{DATASET} mean / worst", "verdict"]
    rows = []
    for t in target:
        if not t.runs:
            rows.append([t.column, f"0 of {t.expected}", "0", "-", *("-" for _ in baselines), "-", t.verdict()])
            continue
        cells = [f"{d[0]:+.1f} [{d[1]:+.1f}, {d[2]:+.1f}]" if (d := t.differences.get(b)) else "-" for b in baselines]
        scores = t.gate.scores if t.gate is not None else {}
        gate = f"{statistics.fmean(scores.values()):.1f} / {min(scores.values()):.1f}" if scores else "-"
        rows.append([t.column, f"{t.runs} of {t.expected}", str(t.datasets), f"{t.iqm:.1f}", *cells, gate, t.verdict()])
    return header, rows


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("suites", nargs="*", default=["mini9", "screen30"], help="suites (benchmarks/results/<name>)")
    parser.add_argument("--markdown", action="store_true", help="print a Markdown table")
    parser.add_argument("--whole", action="store_true", help="the whole target over mini9's nine datasets")
    parser.add_argument("--ablation", default="aux_gradient", help="with --whole: the mini9 ablation to read")
    parser.add_argument(
        "--baselines",
        default="ODT-O,DT",
        help="with --whole: mini9 main-table columns, or an ablation's column as <ablation>:<column>, "
        'e.g. "ODT-O,DT,dt_init:DT / GPT-2\'s" (the strongest DT)',
    )
    parser.add_argument("--seeds", help="with --whole: only these seeds' runs, comma-separated (e.g. 0)")
    args = parser.parse_args(argv)
    if args.whole:
        seeds = None if args.seeds is None else {int(seed) for seed in args.seeds.split(",")}
        target = whole_target("mini9", args.ablation, tuple(args.baselines.split(",")), seeds=seeds)
        header, rows = whole_table(target)
    else:
        header, rows = table(gather(args.suites))
    if args.markdown:
        print("| " + " | ".join(header) + " |")
        print("|" + "---|" * len(header))
        for row in rows:
            print("| " + " | ".join(row) + " |")
    else:
        for row in [header, *rows]:
            print("  ".join(row))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

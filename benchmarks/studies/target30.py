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

    python benchmarks/studies/target30.py                       # mini9 and screen30
    python benchmarks/studies/target30.py --markdown
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
from dataclasses import dataclass, field
from pathlib import Path

from sb3_modt.benchmark.suite import Run, load_suite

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


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("suites", nargs="*", default=["mini9", "screen30"], help="suites (benchmarks/results/<name>)")
    parser.add_argument("--markdown", action="store_true", help="print a Markdown table")
    args = parser.parse_args(argv)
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

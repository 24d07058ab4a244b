"""Write a study's tables into its README, between its markers, from the committed results.

    python benchmarks/studies/readme_study.py mini9            # re-render benchmarks/results/mini9, then its README
    python benchmarks/studies/readme_study.py mini9 --check    # exit 1 if a block is not what the results give

The study block goes into the study's own README (``benchmarks/results/<suite>/README.md``) where it has
the markers, else into the repository's README; the glance, into the repository's README.

The block between ``<!-- study:<suite> -->`` and ``<!-- /study:<suite> -->`` holds the suite's status
(runs finished, machine, CPU time) and the seeds each dataset has so far; for a suite with budgets the
IQM of every algorithm at each budget with 95% stratified-bootstrap intervals, ``IQM - IQM(DT)`` per
budget, the paper-layout table at the largest budget and the budget curve; for another suite its
table. Where the README also has ``<!-- glance:<suite> -->`` markers (its summary near the top), the
script writes there the headline differences of a budgeted suite: MO-DT's and MO-TRDT's IQM minus DT's
and ODT-O's at the smallest and the largest budget, the same figures as the block's. Everything else
in the README (the reading of the numbers) is prose written by people; this script only keeps the
numbers true to ``results.jsonl``.
"""

from __future__ import annotations

import argparse
import shutil
import sys
import tempfile
from pathlib import Path

import pandas as pd

from sb3_modt.benchmark.budgets import at_budget, difference_cell
from sb3_modt.benchmark.report import _status, own_reference_returns, render_suite
from sb3_modt.benchmark.statistics import complete_datasets, fewest_runs
from sb3_modt.benchmark.suite import Suite, load_suite
from sb3_modt.benchmark.tables import TOTAL, label_runs, load_results, render_markdown, score_table
from sb3_modt.files import atomic_write_text

ROOT = Path(__file__).resolve().parents[2]

# A suite whose columns belong beside another study's: its datasets' rows of that budgeted suite at one
# budget (same data, evaluation and machine) join its table, so that one table compares them all.
BESIDE = {"mini_baselines": ("mini9", 5000)}


def _seeds(suite: Suite, frame: pd.DataFrame) -> str:
    """``dataset: n seeds`` for every dataset, counting the seeds every algorithm has finished there."""
    main = label_runs(frame, suite.main_runs())
    parts = [
        f"{d.name.removesuffix('-mini')} {fewest_runs(main, [d.name], list(suite.algorithms))}" for d in suite.datasets
    ]
    return "Seeds every algorithm has finished, per dataset: " + ", ".join(parts) + "."


def beside_table(suite: Suite, frame: pd.DataFrame, other_name: str, updates: int) -> str:
    """``suite``'s main runs and ``other_name``'s after ``updates`` updates, on ``suite``'s datasets, in one
    paper-layout table (the other suite's committed rows, ``benchmarks/results/<other_name>``)."""
    other = load_suite(other_name)
    other_rows = label_runs(
        load_results(ROOT / "benchmarks" / "results" / other.name / "results.jsonl"), other.main_runs()
    )
    datasets = [d.name for d in suite.datasets]
    joined = pd.concat(
        [at_budget(other_rows, updates), label_runs(frame, suite.main_runs())], ignore_index=True, join="inner"
    )
    table = score_table(joined, datasets, [*other.algorithms, *suite.algorithms])
    return render_markdown(table)


def raw_returns_table(suite: Suite, frame: pd.DataFrame, updates: int) -> str:
    """The main runs' raw episode returns after ``updates`` updates (mean ± std over seeds, the best of each row in
    bold), with the mean episode return of each dataset's own episodes (its behaviour) in a ``data`` column: the
    table of a suite scored on its datasets' own scale, where no D4RL normalization exists."""
    from sb3_modt.data import load_dataset

    datasets = [d.name for d in suite.datasets]
    rows = at_budget(label_runs(frame, suite.main_runs()), updates)
    table = score_table(rows, datasets, list(suite.algorithms), value="return_mean")
    table = type(table)(*(part.drop(index=TOTAL) for part in (table.mean, table.std, table.count)))
    behaviour = {name: float(load_dataset(name).episode_returns.mean()) for name in datasets}
    digits = 3 if max(abs(v) for v in behaviour.values()) < 10 else 1
    lines = render_markdown(table, digits=digits).strip().splitlines()
    head, rule, body = lines[0], lines[1], lines[2:]
    out = [head.replace("| dataset |", "| dataset | data |", 1), rule.replace("|---|", "|---|---:|", 1)]
    for line, name in zip(body, datasets):
        out.append(line.replace(f"| {name} |", f"| {name} | {behaviour[name]:.{digits}f} |", 1))
    return "\n".join(out)


def block(suite: Suite, frame: pd.DataFrame, results: Path, relative: str) -> str:
    """The README block for ``suite`` from its rows ``frame`` and the rendered files in ``results``, which the
    README names ``relative`` (the committed folder, relative to the repository)."""
    suite_name = suite.name
    lines = [
        f"<!-- study:{suite_name} -->",
        f"<!-- written by `python benchmarks/studies/readme_study.py {suite_name}` from {relative}/results.jsonl -->",
        _status(frame, suite).strip(),
        "",
        _seeds(suite, frame),
        "",
    ]
    if suite.budgets:
        largest = max(suite.budgets)
        lines += [
            (results / "budgets.md").read_text().strip(),
            "",
            f"After {largest:,} updates (mean ± std over seeds; `{relative}/table_<updates>.md` has each budget):",
            "",
            (results / f"table_{largest}.md").read_text().strip(),
            "",
            f"![{suite_name}: score against training budget]({relative}/budget_curve.png)",
        ]
        if own_reference_returns(suite):
            lines += [
                "",
                f"Raw returns after {largest:,} updates (mean ± std over seeds; `data`: the mean return of the "
                "dataset's own episodes):",
                "",
                raw_returns_table(suite, frame, largest),
            ]
    else:
        lines.append((results / "table.md").read_text().strip())
    if suite.name in BESIDE:
        other_name, updates = BESIDE[suite.name]
        lines += [
            "",
            f"Beside `{other_name}`'s runs on the same datasets after {updates:,} updates (the same data, "
            "evaluation and machine; mean ± std over seeds, best of each row in bold):",
            "",
            beside_table(suite, frame, other_name, updates).strip(),
        ]
    lines.append(f"<!-- /study:{suite_name} -->")
    return "\n".join(lines)


# The glance table: these algorithms' differences to those baselines.
GLANCE_ALGORITHMS, GLANCE_BASELINES = ("MO-DT", "MO-TRDT"), ("DT", "ODT-O")


def runs_phrase(finished: int, planned: int) -> str:
    """How much of a study the glance counts: ``all 270 runs`` once every planned run is in, else
    ``251 of 270 runs so far``."""
    return f"all {planned:,} runs" if finished >= planned else f"{finished:,} of {planned:,} runs so far"


def glance(suite: Suite, frame: pd.DataFrame, results: Path) -> str:
    """The headline of a budgeted suite: ``IQM - IQM(baseline)`` [95% CI] of MO-DT and MO-TRDT against DT and
    ODT-O, at the smallest and the largest budget: the cells of the study block's difference tables, read
    from the ``differences.csv`` written beside them in ``results``; ``frame`` (the suite's rows) gives the
    runs and datasets counted."""
    algorithms = list(suite.algorithms)
    main = label_runs(frame, suite.main_runs())
    budgets = sorted({min(suite.budgets), max(suite.budgets)})
    datasets = [d.name for d in suite.datasets]
    shown = [a for a in GLANCE_ALGORITHMS if a in algorithms]
    differences = pd.read_csv(results / "differences.csv").set_index(["baseline", "algorithm", "updates"])
    lines = [
        f"<!-- glance:{suite.name} -->",
        f"<!-- written by `python benchmarks/studies/readme_study.py {suite.name}` -->",
        f"`{suite.name}`, {runs_phrase(len(main), len(suite.main_runs()))}; IQM over the "
        f"{len(complete_datasets(at_budget(main, budgets[-1]), datasets, algorithms))} datasets [95% CI]:",
        "",
        "| IQM - IQM(baseline) [95% CI] | " + " | ".join(shown) + " |",
        "|---|" + "---:|" * len(shown),
    ]
    for baseline in (b for b in GLANCE_BASELINES if b in algorithms):
        for updates in budgets:
            cells = [
                difference_cell(differences.loc[key], with_p=False) if key in differences.index else ""
                for key in ((baseline, algorithm, updates) for algorithm in shown)
            ]
            lines.append(f"| {baseline}, after {updates:,} updates | " + " | ".join(cells) + " |")
    lines.append(f"<!-- /glance:{suite.name} -->")
    return "\n".join(lines)


def replace_marked(readme: str, marker: str, text: str) -> str:
    """``readme`` with what lies between ``<!-- marker -->`` and ``<!-- /marker -->`` replaced by ``text``
    (which carries the markers)."""
    start, end = f"<!-- {marker} -->", f"<!-- /{marker} -->"
    if start not in readme or end not in readme:
        raise SystemExit(f"README.md: no {start} ... {end} markers to write between")
    head, rest = readme.split(start, 1)
    return head + text + rest.split(end, 1)[1]


def render_readme(readme: str, suite: Suite, results: Path, shown: str | None) -> str:
    """``readme`` with ``suite``'s block (unless ``shown`` is None: the block lives elsewhere), and its glance
    where the README has one, from ``results``; ``shown`` is how the README names the results folder."""
    frame = load_results(results / "results.jsonl")
    if shown is not None:
        readme = replace_block(readme, suite.name, block(suite, frame, results, shown))
    if suite.budgets and f"<!-- glance:{suite.name} -->" in readme:
        readme = replace_marked(readme, f"glance:{suite.name}", glance(suite, frame, results))
    return readme


def targets(suite: Suite, results: Path, readme: Path) -> dict[Path, str | None]:
    """Each file to write and how it names the results folder (None: only its glance): the study's own
    README when it has the study's markers, and ``readme`` (the repository's)."""
    own = results / "README.md"
    if own.is_file() and f"<!-- study:{suite.name} -->" in own.read_text():
        return {own: ".", readme: None}
    return {readme: str(results.relative_to(ROOT)) if results.is_relative_to(ROOT) else str(results)}


def replace_block(readme: str, suite_name: str, text: str) -> str:
    return replace_marked(readme, f"study:{suite_name}", text)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("suite")
    parser.add_argument("--results", type=Path, default=None, help="default benchmarks/results/<suite>")
    parser.add_argument("--readme", type=Path, default=ROOT / "README.md")
    parser.add_argument("--check", action="store_true", help="compare only; render into a temporary copy")
    args = parser.parse_args(argv)
    suite = load_suite(args.suite)
    results = (args.results or ROOT / "benchmarks" / "results" / suite.name).resolve()
    files = targets(suite, results, args.readme)
    if args.check:
        with tempfile.TemporaryDirectory() as folder:
            copy = Path(folder) / "results"
            shutil.copytree(results, copy)
            render_suite(suite, copy)
            stale = [path for path, shown in files.items() if render_readme(path.read_text(), suite, copy, shown)
                     != path.read_text()]  # fmt: skip
        for path in stale:
            print(f"{path}: the {suite.name} block differs from its results; run without --check")
        return 1 if stale else 0
    render_suite(suite, results)
    for path, shown in files.items():
        atomic_write_text(path, render_readme(path.read_text(), suite, results, shown))
        print(f"{path}: {suite.name} {'block' if shown else 'glance'} written from {results}/results.jsonl")
    return 0


if __name__ == "__main__":
    sys.exit(main())

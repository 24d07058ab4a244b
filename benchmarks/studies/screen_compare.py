"""A screening suite's runs beside a reference suite's runs of the same dataset, algorithm and seed.

Issue 30's screens (``screen30``, ``screen30_init``) change one thing against ``mini9`` (the
initialisation, or a rule for the auxiliary gradients) and keep mini9's settings, seeds and budgets; on
datasets where a run's score swings from one budget to the next, only seed-by-seed pairs compare. For
every finished screen run this prints its normalized score at each budget and the reference run's with
the same dataset, algorithm column and seed (the reference's main-table row), then per (dataset,
algorithm, setting) the mean over the paired seeds of the last budget and of the last two budgets (a
run that falls at the very end counts half), screen minus reference.

    python benchmarks/studies/screen_compare.py screen30 --against mini9
    python benchmarks/studies/screen_compare.py screen30_init --against mini9 --markdown
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from sb3_modt.benchmark.suite import load_suite

ROOT = Path(__file__).resolve().parents[2]


def rows_by_key(path: Path) -> dict[str, dict]:
    """A results file's finished rows by run key (the last row of a key wins, as the tables read them)."""
    rows: dict[str, dict] = {}
    for line in path.read_text().splitlines():
        if line.strip():
            row = json.loads(line)
            if row.get("status") == "ok":
                rows[row["key"]] = row
    return rows


def _scores(row: dict) -> list[float]:
    return [float(b["normalized_mean"]) for b in row.get("budget_scores") or [row]]


def compare(screen: str, against: str) -> tuple[list[list[str]], list[list[str]]]:
    """Per-run pairs and per-setting means (the two tables this script prints), as rows of text.

    The screen's runs come from its suite file, so that a run two parts share (the main table's MO-DT and an
    ablation's setting equal to it) is listed under both labels."""
    mine = rows_by_key(ROOT / "benchmarks" / "results" / screen / "results.jsonl")
    theirs = {
        (row["dataset"], row["algorithm"], int(row["seed"])): _scores(row)
        for row in rows_by_key(ROOT / "benchmarks" / "results" / against / "results.jsonl").values()
        if row["setting"] == "default"
    }
    suite = load_suite(screen)
    runs = suite.main_runs() + [run for ablation in suite.ablations for run in suite.ablation_runs(ablation)]
    pairs, groups = [], {}
    for run in sorted(runs, key=lambda r: (r.dataset.name, r.algorithm, r.setting, r.seed)):
        if run.key not in mine:
            continue
        scores = _scores(mine[run.key])
        reference = theirs.get((run.dataset.name, run.algorithm, run.seed))
        pairs.append(
            [run.dataset.name, run.algorithm, run.setting, str(run.seed), " / ".join(f"{s:.1f}" for s in scores),
             " / ".join(f"{s:.1f}" for s in reference) if reference else "—"]
        )  # fmt: skip
        if reference:
            groups.setdefault((run.dataset.name, run.algorithm, run.setting), []).append((scores, reference))
    means = []
    for (dataset, algorithm, setting), paired in sorted(groups.items()):
        last = np.array([[s[-1], r[-1]] for s, r in paired])
        two = np.array([[np.mean(s[-2:]), np.mean(r[-2:])] for s, r in paired])
        means.append([dataset, algorithm, setting, str(len(paired)), _versus(last), _versus(two)])
    return pairs, means


def _versus(pairs: np.ndarray) -> str:
    mine, theirs = pairs[:, 0].mean(), pairs[:, 1].mean()
    return f"{mine:.1f} vs {theirs:.1f} ({mine - theirs:+.1f})"


def _print(header: list[str], rows: list[list[str]], markdown: bool) -> None:
    if markdown:
        print("| " + " | ".join(header) + " |")
        print("|" + "---|" * len(header))
        for row in rows:
            print("| " + " | ".join(row) + " |")
    else:
        widths = [max(len(h), *(len(r[i]) for r in rows)) if rows else len(h) for i, h in enumerate(header)]
        for row in [header, *rows]:
            print("  ".join(cell.ljust(width) for cell, width in zip(row, widths, strict=True)))
    print()


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("screen", help="the screening suite (benchmarks/results/<screen>)")
    parser.add_argument("--against", default="mini9", help="the reference suite (default: mini9)")
    parser.add_argument("--markdown", action="store_true", help="print Markdown tables")
    args = parser.parse_args(argv)
    pairs, means = compare(args.screen, args.against)
    _print(["dataset", "algorithm", "setting", "seed", args.screen, args.against], pairs, args.markdown)
    _print(["dataset", "algorithm", "setting", "seeds", "last budget", "mean of the last two"], means, args.markdown)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

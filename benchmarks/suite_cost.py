"""Estimate the CPU cost of a benchmark suite's pending runs from rows this machine already measured.

Per algorithm class, the median training CPU time per update and evaluation time per environment step
are read from finished result rows (default: ``benchmarks/results/mini``, same model size as the
mini suites); every pending run of the suite is then priced at its updates and its evaluations
(each budget evaluates ``eval_episodes`` episodes; an episode is counted at the env's step limit,
an upper bound). Prints the total in core-hours and the wall time on the local backend's workers.

    python benchmarks/suite_cost.py mini9
    python benchmarks/suite_cost.py mini9 --from benchmarks/results/mini --workers 2
    python benchmarks/suite_cost.py mini --only balance --from benchmarks/results/mini9   # one ablation
"""

from __future__ import annotations

import argparse
import collections
import statistics
from pathlib import Path

import gymnasium as gym

from sb3_modt.benchmark import ResultsFile
from sb3_modt.benchmark.results import RESULTS_FILE, pending_runs
from sb3_modt.benchmark.suite import SuiteError, load_suite
from sb3_modt.common.aux_gradients import SEPARATING

# An update under an aux_gradient rule that separates the objectives' gradients, relative to one under the
# linear rule: x1.59-1.74 at mini9's size (benchmarks/performance/aux_gradient_cost.py, 2026-12-18, AMD EPYC).
SEPARATING_COST = 1.74


def measured_costs(folders: list[Path]) -> dict[str, tuple[float, float]]:
    """``class -> (CPU seconds per update, evaluation seconds per env step)`` from finished rows."""
    per_update, per_step = collections.defaultdict(list), collections.defaultdict(list)
    for folder in folders:
        for row in ResultsFile(folder / RESULTS_FILE).rows():
            if row.get("status") != "ok" or not row.get("updates") or "cpu_time_s" not in row:
                continue
            steps = row["eval_episodes"] * row["episode_length_mean"]
            per_update[row["class"]].append((row["cpu_time_s"] - row["eval_time_s"]) / row["updates"])
            per_step[row["class"]].append(row["eval_time_s"] / max(steps, 1.0))
    return {name: (statistics.median(per_update[name]), statistics.median(per_step[name])) for name in per_update}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("suite")
    parser.add_argument("--from", dest="folders", nargs="+", default=["benchmarks/results/mini"])
    parser.add_argument("--out", default=None, help="the suite's results folder (default benchmarks/results/<suite>)")
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--only", nargs="+", default=None, metavar="PART", help="main and/or ablation names")
    args = parser.parse_args()
    suite = load_suite(args.suite)
    out = Path(args.out or f"benchmarks/results/{suite.name}")
    try:
        runs = pending_runs(suite.runs(only=args.only), ResultsFile(out / RESULTS_FILE))
    except SuiteError as error:
        raise SystemExit(f"suite_cost.py: {error}") from None
    costs = measured_costs([Path(f) for f in args.folders])
    step_limits: dict[str, int] = {}  # per dataset name
    total, by_class = 0.0, collections.Counter[str]()
    for run in runs:
        if run.class_name not in costs:
            raise SystemExit(f"no measured rows of {run.class_name} in {args.folders}: run a small suite with it first")
        name = run.dataset.name
        if name not in step_limits:
            try:
                step_limits[name] = gym.spec(run.dataset.load().env_id).max_episode_steps or 1000
            except Exception:  # a dataset not made yet: the locomotion envs' limit
                step_limits[name] = 1000
        per_update, per_step = costs[run.class_name]
        if run.kwargs.get("aux_gradient") in SEPARATING:  # two backward passes (README, their measured cost)
            per_update *= SEPARATING_COST
        evaluations = max(len(run.budgets), 1)
        seconds = run.updates * per_update + evaluations * run.eval_episodes * step_limits[name] * per_step
        total += seconds
        by_class[run.class_name] += seconds
    print(f"{suite.name}: {len(runs)} pending run(s); costs measured on {', '.join(args.folders)}")
    for name, (per_update, per_step) in sorted(costs.items()):
        if name in by_class:
            print(
                f"  {name:7s} {per_update * 1e3:6.1f} ms CPU/update, {per_step * 1e3:5.2f} ms/eval step "
                f"-> {by_class[name] / 3600:5.2f} core-h"
            )
    print(f"total {total / 3600:.1f} core-hours = {total / 3600 / args.workers:.1f} h wall on {args.workers} workers")


if __name__ == "__main__":
    main()

"""Estimate the CPU cost of a benchmark suite's pending runs from rows this machine already measured.

Per algorithm class, the median training CPU time per update and evaluation time per environment step
are read from finished result rows (default: ``benchmarks/results/mini``, same model size as the
mini suites); every pending run of the suite is then priced at its updates and its evaluations
(each budget evaluates ``eval_episodes`` episodes; an episode is counted at the env's step limit,
an upper bound). A run with an online phase (the suite's ``online`` key) adds its env steps, each priced
at the evaluation's cost per env step scaled to the rollouts' ``n_envs``, the updates they imply (one round
per ``episodes_per_rollout`` episodes, an episode estimated at the dataset's mean length) at the offline
cost per update, and its online evaluations. Prints the total in core-hours and the wall time on the
local backend's workers.

    python benchmarks/suite_cost.py mini9
    python benchmarks/suite_cost.py mini9 --from benchmarks/results/mini --workers 2
    python benchmarks/suite_cost.py mini --only balance --from benchmarks/results/mini9   # one ablation
    python benchmarks/suite_cost.py online33 --only online --from benchmarks/results/mini9
"""

from __future__ import annotations

import argparse
import collections
import statistics
from pathlib import Path

import gymnasium as gym

from sb3_modt.benchmark import ResultsFile
from sb3_modt.benchmark.results import RESULTS_FILE, pending_runs
from sb3_modt.benchmark.suite import Run, SuiteError, load_suite
from sb3_modt.common.aux_gradients import SEPARATING
from sb3_modt.common.online import OnlineSettings

# A batched predict call costs a fixed part plus a part per env: at mini9's size (1 thread, 2-core AMD EPYC,
# 2026-12-22) 2.76 ms over 1 Hopper env and 10.18 ms over 10, so the fixed part is worth 2.35 envs' parts.
PREDICT_FIXED_ENVS = 2.35
# The envs the measured rows' evaluations stepped together (the mini suites' eval_envs; rows do not record it).
MEASURED_EVAL_ENVS = 10
# An update under an aux_gradient rule that separates the objectives' gradients, relative to one under the
# linear rule: x1.59-1.74 at mini9's size (benchmarks/performance/aux_gradient_cost.py, 2026-12-18, AMD EPYC).
SEPARATING_COST = 1.74


def measured_costs(folders: list[Path]) -> dict[str, tuple[float, float]]:
    """``class -> (CPU seconds per update, evaluation seconds per env step)`` from finished rows."""
    per_update, per_step = collections.defaultdict(list), collections.defaultdict(list)
    for folder in folders:
        for row in ResultsFile(folder / RESULTS_FILE).rows():
            if row.get("status") != "ok" or not row.get("updates") or "cpu_time_s" not in row or "online" in row:
                continue  # an online run's CPU time is not its offline updates' alone
            steps = row["eval_episodes"] * row["episode_length_mean"]
            per_update[row["class"]].append((row["cpu_time_s"] - row["eval_time_s"]) / row["updates"])
            per_step[row["class"]].append(row["eval_time_s"] / max(steps, 1.0))
    return {name: (statistics.median(per_update[name]), statistics.median(per_step[name])) for name in per_update}


def rollout_step_cost(per_step: float, n_envs: int) -> float:
    """Seconds per env step of rollouts over ``n_envs`` envs, from an evaluation's ``per_step`` measured over
    :data:`MEASURED_EVAL_ENVS` (one batched predict per vector step: fewer envs share its fixed part)."""
    return per_step * (PREDICT_FIXED_ENVS / n_envs + 1.0) / (PREDICT_FIXED_ENVS / MEASURED_EVAL_ENVS + 1.0)


def online_seconds(run: Run, per_update: float, per_step: float, mean_length: float, step_limit: int) -> float:
    """The online phase of ``run``: its env steps of rollouts, the updates they imply (rounds = steps /
    (episodes per round x ``mean_length``), ``updates_per_rollout`` each) and its evaluations."""
    spec = run.online
    if spec is None:
        return 0.0
    settings = OnlineSettings(**spec.settings)
    rounds = spec.steps / ((settings.episodes_per_rollout or spec.n_envs) * mean_length)
    updates = rounds * settings.updates_per_rollout
    evaluations = len(spec.budgets) * run.eval_episodes * step_limit * per_step
    return spec.steps * rollout_step_cost(per_step, spec.n_envs) + updates * per_update + evaluations


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("suite")
    parser.add_argument("--from", dest="folders", nargs="+", default=["benchmarks/results/mini"])
    parser.add_argument("--out", default=None, help="the suite's results folder (default benchmarks/results/<suite>)")
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--only", nargs="+", default=None, metavar="PART", help="main, ablation names, online")
    args = parser.parse_args(argv)
    suite = load_suite(args.suite)
    out = Path(args.out or f"benchmarks/results/{suite.name}")
    try:
        runs = pending_runs(suite.runs(only=args.only), ResultsFile(out / RESULTS_FILE))
    except SuiteError as error:
        raise SystemExit(f"suite_cost.py: {error}") from None
    costs = measured_costs([Path(f) for f in args.folders])
    step_limits: dict[str, int] = {}  # per dataset name
    mean_lengths: dict[str, float] = {}  # per dataset name, for the online rounds
    total, by_class, online = 0.0, collections.Counter[str](), 0.0
    for run in runs:
        if run.class_name not in costs:
            raise SystemExit(f"no measured rows of {run.class_name} in {args.folders}: run a small suite with it first")
        name = run.dataset.name
        if name not in step_limits:
            try:
                dataset = run.dataset.load()
                step_limits[name] = gym.spec(dataset.env_id).max_episode_steps or 1000
                mean_lengths[name] = float(dataset.episode_lengths.mean())
            except Exception:  # a dataset not made yet: the locomotion envs' limit
                step_limits[name] = 1000
        per_update, per_step = costs[run.class_name]
        if run.kwargs.get("aux_gradient") in SEPARATING:  # two backward passes (README, their measured cost)
            per_update *= SEPARATING_COST
        evaluations = max(len(run.budgets), 1)
        seconds = run.updates * per_update + evaluations * run.eval_episodes * step_limits[name] * per_step
        if run.online is not None:
            length = mean_lengths.get(name, float(step_limits[name]))
            phase = online_seconds(run, per_update, per_step, length, step_limits[name])
            online, seconds = online + phase, seconds + phase
        total += seconds
        by_class[run.class_name] += seconds
    print(f"{suite.name}: {len(runs)} pending run(s); costs measured on {', '.join(args.folders)}")
    if online:
        lengths = ", ".join(f"{name} {length:.0f}" for name, length in mean_lengths.items())
        print(
            f"  online phases: {online / 3600:.1f} core-h; rounds estimated with each dataset's mean episode length "
            f"({lengths} steps; a policy that learns to survive longer runs fewer rounds), a rollout step at the "
            f"evaluation's cost per env step scaled to {suite.online.n_envs if suite.online else 1} env(s)"
        )
    for name, (per_update, per_step) in sorted(costs.items()):
        if name in by_class:
            print(
                f"  {name:7s} {per_update * 1e3:6.1f} ms CPU/update, {per_step * 1e3:5.2f} ms/eval step "
                f"-> {by_class[name] / 3600:5.2f} core-h"
            )
    print(f"total {total / 3600:.1f} core-hours = {total / 3600 / args.workers:.1f} h wall on {args.workers} workers")


if __name__ == "__main__":
    main()

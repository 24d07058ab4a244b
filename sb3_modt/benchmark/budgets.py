"""Scores of the same runs at several training budgets: one table per budget, the budget curve, and the
IQM difference to the baseline per budget.

A suite with ``budgets: [1000, 2500, 5000]`` trains each run once for the largest budget and evaluates
it after each (:func:`sb3_modt.benchmark.runner.run_one` stores them in the row's ``budget_scores``).
:func:`at_budget` turns those rows into ordinary one-score rows, so every table of
:mod:`sb3_modt.benchmark.tables` and :mod:`sb3_modt.benchmark.statistics` works on any budget.
"""

from __future__ import annotations

import os
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from sb3_modt.benchmark.plots import plot_budget_curve
from sb3_modt.benchmark.statistics import (
    SINGLE_RUN_NOTE,
    action_gradient_share,
    aggregate_scores,
    complete_datasets,
    fewest_runs,
    iqm_difference,
)
from sb3_modt.benchmark.tables import render_markdown, score_table
from sb3_modt.files import atomic_write_text

# Baselines compared against besides the main one, where a suite has them, and what the difference means.
OTHER_BASELINES = {
    "ODT-O": "ODT-O trains the tanh-Gaussian action objective of MO-DT and MO-TRDT and nothing else (with DT's "
    "return prompts and reward subtraction): the difference to it is what their other objectives and "
    "predicted returns add.",
}

# differences.csv: every difference the budget tables show, one row per baseline, algorithm and budget.
DIFFERENCE_COLUMNS = ["baseline", "algorithm", "updates", "difference", "low", "high", "p_higher", "datasets"]

SCORE_FIELDS = ("normalized_mean", "normalized_std", "return_mean", "return_std", "episode_length_mean")


def at_budget(frame: pd.DataFrame, updates: int) -> pd.DataFrame:
    """The rows of ``frame`` with their scores after ``updates`` gradient updates.

    Rows with ``budget_scores`` take the evaluation made at ``updates`` (rows without one there are
    dropped); rows without budgets count only when they trained for exactly ``updates``.
    """
    if frame.empty:
        return frame
    rows = []
    for _, row in frame.iterrows():
        scores = row.get("budget_scores")
        if isinstance(scores, list) and scores:
            match = next((entry for entry in scores if int(entry["updates"]) == updates), None)
            if match is None:
                continue
            row = row.copy()
            for name in SCORE_FIELDS:
                row[name] = match.get(name, np.nan)
            norms = match.get("grad_norms") or {}  # the balance measured at this budget, not at the end
            for name in row.index[row.index.str.startswith("grad_norms.")]:
                row[name] = norms.get(name.removeprefix("grad_norms."), np.nan)
            row["updates"] = updates
            rows.append(row)
        elif "updates" in row and int(row["updates"]) == updates:
            rows.append(row)
    return pd.DataFrame(rows, columns=frame.columns).reset_index(drop=True)


def by_budget(frame: pd.DataFrame, budgets: Sequence[int]) -> dict[int, pd.DataFrame]:
    """:func:`at_budget` for each of ``budgets``, in their order: the one pass every per-budget table reads."""
    return {updates: at_budget(frame, updates) for updates in budgets}


def _complete_rows(rows: pd.DataFrame, datasets: Sequence[str], algorithms: Sequence[str]) -> tuple[pd.DataFrame, list]:
    """The rows on the datasets on which every algorithm has a run (like with like), and those datasets."""
    complete = complete_datasets(rows, datasets, algorithms) if not rows.empty else []
    return rows[rows["dataset"].isin(complete)] if complete else rows.iloc[:0], complete


def difference_cell(row: Mapping[str, Any], with_p: bool = True) -> str:
    """One difference as the tables write it: ``+1.2 [-0.3, +2.5], 0.91`` (the last part P(higher))."""
    text = f"{row['difference']:+.1f} [{row['low']:+.1f}, {row['high']:+.1f}]"
    return f"{text}, {row['p_higher']:.2f}" if with_p else text


def budget_differences(
    rows_by_budget: Mapping[int, pd.DataFrame],
    algorithms: Sequence[str],
    datasets: Sequence[str],
    baseline: str,
    reps: int = 5000,
) -> pd.DataFrame:
    """Per budget, ``IQM - IQM(baseline)`` of every other algorithm with its 95% CI and P(higher), over the
    datasets on which every algorithm has a run at that budget (their number in ``datasets``); empty
    without the baseline."""
    differences = []
    for updates, rows in rows_by_budget.items():
        rows, complete = _complete_rows(rows, datasets, algorithms)
        if complete and baseline in algorithms:
            diff = iqm_difference(rows, baseline, algorithms, complete, reps=reps).reset_index()
            diff.insert(1, "updates", updates)
            diff["datasets"] = len(complete)
            differences.append(diff)
    return pd.concat(differences, ignore_index=True) if differences else pd.DataFrame(columns=["algorithm", "updates"])


def budget_summary(
    rows_by_budget: Mapping[int, pd.DataFrame],
    algorithms: Sequence[str],
    datasets: Sequence[str],
    baseline: str | None = "DT",
    reps: int = 5000,
) -> tuple[pd.DataFrame, pd.DataFrame]:
    """Per budget, each algorithm's IQM and mean with 95% CIs, and ``IQM - IQM(baseline)`` with its CI
    (:func:`budget_differences`).

    Only the datasets on which every algorithm has a run at that budget count (like with like).
    :param rows_by_budget: the rows at each budget, from :func:`by_budget`
    :return: ``(aggregates, differences)``, both with an ``updates`` column
    """
    aggregates = []
    for updates, rows in rows_by_budget.items():
        rows, complete = _complete_rows(rows, datasets, algorithms)
        if not complete:
            continue
        table = aggregate_scores(rows, algorithms, complete, reps=reps, backend="numpy").reset_index()
        table.insert(1, "updates", updates)
        table["datasets"] = len(complete)
        table["fewest_runs"] = fewest_runs(rows, complete, algorithms)
        aggregates.append(table)
    empty = pd.DataFrame(columns=["algorithm", "updates"])
    differences = budget_differences(rows_by_budget, algorithms, datasets, baseline, reps) if baseline else empty
    return pd.concat(aggregates, ignore_index=True) if aggregates else empty, differences


def render_gradient_shares(rows_by_budget: Mapping[int, pd.DataFrame], algorithms: Sequence[str]) -> str:
    """Per algorithm that measures it and per budget (the rows of :func:`by_budget`), the action
    objective's share of the shared-layer gradient over the runs finished there (every dataset): median
    (smallest-largest), runs. Empty when no run has measured it."""
    budgets = list(rows_by_budget)
    shares = {u: rows.assign(share=action_gradient_share(rows)) for u, rows in rows_by_budget.items() if not rows.empty}
    lines = []
    for algorithm in algorithms:
        cells = []
        for updates in budgets:
            rows = shares.get(updates)
            values = rows.loc[rows["algorithm"] == algorithm, "share"].dropna() if rows is not None else pd.Series()
            cells.append(
                f"{values.median():.0%} ({values.min():.0%}-{values.max():.0%}), {len(values)}" if len(values) else ""
            )
        if any(cells):
            lines.append(f"| {algorithm} | " + " | ".join(cells) + " |")
    if not lines:
        return ""
    head = "| action share of the shared-layer gradient: median (range), runs | " + " | ".join(
        f"{b:,}" for b in budgets
    )
    return "\n".join([head + " |", "|---|" + "---:|" * len(budgets), *lines]) + "\n"


def environment_of(dataset: str) -> str:
    """The environment a dataset's name starts with, as D4RL's and this package's names do
    (``hopper-medium-replay-mini`` -> ``hopper``; Minari's ``mujoco/hopper/medium-v0`` -> ``hopper``)."""
    parts = dataset.split("/")
    return (parts[-2] if len(parts) > 2 else parts[-1]).split("-")[0]


def render_environment_differences(
    rows_by_budget: Mapping[int, pd.DataFrame],
    algorithms: Sequence[str],
    datasets: Sequence[str],
    baseline: str,
    reps: int = 5000,
) -> str:
    """``IQM - IQM(baseline)`` [95% CI], P(higher) per environment (rows: environment and algorithm) and
    budget (columns), over each environment's datasets on which every algorithm has a run at that
    budget. Empty for a suite of one environment (the overall table says it) or without the baseline."""
    environments: dict[str, list[str]] = {}
    for dataset in datasets:
        environments.setdefault(environment_of(dataset), []).append(dataset)
    if len(environments) < 2 or baseline not in algorithms:
        return ""
    budgets = list(rows_by_budget)
    cells: dict[tuple[str, str], dict[int, str]] = {}
    for environment, names in environments.items():
        for _, c in budget_differences(rows_by_budget, algorithms, names, baseline, reps).iterrows():
            cell = f"{difference_cell(c)} ({c['datasets']})"
            cells.setdefault((environment, str(c["algorithm"])), {})[int(c["updates"])] = cell
    if not cells:
        return ""
    lines = [
        f"| IQM - IQM({baseline}) per environment [95% CI], P(higher) (datasets) | algorithm | "
        + " | ".join(f"{b:,}" for b in budgets)
        + " |",
        "|---|---|" + "---:|" * len(budgets),
    ]
    for (environment, algorithm), by in cells.items():
        lines.append(f"| {environment} | {algorithm} | " + " | ".join(by.get(b, "") for b in budgets) + " |")
    return "\n".join(lines) + "\n"


def render_budget_markdown(aggregates: pd.DataFrame, differences: pd.DataFrame, baseline: str | None) -> str:
    """IQM [95% CI] per algorithm (rows) and budget (columns), then ``IQM - IQM(baseline)`` the same way."""
    if aggregates.empty:
        return "No budget has a run of every algorithm yet.\n"
    budgets = sorted(aggregates["updates"].unique())
    lines = ["| IQM [95% CI] | " + " | ".join(f"{b:,} updates" for b in budgets) + " |"]
    lines.append("|---|" + "---:|" * len(budgets))
    for algorithm in dict.fromkeys(aggregates["algorithm"]):
        cells = []
        for budget in budgets:
            cell = aggregates[(aggregates["algorithm"] == algorithm) & (aggregates["updates"] == budget)]
            if cell.empty or not np.isfinite(cell["iqm"].iloc[0]):
                cells.append("")
            else:
                c = cell.iloc[0]
                cells.append(f"{c['iqm']:.1f} [{c['iqm_low']:.1f}, {c['iqm_high']:.1f}]")
        lines.append(f"| {algorithm} | " + " | ".join(cells) + " |")
    runs = aggregates.groupby("updates")["runs"].sum()
    lines.append("| runs | " + " | ".join(str(int(runs.get(b, 0))) for b in budgets) + " |")
    covered = aggregates.groupby("updates")["datasets"].first()
    lines.append("| datasets | " + " | ".join(str(int(covered.get(b, 0))) for b in budgets) + " |")
    text = "\n".join(lines) + "\n"
    if (aggregates["fewest_runs"] < 2).any():
        text += f"\n{SINGLE_RUN_NOTE}\n"
    if baseline and not differences.empty:
        text += "\n" + render_differences(differences, baseline)
    return text


def render_differences(differences: pd.DataFrame, baseline: str) -> str:
    """``IQM - IQM(baseline)`` [95% CI], P(higher) per algorithm (rows) and budget (columns), from
    :func:`budget_differences`."""
    budgets = sorted(differences["updates"].unique())
    lines = [f"| IQM - IQM({baseline}) [95% CI], P(higher) | " + " | ".join(f"{b:,}" for b in budgets) + " |"]
    lines.append("|---|" + "---:|" * len(budgets))
    for algorithm in dict.fromkeys(differences["algorithm"]):
        cells = []
        for budget in budgets:
            cell = differences[(differences["algorithm"] == algorithm) & (differences["updates"] == budget)]
            if cell.empty:
                cells.append("")
            else:
                cells.append(difference_cell(cell.iloc[0]))
        lines.append(f"| {algorithm} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def render_budgets(
    suite: Any, frame: pd.DataFrame, out_dir: str | os.PathLike[str], reps: int = 5000, baseline: str = "DT"
) -> dict[str, Path]:
    """Write ``table_<updates>.md`` per budget (the paper's layout), ``budgets.{md,csv}``, ``differences.csv``
    (``IQM - IQM(baseline)`` of budgets.md's tables, against DT and :data:`OTHER_BASELINES`, at full precision
    for readers such as the README's summary) and ``budget_curve.png`` for a suite with budgets; ``frame``
    holds its main runs, labelled."""
    out = Path(out_dir)
    datasets = [d.name for d in suite.datasets]
    algorithms = list(suite.algorithms)
    written: dict[str, Path] = {}
    rows_by_budget = by_budget(frame, suite.budgets)
    for updates, rows in rows_by_budget.items():
        name = f"table_{updates}.md"
        written[name] = atomic_write_text(out / name, render_markdown(score_table(rows, datasets, algorithms)))
    base = baseline if baseline in algorithms else None
    aggregates, differences = budget_summary(rows_by_budget, algorithms, datasets, base, reps)
    text = render_budget_markdown(aggregates, differences, base)
    every_difference = [differences.assign(baseline=base)] if base and not differences.empty else []
    for other, meaning in OTHER_BASELINES.items():
        if other in algorithms and other != base:
            against = budget_differences(rows_by_budget, algorithms, datasets, other, reps)
            if not against.empty:
                text += f"\n{meaning}\n\n{render_differences(against, other)}"
                every_difference.append(against.assign(baseline=other))
    for extra in (
        render_environment_differences(rows_by_budget, algorithms, datasets, base, reps) if base else "",
        render_gradient_shares(rows_by_budget, algorithms),
    ):
        text += f"\n{extra}" if extra else ""
    written["budgets.md"] = atomic_write_text(out / "budgets.md", text)
    both = aggregates.merge(
        differences.rename(columns={"difference": "iqm_minus_baseline", "low": "diff_low", "high": "diff_high"}),
        on=["algorithm", "updates"],
        how="left",
    )
    written["budgets.csv"] = atomic_write_text(out / "budgets.csv", both.to_csv(index=False, float_format="%.4f"))
    long = pd.concat(every_difference, ignore_index=True) if every_difference else pd.DataFrame()
    written["differences.csv"] = atomic_write_text(
        out / "differences.csv", long.reindex(columns=DIFFERENCE_COLUMNS).to_csv(index=False)
    )
    if not aggregates.empty:
        written["budget_curve.png"] = plot_budget_curve(
            aggregates, out / "budget_curve.png", f"{suite.name}: score against training budget"
        )
    return written

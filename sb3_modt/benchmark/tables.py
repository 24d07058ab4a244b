"""Tables and figures of a suite's results: the paper's layout, IQM with bootstrap CIs, ablations.

- :func:`score_table` aggregates runs into the paper's Table 1 layout: datasets as rows, algorithms as
  columns, mean ± std over seeds (sample std, ``ddof=1``), a Total row (the sum of the per-dataset
  means, as in the paper; its ± is the std over seeds of the per-seed totals), the best per row in bold.
  :func:`render_markdown`, :func:`render_latex` and :func:`table_csv` write it.
- :func:`aggregate_scores` gives the interquartile mean (IQM) and the mean over all runs with 95%
  stratified bootstrap confidence intervals (Agarwal et al., 2021), through ``rliable`` when it is
  installed and the runs form a full seeds x datasets grid, otherwise through the same bootstrap
  written here; :func:`plot_performance_profile` draws the score distribution (fraction of runs above
  each normalized score) with its bootstrap band.
- :func:`render_suite` writes everything for a suite, ablations included, into its output folder.
"""

from __future__ import annotations

import logging
import math
import os
import re
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from sb3_modt.benchmark.runner import RESULTS_FILE, ResultsFile
from sb3_modt.benchmark.suite import Ablation, Run, Suite

logger = logging.getLogger(__name__)

TOTAL = "Total"
REPORTED_SUFFIX = " (reported)"

# The paper's Table 1 (D4RL v2, normalized score, 10 seeds); MO-DT / MO-TRDT as mean, the others as printed.
PAPER_TABLE: dict[str, dict[str, float]] = {
    "halfcheetah-medium": {
        "BC": 42.6,
        "10%BC": 42.5,
        "CQL": 44.0,
        "IQL": 47.4,
        "DT": 42.6,
        "ODT-O": 42.72,
        "MO-DT": 43.34,
        "MO-TRDT": 43.20,
    },
    "hopper-medium": {
        "BC": 52.9,
        "10%BC": 56.9,
        "CQL": 58.5,
        "IQL": 66.3,
        "DT": 67.6,
        "ODT-O": 66.95,
        "MO-DT": 67.45,
        "MO-TRDT": 65.89,
    },
    "walker2d-medium": {
        "BC": 75.3,
        "10%BC": 75.0,
        "CQL": 72.5,
        "IQL": 78.3,
        "DT": 74.0,
        "ODT-O": 72.19,
        "MO-DT": 78.56,
        "MO-TRDT": 75.89,
    },
    "halfcheetah-medium-replay": {
        "BC": 36.6,
        "10%BC": 40.6,
        "CQL": 45.5,
        "IQL": 44.2,
        "DT": 36.6,
        "ODT-O": 39.99,
        "MO-DT": 40.93,
        "MO-TRDT": 42.61,
    },
    "hopper-medium-replay": {
        "BC": 18.1,
        "10%BC": 75.9,
        "CQL": 95.0,
        "IQL": 94.7,
        "DT": 82.7,
        "ODT-O": 86.64,
        "MO-DT": 79.43,
        "MO-TRDT": 97.82,
    },
    "walker2d-medium-replay": {
        "BC": 26.0,
        "10%BC": 62.5,
        "CQL": 77.2,
        "IQL": 73.9,
        "DT": 66.6,
        "ODT-O": 68.92,
        "MO-DT": 81.3,
        "MO-TRDT": 86.94,
    },
    "halfcheetah-medium-expert": {
        "BC": 55.2,
        "10%BC": 92.9,
        "CQL": 91.6,
        "IQL": 86.7,
        "DT": 86.8,
        "ODT-O": 88.76,
        "MO-DT": 94.57,
        "MO-TRDT": 94.37,
    },
    "hopper-medium-expert": {
        "BC": 52.5,
        "10%BC": 110.9,
        "CQL": 105.4,
        "IQL": 91.5,
        "DT": 107.6,
        "ODT-O": 107.24,
        "MO-DT": 111.71,
        "MO-TRDT": 111.53,
    },
    "walker2d-medium-expert": {
        "BC": 107.5,
        "10%BC": 109.0,
        "CQL": 108.8,
        "IQL": 109.6,
        "DT": 108.1,
        "ODT-O": 108.65,
        "MO-DT": 108.08,
        "MO-TRDT": 108.52,
    },
}


# ---------------------------------------------------------------------------------------------- results
def load_results(path: str | os.PathLike[str]) -> pd.DataFrame:
    """A results file (``results.jsonl``, or a CSV with the same columns) as a frame, one row per line."""
    path = Path(path)
    if path.suffix == ".csv":
        return pd.read_csv(path)
    rows = ResultsFile(path).rows()
    if not rows:
        return pd.DataFrame(columns=["key", "dataset", "algorithm", "setting", "seed", "status", "normalized_mean"])
    frame = pd.json_normalize(rows, max_level=1)
    return frame


def successful(frame: pd.DataFrame) -> pd.DataFrame:
    """The successful rows, the last one per run key (a rerun replaces an earlier row)."""
    if frame.empty:
        return frame
    ok = frame[frame["status"] == "ok"] if "status" in frame else frame
    return ok.drop_duplicates("key", keep="last") if "key" in ok else ok


def label_runs(frame: pd.DataFrame, runs: Sequence[Run]) -> pd.DataFrame:
    """The rows of ``runs`` (looked up by key), labelled with the runs' dataset, algorithm, setting and seed.

    A row can serve several runs: an ablation setting equal to the main configuration shares its key.
    """
    ok = successful(frame)
    columns = ["key", "dataset", "algorithm", "setting", "seed"]
    if ok.empty:
        return pd.DataFrame(columns=[*columns, "normalized_mean"])
    labels = pd.DataFrame([(r.key, r.dataset.name, r.algorithm, r.setting, r.seed) for r in runs], columns=columns)
    values = ok.drop(columns=[c for c in columns[1:] if c in ok])
    return labels.merge(values, on="key", how="inner")


# ---------------------------------------------------------------------------------------------- the table
@dataclass
class ScoreTable:
    """Per-cell statistics over seeds; rows are datasets plus ``Total``, columns algorithms.

    :param mean: mean over seeds
    :param std: sample standard deviation over seeds (NaN with one seed)
    :param count: number of seeds (for Total: seeds present in every dataset)
    """

    mean: pd.DataFrame
    std: pd.DataFrame
    count: pd.DataFrame

    def best(self) -> pd.DataFrame:
        """True where a cell has the highest mean of its row (ties are all best)."""
        row_max = self.mean.max(axis=1)
        return self.mean.eq(row_max, axis=0) & self.mean.notna()


def score_table(
    frame: pd.DataFrame,
    datasets: Sequence[str] | None = None,
    algorithms: Sequence[str] | None = None,
    value: str = "normalized_mean",
    column: str = "algorithm",
) -> ScoreTable:
    """Aggregate one value per run into the paper's layout.

    :param frame: rows with ``dataset``, ``column``, ``seed`` and ``value``
    :param datasets: row order (default: order of appearance)
    :param algorithms: column order (default: order of appearance)
    :param value: the per-run number (the run's mean normalized score)
    :param column: the column that names the table's columns
    """
    frame = frame[frame[value].notna()] if not frame.empty else frame
    datasets = list(datasets) if datasets is not None else list(dict.fromkeys(frame["dataset"]))
    algorithms = list(algorithms) if algorithms is not None else list(dict.fromkeys(frame[column]))
    index = [*datasets, TOTAL]
    mean = pd.DataFrame(np.nan, index=index, columns=algorithms)
    std = mean.copy()
    count = pd.DataFrame(0, index=index, columns=algorithms)
    for algorithm in algorithms:
        runs = frame[frame[column] == algorithm]
        per_seed = runs.pivot_table(index="seed", columns="dataset", values=value, aggfunc="mean")
        for dataset in datasets:
            if dataset in per_seed:
                values = per_seed[dataset].dropna()
                mean.loc[dataset, algorithm] = values.mean() if len(values) else np.nan
                std.loc[dataset, algorithm] = values.std(ddof=1) if len(values) > 1 else np.nan
                count.loc[dataset, algorithm] = len(values)
        if all(d in per_seed for d in datasets) and datasets:
            mean.loc[TOTAL, algorithm] = sum(mean.loc[d, algorithm] for d in datasets)
            complete = per_seed[datasets].dropna()
            totals = complete.sum(axis=1)
            std.loc[TOTAL, algorithm] = totals.std(ddof=1) if len(totals) > 1 else np.nan
            count.loc[TOTAL, algorithm] = len(totals)
    return ScoreTable(mean, std, count)


def reported_scores(datasets: Sequence[str], algorithms: Sequence[str] | None = None) -> pd.DataFrame:
    """The paper's reported numbers for ``datasets`` (``d4rl:hopper-medium-v2`` and the like), Total included."""
    keys = {dataset: paper_dataset(dataset) for dataset in datasets}
    algorithms = list(algorithms) if algorithms is not None else list(next(iter(PAPER_TABLE.values())))
    table = pd.DataFrame(np.nan, index=[*datasets, TOTAL], columns=algorithms)
    for dataset, key in keys.items():
        for algorithm in algorithms:
            if key in PAPER_TABLE and algorithm in PAPER_TABLE[key]:
                table.loc[dataset, algorithm] = PAPER_TABLE[key][algorithm]
    table.loc[TOTAL] = table.loc[list(datasets)].sum(axis=0, min_count=len(datasets))
    return table


def paper_dataset(name: str) -> str:
    """``d4rl:hopper-medium-v2`` / ``hopper_medium-v2`` -> ``hopper-medium`` (the paper's row names)."""
    base = name.split(":", 1)[-1].replace("_", "-")
    return re.sub(r"-v\d+$", "", Path(base).stem if base.endswith((".hdf5", ".h5")) else base)


def _cells(table: ScoreTable, digits: int, bold: tuple[str, str], pm: str) -> pd.DataFrame:
    best = table.best()
    cells = pd.DataFrame("", index=table.mean.index, columns=table.mean.columns)
    for row in table.mean.index:
        for column in table.mean.columns:
            mean, std = table.mean.loc[row, column], table.std.loc[row, column]
            if pd.isna(mean):
                cells.loc[row, column] = "-"
                continue
            text = f"{mean:.{digits}f}" + ("" if pd.isna(std) else f"{pm}{std:.{digits}f}")
            cells.loc[row, column] = f"{bold[0]}{text}{bold[1]}" if best.loc[row, column] else text
    return cells


def _with_reported(cells: pd.DataFrame, reported: pd.DataFrame | None, digits: int) -> pd.DataFrame:
    if reported is None:
        return cells
    extra = reported.apply(lambda column: column.map(lambda v: "-" if pd.isna(v) else f"{v:.{digits}f}"))
    extra.columns = [f"{c}{REPORTED_SUFFIX}" for c in extra.columns]
    return pd.concat([cells, extra.reindex(cells.index)], axis=1)


def render_markdown(
    table: ScoreTable, digits: int = 1, reported: pd.DataFrame | None = None, index_name: str = "dataset"
) -> str:
    """A Markdown table: ``mean ± std``, the best of each row in bold, optional reported columns."""
    cells = _with_reported(_cells(table, digits, ("**", "**"), " ± "), reported, digits)
    header = [index_name, *cells.columns]
    lines = ["| " + " | ".join(header) + " |", "|" + "|".join(["---", *(["---:"] * len(cells.columns))]) + "|"]
    for row in cells.index:
        label = f"**{row}**" if row == TOTAL else str(row)
        lines.append("| " + " | ".join([label, *cells.loc[row].tolist()]) + " |")
    return "\n".join(lines) + "\n"


def render_latex(
    table: ScoreTable,
    digits: int = 1,
    reported: pd.DataFrame | None = None,
    caption: str | None = None,
    label: str | None = None,
) -> str:
    """A LaTeX ``tabular`` (booktabs) through pandas: ``mean $\\pm$ std``, the best of each row in ``\\textbf``."""
    cells = _with_reported(_cells(table, digits, ("\\textbf{", "}"), " $\\pm$ "), reported, digits)
    cells.index = [_latex_escape(str(i)) for i in cells.index]
    cells.columns = [_latex_escape(str(c)) for c in cells.columns]
    cells.index.name = "dataset"
    return cells.to_latex(escape=False, column_format="l" + "r" * len(cells.columns), caption=caption, label=label)


def _latex_escape(text: str) -> str:
    return (
        text.replace("\\", "\\textbackslash{}")
        .replace("%", "\\%")
        .replace("_", "\\_")
        .replace("&", "\\&")
        .replace("#", "\\#")
    )


def table_csv(table: ScoreTable, reported: pd.DataFrame | None = None) -> str:
    """The table in long form: ``dataset, algorithm, mean, std, n, best`` (and ``reported``)."""
    long = pd.DataFrame(
        [
            {
                "dataset": row,
                "algorithm": column,
                "mean": table.mean.loc[row, column],
                "std": table.std.loc[row, column],
                "n": int(table.count.loc[row, column]),
                "best": bool(table.best().loc[row, column]),
                **(
                    {"reported": reported.loc[row, column] if column in reported else np.nan}
                    if reported is not None
                    else {}
                ),
            }
            for row in table.mean.index
            for column in table.mean.columns
        ]
    )
    return long.to_csv(index=False, float_format="%.4f")


# ---------------------------------------------------------------------------------------------- aggregates
def interquartile_mean(scores: np.ndarray, axis: int = -1) -> np.ndarray:
    """Mean of the middle 50% of ``scores`` along ``axis`` (``scipy.stats.trim_mean(x, 0.25)``)."""
    ordered = np.sort(scores, axis=axis)
    n = ordered.shape[axis]
    cut = int(0.25 * n)
    return np.take(ordered, np.arange(cut, n - cut), axis=axis).mean(axis=axis)


def _per_dataset(
    frame: pd.DataFrame, algorithm: str, datasets: Sequence[str], value: str, column: str
) -> list[np.ndarray]:
    runs = frame[(frame[column] == algorithm) & frame[value].notna()]
    return [runs.loc[runs["dataset"] == d, value].to_numpy(dtype=float) for d in datasets]


def stratified_bootstrap(groups: Sequence[np.ndarray], reps: int, rng: np.random.Generator) -> np.ndarray:
    """``(reps, N)`` resamples of all runs, each dataset's runs resampled with replacement on their own."""
    samples = [group[rng.integers(0, len(group), size=(reps, len(group)))] for group in groups if len(group)]
    return np.concatenate(samples, axis=1)


def aggregate_scores(
    frame: pd.DataFrame,
    algorithms: Sequence[str] | None = None,
    datasets: Sequence[str] | None = None,
    reps: int = 5000,
    seed: int = 0,
    backend: str = "auto",
    value: str = "normalized_mean",
    column: str = "algorithm",
) -> pd.DataFrame:
    """IQM and mean of all runs per algorithm with 95% stratified bootstrap CIs (percentile method).

    :param frame: one row per run (``dataset``, ``column``, ``seed``, ``value``)
    :param algorithms: which algorithms, in order
    :param datasets: the strata (default: all datasets in ``frame``)
    :param reps: bootstrap resamples
    :param seed: seed of the resampling
    :param backend: ``"rliable"``, ``"numpy"`` (this module's bootstrap) or ``"auto"`` (rliable when
        installed and every dataset has the same seeds)
    :return: one row per algorithm: ``runs, iqm, iqm_low, iqm_high, mean, mean_low, mean_high, backend``
    """
    algorithms = list(algorithms) if algorithms is not None else list(dict.fromkeys(frame[column]))
    datasets = list(datasets) if datasets is not None else list(dict.fromkeys(frame["dataset"]))
    rliable = _rliable() if backend in ("auto", "rliable") else None
    if backend == "rliable" and rliable is None:
        raise ImportError(f"backend='rliable': {_rliable_reason}")
    rows = []
    for index, algorithm in enumerate(algorithms):
        groups = _per_dataset(frame, algorithm, datasets, value, column)
        if not any(len(g) for g in groups):
            rows.append({"algorithm": algorithm, "runs": 0})
            continue
        grid = _grid(frame, algorithm, datasets, value, column)
        rng = np.random.default_rng(seed + index)
        estimates = None
        if rliable is not None and grid is not None:
            try:
                estimates = _rliable_estimates(rliable, algorithm, grid, reps, seed + index)
            except Exception as error:  # rliable imports, then fails inside arch (arch >= 8 has no random_state)
                if backend == "rliable":
                    raise RuntimeError(
                        f"backend='rliable': rliable failed ({type(error).__name__}: {error}); rliable 1.2 works with "
                        "pandas < 3 and arch < 8, or use backend='numpy' (the same bootstrap)"
                    ) from error
                _note_rliable_unavailable(f"rliable failed ({type(error).__name__}: {error})")
                rliable = None
        if estimates is not None:
            point, interval, used = estimates[0], estimates[1], "rliable"
        else:
            if backend == "rliable":
                raise ValueError(f"{algorithm}: rliable needs the same seeds on every dataset; use backend='numpy'")
            everything = np.concatenate(groups)
            resampled = stratified_bootstrap(groups, reps, rng)
            point = np.array([interquartile_mean(everything), everything.mean()])
            estimates = np.stack([interquartile_mean(resampled, axis=1), resampled.mean(axis=1)], axis=1)
            interval, used = np.percentile(estimates, [2.5, 97.5], axis=0), "numpy"
        rows.append(
            {
                "algorithm": algorithm,
                "runs": int(sum(len(g) for g in groups)),
                "iqm": float(point[0]),
                "iqm_low": float(interval[0][0]),
                "iqm_high": float(interval[1][0]),
                "mean": float(point[1]),
                "mean_low": float(interval[0][1]),
                "mean_high": float(interval[1][1]),
                "backend": used,
            }
        )
    return pd.DataFrame(rows).set_index("algorithm")


def iqm_difference(
    frame: pd.DataFrame,
    baseline: str,
    algorithms: Sequence[str],
    datasets: Sequence[str] | None = None,
    reps: int = 5000,
    seed: int = 0,
    value: str = "normalized_mean",
    column: str = "algorithm",
) -> pd.DataFrame:
    """``IQM(algorithm) - IQM(baseline)`` with a 95% CI from independent stratified bootstraps of both,
    and the fraction of resamples in which the algorithm's IQM is higher."""
    datasets = list(datasets) if datasets is not None else list(dict.fromkeys(frame["dataset"]))
    base_groups = _per_dataset(frame, baseline, datasets, value, column)
    rows = []
    if not any(len(g) for g in base_groups):
        return pd.DataFrame(columns=["algorithm", "difference", "low", "high", "p_higher"]).set_index("algorithm")
    rng = np.random.default_rng(seed)
    base = interquartile_mean(stratified_bootstrap(base_groups, reps, rng), axis=1)
    base_point = interquartile_mean(np.concatenate(base_groups))
    for algorithm in algorithms:
        groups = _per_dataset(frame, algorithm, datasets, value, column)
        if algorithm == baseline or not any(len(g) for g in groups):
            continue
        other = interquartile_mean(stratified_bootstrap(groups, reps, rng), axis=1)
        difference = other - base
        low, high = np.percentile(difference, [2.5, 97.5])
        rows.append(
            {
                "algorithm": algorithm,
                "difference": float(interquartile_mean(np.concatenate(groups)) - base_point),
                "low": float(low),
                "high": float(high),
                "p_higher": float((difference > 0).mean()),
            }
        )
    return pd.DataFrame(rows, columns=["algorithm", "difference", "low", "high", "p_higher"]).set_index("algorithm")


def _grid(frame: pd.DataFrame, algorithm: str, datasets: Sequence[str], value: str, column: str) -> np.ndarray | None:
    """``(n_seeds, n_datasets)`` scores when every dataset has the same seeds, else None."""
    runs = frame[(frame[column] == algorithm) & frame[value].notna() & frame["dataset"].isin(datasets)]
    grid = runs.pivot_table(index="seed", columns="dataset", values=value, aggfunc="mean").reindex(
        columns=list(datasets)
    )
    return None if grid.isna().to_numpy().any() or grid.empty else grid.to_numpy(dtype=float)


def _rliable() -> tuple[Any, Any] | None:
    try:
        from rliable import library, metrics
    except ImportError as error:  # not installed: nothing to say, the extra is optional
        logger.info("rliable is not installed (%s); using this module's bootstrap", error)
        return None
    except Exception as error:  # installed, but its dependency arch fails to import (arch 7.2 with pandas 3)
        _note_rliable_unavailable(f"rliable does not import ({type(error).__name__}: {error})")
        return None
    return library, metrics


_rliable_noted: set[str] = set()
_rliable_reason = "rliable is not installed: pip install rliable"


def _note_rliable_unavailable(reason: str) -> None:
    """One line, once per process and reason, saying why the aggregates use this module's bootstrap."""
    global _rliable_reason
    line = _rliable_reason = " ".join(reason.split())  # one line, whatever the error's message holds
    if line not in _rliable_noted:
        _rliable_noted.add(line)
        logger.warning("%s; using this module's bootstrap (the same stratified percentile bootstrap)", line)


def _rliable_estimates(rliable: tuple[Any, Any], algorithm: str, grid: np.ndarray, reps: int, seed: int) -> Any:
    """rliable's IQM and mean of a ``(n_seeds, n_datasets)`` grid with their 95% CIs: ``(point, interval)``."""
    library, metrics = rliable
    points, intervals = library.get_interval_estimates(
        {algorithm: grid},
        lambda x: np.array([metrics.aggregate_iqm(x), metrics.aggregate_mean(x)]),
        reps=reps,
        random_state=np.random.RandomState(seed),  # rliable takes a RandomState, not a Generator
    )
    return np.asarray(points[algorithm]), np.asarray(intervals[algorithm])


def render_aggregates_markdown(
    aggregates: pd.DataFrame, differences: pd.DataFrame | None = None, baseline: str | None = None
) -> str:
    """The IQM / mean table, and the differences to a baseline, as Markdown."""
    lines = ["| algorithm | runs | IQM [95% CI] | mean [95% CI] |", "|---|---:|---:|---:|"]
    for algorithm, row in aggregates.iterrows():
        if not row.get("runs"):
            lines.append(f"| {algorithm} | 0 | - | - |")
            continue
        lines.append(
            f"| {algorithm} | {int(row['runs'])} | {row['iqm']:.1f} [{row['iqm_low']:.1f}, {row['iqm_high']:.1f}] "
            f"| {row['mean']:.1f} [{row['mean_low']:.1f}, {row['mean_high']:.1f}] |"
        )
    text = "\n".join(lines) + "\n"
    if differences is not None and len(differences) and baseline is not None:
        text += f"\n| IQM - IQM({baseline}) | difference [95% CI] | P(IQM higher) |\n|---|---:|---:|\n"
        for algorithm, row in differences.iterrows():
            interval = f"[{row['low']:+.1f}, {row['high']:+.1f}]"
            text += f"| {algorithm} | {row['difference']:+.1f} {interval} | {row['p_higher']:.2f} |\n"
    return text


# ---------------------------------------------------------------------------------------------- figures
def _pyplot() -> Any:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def plot_performance_profile(
    frame: pd.DataFrame,
    path: str | os.PathLike[str],
    algorithms: Sequence[str] | None = None,
    datasets: Sequence[str] | None = None,
    reps: int = 2000,
    seed: int = 0,
    value: str = "normalized_mean",
    column: str = "algorithm",
) -> Path:
    """Fraction of runs with a normalized score above τ, per algorithm, with a 95% stratified-bootstrap band."""
    plt = _pyplot()
    algorithms = list(algorithms) if algorithms is not None else list(dict.fromkeys(frame[column]))
    datasets = list(datasets) if datasets is not None else list(dict.fromkeys(frame["dataset"]))
    values = frame.loc[frame[value].notna(), value].to_numpy(dtype=float)
    low, high = profile_range(values)
    taus = np.linspace(low, high, 201)
    figure, axis = plt.subplots(figsize=(6.0, 4.0), dpi=100)
    for index, algorithm in enumerate(algorithms):
        groups = _per_dataset(frame, algorithm, datasets, value, column)
        if not any(len(g) for g in groups):
            continue
        everything = np.concatenate(groups)
        curve = (everything[:, None] > taus).mean(axis=0)
        resampled = stratified_bootstrap(groups, reps, np.random.default_rng(seed + index))  # (reps, N)
        curves = (resampled[:, :, None] > taus).mean(axis=1)  # (reps, n_tau)
        band_low, band_high = np.percentile(curves, [2.5, 97.5], axis=0)
        (line,) = axis.plot(taus, curve, label=algorithm, linewidth=1.8)
        axis.fill_between(taus, band_low, band_high, color=line.get_color(), alpha=0.15, linewidth=0)
    axis.set_xlabel("normalized score τ")
    axis.set_ylabel("fraction of runs with score > τ")
    axis.set_xlim(low, high)
    axis.set_ylim(0.0, 1.02)
    axis.grid(alpha=0.3)
    axis.legend(frameon=False, fontsize=8)
    figure.tight_layout()
    path = Path(path)
    figure.savefig(path)
    plt.close(figure)
    return path


def profile_range(values: np.ndarray) -> tuple[float, float]:
    """The τ range of a performance profile: from 0 (or the lowest score) to just past the highest score,
    so that scores far from 100 are not squeezed into a corner; 0 to 100 when there is no score."""
    values = np.asarray(values, dtype=float)
    values = values[np.isfinite(values)]
    if values.size == 0:
        return 0.0, 100.0
    low, high = min(0.0, float(values.min())), float(values.max())
    margin = 0.05 * (high - low) or 1.0
    return low, high + margin


def plot_bars(table: ScoreTable, path: str | os.PathLike[str], title: str = "") -> Path:
    """Grouped bars: one group per dataset and one for the table's Total divided by the number of datasets
    (labelled so: the Total itself is a sum, on another scale), one bar per column, ± std over seeds."""
    plt = _pyplot()
    datasets = [row for row in table.mean.index if row != TOTAL]
    n_datasets = max(len(datasets), 1)
    groups = [*datasets, f"{TOTAL} / {n_datasets}"]
    means = table.mean.loc[datasets].to_numpy(dtype=float)
    stds = table.std.loc[datasets].to_numpy(dtype=float)
    average = table.mean.loc[[TOTAL]].to_numpy(dtype=float) / n_datasets
    average_std = table.std.loc[[TOTAL]].to_numpy(dtype=float) / n_datasets
    means, stds = np.vstack([means, average]), np.vstack([stds, average_std])
    columns = list(table.mean.columns)
    width = 0.8 / max(len(columns), 1)
    figure, axis = plt.subplots(figsize=(max(6.0, 1.3 * len(groups) * max(1, len(columns)) * 0.45), 4.0), dpi=100)
    x = np.arange(len(groups))
    for index, column in enumerate(columns):
        axis.bar(
            x + (index - (len(columns) - 1) / 2) * width,
            np.nan_to_num(means[:, index]),
            width,
            yerr=np.nan_to_num(stds[:, index]),
            capsize=2,
            label=column,
        )
    axis.set_xticks(x, [_short(g) for g in groups], rotation=15, ha="right", fontsize=8)
    axis.set_ylabel("normalized score")
    axis.set_title(title, fontsize=10)
    axis.grid(axis="y", alpha=0.3)
    axis.legend(frameon=False, fontsize=7, ncol=2)
    figure.tight_layout()
    path = Path(path)
    figure.savefig(path)
    plt.close(figure)
    return path


def _short(name: str) -> str:
    return name.split(":", 1)[-1]


# ---------------------------------------------------------------------------------------------- a suite
def _ablation_rows(labelled: pd.DataFrame, suite: Suite, ablation: Ablation) -> tuple[pd.DataFrame, list, list]:
    """The ablation's runs with a ``column`` label ``<algorithm> / <setting>``, its columns and datasets."""
    rows = labelled[labelled["setting"].str.startswith(f"{ablation.name}/")].copy()
    rows["column"] = rows["algorithm"] + " / " + rows["setting"].str.slice(len(ablation.name) + 1)
    columns = [f"{a} / {s}" for a in ablation.algorithms for s in ablation.settings]
    datasets = [d.name for d in suite.datasets if ablation.datasets is None or d.name in ablation.datasets]
    return rows, columns, datasets


def ablation_table(labelled: pd.DataFrame, suite: Suite, ablation: Ablation) -> ScoreTable:
    """The ablation's table: datasets as rows, ``<algorithm> / <setting>`` as columns."""
    rows, columns, datasets = _ablation_rows(labelled, suite, ablation)
    return score_table(rows, datasets, columns, column="column")


def action_gradient_share(rows: pd.DataFrame) -> pd.Series:
    """Per run, the action objective's share of the shared-layer gradient the run ended with (its
    ``grad_norms``: each weighted objective's gradient norm); NaN where the run recorded none."""

    # load_results flattens each run's ``grad_norms`` into ``grad_norms.<objective>`` columns.
    norms = rows[[c for c in rows.columns if c.startswith("grad_norms.")]]
    total = norms.sum(axis=1, min_count=2)
    if "grad_norms.action_nll" not in norms:
        return pd.Series(float("nan"), index=rows.index)
    return norms["grad_norms.action_nll"] / total.where(total > 0)


def render_ablation_aggregates(labelled: pd.DataFrame, suite: Suite, ablation: Ablation, reps: int = 5000) -> str:
    """IQM and mean over all datasets of each setting (95% stratified bootstrap CIs), with the median
    share of the shared-layer gradient that the action objective carried at the end of training."""
    rows, columns, datasets = _ablation_rows(labelled, suite, ablation)
    if rows.empty:
        return ""
    aggregates = aggregate_scores(rows, columns, datasets, reps=reps, column="column", backend="numpy")
    shares = rows.assign(share=action_gradient_share(rows)).groupby("column")["share"].median()
    lines = ["| setting | runs | IQM [95% CI] | mean [95% CI] | action share of the gradient (median) |"]
    lines.append("|---|---:|---:|---:|---:|")
    for column, row in aggregates.iterrows():
        share = shares.get(column, float("nan"))
        share_text = "-" if _isnan(share) else f"{share:.0%}"
        if not row.get("runs"):
            lines.append(f"| {column} | 0 | - | - | - |")
            continue
        lines.append(
            f"| {column} | {int(row['runs'])} | {row['iqm']:.1f} [{row['iqm_low']:.1f}, {row['iqm_high']:.1f}] "
            f"| {row['mean']:.1f} [{row['mean_low']:.1f}, {row['mean_high']:.1f}] | {share_text} |"
        )
    return "\n".join(lines) + "\n"


def render_suite(
    suite: Suite, out_dir: str | os.PathLike[str], reps: int = 5000, baseline: str = "DT"
) -> dict[str, Path]:
    """Write the tables and figures of ``suite`` from ``<out_dir>/results.jsonl``; returns what was written.

    ``table.{md,tex,csv}``, ``aggregates.{md,csv}``, ``performance_profile.png``, ``results.csv`` (the
    rows, flat), per ablation ``ablation_<name>.{md,tex,csv,png}``, for a suite with budgets
    ``table_<updates>.md``, ``budgets.{md,csv}`` and ``budget_curve.png``; ``report.md`` gathers them.
    """
    out = Path(out_dir)
    frame = load_results(out / RESULTS_FILE)
    written: dict[str, Path] = {}

    def write(name: str, text: str) -> None:
        path = out / name
        path.write_text(text)
        written[name] = path

    out.mkdir(parents=True, exist_ok=True)
    if not frame.empty:
        flat = frame.drop(columns=[c for c in frame.columns if c in ("traceback",)])
        write("results.csv", flat.to_csv(index=False))
    datasets = [d.name for d in suite.datasets]
    algorithms = list(suite.algorithms)
    main = label_runs(frame, suite.main_runs())
    table = score_table(main, datasets, algorithms)
    reported = reported_scores(datasets, algorithms) if suite.reported == "paper" else None
    write("table.md", render_markdown(table, reported=reported))
    write(
        "table.tex",
        render_latex(table, reported=reported, caption=f"{suite.name}: D4RL-normalized score, mean ± std over seeds"),
    )
    write("table.csv", table_csv(table, reported))
    # Aggregates compare like with like: only the datasets on which every algorithm has a run.
    complete = [d for d in datasets if (table.count.loc[d, algorithms] > 0).all()]
    main_complete = main[main["dataset"].isin(complete)] if not main.empty else main
    aggregates = aggregate_scores(main_complete, algorithms, complete, reps=reps) if complete else pd.DataFrame()
    differences = (
        iqm_difference(main_complete, baseline, algorithms, complete, reps=reps)
        if complete and baseline in algorithms
        else None
    )
    if not aggregates.empty:
        text = render_aggregates_markdown(aggregates, differences, baseline)
        if len(complete) < len(datasets):
            text += f"\nOver the datasets every algorithm has finished so far: {', '.join(complete)}.\n"
        if int(table.count.loc[complete, algorithms].to_numpy().min()) < 2:
            text += (
                "\nSome datasets have a single run per algorithm: the stratified bootstrap has nothing to resample "
                "there, so these intervals understate the uncertainty (they collapse to the point with one seed).\n"
            )
        write("aggregates.md", text)
        write("aggregates.csv", aggregates.to_csv(float_format="%.4f"))
        written["performance_profile.png"] = plot_performance_profile(
            main_complete, out / "performance_profile.png", algorithms, complete
        )
    sections = [
        f"# {suite.name}\n",
        suite.description.strip() + "\n" if suite.description else "",
        _status(frame, suite),
    ]
    sections += ["\n## Normalized score (mean ± std over seeds)\n\n", written["table.md"].read_text()]
    if reported is not None:
        sections.append("\nColumns marked (reported) are the paper's Table 1 (D4RL v2 envs), not measured here.\n")
    if "aggregates.md" in written:
        sections += [
            "\n## Aggregates over all runs (95% stratified bootstrap CIs)\n\n",
            written["aggregates.md"].read_text(),
        ]
    if suite.budgets:
        from sb3_modt.benchmark.budgets import render_budgets

        budget_files = render_budgets(suite, main, out, reps=reps, baseline=baseline)
        written.update(budget_files)
        sections += [
            "\n## Normalized score against training budget (the same runs, evaluated after each budget)\n\n",
            budget_files["budgets.md"].read_text(),
        ]
        if "budget_curve.png" in budget_files:
            sections.append("\n![budget curve](budget_curve.png)\n")
        for updates in suite.budgets:
            sections += [f"\n### After {updates:,} updates\n\n", budget_files[f"table_{updates}.md"].read_text()]
    for ablation in suite.ablations:
        labelled = label_runs(frame, suite.ablation_runs(ablation))
        ablation_scores = ablation_table(labelled, suite, ablation)
        stem = f"ablation_{ablation.name}"
        write(
            f"{stem}.md",
            render_markdown(ablation_scores) + "\n" + render_ablation_aggregates(labelled, suite, ablation, reps),
        )
        write(f"{stem}.tex", render_latex(ablation_scores, caption=f"{suite.name}: ablation {ablation.name}"))
        write(f"{stem}.csv", table_csv(ablation_scores))
        written[f"{stem}.png"] = plot_bars(
            ablation_scores, out / f"{stem}.png", f"{suite.name}: ablation {ablation.name}"
        )
        sections += [f"\n## Ablation: {ablation.name}\n\n", written[f"{stem}.md"].read_text()]
    if (out / "attention.md").is_file():
        sections += ["\n## Attention (per block)\n\n", (out / "attention.md").read_text()]
    write("report.md", "".join(sections))
    return written


def _status(frame: pd.DataFrame, suite: Suite) -> str:
    runs = suite.runs()
    keys = {run.key for run in runs}
    ok = successful(frame)
    done = int(ok["key"].isin(keys).sum()) if not ok.empty else 0
    failed = 0
    if not frame.empty and "status" in frame:
        failed_keys = set(frame.loc[frame["status"] == "failed", "key"]) - set(ok["key"] if not ok.empty else [])
        failed = len(failed_keys & keys)
    text = (
        f"\nRuns finished: {done} of {len(runs)}" + (f" ({failed} failed, retried on resume)" if failed else "") + "."
    )
    if done and "wall_time_s" in ok:
        mine = ok[ok["key"].isin(keys)]
        seconds = float(mine["wall_time_s"].sum())
        text += (
            f" Run time, summed over runs: {seconds / 3600:.2f} h"
            if seconds >= 7200
            else f" Run time, summed over runs: {seconds / 60:.1f} min"
        )
        machines = _machines(mine)
        if machines:
            text += f" on {machines}"
        text += "."
        if "cpu_time_s" in mine and mine["cpu_time_s"].notna().all():
            # Wall time grows with whatever else runs on the machine; CPU time does not.
            text += f" CPU time, summed over runs: {float(mine['cpu_time_s'].sum()) / 60:.1f} min."
    return (
        text
        + " Scores are D4RL-normalized with the v2 reference returns applied to Gymnasium v5 envs (an approximation).\n"
    )


def _machines(frame: pd.DataFrame) -> str:
    if "machine.cpu" not in frame:
        return ""
    described = {
        f"{row['machine.cpu']} ({int(row['machine.cores'])} cores, "
        f"{int(row['machine.torch_threads'])} torch thread(s) per run)"
        for _, row in frame.iterrows()
        if isinstance(row.get("machine.cpu"), str) and not _isnan(row.get("machine.cores"))
    }
    return "; ".join(sorted(described))


def _isnan(value: Any) -> bool:
    return value is None or (isinstance(value, float) and math.isnan(value))

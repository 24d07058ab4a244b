"""The paper's table layout for a suite's results: rows by run key, mean ± std over seeds, and its renderings.

- :func:`load_results` / :func:`successful` / :func:`label_runs` read a results file and match its rows
  to a suite's runs by key.
- :func:`score_table` aggregates runs into the paper's Table 1 layout: datasets as rows, algorithms as
  columns, mean ± std over seeds (sample std, ``ddof=1``), a Total row (the sum of the per-dataset
  means, as in the paper; its ± is the std over seeds of the per-seed totals), the best per row in bold.
  :func:`render_markdown`, :func:`render_latex` and :func:`table_csv` write it.

The statistics live in :mod:`~sb3_modt.benchmark.statistics`, the paper's reported numbers in
:mod:`~sb3_modt.benchmark.reported`, the figures in :mod:`~sb3_modt.benchmark.plots`, and the whole
report of a suite in :mod:`~sb3_modt.benchmark.report`.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from sb3_modt.benchmark.results import ResultsFile
from sb3_modt.benchmark.suite import Run

TOTAL = "Total"


REPORTED_SUFFIX = " (reported)"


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
    return render_latex_cells(cells, caption, label)


def render_latex_cells(cells: pd.DataFrame, caption: str | None = None, label: str | None = None) -> str:
    """A LaTeX ``tabular`` (booktabs) of cells already written as LaTeX, rows as datasets; labels escaped."""
    cells = cells.copy()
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

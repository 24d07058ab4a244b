"""Figures of a suite: the performance profile (fraction of runs above each normalized score, with its
bootstrap band) and the bar plot of an ablation, the budget curve, the online curve. Matplotlib is imported when a
figure is drawn."""

from __future__ import annotations

import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from sb3_modt.benchmark.statistics import _per_dataset, stratified_bootstrap
from sb3_modt.benchmark.tables import TOTAL, ScoreTable
from sb3_modt.files import atomic_write


def _pyplot() -> Any:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def save_figure(figure: Any, path: str | os.PathLike[str]) -> Path:
    """Write a Matplotlib figure atomically (the format from the file's suffix); returns the path."""
    path = Path(path)
    atomic_write(path, lambda handle: figure.savefig(handle, format=path.suffix.lstrip(".") or "png"))
    return path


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
    save_figure(figure, path)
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
    save_figure(figure, path)
    plt.close(figure)
    return path


def _short(name: str) -> str:
    return name.split(":", 1)[-1]


def plot_budget_curve(aggregates: pd.DataFrame, path: str | os.PathLike[str], title: str = "") -> Path:
    """Normalized score (IQM over all runs, 95% CI band) against gradient updates, one line per algorithm."""
    plt = _pyplot()
    figure, axis = plt.subplots(figsize=(6.0, 4.0))
    for algorithm in dict.fromkeys(aggregates["algorithm"]):
        curve = aggregates[aggregates["algorithm"] == algorithm].sort_values("updates")
        curve = curve[np.isfinite(curve["iqm"].astype(float))]
        if curve.empty:
            continue
        (line,) = axis.plot(curve["updates"], curve["iqm"], marker="o", label=algorithm)
        axis.fill_between(curve["updates"], curve["iqm_low"], curve["iqm_high"], color=line.get_color(), alpha=0.15)
    axis.set_xlabel("gradient updates")
    axis.set_ylabel("normalized score (IQM, 95% CI)")
    axis.set_title(title)
    axis.grid(alpha=0.3)
    axis.legend(fontsize=8)
    figure.tight_layout()
    path = save_figure(figure, path)
    plt.close(figure)
    return path


def plot_online_curve(
    points: pd.DataFrame, path: str | os.PathLike[str], datasets: Sequence[str], title: str = ""
) -> Path:
    """Normalized score against env steps of online fine-tuning, one panel per dataset, one line per algorithm:
    the mean over seeds with a ± std band; step 0 is the offline phase's final score.

    :param points: ``dataset, algorithm, seed, steps, normalized_mean`` (``online.curve_points``)
    """
    plt = _pyplot()
    shown = [d for d in datasets if (points["dataset"] == d).any()]
    algorithms = list(dict.fromkeys(points["algorithm"]))  # one colour per algorithm in every panel
    figure, axes = plt.subplots(1, max(len(shown), 1), figsize=(4.0 * max(len(shown), 1), 3.6), squeeze=False)
    for axis, dataset in zip(axes[0], shown, strict=False):
        rows = points[(points["dataset"] == dataset) & points["normalized_mean"].notna()]
        for index, algorithm in enumerate(algorithms):
            curve = rows[rows["algorithm"] == algorithm].groupby("steps")["normalized_mean"]
            if not len(curve):
                continue
            mean, std = curve.mean(), curve.std(ddof=1).fillna(0.0)
            axis.plot(mean.index, mean.to_numpy(), marker="o", color=f"C{index}", label=algorithm)
            axis.fill_between(mean.index, mean - std, mean + std, color=f"C{index}", alpha=0.15, linewidth=0)
        axis.set_title(_short(dataset), fontsize=9)
        axis.set_xlabel("env steps online (0: offline)")
        axis.grid(alpha=0.3)
    axes[0][0].set_ylabel("normalized score (mean ± std over seeds)")
    axes[0][0].legend(frameon=False, fontsize=8)
    figure.suptitle(title, fontsize=10)
    figure.tight_layout()
    path = save_figure(figure, path)
    plt.close(figure)
    return path

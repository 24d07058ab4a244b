"""Aggregate statistics over runs: the interquartile mean (IQM) and the mean with 95% stratified bootstrap
confidence intervals (Agarwal et al., 2021), and differences to a baseline.

:func:`aggregate_scores` goes through ``rliable`` when it is installed and the runs form a full
seeds x datasets grid, otherwise through the same percentile bootstrap written here.
"""

from __future__ import annotations

import logging
from collections.abc import Sequence
from typing import Any

import numpy as np
import pandas as pd

logger = logging.getLogger(__name__)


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


def _finished_runs(rows: pd.DataFrame) -> pd.Series:
    """Runs with a score per ``(dataset, algorithm)``; a failed run (no score) is no run."""
    if "normalized_mean" in rows:
        rows = rows[rows["normalized_mean"].notna()]
    if rows.empty:
        return pd.Series(dtype=int)
    return rows.groupby(["dataset", "algorithm"]).size()


def fewest_runs(rows: pd.DataFrame, datasets: Sequence[str], algorithms: Sequence[str]) -> int:
    """The fewest finished runs that any of ``algorithms`` has on any of ``datasets`` (0 when one is missing).

    Tables and budget summaries print :data:`SINGLE_RUN_NOTE` below their intervals when this is 1.
    """
    counts = _finished_runs(rows)
    return min((int(counts.get((d, a), 0)) for d in datasets for a in algorithms), default=0)


def complete_datasets(rows: pd.DataFrame, datasets: Sequence[str], algorithms: Sequence[str]) -> list[str]:
    """The datasets on which every algorithm has at least one run in ``rows``: aggregates over them compare
    like with like while a suite is still running."""
    counts = _finished_runs(rows)
    return [d for d in datasets if all(counts.get((d, a), 0) > 0 for a in algorithms)]


SINGLE_RUN_NOTE = (
    "Some algorithms have a single run on some dataset: the stratified bootstrap has nothing to resample "
    "there, so these intervals understate the spread over seeds (with one run per dataset they collapse "
    "to the point)."
)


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


def action_gradient_share(rows: pd.DataFrame) -> pd.Series:
    """Per run, the action objective's share of the shared-layer gradient the run ended with (its
    ``grad_norms``: each weighted objective's gradient norm); NaN where the run recorded none."""

    # load_results flattens each run's ``grad_norms`` into ``grad_norms.<objective>`` columns.
    norms = rows[[c for c in rows.columns if c.startswith("grad_norms.")]]
    total = norms.sum(axis=1, min_count=2)
    if "grad_norms.action_nll" not in norms:
        return pd.Series(float("nan"), index=rows.index)
    return norms["grad_norms.action_nll"] / total.where(total > 0)

"""The paper's Table 1 as reported (D4RL v2, normalized score), shown beside measured tables, never mixed in."""

from __future__ import annotations

import re
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import pandas as pd

from sb3_modt.benchmark.tables import TOTAL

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

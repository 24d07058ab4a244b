"""Helpers of the benchmark tests: synthetic Hopper-shaped data, the tiny suite on it, a hand-written results file."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import yaml

from sb3_modt.benchmark.suite import SUITES_DIR
from sb3_modt.benchmark.tables import load_results


def write_synthetic(path: Path, seed: int, n: int = 400, episode: int = 100) -> Path:
    """Hopper-shaped random trajectories (11-d states, 3-d actions) as flat D4RL-style arrays."""
    rng = np.random.default_rng(seed)
    np.savez(
        path,
        observations=rng.normal(size=(n, 11)).astype(np.float32),
        actions=rng.uniform(-1, 1, size=(n, 3)).astype(np.float32),
        rewards=rng.uniform(0, 3, size=n).astype(np.float32),
        terminals=np.zeros(n, dtype=bool),
        timeouts=(np.arange(n) % episode) == episode - 1,
    )
    return path


@pytest.fixture(scope="module")
def tiny_data(tmp_path_factory: pytest.TempPathFactory) -> dict:
    """benchmarks/suites/tiny.yml with its two datasets replaced by synthetic ones."""
    folder = tmp_path_factory.mktemp("data")
    data = yaml.safe_load((SUITES_DIR / "tiny.yml").read_text())
    data["datasets"] = [
        {"name": f"syn-{i}", "source": str(write_synthetic(folder / f"syn-{i}.npz", i)), "env_id": "Hopper-v5"}
        for i in range(2)
    ]
    data["attention"]["dataset"] = "syn-0"
    return data


HAND_WRITTEN = [
    # dataset, algorithm, seed, normalized score
    ("d1", "A", 0, 10.0),
    ("d1", "A", 1, 20.0),
    ("d1", "A", 2, 30.0),
    ("d1", "B", 0, 40.0),
    ("d1", "B", 1, 50.0),
    ("d1", "B", 2, 60.0),
    ("d2", "A", 0, 90.0),
    ("d2", "A", 1, 80.0),
    ("d2", "A", 2, 70.0),
    ("d2", "B", 0, 5.0),
    ("d2", "B", 1, 5.0),
    ("d2", "B", 2, 5.0),
]


@pytest.fixture
def hand_written(tmp_path: Path) -> pd.DataFrame:
    path = tmp_path / "results.jsonl"
    lines = [
        json.dumps(
            {
                "key": f"{d}-{a}-{s}",
                "dataset": d,
                "algorithm": a,
                "seed": s,
                "setting": "default",
                "status": "ok",
                "normalized_mean": v,
            }
        )
        for d, a, s, v in HAND_WRITTEN
    ]
    lines.append(
        json.dumps({"key": "d2-B-9", "dataset": "d2", "algorithm": "B", "seed": 9, "status": "failed", "error": "boom"})
    )
    path.write_text("\n".join(lines) + "\n")
    return load_results(path)

"""Print how the embedded datasets meet D4RL's level definitions (the checks of tests/test_embedded_levels.py).

    python benchmarks/level_check.py            # every env with embedded data
    python benchmarks/level_check.py hopper

Per env: medium's mean normalized return (target [20, 80]), the mean of medium-expert's better half of
episodes (target >= medium + 20), medium-replay's 10th percentile (target < medium), and per dataset the
fraction of action entries exactly on the bounds (target <= 5%).
"""

from __future__ import annotations

import json
import sys

import numpy as np

from sb3_modt.data import load_dataset
from sb3_modt.data.registry import EMBEDDED_DIR
from sb3_modt.data.scores import normalized_score

LEVELS = ("random", "medium", "medium-replay", "expert", "medium-expert")


def normalized(name: str) -> np.ndarray:
    dataset = load_dataset(name)
    return np.asarray(normalized_score(dataset, dataset.episode_returns.astype(np.float64)))


def main(envs: list[str]) -> None:
    print("| env | medium | medium-expert top half | medium-replay 10th pct | actions on bounds (max) |")
    print("|---|---:|---:|---:|---:|")
    for env in envs:
        medium = normalized(f"{env}-medium-mini").mean()
        both = np.sort(normalized(f"{env}-medium-expert-mini"))
        replay = np.percentile(normalized(f"{env}-medium-replay-mini"), 10)
        bounds = []
        for level in LEVELS:
            card = json.loads((EMBEDDED_DIR / f"{env}-{level}-mini.json").read_text())
            actions = load_dataset(f"{env}-{level}-mini").actions
            low, high = np.asarray(card["action_low"]), np.asarray(card["action_high"])
            bounds.append(float(((actions <= low) | (actions >= high)).mean()))
        print(f"| {env} | {medium:.1f} | {both[len(both) // 2 :].mean():.1f} | {replay:.1f} | {max(bounds):.2%} |")


if __name__ == "__main__":
    found = sorted({p.name.split("-")[0] for p in EMBEDDED_DIR.glob("*-medium-mini.json")})
    main(sys.argv[1:] or found)

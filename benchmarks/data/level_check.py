"""Print how the embedded datasets meet D4RL's level definitions (the checks of tests/test_embedded_levels.py).

    python benchmarks/data/level_check.py            # every env with embedded data
    python benchmarks/data/level_check.py hopper
    python benchmarks/data/level_check.py --datasets # also the README's table of every shipped dataset

Per env: medium's mean normalized return (target [20, 80]), the mean of medium-expert's better half of
episodes (target >= medium + 20), medium-replay's 10th percentile (target < medium), and per dataset the
fraction of action entries exactly on the bounds (target <= 5%).

Envs without D4RL scores (the discrete LunarLander-v3 sets, the Dict-observation MiniGrid-DoorKey-5x5 ones) get
the table of raw returns instead, with the random and expert reference returns the collector measured
(tests/test_embedded_discrete.py and tests/test_minigrid.py check them); returns under 10 in size (MiniGrid's lie in
[0, 1)) are printed with three decimals.
"""

from __future__ import annotations

import json
import sys

import numpy as np

from sb3_modt.data import load_dataset
from sb3_modt.data.collect.cards import actions_on_bounds_fraction
from sb3_modt.data.registry import EMBEDDED_DIR

LEVELS = ("random", "medium", "medium-replay", "expert", "medium-expert")


def normalized(name: str) -> np.ndarray:
    return load_dataset(name).normalized_episode_returns()


def _steps(value: int) -> str:
    if value % 1000:
        return f"{value:,}"
    return f"{value / 1e6:g}M" if value >= 1_000_000 else f"{value / 1e3:g}k"


def _behaviour(card: dict) -> str:
    policy = card["behaviour_policy"]
    if card["level"] == "random":
        return policy["policy"]
    if card["level"] == "medium-expert":
        return "medium + expert"
    if card["level"] == "medium-replay":
        medium = policy["medium"]["checkpoint_step"]
        return f"every policy up to {_steps(medium)} steps ({_steps(policy['replay_transitions_total'])} transitions)"
    return f"checkpoint at {_steps(policy['checkpoint_step'])} steps ({policy['eval_d4rl_normalized_return_mean']:.1f})"


def dataset_table(envs: list[str]) -> None:
    header = "| dataset | transitions | episodes | return mean ± std | normalized |"
    print(header + " behaviour policy (30-episode evaluation, normalized) |")
    print("|---|---:|---:|---|---:|---|")
    for env in envs:
        for level in LEVELS:
            name = f"{env}-{level}-mini"
            card = json.loads((EMBEDDED_DIR / f"{name}.json").read_text())
            print(
                f"| `{name}` | {card['n_transitions']:,} | {card['n_episodes']:,} | "
                f"{card['return_mean']:,.1f} ± {card['return_std']:,.1f} | {card['d4rl_normalized_return_mean']:.1f} | "
                f"{_behaviour(card)} |"
            )
    total = sum(path.stat().st_size for path in EMBEDDED_DIR.iterdir() if path.suffix in (".npz", ".json"))
    print(f"\n{total / 1e6:.1f} MB of npz files and cards")


def _is_d4rl(env: str) -> bool:
    return "action_space" not in json.loads((EMBEDDED_DIR / f"{env}-medium-mini.json").read_text())


def _raw(value: float) -> str:
    """A raw return: one decimal, or three where returns are small (MiniGrid's lie in [0, 1))."""
    return f"{value:,.3f}" if abs(value) < 10 else f"{value:,.1f}"


def raw_return_table(env: str) -> None:
    """The datasets of an env D4RL has no scores for: raw returns, and the collector's reference returns."""
    print("| dataset | transitions | episodes | return mean ± std | behaviour policy (30-episode evaluation) |")
    print("|---|---:|---:|---|---|")
    for level in ("medium", "medium-replay", "expert", "medium-expert"):
        name = f"{env}-{level}-mini"
        card = json.loads((EMBEDDED_DIR / f"{name}.json").read_text())
        if level in ("medium", "expert"):
            policy = card["behaviour_policy"]
            behaviour = (
                f"checkpoint at {_steps(policy['checkpoint_step'])} steps ({_raw(policy['eval_return_mean'])} ± "
                f"{_raw(policy['eval_return_std'])}; level score {policy['level_score']:.1f})"
            )
        else:
            behaviour = _behaviour(card).split(" (")[0] if level == "medium-expert" else _behaviour(card)
        print(
            f"| `{name}` | {card['n_transitions']:,} | {card['n_episodes']:,} | "
            f"{_raw(card['return_mean'])} ± {_raw(card['return_std'])} | {behaviour} |"
        )
    references = card["reference_returns"]
    size = sum(path.stat().st_size for path in EMBEDDED_DIR.glob(f"{env}-*") if path.suffix in (".npz", ".json"))
    print(f"\nreference returns: random {_raw(references['random'])}, expert {_raw(references['expert'])}")
    print(f"{size / 1e6:.2f} MB of npz files and cards")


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
            bounds.append(actions_on_bounds_fraction(actions, card["action_low"], card["action_high"]))
        print(f"| {env} | {medium:.1f} | {both[len(both) // 2 :].mean():.1f} | {replay:.1f} | {max(bounds):.2%} |")


if __name__ == "__main__":
    arguments = [arg for arg in sys.argv[1:] if arg != "--datasets"]
    found = sorted({p.name.removesuffix("-medium-mini.json") for p in EMBEDDED_DIR.glob("*-medium-mini.json")})
    chosen = arguments or found
    d4rl = [env for env in chosen if _is_d4rl(env)]
    if d4rl:
        main(d4rl)
        if "--datasets" in sys.argv[1:]:
            print()
            dataset_table(d4rl)
    for env in chosen:
        if not _is_d4rl(env):
            print()
            raw_return_table(env)

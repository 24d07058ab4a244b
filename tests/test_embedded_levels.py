"""The shipped datasets mean what D4RL's levels mean, and their actions sit inside the bounds.

For each env of the embedded set: medium's mean normalized return lies in [20, 80]; the better half of
medium-expert's episodes is at least 20 points above medium; medium-replay's worst decile is below
medium; at most 5% of any dataset's action entries lie exactly on the bounds (a tanh-squashed
behaviour policy, as D4RL's SAC, rather than a clipped Gaussian). The discrete-action families, scored on
their own run-relative scale (D4RL has no scores for them), order their levels by return as their cards say.
"""

from __future__ import annotations

import json

import numpy as np
import pytest

from sb3_modt.data import load_dataset
from sb3_modt.data.registry import EMBEDDED_DIR

ENVS = ("hopper", "walker2d", "halfcheetah")
RUN_RELATIVE = ("lunarlander", "minigrid-doorkey-5x5")
LEVELS = ("random", "medium", "medium-replay", "expert", "medium-expert")


def normalized_returns(name: str) -> np.ndarray:
    return load_dataset(name).normalized_episode_returns()


@pytest.mark.parametrize("env", ENVS)
def test_every_level_is_shipped_with_its_card(env: str) -> None:
    for level in LEVELS:
        card = json.loads((EMBEDDED_DIR / f"{env}-{level}-mini.json").read_text())
        assert card["level"] == level and card["env_id"].lower().startswith(env)


@pytest.mark.parametrize("env", ENVS)
def test_levels_are_ordered_as_d4rls(env: str) -> None:
    medium = normalized_returns(f"{env}-medium-mini").mean()
    assert 20.0 <= medium <= 80.0, f"{env}-medium-mini: mean normalized return {medium:.1f}"
    both = np.sort(normalized_returns(f"{env}-medium-expert-mini"))
    top_half = both[len(both) // 2 :].mean()
    assert top_half >= medium + 20.0, f"{env}-medium-expert-mini: top half {top_half:.1f}, medium {medium:.1f}"
    replay = normalized_returns(f"{env}-medium-replay-mini")
    assert np.percentile(replay, 10) < medium, f"{env}-medium-replay-mini: worst decile not below medium"


@pytest.mark.parametrize("env", ENVS)
@pytest.mark.parametrize("level", LEVELS)
def test_actions_sit_inside_the_bounds(env: str, level: str) -> None:
    name = f"{env}-{level}-mini"
    dataset = load_dataset(name)
    card = json.loads((EMBEDDED_DIR / f"{name}.json").read_text())
    low, high = np.asarray(card["action_low"]), np.asarray(card["action_high"])
    on_bounds = float(((dataset.actions <= low) | (dataset.actions >= high)).mean())
    assert on_bounds <= 0.05, f"{name}: {on_bounds:.1%} of the action entries lie on the bounds"
    if "actions_on_bounds_fraction" in card:
        assert card["actions_on_bounds_fraction"] == pytest.approx(on_bounds)


@pytest.mark.parametrize("family", RUN_RELATIVE)
def test_run_relative_levels_are_ordered_by_return_as_their_cards_say(family: str) -> None:
    medium, replay, expert = (
        json.loads((EMBEDDED_DIR / f"{family}-{level}-mini.json").read_text())
        for level in ("medium", "medium-replay", "expert")
    )
    references = expert["reference_returns"]
    assert "not D4RL scores" in references["how"]
    assert references["random"] < medium["behaviour_policy"]["eval_return_mean"] < references["expert"]
    # medium: a checkpoint a third to 70% of the way from random to expert, on the run-relative scale
    assert medium["behaviour_policy"]["level_score_scale"] == "run-relative"
    assert 100 / 3 - 0.01 <= medium["behaviour_policy"]["level_score"] <= 70
    assert references["expert"] == pytest.approx(expert["behaviour_policy"]["eval_return_mean"])
    # the data follows its behaviour policies: expert above medium, medium-replay's early policies below it
    assert replay["return_mean"] < medium["return_mean"] < expert["return_mean"]

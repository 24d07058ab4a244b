"""ppo_tanh: PPO acting through tanh, so that collected actions sit inside the bounds as SAC's do."""

from __future__ import annotations

import json
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
from conftest import TINY_COLLECT

from sb3_modt.data import load_dataset
from sb3_modt.data.collect import collect
from sb3_modt.data.collect.behaviour import RAW_BOUND, TanhActions, squash_actions


def test_squash_maps_the_raw_line_onto_the_bounds_monotonically() -> None:
    low, high = np.array([-1.0, 0.0]), np.array([1.0, 4.0])
    raw = np.array([[-RAW_BOUND, -RAW_BOUND], [0.0, 0.0], [0.5, 0.5], [RAW_BOUND, RAW_BOUND]])
    out = squash_actions(raw, low, high)
    assert out.dtype == np.float32
    np.testing.assert_allclose(out[1], [0.0, 2.0])
    np.testing.assert_allclose(out[0], low, atol=1e-6)
    np.testing.assert_allclose(out[3], high, atol=1e-6)
    assert (low < out[2]).all() and (out[2] < high).all() and out[2][0] == pytest.approx(np.tanh(0.5))


def test_the_wrapper_exposes_a_wide_space_and_feeds_the_env_its_bounds() -> None:
    env = TanhActions(gym.make("Hopper-v5"))
    assert env.action_space.low.min() == -RAW_BOUND and env.action_space.high.max() == RAW_BOUND
    np.testing.assert_allclose(env.action(np.full(3, 30.0)), np.ones(3))
    with pytest.raises(ValueError, match="ppo_tanh: needs a Box action space with finite bounds"):
        TanhActions(gym.make("CartPole-v1"))


@pytest.mark.filterwarnings("ignore::DeprecationWarning")
def test_a_ppo_tanh_collection_keeps_every_action_inside_the_bounds(tmp_path: Path) -> None:
    options = {**TINY_COLLECT, "steps": 600, "algo": "ppo_tanh", "eval_freq": 1024, "eval_episodes": 1}
    options.update(out=tmp_path / "out", work_dir=tmp_path / "work")
    for level in ("medium", "medium-replay"):
        card = json.loads(collect("Hopper-v5", level, **options).read_text())
        actions = load_dataset(str(tmp_path / "out" / f"hopper-{level}.json")).actions
        assert card["behaviour_algo"] == "ppo_tanh" and card["actions_on_bounds_fraction"] == 0.0
        assert (np.abs(actions) < 1.0).all() and np.abs(actions).max() > 0.2  # squashed, not collapsed

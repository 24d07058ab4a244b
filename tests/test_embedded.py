"""The datasets shipped inside the package: present, loadable by name, true to their cards and their level."""

from __future__ import annotations

import json

import numpy as np
import pytest

from sb3_modt.data.collect import LEVELS as LEVEL_NAMES
from sb3_modt.data.storage import EMBEDDED_DIR, embedded_names, load_arrays, load_package_dataset

REQUIRED = ("hopper-random-mini", "hopper-medium-mini", "hopper-medium-replay-mini", "hopper-medium-expert-mini")
SHIPPED = tuple(f"{env}-{level}-mini" for env in ("hopper", "walker2d", "halfcheetah") for level in LEVEL_NAMES)
# training envs of each env's ppo_tanh run: 8 as the README's PPO recipe; HalfCheetah rl-zoo's tuned single env
N_ENVS = {"Hopper-v5": 8, "Walker2d-v5": 8, "HalfCheetah-v5": 1}
MAX_BYTES = 60 * 1024 * 1024
NEW_SPACES_BYTES = 20_000_000  # issue 32: 20 MB more for the discrete, image and dict datasets together


def _card(name: str) -> dict:
    return json.loads((EMBEDDED_DIR / f"{name}.json").read_text())


def test_the_default_datasets_are_shipped_within_60_mb_and_the_new_spaces_within_20_mb_more() -> None:
    assert set(REQUIRED) <= set(SHIPPED) <= set(embedded_names())
    files = [path for path in EMBEDDED_DIR.iterdir() if path.suffix in (".npz", ".json")]
    mujoco = [path for path in files if path.name.split("-")[0] in ("hopper", "walker2d", "halfcheetah")]
    assert sum(path.stat().st_size for path in mujoco) <= MAX_BYTES
    assert sum(path.stat().st_size for path in files) - sum(path.stat().st_size for path in mujoco) <= NEW_SPACES_BYTES


@pytest.mark.parametrize("name", REQUIRED)
def test_embedded_dataset_loads_by_name_and_matches_its_card(name: str) -> None:
    dataset = load_package_dataset(name)  # the data hash in the card is checked on load
    card = _card(name)
    assert dataset.name == card["name"] == name
    assert dataset.env_id == card["env_id"] == "Hopper-v5"
    assert dataset.num_transitions == card["n_transitions"]
    assert dataset.num_episodes == card["n_episodes"]
    assert int(dataset.terminated.sum()) == card["n_terminal_episodes"]
    assert float(dataset.episode_returns.mean()) == pytest.approx(card["return_mean"], rel=1e-5)
    assert float(dataset.episode_returns.std()) == pytest.approx(card["return_std"], rel=1e-4)
    # rollout levels hold exactly their collection steps, medium-replay whole episodes up to them,
    # medium-expert both parts; the sizes are picked to fit three envs under 60 MB
    steps = card["collection_steps"]
    assert steps >= 20_000
    assert 0.95 * steps <= dataset.num_transitions <= 2 * steps
    assert dataset.observations.shape[1] == 11 and dataset.actions.shape[1] == 3
    assert dataset.next_observations is not None and dataset.episode_lengths.max() <= 1000
    assert dataset.ref_min_score == pytest.approx(-20.272305) and dataset.ref_max_score == pytest.approx(3234.3)
    for key in ("versions", "command", "seed", "collection_steps", "ref_scores_note", "d4rl_normalized_return_mean"):
        assert key in card, key
    assert {"gymnasium", "mujoco", "stable_baselines3", "numpy"} <= set(card["versions"])


def test_medium_expert_is_the_shipped_medium_and_expert_parts() -> None:
    card = _card("hopper-medium-expert-mini")
    assert card["concatenation_of"] == ["hopper-medium-mini.json", "hopper-expert-mini.json"]
    assert not (EMBEDDED_DIR / "hopper-medium-expert-mini.npz").exists()
    both, _ = load_arrays("hopper-medium-expert-mini")
    medium, _ = load_arrays("hopper-medium-mini")
    expert, _ = load_arrays("hopper-expert-mini")
    for key in ("observations", "actions", "rewards", "next_observations"):
        np.testing.assert_array_equal(both[key], np.concatenate([medium[key], expert[key]]))


def test_levels_have_the_quality_their_names_say() -> None:
    medium, expert = _card("hopper-medium-mini"), _card("hopper-expert-mini")
    replay, random = _card("hopper-medium-replay-mini"), _card("hopper-random-mini")
    # medium: about a third of the expert level (D4RL-normalized), confirmed by a long evaluation
    assert 30 <= medium["behaviour_policy"]["eval_d4rl_normalized_return_mean"] <= 70
    assert medium["behaviour_policy"]["eval_episodes"] >= 10
    assert 25 <= medium["d4rl_normalized_return_mean"] <= 70
    # the expert part is clearly above medium
    assert expert["return_mean"] >= 1.3 * medium["return_mean"]
    assert expert["behaviour_policy"]["eval_return_mean"] >= 1.3 * medium["behaviour_policy"]["eval_return_mean"]
    # medium-replay mixes the early policies with the medium one; random is near 0
    assert (
        random["d4rl_normalized_return_mean"]
        < 5
        < replay["d4rl_normalized_return_mean"]
        < medium["d4rl_normalized_return_mean"]
    )
    assert replay["behaviour_policy"]["medium"]["checkpoint_step"] == medium["behaviour_policy"]["checkpoint_step"]


@pytest.mark.parametrize("env_id", sorted(N_ENVS))
def test_embedded_cards_record_the_ppo_tanh_recipe_and_the_command(env_id: str) -> None:
    prefix = env_id.split("-")[0].lower()
    for level in ("medium", "medium-replay", "expert"):
        card = _card(f"{prefix}-{level}-mini")
        assert card["behaviour_algo"] == "ppo_tanh" and card["behaviour_n_envs"] == N_ENVS[env_id]
        assert card["actions_on_bounds_fraction"] <= 0.05
        assert card["behaviour_train_steps"] >= card["behaviour_policy"].get("checkpoint_step", 0)
        assert card["command"].startswith(f"sb3-modt collect --env {env_id}") and "--suffix=-mini" in card["command"]


def test_halfcheetah_policy_normalized_its_observations_and_the_data_holds_raw_ones() -> None:
    card = _card("halfcheetah-medium-mini")
    assert card["behaviour_algo_kwargs"]["normalize_observations"] is True
    observations = load_package_dataset("halfcheetah-medium-mini").observations
    # raw HalfCheetah observations: joint velocities spread far beyond a normalized unit scale
    assert observations.std(axis=0).max() > 3.0

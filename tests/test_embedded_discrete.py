"""The discrete-action datasets shipped inside the package (LunarLander-v3): loadable by name, true to their cards,
ordered by return as their cards say, small, and trainable."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch as th
from gymnasium import spaces

from sb3_modt import BC, DT, MODT, MOTRDT
from sb3_modt.data import load_dataset
from sb3_modt.data.storage import EMBEDDED_DIR, load_arrays

LEVELS = ("medium", "medium-replay", "expert", "medium-expert")
NAMES = tuple(f"lunarlander-{level}-mini" for level in LEVELS)
MAX_BYTES = 5_000_000  # of the 20 MB issue 32 allows for all its new data


def _card(name: str) -> dict:
    return json.loads((EMBEDDED_DIR / f"{name}.json").read_text())


def test_the_discrete_datasets_are_shipped_in_a_few_megabytes() -> None:
    files = [path for path in EMBEDDED_DIR.glob("lunarlander-*") if path.suffix in (".npz", ".json")]
    assert {f"{name}.json" for name in NAMES} <= {path.name for path in files}
    assert not (EMBEDDED_DIR / "lunarlander-medium-expert-mini.npz").exists()  # the parts, stored once
    assert sum(path.stat().st_size for path in files) <= MAX_BYTES


@pytest.mark.parametrize("name", NAMES)
def test_each_loads_by_name_with_the_env_s_integer_actions_and_matches_its_card(name: str) -> None:
    dataset = load_dataset(name)  # through the registry; the card's data hash is checked on load
    card = _card(name)
    assert dataset.name == card["name"] == name and dataset.env_id == card["env_id"] == "LunarLander-v3"
    assert dataset.action_space == spaces.Discrete(4) and dataset.actions.dtype == np.int64
    assert set(np.unique(dataset.actions)) == {0, 1, 2, 3}
    assert dataset.observations.shape[1] == 8 and dataset.episode_lengths.max() <= 1000
    assert dataset.num_transitions == card["n_transitions"] and dataset.num_episodes == card["n_episodes"]
    assert float(dataset.episode_returns.mean()) == pytest.approx(card["return_mean"], rel=1e-5)
    assert dataset.ref_min_score is None and dataset.ref_max_score is None  # no D4RL scores for LunarLander
    assert card["command"].startswith("sb3-modt collect --env LunarLander-v3") and "--algo ppo " in card["command"]
    assert {"gymnasium", "box2d", "stable_baselines3"} <= set(card["versions"])
    assert load_dataset(f"embedded:{name}").num_transitions == dataset.num_transitions


def test_the_levels_are_apart_and_medium_replay_starts_near_random() -> None:
    """Beyond the order every run-relative family keeps (tests/test_embedded_levels.py)."""
    medium, replay, expert = (_card(f"lunarlander-{level}-mini") for level in ("medium", "medium-replay", "expert"))
    references = expert["reference_returns"]
    assert expert["return_mean"] - medium["return_mean"] >= 0.25 * (references["expert"] - references["random"])
    replay_returns = load_dataset("lunarlander-medium-replay-mini").episode_returns
    assert np.percentile(replay_returns, 10) < references["random"] + 0.5 * (
        medium["return_mean"] - references["random"]
    )
    assert replay["behaviour_policy"]["medium"]["checkpoint_step"] == medium["behaviour_policy"]["checkpoint_step"]


def test_medium_expert_is_the_shipped_medium_and_expert_parts() -> None:
    card = _card("lunarlander-medium-expert-mini")
    assert card["concatenation_of"] == ["lunarlander-medium-mini.json", "lunarlander-expert-mini.json"]
    both, _ = load_arrays("lunarlander-medium-expert-mini")
    parts = [load_arrays(f"lunarlander-{level}-mini")[0] for level in ("medium", "expert")]
    for key in ("observations", "actions", "rewards", "next_observations"):
        np.testing.assert_array_equal(both[key], np.concatenate([part[key] for part in parts]))


@pytest.mark.parametrize("cls", [MODT, DT, BC], ids=lambda cls: cls.__name__)
def test_a_few_updates_train_on_the_shipped_data_and_act_in_its_action_space(cls: type) -> None:
    th.set_num_threads(1)
    dataset = load_dataset("lunarlander-medium-mini")
    if cls is BC:
        model = BC("MlpPolicy", dataset=dataset, batch_size=16, seed=0, policy_kwargs={"net_arch": [16]})
    else:
        tiny = {"embed_dim": 16, "n_layer": 1, "n_head": 1, "dropout": 0.0}
        model = cls(
            "TransformerPolicy", dataset=dataset, batch_size=16, context_len=4, warmup_steps=2, seed=0,
            target_return=300.0, reward_scale=0.01, policy_kwargs=tiny,
        )  # fmt: skip
    model.learn(3)
    actions, _ = model.predict(dataset.observations[:2], episode_start=np.ones(2, dtype=bool))
    assert actions.dtype == np.int64 and actions.shape == (2,) and set(actions.tolist()) <= {0, 1, 2, 3}


def test_motrdt_refuses_the_shipped_discrete_data_saying_why() -> None:
    with pytest.raises(ValueError, match=r"MO-TRDT's action regions .* use MODT for discrete actions"):
        MOTRDT("TransformerPolicy", dataset=load_dataset("lunarlander-medium-mini"))


ZOO_TINY = ["-params", 'policy_kwargs:"dict(embed_dim=16,n_layer=1,n_head=1,dropout=0.0)"', "batch_size:8"]
ZOO_TINY += ["context_len:4", "warmup_steps:2"]


def test_the_zoo_trains_modt_on_the_shipped_discrete_data_and_evaluates_it(tmp_path) -> None:
    pytest.importorskip("Box2D")  # evaluation runs LunarLander-v3
    from sb3_modt.cli import main

    th.set_num_threads(1)
    argv = ["train", "--algo", "modt", "--dataset", "lunarlander-medium-mini", "-f", str(tmp_path), "-n", "3"]
    argv += ["--seed", "0", "--eval-freq", "3", "--eval-episodes", "1", "--verbose", "0", *ZOO_TINY]
    assert main(argv) == 0
    run = tmp_path / "modt" / "lunarlander-medium-mini_1"
    assert (run / "lunarlander-medium-mini.zip").exists()
    assert MODT.load(run / "lunarlander-medium-mini.zip").action_space == spaces.Discrete(4)


def test_the_zoo_refuses_motrdt_on_the_shipped_discrete_data_with_one_error_line(tmp_path, capsys) -> None:
    from sb3_modt.cli import main

    argv = ["train", "--algo", "motrdt", "--dataset", "lunarlander-medium-mini", "-f", str(tmp_path), "-n", "1"]
    assert main([*argv, "--verbose", "0", *ZOO_TINY]) == 2
    err = capsys.readouterr().err
    assert err.startswith("sb3-modt train: error: ") and len(err.strip().splitlines()) == 1
    assert "action space Discrete(4) is not supported by MOTRDT" in err and "use MODT for discrete actions" in err

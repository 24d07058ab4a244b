"""D4RL-style collection on a discrete-action env (LunarLander-v3, Discrete(4)) with PPO, on a tiny budget."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from conftest import TINY_COLLECT, collect_levels, interrupted_then_resumed

from sb3_modt.data import collect as collect_module
from sb3_modt.data.collect import _TrainingRun, collect, replay_transitions, rollout
from sb3_modt.data.storage import load_arrays, load_package_dataset

pytest.importorskip("Box2D")  # LunarLander: pip install 'gymnasium[box2d]' (in the tests extra)

ENV = "LunarLander-v3"
LEVELS = ("medium", "medium-replay", "expert", "medium-expert")
TINY = {**TINY_COLLECT, "n_envs": 4, "algo_kwargs": {"n_steps": 128}}
STEPS = TINY["steps"]


@pytest.fixture(scope="module")
def tiny(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    return collect_levels(tmp_path_factory, "collect_discrete", ENV, LEVELS, **TINY)


def _run(work: Path) -> _TrainingRun:
    return _TrainingRun(ENV, "ppo", 0, work, eval_freq=512, eval_episodes=2, n_envs=4, algo_kwargs={"n_steps": 128})


@pytest.mark.parametrize("level", LEVELS)
def test_each_level_holds_the_env_s_integer_actions(tiny: dict[str, Path], level: str) -> None:
    dataset = load_package_dataset(tiny[level])
    arrays, card = load_arrays(tiny[level])
    assert card["action_space"] == {"type": "Discrete", "n": 4, "start": 0}
    assert "action_low" not in card and "actions_on_bounds_fraction" not in card
    assert arrays["actions"].dtype == np.int64 and arrays["actions"].shape == (card["n_transitions"], 1)
    assert str(dataset.action_space) == "Discrete(4)" and dataset.actions.dtype == np.int64
    assert set(np.unique(dataset.actions)) <= {0, 1, 2, 3}
    assert dataset.env_id == ENV and dataset.observations.shape[1] == 8
    expected = 2 * STEPS if level == "medium-expert" else STEPS
    assert dataset.num_transitions == expected if level != "medium-replay" else 0 < dataset.num_transitions <= STEPS
    inside = np.ones(dataset.num_transitions, dtype=bool)
    inside[dataset.episode_ends - 1] = False
    rows = np.flatnonzero(inside)
    np.testing.assert_array_equal(dataset.next_observations[rows], dataset.observations[rows + 1])


def test_cards_give_the_measured_random_and_expert_returns_and_no_d4rl_score(tiny: dict[str, Path]) -> None:
    expert = json.loads(tiny["expert"].read_text())
    for level in LEVELS:
        card = json.loads(tiny[level].read_text())
        assert "d4rl_normalized_return_mean" not in card and "ref_min_score" not in card
        references = card["reference_returns"]
        assert references == expert["reference_returns"]
        assert "not D4RL scores" in references["how"] and "box2d" in card["versions"]
        assert references["expert"] == pytest.approx(expert["behaviour_policy"]["eval_return_mean"])
    policy = expert["behaviour_policy"]
    assert policy["level_score_scale"] == "run-relative" and policy["level_score"] == pytest.approx(100.0)
    assert load_package_dataset(tiny["expert"]).ref_max_score is None


def test_medium_replay_holds_the_actions_ppo_took_in_training(tiny: dict[str, Path]) -> None:
    card = json.loads(tiny["medium-replay"].read_text())
    replay = replay_transitions(_run(tiny["work"]), card["behaviour_policy"]["medium"]["checkpoint_step"])
    assert replay["actions"].dtype == np.int64 and replay["actions"].shape[1] == 1
    assert set(np.unique(replay["actions"])) == {0, 1, 2, 3}  # an untrained PPO policy tries every action


def test_policy_levels_sample_the_stochastic_policy(tiny: dict[str, Path]) -> None:
    run = _run(tiny["work"])
    card = json.loads(tiny["medium"].read_text())
    checkpoint = next(c for c in run.checkpoints if c["step"] == card["behaviour_policy"]["checkpoint_step"])
    dataset = load_package_dataset(tiny["medium"])
    deterministic, _ = run.load_model(checkpoint).predict(dataset.observations[:200], deterministic=True)
    assert not np.array_equal(deterministic, dataset.actions[:200])


def test_random_rollout_samples_each_action_uniformly() -> None:
    arrays = rollout(ENV, 2000, seed=0, progress=False)
    counts = np.bincount(arrays["actions"].reshape(-1), minlength=4)
    assert arrays["actions"].dtype == np.int64 and np.all(np.abs(counts / 2000 - 0.25) < 0.04)


def test_existing_dataset_made_by_the_same_command_is_kept(tiny: dict[str, Path]) -> None:
    before = tiny["expert"].stat().st_mtime_ns
    assert collect(ENV, "expert", out=tiny["out"], work_dir=tiny["work"], **TINY) == tiny["expert"]
    assert tiny["expert"].stat().st_mtime_ns == before


def test_interrupted_training_resumes_from_its_last_checkpoint(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    resumed, _, trained = interrupted_then_resumed(lambda: _run(tmp_path), monkeypatch)
    assert trained == 1024
    replay = replay_transitions(resumed, 2048)
    assert len(replay["rewards"]) == 2048 and replay["actions"].dtype == np.int64


@pytest.mark.parametrize("algo", ["sac", "td3", "ppo_tanh"])
def test_a_behaviour_algorithm_that_cannot_act_in_discrete_actions_is_refused_first(tmp_path: Path, algo: str) -> None:
    with pytest.raises(ValueError, match=rf"Discrete\(4\) action space, which --algo {algo} cannot act in.*--algo ppo"):
        collect(ENV, "medium", out=tmp_path, work_dir=tmp_path / "work", **{**TINY, "algo": algo})
    assert not (tmp_path / "work").exists()


def test_cli_collects_a_discrete_level(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from sb3_modt.cli import main

    argv = ["collect", "--env", ENV, "--level", "medium", "--steps", "100", "--algo", "ppo", "--train-steps", "1024"]
    argv += ["--eval-freq", "512", "--eval-episodes", "1", "--confirm-episodes", "1", "--n-envs", "4"]
    argv += ["--algo-kwargs", '{"n_steps": 128}', "--medium-threshold", "0", "--medium-max-threshold", "1000"]
    argv += ["--out", str(tmp_path / "out"), "--work-dir", str(tmp_path / "work"), "--no-progress"]
    assert main(argv) == 0
    assert "lunarlander-medium: 100 transitions" in capsys.readouterr().out
    card = json.loads((tmp_path / "out" / "lunarlander-medium.json").read_text())
    assert card["command"].startswith("sb3-modt collect --env LunarLander-v3 --level medium --steps 100")


def test_cli_refuses_sac_on_a_discrete_env_with_one_error_line(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    from sb3_modt.cli import main

    assert main(["collect", "--env", ENV, "--algo", "sac", "--out", str(tmp_path), "--no-progress"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("sb3-modt collect: error: --env: LunarLander-v3 has a Discrete(4) action space")
    assert len(err.strip().splitlines()) == 1


@pytest.mark.filterwarnings("ignore:`(code_permalink|author_email)` is set to None")
def test_minari_export_keeps_the_integer_actions(
    tiny: dict[str, Path], tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    minari = pytest.importorskip("minari")
    pytest.importorskip("PIL")
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path))
    from sb3_modt.data import load_dataset

    dataset_id = collect_module.export_minari(tiny["expert"], "sb3-modt/lunarlander/expert-test-v0")
    exported = minari.load_dataset(dataset_id)
    ours = load_package_dataset(tiny["expert"])
    assert str(exported.action_space) == "Discrete(4)" and exported.total_steps == ours.num_transitions
    back = load_dataset(f"minari:{dataset_id}")
    np.testing.assert_array_equal(back.actions, ours.actions)

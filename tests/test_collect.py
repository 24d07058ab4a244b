"""D4RL-style collection and the package's dataset format, on a tiny PPO budget (seconds)."""

from __future__ import annotations

import importlib.util
import json
import os
from pathlib import Path

import numpy as np
import pytest
from conftest import TINY_COLLECT, collect_levels, interrupted_then_resumed

from sb3_modt.data import collect as collect_module
from sb3_modt.data.collect import LEVELS, _TrainingRun, collect, replay_transitions, run_dir_for, thin_episodes
from sb3_modt.data.storage import load_arrays, load_package_dataset, save_dataset

ENV = "Hopper-v5"
BENCHMARKS = Path(__file__).resolve().parents[1] / "benchmarks"
TINY = TINY_COLLECT
STEPS = TINY["steps"]


@pytest.fixture(scope="module")
def tiny(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    return collect_levels(tmp_path_factory, "collect", ENV, LEVELS, **TINY)


def _run(work: Path) -> _TrainingRun:
    return _TrainingRun(ENV, "ppo", 0, work, eval_freq=512, eval_episodes=2, algo_kwargs={"n_steps": 64})


@pytest.mark.parametrize("level", LEVELS)
def test_each_level_loads_with_d4rl_episode_structure(tiny: dict[str, Path], level: str) -> None:
    dataset = load_package_dataset(tiny[level])
    arrays, card = load_arrays(tiny[level])
    expected = 2 * STEPS if level == "medium-expert" else STEPS
    if level == "medium-replay":
        assert 0 < dataset.num_transitions <= STEPS
    else:
        assert dataset.num_transitions == expected
    assert dataset.env_id == ENV and dataset.observations.shape[1] == 11 and dataset.actions.shape[1] == 3
    # Episodes end exactly where terminals | timeouts, and a terminal is never also a timeout.
    flagged = np.flatnonzero(arrays["terminals"] | arrays["timeouts"]) + 1
    assert set(flagged) <= set(dataset.episode_ends)
    assert not np.any(arrays["terminals"] & arrays["timeouts"])
    assert dataset.terminated.sum() == arrays["terminals"].sum() == card["n_terminal_episodes"]
    assert dataset.episode_lengths.max() <= 1000
    # Inside an episode the next observation is the following observation; across episodes it is not.
    inside = np.ones(dataset.num_transitions, dtype=bool)
    inside[dataset.episode_ends - 1] = False
    rows = np.flatnonzero(inside)
    np.testing.assert_array_equal(dataset.next_observations[rows], dataset.observations[rows + 1])
    ends = dataset.episode_ends[dataset.terminated] - 1
    assert ends.size and not np.array_equal(
        dataset.next_observations[ends[0]], dataset.observations[min(ends[0] + 1, dataset.num_transitions - 1)]
    )
    assert np.all(np.abs(dataset.actions) <= 1.0)


def test_card_matches_its_data(tiny: dict[str, Path]) -> None:
    for level in LEVELS:
        card = json.loads(tiny[level].read_text())
        dataset = load_package_dataset(tiny[level])
        assert card["level"] == level and card["env_id"] == ENV and card["env_version"] == 5
        assert card["n_transitions"] == dataset.num_transitions
        assert card["n_episodes"] == dataset.num_episodes
        assert card["return_mean"] == pytest.approx(float(dataset.episode_returns.mean()), rel=1e-5)
        assert card["return_min"] == pytest.approx(float(dataset.episode_returns.min()), rel=1e-5)
        assert card["return_max"] == pytest.approx(float(dataset.episode_returns.max()), rel=1e-5)
        on_bounds = float((np.abs(dataset.actions) >= 1.0).mean())
        assert card["actions_on_bounds_fraction"] == pytest.approx(on_bounds)
        assert {"gymnasium", "mujoco", "stable_baselines3", "numpy"} <= set(card["versions"])
        assert "v2" in card["ref_scores_note"] and card["command"].startswith("sb3-modt collect --env Hopper-v5")
        assert f"--level {level}" in card["command"]
        assert "eval_return_mean" in json.dumps(card["behaviour_policy"])
        assert dataset.metadata["name"] == card["name"] == f"hopper-{level}"
        assert dataset.ref_max_score == pytest.approx(3234.3)


def test_medium_expert_is_medium_then_expert_stored_once(tiny: dict[str, Path]) -> None:
    card = json.loads(tiny["medium-expert"].read_text())
    assert card["concatenation_of"] == ["hopper-medium.json", "hopper-expert.json"]
    assert not tiny["medium-expert"].with_suffix(".npz").exists()
    both, medium, expert = (load_package_dataset(tiny[level]) for level in ("medium-expert", "medium", "expert"))
    np.testing.assert_array_equal(both.observations, np.concatenate([medium.observations, expert.observations]))
    np.testing.assert_array_equal(both.actions, np.concatenate([medium.actions, expert.actions]))
    np.testing.assert_array_equal(
        both.next_observations, np.concatenate([medium.next_observations, expert.next_observations])
    )
    # The medium part's cut-off last episode stays its own episode.
    assert both.num_episodes == medium.num_episodes + expert.num_episodes
    assert set(card["behaviour_policy"]) == {"medium", "expert"}


def test_random_level_samples_uniform_actions(tiny: dict[str, Path]) -> None:
    dataset = load_package_dataset(tiny["random"])
    assert dataset.actions.std(axis=0) == pytest.approx(np.full(3, 1 / np.sqrt(3)), abs=0.08)
    assert json.loads(tiny["random"].read_text())["behaviour_policy"]["policy"] == "uniform random actions"


def test_policy_levels_sample_the_stochastic_policy(tiny: dict[str, Path]) -> None:
    run = _run(tiny["work"])
    card = json.loads(tiny["medium"].read_text())
    checkpoint = next(c for c in run.checkpoints if c["step"] == card["behaviour_policy"]["checkpoint_step"])
    model = run.load_model(checkpoint)
    dataset = load_package_dataset(tiny["medium"])
    deterministic, _ = model.predict(dataset.observations[:50], deterministic=True)
    assert not np.allclose(deterministic, dataset.actions[:50], atol=1e-3)


def test_medium_replay_is_the_training_data_up_to_the_medium_checkpoint(tiny: dict[str, Path]) -> None:
    card = json.loads(tiny["medium-replay"].read_text())
    medium_step = card["behaviour_policy"]["medium"]["checkpoint_step"]
    replay = replay_transitions(_run(tiny["work"]), medium_step)
    # All the data generated up to the checkpoint; the episodes it cut off end with a timeout.
    assert len(replay["rewards"]) == medium_step
    assert (replay["terminals"] | replay["timeouts"])[-1]
    run = _run(tiny["work"])
    chunk = np.load(run.dir / next(c for c in run.checkpoints if c["step"] == medium_step)["transitions"])
    assert int(replay["terminals"].sum()) == int(
        sum(
            np.load(run.dir / c["transitions"])["terminated"].sum() for c in run.checkpoints if c["step"] <= medium_step
        )
    )
    assert chunk["rewards"].shape[1] == 8
    assert card["behaviour_policy"]["replay_transitions_total"] == len(replay["rewards"]) > STEPS
    # Longer than the budget, so thinned to whole episodes spread over training.
    stored, _ = load_arrays(tiny["medium-replay"])
    thinned, kept = thin_episodes(replay, STEPS)
    assert card["behaviour_policy"]["thinned"] and card["n_episodes"] == kept
    np.testing.assert_array_equal(stored["observations"], thinned["observations"])


def test_thinning_keeps_whole_episodes_spread_in_time() -> None:
    lengths = np.arange(1, 41)  # episodes grow longer, as during training
    n = int(lengths.sum())
    terminals = np.zeros(n, dtype=bool)
    terminals[np.cumsum(lengths) - 1] = True
    arrays = {
        "rewards": np.repeat(np.arange(40.0), lengths),
        "terminals": terminals,
        "timeouts": np.zeros(n, dtype=bool),
    }
    thinned, kept = thin_episodes(arrays, n // 4)
    assert abs(len(thinned["rewards"]) - n // 4) <= 40
    episode_ids = np.unique(thinned["rewards"])
    assert kept == len(episode_ids) and episode_ids.min() < 15 and episode_ids.max() > 30
    for episode in episode_ids:  # whole episodes only
        assert (thinned["rewards"] == episode).sum() == lengths[int(episode)]


def test_same_seed_gives_the_same_dataset(tiny: dict[str, Path], tmp_path: Path) -> None:
    again = collect(ENV, "expert", out=tmp_path / "out", work_dir=tmp_path / "work", **TINY)
    first, second = json.loads(tiny["expert"].read_text()), json.loads(again.read_text())
    assert first["data_sha256"] == second["data_sha256"]
    assert first["behaviour_checkpoints"] == second["behaviour_checkpoints"]


def test_a_longer_run_serves_a_shorter_budget_without_training(tiny: dict[str, Path], tmp_path: Path) -> None:
    before = len(_run(tiny["work"]).checkpoints)
    card_path = collect(ENV, "expert", out=tmp_path, work_dir=tiny["work"], **{**TINY, "train_steps": 1024})
    card = json.loads(card_path.read_text())
    assert len(_run(tiny["work"]).checkpoints) == before
    assert card["behaviour_train_steps"] == 1024 and card["behaviour_policy"]["checkpoint_step"] <= 1024
    assert [c["step"] for c in card["behaviour_checkpoints"]] == [512, 1024]


def test_shrinking_a_rollout_level_gives_the_shorter_collection(tiny: dict[str, Path], tmp_path: Path) -> None:
    """benchmarks/data/shrink_embedded.py cut the shipped Walker2d sets: its claim is that a rollout level's
    first N transitions are the collection with ``steps=N``, card statistics included."""
    spec = importlib.util.spec_from_file_location("shrink_embedded", BENCHMARKS / "data" / "shrink_embedded.py")
    shrink_module = importlib.util.module_from_spec(spec)  # type: ignore[arg-type]
    spec.loader.exec_module(shrink_module)  # type: ignore[union-attr]
    copies = tmp_path / "copies"
    copies.mkdir()
    for level in ("medium", "expert", "medium-replay"):
        for suffix in (".json", ".npz"):
            (copies / f"hopper-{level}{suffix}").write_bytes(tiny[level].with_suffix(suffix).read_bytes())
    (copies / "hopper-medium-expert.json").write_bytes(tiny["medium-expert"].read_bytes())
    for level in ("medium", "expert", "medium-replay"):
        shrink_module.shrink(copies / f"hopper-{level}", 150, "test")
    shrink_module.remake_medium_expert(copies, "hopper", "")
    short = tmp_path / "short"
    for level in ("medium", "expert"):
        direct = json.loads(collect(ENV, level, out=short, work_dir=tiny["work"], **{**TINY, "steps": 150}).read_text())
        shrunk = json.loads((copies / f"hopper-{level}.json").read_text())
        assert shrunk["data_sha256"] == direct["data_sha256"] and shrunk["n_transitions"] == 150
        assert shrunk["command"] == direct["command"].replace(str(short), str(tiny["out"]))
        assert shrunk["return_mean"] == direct["return_mean"] and shrunk["derived"]["by"] == "test"
    replay = load_package_dataset(copies / "hopper-medium-replay.json")
    assert replay.num_transitions <= 150 and replay.num_episodes >= 2
    both, _ = load_arrays(copies / "hopper-medium-expert.json")
    assert len(both["rewards"]) == 300


def test_existing_dataset_made_by_the_same_command_is_kept(tiny: dict[str, Path]) -> None:
    before = tiny["medium"].stat().st_mtime_ns
    assert collect(ENV, "medium", out=tiny["out"], work_dir=tiny["work"], **TINY) == tiny["medium"]
    assert tiny["medium"].stat().st_mtime_ns == before


def test_interrupted_training_resumes_from_its_last_checkpoint(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    resumed, kept, trained = interrupted_then_resumed(lambda: _run(tmp_path), monkeypatch)
    assert trained == 1024
    assert resumed.checkpoints[:2] == kept
    assert resumed.checkpoints[2]["resumed_before"] and not resumed.checkpoints[3]["resumed_before"]
    files = sorted(p.name for p in (run_dir_for(tmp_path, ENV, "ppo", 0) / "checkpoints").iterdir())
    assert files == [f"model_{step:09d}.zip" for step in (512, 1024, 1536, 2048)]
    # The replay data spans the interruption: the episodes cut by it end with a timeout, none is lost or merged.
    replay = replay_transitions(resumed, 2048)
    assert np.all(np.diff(np.flatnonzero(replay["terminals"] | replay["timeouts"])) <= 1000)


def test_checkpoints_land_on_eval_freq_and_on_the_goal_even_mid_rollout(tmp_path: Path) -> None:
    run = _TrainingRun(ENV, "ppo", 1, tmp_path, eval_freq=400, eval_episodes=1, algo_kwargs={"n_steps": 64})
    run.train(1000, progress=False)  # PPO rollouts of 8 x 64 = 512 steps: the last one runs past 1000
    assert [c["step"] for c in run.checkpoints] == [400, 800, 1000]
    lengths = [np.load(run.dir / c["transitions"])["rewards"].shape[0] * 8 for c in run.checkpoints]
    assert lengths == [400, 400, 200]


@pytest.mark.parametrize("algo", ["sac", "td3"])
def test_off_policy_run_keeps_its_replay_buffer_and_resumes(tmp_path: Path, algo: str) -> None:
    kwargs = {"learning_starts": 50, "batch_size": 32, "buffer_size": 1000, "policy_kwargs": {"net_arch": [16]}}
    run = _TrainingRun(ENV, algo, 0, tmp_path, eval_freq=100, eval_episodes=1, algo_kwargs=kwargs)
    run.train(200, progress=False)
    assert (run.dir / "replay_buffer.pkl").exists()
    resumed = _TrainingRun(ENV, algo, 0, tmp_path, eval_freq=100, eval_episodes=1, algo_kwargs=kwargs)
    resumed.train(300, progress=False)
    assert [c["step"] for c in resumed.checkpoints] == [100, 200, 300]
    model = resumed.load_model(resumed.checkpoints[-1])
    model.load_replay_buffer(resumed.dir / "replay_buffer.pkl")
    assert model.replay_buffer.pos == 300  # the buffer carried over the resume: 200 + 100 transitions
    replay = replay_transitions(resumed, 300)
    assert 0 < len(replay["rewards"]) <= 300 and np.all(np.abs(replay["actions"]) <= 1)


def test_collect_leaves_the_process_thread_count_alone(tmp_path: Path) -> None:
    import torch

    torch.set_num_threads(2)
    try:
        collect(ENV, "expert", out=tmp_path / "out", work_dir=tmp_path / "work", **{**TINY, "train_steps": 512})
        assert torch.get_num_threads() == 2
    finally:
        torch.set_num_threads(1)


def test_cli_runs_collection_on_one_thread(tmp_path: Path) -> None:
    import torch

    from sb3_modt.cli import main

    torch.set_num_threads(2)
    try:
        argv = ["collect", "--level", "random", "--steps", "20", "--out", str(tmp_path), "--no-progress"]
        assert main(argv) == 0
        assert torch.get_num_threads() == 1
    finally:
        torch.set_num_threads(1)


def test_cli_collects_a_level(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from sb3_modt.cli import main

    code = main(
        [
            "collect",
            "--env",
            ENV,
            "--level",
            "random",
            "--steps",
            "200",
            "--out",
            str(tmp_path),
            "--suffix=-tiny",
            "--no-progress",
        ]
    )
    assert code == 0
    assert "hopper-random-tiny: 200 transitions" in capsys.readouterr().out
    assert load_package_dataset(tmp_path / "hopper-random-tiny.json").num_transitions == 200


@pytest.mark.parametrize(
    "env, message",
    [("NoSuchEnv-v0", "--env: Environment `NoSuchEnv` doesn't exist"), ("CartPole-v1", "Discrete(2) action space")],
)
def test_cli_refuses_an_env_it_cannot_collect_with_one_error_line(
    env: str, message: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    from sb3_modt.cli import main

    assert main(["collect", "--env", env, "--out", str(tmp_path), "--no-progress"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("sb3-modt collect: error: ") and message in err and "Traceback" not in err
    assert len(err.strip().splitlines()) == 1


def test_cli_writes_to_the_folder_load_dataset_searches_by_default(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    from sb3_modt.cli import main
    from sb3_modt.data import load_dataset

    monkeypatch.setenv("SB3_MODT_DATA", str(tmp_path / "cache"))
    argv = ["collect", "--env", ENV, "--level", "random", "--steps", "50", "--suffix=-found", "--no-progress"]
    assert main([*argv, "--work-dir", str(tmp_path / "work")]) == 0
    assert load_dataset("hopper-random-found").num_transitions == 50


def test_a_level_band_no_checkpoint_reaches_says_what_the_checkpoints_scored(tiny: dict[str, Path]) -> None:
    with pytest.raises(ValueError, match=r"periodic evaluations score -?\d+\.\d to -?\d+\.\d.*--train-steps"):
        collect(ENV, "medium", out=tiny["out"], work_dir=tiny["work"], **{**TINY, "medium_threshold": 1e6,
                "medium_max_threshold": 2e6, "overwrite": True})  # fmt: skip


def test_minari_export_holds_the_same_episodes(
    tiny: dict[str, Path], tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    minari = pytest.importorskip("minari")
    pytest.importorskip("PIL")
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path))
    dataset_id = collect_module.export_minari(tiny["expert"], "sb3-modt/hopper/expert-test-v0")
    exported = minari.load_dataset(dataset_id)
    ours = load_package_dataset(tiny["expert"])
    assert exported.total_episodes == ours.num_episodes and exported.total_steps == ours.num_transitions
    first = next(exported.iterate_episodes())
    np.testing.assert_allclose(first.observations[:-1], ours.episode(0).observations)
    np.testing.assert_allclose(first.observations[-1], ours.episode(0).next_observations[-1])
    assert bool(first.terminations[-1]) == bool(ours.terminated[0])
    with pytest.raises(ValueError, match="already exists; pass --overwrite"):
        collect_module.export_minari(tiny["expert"], dataset_id)
    assert collect_module.export_minari(tiny["expert"], dataset_id, overwrite=True) == dataset_id
    assert minari.load_dataset(dataset_id).total_steps == ours.num_transitions


# ---------------------------------------------------------------------------------------------- storage
def _arrays(n: int = 30) -> dict[str, np.ndarray]:
    rng = np.random.default_rng(0)
    obs = rng.standard_normal((n + 1, 4)).astype(np.float32)
    terminals = np.zeros(n, dtype=bool)
    terminals[9] = True
    timeouts = np.zeros(n, dtype=bool)
    timeouts[19] = True
    next_obs = obs[1:].copy()
    next_obs[9] = 7.0  # terminal observation, not the next episode's first one
    return {
        "observations": obs[:n],
        "actions": rng.uniform(-1, 1, (n, 2)),
        "rewards": rng.standard_normal(n),
        "terminals": terminals,
        "timeouts": timeouts,
        "next_observations": next_obs,
    }


def test_next_observations_are_stored_compactly_and_rebuilt_exactly(tmp_path: Path) -> None:
    arrays = _arrays()
    save_dataset(tmp_path / "d", arrays, {"env_id": None})
    with np.load(tmp_path / "d.npz") as archive:
        assert "next_observations" not in archive.files
        assert archive["final_next_observations"].shape == (3, 4)
        assert archive["observations"].dtype == np.float32 and archive["terminals"].dtype == bool
    loaded = load_package_dataset(tmp_path / "d.npz")
    np.testing.assert_array_equal(loaded.next_observations, arrays["next_observations"])
    assert list(loaded.episode_lengths) == [10, 10, 10] and list(loaded.terminated) == [True, False, False]


def test_interrupted_write_leaves_no_partial_file(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    def dying_savez(handle, **arrays):  # type: ignore[no-untyped-def]
        handle.write(b"PK\x03\x04 half a zip")
        raise KeyboardInterrupt

    monkeypatch.setattr(np, "savez_compressed", dying_savez)
    with pytest.raises(KeyboardInterrupt):
        save_dataset(tmp_path / "d", _arrays(), {})
    assert list(tmp_path.iterdir()) == []


def test_card_value_that_is_not_json_names_the_card(tmp_path: Path) -> None:
    with pytest.raises(TypeError, match=r"dataset card .*d\.json: set is not JSON serializable"):
        save_dataset(tmp_path / "d", _arrays(), {"note": {"a"}})
    assert not (tmp_path / "d.json").exists()


def test_collected_files_get_ordinary_permissions(tiny: dict[str, Path]) -> None:
    umask = os.umask(0)
    os.umask(umask)
    run = _run(tiny["work"])
    written = [tiny["expert"], tiny["expert"].with_suffix(".npz"), run.state_path]
    written += [run.dir / c[key] for c in run.checkpoints for key in ("model", "transitions")]
    assert {path.stat().st_mode & 0o777 for path in written} == {0o666 & ~umask}


def test_load_errors_name_the_file_and_the_problem(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match=r"nothing\.json: dataset card not found"):
        load_package_dataset(tmp_path / "nothing")
    with pytest.raises(ValueError, match=r"not an embedded dataset \(embedded: .*hopper-medium-mini"):
        load_package_dataset("hopper-nothing-mini")
    save_dataset(tmp_path / "d", _arrays(), {})
    card = json.loads((tmp_path / "d.json").read_text())
    (tmp_path / "d.npz").write_bytes((tmp_path / "d.npz").read_bytes()[:200])
    with pytest.raises(ValueError, match=r"d\.npz: corrupt or unreadable"):
        load_package_dataset(tmp_path / "d.json")
    arrays = _arrays()
    arrays["rewards"] = arrays["rewards"] + 1
    save_dataset(tmp_path / "e", arrays, {})
    (tmp_path / "e.json").write_text(
        json.dumps({**json.loads((tmp_path / "e.json").read_text()), "data_sha256": card["data_sha256"]})
    )
    with pytest.raises(ValueError, match=r"e\.npz: contents do not match the card"):
        load_package_dataset(tmp_path / "e")
    np.savez(tmp_path / "f.npz", observations=np.zeros((3, 2), np.float32))
    (tmp_path / "f.json").write_text(json.dumps({"format": "sb3-modt-dataset", "data_file": "f.npz"}))
    with pytest.raises(ValueError, match=r"f\.npz: missing arrays \['actions'"):
        load_package_dataset(tmp_path / "f.json")
    (tmp_path / "g.json").write_text("{not json")
    with pytest.raises(ValueError, match=r"g\.json: dataset card is not valid JSON"):
        load_package_dataset(tmp_path / "g.json")

"""load_dataset: every format round-trips a known dataset, and every bad input says file, key and problem."""

from __future__ import annotations

import hashlib
import os
import sys
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
import writers
from gymnasium import spaces
from writers import write_hdf5

from sb3_modt.data import DatasetError, TrajectoryDataset, check_spaces, load_dataset
from sb3_modt.data.sources import (
    DatasetNotFoundError,
    d4rl_file_names,
    d4rl_name_from_file,
    from_replay_buffer,
    time_limit_timeouts,
)

h5py = pytest.importorskip("h5py")

# The known dataset: a terminal episode (5 steps), a timed-out one (4) and a trailing cut-off one (3).
LENGTHS = (5, 4, 3)
TERMINATED = (True, False, False)
N = sum(LENGTHS)
OBS_DIM, ACT_DIM = 3, 2


def known_arrays() -> dict[str, np.ndarray]:
    rng = np.random.default_rng(0)
    observations = rng.normal(size=(N, OBS_DIM)).astype(np.float32)
    terminals = np.zeros(N, dtype=bool)
    timeouts = np.zeros(N, dtype=bool)
    terminals[4] = True  # end of episode 0
    timeouts[8] = True  # end of episode 1
    next_observations = np.roll(observations, -1, axis=0)
    next_observations[[4, 8, 11]] = rng.normal(size=(3, OBS_DIM))
    return {
        "observations": observations,
        "actions": rng.uniform(-1, 1, size=(N, ACT_DIM)).astype(np.float32),
        "rewards": (np.arange(N, dtype=np.float32) * 0.5 - 1.0),
        "terminals": terminals,
        "timeouts": timeouts,
        "next_observations": next_observations.astype(np.float32),
    }


def expected_returns_to_go(rewards: np.ndarray) -> list[list[float]]:
    """Returns-to-go by the definition g_t = sum_{t' >= t} r_t', one plain loop per episode."""
    out, start = [], 0
    for length in LENGTHS:
        episode = [float(r) for r in rewards[start : start + length]]
        out.append([sum(episode[t:]) for t in range(length)])
        start += length
    return out


def assert_is_known_dataset(dataset: TrajectoryDataset, arrays: dict[str, np.ndarray], next_obs: bool = True) -> None:
    assert dataset.num_episodes == len(LENGTHS)
    assert dataset.episode_lengths.tolist() == list(LENGTHS)
    assert dataset.terminated.tolist() == list(TERMINATED)
    np.testing.assert_allclose(dataset.observations, arrays["observations"], rtol=1e-6)
    np.testing.assert_allclose(dataset.actions, arrays["actions"], rtol=1e-6)
    np.testing.assert_allclose(dataset.rewards, arrays["rewards"], rtol=1e-6)
    for episode, expected in zip(dataset.episodes, expected_returns_to_go(arrays["rewards"])):
        np.testing.assert_allclose(episode.returns_to_go, expected, rtol=1e-6)
    if next_obs:
        np.testing.assert_allclose(dataset.next_observations, arrays["next_observations"], rtol=1e-6)
    assert dataset.observations.dtype == np.float32 and dataset.actions.dtype == np.float32


def write_d4rl(
    path: Path, arrays: dict[str, np.ndarray], dtype: type = np.float32, column_rewards: bool = False
) -> Path:
    entries = {key: value.astype(dtype) if value.dtype.kind == "f" else value for key, value in arrays.items()}
    if column_rewards:
        entries["rewards"] = entries["rewards"][:, None]
    return write_hdf5(
        path,
        {
            **entries,
            "metadata/algorithm": "SAC",
            "metadata/iteration": np.int64(7),
            "metadata/policy/fc0/weight": np.zeros((4, 4)),  # D4RL stores policy weights here: skipped
            "infos/qpos": np.zeros((len(arrays["rewards"]), 4)),
            "infos/action_log_probs": np.zeros(len(arrays["rewards"])),
        },
    )


def tree_fingerprint(root: Path) -> dict[str, tuple[str, int]]:
    """Content hash and modification time of every file under root."""
    return {
        str(path): (hashlib.sha256(path.read_bytes()).hexdigest(), path.stat().st_mtime_ns)
        for path in sorted(root.rglob("*"))
        if path.is_file()
    }


# ---------------------------------------------------------------------------------------------- D4RL
def test_d4rl_file_round_trips_episodes_lengths_and_returns_to_go(tmp_path):
    arrays = known_arrays()
    dataset = load_dataset(write_d4rl(tmp_path / "hopper_medium-v2.hdf5", arrays))
    assert_is_known_dataset(dataset, arrays)
    assert dataset.name == "hopper-medium-v2"
    assert dataset.env_id == "Hopper-v5"
    assert (dataset.ref_min_score, dataset.ref_max_score) == (-20.272305, 3234.3)


def test_d4rl_float64_file_with_column_rewards_loads_as_float32(tmp_path):
    arrays = known_arrays()
    path = write_d4rl(tmp_path / "hopper_medium_replay-v2.hdf5", arrays, dtype=np.float64, column_rewards=True)
    dataset = load_dataset(path)
    assert_is_known_dataset(dataset, arrays)
    assert dataset.rewards.shape == (N,)


def test_d4rl_metadata_scalars_are_kept_and_infos_are_skipped(tmp_path):
    dataset = load_dataset(write_d4rl(tmp_path / "walker2d_medium-v2.hdf5", known_arrays()))
    assert dataset.metadata["d4rl"] == {"algorithm": "SAC", "iteration": 7}
    assert dataset.metadata["source"] == "d4rl"


def test_d4rl_without_timeouts_splits_at_the_1000_step_limit(tmp_path):
    n = 2500
    terminals = np.zeros(n, dtype=bool)
    terminals[1200] = True
    arrays = {
        "observations": np.zeros((n, 2), np.float32),
        "actions": np.zeros((n, 1), np.float32),
        "rewards": np.ones(n, np.float32),
        "terminals": terminals,
    }
    write_hdf5(tmp_path / "hopper_medium.hdf5", arrays)
    dataset = load_dataset(tmp_path / "hopper_medium.hdf5")
    # 1000 steps (time limit), 201 (terminal at index 1200), 1000 (time limit), 299 cut off.
    assert dataset.episode_lengths.tolist() == [1000, 201, 1000, 299]
    assert dataset.terminated.tolist() == [False, True, False, False]
    assert load_dataset(tmp_path / "hopper_medium.hdf5", max_episode_steps=None).episode_lengths.tolist() == [
        1201,
        1299,
    ]


def test_time_limit_timeouts_restart_counting_after_each_terminal():
    terminals = np.array([0, 0, 1, 0, 0, 0, 0, 0], dtype=bool)
    assert np.flatnonzero(time_limit_timeouts(terminals, 3)).tolist() == [5]


@pytest.mark.parametrize(
    ("name", "file_name"),
    [
        ("hopper-medium-v2", "hopper_medium-v2.hdf5"),
        ("hopper-medium-replay-v2", "hopper_medium_replay-v2.hdf5"),
        ("halfcheetah-medium-expert-v2", "halfcheetah_medium_expert-v2.hdf5"),
        ("walker2d-full-replay-v2", "walker2d_full_replay-v2.hdf5"),
        ("hopper-medium-v0", "hopper_medium.hdf5"),
        ("pen-human-v1", "pen-human-v1.hdf5"),
    ],
)
def test_d4rl_names_map_to_d4rl_file_names_and_back(name, file_name):
    assert d4rl_file_names(name)[0] == file_name
    assert d4rl_name_from_file(file_name) == name


def test_d4rl_name_is_found_in_env_dir_before_home(tmp_path, monkeypatch):
    env_dir, home = tmp_path / "env", tmp_path / "home"
    (home / ".d4rl" / "datasets").mkdir(parents=True)
    env_dir.mkdir()
    monkeypatch.setenv("HOME", str(home))
    monkeypatch.setenv("D4RL_DATASET_DIR", str(env_dir))
    arrays = known_arrays()
    write_d4rl(home / ".d4rl" / "datasets" / "hopper_medium_expert-v2.hdf5", arrays)
    assert_is_known_dataset(load_dataset("d4rl:hopper-medium-expert-v2"), arrays)
    assert load_dataset("d4rl:hopper-medium-expert").name == "hopper-medium-expert-v2"  # no version: v2

    shorter = {key: value[:9] for key, value in arrays.items()}
    write_d4rl(env_dir / "hopper_medium_expert-v2.hdf5", shorter)
    assert load_dataset("d4rl:hopper-medium-expert-v2").num_transitions == 9


def test_missing_d4rl_name_says_where_it_looked_and_how_to_get_it(tmp_path, monkeypatch):
    monkeypatch.setenv("HOME", str(tmp_path / "home"))
    monkeypatch.setenv("D4RL_DATASET_DIR", str(tmp_path / "d4rl"))
    with pytest.raises(DatasetNotFoundError) as info:
        load_dataset("d4rl:walker2d-medium-replay-v2")
    message = str(info.value)
    assert str(tmp_path / "d4rl" / "walker2d_medium_replay-v2.hdf5") in message
    assert str(tmp_path / "home" / ".d4rl" / "datasets" / "walker2d_medium_replay-v2.hdf5") in message
    assert "import gym, d4rl" in message and "get_dataset()" in message
    assert "minari download mujoco/walker2d/" in message
    assert not (tmp_path / "d4rl").exists() and not (tmp_path / "home").exists()  # nothing created


# ---------------------------------------------------------------------------------------------- Minari
def write_minari(dataset_id: str, arrays: dict[str, np.ndarray], **kwargs) -> None:
    episodes, start = [], 0
    for index, (length, terminated) in enumerate(zip(LENGTHS, TERMINATED)):
        rows = slice(start, start + length)
        terminations = np.zeros(length, dtype=bool)
        truncations = np.zeros(length, dtype=bool)
        terminations[-1] = terminated
        truncations[-1] = index == 1  # the timed-out episode; the last one has neither flag
        episodes.append(
            {
                "observations": np.concatenate(
                    [arrays["observations"][rows], arrays["next_observations"][start + length - 1][None]]
                ),
                "actions": arrays["actions"][rows],
                "rewards": arrays["rewards"][rows].astype(np.float64),
                "terminations": terminations,
                "truncations": truncations,
            }
        )
        start += length
    writers.write_minari(
        dataset_id,
        episodes,
        spaces.Box(-np.inf, np.inf, (OBS_DIM,), np.float32),
        spaces.Box(-1.0, 1.0, (ACT_DIM,), np.float32),
        **kwargs,
    )


def test_minari_round_trips_episodes_and_its_reference_scores(minari_dir):
    arrays = known_arrays()
    # With an eval env, minari stores the given reference scores (without one it drops them).
    write_minari(
        "test/toy/small-v0", arrays, env="Pendulum-v1", eval_env="Pendulum-v1", ref_min_score=-5.0, ref_max_score=20.0
    )
    dataset = load_dataset("minari:test/toy/small-v0")
    assert_is_known_dataset(dataset, arrays)
    assert (dataset.ref_min_score, dataset.ref_max_score) == (-5.0, 20.0)
    assert dataset.env_id == "Pendulum-v1"
    assert dataset.name == "test/toy/small-v0"
    assert dataset.action_space == spaces.Box(-1.0, 1.0, (ACT_DIM,), np.float32)


def test_minari_id_without_version_loads_the_highest_local_version(minari_dir):
    arrays = known_arrays()
    write_minari("test/toy/small-v0", arrays)
    write_minari("test/toy/small-v2", {key: value * 2 if key == "rewards" else value for key, value in arrays.items()})
    dataset = load_dataset("minari:test/toy/small")
    assert dataset.name == "test/toy/small-v2"
    np.testing.assert_allclose(dataset.rewards, arrays["rewards"] * 2)


def test_minari_folder_loads_by_path(minari_dir):
    arrays = known_arrays()
    write_minari("test/toy/small-v0", arrays)
    assert_is_known_dataset(load_dataset(minari_dir / "test" / "toy" / "small-v0"), arrays)


def test_missing_minari_id_says_where_it_looked_and_how_to_get_it(minari_dir):
    with pytest.raises(DatasetNotFoundError) as info:
        load_dataset("minari:mujoco/hopper/medium-v0")
    message = str(info.value)
    assert str(minari_dir / "mujoco" / "hopper" / "medium-v0" / "data" / "metadata.json") in message
    assert "minari download mujoco/hopper/medium-v0" in message
    assert not minari_dir.exists()  # never created, never downloaded


def test_corrupt_minari_file_names_the_file(minari_dir):
    write_minari("test/toy/small-v0", known_arrays())
    main = minari_dir / "test" / "toy" / "small-v0" / "data" / "main_data.hdf5"
    main.write_bytes(main.read_bytes()[:600])
    with pytest.raises(DatasetError, match=r"main_data\.hdf5: cannot"):
        load_dataset("minari:test/toy/small-v0")


# ---------------------------------------------------------------------------------------------- parquet
def write_parquet(path: Path, arrays: dict[str, np.ndarray], rows: slice = slice(None)) -> Path:
    return writers.write_parquet(path, arrays, LENGTHS, TERMINATED, rows)


def test_parquet_round_trips_episodes_and_returns_to_go(tmp_path):
    arrays = known_arrays()
    dataset = load_dataset(write_parquet(tmp_path / "halfcheetah-expert-v2.parquet", arrays))
    assert_is_known_dataset(dataset, arrays, next_obs=False)
    assert dataset.name == "halfcheetah-expert-v2"
    assert dataset.ref_max_score == 12135.0


def test_parquet_folder_of_shards_loads_in_order(tmp_path):
    arrays = known_arrays()
    folder = tmp_path / "data" / "hopper-medium-v2"
    folder.mkdir(parents=True)
    write_parquet(folder / "train-00000-of-00002.parquet", arrays, slice(0, 2))
    write_parquet(folder / "train-00001-of-00002.parquet", arrays, slice(2, 3))
    assert_is_known_dataset(load_dataset(folder), arrays, next_obs=False)


# ---------------------------------------------------------------------------------------------- package format
def test_package_format_round_trips(tmp_path):
    storage = pytest.importorskip("sb3_modt.data.storage")
    arrays = known_arrays()
    card = storage.save_dataset(tmp_path / "toy", arrays, {"name": "toy", "env_id": "Hopper-v5"})
    for path in (card, card.with_suffix(".npz")):
        dataset = load_dataset(path)
        assert_is_known_dataset(dataset, arrays)
        assert dataset.env_id == "Hopper-v5"
    assert load_dataset(card, name="renamed").name == "renamed"


def test_corrupt_package_data_names_the_file(tmp_path):
    storage = pytest.importorskip("sb3_modt.data.storage")
    card = storage.save_dataset(tmp_path / "toy", known_arrays(), {"name": "toy"})
    card.with_suffix(".npz").write_bytes(b"PK not a zip")
    with pytest.raises(DatasetError, match=r"toy\.npz: corrupt or unreadable"):
        load_dataset(card)


def test_npz_without_card_is_read_as_flat_arrays(tmp_path):
    arrays = known_arrays()
    np.savez(tmp_path / "flat.npz", **arrays)
    assert_is_known_dataset(load_dataset(tmp_path / "flat.npz"), arrays)


# ---------------------------------------------------------------------------------------------- in memory
def test_dict_of_arrays_round_trips():
    arrays = known_arrays()
    assert_is_known_dataset(load_dataset(arrays), arrays)


def test_list_of_episode_dicts_round_trips():
    arrays = known_arrays()
    episodes, start = [], 0
    for length, terminated in zip(LENGTHS, TERMINATED):
        rows = slice(start, start + length)
        episodes.append({key: arrays[key][rows] for key in ("observations", "actions", "rewards", "next_observations")})
        episodes[-1]["terminated"] = terminated
        start += length
    assert_is_known_dataset(load_dataset(episodes), arrays)


def test_dataset_passes_through_with_overrides():
    dataset = load_dataset(known_arrays())
    same = load_dataset(dataset, env_id="Hopper-v5", ref_min_score=0.0, ref_max_score=10.0)
    assert (same.env_id, same.ref_max_score) == ("Hopper-v5", 10.0)
    assert same.observations is dataset.observations and dataset.env_id is None  # the original is untouched
    box = spaces.Box(-2.0, 2.0, (ACT_DIM,), np.float32)
    assert load_dataset(dataset, action_space=box).action_space == box


def test_episode_splitting_at_terminals_timeouts_and_trailing_cut_off():
    rewards = np.ones(7, np.float32)
    terminals = np.array([0, 1, 0, 0, 0, 0, 0], bool)
    timeouts = np.array([0, 0, 0, 1, 0, 0, 0], bool)
    dataset = load_dataset(
        {
            "observations": np.zeros((7, 1)),
            "actions": np.zeros((7, 1)),
            "rewards": rewards,
            "terminals": terminals,
            "timeouts": timeouts,
        }
    )
    assert dataset.episode_lengths.tolist() == [2, 2, 3]
    assert dataset.terminated.tolist() == [True, False, False]
    assert dataset.returns_to_go.tolist() == [2, 1, 2, 1, 3, 2, 1]


def test_replay_buffer_becomes_one_episode_stream_per_env():
    from stable_baselines3.common.buffers import ReplayBuffer

    observation_space = spaces.Box(-10, 10, (OBS_DIM,), np.float32)
    action_space = spaces.Box(-1, 1, (ACT_DIM,), np.float32)
    buffer = ReplayBuffer(16, observation_space, action_space, device="cpu", n_envs=2)
    # env 0: done (terminal) at step 2, done (time limit) at step 5; env 1: terminal at step 4.
    for step in range(7):
        obs = np.array([[step, 0, 0], [step, 1, 0]], np.float32)
        done = np.array([step in (2, 5), step == 4])
        infos = [{"TimeLimit.truncated": step == 5}, {"TimeLimit.truncated": False}]
        buffer.add(obs, obs + 0.5, np.full((2, ACT_DIM), 0.1, np.float32), np.array([1.0, 2.0]), done, infos)
    dataset = load_dataset(buffer)
    assert dataset.episode_lengths.tolist() == [3, 3, 1, 5, 2]  # env 0: 3, 3, 1 (cut off); env 1: 5, 2
    assert dataset.terminated.tolist() == [True, False, False, True, False]
    np.testing.assert_array_equal(dataset.observations[:7, 0], np.arange(7))
    np.testing.assert_array_equal(dataset.observations[7:, 1], np.ones(7))
    np.testing.assert_allclose(dataset.next_observations, dataset.observations + 0.5)
    assert dataset.episode(3).returns_to_go.tolist() == [10, 8, 6, 4, 2]
    assert dataset.action_space == action_space and dataset.observation_space == observation_space


def test_replay_buffer_that_wrapped_is_read_oldest_first():
    from stable_baselines3.common.buffers import ReplayBuffer

    box = spaces.Box(-100, 100, (1,), np.float32)
    buffer = ReplayBuffer(4, box, box, device="cpu", optimize_memory_usage=True, handle_timeout_termination=False)
    # Six steps into four slots: steps 2..5 remain, and step 2's observation was overwritten by the
    # newest next-observation (optimize_memory_usage), so steps 3..5 are the data.
    for step in range(6):
        done = np.array([step == 4])
        buffer.add(np.array([[step]]), np.array([[step + 1]]), np.zeros((1, 1)), np.array([step]), done, [{}])
    dataset = from_replay_buffer(buffer)
    assert dataset.observations[:, 0].tolist() == [3, 4, 5]
    assert dataset.episode_lengths.tolist() == [2, 1] and dataset.terminated.tolist() == [True, False]
    assert dataset.returns_to_go.tolist() == [7, 4, 5]
    assert dataset.next_observations is None  # the buffer does not keep episode-final next observations


# ---------------------------------------------------------------------------------------------- bad input
def test_missing_required_key_names_file_and_key(tmp_path):
    arrays = known_arrays()
    del arrays["actions"]
    path = write_d4rl(tmp_path / "bad.hdf5", arrays)
    with pytest.raises(DatasetError, match=r"bad\.hdf5: missing required key 'actions'"):
        load_dataset(path)


def test_mismatched_lengths_name_file_and_key(tmp_path):
    arrays = known_arrays()
    arrays["rewards"] = arrays["rewards"][:-1]
    with pytest.raises(DatasetError, match=r"bad\.hdf5: key 'rewards' has 11 rows but 'observations' has 12"):
        load_dataset(write_d4rl(tmp_path / "bad.hdf5", arrays))


@pytest.mark.parametrize(
    ("key", "row"), [("rewards", 3), ("observations", 7), ("actions", 10), ("next_observations", 0)]
)
def test_non_finite_values_name_file_key_and_row(tmp_path, key, row):
    arrays = known_arrays()
    arrays[key] = arrays[key].copy()
    arrays[key][row] = np.nan if key != "observations" else np.inf
    with pytest.raises(DatasetError, match=rf"bad\.hdf5: {key}: non-finite value at transition {row}"):
        load_dataset(write_d4rl(tmp_path / "bad.hdf5", arrays))


def test_non_finite_flag_names_file_and_key(tmp_path):
    arrays = known_arrays()
    arrays["terminals"] = arrays["terminals"].astype(np.float32)
    arrays["terminals"][2] = np.nan
    with pytest.raises(DatasetError, match=r"bad\.hdf5: key 'terminals' has a non-finite value at row 2"):
        load_dataset(write_d4rl(tmp_path / "bad.hdf5", arrays))


def test_empty_file_and_empty_arrays_are_reported(tmp_path):
    (tmp_path / "empty.hdf5").write_bytes(b"")
    with pytest.raises(DatasetError, match=r"empty\.hdf5: empty file \(0 bytes\)"):
        load_dataset(tmp_path / "empty.hdf5")
    arrays = {key: value[:0] for key, value in known_arrays().items()}
    with pytest.raises(DatasetError, match=r"zero\.hdf5: key 'observations' is empty \(0 rows\)"):
        load_dataset(write_d4rl(tmp_path / "zero.hdf5", arrays))
    write_hdf5(tmp_path / "nokeys.hdf5", {})
    with pytest.raises(DatasetError, match=r"nokeys\.hdf5: missing required key 'observations'"):
        load_dataset(tmp_path / "nokeys.hdf5")


@pytest.mark.parametrize(
    ("key", "shape", "expected"),
    [
        ("rewards", (N, 2), r"key 'rewards' has shape \(12, 2\), expected \(N,\) or \(N, 1\)"),
        ("observations", (N, 3, 2), r"key 'next_observations' has shape \(12, 3\), expected \(12, 3, 2\)"),
        ("observations", (N,), r"key 'next_observations' has shape \(12, 3\), expected \(12,\)"),
        ("actions", (N, 2, 1), r"key 'actions' has shape \(12, 2, 1\), expected \(N, act_dim\)"),
        ("next_observations", (N, 4), r"key 'next_observations' has shape \(12, 4\), expected \(12, 3\)"),
        ("terminals", (N, 2), r"key 'terminals' has shape \(12, 2\)"),
    ],
)
def test_wrong_shapes_name_file_and_key(tmp_path, key, shape, expected):
    arrays = known_arrays()
    arrays[key] = np.zeros(shape, dtype=arrays[key].dtype)
    with pytest.raises(DatasetError, match=rf"bad\.hdf5: {expected}"):
        load_dataset(write_d4rl(tmp_path / "bad.hdf5", arrays))


def test_truncated_hdf5_is_reported_as_truncated_or_corrupt(tmp_path):
    arrays = {key: np.repeat(value, 200, axis=0) for key, value in known_arrays().items()}
    path = write_d4rl(tmp_path / "cut.hdf5", arrays)
    path.write_bytes(path.read_bytes()[: path.stat().st_size // 2])
    with pytest.raises(DatasetError, match=r"cut\.hdf5: .*truncated or corrupt"):
        load_dataset(path)


def test_corrupt_hdf5_is_reported_as_truncated_or_corrupt(tmp_path):
    (tmp_path / "garbage.hdf5").write_bytes(b"not an hdf5 file" * 64)
    with pytest.raises(DatasetError, match=r"garbage\.hdf5: cannot open as HDF5, the file is truncated or corrupt"):
        load_dataset(tmp_path / "garbage.hdf5")


def test_corrupt_npz_and_parquet_name_the_file(tmp_path):
    (tmp_path / "bad.npz").write_bytes(b"PK garbage")
    with pytest.raises(DatasetError, match=r"bad\.npz: .*truncated or corrupt"):
        load_dataset(tmp_path / "bad.npz")
    (tmp_path / "bad.parquet").write_bytes(b"PAR1 garbage")
    with pytest.raises(DatasetError, match=r"bad\.parquet: .*truncated or corrupt"):
        load_dataset(tmp_path / "bad.parquet")


def test_parquet_bad_rows_name_file_column_and_row(tmp_path):
    pa = pytest.importorskip("pyarrow")
    pq = pytest.importorskip("pyarrow.parquet")
    table = {
        "observations": [[[0.0], [1.0]], [[2.0]]],
        "actions": [[[0.0], [1.0]], [[2.0]]],
        "rewards": [[1.0, 2.0], [3.0]],
    }
    pq.write_table(pa.table({**table, "dones": [[False, True], [False, False]]}), tmp_path / "lengths.parquet")
    with pytest.raises(
        DatasetError, match=r"lengths\.parquet: row 1: column 'dones' has 2 steps but 'observations' has 1"
    ):
        load_dataset(tmp_path / "lengths.parquet")
    pq.write_table(pa.table(table), tmp_path / "nodones.parquet")
    with pytest.raises(DatasetError, match=r"nodones\.parquet: missing required column 'dones'"):
        load_dataset(tmp_path / "nodones.parquet")
    pq.write_table(pa.table({**table, "dones": [[False, True], [False]]}).slice(0, 0), tmp_path / "empty.parquet")
    with pytest.raises(DatasetError, match=r"empty\.parquet: empty file \(0 trajectories\)"):
        load_dataset(tmp_path / "empty.parquet")


def test_unknown_source_prefix_lists_the_known_ones():
    with pytest.raises(DatasetError, match=r"'hf:halfcheetah-expert-v2': unknown source prefix 'hf:'.*d4rl:, minari:"):
        load_dataset("hf:halfcheetah-expert-v2")


def test_missing_file_and_unknown_type_are_reported(tmp_path):
    with pytest.raises(DatasetNotFoundError, match=r"nope\.hdf5: no such file"):
        load_dataset(tmp_path / "nope.hdf5")
    (tmp_path / "data.csv").write_text("1,2,3")
    with pytest.raises(DatasetError, match=r"data\.csv: unknown file type '\.csv'"):
        load_dataset(tmp_path / "data.csv")


def test_in_memory_bad_input_names_the_key():
    arrays = known_arrays()
    del arrays["terminals"]
    with pytest.raises(DatasetError, match="arrays: missing required key 'terminals'"):
        load_dataset(arrays)
    with pytest.raises(DatasetError, match=r"episodes: episodes\[0\]: missing required key 'rewards'"):
        load_dataset([{"observations": [[0.0]], "actions": [[0.0]]}])
    with pytest.raises(TypeError, match="unknown option"):
        load_dataset(known_arrays(), envid="Hopper-v5")


def test_space_mismatch_names_both_shapes():
    dataset = load_dataset(known_arrays())
    pendulum = gym.make("Pendulum-v1")  # observations (3,), actions (1,) in [-2, 2]
    with pytest.raises(
        DatasetError, match=r"actions have shape \(2,\) but env 'Pendulum-v1' has action_space of shape \(1,\)"
    ):
        check_spaces(dataset, pendulum)
    with pytest.raises(
        DatasetError, match=r"observations have shape \(3,\) but env 'CartPole-v1' has observation_space"
    ):
        load_dataset(known_arrays(), env="CartPole-v1")


def test_actions_outside_the_env_bounds_are_reported():
    pendulum = gym.make("Pendulum-v1")
    too_wide = {**known_arrays(), "actions": np.full((N, 1), 2.5, np.float32)}
    with pytest.raises(DatasetError, match=r"outside the action bounds of env 'Pendulum-v1' \[\[-2.0\], \[2.0\]\]"):
        load_dataset(too_wide, env=pendulum)
    fitting = load_dataset({**known_arrays(), "actions": np.full((N, 1), 1.5, np.float32)}, env=pendulum)
    assert fitting.env_id == "Pendulum-v1"


def test_missing_optional_package_says_how_to_install(tmp_path, monkeypatch):
    path = write_d4rl(tmp_path / "toy.hdf5", known_arrays())
    monkeypatch.setitem(sys.modules, "h5py", None)
    with pytest.raises(ImportError, match=r"needs the optional package 'h5py': pip install 'sb3-modt\[extra\]'"):
        load_dataset(path)


def test_minari_without_pillow_says_minari_needs_it(minari_dir, monkeypatch):
    write_minari("test/toy/small-v0", known_arrays())
    monkeypatch.setitem(sys.modules, "PIL", None)
    with pytest.raises(ImportError, match=r"minari imports Pillow without declaring it.*sb3-modt\[minari\]"):
        load_dataset("minari:test/toy/small-v0")


def test_loading_never_modifies_files(tmp_path, monkeypatch):
    pytest.importorskip("minari")
    pytest.importorskip("pyarrow")
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path / "minari"))
    monkeypatch.setenv("D4RL_DATASET_DIR", str(tmp_path / "d4rl"))
    (tmp_path / "d4rl").mkdir()
    arrays = known_arrays()
    write_d4rl(tmp_path / "d4rl" / "hopper_medium-v2.hdf5", arrays, dtype=np.float64)
    write_minari("test/toy/small-v0", arrays)
    write_parquet(tmp_path / "toy.parquet", arrays)
    np.savez(tmp_path / "flat.npz", **arrays)
    before = tree_fingerprint(tmp_path)
    for source in (
        "d4rl:hopper-medium-v2",
        "minari:test/toy/small-v0",
        tmp_path / "toy.parquet",
        tmp_path / "flat.npz",
    ):
        dataset = load_dataset(source)
        dataset.top_fraction(0.5).describe()
    assert tree_fingerprint(tmp_path) == before
    assert sorted(os.listdir(tmp_path)) == ["d4rl", "flat.npz", "minari", "toy.parquet"]


def test_sac_replay_buffer_actions_are_unscaled_to_the_env_bounds():
    """SAC stores actions scaled to [-1, 1]; the dataset holds them in Pendulum's Box(-2, 2) (issue 15, item 1)."""
    from stable_baselines3 import SAC

    env = gym.make("Pendulum-v1")
    # Until learning_starts SAC samples the env's action space uniformly, then stores the scaled action.
    model = SAC("MlpPolicy", env, learning_starts=400, buffer_size=400, seed=0, device="cpu")
    model.learn(300)
    buffer = model.replay_buffer
    dataset = load_dataset(buffer)
    assert dataset.action_space == env.action_space
    stored = buffer.actions[: buffer.pos, 0]
    np.testing.assert_allclose(dataset.actions, 2.0 * stored, rtol=1e-5, atol=1e-5)
    assert np.abs(dataset.actions).max() > 1.5  # real Pendulum torques, not the scaled ones
    # What the env received: the same uniform draws, unscaled by the policy.
    np.testing.assert_allclose(dataset.actions, model.policy.unscale_action(stored), rtol=1e-5, atol=1e-5)
    check_spaces(dataset, env)
    # A buffer filled by hand with the env's own actions opts out.
    raw = load_dataset(buffer, scaled_actions=False)
    np.testing.assert_allclose(raw.actions, stored, rtol=1e-6)
    with pytest.raises(TypeError, match="scaled_actions applies to Stable-Baselines3 replay buffers only"):
        load_dataset(known_arrays(), scaled_actions=True)
    env.close()


def test_replay_buffer_with_unscaled_actions_is_refused_by_name():
    from stable_baselines3.common.buffers import ReplayBuffer

    box = spaces.Box(-2, 2, (1,), np.float32)
    buffer = ReplayBuffer(8, box, box, device="cpu")
    for step in range(4):
        buffer.add(
            np.array([[step]]), np.array([[step + 1]]), np.array([[1.5]]), np.array([0.0]), np.array([step == 3]), [{}]
        )
    with pytest.raises(DatasetError, match=r"scaled_actions=True but the actions range over \[1\.5, 1\.5\]"):
        load_dataset(buffer)
    assert load_dataset(buffer, scaled_actions=False).actions.max() == pytest.approx(1.5)

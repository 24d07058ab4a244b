"""The loaders read discrete actions (D4RL HDF5, Minari, parquet, the package's format) and refuse, naming the
file and the problem, what they cannot read. Every test writes its own files."""

from __future__ import annotations

import numpy as np
import pytest
import writers
from gymnasium import spaces
from writers import write_hdf5

from sb3_modt.data import DatasetError, load_dataset
from sb3_modt.data.storage import discrete_space_to_json, save_dataset

# Two episodes: a terminal one (5 steps) and a timed-out one (4); four actions, action 3 never taken.
LENGTHS, N, OBS_DIM = (5, 4), 9, 3


def discrete_arrays() -> dict[str, np.ndarray]:
    rng = np.random.default_rng(0)
    terminals, timeouts = np.zeros(N, dtype=bool), np.zeros(N, dtype=bool)
    terminals[4], timeouts[8] = True, True
    observations = rng.normal(size=(N + 1, OBS_DIM)).astype(np.float32)
    next_observations = observations[1:].copy()
    next_observations[4] = rng.normal(size=OBS_DIM)  # the terminal episode's own last next observation
    return {
        "observations": observations[:-1],
        "actions": np.array([0, 1, 2, 1, 0, 2, 2, 1, 0], dtype=np.int64),
        "rewards": np.arange(N, dtype=np.float32),
        "terminals": terminals,
        "timeouts": timeouts,
        "next_observations": next_observations,
    }


def assert_discrete(dataset, arrays, space=None) -> None:
    space = spaces.Discrete(3) if space is None else space
    assert dataset.action_space == space
    assert dataset.actions.dtype == np.int64
    np.testing.assert_array_equal(dataset.actions.reshape(N, -1), arrays["actions"].reshape(N, -1))
    np.testing.assert_array_equal(dataset.episode_ends, np.cumsum(LENGTHS))


# ---------------------------------------------------------------------------------------------- D4RL HDF5
@pytest.mark.parametrize("shape", [(N,), (N, 1)], ids=["column", "(N,1)"])
@pytest.mark.parametrize("dtype", [np.int64, np.int32, np.uint8])
def test_d4rl_integer_actions_load_as_discrete(tmp_path, shape, dtype):
    arrays = discrete_arrays()
    entries = {**arrays, "actions": arrays["actions"].astype(dtype).reshape(shape)}
    assert_discrete(load_dataset(write_hdf5(tmp_path / "cartpole.hdf5", entries)), arrays)


def test_d4rl_discrete_actions_take_the_declared_action_space(tmp_path):
    arrays = discrete_arrays()
    dataset = load_dataset(write_hdf5(tmp_path / "d.hdf5", arrays), action_space=spaces.Discrete(4))
    assert_discrete(dataset, arrays, spaces.Discrete(4))  # action 3 is in the space though never taken


def test_d4rl_whole_float_actions_load_as_the_declared_discrete_space(tmp_path):
    arrays = discrete_arrays()
    entries = {**arrays, "actions": arrays["actions"].astype(np.float32)}
    assert_discrete(load_dataset(write_hdf5(tmp_path / "d.hdf5", entries), action_space=spaces.Discrete(3)), arrays)


def test_d4rl_integer_columns_load_as_multi_discrete(tmp_path):
    arrays = discrete_arrays()
    actions = np.stack([arrays["actions"], 2 - arrays["actions"]], axis=1)
    dataset = load_dataset(write_hdf5(tmp_path / "d.hdf5", {**arrays, "actions": actions}))
    assert dataset.action_space == spaces.MultiDiscrete([3, 3])
    np.testing.assert_array_equal(dataset.actions, actions)


def test_d4rl_fractional_actions_for_a_discrete_space_are_refused_by_file(tmp_path):
    arrays = discrete_arrays()
    path = write_hdf5(tmp_path / "d.hdf5", {**arrays, "actions": arrays["actions"] + 0.5})
    with pytest.raises(DatasetError, match=r"d\.hdf5: actions: .*Discrete\(3\).*not whole numbers"):
        load_dataset(path, action_space=spaces.Discrete(3))


def test_d4rl_actions_outside_the_declared_space_are_refused_by_file(tmp_path):
    path = write_hdf5(tmp_path / "d.hdf5", discrete_arrays())
    with pytest.raises(DatasetError, match=r"d\.hdf5: actions: .*outside the action space Discrete\(2\)"):
        load_dataset(path, action_space=spaces.Discrete(2))


def test_d4rl_negative_integer_actions_without_their_space_are_refused_by_file(tmp_path):
    arrays = discrete_arrays()
    path = write_hdf5(tmp_path / "d.hdf5", {**arrays, "actions": arrays["actions"] - 1})
    with pytest.raises(DatasetError, match=r"d\.hdf5: actions: integer actions from -1 need their action_space"):
        load_dataset(path)


def test_d4rl_actions_of_three_dims_are_refused_by_file(tmp_path):
    arrays = discrete_arrays()
    path = write_hdf5(tmp_path / "d.hdf5", {**arrays, "actions": arrays["actions"].reshape(N, 1, 1)})
    with pytest.raises(DatasetError, match=r"d\.hdf5: key 'actions' has shape \(9, 1, 1\), expected \(N, act_dim\)"):
        load_dataset(path)


# ---------------------------------------------------------------------------------------------- Minari
def write_minari(dataset_id: str, arrays: dict[str, np.ndarray], action_space, actions=None) -> None:
    actions = arrays["actions"] if actions is None else actions
    episodes, start = [], 0
    for index, length in enumerate(LENGTHS):
        rows = slice(start, start + length)
        flags = np.zeros(length, dtype=bool)
        flags[-1] = True
        episodes.append(
            {
                "observations": np.concatenate(
                    [arrays["observations"][rows], arrays["next_observations"][start + length - 1][None]]
                ),
                "actions": actions[rows],
                "rewards": arrays["rewards"][rows].astype(np.float64),
                "terminations": flags if index == 0 else np.zeros(length, dtype=bool),
                "truncations": flags if index == 1 else np.zeros(length, dtype=bool),
            }
        )
        start += length
    writers.write_minari(dataset_id, episodes, spaces.Box(-np.inf, np.inf, (OBS_DIM,), np.float32), action_space)


def test_minari_discrete_actions_load_as_the_dataset_s_action_space(minari_dir):
    arrays = discrete_arrays()
    write_minari("test/toy/discrete-v0", arrays, spaces.Discrete(4))
    dataset = load_dataset("minari:test/toy/discrete-v0")
    assert_discrete(dataset, arrays, spaces.Discrete(4))
    np.testing.assert_array_equal(dataset.next_observations, arrays["next_observations"])


def test_minari_multi_discrete_actions_load_as_multi_discrete(minari_dir):
    arrays = discrete_arrays()
    actions = np.stack([arrays["actions"], 2 - arrays["actions"]], axis=1)
    write_minari("test/toy/multi-v0", arrays, spaces.MultiDiscrete([3, 4]), actions=actions)
    dataset = load_dataset("minari:test/toy/multi-v0")
    assert dataset.action_space == spaces.MultiDiscrete([3, 4])
    np.testing.assert_array_equal(dataset.actions, actions)


def test_minari_action_space_it_cannot_read_is_refused_by_file(minari_dir):
    arrays = discrete_arrays()
    binary = (np.arange(N * 2).reshape(N, 2) % 2).astype(np.int8)
    write_minari("test/toy/binary-v0", arrays, spaces.MultiBinary(2), actions=binary)
    with pytest.raises(DatasetError, match=r"binary-v0/data/metadata\.json: key 'action_space' is MultiBinary\(2\)"):
        load_dataset("minari:test/toy/binary-v0")


# ---------------------------------------------------------------------------------------------- parquet
@pytest.mark.parametrize("nested", [False, True], ids=["integers", "one-integer lists"])
def test_parquet_integer_actions_load_as_discrete(tmp_path, nested):
    arrays = discrete_arrays()
    actions = arrays["actions"][:, None] if nested else arrays["actions"]
    path = writers.write_parquet(tmp_path / "d.parquet", {**arrays, "actions": actions}, LENGTHS, (True, False))
    assert_discrete(load_dataset(path), arrays)


def test_parquet_actions_that_are_not_numbers_are_refused_by_file(tmp_path):
    arrays = discrete_arrays()
    words = np.array(["left", "right", "up"])[arrays["actions"]]
    path = writers.write_parquet(tmp_path / "d.parquet", {**arrays, "actions": words}, LENGTHS, (True, False))
    with pytest.raises(DatasetError, match=r"d\.parquet: column 'actions' holds string values, expected numbers"):
        load_dataset(path)


# ---------------------------------------------------------------------------------------------- package format
def test_package_format_stores_discrete_actions_as_integers_with_their_space(tmp_path):
    arrays = discrete_arrays()
    card = save_dataset(tmp_path / "toy", arrays, {"action_space": discrete_space_to_json(spaces.Discrete(4))})
    with np.load(card.with_suffix(".npz")) as stored:
        assert stored["actions"].dtype == np.int64 and stored["actions"].shape == (N, 1)
    assert_discrete(load_dataset(card), arrays, spaces.Discrete(4))


def test_package_format_refuses_integer_actions_without_their_space(tmp_path):
    with pytest.raises(ValueError, match=r"toy\.json: int64 actions with the card's action_space None"):
        save_dataset(tmp_path / "toy", discrete_arrays(), {})


def test_package_card_whose_space_does_not_match_its_float_actions_is_refused_by_file(tmp_path):
    arrays = discrete_arrays()
    card = save_dataset(tmp_path / "toy", {**arrays, "actions": arrays["actions"].astype(np.float32)}, {})
    text = card.read_text().replace(
        '"format_version": 1,', '"format_version": 1, "action_space": {"type": "Discrete", "n": 3},'
    )
    card.write_text(text)
    with pytest.raises(DatasetError, match=r"toy\.npz: actions has dtype float32 .* expected int64 .*Discrete\(3\)"):
        load_dataset(card)

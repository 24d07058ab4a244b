"""Frames and Dict observations in the files users have: D4RL HDF5 (an array of frames, or an ``observations``
group of one array per entry), flat ``.npz`` (``observations/<entry>`` members), flat arrays in memory, Hugging
Face parquet (lists nested per frame, or a struct column per Dict) and Minari's Atari layout (an image Box).
Each loader keeps frames in their dtype and shape, reads a Dict entry by entry, and refuses what it cannot read
naming the file and the key."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from gymnasium import spaces
from writers import write_hdf5, write_minari

from sb3_modt import DT
from sb3_modt.data import load_dataset
from sb3_modt.data.sources import DatasetError

LENGTHS = (5, 3, 4)  # steps per episode: terminated, timed out, cut off by the file's end
N = sum(LENGTHS)
FRAMES = spaces.Box(0, 255, (6, 6, 2), np.uint8)
MINIGRID = spaces.Dict({"direction": spaces.Discrete(4), "image": spaces.Box(0, 255, (7, 7, 3), np.uint8)})


def flags() -> dict[str, np.ndarray]:
    terminals, timeouts = np.zeros(N, dtype=bool), np.zeros(N, dtype=bool)
    terminals[LENGTHS[0] - 1] = True
    timeouts[LENGTHS[0] + LENGTHS[1] - 1] = True
    rng = np.random.default_rng(3)
    return {"actions": rng.integers(0, 7, N), "rewards": rng.random(N).astype(np.float32),
            "terminals": terminals, "timeouts": timeouts}  # fmt: skip


def frame_arrays() -> dict[str, np.ndarray]:
    rng = np.random.default_rng(0)
    observations = rng.integers(0, 256, (N + 1, *FRAMES.shape), dtype=np.uint8)
    return {"observations": observations[:-1], "next_observations": observations[1:], **flags()}


def dict_entries(seed: int = 0) -> dict[str, np.ndarray]:
    rng = np.random.default_rng(seed)
    # direction 3 appears, so that its inferred space is MiniGrid's Discrete(4)
    direction = np.concatenate([[3], rng.integers(0, 4, N)])
    return {"direction": direction, "image": rng.integers(0, 11, (N + 1, 7, 7, 3), dtype=np.uint8)}


def dict_arrays() -> dict[str, object]:
    entries = dict_entries()
    return {
        "observations": {key: value[:-1] for key, value in entries.items()},
        "next_observations": {key: value[1:] for key, value in entries.items()},
        **flags(),
    }


def by_path(arrays: dict[str, object]) -> dict[str, np.ndarray]:
    """``arrays`` in the HDF5/.npz layout: a Dict observation as ``observations/<entry>`` paths."""
    out: dict[str, np.ndarray] = {}
    for key, value in arrays.items():
        if isinstance(value, dict):
            out.update({f"{key}/{entry}": array for entry, array in value.items()})
        else:
            out[key] = value  # type: ignore[assignment]
    return out


def assert_frames(dataset, arrays) -> None:  # type: ignore[no-untyped-def]
    assert dataset.observation_space == FRAMES
    assert dataset.observations.dtype == np.uint8 and dataset.observations.shape == (N, *FRAMES.shape)
    np.testing.assert_array_equal(dataset.observations, arrays["observations"])
    np.testing.assert_array_equal(dataset.next_observations, arrays["next_observations"])
    assert dataset.episode_lengths.tolist() == list(LENGTHS)
    assert dataset.terminated.tolist() == [True, False, False]


def assert_dict(dataset, arrays, space=MINIGRID) -> None:  # type: ignore[no-untyped-def]
    assert dataset.observation_space == space
    for key in space.spaces:
        np.testing.assert_array_equal(dataset.observations[key], arrays["observations"][key])
        np.testing.assert_array_equal(dataset.next_observations[key], arrays["next_observations"][key])
    assert dataset.observations["image"].dtype == np.uint8
    assert dataset.episode_lengths.tolist() == list(LENGTHS)


# ---------------------------------------------------------------------- D4RL HDF5
def test_d4rl_hdf5_frames_load_in_their_dtype_and_shape(tmp_path: Path) -> None:
    arrays = frame_arrays()
    assert_frames(load_dataset(write_hdf5(tmp_path / "frames.hdf5", arrays)), arrays)


def test_d4rl_hdf5_observation_group_loads_as_a_dict_with_its_inferred_space(tmp_path: Path) -> None:
    arrays = dict_arrays()
    path = write_hdf5(tmp_path / "minigrid.hdf5", by_path(arrays))
    assert_dict(load_dataset(path), arrays)
    # a declared space wins over the inferred one (here: the direction as a Box)
    declared = spaces.Dict({"direction": spaces.Box(0, 3, (1,), np.int64), "image": MINIGRID["image"]})
    dataset = load_dataset(path, observation_space=declared)
    assert dataset.observation_space == declared and dataset.observations["direction"].shape == (N, 1)


def test_a_dict_loaded_from_hdf5_trains_and_acts(tmp_path: Path) -> None:
    dataset = load_dataset(write_hdf5(tmp_path / "minigrid.hdf5", by_path(dict_arrays())))
    model = DT("MultiInputPolicy", dataset=dataset, batch_size=4, context_len=3, warmup_steps=2, seed=0,
               target_return=1.0, policy_kwargs={"embed_dim": 16, "n_layer": 1, "n_head": 1})  # fmt: skip
    model.learn(total_timesteps=2)
    observation = {key: value[:2] for key, value in dataset.observations.items()}
    actions, _ = model.predict(observation, deterministic=True)
    assert actions.shape == (2,) and actions.dtype.kind == "i" and ((0 <= actions) & (actions < 7)).all()


def test_d4rl_hdf5_dicts_it_cannot_read_are_refused_naming_the_key(tmp_path: Path) -> None:
    nested = by_path(dict_arrays())
    nested["observations/agent/position"] = np.zeros((N, 2), np.float32)
    with pytest.raises(DatasetError, match=r"nested\.hdf5: key 'observations/agent' is an HDF5 group.*nested Dicts"):
        load_dataset(write_hdf5(tmp_path / "nested.hdf5", nested))
    missing = by_path(dict_arrays())
    del missing["next_observations/direction"]
    with pytest.raises(DatasetError, match=r"keys\.hdf5: key 'next_observations' has entries .* like 'observations'"):
        load_dataset(write_hdf5(tmp_path / "keys.hdf5", missing))
    short = by_path(dict_arrays())
    short["observations/direction"] = short["observations/direction"][:-1]
    with pytest.raises(DatasetError, match=r"short\.hdf5: key 'observations/image' has 12 rows but 'observations/dir"):
        load_dataset(write_hdf5(tmp_path / "short.hdf5", short))
    frames = frame_arrays()
    frames["next_observations"] = frames["next_observations"][:, :5]
    with pytest.raises(DatasetError, match=r"key 'next_observations' has shape \(12, 5, 6, 2\), expected \(12, 6, 6"):
        load_dataset(write_hdf5(tmp_path / "next.hdf5", frames))


# ---------------------------------------------------------------------- .npz and arrays in memory
def test_npz_members_by_entry_and_arrays_in_memory_load_as_a_dict(tmp_path: Path) -> None:
    arrays = dict_arrays()
    np.savez_compressed(tmp_path / "minigrid.npz", **by_path(arrays))  # type: ignore[arg-type]
    assert_dict(load_dataset(tmp_path / "minigrid.npz"), arrays)
    assert_dict(load_dataset(arrays), arrays)  # a mapping per observation key
    assert_dict(load_dataset(by_path(arrays)), arrays)  # or its paths
    frames = frame_arrays()
    assert_frames(load_dataset(frames), frames)


def test_arrays_a_dict_cannot_be_inferred_from_are_refused_naming_the_key() -> None:
    arrays = dict_arrays()
    arrays["observations"]["direction"] = arrays["observations"]["direction"] - 1  # type: ignore[index]
    with pytest.raises(DatasetError, match=r"arrays: key 'observations/direction' holds negative integers.*space="):
        load_dataset(arrays)
    both = by_path(dict_arrays())
    both["observations"] = both["observations/image"]
    with pytest.raises(DatasetError, match=r"arrays: key 'observations' is given both as one array and as obs"):
        load_dataset(both)
    with pytest.raises(DatasetError, match=r"arrays: key 'observations' is an empty Dict"):
        load_dataset({**flags(), "observations": {}})


# ---------------------------------------------------------------------- Hugging Face parquet
def parquet_table(observations: object, path: Path) -> Path:
    """One row per episode; ``observations`` is the column (a list per row, or a dict of lists per row)."""
    pa = pytest.importorskip("pyarrow")
    pq = pytest.importorskip("pyarrow.parquet")
    arrays, ends = flags(), np.cumsum(LENGTHS)
    starts = ends - np.array(LENGTHS)
    rows = list(zip(starts, ends))
    table = {
        "observations": observations,
        "actions": [arrays["actions"][a:b].tolist() for a, b in rows],
        "rewards": [arrays["rewards"][a:b].tolist() for a, b in rows],
        "dones": [[False] * (b - a - 1) + [index == 0] for index, (a, b) in enumerate(rows)],
    }
    pq.write_table(pa.table(table), path)
    return path


def test_parquet_nested_frames_and_struct_dicts_load_in_their_dtype(tmp_path: Path) -> None:
    pa = pytest.importorskip("pyarrow")
    ends = np.cumsum(LENGTHS)
    rows = list(zip(ends - np.array(LENGTHS), ends))
    frames = frame_arrays()["observations"]
    column = pa.array([frames[a:b].tolist() for a, b in rows], type=pa.list_(pa.list_(pa.list_(pa.list_(pa.uint8())))))
    dataset = load_dataset(parquet_table(column, tmp_path / "frames.parquet"))
    assert dataset.observation_space == FRAMES and dataset.observations.dtype == np.uint8
    np.testing.assert_array_equal(dataset.observations, frames)
    entries = {key: value[:-1] for key, value in dict_entries().items()}
    struct = [{key: value[a:b].tolist() for key, value in entries.items()} for a, b in rows]
    dataset = load_dataset(parquet_table(struct, tmp_path / "minigrid.parquet"))
    assert dataset.observation_space["direction"] == spaces.Discrete(4)
    assert dataset.observation_space["image"].shape == (7, 7, 3)
    for key in ("direction", "image"):
        np.testing.assert_array_equal(dataset.observations[key], entries[key])
    assert dataset.episode_lengths.tolist() == list(LENGTHS)


def test_parquet_frames_of_different_shapes_are_refused_naming_the_column(tmp_path: Path) -> None:
    frames = frame_arrays()["observations"].tolist()
    ends = np.cumsum(LENGTHS)
    column = [frames[a:b] for a, b in zip(ends - np.array(LENGTHS), ends)]
    column[1][0][2] = column[1][0][2][:5]  # one row of a frame of the second episode has 5 pixels, not 6
    with pytest.raises(DatasetError, match=r"bad\.parquet: column 'observations': the steps' values are not of one"):
        load_dataset(parquet_table(column, tmp_path / "bad.parquet"))
    column[1][0] = column[1][0][:4]  # that frame has 4 rows, not 6: its step differs from step 0
    with pytest.raises(DatasetError, match=r"rows\.parquet: column 'observations': steps have different sizes \(6 at "):
        load_dataset(parquet_table(column, tmp_path / "rows.parquet"))


# ---------------------------------------------------------------------- Minari's Atari layout
def test_minari_image_box_loads_frames_in_their_dtype(minari_dir: Path) -> None:
    rng = np.random.default_rng(0)
    episodes = []
    for index, steps in enumerate(LENGTHS):
        terminations = np.zeros(steps, dtype=bool)
        terminations[-1] = index == 0
        episodes.append({
            "observations": rng.integers(0, 256, (steps + 1, *FRAMES.shape), dtype=np.uint8),
            "actions": rng.integers(0, 6, steps), "rewards": rng.random(steps),
            "terminations": terminations, "truncations": ~terminations & (np.arange(steps) == steps - 1),
        })  # fmt: skip
    write_minari("test/atari/frames-v0", episodes, FRAMES, spaces.Discrete(6))
    dataset = load_dataset("minari:test/atari/frames-v0")
    assert dataset.observation_space == FRAMES and dataset.observations.dtype == np.uint8
    np.testing.assert_array_equal(dataset.observations, np.concatenate([e["observations"][:-1] for e in episodes]))
    np.testing.assert_array_equal(dataset.next_observations, np.concatenate([e["observations"][1:] for e in episodes]))

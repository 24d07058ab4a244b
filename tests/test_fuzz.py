"""Property-based tests: episode splitting and window sampling over random layouts, and every loader fed
damaged, mistyped and oversized files."""

from __future__ import annotations

import io
import json
import os
import zipfile
from pathlib import Path

import h5py
import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from sb3_modt.data import TrajectoryDataset, WindowSampler, load_dataset
from sb3_modt.data.regions import decode_regions, ordinal_regions, region_bins
from sb3_modt.data.sources import DatasetError
from sb3_modt.data.storage import save_dataset

# Modest by default (the file runs in seconds); SB3_MODT_FUZZ_SCALE=20 runs twenty times as many examples.
SCALE = int(os.environ.get("SB3_MODT_FUZZ_SCALE", "1"))
FUZZ = settings(max_examples=40 * SCALE, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
FILES = settings(max_examples=15 * SCALE, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])


# ---------------------------------------------------------------------------------------------- layouts
@st.composite
def layouts(draw):
    """Episode lengths and how each ends: "terminal", "timeout", "both" (D4RL can flag both), or a cut-off
    last episode with neither flag."""
    lengths = draw(st.lists(st.integers(1, 30), min_size=1, max_size=8))
    ends = draw(
        st.lists(st.sampled_from(["terminal", "timeout", "both"]), min_size=len(lengths), max_size=len(lengths))
    )
    if draw(st.booleans()):
        ends[-1] = "cut"
    rewards = draw(st.lists(st.integers(-8, 8), min_size=sum(lengths), max_size=sum(lengths)))
    return lengths, ends, np.asarray(rewards, dtype=np.float32) / 4  # quarters: float32 sums are exact


def flat_arrays(lengths, ends, rewards, act_dim: int = 2, seed: int = 0) -> dict[str, np.ndarray]:
    """Observations carry (global index, episode id), so every sampled step says where it came from."""
    n = sum(lengths)
    starts = np.concatenate([[0], np.cumsum(lengths)[:-1]])
    episode_of = np.repeat(np.arange(len(lengths)), lengths)
    terminals, timeouts = np.zeros(n, dtype=bool), np.zeros(n, dtype=bool)
    for start, length, end in zip(starts, lengths, ends):
        terminals[start + length - 1] = end in ("terminal", "both")
        timeouts[start + length - 1] = end in ("timeout", "both")
    actions = np.random.default_rng(seed).uniform(-1, 1, size=(n, act_dim)).astype(np.float32)
    actions[::5] = np.sign(actions[::5])  # the bin edges -1 and +1 too
    return {
        "observations": np.stack([np.arange(n), episode_of], axis=1).astype(np.float32),
        "actions": actions,
        "rewards": rewards,
        "terminals": terminals,
        "timeouts": timeouts,
    }


@given(layouts())
@FUZZ
def test_episodes_split_at_terminals_and_timeouts_and_keep_a_cut_off_tail(layout) -> None:
    lengths, ends, rewards = layout
    dataset = TrajectoryDataset.from_arrays(**flat_arrays(lengths, ends, rewards))
    assert dataset.episode_lengths.tolist() == lengths
    assert dataset.terminated.tolist() == [end in ("terminal", "both") for end in ends]
    for index, episode in enumerate(dataset.episodes):
        assert set(episode.observations[:, 1].tolist()) == {index}
        direct = [
            float(sum(rewards[dataset.episode_starts[index] + t : dataset.episode_ends[index]]))
            for t in range(len(episode))
        ]
        np.testing.assert_array_equal(episode.returns_to_go, np.asarray(direct, dtype=np.float32))
        np.testing.assert_array_equal(
            dataset.timesteps[dataset.episode_starts[index] : dataset.episode_ends[index]], np.arange(len(episode))
        )


@given(
    layouts(),
    st.integers(1, 12),
    st.sampled_from([None, 2, 3, 5]),
    st.integers(1, 24),
    st.integers(0, 2**32 - 1),
    st.booleans(),
)
@FUZZ
def test_every_sampled_window_lies_in_one_episode_with_matching_masks_returns_and_regions(
    layout, context_len, n_bins, batch_size, seed, with_next
) -> None:
    lengths, ends, rewards = layout
    arrays = flat_arrays(lengths, ends, rewards)
    if with_next:
        arrays["next_observations"] = arrays["observations"] + 0.5
    dataset = TrajectoryDataset.from_arrays(**arrays)
    batch = WindowSampler(dataset, context_len=context_len, n_bins=n_bins, seed=seed).sample(batch_size)
    assert batch.mask.shape == (batch_size, context_len)
    for b in range(batch_size):
        mask = batch.mask[b]
        real = int(mask.sum())
        assert real >= 1 and mask[:real].all() and not mask[real:].any()  # right padding only
        index = batch.observations[b, :real, 0].astype(np.int64)
        episode = int(batch.observations[b, 0, 1])
        start, end = dataset.episode_starts[episode], dataset.episode_ends[episode]
        assert (batch.observations[b, :real, 1] == episode).all()  # one episode
        np.testing.assert_array_equal(index, np.arange(index[0], index[0] + real))  # consecutive steps
        assert start <= index[0] and index[-1] < end
        assert real == min(context_len, end - index[0])  # cut only by the episode's end
        np.testing.assert_array_equal(batch.timesteps[b, :real], index - start)
        direct = np.array([rewards[i:end].astype(np.float64).sum() for i in index], dtype=np.float32)
        np.testing.assert_array_equal(batch.returns_to_go[b, :real], direct)
        np.testing.assert_array_equal(batch.rewards[b, :real], rewards[index])
        np.testing.assert_array_equal(batch.next_returns[b, :real], direct - rewards[index])
        np.testing.assert_allclose(batch.actions[b, :real], arrays["actions"][index], atol=1e-6)
        last_has_next = with_next or index[-1] != end - 1
        assert batch.next_mask[b, :real].tolist() == [True] * (real - 1) + [bool(last_has_next)]
        for name in ("observations", "actions", "rewards", "returns_to_go", "next_observations", "timesteps"):
            assert not np.any(getattr(batch, name)[b, real:]), name  # padding is zeros
        assert not batch.next_mask[b, real:].any()
        if n_bins is None:
            assert batch.regions is None
        else:
            np.testing.assert_array_equal(
                decode_regions(batch.regions[b, :real], n_bins), region_bins(dataset.scaled_actions[index], n_bins)
            )
            assert not batch.regions[b, real:].any()


@given(
    st.integers(1, 8),
    st.lists(st.floats(-1, 1, allow_nan=False, width=32), min_size=1, max_size=40),
    st.integers(1, 4),
)
@FUZZ
def test_region_codes_are_ordinal_and_decode_back_to_their_bins(n_bins, values, act_dim) -> None:
    actions = np.resize(np.asarray(values, dtype=np.float32), (max(1, len(values) // act_dim), act_dim))
    bins = region_bins(actions, n_bins)
    codes = ordinal_regions(actions, n_bins)
    assert codes.shape == (len(actions), n_bins * act_dim)
    assert ((bins >= 0) & (bins < n_bins)).all()
    expected = np.arange(n_bins) <= bins[..., None]  # the first bin + 1 entries set
    np.testing.assert_array_equal(codes.reshape(len(actions), act_dim, n_bins), expected)
    np.testing.assert_array_equal(decode_regions(codes, n_bins), bins)
    # Bins are equal-width: -1 is bin 0, +1 the last bin, and a value's bin holds it.
    np.testing.assert_array_equal(region_bins(np.array([[-1.0, 1.0]]), n_bins), [[0, n_bins - 1]])
    width = 2.0 / n_bins
    assert ((-1 + bins * width <= actions + 1e-6) & (actions <= -1 + (bins + 1) * width + 1e-6)).all()


# ---------------------------------------------------------------------------------------------- loaders
def good_arrays(n: int = 12) -> dict[str, np.ndarray]:
    rng = np.random.default_rng(0)
    terminals = np.zeros(n, dtype=bool)
    terminals[[4, n - 1]] = True
    return {
        "observations": rng.normal(size=(n, 3)).astype(np.float32),
        "actions": rng.uniform(-1, 1, size=(n, 2)).astype(np.float32),
        "rewards": rng.normal(size=n).astype(np.float32),
        "terminals": terminals,
        "timeouts": np.zeros(n, dtype=bool),
    }


def package_arrays() -> dict[str, np.ndarray]:
    return {**good_arrays(), "final_next_observations": np.zeros((2, 3), np.float32)}


def write_hdf5(path: Path, arrays: dict) -> Path:
    with h5py.File(path, "w") as handle:
        for key, value in arrays.items():
            if isinstance(value, tuple):  # a declared shape, never written
                handle.create_dataset(key, shape=value, dtype="f4", chunks=(1024, *value[1:]))
            else:
                handle.create_dataset(key, data=value)
    return path


def write_npz(path: Path, arrays: dict) -> Path:
    np.savez(path, **arrays)
    return path


def write_package(path: Path, arrays: dict) -> Path:
    arrays = dict(arrays)
    arrays.setdefault("final_next_observations", np.zeros((2, 3), np.float32))
    card = save_dataset(path.with_suffix(""), package_arrays(), {})
    np.savez_compressed(card.with_suffix(".npz"), **arrays)
    data = json.loads(card.read_text())
    data.pop("data_sha256")  # the card must not be what refuses the mistyped arrays
    card.write_text(json.dumps(data))
    return card


def write_parquet(path: Path, arrays: dict) -> Path:
    ends = np.flatnonzero(arrays["terminals"]) + 1
    rows = np.split(np.arange(len(arrays["rewards"])), ends[:-1])
    table = {
        "observations": [arrays["observations"][r].tolist() for r in rows],
        "actions": [arrays["actions"][r].tolist() for r in rows],
        "rewards": [arrays["rewards"][r].tolist() for r in rows],
        "dones": [arrays["terminals"][r].tolist() for r in rows],
    }
    pq.write_table(pa.table(table), path)
    return path


WRITERS = {".hdf5": write_hdf5, ".npz": write_npz, ".parquet": write_parquet}


def refused(path: Path) -> str:
    """The loader raises a ValueError that names the file."""
    with pytest.raises(ValueError) as info:
        load_dataset(path)
    assert str(path.with_suffix("")) in str(info.value), str(info.value)  # the file (or its card's data file)
    return str(info.value)


@pytest.mark.parametrize("suffix", [".hdf5", ".npz", ".parquet", ".json"])
def test_the_known_good_file_of_each_format_loads(suffix, tmp_path) -> None:
    path = tmp_path / f"good{suffix}"
    if suffix == ".json":
        path = save_dataset(tmp_path / "good", package_arrays(), {})
    else:
        WRITERS[suffix](path, good_arrays())
    assert load_dataset(path).num_transitions == 12


@pytest.mark.parametrize("suffix", [".hdf5", ".h5", ".npz", ".parquet", ".json"])
@given(payload=st.binary(max_size=3000))
@FILES
def test_every_loader_refuses_random_bytes(suffix, payload, tmp_path) -> None:
    path = tmp_path / f"random{suffix}"
    path.write_bytes(payload)
    refused(path)


@pytest.mark.parametrize("suffix", [".hdf5", ".npz", ".parquet"])
@given(data=st.data())
@FILES
def test_every_loader_refuses_a_good_file_with_damaged_bytes(suffix, data, tmp_path) -> None:
    good = WRITERS[suffix](tmp_path / f"good{suffix}", good_arrays()).read_bytes()
    cut = data.draw(st.integers(0, len(good) - 1), label="truncate at")
    damaged = bytearray(good[:cut] if data.draw(st.booleans(), label="truncate") else good)
    for position in data.draw(st.lists(st.integers(0, len(damaged) - 1), max_size=8), label="flip") if damaged else []:
        damaged[position] ^= 0xFF
    path = tmp_path / f"damaged{suffix}"
    path.write_bytes(bytes(damaged))
    try:
        dataset = load_dataset(path)
    except ValueError as error:
        assert path.name in str(error), str(error)
    else:  # a flip in padding or metadata can leave the data intact; then it must still be valid data
        assert np.isfinite(dataset.observations).all() and dataset.num_transitions > 0


@pytest.mark.parametrize("suffix", [".hdf5", ".h5", ".npz", ".parquet", ".json"])
def test_every_loader_refuses_an_empty_file(suffix, tmp_path) -> None:
    path = tmp_path / f"empty{suffix}"
    path.write_bytes(b"")
    assert "empty" in refused(path) or "corrupt" in refused(path)


def test_an_empty_minari_folder_and_a_damaged_one_are_refused(tmp_path) -> None:
    pytest.importorskip("minari")
    (tmp_path / "empty" / "data").mkdir(parents=True)
    (tmp_path / "empty" / "data" / "metadata.json").write_text("")
    with pytest.raises(ValueError, match="Minari"):
        load_dataset(tmp_path / "empty")
    (tmp_path / "bad" / "data").mkdir(parents=True)
    (tmp_path / "bad" / "data" / "metadata.json").write_text(json.dumps({"dataset_id": "x/y-v0"}))
    (tmp_path / "bad" / "data" / "main_data.hdf5").write_bytes(np.random.default_rng(0).bytes(2000))
    with pytest.raises(ValueError, match="Minari"):
        load_dataset(tmp_path / "bad")


# Wrong-typed arrays: each replaces one key of the good file.
N = 12
WRONG_TYPES = {
    "strings": ("observations", np.array([["a", "b", "c"]] * N)),
    "bytes": ("actions", np.array([[b"x", b"y"]] * N)),
    "complex": ("observations", np.zeros((N, 3), dtype=np.complex64)),
    "datetime": ("rewards", np.zeros(N, dtype="datetime64[s]")),
    "timedelta": ("observations", np.zeros((N, 3), dtype="timedelta64[s]")),
    "record": ("observations", np.zeros(N, dtype=[("a", "f4"), ("b", "f4")])),
    "string_flags": ("terminals", np.array(["yes"] * N)),
    "scalar": ("rewards", np.float32(1.0)),
    "three_dim_actions": ("actions", np.zeros((N, 2, 1), np.float32)),  # 3-D observations are frames
    "zero_width": ("observations", np.zeros((N, 0), np.float32)),
    "zero_width_actions": ("actions", np.zeros((N, 0), np.float32)),
    "wrong_rows": ("actions", np.zeros((N - 1, 2), np.float32)),
    "empty": ("observations", np.zeros((0, 3), np.float32)),
    "nan_values": ("observations", np.full((N, 3), np.nan, np.float32)),
    "inf_rewards": ("rewards", np.full(N, np.inf, np.float32)),
    "nan_flags": ("terminals", np.full(N, np.nan)),
}


@pytest.mark.parametrize("suffix", [".hdf5", ".npz", ".json"])
@pytest.mark.parametrize("kind", sorted(WRONG_TYPES))
def test_every_loader_refuses_wrong_typed_arrays(kind, suffix, tmp_path) -> None:
    key, value = WRONG_TYPES[kind]
    arrays = {**good_arrays(), key: value}
    if suffix == ".hdf5" and value.dtype.kind in "mM":
        pytest.skip("HDF5 has no date type")
    if suffix == ".hdf5" and value.dtype.kind == "U":
        arrays[key] = value.astype("S")  # HDF5 stores fixed-length byte strings
    path = (
        write_package(tmp_path / "data.npz", arrays)
        if suffix == ".json"
        else WRITERS[suffix](tmp_path / f"data{suffix}", arrays)
    )
    refused(path)


PARQUET_WRONG = {
    "strings": pa.table({"observations": [[["a"]]], "actions": [[[0.0]]], "rewards": [[0.0]], "dones": [[True]]}),
    "ragged_steps": pa.table(
        {
            "observations": [[[0.0], [0.0, 1.0]]],
            "actions": [[[0.0], [0.0]]],
            "rewards": [[0.0, 1.0]],
            "dones": [[False, True]],
        }
    ),
    "not_lists": pa.table({"observations": [1.0], "actions": [[[0.0]]], "rewards": [[0.0]], "dones": [[True]]}),
    "length_mismatch": pa.table(
        {"observations": [[[0.0], [1.0]]], "actions": [[[0.0]]], "rewards": [[0.0]], "dones": [[True]]}
    ),
    "nested_rewards": pa.table(
        {"observations": [[[0.0]]], "actions": [[[0.0]]], "rewards": [[[0.0]]], "dones": [[True]]}
    ),
    "missing_column": pa.table({"observations": [[[0.0]]], "actions": [[[0.0]]], "rewards": [[0.0]]}),
    "no_rows": pa.table(
        {
            "observations": pa.array([], pa.list_(pa.list_(pa.float32()))),
            "actions": pa.array([], pa.list_(pa.list_(pa.float32()))),
            "rewards": pa.array([], pa.list_(pa.float32())),
            "dones": pa.array([], pa.list_(pa.bool_())),
        }
    ),
    "empty_trajectory": pa.table({"observations": [[]], "actions": [[]], "rewards": [[]], "dones": [[]]}),
    "null_trajectory": pa.table({"observations": [None], "actions": [[[0.0]]], "rewards": [[0.0]], "dones": [[True]]}),
    "complex_as_strings": pa.table(
        {"observations": [[["1+2j"]]], "actions": [[[0.0]]], "rewards": [[0.0]], "dones": [[True]]}
    ),
}


@pytest.mark.parametrize("kind", sorted(PARQUET_WRONG))
def test_the_parquet_loader_refuses_wrong_typed_columns(kind, tmp_path) -> None:
    path = tmp_path / "data.parquet"
    pq.write_table(PARQUET_WRONG[kind], path)
    refused(path)


@pytest.mark.parametrize("suffix", [".hdf5", ".npz", ".parquet"])
def test_every_single_byte_corruption_loads_valid_data_or_is_refused(suffix, tmp_path) -> None:
    """A sweep over the file: one byte inverted at a time, at 400 to 530 positions spread evenly through it."""
    good = WRITERS[suffix](tmp_path / f"good{suffix}", good_arrays()).read_bytes()
    path = tmp_path / f"damaged{suffix}"
    for position in range(0, len(good), max(1, len(good) // 400)):
        damaged = bytearray(good)
        damaged[position] ^= 0xFF
        path.write_bytes(bytes(damaged))
        try:
            dataset = load_dataset(path)
        except ValueError as error:
            assert str(path) in str(error), (position, str(error))
        else:
            assert np.isfinite(dataset.observations).all() and dataset.num_transitions > 0


def test_a_parquet_folder_whose_files_disagree_on_columns_is_refused(tmp_path) -> None:
    write_parquet(tmp_path / "a.parquet", good_arrays())
    pq.write_table(PARQUET_WRONG["strings"], tmp_path / "b.parquet")
    assert "different columns or types" in refused(tmp_path)


def npy_header_only(shape: tuple[int, ...], descr: str = "<f4") -> bytes:
    """A .npy member that declares ``shape`` but carries 64 bytes of data."""
    buffer = io.BytesIO()
    np.lib.format.write_array_header_1_0(buffer, {"descr": descr, "fortran_order": False, "shape": shape})
    return buffer.getvalue() + b"\0" * 64


HUGE = [(10**12, 3), (2**40, 2**20), (2**62, 2**62), (10**9, 3)]


@pytest.mark.parametrize("rows, width", HUGE)
def test_an_npz_declaring_a_huge_shape_is_refused_before_allocating(rows, width, tmp_path) -> None:
    for target in ("flat", "package"):
        arrays = {"observations": (rows, width), "actions": (rows, 2), "rewards": (rows,), "terminals": (rows,)}
        path = tmp_path / f"{target}.npz"
        if target == "package":
            card = write_package(path, good_arrays())
            path = card.with_suffix(".npz")
            arrays.update(timeouts=(rows,), final_next_observations=(2, 3))
        with zipfile.ZipFile(path, "w") as archive:
            for key, shape in arrays.items():
                archive.writestr(
                    f"{key}.npy", npy_header_only(shape, "|b1" if key in ("terminals", "timeouts") else "<f4")
                )
        message = refused(card if target == "package" else path)
        assert "declares" in message or "corrupt" in message or "memory" in message, message


@pytest.mark.parametrize("rows, width", HUGE[:2])
def test_an_hdf5_file_declaring_a_huge_shape_is_refused_before_allocating(rows, width, tmp_path) -> None:
    path = write_hdf5(
        tmp_path / "huge.hdf5",
        {"observations": (rows, width), "actions": (rows, 2), "rewards": (rows,), "terminals": (rows,)},
    )
    assert "memory available" in refused(path)


def test_an_hdf5_file_whose_arrays_were_never_written_is_refused(tmp_path) -> None:
    path = write_hdf5(
        tmp_path / "unwritten.hdf5",
        {"observations": (5000, 3), "actions": (5000, 2), "rewards": (5000,), "terminals": (5000,)},
    )
    assert "holds no data" in refused(path)


@given(
    st.dictionaries(
        st.sampled_from(["observations", "actions", "rewards", "terminals", "timeouts", "next_observations", "junk"]),
        st.tuples(
            st.integers(0, 6), st.integers(0, 4), st.sampled_from(["f4", "f8", "i4", "u1", "?", "c8", "U1", "S2"])
        ),
        max_size=7,
    )
)
@FUZZ
def test_random_flat_layouts_load_or_fail_with_a_dataset_error(layout) -> None:
    arrays = {}
    for key, (rows, width, dtype) in layout.items():
        shape = (rows,) if width == 0 else (rows, width)
        arrays[key] = np.ones(shape, dtype=dtype) if dtype[0] not in "US" else np.full(shape, "1", dtype=dtype)
    try:
        dataset = load_dataset(arrays)
    except DatasetError as error:
        assert str(error).startswith("arrays:"), str(error)
    else:
        assert dataset.num_transitions > 0 and np.isfinite(dataset.observations).all()
        assert dataset.observations.dtype == np.float32

"""list_datasets finds what this machine has, load_dataset resolves those names, the CLI prints them."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import writers
from gymnasium import spaces

from sb3_modt.cli import main as cli_main
from sb3_modt.data import list_datasets, load_dataset, registry
from sb3_modt.data.sources import DatasetNotFoundError

h5py = pytest.importorskip("h5py")


def flat_arrays(n: int = 6) -> dict[str, np.ndarray]:
    terminals = np.zeros(n, dtype=bool)
    terminals[2] = True
    return {
        "observations": np.arange(n * 2, dtype=np.float32).reshape(n, 2),
        "actions": np.zeros((n, 1), np.float32),
        "rewards": np.arange(n, dtype=np.float32),
        "terminals": terminals,
        "timeouts": np.zeros(n, dtype=bool),
    }


def write_hdf5(path: Path, n: int = 6) -> Path:
    return writers.write_hdf5(path, flat_arrays(n))


@pytest.fixture
def places(tmp_path, monkeypatch):
    """Empty cache, D4RL and Minari folders, and an empty embedded folder, all under tmp_path."""
    folders = {name: tmp_path / name for name in ("embedded", "cache", "d4rl", "minari", "home")}
    monkeypatch.setenv("HOME", str(folders["home"]))
    monkeypatch.setenv("SB3_MODT_DATA", str(folders["cache"]))
    monkeypatch.setenv("D4RL_DATASET_DIR", str(folders["d4rl"]))
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(folders["minari"]))
    monkeypatch.setattr(registry, "EMBEDDED_DIR", folders["embedded"])
    return folders


def write_minari(dataset_id: str) -> None:
    episode = {
        "observations": np.zeros((4, 2), np.float32),
        "actions": np.zeros((3, 1), np.float32),
        "rewards": np.ones(3),
        "terminations": np.array([False, False, True]),
        "truncations": np.zeros(3, bool),
    }
    writers.write_minari(
        dataset_id,
        [episode],
        spaces.Box(-np.inf, np.inf, (2,), np.float32),
        spaces.Box(-1, 1, (1,), np.float32),
    )


def test_nothing_is_listed_and_nothing_created_where_there_is_nothing(places):
    assert list_datasets() == []
    assert not any(folder.exists() for folder in places.values())


def test_every_source_is_listed_with_its_size_and_loads_by_its_listed_name(places):
    storage = pytest.importorskip("sb3_modt.data.storage")
    arrays = flat_arrays()
    arrays["next_observations"] = np.roll(arrays["observations"], -1, axis=0)
    storage.save_dataset(places["embedded"] / "toy-mini", arrays, {"name": "toy-mini"})
    storage.save_dataset(places["cache"] / "hopper" / "collected", arrays, {"name": "collected"})
    write_hdf5(places["cache"] / "loose.hdf5")
    write_hdf5(places["d4rl"] / "hopper_medium_replay-v2.hdf5")
    write_hdf5(places["home"] / ".d4rl" / "datasets" / "pen-human-v1.hdf5")
    write_minari("test/toy/small-v0")

    found = {info.name: info for info in list_datasets()}
    assert {name: info.source for name, info in found.items()} == {
        "toy-mini": "embedded",
        "hopper/collected": "cache",
        "loose": "cache",
        "d4rl:hopper-medium-replay-v2": "d4rl",
        "d4rl:pen-human-v1": "d4rl",
        "minari:test/toy/small-v0": "minari",
    }
    card = places["embedded"] / "toy-mini.json"
    assert found["toy-mini"].size_bytes == card.stat().st_size + card.with_suffix(".npz").stat().st_size
    assert found["toy-mini"].transitions == 6
    storage.save_concatenation_card(places["embedded"] / "both", [card, card], {"name": "both"})
    both = {info.name: info for info in list_datasets(("embedded",))}["both"]
    assert both.size_bytes == (places["embedded"] / "both.json").stat().st_size + 2 * found["toy-mini"].size_bytes
    assert load_dataset("both").num_transitions == 12
    assert found["loose"].size_bytes == (places["cache"] / "loose.hdf5").stat().st_size
    assert found["minari:test/toy/small-v0"].transitions == 3
    assert found["d4rl:hopper-medium-replay-v2"].transitions == 6
    assert all(info.size_bytes > 0 for info in found.values())
    for name in found:
        assert load_dataset(name).num_transitions == (3 if name.startswith("minari:") else 6), name


def test_a_card_saved_again_is_listed_with_its_new_contents(places):
    """Cards are parsed once per version of the file: a dataset saved again under its name, or its card
    removed, is listed as it is now."""
    storage = pytest.importorskip("sb3_modt.data.storage")
    arrays = flat_arrays()
    arrays["next_observations"] = np.roll(arrays["observations"], -1, axis=0)
    storage.save_dataset(places["cache"] / "again", arrays, {"name": "again"})
    assert {i.name: i.transitions for i in list_datasets(("cache",))} == {"again": 6}
    longer = {key: np.concatenate([value, value]) for key, value in arrays.items()}
    storage.save_dataset(places["cache"] / "again", longer, {"name": "again"})
    assert {i.name: i.transitions for i in list_datasets(("cache",))} == {"again": 12}
    (places["cache"] / "again.json").write_text("{}")  # no longer a card: its data file is listed instead
    assert {i.name: i.transitions for i in list_datasets(("cache",))} == {"again": None}


def test_bare_names_resolve_to_d4rl_and_minari(places):
    write_hdf5(places["d4rl"] / "walker2d_medium-v2.hdf5")
    write_minari("test/toy/small-v0")
    assert registry.resolve("walker2d-medium-v2") == "d4rl:walker2d-medium-v2"
    assert load_dataset("walker2d-medium-v2").name == "walker2d-medium-v2"
    assert registry.resolve("test/toy/small-v0") == "minari:test/toy/small-v0"
    assert load_dataset("test/toy/small").num_episodes == 1


def test_embedded_wins_over_cache_and_prefixes_pick_one(places):
    write_hdf5(places["embedded"] / "same.hdf5", n=6)
    write_hdf5(places["cache"] / "same.hdf5", n=8)
    assert load_dataset("same").num_transitions == 6
    assert load_dataset("cache:same").num_transitions == 8
    assert load_dataset("embedded:same").num_transitions == 6


def test_unknown_name_lists_what_is_available_and_where_it_looked(places):
    write_hdf5(places["d4rl"] / "hopper_medium-v2.hdf5")
    with pytest.raises(DatasetNotFoundError) as info:
        load_dataset("hopper-expert-mini")
    message = str(info.value)
    assert "'hopper-expert-mini': no such file and no dataset of that name" in message
    assert "d4rl:hopper-medium-v2" in message
    assert str(places["cache"]) in message and str(places["minari"]) in message


def test_shipped_datasets_are_listed_and_load():
    shipped = [info for info in list_datasets(sources=("embedded",))]
    if not shipped:
        pytest.skip("no embedded datasets in this checkout")
    for info in shipped:
        assert info.source == "embedded" and info.size_bytes > 0
        assert load_dataset(info.name).num_transitions > 0


def test_cli_prints_the_table_and_a_summary(places, capsys):
    write_hdf5(places["d4rl"] / "hopper_medium-v2.hdf5")
    write_hdf5(places["cache"] / "mine.hdf5")
    assert cli_main(["datasets"]) == 0
    out = capsys.readouterr().out
    header, *rows = out.split("\n\n")[0].splitlines()
    assert header.split() == ["NAME", "SOURCE", "SIZE", "TRANSITIONS", "PATH"]
    assert [row.split()[:2] for row in rows] == [["mine", "cache"], ["d4rl:hopper-medium-v2", "d4rl"]]
    assert "Searched embedded:" in out

    assert cli_main(["datasets", "--source", "d4rl"]) == 0
    assert "mine" not in capsys.readouterr().out

    assert cli_main(["datasets", "d4rl:hopper-medium-v2"]) == 0
    out = capsys.readouterr().out
    assert "episodes" in out and "return_mean" in out and "normalized_mean" in out

    assert cli_main(["datasets", "nothing-here"]) == 1
    assert "no dataset of that name" in capsys.readouterr().err


def test_sizes_read_for_humans():
    info = registry.DatasetInfo("x", "cache", Path("x"), 1_234_567)
    assert info.size == "1.2 MB"
    assert registry.DatasetInfo("x", "cache", Path("x"), 999).size == "999 B"

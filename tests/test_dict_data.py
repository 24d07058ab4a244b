"""Dict observations in the data files: the package format stores each key in its dtype, and the Minari loader reads
Minari's MiniGrid layout (one array per key per episode), refusing the Text mission unless it is dropped."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from gymnasium import spaces
from writers import write_minari

from sb3_modt.common.save_util import space_to_json
from sb3_modt.data import load_dataset
from sb3_modt.data.sources import DatasetError
from sb3_modt.data.storage import load_arrays, load_package_dataset, save_concatenation_card, save_dataset

SPACE = spaces.Dict({"direction": spaces.Discrete(4), "image": spaces.Box(0, 255, (7, 7, 3), np.uint8)})
WITH_MISSION = spaces.Dict({**SPACE.spaces, "mission": spaces.Text(max_length=64)})
LENGTHS = (5, 3, 4)  # steps per episode; the last one is cut off (neither flag)


def episodes(seed: int = 0) -> list[dict[str, np.ndarray]]:
    """Episodes with one observation more than their steps, as Minari stores them."""
    rng = np.random.default_rng(seed)
    out = []
    for index, steps in enumerate(LENGTHS):
        out.append(
            {
                "image": rng.integers(0, 11, (steps + 1, 7, 7, 3), dtype=np.uint8),
                "direction": rng.integers(0, 4, steps + 1),
                "actions": rng.integers(0, 7, steps),
                "rewards": rng.random(steps).astype(np.float32),
                "terminated": index == 0,
            }
        )
    return out


def flat(parts: list[dict[str, np.ndarray]]) -> dict[str, object]:
    """D4RL-style flat arrays of ``parts``: episodes back to back, Dict observations key by key."""
    observations = {key: np.concatenate([e[key][:-1] for e in parts]) for key in ("direction", "image")}
    following = {key: np.concatenate([e[key][1:] for e in parts]) for key in ("direction", "image")}
    terminals = np.concatenate(
        [np.eye(1, len(e["rewards"]), len(e["rewards"]) - 1)[0] * e["terminated"] for e in parts]
    )
    timeouts = np.zeros(len(terminals), dtype=bool)
    timeouts[np.cumsum(LENGTHS)[1] - 1] = True
    return {
        "observations": observations,
        "next_observations": following,
        "actions": np.concatenate([e["actions"] for e in parts]),
        "rewards": np.concatenate([e["rewards"] for e in parts]),
        "terminals": terminals.astype(bool),
        "timeouts": timeouts,
    }


def card() -> dict[str, object]:
    return {"env_id": "toy", "observation_space": space_to_json(SPACE), "action_space": {"type": "Discrete", "n": 7}}


# ---------------------------------------------------------------------- the package format
def test_dict_observations_are_stored_key_by_key_in_their_dtype(tmp_path: Path) -> None:
    arrays = flat(episodes())
    path = save_dataset(tmp_path / "toy", arrays, card())
    with np.load(path.with_suffix(".npz")) as archive:
        stored = {key: archive[key] for key in archive.files}
    assert stored["observations.image"].dtype == np.uint8 and stored["observations.image"].shape == (12, 7, 7, 3)
    assert stored["observations.direction"].dtype == np.int64 and "observations" not in stored
    assert stored["final_next_observations.image"].shape == (3, 7, 7, 3)
    written = json.loads(path.read_text())
    assert written["format_version"] == 2 and written["n_episodes"] == 3 and "observation_dim" not in written
    loaded, _ = load_arrays(path)
    for key in ("observations", "next_observations"):
        for name in ("direction", "image"):
            np.testing.assert_array_equal(loaded[key][name], arrays[key][name])  # type: ignore[index]
    dataset = load_package_dataset(path)
    assert dataset.observation_space == SPACE and dataset.num_episodes == 3
    assert dataset.episode_lengths.tolist() == list(LENGTHS)


def test_a_concatenation_card_of_dict_datasets_joins_each_key(tmp_path: Path) -> None:
    first = save_dataset(tmp_path / "a", flat(episodes(0)), card())
    second = save_dataset(tmp_path / "b", flat(episodes(1)), card())
    both = save_concatenation_card(tmp_path / "ab", [first, second], card())
    arrays, _ = load_arrays(both)
    assert arrays["observations"]["image"].shape == (24, 7, 7, 3)
    assert load_package_dataset(both).num_episodes == 6  # a's cut-off last episode ends before b's first


def test_a_dict_dataset_without_its_space_or_with_a_wrong_key_is_refused(tmp_path: Path) -> None:
    arrays = flat(episodes())
    with pytest.raises(ValueError, match="Dict observations need the card's observation_space"):
        save_dataset(tmp_path / "x", arrays, {"action_space": {"type": "Discrete", "n": 7}})
    wrong = {**arrays, "observations": {"image": arrays["observations"]["image"]}}  # type: ignore[index]
    with pytest.raises(ValueError, match=r"observations must be a dict with the keys \['direction', 'image'\]"):
        save_dataset(tmp_path / "x", wrong, card())


def test_a_dict_data_file_that_does_not_match_its_card_is_refused(tmp_path: Path) -> None:
    path = save_dataset(tmp_path / "toy", flat(episodes()), card())
    with np.load(path.with_suffix(".npz")) as archive:
        stored = {key: archive[key] for key in archive.files}
    stored["observations.image"][0, 0, 0, 0] += 1
    np.savez_compressed(path.with_suffix(".npz"), **stored)
    with pytest.raises(ValueError, match="data_sha256 differs"):
        load_arrays(path)
    del stored["observations.direction"]
    np.savez_compressed(path.with_suffix(".npz"), **stored)
    with pytest.raises(ValueError, match=r"missing arrays \['observations.direction'\]"):
        load_arrays(path)


# ---------------------------------------------------------------------- Minari's MiniGrid layout
def minari_episodes(with_mission: bool) -> list[dict[str, object]]:
    out = []
    for episode in episodes():
        steps = len(episode["rewards"])
        observations: dict[str, object] = {"direction": episode["direction"], "image": episode["image"]}
        if with_mission:
            observations["mission"] = ["use the key to open the door and then get to the goal"] * (steps + 1)
        terminations = np.zeros(steps, dtype=bool)
        terminations[-1] = bool(episode["terminated"])
        out.append(
            {
                "observations": observations,
                "actions": episode["actions"],
                "rewards": episode["rewards"],
                "terminations": terminations,
                "truncations": ~terminations & (np.arange(steps) == steps - 1),
            }
        )
    return out


def test_minari_dict_observations_load_key_by_key(minari_dir: Path) -> None:
    write_minari("test/minigrid/dict-v0", minari_episodes(False), SPACE, spaces.Discrete(7))
    dataset = load_dataset("minari:test/minigrid/dict-v0")
    assert dataset.observation_space == SPACE and dataset.action_space == spaces.Discrete(7)
    assert dataset.observations["image"].dtype == np.uint8 and dataset.observations["image"].shape == (12, 7, 7, 3)
    expected = flat(episodes())
    for key in ("direction", "image"):
        np.testing.assert_array_equal(dataset.observations[key], expected["observations"][key])  # type: ignore[index]
        np.testing.assert_array_equal(dataset.next_observations[key], expected["next_observations"][key])  # type: ignore[index]
    assert dataset.episode_lengths.tolist() == list(LENGTHS) and dataset.terminated.tolist() == [True, False, False]


def test_minari_text_mission_is_refused_naming_the_key_unless_dropped(minari_dir: Path) -> None:
    write_minari("test/minigrid/mission-v0", minari_episodes(True), WITH_MISSION, spaces.Discrete(7))
    with pytest.raises(
        DatasetError, match=r"metadata.json: observation key 'mission' is Text.*drop_keys=\['mission'\]"
    ):
        load_dataset("minari:test/minigrid/mission-v0")
    dataset = load_dataset("minari:test/minigrid/mission-v0", drop_keys=["mission"])
    assert dataset.observation_space == SPACE and dataset.num_transitions == sum(LENGTHS)
    assert dataset.metadata["dropped_observation_keys"] == ["mission"]
    with pytest.raises(DatasetError, match=r"drop_keys names \['goal'\], not keys"):
        load_dataset("minari:test/minigrid/mission-v0", drop_keys=["goal"])
    with pytest.raises(TypeError, match="drop_keys applies to Minari datasets only"):
        load_dataset(flat(episodes()), drop_keys=["mission"])


def test_a_dropped_minigrid_mission_evaluates_in_the_env_without_it() -> None:
    from sb3_modt.data.sources.minari_datasets import _env_id

    assert _env_id("MiniGrid-DoorKey-5x5-v0", ("mission",)) == "sb3_modt.envs:MiniGrid-DoorKey-5x5-NoMission-v0"
    assert _env_id("MiniGrid-DoorKey-5x5-v0", ()) == "MiniGrid-DoorKey-5x5-v0"

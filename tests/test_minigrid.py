"""MiniGrid (Dict observations: a 7x7x3 uint8 view and a Discrete(4) direction; Discrete(7) actions): the env without
its mission, D4RL-style collection with PPO's MultiInputPolicy, and the shipped minigrid-doorkey-5x5 datasets, on
which MODT, DT, ODTO and BC train, evaluate, save, load and export to ONNX."""

from __future__ import annotations

import json
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from conftest import TINY_COLLECT, collect_levels, interrupted_then_resumed
from gymnasium import spaces

from sb3_modt import BC, DT, MODT, MOTRDT, ODTO
from sb3_modt.common.extractors import MinAtarCNN, MultiInputExtractor
from sb3_modt.data import load_dataset
from sb3_modt.data.collect import collect, replay_transitions, rollout
from sb3_modt.data.collect.behaviour import _TrainingRun
from sb3_modt.data.storage import EMBEDDED_DIR, load_arrays
from sb3_modt.deploy import OnnxPolicy, export_onnx
from sb3_modt.envs import DropMission, env_spec, is_registered
from sb3_modt.evaluation import evaluate

pytest.importorskip("minigrid")  # pip install 'sb3-modt[minigrid]' (in the tests extra)

ENV = "sb3_modt.envs:MiniGrid-DoorKey-5x5-NoMission-v0"
SPACE = spaces.Dict({"direction": spaces.Discrete(4), "image": spaces.Box(0, 255, (7, 7, 3), np.uint8)})
LEVELS = ("medium", "medium-replay", "expert", "medium-expert")
NAMES = tuple(f"minigrid-doorkey-5x5-{level}-mini" for level in LEVELS)
MAX_BYTES = 2_000_000  # of the 20 MB issue 32 allows for all its new data
SMALL_CNN = {"policy_kwargs": {"features_extractor_kwargs": {"cnn_output_dim": 16}}}
TINY = {**TINY_COLLECT, "n_envs": 4, "algo_kwargs": {"n_steps": 64, **SMALL_CNN}}


def _run(work: Path) -> _TrainingRun:
    return _TrainingRun(ENV, "ppo", 0, work, eval_freq=512, eval_episodes=2, n_envs=4, algo_kwargs=TINY["algo_kwargs"])  # type: ignore[arg-type]


def _card(name: str) -> dict:
    return json.loads((EMBEDDED_DIR / f"{name}.json").read_text())


# ---------------------------------------------------------------------- the env
def test_the_registered_env_is_minigrid_without_its_mission() -> None:
    env = gym.make(ENV)
    assert env.observation_space == SPACE and env.action_space == spaces.Discrete(7)
    observation, _ = env.reset(seed=0)
    assert sorted(observation) == ["direction", "image"] and observation["image"].dtype == np.uint8
    assert is_registered(ENV) and env_spec(ENV).id == "MiniGrid-DoorKey-5x5-NoMission-v0"
    assert not is_registered("no_such_module:MiniGrid-DoorKey-5x5-NoMission-v0")
    with pytest.raises(ValueError, match="DropMission: expected a Dict observation space with a 'mission' key"):
        DropMission(env)


# ---------------------------------------------------------------------- collection
@pytest.fixture(scope="module")
def tiny(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    return collect_levels(tmp_path_factory, "collect_minigrid", ENV, LEVELS, **TINY)


@pytest.mark.parametrize("level", LEVELS)
def test_each_collected_level_keeps_the_dict_observations_key_by_key(tiny: dict[str, Path], level: str) -> None:
    dataset = load_dataset(str(tiny[level]))
    _, card = load_arrays(tiny[level])
    assert card["format_version"] == 2 and card["observation_space"]["type"] == "Dict"
    assert card["env_id"] == ENV and "minigrid" in card["versions"]
    assert dataset.observation_space == SPACE and dataset.action_space == spaces.Discrete(7)
    image, direction = dataset.observations["image"], dataset.observations["direction"]  # type: ignore[index]
    assert image.dtype == np.uint8 and image.shape[1:] == (7, 7, 3) and is_minigrid_view(image)
    assert direction.dtype == np.int64 and set(np.unique(direction)) <= {0, 1, 2, 3}
    inside = np.ones(dataset.num_transitions, dtype=bool)
    inside[dataset.episode_ends - 1] = False
    rows = np.flatnonzero(inside)
    for key in ("image", "direction"):
        np.testing.assert_array_equal(dataset.next_observations[key][rows], dataset.observations[key][rows + 1])  # type: ignore[index]


def test_the_collected_observations_are_the_env_s_own(tiny: dict[str, Path]) -> None:
    """The first episode of a policy level starts from the env's reset with the level's seed: its first view matches."""
    dataset = load_dataset(str(tiny["medium-replay"]))
    medium_step = json.loads(tiny["medium-replay"].read_text())["behaviour_policy"]["medium"]["checkpoint_step"]
    replay = replay_transitions(_run(tiny["work"]), medium_step)
    assert (
        replay["observations"].dtype == np.float32 and replay["observations"].shape[1] == 1 + 7 * 7 * 3
    )  # packed: the direction, then the view
    arrays = rollout(ENV, 20, seed=5, progress=False)
    env = gym.make(ENV)
    first, _ = env.reset(seed=5)
    assert arrays["observations"][0][0] == first["direction"]  # packed rows: direction first (the space's order)
    np.testing.assert_array_equal(arrays["observations"][0][1:].reshape(7, 7, 3), first["image"])
    assert dataset.num_transitions > 0


def test_the_training_replay_keeps_the_env_s_channel_last_view(tiny: dict[str, Path]) -> None:
    """SB3 gives PPO the view channel-first (VecTransposeImage); medium-replay records what the env returned: the
    first recorded step of each training env is that env's reset view (make_vec_env seeds env i with seed + i)."""
    run = _run(tiny["work"])
    with np.load(run.dir / run.checkpoints[0]["transitions"]) as archive:
        first = archive["observations"][0]  # (n_envs, packed dim) at the first step
    for index in range(len(first)):
        view, _ = gym.make(ENV).reset(seed=index)
        assert first[index][0] == view["direction"]
        np.testing.assert_array_equal(first[index][1:].reshape(7, 7, 3), view["image"])


def is_minigrid_view(image: np.ndarray) -> bool:
    """MiniGrid's encoding, channel last: object index 0..10, colour index 0..5, state 0..2."""
    return bool(image[..., 0].max() <= 10 and image[..., 1].max() <= 5 and image[..., 2].max() <= 2)


def test_interrupted_training_resumes_from_its_last_checkpoint(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    resumed, _, _ = interrupted_then_resumed(lambda: _run(tmp_path), monkeypatch)  # the MultiInputPolicy one loads
    replay = replay_transitions(resumed, 2048)
    assert len(replay["rewards"]) == 2048 and replay["observations"].shape == (2048, 1 + 7 * 7 * 3)


def test_collecting_minigrid_with_its_text_mission_is_refused_naming_the_key(tmp_path: Path) -> None:
    with pytest.raises(
        ValueError, match=r"observation key 'mission' is a MissionSpace space, which has no array layout.*DropMission"
    ):
        collect("MiniGrid-DoorKey-5x5-v0", "medium", out=tmp_path, work_dir=tmp_path / "work", **TINY)  # type: ignore[arg-type]
    assert not (tmp_path / "work").exists()


def test_the_collector_s_ppo_sees_the_view_through_the_small_cnn(tiny: dict[str, Path]) -> None:
    run = _run(tiny["work"])
    model = run.load_model(run.checkpoints[-1])
    extractor = model.policy.features_extractor
    assert isinstance(extractor, MultiInputExtractor) and isinstance(extractor.extractors["image"], MinAtarCNN)


@pytest.mark.filterwarnings("ignore::UserWarning")  # minari warns about every unset author/description field
def test_minari_export_round_trips_the_dict_observations(tiny: dict[str, Path], minari_dir: Path) -> None:
    from sb3_modt.data.collect import export_minari

    dataset_id = export_minari(tiny["medium"], "sb3-modt/minigrid/medium-tiny-v0")
    ours, theirs = load_dataset(str(tiny["medium"])), load_dataset(f"minari:{dataset_id}")
    assert theirs.env_id == ENV and theirs.observation_space == SPACE  # evaluates in the env without the mission
    assert theirs.episode_lengths.tolist() == ours.episode_lengths.tolist()
    for key in ("image", "direction"):
        np.testing.assert_array_equal(theirs.observations[key], ours.observations[key])  # type: ignore[index]
    np.testing.assert_array_equal(theirs.actions, ours.actions)


def test_cli_refuses_minigrid_with_its_mission_in_one_error_line(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    from sb3_modt.cli import main

    assert (
        main(["collect", "--env", "MiniGrid-DoorKey-5x5-v0", "--algo", "ppo", "--out", str(tmp_path), "--no-progress"])
        == 2
    )
    err = capsys.readouterr().err
    assert err.startswith("sb3-modt collect: error: --env: MiniGrid-DoorKey-5x5-v0: the observation key 'mission'")
    assert len(err.strip().splitlines()) == 1


# ---------------------------------------------------------------------- the shipped data
def test_the_minigrid_datasets_are_shipped_in_well_under_a_few_megabytes() -> None:
    files = [path for path in EMBEDDED_DIR.glob("minigrid-*") if path.suffix in (".npz", ".json")]
    assert {f"{name}.json" for name in NAMES} <= {path.name for path in files}
    assert not (EMBEDDED_DIR / "minigrid-doorkey-5x5-medium-expert-mini.npz").exists()  # the parts, stored once
    assert sum(path.stat().st_size for path in files) <= MAX_BYTES


@pytest.mark.parametrize("name", NAMES)
def test_each_loads_by_name_as_its_card_says(name: str) -> None:
    dataset = load_dataset(name)  # through the registry; the card's data hash is checked on load
    card = _card(name)
    assert dataset.name == name and dataset.env_id == card["env_id"] == ENV
    assert dataset.observation_space == SPACE and dataset.action_space == spaces.Discrete(7)
    assert is_minigrid_view(dataset.observations["image"])  # type: ignore[index]
    assert dataset.num_transitions == card["n_transitions"] and dataset.num_episodes == card["n_episodes"]
    assert float(dataset.episode_returns.mean()) == pytest.approx(card["return_mean"], rel=1e-5)
    assert dataset.ref_min_score is None and dataset.ref_max_score is None  # no D4RL scores for MiniGrid
    assert card["command"].startswith(f"sb3-modt collect --env {ENV}") and "--algo ppo " in card["command"]
    assert "mission" in card["note"] and {"minigrid", "gymnasium", "stable_baselines3"} <= set(card["versions"])
    # MiniGrid's raw returns: 1 - 0.9 * steps / max_steps at the goal, else 0
    assert 0.0 <= dataset.episode_returns.min() and dataset.episode_returns.max() < 1.0


@pytest.mark.parametrize("level", ["medium", "expert"])
def test_replaying_a_shipped_level_s_actions_gives_back_its_observations_and_rewards(level: str) -> None:
    """A policy level is one env rolled out from the reset with the level's seed: the env, fed the stored actions,
    shows the stored views and directions and pays the stored rewards (the first 1,000 steps)."""
    from sb3_modt.data.collect.collection import _level_seed

    dataset = load_dataset(f"minigrid-doorkey-5x5-{level}-mini")
    env = gym.make(ENV)
    observation, _ = env.reset(seed=_level_seed(0, level))
    for t in range(1000):
        np.testing.assert_array_equal(observation["image"], dataset.observations["image"][t])  # type: ignore[index]
        assert observation["direction"] == dataset.observations["direction"][t]  # type: ignore[index]
        observation, reward, terminated, truncated, _ = env.step(int(dataset.actions[t]))
        assert reward == pytest.approx(float(dataset.rewards[t]), abs=1e-6)
        if terminated or truncated:
            observation, _ = env.reset()


# ---------------------------------------------------------------------- training on it
def _make(cls: type, name: str = "minigrid-doorkey-5x5-medium-mini") -> MODT | BC:
    dataset = load_dataset(name)
    if cls is BC:
        return BC("MultiInputPolicy", dataset=dataset, batch_size=16, seed=0,
                  policy_kwargs={"net_arch": [16], "features_extractor_kwargs": {"cnn_output_dim": 16}})  # fmt: skip
    policy_kwargs = {"embed_dim": 16, "n_layer": 1, "n_head": 1, "dropout": 0.0,
                     "features_extractor_kwargs": {"cnn_output_dim": 16}}  # fmt: skip
    return cls(  # type: ignore[no-any-return]
        "MultiInputPolicy", dataset=dataset, batch_size=16, context_len=4, warmup_steps=2, seed=0,
        target_return=1.0, policy_kwargs=policy_kwargs, grad_norm_interval=0,
    )  # fmt: skip


def _actions(policy: object, observations: dict[str, np.ndarray], steps: int = 5) -> list[np.ndarray]:
    """The actions ``policy`` takes on ``steps`` batches of two observations, its context carried."""
    taken, state = [], None
    for i in range(steps):
        batch = {key: value[2 * i : 2 * i + 2] for key, value in observations.items()}
        actions, state = policy.predict(batch, state=state, reward=np.zeros(2))  # type: ignore[attr-defined]
        taken.append(actions)
    return taken


@pytest.mark.parametrize("cls", [MODT, DT, ODTO, BC], ids=lambda cls: cls.__name__)
def test_a_few_updates_on_the_shipped_data_train_evaluate_save_load_and_export(cls: type, tmp_path: Path) -> None:
    th.set_num_threads(1)
    model = _make(cls)
    assert isinstance(model.policy.features_extractor, MultiInputExtractor)
    model.learn(3)
    result = evaluate(model, ENV, n_episodes=1, seed=0)
    assert len(result.returns) == 1 and 0.0 <= float(result.returns[0]) < 1.0
    model.save(tmp_path / "minigrid.zip")
    loaded = cls.load(tmp_path / "minigrid.zip")
    exported = OnnxPolicy(export_onnx(model, tmp_path / "minigrid.onnx"))
    data = load_dataset("minigrid-doorkey-5x5-expert-mini")
    observations = {key: value[:10] for key, value in data.observations.items()}  # type: ignore[union-attr]
    expected = _actions(model, observations)
    assert all(a.dtype == np.int64 and set(a.tolist()) <= set(range(7)) for a in expected)
    for other in (loaded, exported):
        for ours, theirs in zip(expected, _actions(other, observations), strict=True):
            np.testing.assert_array_equal(ours, theirs)  # integers equal


def test_motrdt_refuses_the_shipped_minigrid_data_saying_why() -> None:
    with pytest.raises(ValueError, match=r"MO-TRDT's action regions .* use MODT for discrete actions"):
        MOTRDT("MultiInputPolicy", dataset=load_dataset("minigrid-doorkey-5x5-medium-mini"))


def test_the_zoo_trains_modt_on_the_shipped_minigrid_data_and_evaluates_it(tmp_path: Path) -> None:
    from sb3_modt.cli import main

    th.set_num_threads(1)
    name = "minigrid-doorkey-5x5-medium-mini"
    tiny = ["-params", 'policy_kwargs:"dict(embed_dim=16,n_layer=1,n_head=1,dropout=0.0)"', "batch_size:8"]
    argv = ["train", "--algo", "modt", "--dataset", name, "-f", str(tmp_path), "-n", "3", "--seed", "0"]
    argv += ["--eval-freq", "3", "--eval-episodes", "1", "--verbose", "0", *tiny, "context_len:4", "warmup_steps:2"]
    assert main(argv) == 0
    model = MODT.load(tmp_path / "modt" / f"{name}_1" / f"{name}.zip")
    assert model.observation_space == SPACE and model.env_id == ENV

"""Image and Dict observations: Atari-, MinAtar- and MiniGrid-sized frames through SB3's features extractors."""

from __future__ import annotations

import pathlib

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from gymnasium import spaces
from stable_baselines3.common.torch_layers import CombinedExtractor, NatureCNN
from stable_baselines3.common.vec_env import DummyVecEnv, VecTransposeImage

from sb3_modt import BC, DT, IQL, MODT, MOTRDT, ODTO
from sb3_modt.common.extractors import MinAtarCNN
from sb3_modt.data import TrajectoryDataset
from sb3_modt.deploy import OnnxPolicy, export_onnx
from sb3_modt.evaluation import evaluate

TINY = {"embed_dim": 16, "n_layer": 1, "n_head": 1, "dropout": 0.0}
ATARI = spaces.Box(0, 255, (84, 84, 4), np.uint8)
MINATAR = spaces.Box(0, 1, (10, 10, 4), dtype=bool)  # MinAtar's own frames: bool, channel-last
MINIGRID = spaces.Dict({"image": spaces.Box(0, 255, (7, 7, 3), np.uint8), "direction": spaces.Discrete(4)})
ACTIONS = spaces.Discrete(6)
LENGTH = 6  # steps per episode


def frames(space: spaces.Space, n: int, seed: int = 0) -> np.ndarray | dict[str, np.ndarray]:
    """``n`` observations of ``space`` (MiniGrid's image holds object indices 0..10, as MiniGrid's does)."""
    rng = np.random.default_rng(seed)
    if isinstance(space, spaces.Dict):
        return {"image": rng.integers(0, 11, (n, 7, 7, 3), dtype=np.uint8), "direction": rng.integers(0, 4, n)}
    if space.dtype == bool:
        return rng.random((n, *space.shape)) < 0.3
    return rng.integers(0, 256, (n, *space.shape), dtype=np.uint8)


def dataset(space: spaces.Space, n_episodes: int = 3, action_space: spaces.Space = ACTIONS) -> TrajectoryDataset:
    n = n_episodes * LENGTH
    terminals = np.zeros(n, dtype=bool)
    terminals[LENGTH - 1 :: LENGTH] = True
    rng = np.random.default_rng(1)
    actions = rng.integers(0, 6, n) if isinstance(action_space, spaces.Discrete) else rng.uniform(-1, 1, (n, 2))
    return TrajectoryDataset.from_arrays(
        frames(space, n), actions, np.ones(n, np.float32), terminals, observation_space=space,
        action_space=action_space, name="toy-frames",
    )  # fmt: skip


def make(cls: type, data: TrajectoryDataset, policy: str = "TransformerPolicy", **kwargs: object) -> MODT | BC:
    extractor = kwargs.pop("extractor", {})
    if cls is BC:
        return BC(policy if policy != "TransformerPolicy" else "MlpPolicy", dataset=data, batch_size=4, seed=0,
                  policy_kwargs={"net_arch": [16], **extractor})  # type: ignore[dict-item]  # fmt: skip
    settings = dict(batch_size=4, context_len=3, warmup_steps=2, seed=0, target_return=6.0, grad_norm_interval=0)
    return cls(policy, dataset=data, policy_kwargs={**TINY, **extractor}, **{**settings, **kwargs})  # type: ignore[no-any-return]


class FrameEnv(gym.Env):
    """Episodes of ``LENGTH`` random observations of ``observation_space``; reward 1 for action 0."""

    def __init__(self, observation_space: spaces.Space, action_space: spaces.Space = ACTIONS) -> None:
        self.observation_space, self.action_space = observation_space, action_space
        self.steps = 0

    def reset(self, seed: int | None = None, options: dict | None = None) -> tuple[object, dict]:
        super().reset(seed=seed)
        self.observation_space.seed(seed)
        self.steps = 0
        return self.observation_space.sample(), {}

    def step(self, action: object) -> tuple[object, float, bool, bool, dict]:
        self.steps += 1
        return self.observation_space.sample(), float(np.all(action == 0)), self.steps >= LENGTH, False, {}


def vec_env(space: spaces.Space, n_envs: int = 2) -> DummyVecEnv:
    env = DummyVecEnv([lambda: FrameEnv(space) for _ in range(n_envs)])
    env.seed(0)
    return env


def rollout(policy: object, observations: object, steps: int = 4) -> list[np.ndarray]:
    """The actions ``policy`` takes on ``steps`` batches of observations (rows i..i+2), its context carried."""
    taken, state = [], None
    for i in range(steps):
        rows = slice(i, i + 2)
        batch = {k: v[rows] for k, v in observations.items()} if isinstance(observations, dict) else observations[rows]  # type: ignore[attr-defined,index]
        actions, state = policy.predict(batch, state=state, reward=np.ones(2))  # type: ignore[attr-defined]
        taken.append(actions)
    return taken


@pytest.fixture(scope="module")
def atari(tmp_path_factory: pytest.TempPathFactory) -> tuple[MODT, pathlib.Path]:
    """An Atari-sized MO-DT (84 x 84 x 4 uint8 frames, Discrete(6)) trained 2 updates, and its saved file."""
    model = make(MODT, dataset(ATARI), "CnnPolicy", extractor={"features_extractor_kwargs": {"features_dim": 16}})
    model.learn(2)
    path = tmp_path_factory.mktemp("atari") / "atari.zip"
    model.save(path)
    return model, path  # type: ignore[return-value]


# ---------------------------------------------------------------------- the data
def test_frames_are_stored_and_gathered_in_their_dtype_padded_with_zeros() -> None:
    data = dataset(ATARI)
    assert data.observations.dtype == np.uint8 and data.observations.shape == (18, 84, 84, 4)  # type: ignore[union-attr]
    assert data.state_mean is None  # no normalization of frames: SB3's scaling, in the network
    from sb3_modt.data.dataset import WindowSampler

    batch = WindowSampler(data, context_len=LENGTH + 2, seed=0).sample(4)
    assert batch.observations.dtype == np.uint8 and batch.observations.shape == (4, LENGTH + 2, 84, 84, 4)  # type: ignore[union-attr]
    assert not batch.observations[~batch.mask].any()  # type: ignore[index,union-attr]
    first = np.flatnonzero(batch.mask[0])[:-1]  # s_{t+1} is the next step's frame inside an episode
    np.testing.assert_array_equal(batch.next_observations[0, first], batch.observations[0, first + 1])  # type: ignore[index]


def test_a_dict_dataset_stores_each_key_and_refuses_a_mission_string() -> None:
    data = dataset(MINIGRID)
    assert set(data.observations) == {"image", "direction"} and data.observations["direction"].dtype == np.int64  # type: ignore[index]
    with_mission = spaces.Dict({**MINIGRID.spaces, "mission": spaces.Text(16)})
    with pytest.raises(ValueError, match=r"observation_space: observation space .*Text.* is not supported"):
        TrajectoryDataset.from_arrays(
            {**frames(MINIGRID, 6), "mission": np.array(["go"] * 6)}, np.zeros(6, np.int64), np.ones(6), np.eye(6)[5],
            observation_space=with_mission,
        )  # fmt: skip


# ---------------------------------------------------------------------- Atari-sized: NatureCNN
def test_an_atari_sized_model_acts_with_nature_cnn(atari: tuple[MODT, pathlib.Path]) -> None:
    model, _ = atari
    assert type(model.policy.features_extractor) is NatureCNN
    actions, _ = model.predict(frames(ATARI, 2))
    assert actions.dtype == np.int64 and actions.shape == (2,) and all(ACTIONS.contains(a) for a in actions)


def test_an_atari_sized_model_loads_and_acts_the_same(atari: tuple[MODT, pathlib.Path]) -> None:
    model, path = atari
    observations = frames(ATARI, 6, seed=3)
    loaded = MODT.load(path)
    assert (
        type(loaded.policy.features_extractor) is NatureCNN and loaded.policy_class.__name__ == "TransformerCnnPolicy"
    )
    for ours, theirs in zip(rollout(model, observations), rollout(loaded, observations), strict=True):
        np.testing.assert_array_equal(ours, theirs)


def test_an_atari_sized_model_exports_a_graph_of_uint8_frames_that_acts_the_same(
    atari: tuple[MODT, pathlib.Path], tmp_path: pathlib.Path
) -> None:
    model, _ = atari
    exported = OnnxPolicy(export_onnx(model, tmp_path / "atari.onnx"))
    observations = exported.session.get_inputs()[0]
    assert observations.name == "observations" and observations.type == "tensor(uint8)"
    frames_in = frames(ATARI, 6, seed=4)
    for ours, theirs in zip(rollout(model, frames_in), rollout(exported, frames_in), strict=True):
        np.testing.assert_array_equal(ours, theirs)


def test_channel_first_frames_reach_a_channel_last_model_as_vec_transpose_image_gives_them(
    atari: tuple[MODT, pathlib.Path],
) -> None:
    model, _ = atari
    last = frames(ATARI, 2, seed=5)
    first = np.ascontiguousarray(np.moveaxis(last, 3, 1))  # (2, 4, 84, 84): SB3's VecTransposeImage layout
    np.testing.assert_array_equal(model.predict(last)[0], model.predict(first)[0])
    transposed = VecTransposeImage(vec_env(ATARI))
    model.set_env(transposed)  # spaces compared as SB3 images: the other channel order matches
    assert evaluate(model, transposed, n_episodes=2).lengths.tolist() == [LENGTH, LENGTH]


def test_evaluation_stacks_frames_as_vec_frame_stack_does() -> None:
    model = make(
        DT, dataset(ATARI, n_episodes=2), "CnnPolicy", extractor={"features_extractor_kwargs": {"features_dim": 8}}
    )
    single = spaces.Box(0, 255, (84, 84, 1), np.uint8)
    with pytest.raises(ValueError, match=r"4 stacked frames of the env's: pass frame_stack=4"):
        evaluate(model, vec_env(single), n_episodes=2)
    assert evaluate(model, vec_env(single), n_episodes=2, frame_stack=4).lengths.tolist() == [LENGTH, LENGTH]


# ---------------------------------------------------------------------- MinAtar-sized: the small CNN
@pytest.mark.parametrize("cls", [MODT, DT, ODTO, BC], ids=lambda c: c.__name__)
def test_a_minatar_sized_model_trains_saves_loads_exports_and_evaluates(cls: type, tmp_path: pathlib.Path) -> None:
    model = make(cls, dataset(MINATAR))
    assert type(model.policy.features_extractor) is MinAtarCNN  # 10 x 10 is too small for NatureCNN
    model.learn(2)
    model.save(tmp_path / "minatar.zip")
    loaded, exported = cls.load(tmp_path / "minatar.zip"), OnnxPolicy(export_onnx(model, tmp_path / "minatar.onnx"))
    observations = frames(MINATAR, 6, seed=2)
    expected = rollout(model, observations)
    for other in (loaded, exported):
        for ours, theirs in zip(expected, rollout(other, observations), strict=True):
            np.testing.assert_array_equal(ours, theirs)
    assert len(evaluate(model, vec_env(MINATAR), n_episodes=2).returns) == 2


def test_training_on_frames_resumes_exactly_after_save_and_load(tmp_path: pathlib.Path) -> None:
    straight = make(MODT, dataset(MINATAR)).learn(4)
    first = make(MODT, dataset(MINATAR)).learn(2)
    first.save(tmp_path / "half.zip")
    resumed = MODT.load(tmp_path / "half.zip", dataset=dataset(MINATAR)).learn(2, reset_num_timesteps=False)
    for name, tensor in straight.policy.state_dict().items():
        th.testing.assert_close(resumed.policy.state_dict()[name], tensor, rtol=0, atol=0, msg=name)


def test_motrdt_takes_frames_with_box_actions(tmp_path: pathlib.Path) -> None:
    model = make(MOTRDT, dataset(MINATAR, action_space=spaces.Box(-1, 1, (2,))))
    model.learn(2)
    exported = OnnxPolicy(export_onnx(model, tmp_path / "motrdt.onnx"))
    observations = frames(MINATAR, 6, seed=6)
    for ours, theirs in zip(rollout(model, observations), rollout(exported, observations), strict=True):
        np.testing.assert_allclose(ours, theirs, atol=1e-4)


def test_the_image_state_objective_falls_on_a_learnable_toy() -> None:
    """J_1 predicts the next frame's features: on frames where one lit pixel walks one step right per step,
    the next frame is known from the current one, and J_1 falls."""
    n, side = 16 * LENGTH, 10
    lit = np.zeros((n, side, side, 4), dtype=bool)
    for row in range(n):
        start = (row // LENGTH) % side
        lit[row, start, (start + row % LENGTH) % side, 0] = True
    terminals = np.zeros(n, dtype=bool)
    terminals[LENGTH - 1 :: LENGTH] = True
    data = TrajectoryDataset.from_arrays(lit, np.zeros(n, np.int64), np.ones(n), terminals, observation_space=MINATAR,
                                         action_space=spaces.Discrete(2))  # fmt: skip
    model = make(MODT, data, batch_size=16, learning_rate=3e-3, loss_weights=(0.1, 0.8, 0.1), warmup_steps=5)
    losses = [model.train(1)["state_nll"] for _ in range(60)]
    assert np.mean(losses[-10:]) < np.mean(losses[:10]) - 0.1


# ---------------------------------------------------------------------- Dict: MiniGrid's layout
@pytest.mark.parametrize("cls", [MODT, BC], ids=lambda c: c.__name__)
def test_a_minigrid_sized_dict_model_trains_saves_loads_exports_and_evaluates(
    cls: type, tmp_path: pathlib.Path
) -> None:
    model = make(cls, dataset(MINIGRID), "MultiInputPolicy")
    extractor = model.policy.features_extractor
    assert isinstance(extractor, CombinedExtractor) and type(extractor.extractors["image"]) is MinAtarCNN
    model.learn(2)
    model.save(tmp_path / "minigrid.zip")
    exported = OnnxPolicy(export_onnx(model, tmp_path / "minigrid.onnx"))
    name = "observations" if cls is MODT else "observation"  # one graph input per key
    assert [i.name for i in exported.session.get_inputs()][:2] == [f"{name}.direction", f"{name}.image"]
    observations = frames(MINIGRID, 6, seed=7)
    expected = rollout(model, observations)
    for other in (cls.load(tmp_path / "minigrid.zip"), exported):
        for ours, theirs in zip(expected, rollout(other, observations), strict=True):
            np.testing.assert_array_equal(ours, theirs)
    assert len(evaluate(model, vec_env(MINIGRID), n_episodes=2).returns) == 2


def test_a_dict_observation_missing_a_key_is_refused_naming_the_keys() -> None:
    model = make(MODT, dataset(MINIGRID), "MultiInputPolicy")
    with pytest.raises(ValueError, match=r"observation: expected a dict with the keys \['direction', 'image'\]"):
        model.predict({"image": frames(MINIGRID, 1)["image"][0]})  # type: ignore[index]


# ---------------------------------------------------------------------- what stays refused
def test_a_custom_extractor_is_named_in_the_file_and_given_again_to_load(tmp_path: pathlib.Path) -> None:
    class Mine(MinAtarCNN):
        pass

    model = make(MODT, dataset(MINATAR), extractor={"features_extractor_class": Mine})
    model.save(tmp_path / "mine.zip")
    with pytest.raises(ValueError, match=r"features_extractor_class: .*Mine' is not one of .* pass the class again"):
        MODT.load(tmp_path / "mine.zip")
    policy_kwargs = {**TINY, "features_extractor_class": Mine}
    loaded = MODT.load(tmp_path / "mine.zip", custom_objects={"policy_kwargs": policy_kwargs})
    assert type(loaded.policy.features_extractor) is Mine


def test_frames_are_refused_where_the_networks_take_vectors() -> None:
    with pytest.raises(ValueError, match=r"observation space Box\(False, True, \(10, 10, 4\), bool\) is not supported "
                                         r"by IQL \(its networks take flat vectors\)"):  # fmt: skip
        IQL("MlpPolicy", dataset=dataset(MINATAR, action_space=spaces.Box(-1, 1, (2,))))
    with pytest.raises(ValueError, match=r"observation_space: online fine-tuning's trajectory buffer holds flat"):
        make(ODTO, dataset(MINATAR, action_space=spaces.Box(-1, 1, (2,)))).learn_online(4, env=vec_env(MINATAR))
    with pytest.raises(ValueError, match=r"state_from: 'return' predicts s_t itself"):
        make(MODT, dataset(MINATAR), state_from="return")

"""D4RL-style collection on an image env (uint8 channel-last frames, Discrete actions) with PPO, on a tiny budget:
the levels keep the frames in the env's shape, layout and dtype, the training replay undoes SB3's channel-first
transposition, and the behaviour learner is SB3's CnnPolicy where NatureCNN fits the frame, else its MlpPolicy."""

from __future__ import annotations

from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
from conftest import TINY_COLLECT, collect_levels
from gymnasium import spaces

from sb3_modt import DT
from sb3_modt.data import load_dataset
from sb3_modt.data.collect import _TrainingRun
from sb3_modt.data.storage import load_arrays

LEVELS = ("medium", "medium-replay", "expert")
TINY = {**TINY_COLLECT, "n_envs": 2, "algo_kwargs": {"n_steps": 128}}


class FrameEnv(gym.Env):  # type: ignore[type-arg]
    """A ``side`` x ``side`` x 3 uint8 frame whose pixels encode the step and a random colour; reward 1 for action
    0 on even steps and for action 1 on odd ones; 16 steps an episode."""

    def __init__(self, side: int = 6) -> None:
        self.observation_space = spaces.Box(0, 255, (side, side, 3), np.uint8)
        self.action_space = spaces.Discrete(2)
        self.t = 0

    def _frame(self) -> np.ndarray:
        frame = np.zeros(self.observation_space.shape, np.uint8)
        frame[..., 0] = 10 * self.t  # channel 0: the step, channel 1: noise, channel 2: 7 (tells the layout)
        frame[..., 1] = self.np_random.integers(0, 256, frame.shape[:2])
        frame[..., 2] = 7
        return frame

    def reset(self, seed: int | None = None, options: dict | None = None) -> tuple[np.ndarray, dict]:
        super().reset(seed=seed)
        self.t = 0
        return self._frame(), {}

    def step(self, action: object) -> tuple[np.ndarray, float, bool, bool, dict]:
        reward = float(int(action) == self.t % 2)  # type: ignore[call-overload]
        self.t += 1
        return self._frame(), reward, self.t >= 16, False, {}


ENV = "sb3_modt_test/Frames-v0"
gym.register(ENV, entry_point=FrameEnv)
gym.register("sb3_modt_test/LargeFrames-v0", entry_point=FrameEnv, kwargs={"side": 36})


@pytest.fixture(scope="module")
def tiny(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    return collect_levels(tmp_path_factory, "collect_frames", ENV, LEVELS, **TINY)


def _run(work: Path, env_id: str = ENV) -> _TrainingRun:
    return _TrainingRun(env_id, "ppo", 0, work, eval_freq=512, eval_episodes=2, n_envs=2, algo_kwargs={"n_steps": 128})


@pytest.mark.parametrize("level", LEVELS)
def test_each_level_keeps_the_frames_in_the_env_s_shape_layout_and_dtype(tiny: dict[str, Path], level: str) -> None:
    dataset = load_dataset(str(tiny[level]))
    _, card = load_arrays(tiny[level])
    assert card["observation_space"]["type"] == "Box"
    assert dataset.observation_space == spaces.Box(0, 255, (6, 6, 3), np.uint8)
    frames = dataset.observations
    assert frames.dtype == np.uint8 and frames.shape[1:] == (6, 6, 3)  # type: ignore[union-attr]
    assert (frames[..., 2] == 7).all()  # type: ignore[index]  # channel last, as the env gives it
    # within an episode the step channel counts 0, 10, 20, ... and the next frame is the following one
    inside = np.ones(dataset.num_transitions, dtype=bool)
    inside[dataset.episode_ends - 1] = False
    rows = np.flatnonzero(inside)
    np.testing.assert_array_equal(dataset.next_observations[rows], frames[rows + 1])  # type: ignore[index]
    steps = frames[..., 0, 0, 0].astype(int)  # type: ignore[index]
    assert set(np.diff(steps)[inside[:-1]]) <= {10}


def test_the_training_replay_undoes_sb3_s_channel_first_transposition(tiny: dict[str, Path]) -> None:
    run = _run(tiny["work"])
    with np.load(run.dir / run.checkpoints[0]["transitions"]) as archive:
        first = archive["observations"][0]  # (n_envs, packed dim) at the first step
    for index in range(len(first)):
        frame, _ = gym.make(ENV).reset(seed=index)  # make_vec_env seeds env i with seed + i
        np.testing.assert_array_equal(first[index].reshape(6, 6, 3), frame)


def test_the_behaviour_learner_is_sb3_s_cnn_where_nature_cnn_fits(tmp_path: Path) -> None:
    from stable_baselines3.common.policies import ActorCriticCnnPolicy
    from stable_baselines3.common.torch_layers import FlattenExtractor, NatureCNN

    small, _ = _run(tmp_path)._new_model(256)
    large, _ = _run(tmp_path, "sb3_modt_test/LargeFrames-v0")._new_model(256)
    assert isinstance(small.policy.features_extractor, FlattenExtractor)
    assert isinstance(large.policy, ActorCriticCnnPolicy) and isinstance(large.policy.features_extractor, NatureCNN)


def test_a_collected_image_level_trains_a_dt_and_cnn_policy_refuses_its_small_frames(
    tiny: dict[str, Path],
) -> None:
    dataset = load_dataset(str(tiny["expert"]))
    model = DT("TransformerPolicy", dataset=dataset, batch_size=4, context_len=3, warmup_steps=2, seed=0,
               target_return=16.0, policy_kwargs={"embed_dim": 16, "n_layer": 1, "n_head": 1})  # fmt: skip
    model.learn(total_timesteps=2)
    actions, _ = model.predict(dataset.observations[:2], deterministic=True)  # type: ignore[index]
    assert actions.shape == (2,) and set(actions.tolist()) <= {0, 1}
    with pytest.raises(ValueError, match=r"NatureCNN \(the 'CnnPolicy' extractor\) needs frames of at least 36 x 36"):
        DT("CnnPolicy", dataset=dataset, batch_size=4, context_len=3, target_return=16.0)

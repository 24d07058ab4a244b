"""SB3's own calls on sb3-modt models: load keywords, set_parameters, set_env, checkpoints, refused spaces."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from conftest import TINY_KWARGS, make_model, parameters, toy_arrays
from gymnasium import spaces
from stable_baselines3.common.buffers import ReplayBuffer
from stable_baselines3.common.callbacks import CheckpointCallback

from sb3_modt import MODT
from sb3_modt.data import TrajectoryDataset, load_dataset


def hopper_like(**kwargs) -> TrajectoryDataset:
    return TrajectoryDataset.from_arrays(**toy_arrays(**kwargs), env_id="Hopper-v5", name="toy-hopper")


def test_load_takes_sb3s_own_keywords(tmp_path, capsys) -> None:
    MODT("TransformerPolicy", dataset=hopper_like(), **TINY_KWARGS).save(tmp_path / "m")
    loaded = MODT.load(
        tmp_path / "m.zip",
        custom_objects={"learning_rate": 0.5, "lr_schedule": None, "not_a_setting": 1},
        print_system_info=True,
        force_reset=True,
    )
    assert loaded.learning_rate == 0.5  # replaced, as SB3's custom_objects replace the file's entries
    printed = capsys.readouterr().out
    assert "== CURRENT SYSTEM INFO ==" in printed and "== SAVED MODEL SYSTEM INFO ==" in printed
    assert "PyTorch" in printed.split("== SAVED MODEL SYSTEM INFO ==")[1]  # the file's own record


def test_a_dataset_that_does_not_fit_a_loaded_model_is_named_not_called_corrupt(tmp_path) -> None:
    MODT("TransformerPolicy", dataset=hopper_like(), **TINY_KWARGS).save(tmp_path / "m")
    other = TrajectoryDataset.from_arrays(**toy_arrays(obs_dim=17, act_dim=6), name="toy-walker")
    with pytest.raises(ValueError) as raised:
        MODT.load(tmp_path / "m.zip", dataset=other)
    message = str(raised.value)
    assert "incompatible" not in message and message.endswith(
        "m.zip: dataset: observation shape (17,) of dataset 'toy-walker' does not match the model's observation "
        "shape (11,)"
    )
    loaded = MODT.load(tmp_path / "m.zip")
    with pytest.raises(ValueError, match=r"dataset: observation shape \(17,\) of dataset 'toy-walker'"):
        loaded.set_dataset(other)
    loaded.set_dataset(hopper_like(seed=1))  # a dataset of the model's dimensions is taken


def test_checkpoints_of_sb3s_callback_continue_as_the_uninterrupted_run(tmp_path) -> None:
    """CheckpointCallback calls save(path): the file holds the optimizer, so resuming from it is exact."""
    whole = make_model(MODT, hopper_like(), dropout=0.1, learning_rate=1e-3)
    whole.learn(10)
    parted = make_model(MODT, hopper_like(), dropout=0.1, learning_rate=1e-3)
    parted.learn(4, callback=CheckpointCallback(save_freq=4, save_path=str(tmp_path), name_prefix="ck"))
    resumed = MODT.load(tmp_path / "ck_4_steps.zip", dataset=hopper_like())
    resumed.learn(6, reset_num_timesteps=False)
    for p, q in zip(parameters(whole), parameters(resumed), strict=True):
        th.testing.assert_close(p, q, rtol=0, atol=0)


def test_set_parameters_takes_a_file_with_its_optimizer_and_sb3s_parameter_dict(tmp_path) -> None:
    trained = MODT("TransformerPolicy", dataset=hopper_like(), **TINY_KWARGS)
    trained.learn(5)
    trained.save(tmp_path / "m")  # with the optimizer, the default
    fresh = MODT("TransformerPolicy", dataset=hopper_like(), **{**TINY_KWARGS, "seed": 1})
    fresh.set_parameters(tmp_path / "m.zip")  # exact_match=True, SB3's default
    for p, q in zip(parameters(trained), parameters(fresh), strict=True):
        assert th.equal(p, q)
    assert fresh.policy.optimizer.state_dict()["state"].keys() == trained.policy.optimizer.state_dict()["state"].keys()
    other = MODT("TransformerPolicy", dataset=hopper_like(), **{**TINY_KWARGS, "seed": 2})
    other.set_parameters(trained.get_parameters())
    assert all(th.equal(p, q) for p, q in zip(parameters(trained), parameters(other), strict=True))
    with pytest.raises(ValueError, match=r"expected 'policy' and optionally 'policy.optimizer', got \['critic'\]"):
        other.set_parameters({"critic": {}})


def test_set_env_compares_spaces_by_shape_and_bounds_not_dtype() -> None:
    model = MODT("TransformerPolicy", dataset=hopper_like(), **TINY_KWARGS)
    assert model.observation_space.dtype == np.float32
    model.set_env(gym.make("Hopper-v5"))  # Gymnasium's MuJoCo envs declare float64 observations
    assert model.get_env() is not None and model.get_env().num_envs == 1
    with pytest.raises(ValueError, match=r"env: observation space Box\(-inf, inf, \(17,\), float64\) does not match"):
        model.set_env(gym.make("Walker2d-v5"))


def test_load_with_an_env_checks_its_spaces_as_set_env_does(tmp_path) -> None:
    MODT("TransformerPolicy", dataset=hopper_like(), **TINY_KWARGS).save(tmp_path / "m")
    loaded = MODT.load(tmp_path / "m.zip", env=gym.make("Hopper-v5"))  # float64 observations: the same space
    assert loaded.get_env() is not None
    # Same shapes as Hopper's, other action bounds: a shape-only check would let it through.
    wider = gym.wrappers.RescaleAction(gym.make("Hopper-v5"), min_action=-2.0, max_action=2.0)
    with pytest.raises(
        ValueError, match=r"env: action space Box\(-2\.0, 2\.0, \(3,\), float32\) does not match .*m\.zip"
    ):
        MODT.load(tmp_path / "m.zip", env=wider)
    with pytest.raises(ValueError, match=r"env: action space .* does not match the model's"):
        loaded.set_env(wider)


def test_a_replay_buffer_of_discrete_actions_is_refused() -> None:
    buffer = ReplayBuffer(64, spaces.Box(-1, 1, (4,)), spaces.Discrete(2))
    for step in range(20):
        buffer.add(np.zeros((1, 4)), np.zeros((1, 4)), np.array([step % 2]), np.ones(1), np.array([step == 19]), [{}])
    with pytest.raises(ValueError, match=r"its action_space Discrete\(2\) is not supported"):
        load_dataset(buffer, scaled_actions=False)


def test_a_model_file_of_another_sb3_algorithm_is_named_as_such(tmp_path) -> None:
    from stable_baselines3 import PPO

    PPO("MlpPolicy", "Pendulum-v1", n_steps=64).save(tmp_path / "ppo")
    with pytest.raises(ValueError, match=r"policy stable_baselines3\.common\.policies\.ActorCriticPolicy .*not a MODT"):
        MODT.load(tmp_path / "ppo.zip", allow_pickle=True)


def test_a_non_finite_value_is_reported_on_one_line() -> None:
    arrays = toy_arrays()
    arrays["observations"][30, 2] = np.nan
    with pytest.raises(ValueError) as raised:
        TrajectoryDataset.from_arrays(**arrays)
    assert "observations: non-finite value at transition 30 (episode 1): [" in str(raised.value)
    assert "\n" not in str(raised.value)


def test_the_missing_prompt_message_fits_the_data_and_gives_the_cli_form() -> None:
    arrays = toy_arrays()
    arrays["rewards"] = -np.abs(arrays["rewards"]) - 1.0
    negative = TrajectoryDataset.from_arrays(**arrays, name="costs")
    with pytest.raises(ValueError) as raised:
        MODT("TransformerPolicy", dataset=negative, **TINY_KWARGS)
    message = str(raised.value)
    assert "no return prompt for 'costs'" in message and "twice it would ask for less" in message
    assert "-params target_return:<value>" in message


def test_predict_names_the_argument_whose_shape_does_not_fit_the_envs() -> None:
    from sb3_modt import DT

    model = DT("TransformerPolicy", dataset=hopper_like(), **TINY_KWARGS)
    observations = hopper_like().observations[:2]
    _, state = model.predict(observations)
    with pytest.raises(ValueError, match=r"episode_start: expected one value per env \(2\), got shape \(3,\)"):
        model.predict(observations, state, episode_start=np.zeros(3, dtype=bool), reward=np.zeros(2))
    with pytest.raises(ValueError, match=r"reward: expected one value per env \(2\), got shape \(5,\)"):
        model.predict(observations, state, reward=np.zeros(5))
    _, wide = model.predict(hopper_like().observations[:16])
    with pytest.raises(ValueError, match=r"state: the context holds 16 env\(s\), but observation holds 2"):
        model.predict(observations, wide, reward=np.zeros(2))
    model.predict(observations, state, reward=1.0)  # one scalar reward serves every env


def test_a_file_saved_by_sb3s_own_save_loads_only_when_pickle_is_allowed(tmp_path) -> None:
    from stable_baselines3.common.base_class import BaseAlgorithm

    model = MODT("TransformerPolicy", dataset=hopper_like(), **TINY_KWARGS)
    model.learn(2)
    BaseAlgorithm.save(model, tmp_path / "sb3")  # cloudpickled data, as SB3's tools write it
    with pytest.raises(ValueError, match="pickled Python objects"):
        MODT.load(tmp_path / "sb3.zip")
    loaded = MODT.load(tmp_path / "sb3.zip", allow_pickle=True)
    observations = hopper_like().observations[:3]
    np.testing.assert_array_equal(loaded.predict(observations)[0], model.predict(observations)[0])

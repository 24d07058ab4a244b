"""rl-zoo-style configs and runs: ``zoo_configs/*.yml``, ``sb3-modt train`` and ``sb3-modt enjoy``."""

from __future__ import annotations

import importlib.util
import json
import os
import subprocess
import sys
import warnings
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
import torch as th
import yaml
from gymnasium import spaces

from sb3_modt import BC, MODT, MOTRDT, ODTO
from sb3_modt.cli import main as cli
from sb3_modt.data import TrajectoryDataset
from sb3_modt.data.storage import save_dataset
from sb3_modt.zoo.config import ALGOS, ConfigError, config_path, load_file, load_hyperparams
from sb3_modt.zoo.train import latest_run_id, run_name

TINY_PARAMS = [
    "-params",
    'policy_kwargs:"dict(embed_dim=16,n_layer=1,n_head=1,dropout=0.0)"',
    "batch_size:8",
    "context_len:4",
    "warmup_steps:2",
    "learning_rate:lin_1e-3",
]
N_EPISODES, LENGTH = 10, 20


def _arrays(obs_dim: int, act_dim: int, seed: int = 0) -> dict[str, np.ndarray]:
    rng = np.random.default_rng(seed)
    n = N_EPISODES * LENGTH
    observations = rng.normal(size=(n, obs_dim)).astype(np.float32)
    terminals = np.zeros(n, dtype=bool)
    terminals[LENGTH - 1 :: LENGTH] = True
    return {
        "observations": observations,
        "actions": np.tanh(rng.normal(size=(n, act_dim))).astype(np.float32),
        "rewards": rng.uniform(0, 3, size=n).astype(np.float32),
        "terminals": terminals,
        "timeouts": np.zeros(n, dtype=bool),
    }


@pytest.fixture(scope="module")
def data_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A collected-datasets folder ($SB3_MODT_DATA) holding ``hopper-toy``: 10 random Hopper-v5 episodes."""
    folder = tmp_path_factory.mktemp("datasets")
    arrays = _arrays(11, 3)
    arrays["final_next_observations"] = arrays["observations"][LENGTH - 1 :: LENGTH]
    save_dataset(folder / "hopper-toy", arrays, {"name": "hopper-toy", "env_id": "Hopper-v5"})
    with pytest.MonkeyPatch.context() as patch:
        patch.setenv("SB3_MODT_DATA", str(folder))
        yield folder


@pytest.fixture(scope="module")
def trained_run(data_dir: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """One 5-update MO-TRDT run on ``hopper-toy`` with the shipped config and tiny ``-params``."""
    th.set_num_threads(1)
    logs = tmp_path_factory.mktemp("logs")
    argv = ["train", "--algo", "motrdt", "--dataset", "hopper-toy", "-f", str(logs), "-n", "5", "--seed", "0"]
    argv += ["--eval-freq", "2", "--eval-episodes", "1", "--save-freq", "2", "--verbose", "0", *TINY_PARAMS]
    assert cli(argv) == 0
    return logs / "motrdt" / "hopper-toy_1"


def _dataset_for(env_id: str) -> TrajectoryDataset:
    if "MiniGrid" in env_id:
        pytest.importorskip("minigrid")
    env = gym.make(env_id)
    space = env.action_space
    env.close()
    if isinstance(env.observation_space, gym.spaces.Dict):  # MiniGrid's view and direction: the shipped data
        from sb3_modt.data import load_dataset
        from sb3_modt.data.storage import EMBEDDED_DIR

        name = next(
            p.stem for p in sorted(EMBEDDED_DIR.glob("*.json")) if json.loads(p.read_text())["env_id"] == env_id
        )
        return load_dataset(name)
    discrete = isinstance(space, gym.spaces.Discrete)
    arrays = _arrays(env.observation_space.shape[0], 1 if discrete else space.shape[0])
    if discrete:  # integer actions of the env's Discrete space
        arrays["actions"] = np.random.default_rng(0).integers(space.n, size=len(arrays["rewards"]))
    return TrajectoryDataset.from_arrays(
        **{k: v for k, v in arrays.items() if k != "timeouts"}, env_id=env_id, name="x", action_space=space
    )


def _write(tmp_path: Path, text: str) -> Path:
    path = tmp_path / "custom.yml"
    path.write_text(text)
    return path


# ---------------------------------------------------------------------------------------------- shipped configs
@pytest.mark.parametrize("algo", sorted(ALGOS))
def test_every_embedded_dataset_has_an_entry_for_its_env(algo: str) -> None:
    """`sb3-modt train --algo X --dataset <embedded>` finds the CPU-sized entry, never the paper-sized default."""
    from sb3_modt.data.scores import DT_TARGET_RETURNS, PAPER_TARGET_RETURNS
    from sb3_modt.data.storage import EMBEDDED_DIR, embedded_names

    entries = load_file(algo)
    for name in embedded_names():
        card = json.loads((EMBEDDED_DIR / f"{name}.json").read_text())
        if "action_space" in card and spaces.Discrete not in ALGOS[algo].supported_action_spaces:
            # MO-TRDT, IQL and CQL refuse discrete actions: no entry that could only fail
            assert name not in entries, f"zoo_configs/{algo}.yml has an entry for the discrete {name}"
            continue
        assert name in entries, f"zoo_configs/{algo}.yml has no entry for {name}"
        assert entries[name].env == card["env_id"]
        # the prompt of the same table as the Hopper entry's (the paper's, or Chen et al.'s for DT/ODT-O);
        # where D4RL has no scores, a prompt above the expert return the collector measured
        family = name.split("-")[0]
        target, hopper = entries[name].kwargs.get("target_return"), entries[f"hopper-{card['level']}-mini"]
        for table in (PAPER_TARGET_RETURNS, DT_TARGET_RETURNS):
            if hopper.kwargs.get("target_return") == table["hopper"] and family in table:
                assert target == table[family]
        if target is not None and "reference_returns" in card:
            assert target >= card["reference_returns"]["expert"], name
        assert (target is None) == (hopper.kwargs.get("target_return") is None)


@pytest.mark.parametrize("algo", sorted(ALGOS))
def test_every_shipped_config_entry_loads_and_builds_its_model(algo: str) -> None:
    th.set_num_threads(1)
    entries = load_file(algo)
    datasets = {env_id: _dataset_for(env_id) for env_id in {hp.env for hp in entries.values() if hp.env}}
    assert {"default", "hopper-medium-mini", "d4rl:walker2d-medium-expert-v2"} <= set(entries)
    assert len([name for name in entries if name.startswith("d4rl:")]) == 9
    for name, hyperparams in entries.items():
        if name == "default":
            continue
        model = hyperparams.algorithm_class(
            hyperparams.policy, dataset=datasets[hyperparams.env], device="cpu", **hyperparams.kwargs
        )
        assert model.env_id == hyperparams.env, name


PUBLISHED = {  # size (embedding, layers, heads, timestep embedding), batch, weight decay, optimizer, prompts
    "modt": ((256, 4, 4, False), 256, 1e-3, None, (7200, 10000, 12000)),  # the MO-DT paper's appendix
    "motrdt": ((256, 4, 4, False), 256, 1e-3, None, (7200, 10000, 12000)),
    "dt": ((128, 3, 1, True), 64, 1e-4, "adamw", (3600, 5000, 6000)),  # Chen et al.
    "odto": ((512, 4, 4, False), 256, 5e-4, "lamb", (3600, 5000, 6000)),  # Zheng et al.
}


@pytest.mark.parametrize("algo", sorted(PUBLISHED))
def test_transformer_configs_hold_the_published_values_and_prompts(algo: str) -> None:
    (embed_dim, n_layer, n_head, timestep), batch_size, weight_decay, optimizer, prompts = PUBLISHED[algo]
    entries = load_file(algo)
    default = entries["default"]
    assert default.n_timesteps == 100_000
    assert default.kwargs["policy_kwargs"] == {
        "embed_dim": embed_dim, "n_layer": n_layer, "n_head": n_head, "dropout": 0.1, "activation": "relu",
        "timestep_embedding": timestep,
    }  # fmt: skip
    expected = {
        "batch_size": batch_size,
        "context_len": 20,
        "learning_rate": 1e-4,
        "weight_decay": weight_decay,
        "max_grad_norm": 0.25,
    }
    assert {key: default.kwargs[key] for key in expected} == expected
    assert default.kwargs.get("optimizer") == optimizer
    assert default.kwargs["warmup_steps"] == 10_000
    by_env = dict(zip(("Hopper-v5", "Walker2d-v5", "HalfCheetah-v5"), prompts))
    by_env["LunarLander-v3"] = 300  # nothing published: above the expert return its collector measured (269.9)
    by_env["sb3_modt.envs:MiniGrid-DoorKey-5x5-NoMission-v0"] = 1.0  # MiniGrid's returns lie in [0, 1)
    for name, hyperparams in entries.items():
        if name != "default":
            assert hyperparams.kwargs["target_return"] == by_env[hyperparams.env], name
    # The D4RL entries keep the published size; only the documented mini entries shrink it.
    assert entries["d4rl:hopper-medium-v2"].kwargs["policy_kwargs"]["embed_dim"] == embed_dim
    assert entries["hopper-medium-mini"].kwargs["policy_kwargs"]["embed_dim"] == 64
    assert "DEVIATION" in config_path(algo).read_text()


@pytest.mark.parametrize("algo", sorted(PUBLISHED))
def test_config_defaults_agree_with_the_classes_defaults(algo: str) -> None:
    from sb3_modt.benchmark.suite import constructor_defaults

    default = load_file(algo)["default"]
    class_name = {"modt": "MODT", "motrdt": "MOTRDT", "dt": "DT", "odto": "ODTO"}[algo]
    defaults = constructor_defaults(class_name)
    for key, value in default.kwargs.items():
        if key in defaults and key not in ("policy_kwargs",):
            expected = list(defaults[key]) if isinstance(defaults[key], tuple) else defaults[key]
            assert value == pytest.approx(expected) if isinstance(value, (float, list)) else value == expected, key


def test_motrdt_config_has_three_bins_and_four_weights() -> None:
    kwargs = load_file("motrdt")["default"].kwargs
    assert kwargs["n_bins"] == 3
    assert kwargs["loss_weights"] == [0.25] * 4


def test_bc10_is_bc_on_the_top_tenth() -> None:
    assert ALGOS["bc10"] is BC
    assert load_file("bc10")["d4rl:hopper-medium-v2"].kwargs["top_fraction"] == 0.1
    assert "top_fraction" not in load_file("bc")["d4rl:hopper-medium-v2"].kwargs


def test_a_bare_d4rl_name_finds_its_entry() -> None:
    hyperparams = load_hyperparams("modt", "hopper-medium-v2")
    assert hyperparams.entry == "d4rl:hopper-medium-v2"
    assert hyperparams.env == "Hopper-v5"


def test_a_dataset_without_entry_uses_default() -> None:
    hyperparams = load_hyperparams("modt", "my-own-data", overrides={"env": "Hopper-v5"})
    assert hyperparams.entry == "default"
    assert hyperparams.env == "Hopper-v5"


# ---------------------------------------------------------------------------------------------- bad configs
def _error(tmp_path: Path, text: str, algo: str = "modt") -> ConfigError:
    path = _write(tmp_path, text)
    with pytest.raises(ConfigError) as info:
        load_hyperparams(algo, "hopper-toy", conf_file=path)
    assert str(path) in str(info.value)
    return info.value


BASE = "default:\n  policy: TransformerPolicy\n  n_timesteps: 10\n"


def test_unknown_key_names_file_entry_and_key(tmp_path: Path) -> None:
    error = _error(tmp_path, BASE + "hopper-toy:\n  env: Hopper-v5\n  batch_sise: 8\n")
    assert (error.entry, error.key) == ("hopper-toy", "batch_sise")
    assert "did you mean 'batch_size'" in str(error)


def test_wrong_type_names_file_entry_and_key(tmp_path: Path) -> None:
    error = _error(tmp_path, BASE + "hopper-toy:\n  env: Hopper-v5\n  context_len: twenty\n")
    assert (error.entry, error.key) == ("hopper-toy", "context_len")
    assert "expected int" in str(error)


def test_yaml_text_number_gets_the_float_hint(tmp_path: Path) -> None:
    error = _error(tmp_path, BASE + "  weight_decay: 1e-3\n")
    assert (error.entry, error.key) == ("default", "weight_decay")
    assert "!!float 1e-3" in str(error)


def test_dataset_entry_without_env_is_an_error(tmp_path: Path) -> None:
    error = _error(tmp_path, BASE + "hopper-toy:\n  target_return: 7200\n")
    assert (error.entry, error.key) == ("hopper-toy", "env")


def test_bad_learning_rate_schedule_is_an_error(tmp_path: Path) -> None:
    error = _error(tmp_path, BASE + "  learning_rate: cos_1e-4\n")
    assert error.key == "learning_rate"


def test_unknown_policy_kwarg_names_the_sub_key(tmp_path: Path) -> None:
    error = _error(tmp_path, BASE + '  policy_kwargs: "dict(embed_dimm=64)"\n')
    assert error.key == "policy_kwargs.embed_dimm"
    assert "embed_dim" in str(error)


def test_policy_kwargs_that_cannot_be_saved_are_an_error(tmp_path: Path) -> None:
    error = _error(tmp_path, BASE + '  policy_kwargs: "dict(activation=nn.ReLU)"\n')  # nn is in scope, as in rl-zoo
    assert error.key == "policy_kwargs.activation"


def test_an_error_in_any_entry_is_reported_not_only_the_one_used(tmp_path: Path) -> None:
    error = _error(tmp_path, BASE + "hopper-toy:\n  env: Hopper-v5\nother:\n  env: Hopper-v5\n  n_bins: 3\n")
    assert (error.entry, error.key) == ("other", "n_bins")  # MO-DT has no bins


def test_bad_params_override_names_params(data_dir: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    argv = ["train", "--algo", "modt", "--dataset", "hopper-toy", "-f", str(tmp_path), "-params", "batch_size:eight"]
    assert cli(argv) == 2
    message = capsys.readouterr().err
    assert "-params" in message and "batch_size" in message
    assert not (tmp_path / "modt").exists()


# ---------------------------------------------------------------------------------------------- train
def test_train_writes_the_rl_zoo_layout(trained_run: Path) -> None:
    names = {path.name for path in trained_run.iterdir()}
    assert {
        "hopper-toy.zip",
        "best_model.zip",
        "evaluations.npz",
        "rl_model_2_steps.zip",
        "rl_model_4_steps.zip",
        "hopper-toy",
    } <= names
    assert {path.name for path in (trained_run / "hopper-toy").iterdir()} >= {"config.yml", "args.yml", "command.txt"}
    evaluations = np.load(trained_run / "evaluations.npz")
    assert evaluations["timesteps"].tolist() == [2, 4, 5]  # every --eval-freq updates, and after the last
    assert evaluations["normalized_scores"].shape == (3,) and np.isfinite(evaluations["normalized_scores"]).all()
    args = yaml.safe_load((trained_run / "hopper-toy" / "args.yml").read_text())
    assert (args["algo"], args["dataset"], args["n_timesteps"], args["seed"]) == ("motrdt", "hopper-toy", 5, 0)
    config = yaml.safe_load((trained_run / "hopper-toy" / "config.yml").read_text())
    assert config["env"] == "Hopper-v5"  # no entry for hopper-toy: the dataset's own env
    assert config["n_bins"] == 3 and config["batch_size"] == 8


def test_params_overrides_reach_the_model(trained_run: Path) -> None:
    model = MOTRDT.load(trained_run / "hopper-toy.zip")
    assert (model.batch_size, model.context_len, model.warmup_steps) == (8, 4, 2)
    assert model.learning_rate == "lin_1e-3"
    assert model.policy.config.embed_dim == 16 and model.policy.config.n_layer == 1
    assert model.num_timesteps == 5
    assert model.target_return == 7200  # the paper's Hopper prompt, from the env


@pytest.mark.parametrize("n", ["-5", "many"])
def test_a_number_of_updates_that_is_not_positive_is_refused(
    n: str, data_dir: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    with pytest.raises(SystemExit) as exited:
        cli(["train", "--algo", "modt", "--dataset", "hopper-toy", "-f", str(tmp_path), "-n", n])
    assert exited.value.code == 2 and "-n/--n-timesteps: expected a number of updates" in capsys.readouterr().err


def test_env_flag_sets_the_evaluation_env_as_rl_zoos(
    data_dir: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    argv = ["train", "--algo", "modt", "--dataset", "hopper-toy", "-f", str(tmp_path), "-n", "1", "--seed", "0"]
    argv += ["--eval-freq", "-1", "--verbose", "0", "--env", "Walker2d-v5", *TINY_PARAMS]
    assert cli(argv) == 2  # the flag reached the run: hopper-toy's 11 dimensions are not Walker2d's 17
    assert "env 'Walker2d-v5' has observation_space of shape (17,)" in capsys.readouterr().err
    argv[argv.index("Walker2d-v5")] = "Hopper-v5"
    assert cli(argv) == 0
    config = yaml.safe_load(next((tmp_path / "modt").glob("hopper-toy_*/hopper-toy/config.yml")).read_text())
    assert config["env"] == "Hopper-v5"


def test_enjoy_takes_rl_zoos_no_render_flag() -> None:
    import argparse

    from sb3_modt.cli import enjoy

    parser = argparse.ArgumentParser()
    enjoy.configure_parser(parser)
    assert parser.parse_args(["--algo", "modt", "--dataset", "d", "--no-render"]).render is False
    assert parser.parse_args(["--algo", "modt", "--dataset", "d", "--render"]).render is True


def test_trained_agent_continues_from_the_saved_step_count(trained_run: Path) -> None:
    logs = trained_run.parents[1]
    argv = ["train", "--algo", "motrdt", "--dataset", "hopper-toy", "-f", str(logs), "-n", "3", "--seed", "1"]
    argv += ["--eval-freq", "-1", "--verbose", "0", "-i", str(trained_run / "hopper-toy.zip"), *TINY_PARAMS]
    assert cli(argv) == 0
    assert latest_run_id(logs / "motrdt", "hopper-toy") == 2
    model = MOTRDT.load(logs / "motrdt" / "hopper-toy_2" / "hopper-toy.zip")
    assert model.num_timesteps == 8 and model._n_updates == 8


ONLINE_PARAMS = ['online_kwargs:"dict(buffer_size=6, updates_per_rollout=2)"']


def test_online_steps_fine_tune_after_the_offline_updates_in_rl_zoos_layout(data_dir: Path, tmp_path: Path) -> None:
    argv = ["train", "--algo", "odto", "--dataset", "hopper-toy", "-f", str(tmp_path), "-n", "4", "--seed", "0"]
    argv += ["--eval-freq", "-1", "--eval-episodes", "1", "--verbose", "0", "--online-steps", "60"]
    argv += ["--online-eval-freq", "25", "--online-save-freq", "30", "--save-replay-buffer", *TINY_PARAMS]
    assert cli([*argv, *ONLINE_PARAMS]) == 0
    run = tmp_path / "odto" / "hopper-toy_1"
    assert {"hopper-toy.zip", "hopper-toy_offline.zip", "replay_buffer.pkl", "online"} <= {
        p.name for p in run.iterdir()
    }
    online = {path.name for path in (run / "online").iterdir()}
    assert {
        "evaluations.npz",
        "best_model.zip",
        "rl_model_30_steps.zip",
        "rl_model_replay_buffer_30_steps.pkl",
    } <= online
    evaluations = np.load(run / "online" / "evaluations.npz")
    assert evaluations["timesteps"].tolist() == [25, 50, 60]  # env steps, and after the last
    offline, tuned = ODTO.load(run / "hopper-toy_offline.zip"), ODTO.load(run / "hopper-toy.zip")
    assert offline._n_updates == 4 and offline._online is None
    assert tuned.num_timesteps == 60 and tuned._n_updates > 4 and tuned._online.settings.buffer_size == 6
    # -i with the buffer beside the model: the online phase goes on (-n 0: no offline updates)
    argv = ["train", "--algo", "odto", "--dataset", "hopper-toy", "-f", str(tmp_path), "-n", "0", "--seed", "0"]
    argv += ["--verbose", "0", "--online-steps", "20", "--online-eval-freq", "-1", "-i", str(run / "hopper-toy.zip")]
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        assert cli([*argv, *TINY_PARAMS]) == 0
    assert not [w for w in caught if "without its trajectory buffer" in str(w.message)]  # replay_buffer.pkl read
    again = ODTO.load(tmp_path / "odto" / "hopper-toy_2" / "hopper-toy.zip")
    assert again.num_timesteps == 80 and again._n_updates > tuned._n_updates


def test_online_steps_are_refused_where_they_cannot_run(
    data_dir: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    base = ["train", "--dataset", "hopper-toy", "-f", str(tmp_path), "--verbose", "0", *TINY_PARAMS]
    assert cli([*base, "--algo", "dt", "-n", "2", "--online-steps", "10"]) == 2
    assert "--online-steps: DT (action_head 'deterministic') cannot fine-tune online" in capsys.readouterr().err
    assert cli([*base, "--algo", "odto", "-n", "0"]) == 2
    assert "0 gradient updates and no online steps: nothing to train" in capsys.readouterr().err
    assert cli([*base, "--algo", "odto", "-n", "2", "-params", 'online_kwargs:"dict(bufer_size=3)"']) == 2
    assert "key 'online_kwargs.bufer_size': unknown online setting (did you mean 'buffer_size'?)" in (
        capsys.readouterr().err
    )
    assert not (tmp_path / "dt").exists() and not (tmp_path / "odto").exists()


def test_bc10_trains_on_the_top_tenth_of_trajectories(data_dir: Path, tmp_path: Path) -> None:
    argv = ["train", "--algo", "bc10", "--dataset", "hopper-toy", "-f", str(tmp_path), "-n", "5", "--seed", "0"]
    argv += ["--eval-freq", "-1", "--verbose", "0", "-params", "batch_size:8", "policy_kwargs:dict(net_arch=[8])"]
    assert cli(argv) == 0
    model = BC.load(tmp_path / "bc10" / "hopper-toy_1" / "hopper-toy.zip")
    assert model.top_fraction == 0.1 and model.num_timesteps == 5


@pytest.mark.parametrize("algo", ["modt", "dt", "odto", "bc"])
def test_every_algorithm_trains_and_is_evaluated_after_its_last_update(
    algo: str, data_dir: Path, tmp_path: Path
) -> None:
    tiny = TINY_PARAMS if algo != "bc" else ["-params", "batch_size:8", "policy_kwargs:dict(net_arch=[8])"]
    argv = ["train", "--algo", algo, "--dataset", "hopper-toy", "-f", str(tmp_path), "-n", "2", "--seed", "0"]
    argv += ["--eval-episodes", "1", "--verbose", "0", *tiny]  # default --eval-freq (25000) > 2 updates
    assert cli(argv) == 0
    run = tmp_path / algo / "hopper-toy_1"
    assert np.load(run / "evaluations.npz")["timesteps"].tolist() == [2]
    assert (run / "best_model.zip").is_file()


def test_run_names_are_folder_safe() -> None:
    assert run_name("d4rl:hopper-medium-v2") == "d4rl-hopper-medium-v2"
    assert run_name("minari:mujoco/hopper/medium-v0") == "minari-mujoco-hopper-medium-v0"


# ---------------------------------------------------------------------------------------------- enjoy
def test_enjoy_runs_episodes_of_a_trained_model(trained_run: Path, capsys: pytest.CaptureFixture[str]) -> None:
    argv = ["enjoy", "--algo", "motrdt", "--dataset", "hopper-toy", "-f", str(trained_run.parents[1]), "-n", "300"]
    assert cli(argv) == 0
    out = capsys.readouterr().out
    assert "Episode 1: return" in out and "normalized score" in out


def test_enjoy_without_a_run_is_an_error(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert cli(["enjoy", "--algo", "modt", "--dataset", "hopper-toy", "-f", str(tmp_path)]) == 2
    assert "no run of modt" in capsys.readouterr().err


def test_enjoy_writes_a_video_where_the_env_renders_offscreen(trained_run: Path, tmp_path: Path) -> None:
    video = tmp_path / "hopper.gif"
    command = [sys.executable, "-m", "sb3_modt.cli", "enjoy", "--algo", "motrdt", "--dataset", "hopper-toy"]
    command += ["-f", str(trained_run.parents[1]), "-n", "5", "--video", str(video)]
    done = subprocess.run(command, env={**os.environ, "MUJOCO_GL": "egl"}, capture_output=True, text=True, timeout=120)
    if done.returncode == 1 and "cannot render offscreen" in done.stderr:
        pytest.skip("no offscreen OpenGL (EGL) here")
    assert done.returncode == 0, done.stderr
    assert video.stat().st_size > 0


# ---------------------------------------------------------------------------------------------- rl-zoo
@pytest.mark.skipif(importlib.util.find_spec("rl_zoo3") is None, reason="rl_zoo3 is not installed")
def test_algorithms_register_in_rl_zoo() -> None:
    import rl_zoo3
    import rl_zoo3.exp_manager

    from sb3_modt.zoo.rl_zoo import register

    added = register()
    assert set(added) == set(ALGOS)
    assert rl_zoo3.ALGOS["motrdt"].__name__ == "MOTRDT"
    assert rl_zoo3.exp_manager.ALGOS["modt"] is added["modt"]


@pytest.mark.skipif(importlib.util.find_spec("rl_zoo3") is None, reason="rl_zoo3 is not installed")
def test_rl_zoo_train_runs_an_offline_algorithm(
    data_dir: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    from sb3_modt.zoo import rl_zoo

    monkeypatch.setattr(sys, "argv", list(sys.argv))
    monkeypatch.setattr(rl_zoo, "_default_dataset", None)
    argv = [
        "train",
        "--algo",
        "motrdt",
        "--env",
        "Hopper-v5",
        "--dataset",
        "hopper-toy",
        "-n",
        "3",
        "-f",
        str(tmp_path),
    ]
    argv += ["--eval-freq", "-1", "--seed", "0", "--verbose", "0", *TINY_PARAMS[:-1], "learning_rate:'lin_1e-3'"]
    assert rl_zoo.main(argv) == 0
    model = MOTRDT.load(tmp_path / "motrdt" / "Hopper-v5_1" / "Hopper-v5.zip")
    assert (model.num_timesteps, model.batch_size, model.learning_rate) == (3, 8, "lin_0.001")


@pytest.mark.skipif(importlib.util.find_spec("rl_zoo3") is None, reason="rl_zoo3 is not installed")
def test_rl_zoo_eval_and_save_freq_count_updates_whatever_n_envs(
    data_dir: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    from sb3_modt.zoo import rl_zoo

    monkeypatch.setattr(sys, "argv", list(sys.argv))
    monkeypatch.setattr(rl_zoo, "_default_dataset", None)
    argv = ["train", "--algo", "motrdt", "--env", "Hopper-v5", "--dataset", "hopper-toy", "-n", "4"]
    argv += ["-f", str(tmp_path), "--eval-freq", "2", "--eval-episodes", "1", "--save-freq", "2", "--seed", "0"]
    argv += ["--verbose", "0", "--env-kwargs", "max_episode_steps:5", *TINY_PARAMS[:-1], "n_envs:4"]
    assert rl_zoo.main(argv) == 0
    run = tmp_path / "motrdt" / "Hopper-v5_1"
    # rl-zoo divides the frequencies by n_envs for env steps; a step here is one update.
    assert np.load(run / "evaluations.npz")["timesteps"].tolist() == [2, 4]
    assert sorted(p.name for p in run.glob("rl_model_*_steps.zip")) == ["rl_model_2_steps.zip", "rl_model_4_steps.zip"]


@pytest.mark.skipif(importlib.util.find_spec("rl_zoo3") is None, reason="rl_zoo3 is not installed")
def test_rl_zoo_train_uses_the_dataset_entry_not_default(
    data_dir: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    from sb3_modt.zoo import rl_zoo

    monkeypatch.setattr(sys, "argv", list(sys.argv))
    monkeypatch.setattr(rl_zoo, "_default_dataset", None)
    tiny = TINY_PARAMS[:2]  # the model's size only: batch_size and the rest come from the entry
    # The shipped file: hopper-medium-mini's entry (batch 64, warmup 500), not default's (256, 1e4).
    argv = ["train", "--algo", "modt", "--env", "Hopper-v5", "--dataset", "hopper-medium-mini", "-n", "1"]
    assert rl_zoo.main([*argv, "-f", str(tmp_path / "a"), "--eval-freq", "-1", "--verbose", "0", *tiny]) == 0
    model = MODT.load(tmp_path / "a" / "modt" / "Hopper-v5_1" / "Hopper-v5.zip")
    assert (model.batch_size, model.warmup_steps, model.target_return) == (64, 500, 7200)
    # A -conf file of the user's, and no --env: the entry names it (rl-zoo's own default is CartPole-v1).
    conf = tmp_path / "mine.yml"
    conf.write_text(
        "default:\n  policy: TransformerPolicy\n  n_timesteps: 100\n  batch_size: 32\n"
        "hopper-toy:\n  env: Hopper-v5\n  n_timesteps: 2\n  batch_size: 6\n  context_len: 3\n"
    )
    argv = ["train", "--algo", "motrdt", "--dataset", "hopper-toy", "-conf", str(conf), "-f", str(tmp_path / "b")]
    assert rl_zoo.main([*argv, "--eval-freq", "-1", "--verbose", "0", *tiny]) == 0
    model = MOTRDT.load(tmp_path / "b" / "motrdt" / "Hopper-v5_1" / "Hopper-v5.zip")
    assert (model.num_timesteps, model.batch_size, model.context_len) == (2, 6, 3)
    with pytest.raises(SystemExit, match=r"the entry 'hopper-toy' of .*mine\.yml evaluates on Hopper-v5"):
        rl_zoo.main([*argv, "--env", "Walker2d-v5"])


@pytest.mark.skipif(importlib.util.find_spec("rl_zoo3") is None, reason="rl_zoo3 is not installed")
@pytest.mark.parametrize("algo", ["dt", "odto"])
def test_rl_zoo_refuses_models_that_need_rewards_before_training(
    algo: str, data_dir: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    from sb3_modt.zoo import rl_zoo

    monkeypatch.setattr(sys, "argv", list(sys.argv))
    monkeypatch.setattr(rl_zoo, "_default_dataset", None)
    argv = ["train", "--algo", algo, "--env", "Hopper-v5", "--dataset", "hopper-toy", "-n", "2", "-f", str(tmp_path)]
    argv += ["--seed", "0", "--verbose", "0", *TINY_PARAMS[:-1]]
    assert rl_zoo.main([*argv, "--eval-freq", "1", "--eval-episodes", "1"]) == 2
    error = capsys.readouterr().err
    assert f"error: --algo {algo}:" in error and "predict() needs each step's reward" in error
    assert "--eval-freq -1" in error and "Traceback" not in error
    assert not list(tmp_path.rglob("*.zip"))  # refused before training
    # Without rl-zoo's evaluation it trains; rl-zoo's enjoy then refuses it the same way.
    assert rl_zoo.main([*argv, "--eval-freq", "-1"]) == 0
    assert list(tmp_path.rglob("Hopper-v5.zip"))
    enjoy = ["enjoy", "--algo", algo, "--env", "Hopper-v5", "-f", str(tmp_path), "--exp-id", "0", "-n", "5"]
    assert rl_zoo.main([*enjoy, "--no-render"]) == 2
    assert "cannot act through rl-zoo" in capsys.readouterr().err


def test_a_train_that_fails_building_its_model_leaves_no_run_folder(
    trained_run: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    logs = trained_run.parents[1]
    before = sorted(p.name for p in (logs / "motrdt").iterdir())
    argv = ["train", "--algo", "motrdt", "--dataset", "hopper-toy", "-f", str(logs), "-n", "1", "--verbose", "0"]
    assert cli([*argv, "--eval-freq", "-1", *TINY_PARAMS, "loss_weights:[1.0,2.0]"]) == 2  # refused by the constructor
    assert "loss_weights" in capsys.readouterr().err
    assert sorted(p.name for p in (logs / "motrdt").iterdir()) == before
    # enjoy still takes the last run that has a model (other tests of this module may have added runs).
    latest = max(before, key=lambda name: int(name.rsplit("_", 1)[1]))
    assert cli(["enjoy", "--algo", "motrdt", "--dataset", "hopper-toy", "-f", str(logs), "-n", "5"]) == 0
    assert f"Loading {logs / 'motrdt' / latest}" in capsys.readouterr().out


def test_enjoy_and_train_errors_name_the_flag_and_the_mismatch(
    trained_run: Path, data_dir: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    enjoy = ["enjoy", "--algo", "motrdt", "--dataset", "hopper-toy", "-f", str(trained_run.parents[1]), "-n", "5"]
    assert cli([*enjoy, "--env", "NoSuchEnv-v0"]) == 2
    error = capsys.readouterr().err
    assert "--env: 'NoSuchEnv-v0' is not a registered Gymnasium env" in error and "Hopper-v5" in error
    assert "Traceback" not in error and len(error.strip().splitlines()) == 1
    assert cli([*enjoy, "--env", "Pendulum-v1"]) == 2
    error = capsys.readouterr().err
    assert "--env Pendulum-v1: the model" in error and "does not fit this env" in error
    assert "observation shape (3,) vs the model's (11,); action shape (1,) vs the model's (3,)" in error
    # A constructor error caused by -params is blamed on -params, not on the YAML entry.
    train = ["train", "--algo", "modt", "--dataset", "hopper-toy", "-f", str(tmp_path), "-n", "1", "--eval-freq", "-1"]
    assert cli([*train, "-params", 'policy_kwargs:"dict(embed_dim=10,n_layer=1,n_head=3)"']) == 2
    error = capsys.readouterr().err
    assert "-params: key 'policy_kwargs': embed_dim (10) must be divisible by n_head (3)" in error
    assert "modt.yml" not in error


def test_version_flag_collect_seed_help_and_the_tensorboard_run_name(
    toy_dataset_for_tb: TrajectoryDataset, tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys
) -> None:
    import sb3_modt
    import sb3_modt.common.offline_algorithm as algorithm

    with pytest.raises(SystemExit) as exited:
        cli(["--version"])
    assert exited.value.code == 0 and capsys.readouterr().out.strip() == f"sb3-modt {sb3_modt.__version__}"
    with pytest.raises(SystemExit):
        cli(["collect", "--help"])
    help_text = " ".join(capsys.readouterr().out.split())
    assert "--seed SEED seed of the behaviour-policy training" in help_text
    # SB3 names a tensorboard run <ALGO>_<n>; learn's default tb_log_name gave run_1.
    names = []
    real = algorithm.configure_logger

    def spy(verbose, tensorboard_log, tb_log_name, reset_num_timesteps):
        names.append(tb_log_name)
        return real(verbose, None, tb_log_name, reset_num_timesteps)  # tensorboard itself need not be installed

    monkeypatch.setattr(algorithm, "configure_logger", spy)
    model = BC("MlpPolicy", dataset=toy_dataset_for_tb, batch_size=4, tensorboard_log=str(tmp_path), seed=0)
    model.learn(1)
    model.learn(1, tb_log_name="mine")
    model.learn(1, tb_log_name="run")  # asked for by name, as any other: run_1
    assert names == ["BC", "mine", "run"]


@pytest.fixture
def toy_dataset_for_tb() -> TrajectoryDataset:
    return _dataset_for("Hopper-v5")

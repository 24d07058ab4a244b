"""IQL and CQL on torchrl's losses: transitions, round trips, exact resume, and what IQL learns on a toy problem."""

from __future__ import annotations

import inspect
import json
import zipfile
from pathlib import Path

import numpy as np
import pytest
import torch as th
from conftest import toy_arrays

from sb3_modt.data import TrajectoryDataset
from sb3_modt.data.dataset import WindowSampler

torchrl = pytest.importorskip("torchrl")

from sb3_modt import CQL, IQL  # noqa: E402

SMALL = {"net_arch": [16, 16]}
CLASSES = [IQL, CQL]
by_name = {"ids": lambda cls: cls.__name__}


def toy(**kwargs) -> TrajectoryDataset:
    return TrajectoryDataset.from_arrays(
        **toy_arrays(n_episodes=6, length=10), env_id="Hopper-v5", name="toy", **kwargs
    )


def make(cls, dataset, **kwargs):
    settings = {"batch_size": 16, "seed": 0, "policy_kwargs": SMALL, **kwargs}
    return cls("MlpPolicy", dataset=dataset, **settings)


def parameters(model) -> list[th.Tensor]:
    return [t.detach().clone() for t in model.policy.state_dict().values()]


# ---------------------------------------------------------------------------------------------- transitions
def test_the_sampler_gives_terminals_only_when_asked_and_only_at_terminal_ends() -> None:
    arrays = toy_arrays(n_episodes=4, length=5)
    timeouts = np.zeros(20, dtype=bool)
    arrays["terminals"][[4, 14]] = False  # episodes 0 and 2 end on a time limit
    timeouts[[4, 14]] = True
    data = TrajectoryDataset.from_arrays(**arrays, timeouts=timeouts)
    assert WindowSampler(data, context_len=1, seed=0).sample(8).terminals is None
    batch = WindowSampler(data, context_len=1, seed=0, with_terminals=True).sample(4000)
    assert batch.terminals.shape == (4000, 1) and batch.terminals.dtype == bool
    last = batch.timesteps[:, 0] == 4
    obs = batch.observations[:, 0]
    episode = np.array([np.flatnonzero((data.observations == o).all(axis=1))[0] // 5 for o in obs])
    assert np.array_equal(batch.terminals[:, 0], last & np.isin(episode, [1, 3]))
    # Inside an episode s' is the next row; at a time-limit end it is unknown (and such rows are not trained on).
    inside = ~last
    assert batch.next_mask[inside, 0].all() and not batch.next_mask[last, 0].any()


def test_a_batch_is_the_transitions_torchrl_expects(toy_dataset) -> None:
    model = make(IQL, toy_dataset)
    td = model._tensordict(model._batch_to_tensors(model.sampler.sample(64)))
    assert td["observation"].shape == (64, 11) and td["action"].shape == (64, 3)
    assert td["next", "reward"].shape == td["next", "done"].shape == td["next", "terminated"].shape == (64, 1)
    assert td["action"].abs().max() < 1.0  # strictly inside, for the log-likelihood
    assert td["next", "done"].sum() > 0


# ---------------------------------------------------------------------------------------------- defaults
def test_the_papers_defaults_where_torchrls_differ() -> None:
    from torchrl.objectives import CQLLoss, IQLLoss

    def defaults(f):
        return {k: p.default for k, p in inspect.signature(f).parameters.items() if p.default is not p.empty}

    iql, torch_iql = defaults(IQL.__init__), defaults(IQLLoss.__init__)
    assert (iql["expectile"], iql["temperature"]) == (0.7, 3.0) != (torch_iql["expectile"], torch_iql["temperature"])
    assert iql["learning_rate"] == iql["actor_learning_rate"] == 3e-4 and iql["tau"] == 0.005
    cql, torch_cql = defaults(CQL.__init__), defaults(CQLLoss.__init__)
    assert cql["min_q_weight"] == 5.0 != torch_cql["min_q_weight"]
    assert cql["with_lagrange"] is torch_cql["with_lagrange"] is False
    assert cql["num_random"] == torch_cql["num_random"] == 10
    assert (cql["learning_rate"], cql["actor_learning_rate"]) == (3e-4, 1e-4)
    assert CQL.default_policy_kwargs["net_arch"] == [256, 256, 256]
    assert iql["loss_function"] == cql["loss_function"] == "l2"
    assert torch_iql["loss_function"] == torch_cql["loss_function"] == "smooth_l1"
    assert iql["gamma"] == cql["gamma"] == 0.99


def test_the_settings_reach_torchrls_loss(toy_dataset) -> None:
    iql = make(IQL, toy_dataset, expectile=0.8, temperature=2.0, gamma=0.9)
    assert iql.policy.loss_module.expectile == 0.8 and iql.policy.loss_module.temperature == 2.0
    assert float(iql.policy.loss_module._value_estimator.gamma) == pytest.approx(0.9)
    cql = make(CQL, toy_dataset, min_q_weight=2.0, with_lagrange=True, lagrange_thresh=3.0)
    assert cql.policy.loss_module.min_q_weight == 2.0 and cql.policy.loss_module.with_lagrange
    assert "alpha" in cql.policy.optimizer.optimizers


# ---------------------------------------------------------------------------------------------- round trip
@pytest.mark.parametrize("cls", CLASSES, **by_name)
def test_learn_predict_save_load_round_trip(cls, toy_dataset, tmp_path: Path) -> None:
    model = make(cls, toy_dataset)
    model.learn(12)
    assert model.num_timesteps == model._n_updates == 12
    obs = toy_dataset.observations[:5]
    actions, state = model.predict(obs)
    assert actions.shape == (5, 3) and state is None
    assert np.all(actions >= -1) and np.all(actions <= 1)
    single, _ = model.predict(obs[0])
    np.testing.assert_allclose(single, actions[0], rtol=1e-5, atol=1e-6)
    stochastic, _ = model.predict(obs, deterministic=False)
    assert stochastic.shape == (5, 3) and not np.allclose(stochastic, actions)
    model.save(tmp_path / "model")
    with zipfile.ZipFile(tmp_path / "model.zip") as archive:
        data = json.loads(archive.read("data"))
    assert data["algorithm"] == cls.__name__ and "loss_module" not in json.dumps(data["policy_kwargs"])
    loaded = cls.load(tmp_path / "model.zip")
    np.testing.assert_array_equal(loaded.predict(obs)[0], actions)
    assert loaded.policy.reward_scale == model.policy.reward_scale
    for a, b in zip(parameters(model), parameters(loaded)):
        assert th.equal(a, b)


@pytest.mark.parametrize("cls", CLASSES, **by_name)
def test_resume_gives_the_parameters_of_one_uninterrupted_run(cls, tmp_path: Path) -> None:
    whole = make(cls, toy())
    whole.learn(6)
    whole.learn(8, reset_num_timesteps=False)
    first = make(cls, toy())
    first.learn(6)
    first.save(tmp_path / "a", include_optimizer=True)
    second = cls.load(tmp_path / "a.zip", dataset=toy())
    second.learn(8, reset_num_timesteps=False)
    assert second.num_timesteps == second._n_updates == 14
    for a, b in zip(parameters(whole), parameters(second)):
        assert th.equal(a, b)
    # Without the optimizers' moments and the random streams, the continuation differs.
    plain = make(cls, toy())
    plain.learn(6)
    plain.save(tmp_path / "plain", include_optimizer=False)
    again = cls.load(tmp_path / "plain.zip", dataset=toy())
    again.learn(8, reset_num_timesteps=False)
    assert not all(th.equal(a, b) for a, b in zip(parameters(whole), parameters(again)))


def test_a_file_whose_settings_declare_larger_networks_is_refused(toy_dataset, tmp_path: Path) -> None:
    make(IQL, toy_dataset).save(tmp_path / "model")
    with zipfile.ZipFile(tmp_path / "model.zip") as archive:
        entries = {name: archive.read(name) for name in archive.namelist()}
    data = json.loads(entries["data"])
    data["policy_kwargs"]["net_arch"] = [4096, 4096]
    entries["data"] = json.dumps(data).encode()
    with zipfile.ZipFile(tmp_path / "altered.zip", "w") as archive:
        for name, payload in entries.items():
            archive.writestr(name, payload)
    with pytest.raises(ValueError, match="declare"):
        IQL.load(tmp_path / "altered.zip")


# ---------------------------------------------------------------------------------------------- what IQL learns
def bandit(n: int = 512, seed: int = 0) -> TrajectoryDataset:
    """One-step episodes: s in {-1, +1}; the behaviour plays a = +-0.5 with equal odds; reward 1 when
    sign(a) == sign(s), else 0. So Q(s, a) = r and V_tau(s) is the tau-expectile of the rewards seen in s
    (see :func:`bandit_expectations`)."""
    rng = np.random.default_rng(seed)
    s = rng.choice([-1.0, 1.0], size=n)
    a = rng.choice([-0.5, 0.5], size=n)
    rewards = (np.sign(a) == np.sign(s)).astype(np.float32)
    return TrajectoryDataset.from_arrays(
        observations=s[:, None].astype(np.float32),
        actions=a[:, None].astype(np.float32),
        rewards=rewards,
        terminals=np.ones(n, dtype=bool),
        name="bandit",
    )


def bandit_expectations(data: TrajectoryDataset, expectile: float, temperature: float) -> tuple[np.ndarray, ...]:
    """V_tau and the advantage-weighted action in s = -1 and s = +1, exactly, for the data's own share p of
    rewarded actions in each state (about 1/2): the tau-expectile of Bernoulli(p) is
    tau p / (tau p + (1 - tau)(1 - p)), and the policy's mean weighs the better action's +-0.5 by
    p exp(T (1 - V)) against the other's (1 - p) exp(-T V)."""
    s, r = data.observations[:, 0], data.rewards
    p = np.array([r[s == -1].mean(), r[s == 1].mean()])
    value = expectile * p / (expectile * p + (1 - expectile) * (1 - p))
    good, bad = p * np.exp(temperature * (1 - value)), (1 - p) * np.exp(-temperature * value)
    return value, 0.5 * (good - bad) / (good + bad) * np.array([-1.0, 1.0])


@pytest.mark.parametrize("expectile", [0.5, 0.7, 0.9])
def test_iql_learns_the_expectile_value_and_the_better_action(expectile) -> None:
    data = bandit()
    model = make(
        IQL, data, expectile=expectile, learning_rate=3e-3, actor_learning_rate=3e-3, actor_lr_schedule="constant",
        reward_normalization=None, tau=0.05, batch_size=512, policy_kwargs={"net_arch": [32, 32]},
    )  # fmt: skip
    model.learn(400)
    value, action = bandit_expectations(data, expectile, temperature=3.0)
    states = np.array([[-1.0], [1.0]], dtype=np.float32)
    # Seeds 0-3 here: within 0.031 of the exact values after 400 updates (the other expectiles are >= 0.1 away).
    np.testing.assert_allclose(model.state_value(states), value, atol=0.05)
    q_good = model.q_value(states, np.array([[-0.5], [0.5]]))
    q_bad = model.q_value(states, np.array([[0.5], [-0.5]]))
    np.testing.assert_allclose(q_good, [1.0, 1.0], atol=0.05)
    np.testing.assert_allclose(q_bad, [0.0, 0.0], atol=0.05)
    actions, _ = model.predict(states)
    np.testing.assert_allclose(actions[:, 0], action, atol=0.05)


def test_iql_bootstraps_the_next_states_value_with_the_discount() -> None:
    # Two-step episodes with one action: r = 0 then 1 (terminal): V(s0) = gamma, V(s1) = 1.
    n = 256
    obs = np.tile(np.array([[0.0], [1.0]], dtype=np.float32), (n, 1))
    data = TrajectoryDataset.from_arrays(
        observations=obs,
        actions=np.zeros((2 * n, 1), dtype=np.float32),
        rewards=np.tile(np.array([0.0, 1.0], dtype=np.float32), n),
        terminals=np.tile(np.array([False, True]), n),
        name="chain",
    )
    model = make(
        IQL, data, gamma=0.9, learning_rate=3e-3, actor_learning_rate=3e-3, reward_normalization=None, tau=0.05,
        batch_size=128, policy_kwargs={"net_arch": [32, 32]},
    )  # fmt: skip
    model.learn(250)
    # Seeds 0-3: within 1e-4 after 250 updates; gamma = 0.99 or none would give V(s0) 0.99 or 1.0.
    np.testing.assert_allclose(model.state_value(np.array([[0.0], [1.0]], dtype=np.float32)), [0.9, 1.0], atol=0.02)


def test_cql_learns_the_shape_of_q_and_moves_its_policy_toward_the_better_actions() -> None:
    # One-step episodes: s in {-1, +1}, a uniform in [-1, 1], r = 1 - (a - s / 2)^2: the best action is s / 2.
    rng = np.random.default_rng(0)
    n = 512
    s, a = rng.choice([-1.0, 1.0], size=n), rng.uniform(-1, 1, size=n)
    data = TrajectoryDataset.from_arrays(
        observations=s[:, None].astype(np.float32),
        actions=a[:, None].astype(np.float32),
        rewards=(1 - (a - 0.5 * s) ** 2).astype(np.float32),
        terminals=np.ones(n, dtype=bool),
        name="quadratic",
    )
    model = make(
        CQL, data, learning_rate=3e-3, actor_learning_rate=3e-3, alpha_learning_rate=3e-3, tau=0.05, batch_size=128,
        num_random=4, policy_kwargs={"net_arch": [32, 32]},
    )  # fmt: skip
    model.learn(600)
    grid = np.linspace(-1, 1, 9)
    for state, best in ((-1.0, 2), (1.0, 6)):  # grid[2] = -0.5, grid[6] = +0.5
        q = model.q_value(np.full((9, 1), state, dtype=np.float32), grid[:, None])
        assert int(np.argmax(q)) == best, q
    actions, _ = model.predict(np.array([[-1.0], [1.0]], dtype=np.float32))
    assert actions[0, 0] < -0.1 and actions[1, 0] > 0.1


def test_iql_reward_normalization_scales_by_the_return_spread(toy_dataset) -> None:
    model = make(IQL, toy_dataset)
    returns = toy_dataset.episode_returns
    assert float(model.policy.reward_scale) == pytest.approx(1000.0 / (returns.max() - returns.min()), rel=1e-5)
    assert float(make(CQL, toy_dataset).policy.reward_scale) == 1.0


# ---------------------------------------------------------------------------------------------- the harness
def test_the_baselines_suite_and_the_d4rl_suite_name_iql_and_cql() -> None:
    from sb3_modt.benchmark.suite import family_of, load_suite

    suite = load_suite("mini_baselines")
    assert set(suite.algorithms) == {"IQL", "CQL"} and len(suite.seeds) == 3
    assert {d.name for d in suite.datasets} == {
        "hopper-medium-mini",
        "hopper-medium-replay-mini",
        "hopper-medium-expert-mini",
    }
    assert family_of("IQL") == family_of("CQL") == "offline_rl"
    d4rl = load_suite("d4rl")
    assert {"CQL", "IQL"} <= set(d4rl.algorithms) and d4rl.algorithms["IQL"]["kwargs"] == {}
    assert d4rl.attention is not None and "IQL" not in d4rl.attention.algorithms


def test_the_d4rl_table_shows_the_papers_cql_and_iql_numbers_as_reported() -> None:
    from sb3_modt.benchmark.reported import reported_scores
    from sb3_modt.benchmark.suite import load_suite
    from sb3_modt.benchmark.tables import ScoreTable, render_markdown

    suite = load_suite("d4rl")
    datasets, algorithms = [d.name for d in suite.datasets], list(suite.algorithms)
    reported = reported_scores(datasets, algorithms)
    assert reported.loc["hopper-medium", "CQL"] == 58.5 and reported.loc["hopper-medium", "IQL"] == 66.3
    assert reported.loc["walker2d-medium-expert", "IQL"] == 109.6
    import pandas as pd

    empty = pd.DataFrame(np.nan, index=[*datasets, "Total"], columns=algorithms)
    table = render_markdown(ScoreTable(empty, empty.copy(), empty.copy()), reported=reported)
    assert "CQL (reported)" in table and "IQL (reported)" in table and "58.5" in table and "66.3" in table


def test_a_suite_runs_iql_and_cql_through_the_harness(tmp_path: Path) -> None:
    from sb3_modt.benchmark import ResultsFile, parse_suite, render_suite, run_suite

    rng = np.random.default_rng(0)
    n = 200
    np.savez(
        tmp_path / "syn.npz",
        observations=rng.normal(size=(n, 11)).astype(np.float32),
        actions=rng.uniform(-1, 1, size=(n, 3)).astype(np.float32),
        rewards=rng.uniform(0, 3, size=n).astype(np.float32),
        terminals=(np.arange(n) % 50) == 49,
        timeouts=np.zeros(n, dtype=bool),
    )
    suite = parse_suite(
        {
            "name": "baselines-tiny",
            "seeds": 1,
            "updates": 3,
            "eval_episodes": 1,
            "eval_envs": 1,
            "datasets": [{"name": "syn", "source": str(tmp_path / "syn.npz"), "env_id": "Hopper-v5"}],
            "defaults": {"offline_rl": {"batch_size": 16, "policy_kwargs": SMALL}},
            "algorithms": {"IQL": {"class": "IQL"}, "CQL": {"class": "CQL", "kwargs": {"num_random": 2}}},
        }
    )
    counts = run_suite(suite, tmp_path / "out", backend="local", workers=1, threads=1, progress=False)
    rows = ResultsFile(tmp_path / "out" / "results.jsonl").rows()
    assert counts["ok"] == 2, [row.get("error") for row in rows]
    assert {row["algorithm"] for row in rows} == {"IQL", "CQL"}
    render_suite(suite, tmp_path / "out", reps=50)
    table = (tmp_path / "out" / "table.md").read_text()
    assert "IQL" in table and "CQL" in table


@pytest.mark.parametrize("algo", ["iql", "cql"])
def test_the_zoo_configs_default_is_the_class_default(algo: str) -> None:
    from sb3_modt.zoo.config import ALGOS, load_file

    cls = ALGOS[algo]
    defaults = {k: p.default for k, p in inspect.signature(cls.__init__).parameters.items()}
    entry = load_file(algo)["default"]
    for key, value in entry.kwargs.items():
        if key == "policy_kwargs":
            policy = {
                k: p.default for k, p in inspect.signature(cls.policy_aliases["MlpPolicy"].__init__).parameters.items()
            }
            expected = {**policy, **cls.default_policy_kwargs}
            assert all(list(expected[k]) == v if isinstance(v, list) else expected[k] == v for k, v in value.items())
        else:
            assert defaults[key] == value, key
    assert entry.n_timesteps == 1_000_000


@pytest.mark.parametrize("cls", CLASSES, **by_name)
def test_sb3_modt_train_runs_them_from_their_zoo_config(cls, tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    from sb3_modt.cli import main as cli
    from sb3_modt.data.storage import save_dataset

    arrays = toy_arrays(n_episodes=4, length=10)
    arrays["final_next_observations"] = arrays["observations"][9::10]
    arrays["timeouts"] = np.zeros(40, dtype=bool)
    save_dataset(tmp_path / "data" / "hopper-toy", arrays, {"name": "hopper-toy", "env_id": "Hopper-v5"})
    monkeypatch.setenv("SB3_MODT_DATA", str(tmp_path / "data"))
    algo = cls.__name__.lower()
    argv = ["train", "--algo", algo, "--dataset", "hopper-toy", "-f", str(tmp_path / "logs"), "-n", "4"]
    argv += ["--seed", "0", "--eval-freq", "-1", "--verbose", "0", "-params", "batch_size:8"]
    argv += ["policy_kwargs:dict(net_arch=[8])"]
    assert cli(argv) == 0
    model = cls.load(tmp_path / "logs" / algo / "hopper-toy_1" / "hopper-toy.zip")
    assert model.num_timesteps == 4 and model.policy_kwargs["net_arch"] == [8]


def test_importing_them_does_not_import_torchrl() -> None:
    import subprocess
    import sys

    code = (
        "import sys; import sb3_modt; from sb3_modt import IQL, CQL; from sb3_modt.benchmark.suite import "
        "algorithm_classes; algorithm_classes(); import sb3_modt.zoo.config; print('torchrl' in sys.modules)"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"


@pytest.mark.parametrize("cls", CLASSES, **by_name)
def test_callbacks_fire_once_per_update_and_the_logger_gets_each_networks_loss(cls, tmp_path: Path) -> None:
    from stable_baselines3.common.callbacks import BaseCallback
    from stable_baselines3.common.logger import configure

    class Count(BaseCallback):
        calls = 0

        def _on_step(self) -> bool:
            Count.calls += 1
            return True

    model = make(cls, toy())
    model.set_logger(configure(str(tmp_path), ["csv"]))
    model.learn(6, callback=Count(), log_interval=3)
    assert Count.calls == 6
    header = (tmp_path / "progress.csv").read_text().splitlines()[0].split(",")
    expected = {"train/loss_actor", "train/loss_qvalue"} | (
        {"train/loss_value"} if cls is IQL else {"train/loss_cql", "train/alpha"}
    )
    assert expected <= set(header), header

"""MODT, MOTRDT, DT, ODTO and BC as SB3 algorithms: learn, predict, save/load, callbacks, errors."""

from __future__ import annotations

import csv

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from conftest import TINY, TINY_KWARGS, make_model, model_list, parameters, toy_arrays
from stable_baselines3.common.callbacks import (
    BaseCallback,
    CallbackList,
    CheckpointCallback,
    EvalCallback,
    ProgressBarCallback,
    StopTrainingOnMaxEpisodes,
)
from stable_baselines3.common.evaluation import evaluate_policy
from stable_baselines3.common.logger import configure
from stable_baselines3.common.vec_env import DummyVecEnv

from sb3_modt import BC, DT, MODT, MOTRDT, ODTO
from sb3_modt.data import TrajectoryDataset
from sb3_modt.evaluation import OfflineEvalCallback, evaluate

TRANSFORMERS = [MODT, MOTRDT, DT, ODTO]
MODEL_LIST = model_list()
make = make_model


def rollout(model, observations: np.ndarray, starts: np.ndarray) -> np.ndarray:
    """Actions of a predict loop over (steps, n_envs, obs_dim) with the given episode starts."""
    state, actions = None, []
    for obs, start in zip(observations, starts):
        action, state = model.predict(obs, state=state, episode_start=start, reward=np.ones(len(obs)))
        actions.append(action)
    return np.stack(actions)


@pytest.mark.parametrize("cls", MODEL_LIST, ids=lambda c: c.__name__)
def test_loss_decreases_on_a_learnable_toy_dataset(cls, toy_dataset) -> None:
    model = make(cls, toy_dataset, batch_size=32, learning_rate=3e-3, warmup_steps=1)
    first = model.train(5)["loss"]
    model.train(150)
    last = model.train(10)["loss"]
    assert last < first - 0.1, (first, last)


@pytest.mark.parametrize(("cls", "weight_index", "head"), [
    (MODT, 1, "state_head"), (MODT, 2, "return_head"), (MOTRDT, 3, "region_head"), (MOTRDT, 0, "action_head"),
])  # fmt: skip
def test_a_zero_loss_weight_removes_that_heads_gradient(cls, weight_index, head, toy_dataset) -> None:
    for weight, expect_gradient in ((0.0, False), (0.5, True)):
        weights = [0.5] * cls.n_loss_terms
        weights[weight_index] = weight
        model = make(cls, toy_dataset, loss_weights=weights, return_mode="predicted" if weights[2] else "subtract")
        loss, _ = model._loss_terms(model._batch_to_tensors(model.sampler.sample(8)))
        loss.backward()
        gradient = getattr(model.policy, head).linear.weight.grad
        has_gradient = gradient is not None and bool(gradient.abs().sum() > 0)
        assert has_gradient == expect_gradient


@pytest.mark.parametrize("cls", MODEL_LIST, ids=lambda c: c.__name__)
def test_save_then_load_gives_the_same_actions(cls, toy_dataset, tmp_path) -> None:
    model = make(cls, toy_dataset)
    model.train(3)
    observations = np.random.default_rng(0).normal(size=(6, 2, 11)).astype(np.float32)
    starts = np.zeros((6, 2), dtype=bool)
    starts[0] = True
    before = rollout(model, observations, starts)
    model.save(tmp_path / "model")
    loaded = cls.load(tmp_path / "model.zip")
    np.testing.assert_array_equal(rollout(loaded, observations, starts), before)
    assert loaded.num_timesteps == model.num_timesteps and loaded._n_updates == 3


@pytest.mark.parametrize("cls", MODEL_LIST, ids=lambda c: c.__name__)
def test_the_same_seed_gives_identical_parameters(cls, toy_dataset) -> None:
    dropout = {} if cls is BC else {"policy_kwargs": {**TINY, "dropout": 0.1}}
    a, b = make(cls, toy_dataset, seed=7, **dropout), make(cls, toy_dataset, seed=7, **dropout)
    a.train(4)
    b.train(4)
    for p, q in zip(parameters(a), parameters(b)):
        th.testing.assert_close(p, q, rtol=0, atol=0)
    c = make(cls, toy_dataset, seed=8, **dropout)
    assert not all(th.equal(p, q) for p, q in zip(parameters(a), parameters(c)))


@pytest.mark.parametrize("cls", TRANSFORMERS, ids=lambda c: c.__name__)
def test_batched_predict_equals_per_env_predict(cls, toy_dataset) -> None:
    model = make(cls, toy_dataset, context_len=3)
    rng = np.random.default_rng(1)
    observations = rng.normal(size=(7, 3, 11)).astype(np.float32)
    starts = np.zeros((7, 3), dtype=bool)
    starts[0] = True
    starts[2, 1] = True  # env 1 restarts mid-way: its context is shorter than the others'
    starts[5, 2] = True
    batched = rollout(model, observations, starts)
    for env in range(3):
        alone = rollout(model, observations[:, env : env + 1], starts[:, env : env + 1])
        np.testing.assert_allclose(batched[:, env], alone[:, 0], rtol=1e-4, atol=1e-5)


def test_predicted_next_return_comes_from_the_return_head(toy_dataset) -> None:
    model = make(MODT, toy_dataset)
    obs = np.zeros((2, 11), dtype=np.float32)
    _, state = model.predict(obs)
    assert state.returns[:, 0] == pytest.approx(7.2)  # the Hopper prompt 7200, scaled by 1e-3
    assert not np.allclose(state.next_return, 7.2)  # replaced by the return head's g_2
    _, state = model.predict(obs, state=state, episode_start=np.array([False, True]))
    assert state.returns[0, 1] == state.next_return[0] or state.length[0] == 2
    assert state.length.tolist() == [2, 1]


def test_reward_subtraction_needs_the_reward_and_uses_it(toy_dataset) -> None:
    model = make(DT, toy_dataset)
    obs = np.zeros((1, 11), dtype=np.float32)
    _, state = model.predict(obs)
    with pytest.raises(ValueError, match="reward: return_mode='subtract'"):
        model.predict(obs, state=state, episode_start=np.zeros(1, dtype=bool))
    _, state = model.predict(obs, state=state, episode_start=np.zeros(1, dtype=bool), reward=np.array([500.0]))
    assert state.returns[0, 1] == pytest.approx(3.6 - 0.5)  # DT's Hopper prompt 3600, scaled by 1e-3


def test_dt_defaults_are_chen_et_als_and_odto_defaults_zheng_et_als(toy_dataset) -> None:
    dt = DT("TransformerPolicy", dataset=toy_dataset, policy_kwargs={"embed_dim": 16}, seed=0)
    assert isinstance(dt.policy.optimizer, th.optim.AdamW)
    assert dt.policy.optimizer.param_groups[0]["weight_decay"] == 1e-4
    assert dt.policy.embed_timestep is not None and dt.policy.config.n_layer == 3 and dt.policy.config.n_head == 1
    assert (dt.target_return, dt.batch_size, dt.learning_rate) == (3600.0, 64, 1e-4)
    odto = ODTO("TransformerPolicy", dataset=toy_dataset, policy_kwargs={"embed_dim": 16}, seed=0)
    assert type(odto.policy.optimizer).__name__ == "Lamb" and odto.policy.embed_timestep is None
    assert odto.policy.action_head.likelihood == "tanh" and odto.target_return == 3600.0
    modt = MODT("TransformerPolicy", dataset=toy_dataset, policy_kwargs={"embed_dim": 16}, seed=0)
    assert modt.target_return == 7200.0 and type(modt.policy.optimizer).__name__ == "Lamb"
    # "MO-DT with only its action objective", the ablation beside DT, stays one setting away.
    only_action = MODT("TransformerPolicy", dataset=toy_dataset, loss_weights=(1, 0, 0), return_mode="subtract")
    assert set(only_action._read_tokens()) == {"action_nll"}


@pytest.mark.parametrize("cls", [MODT, DT], ids=lambda c: c.__name__)
def test_eval_context_len_bounds_the_context_predict_keeps(cls, toy_dataset) -> None:
    model = make(cls, toy_dataset, eval_context_len=2)
    obs = np.zeros((3, 11), dtype=np.float32)
    state = None
    for _ in range(5):
        _, state = model.predict(obs, state=state, reward=np.ones(3))
    assert state.context_len == 2 and state.length.tolist() == [2, 2, 2]
    with pytest.raises(ValueError, match="eval_context_len"):
        make(cls, toy_dataset, eval_context_len=5)  # more than context_len = 4


def test_single_observation_gives_a_single_action(toy_dataset) -> None:
    model = make(MOTRDT, toy_dataset)
    action, state = model.predict(np.zeros(11, dtype=np.float32))
    assert action.shape == (3,) and state.n_envs == 1
    assert np.all(np.abs(action) <= 1.0)


def test_wrong_observation_shape_names_both_shapes(toy_dataset) -> None:
    model = make(MODT, toy_dataset)
    with pytest.raises(ValueError, match=r"shape \(4, 7\) matches neither the observation space \(11,\)"):
        model.predict(np.zeros((4, 7)))
    with pytest.raises(ValueError, match="non-finite"):
        model.predict(np.full(11, np.nan))


def test_env_and_dataset_with_different_shapes_are_refused() -> None:
    dataset = TrajectoryDataset.from_arrays(**toy_arrays(obs_dim=5), env_id="Hopper-v5")
    with pytest.raises(ValueError, match=r"observation shape \(5,\).*env's observation shape \(11,\)"):
        MODT("TransformerPolicy", env=gym.make("Hopper-v5"), dataset=dataset, **TINY_KWARGS)


def test_target_return_is_required_outside_the_papers_environments() -> None:
    dataset = TrajectoryDataset.from_arrays(**toy_arrays(), env_id="Pendulum-v1")
    with pytest.raises(ValueError, match="target_return"):
        MODT("TransformerPolicy", dataset=dataset, **TINY_KWARGS)
    MODT("TransformerPolicy", dataset=dataset, target_return=100.0, **TINY_KWARGS)


def test_learn_counts_updates_logs_the_paper_terms_and_continues(toy_dataset, tmp_path) -> None:
    model = make(MOTRDT, toy_dataset)
    model.set_logger(configure(str(tmp_path), ["csv"]))
    model.learn(6, log_interval=3)
    assert model.num_timesteps == 6 and model._n_updates == 6
    with open(tmp_path / "progress.csv") as handle:
        keys = set(next(csv.reader(handle)))
    assert {"train/loss", "train/action_nll", "train/state_nll", "train/return_nll", "train/region_bce",
            "train/learning_rate", "time/updates_per_s"} <= keys  # fmt: skip
    model.learn(4, reset_num_timesteps=False)
    assert model.num_timesteps == 10


def test_warmup_raises_the_learning_rate_linearly(toy_dataset) -> None:
    model = make(MODT, toy_dataset, learning_rate=1e-3, warmup_steps=10)
    rates = [model.train(1)["learning_rate"] for _ in range(12)]
    np.testing.assert_allclose(rates[:10], np.arange(1, 11) * 1e-4)
    assert rates[-1] == pytest.approx(1e-3)


def test_sb3_callbacks_work_without_an_env(toy_dataset, tmp_path) -> None:
    model = make(MODT, toy_dataset)
    checkpoints = CheckpointCallback(save_freq=4, save_path=str(tmp_path), name_prefix="modt")
    model.learn(8, callback=[checkpoints, ProgressBarCallback()])
    saved = sorted(p.name for p in tmp_path.glob("modt_*.zip"))
    assert saved == ["modt_4_steps.zip", "modt_8_steps.zip"]
    assert MODT.load(tmp_path / saved[-1]).num_timesteps == 8


@pytest.mark.parametrize("nesting", ["alone", "in_a_list", "after_eval"])
def test_stop_training_on_max_episodes_is_refused_before_training(nesting, toy_dataset) -> None:
    model = make(MODT, toy_dataset)
    stop = StopTrainingOnMaxEpisodes(max_episodes=2)
    callback = {
        "alone": stop,
        "in_a_list": CallbackList([ProgressBarCallback(), stop]),
        "after_eval": EvalCallback(
            DummyVecEnv([lambda: gym.make("Hopper-v5", max_episode_steps=5)]), callback_after_eval=stop, eval_freq=2
        ),
    }[nesting]
    with pytest.raises(ValueError, match="callback: StopTrainingOnMaxEpisodes counts env episodes, and offline"):
        model.learn(4, callback=callback)
    assert model._n_updates == 0 and not model._learning


def test_callbacks_count_one_step_per_update_with_a_multi_env_eval_env(toy_dataset, tmp_path) -> None:
    env = DummyVecEnv([lambda: gym.make("Hopper-v5", max_episode_steps=5)] * 4)
    model = MODT("TransformerPolicy", env=env, dataset=toy_dataset, **TINY_KWARGS)
    progress = ProgressBarCallback()
    checkpoints = CheckpointCallback(save_freq=10, save_path=str(tmp_path), name_prefix="modt")
    seen = []

    class Record(BaseCallback):
        def _on_step(self) -> bool:
            seen.append((self.training_env.num_envs, self.training_env.observation_space))
            return True

    model.learn(30, callback=[progress, checkpoints, Record()])
    assert progress.pbar.n == 30 and progress.pbar.total == 30  # not 120/30
    assert seen == [(1, env.observation_space)] * 30  # one step per update; the env's other attributes
    assert sorted(p.name for p in tmp_path.glob("modt_*.zip")) == [
        "modt_10_steps.zip",
        "modt_20_steps.zip",
        "modt_30_steps.zip",
    ]
    assert model.get_env() is env  # outside learn, the env itself


@pytest.mark.parametrize("attached", [True, False], ids=["env_attached", "no_env"])
def test_eval_callbacks_on_a_real_mujoco_env(attached, toy_dataset, tmp_path, recwarn) -> None:
    eval_env = DummyVecEnv([lambda: gym.make("Hopper-v5", max_episode_steps=20)])
    model = MODT("TransformerPolicy", env=eval_env if attached else None, dataset=toy_dataset, **TINY_KWARGS)
    sb3_eval = EvalCallback(eval_env, n_eval_episodes=1, eval_freq=3, log_path=str(tmp_path / "sb3"), verbose=0)
    ours = OfflineEvalCallback(eval_env, n_eval_episodes=1, eval_freq=3, log_path=str(tmp_path))
    model.learn(3, callback=[sb3_eval, ours])
    # Offline training has no training env to differ from the eval env: SB3's type warning is not raised.
    assert not [w for w in recwarn if "not of the same type" in str(w.message)]
    assert len(sb3_eval.evaluations_results) == 1 and len(ours.evaluations_normalized) == 1
    assert np.load(tmp_path / "evaluations.npz")["normalized_scores"].shape == (1,)


@pytest.mark.parametrize("cls", [MODT, MOTRDT], ids=lambda c: c.__name__)
def test_evaluate_policy_runs_on_a_real_mujoco_env(cls, toy_dataset) -> None:
    model = make(cls, toy_dataset)
    mean, _ = evaluate_policy(model, gym.make("Hopper-v5", max_episode_steps=30), n_eval_episodes=2)
    assert np.isfinite(mean)


@pytest.mark.parametrize("cls", [DT, BC], ids=lambda c: c.__name__)
def test_vectorized_evaluation_reports_normalized_scores(cls, toy_dataset) -> None:
    model = make(cls, toy_dataset)
    result = evaluate(model, DummyVecEnv([lambda: gym.make("Hopper-v5", max_episode_steps=15)] * 2), n_episodes=3)
    assert len(result.returns) == 3 and result.normalized is not None
    np.testing.assert_allclose(result.normalized, 100 * (result.returns + 20.272305) / (3234.3 + 20.272305))


def test_bf16_training_follows_the_fp32_loss_curve(toy_dataset) -> None:
    curves = {}
    for precision in ("fp32", "bf16"):
        model = make(MODT, toy_dataset, precision=precision, batch_size=32, learning_rate=3e-3, warmup_steps=1)
        curves[precision] = [model.train(20)["loss"] for _ in range(6)]
    assert curves["bf16"][-1] < curves["bf16"][0] - 0.1
    np.testing.assert_allclose(curves["bf16"], curves["fp32"], atol=0.25 * abs(curves["fp32"][0]) + 0.3)


def test_model_without_dataset_or_env_is_refused() -> None:
    with pytest.raises(ValueError, match="dataset: give a dataset"):
        MODT("TransformerPolicy", policy_kwargs=TINY)


@pytest.mark.parametrize("cls", [MODT, DT], ids=lambda c: c.__name__)
def test_absurdly_large_inputs_still_give_actions_inside_the_bounds(cls, toy_dataset) -> None:
    model = make(cls, toy_dataset)
    action, state = model.predict(np.full(11, 1e30, dtype=np.float32))
    action, state = model.predict(np.full(11, -1e30, dtype=np.float32), state=state, reward=1e30)
    assert np.all(np.isfinite(action)) and np.all(np.abs(action) <= 1.0)


@pytest.mark.parametrize("cls", [MODT, MOTRDT], ids=lambda c: c.__name__)
def test_predicted_next_return_equals_the_return_head_on_the_full_sequence(cls, toy_dataset) -> None:
    model = make(cls, toy_dataset, context_len=3)
    policy = model.policy
    rng = np.random.default_rng(2)
    state = None
    for step in range(5):  # past the context length, so the window slides
        _, state = model.predict(rng.normal(size=(2, 11)).astype(np.float32), state=state)
        steps = int(state.length.max())
        tensor = lambda a: th.from_numpy(np.ascontiguousarray(a[:, :steps]))  # noqa: E731, B023 (used in this iteration only)
        with th.no_grad():
            hidden = policy.hidden_states(
                tensor(state.observations), tensor(state.returns), tensor(state.actions), tensor(state.timesteps),
                None if state.regions is None else tensor(state.regions),
            )  # fmt: skip
            expected = policy.return_head.mode(hidden[np.arange(2), state.length - 1, policy.action_token]).squeeze(-1)
        np.testing.assert_allclose(state.next_return, expected.numpy(), rtol=1e-4, atol=1e-5, err_msg=f"step {step}")


@pytest.mark.parametrize("cls", [MODT, BC], ids=lambda c: c.__name__)
def test_set_random_seed_after_construction_reseeds_the_sampler_and_dropout(cls, toy_dataset) -> None:
    dropout = {} if cls is BC else {"policy_kwargs": {**TINY, "dropout": 0.1}}
    trained = {}
    for seed in (1, 7, 1):
        model = make(cls, toy_dataset, seed=0, **dropout)
        model.set_random_seed(seed)
        assert model.seed == seed
        model.train(4)
        trained.setdefault(seed, []).append(parameters(model))
    (first, again), (other,) = trained[1], trained[7]
    for p, q in zip(first, again):
        th.testing.assert_close(p, q, rtol=0, atol=0)
    assert not all(th.equal(p, q) for p, q in zip(first, other))
    # The sampler draws what a sampler seeded with the new seed draws.
    model = make(cls, toy_dataset, seed=0)
    expected = type(model.sampler)(toy_dataset, context_len=model.sampler.context_len, seed=5).sample(8)
    model.set_random_seed(5)
    np.testing.assert_array_equal(model.sampler.sample(8).observations, expected.observations)
    if cls is not BC:  # dropout: the same stream whatever the constructor's seed was
        a, b = make(cls, toy_dataset, seed=0, **dropout), make(cls, toy_dataset, seed=3, **dropout)
        b.policy.load_state_dict(a.policy.state_dict())
        for m in (a, b):
            m.set_random_seed(11)
        a.train(3)
        b.train(3)
        for p, q in zip(parameters(a), parameters(b)):
            th.testing.assert_close(p, q, rtol=0, atol=0)


@pytest.mark.parametrize("fails", [False, True], ids=["returns", "raises"])
def test_evaluate_closes_the_vec_env_it_makes(fails, toy_dataset, monkeypatch) -> None:
    import sb3_modt.evaluation as evaluation

    made = []

    def make_and_watch(*args, **kwargs):
        env = evaluation.make_vec_env.__wrapped__(*args, **kwargs)
        env.closed_by_evaluate = False
        close = env.close

        def watched_close():
            env.closed_by_evaluate = True
            close()

        env.close = watched_close
        made.append(env)
        return env

    make_and_watch.__wrapped__ = evaluation.make_vec_env
    monkeypatch.setattr(evaluation, "make_vec_env", make_and_watch)
    model = make(DT, toy_dataset)
    if fails:
        monkeypatch.setattr(model, "predict", lambda *a, **k: (_ for _ in ()).throw(RuntimeError("boom")))
        with pytest.raises(RuntimeError, match="boom"):
            evaluate(model, "Hopper-v5", n_episodes=2, n_envs=2, seed=0)
    else:
        result = evaluate(model, "Hopper-v5", n_episodes=2, n_envs=2, seed=0)
        assert len(result.returns) == 2 and result.normalized is not None
    (env,) = made
    assert env.closed_by_evaluate
    # A VecEnv the caller passes stays open: it is the caller's.
    mine = DummyVecEnv([lambda: gym.make("Hopper-v5", max_episode_steps=5)])
    mine.close = lambda: pytest.fail("evaluate closed the caller's env")
    if not fails:
        evaluate(model, mine, n_episodes=1)


@pytest.mark.parametrize("key", ["state_from", "reward_scale", "n_bins", "nll_reduction"])
def test_policy_kwargs_that_the_algorithm_sets_itself_are_refused_by_name(key, toy_dataset) -> None:
    with pytest.raises(ValueError, match=f"policy_kwargs: \\['{key}'\\].*pass {key}="):
        MOTRDT("TransformerPolicy", dataset=toy_dataset, **{**TINY_KWARGS, "policy_kwargs": {**TINY, key: None}})

"""Discrete actions (Discrete, MultiDiscrete) for MODT, DT, ODTO and BC, and the refusal of unsupported spaces."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
import torch as th
import torch.nn.functional as F
from gymnasium import spaces
from stable_baselines3.common.vec_env import DummyVecEnv

from sb3_modt import BC, DT, MODT, MOTRDT, ODTO
from sb3_modt.common.actions import ActionCoding
from sb3_modt.common.heads import CategoricalHead
from sb3_modt.data import DatasetError, TrajectoryDataset, check_spaces
from sb3_modt.evaluation import evaluate

ALGORITHMS = [MODT, DT, ODTO, BC]
TINY = {"embed_dim": 16, "n_layer": 1, "n_head": 1, "dropout": 0.0}
CARTPOLE = gym.make("CartPole-v1")


def cartpole_arrays(n_episodes: int = 10, length: int = 20, seed: int = 0) -> dict[str, np.ndarray]:
    """CartPole-shaped episodes whose action is a function of the observation (push towards the pole's side)."""
    rng = np.random.default_rng(seed)
    n = n_episodes * length
    observations = rng.normal(size=(n, 4)).astype(np.float32)
    terminals = np.zeros(n, dtype=bool)
    terminals[length - 1 :: length] = True
    actions = (observations[:, 2] > 0).astype(np.int64)
    return {"observations": observations, "actions": actions, "rewards": np.ones(n, np.float32), "terminals": terminals}


def cartpole_dataset(**kwargs: int) -> TrajectoryDataset:
    return TrajectoryDataset.from_arrays(
        **cartpole_arrays(**kwargs),
        action_space=CARTPOLE.action_space,
        observation_space=CARTPOLE.observation_space,
        env_id="CartPole-v1",
        name="toy-cartpole",
    )


def make(cls: type, dataset: TrajectoryDataset, **kwargs: object) -> MODT | BC:
    if cls is BC:
        return BC("MlpPolicy", dataset=dataset, batch_size=8, seed=0, policy_kwargs={"net_arch": [16]}, **kwargs)
    settings = dict(batch_size=8, context_len=4, warmup_steps=2, seed=0, policy_kwargs=TINY, target_return=30.0)
    return cls("TransformerPolicy", dataset=dataset, **{**settings, **kwargs})  # type: ignore[no-any-return]


def vec_env(n_envs: int = 2, seed: int = 0) -> DummyVecEnv:
    env = DummyVecEnv([lambda: gym.make("CartPole-v1") for _ in range(n_envs)])
    env.seed(seed)
    return env


def rollout(policy: object, env: DummyVecEnv, steps: int, deterministic: bool = True) -> list[np.ndarray]:
    """The actions ``policy`` takes over ``steps`` steps of ``env``, episode starts and rewards handed back."""
    observations, state, starts = env.reset(), None, np.ones(env.num_envs, dtype=bool)
    rewards, taken = np.zeros(env.num_envs, dtype=np.float32), []
    for _ in range(steps):
        actions, state = policy.predict(  # type: ignore[attr-defined]
            observations, state=state, episode_start=starts, deterministic=deterministic, reward=rewards
        )
        taken.append(actions)
        observations, rewards, dones, _ = env.step(actions)
        starts = dones
    return taken


# ---------------------------------------------------------------------- the data and the coding
def test_integer_actions_make_a_discrete_dataset_with_one_hot_network_actions() -> None:
    arrays = cartpole_arrays()
    column = {**arrays, "actions": arrays["actions"][:, None]}  # (N, 1) reads as (N,)
    for given in (arrays, column):
        dataset = TrajectoryDataset.from_arrays(**given)
        assert dataset.action_space == spaces.Discrete(2)
        assert dataset.actions.dtype == np.int64 and dataset.actions.shape == (200,)
        np.testing.assert_array_equal(dataset.scaled_actions, np.eye(2, dtype=np.float32)[arrays["actions"]])


def test_episodes_of_integer_actions_make_a_discrete_dataset() -> None:
    arrays = cartpole_arrays(n_episodes=2)
    episodes = [{key: arrays[key][i * 20 : (i + 1) * 20] for key in ("observations", "actions", "rewards")}
                for i in range(2)]  # fmt: skip
    dataset = TrajectoryDataset.from_episodes(episodes)
    assert dataset.action_space == spaces.Discrete(2)
    np.testing.assert_array_equal(dataset.actions, arrays["actions"])


def test_actions_outside_the_discrete_space_are_refused_naming_the_transition() -> None:
    arrays = cartpole_arrays()
    arrays["actions"][23] = 2
    with pytest.raises(ValueError, match=r"actions: transition 23 \(episode 1\) is outside the action space Discrete"):
        TrajectoryDataset.from_arrays(**arrays, action_space=spaces.Discrete(2))


@pytest.mark.parametrize(
    "space, actions",
    [
        (spaces.Discrete(3, start=1), np.array([1, 3, 2])),
        (spaces.MultiDiscrete([3, 2], start=[-1, 0]), np.array([[-1, 1], [1, 0], [0, 1]])),
        (spaces.Box(-2.0, 2.0, (2,)), np.array([[-2.0, 1.0], [0.5, 2.0], [0.0, 0.0]], dtype=np.float32)),
    ],
    ids=["discrete-start", "multidiscrete", "box"],
)
def test_the_action_coding_decodes_what_it_encodes(space: spaces.Space, actions: np.ndarray) -> None:
    coding = ActionCoding.from_space(space)
    coded = coding.encode(actions)
    assert coded.shape == (3, coding.width)
    decoded = coding.decode(coded)
    np.testing.assert_allclose(decoded, actions, atol=1e-6)
    assert decoded.dtype == space.dtype and all(space.contains(action) for action in decoded)


def test_the_categorical_nll_is_the_cross_entropy_summed_over_entries() -> None:
    th.manual_seed(0)
    head = CategoricalHead(8, (3, 2), reduction="sum")
    hidden, indices = th.randn(4, 5, 8), th.stack([th.randint(0, 3, (4, 5)), th.randint(0, 2, (4, 5))], -1)
    target = th.cat([F.one_hot(indices[..., 0], 3), F.one_hot(indices[..., 1], 2)], -1).float()
    logits = head.logits(hidden)
    expected = F.cross_entropy(logits[..., :3].reshape(-1, 3), indices[..., 0].reshape(-1), reduction="none") + (
        F.cross_entropy(logits[..., 3:].reshape(-1, 2), indices[..., 1].reshape(-1), reduction="none")
    )
    th.testing.assert_close(head.nll(hidden, target), expected.view(4, 5))


def test_categorical_draws_follow_the_softmax_and_zero_noise_gives_the_mode() -> None:
    th.manual_seed(0)
    head = CategoricalHead(4, (3,))
    hidden = th.randn(1, 4).expand(4000, 4)
    draws = head.sample(hidden).mean(dim=0)
    th.testing.assert_close(draws, th.softmax(head.logits(hidden[:1]), -1)[0], atol=0.03, rtol=0)
    th.testing.assert_close(head.sample(hidden[:1], th.zeros(1, 3)), head.mode(hidden[:1]))


# ---------------------------------------------------------------------- training and acting
@pytest.mark.parametrize("cls", ALGORITHMS, ids=lambda cls: cls.__name__)
def test_each_algorithm_trains_and_acts_with_integer_actions_in_a_vec_env(cls: type) -> None:
    model = make(cls, cartpole_dataset()).learn(4)
    env = vec_env()
    for deterministic in (True, False):
        for actions in rollout(model, env, steps=5, deterministic=deterministic):
            assert actions.shape == (2,) and actions.dtype == np.int64
            assert all(env.action_space.contains(action) for action in actions)
    result = evaluate(model, env, n_episodes=2)
    assert len(result.returns) == 2 and result.normalized is None  # CartPole has no D4RL references


@pytest.mark.parametrize("cls", [MODT, BC], ids=lambda cls: cls.__name__)
def test_deterministic_actions_are_the_argmax_of_the_head_logits(cls: type) -> None:
    model = make(cls, cartpole_dataset()).learn(4)
    observations = vec_env().reset()
    actions, state = model.predict(observations, deterministic=True)
    policy = model.policy
    with th.no_grad():
        if cls is BC:
            logits = policy.action_head.logits(policy.features(th.as_tensor(observations)))
        else:
            tensors = [th.as_tensor(getattr(state, key)[:, :1]) for key in ("observations", "returns", "actions")]
            hidden = policy.hidden_states(*tensors, th.as_tensor(state.timesteps[:, :1]))
            logits = policy.action_head.logits(hidden[:, 0, policy.state_token])
    np.testing.assert_array_equal(actions, logits.argmax(dim=-1).numpy())


def test_the_cross_entropy_of_the_actions_falls_on_a_learnable_task() -> None:
    model = make(MODT, cartpole_dataset(n_episodes=20), learning_rate=3e-3, batch_size=16)
    before = np.mean([model.train(1)["action_nll"] for _ in range(5)])
    model.train(80)
    after = np.mean([model.train(1)["action_nll"] for _ in range(5)])
    assert before > 0.6 and after < 0.75 * before  # ln 2 = 0.69: chance for two actions


def test_multidiscrete_actions_train_act_and_export(tmp_path) -> None:
    from sb3_modt.deploy import OnnxPolicy, export_onnx

    arrays = cartpole_arrays()
    arrays["actions"] = np.stack([arrays["actions"], (arrays["observations"][:, 0] > 0) * 2], axis=1)
    dataset = TrajectoryDataset.from_arrays(**arrays, action_space=spaces.MultiDiscrete([2, 3]))
    model = make(MODT, dataset).learn(4)
    observations = arrays["observations"][:3]
    actions, _ = model.predict(observations)
    assert actions.shape == (3, 2) and actions.dtype == np.int64
    assert all(dataset.action_space.contains(action) for action in actions)
    exported = OnnxPolicy(export_onnx(model, tmp_path / "policy.onnx"))
    np.testing.assert_array_equal(exported.predict(observations)[0], actions)


# ---------------------------------------------------------------------- files and deployment
@pytest.mark.parametrize("cls", ALGORITHMS, ids=lambda cls: cls.__name__)
def test_a_loaded_model_takes_the_same_actions(cls: type, tmp_path) -> None:
    model = make(cls, cartpole_dataset()).learn(4)
    model.save(tmp_path / "model")
    loaded = cls.load(tmp_path / "model.zip", env=vec_env())
    assert loaded.action_space == spaces.Discrete(2)
    for mine, theirs in zip(rollout(model, vec_env(), 8), rollout(loaded, vec_env(), 8), strict=True):
        np.testing.assert_array_equal(mine, theirs)


@pytest.mark.parametrize("cls", [MODT, BC], ids=lambda cls: cls.__name__)
def test_training_resumed_from_a_file_continues_exactly(cls: type, tmp_path) -> None:
    dataset = cartpole_dataset()
    whole = make(cls, dataset).learn(6)
    half = make(cls, dataset).learn(3)
    half.save(tmp_path / "half")
    resumed = cls.load(tmp_path / "half.zip", dataset=dataset).learn(3, reset_num_timesteps=False)
    for mine, theirs in zip(whole.policy.parameters(), resumed.policy.parameters(), strict=True):
        th.testing.assert_close(mine, theirs, rtol=0, atol=0)


@pytest.mark.parametrize("cls", ALGORITHMS, ids=lambda cls: cls.__name__)
def test_the_exported_policy_takes_the_same_integer_actions(cls: type, tmp_path) -> None:
    from sb3_modt.deploy import OnnxPolicy, export_onnx

    model = make(cls, cartpole_dataset()).learn(4)
    exported = OnnxPolicy(export_onnx(model, tmp_path / "policy.onnx"), seed=0)
    for mine, theirs in zip(rollout(model, vec_env(), 30), rollout(exported, vec_env(), 30), strict=True):
        np.testing.assert_array_equal(mine, theirs)
        assert theirs.dtype == np.int64
    drawn = np.concatenate(rollout(exported, vec_env(), 10, deterministic=False))
    assert all(CARTPOLE.action_space.contains(action) for action in drawn)


# ---------------------------------------------------------------------- what is refused, and why
def test_motrdt_refuses_discrete_actions_saying_why_and_what_to_use() -> None:
    why = r"action space Discrete\(2\) is not supported by MOTRDT \(MO-TRDT's action regions .* J_3 would duplicate"
    with pytest.raises(ValueError, match=f"dataset: {why}.*use MODT for discrete actions"):
        MOTRDT("TransformerPolicy", dataset=cartpole_dataset(), target_return=1.0)
    with pytest.raises(ValueError, match=f"env: {why}"):
        MOTRDT("TransformerPolicy", env="CartPole-v1", target_return=1.0)


@pytest.mark.parametrize("name", ["IQL", "CQL"])
def test_the_value_based_baselines_refuse_discrete_actions(name: str) -> None:
    import sb3_modt

    with pytest.raises(ValueError, match=rf"not supported by {name} \(.*DiscreteIQLLoss and DiscreteCQLLoss"):
        getattr(sb3_modt, name)("MlpPolicy", dataset=cartpole_dataset())


def test_online_fine_tuning_refuses_discrete_actions() -> None:
    model = make(ODTO, cartpole_dataset())
    with pytest.raises(ValueError, match=r"online fine-tuning \(ODT\) needs Box actions, not Discrete\(2\)"):
        model.learn_online(10, env="CartPole-v1")


class _Env(gym.Env):
    def __init__(self, observation_space: spaces.Space, action_space: spaces.Space) -> None:
        self.observation_space, self.action_space = observation_space, action_space

    def reset(self, *, seed=None, options=None):
        return self.observation_space.sample(), {}

    def step(self, action):
        return self.observation_space.sample(), 0.0, False, False, {}


FLAT, BOX = spaces.Box(-1.0, 1.0, (4,)), spaces.Box(-1.0, 1.0, (3,))
SUPPORTED = (
    r"MODT supports flat Box \(shape \(n,\)\), image Box .* or Dict of Box, Discrete, MultiDiscrete and MultiBinary "
    r"entries \(no nested Dict, Tuple or Text\) observations and Box \(finite bounds\), Discrete or MultiDiscrete"
)


@pytest.mark.parametrize(
    "observation_space, action_space, problem",
    [
        (spaces.Dict({"a": spaces.Dict({"b": FLAT})}), BOX, r"observation space Dict\('a': Dict.* is not supported;"),
        (spaces.Dict({"image": FLAT, "mission": spaces.Text(8)}), BOX, r"observation space Dict\(.*Text.* is not "),
        (spaces.Tuple((FLAT, FLAT)), BOX, r"observation space Tuple\(.* is not supported;"),
        (spaces.Graph(FLAT, None), BOX, r"observation space Graph\(.* is not supported;"),
        (spaces.Sequence(FLAT), BOX, r"observation space Sequence\(.* is not supported;"),
        (spaces.Text(8), BOX, r"observation space Text\(.* is not supported;"),
        (spaces.Discrete(5), BOX, r"observation space Discrete\(5\) is not supported;"),
        (FLAT, spaces.MultiBinary(3), r"action space MultiBinary\(3\) is not supported;"),
        (FLAT, spaces.Tuple((BOX, spaces.Discrete(2))), r"action space Tuple\(.* is not supported;"),
        (FLAT, spaces.Box(-np.inf, np.inf, (2,)), r"action space Box\(-inf, inf, \(2,\), float32\) has infinite"),
        (FLAT, spaces.MultiDiscrete([[2, 2], [2, 2]]), r"action space MultiDiscrete\(\[\[2 2\]\n \[2 2\]\]\) is not "),
    ],
    ids=["nested-dict", "dict-text", "tuple", "graph", "sequence", "text", "discrete-obs", "multibinary",
         "tuple-action", "unbounded", "multidiscrete-2d"],
)  # fmt: skip
def test_unsupported_spaces_are_refused_at_construction_naming_them(observation_space, action_space, problem) -> None:
    with pytest.raises(ValueError, match=f"env: {problem}.*{SUPPORTED}"):
        MODT("TransformerPolicy", env=_Env(observation_space, action_space), target_return=1.0)


def test_a_discrete_dataset_fits_only_an_env_of_the_same_action_space() -> None:
    check_spaces(cartpole_dataset(), "CartPole-v1")
    for other in (spaces.Discrete(3), spaces.Box(-1.0, 1.0, (1,))):
        with pytest.raises(DatasetError, match=r"its action space Discrete\(2\) differs from env '_Env': "):
            check_spaces(cartpole_dataset(), _Env(FLAT, other))


def test_a_dataset_refuses_action_spaces_it_cannot_hold_naming_them() -> None:
    arrays = cartpole_arrays()
    with pytest.raises(ValueError, match=r"actions: bool values look like MultiBinary actions.*supported: Box"):
        TrajectoryDataset.from_arrays(**{**arrays, "actions": arrays["actions"].astype(bool)})
    with pytest.raises(ValueError, match=r"action_space: action space MultiBinary\(1\) is not supported; supported:"):
        TrajectoryDataset.from_arrays(**arrays, action_space=spaces.MultiBinary(1))

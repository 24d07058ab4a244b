"""Online fine-tuning (common/online.py, MODT.learn_online): ODT's buffer, relabelling, temperature, SB3's loop."""

from __future__ import annotations

import numpy as np
import pytest
import torch as th
from conftest import TINY_KWARGS
from stable_baselines3.common.callbacks import BaseCallback

from sb3_modt import DT, MODT, MOTRDT, ODTO
from sb3_modt.common.heads import GaussianHead
from sb3_modt.common.online import Rollouts, Temperature, TrajectoryBuffer
from sb3_modt.data import TrajectoryDataset, load_dataset
from sb3_modt.evaluation import make_vec_env

ONLINE = {"buffer_size": 6, "updates_per_rollout": 3, "episodes_per_rollout": 2}


@pytest.fixture(scope="module")
def hopper() -> TrajectoryDataset:
    return load_dataset("hopper-medium-mini")


def _model(cls: type, dataset: TrajectoryDataset, **kwargs: object) -> MODT:
    model = cls("TransformerPolicy", dataset=dataset, **{**TINY_KWARGS, **kwargs})
    model.learn(10)
    return model


def test_the_buffer_starts_with_the_best_offline_trajectories_and_keeps_the_most_recent(hopper) -> None:
    buffer = TrajectoryBuffer.seeded(hopper, 5)
    best = np.sort(hopper.episode_returns)[-5:]
    held = [float(np.sum(t["rewards"])) for t in buffer.trajectories]
    np.testing.assert_allclose(held, best, rtol=1e-5)  # the lowest of the five is the oldest
    new = [
        {"observations": np.zeros((3, 11)), "actions": np.zeros((3, 3)), "rewards": np.full(3, float(i))}
        for i in range(3)
    ]
    buffer.extend(new)
    assert len(buffer) == 5
    assert [float(t["rewards"][0]) for t in list(buffer.trajectories)[-3:]] == [0.0, 1.0, 2.0]
    np.testing.assert_allclose(
        [float(np.sum(t["rewards"])) for t in list(buffer.trajectories)[:2]], best[3:], rtol=1e-5
    )
    with pytest.raises(ValueError, match="buffer_size: expected a number >= 1, got 0"):
        TrajectoryBuffer(0)


def test_collected_trajectories_are_relabelled_with_the_returns_they_achieved(hopper) -> None:
    model = _model(ODTO, hopper)
    env = make_vec_env("Hopper-v5", 2, seed=0)
    prompt = 7200.0
    rollouts = Rollouts(env, model.policy.new_context(2, prompt))
    steps = []
    episodes, _ = rollouts.collect(model, 3, lambda infos, dones: steps.append(len(dones)) or True, seed=0)
    assert len(episodes) == 3
    assert sum(steps) == 2 * len(steps) and len(steps) >= max(len(e["rewards"]) for e in episodes)  # once per step
    buffer = TrajectoryBuffer(10)
    buffer.extend(episodes)
    data = buffer.dataset(hopper)
    for index, episode in enumerate(episodes):
        achieved = np.cumsum(episode["rewards"][::-1])[::-1]  # g_t = the rewards collected from t on
        np.testing.assert_allclose(data.episode(index).returns_to_go, achieved, rtol=1e-5, atol=1e-4)
        assert data.episode(index).returns_to_go[0] < prompt  # not the prompt the episode was played with
        assert episode["terminated"]  # an untrained Hopper falls long before the time limit
    assert data.observation_space == hopper.observation_space and data.env_id == hopper.env_id


def test_the_temperature_moves_toward_the_target_entropy() -> None:
    above = Temperature(init=0.1, lr=0.01, target=-3.0)
    below = Temperature(init=0.1, lr=0.01, target=-3.0)
    for _ in range(20):
        above.update(th.tensor(0.5))  # entropy above the floor: the bonus is lowered
        below.update(th.tensor(-6.0))  # below it: raised
    assert above.value < 0.1 < below.value
    restored = Temperature.from_state(above.state())
    restored.update(th.tensor(0.5))
    above.update(th.tensor(0.5))
    assert restored.value == above.value  # Adam's moments travel with it


def test_the_entropy_of_the_heads() -> None:
    th.manual_seed(0)
    hidden = th.randn(4, 5, 8)
    gaussian = GaussianHead(8, 3, likelihood="gaussian", reduction="sum")
    mean, log_std = gaussian(hidden)
    expected = th.distributions.Normal(mean, log_std.exp()).entropy().sum(-1)
    th.testing.assert_close(gaussian.entropy(hidden), expected)
    squashed = GaussianHead(8, 3, likelihood="tanh", reduction="mean")
    many = hidden.expand(50_000, *hidden.shape)
    estimate = squashed.entropy(many).mean(0)  # one reparameterized draw per row, averaged
    monte_carlo = -squashed.log_prob(many, squashed.sample(many)).mean(-1).mean(0)  # -E[log pi(a)], a ~ pi
    th.testing.assert_close(estimate, monte_carlo, atol=0.03, rtol=0.0)
    assert (estimate < squashed_gaussian_entropy(squashed, hidden)).all()  # tanh only ever squeezes


def squashed_gaussian_entropy(head: GaussianHead, hidden: th.Tensor) -> th.Tensor:
    """The entropy of the Gaussian before ``tanh``, averaged over dimensions."""
    mean, log_std = head(hidden)
    return th.distributions.Normal(mean, log_std.exp()).entropy().mean(-1)


class _Steps(BaseCallback):
    def __init__(self, stop_at: int | None = None) -> None:
        super().__init__()
        self.seen: list[int] = []
        self.stop_at = stop_at

    def _on_step(self) -> bool:
        self.seen.append(self.num_timesteps)
        return self.stop_at is None or self.num_timesteps < self.stop_at


@pytest.mark.parametrize("cls", [ODTO, MODT, MOTRDT])
def test_learn_online_counts_env_steps_and_calls_callbacks_per_step(hopper, cls: type) -> None:
    model = _model(cls, hopper)
    updates = model._n_updates
    steps = _Steps()
    model.learn_online(60, n_envs=2, callback=steps, **ONLINE)
    assert model.num_timesteps >= 60 and model.num_timesteps % 2 == 0
    assert steps.seen == list(range(2, model.num_timesteps + 1, 2))  # once per env step, two envs each
    assert (model._n_updates - updates) % ONLINE["updates_per_rollout"] == 0 and model._n_updates > updates
    assert len(model._online.buffer) == ONLINE["buffer_size"]
    assert model.ep_info_buffer and all(info["l"] > 0 for info in model.ep_info_buffer)
    assert model._online.temperature.value != pytest.approx(0.1, abs=1e-12)  # trained with the updates


def test_a_callback_stops_fine_tuning_and_the_temperature_is_saved(hopper, tmp_path) -> None:
    model = _model(ODTO, hopper)
    model.learn_online(1000, n_envs=1, callback=_Steps(stop_at=25), **ONLINE)
    assert model.num_timesteps == 25
    model.save(tmp_path / "online")
    loaded = ODTO.load(tmp_path / "online.zip", dataset=hopper)
    assert loaded._online.temperature.value == model._online.temperature.value
    assert loaded._online.settings == model._online.settings
    with pytest.raises(ValueError, match=r"settings: \['buffer_size'\] were set by the first learn_online call"):
        loaded.learn_online(10, buffer_size=3)


def test_what_online_fine_tuning_refuses(hopper) -> None:
    with pytest.raises(ValueError, match="action_head: 'deterministic' has no entropy"):
        _model(DT, hopper).learn_online(10)
    with pytest.raises(ValueError, match="aux_gradient: 'project' separates the objectives' gradients"):
        _model(MODT, hopper, aux_gradient="project").learn_online(10)
    with pytest.raises(ValueError, match="updates_per_rollout: expected a number >= 1, got 0"):
        _model(ODTO, hopper).learn_online(10, updates_per_rollout=0)


def _parameters(model: MODT) -> list[th.Tensor]:
    return [p.detach().clone() for p in model.policy.parameters()]


def test_a_model_saved_mid_round_with_its_buffer_resumes_the_same_run(hopper, tmp_path) -> None:
    from stable_baselines3.common.callbacks import CheckpointCallback

    settings = {"buffer_size": 6, "updates_per_rollout": 3}
    whole = _model(MODT, hopper)
    checkpoints = CheckpointCallback(save_freq=50, save_path=str(tmp_path), save_replay_buffer=True)
    whole.learn_online(140, n_envs=1, callback=checkpoints, **settings)
    saved = MODT.load(tmp_path / "rl_model_50_steps.zip", dataset=hopper)
    round_start = saved._online.resume_at
    assert round_start is not None and round_start < 50  # saved inside a round
    saved.load_replay_buffer(tmp_path / "rl_model_replay_buffer_50_steps.pkl")
    steps = _Steps()
    saved.learn_online(140 - 50, reset_num_timesteps=False, callback=steps)
    assert steps.seen[0] == round_start + 1  # the interrupted round is played again from its start
    assert saved.num_timesteps == whole.num_timesteps and saved._n_updates == whole._n_updates
    for mine, theirs in zip(_parameters(saved), _parameters(whole), strict=True):
        th.testing.assert_close(mine, theirs, rtol=0, atol=0)
    assert saved._online.temperature.value == whole._online.temperature.value
    assert [len(t["rewards"]) for t in saved.replay_buffer.trajectories] == [
        len(t["rewards"]) for t in whole.replay_buffer.trajectories
    ]


def test_resuming_without_the_buffer_warns_that_the_run_differs(hopper, tmp_path) -> None:
    model = _model(ODTO, hopper)
    model.learn_online(1000, n_envs=1, callback=_Steps(stop_at=25), **ONLINE)
    model.save(tmp_path / "online")
    loaded = ODTO.load(tmp_path / "online.zip", dataset=hopper)
    with pytest.warns(UserWarning, match="without its trajectory buffer"):
        loaded.learn_online(10, reset_num_timesteps=False)


def test_the_buffer_file_round_trips_and_bad_files_are_named(hopper, tmp_path) -> None:
    buffer = TrajectoryBuffer.seeded(hopper, 4)
    buffer.save(tmp_path / "buffer.npz")
    again = TrajectoryBuffer.load(tmp_path / "buffer.npz")
    assert again.trajectories.maxlen == 4 and len(again) == 4
    for mine, theirs in zip(again.trajectories, buffer.trajectories, strict=True):
        for key in ("observations", "actions", "rewards"):
            np.testing.assert_array_equal(mine[key], theirs[key])
        assert mine["terminated"] == theirs["terminated"]
    (tmp_path / "other.npz").write_bytes(b"not a buffer")
    with pytest.raises(ValueError, match=r"other\.npz: cannot read a trajectory buffer"):
        TrajectoryBuffer.load(tmp_path / "other.npz")
    np.savez(tmp_path / "arrays.npz", observations=np.zeros(3))
    with pytest.raises(ValueError, match=r"arrays\.npz: not a trajectory buffer \(missing \['actions'"):
        TrajectoryBuffer.load(tmp_path / "arrays.npz")
    with pytest.raises(ValueError, match="replay_buffer: there is none to save before learn_online"):
        _model(ODTO, hopper).save_replay_buffer(tmp_path / "none.npz")

"""TrajectoryDataset and WindowSampler: episode splitting, returns-to-go, windows, padding, bad input."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import toy_arrays

from sb3_modt.data import TrajectoryDataset, WindowSampler


def flat(lengths: list[int], terminal_last: bool = True, obs_dim: int = 2) -> dict:
    n = sum(lengths)
    ends = np.cumsum(lengths) - 1
    terminals = np.zeros(n, dtype=bool)
    terminals[ends if terminal_last else ends[:-1]] = True
    return {
        "observations": np.arange(n * obs_dim, dtype=np.float32).reshape(n, obs_dim),
        "actions": np.zeros((n, 1), dtype=np.float32),
        "rewards": np.arange(n, dtype=np.float32),
        "terminals": terminals,
    }


def test_episodes_split_at_terminals_and_timeouts() -> None:
    data = flat([3, 4, 5])
    data["terminals"][6] = False  # second episode now ends by a timeout instead
    timeouts = np.zeros(12, dtype=bool)
    timeouts[6] = True
    dataset = TrajectoryDataset.from_arrays(**data, timeouts=timeouts)
    assert dataset.episode_lengths.tolist() == [3, 4, 5]
    assert dataset.terminated.tolist() == [True, False, True]


def test_trailing_episode_without_flag_is_kept_as_truncated() -> None:
    dataset = TrajectoryDataset.from_arrays(**flat([3, 4], terminal_last=False))
    assert dataset.episode_lengths.tolist() == [3, 4]
    assert dataset.terminated.tolist() == [True, False]


def test_returns_to_go_are_suffix_sums_inside_each_episode() -> None:
    dataset = TrajectoryDataset.from_arrays(**flat([3, 4]))
    rewards = np.arange(7, dtype=np.float64)
    expected = [rewards[i:3].sum() for i in range(3)] + [rewards[i:7].sum() for i in range(3, 7)]
    np.testing.assert_allclose(dataset.returns_to_go, expected)
    assert dataset.episodes[1].returns_to_go[0] == pytest.approx(3 + 4 + 5 + 6)


def test_from_episodes_matches_from_arrays() -> None:
    arrays = toy_arrays(n_episodes=3, length=5)
    a = TrajectoryDataset.from_arrays(**arrays)
    episodes = [
        {"observations": e.observations, "actions": e.actions, "rewards": e.rewards, "terminated": e.terminated}
        for e in a.episodes
    ]
    b = TrajectoryDataset.from_episodes(episodes)
    np.testing.assert_array_equal(a.returns_to_go, b.returns_to_go)
    assert b.terminated.tolist() == a.terminated.tolist()


def test_windows_stay_inside_one_episode_and_padding_is_masked() -> None:
    dataset = TrajectoryDataset.from_arrays(**flat([3, 9, 5]))
    sampler = WindowSampler(dataset, context_len=6, seed=0)
    batch = sampler.sample(512)
    assert not batch.mask.all(), "short episodes must produce padded windows"
    assert batch.mask[:, 0].all(), "a window always starts on a real step"
    # Observations encode their flat row index: consecutive real steps are consecutive rows of one episode.
    rows = batch.observations[..., 0] / 2
    for window, mask in zip(rows, batch.mask):
        real = window[mask]
        assert np.all(np.diff(real) == 1)
        episode = np.searchsorted(dataset.episode_ends, real, side="right")
        assert len(set(episode.tolist())) == 1
        assert np.all(window[~mask] == 0)
    assert np.all(batch.timesteps[~batch.mask] == 0)


def test_next_return_target_is_return_to_go_minus_reward() -> None:
    dataset = TrajectoryDataset.from_arrays(**flat([4, 6]))
    batch = WindowSampler(dataset, context_len=3, seed=1).sample(64)
    np.testing.assert_allclose(batch.next_returns, batch.returns_to_go - batch.rewards)
    # At a real step that is not the last of its window, the target is the next step's return-to-go.
    both = batch.mask[:, :-1] & batch.mask[:, 1:]
    np.testing.assert_allclose(batch.next_returns[:, :-1][both], batch.returns_to_go[:, 1:][both])


def test_episodes_are_drawn_in_proportion_to_length() -> None:
    dataset = TrajectoryDataset.from_arrays(**flat([10, 90]))
    batch = WindowSampler(dataset, context_len=1, seed=0).sample(20_000)
    share_long = np.mean(batch.observations[:, 0, 0] / 2 >= 10)
    assert share_long == pytest.approx(0.9, abs=0.02)


def test_sampler_is_reproducible_from_its_seed() -> None:
    dataset = TrajectoryDataset.from_arrays(**toy_arrays())
    a = WindowSampler(dataset, context_len=4, seed=3).sample(16)
    b = WindowSampler(dataset, context_len=4, seed=3).sample(16)
    np.testing.assert_array_equal(a.observations, b.observations)


def test_regions_are_precomputed_once_per_bin_count() -> None:
    dataset = TrajectoryDataset.from_arrays(**toy_arrays())
    assert dataset.regions(3) is dataset.regions(3)
    batch = WindowSampler(dataset, context_len=4, n_bins=3, seed=0).sample(8)
    assert batch.regions is not None and batch.regions.shape == (8, 4, 9)


def test_top_fraction_keeps_exactly_the_best_episodes_with_ties_in_dataset_order() -> None:
    rewards = [5.0, 1.0, 5.0, 3.0, 5.0, 0.0, 2.0, 4.0, 1.0, 0.5]
    n = len(rewards)
    dataset = TrajectoryDataset.from_arrays(
        np.zeros((n, 1)), np.zeros((n, 1)), np.array(rewards), np.ones(n, dtype=bool)
    )
    assert dataset.top_fraction(0.2, by="episodes").episode_returns.tolist() == [
        5.0,
        5.0,
    ]  # episodes 0 and 2 (ties: earliest)
    assert dataset.top_fraction(0.25, by="episodes").num_episodes == 3  # ceil(2.5): the boundary episode is kept
    assert dataset.top_fraction(0.4, by="episodes").episode_returns.tolist() == [5.0, 5.0, 5.0, 4.0]


@pytest.mark.parametrize(
    ("change", "message"),
    [
        (lambda d: d.update(actions=d["actions"][:-1]), "actions: length"),
        (lambda d: d.update(rewards=d["rewards"][:-2]), "rewards: length"),
        (lambda d: d.update(terminals=d["terminals"][:-1]), "terminals: length"),
        (
            lambda d: d["observations"].__setitem__((30, 2), np.nan),
            r"observations: non-finite value at transition 30 \(episode 1\)",
        ),
        (lambda d: d["rewards"].__setitem__(5, np.inf), r"rewards: non-finite value at transition 5 \(episode 0\)"),
        (lambda d: d["actions"].__setitem__((3, 0), 1.5), "actions: transition 3 .*outside the declared bounds"),
        (lambda d: d.update(observations=np.array([["a"] * 11] * len(d["rewards"]))), "observations: cannot be cast"),
        (
            lambda d: d.update(
                observations=np.zeros((0, 11)), actions=np.zeros((0, 3)), rewards=np.zeros(0), terminals=np.zeros(0)
            ),
            "empty",
        ),
    ],
)
def test_bad_input_names_the_field_and_the_problem(change, message) -> None:
    data = toy_arrays()
    change(data)
    from gymnasium import spaces

    with pytest.raises(ValueError, match=message):
        TrajectoryDataset.from_arrays(**data, action_space=spaces.Box(-1, 1, (3,)))

"""Normalized scores, the dataset summary, and the %BC selection."""

from __future__ import annotations

import math
from types import SimpleNamespace

import numpy as np
import pandas as pd
import pytest

from sb3_modt.data import TrajectoryDataset, normalized_score
from sb3_modt.data.scores import D4RL_REFERENCE_SCORES, reference_scores


def episodes_dataset(returns, lengths=None, **kwargs) -> TrajectoryDataset:
    """One episode per return; each episode's reward is spread evenly over its steps."""
    lengths = lengths or [2] * len(returns)
    episodes = [
        {
            "observations": np.full((length, 1), index, np.float32),
            "actions": np.zeros((length, 1), np.float32),
            "rewards": np.full(length, value / length, np.float32),
            "terminated": index % 2 == 0,
        }
        for index, (value, length) in enumerate(zip(returns, lengths))
    ]
    return TrajectoryDataset.from_episodes(episodes, **kwargs)


def kept(dataset: TrajectoryDataset) -> list[int]:
    """Which source episodes a subset holds (episode i has observations equal to i)."""
    return [int(dataset.observations[start, 0]) for start in dataset.episode_starts]


# ---------------------------------------------------------------------------------------------- scores
@pytest.mark.parametrize("family", sorted(D4RL_REFERENCE_SCORES))
@pytest.mark.parametrize("how", ["d4rl name", "gymnasium id", "env", "dataset"])
def test_reference_max_scores_100_and_min_scores_0(family, how):
    low, high = D4RL_REFERENCE_SCORES[family]
    gym_id = {"hopper": "Hopper-v5", "halfcheetah": "HalfCheetah-v5", "walker2d": "Walker2d-v5"}[family]
    subject = {
        "d4rl name": f"{family}-medium-replay-v2",
        "gymnasium id": gym_id,
        "env": SimpleNamespace(spec=SimpleNamespace(id=gym_id)),
        "dataset": episodes_dataset([1.0], env_id=gym_id),
    }[how]
    assert normalized_score(subject, high) == pytest.approx(100.0)
    assert normalized_score(subject, low) == pytest.approx(0.0)
    np.testing.assert_allclose(normalized_score(subject, [low, (low + high) / 2, high]), [0.0, 50.0, 100.0])


def test_dataset_reference_scores_come_before_the_d4rl_table():
    dataset = episodes_dataset([1.0], env_id="Hopper-v5", ref_min_score=10.0, ref_max_score=20.0)
    assert normalized_score(dataset, 20.0) == pytest.approx(100.0)
    assert normalized_score(dataset, 15.0) == pytest.approx(50.0)


def test_explicit_reference_scores_come_first():
    dataset = episodes_dataset([1.0], env_id="Hopper-v5", ref_min_score=10.0, ref_max_score=20.0)
    assert normalized_score(dataset, 4.0, ref_min=0.0, ref_max=8.0) == pytest.approx(50.0)
    assert normalized_score("MyEnv-v0", 3.0, ref_min=1.0, ref_max=5.0) == pytest.approx(50.0)


def test_minari_dataset_metadata_scores_are_used():
    minari_like = SimpleNamespace(
        id="mujoco/pusher/expert-v0", storage=SimpleNamespace(metadata={"ref_min_score": -100.0, "ref_max_score": 0.0})
    )
    assert normalized_score(minari_like, 0.0) == pytest.approx(100.0)
    assert normalized_score(minari_like, -100.0) == pytest.approx(0.0)
    without = SimpleNamespace(id="mujoco/hopper/medium-v0", storage=SimpleNamespace(metadata={}))
    assert reference_scores(without) == D4RL_REFERENCE_SCORES["hopper"]


def test_environment_without_reference_gives_a_clear_error():
    with pytest.raises(ValueError, match=r"no reference scores for 'Pendulum-v1'.*pass ref_min= and ref_max="):
        normalized_score("Pendulum-v1", 1.0)
    with pytest.raises(ValueError, match="no reference scores"):
        normalized_score(episodes_dataset([1.0], env_id="Pendulum-v1"), 1.0)


def test_half_given_or_inverted_reference_scores_are_rejected():
    with pytest.raises(ValueError, match="pass both ref_min and ref_max"):
        normalized_score("Hopper-v5", 1.0, ref_max=10.0)
    with pytest.raises(ValueError, match=r"ref_max \(0.0\) must be greater than ref_min \(1.0\)"):
        normalized_score("Hopper-v5", 1.0, ref_min=1.0, ref_max=0.0)


# ---------------------------------------------------------------------------------------------- describe
def test_describe_summarizes_episodes_returns_and_lengths():
    dataset = episodes_dataset([10.0, 20.0, 60.0], lengths=[2, 4, 6], env_id="Hopper-v5", name="toy")
    summary = dataset.describe()
    assert isinstance(summary, pd.DataFrame) and summary.index.tolist() == ["toy"]
    row = summary.loc["toy"]
    assert row["episodes"] == 3 and row["transitions"] == 12 and row["terminated"] == 2
    assert row["return_mean"] == pytest.approx(30.0)
    assert row["return_std"] == pytest.approx(np.std([10.0, 20.0, 60.0]))
    assert (row["return_min"], row["return_max"]) == pytest.approx((10.0, 60.0))
    assert row["normalized_mean"] == pytest.approx(normalized_score("hopper", 30.0))
    assert (row["length_mean"], row["length_min"], row["length_max"]) == (4.0, 2, 6)
    assert row["length_std"] == pytest.approx(np.std([2, 4, 6]))


def test_normalized_episode_returns_score_each_episode_in_episode_order():
    low, high = reference_scores("hopper")
    dataset = episodes_dataset([high, low, (low + high) / 2], lengths=[2, 3, 4], env_id="Hopper-v5")
    scores = dataset.normalized_episode_returns()
    assert scores.dtype == np.float64
    np.testing.assert_allclose(scores, [100.0, 0.0, 50.0], atol=1e-3)
    with pytest.raises(ValueError, match="Pendulum"):
        episodes_dataset([1.0], env_id="Pendulum-v1").normalized_episode_returns()


def test_describe_without_reference_scores_reports_nan():
    row = episodes_dataset([1.0], env_id="Pendulum-v1").describe().iloc[0]
    assert math.isnan(row["normalized_mean"])


# ---------------------------------------------------------------------------------------------- %BC
def test_top_fraction_keeps_the_best_episodes_within_the_timestep_budget():
    # 10 episodes of 10 steps: 10% of 100 steps is exactly the best episode.
    dataset = episodes_dataset([float(i) for i in range(10)], lengths=[10] * 10)
    assert kept(dataset.top_fraction(0.1)) == [9]
    assert kept(dataset.top_fraction(0.3)) == [7, 8, 9]
    assert kept(dataset.top_fraction(1.0)) == list(range(10))


def test_top_fraction_leaves_out_the_boundary_episode_that_overflows_the_budget():
    # returns 5 > 4 > 3 > ...; lengths 3, 3, 5, 1: a budget of 7 steps takes 3 + 3, then episode 2
    # (5 steps) would overflow: it and everything below it are left out, as in DT's %BC.
    dataset = episodes_dataset([5.0, 4.0, 3.0, 2.0], lengths=[3, 3, 5, 1])  # 12 steps
    assert kept(dataset.top_fraction(7 / 12)) == [0, 1]
    assert kept(dataset.top_fraction(6 / 12)) == [0, 1]  # exactly on the boundary: kept
    assert kept(dataset.top_fraction(11 / 12)) == [0, 1, 2]
    assert kept(dataset.top_fraction(1 / 12)) == [0]  # the best episode is always kept, even when too long


def test_top_fraction_budget_is_exact_despite_float_rounding():
    dataset = episodes_dataset([float(i) for i in range(100)], lengths=[1] * 100)
    assert 0.29 * 100 < 29  # 28.999999999999996
    assert dataset.top_fraction(0.29).num_episodes == 29


def test_top_fraction_breaks_ties_by_dataset_order():
    dataset = episodes_dataset([1.0, 3.0, 3.0, 3.0, 2.0], lengths=[2] * 5)
    assert kept(dataset.top_fraction(0.4)) == [1, 2]  # 4 of 10 steps: two of the three tied episodes
    assert kept(dataset.top_fraction(0.4, by="episodes")) == [1, 2]


def test_top_fraction_by_episodes_keeps_the_ceiling_count():
    dataset = episodes_dataset([float(i) for i in range(10)], lengths=[1, 9] * 5)
    assert kept(dataset.top_fraction(0.1, by="episodes")) == [9]
    assert kept(dataset.top_fraction(0.25, by="episodes")) == [7, 8, 9]  # ceil(2.5)
    assert kept(dataset.top_fraction(0.3, by="episodes")) == [7, 8, 9]  # 0.3 * 10 = 3.0000000000000004
    assert kept(dataset.top_fraction(0.01, by="episodes")) == [9]


def test_top_fraction_keeps_spaces_references_and_reports_bad_arguments():
    dataset = episodes_dataset([1.0, 2.0], env_id="Hopper-v5", ref_min_score=0.0, ref_max_score=2.0)
    top = dataset.top_fraction(0.5)
    assert (top.env_id, top.ref_min_score, top.ref_max_score) == ("Hopper-v5", 0.0, 2.0)
    assert top.action_space == dataset.action_space
    np.testing.assert_allclose(top.returns_to_go, [2.0, 1.0])
    with pytest.raises(ValueError, match=r"fraction: must be in \(0, 1\]"):
        dataset.top_fraction(0.0)
    with pytest.raises(ValueError, match="by: must be 'timesteps' or 'episodes'"):
        dataset.top_fraction(0.5, by="steps")

"""Attention maps: rows are distributions, causality holds, the numbers mean what they say."""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import pytest

from sb3_modt import DT, MODT, MOTRDT
from sb3_modt.attention import attention_metrics, plot_attention, record_attention
from sb3_modt.cli.attention import main
from sb3_modt.data import TrajectoryDataset

K = 6
SMALL = {"embed_dim": 16, "n_layer": 2, "n_head": 2, "dropout": 0.1}


@pytest.fixture(scope="module")
def dataset() -> TrajectoryDataset:
    rng = np.random.default_rng(0)
    n = 300
    return TrajectoryDataset.from_arrays(
        rng.normal(size=(n, 11)).astype(np.float32),
        rng.uniform(-1, 1, size=(n, 3)).astype(np.float32),
        rng.uniform(0, 3, size=n).astype(np.float32),
        np.zeros(n, dtype=bool),
        (np.arange(n) % 50) == 49,
        env_id="Hopper-v5",
        name="synthetic",
    )


def trained(cls: type, dataset: TrajectoryDataset, **policy_kwargs: int) -> object:
    model = cls(
        "TransformerPolicy",
        dataset=dataset,
        context_len=K,
        batch_size=8,
        warmup_steps=1,
        seed=0,
        device="cpu",
        policy_kwargs={**SMALL, **policy_kwargs},
    )
    return model.learn(5)


@pytest.mark.parametrize("cls", [DT, MODT, MOTRDT])
def test_recorded_rows_sum_to_one_and_respect_causality(cls: type, dataset: TrajectoryDataset) -> None:
    maps = record_attention(trained(cls, dataset), dataset, n_contexts=5, seed=1)
    per_step = 4 if cls is MOTRDT else 3
    n_tokens = (K - 1) * per_step + 2  # up to the last s_t: action prediction does not see a_t (or ā_t)
    assert maps.weights.shape == (2, n_tokens, n_tokens) and maps.head_weights.shape == (2, 2, n_tokens, n_tokens)
    for weights in (maps.weights, maps.head_weights):
        np.testing.assert_allclose(weights.sum(axis=-1), 1.0, atol=1e-5)
        assert np.all(np.triu(weights, k=1) == 0.0), "a token attended to a later token"
        assert np.all(weights >= 0.0)
    assert maps.labels[: per_step + 2] == (
        ["g1", "s1", "a1", "g2", "s2"] if per_step == 3 else ["g1", "s1", "ā1", "a1", "g2", "s2"]
    )
    assert maps.labels[-1] == f"s{K}"


def test_metrics_per_block(dataset: TrajectoryDataset) -> None:
    maps = record_attention(trained(MOTRDT, dataset), dataset, n_contexts=4)
    metrics = maps.metrics
    assert list(metrics.index) == ["block 1", "block 2"]
    assert ((metrics["normalized_entropy"] > 0) & (metrics["normalized_entropy"] <= 1 + 1e-9)).all()
    assert ((metrics["head_similarity"] > 0) & (metrics["head_similarity"] <= 1 + 1e-9)).all()
    np.testing.assert_allclose(metrics[["mass_g", "mass_s", "mass_ā", "mass_a"]].sum(axis=1), 1.0, atol=1e-6)
    assert np.isnan(metrics.loc["block 1", "block_similarity"]) and not np.isnan(
        metrics.loc["block 2", "block_similarity"]
    )


def test_one_head_has_no_head_similarity(dataset: TrajectoryDataset) -> None:
    maps = record_attention(trained(MODT, dataset, n_head=1), dataset, n_contexts=3)
    assert maps.metrics["head_similarity"].isna().all()


def test_uniform_attention_has_entropy_one_and_one_hot_attention_zero() -> None:
    n_tokens = 9  # three steps of g, s, a
    uniform = np.tril(np.ones((n_tokens, n_tokens)))
    uniform /= uniform.sum(axis=1, keepdims=True)
    weights = np.broadcast_to(uniform, (1, 2, 2, n_tokens, n_tokens))  # (L, B, nh, T, T)
    metrics = attention_metrics(weights, ["g", "s", "a"])
    assert metrics.loc["block 1", "normalized_entropy"] == pytest.approx(1.0)
    assert metrics.loc["block 1", "head_similarity"] == pytest.approx(1.0)
    one_hot = np.broadcast_to(np.eye(n_tokens), (1, 2, 2, n_tokens, n_tokens))
    metrics = attention_metrics(one_hot, ["g", "s", "a"])
    assert metrics.loc["block 1", "normalized_entropy"] == pytest.approx(0.0)
    assert metrics.loc["block 1", "mass_s"] == pytest.approx(1.0)  # each s_t query looks at itself


def test_figure_and_cli(dataset: TrajectoryDataset, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    model = trained(DT, dataset)
    assert plot_attention(record_attention(model, dataset, n_contexts=2), tmp_path / "map.png").stat().st_size > 1000
    model.save(tmp_path / "dt.zip")
    np.savez(
        tmp_path / "data.npz",
        observations=dataset.observations,
        actions=dataset.actions,
        rewards=dataset.rewards,
        terminals=np.zeros(dataset.num_transitions, dtype=bool),
        timeouts=(np.arange(dataset.num_transitions) % 50) == 49,
    )
    args = argparse.Namespace(
        model=str(tmp_path / "dt.zip"),
        dataset=str(tmp_path / "data.npz"),
        out=str(tmp_path / "out"),
        contexts=3,
        steps=None,
        seed=0,
        name=None,
    )
    assert main(args) == 0
    assert (tmp_path / "out" / "attention_DT.png").is_file() and "block 2" in (
        tmp_path / "out" / "attention.md"
    ).read_text()
    np.savez(
        tmp_path / "wide.npz",
        observations=np.zeros((50, dataset.observations.shape[1] + 2), dtype=np.float32),
        actions=dataset.actions[:50],
        rewards=dataset.rewards[:50],
        terminals=np.arange(50) == 49,
        timeouts=np.zeros(50, dtype=bool),
    )
    args.dataset = str(tmp_path / "wide.npz")
    capsys.readouterr()
    assert main(args) == 1  # one line naming the mismatch, not a traceback from inside the model
    shape = dataset.observations.shape[1]
    assert f"observation shape ({shape + 2},) is not the model's ({shape},)" in capsys.readouterr().err

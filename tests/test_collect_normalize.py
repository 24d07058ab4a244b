"""Observation normalization inside the behaviour policy (rl-zoo's ``normalize: true`` for HalfCheetah)."""

from __future__ import annotations

import json
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from conftest import TINY_COLLECT

from sb3_modt.data.collect import collect
from sb3_modt.data.collect.behaviour import RunningObsNormalizer, _constructor_kwargs, _normalizers, _TrainingRun
from sb3_modt.data.storage import load_arrays

SPACE = gym.spaces.Box(-np.inf, np.inf, shape=(3,), dtype=np.float32)


def test_running_statistics_are_those_of_every_observed_batch() -> None:
    normalizer = RunningObsNormalizer(SPACE)
    rng = np.random.default_rng(0)
    batches = [rng.normal([1.0, -2.0, 50.0], [0.1, 3.0, 20.0], size=(n, 3)) for n in (1, 7, 64, 200)]
    for batch in batches:
        normalizer.observe(batch)
    everything = np.concatenate(batches)
    np.testing.assert_allclose(normalizer.mean.numpy(), everything.mean(0), rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(normalizer.var.numpy(), everything.var(0), rtol=1e-4)
    assert normalizer.count.item() == pytest.approx(len(everything), abs=1e-3)
    obs = th.tensor([[1.0, -2.0, 50.0], [1.0, 1e6, 50.0]])
    out = normalizer(obs)
    assert out.dtype == th.float32
    np.testing.assert_allclose(out[0].numpy(), (obs[0].numpy() - everything.mean(0)) / everything.std(0), atol=0.05)
    assert out[1, 1].item() == RunningObsNormalizer.CLIP  # clipped as VecNormalize clips


def test_the_json_arguments_become_the_policy_pieces() -> None:
    given = {"normalize_observations": True, "n_steps": 8, "policy_kwargs": {"activation_fn": "relu"}}
    kwargs = _constructor_kwargs(given)
    assert kwargs == {
        "n_steps": 8,
        "policy_kwargs": {"activation_fn": th.nn.ReLU, "features_extractor_class": RunningObsNormalizer},
    }
    assert _constructor_kwargs({"n_steps": 8}) == {"n_steps": 8}
    with pytest.raises(ValueError, match=r"activation_fn must be one of .* got 'swish'"):
        _constructor_kwargs({"policy_kwargs": {"activation_fn": "swish"}})


@pytest.mark.filterwarnings("ignore::DeprecationWarning")
def test_checkpoints_carry_the_statistics_of_exactly_the_recorded_training_observations(tmp_path: Path) -> None:
    kwargs = {"normalize_observations": True, "n_steps": 64}
    options = {**TINY_COLLECT, "algo": "ppo_tanh", "train_steps": 1024, "algo_kwargs": kwargs}
    options.update(out=tmp_path / "out", work_dir=tmp_path / "work")
    card = json.loads(collect("Hopper-v5", "medium-replay", **options).read_text())
    assert card["behaviour_algo_kwargs"]["normalize_observations"] is True
    run = _TrainingRun("Hopper-v5", "ppo_tanh", 0, tmp_path / "work", 512, 2, algo_kwargs=kwargs)
    for checkpoint in run.checkpoints:
        (normalizer,) = _normalizers(run.load_model(checkpoint))
        recorded = [
            np.load(run.dir / c["transitions"])["observations"].reshape(-1, 11)
            for c in run.checkpoints
            if c["step"] <= checkpoint["step"]
        ]
        seen = np.concatenate(recorded)
        # once per training step: the evaluations between checkpoints did not move the statistics
        assert normalizer.count.item() == pytest.approx(checkpoint["step"], abs=1e-3) == len(seen)
        np.testing.assert_allclose(normalizer.mean.numpy(), seen.mean(0), rtol=1e-5, atol=1e-6)
    # the dataset holds the env's raw observations, not the normalized ones
    arrays, _ = load_arrays(tmp_path / "out" / "hopper-medium-replay.json")
    assert arrays["observations"][:, 0].mean() > 1.0  # Hopper's torso height, about 1.25

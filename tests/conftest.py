"""Shared fixtures: tiny synthetic datasets and tiny model settings, so each test runs in seconds."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch as th

from sb3_modt.data import TrajectoryDataset

TINY = {"embed_dim": 16, "n_layer": 2, "n_head": 2, "dropout": 0.0}
TINY_KWARGS = {"batch_size": 8, "context_len": 4, "warmup_steps": 5, "policy_kwargs": TINY, "seed": 0}
# A D4RL-style collection in seconds: PPO on a 2,048-step budget, every checkpoint acceptable as medium.
TINY_COLLECT = dict(
    steps=300,
    seed=0,
    algo="ppo",
    train_steps=2048,
    eval_freq=512,
    eval_episodes=2,
    confirm_episodes=2,
    medium_threshold=0.0,
    medium_max_threshold=100.0,
    algo_kwargs={"n_steps": 64},
    progress=False,
)


def collect_levels(
    tmp_path_factory: pytest.TempPathFactory, folder: str, env_id: str, levels: tuple[str, ...], **settings: object
) -> dict[str, Path]:
    """Collect ``levels`` of ``env_id`` into a fresh ``folder`` (one training run, ``settings`` as ``collect``'s):
    ``{"out": datasets, "work": training runs, level: card path, ...}``, for a module-scoped fixture."""
    from sb3_modt.data.collect import collect

    th.set_num_threads(1)
    root = tmp_path_factory.mktemp(folder)
    out, work = root / "datasets", root / "work"
    cards = {level: collect(env_id, level, out=out, work_dir=work, **settings) for level in levels}  # type: ignore[arg-type]
    return {"out": out, "work": work, **cards}


def model_list() -> list[type]:
    """The algorithms every generic test runs: the four transformers and BC (a function: importing the
    classes at collection time would import them before the tests' own settings)."""
    from sb3_modt import BC, DT, MODT, MOTRDT, ODTO

    return [MODT, MOTRDT, DT, ODTO, BC]


def make_model(cls: type, dataset: TrajectoryDataset, dropout: float | None = None, **kwargs: object) -> object:
    """A tiny model of ``cls``; ``dropout`` turns dropout on (so that its random stream matters)."""
    from sb3_modt import BC

    if cls is BC:
        net = {"net_arch": [16], **({} if dropout is None else {"dropout": dropout})}
        return BC("MlpPolicy", dataset=dataset, **{"batch_size": 8, "seed": 0, "policy_kwargs": net, **kwargs})
    settings: dict[str, object] = dict(TINY_KWARGS)
    if dropout is not None:
        settings["policy_kwargs"] = {**TINY, "dropout": dropout}
    return cls("TransformerPolicy", dataset=dataset, **{**settings, **kwargs})


def parameters(model: object) -> list[th.Tensor]:
    """A copy of the model's parameters."""
    return [p.detach().clone() for p in model.policy.parameters()]  # type: ignore[attr-defined]


def toy_arrays(n_episodes: int = 12, length: int = 25, obs_dim: int = 11, act_dim: int = 3, seed: int = 0) -> dict:
    """Episodes in which the action is a fixed smooth function of the state (learnable)."""
    rng = np.random.default_rng(seed)
    weights = rng.normal(size=(obs_dim, act_dim)) / np.sqrt(obs_dim)
    n = n_episodes * length
    observations = rng.normal(size=(n, obs_dim)).astype(np.float32)
    actions = np.tanh(observations @ weights).astype(np.float32)
    rewards = (1.0 + actions.sum(axis=1)).astype(np.float32)
    terminals = np.zeros(n, dtype=bool)
    terminals[length - 1 :: length] = True
    return {"observations": observations, "actions": actions, "rewards": rewards, "terminals": terminals}


@pytest.fixture
def toy_dataset() -> TrajectoryDataset:
    return TrajectoryDataset.from_arrays(**toy_arrays(), env_id="Hopper-v5", name="toy-hopper")


@pytest.fixture(scope="module", autouse=True)
def _one_thread_for_module_fixtures() -> None:
    # Module-scoped fixtures (a tiny collection, a trained model) are made before the per-test fixture
    # below runs; the thread count changes PyTorch's floating-point sums, so they need one thread too.
    th.set_num_threads(1)


@pytest.fixture(autouse=True)
def _one_thread() -> None:
    th.set_num_threads(1)


@pytest.fixture
def minari_dir(tmp_path, monkeypatch):
    """A fresh Minari datasets folder (``MINARI_DATASETS_PATH``), for the loader tests that write their own."""
    pytest.importorskip("PIL")
    pytest.importorskip("minari")
    root = tmp_path / "minari"
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(root))
    return root


def interrupted_then_resumed(make_run, monkeypatch) -> tuple[object, list[dict], int]:  # type: ignore[no-untyped-def]
    """A collector's behaviour run killed while training towards its third checkpoint (of 512 steps), then
    resumed to 2,048 steps: ``(the resumed run, the checkpoints the killed run left, steps trained on
    resuming)``. Asserts what every env shares: the killed run kept 512 and 1,024, the resumed one
    continued from 1,024's policy (not from scratch) and ends with all four checkpoints."""
    from sb3_modt.data import collect as collect_module
    from sb3_modt.data.collect import _TrainingRun

    real_checkpoint = _TrainingRun.checkpoint
    calls = {"n": 0}

    def dying_checkpoint(self, model, chunk) -> None:  # type: ignore[no-untyped-def]
        calls["n"] += 1
        if calls["n"] == 3:
            raise KeyboardInterrupt  # killed while training towards the third checkpoint
        real_checkpoint(self, model, chunk)

    monkeypatch.setattr(_TrainingRun, "checkpoint", dying_checkpoint)
    with pytest.raises(KeyboardInterrupt):
        make_run().train(2048, progress=False)
    monkeypatch.setattr(_TrainingRun, "checkpoint", real_checkpoint)
    kept = [dict(c) for c in make_run().checkpoints]
    assert [c["step"] for c in kept] == [512, 1024]

    trained = {"steps": 0}
    algo_class = collect_module._algo_class("ppo")
    real_learn = algo_class.learn

    def counting_learn(model, total_timesteps, **kwargs):  # type: ignore[no-untyped-def]
        trained["steps"] += total_timesteps
        assert model.num_timesteps == 1024  # continues from the checkpoint's policy, not from scratch
        return real_learn(model, total_timesteps, **kwargs)

    monkeypatch.setattr(algo_class, "learn", counting_learn)
    resumed = make_run()
    resumed.train(2048, progress=False)
    assert [c["step"] for c in resumed.checkpoints] == [512, 1024, 1536, 2048]
    return resumed, kept, trained["steps"]

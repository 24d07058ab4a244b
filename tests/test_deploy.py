"""ONNX export and ``OnnxPolicy``: the same actions as ``predict`` without PyTorch, and clear errors."""

from __future__ import annotations

import json
import pathlib
import subprocess
import sys
import textwrap

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from conftest import TINY_KWARGS, toy_arrays

from sb3_modt import BC, DT, MODT, MOTRDT, ODTO
from sb3_modt.cli import main as cli_main
from sb3_modt.data import TrajectoryDataset
from sb3_modt.deploy import OnnxContext, OnnxPolicy, export_onnx
from sb3_modt.deploy.export import OPSET

pytest.importorskip("onnx")
pytest.importorskip("onnxruntime")

ALGORITHMS = {"MODT": MODT, "MOTRDT": MOTRDT, "DT": DT, "ODTO": ODTO, "BC": BC}
# Staggered time limits: every env resets at least once in the rollout, at different steps.
EPISODE_LIMITS = (37, 61, 90, 1000)


def _train(name: str, dataset: TrajectoryDataset, **settings: object) -> object:
    cls = ALGORITHMS[name]
    if cls is BC:
        model = cls("MlpPolicy", dataset=dataset, batch_size=8, seed=0, policy_kwargs={"net_arch": [16, 16]})
    else:
        model = cls("TransformerPolicy", dataset=dataset, **{**TINY_KWARGS, **settings})
    th.manual_seed(0)
    model.learn(30)  # a few updates: weights away from their initialization, actions spread over the bounds
    return model


@pytest.fixture(scope="module")
def dataset() -> TrajectoryDataset:
    return TrajectoryDataset.from_arrays(**toy_arrays(), env_id="Hopper-v5", name="toy-hopper")


@pytest.fixture(scope="module")
def exported(dataset: TrajectoryDataset, tmp_path_factory: pytest.TempPathFactory) -> dict[str, tuple]:
    """Each algorithm's tiny model (plus MO-DT on a shorter eval context) and its exported file."""
    th.set_num_threads(1)
    folder = tmp_path_factory.mktemp("onnx")
    out = {}
    for key, (name, settings) in {
        **{name: (name, {}) for name in ALGORITHMS},
        "MODT-eval3": ("MODT", {"eval_context_len": 3}),
    }.items():
        model = _train(name, dataset, **settings)
        out[key] = (model, export_onnx(model, folder / f"{key}.onnx"))
    return out


def _rollout(model: object, policy: OnnxPolicy, steps: int = 300) -> dict[str, float]:
    """Step 4 Hopper-v5 envs with the model's actions; ``policy`` sees the same observations and rewards."""
    envs = [gym.make("Hopper-v5", max_episode_steps=limit) for limit in EPISODE_LIMITS]
    obs = np.stack([env.reset(seed=index)[0] for index, env in enumerate(envs)])
    starts, rewards = np.ones(4, dtype=bool), np.zeros(4)
    state_model = state_onnx = None
    worst, worst_return, resets, full = 0.0, 0.0, 0, 0
    for _ in range(steps):
        actions, state_model = model.predict(obs, state_model, episode_start=starts, reward=rewards)  # type: ignore[attr-defined]
        exported_actions, state_onnx = policy.predict(obs, state_onnx, episode_start=starts, reward=rewards)
        assert exported_actions.shape == actions.shape and exported_actions.dtype == actions.dtype
        worst = max(worst, float(np.abs(actions - exported_actions).max()))
        if state_model is not None:
            assert state_onnx is not None
            worst_return = max(worst_return, float(np.abs(state_model.next_return - state_onnx.next_return).max()))
            np.testing.assert_array_equal(state_model.length, state_onnx.length)
            full += int(np.sum(state_onnx.length == state_onnx.context_len))
        for index, env in enumerate(envs):
            obs[index], rewards[index], terminated, truncated, _ = env.step(actions[index])
            starts[index] = terminated or truncated
            if starts[index]:
                obs[index] = env.reset()[0]
                resets += 1
    return {"action": worst, "next_return": worst_return, "resets": resets, "full": full}


@pytest.mark.parametrize("key", [*ALGORITHMS, "MODT-eval3"])
def test_actions_equal_predict_over_a_rollout_with_resets(exported: dict, key: str) -> None:
    model, path = exported[key]
    policy = OnnxPolicy(path, threads=1)
    result = _rollout(model, policy)
    assert result["resets"] >= len(EPISODE_LIMITS) - 1
    assert result["action"] < 1e-4, result
    assert result["next_return"] < 1e-4, result
    if key != "BC":
        assert result["full"] > 0  # the context slid: compared after it was full


def test_metadata_describes_the_policy(exported: dict) -> None:
    model, path = exported["MOTRDT"]
    policy = OnnxPolicy(path)
    meta = policy.metadata
    assert meta["format"] == "sb3-modt-onnx" and meta["algorithm"] == "MOTRDT"
    assert meta["context_len"] == 4 and policy.context_len == 4
    assert meta["target_return"] == pytest.approx(model.target_return)
    assert meta["return_mode"] == "predicted" and meta["reward_scale"] == pytest.approx(1e-3)
    assert meta["n_bins"] == 3 and meta["observation_space"]["shape"] == [11]
    assert (
        meta["sb3_modt_version"] == (pathlib.Path(__file__).parents[1] / "sb3_modt" / "version.txt").read_text().strip()
    )
    assert "regions" in meta["inputs"] and meta["outputs"] == ["action", "scaled_action", "region", "next_return"]
    np.testing.assert_array_equal(policy.action_low, model.action_space.low)
    assert OnnxPolicy(exported["MODT-eval3"][1]).context_len == 3
    assert OnnxPolicy(exported["DT"][1]).return_mode == "subtract"


def test_single_observation_and_bc_state(exported: dict) -> None:
    obs = np.linspace(-1, 1, 11)
    for key in ("MODT", "BC"):
        model, path = exported[key]
        policy = OnnxPolicy(path)
        action, state = policy.predict(obs)
        expected, _ = model.predict(obs)
        assert action.shape == (3,)
        np.testing.assert_allclose(action, expected, atol=1e-5)
        assert (state is None) == (key == "BC")
        if state is not None:
            assert isinstance(state, OnnxContext) and state.n_envs == 1


def test_sampled_actions(exported: dict) -> None:
    _, path = exported["ODTO"]
    obs = np.zeros((8, 11))
    mean, _ = OnnxPolicy(path).predict(obs)
    first, _ = OnnxPolicy(path, seed=3).predict(obs, deterministic=False)
    again, _ = OnnxPolicy(path, seed=3).predict(obs, deterministic=False)
    np.testing.assert_array_equal(first, again)
    assert np.abs(first - mean).max() > 1e-3
    assert np.all(first >= -1.0) and np.all(first <= 1.0)  # Hopper's bounds


def test_import_and_predict_without_torch(exported: dict) -> None:
    _, path = exported["MOTRDT"]
    script = textwrap.dedent(
        f"""
        import sys
        sys.modules["torch"] = None
        import numpy as np
        from sb3_modt.deploy import OnnxPolicy
        import sb3_modt
        policy = OnnxPolicy({str(path)!r})
        actions, state = policy.predict(np.zeros((2, 11)))
        actions, state = policy.predict(np.ones((2, 11)), state, episode_start=[False, True])
        assert actions.shape == (2, 3) and sys.modules["torch"] is None
        print("ok", sb3_modt.__version__)
        """
    )
    result = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=120)
    assert result.returncode == 0, result.stderr
    assert result.stdout.startswith("ok")


def test_lazy_algorithm_imports() -> None:
    import sb3_modt

    assert sb3_modt.MODT is MODT and "MOTRDT" in dir(sb3_modt)
    with pytest.raises(AttributeError, match="no attribute 'NOPE'"):
        sb3_modt.NOPE  # noqa: B018


def test_cli_export(exported: dict, tmp_path: pathlib.Path, capsys: pytest.CaptureFixture) -> None:
    model, _ = exported["DT"]
    model.save(tmp_path / "dt.zip")
    assert cli_main(["export", str(tmp_path / "dt.zip"), "--out", str(tmp_path / "out" / "dt.onnx")]) == 0
    policy = OnnxPolicy(tmp_path / "out" / "dt.onnx")
    obs = np.random.default_rng(0).normal(size=(3, 11))
    np.testing.assert_allclose(policy.predict(obs)[0], model.predict(obs)[0], atol=1e-5)
    (tmp_path / "junk.zip").write_bytes(b"not a zip")
    assert cli_main(["export", str(tmp_path / "junk.zip"), "--out", str(tmp_path / "junk.onnx")]) == 2
    assert "not an sb3-modt model file" in capsys.readouterr().out


def test_bad_files(exported: dict, tmp_path: pathlib.Path) -> None:
    import onnx
    from onnx import TensorProto, helper

    model, _ = exported["MODT"]
    model.save(tmp_path / "model.zip")
    with pytest.raises(ValueError, match=r"sb3-modt model file .*export it first"):
        OnnxPolicy(tmp_path / "model.zip")
    (tmp_path / "random.onnx").write_bytes(np.random.default_rng(0).bytes(500))
    with pytest.raises(ValueError, match="not an ONNX model file"):
        OnnxPolicy(tmp_path / "random.onnx")
    with pytest.raises(ValueError, match="cannot read"):
        OnnxPolicy(tmp_path / "missing.onnx")
    node = helper.make_node("Identity", ["x"], ["y"])
    value = lambda name: helper.make_tensor_value_info(name, TensorProto.FLOAT, [1])  # noqa: E731
    graph = helper.make_graph([node], "other", [value("x")], [value("y")])
    # A released opset (the exporter's): onnx's default can be newer than onnxruntime's, which would fail first.
    other = helper.make_model(graph, opset_imports=[helper.make_opsetid("", OPSET)])
    onnx.save(other, str(tmp_path / "other.onnx"))
    with pytest.raises(ValueError, match=r"not written by sb3_modt\.deploy\.export_onnx"):
        OnnxPolicy(tmp_path / "other.onnx")
    with pytest.raises(ValueError, match="cannot be exported"):
        export_onnx(object(), tmp_path / "x.onnx")


def test_bad_inputs(exported: dict) -> None:
    model, path = exported["DT"]
    policy = OnnxPolicy(path)
    obs = np.zeros((2, 11))
    with pytest.raises(ValueError, match=r"observation: contains non-finite values \(rows \[1\]\)"):
        policy.predict(np.stack([obs[0], np.full(11, np.nan)]))
    with pytest.raises(ValueError, match=r"observation: shape .* matches neither"):
        policy.predict(np.zeros((2, 5)))
    _, state = policy.predict(obs)
    with pytest.raises(ValueError, match=r"state: the context holds 2 env\(s\), but observation holds 3"):
        policy.predict(np.zeros((3, 11)), state)
    with pytest.raises(ValueError, match=r"episode_start: expected one value per env \(2\), got shape \(3,\)"):
        policy.predict(obs, state, episode_start=[True, False, True], reward=[0.0, 0.0])
    with pytest.raises(ValueError, match="reward: return_mode='subtract'"):
        policy.predict(obs, state)
    with pytest.raises(ValueError, match=r"reward: expected one value per env \(2\), got shape \(3,\)"):
        policy.predict(obs, state, reward=[1.0, 2.0, 3.0])
    _, torch_state = model.predict(obs)
    with pytest.raises(ValueError, match="PyTorch model's predict"):
        policy.predict(obs, torch_state, reward=0.0)
    _, foreign = OnnxPolicy(exported["ODTO"][1]).predict(obs)
    with pytest.raises(ValueError, match="another exported policy"):
        policy.predict(obs, foreign, reward=0.0)
    actions, _ = policy.predict(obs, state, reward=1.0)  # a scalar reward serves every env
    assert actions.shape == (2, 3)
    assert json.loads(json.dumps(policy.metadata))["algorithm"] == "DT"


def test_int8_export(exported: dict, tmp_path: pathlib.Path) -> None:
    model, path = exported["MOTRDT"]
    quantized = OnnxPolicy(export_onnx(model, tmp_path / "int8.onnx", precision="int8"))
    assert quantized.precision == "int8" and OnnxPolicy(path).precision == "fp32"
    obs = np.random.default_rng(0).normal(size=(64, 11))
    actions, state = quantized.predict(obs)
    reference = model.predict(obs)[0]
    # Close, not exact: dynamic int8 keeps the policy (mean error 0.03, correlation 0.995 measured with
    # onnxruntime 1.32, where another trained model differs by 0.49 on average) but a few actions move by
    # up to ~0.3, so the contract is on the whole batch, not on its worst entry.
    assert np.abs(actions - reference).mean() < 0.1
    assert np.corrcoef(actions.ravel(), reference.ravel())[0, 1] > 0.95
    assert state is not None and state.regions is not None and state.regions.sum() > 0
    with pytest.raises(ValueError, match="precision: 'fp16' is not one of"):
        export_onnx(model, tmp_path / "x.onnx", precision="fp16")


def test_a_bf16_model_exports_its_fp32_weights(exported: dict, tmp_path: pathlib.Path) -> None:
    model, path = exported["MODT"]
    model.precision = "bf16"
    try:
        bf16_file = export_onnx(model, tmp_path / "bf16.onnx")
    finally:
        model.precision = "fp32"
    obs = np.random.default_rng(1).normal(size=(1, 11))
    np.testing.assert_allclose(OnnxPolicy(bf16_file).predict(obs)[0], model.predict(obs)[0], atol=1e-5)
    np.testing.assert_array_equal(OnnxPolicy(bf16_file).predict(obs)[0], OnnxPolicy(path).predict(obs)[0])

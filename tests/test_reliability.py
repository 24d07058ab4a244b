"""Reliability and security: model files that cannot run code, exact resume, determinism, faults survived."""

from __future__ import annotations

import io
import json
import os
import re
import zipfile
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from conftest import make_model, model_list, parameters, toy_arrays
from stable_baselines3.common.callbacks import BaseCallback, CheckpointCallback
from stable_baselines3.common.save_util import json_to_data, save_to_zip_file
from stable_baselines3.common.vec_env import DummyVecEnv

from sb3_modt import BC, DT, MODT, MOTRDT, ODTO
from sb3_modt.data import TrajectoryDataset
from sb3_modt.evaluation import evaluate

TRANSFORMERS = [MODT, MOTRDT, DT, ODTO]
MODEL_LIST = model_list()
by_name = {"ids": lambda c: c.__name__}


def make(cls, dataset, **kwargs):
    """A tiny model with dropout on, so that the dropout random stream matters."""
    return make_model(cls, dataset, dropout=0.1, **{**({"warmup_steps": 5} if cls is BC else {}), **kwargs})


def fresh_dataset() -> TrajectoryDataset:
    return TrajectoryDataset.from_arrays(**toy_arrays(), env_id="Hopper-v5", name="toy-hopper")


def assert_same_parameters(a, b) -> None:
    for p, q in zip(parameters(a), parameters(b), strict=True):
        th.testing.assert_close(p, q, rtol=0, atol=0)


class _CreatesMarker:
    """Unpickling this object opens (creates) ``path``: the stand-in for code hidden in a shared file."""

    def __init__(self, path: Path) -> None:
        self.path = str(path)

    def __reduce__(self):
        return (open, (self.path, "w"))


def rewrite_entry(source: Path, target: Path, name: str, payload: bytes | None) -> Path:
    """A copy of the zip ``source`` with entry ``name`` replaced by ``payload`` (removed when None)."""
    with zipfile.ZipFile(source) as archive:
        entries = {info.filename: archive.read(info.filename) for info in archive.infolist()}
    if payload is None:
        entries.pop(name)
    else:
        entries[name] = payload
    with zipfile.ZipFile(target, "w", compression=zipfile.ZIP_DEFLATED) as archive:
        for key, value in entries.items():
            archive.writestr(key, value)
    return target


def edit_data(source: Path, target: Path, edit) -> Path:
    with zipfile.ZipFile(source) as archive:
        data = json.loads(archive.read("data"))
    edit(data)
    return rewrite_entry(source, target, "data", json.dumps(data).encode())


def refused(path: Path, cls=MODT, match: str = "", **kwargs) -> str:
    """Load ``path`` expecting a ValueError that names the file (and ``match``); returns the message."""
    with pytest.raises(ValueError) as info:
        cls.load(path, **kwargs)
    message = str(info.value)
    assert str(path) in message, message
    assert re.search(match, message), message
    return message


@pytest.fixture
def saved(toy_dataset, tmp_path) -> Path:
    model = make(MODT, toy_dataset)
    model.train(2)
    model.save(tmp_path / "good", include_optimizer=True)
    return tmp_path / "good.zip"


# ---------------------------------------------------------------------------------------------- code in files
@pytest.mark.parametrize("where", ["policy_class", "settings", "claims_sb3_modt_format"])
def test_a_file_whose_pickled_part_would_run_code_is_refused_and_the_code_never_runs(where, saved, tmp_path) -> None:
    marker = tmp_path / "marker"
    path = tmp_path / "shared.zip"
    if where == "policy_class":
        # A plain SB3 file, written by SB3's own writer: non-JSON attributes are cloudpickled.
        save_to_zip_file(path, data={"policy_class": _CreatesMarker(marker), "learning_rate": 1e-4})
        with zipfile.ZipFile(path) as archive:
            pickled = json.loads(archive.read("data"))["policy_class"]
    else:
        # The pickle hides inside an otherwise genuine sb3-modt file (format "sb3-modt" in the second case).
        with zipfile.ZipFile(saved) as archive:
            data = json.loads(archive.read("data"))
        buffer = io.BytesIO()
        save_to_zip_file(buffer, data={"x": _CreatesMarker(marker)})
        with zipfile.ZipFile(buffer) as archive:
            pickled = json.loads(archive.read("data"))["x"]
        if where == "settings":
            data.pop("format")
        data["settings"]["learning_rate"] = pickled
        rewrite_entry(saved, path, "data", json.dumps(data).encode())
    assert ":serialized:" in pickled
    refused(path, match="pickled Python objects.*allow_pickle=True")
    assert not marker.exists()
    # The payload really is armed: SB3's own reader runs it.
    json_to_data(json.dumps({"x": pickled}))
    assert marker.exists()


@pytest.mark.parametrize("entry", ["policy.pth", "policy.optimizer.pth", "pytorch_variables.pth"])
def test_a_tensor_entry_holding_pickled_objects_is_refused_and_never_runs(entry, saved, tmp_path) -> None:
    marker = tmp_path / "marker"
    buffer = io.BytesIO()
    th.save({"torch_rng_state": _CreatesMarker(marker)}, buffer)
    path = rewrite_entry(saved, tmp_path / "shared.zip", entry, buffer.getvalue())
    refused(path, match="not a plain tensor file.*objects other than tensors")
    assert not marker.exists()


# ---------------------------------------------------------------------------------------------- damaged files
def _damaged_files(saved: Path, folder: Path) -> dict[str, Path]:
    good = saved.read_bytes()
    files: dict[str, Path] = {}

    def write(name: str, payload: bytes) -> None:
        files[name] = folder / f"{name}.zip"
        files[name].write_bytes(payload)

    write("empty", b"")
    write("random_bytes", np.random.default_rng(0).bytes(4096))
    for fraction in (0.1, 0.5, 0.9, 0.99):
        write(f"truncated_{fraction}", good[: int(len(good) * fraction)])
    flipped = bytearray(good)
    with zipfile.ZipFile(saved) as archive:
        info = archive.getinfo("policy.pth")
    middle = info.header_offset + 30 + len(info.filename) + info.compress_size // 2
    flipped[middle] ^= 0xFF
    write("flipped_byte_in_weights", bytes(flipped))
    files["no_data_entry"] = rewrite_entry(saved, folder / "no_data.zip", "data", None)
    files["no_weights_entry"] = rewrite_entry(saved, folder / "no_weights.zip", "policy.pth", None)
    files["data_not_json"] = rewrite_entry(saved, folder / "not_json.zip", "data", b"{not json")
    files["data_not_utf8"] = rewrite_entry(saved, folder / "not_utf8.zip", "data", b"\xff\xfe\x00")
    files["data_is_a_list"] = rewrite_entry(saved, folder / "list.zip", "data", b"[1, 2]")
    files["data_too_large"] = rewrite_entry(saved, folder / "huge_data.zip", "data", b" " * (65 * 2**20))
    files["weights_random"] = rewrite_entry(saved, folder / "w_random.zip", "policy.pth", b"\x00" * 100)
    files["weights_truncated"] = rewrite_entry(
        saved, folder / "w_trunc.zip", "policy.pth", zipfile.ZipFile(saved).read("policy.pth")[:200]
    )
    files["optimizer_random"] = rewrite_entry(saved, folder / "o_random.zip", "policy.optimizer.pth", b"PK\x03\x04junk")
    buffer = io.BytesIO()
    th.save({"not": th.zeros(1)}, buffer)
    files["weights_of_another_shape"] = rewrite_entry(saved, folder / "w_other.zip", "policy.pth", buffer.getvalue())
    files["settings_missing"] = edit_data(saved, folder / "no_settings.zip", lambda d: d.pop("settings"))
    files["settings_wrong_type"] = edit_data(
        saved, folder / "bad_type.zip", lambda d: d["settings"].update(context_len="x")
    )
    files["settings_unknown_key"] = edit_data(saved, folder / "unknown.zip", lambda d: d["settings"].update(colour=1))
    files["huge_declared_network"] = edit_data(
        saved, folder / "huge_net.zip", lambda d: d["policy_kwargs"].update(embed_dim=2**16, n_layer=64)
    )
    files["space_of_wrong_size"] = edit_data(
        saved, folder / "space.zip", lambda d: d["observation_space"].update(shape=[10**9])
    )
    files["space_not_a_box"] = edit_data(saved, folder / "space2.zip", lambda d: d["action_space"].update(type="Dict"))
    files["timesteps_garbage"] = edit_data(saved, folder / "steps.zip", lambda d: d.update(num_timesteps="many"))
    files["sampler_state_garbage"] = edit_data(saved, folder / "rng.zip", lambda d: d.update(sampler_rng={"a": 1}))
    return files


DAMAGES = [
    "empty", "random_bytes", "truncated_0.1", "truncated_0.5", "truncated_0.9", "truncated_0.99",
    "flipped_byte_in_weights", "no_data_entry", "no_weights_entry", "data_not_json", "data_not_utf8", "data_is_a_list",
    "data_too_large", "weights_random", "weights_truncated", "optimizer_random", "weights_of_another_shape",
    "settings_missing", "settings_wrong_type", "settings_unknown_key", "huge_declared_network", "space_of_wrong_size",
    "space_not_a_box", "timesteps_garbage", "sampler_state_garbage",
]  # fmt: skip


@pytest.mark.parametrize("damage", DAMAGES)
def test_a_damaged_model_file_gives_a_clear_error_naming_the_file(damage, saved, tmp_path) -> None:
    path = _damaged_files(saved, tmp_path)[damage]
    refused(path, dataset=fresh_dataset())


def test_every_damage_is_exercised(saved, tmp_path) -> None:
    assert sorted(_damaged_files(saved, tmp_path)) == sorted(DAMAGES)


def test_every_single_byte_corruption_of_the_zip_structure_is_refused_or_harmless(saved, tmp_path) -> None:
    """Each byte of every entry's fixed header fields and of the end record inverted in turn, with every
    third byte of the central directory and 100 positions through the data: the file is refused, naming
    it, or (a timestamp, an attribute, a comment length) it still loads a working model."""
    good = saved.read_bytes()
    with zipfile.ZipFile(saved) as archive:
        infos, directory = archive.infolist(), archive.start_dir
    positions = {i for info in infos for i in range(info.header_offset, info.header_offset + 30)}
    positions |= set(range(directory, len(good) - 22, 3)) | set(range(len(good) - 22, len(good)))
    positions |= set(range(0, len(good), len(good) // 100))
    path = tmp_path / "damaged.zip"
    refusals = 0
    for position in sorted(positions):
        damaged = bytearray(good)
        damaged[position] ^= 0xFF
        path.write_bytes(bytes(damaged))
        try:
            model = MODT.load(path)
        except ValueError as error:
            assert str(path) in str(error), (position, str(error))
            refusals += 1
        else:
            assert np.all(np.isfinite(model.predict(np.zeros(11, dtype=np.float32))[0]))
    assert refusals > len(positions) // 3, (refusals, len(positions))


@pytest.mark.parametrize("saved_cls", MODEL_LIST, **by_name)
def test_a_file_of_another_algorithm_is_refused(saved_cls, toy_dataset, tmp_path) -> None:
    make(saved_cls, toy_dataset).save(tmp_path / "model")
    for load_cls in MODEL_LIST:
        if load_cls is not saved_cls:
            refused(
                tmp_path / "model.zip", load_cls, match=f"holds a {saved_cls.__name__} model, not a {load_cls.__name__}"
            )


@pytest.mark.parametrize("version", [0, 2, 99, "1", None])
def test_a_file_of_an_incompatible_format_version_is_refused(version, saved, tmp_path) -> None:
    path = edit_data(saved, tmp_path / "version.zip", lambda d: d.update(format_version=version))
    refused(path, match=f"model format version {version} is not supported.*reads version 1")


def test_a_plain_json_file_of_another_tool_is_refused(saved, tmp_path) -> None:
    path = edit_data(saved, tmp_path / "other.zip", lambda d: d.update(format="something-else"))
    refused(path, match="not an sb3-modt model file")


# ---------------------------------------------------------------------------------------------- atomic save
def _fail_on_second_entry(monkeypatch, error: BaseException) -> None:
    original = zipfile.ZipFile.writestr
    calls = []

    def writestr(self, name, payload, *args, **kwargs):
        calls.append(name)
        if len(calls) == 2:
            raise error
        return original(self, name, payload, *args, **kwargs)

    monkeypatch.setattr(zipfile.ZipFile, "writestr", writestr)


@pytest.mark.parametrize("fault", ["disk_full_mid_write", "interrupt_mid_write", "fsync_fails", "rename_fails"])
def test_a_crash_during_save_keeps_the_previous_file_and_leaves_no_temporary_file(
    fault, toy_dataset, tmp_path, monkeypatch
) -> None:
    model = make(MODT, toy_dataset)
    model.save(tmp_path / "model")
    before = (tmp_path / "model.zip").read_bytes()
    model.train(2)
    if fault == "disk_full_mid_write":
        _fail_on_second_entry(monkeypatch, OSError(28, "No space left on device"))
    elif fault == "interrupt_mid_write":
        _fail_on_second_entry(monkeypatch, KeyboardInterrupt())
    elif fault == "fsync_fails":
        monkeypatch.setattr(os, "fsync", lambda fd: (_ for _ in ()).throw(OSError(5, "I/O error")))
    else:
        monkeypatch.setattr(os, "replace", lambda a, b: (_ for _ in ()).throw(OSError(18, "cross-device link")))
    with pytest.raises((OSError, KeyboardInterrupt)):
        model.save(tmp_path / "model", include_optimizer=True)
    monkeypatch.undo()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["model.zip"]
    assert (tmp_path / "model.zip").read_bytes() == before
    assert MODT.load(tmp_path / "model.zip")._n_updates == 0


def test_a_crash_during_a_first_save_leaves_no_file(toy_dataset, tmp_path, monkeypatch) -> None:
    model = make(MODT, toy_dataset)
    _fail_on_second_entry(monkeypatch, OSError(28, "No space left on device"))
    with pytest.raises(OSError):
        model.save(tmp_path / "model")
    assert list(tmp_path.iterdir()) == []


# ---------------------------------------------------------------------------------------------- exact resume
class _StopAfter(BaseCallback):
    """Saves a resumable checkpoint after ``at`` updates, then stops ``learn`` (a crash after a checkpoint)."""

    def __init__(self, at: int, path: Path) -> None:
        super().__init__()
        self.at, self.path = at, path

    def _on_step(self) -> bool:
        if self.num_timesteps == self.at:
            self.model.save(self.path, include_optimizer=True)
            return False
        return True


@pytest.mark.parametrize("cls", MODEL_LIST, **by_name)
def test_resume_from_a_checkpoint_gives_the_parameters_of_one_uninterrupted_run(cls, tmp_path) -> None:
    # Constant rate with warmup: a run in three parts, saved and loaded in between.
    whole = make(cls, fresh_dataset(), learning_rate=1e-3)
    whole.learn(14)
    first = make(cls, fresh_dataset(), learning_rate=1e-3)
    first.learn(4)
    first.save(tmp_path / "a", include_optimizer=True)
    second = cls.load(tmp_path / "a.zip", dataset=fresh_dataset())
    second.learn(6, reset_num_timesteps=False)
    second.save(tmp_path / "b", include_optimizer=True)
    third = cls.load(tmp_path / "b.zip", dataset=fresh_dataset())
    third.learn(4, reset_num_timesteps=False)
    assert third.num_timesteps == third._n_updates == 14
    assert_same_parameters(whole, third)
    # The optimizer moments, the schedule position and both random streams are what make it exact:
    # without them (a plain save) the continuation differs.
    plain = make(cls, fresh_dataset(), learning_rate=1e-3)
    plain.learn(4)
    plain.save(tmp_path / "plain", include_optimizer=False)
    again = cls.load(tmp_path / "plain.zip", dataset=fresh_dataset())
    again.learn(10, reset_num_timesteps=False)
    assert not all(th.equal(p, q) for p, q in zip(parameters(whole), parameters(again)))


@pytest.mark.parametrize("cls", MODEL_LIST, **by_name)
def test_resume_after_a_crash_follows_the_linear_schedule_of_the_uninterrupted_run(cls, tmp_path) -> None:
    whole = make(cls, fresh_dataset(), learning_rate="lin_1e-3")
    whole.learn(12)
    crashed = make(cls, fresh_dataset(), learning_rate="lin_1e-3")
    crashed.learn(12, callback=_StopAfter(5, tmp_path / "checkpoint"))
    assert crashed.num_timesteps == 5
    resumed = cls.load(tmp_path / "checkpoint.zip", dataset=fresh_dataset())
    resumed.learn(12 - 5, reset_num_timesteps=False)
    assert_same_parameters(whole, resumed)
    assert resumed.train(1)["learning_rate"] == pytest.approx(whole.train(1)["learning_rate"])


@pytest.mark.parametrize("cls", [MODT, BC], **by_name)
def test_resume_of_a_model_loaded_without_data_then_given_it_by_set_dataset(cls, tmp_path) -> None:
    whole = make(cls, fresh_dataset(), learning_rate=1e-3)
    whole.learn(10)
    first = make(cls, fresh_dataset(), learning_rate=1e-3)
    first.learn(4)
    first.save(tmp_path / "a", include_optimizer=True)
    cls.load(tmp_path / "a.zip").save(tmp_path / "b", include_optimizer=True)  # kept through a second save
    resumed = cls.load(tmp_path / "b.zip")
    resumed.set_dataset(fresh_dataset())
    resumed.learn(6, reset_num_timesteps=False)
    assert_same_parameters(whole, resumed)


def test_top_fraction_bc_resumes_on_its_top_fraction(tmp_path) -> None:
    whole = make(BC, fresh_dataset(), top_fraction=0.25)
    whole.learn(8)
    first = make(BC, fresh_dataset(), top_fraction=0.25)
    first.learn(3)
    first.save(tmp_path / "bc", include_optimizer=True)
    resumed = BC.load(tmp_path / "bc.zip", dataset=fresh_dataset())
    assert resumed.dataset.num_episodes == first.dataset.num_episodes == 3
    resumed.learn(5, reset_num_timesteps=False)
    assert_same_parameters(whole, resumed)


# ---------------------------------------------------------------------------------------------- determinism
def _hopper(n_envs: int = 2) -> DummyVecEnv:
    return DummyVecEnv([lambda: gym.make("Hopper-v5", max_episode_steps=20)] * n_envs)


@pytest.mark.parametrize("cls", MODEL_LIST, **by_name)
def test_the_same_seed_and_data_give_identical_parameters_and_evaluation_returns(cls) -> None:
    runs = []
    for _ in range(2):
        model = make(cls, fresh_dataset(), seed=3, learning_rate=1e-3)
        model.learn(6)
        runs.append((model, evaluate(model, _hopper(), n_episodes=3, seed=11)))
    (a, result_a), (b, result_b) = runs
    assert_same_parameters(a, b)
    np.testing.assert_array_equal(result_a.returns, result_b.returns)
    np.testing.assert_array_equal(result_a.lengths, result_b.lengths)
    assert len(result_a.returns) == 3 and np.all(np.isfinite(result_a.returns))


# ---------------------------------------------------------------------------------------------- non-finite loss
class _PoisonAfter(BaseCallback):
    """After ``at`` updates, writes ``value`` into the dataset's arrays (a bad batch later in training)."""

    def __init__(self, at: int, array: str, value: float) -> None:
        super().__init__()
        self.at, self.array, self.value = at, array, value
        self.parameters_before: list[th.Tensor] = []

    def _on_step(self) -> bool:
        if self.num_timesteps == self.at:
            getattr(self.model.dataset, self.array)[:] = self.value
            self.parameters_before = parameters(self.model)
            self.optimizer_before = str(self.model.policy.optimizer.state_dict()["state"])
        return True


@pytest.mark.parametrize("cls", MODEL_LIST, **by_name)
@pytest.mark.parametrize(("array", "value"), [("observations", np.nan), ("scaled_actions", np.inf)])
def test_a_non_finite_loss_stops_training_before_any_weight_changes_and_the_checkpoint_stays_usable(
    cls, array, value, tmp_path
) -> None:
    model = make(cls, fresh_dataset())
    poison = _PoisonAfter(4, array, value)
    checkpoints = CheckpointCallback(save_freq=2, save_path=str(tmp_path), name_prefix="ck")
    with pytest.raises(
        FloatingPointError, match=r"non-finite loss at update 5: term\(s\) \[.+\].*no weight was changed"
    ):
        model.learn(10, callback=[checkpoints, poison])
    assert model._n_updates == 4
    for p, q in zip(poison.parameters_before, parameters(model), strict=True):
        th.testing.assert_close(p, q, rtol=0, atol=0)
    assert str(model.policy.optimizer.state_dict()["state"]) == poison.optimizer_before  # moments and step count
    last_good = cls.load(tmp_path / "ck_4_steps.zip", dataset=fresh_dataset())
    assert last_good.num_timesteps == 4
    action, _ = last_good.predict(np.zeros(11, dtype=np.float32))
    assert np.all(np.isfinite(action))
    last_good.learn(2, reset_num_timesteps=False)
    assert all(th.isfinite(p).all() for p in parameters(last_good))


@pytest.mark.parametrize(("cls", "head", "term"), [
    (MODT, "return_head", "return_nll"), (MODT, "state_head", "state_nll"), (MOTRDT, "region_head", "region_bce"),
    (DT, "action_head", "action_nll"),
])  # fmt: skip
def test_the_error_names_the_loss_term_that_went_non_finite(cls, head, term, monkeypatch) -> None:
    model = make(cls, fresh_dataset())
    model.train(2)
    before = parameters(model)
    monkeypatch.setattr(getattr(model.policy, head), "loss", lambda *args: th.tensor(float("nan")))
    with pytest.raises(FloatingPointError, match=rf"update 3: term\(s\) \['{term}'\]"):
        model.train(1)
    for p, q in zip(before, parameters(model), strict=True):
        th.testing.assert_close(p, q, rtol=0, atol=0)


# ---------------------------------------------------------------------------------------------- predict inputs
@pytest.mark.parametrize("cls", MODEL_LIST, **by_name)
@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
def test_predict_refuses_non_finite_observations_and_keeps_its_context(cls, bad, toy_dataset) -> None:
    model = make(cls, toy_dataset)
    observations = np.zeros((3, 11), dtype=np.float32)
    _, state = model.predict(observations, reward=np.zeros(3))
    lengths = None if state is None else state.length.copy()
    single = np.zeros(11, dtype=np.float32)
    single[4] = bad
    batch = observations.copy()
    batch[1, 7] = bad
    with pytest.raises(ValueError, match="non-finite"):
        model.predict(single)
    with pytest.raises(ValueError, match=r"non-finite values \(rows \[1\]\)"):
        model.predict(batch, state=state, episode_start=np.zeros(3, dtype=bool), reward=np.zeros(3))
    if state is not None:
        np.testing.assert_array_equal(state.length, lengths)


@pytest.mark.parametrize("cls", MODEL_LIST, **by_name)
def test_predict_far_outside_the_data_still_acts_inside_the_action_bounds(cls) -> None:
    arrays = toy_arrays()
    arrays["actions"] = 2.0 * arrays["actions"] + 1.0  # bounds [-1, 3], not the MuJoCo [-1, 1]
    low, high = np.full(3, -1.0, np.float32), np.full(3, 3.0, np.float32)
    dataset = TrajectoryDataset.from_arrays(
        **arrays, env_id="Hopper-v5", action_space=gym.spaces.Box(low, high, dtype=np.float32)
    )
    model = make(cls, dataset)
    model.train(3)
    rng = np.random.default_rng(0)
    state = None
    for step in range(8):
        observations = np.where(rng.random((4, 11)) < 0.5, 1e6, -1e6).astype(np.float32)
        observations[0] = 1e6
        starts = np.array([step == 0] * 4)
        actions, state = model.predict(observations, state=state, episode_start=starts, reward=np.full(4, 1e6))
        assert actions.shape == (4, 3) and np.all(np.isfinite(actions))
        assert np.all(actions >= low) and np.all(actions <= high), actions

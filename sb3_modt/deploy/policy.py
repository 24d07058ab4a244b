"""``OnnxPolicy``: an exported policy run with numpy and onnxruntime only, with ``predict()``'s contract.

This module imports neither PyTorch nor Gymnasium: a deployment needs ``pip install onnxruntime numpy``
and the ``.onnx`` file that :func:`sb3_modt.deploy.export_onnx` (or ``sb3-modt export``) wrote. The
context of the last ``K`` steps is kept in numpy by the model's own rules, the same code
(:class:`~sb3_modt.common.context.DecisionContext`'s ``begin`` and ``record``: a full context slides,
``episode_start`` resets a row to the target return, DT's ``g_{t+1} = g_t - r_t`` from ``reward=``); the
network, the observation normalization and the action unscaling run in the graph.
"""

from __future__ import annotations

import hashlib
import json
import pathlib
from dataclasses import dataclass
from typing import Any

import numpy as np

from sb3_modt.common.actions import ActionCoding
from sb3_modt.common.context import DecisionContext, check_state, episode_starts
from sb3_modt.common.observations import ObservationCoding, Observations, length

FORMAT = "sb3-modt-onnx"
FORMAT_VERSION = 1
_ZIP_MAGIC = b"PK\x03\x04"
# Metadata entries stored as plain text; the others are JSON.
_TEXT_KEYS = ("format", "algorithm", "return_mode", "sb3_modt_version", "precision", "action_noise")


@dataclass
class OnnxContext(DecisionContext):
    """The ``state`` of :meth:`OnnxPolicy.predict`: a :class:`DecisionContext` whose ``observations`` are raw
    (the graph normalizes them), tagged with the policy it belongs to."""

    owner: str = ""


class OnnxPolicy:
    """A policy exported by :func:`sb3_modt.deploy.export_onnx`, run by onnxruntime.

    :param path: the ``.onnx`` file
    :param threads: onnxruntime's intra-op threads (None: onnxruntime's default, one per core)
    :param providers: onnxruntime execution providers (default: the CPU)
    :param seed: seed of the normal draws of ``predict(..., deterministic=False)``

    Attributes read from the file: ``algorithm``, ``context_len`` (``K``), ``target_return``,
    ``return_mode`` (``"predicted"``, ``"subtract"``, or ``"none"`` for BC), ``reward_scale``, ``precision``,
    ``observation_shape``, ``action_coding`` (:class:`~sb3_modt.common.actions.ActionCoding`: the action space),
    ``action_low`` / ``action_high`` (Box actions; None for discrete ones), ``sb3_modt_version`` and
    ``metadata`` (all of it).
    """

    def __init__(
        self,
        path: str | pathlib.Path,
        threads: int | None = None,
        providers: list[str] | None = None,
        seed: int | None = None,
    ) -> None:
        try:
            import onnxruntime as ort
        except ImportError as error:  # pragma: no cover - depends on the installation
            raise ImportError("OnnxPolicy needs onnxruntime: pip install onnxruntime numpy") from error
        path = pathlib.Path(path)
        try:
            payload = path.read_bytes()
        except OSError as error:
            raise ValueError(f"{path}: cannot read the policy file ({error})") from error
        if payload[:4] == _ZIP_MAGIC:
            raise ValueError(
                f"{path}: this is an sb3-modt model file (a zip), not an exported policy; export it first with "
                f"`sb3-modt export {path.name} --out policy.onnx` or sb3_modt.deploy.export_onnx(model, 'policy.onnx')"
            )
        options = ort.SessionOptions()
        if threads is not None:
            options.intra_op_num_threads = threads
            options.inter_op_num_threads = 1
        try:
            self.session = ort.InferenceSession(payload, options, providers=providers or ["CPUExecutionProvider"])
        except Exception as error:  # onnxruntime raises its own exception types
            raise ValueError(f"{path}: not an ONNX model file ({type(error).__name__}: {error})") from error
        meta = dict(self.session.get_modelmeta().custom_metadata_map)
        if meta.get("format") != FORMAT:
            raise ValueError(
                f"{path}: an ONNX file not written by sb3_modt.deploy.export_onnx (no '{FORMAT}' metadata); "
                "OnnxPolicy runs only policies exported by sb3-modt"
            )
        version = int(meta.get("format_version", -1))
        if version != FORMAT_VERSION:
            raise ValueError(
                f"{path}: exported-policy format version {version} is not supported "
                f"(this sb3-modt reads version {FORMAT_VERSION})"
            )
        self.path = path
        self.metadata = {key: value if key in _TEXT_KEYS else
                         json.loads(value) for key, value in meta.items()}  # fmt: skip
        self.algorithm: str = self.metadata["algorithm"]
        self.sb3_modt_version: str = self.metadata["sb3_modt_version"]
        self.return_mode: str = self.metadata["return_mode"]
        self.precision: str = self.metadata.get("precision", "fp32")
        try:
            self.observation_coding = ObservationCoding.from_json(self.metadata["observation_space"])
        except (KeyError, TypeError, ValueError) as error:
            raise ValueError(f"{path}: observation_space: {error}") from error
        observation_coding = self.observation_coding
        # A Box observation's shape (a Dict's entries: observation_coding.entries)
        self.observation_shape = () if observation_coding.kind == "dict" else observation_coding.entries[0].shape
        try:
            self.action_coding = ActionCoding.from_json(self.metadata["action_space"])
        except (KeyError, TypeError, ValueError) as error:
            raise ValueError(f"{path}: action_space: {error}") from error
        coding = self.action_coding
        self.action_shape, self.action_dtype = coding.shape, coding.dtype
        self.action_low, self.action_high = coding.low, coding.high
        # Files written before discrete actions were supported hold Gaussian heads: normal noise.
        self.action_noise: str = self.metadata.get("action_noise", "normal")
        self.obs_dim = observation_coding.obs_dim
        self.act_dim = coding.width
        self.context_len = int(self.metadata["context_len"])
        self.input_names = [value.name for value in self.session.get_inputs()]
        self.output_names = [value.name for value in self.session.get_outputs()]
        self._owner = hashlib.sha256(payload).hexdigest()[:16]
        self._rng = np.random.default_rng(seed)
        if self.is_transformer:
            self.target_return = float(self.metadata["target_return"])
            self.reward_scale = float(self.metadata["reward_scale"])
            self.max_timestep = int(self.metadata["max_timestep"])
            self.region_dim = self.metadata.get("region_dim")
            self.input_limit = float(self.metadata["input_limit"])

    @property
    def is_transformer(self) -> bool:
        """False for BC (memoryless: ``predict`` returns ``state=None``)."""
        return self.return_mode != "none"

    def __repr__(self) -> str:
        return f"OnnxPolicy({str(self.path)!r}, algorithm={self.algorithm}, K={self.context_len})"

    # ------------------------------------------------------------------ checks
    def _check_observation(self, observation: Any) -> tuple[Observations, bool]:
        """As float32 (n, obs_dim) (frames in their dtype, a Dict key by key), and whether a single observation was
        given (as the model's ``predict``)."""
        return self.observation_coding.check(observation)  # type: ignore[no-any-return]

    def _observation_feeds(self, observations: Observations, name: str) -> dict[str, np.ndarray]:
        """The graph's observation inputs: ``name``, or ``name.<key>`` for each key of a Dict."""
        if isinstance(observations, dict):
            return {f"{name}.{key}": array for key, array in observations.items()}
        return {name: observations}

    def new_context(self, n_envs: int) -> OnnxContext:
        """An empty context for ``n_envs`` envs, at the target return."""
        target = self.target_return * self.reward_scale
        base = DecisionContext.empty(
            n_envs, self.context_len, self.obs_dim, self.act_dim, self.region_dim, target, self.observation_coding
        )
        return OnnxContext(**vars(base), owner=self._owner)

    def _check_state(self, state: Any, n_envs: int) -> OnnxContext:
        if isinstance(state, DecisionContext) and not isinstance(state, OnnxContext):
            raise ValueError(
                "state: a context made by a PyTorch model's predict(); OnnxPolicy carries its own "
                "(start with state=None and hand back the state it returns)"
            )
        check_state(state, n_envs, OnnxContext)
        if state.owner != self._owner:
            raise ValueError(
                "state: this context was made by another exported policy's predict(); "
                "start with state=None for this one"
            )
        return state  # type: ignore[no-any-return]

    # ------------------------------------------------------------------ acting
    def _noise(self, n_envs: int, deterministic: bool) -> np.ndarray:
        """The graph's ``noise`` input: zeros (the mode), or a standard normal draw (a Gaussian head) or a
        standard Gumbel one (a categorical head, the Gumbel-max trick)."""
        shape = (n_envs, self.act_dim)
        if deterministic:
            return np.zeros(shape, np.float32)
        if self.action_noise == "gumbel":
            return -np.log(self._rng.standard_exponential(shape, dtype=np.float32))
        return self._rng.standard_normal(shape, dtype=np.float32)

    def predict(
        self,
        observation: Any,
        state: OnnxContext | None = None,
        episode_start: Any = None,
        deterministic: bool = True,
        reward: Any = None,
    ) -> tuple[np.ndarray, OnnxContext | None]:
        """Choose actions, carrying each env's last ``K`` steps in ``state``: the model's ``predict`` contract.

        :param observation: one observation, or a batch ``(n_envs, *obs_shape)``
        :param state: the context returned by the previous call (None starts new episodes)
        :param episode_start: ``(n_envs,)`` True where an episode starts
        :param deterministic: the action head's mode (a Gaussian's mean, a discrete action's most likely
            one); otherwise a sample (drawn with numpy's generator, so not the same draws as PyTorch's)
        :param reward: the reward of the previous step, needed when ``return_mode="subtract"`` (DT, ODT-O)
        :return: the actions, in the action space's bounds (or its integers), and the updated context (None
            for BC)
        """
        obs, single = self._check_observation(observation)
        n_envs = length(obs)
        if not self.is_transformer:
            inputs = self._observation_feeds(obs, "observation")
            if "noise" in self.input_names:  # a discrete action's draw
                inputs["noise"] = self._noise(n_envs, deterministic)
            (actions,) = self.session.run(["action"], inputs)
            actions = actions.astype(self.action_dtype).reshape(n_envs, *self.action_shape)
            return (actions[0] if single else actions), None
        if state is None:
            state = self.new_context(n_envs)
            starts = np.ones(n_envs, dtype=bool)
        else:
            state = self._check_state(state, n_envs)
            starts = episode_starts(episode_start, n_envs)
        reward_scale = self.reward_scale if self.return_mode == "subtract" else None
        slot = state.begin(obs, starts, reward, reward_scale, self.max_timestep, self.input_limit)
        feeds = {
            **self._observation_feeds(state.observations, "observations"),
            "returns": state.returns,
            "actions": state.actions,
            "regions": state.regions,
            "timesteps": state.timesteps,
            "slot": slot,
        }
        if "noise" in self.input_names:
            feeds["noise"] = self._noise(n_envs, deterministic)
        results = dict(zip(self.output_names, self.session.run(None, {name: feeds[name] for name in self.input_names})))
        next_return = results["next_return"] if self.return_mode == "predicted" else None
        state.record(slot, results["scaled_action"], results.get("region"), next_return)
        actions = results["action"].astype(self.action_dtype).reshape(n_envs, *self.action_shape)
        return (actions[0] if single else actions), state

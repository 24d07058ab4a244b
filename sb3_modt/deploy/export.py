"""Export a trained model to one ONNX graph that :class:`~sb3_modt.deploy.OnnxPolicy` runs without PyTorch.

The graph of a decision transformer (MODT, MOTRDT, DT, ODTO) takes the context arrays that ``predict``
carries (raw observations: vectors as float32, frames in their dtype (uint8), a Dict's entries as one input
each, ``observations.<key>``; scaled returns-to-go, coded actions: in ``[-1, 1]``, or one-hot for a discrete
action space; MO-TRDT's region codes, episode steps) and each env's slot (the step just appended), and
returns the env's action (in the action space's bounds, or its integers), the same action coded (for the
context), MO-TRDT's region code of it and, for ``return_mode="predicted"``, the predicted next return. The
observation normalization (or SB3's frame scaling and the features extractor), the input bound and the
action decoding are inside the graph; the context bookkeeping stays in numpy.

The forward traced here (:class:`DecisionGraph`) is the policy's own acting step on the full ``K``-step
context, with the sampling noise as an input; ``tests/test_deploy.py`` checks that the two agree.
"""

from __future__ import annotations

import copy
import io
import json
import pathlib
import warnings
from typing import Any

import numpy as np
import torch as th
from torch import nn

from sb3_modt.common.actions import ActionCoding
from sb3_modt.common.observations import ObservationCoding
from sb3_modt.common.policies import INPUT_LIMIT, TransformerPolicy
from sb3_modt.common.save_util import space_to_json

FORMAT = "sb3-modt-onnx"
FORMAT_VERSION = 1
OPSET = 17
TRANSFORMER_ALGORITHMS = ("MODT", "MOTRDT", "DT", "ODTO")
EXPORTABLE = (*TRANSFORMER_ALGORITHMS, "BC")


class EnvAction(nn.Module):
    """The torch form of :meth:`~sb3_modt.common.actions.ActionCoding.decode` for the graphs: coded actions
    (n, act_dim) to the env's, unscaled to a Box's bounds or a discrete code's indices plus ``start``."""

    low: th.Tensor
    high: th.Tensor
    start: th.Tensor

    def __init__(self, coding: ActionCoding) -> None:
        super().__init__()
        self.coding = coding
        if coding.discrete:
            self.register_buffer("start", th.as_tensor(coding.start, dtype=th.int64))
        else:
            self.register_buffer("low", th.as_tensor(np.asarray(coding.low, dtype=np.float32).reshape(-1)))
            self.register_buffer("high", th.as_tensor(np.asarray(coding.high, dtype=np.float32).reshape(-1)))

    def forward(self, scaled: th.Tensor) -> th.Tensor:
        if not self.coding.discrete:
            return self.low + 0.5 * (scaled + 1.0) * (self.high - self.low)
        entries = th.stack([part.argmax(dim=-1) for part in scaled.split(self.coding.nvec, dim=-1)], dim=-1)
        return (entries + self.start).reshape(-1, *self.coding.shape)


class DecisionGraph(nn.Module):
    """The acting step of a :class:`TransformerPolicy` as one traceable function (eval mode only).

    Inputs (``n`` envs, ``K`` steps of context): ``observations`` (n, K, obs_dim) raw, ``returns``
    (n, K) scaled, ``actions`` (n, K, act_dim) coded, ``regions`` (n, K, n_bins * act_dim, MO-TRDT only),
    ``timesteps`` (n, K) int64, ``slot`` (n,) int64 (the step to act on) and ``noise`` (n, act_dim), the
    draw of a sampled action: standard normal for a Gaussian head, standard Gumbel for a categorical one
    (zeros: the mode). Outputs: the env's action, the action coded, the region code of it (MO-TRDT) and
    the predicted next return (``predict_return``).

    It calls the policy's own modules, as :meth:`TransformerPolicy.act` does: :meth:`~TransformerPolicy.embed`,
    :meth:`~TransformerPolicy.read_states` (the transformer with the last block on each row's ``s_t``),
    the action head and :meth:`~TransformerPolicy.next_return`. In eval mode on a CPU the transformer
    takes PyTorch's own attention (:mod:`sb3_modt.common.kernels`), which the exporter translates;
    ``tests/test_deploy.py`` checks the graph's actions against ``predict``'s.
    """

    def __init__(self, policy: TransformerPolicy, predict_return: bool) -> None:
        super().__init__()
        self.policy: Any = policy
        self.predict_return = predict_return
        self.env_action = EnvAction(policy.action_coding)

    def forward(self, *inputs: th.Tensor) -> tuple[th.Tensor, ...]:
        policy: Any = self.policy
        observations, inputs = observation_inputs(policy.observation_coding, inputs)
        if policy.region_dim is not None:
            returns, actions, regions, timesteps, slot, noise = inputs
        else:
            returns, actions, timesteps, slot, noise = inputs
            regions = None
        normalized = policy.normalize_observations(observations)
        if policy.observation_coding.flat:
            normalized = normalized.clamp(-INPUT_LIMIT, INPUT_LIMIT)
        tokens = policy.embed(normalized, returns.clamp(-INPUT_LIMIT, INPUT_LIMIT), actions, timesteps, regions)
        state_pos = slot * policy.tokens_per_step + policy.state_token  # (n,)
        hidden, cache = policy.read_states(tokens, state_pos)
        scaled = policy.action_head.sample(hidden, noise).clamp(-1.0, 1.0)  # zero noise: the mode
        outputs = [self.env_action(scaled), scaled]
        codes = None
        if policy.region_dim is not None:
            n_bins = int(policy.n_bins)
            bins = th.floor((scaled.double() + 1.0) * 0.5 * n_bins).clamp(0, n_bins - 1)  # as regions.py, in float64
            codes = (th.arange(n_bins, dtype=th.float64) <= bins[..., None]).float().reshape(-1, policy.region_dim)
            outputs.append(codes)
        if self.predict_return:
            step = th.gather(timesteps, 1, slot.reshape(-1, 1)).squeeze(1)  # (n,)
            outputs.append(policy.next_return(scaled, codes, cache, state_pos, step))
        return tuple(outputs)


def observation_inputs(coding: ObservationCoding, inputs: tuple[Any, ...]) -> tuple[Any, tuple[Any, ...]]:
    """The observation among a graph's inputs (the first; a Dict's, one per key, as a dict), and the rest."""
    if coding.kind == "dict":
        return dict(zip(coding.keys, inputs[: len(coding.keys)], strict=True)), inputs[len(coding.keys) :]
    return inputs[0], inputs[1:]


def observation_names(coding: ObservationCoding, name: str) -> list[str]:
    """The graph's observation input names: ``name``, or ``name.<key>`` for each key of a Dict."""
    return [f"{name}.{key}" for key in coding.keys] if coding.kind == "dict" else [name]


def _example_observations(coding: ObservationCoding, lead: tuple[int, ...], rng: np.random.Generator) -> list[Any]:
    """Example inputs of the observation: normal vectors, or zeros and ones in each entry's dtype."""
    if coding.flat:
        return [th.as_tensor(rng.normal(size=(*lead, coding.obs_dim)), dtype=th.float32)]
    return [th.as_tensor(rng.integers(0, 2, size=(*lead, *e.shape)).astype(e.dtype)) for e in coding.entries]


class BCGraph(nn.Module):
    """BC's MLP with the action decoding: raw observations (n, obs_dim) -> actions in the action space; for a
    discrete action also ``noise`` (n, act_dim), the standard Gumbel draw of a sampled action (zeros: the mode).
    Frames and Dict entries (one input each) are taken raw, in their dtype."""

    def __init__(self, policy: nn.Module) -> None:
        super().__init__()
        self.policy: Any = policy
        self.env_action = EnvAction(policy.action_coding)  # type: ignore[arg-type]

    def forward(self, *inputs: th.Tensor) -> th.Tensor:
        observation, rest = observation_inputs(self.policy.observation_coding, inputs)
        noise = rest[0] if rest else None
        head = self.policy.action_head
        features = self.policy.features(observation)
        return self.env_action(features if head is None else head.sample(features, noise))  # type: ignore[no-any-return]


def _package_version() -> str:
    return (pathlib.Path(__file__).parents[1] / "version.txt").read_text().strip()


def _cpu_eval_copy(policy: nn.Module) -> nn.Module:
    """An fp32 eval-mode copy of ``policy`` on the CPU, without its optimizer; the model is left untouched."""
    optimizer = policy.optimizer  # type: ignore[union-attr]
    policy.optimizer = None  # type: ignore[assignment,union-attr]
    saved: dict[str, Any] = {
        key: policy.__dict__.pop(key) for key in ("_inference_copy", "_weight_slots") if key in policy.__dict__
    }
    try:
        net = copy.deepcopy(policy)
    finally:
        policy.optimizer = optimizer  # type: ignore[union-attr]
        policy.__dict__.update(saved)
    return net.to("cpu", th.float32).eval()


def build_graph(model: Any) -> tuple[nn.Module, list[str], list[str], tuple[th.Tensor, ...], dict[str, str]]:
    """The module to trace, its input and output names, example inputs (2 envs) and the file's metadata."""
    algorithm = type(model).__name__
    if algorithm not in EXPORTABLE or not hasattr(model, "policy"):
        raise ValueError(
            f"model: {algorithm} cannot be exported to ONNX; export_onnx takes one of {list(EXPORTABLE)} "
            "(an instance, e.g. MODT.load('model.zip'))"
        )
    coding: ActionCoding = model.policy.action_coding
    observation_coding: ObservationCoding = model.policy.observation_coding
    obs_dim = observation_coding.obs_dim
    act_dim = coding.width
    metadata: dict[str, Any] = {
        "format": FORMAT,
        "format_version": FORMAT_VERSION,
        "algorithm": algorithm,
        "sb3_modt_version": _package_version(),
        "observation_space": space_to_json(model.observation_space),
        "action_space": space_to_json(model.action_space),
        "input_limit": INPUT_LIMIT,
        "action_noise": "gumbel" if coding.discrete else "normal",
    }
    n = 2
    rng = np.random.default_rng(0)
    if algorithm == "BC":
        graph: nn.Module = BCGraph(_cpu_eval_copy(model.policy))
        metadata.update(return_mode="none", context_len=0)
        observation = (
            [th.zeros(n, obs_dim)] if observation_coding.flat else _example_observations(observation_coding, (n,), rng)
        )
        names = observation_names(observation_coding, "observation")
        if coding.discrete:
            return graph, [*names, "noise"], ["action"], (*observation, th.zeros(n, act_dim)), _as_strings(metadata)
        return graph, names, ["action"], tuple(observation), _as_strings(metadata)

    policy = _cpu_eval_copy(model.policy)
    assert isinstance(policy, TransformerPolicy)
    predict_return = model.return_mode == "predicted"
    context_len = int(model.eval_context_len or policy.context_len)
    metadata.update(
        context_len=context_len,
        target_return=float(model.target_return),
        return_mode=model.return_mode,
        reward_scale=float(policy.reward_scale),
        max_timestep=int(policy.max_timestep),
        n_bins=policy.n_bins,
        region_dim=policy.region_dim,
        obs_dim=obs_dim,
        act_dim=act_dim,
        embed_dim=policy.config.embed_dim,
        n_layer=policy.config.n_layer,
        n_head=policy.config.n_head,
    )
    example = [
        *_example_observations(observation_coding, (n, context_len), rng),
        th.as_tensor(rng.normal(size=(n, context_len)), dtype=th.float32),
        th.as_tensor(rng.uniform(-1, 1, size=(n, context_len, act_dim)), dtype=th.float32),
    ]
    names = [*observation_names(observation_coding, "observations"), "returns", "actions"]
    if policy.region_dim is not None:
        example.append(th.zeros(n, context_len, policy.region_dim))
        names.append("regions")
    example += [
        th.zeros(n, context_len, dtype=th.int64),
        th.full((n,), context_len - 1, dtype=th.int64),
        th.zeros(n, act_dim),
    ]
    names += ["timesteps", "slot", "noise"]
    outputs = ["action", "scaled_action"]
    if policy.region_dim is not None:
        outputs.append("region")
    if predict_return:
        outputs.append("next_return")
    return (
        DecisionGraph(policy, predict_return),
        names,
        outputs,
        tuple(example),
        _as_strings(metadata),
    )


def _as_strings(metadata: dict[str, Any]) -> dict[str, str]:
    return {key: value if isinstance(value, str) else json.dumps(value) for key, value in metadata.items()}


PRECISIONS = ("fp32", "int8")


def export_onnx(model: Any, path: str | pathlib.Path, precision: str = "fp32") -> pathlib.Path:
    """Write ``model`` (MODT, MOTRDT, DT, ODTO or BC) as one ONNX graph for :class:`~sb3_modt.deploy.OnnxPolicy`.

    The graph holds the observation normalization and the action unscaling; the file's metadata holds
    the spaces, the context length ``K`` (``eval_context_len`` where set), the target return, the
    return mode, the reward scale, the algorithm, the precision and the package version. A bf16 model
    is exported from its fp32 weights.

    :param model: a trained sb3-modt model
    :param path: the ``.onnx`` file to write (folders are created)
    :param precision: ``"fp32"`` (the model's ``predict`` to about 1e-6) or ``"int8"`` (onnxruntime's
        dynamic quantization of the weight matrices: about twice as fast on a CPU, actions off by up to a
        few hundredths; check it on your task before deploying it)
    :return: the path written
    """
    import onnx

    if precision not in PRECISIONS:
        raise ValueError(f"precision: {precision!r} is not one of {PRECISIONS}")
    graph, input_names, output_names, example, metadata = build_graph(model)
    buffer = io.BytesIO()
    with th.no_grad(), warnings.catch_warnings():
        warnings.simplefilter("ignore")  # the TorchScript exporter's deprecation and tracer notices
        th.onnx.export(
            graph,
            example,
            buffer,  # type: ignore[arg-type]
            input_names=input_names,
            output_names=output_names,
            dynamic_axes={name: {0: "n_envs"} for name in (*input_names, *output_names)},
            opset_version=OPSET,
            dynamo=False,
        )
    proto = onnx.load_from_string(buffer.getvalue())
    if precision == "int8":
        proto = _quantize(proto)
    # The exporter drops inputs the graph does not read (a timestep or noise input some models lack).
    metadata["inputs"] = json.dumps([value.name for value in proto.graph.input])
    metadata["outputs"] = json.dumps([value.name for value in proto.graph.output])
    metadata["precision"] = precision
    proto.doc_string = f"sb3-modt {metadata['algorithm']} policy; run it with sb3_modt.deploy.OnnxPolicy"
    del proto.metadata_props[:]
    for key, value in metadata.items():
        entry = proto.metadata_props.add()
        entry.key, entry.value = key, value
    onnx.checker.check_model(proto)
    target = pathlib.Path(path)
    target.parent.mkdir(parents=True, exist_ok=True)
    onnx.save(proto, str(target))
    return target


def _quantize(proto: Any) -> Any:
    """``proto`` with its weight matrices quantized to int8 (onnxruntime's dynamic quantization)."""
    import tempfile

    import onnx
    from onnxruntime.quantization import QuantType, quantize_dynamic

    with tempfile.TemporaryDirectory() as folder:
        source, quantized = pathlib.Path(folder) / "fp32.onnx", pathlib.Path(folder) / "int8.onnx"
        onnx.save(proto, str(source))
        quantize_dynamic(str(source), str(quantized), weight_type=QuantType.QInt8)
        return onnx.load(str(quantized))

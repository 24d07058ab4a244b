"""Export a trained model to one ONNX graph that :class:`~sb3_modt.deploy.OnnxPolicy` runs without PyTorch.

The graph of a decision transformer (MODT, MOTRDT, DT, ODTO) takes the context arrays that ``predict``
carries (raw observations, scaled returns-to-go, actions in ``[-1, 1]``, MO-TRDT's region codes, episode
steps) and each env's slot (the step just appended), and returns the action in the action space's
bounds, the same action in ``[-1, 1]`` (for the context), MO-TRDT's region code of it and, for
``return_mode="predicted"``, the predicted next return. The observation normalization, the input bound
and the action unscaling are inside the graph; the context bookkeeping stays in numpy.

The forward traced here is written in plain tensor math (:class:`DecisionGraph`): the policy's own
inference path picks fused kernels and a key/value cache by device and dtype, which tracing would bake
in. ``tests/test_deploy.py`` checks that the two agree.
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
import torch.nn.functional as F
from torch import nn

from sb3_modt.common.heads import GaussianHead
from sb3_modt.common.policies import INPUT_LIMIT, TransformerPolicy
from sb3_modt.common.save_util import space_to_json

FORMAT = "sb3-modt-onnx"
FORMAT_VERSION = 1
OPSET = 17
TRANSFORMER_ALGORITHMS = ("MODT", "MOTRDT", "DT", "ODTO")
EXPORTABLE = (*TRANSFORMER_ALGORITHMS, "BC")


def _linear(layer: Any, x: th.Tensor, start: int | None = None, stop: int | None = None) -> th.Tensor:
    """``layer`` (output features ``start:stop``) on 2-D ``x``: one Gemm node, the bias fused."""
    weight, bias = layer.weight[start:stop], layer.bias[start:stop]
    return F.linear(x, weight, bias)


def _mlp(block: Any, x: th.Tensor) -> th.Tensor:
    first, activation, second = block.mlp.net
    return _linear(second, activation(_linear(first, x)))


class DecisionGraph(nn.Module):
    """The inference of a :class:`TransformerPolicy` in plain tensor math, for tracing (eval mode only).

    Inputs (``n`` envs, ``K`` steps of context): ``observations`` (n, K, obs_dim) raw, ``returns``
    (n, K) scaled, ``actions`` (n, K, act_dim) in ``[-1, 1]``, ``regions`` (n, K, n_bins * act_dim,
    MO-TRDT only), ``timesteps`` (n, K) int64, ``slot`` (n,) int64 (the step to act on) and ``noise``
    (n, act_dim), the standard normal draw of a sampled Gaussian action (zeros: the mean).
    Outputs: the action unscaled to the action space, the action in ``[-1, 1]``, the region code of it
    (MO-TRDT) and the predicted next return (``predict_return``).

    Every shape but ``n`` is a constant of the graph (``K`` included), and the linear layers act on
    2-D ``(rows, features)`` tensors, so that the exported graph is Gemm nodes with constant reshapes
    between them rather than shape arithmetic.
    """

    low: th.Tensor
    high: th.Tensor

    def __init__(
        self, policy: TransformerPolicy, low: np.ndarray, high: np.ndarray, predict_return: bool, context_len: int
    ) -> None:
        super().__init__()
        self.policy: Any = policy
        self.predict_return = predict_return
        self.context_len = context_len
        self.n_tokens = context_len * policy.tokens_per_step
        self.register_buffer("low", th.as_tensor(np.asarray(low, dtype=np.float32).reshape(-1)))
        self.register_buffer("high", th.as_tensor(np.asarray(high, dtype=np.float32).reshape(-1)))

    def _split_heads(self, x: th.Tensor, length: int) -> th.Tensor:
        """(n * length, C) -> (n, nh, length, hs)."""
        n_head = self.policy.config.n_head
        return x.reshape(-1, length, n_head, self.policy.config.embed_dim // n_head).transpose(1, 2)

    def _attend(self, q: th.Tensor, k: th.Tensor, v: th.Tensor, bias: th.Tensor) -> th.Tensor:
        """Softmax attention with an additive ``bias`` (0 or -inf) -> (n * T_q, C)."""
        scores = th.matmul(q, k.transpose(-2, -1)) * (q.shape[-1] ** -0.5) + bias
        y = th.matmul(scores.softmax(dim=-1), v).transpose(1, 2)  # (n, T_q, nh, hs)
        return y.reshape(-1, self.policy.config.embed_dim)

    def _embed(self, observations: th.Tensor, returns: th.Tensor, actions: th.Tensor, timesteps: th.Tensor,
               regions: th.Tensor | None) -> th.Tensor:  # fmt: skip
        """:meth:`TransformerPolicy.embed` with constant shapes: (n * K * tokens_per_step, C)."""
        policy: Any = self.policy
        steps = self.context_len
        per_type = [
            _linear(policy.embed_return, returns.reshape(-1, 1)),
            _linear(policy.embed_state, observations.reshape(-1, policy.obs_dim)),
        ]
        if policy.embed_region is not None:
            assert regions is not None and policy.region_dim is not None
            per_type.append(_linear(policy.embed_region, regions.reshape(-1, policy.region_dim)))
        per_type.append(_linear(policy.embed_action, actions.reshape(-1, policy.act_dim)))
        tokens = th.stack(per_type, dim=1)  # (n * K, tokens_per_step, C)
        if policy.embed_timestep is not None:
            tokens = tokens + policy.embed_timestep(timesteps.reshape(-1, steps)).reshape(-1, 1, tokens.shape[-1])
        return policy.embed_ln(tokens.reshape(-1, tokens.shape[-1]))

    def forward(self, *inputs: th.Tensor) -> tuple[th.Tensor, ...]:
        policy: Any = self.policy
        if policy.region_dim is not None:
            observations, returns, actions, regions, timesteps, slot, noise = inputs
        else:
            observations, returns, actions, timesteps, slot, noise = inputs
            regions = None
        channels, length = policy.config.embed_dim, self.n_tokens
        normalized = ((observations - policy.state_mean) / policy.state_std).clamp(-INPUT_LIMIT, INPUT_LIMIT)
        returns = returns.clamp(-INPUT_LIMIT, INPUT_LIMIT)
        x = self._embed(normalized, returns, actions, timesteps, regions)  # (n * T, C)
        positions = th.arange(length)
        causal = th.zeros(length, length).masked_fill(positions[None, :] > positions[:, None], float("-inf"))
        state_pos = slot * policy.tokens_per_step + policy.state_token  # (n,)
        seen = positions[None, :] <= state_pos[:, None]  # (n, T): keys up to each row's s_t
        at_state = th.zeros(seen.shape).masked_fill(~seen, float("-inf"))[:, None, None, :]  # (n, 1, 1, T)
        pick = state_pos.reshape(-1, 1, 1).expand(-1, 1, channels)  # gathers each row's s_t token
        blocks = list(policy.transformer.blocks)
        cache = []
        for index, block in enumerate(blocks):
            h = block.ln_1(x)
            kv = _linear(block.attn.qkv, h, channels, 3 * channels)
            k = self._split_heads(kv[:, :channels], length)
            v = self._split_heads(kv[:, channels:], length)
            cache.append((k, v))
            if index == len(blocks) - 1:  # only each row's s_t token is read: the last block runs on it alone
                x = th.gather(x.reshape(-1, length, channels), 1, pick).reshape(-1, channels)  # (n, C)
                h = th.gather(h.reshape(-1, length, channels), 1, pick).reshape(-1, channels)
                q = self._split_heads(_linear(block.attn.qkv, h, 0, channels), 1)
                y = self._attend(q, k, v, at_state)
            else:
                q = self._split_heads(_linear(block.attn.qkv, h, 0, channels), length)
                y = self._attend(q, k, v, causal)
            x = x + _linear(block.attn.proj, y)
            x = x + _mlp(block, block.ln_2(x))
        hidden = policy.transformer.ln_f(x)  # (n, C)

        head = policy.action_head
        if isinstance(head, GaussianHead):
            mean, log_std = head(hidden)
            drawn = mean + noise * log_std.exp()
            scaled = th.tanh(drawn) if head.likelihood == "tanh" else drawn
        else:
            scaled = head.mode(hidden)
        scaled = scaled.clamp(-1.0, 1.0)
        outputs = [self.low + 0.5 * (scaled + 1.0) * (self.high - self.low), scaled]

        codes = None
        if policy.region_dim is not None:
            n_bins = int(policy.n_bins)  # type: ignore[arg-type]
            bins = th.floor((scaled.double() + 1.0) * 0.5 * n_bins).clamp(0, n_bins - 1)  # as regions.py, in float64
            bits = th.arange(n_bins, dtype=th.float64) <= bins[..., None]
            codes = bits.float().reshape(-1, policy.region_dim)
            outputs.append(codes)
        if self.predict_return:
            outputs.append(self._next_return(scaled, codes, cache, at_state, timesteps, slot))
        return tuple(outputs)

    def _next_return(
        self,
        scaled: th.Tensor,
        codes: th.Tensor | None,
        cache: list[tuple[th.Tensor, th.Tensor]],
        at_state: th.Tensor,
        timesteps: th.Tensor,
        slot: th.Tensor,
    ) -> th.Tensor:
        """Feed the executed action's token(s) through the cached context and read ``g_{t+1}`` (MO-DT, §4.3)."""
        policy: Any = self.policy
        channels = policy.config.embed_dim
        new = [_linear(policy.embed_action, scaled)]
        if codes is not None:
            assert policy.embed_region is not None
            new.insert(0, _linear(policy.embed_region, codes))
        n_new = len(new)
        extra = th.stack(new, dim=1)  # (n, m, C): [ā_t,] a_t
        if policy.embed_timestep is not None:
            step = th.gather(timesteps, 1, slot.reshape(-1, 1))  # (n, 1)
            extra = extra + policy.embed_timestep(step)
        x = policy.embed_ln(extra.reshape(-1, channels))  # (n * m, C)
        # Cached keys up to each row's s_t, then the new tokens causally among themselves.
        positions = th.arange(n_new)
        causal = th.zeros(n_new, n_new).masked_fill(positions[None, :] > positions[:, None], float("-inf"))
        rows = th.zeros_like(at_state[..., :1])  # (n, 1, 1, 1): broadcasts each mask to every row
        bias = th.cat([at_state + rows.expand(-1, -1, n_new, -1), causal + rows], dim=3)  # (n, 1, m, T + m)
        for block, (k_past, v_past) in zip(policy.transformer.blocks, cache):
            h = block.ln_1(x)
            qkv = _linear(block.attn.qkv, h)
            q, k, v = (self._split_heads(qkv[:, i * channels : (i + 1) * channels], n_new) for i in range(3))
            y = self._attend(q, th.cat([k_past, k], dim=2), th.cat([v_past, v], dim=2), bias)
            x = x + _linear(block.attn.proj, y)
            x = x + _mlp(block, block.ln_2(x))
        hidden = policy.transformer.ln_f(x.reshape(-1, n_new, channels)[:, -1])
        return policy.return_head.mode(hidden).squeeze(-1).float()


class BCGraph(nn.Module):
    """BC's MLP with the action unscaling: raw observations (n, obs_dim) -> actions in the action space."""

    low: th.Tensor
    high: th.Tensor

    def __init__(self, policy: nn.Module, low: np.ndarray, high: np.ndarray) -> None:
        super().__init__()
        self.policy = policy
        self.register_buffer("low", th.as_tensor(np.asarray(low, dtype=np.float32).reshape(-1)))
        self.register_buffer("high", th.as_tensor(np.asarray(high, dtype=np.float32).reshape(-1)))

    def forward(self, observation: th.Tensor) -> th.Tensor:
        scaled = self.policy(observation)
        return self.low + 0.5 * (scaled + 1.0) * (self.high - self.low)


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
    low, high = model.action_space.low, model.action_space.high
    obs_dim = int(np.prod(model.observation_space.shape))
    act_dim = int(np.prod(model.action_space.shape))
    metadata: dict[str, Any] = {
        "format": FORMAT,
        "format_version": FORMAT_VERSION,
        "algorithm": algorithm,
        "sb3_modt_version": _package_version(),
        "observation_space": space_to_json(model.observation_space),
        "action_space": space_to_json(model.action_space),
        "input_limit": INPUT_LIMIT,
    }
    n = 2
    if algorithm == "BC":
        graph: nn.Module = BCGraph(_cpu_eval_copy(model.policy), low, high)
        metadata.update(return_mode="none", context_len=0)
        return graph, ["observation"], ["action"], (th.zeros(n, obs_dim),), _as_strings(metadata)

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
    rng = np.random.default_rng(0)
    example = [
        th.as_tensor(rng.normal(size=(n, context_len, obs_dim)), dtype=th.float32),
        th.as_tensor(rng.normal(size=(n, context_len)), dtype=th.float32),
        th.as_tensor(rng.uniform(-1, 1, size=(n, context_len, act_dim)), dtype=th.float32),
    ]
    names = ["observations", "returns", "actions"]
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
        DecisionGraph(policy, low, high, predict_return, context_len),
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

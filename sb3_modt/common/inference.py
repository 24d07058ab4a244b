"""The bf16 inference copy of a policy: weights cast once, matrices laid out once for oneDNN.

``predict`` with ``precision="bf16"`` acts on a bf16 copy of the policy instead of autocasting the fp32
one (autocast casts every weight matrix again on every call). :func:`inference_copy` makes that copy
and keeps it, in the policy's ``__dict__`` (not a submodule: neither saved nor moved with the policy),
until any weight changes; :class:`_InferenceLinear` replaces each linear layer of the copy.
``tests/test_perf_paths.py`` compares the copy's actions with the fp32 policy's.
"""

from __future__ import annotations

import copy
from collections.abc import Iterable
from typing import Any, TypeVar

import numpy as np
import torch as th
import torch.nn.functional as F
from stable_baselines3.common.policies import BasePolicy
from torch import nn

PolicyT = TypeVar("PolicyT", bound=BasePolicy)


def _version_key(tensors: Iterable[th.Tensor | None]) -> tuple[tuple[int, int], ...]:
    """Storage address and in-place version of each tensor: changes when one is replaced or modified."""
    return tuple((t.data_ptr(), t._version) for t in tensors if t is not None)


def _pack_for_onednn(weight: th.Tensor, rows: int) -> th.Tensor | None:
    """``weight`` laid out once in oneDNN's blocked format for products of about ``rows`` rows, or None
    where this torch build or CPU has no such path (no oneDNN, or no bf16 support in it)."""
    mkldnn = th.backends.mkldnn
    if weight.device.type != "cpu" or not mkldnn.is_available():
        return None
    if weight.dtype == th.bfloat16 and not th.ops.mkldnn._is_mkldnn_bf16_supported():
        return None
    try:  # private oneDNN ops: a torch without them, or with other signatures, keeps F.linear
        packed = th.ops.mkldnn._reorder_linear_weight(weight.contiguous(), rows)
        ones = weight.new_ones(2, weight.shape[1])
        probe = th.ops.mkldnn._linear_pointwise(ones, packed, None, "none", [], "")
    except (RuntimeError, AttributeError, NotImplementedError, TypeError):
        return None
    expected = F.linear(ones, weight)
    agrees = probe.shape == expected.shape and th.allclose(probe.float(), expected.float(), rtol=1e-2, atol=1e-2)
    return packed if agrees else None


class _InferenceLinear(nn.Linear):
    """A bf16 linear layer of an inference copy, with its weight matrix laid out for oneDNN once.

    oneDNN's bf16 product re-lays out (packs) the weight matrix on every ``F.linear`` call; packed once
    here, a context of 60 tokens runs its products about a quarter faster, 16 rows twice as fast
    (``python benchmarks/performance/kernel_timings.py``). Up to ``SMALL_ROWS`` rows (one env's single token) take
    the fp32 product plus two casts, which is as fast; where oneDNN has no bf16, ``F.linear`` serves.
    :meth:`project` computes a slice of the output features (the query, or the keys and values, of a
    fused attention projection) with its own packed slice.
    """

    SMALL_ROWS = 2
    PACKED_ROWS = 60  # oneDNN's layout hint: one env's full context at the paper's K = 20

    def __init__(self, source: nn.Linear, dtype: th.dtype) -> None:
        # Built on the meta device: no initialization draws from the caller's random generator.
        super().__init__(source.in_features, source.out_features, bias=source.bias is not None, device="meta")
        self.weight = nn.Parameter(source.weight.detach().to(dtype), requires_grad=False)
        self.bias = None if source.bias is None else nn.Parameter(source.bias.detach().to(dtype), requires_grad=False)
        self.weight32 = source.weight.detach().clone()
        self.bias32 = None if source.bias is None else source.bias.detach().clone()
        self._packed: dict[tuple[int, int], th.Tensor | None] = {}

    def __getstate__(self) -> dict[str, Any]:
        # oneDNN tensors have no storage to copy or pickle: a copy packs its own again when it acts.
        return {**self.__dict__, "_packed": {}}

    def forward(self, x: th.Tensor) -> th.Tensor:
        return self.project(x, 0, self.out_features)

    def project(self, x: th.Tensor, start: int, stop: int) -> th.Tensor:
        """``x`` times output features ``start:stop`` of the layer."""
        bias = None if self.bias is None else self.bias[start:stop]
        if x.device.type == "cpu":
            if x.numel() <= self.SMALL_ROWS * self.in_features:
                bias32 = None if self.bias32 is None else self.bias32[start:stop]
                return F.linear(x.float(), self.weight32[start:stop], bias32).to(x.dtype)
            key = (start, stop)
            if key not in self._packed:
                self._packed[key] = _pack_for_onednn(self.weight[start:stop], self.PACKED_ROWS)
            packed = self._packed[key]
            if packed is not None and x.dtype == packed.dtype:
                return th.ops.mkldnn._linear_pointwise(x, packed, bias, "none", [], "")
        return F.linear(x, self.weight[start:stop], bias)


def _weights_key(module: nn.Module) -> tuple[tuple[int, int], ...]:
    """Changes whenever a parameter or buffer of ``module`` is replaced or modified in place (optimizer step, load).

    The (module, name) slots are listed once: a walk of ``parameters()`` on every ``predict`` costs
    more than the key itself.
    """
    slots = module.__dict__.get("_weight_slots")
    if slots is None:
        slots = [(child._parameters, name) for child in module.modules() for name in child._parameters]
        slots += [(child._buffers, name) for child in module.modules() for name in child._buffers]
        module.__dict__["_weight_slots"] = slots
    return _version_key(table[name] for table, name in slots)


def inference_copy(policy: PolicyT, dtype: th.dtype) -> PolicyT:
    """A ``dtype`` copy of ``policy`` for acting (no optimizer, eval mode, :class:`_InferenceLinear` layers).

    Kept until any weight of ``policy`` changes, so it never acts on stale weights.
    """
    key = (dtype, _weights_key(policy))
    cached = policy.__dict__.get("_inference_copy")
    if cached is None or cached[0] != key:
        optimizer, policy.optimizer = policy.optimizer, None  # type: ignore[assignment]
        for attribute in ("_inference_copy", "_weight_slots"):
            policy.__dict__.pop(attribute, None)  # not carried into the copy
        try:
            net = copy.deepcopy(policy)
        finally:
            policy.optimizer = optimizer
        net.to(dtype).eval()
        originals = dict(policy.named_modules())
        for parent_name, parent in list(net.named_modules()):
            for name, child in list(parent.named_children()):
                if type(child) is nn.Linear:
                    source = originals[f"{parent_name}.{name}" if parent_name else name]
                    setattr(parent, name, _InferenceLinear(source, dtype))  # type: ignore[arg-type]
        policy.__dict__["_inference_copy"] = cached = (key, net)
    return cached[1]


def numpy_stats(policy: nn.Module) -> tuple[np.ndarray, np.ndarray]:
    """The policy's ``state_mean`` and ``state_std`` as float32 arrays (cached until the buffers change)."""
    mean, std = policy.get_buffer("state_mean"), policy.get_buffer("state_std")
    key = _version_key((mean, std))
    cached = policy.__dict__.get("_stats_copy")
    if cached is None or cached[0] != key:
        stats = (mean.cpu().numpy().copy(), std.cpu().numpy().copy())
        policy.__dict__["_stats_copy"] = cached = (key, stats)
    return cached[1]

"""The measurements behind the CPU fast paths of ``sb3_modt.common`` (one thread, median times).

1. a 256 -> 1024 linear layer by number of rows: fp32, bf16, bf16 on weights packed for oneDNN once,
   and fp32 weights on bf16 inputs (two casts): why a bf16 inference copy packs its weights and keeps
   fp32 ones for inputs of up to 2 rows;
2. causal attention forward + backward at the training shape (256 x 4 heads, 60 tokens, 64 per head):
   SDPA's causal kernel vs the explicit two-``baddbmm`` path the transformer trains with on CPU;
3. a dropout mask for a (256, 60, 256) bf16 activation: a bool mask converted afterwards vs the
   comparison written straight in bf16;
4. with ``--compile``: the transformer's forward + backward at the paper's size in bf16, eager vs
   ``torch.compile`` (compiling takes a minute on 2 cores).

    python benchmarks/performance/kernel_timings.py [--compile] [--quick]

``--quick`` times each kernel a few times at a batch of 16 instead of 256: a check that every section
runs (the tests use it), not figures to write down.
"""

from __future__ import annotations

import argparse
import functools
import statistics
import time
from collections.abc import Callable

import torch as th
import torch.nn.functional as F


def median_us(function: Callable[[], object], repeats: int, warmup: int = 3) -> float:
    for _ in range(warmup):
        function()
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        function()
        times.append(time.perf_counter() - start)
    return 1e6 * statistics.median(times)


def _fp32_product(x: th.Tensor, weight: th.Tensor, bias: th.Tensor) -> th.Tensor:
    return F.linear(x.float(), weight, bias).to(x.dtype)


def _packed_product(x: th.Tensor, packed: th.Tensor, bias: th.Tensor) -> th.Tensor:
    return th.ops.mkldnn._linear_pointwise(x, packed, bias, "none", [], "")


def _sdpa(q: th.Tensor, k: th.Tensor, v: th.Tensor, bias: th.Tensor) -> None:
    F.scaled_dot_product_attention(q, k, v, is_causal=True).sum().backward()


def _explicit(q: th.Tensor, k: th.Tensor, v: th.Tensor, bias: th.Tensor) -> None:
    q3, k3, v3 = (t.reshape(-1, t.shape[-2], t.shape[-1]) for t in (q, k, v))
    scores = th.baddbmm(bias, q3, k3.transpose(1, 2), alpha=q.shape[-1] ** -0.5)
    th.bmm(scores.softmax(-1), v3).sum().backward()


def linear_rows(quick: bool = False) -> list[str]:
    from sb3_modt.common.inference import _pack_for_onednn

    lines = ["| rows | fp32 (µs) | bf16 (µs) | bf16, packed weights (µs) | fp32 weights, bf16 in/out (µs) |",
             "|---|---|---|---|---|"]  # fmt: skip
    weight, bias = th.randn(1024, 256), th.randn(1024)
    weight16, bias16 = weight.bfloat16(), bias.bfloat16()
    packed = _pack_for_onednn(weight16, 60)
    for rows in (1, 2, 4, 8, 16, 60, 960):
        x = th.randn(rows, 256)
        x16 = x.bfloat16()
        repeats = 3 if quick else 300 if rows < 100 else 50
        fp32 = median_us(functools.partial(F.linear, x, weight, bias), repeats)
        bf16 = median_us(functools.partial(F.linear, x16, weight16, bias16), repeats)
        mixed = median_us(functools.partial(_fp32_product, x16, weight, bias), repeats)
        on_packed = "n/a"
        if packed is not None:
            on_packed = f"{median_us(functools.partial(_packed_product, x16, packed, bias16), repeats):,.0f}"
        lines.append(f"| {rows} | {fp32:,.0f} | {bf16:,.0f} | {on_packed} | {mixed:,.0f} |")
    return lines


def attention_paths(quick: bool = False) -> list[str]:
    lines = ["| dtype | SDPA causal (ms) | explicit baddbmm (ms) |", "|---|---|---|"]
    batch, repeats = (16, 2) if quick else (256, 7)
    for dtype in (th.float32, th.bfloat16):
        q, k, v = (th.randn(batch, 4, 60, 64, dtype=dtype, requires_grad=True) for _ in range(3))
        bias = th.full((60, 60), float("-inf"), dtype=dtype).triu(1)

        tensors = (q, k, v, bias)
        sdpa, explicit = (median_us(functools.partial(path, *tensors), repeats) / 1e3 for path in (_sdpa, _explicit))
        lines.append(f"| {str(dtype)[6:]} | {sdpa:,.1f} | {explicit:,.1f} |")
    return lines


def dropout_masks(quick: bool = False) -> list[str]:
    like = th.empty(16 if quick else 256, 60, 256, dtype=th.bfloat16)
    lanes = th.empty(like.numel() // 4, dtype=th.int64).random_(-(2**63), None).view(th.int16).view(like.shape)
    threshold = round(0.1 * 65536) - 32768
    repeats = 3 if quick else 30
    converted = median_us(lambda: (lanes >= threshold).to(th.bfloat16), repeats)
    direct = median_us(lambda: th.ge(lanes, threshold, out=th.empty_like(like)), repeats)
    return ["| bool mask, then .to(bf16) (ms) | th.ge(..., out=bf16) (ms) |", "|---|---|",
            f"| {converted / 1e3:.2f} | {direct / 1e3:.2f} |"]  # fmt: skip


def compiled_transformer(quick: bool = False) -> list[str]:
    from sb3_modt.common.transformer import CausalTransformer, TransformerConfig

    model = CausalTransformer(TransformerConfig()).train()
    tokens = th.randn(16 if quick else 256, 60, 256).bfloat16().requires_grad_()

    def step(net: Callable[..., tuple[th.Tensor, object]]) -> None:
        with th.autocast("cpu", dtype=th.bfloat16):
            hidden, _ = net(tokens)
        hidden.float().square().mean().backward()

    eager = median_us(lambda: step(model), 5, warmup=2)
    compiled_model = th.compile(model)
    start = time.perf_counter()
    step(compiled_model)
    first = time.perf_counter() - start
    compiled = median_us(lambda: step(compiled_model), 5, warmup=1)
    return ["| eager (ms) | torch.compile (ms) | first compiled call (s) |", "|---|---|---|",
            f"| {eager / 1e3:,.0f} | {compiled / 1e3:,.0f} | {first:.0f} |"]  # fmt: skip


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--compile", action="store_true", help="also time torch.compile (slow to compile)")
    parser.add_argument("--quick", action="store_true", help="a few repeats at batch 16: checks that it runs")
    args = parser.parse_args(argv)
    th.set_num_threads(1)
    th.manual_seed(0)
    sections = [("1. Linear 256 -> 1024", linear_rows), ("2. Training attention, forward + backward", attention_paths),
                ("3. Dropout mask", dropout_masks)]  # fmt: skip
    if args.compile:
        sections.append(("4. Transformer forward + backward, bf16 (paper size)", compiled_transformer))
    print(f"torch {th.__version__}, 1 thread, CPU capability {th.backends.cpu.get_cpu_capability()}")
    for title, section in sections:
        print(f"\n### {title}\n")
        print("\n".join(section(args.quick)), flush=True)


if __name__ == "__main__":
    main()

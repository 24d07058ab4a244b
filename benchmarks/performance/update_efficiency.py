"""How close a mini-size update comes to this CPU's matrix-product rate, per algorithm, in one process.

For DT, ODT-O, MO-DT and MO-TRDT at mini9's settings (64/2/4, K=20, batch 64; fp32, 1 torch thread):

- GFLOP per update: the matrix-product FLOPs of one update (forward and backward), counted by PyTorch's
  ``FlopCounterMode``;
- ms per update: the median over ``--rounds`` interleaved blocks of ``--block`` updates;
- the achieved GFLOP/s as a fraction of the same process's fp32 matmul rate, measured before and after
  the updates at 512 x 512 x 512 and at the mini QKV shape (3,840 x 64 x 192);
- evaluation: env steps per second of ``evaluate`` with 10 envs (``--eval-episodes`` episodes).

Every figure is a ratio inside this one run, so a busy neighbour shifts them together.

    python benchmarks/performance/update_efficiency.py
    python benchmarks/performance/update_efficiency.py --rounds 3 --block 20 --eval-episodes 10
"""

from __future__ import annotations

import argparse
import statistics
import time

import torch as th
from torch.utils.flop_counter import FlopCounterMode

from sb3_modt import DT, MODT, MOTRDT, ODTO
from sb3_modt.benchmark.results import machine_info
from sb3_modt.data import load_dataset
from sb3_modt.evaluation import evaluate

MINI9 = dict(
    batch_size=64,
    context_len=20,
    learning_rate=1e-3,
    warmup_steps=200,
    grad_norm_interval=0,
    policy_kwargs=dict(embed_dim=64, n_layer=2, n_head=4, dropout=0.1),
)
ALGORITHMS = {"DT": DT, "ODT-O": ODTO, "MO-DT": MODT, "MO-TRDT": MOTRDT}


def matmul_rate(m: int, k: int, n: int, repeats: int = 30) -> float:
    """GFLOP/s of fp32 ``(m, k) @ (k, n)``: the best of ``repeats`` timed products."""
    a, b = th.randn(m, k), th.randn(k, n)
    best = float("inf")
    for _ in range(repeats):
        started = time.perf_counter()
        a @ b
        best = min(best, time.perf_counter() - started)
    return 2 * m * k * n / best / 1e9


def update_flops(model: object) -> float:
    """Matrix-product FLOPs of one update (forward and backward)."""
    counter = FlopCounterMode(display=False)
    with counter:
        model.train(1)  # type: ignore[attr-defined]
    return float(counter.get_total_flops())


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--dataset", default="hopper-medium-replay-mini")
    parser.add_argument("--rounds", type=int, default=5)
    parser.add_argument("--block", type=int, default=30, help="updates per timed block")
    parser.add_argument("--eval-episodes", type=int, default=10)
    args = parser.parse_args(argv)
    th.set_num_threads(1)
    dataset = load_dataset(args.dataset)
    rates_before = (matmul_rate(512, 512, 512), matmul_rate(3840, 64, 192))
    models = {name: cls("TransformerPolicy", dataset=dataset, seed=0, **MINI9) for name, cls in ALGORITHMS.items()}
    flops = {name: update_flops(model) for name, model in models.items()}
    timings: dict[str, list[float]] = {name: [] for name in models}
    for _ in range(args.rounds):
        for name, model in models.items():
            started = time.perf_counter()
            model.train(args.block)
            timings[name].append((time.perf_counter() - started) / args.block)
    rates_after = (matmul_rate(512, 512, 512), matmul_rate(3840, 64, 192))
    peak = max(*rates_before, *rates_after)
    info = machine_info(threads=1)
    print(
        f"{args.dataset}, mini9's settings, fp32, 1 thread, {args.rounds} rounds of {args.block} updates; "
        f"{info['cpu']} ({info['cores']} cores), torch {info['torch']}"
    )
    print(
        f"fp32 matmul rate: 512^3 {rates_before[0]:.1f} / {rates_after[0]:.1f} GFLOP/s, 3840x64x192 "
        f"{rates_before[1]:.1f} / {rates_after[1]:.1f} (before / after the updates); fractions below use {peak:.1f}"
    )
    print("algorithm  GFLOP/update  ms/update  GFLOP/s  of matmul rate  eval env steps/s (10 envs)")
    for name, model in models.items():
        seconds = statistics.median(timings[name])
        achieved = flops[name] / seconds / 1e9
        result = evaluate(model, n_episodes=args.eval_episodes, n_envs=10, seed=0)
        steps_per_s = result.env_steps / max(result.wall_time, 1e-9)
        print(
            f"{name:9s}  {flops[name] / 1e9:12.2f}  {1e3 * seconds:9.1f}  {achieved:7.1f}  {achieved / peak:14.2f}"
            f"  {steps_per_s:10.0f}"
        )


if __name__ == "__main__":
    main()

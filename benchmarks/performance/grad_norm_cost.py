"""What logging each objective's gradient norm costs: MO-DT updates with and without the measure.

Trains the same MO-DT (the ``mini`` suite's settings on hopper-medium-replay-mini) in blocks of
updates, alternating ``grad_norm_interval`` between 0 (off) and 1 (a measure on every update), and
prints the median milliseconds per update of each, the cost of one measure, and what it adds to an
update at the default interval of 100.

    python benchmarks/performance/grad_norm_cost.py --blocks 6 --block 50
"""

from __future__ import annotations

import argparse
import statistics
import time

import torch as th

from sb3_modt import MODT, MOTRDT
from sb3_modt.data import load_dataset


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--algorithm", choices=["MODT", "MOTRDT"], default="MODT")
    parser.add_argument("--dataset", default="hopper-medium-replay-mini")
    parser.add_argument("--blocks", type=int, default=6)
    parser.add_argument("--block", type=int, default=50, help="updates per timed block")
    args = parser.parse_args(argv)
    th.set_num_threads(1)
    cls = {"MODT": MODT, "MOTRDT": MOTRDT}[args.algorithm]
    model = cls(
        "TransformerPolicy",
        dataset=load_dataset(args.dataset),
        batch_size=64,
        learning_rate=1e-3,
        warmup_steps=200,
        policy_kwargs=dict(embed_dim=64, n_layer=2, n_head=4, dropout=0.1),
        seed=0,
    )
    model.learn(args.block)  # warm-up
    timings: dict[int, list[float]] = {0: [], 1: []}
    for _ in range(args.blocks):
        for interval in (0, 1):
            model.grad_norm_interval = interval
            started = time.perf_counter()
            model.learn(args.block, reset_num_timesteps=False)
            timings[interval].append(1e3 * (time.perf_counter() - started) / args.block)
    off, every = statistics.median(timings[0]), statistics.median(timings[1])
    print(f"{args.algorithm}, {args.dataset}, batch 64, 64/2/4, 1 thread, {args.blocks} blocks of {args.block} updates")
    print(f"update without the measure: {off:.1f} ms (median of blocks)")
    print(f"update with a measure each: {every:.1f} ms -> one measure {every - off:.1f} ms")
    print(f"at grad_norm_interval=100: +{(every - off) / 100 / off:.1%} per update")


if __name__ == "__main__":
    main()

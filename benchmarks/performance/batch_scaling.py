"""Would several seeds in one process train faster? The cost of a mini-size update against its batch size.

Issue 35's last candidate is batching several seeds of a suite into one process (``torch.func``), so that
each matrix product is larger and runs nearer the CPU's matmul rate. Stacking S seeds' weights makes S
products of a seed's shape at best as fast as one model's products at S times its batch: if the CPU time
of an update grows less than linearly with the batch, batching seeds could pay; if it grows linearly, it
cannot. This script measures DT and MO-DT at mini9's settings (64/2/4, K=20, fp32, 1 torch thread) at
batch 64 and its multiples, CPU time per update (``time.process_time``, so a busy neighbour does not add
to it), the median over ``--rounds`` interleaved blocks of ``--block`` updates, and prints the CPU time
per 64 windows: flat means linear scaling.

    python benchmarks/performance/batch_scaling.py
    python benchmarks/performance/batch_scaling.py --batches 64,128,320 --rounds 5 --block 8
"""

from __future__ import annotations

import argparse
import statistics
import time

import torch as th

from sb3_modt import DT, MODT
from sb3_modt.benchmark.results import machine_info
from sb3_modt.data import load_dataset

MINI9 = dict(
    context_len=20,
    learning_rate=1e-3,
    warmup_steps=200,
    grad_norm_interval=0,
    policy_kwargs=dict(embed_dim=64, n_layer=2, n_head=4, dropout=0.1),
)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--dataset", default="hopper-medium-replay-mini")
    parser.add_argument("--batches", default="64,128,320", help="batch sizes, comma-separated (64 first)")
    parser.add_argument("--rounds", type=int, default=5)
    parser.add_argument("--block", type=int, default=8, help="updates per timed block")
    args = parser.parse_args(argv)
    th.set_num_threads(1)
    batches = [int(b) for b in args.batches.split(",")]
    dataset = load_dataset(args.dataset)
    models = {
        (cls.__name__, batch): cls("TransformerPolicy", dataset=dataset, seed=0, batch_size=batch, **MINI9)
        for cls in (DT, MODT)
        for batch in batches
    }
    for model in models.values():
        model.train(3)  # warm-up: the first updates allocate
    times: dict[tuple[str, int], list[float]] = {key: [] for key in models}
    for _ in range(args.rounds):
        for key, model in models.items():
            started = time.process_time()
            model.train(args.block)
            times[key].append((time.process_time() - started) / args.block * 1000)
    info = machine_info()
    print(f"{info['cpu']}, {info['cores']} cores, torch {info['torch']}, 1 thread, {args.dataset}")
    print("algorithm  batch  CPU ms/update  CPU ms per 64 windows  against batch 64")
    for name in ("DT", "MODT"):
        base = statistics.median(times[(name, batches[0])]) / (batches[0] / 64)
        for batch in batches:
            median = statistics.median(times[(name, batch)])
            per64 = median / (batch / 64)
            print(f"{name:9}  {batch:5}  {median:13.1f}  {per64:21.1f}  {per64 / base:16.2f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

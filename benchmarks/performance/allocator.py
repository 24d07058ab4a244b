"""Update time and peak memory of a fresh training process with and without ``keep_freed_memory()``.

Each configuration runs in its own subprocess, as a real training run would (one model per process):
the allocator's behaviour depends on what the process allocated before, so timing both inside one
process (as ``perf.py --keep-freed-memory`` does, with every contender alive) understates the effect.

    python benchmarks/performance/allocator.py                    # MODT, fp32 and bf16, paper size, 1 thread
    python benchmarks/performance/allocator.py --algorithm MOTRDT --precisions bf16
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys

CHILD = """
import json, statistics, sys, time
settings = json.loads(sys.argv[1])
from sb3_modt.common.allocator import keep_freed_memory
applied = keep_freed_memory()
import torch
sys.path.insert(0, settings["here"])
import perf
torch.set_num_threads(1)
args = perf.Args(threads=1)
model = perf.make_model(settings["algorithm"], args, settings["precision"], perf.synthetic_dataset(args))
model.train(settings["warmup"])
times = []
for _ in range(settings["repeats"]):
    start = time.perf_counter()
    model.train(1)
    times.append(time.perf_counter() - start)
print(json.dumps({"applied": applied, "median": statistics.median(times), "low": min(times), "high": max(times),
                  "rss": perf.peak_rss_mib()}))
"""


def measure(algorithm: str, precision: str, keep: bool, warmup: int, repeats: int) -> dict:
    here = os.path.dirname(os.path.abspath(__file__))
    env = {**os.environ, "SB3_MODT_KEEP_FREED_MEMORY": "1" if keep else "0"}
    settings = {"here": here, "algorithm": algorithm, "precision": precision, "warmup": warmup, "repeats": repeats}
    done = subprocess.run(
        [sys.executable, "-c", CHILD, json.dumps(settings)], capture_output=True, text=True, env=env, timeout=1800
    )
    if done.returncode != 0:
        raise RuntimeError(f"{algorithm} {precision} keep={keep} failed:\n{done.stderr[-2000:]}")
    return json.loads(done.stdout.strip().splitlines()[-1])


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--algorithm", default="MODT")
    parser.add_argument("--precisions", default="fp32,bf16")
    parser.add_argument("--warmup", type=int, default=2)
    parser.add_argument("--repeats", type=int, default=5)
    args = parser.parse_args(argv)
    print(f"{args.algorithm} at the paper's size, 1 thread, a fresh process per row; load {os.getloadavg()[0]:.2f}")
    print("\n| precision | freed memory | ms / update (median, min-max) | peak RSS (MiB) |\n|---|---|---|---|")
    for precision in args.precisions.split(","):
        for keep in (False, True):
            row = measure(args.algorithm, precision, keep, args.warmup, args.repeats)
            kept = "kept (keep_freed_memory)" if row["applied"] else "returned (glibc default)"
            median, low, high = (1e3 * row[key] for key in ("median", "low", "high"))
            print(f"| {precision} | {kept} | {median:,.0f} ({low:,.0f}-{high:,.0f}) | {row['rss']:,.0f} |", flush=True)


if __name__ == "__main__":
    main()

"""Time one training update in fp32 and in bf16 at a suite's settings, on this machine (one thread).

    python benchmarks/performance/precision_speed.py mini9 --algorithm MO-DT --dataset hopper-medium-mini

Whether ``precision="bf16"`` pays depends on the CPU: with bf16 instructions (AVX-512 BF16, AMX) it
trains faster; without them (AVX2 only) PyTorch emulates its matrix products and it is slower. The
script builds the suite's run of that algorithm on that dataset (seed 0), warms each precision up,
then times the two in alternation so that both share the machine's load, and prints the medians.
"""

from __future__ import annotations

import argparse
import statistics
import time
import warnings

import torch as th

from sb3_modt.benchmark import load_suite
from sb3_modt.benchmark.runner import _load_dataset
from sb3_modt.benchmark.suite import algorithm_classes, default_policy


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("suite")
    parser.add_argument("--algorithm", default="MO-DT", help="a column of the suite (default MO-DT)")
    parser.add_argument("--dataset", default=None, help="a dataset of the suite (default its first)")
    parser.add_argument("--updates", type=int, default=20, help="updates per timed block")
    parser.add_argument("--blocks", type=int, default=3, help="timed blocks per precision")
    args = parser.parse_args(argv)
    th.set_num_threads(1)
    suite = load_suite(args.suite)
    runs = [r for r in suite.main_runs() if r.algorithm == args.algorithm and r.seed == suite.seeds[0]]
    if args.dataset is not None:
        runs = [r for r in runs if r.dataset.name == args.dataset]
    if not runs:
        raise SystemExit(f"{args.suite}: no run of {args.algorithm!r} on {args.dataset or 'any dataset'}")
    run = runs[0]
    dataset = _load_dataset(run)
    cls = algorithm_classes()[run.class_name]
    models = {}
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # the emulated-bf16 warning: this script measures exactly that
        for precision in ("fp32", "bf16"):
            kwargs = {**run.kwargs, "precision": precision}
            models[precision] = cls(default_policy(run.class_name), dataset=dataset, seed=0, **kwargs).learn(5)
        times: dict[str, list[float]] = {"fp32": [], "bf16": []}
        for _ in range(args.blocks):
            for precision, model in models.items():
                start = time.perf_counter()
                model.learn(args.updates, reset_num_timesteps=False)
                times[precision].append((time.perf_counter() - start) / args.updates * 1e3)
    fp32, bf16 = (statistics.median(times[p]) for p in ("fp32", "bf16"))
    print(f"{run.run_id} at {args.suite}'s settings; torch {th.__version__}, 1 thread, "
          f"CPU capability {th.backends.cpu.get_cpu_capability()}")  # fmt: skip
    print(f"update: fp32 {fp32:.1f} ms, bf16 {bf16:.1f} ms (bf16 / fp32 = {bf16 / fp32:.2f})")


if __name__ == "__main__":
    main()

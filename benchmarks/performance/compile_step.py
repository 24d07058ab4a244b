"""Is ``torch.compile`` of the loss worth it at the mini size on this CPU? (issue 35's first candidate)

For one algorithm at mini9's settings (64/2/4, K=20, batch 64; fp32, 1 torch thread) this times the
forward and backward pass of ``_loss_terms`` on one fixed batch, eager and compiled (``torch.compile``,
inductor, ``dynamic=False``), and prints the compile time and where the eager update's CPU time goes
(PyTorch's profiler, by operator: the matrix products against everything else). Optimizer and sampling
are left out: this measures only what compilation could fuse.

    python benchmarks/performance/compile_step.py --algo MODT
    python benchmarks/performance/compile_step.py --algo DT --repeats 60 --no-compile
"""

from __future__ import annotations

import argparse
import statistics
import time
from collections.abc import Callable

import torch as th
from torch.profiler import ProfilerActivity, profile
from update_efficiency import MINI9  # the same mini9 settings, from the script beside this one

from sb3_modt import DT, MODT, MOTRDT, ODTO
from sb3_modt.benchmark.results import machine_info
from sb3_modt.data import load_dataset

ALGORITHMS = {"DT": DT, "ODTO": ODTO, "MODT": MODT, "MOTRDT": MOTRDT}
MATMULS = ("aten::mm", "aten::addmm", "aten::bmm", "aten::baddbmm")


def median_ms(step: Callable[[], object], repeats: int, blocks: int = 5) -> float:
    """Median over ``blocks`` of the mean time of ``repeats // blocks`` calls, after 5 warm-up calls."""
    for _ in range(5):
        step()
    per_block = max(repeats // blocks, 1)
    times = []
    for _ in range(blocks):
        started = time.perf_counter()
        for _ in range(per_block):
            step()
        times.append((time.perf_counter() - started) / per_block * 1000)
    return statistics.median(times)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--algo", choices=sorted(ALGORITHMS), default="MODT")
    parser.add_argument("--repeats", type=int, default=40, help="timed forward-backward passes per variant")
    parser.add_argument("--no-compile", action="store_true", help="only the eager pass and its profile")
    args = parser.parse_args(argv)
    th.set_num_threads(1)
    model = ALGORITHMS[args.algo]("TransformerPolicy", dataset=load_dataset("hopper-medium-mini"), seed=0, **MINI9)
    model.learn(5)
    model.policy.set_training_mode(True)
    batch = model._batch_to_tensors(model.sampler.sample(MINI9["batch_size"]))

    def step(loss_terms: Callable = model._loss_terms) -> None:
        loss, _ = loss_terms(batch)
        loss.backward()

    print(f"machine: {machine_info('cpu', 1)}")
    eager = median_ms(step, args.repeats)
    print(f"{args.algo}: eager forward+backward {eager:.1f} ms")
    with profile(activities=[ProfilerActivity.CPU]) as profiled:
        for _ in range(10):
            step()
    events = profiled.key_averages()
    total = sum(e.self_cpu_time_total for e in events)
    matmul = sum(e.self_cpu_time_total for e in events if e.key in MATMULS)
    print(f"  matrix products {matmul / total:.0%} of the self CPU time; the largest of the rest:")
    for event in sorted((e for e in events if e.key not in MATMULS), key=lambda e: -e.self_cpu_time_total)[:6]:
        print(f"    {event.key:32s} {event.self_cpu_time_total / total:6.1%}  ({event.count // 10} calls per pass)")
    if not args.no_compile:
        compiled = th.compile(model._loss_terms, dynamic=False)
        started = time.perf_counter()
        step(compiled)
        print(f"  torch.compile: first call {time.perf_counter() - started:.0f} s")
        print(f"{args.algo}: compiled forward+backward {median_ms(lambda: step(compiled), args.repeats):.1f} ms")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

"""What each ``aux_gradient`` rule costs per update, at mini9's size and at the paper's.

One process, one torch thread: for each size, one model per rule (MO-DT or MO-TRDT, hopper-medium-expert-mini)
is trained in interleaved blocks of updates (rule by rule, round after round, so that a busy neighbour
slows all of them alike), and the median milliseconds per update of each rule and its ratio to
``linear`` (the paper's single backward pass) are printed.

    python benchmarks/performance/aux_gradient_cost.py                      # mini9's size (64/2/4, batch 64)
    python benchmarks/performance/aux_gradient_cost.py --size paper --block 3 --rounds 3   # 256/4/4, batch 256
"""

from __future__ import annotations

import argparse
import statistics
import time

import torch as th

from sb3_modt import MODT, MOTRDT
from sb3_modt.benchmark.results import machine_info
from sb3_modt.common.aux_gradients import AUX_GRADIENTS
from sb3_modt.data import load_dataset

SIZES = {
    "mini9": dict(batch_size=64, policy_kwargs=dict(embed_dim=64, n_layer=2, n_head=4, dropout=0.1)),
    "paper": dict(batch_size=256, policy_kwargs=dict(embed_dim=256, n_layer=4, n_head=4, dropout=0.1)),
}


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--algorithm", choices=["MODT", "MOTRDT"], default="MODT")
    parser.add_argument("--dataset", default="hopper-medium-expert-mini")
    parser.add_argument("--size", choices=sorted(SIZES), default="mini9")
    parser.add_argument("--rules", nargs="+", choices=AUX_GRADIENTS, default=list(AUX_GRADIENTS))
    parser.add_argument("--rounds", type=int, default=5)
    parser.add_argument("--block", type=int, default=30, help="updates per timed block")
    args = parser.parse_args(argv)
    th.set_num_threads(1)
    cls = {"MODT": MODT, "MOTRDT": MOTRDT}[args.algorithm]
    dataset = load_dataset(args.dataset)
    models = {
        rule: cls(
            "TransformerPolicy",
            dataset=dataset,
            learning_rate=1e-3,
            warmup_steps=200,
            aux_gradient=rule,
            grad_norm_interval=0,
            seed=0,
            **SIZES[args.size],  # type: ignore[arg-type]
        )
        for rule in args.rules
    }
    for model in models.values():
        model.learn(2)  # warm-up
    timings: dict[str, list[float]] = {rule: [] for rule in models}
    for _ in range(args.rounds):
        for rule, model in models.items():
            started = time.perf_counter()
            model.learn(args.block, reset_num_timesteps=False)
            timings[rule].append(1e3 * (time.perf_counter() - started) / args.block)
    size = SIZES[args.size]
    print(
        f"{args.algorithm}, {args.dataset}, size {args.size} ({size['policy_kwargs']}, batch {size['batch_size']}), "
        f"1 thread, {args.rounds} rounds of {args.block} updates; {machine_info()['cpu']} "
        f"({machine_info()['cores']} cores), torch {th.__version__}"
    )
    base = statistics.median(timings["linear"]) if "linear" in timings else None
    for rule, values in timings.items():
        median = statistics.median(values)
        ratio = f"  x{median / base:.2f} of linear" if base else ""
        print(f"  {rule:21s} {median:8.1f} ms/update{ratio}")


if __name__ == "__main__":
    main()

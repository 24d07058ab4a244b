"""How many steps of context to act on: each trained model evaluated at several ``eval_context_len``.

online-dt trains on K = 20 and evaluates on 5. Training does not depend on the evaluation context, so
this script trains each (algorithm, dataset, seed) once at the ``mini`` suite's settings and evaluates
the same model at every context length; rows go to a JSON-lines file as they finish (a rerun skips
them), and a Markdown table of mean normalized score ± std over seeds is printed and written beside it.

    nice -n 10 python benchmarks/performance/eval_context.py --out benchmarks/results/mini/eval_context.jsonl
"""

from __future__ import annotations

import argparse
import json
import os
import time
from pathlib import Path

import numpy as np
import torch as th

from sb3_modt import DT, MODT
from sb3_modt.data import load_dataset
from sb3_modt.evaluation import evaluate

MINI = dict(
    batch_size=64,
    context_len=20,
    learning_rate=1e-3,
    warmup_steps=200,
    policy_kwargs=dict(embed_dim=64, n_layer=2, n_head=4, dropout=0.1),
)
ALGORITHMS = {"DT": DT, "MO-DT": MODT}


def table(rows: list[dict], contexts: list[int]) -> str:
    lines = ["| algorithm | dataset | " + " | ".join(f"K_eval = {k}" for k in contexts) + " |"]
    lines.append("|---|---|" + "---:|" * len(contexts))
    for algorithm in ALGORITHMS:
        for dataset in dict.fromkeys(row["dataset"] for row in rows):
            cells = []
            for k in contexts:
                scores = [
                    r["normalized"] for r in rows if (r["algorithm"], r["dataset"], r["k"]) == (algorithm, dataset, k)
                ]
                cells.append(f"{np.mean(scores):.1f} ± {np.std(scores):.1f} ({len(scores)})" if scores else "")
            lines.append(f"| {algorithm} | {dataset} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--datasets", default="hopper-medium-replay-mini,hopper-medium-mini")
    parser.add_argument("--seeds", type=int, default=3)
    parser.add_argument("--updates", type=int, default=1000)
    parser.add_argument("--contexts", default="5,10,20")
    parser.add_argument("--episodes", type=int, default=20)
    parser.add_argument("--out", default="eval_context.jsonl")
    args = parser.parse_args(argv)
    th.set_num_threads(1)
    contexts = [int(k) for k in args.contexts.split(",")]
    out = Path(args.out)
    rows = [json.loads(line) for line in out.read_text().splitlines()] if out.exists() else []
    done = {(r["algorithm"], r["dataset"], r["seed"], r["updates"]) for r in rows}
    for seed in range(args.seeds):
        for name in args.datasets.split(","):
            dataset = load_dataset(name)
            for algorithm, cls in ALGORITHMS.items():
                if (algorithm, name, seed, args.updates) in done:
                    continue
                model = cls("TransformerPolicy", dataset=dataset, seed=seed, **MINI)
                started = time.perf_counter()
                model.learn(args.updates)
                train_s = time.perf_counter() - started
                new = []
                for k in contexts:
                    model.eval_context_len = k
                    result = evaluate(model, n_episodes=args.episodes, n_envs=10, seed=10_000 + seed)
                    new.append(
                        dict(algorithm=algorithm, dataset=name, seed=seed, updates=args.updates, k=k,
                             normalized=result.mean_normalized, train_s=train_s)
                    )  # fmt: skip
                    print(f"{algorithm} {name} seed {seed} K_eval {k}: {result.mean_normalized:.1f}", flush=True)
                tmp = out.with_suffix(".tmp")
                tmp.write_text("".join(json.dumps(r) + "\n" for r in rows + new))
                os.replace(tmp, out)  # the rows of a model land together or not at all
                rows += new
    text = table(rows, contexts)
    print(text)
    out.with_suffix(".md").write_text(
        f"`python benchmarks/performance/eval_context.py --out {out}` ({args.updates} updates, "
        f"{args.episodes} episodes, "
        f"normalized score mean ± std over seeds, number of seeds in brackets)\n\n{text}\n"
    )


if __name__ == "__main__":
    main()

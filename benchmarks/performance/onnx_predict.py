"""Latency of ``OnnxPolicy.predict`` (numpy + onnxruntime) against ``model.predict`` (PyTorch, fp32 and bf16).

At the paper's size by default (embedding 256, 4 layers, 4 heads, K = 20, Hopper's 11 / 3 dimensions),
for 1 and 16 envs with a full context, all in one process and interleaved block by block, so that every
ratio compares timings made under the same machine load. Weights are freshly initialized: the time of a
call does not depend on their values. Each contender first fills its context (K calls), then every
call is timed on its own; the median and the 90th percentile per call are printed.

    python benchmarks/performance/onnx_predict.py --threads 1                 # MODT and DT, a minute or two
    python benchmarks/performance/onnx_predict.py --algorithms MOTRDT --calls 100

``onnx int8`` is the file ``export_onnx(model, path, precision="int8")`` writes (quantized weights: its
actions are not the model's to 1e-4).

Needs the ``export`` extra (``pip install sb3-modt[export]``): onnx and onnxruntime.
"""

from __future__ import annotations

import argparse
import json
import platform
import statistics
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np
import torch as th


def _dataset(obs_dim: int = 11, act_dim: int = 3) -> Any:
    from sb3_modt.data import TrajectoryDataset

    rng = np.random.default_rng(0)
    n = 400
    observations = rng.normal(size=(n, obs_dim)).astype(np.float32)
    actions = np.tanh(rng.normal(size=(n, act_dim))).astype(np.float32)
    terminals = np.zeros(n, dtype=bool)
    terminals[99::100] = True
    return TrajectoryDataset.from_arrays(
        observations=observations,
        actions=actions,
        rewards=np.ones(n, dtype=np.float32),
        terminals=terminals,
        env_id="Hopper-v5",
        name="synthetic-hopper",
    )


def _model(name: str, args: argparse.Namespace, dataset: Any) -> Any:
    import sb3_modt

    size = {"embed_dim": args.embed_dim, "n_layer": args.n_layer, "n_head": args.n_head, "dropout": 0.1}
    if name == "DT":
        size["timestep_embedding"] = True
    return getattr(sb3_modt, name)(
        "TransformerPolicy", dataset=dataset, context_len=args.context_len, policy_kwargs=size, seed=0
    )


def _timed_calls(predict: Any, n_envs: int, calls: int, context_len: int, rng: np.random.Generator) -> list[float]:
    """Per-call seconds of ``calls`` calls after ``context_len`` untimed ones (the context is then full)."""
    state = None
    observations = rng.normal(size=(context_len + calls, n_envs, 11)).astype(np.float32)
    rewards = np.ones(n_envs, dtype=np.float32)
    times = []
    for index in range(context_len + calls):
        start = time.perf_counter()
        _, state = predict(observations[index], state, reward=rewards)
        if index >= context_len:
            times.append(time.perf_counter() - start)
    return times


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--algorithms", default="MODT,DT", help="comma-separated: MODT, MOTRDT, DT, ODTO")
    parser.add_argument("--envs", default="1,16", help="comma-separated numbers of envs")
    parser.add_argument("--calls", type=int, default=100, help="timed calls per block")
    parser.add_argument("--blocks", type=int, default=3, help="blocks per contender, interleaved")
    parser.add_argument("--threads", type=int, default=1, help="torch and onnxruntime intra-op threads")
    parser.add_argument("--embed-dim", type=int, default=256)
    parser.add_argument("--n-layer", type=int, default=4)
    parser.add_argument("--n-head", type=int, default=4)
    parser.add_argument("--context-len", type=int, default=20)
    parser.add_argument("--out", type=Path, default=None, help="also write the figures as JSON here")
    args = parser.parse_args(argv)
    th.set_num_threads(args.threads)

    import onnxruntime

    from sb3_modt.deploy import OnnxPolicy, export_onnx

    dataset = _dataset()
    rng = np.random.default_rng(0)
    rows = []
    with tempfile.TemporaryDirectory() as folder:
        for name in args.algorithms.split(","):
            model = _model(name, args, dataset)
            policy = OnnxPolicy(export_onnx(model, Path(folder) / f"{name}.onnx"), threads=args.threads)
            quantized = OnnxPolicy(
                export_onnx(model, Path(folder) / f"{name}_int8.onnx", precision="int8"), threads=args.threads
            )

            def torch_predict(precision: str, model: Any = model) -> Any:
                def call(obs: np.ndarray, state: Any, reward: np.ndarray) -> Any:
                    model.precision = precision
                    return model.predict(obs, state, reward=reward)

                return call

            contenders = {
                "onnx fp32": policy.predict,
                "onnx int8": quantized.predict,
                "torch fp32": torch_predict("fp32"),
                "torch bf16": torch_predict("bf16"),
            }
            for n_envs in (int(n) for n in args.envs.split(",")):
                times: dict[str, list[float]] = {label: [] for label in contenders}
                for _ in range(args.blocks):
                    for label, predict in contenders.items():
                        times[label] += _timed_calls(predict, n_envs, args.calls, args.context_len, rng)
                for label, values in times.items():
                    values.sort()
                    rows.append(
                        {
                            "algorithm": name,
                            "n_envs": n_envs,
                            "contender": label,
                            "median_ms": 1e3 * statistics.median(values),
                            "p90_ms": 1e3 * values[int(0.9 * (len(values) - 1))],
                            "calls": len(values),
                        }
                    )
    environment = {
        "python": sys.version.split()[0],
        "torch": th.__version__,
        "onnxruntime": onnxruntime.__version__,
        "machine": platform.processor() or platform.machine(),
        "threads": args.threads,
        "size": f"{args.embed_dim}/{args.n_layer}/{args.n_head}, K={args.context_len}",
    }
    print(f"# OnnxPolicy.predict vs model.predict ({', '.join(f'{k} {v}' for k, v in environment.items())})\n")
    print("| algorithm | envs | contender | median ms / call | p90 ms | vs torch fp32 |")
    print("|---|---|---|---|---|---|")
    for row in rows:
        base = next(
            r["median_ms"]
            for r in rows
            if r["algorithm"] == row["algorithm"] and r["n_envs"] == row["n_envs"] and r["contender"] == "torch fp32"
        )
        print(
            f"| {row['algorithm']} | {row['n_envs']} | {row['contender']} | {row['median_ms']:.3f} | "
            f"{row['p90_ms']:.3f} | {row['median_ms'] / base:.2f}x |"
        )
    if args.out is not None:
        args.out.write_text(json.dumps({"environment": environment, "rows": rows}, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())

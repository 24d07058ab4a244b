"""Soak test: a long deployment loop of ``predict()`` and a long training run, watched for growth.

Two phases, each sampled throughout:

- **deployment**: ``--steps`` batched ``predict()`` calls over ``--n-envs`` envs (synthetic observations,
  episodes of random length, so contexts fill, slide and reset at different times in every env);
- **training**: ``--updates`` gradient updates of the same small model on a synthetic dataset.

Resident memory is read from ``/proc/self/statm`` and the time of every call is recorded. The run is
cut into ten deciles; the first and the last are compared. A growth counts as "beyond noise" when
the last decile exceeds the first by more than the spread of the middle deciles plus a floor
(``--latency-floor`` of the first decile's value for latency, ``--memory-floor-mib`` for memory).
Latency is judged on each decile's 5th percentile, the figure least moved by other processes on a
shared machine (the median and p99 are printed too); the load average is printed at start and end.

    python benchmarks/performance/soak.py                           # 100k predict calls x 16 envs, 5k updates
    python benchmarks/performance/soak.py --steps 20000 --updates 2000 --out benchmarks/results/soak.md
"""

from __future__ import annotations

import argparse
import itertools
import os
import platform
import sys
import time
from dataclasses import dataclass

import numpy as np
import torch as th

from sb3_modt import MODT
from sb3_modt.data import TrajectoryDataset


@dataclass
class Phase:
    """Per-call latencies (seconds) and resident memory samples (MiB) of one phase."""

    name: str
    latencies: np.ndarray
    memory: np.ndarray  # (samples, 2): call index, RSS in MiB


def rss_mib() -> float:
    with open("/proc/self/statm") as handle:
        resident_pages = int(handle.read().split()[1])
    return resident_pages * os.sysconf("SC_PAGE_SIZE") / 2**20


def synthetic_dataset(
    n_episodes: int = 50, length: int = 200, obs_dim: int = 11, act_dim: int = 3
) -> TrajectoryDataset:
    rng = np.random.default_rng(0)
    weights = rng.normal(size=(obs_dim, act_dim)) / np.sqrt(obs_dim)
    n = n_episodes * length
    observations = rng.normal(size=(n, obs_dim)).astype(np.float32)
    actions = np.tanh(observations @ weights).astype(np.float32)
    terminals = np.zeros(n, dtype=bool)
    terminals[length - 1 :: length] = True
    return TrajectoryDataset.from_arrays(
        observations, actions, 1.0 + actions.sum(axis=1), terminals, env_id="Hopper-v5", name="soak-synthetic"
    )


def deployment(model: MODT, steps: int, n_envs: int, samples: int, seed: int) -> Phase:
    rng = np.random.default_rng(seed)
    obs_dim = model.observation_space.shape[0]
    latencies = np.full(steps, np.nan)  # written now: untouched pages would become resident during the run
    memory = []
    every = max(1, steps // samples)
    remaining = rng.integers(20, 1000, size=n_envs)  # steps left in each env's episode
    state, starts = None, np.ones(n_envs, dtype=bool)
    for call in range(steps):
        observations = rng.normal(size=(n_envs, obs_dim)).astype(np.float32)
        begin = time.perf_counter()
        actions, state = model.predict(observations, state=state, episode_start=starts)
        latencies[call] = time.perf_counter() - begin
        remaining -= 1
        starts = remaining <= 0
        remaining[starts] = rng.integers(20, 1000, size=int(starts.sum()))
        if call % every == 0:
            memory.append((call, rss_mib()))
    assert np.all(np.isfinite(actions))
    return Phase("deployment", latencies, np.asarray(memory))


def training(model: MODT, updates: int, samples: int) -> Phase:
    latencies = np.full(updates, np.nan)
    memory = []
    every = max(1, updates // samples)
    for update in range(updates):
        begin = time.perf_counter()
        model.train(1)
        latencies[update] = time.perf_counter() - begin
        if update % every == 0:
            memory.append((update, rss_mib()))
    return Phase("training", latencies, np.asarray(memory))


def verdict(first: float, last: float, middle: np.ndarray, floor: float) -> tuple[float, bool]:
    """The last-minus-first growth, and whether it exceeds the middle deciles' spread plus ``floor``."""
    noise = float(middle.max() - middle.min()) if len(middle) else 0.0
    growth = last - first
    return growth, growth > noise + floor


def report(phase: Phase, latency_floor: float, memory_floor: float) -> list[str]:
    deciles = np.array_split(phase.latencies, 10)
    medians = np.array([np.median(d) for d in deciles]) * 1e3
    p5 = np.array([np.percentile(d, 5) for d in deciles]) * 1e3
    p99 = np.array([np.percentile(d, 99) for d in deciles]) * 1e3
    index, rss = phase.memory[:, 0], phase.memory[:, 1]
    edges = np.linspace(0, len(phase.latencies), 11)
    rss_deciles = np.array([rss[(index >= a) & (index < b)].mean() for a, b in itertools.pairwise(edges)])
    latency_growth, latency_grew = verdict(p5[0], p5[-1], p5[1:-1], latency_floor * p5[0])
    memory_growth, memory_grew = verdict(rss_deciles[0], rss_deciles[-1], rss_deciles[1:-1], memory_floor)
    slope = np.polyfit(index[len(index) // 2 :], rss[len(rss) // 2 :], 1)[0] * 1e4 if len(rss) > 3 else 0.0
    lines = [
        f"### {phase.name}: {len(phase.latencies)} calls",
        "",
        "| decile | p5 latency (ms) | median latency (ms) | p99 latency (ms) | mean RSS (MiB) |",
        "|---|---|---|---|---|",
    ]
    for i in range(10):
        lines.append(f"| {i + 1} | {p5[i]:.3f} | {medians[i]:.3f} | {p99[i]:.3f} | {rss_deciles[i]:.1f} |")
    lines += [
        "",
        f"- latency (p5), first -> last decile: {p5[0]:.3f} -> {p5[-1]:.3f} ms "
        f"({latency_growth:+.3f} ms; middle-decile spread {np.ptp(p5[1:-1]):.3f} ms; "
        f"median {medians[0]:.3f} -> {medians[-1]:.3f} ms): "
        f"**{'growth beyond noise' if latency_grew else 'no growth beyond noise'}**",
        f"- RSS, first -> last decile: {rss_deciles[0]:.1f} -> {rss_deciles[-1]:.1f} MiB "
        f"({memory_growth:+.2f} MiB; middle-decile spread {np.ptp(rss_deciles[1:-1]):.2f} MiB; "
        f"second-half slope {slope:+.3f} MiB per 10k calls): "
        f"**{'growth beyond noise' if memory_grew else 'no growth beyond noise'}**",
        f"- total {phase.latencies.sum():.1f} s",
        "",
    ]
    return lines


def load_average() -> str:
    try:
        return f"{os.getloadavg()[0]:.1f}"
    except OSError:
        return "n/a"


def machine() -> str:
    cpu = platform.processor() or platform.machine()
    try:
        with open("/proc/cpuinfo") as handle:
            cpu = next(line.split(":", 1)[1].strip() for line in handle if line.startswith("model name"))
    except (OSError, StopIteration):
        pass
    threads = th.get_num_threads()
    python = platform.python_version()
    return f"{cpu}, {os.cpu_count()} logical cores, torch {th.__version__} ({threads} threads), Python {python}"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--steps", type=int, default=100_000, help="predict() calls in the deployment loop")
    parser.add_argument("--n-envs", type=int, default=16, help="envs per predict() call")
    parser.add_argument("--updates", type=int, default=5_000, help="training updates")
    parser.add_argument("--batch-size", type=int, default=16)
    parser.add_argument("--context-len", type=int, default=20)
    parser.add_argument("--embed-dim", type=int, default=32)
    parser.add_argument("--n-layer", type=int, default=2)
    parser.add_argument("--samples", type=int, default=200, help="memory samples per phase")
    parser.add_argument("--threads", type=int, default=1, help="torch threads")
    parser.add_argument("--latency-floor", type=float, default=0.10, help="latency growth floor, fraction of decile 1")
    parser.add_argument("--memory-floor-mib", type=float, default=8.0, help="memory growth floor in MiB")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", default=None, help="also write the report (markdown) here")
    args = parser.parse_args()

    th.set_num_threads(args.threads)
    dataset = synthetic_dataset()
    model = MODT(
        "TransformerPolicy",
        dataset=dataset,
        batch_size=args.batch_size,
        context_len=args.context_len,
        warmup_steps=100,
        learning_rate=1e-4,
        policy_kwargs={"embed_dim": args.embed_dim, "n_layer": args.n_layer, "n_head": 2, "dropout": 0.1},
        seed=args.seed,
        device="cpu",
    )
    n_parameters = sum(p.numel() for p in model.policy.parameters())
    start, load_start = time.time(), load_average()
    phases = [
        deployment(model, args.steps, args.n_envs, args.samples, args.seed),
        training(model, args.updates, args.samples),
    ]
    lines = [
        "## Soak test",
        "",
        f"- command: `python {' '.join(sys.argv)}`",
        f"- machine: {machine()}",
        f"- model: MODT, embed_dim {args.embed_dim}, {args.n_layer} layers, context {args.context_len}, "
        f"{n_parameters} parameters; predict over {args.n_envs} envs (episodes of 20-999 steps, reset per env); "
        f"training batch {args.batch_size}",
        f"- wall time {time.time() - start:.0f} s; load average (1 min) {load_start} at start, {load_average()} at end",
        "",
    ]
    for phase in phases:
        lines += report(phase, args.latency_floor, args.memory_floor_mib)
    text = "\n".join(lines)
    print(text)
    if args.out:
        os.makedirs(os.path.dirname(args.out) or ".", exist_ok=True)
        with open(args.out, "w") as handle:
            handle.write(text + "\n")


if __name__ == "__main__":
    main()

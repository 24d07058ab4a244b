"""Loading and sampling speed on a D4RL-sized file.

Writes a 1M-transition HDF5 file in D4RL's layout (observations, actions, rewards, terminals,
timeouts, next_observations, infos/*, metadata/*) into a temporary folder, then measures

- the time ``load_dataset(path)`` takes (best of ``--repeats``),
- its peak memory, traced by ``tracemalloc`` (NumPy reports its buffers to it), against the size of
  the arrays the dataset holds,
- the time the window sampler takes to draw a ``--batch-size`` x ``--context-len`` batch.

Targets (issue 3): load < 5 s, peak < 2x the arrays, one 256 x 20 batch < 5 ms.

    python benchmarks/performance/bench_loading.py                     # hopper-sized, float32 (medium, expert)
    python benchmarks/performance/bench_loading.py --dtype float64     # as D4RL's medium-replay files
"""

from __future__ import annotations

import argparse
import gc
import subprocess
import sys
import tempfile
import time
import tracemalloc
from dataclasses import dataclass
from pathlib import Path

import h5py
import numpy as np

from sb3_modt.data import WindowSampler, load_dataset


@dataclass
class Args:
    transitions: int = 1_000_000
    """transitions in the file"""
    obs_dim: int = 11
    """observation size (Hopper: 11, Walker2d and HalfCheetah: 17)"""
    act_dim: int = 3
    """action size (Hopper: 3, Walker2d and HalfCheetah: 6)"""
    dtype: str = "float32"
    """float dtype in the file: float32 (medium, expert) or float64 (medium-replay)"""
    batch_size: int = 256
    """windows per sampled batch"""
    context_len: int = 20
    """K, steps per window"""
    batches: int = 200
    """batches timed"""
    repeats: int = 3
    """load timings; the best is reported"""
    seed: int = 0


def write_d4rl_file(path: Path, args: Args) -> None:
    """A D4RL-layout file: episodes of 20-1000 steps, one in three ending in a terminal, the rest timed out."""
    rng = np.random.default_rng(args.seed)
    n, dtype = args.transitions, np.dtype(args.dtype)
    lengths = rng.integers(20, 1001, size=n // 20)
    ends = np.cumsum(lengths)
    ends = ends[ends < n]
    terminals = np.zeros(n, dtype=bool)
    timeouts = np.zeros(n, dtype=bool)
    is_terminal = rng.random(len(ends)) < 1 / 3
    terminals[ends[is_terminal] - 1] = True
    timeouts[ends[~is_terminal] - 1] = True  # the file's last episode is cut off, with neither flag
    observations = rng.standard_normal((n, args.obs_dim), dtype=np.float32).astype(dtype)
    with h5py.File(path, "w") as handle:
        handle["observations"] = observations
        next_observations = np.roll(observations, -1, axis=0)
        handle["next_observations"] = next_observations
        del next_observations
        handle["actions"] = rng.uniform(-1, 1, (n, args.act_dim)).astype(dtype)
        handle["rewards"] = rng.standard_normal(n).astype(dtype)
        handle["terminals"] = terminals
        handle["timeouts"] = timeouts
        handle["infos/qpos"] = rng.standard_normal((n, 6)).astype(dtype)
        handle["infos/action_log_probs"] = rng.standard_normal(n).astype(dtype)
        handle["metadata/algorithm"] = "SAC"
        handle["metadata/iteration"] = 1_000_000


# Peak resident memory of a fresh process around one load: counts what HDF5's C library allocates
# too, which tracemalloc does not see. VmHWM (Linux) is the process's own high-water mark; unlike
# ru_maxrss it does not start from the parent's peak.
RSS_PROBE = """
import re, sys
from pathlib import Path
from sb3_modt.data import load_dataset

def high_water_kb():
    return int(re.search(r"VmHWM:\\s+(\\d+) kB", Path("/proc/self/status").read_text()).group(1))

before = high_water_kb()
dataset = load_dataset(sys.argv[1])
print(1024 * (high_water_kb() - before))
"""


def main(args: Args) -> None:
    with tempfile.TemporaryDirectory(prefix="bench-loading-") as folder:
        path = Path(folder) / "hopper_medium-v2.hdf5"
        write_d4rl_file(path, args)
        file_mb = path.stat().st_size / 1e6

        timings = []
        for _ in range(args.repeats):
            gc.collect()
            start = time.perf_counter()
            dataset = load_dataset(path)
            timings.append(time.perf_counter() - start)
            del dataset
        gc.collect()
        tracemalloc.start()
        dataset = load_dataset(path)
        _, peak = tracemalloc.get_traced_memory()
        tracemalloc.stop()
        probe = subprocess.run([sys.executable, "-c", RSS_PROBE, str(path)], capture_output=True, text=True, check=True)
        rss_growth = int(probe.stdout.split()[-1])

    arrays = [dataset.observations, dataset.actions, dataset.rewards, dataset.next_observations, dataset.terminated]
    array_bytes = sum(a.nbytes for a in arrays) + 2 * args.transitions  # + the terminals and timeouts flags
    held = array_bytes + dataset.returns_to_go.nbytes + dataset.timesteps.nbytes

    sampler = WindowSampler(dataset, context_len=args.context_len, seed=args.seed)
    sampler.sample(args.batch_size)  # warm-up
    batch_ms = []
    for _ in range(args.batches):
        start = time.perf_counter()
        sampler.sample(args.batch_size)
        batch_ms.append(1e3 * (time.perf_counter() - start))
    regions = WindowSampler(dataset, context_len=args.context_len, n_bins=3, seed=args.seed)
    region_ms = []
    for _ in range(args.batches):
        start = time.perf_counter()
        regions.sample(args.batch_size)
        region_ms.append(1e3 * (time.perf_counter() - start))

    load_s, ratio, sample_ms = min(timings), peak / array_bytes, float(np.median(batch_ms))
    print(
        f"file: {args.transitions:,} transitions, {dataset.num_episodes} episodes, obs {args.obs_dim}, "
        f"act {args.act_dim}, {args.dtype}, {file_mb:.0f} MB on disk"
    )
    print(
        f"load_dataset:  {load_s:.2f} s (best of {args.repeats}; all: {', '.join(f'{t:.2f}' for t in timings)})"
        f"  [target < 5 s: {'ok' if load_s < 5 else 'MISSED'}]"
    )
    print(
        f"peak memory:   {peak / 1e6:.0f} MB traced vs {array_bytes / 1e6:.0f} MB of arrays = {ratio:.2f}x"
        f"  [target < 2x: {'ok' if ratio < 2 else 'MISSED'}]  (dataset holds {held / 1e6:.0f} MB with "
        "returns-to-go and timesteps)"
    )
    print(f"peak RSS:      +{rss_growth / 1e6:.0f} MB in a fresh process = {rss_growth / array_bytes:.2f}x the arrays")
    print(
        f"sampler:       {sample_ms:.2f} ms median, {np.percentile(batch_ms, 95):.2f} ms p95 per "
        f"{args.batch_size}x{args.context_len} batch  [target < 5 ms: {'ok' if sample_ms < 5 else 'MISSED'}]"
    )
    print(f"  with MO-TRDT regions (3 bins): {np.median(region_ms):.2f} ms median")


def parse_args() -> Args:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    for name, default in vars(Args()).items():
        parser.add_argument(f"--{name.replace('_', '-')}", type=type(default), default=default)
    return Args(**vars(parser.parse_args()))


if __name__ == "__main__":
    main(parse_args())

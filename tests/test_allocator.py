"""keep_freed_memory(): freed training buffers stay in the process instead of going back to the kernel."""

from __future__ import annotations

import os
import subprocess
import sys

import pytest

CODE = """
import torch
from sb3_modt.common.allocator import keep_freed_memory

def rss_kib():
    with open("/proc/self/status") as status:
        return next(int(line.split()[1]) for line in status if line.startswith("VmRSS:"))

applied = keep_freed_memory()
x = torch.ones(64 * 2**20 // 4)  # 64 MiB, above glibc's largest mmap threshold
before = rss_kib()
del x
print(applied, (before - rss_kib()) // 1024)
"""


def _released_mib(env_value: str | None) -> tuple[bool, int]:
    env = {key: value for key, value in os.environ.items() if key != "SB3_MODT_KEEP_FREED_MEMORY"}
    if env_value is not None:
        env["SB3_MODT_KEEP_FREED_MEMORY"] = env_value
    done = subprocess.run(
        [sys.executable, "-c", CODE], capture_output=True, text=True, env=env, timeout=120, check=True
    )
    applied, released = done.stdout.split()
    return applied == "True", int(released)


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="glibc's mallopt")
def test_freed_buffers_stay_in_the_process_unless_disabled() -> None:
    applied, released = _released_mib(None)
    assert applied and released < 8  # the 64 MiB stayed, ready for the next update
    applied, released = _released_mib("0")
    assert not applied and released > 56  # the default allocator unmapped it at once


LEARN = """
import numpy as np, torch
from sb3_modt import DT
from sb3_modt.data import TrajectoryDataset

def rss_kib():
    with open("/proc/self/status") as status:
        return next(int(line.split()[1]) for line in status if line.startswith("VmRSS:"))

rng = np.random.default_rng(0)
terminals = np.zeros(200, dtype=bool)
terminals[99::100] = True
data = TrajectoryDataset.from_arrays(rng.normal(size=(200, 3)).astype(np.float32),
                                     rng.uniform(-1, 1, (200, 1)).astype(np.float32), np.ones(200, np.float32),
                                     terminals, name="toy")
model = DT("TransformerPolicy", dataset=data, target_return=10.0, batch_size=4, context_len=2,
           policy_kwargs=dict(embed_dim=8, n_layer=1, n_head=1))
model.learn(1, log_interval=None)
x = torch.ones(64 * 2**20 // 4)
before = rss_kib()
del x
print((before - rss_kib()) // 1024)
"""


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="glibc's mallopt")
def test_learn_leaves_the_allocator_alone() -> None:
    """A process-wide setting is not a library call's to make: learn() keeps glibc's default."""
    env = {key: value for key, value in os.environ.items() if key != "SB3_MODT_KEEP_FREED_MEMORY"}
    done = subprocess.run([sys.executable, "-c", LEARN], capture_output=True, text=True, env=env, timeout=300)
    assert done.returncode == 0, done.stderr[-2000:]
    assert int(done.stdout.split()[-1]) > 56  # the 64 MiB went back to the kernel at once


COMMAND = """
import sys, torch
from sb3_modt.cli import main

def rss_kib():
    with open("/proc/self/status") as status:
        return next(int(line.split()[1]) for line in status if line.startswith("VmRSS:"))

main(sys.argv[1:])  # an error in the command itself (no such dataset) comes after the dispatch
x = torch.ones(64 * 2**20 // 4)
before = rss_kib()
del x
print((before - rss_kib()) // 1024)
"""


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="glibc's mallopt")
@pytest.mark.parametrize(
    ("argv", "kept"),
    [(["train", "--algo", "dt", "--dataset", "no-such-dataset"], True), (["datasets"], False)],
    ids=["train", "datasets"],
)
def test_the_training_commands_keep_freed_memory_for_their_process(argv, kept) -> None:
    env = {key: value for key, value in os.environ.items() if key != "SB3_MODT_KEEP_FREED_MEMORY"}
    done = subprocess.run([sys.executable, "-c", COMMAND, *argv], capture_output=True, text=True, env=env, timeout=300)
    assert done.returncode == 0, done.stderr[-2000:]
    released = int(done.stdout.split()[-1])
    assert (released < 8) if kept else (released > 56)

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

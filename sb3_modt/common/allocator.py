"""Keep freed memory inside the process, so that training does not page-fault its buffers afresh.

glibc's ``malloc`` serves every block above its mmap threshold (at most 32 MiB) with a fresh ``mmap``
and hands freed blocks back to the kernel. A training update at the paper's size allocates and frees
buffers of 15-80 MiB many times over, so each one is faulted in and zeroed page by page on every
update. ``keep_freed_memory()`` turns both off for the rest of the process (``mallopt``): freed blocks
stay in the heap for the next allocation. The process then keeps its peak resident memory until it
exits, which is what a training run needs anyway. ``python benchmarks/performance/allocator.py`` measures the
difference in a fresh training process.

A process-wide setting, so an entry point's choice, never a library call's: the ``sb3-modt train`` and
``sb3-modt benchmark`` commands and the benchmark workers call it (``learn()`` does not); a training
script may call it first thing. Set ``SB3_MODT_KEEP_FREED_MEMORY=0`` to leave the allocator alone.
Elsewhere than glibc on Linux it does nothing.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import os
import sys

ENV_VAR = "SB3_MODT_KEEP_FREED_MEMORY"
_M_TRIM_THRESHOLD, _M_MMAP_MAX = -1, -4  # glibc's mallopt parameter numbers
_applied = False


def keep_freed_memory() -> bool:
    """Stop glibc from returning freed memory to the kernel; True when it took effect (or already had)."""
    global _applied
    if _applied:
        return True
    if os.environ.get(ENV_VAR, "1").strip().lower() in ("0", "false", "no", "off"):
        return False
    if not sys.platform.startswith("linux"):
        return False
    try:
        mallopt = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6").mallopt
    except (OSError, AttributeError):  # not glibc (musl has no mallopt)
        return False
    mallopt.argtypes, mallopt.restype = [ctypes.c_int, ctypes.c_int], ctypes.c_int
    _applied = mallopt(_M_MMAP_MAX, 0) == 1 and mallopt(_M_TRIM_THRESHOLD, 2**31 - 1) == 1
    return _applied

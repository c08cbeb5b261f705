"""Keep freed heap memory in the process, so that each training step reuses the pages of the last one.

glibc serves every allocation above its mmap threshold (which it never raises past 32 MiB) with a fresh
``mmap`` and unmaps it again on ``free``. A training step of this network allocates tensors of 40-160 MiB
(SA1's packed rows: 80k x 128 floats at batch 64), so every step faults all of their pages in again and
the kernel zeroes each one: 300 MiB of page faults a step at batch 64 and 2.7 GiB at 256, measured with
``getrusage``. With mmap off and a high trim threshold the freed blocks stay on the heap and the next
step's tensors take them; the numbers are the same, only where the memory comes from changes
(``scripts/bench_policy.py``: the "glibc's default allocator" row). The cost is that the heap does not
shrink: the process keeps its largest step's memory until it exits.
"""

from __future__ import annotations

import ctypes
import logging
import sys

_M_TRIM_THRESHOLD = -1  # malloc.h: free memory at the heap's top past this goes back to the OS
_M_MMAP_MAX = -4  # malloc.h: the most chunks served by mmap at once (0: none, all from the heap)
KEPT_FREE_BYTES = 1 << 30  # how much free heap memory may stay in the process before it is trimmed

log = logging.getLogger("genh2r.cpu_memory")
_kept = False


def keep_freed_memory() -> bool:
    """Serve large allocations from the heap and keep what is freed (glibc's ``mallopt``), once per
    process. Returns whether it is in effect: False where the C library is not glibc (macOS, musl)."""
    global _kept
    if _kept:
        return True
    if not sys.platform.startswith("linux"):
        return False
    try:
        libc = ctypes.CDLL(None)
        libc.gnu_get_libc_version  # noqa: B018  (glibc only: musl's mallopt does nothing)
    except (OSError, AttributeError):
        return False
    if libc.mallopt(_M_MMAP_MAX, 0) != 1 or libc.mallopt(_M_TRIM_THRESHOLD, KEPT_FREE_BYTES) != 1:
        log.warning("glibc's mallopt refused the settings; large tensors keep their own mmap")
        return False
    _kept = True
    return True

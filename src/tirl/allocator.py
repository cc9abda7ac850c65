"""Keep freed tensor memory in the process, so a batched update does not page-fault its buffers in afresh.

glibc serves large blocks by mmap and hands freed heap back to the OS beyond a threshold it adapts as it
goes; a 5-member ensemble's update allocates and frees enough megabyte-sized temporaries that it loses
that race and takes ~1,400 minor page faults per update, ~4 ms of kernel time (6% of the update; 15
members: ~4,700 and ~13 ms). Fixed thresholds keep those blocks on the heap for reuse: no faults, the same peak RSS
(`bench/allocator.py`, BENCHMARKS.md). A process-wide setting, like torch's thread count; elsewhere
than glibc (macOS, musl) it does nothing.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import functools
import platform

M_TRIM_THRESHOLD, M_MMAP_THRESHOLD = -1, -3  # glibc's mallopt parameters (malloc.h)
MMAP_THRESHOLD = 32 << 20  # glibc's largest allowed: blocks below it come from the reusable heap
TRIM_THRESHOLD = 1 << 30  # free heap kept before any is returned to the OS


@functools.cache
def keep_freed_memory() -> bool:
    """Fix glibc's mmap and trim thresholds for this process (once); whether they were set."""
    if platform.system() != "Linux" or platform.libc_ver()[0] != "glibc":
        return False
    libc = ctypes.CDLL(ctypes.util.find_library("c"))
    return bool(libc.mallopt(M_MMAP_THRESHOLD, MMAP_THRESHOLD)) and bool(libc.mallopt(M_TRIM_THRESHOLD,
                                                                                       TRIM_THRESHOLD))

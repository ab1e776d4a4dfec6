"""Let the process keep the memory it frees, so that the stacked update's large tensors do not fault pages in.

A stacked update allocates and frees tensors N times the size of one seed's, dozens per step (at N = 16 and
``[64, 64]``, activations of 1 MB). glibc's malloc maps blocks above its mmap threshold afresh and hands the top of
its heap back to the system above its trim threshold (whether it can depends on what lies above the freed block),
so such tensors often come back as new pages, each one faulted in and zeroed by the kernel: about 550 minor page
faults per update at N = 16 in the engine's processes measured (``benchmarks/stacked_allocator.py``). With both
thresholds raised and no block mapped on its own, blocks of any size come from the heap and freed ones are reused:
a handful of faults. (The mmap threshold stops at 32 MiB; CrossQ's wide critic at N = 16 makes tensors of 32 MiB
and more, which faulted about 61,000 pages per step with the threshold alone.)
The numbers computed are the same; only where the memory comes from changes. SB3 training one seed allocates
tensors below the thresholds and faults less than one page per step either way.
"""

from __future__ import annotations

import ctypes
import platform

#: glibc's ``mallopt`` parameters (malloc.h).
_M_TRIM_THRESHOLD = -1
_M_MMAP_THRESHOLD = -3
_M_MMAP_MAX = -4
#: glibc's largest mmap threshold on 64-bit systems: blocks above it are mapped on their own unless mapping is off.
MMAP_THRESHOLD = 32 * 2**20
#: Freed memory at the top of the heap that the process keeps before giving it back.
TRIM_THRESHOLD = 512 * 2**20


def on_glibc() -> bool:
    """Whether this process runs on Linux with glibc, whose malloc :func:`keep_freed_memory` sets."""
    return platform.system() == "Linux" and platform.libc_ver()[0] == "glibc"


def keep_freed_memory() -> bool:
    """Raise glibc malloc's mmap and trim thresholds for this process and map no block on its own; return whether
    all three were set.

    Process-wide and not undone (malloc then keeps its thresholds fixed instead of adjusting them): later blocks of
    any size come from the heap (glibc still maps memory where the heap cannot grow), and up to
    :data:`TRIM_THRESHOLD` of freed memory stays with the process. False, changing nothing, where the C library is
    not glibc (musl, macOS, Windows).
    """
    if not on_glibc():
        return False
    try:
        mallopt = ctypes.CDLL(None).mallopt
    except (OSError, AttributeError):
        return False
    mallopt.argtypes, mallopt.restype = [ctypes.c_int, ctypes.c_int], ctypes.c_int
    settings = ((_M_MMAP_THRESHOLD, MMAP_THRESHOLD), (_M_TRIM_THRESHOLD, TRIM_THRESHOLD), (_M_MMAP_MAX, 0))
    return all([bool(mallopt(parameter, value)) for parameter, value in settings])

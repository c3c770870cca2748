"""Giving freed memory back to the operating system (glibc's ``malloc_trim``), where it exists.

glibc keeps what a process frees for its next allocations and returns to the system only a free
top of its heaps. After a message near the 8 MiB limit has been received, parsed and dropped,
the freed pages sit between live allocations and stay resident: measured on the server, 158 MiB
grew to 295 MiB over 4,000 fuzzed calls (one upload of 1-8 MiB in 50), although its live Python
objects did not grow, and ``malloc_trim(0)`` brought it back to 188 MiB (docs/benchmarks.md,
"Service memory"). Elsewhere (macOS, musl) :func:`release_freed_memory` does nothing.
"""

from __future__ import annotations

import asyncio
import ctypes
import ctypes.util
import os
import sys

# The server looks at its resident memory this often, and trims once it has grown by GROWTH_MIB
# since the last trim: a trim takes a few milliseconds (in a thread, off the event loop), so a
# server whose memory is steady never pays for one.
CHECK_EVERY_S = 1.0
GROWTH_MIB = 16.0


def _malloc_trim():
    if not sys.platform.startswith("linux"):
        return None
    try:
        return ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6").malloc_trim
    except (OSError, AttributeError):  # not glibc
        return None


_MALLOC_TRIM = _malloc_trim()
_PAGE_BYTES = os.sysconf("SC_PAGE_SIZE") if hasattr(os, "sysconf") else 4096


def release_freed_memory() -> bool:
    """Return the free pages of every malloc arena to the system; True if any went back."""
    return bool(_MALLOC_TRIM(0)) if _MALLOC_TRIM is not None else False


def resident_mib() -> float:
    """This process's resident memory (MiB), from /proc; 0 where there is none."""
    try:
        with open("/proc/self/statm") as statm:
            return int(statm.read().split()[1]) * _PAGE_BYTES / 2**20
    except OSError:
        return 0.0


async def release_when_grown(every_s: float = CHECK_EVERY_S, growth_mib: float = GROWTH_MIB) -> None:
    """Until cancelled: every ``every_s`` seconds, trim if resident memory has grown by
    ``growth_mib`` since the last trim (ctypes releases the GIL while malloc_trim runs)."""
    floor = resident_mib()
    while _MALLOC_TRIM is not None:
        await asyncio.sleep(every_s)
        if resident_mib() > floor + growth_mib:
            await asyncio.to_thread(release_freed_memory)
            floor = resident_mib()


def drop_tracebacks(error: BaseException) -> None:
    """Drop the tracebacks of ``error`` and of the exceptions it chains to. A traceback keeps its
    frames' locals alive (a refused call's request bytes, an upload's parsed frames: up to 8 MiB),
    and grpc's abort leaves the exception in a reference cycle, so without this they would stay
    until a full garbage collection."""
    seen = set()
    while error is not None and id(error) not in seen:
        seen.add(id(error))
        error.__traceback__ = None
        error = error.__cause__ or error.__context__

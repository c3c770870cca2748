"""What keeps the server's and the workers' resident memory flat (docs/service.md, "Memory").

Measured with a long fuzz run (docs/benchmarks.md, "Service memory"), four things held memory
that was no longer in use: a refused call's exception, kept in a reference cycle by grpc's abort
until a rare full collection, with tracebacks whose frames held the call's request (up to
8 MiB) or its parsed upload (:func:`drop_tracebacks`, :func:`freeze_startup_objects`); glibc's
per-thread arenas, each fragmented by the threads of gRPC and of the event loop's executor
(:func:`limit_arenas`); and freed pages that glibc keeps resident between live allocations
(:func:`release_freed_memory`, :func:`release_when_grown`). Off glibc (macOS, musl) the
allocator functions do nothing.
"""

from __future__ import annotations

import asyncio
import ctypes
import ctypes.util
import gc
import os
import sys

# The server looks at its resident memory this often, and trims once it has grown by GROWTH_MIB
# since the last trim: a trim takes a few milliseconds (in a thread, off the event loop), so a
# server whose memory is steady never pays for one.
CHECK_EVERY_S = 1.0
GROWTH_MIB = 16.0

# glibc gives each thread that allocates an arena of its own (up to 8 per core). Measured over
# 10,000 fuzzed calls (the other measures on): 186 -> 216 MiB from call 3,000 to 10,000 with the
# default, 180 -> 184 MiB with one arena.
MALLOC_ARENAS = 1
_M_ARENA_MAX = -8  # mallopt's parameter number, from glibc's malloc.h


def _glibc():
    if not sys.platform.startswith("linux"):
        return None
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6")
        return libc if hasattr(libc, "malloc_trim") and hasattr(libc, "mallopt") else None
    except OSError:
        return None


_GLIBC = _glibc()
_MALLOC_TRIM = _GLIBC.malloc_trim if _GLIBC is not None else None
_PAGE_BYTES = os.sysconf("SC_PAGE_SIZE") if hasattr(os, "sysconf") else 4096


def release_freed_memory() -> bool:
    """Return the free pages of every malloc arena to the system; True if any went back."""
    return bool(_MALLOC_TRIM(0)) if _MALLOC_TRIM is not None else False


def limit_arenas(count: int = MALLOC_ARENAS) -> None:
    """Let the threads started from now on share ``count`` malloc arenas (glibc only): call it
    before the server starts its threads."""
    if _GLIBC is not None:
        _GLIBC.mallopt(_M_ARENA_MAX, count)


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


def freeze_startup_objects() -> None:
    """Leave the objects alive now (modules, classes, the server's own parts: ~90,000) out of
    every later garbage collection. A full collection then visits only what the server made
    since, so it is cheap, and it runs often enough that the reference cycles of finished calls
    (grpc's abort makes one per refused call) do not pile up for thousands of calls before one is
    collected. Call it before any session exists: a frozen object is never collected, so only
    what lives as long as the process may be frozen."""
    gc.collect()
    gc.freeze()
    gc.collect()  # a full collection of the few left resets the count the next one waits for

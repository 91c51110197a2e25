# SPDX-License-Identifier: GPL-3.0-or-later
"""Threads for the bake's numpy and Embree work: one shared pool, sized like Blender's own.

numpy releases the GIL inside its kernels (ufuncs, sorts, reductions, fancy indexing of numeric arrays) and the
Embree binding releases it while it casts, so independent pieces of the bake run on every core from Python threads.
Results never depend on the thread count: work is split into pieces whose results are computed exactly as they
would be alone (no sum crosses a piece) and put together in piece order.

:func:`threads` is the number of cores the process may run on (its CPU affinity, as Blender's thread pool counts
them: ``taskset -c 0`` gives 1), or :data:`THREADS` when a test or benchmark sets it.
"""

import os
import threading
from concurrent.futures import ThreadPoolExecutor

THREADS = None          # None: the process's cores; an int forces that many (tests, benchmarks)
_POOL = None
_POOL_SIZE = 0
_LOCK = threading.Lock()
_LOCAL = threading.local()      # .inside: this thread runs a piece (nested calls then run their pieces in it)


def cores():
    """The cores this process may run on."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except (AttributeError, OSError):
        return max(1, os.cpu_count() or 1)


def threads():
    """How many threads the bake's parallel parts use."""
    return max(1, int(THREADS)) if THREADS is not None else cores()


def pool():
    """The shared thread pool (made on first use, remade when :func:`threads` changes)."""
    global _POOL, _POOL_SIZE
    n = threads()
    with _LOCK:
        if _POOL is None or _POOL_SIZE != n:
            if _POOL is not None:
                _POOL.shutdown(wait=False)
            _POOL = ThreadPoolExecutor(n, thread_name_prefix="prt_bake")
            _POOL_SIZE = n
        return _POOL


def pieces(n, parts, minimum=1):
    """Split ``range(n)`` into at most ``parts`` contiguous (start, stop) pieces of at least ``minimum`` items
    (fewer pieces for small n; [(0, n)] for one)."""
    parts = max(1, min(int(parts), n // max(1, int(minimum)) or 1))
    edges = [n * i // parts for i in range(parts + 1)]
    return [(a, b) for a, b in zip(edges[:-1], edges[1:]) if b > a] or [(0, n)]


def map_pieces(fn, n, minimum=1, parts=None):
    """``[fn(a, b) for (a, b) in pieces(n, threads())]``, the pieces in threads when there are several; the results in
    piece order. ``fn`` must not touch Blender data (it runs off the main thread)."""
    ranges = pieces(n, threads() if parts is None else parts, minimum)
    if len(ranges) == 1 or threads() == 1 or getattr(_LOCAL, "inside", False):
        return [fn(a, b) for a, b in ranges]
    ex = pool()
    futures = [ex.submit(_inside, fn, a, b) for a, b in ranges[1:]]
    first = _inside(fn, *ranges[0])      # this thread takes the first piece
    return [first] + [f.result() for f in futures]


def _inside(fn, a, b):
    """``fn(a, b)`` marked as a piece: a nested :func:`map_pieces` runs in this thread (no pool thread waits for
    another)."""
    was = getattr(_LOCAL, "inside", False)
    _LOCAL.inside = True
    try:
        return fn(a, b)
    finally:
        _LOCAL.inside = was

# SPDX-License-Identifier: GPL-3.0-or-later
"""Threads for the bake's numpy and Embree work: one shared pool, sized like Blender's own.

numpy releases the GIL inside its kernels (ufuncs, sorts, reductions, fancy indexing of numeric arrays) and the
Embree binding releases it while it casts, so independent pieces of the bake run on every core from Python threads.
Results never depend on the thread count: work is split into pieces whose results are computed exactly as they
would be alone (no sum crosses a piece) and put together in piece order.

:func:`threads` is the number of cores the process may run on (its CPU affinity, as Blender's thread pool counts
them: ``taskset -c 0`` gives 1), or :data:`THREADS` when a test or benchmark sets it.
"""

import contextlib
import ctypes
import glob
import importlib
import os
import platform
import threading
from concurrent.futures import ThreadPoolExecutor

import numpy

THREADS = None          # None: the process's cores; an int forces that many (tests, benchmarks)
_POOL = None
_POOL_SIZE = 0
_LOCK = threading.Lock()
_LOCAL = threading.local()      # .inside: this thread runs a piece (nested calls then run their pieces in it)
_BLAS = []                      # [(set, get)] of numpy's OpenBLAS once looked up ([None] where there is none)
_HELD = [0, None, None]         # how many tuned_numpy() are open; the BLAS threads and huge pages they restore
_LIBC = []                      # [(mallopt, malloc_trim)] of glibc once looked up ([None] elsewhere)

# glibc's mallopt parameters, and their values during a bake and after it. During a bake no chunk under
# KEEP_BYTES is mapped for itself nor given back at its free (heaps trimmed only past KEEP_BYTES free), so the
# bake's large temporaries reuse memory already touched instead of faulting in fresh pages; after it, the values
# glibc's own adaptive thresholds settle at once a process has freed large arrays (their maxima: the mapping
# threshold 32 MB, trimming past twice that), then the free memory is given back (malloc_trim).
M_TRIM_THRESHOLD, M_TOP_PAD, M_MMAP_THRESHOLD = -1, -2, -3
KEEP_BYTES = 256 << 20
DURING = ((M_MMAP_THRESHOLD, KEEP_BYTES), (M_TRIM_THRESHOLD, KEEP_BYTES), (M_TOP_PAD, 16 << 20))
AFTER = ((M_MMAP_THRESHOLD, 32 << 20), (M_TRIM_THRESHOLD, 64 << 20), (M_TOP_PAD, 128 << 10))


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


def map_each(fn, items):
    """``[fn(x) for x in items]``, one item a piece (:func:`map_pieces`): for a few independent pieces of work of
    about the same size (objects, materials, batches already cut to size)."""
    items = list(items)
    return [y for part in map_pieces(lambda a, b: [fn(x) for x in items[a:b]], len(items), parts=len(items))
            for y in part]


def _inside(fn, a, b):
    """``fn(a, b)`` marked as a piece: a nested :func:`map_pieces` runs in this thread (no pool thread waits for
    another)."""
    was = getattr(_LOCAL, "inside", False)
    _LOCAL.inside = True
    try:
        return fn(a, b)
    finally:
        _LOCAL.inside = was


@contextlib.contextmanager
def tuned_numpy():
    """While open (nested, or from several threads: the outermost restores): numpy's OpenBLAS on one thread,
    numpy's large arrays without transparent huge pages, and glibc's malloc keeping the memory the bake frees
    (:data:`DURING`, then :data:`AFTER`). A bake holds it from its first step to its last.

    The bake's threads are its own (one per core): OpenBLAS's worker threads beside them, spinning after each
    matrix product, took a core's share of the CPU (the room's bake: 1.07x faster without them, 10% less CPU). And
    numpy asks Linux for huge pages for every array of 4 MB or more (``madvise``), so each first write to a fresh
    2 MB page zeroes all of it, where the bake's many large temporaries are often written in part or scattered
    (the room's bake: 1.06x faster without, the two alternated in one process). glibc's malloc maps every
    allocation past 32 MB for itself and unmaps it at its free, so each of the bake's large temporaries faulted in
    fresh zeroed pages (1.6 M page faults, a fifth of the room's CPU time in the kernel). Each is a no-op where
    there is no such setting (another BLAS, another C library)."""
    blas, huge, libc = _openblas(), _hugepage_setter(), _glibc()
    with _LOCK:
        if _HELD[0] == 0:
            _HELD[1] = blas[1]() if blas is not None else None
            _HELD[2] = huge(False) if huge is not None else None
            if blas is not None:
                blas[0](1)
            if libc is not None:
                _mallopt(libc, DURING)
        _HELD[0] += 1
    try:
        yield
    finally:
        with _LOCK:
            _HELD[0] -= 1
            if _HELD[0] == 0:
                if blas is not None:
                    blas[0](_HELD[1])
                if huge is not None:
                    huge(_HELD[2])
                if libc is not None:
                    _mallopt(libc, AFTER)
                    libc[1](0)


def _mallopt(libc, values):
    for param, value in values:
        libc[0](param, value)


def _glibc():
    """(mallopt, malloc_trim) of the process's glibc, or None (another C library: macOS, Windows, musl)."""
    if not _LIBC:
        found = None
        if platform.system() == "Linux" and platform.libc_ver()[0] == "glibc":
            try:
                lib = ctypes.CDLL("libc.so.6")
                found = lib.mallopt, lib.malloc_trim
                found[0].argtypes, found[0].restype = [ctypes.c_int, ctypes.c_int], ctypes.c_int
                found[1].argtypes, found[1].restype = [ctypes.c_size_t], ctypes.c_int
            except (OSError, AttributeError):
                found = None
        _LIBC.append(found)
    return _LIBC[0]


def huge_pages():
    """Whether numpy asks for transparent huge pages for its large arrays (None where it has no such setting)."""
    huge = _hugepage_setter()
    if huge is None:
        return None
    was = huge(True)
    huge(was)
    return bool(was)


def _hugepage_setter():
    """numpy's own switch of its ``madvise(MADV_HUGEPAGE)`` (returns the previous state), or None."""
    for name in ("numpy._core.multiarray", "numpy.core.multiarray"):      # numpy 2, numpy 1
        try:
            return importlib.import_module(name)._set_madvise_hugepage
        except (ImportError, AttributeError):
            continue
    return None


def blas_threads():
    """numpy's OpenBLAS thread count, or None where :func:`tuned_numpy` finds no OpenBLAS."""
    blas = _openblas()
    return None if blas is None else blas[1]()


def _openblas():
    """(set_num_threads, get_num_threads) of the OpenBLAS numpy's wheels bundle (numpy.libs, .libs or .dylibs beside
    numpy: already loaded, so ctypes finds the same library), or None."""
    if not _BLAS:
        here = os.path.dirname(numpy.__file__)
        found = None
        for pattern in ("../numpy.libs/*openblas*", ".libs/*openblas*", ".dylibs/*openblas*"):
            for path in sorted(glob.glob(os.path.join(here, pattern))):
                found = found or _blas_calls(path)
        _BLAS.append(found)
    return _BLAS[0]


def _blas_calls(path):
    try:
        lib = ctypes.CDLL(path)
    except OSError:
        return None
    for name in ("scipy_openblas{}64_", "openblas{}64_", "openblas{}"):
        try:
            set_, get = getattr(lib, name.format("_set_num_threads")), getattr(lib, name.format("_get_num_threads"))
        except AttributeError:
            continue
        set_.argtypes, set_.restype, get.restype = [ctypes.c_int], None, ctypes.c_int
        return set_, get
    return None

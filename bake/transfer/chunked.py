# SPDX-License-Identifier: GPL-3.0-or-later
"""The estimators' chunks of elements on every core: each chunk's whole work (ray origins, directions, casts, the SH
of the occluded rays, sun and lamp visibility, gather entries) in its own thread.

:func:`run` drives the chunk generators ``work(job, i)`` (sub-generators of steps, each writing only its own
elements' rows) for i in ``range(n)``: one after the other on this thread with one thread
(``bake.transfer.parallel.threads``), else up to that many at once, each on a *view* of the job (a shallow copy with its
own ``entries``, ``counts`` and ``progress`` counters), merged back in chunk order as they finish. So the gather
entries, ray counts and every row come out exactly as in one thread: the result is the same bit for bit for any
thread count (``tests/test_parallel.py``). Every step a chunk makes is yielded here, one for one (the steps a cancel
or the modal operator counts are those of one thread).

Ray backends that are not thread-safe (``threadsafe`` false: Geometry Nodes, which evaluates Blender data and casts
on every core by itself; the BVHTree loop) are called on this thread: a chunk thread's cast waits in a queue that
this thread serves between steps, so one chunk's numpy runs while another's rays are cast. A cancel (the generator
closed) or an exception stops the chunks between steps and waits for the running ones before it returns: no
thread uses the backend after the bake closes it.
"""

import copy
import queue
import threading
from concurrent.futures import Future, ThreadPoolExecutor

from . import parallel

PER_THREAD = 2            # chunks per thread at least, where the step size would give fewer (many cores)
MIN_CHUNK = 256           # elements per chunk at least


def size(chunk, n):
    """Elements per chunk for ``n`` elements: ``chunk`` (the step size's), smaller where that would leave threads
    idle (fewer than PER_THREAD chunks per thread), never under MIN_CHUNK. Results do not depend on it."""
    want = -(-int(n) // (PER_THREAD * parallel.threads()))
    return max(1, min(int(chunk), max(MIN_CHUNK, want)))


_STEP, _CALL, _DONE = range(3)      # what a chunk thread tells the driving thread (``run``'s queue)


class _Cancelled(Exception):
    """The bake was cancelled (or failed elsewhere) while a chunk waited for its cast."""


class _MainThreadBackend:
    """A backend whose calls from chunk threads run on the thread that serves ``calls``."""

    threadsafe = True

    def __init__(self, backend, calls, main):
        self._backend, self._calls, self._main = backend, calls, main
        self.name = backend.name

    def _call(self, method, *args):
        if threading.current_thread() is self._main:
            return getattr(self._backend, method)(*args)
        fut = Future()
        self._calls.put((_CALL, fut, method, args))
        return fut.result()

    def cast(self, origins, dirs, need_distance=False):
        return self._call("cast", origins, dirs, need_distance)

    def find_nearest_range(self, points, radius):
        return self._call("find_nearest_range", points, radius)


def _view(job, backend):
    """A shallow copy of ``job`` for one chunk: its own entries, counts and progress counters."""
    view = copy.copy(job)
    view.entries, view.counts = [], []
    view.progress = copy.copy(job.progress)
    view.progress.done = view.progress.rays = view.progress.sun_rays = 0
    view.backend = backend
    return view


def _merge(job, view):
    job.entries.extend(view.entries)
    job.counts.extend(view.counts)
    job.progress.done += view.progress.done
    job.progress.rays += view.progress.rays
    job.progress.sun_rays += view.progress.sun_rays


def run(job, work, n):
    """Run the chunk sub-generators ``work(job, i)``, i < n (a sub-generator yielding (fraction, message, rays))."""
    threads = min(parallel.threads(), n)
    if threads <= 1:
        for i in range(n):
            yield from work(job, i)
        return
    events = queue.Queue()       # (_STEP, message) | (_CALL, future, method, args) | (_DONE,): the driver sleeps on it
    main = threading.current_thread()
    backend = job.backend
    if backend is not None and not getattr(backend, "threadsafe", False):
        backend = _MainThreadBackend(backend, events, main)
    stop = threading.Event()
    views = [None] * n

    def drive(i):
        views[i] = view = _view(job, backend)
        steps = work(view, i)
        try:
            for step in steps:
                if stop.is_set():
                    break
                events.put((_STEP, step[1]))         # every step a chunk made, yielded here one for one
        finally:
            steps.close()

    pool = ThreadPoolExecutor(threads, thread_name_prefix="prt_chunk")
    futures = {}
    nxt = merged = 0
    try:
        while merged < n:
            while nxt < n and sum(not f.done() for f in futures.values()) < threads:
                futures[nxt] = fut = pool.submit(parallel._inside, lambda i, _b: drive(i), nxt, None)
                fut.add_done_callback(lambda _f: events.put((_DONE,)))
                nxt += 1
            event = events.get()
            if event[0] == _CALL:
                _kind, fut, method, args = event
                try:
                    result = getattr(job.backend, method)(*args)
                except BaseException:            # a failed cast fails the bake, here and now
                    fut.set_exception(_Cancelled())
                    raise
                fut.set_result(result)
            while merged < n and merged in futures and futures[merged].done():
                futures.pop(merged).result()     # re-raises a chunk's exception (in chunk order)
                _merge(job, views[merged])
                views[merged] = None
                merged += 1
            for f in list(futures.values()):
                if f.done() and f.exception() is not None and not isinstance(f.exception(), _Cancelled):
                    f.result()
            if event[0] == _STEP:                # the chunks' steps, one step each (as one thread makes them)
                running = sum(v.progress.rays for v in list(views) if v is not None)
                yield job.progress.fraction(), event[1], job.progress.rays + running
        while True:                              # steps still queued when the last chunk was merged
            try:
                event = events.get_nowait()
            except queue.Empty:
                break
            if event[0] == _STEP:
                yield job.progress.fraction(), event[1], job.progress.rays
    finally:
        stop.set()
        # Let the running chunks finish their step: answer their waiting casts with a cancel, then wait for them.
        while any(not f.done() for f in futures.values()):
            try:
                event = events.get(timeout=0.01)
            except queue.Empty:
                continue
            if event[0] == _CALL:
                event[1].set_exception(_Cancelled())
        pool.shutdown(wait=True)

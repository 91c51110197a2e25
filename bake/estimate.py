# SPDX-License-Identifier: GPL-3.0-or-later
"""Transfer estimators of one object: unshadowed, shadowed (adaptive), split-sun visibility.

The bounce-0 transfer of a stored element e with samples s (``samples.Samples``) is sum_s w_s T_s, T_s the transfer
at sample s. Shadowed: the element's Sobol sequence (``directions``) is split over its samples round-robin (ray j
goes to sample j mod k_e), so the rays per element stay ``samples``; with n_s of the element's N_e rays at sample
s, the unbiased control-variate estimate is

    T_e = sum_s (n_s / N_e) cosine_lobe(n_s) / pi - (1 / N_e) sum_{occluded rays k} y(w_k)

(n_s / N_e = w_s = 1/k_e whenever k_e divides N_e; otherwise they differ by at most 1/N_e). An element none of
whose rays hit anything gets exactly its analytic transfer. Split suns: one ray per sample toward each sun,
T_e,sun = sum_s w_s V_s max(n_s . d, 0) / pi.

Adaptive sampling casts the batches of ``directions.batch_bounds`` and stops an element when its first batch hit
nothing or its estimate changed by less than the tolerance twice in a row (module ``transfer``).
"""

import math

import numpy as np

from .. import sh
from . import bounce
from . import rays as raycast
from .directions import object_scrambles, split_directions

INV_PI = 1.0 / math.pi


class Progress:
    """Counters shared by the estimators of a bake: rays cast, sun rays, elements done of ``total``."""

    def __init__(self, total):
        self.total = max(1, int(total))
        self.done = 0
        self.rays = 0
        self.sun_rays = 0

    def fraction(self, extra=0.0):
        return 0.95 * min(1.0, (self.done + extra) / self.total)


class Job:
    """What the estimators of one bake share: ``backend``, ``geo``, ``settings``, ``order``, ``sun_dirs``
    (suns, 3), ``bias``, ``bounds`` (the Sobol batches), ``chunk_elements``, ``need_hits``, ``tolerance`` (absolute),
    ``progress`` and ``entries`` (gather entries of the hit rays, INTERREFLECTED)."""

    def __init__(self, backend, geo, settings, order, sun_dirs, bias, bounds, progress):
        self.backend, self.geo, self.settings, self.order = backend, geo, settings, order
        self.sun_dirs, self.bias, self.bounds, self.progress = sun_dirs, bias, bounds, progress
        self.chunk_elements = max(1, settings.chunk_rays // max(1, bounds[0][1] - bounds[0][0]))
        self.need_hits = settings.mode == 'INTERREFLECTED'
        t_unshadowed = float(np.linalg.norm(sh.cosine_lobe(np.array([[0.0, 0.0, 1.0]]), order))) * INV_PI
        self.tolerance = settings.tolerance * t_unshadowed
        self.entries = []
        self.counts = []          # rays cast per element, per chunk


def _weighted(values, weights, starts):
    """sum_s weights_s values_s per element (rows ``starts`` begin each element's samples)."""
    return np.add.reduceat(values * weights[:, None], starts, axis=0)


def _sun_terms(nrm, sun_dirs):
    return np.maximum(nrm @ sun_dirs.T, 0.0) * INV_PI


def unshadowed(smp, order, sun_dirs):
    """The analytic transfer of every element (E, n*n + suns): no visibility."""
    T = np.zeros((smp.element_count, order * order + len(sun_dirs)))
    elems = np.flatnonzero(smp.counts)
    if elems.size:
        starts = np.searchsorted(smp.element, elems)
        T[elems, :order * order] = _weighted(sh.cosine_lobe(smp.normals, order) * INV_PI, smp.weights, starts)
        if len(sun_dirs):
            T[elems, order * order:] = _weighted(_sun_terms(smp.normals, sun_dirs), smp.weights, starts)
    return T


def shadowed(job, oi, smp):
    """Shadowed transfer (E, n*n + suns) of object ``oi`` of ``job.geo`` from its samples (a sub-generator yielding
    progress steps); hit rays' gather entries go to ``job.entries``."""
    T = np.zeros((smp.element_count, job.order * job.order + len(job.sun_dirs)))
    elems = np.flatnonzero(smp.counts)
    first = np.concatenate([[0], np.cumsum(smp.counts)])
    for start in range(0, elems.size, job.chunk_elements):
        ei = elems[start:start + job.chunk_elements]
        rows = slice(int(first[ei[0]]), int(first[ei[-1] + 1]))
        yield from _chunk(job, oi, smp, ei, rows, start, T)
        job.progress.done += ei.size
    return T


def _chunk(job, oi, smp, ei, rows, start, T):
    """Estimate elements ``ei`` (valid-element ordinals ``start``..) from their samples ``rows``, into T."""
    geo, order, nn = job.geo, job.order, job.order * job.order
    arr = geo.objects[oi]
    m = ei.size
    pos, nrm = smp.positions[rows], smp.normals[rows]
    origins = raycast.ray_origins(job.backend, geo, oi, pos, nrm, job.bias)
    F = sh.tangent_frames(nrm).astype(np.float32)
    shifts, ang = object_scrambles(job.settings.seed, arr.name, start, m)
    k = smp.counts[ei]
    local = np.searchsorted(smp.element[rows], ei)                    # first sample row of each element
    acc = _Sums(smp.weights[rows], local, k, order)
    yield from _cast_batches(job, oi, ei, origins, F, shifts, ang, acc,
                             f"{arr.name}: {min(start + m, job.progress.total)} vertices")
    w = acc.weights()
    T[ei, :nn] = _weighted(sh.cosine_lobe(nrm, order) * INV_PI - acc.occ / np.maximum(acc.n, 1)[:, None], w, local)
    job.counts.append(acc.cnt)
    if len(job.sun_dirs):
        T[ei, nn:] = _sun_visibility(job, origins, nrm, smp.weights[rows], local)
        yield job.progress.fraction(m), f"{arr.name}: sun visibility", job.progress.rays


class _Sums:
    """Per-sample accumulators of a chunk: ``occ`` (samples, n*n) sums of y over occluded rays, ``n`` rays per
    sample, ``cnt`` rays per element; ``w`` the samples' weights, ``local`` each element's first sample, ``k``."""

    def __init__(self, w, local, k, order):
        self.w, self.local, self.k = w, local, k
        self.occ = np.zeros((len(w), order * order))
        self.n = np.zeros(len(w), dtype=np.int64)
        self.cnt = np.zeros(len(local), dtype=np.int64)

    def weights(self):
        """The samples' weights renormalized over those that cast rays (all of them once N_e >= k_e)."""
        w = np.where(self.n > 0, self.w, 0.0)
        tot = np.add.reduceat(w, self.local)
        return w / np.repeat(np.where(tot > 0, tot, 1.0), self.k)

    def estimate(self, elements):
        """The occluded part sum_s w_s occ_s / n_s of ``elements`` (indices into the chunk)."""
        per = self.occ / np.maximum(self.n, 1)[:, None]
        return _weighted(per, self.weights(), self.local)[elements]


def _add_hits(acc, dirs, hitmask, pick, order):
    """Add each occluded ray's y(w) to its sample's sum (rows of ``sh.row_sums`` = the samples of the batch)."""
    used, row = np.unique(pick, return_inverse=True)
    row = row.reshape(pick.shape)
    L = pick.shape[1]
    cols = np.broadcast_to(np.arange(L), pick.shape)
    shape = (used.size, L)
    mask = np.zeros(shape, dtype=bool)
    mask[row, cols] = hitmask
    comps = []
    for c in range(3):
        x = np.zeros(shape, dtype=dirs.dtype)
        x[row, cols] = dirs[c]
        comps.append(x)
    acc.occ[used] += sh.row_sums(comps[0], comps[1], comps[2], mask, order)


def _cast_batches(job, oi, ei, origins, F, shifts, ang, acc, msg):
    """Cast the adaptive batches of elements ``ei`` into the per-sample sums ``acc``."""
    m, order, prog = ei.size, job.order, job.progress
    prev, calm, active = None, np.zeros(m, dtype=bool), np.arange(m)
    recs = []
    nb = len(job.bounds)
    for bi, (a, b) in enumerate(job.bounds):
        if not active.size:
            break
        L = b - a
        dirs, pick = split_directions(F, shifts[active], ang[active], acc.local[active], acc.k[active], a, b)

        def progress(r, _base=prog.rays, _bi=bi):
            return prog.fraction(m * (_bi + 1) / nb), msg, _base + r

        o = origins[pick.ravel()]
        tri, dist = yield from raycast.cast_pieces(job.backend, o, dirs.reshape(3, -1, 1), job.need_hits,
                                                   job.settings.chunk_rays, progress)
        prog.rays += active.size * L
        acc.cnt[active] += L
        acc.n += np.bincount(pick.ravel(), minlength=len(acc.n))
        hitmask = (tri >= 0).reshape(active.size, L)
        if hitmask.any():
            _add_hits(acc, dirs, hitmask, pick, order)
            if job.need_hits:
                hit = np.flatnonzero(hitmask.ravel())
                recs.append((active[hit // L], pick.ravel()[hit], o[hit], dirs.reshape(3, -1)[:, hit].T, tri[hit],
                             dist[hit]))
        if nb > 1:
            active, prev = _still_active(job, bi, active, acc, hitmask, prev, calm)
        yield prog.fraction(m * (bi + 1) / nb), msg, prog.rays
    if recs:
        r = np.concatenate([h[0] for h in recs])
        s = np.concatenate([h[1] for h in recs])
        rays_per_weight = acc.n[s] / acc.weights()[s]          # a hit ray of sample s weighs w_s / n_s
        voff = int(job.geo.vertex_offset[oi])
        job.entries.append(bounce.gather_entries(job.geo, voff + ei[r], *(np.concatenate([h[j] for h in recs])
                                                                          for j in range(2, 6)), rays_per_weight))


def _still_active(job, bi, active, acc, hitmask, prev, calm):
    """Adaptive sampling: the elements that go on after batch ``bi`` and their current estimates."""
    est = acc.estimate(active)
    keep = np.ones(active.size, dtype=bool)
    if bi == 0:
        keep &= hitmask.any(axis=1)                          # every ray escaped: exact analytic transfer
    elif prev is not None:
        small = np.linalg.norm(est - prev, axis=1) < job.tolerance
        keep &= ~(small & calm[active])                      # two small changes in a row: converged
        calm[active] = small
    return active[keep], est[keep]


def _sun_visibility(job, origins, nrm, weights, local):
    """Sun transfer (m, suns) of the chunk's elements: one ray per facing sample and sun."""
    terms = _sun_terms(nrm, job.sun_dirs)
    for s in range(len(job.sun_dirs)):
        lit = np.flatnonzero(terms[:, s] > 0)
        if not lit.size:
            continue
        d = np.broadcast_to(job.sun_dirs[s].astype(np.float32)[:, None, None], (3, lit.size, 1))
        tri, _ = job.backend.cast(origins[lit], d)
        terms[lit[tri >= 0], s] = 0.0
        job.progress.sun_rays += lit.size
    return _weighted(terms, weights, local)

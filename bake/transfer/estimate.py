# SPDX-License-Identifier: GPL-3.0-or-later
"""Transfer estimators of one object: unshadowed, shadowed (adaptive), split-sun visibility.

Direction groups: an element's samples with the same shading normal (a smooth vertex's corners) share one ray
sequence, cast from their positions in turn; below, "sample s" of the estimate stands for such a group (weight
w_s = the sum of its samples' weights, normal n_s).

The bounce-0 transfer of a stored element e with samples s (``samples.Samples``) is sum_s w_s T_s, T_s the transfer
at sample s. Shadowed: the element's Sobol sequence (``directions``) is split over its samples round-robin (ray j
goes to sample j mod k_e), so the rays per element stay ``samples``; with n_s of the element's N_e rays at sample
s, the unbiased control-variate estimate is

    T_e = sum_s (n_s / N_e) cosine_lobe(n_s) / pi - (1 / N_e) sum_{occluded rays k} y(w_k)

(n_s / N_e = w_s = 1/k_e whenever k_e divides N_e; otherwise they differ by at most 1/N_e). An element none of
whose rays hit anything gets exactly its analytic transfer. Split suns: T_e,sun = sum_s w_s V_s max(n_s . d, 0) / pi,
V_s the fraction of the sample's sun rays that escape. A point sun (radius 0) at a vertex sample: one ray toward d.
A sun with a disc (``Job.sun_discs``: a Sky Texture's Sun Size / 2, limb-darkened as Cycles renders it), or a texel
sample: ``SUN_RAYS`` rays over the disc (distributed like its radiance) and, for a texel, from points over its
footprint as Cycles' image bake jitters its samples (a box half a texel wide, points outside the texel's triangle
tried again), so shadow edges get Cycles' penumbra and a texel the mean over its footprint; the first
``SUN_FIRST`` rays decide whether the rest are needed (all blocked or all free: fully shadowed or lit).

Texel samples (kind ``'TEXEL'``, ``bake.transfer.lightmap``): one sample per element; the object's name plus
``TEXEL_SEED_SUFFIX`` seeds their scrambles (distinct from its vertices'), and each texel counts the rays that hit
the back of a face (``Job.back_fraction``: the light map's test for texels starting inside other geometry).

Adaptive sampling casts the batches of ``directions.batch_bounds`` and stops an element when its first batch hit
nothing or its estimate changed by less than the tolerance twice in a row (module ``transfer``).
"""

import math

import numpy as np

from ... import sh
from . import bounce, chunked, lamplight, lune, raycast
from .directions import object_scrambles, split_directions

INV_PI = 1.0 / math.pi
TEXEL_SEED_SUFFIX = " texels"
SUN_RAYS = 64         # rays at most per sample and sun over a sun's disc and a texel's footprint
SUN_FIRST = 16        # the first of them: samples whose first rays agree (all blocked or all free) stop there
CORNER_SHARE = 2      # a vertex's corner samples (about 4-6) share its sun rays: each casts half as many as a texel
R2 = np.array([0.7548776662466927, 0.5698402909980532])   # the 2D Kronecker (R2) sequence's steps
R2_RETRY = np.array([0.6180339887498949, 0.4142135623730950])    # another irrational step: a footprint point's retry
TEXEL_JITTER = 0.5    # texels: the width of the box Cycles' image bake jitters its samples over (see below)
JITTER_TRIES = 10     # as Cycles: tries for a jittered point inside the texel's triangle, then the centre
NEAR_BACK_TEXELS = 2.0  # a back face this many texels (its sample's width) from a texel is near: it starts inside
LAMP_REACH = 1 - 1e-4  # a lamp's shadow ray counts hits short of this fraction of its length (not the lamp's wall)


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
    (suns, 3), ``bias``, ``bounds`` (the Sobol batches; ``texel_bounds`` of texels), ``chunk_elements``,
    ``need_hits``, ``tolerance`` (absolute), ``progress``, ``sun_discs`` (suns, 2) each sun's angular radius
    (radians; 0: a point) and limb darkening, ``lamps`` the local lamps (``lamps.LocalLamp``, a column each after
    the suns'), ``entries`` (gather entries of the hit rays, INTERREFLECTED) and, for
    denoising, ``hits`` and ``residual`` of the vertex samples, ``texel_hits`` and ``texel_residual`` of the texel
    samples (:meth:`noise_of`)."""

    def __init__(self, backend, geo, settings, order, sun_dirs, bias, bounds, progress):
        self.backend, self.geo, self.settings, self.order = backend, geo, settings, order
        self.sun_dirs, self.bias, self.bounds, self.progress = sun_dirs, bias, bounds, progress
        self.texel_bounds = bounds        # the Sobol batches of texel samples (``settings.texel_samples``)
        self.sun_discs = np.zeros((len(sun_dirs), 2))
        self.lamps = []           # local lamps (``lamps.LocalLamp``): one column each after the suns'
        self.chunk_elements = max(1, settings.chunk_rays // max(1, bounds[0][1] - bounds[0][0]))
        self.need_hits = settings.mode == 'INTERREFLECTED'
        t_unshadowed = float(np.linalg.norm(sh.cosine_lobe(np.array([[0.0, 0.0, 1.0]]), order))) * INV_PI
        self.tolerance = settings.tolerance * t_unshadowed
        self.entries = []
        self.counts = []          # rays cast per element, per chunk
        self.back_fraction = {}   # texel samples: {object index: (E,) fraction of each element's rays on back faces}
        self.gather = bounce.gather_entries    # hit rays -> gather entries (lightmap.TexelGather with light maps)
        self.hits = {}            # object index -> (E, 2): occluded rays and rays cast per vertex (denoising)
        self.residual = {}        # object index -> (E, n*n): the occluded part of each vertex's estimate (denoising)
        self.texel_hits = {}      # the same two for texel samples
        self.texel_residual = {}
        self.backend_name = None  # the ray backend that cast (its ``name``), None without rays
        self.world_mis = True     # Cycles light-samples the world (it varies over directions): lune.share

    def bounds_of(self, kind):
        """The Sobol batches elements of sample kind ``kind`` cast."""
        return self.texel_bounds if kind != 'VERTEX' else self.bounds

    def noise_of(self, kind):
        """(hits, residual): the denoising records of the sample sets of ``kind`` ('VERTEX' or 'TEXEL')."""
        return (self.hits, self.residual) if kind == 'VERTEX' else (self.texel_hits, self.texel_residual)


def _weighted(values, weights, starts):
    """sum_s weights_s values_s per element (rows ``starts`` begin each element's samples)."""
    return np.add.reduceat(values * weights[:, None], starts, axis=0)


def _sun_terms(nrm, sun_dirs):
    return np.maximum(nrm @ sun_dirs.T, 0.0) * INV_PI


def unshadowed(smp, order, sun_dirs, lamps=()):
    """The analytic transfer of every element (E, n*n + suns + lamps): no visibility (a Spot's attenuation taken
    toward its centre)."""
    nn, ns = order * order, len(sun_dirs)
    T = np.zeros((smp.element_count, nn + ns + len(lamps)))
    elems = np.flatnonzero(smp.counts)
    if elems.size:
        starts = np.searchsorted(smp.element, elems)
        T[elems, :nn] = _weighted(sh.cosine_lobe(smp.normals, order) * INV_PI, smp.weights, starts)
        if ns:
            T[elems, nn:nn + ns] = _weighted(_sun_terms(smp.normals, sun_dirs), smp.weights, starts)
        for j, lamp in enumerate(lamps):
            U = lamplight.unshadowed(lamp, smp.positions, smp.normals)
            U *= lamplight.attenuation(lamp, lamp.position, smp.positions)
            T[elems, nn + ns + j] = _weighted(U[:, None], smp.weights, starts)[:, 0]
    return T


def shadowed(job, oi, smp, base=None):
    """Shadowed transfer (E, n*n + suns) of object ``oi`` of ``job.geo`` from its samples (a sub-generator yielding
    progress steps); hit rays' gather entries go to ``job.entries``, their rows ``base`` + element (default: the
    object's first vertex in ``job.geo``)."""
    T = np.zeros((smp.element_count, job.order * job.order + len(job.sun_dirs) + len(job.lamps)))
    base = int(job.geo.vertex_offset[oi]) if base is None else int(base)
    hits, residual = job.noise_of(smp.kind)
    hits[oi] = np.zeros((smp.element_count, 2))
    if job.settings.denoise:
        residual[oi] = np.zeros((smp.element_count, job.order * job.order))
    if smp.kind != 'VERTEX':
        job.back_fraction[oi] = np.zeros(smp.element_count)
    elems = np.flatnonzero(smp.counts)
    first = np.concatenate([[0], np.cumsum(smp.counts)])
    per = chunked.size(job.chunk_elements, elems.size)
    starts = range(0, elems.size, per)

    def work(view, i):                 # a chunk (bake.transfer.chunked: in threads, on a view of the job)
        ei = elems[starts[i]:starts[i] + per]
        rows = slice(int(first[ei[0]]), int(first[ei[-1] + 1]))
        yield from _chunk(view, oi, smp, ei, rows, starts[i], T, base)
        view.progress.done += ei.size
    yield from chunked.run(job, work, len(starts))
    return T


def _chunk(job, oi, smp, ei, rows, start, T, base):
    """Estimate elements ``ei`` (valid-element ordinals ``start``..) from their samples ``rows``, into T."""
    geo, order, nn = job.geo, job.order, job.order * job.order
    arr = geo.objects[oi]
    m = ei.size
    pos, nrm = smp.positions[rows], smp.normals[rows]
    origins, contact = raycast.contact_origins(job.backend, geo, oi, pos, nrm, job.bias)
    groups = slice(int(smp.group[rows.start]), int(smp.group[rows.stop - 1]) + 1)
    gfirst = smp.group_first[groups] - rows.start                     # each group's first sample (chunk rows)
    F = sh.tangent_frames(nrm[gfirst]).astype(np.float32)
    texel = smp.kind != 'VERTEX'
    shifts, ang = object_scrambles(job.settings.seed, arr.name + (TEXEL_SEED_SUFFIX if texel else ""), start, m)
    efg = np.searchsorted(smp.group_element[groups], ei)               # each element's first group (chunk)
    acc = _Sums(smp.group_weight[groups], efg, smp.element_groups[ei], order, gfirst, smp.group_size[groups])
    acc.faces = _face_planes(smp.face[rows], nrm) if smp.face is not None else None
    acc.normals = nrm
    lune_T = _lunes(job, acc, nrm, gfirst, smp.group_size[groups]) if acc.faces is not None else 0.0
    acc.contact = contact if smp.face is not None else None
    acc.touch = contact if contact.any() else None                      # their rays: rays.cast_near
    acc.back = np.zeros((m, 2), dtype=np.int64) if texel else None      # back-face hits: all, near
    acc.reach = NEAR_BACK_TEXELS * smp.texel_size[rows] if texel and smp.texel_size is not None else None
    yield from _cast_batches(job, job.bounds_of(smp.kind), base, ei, origins, F, shifts, ang, acc,
                             f"{arr.name}: {start + m:,} {'texels' if texel else 'vertices'}")
    if texel:
        job.back_fraction[oi][ei] = _inside_fraction(acc)
    hits, residual = job.noise_of(smp.kind)
    hits[oi][ei] = np.stack([acc.hit, acc.cnt], axis=1)
    lobe = sh.cosine_lobe(nrm[gfirst], order) * INV_PI
    if acc.faces is not None:
        lobe = lobe - _lune_part(acc, lune_T)
    T[ei, :nn] = _weighted(lobe - acc.occ / np.maximum(acc.n, 1)[:, None], acc.weights(), efg)
    if oi in residual:
        residual[oi][ei] = acc.estimate(np.arange(m))
    job.counts.append(acc.cnt)
    if len(job.sun_dirs) or job.lamps:
        local = np.searchsorted(smp.element[rows], ei)
        seed = (arr.name + (TEXEL_SEED_SUFFIX if texel else ""), rows)
        cols = [_sun_visibility(job, origins, nrm, smp, seed, acc), _lamp_light(job, origins, nrm, smp, seed, acc)]
        T[ei, nn:] = _weighted(np.concatenate(cols, axis=1), smp.weights[rows], local)
        yield job.progress.fraction(m), f"{arr.name}: sun and lamp visibility", job.progress.rays


def _lunes(job, acc, nrm, gfirst, gsize):
    """(groups, n*n) the part Cycles drops of the light from below the samples' faces (:mod:`.lune`), averaged over
    each group's samples (its rays visit them in turn); marks the samples with a lune in ``acc.lune``."""
    fn = acc.faces[2]
    acc.lune = lune.tilt_cosines(nrm, fn) <= np.cos(lune.MIN_TILT)
    out = np.zeros((len(nrm), job.order * job.order))
    rows = np.flatnonzero(acc.lune)
    if rows.size:
        out[rows] = lune.dropped(nrm[rows], fn[rows], job.order, job.world_mis)
    return np.add.reduceat(out, gfirst, axis=0) / gsize[:, None]


class _Sums:
    """Per-direction-group accumulators of a chunk: ``occ`` (groups, n*n) sums of y over occluded rays, ``n`` rays
    per group, ``cnt`` rays per element; ``w`` the groups' weights, ``local`` each element's first group, ``k`` its
    groups, ``first`` / ``size`` each group's first sample (chunk rows) and sample count."""

    def __init__(self, w, local, k, order, first, size):
        self.w, self.local, self.k, self.first, self.size = w, local, k, first, size
        self.occ = np.zeros((len(w), order * order))
        self.n = np.zeros(len(w), dtype=np.int64)
        self.cnt = np.zeros(len(local), dtype=np.int64)
        self.back = None          # texels: (elements, 2) rays that hit the back of a face: any, and near one
        self.reach = None         # texels: (rows,) the distance within which a back face counts as near
        self.hit = np.zeros(len(local), dtype=np.int64)          # occluded rays per element
        self.faces = None         # corner samples: their own triangles' planes (_face_planes)
        self.normals = None       # (rows, 3) the samples' shading normals
        self.lune = None          # (rows,) corner samples whose light from below their face is taken out (.lune)
        self.lune_w = np.zeros(len(w))            # per group: the weight of its rays in the lunes, all and visible
        self.lune_vis = np.zeros(len(w))

    def weights(self):
        """The groups' weights renormalized over those that cast rays (all of them once N_e >= groups)."""
        w = np.where(self.n > 0, self.w, 0.0)
        tot = np.add.reduceat(w, self.local)
        return w / np.repeat(np.where(tot > 0, tot, 1.0), self.k)

    def estimate(self, elements):
        """The occluded part sum_g w_g occ_g / n_g of ``elements`` (indices into the chunk)."""
        per = self.occ / np.maximum(self.n, 1)[:, None]
        return _weighted(per, self.weights(), self.local)[elements]

    def ray_samples(self, pick, active, a, b):
        """The sample (chunk row) of each ray: its group's samples in turn (ray j is the group's ray j // k)."""
        i = np.arange(a, b)[None, :] // self.k[active, None]
        return self.first[pick] + i % self.size[pick]


def _face_planes(face, nrm):
    """(corners (N, 3, 3), winding normals (N, 3), unit normals oriented like the shading normals (N, 3)) of the
    samples' own triangles (zero normals where degenerate or missing)."""
    face = np.nan_to_num(face)
    m = np.cross(face[:, 1] - face[:, 0], face[:, 2] - face[:, 0])
    ln = np.linalg.norm(m, axis=1)
    sign = np.where(np.einsum("ij,ij->i", m, nrm) < 0, -1.0, 1.0)
    return face, m, m * (sign / np.where(ln > 0, ln, 1.0))[:, None]


def _own_face(planes, rs, o, d):
    """The rays that would hit their own sample's triangle first (a smooth normal tilted from the face sends some
    rays below the face plane: from the vertex itself, where Cycles samples, they leave past the face; from a
    point inside the face they would hit it), to be counted as misses. ``rs`` sample of each ray, o (R, 3), d (3, R)."""
    face, m, fn = planes
    dn = np.einsum("jr,rj->r", d, fn[rs])
    below = np.flatnonzero(dn < 0)
    if not below.size:
        return below
    s, ob, db = rs[below], o[below], d[:, below].T.astype(np.float64)
    F, mb = face[s], m[s]
    t = np.einsum("rj,rj->r", F[:, 0] - ob, fn[s]) / dn[below]
    q = ob + t[:, None] * db
    inside = t > 0
    for i in range(3):
        a, b = F[:, i], F[:, (i + 1) % 3]
        inside &= np.einsum("rj,rj->r", np.cross(b - a, q - a), mb) >= 0
    return below[inside]


def _lune_rays(acc, d, rows, hit, rs, groups, world_mis):
    """Count the rays ``rows`` in the samples' lunes (d (3, R), ``hit`` each ray occluded, ``rs`` its sample) into
    their groups' weights of the lune, all and visible ((1 - the share Cycles keeps) each): :func:`_lune_part`."""
    if not rows.size:
        return
    w = 1.0 - lune.share(np.einsum("jr,rj->r", d[:, rows].astype(np.float64), acc.normals[rs[rows]]), world_mis)
    np.add.at(acc.lune_w, groups[rows], w)
    np.add.at(acc.lune_vis, groups[rows], np.where(hit[rows], 0.0, w))


def _lune_part(acc, lune_T):
    """(groups, n*n) what Cycles drops of the light from below the faces: each group's whole lune (``lune_T``) times
    the visible share of its rays there (1 where none went there), at most what the group sees at all (the DC term
    stays >= 0)."""
    vis = np.where(acc.lune_w > 0, acc.lune_vis / np.where(acc.lune_w > 0, acc.lune_w, 1.0), 1.0)
    seen = lune_T[:, 0] > 0
    room = 1.0 / (2.0 * np.sqrt(np.pi)) - acc.occ[:, 0] / np.maximum(acc.n, 1)        # y00 - occluded DC
    cap = np.where(seen, np.maximum(room, 0.0) / np.where(seen, lune_T[:, 0], 1.0), 1.0)
    return lune_T * np.minimum(vis, cap)[:, None]


def _add_hits(acc, dirs, hitmask, pick, order):
    """Add each occluded ray's y(w) to its group's sum (rows of ``sh.row_sums`` = the groups of the batch)."""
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


def _back_faces(job, tri, dist, o, d, reach, near=None):
    """(R, 2) whether each ray (o (R, 3), d (3, R)) hits the back of a face, and whether it does within ``reach``
    (R,), from the hits ``tri``, ``dist`` of a cast (re-cast for the hit triangles when the cast only tested
    visibility)."""
    h = np.flatnonzero(tri >= 0)
    back = np.zeros((len(tri), 2), dtype=bool)
    if not h.size:
        return back
    if job.need_hits:
        th, dh = tri[h], dist[h]
    else:
        th, dh = raycast.cast_near(job.backend, o[h], np.ascontiguousarray(d[:, h])[:, :, None], True,
                                   None if near is None else near[h])
    got = th >= 0                      # (a hit at distance ~0 may not repeat: counted as front-facing)
    hg = h[got]
    back[hg, 0] = np.einsum("ji,ij->i", d[:, hg].astype(np.float64), job.geo.tri_normals[th[got]]) > 0
    back[hg, 1] = back[hg, 0] & (dh[got] < reach[hg])
    return back


def _inside_fraction(acc):
    """(elements,) how far each texel sample looks like it starts inside other geometry: the fraction of its rays
    that hit a back face near it (within ``NEAR_BACK_TEXELS`` texels: the ground under a wall), or, for a sample
    none of whose rays escaped (enclosed: the ground inside a closed box), of all its back-face hits. A one-sided
    plane seen from behind at a distance (a roof from below, a panel with a window) counts for neither: Cycles
    takes its back for an occluder like any other."""
    cnt = np.maximum(acc.cnt, 1)
    enclosed = acc.hit >= acc.cnt
    return np.maximum(acc.back[:, 1], np.where(enclosed, acc.back[:, 0], 0)) / cnt


def _cast_batches(job, bounds, base, ei, origins, F, shifts, ang, acc, msg):
    """Cast the adaptive batches ``bounds`` of elements ``ei`` (gather rows ``base`` + element) into the sums
    ``acc``."""
    m, order, prog = ei.size, job.order, job.progress
    prev, calm, active = None, np.zeros(m, dtype=bool), np.arange(m)
    recs = []
    nb = len(bounds)
    for bi, (a, b) in enumerate(bounds):
        if not active.size:
            break
        L = b - a
        dirs, pick = split_directions(F, shifts[active], ang[active], acc.local[active], acc.k[active], a, b)

        def progress(r, _base=prog.rays, _bi=bi):
            return prog.fraction(m * (_bi + 1) / nb), msg, _base + r

        rs = acc.ray_samples(pick, active, a, b).ravel()
        o = origins[rs]
        near = acc.touch[rs] if acc.touch is not None else None
        tri, dist = yield from raycast.cast_pieces(job.backend, o, dirs.reshape(3, -1, 1), job.need_hits,
                                                   job.settings.chunk_rays, progress, near)
        if acc.faces is not None:
            tri[_own_face(acc.faces, rs, o, dirs.reshape(3, -1))] = -1
        prog.rays += active.size * L
        acc.cnt[active] += L
        acc.n += np.bincount(pick.ravel(), minlength=len(acc.n))
        hitmask = (tri >= 0).reshape(active.size, L)
        if acc.back is not None:
            reach = acc.reach[rs] if acc.reach is not None else np.full(rs.size, np.inf)
            back = _back_faces(job, tri, dist, o, dirs.reshape(3, -1), reach, near)
            acc.back[active] += back.reshape(active.size, L, 2).sum(axis=1)
        if acc.contact is not None and acc.contact.any():
            hitmask |= acc.contact[rs].reshape(active.size, L)      # touching another surface: occluded
        acc.hit[active] += hitmask.sum(axis=1)
        below = lune.below(dirs.reshape(3, -1), acc.faces[2][rs]) if acc.faces is not None else None
        if below is not None and below.any():
            _lune_rays(acc, dirs.reshape(3, -1), np.flatnonzero(below & acc.lune[rs]), hitmask.ravel(), rs,
                       pick.ravel(), job.world_mis)
        if hitmask.any():
            _add_hits(acc, dirs, hitmask, pick, order)
            if job.need_hits:           # (below the face: no bounced light, as Cycles' BSDF samples there)
                hit = np.flatnonzero(hitmask.ravel() & (tri >= 0) & (True if below is None else ~below))
                recs.append((active[hit // L], pick.ravel()[hit], o[hit], dirs.reshape(3, -1)[:, hit].T, tri[hit],
                             dist[hit]))
        if nb > 1:
            active, prev = _still_active(job, bi, active, acc, hitmask, prev, calm)
        yield prog.fraction(m * (bi + 1) / nb), msg, prog.rays
    if recs:
        r = np.concatenate([h[0] for h in recs])
        s = np.concatenate([h[1] for h in recs])
        rays_per_weight = acc.n[s] / acc.weights()[s]          # a hit ray of group g weighs w_g / n_g
        job.entries.append(job.gather(job.geo, base + ei[r], *(np.concatenate([h[j] for h in recs])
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


def _sun_visibility(job, origins, nrm, smp, seed, acc):
    """Sun transfer (rows, suns) of the chunk's samples: V max(n . d, 0) / pi, V the fraction of a facing sample's
    sun rays that escape (own-face hits do not count; samples touching another surface are in its shadow).
    ``seed``: (the scrambles' name, the chunk's rows of ``smp``)."""
    terms = _sun_terms(nrm, job.sun_dirs)
    name, rows = seed
    fp = None if smp.footprint is None else [a[rows] for a in smp.footprint]
    for s in range(len(job.sun_dirs)):
        lit = np.flatnonzero(terms[:, s] > 0)
        if not lit.size:
            continue
        if job.sun_discs[s, 0] > 0 or fp is not None:
            terms[lit, s] *= _escaped(job, s, lit, origins, fp, _sun_jitter(job, smp, rows, f"{name} sun {s}", lit),
                                      acc)
        else:
            d = np.broadcast_to(job.sun_dirs[s], (lit.size, 3))
            terms[lit[_blocked(job, lit, origins[lit], d, acc)], s] = 0.0
    return terms


class _NoFaces:
    """The shadow rays' accumulator of texel samples (no own-face test, no contact: ``_blocked``); ``touch``: the
    samples on another surface (``raycast.cast_near``)."""
    faces = contact = touch = None


def sun_only(job, oi, smp, name):
    """The split suns' transfer (elements, suns), V max(n.d, 0) / pi as :func:`_sun_visibility` makes it, of texel
    samples ``smp`` of object ``oi`` alone, no SH rays (a sub-generator; scrambles named ``name``): the fine texels
    of ``bake.transfer.sunedges``."""
    out = np.zeros((smp.element_count, len(job.sun_dirs)))
    per = chunked.size(job.chunk_elements, len(smp))
    starts = range(0, len(smp), per)

    def work(view, i):                 # a chunk (bake.transfer.chunked)
        rows = slice(starts[i], min(starts[i] + per, len(smp)))
        origins, contact = raycast.contact_origins(view.backend, view.geo, oi, smp.positions[rows],
                                                   smp.normals[rows], view.bias)
        acc = _NoFaces()
        acc.touch = contact if contact.any() else None
        out[smp.element[rows]] = _sun_visibility(view, origins, smp.normals[rows], smp, (name, rows), acc)
        yield view.progress.fraction(0), f"{name}: {rows.stop:,} of {len(smp):,} fine texels", view.progress.rays
    yield from chunked.run(job, work, len(starts))
    return out


def _sun_jitter(job, smp, rows, name, lit):
    """The sun rays' scrambles of the chunk's samples ``lit``: (footprint shifts (n, 2) uint32 per sample, disc
    shifts (n, 2) uint32 per element, each sample's corner ordinal in its element (n,), its element's samples
    (n,)): an element's samples take consecutive stretches of one sequence over the disc, so its rays together
    stay stratified."""
    elem = smp.element[rows][lit]
    e0 = int(elem.min())
    first = np.searchsorted(smp.element, elem)
    return (object_scrambles(job.settings.seed, f"{name} origin", rows.start, rows.stop - rows.start)[0][lit],
            object_scrambles(job.settings.seed, f"{name} direction", e0, int(elem.max()) - e0 + 1)[0][elem - e0],
            np.arange(rows.start, rows.stop)[lit] - first, smp.counts[elem])


def _blocked(job, rs, o, d, acc, length=None):
    """Which rays from o (R, 3) along d (R, 3) of samples ``rs`` (chunk rows) are blocked (before ``length`` (R,),
    when given)."""
    tri, dist = raycast.cast_near(job.backend, o, np.ascontiguousarray(d.T, dtype=np.float32)[:, :, None],
                                  length is not None, acc.touch[rs] if acc.touch is not None else None)
    if length is not None:
        tri[dist >= length * LAMP_REACH] = -1
    if acc.faces is not None:
        tri[_own_face(acc.faces, rs, o, d.T)] = -1
        tri[acc.contact[rs]] = 0
    job.progress.sun_rays += len(rs)
    return tri >= 0


def _escaped(job, s, lit, origins, fp, jitter, acc):
    """(lit,) the fraction of up to ``SUN_RAYS`` rays toward sun ``s``'s disc that escape (:func:`_shadow_share`
    with every ray weighing the same)."""
    def rays(rs, o, xi):
        d = sh.disc_directions(job.sun_dirs[s], *job.sun_discs[s], xi)
        one = np.ones(len(rs))
        return ~_blocked(job, rs, o, d, acc), one, one
    return _shadow_share(lit, origins, fp, jitter, rays, _batches(fp))


def _batches(fp, single=False):
    """(first, most): the rays per sample of :func:`_shadow_share`'s two batches (a texel's, a vertex corner's, or
    one ray)."""
    if single:
        return 1, 1
    return (SUN_FIRST, SUN_RAYS) if fp is not None else (SUN_FIRST // CORNER_SHARE, SUN_RAYS // CORNER_SHARE)


def _shadow_share(lit, origins, fp, jitter, rays, batches):
    """(lit,) sum w a V / sum w over the shadow rays of samples ``lit`` toward a light: ``rays(rs, o, xi)`` casts
    rays from o (R, 3) of samples rs at points xi (R, 2) of the light's sequence and returns (free (R,), w (R,),
    w a (R,)). Batches (0, first), (first, most) of ``batches``: a sample whose first rays all agree (all free or all
    blocked) keeps their answer (fully lit or shadowed: the penumbra's samples cast the rest); a texel's rays start
    from over its footprint; a vertex's corner samples cast ``CORNER_SHARE`` times fewer each (the vertex averages
    them, one stratified sequence: ``_sun_jitter``). Measured on an 8-degree sun's penumbra against Cycles: per
    texel, 4 rays first, then 16: 1.4x the error of 16 for every texel; 16 for every texel: 1.5x the error of 64.
    Per vertex (4 corners), a share of 1 / 2 / 4: 1.9% / 3.4% / 7.9% (a point sun 49%), and a 73k-vertex shadowed
    bake under sunrise.exr's 0.52-degree sun 1.30x / 1.17x / 1.08x the point sun's time."""
    first, most = batches
    num, den = np.zeros(lit.size), np.zeros(lit.size)
    todo = np.arange(lit.size)
    for a, b in ((0, first), (first, most)):
        if a == b:
            break
        rs = np.repeat(lit[todo], b - a)
        o = origins[rs]
        if fp is not None:
            o = o + _footprint_offsets(fp, lit[todo], jitter[0][todo], a, b).reshape(-1, 3)
        free, w, wa = rays(rs, o, _stretch(jitter, todo, a, b, first, most).reshape(-1, 2))
        free = free.reshape(todo.size, b - a)
        num[todo] += (wa.reshape(todo.size, b - a) * free).sum(axis=1)
        den[todo] += w.reshape(todo.size, b - a).sum(axis=1)
        todo = todo[free.any(axis=1) & ~free.all(axis=1)]
        if not todo.size:
            break
    return num / np.where(den > 0, den, 1.0)


def _stretch(jitter, todo, a, b, first, most):
    """(n, b - a, 2) points a..b-1 of the samples ``todo``'s stretches of their element's R2 sequence (the first
    ``first`` of each sample, then the rest up to ``most``: ``_sun_jitter``)."""
    c, nc = jitter[2][todo, None], jitter[3][todo, None]
    k = (c * first if a == 0 else nc * first + c * (most - first) - first) + np.arange(a, b)[None, :]
    return (jitter[1][todo, None, :] / 2.0 ** 32 + k[:, :, None] * R2) % 1.0


def _lamp_light(job, origins, nrm, smp, seed, acc):
    """Lamp transfer (rows, lamps) of the chunk's samples: U S (``bake.transfer.lamplight``), the shadow term S from rays
    toward points over the lamp as the sun's disc is sampled (``_shadow_share``); a radius-0 Point or Spot at a
    vertex: one ray."""
    out = np.zeros((len(origins), len(job.lamps)))
    name, rows = seed
    fp = None if smp.footprint is None else [a[rows] for a in smp.footprint]
    for j, lamp in enumerate(job.lamps):
        U = lamplight.unshadowed(lamp, origins, nrm)
        lit = np.flatnonzero(U > 0)
        if lit.size:
            jitter = _sun_jitter(job, smp, rows, f"{name} lamp {j}", lit)
            out[lit, j] = U[lit] * _lamp_share(job, lamp, lit, origins, nrm, fp, jitter, acc)
    return out


def _lamp_share(job, lamp, lit, origins, nrm, fp, jitter, acc):
    """(lit,) S = sum w a V / sum w over the lamp's points (``lamplight.points``) for the samples ``lit``
    (:func:`_shadow_share`; each ray's point seen from its own origin)."""
    def rays(rs, o, xi):
        d, t, w, att = (x[:, 0] for x in lamplight.points(lamp, o, nrm[rs], xi[:, None, :]))
        free = ~_blocked(job, rs, o, d, acc, t) if lamp.shadow else np.ones(rs.size, dtype=bool)
        return free, w, w * att
    single = fp is None and lamp.radius <= 0 and lamp.kind != 'AREA'
    return _shadow_share(lit, origins, fp, jitter, rays, _batches(fp, single))


def _footprint_offsets(fp, samples, shifts, a, b):
    """(n, b - a, 3) offsets from each texel sample's point to points a..b-1 of a Sobol set over its footprint as
    Cycles' image bake jitters (``integrator_init_from_bake``): a box ``TEXEL_JITTER`` texels wide around the texel
    centre (Blender passes it half of the barycentrics' change per texel), a point outside the sample's triangle
    replaced by another up to ``JITTER_TRIES`` times, then by the centre."""
    bary, steps, corners = (x[samples] for x in fp)
    u = sh.sobol_2d(b, shifts)[:, a:b]                                 # (n, K, 2)
    j = (u - 0.5) * TEXEL_JITTER
    moved = j[..., :1] * steps[:, None, 0, :] + j[..., 1:] * steps[:, None, 1, :]     # barycentric offsets
    e, k = np.nonzero(~((bary[:, None, :] + moved) > 0.0).all(axis=-1))            # outside: retried
    moved[e, k] = 0.0
    u = u[e, k]
    for _ in range(JITTER_TRIES - 1):
        if not e.size:
            break
        u = (u + R2_RETRY) % 1.0
        j = (u - 0.5) * TEXEL_JITTER
        d = j[:, :1] * steps[e, 0, :] + j[:, 1:] * steps[e, 1, :]
        inside = ((bary[e] + d) > 0.0).all(axis=-1)
        moved[e[inside], k[inside]] = d[inside]
        e, k, u = e[~inside], k[~inside], u[~inside]
    return np.einsum("nkc,ncj->nkj", moved, corners)

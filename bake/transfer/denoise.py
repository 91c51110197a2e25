# SPDX-License-Identifier: GPL-3.0-or-later
"""Denoising the Monte Carlo part of vertex transfer over each vertex's neighbours (edge- and noise-aware).

The shadowed estimator is a control variate: T_v = U_v - R_v, with U_v the exact unshadowed transfer and R_v the
Monte Carlo estimate of what the occluders take away, (1/N_v) sum over occluded rays of y(w). Only R carries noise.
Its variance, summed over the n*n coefficients, is at most p_v n^2 / (4 pi N_v) (p_v the fraction of occluded rays:
sum_i y_i(w)^2 = n^2 / (4 pi) for every direction w), so the bake knows how noisy each vertex is.

The filter averages R over mesh edges with weights
    w_uv = max(0, n_u . n_v)^NORMAL_POWER * exp(-|R_u - R_v|^2 / (2 KAPPA (s_u^2 + s_v^2)))
(a bilateral filter whose range scale is the estimated noise): neighbours that differ by what noise explains are
averaged; neighbours that differ by more (a real shadow edge, which on a low-poly mesh is every edge of the shadow)
keep their own values. ``ITERATIONS`` passes, the variance halving after each. Vertices with no occluded ray have
R = 0 and no noise; their neighbours may still pull them toward a nearby shadow only by what noise explains.
Split-sun visibility (one exact ray per sample and sun) is not filtered. The result depends only on the whole
object's estimates, so it is independent of step sizes. R comes from the estimators (``estimate.Job.residual``).

Bounced light (INTERREFLECTED, :func:`filter_gathered`). After B bounces T_B(p) = T0(p) + G(p) with
G(p) = (1/N) sum_k f_k, f_k = albedo(q_k) T_{B-1}(q_k) per channel (zero for rays that miss or hit a back face):
G is everything the bounces add (T_{B-1} at the hit points holds the earlier bounces) and a Monte Carlo sum over
the vertex's own rays, with variance Var(f) / N estimated from the same rays: ((1/N) sum_k |f_k|^2 - |G|^2) / N,
summed over channels and columns (SH, suns, emission), where the gather bounds (1/N) sum_k |f_k|^2 by
sum_k albedo^2 sum_c bc_c |T_{B-1}(c)|^2 / N over the hit triangle's corners c (``bounce.bounce_steps``' second
moment; Jensen over the barycentric weights, exact where a ray hits at a vertex). G is filtered with the same
bilateral weights once, in the last bounce (``transfer._bounce_filter``), not in every bounce: the noise of T_{B-1}
at the hit points enters G averaged over the N rays and is shared by neighbouring vertices (they hit the same
surfaces), which no filter over neighbours removes; filtering every bounce measured the same (the closed box of
tests/test_denoise.py, 32 rays, 3 bounces, bounced part against 2,048 rays: plain 12.0%, bounce 0 denoised 9.3%,
and the gathered part too 8.4% either way) at B times the work. Bounce 0's own filter (above) keeps the direct
light and its shadows apart from the smooth bounced light. Measured at the edges of bounced light: a ground beside a
wall black on one side and white on the other keeps the jump between the two vertex columns (a plain neighbour
average keeps 41% of it). The shadowed and the gathered Monte Carlo parts are filtered apart, although per ray
they are anticorrelated (a ray that an occluder blocks also gathers its light), so some of their noise cancelled in
the sum before filtering; filtering their sum would keep that (not done: a joint variance needs the per-ray cross
terms).

Light maps (texels). A texel's neighbours are the texels next to it on the light map's grid (8-neighbourhood:
:func:`grid_edges`) whose sample points lie within ``TEXEL_REACH`` x their grid distance x the texel's world width
of each other (:func:`texel_edges`: texels adjacent in UV but on islands apart in 3D are no neighbours; the crease
weight on normals stays), both valid (a normal, and no more than ``lightmap.BACKFACE_LIMIT`` of their rays on back
faces: invalid texels are filled from their neighbours afterwards and pull none). Shadowed light maps filter R in
bounce 0 as above. Interreflected light maps filter their whole Monte Carlo part G - R at once in the last bounce
(:func:`filter_joint`, variance 3 x the R bound + the G estimate): per ray the two are anticorrelated (a ray that
the wall beside a ground blocks gathers the wall's light), so filtering them apart removed R's noise and left G's
uncancelled (``bench/bench_texel_denoise.py``'s ground beside a white wall, 32 rays: plain 1.97%, apart 1.18%,
jointly 1.12%). Measured with that bench (64 x 64 texels against 2,048 rays; plain -> 8-neighbourhood one pass /
4-neighbourhood one pass / 8-neighbourhood two passes / three):
    ground under a sphere, 32 rays: 2.93% -> 1.50 / 1.80 / 1.05 / 0.92%; 128 rays: 0.90% -> 0.44 / 0.50 / 0.35 / 0.37%
    ground beside a wall, 32 rays:  1.97% -> 1.12 / 1.10 / 1.21 / 1.37%; 128 rays: 0.55% -> 0.62 / 0.40 / 0.92 / 1.13%
    ground under a cover, 32 rays:  2.05% -> 2.11 / 1.40 / 3.04 / 3.63%; 128 rays: 0.59% -> 0.56 / 0.39 / 0.66 / 0.72%
More passes pay on smooth light and lose at contact shadows and sharp edges (the wall's foot, the cover's edge),
where the noise bound (made for independent rays; stratified rays over a planar occluder are far less noisy) lets
the filter pull the edge texels toward their neighbours; on the room two passes were within 0.5 points of one on
every light map. Scaling the bounds by the noise measured between neighbours (a median ratio) was tried and lost
most of the gain (the ground under the sphere, 32 rays: 2.56%). A range scale of 0.1 instead of 0.25: 2.13 / 1.28 /
1.49% at 32 rays.

Measured (bench/bench_scan.py's scan, 35k vertices, sunset, the automatic order 6; relative RMS against Cycles):
64 rays per vertex 2.93% -> 1.90%, 128 rays 2.14% -> 1.73%, 256 rays 1.82% -> 1.67%. KAPPA and ITERATIONS trade
dense meshes against coarse ones where real differences between neighbours are close to the noise: at KAPPA 0.5
with two passes the scan reached 1.82% at 64 rays, but the demo room's ball (a 24 x 12 UV sphere resting on the
floor, interreflected) went from 12.8% to 26.0% against Cycles; at 0.25 with one pass it is at 14.0%, and the room's
other objects are within 0.6 points of the plain bake or better (its evening ceiling 14.8% -> 10.3%).
"""

import math

import numpy as np

from . import parallel

KAPPA = 0.25             # range scale: squared differences up to ~2 KAPPA x the expected noise are averaged
NORMAL_POWER = 4         # neighbours across a crease (normals apart) weigh less
ITERATIONS = 1
GATHER_KAPPA = 0.25      # the same for the gathered (bounced) part
GATHER_ITERATIONS = 1
TEXEL_KAPPA = 0.25       # light maps (texel grids: denser than meshes, fewer rays per area)
TEXEL_ITERATIONS = 1
TEXEL_GATHER_KAPPA = 0.25
TEXEL_GATHER_ITERATIONS = 1
TEXEL_DIAGONALS = True   # texel neighbours: the 8-neighbourhood (False: the 4-neighbourhood)
TEXEL_JOINT = True       # interreflected light maps: filter the whole Monte Carlo part (gathered - occluded) at once
FILTER_CHUNK = 1 << 22   # neighbour values held at once by the filter (memory bound)
TEXEL_REACH = 2.0        # grid neighbours whose sample points lie farther apart (over their grid distance, in texel
                         # widths) are on different surfaces


def edges(triangles):
    """The unique undirected edges (E, 2) of triangles (T, 3)."""
    t = np.asarray(triangles, dtype=np.int64)
    if t.size == 0:
        return np.zeros((0, 2), np.int64)
    e = np.concatenate([t[:, [0, 1]], t[:, [1, 2]], t[:, [2, 0]]])
    e.sort(axis=1)
    e = e[e[:, 0] != e[:, 1]]
    n = np.int64(e.max()) + 1 if e.size else np.int64(1)
    key = np.unique(e[:, 0] * n + e[:, 1])         # as np.unique(e, axis=0), rows in the same order, ~10x faster
    return np.stack([key // n, key % n], axis=1)


def grid_edges(texels, resolution, diagonals=None):
    """The pairs (E, 2) of elements whose texels (flat indices j R + i, element k at ``texels[k]``) are neighbours
    on the R x R grid: right and up, and with ``diagonals`` (None: ``TEXEL_DIAGONALS``) both diagonals; each pair
    once."""
    R = int(resolution)
    diagonals = TEXEL_DIAGONALS if diagonals is None else diagonals
    texels = np.asarray(texels, dtype=np.int64)
    lut = np.full(R * R, -1, dtype=np.int64)
    lut[texels] = np.arange(len(texels))
    i, j = texels % R, texels // R
    steps = ((1, 0), (0, 1), (1, 1), (-1, 1)) if diagonals else ((1, 0), (0, 1))
    out = []
    for di, dj in steps:
        ii, jj = i + di, j + dj
        inside = (ii >= 0) & (ii < R) & (jj < R)
        nb = np.where(inside, lut[np.where(inside, jj * R + ii, 0)], -1)
        k = np.flatnonzero(nb >= 0)
        out.append(np.stack([k, nb[k]], axis=1))
    return np.concatenate(out) if out else np.zeros((0, 2), np.int64)


def texel_edges(texels, resolution, positions, sizes, usable, diagonals=None, reach=None):
    """The texel pairs (E, 2) the light-map filter averages over: grid neighbours (:func:`grid_edges`) on the same
    surface, whose sample points (``positions`` (N, 3)) lie within ``reach`` (None: ``TEXEL_REACH``) x their grid
    distance x the larger texel width (``sizes`` (N,), m) of each other (texels adjacent in UV but on islands apart in 3D are no
    neighbours), both ``usable`` (N,) bool (valid texels: a normal, and rays that do not start inside geometry)."""
    E = grid_edges(texels, resolution, diagonals)
    reach = TEXEL_REACH if reach is None else reach
    a, b = E[:, 0], E[:, 1]
    T = np.asarray(texels, dtype=np.int64)
    R = int(resolution)
    grid = np.hypot(T[a] % R - T[b] % R, T[a] // R - T[b] // R)
    d = np.linalg.norm(positions[a] - positions[b], axis=1)
    near = d <= reach * grid * np.maximum(sizes[a], sizes[b])
    return E[near & usable[a] & usable[b]]


def noise_variance(hits, rays, nn):
    """Upper bound on the summed variance of each element's occluded estimate R: p n^2 / (4 pi N)."""
    rays = np.asarray(rays, dtype=np.float64)
    p = np.where(rays > 0, hits / np.maximum(rays, 1.0), 0.0)
    return p * nn / (4.0 * math.pi) / np.maximum(rays, 1.0)


def _pieces(starts, n, size):
    """(s, e, i0, i1): ranges [s, e) of the ``n`` sorted pairs of about ``size`` pairs each, cut where an element's
    pairs begin (``starts``), and the range [i0, i1) of ``starts`` in each."""
    i = np.unique(np.minimum(np.searchsorted(starts, np.arange(size, n, size)), len(starts)))
    i = np.concatenate([[0], i[(i > 0) & (i < len(starts))], [len(starts)]])
    bounds = np.append(starts, n)[i]
    return [(int(bounds[k]), int(bounds[k + 1]), int(i[k]), int(i[k + 1])) for k in range(len(i) - 1)]


def filter_residual(R, var, E, normals, iterations=ITERATIONS, kappa=KAPPA):
    """R (V, K) averaged over the edges E with the bilateral weights of the module docstring (float32). Works in
    pieces of about ``FILTER_CHUNK`` values held at once (a 2048 x 2048 light map has 16 million neighbour pairs),
    the pieces in threads: a piece's weights are its edges' own, its sums its vertices' own (the pieces are cut where
    a vertex's pairs begin), so the bits are those of one piece at a time."""
    if len(E) == 0 or not np.any(var > 0):
        return R
    a, b = E[:, 0], E[:, 1]
    crease = np.maximum(np.einsum("ij,ij->i", normals[a], normals[b]), 0.0) ** NORMAL_POWER
    # Both directions of every edge, sorted by the vertex they add to: one gather and one reduceat per piece.
    dst, src = np.concatenate([a, b]), np.concatenate([b, a])
    order = np.argsort(dst, kind="stable")
    src, edge = src[order], np.where(order < len(a), order, order - len(a))     # each pair's edge
    starts = np.flatnonzero(np.concatenate(([True], dst[order][1:] != dst[order][:-1])))
    rows = dst[order][starts]
    R = np.asarray(R, dtype=np.float32)
    size = max(1, FILTER_CHUNK // max(1, R.shape[1] * parallel.threads()))
    pieces = _pieces(starts, len(src), size)
    w = np.empty(len(a))
    for _ in range(iterations):
        def weights(s, e):
            D = R[a[s:e]] - R[b[s:e]]
            s2 = var[a[s:e]] + var[b[s:e]]
            d2 = np.einsum("ij,ij->i", D, D)
            w[s:e] = crease[s:e] * np.where(s2 > 0, np.exp(-d2 / np.maximum(2.0 * kappa * s2, 1e-300)), 0.0)
        parallel.map_pieces(weights, len(a), parts=max(parallel.threads(), -(-len(a) // size)))
        acc = R.copy()
        tot = np.ones(len(R), np.float32)

        def sums(piece):
            s, e, i0, i1 = piece
            local, wd = starts[i0:i1] - s, w[edge[s:e]].astype(np.float32)
            acc[rows[i0:i1]] += np.add.reduceat(wd[:, None] * R[src[s:e]], local, axis=0)
            tot[rows[i0:i1]] += np.add.reduceat(wd, local)
        parallel.map_each(sums, pieces)
        R = acc / tot[:, None]
        var = var / 2.0
    return R


def denoise_transfer(T, R, nn, E, normals, hits, rays, iterations=ITERATIONS, kappa=KAPPA):
    """The shadowed transfer T (V, nn + suns) with its Monte Carlo part R (V, nn) filtered over the neighbour pairs E
    (first ``nn`` columns): R the occluded estimate, T = exact unshadowed transfer - R."""
    Rf = filter_residual(R, noise_variance(hits, rays, nn), E, normals, iterations, kappa)
    out = np.array(T, copy=True)
    out[:, :nn] = T[:, :nn] - (Rf - R.astype(np.float32))
    return out


def gathered_variance(G, M, rays):
    """The summed variance (V,) of each vertex's gathered part G (V, 3, K) = (1/N) sum_k f_k over its N rays, from
    the second moment M (V, 3) >= (1/N) sum_k |f_k|^2 per channel: sum over channels of (M - |G|^2) / N."""
    rays = np.asarray(rays, dtype=np.float64)
    spread = np.maximum(M - np.einsum("vck,vck->vc", G, G), 0.0).sum(axis=1)
    return np.where(rays > 0, spread / np.maximum(rays, 1.0), 0.0)


def filter_gathered(G, M, rays, E, normals, iterations=None, kappa=GATHER_KAPPA):
    """The gathered part G (V, 3, K) of one mesh filtered over its edges E (float64); M (V, 3) the gather's second
    moments, ``rays`` each vertex's ray count (``iterations`` None: ``GATHER_ITERATIONS``)."""
    V, C, K = G.shape
    flat = G.reshape(V, C * K)
    its = GATHER_ITERATIONS if iterations is None else iterations
    out = filter_residual(flat, gathered_variance(G, M, rays), E, normals, its, kappa)
    return G if out is flat else out.reshape(V, C, K).astype(np.float64)


def filter_joint(G, M, rays, R, hits, E, normals, iterations, kappa):
    """The gathered part G (V, 3, K) of one light map filtered together with its occluded estimate R (V, n*n): the
    whole Monte Carlo part G - R (per channel, R in the first n*n columns) is filtered over E with the summed noise
    bounds (3 x ``noise_variance`` + ``gathered_variance``), and R is added back, so that X0 + G = U - R + G becomes
    U + filtered(G - R). Returns G's replacement (float64)."""
    V, C, K = G.shape
    nn = R.shape[1]
    S = np.array(G, dtype=np.float64, copy=True)
    S[:, :, :nn] -= R[:, None, :]
    var = C * noise_variance(hits, rays, nn) + gathered_variance(G, M, rays)
    flat = S.reshape(V, C * K)
    out = filter_residual(flat, var, E, normals, iterations, kappa)
    if out is flat:
        return G
    out = out.reshape(V, C, K).astype(np.float64)
    out[:, :, :nn] += R[:, None, :]
    return out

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
Texels are not filtered.

Measured (bench/bench_scan.py's scan, 35k vertices, sunset, the automatic order 6; relative RMS against Cycles):
64 rays per vertex 2.93% -> 1.90%, 128 rays 2.14% -> 1.73%, 256 rays 1.82% -> 1.67%. KAPPA and ITERATIONS trade
dense meshes against coarse ones where real differences between neighbours are close to the noise: at KAPPA 0.5
with two passes the scan reached 1.82% at 64 rays, but the demo room's ball (a 24 x 12 UV sphere resting on the
floor, interreflected) went from 12.8% to 26.0% against Cycles; at 0.25 with one pass it is at 14.0%, and the room's
other objects are within 0.6 points of the plain bake or better (its evening ceiling 14.8% -> 10.3%).
"""

import math

import numpy as np

KAPPA = 0.25             # range scale: squared differences up to ~2 KAPPA x the expected noise are averaged
NORMAL_POWER = 4         # neighbours across a crease (normals apart) weigh less
ITERATIONS = 1
GATHER_KAPPA = 0.25      # the same for the gathered (bounced) part
GATHER_ITERATIONS = 1


def edges(triangles):
    """The unique undirected edges (E, 2) of triangles (T, 3)."""
    t = np.asarray(triangles, dtype=np.int64)
    if t.size == 0:
        return np.zeros((0, 2), np.int64)
    e = np.concatenate([t[:, [0, 1]], t[:, [1, 2]], t[:, [2, 0]]])
    e.sort(axis=1)
    return np.unique(e[e[:, 0] != e[:, 1]], axis=0)


def noise_variance(hits, rays, nn):
    """Upper bound on the summed variance of each element's occluded estimate R: p n^2 / (4 pi N)."""
    rays = np.asarray(rays, dtype=np.float64)
    p = np.where(rays > 0, hits / np.maximum(rays, 1.0), 0.0)
    return p * nn / (4.0 * math.pi) / np.maximum(rays, 1.0)


def filter_residual(R, var, E, normals, iterations=ITERATIONS, kappa=KAPPA):
    """R (V, K) averaged over the edges E with the bilateral weights of the module docstring (float32)."""
    if len(E) == 0 or not np.any(var > 0):
        return R
    a, b = E[:, 0], E[:, 1]
    crease = np.maximum(np.einsum("ij,ij->i", normals[a], normals[b]), 0.0) ** NORMAL_POWER
    # Both directions of every edge, sorted by the vertex they add to: one gather and one reduceat per pass.
    dst, src = np.concatenate([a, b]), np.concatenate([b, a])
    order = np.argsort(dst, kind="stable")
    src = src[order]
    starts = np.flatnonzero(np.concatenate(([True], dst[order][1:] != dst[order][:-1])))
    rows = dst[order][starts]
    R = np.asarray(R, dtype=np.float32)
    for _ in range(iterations):
        D = R[a] - R[b]
        s2 = var[a] + var[b]
        d2 = np.einsum("ij,ij->i", D, D)
        w = crease * np.where(s2 > 0, np.exp(-d2 / np.maximum(2.0 * kappa * s2, 1e-300)), 0.0)
        wd = np.concatenate([w, w])[order].astype(np.float32)
        acc = R.copy()
        acc[rows] += np.add.reduceat(wd[:, None] * R[src], starts, axis=0)
        tot = np.ones(len(R), np.float32)
        tot[rows] += np.add.reduceat(wd, starts)
        R = acc / tot[:, None]
        var = var / 2.0
    return R


def denoise_transfer(T, R, nn, triangles, normals, hits, rays):
    """The shadowed transfer T (V, nn + suns) with its Monte Carlo part R (V, nn) filtered (first ``nn`` columns):
    R the occluded estimate, T = exact unshadowed transfer - R."""
    Rf = filter_residual(R, noise_variance(hits, rays, nn), edges(triangles), normals)
    out = np.array(T, copy=True)
    out[:, :nn] = T[:, :nn] - (Rf - R.astype(np.float32))
    return out


def gathered_variance(G, M, rays):
    """The summed variance (V,) of each vertex's gathered part G (V, 3, K) = (1/N) sum_k f_k over its N rays, from
    the second moment M (V, 3) >= (1/N) sum_k |f_k|^2 per channel: sum over channels of (M - |G|^2) / N."""
    rays = np.asarray(rays, dtype=np.float64)
    spread = np.maximum(M - np.einsum("vck,vck->vc", G, G), 0.0).sum(axis=1)
    return np.where(rays > 0, spread / np.maximum(rays, 1.0), 0.0)


def filter_gathered(G, M, rays, E, normals):
    """The gathered part G (V, 3, K) of one mesh filtered over its edges E (float64); M (V, 3) the gather's second
    moments, ``rays`` each vertex's ray count."""
    V, C, K = G.shape
    flat = G.reshape(V, C * K)
    out = filter_residual(flat, gathered_variance(G, M, rays), E, normals, GATHER_ITERATIONS, GATHER_KAPPA)
    return G if out is flat else out.reshape(V, C, K).astype(np.float64)

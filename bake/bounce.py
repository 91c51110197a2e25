# SPDX-License-Identifier: GPL-3.0-or-later
"""Interreflection: gather entries from the hit rays, then the bounces of Sloan's multi-bounce transfer.

T_b(p) = T0(p) + (1/N_p) sum_{k hits a front face} albedo(q_k) T_{b-1}(q_k): q_k is the hit point, T_{b-1}(q_k) the
barycentric interpolation of the hit triangle's vertex transfer and albedo the hit face's material color. No cosine
factor appears: the rays are cosine-distributed. A ray that hits the **back** of a face is occluded and gathers
nothing (per-vertex transfer describes the front side only).

Emission (``geo.corner_emission``, measured by ``bake.albedo``): the direct emitted lighting of p is
E_0(p) = (1/N_p) sum_{k hits} Le(q_k), the emitted radiance at every hit point, on either side of the face (Cycles'
emission is two-sided). It is one more RGB column of the bounce-0 transfer and bounces like it; it does not depend on
the environment.
"""

import numpy as np

ENTRY_CHUNK = 1 << 15         # gather entries processed at once in a bounce (memory bound)


def segment_sums(rows, values):
    """Sum the rows of ``values`` per run of equal (sorted) ``rows``: (unique rows, sums)."""
    starts = np.flatnonzero(np.concatenate(([True], rows[1:] != rows[:-1])))
    return rows[starts], np.add.reduceat(values, starts, axis=0)


def _barycentric(p, a, b, c):
    """Barycentric coordinates (H, 3) of points p in triangles (a, b, c), clamped to the triangle."""
    v0, v1, v2 = b - a, c - a, p - a
    d00 = np.einsum("ij,ij->i", v0, v0)
    d01 = np.einsum("ij,ij->i", v0, v1)
    d11 = np.einsum("ij,ij->i", v1, v1)
    d20 = np.einsum("ij,ij->i", v2, v0)
    d21 = np.einsum("ij,ij->i", v2, v1)
    den = d00 * d11 - d01 * d01
    den = np.where(np.abs(den) > 0, den, 1.0)
    v = (d11 * d20 - d01 * d21) / den
    w = (d00 * d21 - d01 * d20) / den
    bc = np.stack([1.0 - v - w, v, w], axis=1)
    bc = np.clip(bc, 0.0, 1.0)
    s = bc.sum(axis=1, keepdims=True)
    return np.where(s > 0, bc / np.where(s > 0, s, 1.0), 1.0 / 3.0)


def _hit_points(geo, origins, dirs, tri, dist):
    """(corners (H, 3) global vertex indices, barycentric coordinates (H, 3)) of the hit points."""
    corners = geo.triangles[tri]
    p = origins + dirs * dist[:, None]
    P = geo.positions
    return corners, _barycentric(p, P[corners[:, 0]], P[corners[:, 1]], P[corners[:, 2]])


def _emitted(geo, rows, origins, dirs, tri, dist, S):
    """(rows, direct emitted lighting (R, 3)): sum over each row's hits of Le(hit point) / S (both face sides)."""
    if geo.corner_emission is None or rows.size == 0:
        return np.zeros(0, np.int64), np.zeros((0, 3))
    _corners, bc = _hit_points(geo, origins, dirs, tri, dist)
    le = geo.hit_emission(tri, bc) / S[:, None]
    uniq, inv = np.unique(rows, return_inverse=True)
    return uniq, np.stack([np.bincount(inv, le[:, c], minlength=len(uniq)) for c in range(3)], axis=1)


def gather_entries(geo, rows, origins, dirs, tri, dist, S):
    """Interreflection gather entries for hit rays: (rows, cols, weights (E, 3), squared weights (E, 3)),
    deduplicated and sorted by row, then the direct emission (emit rows, emitted (R, 3)) of :func:`_emitted` (empty
    when nothing emits).

    Entry (p, q, w, w2) means T_b(p) += w * T_{b-1}(q) (per channel): w = albedo(hit point) * barycentric(q) / S,
    where S is the number of rays vertex p cast (a scalar, or one value per hit for adaptive bakes); w2 sums
    albedo^2 * barycentric(q) / S, the weights of the gather's second moment (:func:`bounce_steps`).
    Back-face hits (ray along the face normal) gather nothing.
    """
    S = np.broadcast_to(np.asarray(S, dtype=np.float64), rows.shape)
    emitted = _emitted(geo, rows, origins, dirs, tri, dist, S)
    front = np.einsum("ij,ij->i", dirs, geo.tri_normals[tri]) < 0
    S = S[front]
    rows, origins, dirs, tri, dist = rows[front], origins[front], dirs[front], tri[front], dist[front]
    if rows.size == 0:
        return np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros((0, 3)), np.zeros((0, 3)), *emitted
    corners, bc = _hit_points(geo, origins, dirs, tri, dist)
    hit_albedo = geo.hit_albedo(tri, bc)               # albedo at the hit point (per corner, interpolated)
    valid = geo.valid[corners]
    bc = np.where(valid, bc, 0.0)                      # vertices without a normal carry no transfer
    key = (np.repeat(rows, 3) * np.int64(geo.vertex_count) + corners.ravel())
    w, w2, uniq = entry_weights(key, np.repeat(hit_albedo, 3, axis=0), (bc / S[:, None]).ravel())
    return uniq // geo.vertex_count, uniq % geo.vertex_count, w, w2, *emitted


def entry_weights(key, albedo, share):
    """(w (E, 3), w2 (E, 3), unique keys (E,)): sums of albedo * share and albedo^2 * share per unique key."""
    uniq, inv = np.unique(key, return_inverse=True)
    a = albedo * share[:, None]
    w = np.stack([np.bincount(inv, a[:, c], minlength=len(uniq)) for c in range(3)], axis=1)
    w2 = np.stack([np.bincount(inv, a[:, c] * albedo[:, c], minlength=len(uniq)) for c in range(3)], axis=1)
    return w, w2, uniq


def direct_emission(entries, vertex_count):
    """The direct emitted lighting (V, 3) of every scene vertex from the :func:`gather_entries` results."""
    E = np.zeros((vertex_count, 3))
    for e in entries:
        np.add.at(E, e[4], e[5])
    return E


def bounce_steps(Tall0, entries, bounces, smooth=None):
    """The bounces over every scene vertex (a generator yielding ``(b, bounces)`` after bounce b): Tall0 (V, K)
    bounce-0 transfer, or (V, 3, K) per channel (an emission column), ``entries`` the list of :func:`gather_entries`
    results. Returns X (V, 3, K).

    ``smooth(b, G, M)``, if given, replaces bounce b's gathered part G (V, 3, K) before it is added (X_b = X0 + G):
    M (V, 3) is its second moment per channel, sum over entries of w2 |X_{b-1}(q)|^2 (over the K columns), an upper
    bound (Jensen, over the barycentric weights) on (1/S) sum_k |albedo(q_k) T_{b-1}(q_k)|^2 over each row's rays."""
    rows = np.concatenate([e[0] for e in entries]) if entries else np.zeros(0, np.int64)
    cols = np.concatenate([e[1] for e in entries]) if entries else np.zeros(0, np.int64)
    w = np.concatenate([e[2] for e in entries]) if entries else np.zeros((0, 3))
    w2 = np.concatenate([e[3] for e in entries]) if entries else np.zeros((0, 3))
    X0 = Tall0 if Tall0.ndim == 3 else Tall0[:, None, :]
    V, K = X0.shape[0], X0.shape[2]
    X = X0
    for b in range(bounces):
        G, M = np.zeros((V, 3, K)), np.zeros((V, 3))
        X2 = np.einsum("vck,vck->vc", X, X) if smooth is not None else None
        for s in range(0, len(rows), ENTRY_CHUNK):
            r, c, ww = rows[s:s + ENTRY_CHUNK], cols[s:s + ENTRY_CHUNK], w[s:s + ENTRY_CHUNK]
            u_rows, sums = segment_sums(r, ww[:, :, None] * X[c])
            G[u_rows] += sums
            if X2 is not None:
                u_rows, m = segment_sums(r, w2[s:s + ENTRY_CHUNK] * X2[c])
                M[u_rows] += m
        X = X0 + (smooth(b + 1, G, M) if smooth is not None else G)
        yield b + 1, bounces
    return np.broadcast_to(X, (V, 3, K))

# SPDX-License-Identifier: GPL-3.0-or-later
"""Interreflection: gather entries from the hit rays, then the bounces of Sloan's multi-bounce transfer.

T_b(p) = T0(p) + (1/N_p) sum_{k hits a front face} albedo(q_k) T_{b-1}(q_k): q_k is the hit point, T_{b-1}(q_k) the
barycentric interpolation of the hit triangle's vertex transfer and albedo the hit face's material color. No cosine
factor appears: the rays are cosine-distributed. A ray that hits the **back** of a face is occluded and gathers
nothing (per-vertex transfer describes the front side only).

Emission (``geo.corner_emission``, measured by ``bake.scene.albedo``): the direct emitted lighting of p is
E_0(p) = (1/N_p) sum_{k hits} Le(q_k), the emitted radiance at every hit point, on either side of the face (Cycles'
emission is two-sided). It is one more RGB column of the bounce-0 transfer and bounces like it; it does not depend on
the environment.
"""


import numpy as np

from . import parallel, sungrad

ENTRY_CHUNK = 1 << 15         # gather entries processed at once in a bounce (memory bound)
KEY_PIECE = 1 << 18           # gather entries summed per key at once before summing the pieces (coarse_system)
FAST_CHUNK = 1 << 13          # the same for the gathers of patched bounces (float32, in cache)
DENSE_NODES = 6000            # patches' systems of at most this many nodes in use run dense (float32, 3 x n^2)
DENSE_BLOCK = 64              # node rows of the dense system summed at once (:func:`dense_system`)
ROW_BATCH = 64                # rows gathered at once by the dense last bounce (:func:`_gather_rows`)


def _barycentric(geo, tri, p):
    """Barycentric coordinates (H, 3) of points p in triangles ``tri``, clamped to the triangle (from each
    triangle's :meth:`SceneGeometry.barycentric_frames`: two dot products per hit)."""
    a0, M = geo.barycentric_frames()
    q = p - a0.take(tri, axis=0)
    m = M.take(tri, axis=0)
    bc = np.empty((len(q), 3))
    bc[:, 1] = m[:, 0, 0] * q[:, 0] + m[:, 0, 1] * q[:, 1] + m[:, 0, 2] * q[:, 2]
    bc[:, 2] = m[:, 1, 0] * q[:, 0] + m[:, 1, 1] * q[:, 1] + m[:, 1, 2] * q[:, 2]
    bc[:, 0] = 1.0 - bc[:, 1] - bc[:, 2]
    np.clip(bc, 0.0, 1.0, out=bc)
    s = (bc[:, 0] + bc[:, 1] + bc[:, 2])[:, None]        # (a 3-wide axis=1 sum costs several times this)
    return np.where(s > 0, bc / np.where(s > 0, s, 1.0), 1.0 / 3.0)


def _hit_points(geo, origins, dirs, tri, dist):
    """(corners (H, 3) global vertex indices, barycentric coordinates (H, 3)) of the hit points."""
    return geo.triangles.take(tri, axis=0), _barycentric(geo, tri, origins + dirs * dist[:, None])


def _emitted(geo, rows, origins, dirs, tri, dist, S):
    """(rows, direct emitted lighting (R, 3)): sum over each row's hits of Le(hit point) / S (both face sides)."""
    if geo.corner_emission is None or rows.size == 0:
        return np.zeros(0, np.int64), np.zeros((0, 3))
    _corners, bc = _hit_points(geo, origins, dirs, tri, dist)
    le = geo.hit_emission(tri, bc) / S[:, None]
    uniq, inv = np.unique(rows, return_inverse=True)
    return uniq, np.stack([np.bincount(inv, le[:, c], minlength=len(uniq)) for c in range(3)], axis=1)


def gather_entries(geo, rows, origins, dirs, tri, dist, S, reflect=None, directional=None):
    """Interreflection gather entries for hit rays: (rows, cols, weights (E, 3), squared weights (E, 3)),
    deduplicated and sorted by row, then the direct emission (emit rows, emitted (R, 3)) of :func:`_emitted` (empty
    when nothing emits), then the glossy layers' sun reflection entries (``reflect``, a
    ``glossy_bounce.SunReflection``: its ``entries``; None without one), then with ``directional`` ((rows,) bool)
    those rows' directional entries (``sungrad.toward``, one per hit corner, not deduplicated, and the glossy
    reflection entries' ray directions: the sun gradients' inputs, as ``lightmap.TexelGather`` makes them).

    Entry (p, q, w, w2) means T_b(p) += w * T_{b-1}(q) (per channel): w = albedo(hit point) * barycentric(q) / S,
    where S is the number of rays vertex p cast (a scalar, or one value per hit for adaptive bakes); w2 sums
    albedo^2 * barycentric(q) / S, the weights of the gather's second moment (:func:`bounce_steps`).
    Back-face hits (ray along the face normal) gather nothing.
    """
    S = np.broadcast_to(np.asarray(S, dtype=np.float64), rows.shape)
    emitted = _emitted(geo, rows, origins, dirs, tri, dist, S)
    front = np.einsum("ij,ij->i", dirs, geo.tri_normals.take(tri, axis=0)) < 0
    S = S[front]
    rows, origins, dirs, tri, dist = rows[front], origins[front], dirs[front], tri[front], dist[front]
    toward = () if directional is None else (None,)
    if rows.size == 0:
        return np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros((0, 3)), np.zeros((0, 3)), *emitted, None, \
            *toward
    corners, bc = _hit_points(geo, origins, dirs, tri, dist)
    valid = geo.valid.take(corners)
    shares = np.where(valid, bc, 0.0) / S[:, None]     # vertices without a normal carry no transfer
    if reflect is None:
        hit_albedo, glossy = geo.hit_albedo(tri, bc), None     # albedo at the hit point (per corner, interpolated)
    else:
        hit_albedo, Ag, r = reflect.hits(tri, bc, corners, dirs)
        glossy = reflect.entries(rows, corners, shares, Ag, r)
    key = (np.repeat(rows, 3) * np.int64(geo.vertex_count) + corners.ravel())
    w, w2, uniq = entry_weights(key, np.repeat(hit_albedo, 3, axis=0), shares.ravel())
    if directional is not None:
        toward = (_toward(rows, corners, shares, hit_albedo, dirs, directional) +
                  (None if glossy is None else dirs[reflect.kept(Ag)].astype(np.float32),),)
    return uniq // geo.vertex_count, uniq % geo.vertex_count, w, w2, *emitted, glossy, *toward


def _toward(rows, corners, shares, albedo, dirs, wanted):
    """``sungrad.toward`` of a vertex gather's hits (one entry per corner with a share, in the hits' order)."""
    keep = np.flatnonzero((shares > 0).ravel())
    h = keep // 3
    w = albedo.astype(np.float32).take(h, axis=0) * shares.ravel()[keep, None].astype(np.float32)
    return sungrad.toward(rows.take(h), corners.ravel()[keep], w, dirs.take(h, axis=0), wanted)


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


def _gather(rows, cols, w, X, w2=None, X2=None, dtype=np.float64, chunk=ENTRY_CHUNK, patches=None):
    """(G (V, 3, K), M (V, 3) or None): G[p] = sum over p's entries of w * X[q] (per channel), and with ``w2`` the
    second moment M[p] = sum of w2 * X2[q]. X (V, C, K) with C 1 or 3; each row's entries contiguous. The products
    and their sums per piece of ``chunk`` entries in ``dtype``, the totals in float64. ``patches`` (nodes (V,),
    Gc (P, 3, K)): gather X + Gc[nodes] instead (Gc read per entry from the small patch array)."""
    V, C, K = X.shape
    Xt = [np.ascontiguousarray(X[:, c, :], dtype=dtype) for c in range(C)]
    wt = np.ascontiguousarray(w.T, dtype=dtype)
    if patches is not None:
        nodes, Gc = patches
        Gt = [np.ascontiguousarray(Gc[:, c, :], dtype=dtype) for c in range(3)]
    G = np.zeros((3, V, K))
    M = np.zeros((V, 3)) if w2 is not None else None
    for s in range(0, len(rows), chunk):
        r, c = rows[s:s + chunk], cols[s:s + chunk]
        starts = np.flatnonzero(np.concatenate(([True], r[1:] != r[:-1])))
        u = r[starts]
        x = Xt[0].take(c, axis=0) if C == 1 else None                  # one gather for the three channels
        n = nodes[c] if patches is not None else None
        for ch in range(3):
            xc = x if x is not None else Xt[ch].take(c, axis=0)
            if n is not None:
                v = Gt[ch].take(n, axis=0)
                v += xc
                v *= wt[ch, s:s + chunk, None]
            else:
                v = xc * wt[ch, s:s + chunk, None]
            G[ch, u] += np.add.reduceat(v, starts, axis=0)
        if M is not None:
            M[u] += np.add.reduceat(w2[s:s + chunk] * X2.take(c, axis=0), starts, axis=0)
    return G.transpose(1, 0, 2), M


def coarse_system(rows, cols, w, nodes):
    """The gather restricted to ``nodes`` (V,) (a node id per row: a patch of surface): (node rows, node cols,
    weights (C, 3)) of C = R W Q, sorted by node row, and R as weights (V, 3). Q is the prolongation (a row takes
    its node's value) and R the mean over the node's rows weighted, per channel, by how much the gather reads each
    (W's column sums), so that W Q R X and W X gather the same total over all rows."""
    M = int(nodes.max()) + 1 if nodes.size else 0
    share = _share(cols, w, nodes, M)
    uniq, cw = _sum_by_key(nodes[rows] * np.int64(M) + nodes[cols], w * share[rows])
    return uniq // M, uniq % M, cw, share


def _share(cols, w, nodes, M):
    """R's weights (V, 3) of :func:`coarse_system`: per channel, how much the gather reads each row over what it
    reads of the row's node."""
    V = len(nodes)
    read = np.stack([np.bincount(cols, w[:, c], minlength=V) for c in range(3)], axis=1)
    total = np.stack([np.bincount(nodes, read[:, c], minlength=M) for c in range(3)], axis=1)[nodes]
    return read / np.where(total > 0, total, 1.0)


def used_nodes(rows, cols, nodes):
    """(node in use of every row (V,) int64, 0..U-1 in node order, -1 for a node not in use; U): a node is in use
    when one of its rows has entries or is read by one."""
    V = len(nodes)
    on = np.zeros(int(nodes.max()) + 1 if V else 0, dtype=bool)
    on[nodes[(np.bincount(rows, minlength=V) > 0) | (np.bincount(cols, minlength=V) > 0)]] = True
    index = np.cumsum(on) - 1
    return np.where(on[nodes], index[nodes], -1), int(np.count_nonzero(on))


def dense_system(rows, cols, w, nodes, used, U):
    """:func:`coarse_system`'s C = R W Q as dense matrices over the U nodes in use (``used``, of
    :func:`used_nodes`): (C (3, U, U) float32, per channel C[c][node row, node col], and R's weights (V, 3)).
    The sums per matrix element in float64, over the entries in their order, per block of DENSE_BLOCK node rows
    (the blocks in threads: each a small bincount, where one over all U * U elements made fresh memory that two
    threads' scattered first writes made the kernel's slowest work: 1.5 s of the room's bake for 0.3 s of sums)."""
    share = _share(cols, w, nodes, int(nodes.max()) + 1)
    r, c = used[rows], used[cols]
    order = np.argsort(r.astype(np.int16 if U <= 1 << 15 else np.int64), kind="stable")
    starts = np.searchsorted(r[order], np.arange(0, U + DENSE_BLOCK, DENSE_BLOCK))
    C = np.empty((3, U, U), dtype=np.float32)

    def blocks(i, j):                         # node rows DENSE_BLOCK * i ..., in threads (bake.transfer.parallel)
        for b in range(i, j):
            a, n = b * DENSE_BLOCK, min(DENSE_BLOCK, U - b * DENSE_BLOCK)
            e = order[starts[b]:starts[b + 1]]
            key, sh_ = (r[e] - a) * np.int64(U) + c[e], share[rows[e]]
            for ch in range(3):
                C[ch, a:a + n] = np.bincount(key, w[e, ch] * sh_[:, ch], minlength=n * U).reshape(n, U)
    parallel.map_pieces(blocks, -(-U // DENSE_BLOCK))
    return C, share


def _sum_by_key(key, values):
    """(unique keys (U,), sums of ``values`` (E, C) per key (U, C)): per piece of KEY_PIECE entries first, then over
    the pieces' sums (neighbouring entries share most keys: small sorts, ~2x faster than one sort of all)."""
    def sums(k, v):
        u, inv = np.unique(k, return_inverse=True)
        return u, np.stack([np.bincount(inv.ravel(), v[:, c], minlength=len(u)) for c in range(v.shape[1])], axis=1)
    if len(key) > KEY_PIECE:
        parts = [sums(key[s:s + KEY_PIECE], values[s:s + KEY_PIECE]) for s in range(0, len(key), KEY_PIECE)]
        key, values = np.concatenate([p[0] for p in parts]), np.concatenate([p[1] for p in parts])
    return sums(key, values)


def _restrict(X, nodes, share, M):
    """R X: per channel the weighted mean (``share`` (V, 3)) of X (V, C, K) over each node's rows, (M, 3, K)."""
    out = np.zeros((3, M, X.shape[2]))
    for c in range(3):
        _add_rows(out[c], nodes, X[:, c if X.shape[1] == 3 else 0, :] * share[:, c, None])
    return out.transpose(1, 0, 2)


def _add_rows(out, idx, values):
    """out[idx] += values, summing repeated indices (sorted segment sums: faster than np.add.at)."""
    order = np.argsort(idx, kind="stable")
    i = idx[order]
    starts = np.flatnonzero(np.concatenate(([True], i[1:] != i[:-1])))
    out[i[starts]] += np.add.reduceat(values[order], starts, axis=0)


def bounce_steps(Tall0, entries, bounces, smooth=None, nodes=None, settle=None, extra=None):
    """The bounces over every scene vertex (a generator yielding ``(b, bounces)`` after bounce b): Tall0 (V, K)
    bounce-0 transfer, or (V, 3, K) per channel (an emission column), ``entries`` the list of :func:`gather_entries`
    results (or ``lightmap.TexelGather``'s: each row's entries contiguous, a (row, col) pair may repeat: summed).
    Returns X (V, 3, K).

    ``smooth(b, G, M)``, if given, replaces the last bounce's gathered part G (V, 3, K) before it is added
    (X_b = X0 + G; b the number of bounces): M (V, 3) is its second moment per channel, sum over entries of
    w2 |X_{b-1}(q)|^2 (over the K columns), an upper bound (Jensen, over the barycentric weights) on
    (1/S) sum_k |albedo(q_k) T_{b-1}(q_k)|^2 over each row's rays.

    ``extra`` (V, 3, K) or None: light that reaches the rows after one bounce outside the gather (the glossy
    layers' sun reflection, ``glossy_bounce.sun_light``): X_b = X0 + extra + W X_{b-1}; it is part of the gathered
    part ``smooth`` filters, and bounced further like the rest.

    ``settle`` (a :class:`Settle`), if given, makes ``bounces`` the most: the bounces stop once it judges the light
    still to come under its budget (``settle.bounces`` is then how many ran).

    ``nodes`` (V,) int64 or None (every bounce over the full entries): patches of rows (``lightmap.TexelGather.nodes``:
    blocks of texels; vertices alone). With more than one bounce, bounces 1..B-1 run on the patches' system
    C = R W Q (:func:`coarse_system`) and the last bounce gathers X0 + Q G~_{B-1} over the full entries, once (in
    float32): the light bounced once (W X0) stays per texel, the light bounced two or more times is read per patch.
    Where the bounced light is constant over each patch this is exact; one patch per row is exact. A ``settle``
    judges the patches' bounces there. Up to DENSE_NODES patches in use (and each row's entries in one run), the
    patches' system is dense (:func:`dense_system`) and the last bounce gathers per batch of rows
    (:func:`_gather_rows`); otherwise sparse (:func:`coarse_system`, :func:`_gather`).
    """
    rows, cols, w, w2 = _joined(entries)
    X0 = Tall0 if Tall0.ndim == 3 else Tall0[:, None, :]
    V, K = X0.shape[0], X0.shape[2]
    Xs = X0 if extra is None else X0 + extra                  # the light each bounce starts from
    X, first, fast, dense = X0, 0, {}, None
    if nodes is not None and bounces > 1:
        used, U = used_nodes(rows, cols, nodes)
        if 0 < U <= DENSE_NODES and _one_run_per_row(rows):
            Gu, first = yield from _dense_bounces(Xs, rows, cols, w, nodes, used, U, bounces, settle)
            dense = (used, Gu)
        else:
            Gc, first = yield from _coarse_bounces(Xs, rows, cols, w, nodes, bounces, settle)
            fast = dict(dtype=np.float32, chunk=FAST_CHUNK, patches=(nodes, Gc))
        bounces, X = first + 1, Xs                            # the last bounce, per row
        if settle is not None:
            settle.one_more()
    for b in range(first, bounces):
        X2 = Y = None
        if smooth is not None:
            Y = X + _patches_per_row(dense, fast, nodes) if first else X        # what this bounce gathers
            X2 = np.einsum("vck,vck->vc", Y, Y)
        if dense is not None:
            G, M = _gather_rows(rows, cols, w, X, w2 if X2 is not None else None, X2, *dense, read=Y)
        else:
            G, M = _gather(rows, cols, w, X, w2 if X2 is not None else None, X2, **fast)
        if extra is not None:
            G = G + extra
        last = b + 1 == bounces or (settle is not None and not first and settle.done(b + 1, X, X0 + G))
        X = X0 + (smooth(b + 1, G, M) if smooth is not None and last else G)
        yield b + 1, bounces
        if last:
            break
    if settle is not None:
        settle.bounces = b + 1 if bounces else 0
    return np.broadcast_to(X, (V, 3, K))


def _joined(entries):
    """(rows, cols, w (E, 3), w2 (E, 3)) of every entry list, one after the other (the four in threads: the copies
    of a large bake's entries are most of the time its first touch of that much memory costs)."""
    if not entries:
        return np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros((0, 3)), np.zeros((0, 3))
    return parallel.map_pieces(lambda i, _b: np.concatenate([e[i] for e in entries]), 4, parts=4)


class Settle:
    """The automatic bounce count: bounce b's change of the transfer, Delta_b, over the rows (RMS per channel, in
    the columns that carry the lighting's bulk: ``columns``, the SH DC term and the suns', lamps' and emission's),
    shrinks by about r = |Delta_b| / |Delta_{b-1}| per bounce (the albedo-weighted gather's largest eigenvalue), so
    the light still to come after bounce b is about |Delta_b| r / (1 - r). The bounces stop when that is under
    ``budget`` (a fraction) of the transfer in every channel and column, or when the first bounce changed it by
    less than a tenth of the budget; ``remaining`` is the largest such fraction (its estimate of what the stop
    leaves out).

    With ``owner`` (V,) (each row's receiver, -1 for rows not judged: occluders) the RMS are per receiver, so a wall
    lit only by the light the others bounce is judged by its own light, not by the sunlit floor's (as Auto Order
    judges its receivers); the patches' bounces are judged per receiver through :meth:`owners`."""

    def __init__(self, budget, columns, owner=None):
        self.budget = float(budget)
        self.columns = np.asarray(columns, dtype=np.int64)
        self.owner = None if owner is None else np.asarray(owner, dtype=np.int64)
        self.bounces, self.remaining, self._last = 0, None, None
        self._tail = self._ratio = np.zeros(0)

    def owners(self, index, count):
        """The receivers of ``count`` states (the patches' system) whose row ``v`` is state ``index[v]`` (-1: none),
        or None without owners."""
        if self.owner is None:
            return None
        out = np.full(count, -1, dtype=np.int64)
        ok = index >= 0
        out[index[ok]] = self.owner[ok]
        return out

    def _rms(self, Y, owner):
        """RMS over the rows of Y (S, C, k): (1, C, k), or per receiver of ``owner`` (S,) (receivers, C, k)."""
        if owner is None:
            return np.sqrt(np.mean(np.square(Y), axis=0))[None]
        on = owner >= 0
        g, Y2 = owner[on], np.square(Y[on]).reshape(int(np.count_nonzero(on)), -1)
        n = int(g.max()) + 1 if g.size else 0
        sums = np.stack([np.bincount(g, Y2[:, j], minlength=n) for j in range(Y2.shape[1])], axis=1)
        counts = np.bincount(g, minlength=n)
        sums = sums[counts > 0] / counts[counts > 0, None]
        return np.sqrt(sums).reshape((-1,) + Y.shape[1:])

    def done(self, b, before, after, ahead=0, owner=None):
        """Whether bounce ``b`` (``before`` -> ``after``, (V, C, K)) leaves less than the budget to come, with
        ``ahead`` more bounces that will run anyway (:meth:`one_more` then accounts for each); ``owner`` the rows'
        receivers (default: :attr:`owner`, for bounces over the rows)."""
        owner = self.owner if owner is None else owner
        d = self._rms(after[:, :, self.columns] - before[:, :, self.columns], owner)
        x = self._rms(after[:, :, self.columns], owner)
        on = x > 0
        change = d[on] / x[on]
        if self._last is None or b == 1 or self._last.shape[0] != d.shape[0]:
            r = np.full(change.shape, np.inf)
        else:
            prev = np.broadcast_to(self._last, d.shape)[on]
            r = np.where(prev > 0, d[on] / np.where(prev > 0, prev, 1.0), 0.0)
        self._last = d
        fin = r < 1.0
        self._tail = np.where(fin, change * np.where(fin, r, 0.0) / np.where(fin, 1.0 - r, 1.0), np.inf)
        self._ratio = np.minimum(r, 1.0)
        self.remaining = float(self._tail.max()) if self._tail.size else 0.0
        if b == 1 and (not change.size or change.max() < 0.1 * self.budget):
            self.remaining = float(change.max()) if change.size else 0.0
            self._tail = self._ratio = np.zeros(0)
            return True
        return not self._tail.size or float((self._tail * self._ratio ** ahead).max()) < self.budget

    def one_more(self):
        """Account for one more bounce after the last judged (the patches' bounces are followed by a last one per
        row): what is still to come shrinks by each component's ratio."""
        if self._tail.size:
            self._tail = self._tail * self._ratio
            self.remaining = float(self._tail.max())


def _patches_per_row(dense, fast, nodes):
    """Q G~ (V, 3, K): each row's patch's light bounced at least once (dense: zero for rows of no patch in use)."""
    if dense is not None:
        used, Gu = dense
        return np.where((used >= 0)[:, None, None], Gu[np.maximum(used, 0)], 0.0)
    return fast["patches"][1][nodes]


def _one_run_per_row(rows):
    """Whether each row's entries are one contiguous run (what :func:`_gather_rows` needs)."""
    starts = np.flatnonzero(np.concatenate(([True], rows[1:] != rows[:-1])))
    return len(np.unique(rows[starts])) == len(starts)


def _coarse_bounces(X0, rows, cols, w, nodes, bounces, settle=None):
    """Bounces 1..B-1 on the patches (a sub-generator): (G~_{B-1} (patches, 3, K), the light bounced at least once
    per patch (the last bounce gathers X0 + Q G~_{B-1}); B-1, fewer when ``settle`` stops them)."""
    cr, cc, cw, share = coarse_system(rows, cols, w, nodes)
    M = int(nodes.max()) + 1
    Xc0 = _restrict(X0, nodes, share, M)

    def step(Xc):
        return Xc0 + _gather(cr, cc, cw, Xc, dtype=np.float32, chunk=FAST_CHUNK)[0]
    owner = settle.owners(nodes, M) if settle is not None else None
    Xc, done = yield from _patch_bounces(Xc0, step, bounces, settle, owner)
    return Xc - Xc0, done


def _patch_bounces(Xc0, step, bounces, settle, owner=None):
    """Run ``step`` (X_{b-1} -> X_b on the patches) for b = 1..B-1, or until ``settle`` says the rest is under its
    budget (a sub-generator; ``owner`` the patches' receivers): (X_b, b)."""
    Xc, b = Xc0, 0
    for b in range(1, bounces):
        before, Xc = Xc, step(Xc)
        yield b, bounces
        if settle is not None and settle.done(b, before, Xc, ahead=1, owner=owner):
            break
    return Xc, b


def _dense_bounces(X0, rows, cols, w, nodes, used, U, bounces, settle=None):
    """:func:`_coarse_bounces` on the dense system of the U nodes in use (``used`` of :func:`used_nodes`):
    (G~_{B-1} (U, 3, K), B-1 or fewer), float32 matrix products."""
    C, share = dense_system(rows, cols, w, nodes, used, U)
    keep = used >= 0
    Xc0 = _restrict(X0[keep], used[keep], share[keep], U)

    def step(Xc):
        Xf = Xc.astype(np.float32)
        products = parallel.map_pieces(lambda a, b: [C[c] @ Xf[:, c, :] for c in range(a, b)], 3)
        return Xc0 + np.stack(sum(products, []), axis=1)
    owner = settle.owners(used, U) if settle is not None else None
    Xc, done = yield from _patch_bounces(Xc0, step, bounces, settle, owner)
    return Xc - Xc0, done


def _gather_rows(rows, cols, w, X, w2, X2, used, Gu, read=None):
    """The last bounce of :func:`bounce_steps` with a dense patches' system: (G (V, 3, K), M (V, 3) or None) as
    :func:`_gather` with ``patches``, G[p] = sum over p's entries of w * (X[q] + Gu[used[q]]). Each row's entries
    must be one run. What the entries read, X + Gu[used] per row (``read`` when the caller has it:
    :func:`_patches_per_row`), is made once in float32; then per batch of ROW_BATCH rows of about the same entry
    count (padded with zero weights), a sum of products per row (the batches in threads). float32."""
    V, C, K = X.shape
    starts = np.flatnonzero(np.concatenate(([True], rows[1:] != rows[:-1]))) if len(rows) else np.zeros(0, np.int64)
    lengths = np.diff(np.append(starts, len(rows)))
    order = np.argsort(lengths, kind="stable")
    Xz = np.zeros((3, V + 1, K), dtype=np.float32)            # row V: the padding's zero
    if read is None:
        read = X + _patches_per_row((used, Gu), None, None)
    Xz[:, :V] = read.transpose(1, 0, 2)
    X2z = np.zeros((V + 1, 3)) if X2 is None else np.concatenate([X2, np.zeros((1, 3))])
    G, M = np.zeros((V, 3, K)), (np.zeros((V, 3)) if w2 is not None else None)

    def batch(s):
        pick = order[s:s + ROW_BATCH]
        u, q, we, ok, e = rows[starts[pick]], *_padded(starts[pick], lengths[pick], cols, w, V)
        for ch in range(3):
            G[u, ch] = np.einsum("blk,bl->bk", Xz[ch].take(q, axis=0), we[:, :, ch])
        if M is not None:
            M[u] = np.einsum("blc,blc->bc", np.where(ok[:, :, None], w2.take(e, axis=0), 0.0), X2z.take(q, axis=0))
    parallel.map_each(batch, range(0, len(order), ROW_BATCH))
    return G, M


def _padded(starts, lengths, cols, w, V):
    """The entries of a batch of rows (runs at ``starts``), padded to the longest: (cols (B, L), with V in the
    padding; weights (B, L, 3) float32, 0 in the padding; the mask of real entries (B, L); entry indices (B, L))."""
    L = int(lengths.max())
    j = np.arange(L)
    ok = j[None, :] < lengths[:, None]
    e = np.where(ok, starts[:, None] + j[None, :], 0)
    we = np.where(ok[:, :, None], w.take(e, axis=0), 0.0).astype(np.float32, copy=False)
    return np.where(ok, cols[e], V), we, ok, e

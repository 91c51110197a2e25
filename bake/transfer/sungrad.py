# SPDX-License-Identifier: GPL-3.0-or-later
"""Sun gradients: which way the split suns' bounced light arrives at a light map's texels (and at the vertices of
relit glossy objects: ``wanted_rows``).

A glossy layer reflects the light that arrives about its mirror direction. Where that direction meets other
surfaces (a wall seen at a grazing angle mirrors the floor below it), the glossy part reflects their light
(``bake.shading.glossy``'s fill), which the transfer holds only as its cosine-weighted mean over the hemisphere. The
sunlit patch on a floor is far brighter than that mean, and a wall's lobe that looks down at it reflects much more.

For each texel (or vertex) p and sun s (the directional columns: split suns and Sun lamps) the bake keeps the moments of the
sun's bounced radiance B_s over p's cosine-distributed gathering rays w_k (channel mean): m0 = (1/N) sum_k B_s(w_k) and
m1 = (1/N) sum_k B_s(w_k) w_k, estimates of (1/pi) int B_s cos and (1/pi) int B_s w cos. The fit
B_s(w) ~ b0 + b1 . w over the hemisphere about the texel's normal n then has, from (1/pi) int w cos dw = 2/3 n and
(1/pi) int w w^T cos dw = (I + n n^T) / 4, a tangential part 4 (m1 - (m1 . n) n) and a normal part
b1 . n = 18 (m1 . n - 2/3 m0) (m1 . n and m0 come from the same rays, so the difference is only about twice as
noisy as the tangential part), and b0 = m0 - 2/3 b1 . n.

A linear fit smears a bright, small source (the sunlit patch a wall's grazing lobe looks at): the fit also keeps
the tangent-plane quadratic part of B_s, w^T Q w with Q n = 0 and trace 0 (the fit's azimuthal band 2 about n;
in the cosine-weighted hemisphere it is orthogonal to 1, w and the rest of band 2 that matter here: measured on
Cycles panoramas of the demo's wall, the other quadratic terms add nothing). From m2 = (1/N) sum_k B_s(w_k) w_k w_k^T
and (1/pi) int (x^2 - y^2)^2 cos dw = 1/6, Q = 12 (P m2 P - tr(P m2 P) / 2 P), P = I - n n^T.

Per sun nine values, the **sun gradient** a light map stores after its light columns' values
(``schema.SUN_GRADIENT_VALUES``): b1's tangential part in world axes, b1 . n, then Q_xx, Q_yy, Q_xy, Q_xz, Q_yz
(Q_zz = -Q_xx - Q_yy); ``schema.SUN_GRADIENTS_KEY`` in its metadata counts the suns, ``SUN_GRADIENT_VALUES_KEY`` the
values per sun (4 in light maps baked before the quadratic part: b1 only). A lobe of band factor g1 about
direction d and tangential spread k (``sh.ggx.ViewLobe``) reflects b0 + g1 b1 . d + k t^T Q t of that light: the
column's bounced light m0 (what the transfer holds) plus g1 (b1_t . d) + b1 . n (g1 d . n - 2/3) + q R^T Q R
(R the mirror direction, q = k / (1 - mu^2)).

B_s(q) at a hit point q is albedo(q) X(q)[sun s], the final transfer of the hit's texels or vertices (every bounce of
the sun), read through the same gather entries as the bounces (rows, cols, weights): the entries of the wanted rows
keep their ray's direction times their weight's channel mean (:func:`toward`).

Which rows: every light map's texels (its material is its own: ``bake.shading.glossy`` reads the gradients from the
light map), and the vertices of objects Set Up will shade relit (``schema.fits_attributes`` false: the CPU's
relighting combines their suns' gradients into three attributes, ``vertex_store.FILL_ATTRS``) whose materials
have a glossy layer. Vertex transfer read in the material has no room for them (Eevee's attributes).
"""

import numpy as np

from .. import schema
from . import parallel

TANGENT_FACTOR = 4.0                  # b1 = 4 m1 tangential: (1/pi) int w w^T cos dw = (I + n n^T) / 4
NORMAL_FACTOR = 18.0                  # b1 . n = 18 (m1 . n - 2/3 m0) (the fit's normal part)
QUAD_FACTOR = 12.0                    # Q = 12 x the traceless tangential part of m2: (1/pi) int (x^2 - y^2)^2 cos = 1/6
VALUES = schema.SUN_GRADIENT_VALUES   # per sun: b1 tangential (3), b1 . n, Q_xx, Q_yy, Q_xy, Q_xz, Q_yz
_PAIRS = ((0, 0), (1, 1), (2, 2), (0, 1), (0, 2), (1, 2))     # m2's six components, in that order
VERTICES = True                       # relit glossy objects' vertices keep gradients too (engine._gradient_rows)
BLOCK = 8192                          # entries per block of the moments' sums (:func:`_accumulate`)


def toward(er, ec, w, dirs, wanted):
    """The directional gather entries of the ``wanted`` rows ((rows,) bool: a light map's texels, a relit glossy
    object's vertices): (rows, cols, weights (E', 4) float32: the ray direction times the entry's weight, channel
    mean, then that weight; rows and columns as int32), from gather entries (``er``, ``ec``, ``w`` (E, 3)) and each
    entry's ray direction ``dirs`` (E, 3)."""
    keep = np.flatnonzero(wanted.take(er))
    grey = w.take(keep, axis=0).mean(axis=1, dtype=np.float32)
    out = np.empty((keep.size, 4), np.float32)
    out[:, :3] = dirs.take(keep, axis=0)
    out[:, :3] *= grey[:, None]
    out[:, 3] = grey
    return er.take(keep).astype(np.int32), ec.take(keep).astype(np.int32), out     # kept to the end: 24 B each


def moments(parts, X, sun_columns, V, glossy=(), X0=None, suns=0):
    """The light columns' moments of the bounce system's rows that have directional entries, in one pass over
    ``parts`` (:func:`toward`): (index (V,) int64 of every row into m, -1 for a row without; m (U, columns, 10): m1 (3),
    m0, m2 (6: ``_PAIRS``)); X (V, 3, K) the final transfer, ``sun_columns`` the light columns of it. ``glossy``:
    pairs of a gather's sun reflection entries (``glossy_bounce.SunReflection.entries``) and their rays'
    directions: the first ``suns`` columns' light that glossy layers reflect toward the row (from the bounce-0
    transfer ``X0`` (V, C, K)) counts too. In threads by part when every row's entries lie in one part (a bake's
    chunks: :func:`_one_part_per_row`), else by column; the same bits either way and for any thread count."""
    S = len(sun_columns)
    on = np.zeros(V, bool)
    for er, *_rest in parts:
        on[er] = True
    for (gr, *_rest), _gd in glossy:
        on[gr] = True
    index = np.where(on, np.cumsum(on) - 1, -1)
    m = np.zeros((int(np.count_nonzero(on)), S, 10))
    if not S:
        return index, m
    lum = X[:, :, list(sun_columns)].mean(axis=1)          # (V, columns): B / albedo at every row
    G = min(suns, S) if glossy else 0
    x0 = X0[:, :, list(sun_columns)[:G]].mean(axis=1).astype(np.float32) if G else None   # (V, G): bounce-0 light

    if _one_part_per_row(parts, glossy, V):        # the parts in threads, each with every column
        def chunk(p0, p1):
            for j in range(p0, p1):
                _part_moments(m, index, parts[j], lum, 0, S)
                if glossy:
                    _glossy_moments(m, index, glossy[j], x0, 0, G)
        parallel.map_pieces(chunk, len(parts), parts=min(len(parts), 4 * parallel.threads()))
    else:                                             # the columns in threads, each with every part
        def columns(c0, c1):
            for part in parts:
                _part_moments(m, index, part, lum, c0, c1)
            for pair in glossy:
                _glossy_moments(m, index, pair, x0, c0, min(c1, G))
        parallel.map_pieces(columns, S)
    return index, m


def _one_part_per_row(parts, glossy, V):
    """Whether every row's entries are those of one index j of ``parts`` and of ``glossy`` (paired by index, as a
    bake's chunks make them: each chunk its own rows). Then each row's sums are made by one part's work, in the order
    the column split adds them (its directional entries, then its glossy ones): the same bits either way."""
    if glossy and len(glossy) != len(parts):
        return False
    owner = np.full(V, -1, np.int64)
    for items in (parts, [g[0] for g in glossy]):
        for j, (er, *_rest) in enumerate(items):
            seen = owner.take(er)
            if np.any((seen >= 0) & (seen != j)):
                return False
            owner[er] = j
    return True


def _part_moments(m, index, part, lum, c0, c1):
    """Add one part's directional entries (:func:`toward`) to columns c0..c1-1 of ``m``."""
    er, ec, wd, *_glossy = part
    if len(er):
        unit = wd[:, :3] / np.where(wd[:, 3:] > 0, wd[:, 3:], 1.0)       # the rays' directions
        _accumulate(m, _runs(index.take(er)), _features(unit, wd[:, 3]),
                    lum[:, c0:c1].take(ec, axis=0).astype(np.float32), c0)


def _glossy_moments(m, index, pair, x0, c0, c1):
    """Add one gather's glossy sun reflection entries and their rays' directions (``pair``) to columns c0..c1-1 of
    ``m`` (only the first suns' columns: ``x0`` their bounce-0 light)."""
    (gr, gc, sh, Ag, r), gd = pair
    if len(gr) and c0 < c1:
        x = x0[:, c0:c1]
        B = x.take(gc[:, 0], axis=0, mode="clip") * sh[:, :1]          # float32 (x0 is), the shares written out
        for j in range(1, gc.shape[1]):
            B += x.take(gc[:, j], axis=0, mode="clip") * sh[:, j, None]
        grey = Ag[:, 0] + Ag[:, 1]
        grey += Ag[:, 2]
        grey /= 3
        B *= grey[:, None]
        B *= r[:, c0:c1]
        _accumulate(m, _runs(index.take(gr)), _features(gd, np.ones(len(gd), np.float32)), B, c0)


def gradients(moments_, rows, normals):
    """Per row of ``rows`` (a slice of the bounce system's rows, one light map's texels or an object's vertices)
    the light columns' gradients (len, VALUES * columns), column-major (the module docstring): b1 tangential, b1
    along the normal and the tangent-plane quadratic Q of the fit B ~ b0 + b1 . w + w^T Q w, from the
    :func:`moments` of the bake and the rows' unit ``normals`` (len, 3); zero for rows without directional
    entries."""
    index, m = moments_
    n, S = rows.stop - rows.start, m.shape[1]
    if not n or not S:
        return np.zeros((n, VALUES * S))
    i = index[rows]
    mine = np.where((i >= 0)[:, None, None], m.take(np.maximum(i, 0), axis=0), 0.0) if len(m) else \
        np.zeros((n, S, 10))
    return _fit(mine, normals).reshape(n, VALUES * S)


def _features(unit, weight):
    """(E, 10) float32 per entry: its ray direction times its weight (3), the weight, then the direction's products
    (``_PAIRS``) times the weight: what the moments sum."""
    f = np.empty((len(unit), 10), np.float32)
    f[:, :3] = unit * weight[:, None]
    f[:, 3] = weight
    for k, (i, j) in enumerate(_PAIRS):
        f[:, 4 + k] = f[:, i] * unit[:, j]
    return f


def _runs(rows):
    """(starts, rows) of the runs of equal ``rows`` (a gather's entries come in row order, each row's one run)."""
    starts = np.flatnonzero(np.concatenate([[True], rows[1:] != rows[:-1]]))
    return starts, rows.take(starts)


def _accumulate(m, runs, feats, B, first=0):
    """Add the entries' moments ``feats`` (E, 10) times their light ``B`` (E, columns) into ``m`` (n, all columns,
    10), columns ``first``.. on, by row: summed per run of equal rows (:func:`_runs`), the runs added in order (per
    column: numpy's reductions and ``add.at`` over a 3-D product cost ~2x). One run per row, the usual case, is a
    plain indexed add, in blocks of about BLOCK entries (whole runs: each run's sum as over all of them) whose
    products stay in the cache (1.3x)."""
    starts, rows = runs
    if len(rows) > 1 and not bool(np.all(rows[1:] > rows[:-1])):
        for s in range(B.shape[1]):
            np.add.at(m[:, first + s], rows, np.add.reduceat(feats * B[:, s, None], starts, axis=0))
        return
    E = len(feats)
    cuts = np.unique(np.append(np.searchsorted(starts, np.arange(0, E, BLOCK)), len(starts))).tolist()
    for c0, c1 in zip(cuts[:-1], cuts[1:]):
        e0, e1 = int(starts[c0]), (int(starts[c1]) if c1 < len(starts) else E)
        f, b, at, to = feats[e0:e1], B[e0:e1], starts[c0:c1] - e0, rows[c0:c1]
        for s in range(B.shape[1]):
            m[to, first + s] += np.add.reduceat(f * b[:, s, None], at, axis=0)


def _fit(m, normals):
    """(n, S, VALUES) fits from the moments ``m`` (n, S, 10) about the rows' normals (the module docstring)."""
    m1, m0 = m[..., :3], m[..., 3]
    along = np.einsum("isj,ij->is", m1, normals)
    out = np.empty(m.shape[:2] + (VALUES,))
    out[..., :3] = TANGENT_FACTOR * (m1 - along[..., None] * normals[:, None, :])
    out[..., 3] = NORMAL_FACTOR * (along - 2.0 / 3.0 * m0)
    m2 = np.empty(m.shape[:2] + (3, 3))
    for k, (i, j) in enumerate(_PAIRS):
        m2[..., i, j] = m2[..., j, i] = m[..., 4 + k]
    P = np.eye(3)[None] - normals[:, :, None] * normals[:, None, :]          # (n, 3, 3)
    t = P[:, None] @ m2 @ P[:, None]                                            # (n, S, 3, 3): P m2 P
    t -= 0.5 * np.trace(t, axis1=2, axis2=3)[..., None, None] * P[:, None]
    Q = QUAD_FACTOR * t
    out[..., 4], out[..., 5], out[..., 6], out[..., 7], out[..., 8] = \
        Q[..., 0, 0], Q[..., 1, 1], Q[..., 0, 1], Q[..., 0, 2], Q[..., 1, 2]
    return out

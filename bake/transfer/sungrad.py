# SPDX-License-Identifier: GPL-3.0-or-later
"""Sun gradients: which way the split suns' bounced light arrives at a light map's texels.

A glossy layer reflects the light that arrives about its mirror direction. Where that direction meets other
surfaces (a wall seen at a grazing angle mirrors the floor below it), the glossy part reflects their light
(``bake.shading.glossy``'s fill), which the transfer holds only as its cosine-weighted mean over the hemisphere. The
sunlit patch on a floor is far brighter than that mean, and a wall's lobe that looks down at it reflects much more.

For each texel p and sun s (the directional columns: split suns and Sun lamps) the bake keeps the moments of the
sun's bounced radiance B_s over p's cosine-distributed gathering rays w_k (channel mean): m0 = (1/N) sum_k B_s(w_k) and
m1 = (1/N) sum_k B_s(w_k) w_k, estimates of (1/pi) int B_s cos and (1/pi) int B_s w cos. The fit
B_s(w) ~ b0 + b1 . w over the hemisphere about the texel's normal n then has, from (1/pi) int w cos dw = 2/3 n and
(1/pi) int w w^T cos dw = (I + n n^T) / 4, a tangential part 4 (m1 - (m1 . n) n) and a normal part
b1 . n = 18 (m1 . n - 2/3 m0) (m1 . n and m0 come from the same rays, so the difference is only about twice as
noisy as the tangential part), and b0 = m0 - 2/3 b1 . n. Those four values are the **sun gradient** a light map
stores after its light columns' values (per sun: b1's tangential part in world axes, then b1 . n;
``schema.SUN_GRADIENTS_KEY`` in its metadata counts the suns). A lobe of band factor g1 about direction d
reflects b0 + g1 b1 . d of that light: the column's bounced light m0 (what the transfer holds) plus
g1 (b1_t . d) + b1 . n (g1 d . n - 2/3).

B_s(q) at a hit point q is albedo(q) X(q)[sun s], the final transfer of the hit's texels or vertices (every bounce of
the sun), read through the same gather entries as the bounces (rows, cols, weights): the entries of texel rows keep
their ray's direction times their weight's channel mean (:func:`toward`).
"""

import numpy as np

TANGENT_FACTOR = 4.0                  # b1 = 4 m1 tangential: (1/pi) int w w^T cos dw = (I + n n^T) / 4
NORMAL_FACTOR = 18.0                  # b1 . n = 18 (m1 . n - 2/3 m0) (the fit's normal part)


def toward(er, ec, w, dirs, first_row):
    """The directional gather entries of the rows from ``first_row`` on (a light map's texels): (rows, cols,
    weights (E', 4) float32: the ray direction times the entry's weight, channel mean, then that weight), from gather
    entries (``er``, ``ec``, ``w`` (E, 3)) and each entry's ray direction ``dirs`` (E, 3)."""
    keep = np.flatnonzero(er >= first_row)
    grey = w.take(keep, axis=0).mean(axis=1, dtype=np.float32)
    out = np.empty((keep.size, 4), np.float32)
    out[:, :3] = dirs.take(keep, axis=0)
    out[:, :3] *= grey[:, None]
    out[:, 3] = grey
    return er.take(keep), ec.take(keep), out


def gradients(parts, X, sun_columns, rows, normals, glossy=(), X0=None, suns=0):
    """Per row of ``rows`` (a slice of the bounce system's rows, one light map's texels), the light columns'
    gradients (len, 4 * columns), column-major: (b1 tangential, b1 along the normal) of the fit B ~ b0 + b1 . w;
    ``parts`` the directional entries (:func:`toward`), X (V, 3, K) the final transfer, ``sun_columns`` the light
    columns of it, ``normals`` (len, 3) the texels' unit normals. ``glossy``: pairs of a gather's sun reflection
    entries (``glossy_bounce.SunReflection.entries``) and their rays' directions: the first ``suns`` columns' light
    that glossy layers reflect toward the texel (from the bounce-0 transfer ``X0`` (V, C, K)) counts too."""
    n = rows.stop - rows.start
    S = len(sun_columns)
    m = np.zeros((n, S, 4))                                 # per column: m1 (3), m0
    if not n or not S:
        return np.zeros((n, 4 * S))
    lum = X[:, :, list(sun_columns)].mean(axis=1)          # (V, columns): B / albedo at every row
    for er, ec, wd, *_glossy in parts:
        mine = np.flatnonzero((er >= rows.start) & (er < rows.stop))
        if not mine.size:
            continue
        r, c, d = er.take(mine) - rows.start, ec.take(mine), wd.take(mine, axis=0)
        for s in range(S):
            b = lum[c, s]
            for k in range(4):
                m[:, s, k] += np.bincount(r, d[:, k] * b, minlength=n)
    for (gr, gc, shares, Ag, r), gd in glossy:
        mine = np.flatnonzero((gr >= rows.start) & (gr < rows.stop))
        if not mine.size:
            continue
        rr, cc, sh, a, d = gr.take(mine) - rows.start, gc.take(mine, axis=0), shares.take(mine, axis=0), \
            Ag.take(mine, axis=0).mean(axis=1), gd.take(mine, axis=0)
        for s in range(min(suns, S)):
            x0 = X0[:, :, sun_columns[s]].mean(axis=1)
            b = a * r.take(mine, axis=0)[:, s] * sum(sh[:, j] * x0.take(cc[:, j], mode="clip")
                                                     for j in range(cc.shape[1]))
            for k in range(3):
                m[:, s, k] += np.bincount(rr, d[:, k] * b, minlength=n)
            m[:, s, 3] += np.bincount(rr, b, minlength=n)
    m1, m0 = m[:, :, :3], m[:, :, 3]
    along = np.einsum("isj,ij->is", m1, normals)
    out = np.empty((n, S, 4))
    out[:, :, :3] = TANGENT_FACTOR * (m1 - along[:, :, None] * normals[:, None, :])
    out[:, :, 3] = NORMAL_FACTOR * (along - 2.0 / 3.0 * m0)
    return out.reshape(n, 4 * S)

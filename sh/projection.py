"""Projection of equirectangular (Blender Environment Texture) maps onto real SH.

Mapping (Blender, exact): u = 0.5 - atan2(y, x) / (2 pi), v = 0.5 + asin(z) / pi.
+X at the image centre (u = 0.5), +Y at u = 0.25, +Z at the top.  Arrays are (H, W, C)
with row 0 at the top (+Z), as stored in an EXR file.

Pixel centres: theta_j = (j + 0.5) pi / H (polar angle from +Z), u_i = (i + 0.5) / W,
phi_i = atan2(y, x) = pi (1 - 2 u_i).

Quadrature: Fejer's first rule in cos(theta) (its nodes are exactly the pixel-centre rows;
exact for polynomials in cos(theta) of degree < H; weights sum to 2) times the uniform
2 pi / W rule in phi (exact for trigonometric polynomials of degree < W).  Hence a map that is
point-sampled from a function band-limited to order L is projected *exactly* (to rounding,
~1e-13) onto orders <= L when H >= 2L - 1 and W >= 2L - 1: the integrand y_i * f is a
polynomial of degree <= 2L - 2.  For smooth non-band-limited maps the error decays like the
SH tail of the function (spectrally); for maps with discontinuities (a sun covering a few
pixels) it is O(pixel size) in the sun position, but the flux (c_0) is always exact for the
given pixel values because the weights sum to exactly 4 pi.

The projection is separable: trig moments over phi per row (a (W, 2n-1) cos/sin matrix
product, accumulated in float64), then associated Legendre functions over rows.
"""

import functools

import numpy as np

from ._util import check_order

_ROW_BLOCK = 64


def equirect_directions(H, W):
    """Pixel-centre unit directions (H, W, 3) of an equirect map (row 0 = top = +Z).

    theta_j = (j+0.5) pi / H from +Z, phi_i = pi (1 - 2 (i+0.5)/W) (Blender mapping), so the
    image centre looks at +X and u = 0.25 at +Y.
    """
    H, W = _check_hw(H, W)
    theta = (np.arange(H) + 0.5) * np.pi / H
    phi = np.pi * (1.0 - 2.0 * (np.arange(W) + 0.5) / W)
    st, ct = np.sin(theta), np.cos(theta)
    out = np.empty((H, W, 3))
    out[..., 0] = st[:, None] * np.cos(phi)[None, :]
    out[..., 1] = st[:, None] * np.sin(phi)[None, :]
    out[..., 2] = ct[:, None]
    return out


def direction_to_equirect_uv(dirs):
    """Blender equirect (u, v) in [0, 1] of directions: (N,3) -> (N,2), (3,) -> (2,).

    u = 0.5 - atan2(y, x) / (2 pi), v = 0.5 + asin(z) / pi (v = 1 at the top, +Z).
    Pixel column = floor(u W), row from the top = floor((1 - v) H).
    Directions are normalized; zero/non-finite rejected.
    """
    from ._util import unit_dirs

    single = np.ndim(dirs) == 1
    d = unit_dirs(dirs)
    u = 0.5 - np.arctan2(d[:, 1], d[:, 0]) / (2.0 * np.pi)
    v = 0.5 + np.arcsin(np.clip(d[:, 2], -1.0, 1.0)) / np.pi
    uv = np.stack([u, v], axis=-1)
    return uv[0] if single else uv


def _check_hw(H, W):
    for name, v in (("H", H), ("W", W)):
        if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < 1:
            raise ValueError(f"{name} must be a positive integer, got {v!r}")
    return int(H), int(W)


def fejer1_weights(H):
    """Fejer's first-rule weights (H,) for nodes cos(theta_j), theta_j = (j+0.5) pi / H.

    Integrates g(cos theta) over [-1, 1] (d cos theta) exactly for polynomials of degree < H;
    all weights positive, sum exactly 2 (to rounding).
    """
    H, _ = _check_hw(H, 1)
    theta = (np.arange(H) + 0.5) * np.pi / H
    k = np.arange(1, H // 2 + 1)
    s = np.cos(2.0 * np.outer(theta, k)) / (4.0 * k * k - 1.0)
    return (2.0 / H) * (1.0 - 2.0 * s.sum(axis=1))


def legendre_rows(theta, order):
    """Normalized associated Legendre P_l^m(cos theta) incl. sin^m and CS phase.

    Returns (order, order, T) array P[l, m] (zero for m > l) with
    y_l^0 = P[l,0], y_l^m = sqrt2 P[l,m] cos(m phi), y_l^-m = sqrt2 P[l,m] sin(m phi).
    Standard stable recurrence (sin^m folded into the diagonal; no factorials).
    """
    theta = np.asarray(theta, dtype=np.float64)
    z, st = np.cos(theta), np.sin(theta)
    P = np.zeros((order, order) + theta.shape)
    P[0, 0] = 1.0 / np.sqrt(4.0 * np.pi)
    for m in range(1, order):
        P[m, m] = -np.sqrt((2.0 * m + 1.0) / (2.0 * m)) * st * P[m - 1, m - 1]
    for m in range(order - 1):
        P[m + 1, m] = np.sqrt(2.0 * m + 3.0) * z * P[m, m]
    for l in range(2, order):
        m = np.arange(l - 1, dtype=np.float64)
        a = np.sqrt((4.0 * l * l - 1.0) / (l * l - m * m))
        b = np.sqrt(((l - 1.0) ** 2 - m * m) / (4.0 * (l - 1.0) ** 2 - 1.0))
        shp = (l - 1,) + (1,) * theta.ndim
        P[l, : l - 1] = a.reshape(shp) * (z * P[l - 1, : l - 1] - b.reshape(shp) * P[l - 2, : l - 1])
    return P


@functools.lru_cache(maxsize=8)
def _tables(H, W, order):
    """Cached (trig table (W, 2n-1), Legendre table (n*n, H), column of each coeff)."""
    u = (np.arange(W) + 0.5) / W
    phi = np.pi * (1.0 - 2.0 * u)
    m = np.arange(1, order)
    trig = np.empty((W, 2 * order - 1))
    dphi = 2.0 * np.pi / W
    trig[:, 0] = dphi
    trig[:, 1:order] = np.sqrt(2.0) * dphi * np.cos(np.outer(phi, m))
    trig[:, order:] = np.sqrt(2.0) * dphi * np.sin(np.outer(phi, m))
    theta = (np.arange(H) + 0.5) * np.pi / H
    P = legendre_rows(theta, order) * fejer1_weights(H)  # (n, n, H)
    nn = order * order
    leg = np.empty((nn, H))
    col = np.empty(nn, dtype=np.intp)
    for l in range(order):
        for mm in range(-l, l + 1):
            i = l * l + l + mm
            leg[i] = P[l, abs(mm)]
            col[i] = 0 if mm == 0 else (mm if mm > 0 else order - 1 - mm)
    # per column k: the coefficient indices using it and their Legendre rows
    groups = []
    for k in range(2 * order - 1):
        idx = np.nonzero(col == k)[0]
        groups.append((k, idx, np.ascontiguousarray(leg[idx])))
    trig.setflags(write=False)
    leg.setflags(write=False)
    return np.ascontiguousarray(trig.T), groups


def project_equirect(pixels, order):
    """SH coefficients (order**2, C) of an equirect map (H, W, C); (H, W) -> (order**2,).

    Blender Environment Texture mapping, row 0 at top (+Z); CS phase, index l(l+1)+m.
    Quadrature: Fejer's first rule in cos(theta) x uniform 2 pi / W in phi over pixel centres
    (total solid angle exactly 4 pi); exact for band-limited data of order <= (H+1)/2 (and
    W >= 2*order-1).  Any float dtype; accumulated in float64.  Negative pixels are data.
    Non-finite pixels raise ValueError with their count.  Separable (row trig moments, then
    Legendre over rows); tables cached per (H, W, order).
    """
    order = check_order(order)
    px = np.asarray(pixels)
    if px.ndim not in (2, 3) or px.shape[0] < 1 or px.shape[1] < 1 or (px.ndim == 3 and px.shape[2] < 1):
        raise ValueError(f"pixels must be (H, W) or (H, W, C) with H, W, C >= 1, got shape {px.shape}")
    if not (np.issubdtype(px.dtype, np.floating) or np.issubdtype(px.dtype, np.integer)):
        raise ValueError(f"pixels must be a real numeric array, got dtype {px.dtype}")
    squeeze = px.ndim == 2
    if squeeze:
        px = px[:, :, None]
    H, W, C = px.shape
    trig_t, groups = _tables(H, W, order)
    K = trig_t.shape[0]
    # Row trig moments, float64: mom[j, k, c] = sum_i trig[i, k] px[j, i, c]
    mom = np.empty((H, K, C))
    with np.errstate(invalid="ignore", over="ignore"):
        if px.dtype == np.float64:
            np.matmul(trig_t, px, out=mom)
        else:
            for j0 in range(0, H, _ROW_BLOCK):
                j1 = min(j0 + _ROW_BLOCK, H)
                np.matmul(trig_t, px[j0:j1].astype(np.float64), out=mom[j0:j1])
    out = np.empty((order * order, C))
    with np.errstate(invalid="ignore", over="ignore"):
        for k, idx, leg in groups:
            out[idx] = leg @ mom[:, k, :]
    if not np.isfinite(out).all():
        bad = int(np.count_nonzero(~np.isfinite(px)))
        if bad:
            raise ValueError(f"pixels contain {bad} non-finite value(s) (NaN/Inf) out of {px.size}")
        raise ValueError("projection overflowed (pixel values too large for float64)")
    return out[:, 0] if squeeze else out


__all__ = ["project_equirect", "equirect_directions", "direction_to_equirect_uv",
           "fejer1_weights", "legendre_rows"]

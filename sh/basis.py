"""Real spherical-harmonic basis (graphics convention, Condon-Shortley phase).

Conventions (fixed, see DEVELOPERS.md):

* order n = bands l = 0..n-1 = n*n coefficients, index i = l(l+1)+m;
* y_l^m = sqrt2 Re Y_l^m, y_l^-m = sqrt2 Im Y_l^m (m > 0), y_l^0 = Y_l^0 where Y_l^m are the
  physics complex SH *with* the Condon-Shortley phase, so
  y_0^0 = 0.282095, y_1^-1 = -0.488603 y, y_1^0 = 0.488603 z, y_1^1 = -0.488603 x;
* directions are Blender world space, Z up.

Evaluation uses the stable trig-free recurrence: C_m + i S_m = (x + i y)^m and the
normalized associated Legendre polynomials without the sin^m factor,
Q_m^m = -sqrt((2m+1)/(2m)) Q_{m-1}^{m-1}, Q_{m+1}^m = sqrt(2m+3) z Q_m^m,
Q_l^m = a (z Q_{l-1}^m - b Q_{l-2}^m); no factorials, no trig, no overflow.
"""

import functools

import numpy as np

from ._util import MAX_ORDER, as_coeffs, check_order, unit_dirs

_CHUNK = 4096


@functools.lru_cache(maxsize=16)
def _recurrence_constants(order):
    """Per-order constants: diagonal Q_m^m, sqrt(2l+1), and (a, a*b) per band l >= 2."""
    qmm = np.empty(order)
    qmm[0] = 1.0 / np.sqrt(4.0 * np.pi)
    for m in range(1, order):
        qmm[m] = -np.sqrt((2.0 * m + 1.0) / (2.0 * m)) * qmm[m - 1]
    sub = np.sqrt(2.0 * np.arange(order) + 1.0)  # Q_l^{l-1} = sqrt(2l+1) z Q_{l-1}^{l-1}
    ab = [None, None]
    for l in range(2, order):
        m = np.arange(l - 1, dtype=np.float64)
        a = np.sqrt((4.0 * l * l - 1.0) / (l * l - m * m))
        b = np.sqrt(((l - 1.0) ** 2 - m * m) / (4.0 * (l - 1.0) ** 2 - 1.0))
        ab.append((a[:, None].copy(), (a * b)[:, None].copy()))
    return qmm, sub, ab


def _basis_t(d, order):
    """Basis for unit directions d (N,3) in transposed layout (order**2, N). Internal."""
    nn = order * order
    npts = d.shape[0]
    out = np.empty((nn, npts))
    if npts == 0:
        return out
    x, y, z = d[:, 0], d[:, 1], d[:, 2]
    qmm, sub, ab = _recurrence_constants(order)
    # sqrt2 * (x + i y)^m for m >= 1
    c = np.empty((order, npts))
    s = np.empty((order, npts))
    c[0] = 1.0
    s[0] = 0.0
    for m in range(1, order):
        c[m] = x * c[m - 1] - y * s[m - 1]
        s[m] = x * s[m - 1] + y * c[m - 1]
    c[1:] *= np.sqrt(2.0)
    s[1:] *= np.sqrt(2.0)
    q2 = None
    q1 = None
    for l in range(order):
        q = np.empty((l + 1, npts))
        if l >= 2:
            a, abv = ab[l]
            np.multiply(q1[: l - 1], z, out=q[: l - 1])
            q[: l - 1] *= a
            q[: l - 1] -= abv * q2
        if l >= 1:
            q[l - 1] = (sub[l] * qmm[l - 1]) * z
        q[l] = qmm[l]
        base = l * l + l
        out[base] = q[0]
        if l:
            np.multiply(q[1:], c[1 : l + 1], out=out[base + 1 : base + l + 1])
            np.multiply(q[:0:-1], s[l:0:-1], out=out[l * l : base])
        q2, q1 = q1, q
    return out


_K0 = 0.5 / np.sqrt(np.pi)                  # 0.282095
_K1 = np.sqrt(3.0 / (4.0 * np.pi))           # 0.488603
_K2 = 0.5 * np.sqrt(15.0 / np.pi)            # 1.092548
_K3 = 0.25 * np.sqrt(5.0 / np.pi)            # 0.315392
_K4 = 0.25 * np.sqrt(15.0 / np.pi)           # 0.546274


def _basis_closed(d, order):
    """Closed-form polynomials for order <= 3 (the hot path of shadowed bakes): (N, order**2)."""
    out = np.empty((d.shape[0], order * order))
    out[:, 0] = _K0
    if order >= 2:
        x, y, z = d[:, 0], d[:, 1], d[:, 2]
        np.multiply(y, -_K1, out=out[:, 1])
        np.multiply(z, _K1, out=out[:, 2])
        np.multiply(x, -_K1, out=out[:, 3])
        if order >= 3:
            np.multiply(x * y, _K2, out=out[:, 4])
            np.multiply(y * z, -_K2, out=out[:, 5])
            np.multiply(3.0 * z * z - 1.0, _K3, out=out[:, 6])
            np.multiply(x * z, -_K2, out=out[:, 7])
            np.multiply(x * x - y * y, _K4, out=out[:, 8])
    return out


def _basis_unit(d, order):
    """Basis (N, order**2) for already-unit float64 directions (no validation). Internal."""
    if order <= 3:
        return _basis_closed(d, order)
    npts = d.shape[0]
    out = np.empty((npts, order * order))
    for start in range(0, npts, _CHUNK):
        stop = min(start + _CHUNK, npts)
        out[start:stop] = _basis_t(d[start:stop], order).T
    return out


def basis(dirs, order, assume_unit=False):
    """Real SH basis values y_i(dirs), i = l(l+1)+m, Condon-Shortley phase.

    Orders <= 3 use the closed-form polynomials (about 5x faster); higher orders the recurrence (both are
    tested against scipy).

    Parameters
    ----------
    dirs : array_like (N, 3) or (3,)
        Directions (Blender world space, Z up).  Normalized internally; zero-length or
        non-finite vectors raise ValueError.
    order : int
        Number of bands n (1 <= n <= MAX_ORDER); returns n*n functions.
    assume_unit : bool
        Skip normalization and validation: the caller guarantees finite unit vectors (hot loops such as the
        transfer bake, whose directions are unit by construction).

    Returns
    -------
    float64 array (N, order**2) ((1, order**2) for a single (3,) direction).
    y_0^0 = 0.282095, y_1^-1 = -0.488603 y, y_1^0 = 0.488603 z, y_1^1 = -0.488603 x.
    """
    order = check_order(order)
    if assume_unit:
        return _basis_unit(np.asarray(dirs, dtype=np.float64).reshape(-1, 3), order)
    d = unit_dirs(dirs)
    return _basis_unit(d, order)


def row_sums(x, y, z, mask, order):
    """Per row v, the sum of the basis over the masked entries: out[v] = sum_{k: mask[v, k]} y(x, y, z)[v, k].

    x, y, z: the components (V, K) of finite unit directions (not checked: the transfer bake's ray directions, one
    row per vertex), mask: (V, K) bool. Returns float64 (V, order**2), index i = l(l+1)+m, CS phase.

    Orders <= 3 use the closed-form polynomials as masked moments (sums of 1, x, y, z, xy, yz, xz, x^2 - y^2, z^2
    over each row, in the inputs' precision: float32 inputs give ~1e-7 relative error); nothing is gathered, so it
    costs a few passes over the arrays. Higher orders evaluate the basis at the masked entries and sum per row.
    """
    order = check_order(order)
    mask = np.asarray(mask, dtype=bool)
    V = mask.shape[0]
    out = np.zeros((V, order * order))
    if mask.size == 0:
        return out
    if order > 3:
        # The basis in the transposed layout (n*n, entries), pieces of _CHUNK entries: each row's entries are a
        # contiguous run, summed by reduceat along the contiguous axis (3x faster than rows of the (N, n*n) layout).
        hit = np.flatnonzero(mask.ravel())
        rows = hit // mask.shape[1]
        d = np.stack([np.ravel(x)[hit], np.ravel(y)[hit], np.ravel(z)[hit]], axis=1).astype(np.float64)
        for s in range(0, hit.size, _CHUNK):
            r = rows[s:s + _CHUNK]
            starts = np.flatnonzero(np.concatenate(([True], r[1:] != r[:-1])))
            out[r[starts]] += np.add.reduceat(_basis_t(d[s:s + _CHUNK], order), starts, axis=1).T
        return out
    x, y, z = np.asarray(x), np.asarray(y), np.asarray(z)
    w = mask.astype(x.dtype)
    count = np.count_nonzero(mask, axis=1)
    out[:, 0] = _K0 * count
    if order == 1:
        return out
    wx, wy, wz = w * x, w * y, w * z
    out[:, 1] = -_K1 * wy.sum(axis=1)
    out[:, 2] = _K1 * wz.sum(axis=1)
    out[:, 3] = -_K1 * wx.sum(axis=1)
    if order == 3:
        dot = functools.partial(np.einsum, "vk,vk->v")
        out[:, 4] = _K2 * dot(wx, y)
        out[:, 5] = -_K2 * dot(wy, z)
        out[:, 6] = _K3 * (3.0 * dot(wz, z) - count)
        out[:, 7] = -_K2 * dot(wx, z)
        out[:, 8] = _K4 * (dot(wx, x) - dot(wy, y))
    return out


def evaluate(coeffs, dirs):
    """Evaluate f(w) = sum_i c_i y_i(w) at directions.

    coeffs (n*n,) -> (N,); (n*n, C) -> (N, C).  Index i = l(l+1)+m, CS phase.
    dirs (N, 3) or (3,), normalized internally (zero/non-finite rejected).
    """
    c, order = as_coeffs(coeffs)
    d = unit_dirs(dirs)
    out = np.empty((d.shape[0],) + c.shape[1:])
    for start in range(0, d.shape[0], _CHUNK):
        stop = min(start + _CHUNK, d.shape[0])
        out[start:stop] = _basis_t(d[start:stop], order).T @ c
    return out


def project_samples(dirs, values, weights, order):
    """Weighted-sample projection c_i = sum_k weights_k values_k y_i(dirs_k).

    Monte Carlo (weights = 1/(N pdf)) or quadrature projection.  dirs (N,3) (normalized
    internally), values (N,) or (N, C), weights (N,) or scalar.  Returns (n*n,) or (n*n, C),
    index i = l(l+1)+m, CS phase.
    """
    order = check_order(order)
    d = unit_dirs(dirs)
    v = np.asarray(values, dtype=np.float64)
    if v.ndim not in (1, 2) or v.shape[0] != d.shape[0]:
        raise ValueError(
            f"values must be (N,) or (N, C) with N = {d.shape[0]} directions, got shape {v.shape}")
    w = np.broadcast_to(np.asarray(weights, dtype=np.float64), (d.shape[0],)) \
        if np.ndim(weights) == 0 else np.asarray(weights, dtype=np.float64)
    if w.shape != (d.shape[0],):
        raise ValueError(f"weights must be scalar or (N,) with N = {d.shape[0]}, got shape {w.shape}")
    for name, arr in (("values", v), ("weights", w)):
        bad = int(np.count_nonzero(~np.isfinite(arr)))
        if bad:
            raise ValueError(f"{name} contains {bad} non-finite value(s) (NaN/Inf)")
    wv = v * w if v.ndim == 1 else v * w[:, None]
    out = np.zeros((order * order,) + v.shape[1:])
    for start in range(0, d.shape[0], _CHUNK):
        stop = min(start + _CHUNK, d.shape[0])
        out += _basis_t(d[start:stop], order) @ wv[start:stop]
    return out


__all__ = ["MAX_ORDER", "basis", "evaluate", "project_samples"]

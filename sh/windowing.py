"""Windowing and minimal deringing (Sloan, "Deringing Spherical Harmonics", 2017 style).

Windows are per-band multipliers h_l applied to every m of band l.  Because windows and
convolutions (e.g. irradiance) are both per-band, they commute:
dering(irradiance(c)) == irradiance(c * h) with the h found for the irradiance.

Note (measured): Hann windowing of low-order irradiance makes it worse; use the minimal
non-negativity window (`dering`) only when the reconstruction must not go negative.
"""

import functools

import numpy as np

from ._util import as_coeffs, check_order
from .basis import _basis_unit
from .irradiance import per_coefficient
from .sampling import fibonacci_sphere


def window(order, kind="sloan", strength=1.0):
    """Per-band window weights h_l, shape (order,).

    kind:
      'sloan'    1 / (1 + strength l^2 (l+1)^2)   (strength = lambda >= 0)
      'hann'     (1 + cos(pi l / order)) / 2      (strength ignored)
      'lanczos'  sinc(l / order)                  (strength ignored)
      'gaussian' exp(-strength l (l+1))
    """
    order = check_order(order)
    l = np.arange(order, dtype=np.float64)
    if kind == "sloan":
        if not (strength >= 0):
            raise ValueError(f"sloan window strength (lambda) must be >= 0, got {strength}")
        return 1.0 / (1.0 + strength * l * l * (l + 1.0) ** 2)
    if kind == "hann":
        return 0.5 * (1.0 + np.cos(np.pi * l / order))
    if kind == "lanczos":
        return np.sinc(l / order)
    if kind == "gaussian":
        return np.exp(-strength * l * (l + 1.0))
    raise ValueError(f"unknown window kind {kind!r}: use 'sloan', 'hann', 'lanczos' or 'gaussian'")


def apply_window(coeffs, h):
    """Multiply coefficients (n*n,) or (n*n, C) by per-band weights h (n,)."""
    c, order = as_coeffs(coeffs)
    h = np.asarray(h, dtype=np.float64)
    if h.shape != (order,):
        raise ValueError(f"window must have {order} per-band weights, got shape {h.shape}")
    w = per_coefficient(h)
    return c * (w if c.ndim == 1 else w[:, None])


def default_check_count(order):
    """Size of the fibonacci check set used by `dering` for a given order."""
    return max(2048, 64 * order * order)


@functools.lru_cache(maxsize=8)
def _check_basis(order, n_check):
    return _basis_unit(fibonacci_sphere(n_check), order)


def _bisect(ok, lo, hi, max_iter):
    """Smallest feasible lambda (to ~1e-6 relative) given lo infeasible (or 0)."""
    if ok(hi):
        if lo == 0.0:
            while hi > 1e-300 and ok(hi / 8.0):
                hi /= 8.0
            lo = hi / 8.0
    else:
        while not ok(hi):
            lo = hi
            hi *= 8.0
            if hi > 1e30:
                raise ValueError("could not find a non-negative window")
    lo = max(lo, hi / 8.0)
    for _ in range(max_iter):
        if hi / lo < 1.0 + 1e-6:
            break
        mid = np.sqrt(lo * hi)
        if ok(mid):
            hi = mid
        else:
            lo = mid
    return hi


def _worst_dirs(f, n_check, k=8):
    idx = np.argsort(f)[:k]
    return fibonacci_sphere(n_check)[idx]


def _patches(centres, radius, n=49):
    """Small patches of n directions (7x7 grid) within `radius` around each centre. Internal."""
    from .sampling import tangent_frames

    g = np.linspace(-radius, radius, int(round(np.sqrt(n))))
    gx, gy = np.meshgrid(g, g)
    local = np.stack([gx.ravel(), gy.ravel(), np.ones(gx.size)], -1)
    local /= np.linalg.norm(local, axis=1)[:, None]
    F = tangent_frames(centres)
    return np.einsum("cij,kj->cki", F, local).reshape(-1, 3)


def dering(coeffs, n_check=None, tol=1e-12, return_lambda=False, max_iter=60):
    """Minimal Sloan window that makes the reconstruction non-negative, per channel.

    Window h_l = 1/(1 + lambda l^2 (l+1)^2); lambda is the smallest value (bisection in
    log lambda to ~1e-6 relative) for which min f >= -tol*|c_0 y_0| on a dense spherical
    Fibonacci check set of `n_check` points (default default_check_count(order)), refined
    with small patches around the lowest check points (the true minimum lies between them).
    A channel that is already non-negative there is returned unchanged (lambda = 0).
    coeffs (n*n,) or (n*n, C); returns the same shape (and lambda per channel if
    return_lambda).  A channel with negative mean (c_0 < 0) cannot be deringed: ValueError.
    """
    c, order = as_coeffs(coeffs)
    n_check = default_check_count(order) if n_check is None else int(n_check)
    if n_check < 1:
        raise ValueError(f"n_check must be >= 1, got {n_check}")
    B0 = _check_basis(order, n_check)
    cols = c[:, None] if c.ndim == 1 else c
    out = cols.copy()
    l = np.arange(order, dtype=np.float64)
    lw = per_coefficient(l * l * (l + 1.0) ** 2)
    lambdas = np.zeros(cols.shape[1])
    y00 = 0.5 / np.sqrt(np.pi)
    spacing = np.sqrt(4.0 * np.pi / n_check)
    for ch in range(cols.shape[1]):
        cc = cols[:, ch]
        floor = -tol * abs(cc[0]) * y00
        B = B0

        def ok(lam):
            return (B @ (cc / (1.0 + lam * lw))).min() >= floor

        if ok(0.0):
            continue
        if cc[0] <= 0:
            raise ValueError(
                f"channel {ch}: mean (c_0 = {cc[0]:.6g}) is not positive, so no window can make "
                "the reconstruction non-negative")
        lo, hi = 0.0, 1e-3
        for it in range(5):
            hi = _bisect(ok, lo, hi, max_iter)
            if it == 4:
                break
            # refine the check set around its lowest points (the minimum lies between them)
            f = B0 @ (cc / (1.0 + hi * lw))
            worst = _patches(np.asarray(_worst_dirs(f, n_check)), spacing)
            Bp = _basis_unit(worst, order)
            if (Bp @ (cc / (1.0 + hi * lw))).min() >= floor:
                break
            B = np.concatenate([B, Bp])
            lo = hi
            hi = hi * 2.0
        lambdas[ch] = hi
        out[:, ch] = cc / (1.0 + hi * lw)
    out = out[:, 0] if c.ndim == 1 else out
    if return_lambda:
        return out, (lambdas[0] if c.ndim == 1 else lambdas)
    return out


__all__ = ["window", "apply_window", "dering", "default_check_count"]

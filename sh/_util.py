"""Shared validation helpers (internal)."""

import numpy as np

#: Highest supported order (bands l = 0 .. MAX_ORDER-1).  The trig-free float64
#: recurrence used by :func:`sh.basis` stays accurate far beyond this; the limit
#: only bounds memory/time of the (order**2)-sized tables.
MAX_ORDER = 128


def check_order(order, name="order"):
    """Validate an SH order (number of bands) and return it as int."""
    if isinstance(order, bool) or not isinstance(order, (int, np.integer)):
        raise ValueError(f"{name} must be an integer, got {order!r}")
    order = int(order)
    if order < 1 or order > MAX_ORDER:
        raise ValueError(
            f"{name} must be between 1 and MAX_ORDER={MAX_ORDER} (bands l = 0..order-1, "
            f"order**2 coefficients), got {order}")
    return order


def order_from_count(count, what="coeffs"):
    """Order n from a coefficient count n*n (ValueError if not a perfect square)."""
    n = int(round(np.sqrt(count)))
    if count < 1 or n * n != count:
        raise ValueError(
            f"{what} must have n*n entries along axis 0 (order n, index l(l+1)+m), got {count}")
    check_order(n, "order implied by " + what)
    return n


def as_coeffs(coeffs, what="coeffs"):
    """coeffs (n*n,) or (n*n, C) -> (float64 array, order)."""
    c = np.asarray(coeffs, dtype=np.float64)
    if c.ndim not in (1, 2):
        raise ValueError(f"{what} must be (n*n,) or (n*n, C), got shape {c.shape}")
    n = order_from_count(c.shape[0], what)
    bad = int(np.count_nonzero(~np.isfinite(c)))
    if bad:
        raise ValueError(f"{what} contains {bad} non-finite value(s) (NaN/Inf)")
    return c, n


def unit_dirs(dirs, what="dirs"):
    """(N,3) or (3,) -> float64 (N,3) unit vectors.

    Non-unit vectors are normalized (overflow/underflow safe: scaled by their
    largest component first).  Zero or non-finite vectors raise ValueError.
    """
    d = np.asarray(dirs, dtype=np.float64)
    if d.ndim == 1:
        d = d[None, :]
    if d.ndim != 2 or d.shape[1] != 3:
        raise ValueError(f"{what} must have shape (N, 3) or (3,), got {np.shape(dirs)}")
    finite = np.isfinite(d).all(axis=1)
    scale = np.max(np.abs(d), axis=1)
    bad = ~finite | (scale == 0)
    if bad.any():
        nz = int(np.count_nonzero(~finite))
        nzero = int(np.count_nonzero(bad)) - nz
        raise ValueError(
            f"{what}: {int(np.count_nonzero(bad))} of {len(d)} vectors cannot be normalized "
            f"({nz} non-finite, {nzero} zero-length)")
    d = d / scale[:, None]
    d /= np.sqrt(np.einsum("ij,ij->i", d, d))[:, None]
    return d


def band_index(order):
    """l for every coefficient index i = l(l+1)+m: int array (order**2,)."""
    return np.repeat(np.arange(order), 2 * np.arange(order) + 1)


def m_index(order):
    """m for every coefficient index i = l(l+1)+m: int array (order**2,)."""
    return np.concatenate([np.arange(-l, l + 1) for l in range(order)])

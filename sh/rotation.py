"""SH rotation matrices.

Definition (fixed): for a proper rotation R (3x3), D = rotation(R, n) is the block-diagonal
(n*n, n*n) matrix such that D @ c are the coefficients of the rotated environment
g(w) = f(R^T w) when c are the coefficients of f.  Equivalently, for every direction v

    basis(R v) = D(R) basis(v)       (column vectors; in row form basis(v @ R.T) = basis(v) @ D.T)

and D(R1 R2) = D(R1) D(R2), D(R^T) = D(R)^T.

Method: exact quadrature, no Euler angles (so no gimbal-lock special cases).  Per band l,
D_l[i, j] = integral y_i(w) y_j(R^T w) dw; the integrand is a polynomial of degree 2l <= 2(n-1),
integrated exactly by Gauss-Legendre (n nodes in cos theta) x (2n-1) uniform nodes in phi.
The nodes and weighted basis values are cached per order; a call evaluates the basis at the
n(2n-1) rotated nodes and does one small matrix product per band (~0.1 ms at order 9).
Rounding error ~1e-14 at order 16.  Cost grows like n^5 (seconds around order 64).
"""

import functools

import numpy as np

from ._util import check_order
from .basis import _basis_t

#: Largest max |R^T R - I| accepted (and repaired by SVD re-orthonormalization).
ORTHONORMAL_TOL = 1e-3

_PT_CHUNK = 8192


@functools.lru_cache(maxsize=8)
def _nodes(order):
    """Quadrature nodes (N,3) exact to degree 2(order-1), and weighted basis (n*n, N)."""
    x, wx = np.polynomial.legendre.leggauss(order)
    nphi = 2 * order - 1
    phi = 2.0 * np.pi * np.arange(nphi) / nphi
    st = np.sqrt(np.maximum(0.0, 1.0 - x * x))
    v = np.empty((order, nphi, 3))
    v[..., 0] = st[:, None] * np.cos(phi)
    v[..., 1] = st[:, None] * np.sin(phi)
    v[..., 2] = x[:, None]
    v = v.reshape(-1, 3)
    w = np.repeat(wx * (2.0 * np.pi / nphi), nphi)
    yw = _basis_t(v, order) * w
    v.setflags(write=False)
    yw.setflags(write=False)
    return v, yw


def check_rotation(R, tol=ORTHONORMAL_TOL):
    """Validate a 3x3 proper rotation; return it as float64, re-orthonormalized if needed.

    Nearly orthonormal input (max |R^T R - I| <= tol) is projected to the nearest rotation
    with an SVD (R = U V^T).  Non-finite entries, far-from-orthonormal matrices and
    reflections (det < 0) raise ValueError.
    """
    R = np.asarray(R, dtype=np.float64)
    if R.shape != (3, 3):
        raise ValueError(f"rotation matrix must be 3x3, got shape {R.shape}")
    bad = int(np.count_nonzero(~np.isfinite(R)))
    if bad:
        raise ValueError(f"rotation matrix has {bad} non-finite entr{'y' if bad == 1 else 'ies'}")
    err = np.abs(R.T @ R - np.eye(3)).max()
    if err > tol:
        raise ValueError(
            f"matrix is not orthonormal: max |R^T R - I| = {err:.3g} > tolerance {tol:g} "
            "(scale/shear must be removed before rotating SH)")
    det = np.linalg.det(R)
    if det < 0:
        raise ValueError(f"matrix is a reflection (det = {det:.6f} < 0); SH rotation needs a proper rotation")
    if err > 1e-14:
        u, _, vt = np.linalg.svd(R)
        R = u @ vt
    return R


def rotation(R, order):
    """Block-diagonal SH rotation matrix D (order**2, order**2) for a 3x3 rotation R.

    D @ c = coefficients of g(w) = f(R^T w) (the environment rotated by R); equivalently
    basis(R v) = D basis(v) and D(R1 R2) = D(R1) D(R2).  CS phase, index l(l+1)+m.
    R must be a proper rotation; near-orthonormal input is re-orthonormalized by SVD
    (see check_rotation).  Exact to rounding (quadrature of degree 2(order-1)).
    """
    order = check_order(order)
    R = check_rotation(R)
    v, yw = _nodes(order)
    nn = order * order
    D = np.zeros((nn, nn))
    npts = v.shape[0]
    for p0 in range(0, npts, _PT_CHUNK):
        p1 = min(p0 + _PT_CHUNK, npts)
        yr = _basis_t(v[p0:p1] @ R, order)  # y(R^T v_k), (n*n, N)
        ywc = yw[:, p0:p1]
        for l in range(order):
            s = slice(l * l, (l + 1) * (l + 1))
            D[s, s] += ywc[s] @ yr[s].T
    D[0, 0] = 1.0
    return D


def rotation_z(angle):
    """3x3 rotation about +Z by `angle` radians (counter-clockwise seen from +Z)."""
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def rotate(coeffs, R):
    """Rotate coefficients (n*n,) or (n*n, C): returns rotation(R, n) @ coeffs."""
    from ._util import as_coeffs

    c, order = as_coeffs(coeffs)
    return rotation(R, order) @ c


__all__ = ["rotation", "rotate", "rotation_z", "check_rotation", "ORTHONORMAL_TOL"]

"""Clamped-cosine convolution (irradiance), phase conversion, Ramamoorthi-Hanrahan form.

E(n) = integral L(w) max(n.w, 0) dw has coefficients E_lm = A_l L_lm (Funk-Hecke) with
A_0 = pi, A_1 = 2pi/3, A_2 = pi/4, A_l = 0 for odd l > 1 and A_{l+2} = -A_l (l-1)/(l+4) for
even l >= 2 (pi/4, -pi/24, pi/64, ...).  Lighting as baked by Cycles (Diffuse, no Color) is E/pi.

Do not confuse A_l with the SH coefficients of max(z, 0) itself, which are
A_l sqrt((2l+1)/(4 pi)) on m = 0 (0.886227, 1.023327, 0.495416, ...).
"""

import numpy as np

from ._util import as_coeffs, band_index, check_order, m_index, unit_dirs
from .basis import _basis_unit


def cosine_convolution_weights(order):
    """Per-band Funk-Hecke multipliers A_l (order,) of the clamped cosine max(cos, 0)."""
    order = check_order(order)
    A = np.zeros(order)
    A[0] = np.pi
    if order > 1:
        A[1] = 2.0 * np.pi / 3.0
    if order > 2:
        A[2] = np.pi / 4.0
    for l in range(2, order - 2, 2):
        A[l + 2] = -A[l] * (l - 1.0) / (l + 4.0)
    return A


def per_coefficient(band_values):
    """Expand per-band values (n,) to per-coefficient (n*n,) (value of band l at index l(l+1)+m)."""
    b = np.asarray(band_values, dtype=np.float64)
    if b.ndim != 1 or b.size < 1:
        raise ValueError(f"band_values must be a non-empty 1-D array, got shape {b.shape}")
    return b[band_index(b.size)]


def irradiance(coeffs):
    """Irradiance coefficients E_lm = A_l L_lm of radiance coefficients L (n*n,) or (n*n, C).

    E(n) = integral L(w) max(n.w, 0) dw; evaluate(irradiance(L), normals) gives E.
    Works for any order (odd bands > 1 vanish).  Lighting (Cycles Diffuse bake) = E / pi.
    """
    c, order = as_coeffs(coeffs)
    a = per_coefficient(cosine_convolution_weights(order))
    return c * (a if c.ndim == 1 else a[:, None])


def clamped_cosine_coeffs(order):
    """SH coefficients (order**2,) of the zonal function max(z, 0) (lobe about +Z).

    Non-zero only for m = 0: A_l sqrt((2l+1)/(4 pi)) = 0.886227, 1.023327, 0.495416, 0, ...
    """
    order = check_order(order)
    A = cosine_convolution_weights(order)
    l = np.arange(order)
    out = np.zeros(order * order)
    out[l * l + l] = A * np.sqrt((2.0 * l + 1.0) / (4.0 * np.pi))
    return out


def cosine_lobe(normals, order):
    """SH coefficients (N, order**2) of max(n.w, 0) as a function of w, for each normal n.

    By the addition theorem the projection is sum_lm A_l y_lm(n) y_lm(w), so the coefficient
    of index i is A_l(i) y_i(n).  Unshadowed diffuse transfer: E(n) = cosine_lobe(n) @ L.
    Normals are normalized; zero/non-finite rejected.  A single (3,) normal gives (1, n*n).
    """
    order = check_order(order)
    d = unit_dirs(normals, "normals")
    return _basis_unit(d, order) * per_coefficient(cosine_convolution_weights(order))


def convert_phase(coeffs, axis=0):
    """Negate every coefficient with odd m (Condon-Shortley <-> no-phase); its own inverse.

    coeffs has the n*n coefficient index along `axis` (default 0: (n*n,) or (n*n, C); use
    axis=-1 for (N, n*n) transfer vectors).
    """
    c = np.array(coeffs, dtype=np.float64, copy=True)
    if c.ndim == 0:
        raise ValueError("coeffs must be an array with an n*n coefficient axis")
    from ._util import order_from_count

    order = order_from_count(c.shape[axis])
    odd = (m_index(order) % 2) != 0
    sl = [slice(None)] * c.ndim
    sl[axis] = odd
    c[tuple(sl)] *= -1.0
    return c


_RH_C = (0.429043, 0.511664, 0.743125, 0.886227, 0.247708)


def rh_irradiance(coeffs_no_phase_order3, normals):
    """Ramamoorthi-Hanrahan 2001 quadratic form E(n) from 9 NO-PHASE coefficients.

    coeffs: (9,) or (9, C) in RH's own convention (y_1^1 = +0.488603 x, y_1^-1 = +0.488603 y,
    y_2^{+-1} = +1.092548 xz / yz), index l(l+1)+m.  Convert CS coefficients first with
    convert_phase().  Uses c1..c5 = 0.429043, 0.511664, 0.743125, 0.886227, 0.247708.
    Returns (N,) or (N, C).
    """
    c, order = as_coeffs(coeffs_no_phase_order3)
    if order != 3:
        raise ValueError(f"rh_irradiance needs exactly 9 coefficients (order 3), got {order * order}")
    d = unit_dirs(normals, "normals")
    x, y, z = d[:, 0], d[:, 1], d[:, 2]
    if c.ndim == 2:
        x, y, z = x[:, None], y[:, None], z[:, None]
    c1, c2, c3, c4, c5 = _RH_C
    L00, L1m1, L10, L11, L2m2, L2m1, L20, L21, L22 = c
    return (c1 * L22 * (x * x - y * y) + c3 * L20 * z * z + c4 * L00 - c5 * L20
            + 2.0 * c1 * (L2m2 * x * y + L21 * x * z + L2m1 * y * z)
            + 2.0 * c2 * (L11 * x + L1m1 * y + L10 * z))


__all__ = ["irradiance", "cosine_convolution_weights", "per_coefficient", "clamped_cosine_coeffs",
           "cosine_lobe", "convert_phase", "rh_irradiance"]

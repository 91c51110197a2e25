"""How many SH bands a lighting needs: the truncation error of irradiance, predicted from the coefficients alone.

Irradiance E(n) = integral L(w) max(n.w, 0) dw has SH coefficients E_lm = A_l L_lm (Funk-Hecke, ``irradiance``).
By Parseval (the basis is orthonormal), the mean over all normals of |E|^2 is (1/4pi) sum_lm A_l^2 |L_lm|^2, so the
relative RMS (over the whole sphere of normals, uniformly) of the **unshadowed irradiance** error made by keeping the
bands l < n is

    err(n) = sqrt( sum_{l >= n} A_l^2 P_l ) / sqrt( sum_l A_l^2 P_l ),     P_l = sum_m |L_lm|^2

computed from one projection at a high order (e.g. 16: A_l decays like l^-5/2, so the bands beyond 16 hold a
negligible part of the irradiance even for a sun). No evaluation, no sampling: microseconds.

Channels (``channels=``):
- ``'luminance'`` (default): the coefficients are first combined to luminance Y = 0.2126 R + 0.7152 G + 0.0722 B
  (linear, so this is exactly the error of the luminance of the irradiance). What the eye sees; a dim channel with a
  large relative error does not dominate.
- ``'rgb'``: the RGB error energy over the RGB energy (RMS over normals and channels together).
- ``'max'``: the worst channel's own relative error (the most conservative).

A split-off part (a sun handled exactly, ``sh.sun``) is not truncated: pass the remaining coefficients as ``coeffs``
and the full lighting (remaining + sun) as ``total``, which sets the denominator.
"""

import numpy as np

from ._util import as_coeffs, band_index
from .irradiance import cosine_convolution_weights

LUMINANCE = np.array([0.2126, 0.7152, 0.0722])
CHANNELS = ("luminance", "rgb", "max")


def _channels(c, channels):
    """(n*n, K) array of the coefficients to measure: one column for 'luminance'/'rgb'-summed, C for 'max'."""
    if channels not in CHANNELS:
        raise ValueError(f"channels must be one of {CHANNELS}, got {channels!r}")
    if c.ndim == 1:
        return c[:, None]
    if channels == "luminance" and c.shape[1] == 3:
        return (c @ LUMINANCE)[:, None]
    return c


def band_power(coeffs, channels="luminance"):
    """Per-band power P_l = sum_m |L_lm|^2, (order,) or (order, C) for channels='max' (per channel).

    For 'rgb' the channels' powers are summed; for 'luminance' the power of the luminance coefficients.
    """
    c, order = as_coeffs(coeffs)
    x = _channels(c, channels)
    p = np.zeros((order, x.shape[1]))
    np.add.at(p, band_index(order), x * x)
    if channels == "max":
        return p
    return p.sum(axis=1)


def irradiance_band_energy(coeffs, channels="luminance"):
    """A_l^2 P_l: the share of band l in the mean squared irradiance (times 4 pi), (order,) or (order, C)."""
    p = band_power(coeffs, channels)
    A = cosine_convolution_weights(p.shape[0])
    return p * (A * A if p.ndim == 1 else (A * A)[:, None])


def truncation_error_from_energy(energy, orders, total_energy=None):
    """Relative RMS irradiance error of keeping bands l < n, for each n in ``orders``, from band energies A_l^2 P_l.

    ``energy`` (L,) or (L, C); ``total_energy`` (L', ) or (L', C), any number of bands: the band energies of the
    full lighting (the denominator), default ``energy`` itself.
    Orders beyond the bands given have zero error. With C columns (channels='max'), the worst column is returned.
    """
    e = np.asarray(energy, dtype=np.float64)
    if e.ndim == 1:
        e = e[:, None]
    if total_energy is None:
        tot = e.sum(axis=0)
    else:
        t = np.asarray(total_energy, dtype=np.float64)
        tot = (t[:, None] if t.ndim == 1 else t).sum(axis=0)
    tail = np.concatenate([np.cumsum(e[::-1], axis=0)[::-1], np.zeros((1, e.shape[1]))])   # tail[n] = sum l >= n
    scalar = np.ndim(orders) == 0
    n = np.clip(np.atleast_1d(np.asarray(orders, dtype=np.int64)), 0, e.shape[0])
    with np.errstate(invalid="ignore", divide="ignore"):
        r = np.sqrt(np.maximum(tail[n], 0.0) / np.where(tot > 0, tot, 1.0))
    r = np.where(tot > 0, r, 0.0).max(axis=1)
    return float(r[0]) if scalar else r


def irradiance_truncation_error(coeffs, orders, total=None, channels="luminance"):
    """Predicted relative RMS (over all normals) of the unshadowed irradiance error of order n lighting.

    ``coeffs``: (N*N,) or (N*N, C) radiance coefficients at a high order N (the reference); ``orders``: an int or a
    sequence of orders n <= N. ``total``: the full lighting's coefficients when ``coeffs`` is only the part that is
    truncated (e.g. the environment without its split-off sun); any order. Returns a float or an array.
    """
    e = irradiance_band_energy(coeffs, channels)
    tot = None if total is None else irradiance_band_energy(total, channels)
    return truncation_error_from_energy(e, orders, tot)


def choose_order(coeff_sets, budget, max_order=None, totals=None, channels="luminance", min_order=1):
    """The lowest order whose predicted irradiance truncation error is at most ``budget`` (a fraction, 0.02 = 2%)
    for every lighting in ``coeff_sets`` (the worst one counts: e.g. the daytime keys).

    Returns (order, worst predicted error at that order). When no order up to ``max_order`` (default: the order of
    the coefficients) meets the budget, returns max_order and its error. ``totals``: per set, the full lighting when
    the set is a remainder (see :func:`irradiance_truncation_error`).
    """
    sets = [np.asarray(c, dtype=np.float64) for c in coeff_sets]
    if not sets:
        raise ValueError("choose_order needs at least one set of coefficients")
    totals = list(totals) if totals is not None else [None] * len(sets)
    top = min(int(round(np.sqrt(s.shape[0]))) for s in sets)
    max_order = top if max_order is None else max(1, int(max_order))
    orders = np.arange(max(1, int(min_order)), max_order + 1)
    worst = np.zeros(len(orders))
    for c, t in zip(sets, totals):
        worst = np.maximum(worst, irradiance_truncation_error(c, orders, t, channels))
    ok = np.flatnonzero(worst <= budget)
    i = int(ok[0]) if ok.size else len(orders) - 1
    return int(orders[i]), float(worst[i])


__all__ = ["band_power", "irradiance_band_energy", "truncation_error_from_energy", "irradiance_truncation_error",
           "choose_order", "LUMINANCE", "CHANNELS"]

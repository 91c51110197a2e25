"""Split a dominant sun out of an equirectangular environment, as an exact directional light.

A sun a few pixels wide holds most of a sunny HDRI's energy and needs many SH bands (its irradiance is a clamped
cosine, whose coefficients decay slowly). Handled as a directional light of RGB flux F in direction s, it adds

    lighting(n) = F max(n.s, 0) V_s / pi          (V_s: the vertex's visibility of the sun, 1 unshadowed)

exactly, and only the remaining (smooth) environment is projected to SH.

Detection (:func:`detect_sun`), on pixels (H, W, C>=3) in the add-on's equirect convention (row 0 = +Z):
1. the peak is the brightest pixel by luminance (0.2126 R + 0.7152 G + 0.0722 B);
2. the local background is the per-channel median of an annulus around it (``radius`` to ``2 radius``);
3. the sun region is the cap of angular ``radius`` (default 3 degrees) around the peak; there every pixel is
   clamped to at most the background, per channel (``min(pixel, background)``), and the removed excess is the
   sun: flux F = sum (pixel - clamped) dOmega (per channel; dOmega the Fejer/equirect quadrature weights used by
   ``project_equirect``), direction s = the luminance-excess-weighted centroid of the pixel directions, normalized.
The remaining image plus the directional term equals the original up to the sun's finite width (a cap of radius r
seen as a delta: an irradiance error of order r^2/4, 0.07% at 3 degrees).

Whether splitting helps is decided from the numbers (``sh.truncation``): the caller compares the predicted irradiance
error with and without the split at the order that will be used (``irradiance_truncation_error`` of the remainder
against the full lighting) and keeps the split only when it is lower.
"""

import math

import numpy as np

from .basis import basis
from .projection import equirect_directions, fejer1_weights
from .truncation import LUMINANCE

DEFAULT_RADIUS = math.radians(3.0)


class Sun:
    """A directional light: ``direction`` (3,) unit, ``flux`` (C,) = integral of the removed radiance, ``pixels``
    (number of pixels in the region), ``solid_angle`` of the region, ``fraction`` of the map's luminous flux."""

    def __init__(self, direction, flux, pixels, solid_angle, fraction):
        self.direction = np.asarray(direction, dtype=np.float64)
        self.flux = np.asarray(flux, dtype=np.float64)
        self.pixels = int(pixels)
        self.solid_angle = float(solid_angle)
        self.fraction = float(fraction)

    def coefficients(self, order):
        """SH radiance coefficients (order**2, C) of the directional light: flux * y(direction)."""
        return sun_coefficients(self.direction, self.flux, order)

    def __repr__(self):
        return (f"Sun(direction={np.round(self.direction, 4).tolist()}, flux={np.round(self.flux, 4).tolist()}, "
                f"pixels={self.pixels}, fraction={self.fraction:.3f})")


def pixel_solid_angles(H, W):
    """(H, W) quadrature weights of ``project_equirect`` (they sum to 4 pi)."""
    return fejer1_weights(H)[:, None] * np.full(W, 2.0 * math.pi / W)[None, :]


def detect_sun(pixels, radius=DEFAULT_RADIUS):
    """Find the brightest compact region and remove it: returns (remaining pixels (H, W, C) float64, Sun or None).

    None (and the pixels unchanged) when the map has no positive peak above its local background.
    """
    px = np.array(pixels, dtype=np.float64, copy=True)
    if px.ndim != 3 or px.shape[2] < 3:
        raise ValueError(f"pixels must be (H, W, C>=3), got shape {px.shape}")
    H, W, C = px.shape
    Y = px[..., :3] @ LUMINANCE
    dO = pixel_solid_angles(H, W)
    j, i = np.unravel_index(int(np.argmax(Y)), Y.shape)
    D = equirect_directions(H, W)
    cos_r = D @ D[j, i]
    inside = cos_r >= math.cos(radius)
    ring = (cos_r < math.cos(radius)) & (cos_r >= math.cos(2.0 * radius))
    if not ring.any():
        return px, None
    bg = np.median(px[ring], axis=0)                       # (C,)
    if not Y[j, i] > float(bg[:3] @ LUMINANCE):
        return px, None
    region = px[inside]
    clamped = np.minimum(region, bg[None, :])
    excess = (region - clamped) * dO[inside][:, None]      # (P, C) radiance x solid angle removed
    flux = excess.sum(axis=0)
    wY = excess[:, :3] @ LUMINANCE
    if not wY.sum() > 0:
        return px, None
    d = (D[inside] * wY[:, None]).sum(axis=0)
    d /= np.linalg.norm(d)
    px[inside] = clamped
    total = float((Y * dO).sum())
    sun = Sun(d, flux, int(inside.sum()), float(dO[inside].sum()), float(wY.sum()) / total if total > 0 else 0.0)
    return px, sun


def sun_coefficients(direction, flux, order):
    """SH coefficients (order**2, C) of flux * delta(w - direction): flux * y(direction)."""
    y = basis(np.asarray(direction, dtype=np.float64).reshape(1, 3), order)[0]
    return y[:, None] * np.asarray(flux, dtype=np.float64).reshape(1, -1)


def sun_lighting(normals, direction, flux, visibility=None):
    """Lighting (V, C) of a directional light: flux * max(n.s, 0) * V / pi (what a Cycles Diffuse bake returns)."""
    n = np.asarray(normals, dtype=np.float64)
    t = np.maximum(n @ np.asarray(direction, dtype=np.float64), 0.0) / math.pi
    if visibility is not None:
        t = t * np.asarray(visibility, dtype=np.float64)
    return t[:, None] * np.asarray(flux, dtype=np.float64)[None, :]


__all__ = ["Sun", "detect_sun", "sun_coefficients", "sun_lighting", "pixel_solid_angles", "DEFAULT_RADIUS"]

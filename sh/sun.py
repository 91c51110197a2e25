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
    (number of pixels in the region), ``solid_angle`` of the region, ``fraction`` of the map's luminous flux,
    ``radius``: the angular radius (radians) of the uniform disc with the excess's spread (:func:`disc_radius`)."""

    def __init__(self, direction, flux, pixels, solid_angle, fraction, radius=0.0):
        self.direction = np.asarray(direction, dtype=np.float64)
        self.flux = np.asarray(flux, dtype=np.float64)
        self.pixels = int(pixels)
        self.solid_angle = float(solid_angle)
        self.fraction = float(fraction)
        self.radius = float(radius)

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
    sun = Sun(d, flux, int(inside.sum()), float(dO[inside].sum()), float(wY.sum()) / total if total > 0 else 0.0,
              disc_radius(D[inside], wY, d, dO[inside]))
    return px, sun


def disc_radius(directions, weights, centre, solid_angles=None):
    """The angular radius (radians) of the uniform disc whose weighted mean squared angle from ``centre`` equals
    that of ``directions`` (P, 3) with ``weights`` (P,): for a small uniform disc of radius a, mean theta^2 =
    a^2 / 2, so a = sqrt(2 mean theta^2). With ``solid_angles`` (P,) each direction stands for a pixel of that size
    (its own mean theta^2 about its centre, a disc of the same area's: dOmega / (2 pi)), so a sun within one pixel
    gets the pixel's size: the extent from which the map's own light arrives."""
    w = np.asarray(weights, dtype=np.float64)
    if not w.sum() > 0:
        return 0.0
    theta = np.arccos(np.clip(np.asarray(directions, dtype=np.float64) @ centre, -1.0, 1.0))
    spread = theta * theta
    if solid_angles is not None:
        spread = spread + np.asarray(solid_angles, dtype=np.float64) / (2.0 * math.pi)
    return float(math.sqrt(2.0 * float((w * spread).sum()) / float(w.sum())))


def disc_directions(centre, radius, limb, xi):
    """Directions over the disc of angular ``radius`` around the unit ``centre`` (3,), distributed like its radiance
    1 - limb (1 - sqrt(1 - (theta / radius)^2)) (``limb`` 0: uniform in solid angle; Cycles' Sky Texture sun: 0.6),
    one per row of ``xi`` (K, 2) in [0, 1)^2 (stratified points give stratified directions): xi_0 picks the angle
    from the centre by the radiance's cumulative distribution over t = (1 - cos theta) / (1 - cos radius) (uniform in
    solid angle), xi_1 the azimuth 2 pi xi_1. Radius 0 gives ``centre`` K times."""
    c = np.asarray(centre, dtype=np.float64)
    xi = np.asarray(xi, dtype=np.float64).reshape(-1, 2)
    t = _limb_inverse(float(radius), float(limb), xi[:, 0]) if limb > 0 else xi[:, 0]
    cos_t = 1.0 - t * (1.0 - math.cos(float(radius)))
    sin_t = np.sqrt(np.maximum(0.0, 1.0 - cos_t * cos_t))
    phi = 2.0 * math.pi * xi[:, 1]
    t1 = np.cross(c, [1.0, 0.0, 0.0] if abs(c[0]) < 0.9 else [0.0, 1.0, 0.0])
    t1 /= np.linalg.norm(t1)
    t2 = np.cross(c, t1)
    return (cos_t[:, None] * c + (sin_t * np.cos(phi))[:, None] * t1 + (sin_t * np.sin(phi))[:, None] * t2)


def _limb_inverse(radius, limb, u, steps=2048):
    """t in [0, 1] (solid-angle fraction of the disc) at which the limb-darkened radiance's cumulative distribution
    reaches ``u`` (tabulated, inverted by linear interpolation)."""
    t = np.linspace(0.0, 1.0, steps + 1)
    theta = np.arccos(np.clip(1.0 - t * (1.0 - math.cos(radius)), -1.0, 1.0))
    q = np.clip(theta / radius, 0.0, 1.0) if radius > 0 else np.zeros_like(t)
    radiance = 1.0 - limb * (1.0 - np.sqrt(1.0 - q * q))
    cdf = np.concatenate([[0.0], np.cumsum(0.5 * (radiance[1:] + radiance[:-1]))])
    return np.interp(u, cdf / cdf[-1], t)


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


__all__ = ["Sun", "detect_sun", "disc_radius", "disc_directions", "sun_coefficients", "sun_lighting", "pixel_solid_angles", "DEFAULT_RADIUS"]

# SPDX-License-Identifier: GPL-3.0-or-later
"""The light of Point, Spot and Area lamps as Cycles computes it (numpy only): the unshadowed lighting of a unit of
a lamp's Color x Power at receiver points, and the points over the lamp that shadow rays go to, with their weights.

Units (checked against Cycles Diffuse bakes on both Blender versions, to 1e-4; ``bake.scene.lamps`` reads the lamps):

- **Point** of power P, radius 0: an isotropic point of intensity P / (4 pi). Radius r: Soft Falloff on (Blender's
  default) a disc of radius r facing the receiver, off a sphere, either with radiance P / (4 pi^2 r^2).
- **Spot**: a Point times smoothstep((cos a - cos(size / 2)) / ((1 - cos(size / 2)) blend)), a the angle between
  the lamp's -Z and the direction from the lamp's point to the receiver (in the lamp's scaled frame, as Cycles).
- **Area** of power P and area A (its X and Y scale included; Disk and Ellipse pi / 4 of the box): one-sided
  (it lights what lies on its -Z side) with radiance P / (pi A) (a Spread under 180 degrees is not modelled).
- Normalize off (Blender 5.0): the radiance of a unit lamp times its area (4 pi r^2, or 4 at radius 0, for Points).

The lighting of a receiver x (normal n) is (1/pi) integral L cos dw = L F, F the form factor of the lamp's shape
seen from x: Lambert's formula over the shape's polygon (a Disk, Ellipse, disc or sphere as a 32-gon of the same
area), clipped to x's upper hemisphere. Its shadow: the baked column is U x S, U this unshadowed lighting and
S = sum_i w_i a_i V_i / sum_i w_i over points y_i on the lamp, w_i the integrand (cos at x times cos at y over the
squared distance, uniform points on a shape; cos at x for a sphere's cone of directions), a_i the spot
attenuation and V_i whether the ray from x reaches y_i: exact in the lit and in the fully shadowed parts, and the
attenuation over a large lamp is sampled with the shadows.
"""

import math

import numpy as np

SIDES = 32          # the polygon standing for a disc, an ellipse or a sphere's cone
_AREA_SCALE = math.sqrt(2 * math.pi / (SIDES * math.sin(2 * math.pi / SIDES)))     # its radius for the same area


def _unit(v):
    n = np.linalg.norm(v, axis=-1, keepdims=True)
    return v / np.where(n > 0, n, 1.0)


def _perpendicular(w):
    """Two unit vectors (n, 3) each perpendicular to the unit vectors w (n, 3) and to each other."""
    helper = np.where(np.abs(w[:, 2:3]) < 0.9, [[0.0, 0.0, 1.0]], [[1.0, 0.0, 0.0]])
    u = _unit(np.cross(w, helper))
    return u, np.cross(w, u)


def _area_axes(lamp):
    """(centre, half extent along u (3,), along v (3,), emitting normal (3,), area) of an Area lamp."""
    m = lamp.matrix
    eu, ev = m[:3, 0] * lamp.size[0] / 2, m[:3, 1] * lamp.size[1] / 2
    area = 4 * np.linalg.norm(eu) * np.linalg.norm(ev) * (math.pi / 4 if lamp.ellipse else 1.0)
    return m[:3, 3], eu, ev, _unit(-m[:3, 2]), area


def radiance(lamp):
    """The radiance of a unit of the lamp's Color x Power over its shape (a radius-0 Point or Spot: its
    intensity)."""
    if lamp.kind == 'AREA':
        area = _area_axes(lamp)[4]
        return 1.0 / math.pi if not lamp.normalize else 1.0 / (math.pi * max(area, 1e-30))
    if lamp.radius <= 0:
        return 1.0 / math.pi if not lamp.normalize else 1.0 / (4 * math.pi)
    return 1.0 / math.pi if not lamp.normalize else 1.0 / (4 * math.pi ** 2 * lamp.radius ** 2)


def _circle(centre, u, v, radius):
    """(n, SIDES, 3) the area-preserving polygon of circles (centre (n, 3), axes u, v (n, 3), radius (n,))."""
    phi = 2 * math.pi * np.arange(SIDES) / SIDES
    r = (radius * _AREA_SCALE)[:, None, None]
    return centre[:, None, :] + r * (np.cos(phi)[None, :, None] * u[:, None, :] + np.sin(phi)[None, :, None] *
                                     v[:, None, :])


def polygon(lamp, P):
    """(n, K, 3) the polygon of the lamp's shape as receivers P (n, 3) see it (a Point's or Spot's disc faces
    each receiver)."""
    n = len(P)
    if lamp.kind == 'AREA':
        c, eu, ev, _nrm, _a = _area_axes(lamp)
        if lamp.ellipse:
            phi = 2 * math.pi * np.arange(SIDES) / SIDES
            ring = c + _AREA_SCALE * (np.cos(phi)[:, None] * eu + np.sin(phi)[:, None] * ev)
        else:
            ring = c + np.array([eu + ev, -eu + ev, -eu - ev, eu - ev])
        return np.broadcast_to(ring, (n, len(ring), 3))
    c = lamp.position
    to = c[None, :] - P
    d = np.linalg.norm(to, axis=1)
    w = _unit(to)
    u, v = _perpendicular(w)
    radius = np.full(n, lamp.radius)
    if lamp.sphere:                       # the cone of the sphere, as a disc through its centre
        s = np.clip(lamp.radius / np.maximum(d, 1e-30), 0.0, 1.0 - 1e-9)
        radius = d * s / np.sqrt(1 - s * s)
    return _circle(np.broadcast_to(c, (n, 3)), u, v, radius)


def form_factor(poly, P, N):
    """(n,) (1/pi) integral cos dw over each polygon (n, K, 3) seen from P (n, 3) with normal N (n, 3), clipped to
    the upper hemisphere (Lambert's formula)."""
    rel = poly - P[:, None, :]
    h = np.einsum("nkj,nj->nk", rel, N)
    rel, count = _clipped(rel, h)
    K = rel.shape[1]
    R = _unit(rel)
    j = np.arange(K)[None, :]
    nxt = np.where(j + 1 < count[:, None], j + 1, 0)
    Rn = np.take_along_axis(R, nxt[:, :, None], axis=1)
    theta = np.arccos(np.clip(np.einsum("nkj,nkj->nk", R, Rn), -1.0, 1.0))
    g = _unit(np.cross(R, Rn))
    terms = np.where(j < count[:, None], theta * np.einsum("nkj,nj->nk", g, N), 0.0)
    return np.abs(terms.sum(axis=1)) / (2 * math.pi)


def _clipped(rel, h):
    """The polygons rel (n, K, 3) clipped to h >= 0 (h (n, K) their vertices' heights): (n, 2K, 3) vertices,
    the first ``count`` (n,) of each row in order."""
    n, K = h.shape
    nxt, hn = np.roll(rel, -1, axis=1), np.roll(h, -1, axis=1)
    keep = h >= 0
    cross = keep != (hn >= 0)
    t = h / np.where(cross, h - hn, 1.0)
    inter = rel + t[:, :, None] * (nxt - rel)
    out = np.stack([rel, inter], axis=2).reshape(n, 2 * K, 3)
    valid = np.stack([keep, cross], axis=2).reshape(n, 2 * K)
    order = np.argsort(~valid, axis=1, kind="stable")
    return np.take_along_axis(out, order[:, :, None], axis=1), valid.sum(axis=1)


def unshadowed(lamp, P, N):
    """(n,) the lighting of a unit of the lamp's Color x Power at receivers P (n, 3), normals N (n, 3), before its
    spot attenuation and its shadows."""
    L = radiance(lamp)
    to = lamp.position[None, :] - P
    d = np.linalg.norm(to, axis=1)
    if lamp.kind == 'AREA':
        front = np.einsum("nj,j->n", -to, _area_axes(lamp)[3]) > 0          # one-sided: its -Z side
        out = np.zeros(len(P))
        if front.any():
            out[front] = L * form_factor(polygon(lamp, P[front]), P[front], N[front])
        return out
    if lamp.radius <= 0:
        cos = np.einsum("nj,nj->n", to, N) / np.maximum(d, 1e-30)
        return L * np.maximum(cos, 0.0) / (math.pi * np.maximum(d, 1e-30) ** 2)
    out = L * form_factor(polygon(lamp, P), P, N)
    if lamp.sphere:
        out[d <= lamp.radius] = L                # inside the sphere: light from the whole hemisphere
    return out


def _smoothstep(x):
    x = np.clip(x, 0.0, 1.0)
    return x * x * (3 - 2 * x)


def attenuation(lamp, y, P):
    """(...) the spot attenuation of light leaving lamp points y (..., 3) toward receivers P (..., 3) (1 for the
    other lamps: an Area lamp's Spread is not modelled, ``lamps.unsupported`` names it)."""
    out_dir = P - y
    if lamp.kind == 'SPOT':
        local = _unit(np.einsum("ij,...j->...i", np.linalg.inv(lamp.matrix[:3, :3]), out_dir))
        cos_half, blend = lamp.spot
        z = -local[..., 2]
        if blend <= 0:
            return (z > cos_half).astype(np.float64)
        return _smoothstep((z - cos_half) / ((1 - cos_half) * blend))
    return np.ones(out_dir.shape[:-1])


def _disc(xi):
    """Uniform points (..., 2) on the unit disc (concentric map of xi (..., 2) in [0, 1))."""
    a, b = 2 * xi[..., 0] - 1, 2 * xi[..., 1] - 1
    first = np.abs(a) > np.abs(b)
    r = np.where(first, a, b)
    phi = np.where(first, (math.pi / 4) * b / np.where(a != 0, a, 1), math.pi / 2 - (math.pi / 4) * a /
                   np.where(b != 0, b, 1))
    return np.stack([r * np.cos(phi), r * np.sin(phi)], axis=-1)


def points(lamp, P, N, xi):
    """Shadow rays of receivers P (n, 3), normals N (n, 3) toward the lamp at xi (n, k, 2) in [0, 1): (directions
    (n, k, 3), lengths (n, k), weights w_i (n, k), attenuations a_i (n, k) of the module docstring)."""
    c = lamp.position
    if lamp.kind == 'AREA':
        c, eu, ev, nrm, _a = _area_axes(lamp)
        q = _disc(xi) if lamp.ellipse else 2 * xi - 1
        y = c + q[..., :1] * eu + q[..., 1:] * ev
        cos_y = lambda dirs: np.maximum(np.einsum("nkj,j->nk", -dirs, nrm), 0.0)   # noqa: E731
    elif lamp.radius > 0 and lamp.sphere:
        return _sphere_points(lamp, P, N, xi)
    else:
        w = _unit(c[None, :] - P)
        u, v = _perpendicular(w)
        q = _disc(xi) * lamp.radius
        y = c + q[..., :1] * u[:, None, :] + q[..., 1:] * v[:, None, :]
        cos_y = lambda dirs: np.maximum(np.einsum("nkj,nj->nk", dirs, w), 0.0)     # noqa: E731
    rel = y - P[:, None, :]
    t = np.linalg.norm(rel, axis=2)
    dirs = rel / np.maximum(t, 1e-30)[:, :, None]
    cos_x = np.maximum(np.einsum("nkj,nj->nk", dirs, N), 0.0)
    weight = cos_x * cos_y(dirs) / np.maximum(t, 1e-30) ** 2
    return dirs, t, weight, attenuation(lamp, y, P[:, None, :])


def _sphere_points(lamp, P, N, xi):
    """:func:`points` of a sphere (Soft Falloff off): directions uniform in its cone, to its surface."""
    to = lamp.position[None, :] - P
    d = np.maximum(np.linalg.norm(to, axis=1), 1e-30)
    w = to / d[:, None]
    u, v = _perpendicular(w)
    s = np.clip(lamp.radius / d, 0.0, 1.0)
    cos_max = np.sqrt(1 - s * s)[:, None]
    cos_t = 1 - xi[..., 0] * (1 - cos_max)
    sin_t = np.sqrt(np.maximum(1 - cos_t * cos_t, 0.0))
    phi = 2 * math.pi * xi[..., 1]
    dirs = (cos_t[..., None] * w[:, None, :] + (sin_t * np.cos(phi))[..., None] * u[:, None, :] +
            (sin_t * np.sin(phi))[..., None] * v[:, None, :])
    dd = d[:, None]
    t = dd * cos_t - np.sqrt(np.maximum(lamp.radius ** 2 - dd * dd * sin_t * sin_t, 0.0))
    y = P[:, None, :] + dirs * t[..., None]
    cos_x = np.maximum(np.einsum("nkj,nj->nk", dirs, N), 0.0)
    return dirs, t, cos_x, attenuation(lamp, y, P[:, None, :])

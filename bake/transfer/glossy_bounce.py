# SPDX-License-Identifier: GPL-3.0-or-later
"""The glossy layer's reflection of the split suns in the first bounce.

The bounce (``bake.transfer.bounce``) reflects the light that reaches a hit point q diffusely, with q's albedo as
Cycles measures it for a view along q's normal, its glossy layer's share included (``bake.scene.albedo``). For the
light of a sun that is short where it matters: a glossy floor in the sun reflects it about the mirror direction,
toward the wall that faces the window, three to four times its normal-view albedo for a low sun (docs/room.md), and
nothing back toward the window. So for each split sun s (direction s, flux Phi_s) the first bounce takes the light q
sends toward the gathering point p (o = -ray) from its glossy layer,
    f(o, s) max(n.s, 0) V_s(q) Phi_s = pi f(o, s) X0_s(q) Phi_s,
instead of the diffuse bounce's A_g(q) X0_s(q) Phi_s, with X0_s(q) = V_s(q) max(n.s, 0) / pi the bounce-0 column
of sun s at q (interpolated like every gathered value) and A_g(q) the glossy share of q's measured albedo. Per hit:
    A_g(q) (pi f(o, s) / S(1) - 1) X0_s(q)
where f is the GGX model of ``sh.ggx`` (single scattering x the multiple-scattering factor, as Set Up's sun
highlight) at the hit's roughness, F0 and metallic (``bake.scene.materials.specular_params``) and S(1) the model's
directional albedo at normal view: Cycles' measured glossy color sets the size (Specular Tint, textures, the Level),
the model only the shape of the lobe. Roughness below ROUGHNESS_FLOOR is gathered as that roughness (a sharper lobe
is found by too few of the gathering rays: its light would arrive as noise; the floor keeps it in a 0.2 lobe).

Cycles' Filter Glossy (``scene.cycles.blur_glossy``, 1 by default) blurs every glossy closure a path meets after a
diffuse bounce: it raises the microfacet alpha (roughness squared) to at least 0.5 sqrt(1 - pdf / blur_glossy),
pdf = cos(theta_p) / pi the diffuse ray's density at p (Cycles' ``surface_shader_apply_blur`` with ``min_ray_pdf``;
``bsdf_microfacet_blur``: alpha = max(alpha, blur)). The bake does the same with the blur averaged over the
cosine-distributed rays (:func:`blur_alpha`: 0.44 for Filter Glossy 1, between 0.41 and 0.5 per ray). Measured
(tests/test_glossy_bounce.py's wall beside a sunlit glossy floor, roughness 0.3, Specular IOR Level 1): the wall's
bounced light is 0.79 of Cycles' with the glossy share bounced diffusely; with the reflection 1.06 of Cycles' at
Filter Glossy 0 (without the blur, 1.77 of Cycles' at its default 1: the blur spreads the sun's reflection from the
wall over the whole room).

Only the suns' first bounce: the sky's and the other surfaces' light, and everything bounced twice or more, are
reflected diffusely as before (their light arrives from all around, where the normal-view albedo is a fair mean).
The result is one more bounce-0-like term of the sun columns, ``bounce.bounce_steps``' ``extra``: it is bounced
further like the rest and denoised with the gathered part.
"""

import numpy as np

from ...sh import ggx
from . import parallel

ROUGHNESS_FLOOR = 0.2         # sharper glossy layers reflect the suns as a lobe of this roughness
METAL_F0 = 0.9                # the F0 whose lobe shape stands for a metal's (its color comes from Cycles' measure)
MIN_ALBEDO = 1e-4             # a glossy layer that reflects less at normal view reflects no sun here
F_TABLE = 1025                # points of the Fresnel and multiple-scattering tables in the cosine (nearest)


class SunReflection:
    """The glossy layers of ``geo`` (``corner_glossy``, ``tri_specular``) at the bounce's hit points: their
    reflection of the split suns (directions (S, 3), world space, toward the sun) in the first bounce
    (:meth:`hits`, :meth:`entries`; made by :func:`reflection`)."""

    def __init__(self, geo, directions, filter_glossy=1.0):
        self.geo = geo
        d = np.asarray(directions, dtype=np.float64).reshape(-1, 3)
        self.directions = d / np.maximum(np.linalg.norm(d, axis=1, keepdims=True), 1e-300)
        self.min_alpha = max(ROUGHNESS_FLOOR ** 2, blur_alpha(filter_glossy))
        kinds, inv = np.unique(geo.tri_specular, axis=0, return_inverse=True)      # a few materials' layers
        self.tri_kind = inv.ravel().astype(np.int32)
        self.lobes = parallel.map_each(lambda k: _Lobe(*k, self.min_alpha), kinds)     # tables in threads

    @property
    def count(self):
        return len(self.directions)

    def hits(self, tri, bc, corners, dirs):
        """(albedo (H, 3), A_g (H, 3), r (H, S) float32) of hits on triangles ``tri`` at
        barycentric ``bc`` (corners (H, 3)) of rays ``dirs``: the albedo the bounce reflects (Cycles' at normal
        view), its glossy share, and per sun pi f(o, s) / S(1) - 1: what the first bounce of that sun adds per A_g
        (-1 where the sun or the view is below the hit's shading horizon: the glossy share sends it nowhere toward
        p).

        Tried and not kept: the albedo toward p instead of at normal view (the diffuse share x (1 - E(mu)) /
        (1 - E(1)) as Cycles layers it, the glossy share x E(mu) / E(1)): the wall beside the glossy floor
        (tests/test_glossy_bounce.py) went from 1.055 of Cycles' mean and 8.2% per vertex to 1.059 and 10.3%."""
        geo = self.geo
        A, Ag = geo.hit_albedo(tri, bc), geo.hit_glossy(tri, bc)
        r = np.full((len(tri), self.count), -1.0, dtype=np.float32)
        on = np.flatnonzero(_largest(Ag) > MIN_ALBEDO)               # hits with a glossy share
        if not on.size:
            return A, Ag, r
        n = np.einsum("hk,hkj->hj", bc[on], geo.normals.take(corners[on], axis=0)).astype(np.float32)
        ln = np.sqrt(np.einsum("hj,hj->h", n, n))[:, None]
        n = np.where(ln > 1e-6, n / np.where(ln > 1e-6, ln, 1.0),
                     geo.tri_normals.take(tri[on], axis=0)).astype(np.float32)
        o = (-dirs[on]).astype(np.float32)
        kind = self.tri_kind.take(tri[on])
        for k in np.unique(kind):
            at = np.flatnonzero(kind == k)
            r[on[at]] = self.lobes[k].ratio(o[at], n[at], self.directions) - 1.0
        return A, Ag, r

    def entries(self, rows, cols, shares, Ag, r):
        """The sun reflection entries of hits (``hits``' A_g and r), one per hit with a glossy share: (rows (H,),
        cols (H, C), shares (H, C) float32, A_g (H, 3) float32, r (H, S) float32), ``cols`` and ``shares`` the hit's
        gathered vertices or texels and their weights / the row's ray count (a zero share reads nothing): the first
        bounce of sun s adds A_g r[s] sum_j shares[j] X0_s(cols[j]) to the row (:func:`sun_light`)."""
        on = self.kept(Ag)
        if not on.all():
            rows, cols, shares, Ag, r = (x[on] for x in (rows, cols, shares, Ag, r))
        return rows, cols, shares.astype(np.float32), Ag.astype(np.float32), r

    @staticmethod
    def kept(Ag):
        """Which hits of glossy shares ``Ag`` (H, 3) get a sun reflection entry (:meth:`entries`)."""
        return _largest(Ag) > MIN_ALBEDO


class _Lobe:
    """One glossy layer (roughness, metallic, dielectric F0 and IOR: ``materials.specular_params``) as the first
    bounce reflects a sun: metallic x a metal's lobe + the rest a dielectric's, each single-scattering GGX with the
    microfacet alpha raised to ``min_alpha`` (Filter Glossy), times the multiple-scattering factor and over S(1)
    of the layer's own roughness (Cycles sets a closure's energy compensation up before it blurs it). The Fresnel
    terms and the multiple-scattering factor are tabulated in the cosine (F_TABLE points, read at the nearest)."""

    def __init__(self, roughness, metallic, f0, eta, min_alpha):
        rough = max(float(roughness), ggx.MIN_ROUGHNESS)
        self.alpha2 = float(max(rough ** 2, min_alpha)) ** 2
        c = np.linspace(0.0, 1.0, F_TABLE)
        lobes = []
        if metallic > 0.0:
            lobes.append((float(metallic), METAL_F0, "schlick"))
        if metallic < 1.0:
            lobes.append((1.0 - float(metallic), float(f0), round(float(eta), 6)))
        self.S1 = sum(w * float(ggx.directional_albedo(rough, 1.0, f, shape)) for w, f, shape in lobes)
        self.c = c.astype(np.float32)
        self.F = [(w * (f + (1.0 - f) * ggx.fresnel_shape(c, shape))).astype(np.float32) for w, f, shape in lobes]
        fits = [ggx.env_brdf(rough, shape) for _w, _f, shape in lobes]
        self.ms = [(1.0 + fit.fms(f) * fit._at(fit.M, c)).astype(np.float32)
                   for fit, (_w, f, _s) in zip(fits, lobes)]

    @staticmethod
    def _index(c):
        """The nearest table point of cosines ``c``."""
        return (np.clip(c, 0.0, 1.0) * np.float32(F_TABLE - 1) + np.float32(0.5)).astype(np.int32)

    def _lambda(self, mu):
        mu = np.maximum(mu, 1e-4)
        return 0.5 * (np.sqrt(1.0 + self.alpha2 * np.maximum(1.0 / (mu * mu) - 1.0, 0.0)) - 1.0)

    def ratio(self, o, n, suns):
        """pi f(o, s) / S(1) (H, S) float32 for views o and shading normals n (H, 3) float32, suns (S, 3); 0 where o
        or s is below the horizon of n, and for a layer with no albedo."""
        out = np.zeros((len(o), len(suns)), dtype=np.float32)
        if self.S1 <= MIN_ALBEDO or not len(o):
            return out
        mu_o = np.einsum("hj,hj->h", o, n)
        lam_o = self._lambda(mu_o)
        mso = [m.take(self._index(mu_o)) for m in self.ms]
        scale = np.float32(np.pi / (4.0 * self.S1))
        for s, d in enumerate(suns.astype(np.float32)):
            mu_s, od = n @ d, o @ d
            hl = np.sqrt(np.maximum(2.0 + 2.0 * od, 1e-12))            # |o + s|
            ch, vh = (mu_o + mu_s) / hl, np.clip((1.0 + od) / hl, 0.0, 1.0)
            den = 1.0 + (self.alpha2 - 1.0) * ch * ch
            D = self.alpha2 / (np.pi * den * den)
            G = 1.0 / (1.0 + lam_o + self._lambda(mu_s))
            iv = self._index(vh)
            F = sum(Ft.take(iv) * m for Ft, m in zip(self.F, mso))
            lit = (mu_s > 1e-6) & (mu_o > 1e-6)
            out[:, s] = np.where(lit, scale * F * D * G / np.where(lit, mu_o * mu_s, 1.0), 0.0)
        return out


def _largest(A):
    """The largest of each row's three channels (H,) (a reduction over a 3-wide axis costs several times this)."""
    return np.maximum(np.maximum(A[:, 0], A[:, 1]), A[:, 2])


def blur_alpha(filter_glossy):
    """The microfacet alpha below which Cycles' Filter Glossy ``filter_glossy`` blurs a glossy closure after the
    first diffuse bounce, averaged over cosine-distributed rays: mean of 0.5 sqrt(max(0, 1 - cos / (pi g))), 0 for
    g = 0 (no blur)."""
    g = float(filter_glossy)
    if not g > 0.0:
        return 0.0
    c = (np.arange(256) + 0.5) / 256                   # midpoints in cos theta, weighted by the density 2 cos
    return float(np.sum(2.0 * c * 0.5 * np.sqrt(np.maximum(0.0, 1.0 - c / (np.pi * g)))) / 256)


def reflection(geo, directions, filter_glossy=1.0):
    """A :class:`SunReflection` when there are split suns and ``geo`` has a measured glossy layer somewhere, else
    None (the bounce's normal-view albedo is all there is). ``filter_glossy``: the scene's Cycles Filter Glossy."""
    if geo.corner_glossy is None or not len(directions) or not np.any(geo.corner_glossy > MIN_ALBEDO):
        return None
    return SunReflection(geo, directions, filter_glossy)


def sun_light(entries, X0, first_sun, count):
    """The glossy reflection of the suns' bounce-0 light, (V, 3, K) (zero but in the sun columns ``first_sun`` ..
    + ``count``), from the reflection entries of :func:`bounce.gather_entries` (each entry tuple's 7th item, None
    without any) and the bounce-0 transfer X0 (V, C, K), C 1 or 3.

    Each entry tuple is one chunk's: its rows are its own elements', so the parts' row ranges do not overlap and
    each part is summed alone, in threads (a row's sum is its part's alone: the same bits whatever the thread
    count). Overlapping parts (not made by a bake) are summed one after the other, in their order."""
    V, C, K = X0.shape
    out = np.zeros((V, 3, K))
    parts = [e[6] for e in entries if len(e) > 6 and e[6] is not None and len(e[6][0])]
    if not parts:
        return out
    spans = sorted((int(p[0].min()), int(p[0].max()) + 1, i) for i, p in enumerate(parts))
    overlap = any(b[0] < a[1] for a, b in zip(spans, spans[1:]))
    grey = C == 1 and all(bool(np.all(p[3][:, 0] == p[3][:, 1]) and np.all(p[3][:, 0] == p[3][:, 2]))
                          for p in parts)
    Xs = [np.ascontiguousarray(X0[:, c, first_sun:first_sun + count].T) for c in range(C)]   # (suns, V) each

    if overlap:
        for p in parts:
            _part_light(out, p, 0, Xs, first_sun, count, grey)
        return out

    def some(a, b):                           # parts a..b-1 (bake.transfer.parallel): rows of their own
        for lo, hi, i in spans[a:b]:
            _part_light(out[lo:hi], parts[i], lo, Xs, first_sun, count, grey)
    parallel.map_pieces(some, len(spans))
    return out


def _part_light(out, part, lo, Xs, first_sun, count, grey):
    """Add one part's reflection entries (rows ``lo`` ..) to ``out`` (its rows' slice of (V, 3, K))."""
    rows, cols, shares, Ag, r = part
    rows = rows - lo
    n = len(out)

    def at_hits(x):                           # sum_j shares[j] x[cols[j]] per hit (a -1 col has share 0)
        return sum(shares[:, j] * x.take(cols[:, j], mode="clip") for j in range(cols.shape[1]))
    for s in range(count):
        k = first_sun + s
        if grey:                              # an untinted glossy layer: one sum for the three channels
            out[:, :, k] += np.bincount(rows, Ag[:, 0] * r[:, s] * at_hits(Xs[0][s]), minlength=n)[:, None]
            continue
        y = at_hits(Xs[0][s]) if len(Xs) == 1 else None
        for c in range(3):
            x = y if y is not None else at_hits(Xs[c][s])
            out[:, c, k] += np.bincount(rows, Ag[:, c] * r[:, s] * x, minlength=n)

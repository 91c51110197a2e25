# SPDX-License-Identifier: GPL-3.0-or-later
"""Sun edges: a light map's split-sun shadow edges at ``FACTOR`` (5, odd) times its resolution.

A light map stores each split sun's transfer (V max(n.s, 0) / pi, plus its bounces) per texel, and the material
interpolates it bilinearly: at 20 texels per metre a sun patch's edge is a 5 cm staircase where Cycles draws a line
a few millimetres wide (a 0.5-degree sun). The visibility is one scalar per sun, cheap next to the SH transfer, so
it is baked again finer, only where it changes:

- **edge texels**: the transfer texels whose direct visibility V differs from a neighbour's by more than ``SHARP``
  for some sun (a sharp edge: a wider penumbra is drawn by the light map's own texels, and the work stays on the
  edges); with their neighbours (a bilinear lookup reads those);
- there, the **fine texels** (``FACTOR`` x ``FACTOR`` per transfer texel, the same UV map rasterized at
  ``FACTOR`` R) cast their own sun rays, as texels do (``estimate.sun_only``: over the sun's disc from over the fine
  texel's footprint, as Cycles' image bake jitters), giving each fine texel's direct sun transfer F;
- the **correction** D = F - B at every fine texel, B the bilinear lookup of the stored direct sun transfer there
  exactly as the material makes it (clamped to the outer texel centres); D = 0 elsewhere (away from the edges the
  coarse lookup is right) and in transfer texels filled from neighbours (inside other geometry: kept as the light
  map keeps them). Its margin is filled by ``texels.dilate`` at the fine resolution.

The material adds D (a bilinear lookup of its own at ``FACTOR`` R) to each sun's transfer before the sun's flux
scales it (``shading``), so the direct part becomes F where it changes and the bounced part stays the coarse one.
D is stored in 8 bits, four suns per RGBA tile, coded so that zero is exact (``images.quantise_signed``), in the
light map's 8-bit image (``images.Split``). Apply Lighting and ``read_transfer`` keep the coarse values.
"""

import numpy as np

from ..scene import texels
from . import estimate, parallel
from .points import Samples

FACTOR = 5                 # fine texels per light-map texel along each side (odd: :func:`factor`)
MAX_SIDE = 2048            # the finest edge map: FACTOR shrinks (then none) past it (memory of the dilation)
SHARP = 0.2                # visibility this far from a neighbour's: an edge texel (penumbrae under 5 texels)
KIND = 'TEXEL'             # samples.Samples.kind (as the light map's own)
SEED_SUFFIX = " sun edges"  # the fine texels' scrambles (distinct from the light map's)


def factor(resolution):
    """Fine texels per texel side for a light map of ``resolution``: ``FACTOR``, less past ``MAX_SIDE``, always odd
    (0: no edge map). Odd, so that every texel centre is a fine texel's centre: the coarse lookup bends only on the
    lines through texel centres, and between fine centres both lookups are bilinear, so their sum is what the fine
    texels hold; with an even factor the bend falls between fine centres and the sum dips there (a saw-tooth of
    dark spikes along a sun patch's edge, measured in the demo's render at 4x)."""
    f = min(FACTOR, MAX_SIDE // max(int(resolution), 1))
    f -= 1 - f % 2
    return f if f >= 3 else 0


def edge_texels(direct, cos_terms, covered, R):
    """(R * R,) bool: the texels whose direct sun transfer ``direct`` (R * R, S) (over the light map's grid; its
    unshadowed value ``cos_terms``, max(n.s, 0) / pi, 0 where unknown) crosses a sharp edge: V = direct /
    cos_terms more than ``SHARP`` from a covered neighbour's V (a penumbra wider than about 1 / SHARP texels is
    drawn by the light map itself); with their 8 neighbours."""
    on = covered[:, None] & (cos_terms > 1e-6)
    V = np.where(on, direct / np.where(on, cos_terms, 1.0), np.nan).reshape(R, R, -1)
    edge = np.zeros((R, R), dtype=bool)
    P = np.pad(V, ((1, 1), (1, 1), (0, 0)), constant_values=np.nan)
    for dy in (-1, 0, 1):
        for dx in (-1, 0, 1):
            if dx or dy:
                nb = P[1 + dy:R + 1 + dy, 1 + dx:R + 1 + dx]
                with np.errstate(invalid='ignore'):
                    edge |= np.any(np.abs(V - nb) > SHARP, axis=2)
    return _grow(edge).ravel()


def _grow(mask):
    """``mask`` (R, R) grown by one texel (8 neighbours)."""
    P = np.pad(mask, 1)
    R = mask.shape[0]
    return np.any([P[1 + dy:R + 1 + dy, 1 + dx:R + 1 + dx] for dy in (-1, 0, 1) for dx in (-1, 0, 1)], axis=0)


def bilinear(grid, R, fine, F):
    """(n, C): the lookup of ``grid`` (R * R, C) at the centres of fine texels ``fine`` (flat indices at F R) as the
    material makes it: the UV clamped to the outer texel centres, t = uv R - 0.5, weights t - floor(t)."""
    RF = R * F
    uv = np.stack([(fine % RF + 0.5) / RF, (fine // RF + 0.5) / RF], axis=1)
    t = np.clip(uv, 0.5 / R, 1 - 0.5 / R) * R - 0.5
    i0 = np.clip(np.floor(t).astype(np.int64), 0, R - 1)
    f = t - i0
    i1 = np.minimum(i0 + 1, R - 1)
    G = np.asarray(grid, dtype=np.float64)

    def at(ix, iy):
        return G[iy * R + ix]
    fx, fy = f[:, :1], f[:, 1:]
    return ((at(i0[:, 0], i0[:, 1]) * (1 - fx) + at(i1[:, 0], i0[:, 1]) * fx) * (1 - fy)
            + (at(i0[:, 0], i1[:, 1]) * (1 - fx) + at(i1[:, 0], i1[:, 1]) * fx) * fy)


def fine_samples(ts, F, parents):
    """(the fine texels (n,) flat at F R, their ``samples.Samples``) of texel samples ``ts`` whose light-map texel
    is in ``parents`` (R * R,) bool: the UV triangles reaching those texels rasterized at F R
    (``texels.rasterize``), positions and shading normals as ``texels.texel_samples`` makes them."""
    uvt, tri_p, corner_n, A, area3d, keep = ts.surface
    R, RF = ts.resolution, ts.resolution * F
    keep = keep[_touching(uvt[keep], parents.reshape(R, R), R)]
    raster = texels.rasterize(uvt[keep], RF, pool=parallel)
    fine = raster.texels
    mine = parents[_parent(fine, R, F)]
    fine, local, bc = fine[mine], raster.tri[mine], raster.bary[mine]
    tri = keep[local]
    nrm, ok = texels._shading_normals(bc, corner_n[tri], A)
    idx = np.flatnonzero(ok)
    smp = Samples(KIND, len(fine), ok, np.einsum("nk,nkj->nj", bc, tri_p[tri])[idx], nrm[idx], idx,
                  np.ones(idx.size))
    smp.footprint = (bc[idx], texels.bary_steps(uvt[keep], RF)[local[idx]], tri_p[tri[idx]])
    smp.texel_size = texels.texel_sizes(uvt[keep], area3d[keep], RF)[local[idx]]
    return fine, smp


def _parent(fine, R, F):
    """The light-map texel (flat at R) each fine texel ``fine`` (flat at F R) lies in."""
    RF = R * F
    return (fine // RF // F) * R + (fine % RF) // F


def _touching(uvt, mask, R):
    """Which UV triangles (T, 3, 2) reach a texel of ``mask`` (R, R) bool within one texel (their bounding box, a
    summed-area table)."""
    P = np.asarray(uvt, dtype=np.float64) * R - 0.5
    lo = np.clip(np.floor(P.min(axis=1)).astype(np.int64) - 1, 0, R - 1)
    hi = np.clip(np.ceil(P.max(axis=1)).astype(np.int64) + 1, 0, R - 1)
    S = np.zeros((R + 1, R + 1), dtype=np.int64)
    S[1:, 1:] = np.cumsum(np.cumsum(mask.astype(np.int64), axis=0), axis=1)
    x0, y0, x1, y1 = lo[:, 0], lo[:, 1], hi[:, 0] + 1, hi[:, 1] + 1
    return S[y1, x1] - S[y0, x1] - S[y1, x0] + S[y0, x0] > 0


def bake(job, oi, ts, direct, known, margin):
    """The sun-edge map of light-map samples ``ts`` of object ``oi`` (a sub-generator): (F, D (F R * F R, suns)
    float32) or None (no sun, no edge, or a light map too large). ``direct`` (R * R, suns): the stored direct sun
    transfer over the light map's grid (after its fill); ``known`` (R * R,): the texels baked, not filled."""
    R, S = ts.resolution, len(job.sun_dirs)
    F = factor(R)
    if not S or not F or not len(ts):
        return None
    cos_terms = np.zeros((R * R, S))
    cos_terms[ts.texels] = np.maximum(ts.normals @ np.asarray(job.sun_dirs).T, 0.0) / np.pi
    parents = edge_texels(direct, cos_terms, known, R)
    if not parents.any():
        return None
    fine, smp = fine_samples(ts, F, parents)
    Ff = yield from estimate.sun_only(job, oi, smp, ts.name + SEED_SUFFIX)
    D = Ff - bilinear(direct, R, fine, F)
    D[~known[_parent(fine, R, F)]] = 0.0
    D[~smp.valid] = 0.0
    return F, _filled(D, fine, R * F, parents, R, F, margin)


def _filled(D, fine, RF, parents, R, F, margin):
    """The correction over the whole fine grid (RF * RF, S) float32: D at the fine texels baked, zero elsewhere,
    and the uncovered fine texels of edge texels (an island's border) filled from their neighbours."""
    grid = np.zeros((RF * RF, D.shape[1]))
    grid[fine] = D
    region = np.repeat(np.repeat(parents.reshape(R, R), F, axis=0), F, axis=1).ravel()
    known = ~region
    known[fine] = True
    out, _ = texels.dilate(grid, known, F * margin, need=~known)
    return out.astype(np.float32)

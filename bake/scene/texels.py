# SPDX-License-Identifier: GPL-3.0-or-later
"""Texel samples: the surface points a light map bakes, from an object's UV map (rasterized in numpy).

Conventions
-----------
- A light map is a square image of ``resolution`` R texels. Texel (i, j) (column i, row j, flat index j R + i, row 0
  at v = 0 like Blender's ``Image.pixels``) has its centre at uv = ((i + 0.5) / R, (j + 0.5) / R).
- A texel is **covered** when its centre lies within one texel (L-infinity) of a UV triangle: its own square, or the
  squares a bilinear lookup inside the island reaches. Its sample is the texel centre when the centre lies in a
  triangle (the triangle whose interior it is deepest in), otherwise (a texel on an island border) the point of the
  nearest triangle closest to the centre: the centre clamped into the triangle. So border texels hold values of the
  surface itself, and bilinear filtering across an island border reads no empty texel.
- Position and shading normal of a sample are the barycentric interpolation of the evaluated mesh's world-space
  corner positions and **corner normals** (what the render uses: smooth, flat, sharp edges and custom normals alike).
- Overlapping UVs (a texel centre strictly inside two triangles) are counted: such texels take one surface point.
- A light map covers the 0-1 UV square only: a UV map with more than ``OUTSIDE_REFUSED`` of its surface past it
  (UDIM tiles, a map spanning 0-2) is refused (:func:`outside_unit_square`; Target Auto then bakes the object to
  vertices); a few triangles reaching past an edge (a scanned model's island) bake with a warning.
- Texels outside every island are filled by :func:`dilate` (a margin around each island, so mip maps and bilinear
  lookups never read empty texels); texels whose rays see back faces (they start inside other geometry) are marked
  invalid by the bake and filled from valid neighbours the same way.

The pure-numpy part (:func:`rasterize`, :func:`dilate`) needs no Blender; :func:`texel_samples` reads a Blender object.
"""

import numpy as np

from ..errors import BakeError

MIN_RESOLUTION = 1
MAX_RESOLUTION = 16384
DEFAULT_MARGIN = 8            # texels of dilation around every island
BILINEAR_REACH = 1.0          # texels within this distance (L-infinity, texels) of a triangle get clamped samples
CHUNK_CANDIDATES = 1 << 21    # candidate (triangle, texel) pairs processed at once (memory bound)
_STRICT = 1e-6                # barycentric margin of "strictly inside" (overlap counting; shared edges are not overlaps)
UV_TOLERANCE = 1e-4           # UVs this far past 0-1 still count as inside (unwrap rounding)
OUTSIDE_REFUSED = 0.01        # past this share of the surface outside 0-1, a light map is refused (else a warning)


class TexelError(BakeError):
    """Texels that cannot be made, with a message saying what to do. Nothing was changed. ``kind``: what is wrong
    with the UV map ('missing', 'nan', 'outside': a UV map made for the light map cures them, ``bake.scene.uvmaps``;
    'zero', 'dropped' or None: it does not), ``reason`` the short phrase for a report."""

    def __init__(self, message, kind=None, reason=""):
        super().__init__(message)
        self.kind, self.reason = kind, reason


def check_density(density):
    """``density`` (texels per metre; 0: use the resolution) as a float, or TexelError for a negative or
    non-finite one."""
    d = float(density)
    if not (np.isfinite(d) and d >= 0):
        raise TexelError(f"Texels per Metre must be a number of 0 or more (0: use the Resolution), not {d:g}")
    return d


def check_resolution(resolution):
    """The resolution as an int, or TexelError when it is outside MIN_RESOLUTION..MAX_RESOLUTION."""
    try:
        r = int(resolution)
    except (TypeError, ValueError):
        raise TexelError(f"Light map resolution {resolution!r} is not a number: use {MIN_RESOLUTION} to "
                         f"{MAX_RESOLUTION} texels (e.g. 512)") from None
    if not MIN_RESOLUTION <= r <= MAX_RESOLUTION:
        raise TexelError(f"Light map resolution {r} is out of range: use {MIN_RESOLUTION} to {MAX_RESOLUTION} "
                         "texels (512 suits most objects; about 2x the detail of the shadows you want)")
    return r


# ----------------------------------------------------------------------------------------------------------------
# Rasterization (pure numpy)

class Raster:
    """The covered texels of a UV layout: ``texels`` (N,) flat indices (sorted), ``tri`` (N,) triangle index,
    ``bary`` (N, 3) barycentric coordinates of the sample point, ``border`` (N,) True where the texel centre lies
    outside every triangle (clamped), ``overlaps`` (texels whose centre is strictly inside two or more triangles)."""

    def __init__(self, resolution, texels, tri, bary, border, overlaps):
        self.resolution = resolution
        self.texels = texels
        self.tri = tri
        self.bary = bary
        self.border = border
        self.overlaps = overlaps

    def __len__(self):
        return len(self.texels)

    def covered(self):
        """(R * R,) bool: which texels have a sample."""
        m = np.zeros(self.resolution * self.resolution, dtype=bool)
        m[self.texels] = True
        return m


def _candidates(P, R, tris, reach):
    """Candidate (triangle, column, row) triples: texels whose centre is within ``reach`` (L-infinity, texels) of
    the triangle's bounding box."""
    lo = np.clip(np.ceil(P.min(axis=1) - reach), 0, R - 1).astype(np.int64)
    hi = np.clip(np.floor(P.max(axis=1) + reach), 0, R - 1).astype(np.int64)
    w = np.maximum(hi[:, 0] - lo[:, 0] + 1, 0)
    h = np.maximum(hi[:, 1] - lo[:, 1] + 1, 0)
    n = w * h
    t = np.repeat(tris, n)
    k = np.arange(int(n.sum()), dtype=np.int64) - np.repeat(np.cumsum(n) - n, n)
    wt = np.repeat(w, n)
    col = np.repeat(lo[:, 0], n) + k % np.maximum(wt, 1)
    row = np.repeat(lo[:, 1], n) + k // np.maximum(wt, 1)
    return t, col, row, n


def _bary2(p, a, b, c):
    """Barycentric coordinates (M, 3) of 2D points p in triangles (a, b, c) (non-degenerate)."""
    v0, v1, v2 = b - a, c - a, p - a
    den = v0[:, 0] * v1[:, 1] - v1[:, 0] * v0[:, 1]
    v = (v2[:, 0] * v1[:, 1] - v1[:, 0] * v2[:, 1]) / den
    w = (v0[:, 0] * v2[:, 1] - v2[:, 0] * v0[:, 1]) / den
    return np.stack([1.0 - v - w, v, w], axis=1)


def _closest_on_edges(p, a, b, c):
    """The closest point to p on the triangle's boundary (M, 2)."""
    best, best_d = None, None
    for s, e in ((a, b), (b, c), (c, a)):
        d = e - s
        t = np.clip(np.einsum("ij,ij->i", p - s, d) / np.maximum(np.einsum("ij,ij->i", d, d), 1e-300), 0.0, 1.0)
        q = s + t[:, None] * d
        dq = np.einsum("ij,ij->i", p - q, p - q)
        if best is None:
            best, best_d = q, dq
        else:
            closer = dq < best_d
            best = np.where(closer[:, None], q, best)
            best_d = np.where(closer, dq, best_d)
    return best


def _square_overlaps(p, a, b, c, reach):
    """True where the square of half-size ``reach`` centred at p overlaps triangle (a, b, c) with a non-zero area
    (separating axes: x, y and the three edge normals; touching is no overlap)."""
    ok = np.ones(len(p), dtype=bool)
    tri = np.stack([a, b, c], axis=1)                          # (M, 3, 2)
    axes = [np.broadcast_to([1.0, 0.0], p.shape), np.broadcast_to([0.0, 1.0], p.shape)]
    for s, e in ((a, b), (b, c), (c, a)):
        d = e - s
        axes.append(np.stack([-d[:, 1], d[:, 0]], axis=1))
    for n in axes:
        proj = np.einsum("mkj,mj->mk", tri, n)
        centre = np.einsum("mj,mj->m", p, n)
        half = reach * (np.abs(n[:, 0]) + np.abs(n[:, 1]))
        ok &= (proj.min(axis=1) < centre + half) & (proj.max(axis=1) > centre - half)
    return ok


def _score_chunk(P, t, col, row, reach):
    """Per candidate: (score, barycentrics, inside strictly, covered). Score: 1 + min barycentric for centres inside
    the triangle, minus the distance (texels) to the triangle for texels on its border."""
    a, b, c = P[t, 0], P[t, 1], P[t, 2]
    p = np.stack([col, row], axis=1).astype(np.float64)
    bc = _bary2(p, a, b, c)
    mn = bc.min(axis=1)
    inside = mn >= -1e-9
    out = ~inside
    score = 1.0 + mn
    covered = inside.copy()
    if out.any():
        q = _closest_on_edges(p[out], a[out], b[out], c[out])
        gap = np.abs(q - p[out])
        covered[out] = _square_overlaps(p[out], a[out], b[out], c[out], reach)
        score[out] = -np.sqrt(np.einsum("ij,ij->i", gap, gap))
        bco = _bary2(q, a[out], b[out], c[out])
        bc[out] = np.clip(bco, 0.0, 1.0) / np.clip(bco, 0.0, 1.0).sum(axis=1, keepdims=True)
    return score, bc, mn > _STRICT, covered


def rasterize(uv, resolution, reach=BILINEAR_REACH, pool=None):
    """Rasterize UV triangles ``uv`` (T, 3, 2) (non-degenerate, finite) into a :class:`Raster` of R x R texels.

    A texel gets a sample when the square of half-size ``reach`` (texels) about its centre overlaps a triangle:
    0.5 is the texel's own square; the default 1.0 also covers the texels just outside an island that bilinear
    lookups inside it read, so those hold clamped surface values too, not the dilation's averages.

    The triangles go in chunks of about ``CHUNK_CANDIDATES`` (triangle, texel) candidates held at once; with a
    ``pool`` (``bake.transfer.parallel``: ``threads()``, ``map_each``) the chunks run in its threads. A texel's
    candidates are ranked by score and then by triangle (a stable sort of the chunks in triangle order), so neither
    changes the result."""
    R = int(resolution)
    P = np.asarray(uv, dtype=np.float64) * R - 0.5          # texel centres at integer coordinates
    T = len(P)
    _, _, _, n = _candidates(P, R, np.arange(T), reach)
    threads = pool.threads() if pool is not None else 1
    bounds = _chunk_bounds(n, max(1, min(CHUNK_CANDIDATES // threads, -(-int(n.sum()) // threads))))
    done = (pool.map_each if pool is not None else _serial)(lambda ab: _raster_chunk(P, R, *ab, reach), bounds)
    key, score, tri, bc, sk = (np.concatenate(parts) for parts in zip(*done)) if done else (
        np.zeros(0, np.int64), np.zeros(0), np.zeros(0, np.int64), np.zeros((0, 3)), np.zeros(0, np.int64))
    order = np.lexsort((-score, key))                         # per texel, best score first
    key, score, tri, bc = key[order], score[order], tri[order], bc[order]
    first = np.concatenate(([True], key[1:] != key[:-1])) if len(key) else np.zeros(0, bool)
    uniq, counts = np.unique(sk, return_counts=True)
    overlaps = int(np.count_nonzero(counts > 1))
    return Raster(R, key[first], tri[first], bc[first], score[first] < 1.0 - 1e-9, overlaps)


def _serial(fn, items):
    return [fn(x) for x in items]


def _chunk_bounds(n, size):
    """[(start, stop)] of consecutive triangles whose candidate counts ``n`` sum to about ``size`` each (at least
    one triangle a chunk)."""
    bounds, start, ends = [], 0, np.cumsum(n)
    while start < len(n):
        before = ends[start - 1] if start else 0
        stop = start + max(1, int(np.searchsorted(ends[start:] - before, size)))
        bounds.append((start, min(stop, len(n))))
        start = stop
    return bounds


def _raster_chunk(P, R, start, stop, reach):
    """(keys, scores, triangles, barycentrics) of the texels triangles start..stop of ``P`` cover, and the keys of
    those inside a triangle strictly (:func:`rasterize`)."""
    t, col, row, _ = _candidates(P[start:stop], R, np.arange(start, stop), reach)
    score, bc, strict, covered = _score_chunk(P, t, col, row, reach)
    key = row * R + col
    return key[covered], score[covered], t[covered], bc[covered], key[strict]


def uv_problems(uv, area3d=None):
    """(non-finite triangles, zero-UV-area triangles) as boolean masks over UV triangles (T, 3, 2); with ``area3d``
    (T,), a zero UV area counts only where the surface itself has an area (degenerate faces get no texels anyway)."""
    uv = np.asarray(uv, dtype=np.float64)
    bad = ~np.isfinite(uv).all(axis=(1, 2))
    u = np.where(bad[:, None, None], 0.0, uv)
    e1, e2 = u[:, 1] - u[:, 0], u[:, 2] - u[:, 0]
    area = 0.5 * np.abs(e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0])
    zero = (area <= 1e-12) & ~bad
    if area3d is not None:
        zero &= np.asarray(area3d) > 0
    return bad, zero


def outside_unit_square(uv, area3d=None, tolerance=UV_TOLERANCE):
    """Which UV triangles (T, 3, 2) reach past the 0-1 square by more than ``tolerance`` (a light map covers only
    that square: outside it texels would be clamped to its edge); with ``area3d``, only faces with a surface."""
    uv = np.asarray(uv, dtype=np.float64)
    out = ((uv < -tolerance) | (uv > 1 + tolerance)).any(axis=(1, 2))
    return out & (np.asarray(area3d) > 0) if area3d is not None else out


# ----------------------------------------------------------------------------------------------------------------
# Dilation (pure numpy)

_NEIGHBOURS = [(-1, -1), (-1, 0), (-1, 1), (0, -1), (0, 1), (1, -1), (1, 0), (1, 1)]


def _frontier(kn, free):
    """Flat indices (into the padded grid) of the unknown texels with a known 8-neighbour: ``kn`` / ``free`` (P, P)
    bool, the known texels and the unknown ones inside the image (the one-texel padding is neither)."""
    near = np.zeros_like(kn)
    near[1:-1, 1:-1] = (kn[:-2, :-2] | kn[:-2, 1:-1] | kn[:-2, 2:] | kn[1:-1, :-2] | kn[1:-1, 2:]
                        | kn[2:, :-2] | kn[2:, 1:-1] | kn[2:, 2:])
    return np.flatnonzero(near & free)


def _dilate_pass(img, kn, free):
    """One pass over the padded grid (img (P * P, C), kn / free (P, P) bool, updated in place): every unknown texel
    with known 8-neighbours gets their mean, summed in ``_NEIGHBOURS`` order (unknown ones add 0). Returns how
    many texels it filled."""
    idx = _frontier(kn, free)
    if not idx.size:
        return 0
    P = kn.shape[0]
    kf = kn.ravel().astype(np.float64)
    acc = np.zeros((idx.size, img.shape[1]))
    cnt = np.zeros(idx.size)
    for dy, dx in _NEIGHBOURS:
        nb = idx + (dy * P + dx)
        acc += img[nb] * kf[nb, None]
        cnt += kf[nb]
    img[idx] = acc / cnt[:, None]
    kn.ravel()[idx] = True
    free.ravel()[idx] = False
    return idx.size


def dilate(values, known, margin=DEFAULT_MARGIN, need=None):
    """Fill unknown texels from known neighbours: ``values`` (R * R, C), ``known`` (R * R,) bool.

    Passes of 8-neighbour averaging grow the known region by one texel each, ``margin`` passes at least and more until
    every texel of ``need`` (R * R,) bool (invalid texels inside islands) is filled. A pass computes only the texels
    it fills (the unknown ones next to known ones). Returns (values, known) copies.
    """
    R = int(round(np.sqrt(len(known))))
    C = np.asarray(values).reshape(R * R, -1).shape[1]
    img = np.zeros((R + 2, R + 2, C))
    img[1:-1, 1:-1] = np.asarray(values, dtype=np.float64).reshape(R, R, C)
    kn = np.zeros((R + 2, R + 2), dtype=bool)
    kn[1:-1, 1:-1] = np.asarray(known, dtype=bool).reshape(R, R)
    img[~kn] = 0.0
    free = np.zeros_like(kn)
    free[1:-1, 1:-1] = ~kn[1:-1, 1:-1]
    img = img.reshape(-1, C)
    need = None if need is None else np.asarray(need, dtype=bool).reshape(R, R)
    passes = 0
    while kn.any() and free.any():
        if passes >= margin and (need is None or kn[1:-1, 1:-1][need].all()):
            break
        if not _dilate_pass(img, kn, free):
            break
        passes += 1
    out = img.reshape(R + 2, R + 2, C)[1:-1, 1:-1].reshape(R * R, C)
    return np.ascontiguousarray(out), kn[1:-1, 1:-1].ravel()


# ----------------------------------------------------------------------------------------------------------------
# Blender: an object's texel samples

class TexelSamples:
    """The light-map samples of one object: ``name``, ``mesh_name``, ``resolution``, ``uv_map`` (name used),
    ``texels`` (N,) flat texel indices, ``positions`` / ``normals`` (N, 3) world space (unit shading normals),
    ``valid`` (N,) False where the shading normal is zero or not finite, ``corner_vertex`` (N,) a vertex of the
    sample's triangle (evaluated mesh), ``border`` (N,) bool,
    ``overlaps`` (texels with overlapping UVs) and ``warnings``; ``tri_vertices`` (T, 3) and ``tri_uv`` (T, 3, 2)
    the evaluated mesh's loop triangles and their corners' UVs (to look up texels at ray hits); ``texel_size`` (N,)
    the world-space width of a texel at each sample (m, :func:`texel_sizes`); ``footprint``: (barycentrics (N, 3) of
    each sample in its triangle, their change per texel step in u and in v (N, 2, 3) (:func:`bary_steps`), the
    triangle's world-space corners (N, 3, 3)): the texel's square on the surface."""

    def __init__(self, name, mesh_name, resolution, uv_map, raster, positions, normals, valid, corner_vertex,
                 warnings):
        self.name = name
        self.mesh_name = mesh_name
        self.resolution = resolution
        self.uv_map = uv_map
        self.texels = raster.texels
        self.border = raster.border
        self.overlaps = raster.overlaps
        self.raster = raster
        self.positions = positions
        self.normals = normals
        self.valid = valid
        self.corner_vertex = corner_vertex
        self.warnings = warnings
        self.tri_vertices = np.zeros((0, 3), dtype=np.int64)
        self.tri_uv = np.zeros((0, 3, 2))
        self.texel_size = np.zeros(len(raster.texels))
        self.footprint = None
        self.surface = None

    def __len__(self):
        return len(self.texels)


def world_area(ob_eval):
    """The surface area (m^2, world space) of an evaluated mesh object."""
    me = ob_eval.data
    co = np.empty(len(me.vertices) * 3, dtype=np.float32)
    me.vertices.foreach_get("co", co)
    M = np.array(ob_eval.matrix_world, dtype=np.float64)
    p = co.reshape(-1, 3).astype(np.float64) @ M[:3, :3].T
    me.calc_loop_triangles()
    tri = np.empty(len(me.loop_triangles) * 3, dtype=np.int32)
    me.loop_triangles.foreach_get("vertices", tri)
    t = p[tri.reshape(-1, 3)]
    return 0.5 * float(np.linalg.norm(np.cross(t[:, 1] - t[:, 0], t[:, 2] - t[:, 0]), axis=1).sum())


def resolve_uv_map(obj, uv_map="", evaluated=()):
    """The name of the UV map to bake over: ``uv_map``, or the render-active one when empty. ``evaluated``: the
    names of the evaluated mesh's UV maps, where a named one may come from a modifier (``bake.scene.uvnodes``). Raises
    TexelError."""
    layers = obj.data.uv_layers
    if uv_map and uv_map in evaluated:
        return uv_map
    if not len(layers):
        raise TexelError(f"'{obj.name}' has no UV map, which a light map needs: add one (Edit Mode > UV > Smart UV "
                         "Project, or UV > Unwrap), or bake to vertices", 'missing', "it has no UV map")
    if uv_map:
        if layers.get(uv_map) is None:
            raise TexelError(f"'{obj.name}' has no UV map named {uv_map!r} (it has "
                             f"{', '.join(repr(l.name) for l in layers)}): pick one of them, or leave the UV map "
                             "empty for the render-active one")
        return uv_map
    active = [l for l in layers if l.active_render]
    return (active[0] if active else layers[0]).name


def _mesh_corners(me, uv_name):
    """(positions (V, 3), corner normals (L, 3), uv (L, 2), loop triangles' loops (T, 3), vertices (T, 3))."""
    nv, nl = len(me.vertices), len(me.loops)
    co = np.empty(nv * 3, dtype=np.float32)
    me.vertices.foreach_get("co", co)
    cn = np.empty(nl * 3, dtype=np.float32)
    me.corner_normals.foreach_get("vector", cn)
    uv = np.empty(nl * 2, dtype=np.float32)
    me.uv_layers[uv_name].data.foreach_get("uv", uv)
    me.calc_loop_triangles()
    nt = len(me.loop_triangles)
    loops = np.empty(nt * 3, dtype=np.int32)
    me.loop_triangles.foreach_get("loops", loops)
    verts = np.empty(nt * 3, dtype=np.int32)
    me.loop_triangles.foreach_get("vertices", verts)
    return (co.reshape(nv, 3).astype(np.float64), cn.reshape(nl, 3).astype(np.float64),
            uv.reshape(nl, 2).astype(np.float64), loops.reshape(nt, 3), verts.reshape(nt, 3))


def density_resolution(uv, area3d, density):
    """The resolution that gives ``density`` texels per metre on average over the surface: the UV triangles
    ``uv`` (T, 3, 2) cover a fraction a of the unit square for a world-space area A (m^2, ``area3d`` (T,)), so a
    texel spans sqrt(A / a) / R metres: R = ceil(density * sqrt(A / a))."""
    e1, e2 = uv[:, 1] - uv[:, 0], uv[:, 2] - uv[:, 0]
    a = float(np.sum(0.5 * np.abs(e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0])))
    return int(np.ceil(float(density) * np.sqrt(float(np.sum(area3d)) / a))) if a > 0 else MIN_RESOLUTION


def texel_sizes(uv, area3d, resolution):
    """The world-space width (m) of one texel on each triangle: sqrt(3D area / area in texels) for UV triangles
    ``uv`` (T, 3, 2) with world areas ``area3d`` (T,) at ``resolution``; 0 where the UV area is 0."""
    e1, e2 = uv[:, 1] - uv[:, 0], uv[:, 2] - uv[:, 0]
    a = 0.5 * np.abs(e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0]) * float(resolution) ** 2
    return np.sqrt(np.asarray(area3d, dtype=np.float64) / np.where(a > 0, a, np.inf))


def bary_steps(uv, resolution):
    """(T, 2, 3): how the barycentric coordinates of UV triangles ``uv`` (T, 3, 2) change for one texel step
    (1 / ``resolution``) in u (row 0) and in v (row 1); zero for triangles without UV area."""
    E = np.stack([uv[:, 1] - uv[:, 0], uv[:, 2] - uv[:, 0]], axis=2)          # (T, 2, 2): columns e1, e2
    det = E[:, 0, 0] * E[:, 1, 1] - E[:, 0, 1] * E[:, 1, 0]
    ok = np.abs(det) > 0
    # rows: d(b1, b2) / d(u, v), the 2 x 2 inverse written out (np.linalg.inv, a LAPACK call per triangle, took
    # tens of seconds on a loaded machine)
    adj = np.stack([np.stack([E[:, 1, 1], -E[:, 0, 1]], axis=1), np.stack([-E[:, 1, 0], E[:, 0, 0]], axis=1)], axis=1)
    inv = np.where(ok[:, None, None], adj / np.where(ok, det, 1.0)[:, None, None], 0.0)
    d12 = inv.transpose(0, 2, 1) / float(resolution)                       # (T, 2 steps, 2 weights)
    return np.concatenate([-d12.sum(axis=2, keepdims=True), d12], axis=2)


def _shading_normals(bc, corner_normals, A):
    """Unit world-space normals (N, 3) interpolated from the corners (N, 3, 3) by ``bc``, and which are valid."""
    try:
        Nm = np.linalg.inv(A).T
    except np.linalg.LinAlgError:
        Nm = np.zeros((3, 3))
    nrm = np.einsum("nk,nkj->nj", bc, corner_normals) @ Nm.T
    ln = np.linalg.norm(nrm, axis=1)
    ok = np.isfinite(ln) & (ln > 1e-12)
    return np.where(ok[:, None], nrm / np.where(ok, ln, 1.0)[:, None], 0.0), ok


def _checked_uv(obj, depsgraph, uv_map=""):
    """The evaluated surface over a UV map: (uv_name, corner normals, uv, loops, verts, A, triangle corners' world
    positions, triangle areas, where). Raises TexelError for an object without that UV map, non-finite UVs or
    zero-area UV triangles (naming the object and the fix)."""
    ob_eval = obj.evaluated_get(depsgraph)
    me = ob_eval.to_mesh()
    try:
        uv_name = resolve_uv_map(obj, uv_map, [layer.name for layer in me.uv_layers])
        if me.uv_layers.get(uv_name) is None:
            raise TexelError(f"The modifiers of '{obj.name}' drop its UV map {uv_name!r}: keep UVs in the modifier "
                             "stack or apply the modifiers, then bake")
        co, cn, uv, loops, verts = _mesh_corners(me, uv_name)
    finally:
        ob_eval.to_mesh_clear()
    M = np.array(ob_eval.matrix_world, dtype=np.float64)
    A = M[:3, :3]
    pos = co @ A.T + M[:3, 3]
    tri_p = pos[verts]
    area3d = 0.5 * np.linalg.norm(np.cross(tri_p[:, 1] - tri_p[:, 0], tri_p[:, 2] - tri_p[:, 0]), axis=1)
    bad, zero = uv_problems(uv[loops], area3d)
    where = f"'{obj.name}' (UV map {uv_name!r})"
    if bad.any():
        raise TexelError(f"{where}: {int(bad.sum())} triangles have NaN or infinite UV coordinates: unwrap the mesh "
                         "again (Edit Mode > UV > Unwrap)", 'nan',
                         f"its UV map {uv_name!r} has NaN or infinite coordinates")
    if zero.any():
        raise TexelError(f"{where}: {int(zero.sum())} triangles have zero area in the UV map, so their surface gets "
                         "no texels: unwrap the mesh again (Edit Mode > UV > Unwrap or Smart UV Project)", 'zero',
                         f"its UV map {uv_name!r} has zero-area faces")
    outside = outside_unit_square(uv[loops], area3d)
    if area3d[outside].sum() > OUTSIDE_REFUSED * max(area3d.sum(), 1e-30):
        raise TexelError(f"{where}: {int(outside.sum())} triangles lie outside the 0-1 UV square (UDIM tiles, or a "
                         "map spanning more than one tile), where a light map has no texels: give it a UV map "
                         "within 0-1 (UV > Lightmap Pack) or bake it to vertices", 'outside',
                         f"its UV map {uv_name!r} lies outside the 0-1 square")
    return uv_name, cn, uv, loops, verts, A, tri_p, area3d, where


def light_map_error(obj, depsgraph, uv_map=""):
    """None when ``obj``'s evaluated surface can hold a light map over its UV map, else the :class:`TexelError`
    (Target Auto then makes a UV map for it, ``bake.scene.uvmaps``, or bakes it to vertices: never refuses the bake)."""
    try:
        _checked_uv(obj, depsgraph, uv_map)
    except TexelError as ex:
        return ex
    return None



def texel_samples(obj, depsgraph, resolution, uv_map="", density=0.0, pool=None):
    """The :class:`TexelSamples` of a mesh object's evaluated surface over a UV map, at ``resolution`` or, with a
    ``density`` > 0 (texels per metre), at :func:`density_resolution` (rasterized in ``pool``'s threads, if any).
    Raises TexelError for an object without that UV map, non-finite UVs or zero-area UV triangles (naming the
    object and the fix)."""
    uv_name, cn, uv, loops, verts, A, tri_p, area3d, where = _checked_uv(obj, depsgraph, uv_map)
    keep = np.flatnonzero(area3d > 0)
    if density > 0:
        resolution = density_resolution(uv[loops[keep]], area3d[keep], density)
        if resolution > MAX_RESOLUTION:
            raise TexelError(f"{where}: {density:g} texels per metre need a {resolution}-texel light map, more than "
                             f"{MAX_RESOLUTION}: lower the texel density")
    R = check_resolution(resolution)
    raster = rasterize(uv[loops[keep]], R, pool=pool)
    tri = keep[raster.tri]
    bc = raster.bary
    positions = np.einsum("nk,nkj->nj", bc, tri_p[tri])
    nrm, ok = _shading_normals(bc, cn[loops[tri]], A)
    warnings = []
    if raster.overlaps:
        warnings.append(f"{where}: {raster.overlaps} texels are covered by overlapping UV triangles (mirrored or "
                        "stacked islands share texels, so they share lighting): give the light map its own "
                        "non-overlapping UV map (UV > Lightmap Pack)")
    if not len(raster):
        warnings.append(f"{where}: the UV map covers no texel at resolution {R}: raise the resolution")
    outside = int(np.count_nonzero(outside_unit_square(uv[loops], area3d)))
    if outside:
        warnings.append(f"{where}: {outside} triangles reach past the 0-1 UV square: their light there is the "
                        "light map's edge texels (keep islands within 0-1: UV > Pack Islands)")
    out = TexelSamples(obj.name, obj.data.name, R, uv_name, raster, positions, nrm, ok, verts[tri, 0], warnings)
    out.tri_vertices, out.tri_uv = verts.astype(np.int64), uv[loops]
    out.texel_size = texel_sizes(uv[loops], area3d, R)[tri]                 # per triangle, then per texel
    out.footprint = (bc, bary_steps(uv[loops], R)[tri], tri_p[tri])
    out.surface = (uv[loops], tri_p, cn[loops], A, area3d, keep)       # to rasterize again finer (bake.transfer.sunedges)
    return out

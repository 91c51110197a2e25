# SPDX-License-Identifier: GPL-3.0-or-later
"""What is texel-specific in a light-map bake: which objects and how (:class:`LightMaps`), their samples, the
filling of invalid and margin texels, writing the images, reading them back.

The bake itself is the vertex bake's (``engine.bake_steps`` with ``light_maps``): each covered texel of a
light-mapped object is one sample point (``texels.texel_samples``: the texel centre's world position and shading
normal), an element of kind ``'TEXEL'`` of ``samples.Samples``, so every mode, Split Sun, adaptive sampling and Auto
Order use the same estimators (``estimate``) and bounces (``bounce``) as vertices.

Interreflection: a ray that hits a light-mapped object gathers that object's transfer from its texels at the hit's
UV (bilinear over the four nearest covered texels, :class:`TexelGather`), not from its vertices: a low-poly object's
vertices would carry none of the shadows on it, and the light it reflects (onto a sphere above the ground, and back)
would be too bright where it lies in shadow. Hits on other objects gather from their vertex transfer. The light
bounced more than once is smooth: the bounces before the last gather it per patch of texels (:meth:`TexelGather.nodes`,
``bounce.bounce_steps``), so that a bake gathers over every texel's full entries once, not once per bounce (the
room's 44,000 texels and 42 M entries: ~4x less work); the light bounced once stays per texel. The entries are
not merged per (row, texel) pair (up to four per hit: a sort of them all cost more than the repeats do).

Texels whose rays start inside other geometry (the ground under a wall) see the back of faces near them: a texel
where more than ``BACKFACE_LIMIT`` of its rays hit a back face within two texels, or (enclosed: none of its rays
escaped, the ground inside a closed box) hit back faces at all, is invalid, like a game lightmapper's back-face test,
and is filled from valid neighbours (``texels.dilate``), as are the ``margin`` texels around every island. A
one-sided plane seen from behind at a distance (a roof from below, a panel with a window) is an occluder, as in
Cycles (``estimate._inside_fraction``).

Denoising (``bake.transfer.denoise``): texels are filtered over their grid neighbours on the same surface
(``denoise.texel_edges``, :func:`usable_neighbours`).
"""

import math

import numpy as np

from ..errors import BakeError
from ..scene import texels, uvmaps
from ..store import images, vertex_store
from . import bounce, denoise, parallel, sungrad
from .points import Samples

PATCH_SIDE = 32              # the bounces past the first read a light map per patch: about this many per side (0: off)
BACKFACE_LIMIT = 0.1          # a texel is invalid when more than this fraction of its rays hit back faces
KIND = 'TEXEL'                # samples.Samples.kind of texel samples
NEAREST = True                # TexelGather: a hit reads its nearest texel (False: the four around it, bilinear)
SPLIT_HITS = 1 << 16          # TexelGather: more hits than this are split in two threads (by row)


class LightMaps:
    """Which objects of a bake get light maps (``names``), at ``resolution`` (square) or, with ``density`` > 0, that
    many texels per metre (``texels.density_resolution``), over ``uv_map`` (empty: the render-active one), with
    ``margin`` texels of dilation around each island."""

    def __init__(self, names=(), resolution=512, uv_map="", density=0.0, margin=texels.DEFAULT_MARGIN):
        self.names = set(names)
        self.resolution, self.uv_map, self.density, self.margin = resolution, uv_map or "", float(density), margin

    def check(self):
        """Raise BakeError for a resolution out of range (unless a density sets it)."""
        if self.names and not self.density > 0:
            texels.check_resolution(self.resolution)

    def samples(self, objects, depsgraph):
        """{object name: texels.TexelSamples} of the light-mapped objects among ``objects``: over ``uv_map`` when
        named, else over the object's own UV map or, where that cannot hold a light map, one made for it
        (``bake.scene.uvmaps``, said in the samples' warnings). Raises BakeError."""
        return {ob.name: self._samples(ob, depsgraph) for ob in objects if ob.name in self.names}

    def _samples(self, ob, depsgraph):
        if self.uv_map:                                  # named: that one, whatever it is
            return texels.texel_samples(ob, depsgraph, self.resolution, self.uv_map, self.density, parallel)
        try:
            ts = texels.texel_samples(ob, depsgraph, self.resolution, "", self.density, parallel)
            reason = uvmaps.unfit_reason(ts)
        except texels.TexelError as ex:
            if not uvmaps.curable(ob, ex):
                raise
            ts, reason = None, ex.reason
        if reason is None:
            ts.uv_reason = "its own UV map"
            return ts
        name = uvmaps.ensure(ob, ts.resolution if ts is not None else self._resolution_guess(ob, depsgraph))
        depsgraph.update()
        made = texels.texel_samples(ob, depsgraph, self.resolution, name, self.density, parallel)
        made.uv_reason = f"made for it: {reason}"
        made.warnings.insert(0, f"'{ob.name}': light map over {name!r}, a UV map made for it ({reason}; "
                                f"{uvmaps.how_made(ob)}; its own UV maps are unchanged)")
        return made

    def _resolution_guess(self, ob, depsgraph):
        """The resolution to space a made UV map's islands for: the resolution, or at a density the side of a
        square of the object's surface at that density (its islands fill about two thirds of the square)."""
        if not self.density > 0:
            return self.resolution
        area = texels.world_area(ob.evaluated_get(depsgraph))
        return max(1, int(math.ceil(self.density * math.sqrt(area / 0.66))))


def as_samples(ts):
    """The ``samples.Samples`` of :class:`texels.TexelSamples` ``ts``: one element per covered texel (in the
    order of ``ts.texels``), sampled once at its surface point; texels without a normal get no sample."""
    idx = np.flatnonzero(ts.valid)
    out = Samples(KIND, len(ts), ts.valid, ts.positions[idx], ts.normals[idx], idx, np.ones(idx.size))
    if ts.footprint is not None:
        out.footprint = tuple(np.asarray(a)[idx] for a in ts.footprint)
    out.texel_size = np.asarray(ts.texel_size, dtype=np.float64)[idx]
    out.neighbours = denoise.texel_edges(ts.texels, ts.resolution, ts.positions, ts.texel_size, ts.valid)
    return out


def usable_neighbours(smp, back_fraction):
    """The neighbour pairs of texel samples ``smp`` whose texels are both valid after the bake (no more than
    ``BACKFACE_LIMIT`` of their rays on back faces: invalid texels are filled, they pull no neighbour), and the
    elements' normals (E, 3)."""
    E = smp.neighbours
    E = E[(np.asarray(back_fraction)[E] <= BACKFACE_LIMIT).all(axis=1)]
    normals = np.zeros((smp.element_count, 3))
    normals[smp.element] = smp.normals
    return E, normals


class TexelGather:
    """The gather entries of hit rays (a drop-in for ``bounce.gather_entries``) when some objects are light-mapped:
    hits on their triangles gather from their texels (bounce-system rows ``base`` + element): the nearest texel to the
    hit's UV that has a sample (``NEAREST``; else bilinearly over the four around it that have one); other hits from
    the hit triangle's vertices.

    ``maps``: {object index of ``geo``: (texels.TexelSamples, base)}. An object whose evaluated triangles differ
    from the light map's (non-finite vertices left out of the ray geometry) is not mapped: ``mapped`` lists those
    that are, the others keep gathering from vertices."""

    def __init__(self, geo, maps, n_rows):
        self.n_rows = int(n_rows)
        T = len(geo.triangles)
        self.owner = np.full(T, -1, dtype=np.int64)
        self.tri_uv = np.zeros((T, 3, 2))                   # per scene triangle: its light map's UVs, resolution
        self.tri_res = np.ones(T, dtype=np.int64)           # and where its table starts in ``lut``
        self.lut_start = np.zeros(T, dtype=np.int64)
        luts, start, self.mapped = [np.full(1, -1, dtype=np.int64)], 1, set()
        self.patches = []         # per mapped object: (texels.TexelSamples, its first row)
        for oi, (ts, base) in maps.items():
            a, b = int(geo.triangle_offset[oi]), int(geo.triangle_offset[oi + 1])
            local = geo.triangles[a:b] - geo.vertex_offset[oi]
            if local.shape != ts.tri_vertices.shape or not np.array_equal(local, ts.tri_vertices):
                continue
            self.owner[a:b] = oi
            self.mapped.add(oi)
            lut = np.full(ts.resolution ** 2, -1, dtype=np.int64)
            lut[ts.texels[ts.valid]] = base + np.flatnonzero(ts.valid)
            self.tri_uv[a:b], self.tri_res[a:b], self.lut_start[a:b] = ts.tri_uv, ts.resolution, start
            luts.append(lut)
            start += lut.size
            self.patches.append((ts, base))
        self.lut = np.concatenate(luts)     # every map's flat texel -> bounce-system row (-1: no sample)
        self.reflect = None                 # a glossy_bounce.SunReflection: the glossy layers' sun entries too
        self.directional = None             # (rows,) bool: these rows' directional entries too (sungrad.toward): 8th item

    def nodes(self):
        """(n_rows,) int64: the patch of every bounce-system row (``bounce.bounce_steps``' ``nodes``): the texels
        of a light-mapped object in blocks of about resolution / PATCH_SIDE texels, split by the direction of
        their normals (a box's sides, a wall's two faces), every other row alone; None when PATCH_SIDE is 0 (every
        bounce per texel)."""
        if not PATCH_SIDE:
            return None
        ids = np.arange(self.n_rows, dtype=np.int64)
        offset = self.n_rows
        for ts, base in self.patches:
            rows, key = _patches(ts, base)
            _u, inv = np.unique(key, axis=0, return_inverse=True)
            ids[rows] = offset + inv.ravel()
            offset += len(_u)
        return np.unique(ids, return_inverse=True)[1].ravel().astype(np.int64)

    def __call__(self, geo, rows, origins, dirs, tri, dist, S):
        """``bounce.gather_entries``' results for these hits. More than SPLIT_HITS hits: the rows below and above
        the middle of their range in two pieces (threads outside the chunks' own), the results one after the other."""
        S = np.broadcast_to(np.asarray(S, dtype=np.float64), rows.shape)
        emitted = bounce._emitted(geo, rows, origins, dirs, tri, dist, S)     # of every hit, as gather_entries'
        if len(rows) <= SPLIT_HITS or parallel.threads() < 2:
            *entries, glossy, toward = self._entries(geo, rows, origins, dirs, tri, dist, S)
            return (*entries, *emitted, glossy, toward)
        low = rows <= (int(rows.min()) + int(rows.max())) // 2
        done = parallel.map_each(lambda m: self._entries(geo, rows[m], origins[m], dirs[m], tri[m], dist[m], S[m]),
                                 (low, ~low))
        glossy = None if done[0][4] is None else tuple(np.concatenate([d[4][i] for d in done]) for i in range(5))
        toward = None if done[0][5] is None else \
            tuple(None if done[0][5][i] is None else np.concatenate([d[5][i] for d in done]) for i in range(4))
        return (*(np.concatenate([d[i] for d in done]) for i in range(4)), *emitted, glossy, toward)

    def _entries(self, geo, rows, origins, dirs, tri, dist, S):
        """(rows, cols, w (E, 3) float32, w2 (E, 3) float32, the sun reflection entries or None, the texels'
        directional entries (``sungrad.toward``) or None) of :meth:`__call__` (``S`` one value per hit): up to four
        entries per front-face hit (its texels, or its triangle's corners), the hits in row order (each row's entries
        one run); a (row, col) pair may repeat (the bounces sum them)."""
        facing = np.einsum("ij,ij->i", dirs, geo.tri_normals.take(tri, axis=0))
        front = np.flatnonzero(facing < 0)                   # back faces gather nothing
        front = front[np.argsort(rows[front], kind="stable")]
        rows, tri, S = rows[front], tri[front], S[front]
        corners, bc = bounce._hit_points(geo, origins.take(front, axis=0), dirs.take(front, axis=0), tri,
                                         dist[front])
        if self.reflect is None:
            alb = geo.hit_albedo(tri, bc)                    # (H, 3)
        else:
            alb, Ag, r = self.reflect.hits(tri, bc, corners, dirs.take(front, axis=0))
        on = self.owner[tri] >= 0
        cols, wts = np.zeros((len(tri), 4), dtype=np.int64), np.zeros((len(tri), 4))
        v = np.flatnonzero(~on)        # hits on other objects: the hit triangle's corners (as bounce.gather_entries)
        cols[v, :3], wts[v, :3] = corners[v], np.where(geo.valid[corners[v]], bc[v], 0.0)
        t = np.flatnonzero(on)
        cols[t], wts[t] = self._texels(tri[t], bc[t])
        wts /= S[:, None]
        keep = np.flatnonzero(wts.ravel() > 0)
        h = keep // 4
        a = alb.astype(np.float32).take(h, axis=0)
        w = a * wts.ravel()[keep, None].astype(np.float32)
        er, ec = rows.take(h), cols.ravel()[keep]
        glossy = None if self.reflect is None else self.reflect.entries(rows, cols, wts, Ag, r)
        toward = None
        if self.directional is not None:
            hit_dirs = dirs.take(front, axis=0)
            toward = sungrad.toward(er, ec, w, hit_dirs.take(h, axis=0), self.directional) + \
                (None if glossy is None else hit_dirs[self.reflect.kept(Ag)].astype(np.float32),)
        return er, ec, w, w * a, glossy, toward

    def _texels(self, tri, bc):
        """(cols (H, 4), weights (H, 4)) of hits at barycentric ``bc`` on light-mapped triangles ``tri``: with
        ``NEAREST`` the texel the hit's UV lies in, weight 1 (the largest of the bilinear weights; a UV on a texel
        boundary, as on a grid-aligned island's edge, takes the texel above it), or where it has no sample the
        nearest of the four around the UV that has one (:meth:`_around`); else the bilinear weights of the four.
        Unused columns weigh 0."""
        R = self.tri_res[tri]
        uv = np.einsum("hk,hkj->hj", bc, self.tri_uv.take(tri, axis=0))
        if not NEAREST:
            return self._around(tri, uv, R, False)
        cell = np.minimum(np.floor(uv * R[:, None]).astype(np.int64), (R - 1)[:, None])
        np.maximum(cell, 0, out=cell)
        cols, wts = np.zeros((len(tri), 4), dtype=np.int64), np.zeros((len(tri), 4))
        cols[:, 0] = self.lut.take(cell[:, 1] * R + cell[:, 0] + self.lut_start[tri])
        wts[:, 0] = cols[:, 0] >= 0
        miss = np.flatnonzero(cols[:, 0] < 0)
        if miss.size:
            cols[miss], wts[miss] = self._around(tri[miss], uv[miss], R[miss], True)
        return cols, wts

    def _around(self, tri, uv, R, nearest):
        """(cols (H, 4), weights (H, 4)): the bilinear weights of the four texels around ``uv`` that have a
        sample, normalized; with ``nearest`` only the largest of them (ties share)."""
        xy = uv * R[:, None] - 0.5                         # texel centres at integer coordinates
        i0 = np.floor(xy).astype(np.int64)
        f = xy - i0
        top = R - 1
        i = [np.minimum(np.maximum(i0[:, 0] + d, 0), top) for d in (0, 1)]
        j = [np.minimum(np.maximum(i0[:, 1] + d, 0), top) * R + self.lut_start[tri] for d in (0, 1)]
        fi, fj = (f[:, 0], 1 - f[:, 0]), (f[:, 1], 1 - f[:, 1])
        cols, wts = np.empty((len(tri), 4), dtype=np.int64), np.empty((len(tri), 4))
        for n, (di, dj) in enumerate(((0, 0), (0, 1), (1, 0), (1, 1))):
            cols[:, n] = self.lut.take(j[dj] + i[di])
            np.multiply(fi[1 - di], fj[1 - dj], out=wts[:, n])
        wts[cols < 0] = 0.0
        if nearest:
            top = np.maximum(np.maximum(wts[:, 0], wts[:, 1]), np.maximum(wts[:, 2], wts[:, 3]))
            wts[wts < top[:, None]] = 0.0
        tot = (wts[:, 0] + wts[:, 1] + wts[:, 2] + wts[:, 3])[:, None]
        return cols, wts / np.where(tot > 0, tot, 1.0)


def _patches(ts, base):
    """(rows, patch keys (N, 5)) of the texels of ``ts`` that have a sample: block column and row (blocks of
    ceil(R / PATCH_SIDE) texels) and the signs of their normal's components (a patch never spans two faces of a
    box)."""
    idx = np.flatnonzero(ts.valid)
    t = ts.texels[idx]
    f = -(-ts.resolution // PATCH_SIDE)
    sides = np.sign(np.round(ts.normals[idx], 3)).astype(np.int64)
    return base + idx, np.column_stack([(t % ts.resolution) // f, (t // ts.resolution) // f, sides])


class TexelResult:
    """The light map of one object: ``values`` (R * R, K) float32 (the image layout of ``bake.store.images``), and what
    the bake counted: texels (covered), invalid (filled from neighbours), border texels, overlaps."""

    def __init__(self, samples, values, invalid):
        self.name = samples.name
        self.mesh_name = samples.mesh_name
        self.resolution = samples.resolution
        self.uv_map = samples.uv_map
        self.uv_reason = getattr(samples, "uv_reason", "named for the bake")
        self.texels = len(samples)
        self.border = int(np.count_nonzero(samples.border))
        self.overlaps = samples.overlaps
        self.values = values
        self.invalid = invalid
        self.transfer = values            # what the vertex results call it (reports, tests)
        self.zero_normals = 0
        self.edges = None                 # (factor, corrections (F R * F R, suns)): bake.transfer.sunedges


def texel_grid(ts, T, back_fraction, margin):
    """(values over the light map's grid (R * R, K), the texels baked (R * R,) bool) of samples ``ts`` with values
    T (N, K) per covered texel: the invalid texels (no normal, or seeing back faces: more than ``BACKFACE_LIMIT`` of
    their rays) and the margin filled from valid neighbours (``texels.dilate``)."""
    valid = ts.valid & (np.asarray(back_fraction) <= BACKFACE_LIMIT)
    R = ts.resolution
    vals = np.zeros((R * R, T.shape[1]))
    vals[ts.texels] = T
    known = np.zeros(R * R, dtype=bool)
    known[ts.texels[valid]] = True
    need = np.zeros(R * R, dtype=bool)
    need[ts.texels[~valid]] = True
    return texels.dilate(vals, known, margin, need)[0], known


def texel_result(ts, T, back_fraction, margin, warnings, edges=None):
    """The :class:`TexelResult` of samples ``ts`` with transfer T (N, K) per covered texel and the fraction of each
    texel's rays that hit back faces (:func:`texel_grid`; a warning in ``warnings`` counts the texels filled);
    ``edges``: its sun-edge map (``bake.transfer.sunedges``), or None."""
    out, known = texel_grid(ts, T, back_fraction, margin)
    invalid = len(ts) - int(np.count_nonzero(known))
    if invalid:
        warnings.append(f"'{ts.name}': {invalid} texels start inside other geometry or have no normal: filled from "
                        "their neighbours")
    result = TexelResult(ts, out.astype(np.float32), invalid)
    result.edges = edges
    return result


def commit(texel_results, metas, margin=texels.DEFAULT_MARGIN):
    """Write the light maps with the bake's metadata (``metas``, one per result), all or nothing (raises BakeError,
    nothing changed). The objects' vertex stores are cleared. Returns warnings (``images.commit``)."""
    import bpy
    entries = []
    for r, meta in zip(texel_results, metas):
        me, ob = bpy.data.meshes.get(r.mesh_name), bpy.data.objects.get(r.name)
        if me is None or ob is None or ob.data != me:
            raise BakeError(f"'{r.name}' or its mesh changed during the bake: bake again")
        m = dict(meta, uv_map=r.uv_map, uv_reason=r.uv_reason, texels=int(r.texels), invalid_filled=int(r.invalid), margin=int(margin),
                 version=vertex_store.VERSION, vertex_count=len(me.vertices))     # an edit of the mesh: out of date
        entries.append(dict(object=r.name, mesh=r.mesh_name, values=r.values, resolution=r.resolution, meta=m,
                            edges=r.edges))
    return images.commit(bpy, entries, vertex_store) if entries else []


def drop_replaced(object_names):
    """After a written bake: remove the light-map images no mesh names any more (those objects' transfer now lives
    in attributes or new light maps; a copy of one of their meshes keeps its own). Returns warnings: the bake is
    written, so a failure here only leaves images that own nothing for the next clean-up."""
    import bpy
    try:
        images.collect(bpy)
    except Exception as ex:
        return [f"The bake is written, but removing the light-map images it replaces failed ({ex}): the next bake "
                "or Clear removes them"]
    return []


def report_lines(result):
    """One line per light-mapped object of a written bake result: texels, invalid texels filled, images (as the
    metadata records them), memory."""
    import bpy
    out = []
    for r in result.objects:
        if not isinstance(r, TexelResult):
            continue
        meta = images.read_meta(bpy.data.meshes[r.mesh_name]) if r.mesh_name in bpy.data.meshes else None
        if meta is None:                              # not written: nothing to say about its images
            continue
        atlas = images.atlas_of(meta)
        mb = atlas.megabytes
        names = meta["images"]
        edges = f", sun edges at {atlas.edge_factor}x ({atlas.edge.resolution}x{atlas.edge.resolution})" \
            if atlas.edge else ""
        out.append(f"'{r.name}': {r.texels:,} texels ({r.resolution}x{r.resolution}, UV map '{r.uv_map}', "
                   f"{r.border:,} on island borders), {r.invalid:,} invalid filled, {atlas.tiles} tiles in "
                   f"{', '.join(repr(n) for n in names)}{edges} ({mb:.1f} MB in memory)")
    return out

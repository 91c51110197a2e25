# SPDX-License-Identifier: GPL-3.0-or-later
"""The light-map bake: per-texel SH transfer over a UV map, stored in float images (``bake.images``).

Each covered texel of each object is a sample point (``bake.texels``): its world position and shading normal. The
transfer is the vertex bake's, per texel: UNSHADOWED T = cosine_lobe(n)/pi; SHADOWED the control-variate estimate
T = cosine_lobe(n)/pi - (1/N) sum_{k occluded} y(w_k) over N cosine-weighted scrambled Sobol directions
(``transfer.sequence_directions``, scrambles indexed by texel sample, so results do not depend on the step size);
split suns: one ray per texel and sun. Every texel casts ``samples`` rays (no adaptive stopping).

Texels whose rays start inside other geometry (the ground under a wall) see the back of faces: a texel where more
than ``BACKFACE_LIMIT`` of its rays hit back faces is invalid, like a game lightmapper's back-face test, and is filled
from valid neighbours (``texels.dilate``), as are the ``margin`` texels around every island.

The work is the generator :func:`bake_steps` (same steps and result type as ``transfer.bake_steps``); the images
and metadata are written only after its last step, all or nothing.
"""

import math
import time

import numpy as np

from .. import sh
from . import directions, images, storage, texels, transfer
from . import mesh as meshdata
from . import plan as bakeplan
from . import rays as raycast

BACKFACE_LIMIT = 0.1          # a texel is invalid when more than this fraction of its rays hit back faces


class TexelResult:
    """The light map of one object: ``values`` (R * R, K) float32 (the image layout of ``bake.images``), and what
    the bake counted: texels (covered), invalid (filled from neighbours), border texels, overlaps."""

    def __init__(self, samples, values, invalid):
        self.name = samples.name
        self.mesh_name = samples.mesh_name
        self.resolution = samples.resolution
        self.uv_map = samples.uv_map
        self.texels = len(samples)
        self.border = int(np.count_nonzero(samples.border))
        self.overlaps = samples.overlaps
        self.values = values
        self.invalid = invalid
        self.transfer = values            # what the vertex results call it (reports, tests)
        self.zero_normals = 0


def _prepare(context_or_scene, objects, settings, resolution, uv_map, density):
    settings = transfer.BakeSettings(**vars(settings)) if isinstance(settings, transfer.BakeSettings) \
        else transfer.BakeSettings(**settings)
    settings.validate()
    if settings.mode == 'INTERREFLECTED':
        raise transfer.BakeError("Light maps bake Unshadowed and Shadowed transfer: bake Interreflected to "
                                 "vertices (target Vertices)")
    if settings.order == transfer.AUTO_ORDER:
        raise transfer.BakeError("Light maps need a fixed order: set Order to 1-16 (Eevee fits scalar order 7)")
    try:
        if not density > 0:
            texels.check_resolution(resolution)
    except texels.TexelError as ex:
        raise transfer.BakeError(str(ex)) from None
    scene, view_layer, depsgraph = transfer._resolve(context_or_scene)
    objects = list(objects)
    transfer.check_receivers(objects)            # modifiers are fine: the evaluated surface and its UVs are baked
    try:
        samples = [texels.texel_samples(ob, depsgraph, resolution, uv_map, density) for ob in objects]
    except texels.TexelError as ex:
        raise transfer.BakeError(str(ex)) from None
    return settings, scene, view_layer, depsgraph, objects, samples


def _shadow_rays(backend, geo, s, origins, nrm, start, settings, progress):
    """Occluded-ray SH sums (m, n*n) and back-face fractions (m,) of texel samples start.. (a sub-generator).

    Visibility first (the backend's fast path), then the hit triangles of the occluded rays only, for the back-face
    test (most rays of a light map usually escape)."""
    S = settings.samples
    F = sh.tangent_frames(nrm).astype(np.float32)
    shifts, ang = directions.object_scrambles(settings.seed, s.name, start, len(nrm))
    dirs = directions.sequence_directions(F, shifts, ang, 0, S)
    vis, _ = yield from raycast.cast_pieces(backend, origins, dirs, False, settings.chunk_rays, progress)
    hit = (vis >= 0).reshape(len(nrm), S)
    occ = sh.row_sums(dirs[0], dirs[1], dirs[2], hit, settings.order) if hit.any() else \
        np.zeros((len(nrm), settings.order ** 2))
    back = np.zeros(hit.shape, dtype=bool)
    h = np.flatnonzero(hit.ravel())
    if h.size:
        d = np.ascontiguousarray(dirs.reshape(3, -1)[:, h])
        tri, _ = backend.cast(origins[h // S], d[:, :, None], True)
        got = tri >= 0                      # (a hit at distance ~0 may not repeat: counted as front-facing)
        back.ravel()[h[got]] = np.einsum("ij,ij->i", d[:, got].T.astype(np.float64), geo.tri_normals[tri[got]]) > 0
    return occ / S, back.mean(axis=1)


def _sun_blocked(backend, origins, nrm, sun_dirs):
    """(blocked (m, suns) bool, rays cast): one ray per sample toward each sun it faces."""
    blocked = np.zeros((len(nrm), len(sun_dirs)), dtype=bool)
    rays = 0
    for k in range(len(sun_dirs)):
        lit = np.flatnonzero(nrm @ sun_dirs[k] > 0)
        if not lit.size:
            continue
        dirs = np.broadcast_to(sun_dirs[k].astype(np.float32)[:, None, None], (3, lit.size, 1))
        tri, _ = backend.cast(origins[lit], dirs)
        blocked[lit[tri >= 0], k] = True
        rays += lit.size
    return blocked, rays


def _fill(s, T, valid, margin):
    """The object's image values (R * R, K): samples at their texels, invalid texels and the margin dilated."""
    R = s.resolution
    vals = np.zeros((R * R, T.shape[1]))
    vals[s.texels] = T
    known = np.zeros(R * R, dtype=bool)
    known[s.texels[valid]] = True
    need = np.zeros(R * R, dtype=bool)
    need[s.texels[~valid]] = True
    out, _ = texels.dilate(vals, known, margin, need)
    return out.astype(np.float32)


def bake_steps(context_or_scene, objects, settings, resolution=512, uv_map="", margin=texels.DEFAULT_MARGIN,
               write=True, density=0.0):
    """Bake light maps of ``objects``; a generator of ``(fraction, message, rays)`` steps returning a
    ``transfer.BakeResult`` whose objects are :class:`TexelResult`. Closing it early or an error changes nothing.
    ``density`` > 0: each object's resolution gives that many texels per metre (``texels.density_resolution``)
    instead of ``resolution``. Raises ``transfer.BakeError`` for problems a user can fix (no UV map, bad UVs,
    resolution out of range)."""
    t_start = time.perf_counter()
    settings, scene, view_layer, depsgraph, objects, samples = _prepare(context_or_scene, objects, settings,
                                                                         resolution, uv_map, density)
    result = transfer.BakeResult(settings)
    for s in samples:
        result.warnings.extend(s.warnings)
    suns = bakeplan.build_plan(scene, settings).suns          # the split suns, as the vertex bake takes them
    sun_dirs = np.array([d for d, _f in suns]).reshape(len(suns), 3)
    result.sun_directions = sun_dirs
    names = [ob.name for ob in objects]
    geo = backend = None
    if settings.mode == 'SHADOWED':
        occluders = meshdata.occluder_objects(view_layer, result.warnings)
        geo = meshdata.scene_geometry(depsgraph, objects + [o for o in occluders if o.name not in names],
                                      instances=True, receivers=set())     # texels need no vertex mapping
        backend = raycast.make_backend(geo, settings.backend, result.warnings)
    try:
        result = yield from _bake_objects(result, settings, samples, geo, backend, sun_dirs, margin)
    finally:
        if backend is not None:
            backend.close()
    result.seconds = time.perf_counter() - t_start
    if write:
        commit(result, margin)
    return result


def _bake_objects(result, settings, samples, geo, backend, sun_dirs, margin):
    """The texel loop of :func:`bake_steps` (a sub-generator filling ``result``)."""
    order, nn = settings.order, settings.order ** 2
    total = sum(int(np.count_nonzero(s.valid)) for s in samples)
    yield 0.0, f"{total:,} texels of {len(samples)} objects", 0
    count = [0, 0, 0, total]                      # rays, sun rays, texels done, texels in all
    for s in samples:
        T = np.zeros((len(s), nn + len(sun_dirs)))
        valid = s.valid.copy()
        idx = np.flatnonzero(valid)
        if idx.size:
            T[idx, :nn] = sh.cosine_lobe(s.normals[idx], order) / math.pi
            if len(sun_dirs):
                T[idx, nn:] = np.maximum(s.normals[idx] @ sun_dirs.T, 0.0) / math.pi
        if settings.mode == 'SHADOWED' and idx.size:
            yield from _shadowed(s, T, valid, idx, settings, geo, backend, sun_dirs, count)
        invalid = int(np.count_nonzero(~valid))
        result.objects.append(TexelResult(s, _fill(s, T, valid, margin), invalid))
        if invalid:
            result.warnings.append(f"'{s.name}': {invalid} texels start inside other geometry or have no normal: "
                                   "filled from their neighbours")
    result.rays, result.sun_rays = count[0], count[1]
    result.rays_per_vertex = float(settings.samples) if count[0] else 0.0
    return result


def _shadowed(s, T, valid, idx, settings, geo, backend, sun_dirs, count):
    """Subtract the occluded rays' transfer of one object's texels ``idx`` from T, zero blocked suns, mark texels
    that see back faces invalid (a sub-generator; ``count`` = [rays, sun rays, texels done, texels in all])."""
    nn = settings.order ** 2
    oi = geo.index_of(s.name)
    bias = transfer.scene_bias(geo.diagonal)
    chunk = max(1, settings.chunk_rays // max(1, settings.samples))
    for a in range(0, idx.size, chunk):
        ti = idx[a:a + chunk]
        vid = int(geo.vertex_offset[oi]) + s.corner_vertex[ti]
        origins = raycast.ray_origins(backend, geo, vid, s.positions[ti], s.normals[ti], bias)
        msg = f"{s.name}: {min(a + chunk, idx.size):,}/{idx.size:,} texels"

        def progress(r, _base=count[0], _done=count[2], _msg=msg):
            return 0.98 * min(1.0, (_done + r / settings.samples) / max(1, count[3])), _msg, _base + r

        occ, back = yield from _shadow_rays(backend, geo, s, origins, s.normals[ti], a, settings, progress)
        T[ti, :nn] -= occ
        valid[ti[back > BACKFACE_LIMIT]] = False
        if len(sun_dirs):
            blocked, n_sun = _sun_blocked(backend, origins, s.normals[ti], sun_dirs)
            T[ti, nn:] = np.where(blocked, 0.0, T[ti, nn:])
            count[1] += n_sun
        count[0] += ti.size * settings.samples
        count[2] += ti.size
        yield 0.98 * min(1.0, count[2] / max(1, count[3])), msg, count[0]


def commit(result, margin=texels.DEFAULT_MARGIN):
    """Write every object's light map and metadata, all or nothing (raises BakeError, nothing changed)."""
    import bpy
    s = result.settings
    entries = []
    for r in result.objects:
        me, ob = bpy.data.meshes.get(r.mesh_name), bpy.data.objects.get(r.name)
        if me is None or ob is None or ob.data != me:
            raise transfer.BakeError(f"'{r.name}' or its mesh changed during the bake: bake again")
        meta = dict(order=s.order, mode=s.mode, samples=s.samples if s.mode != 'UNSHADOWED' else 0, bounces=0,
                    channels=s.channels, rays=int(result.rays), seconds=float(result.seconds), adaptive=False,
                    rays_per_vertex=float(result.rays_per_vertex), no_rays=False,
                    suns=len(result.sun_directions), sun_directions=result.sun_directions.ravel().tolist(),
                    uv_map=r.uv_map, texels=int(r.texels), invalid_filled=int(r.invalid), margin=int(margin),
                    version=storage.VERSION)
        entries.append(dict(object=r.name, mesh=r.mesh_name, values=r.values, resolution=r.resolution, meta=meta))
    try:
        images.commit(bpy, entries, storage.clear_transfer)
    except images.ImageError as ex:
        raise transfer.BakeError(str(ex)) from None
    result.written = True


# ----------------------------------------------------------------------------------------------------------------
# Reading a light-map bake (the same API as the vertex store in ``bake.transfer``)

def is_baked(mesh):
    return images.is_texel_baked(mesh)


def read_transfer(mesh):
    """(transfer (R * R, K) float32 per texel, meta) of a texel-baked mesh, K = channels * order**2. Raises
    BakeError."""
    import bpy
    try:
        values, meta = images.read_transfer(bpy, mesh)
    except images.ImageError as ex:
        raise transfer.BakeError(str(ex)) from None
    return values[:, :meta["channels"] * meta["order"] ** 2], meta


def read_sun_transfer(mesh):
    """(sun transfer (R * R, suns * channels) float32, sun directions (suns, 3)) of a texel-baked mesh."""
    import bpy
    try:
        values, meta = images.read_transfer(bpy, mesh)
    except images.ImageError as ex:
        raise transfer.BakeError(str(ex)) from None
    ns = int(meta.get("suns", 0))
    dirs = np.asarray(meta.get("sun_directions", []), dtype=np.float64).reshape(ns, 3)
    return values[:, meta["channels"] * meta["order"] ** 2:], dirs


def write_lighting(obj, meta, rgb):
    """Write per-texel RGB lighting (R * R, 3) into the float image "<object name> PRT lighting"."""
    import bpy
    return images.write_lighting(bpy, obj.name, meta["resolution"], rgb)


def clear(mesh):
    """Remove a mesh's light-map images and metadata; returns the images removed."""
    import bpy
    return images.clear(bpy, mesh)


def drop_replaced(result):
    """After a written vertex bake: remove the light-map images of its objects (their transfer now lives in
    attributes)."""
    import bpy
    if result.written:
        for r in result.objects:
            if not isinstance(r, TexelResult):
                images.remove_owned(bpy, r.name)


def report_lines(result):
    """One line per light-mapped object of a bake result: texels, invalid texels filled, images, memory."""
    out = []
    for r in result.objects:
        if not isinstance(r, TexelResult):
            continue
        count = images.image_count(r.values.shape[1])
        mb = count * r.resolution ** 2 * 16 / 2 ** 20
        out.append(f"'{r.name}': {r.texels:,} texels ({r.resolution}x{r.resolution}, UV map '{r.uv_map}', "
                   f"{r.border:,} on island borders), {r.invalid:,} invalid filled, {count} images "
                   f"'{images.image_names(r.name, count)[0]}'.. ({mb:.1f} MB)")
    return out

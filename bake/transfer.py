# SPDX-License-Identifier: GPL-3.0-or-later
"""Transfer baking (Sloan, Kautz and Snyder 2002): per-vertex SH transfer vectors, stored in color attributes.

Semantics
---------
A transfer vector T (per vertex) dotted with the scene's SH *radiance* coefficients L (``lighting.scene_lighting``)
gives the vertex's lighting = (1/pi) int L(w) V(w) max(n.w, 0) dw (+ bounced light), what a Cycles Diffuse bake
without the Color pass returns. Shading = albedo * lighting.

Modes
-----
- ``UNSHADOWED``: analytic, no rays: T = sh.cosine_lobe(n) / pi.
- ``SHADOWED``: ray-cast visibility over cosine-weighted, per-vertex randomized Sobol directions w_k (pdf cos/pi,
  :func:`hemisphere_directions`). The plain estimator is T = (1/N) sum_k V_k y(w_k). The bake uses the unbiased
  control-variate form T = cosine_lobe(n)/pi - (1/N) sum_{k occluded} y(w_k): the unshadowed part is exact (an
  unoccluded vertex gets the analytic transfer, no noise) and the basis is only evaluated for occluded rays.
- ``INTERREFLECTED``: Sloan's multi-bounce transfer, RGB. Bounce 0 is the shadowed transfer T0 of every occluder
  vertex (unselected objects too; computed, not stored). Then ``bounces`` times
  T_b(p) = T0(p) + (1/N) sum_{k hits a front face} albedo(q_k) T_{b-1}(q_k),
  where q_k is the hit point, T_{b-1}(q_k) the barycentric interpolation of the hit triangle's vertex transfer and
  albedo the hit face's material color (``mesh.material_albedo``). No cosine factor appears: the samples are
  cosine-distributed. A ray that hits the **back** of a face (the side its normals point away from) is occluded and
  gathers nothing: per-vertex transfer describes the front side only. Hard edges need split vertices (the transfer of
  a vertex shared by a floor and a wall is computed about their averaged normal).

Rays start at the vertex offset by ``BIAS_FACTOR`` x the scene's bounding-box diagonal along the normal, so tiny and
huge scenes bake the same. Vertices with a zero normal get zero transfer (counted in the result's warnings).

Storage (layout ``flat4-v1``)
-----------------------------
Per vertex a flat vector of K values: K = n*n (scalar transfer, UNSHADOWED/SHADOWED) or K = 3*n*n (RGB transfer,
INTERREFLECTED, channel-major: all n*n red coefficients, then green, then blue; coefficient index i = l(l+1)+m).
It is split into chunks of four: FLOAT_COLOR POINT attributes ``prt_t0``, ``prt_t1``, ... where attribute j holds
values 4j..4j+3 as RGBA (the last one zero-padded). ``mesh["prt"]`` holds the metadata: order, mode, samples, bounces,
channels (1 or 3), count (attributes), layout, rays, seconds, version, vertex_count.

The work is the generator :func:`bake_steps`; results are written only after its last step (all or nothing).
"""

import gc
import math
import time
import zlib
from itertools import chain, repeat
from operator import itemgetter, truth

import numpy as np

from .. import sh
from . import mesh as meshdata

MODES = ('UNSHADOWED', 'SHADOWED', 'INTERREFLECTED')
MAX_ORDER = 16
LAYOUT = "flat4-v1"
VERSION = "0.1.0"
PREFIX = "prt_t"
META_KEY = "prt"
LIGHTING_ATTR = "prt_lighting"
BIAS_FACTOR = 1e-4
EEVEE_MAX_MESH_ATTRIBUTES = 14
CHUNK_RAYS = 1 << 16          # rays per step (a step takes ~0.1-0.2 s)
ENTRY_CHUNK = 1 << 15         # gather entries processed at once in a bounce (memory bound)
_INDEX = itemgetter(2)
_DIST = itemgetter(3)
_INDEX_DIST = itemgetter(2, 3)
_FIRST, _SECOND = itemgetter(0), itemgetter(1)
_MISS_INDEX = {None: -1}          # dict.get(key, key): None -> -1, an index -> itself
_MISS_DIST = {None: math.nan}


class BakeError(Exception):
    """A bake that cannot run, with a message telling the user what to do. Nothing was changed."""


class BakeSettings:
    """What to bake: SH order, samples (rays per vertex), mode, bounces (INTERREFLECTED), seed, rays per step."""

    def __init__(self, order=3, samples=256, mode='SHADOWED', bounces=2, seed=0, chunk_rays=CHUNK_RAYS):
        self.order = int(order)
        self.samples = int(samples)
        self.mode = str(mode)
        self.bounces = int(bounces)
        self.seed = int(seed)
        self.chunk_rays = int(chunk_rays)

    def validate(self):
        if not 1 <= self.order <= MAX_ORDER:
            raise BakeError(f"Order {self.order} is out of range: use 1 to {MAX_ORDER}")
        if self.mode not in MODES:
            raise BakeError(f"Unknown mode {self.mode!r}: use one of {', '.join(MODES)}")
        if self.samples < 1 and self.mode != 'UNSHADOWED':
            raise BakeError("Samples must be at least 1")
        if self.bounces < 0:
            raise BakeError("Bounces must be 0 or more")
        return self

    @property
    def channels(self):
        return 3 if self.mode == 'INTERREFLECTED' else 1


def eevee_attribute_count(order, channels):
    """Number of ``prt_t*`` attributes a bake needs, ceil(channels * order**2 / 4); Eevee allows 14 per material.

    ====== ============== ==========  ======================================
    order  scalar (1 ch)  RGB (3 ch)
    ====== ============== ==========  ======================================
    1      1              1
    2      1              3
    3      3              7
    4      4              12          RGB fits up to order 4
    5      7              19
    6      9              27
    7      13             37          scalar fits up to order 7
    8      16             48
    ====== ============== ==========  ======================================

    Beyond the limit the bake still works (Cycles, apply_lighting, export) but Eevee cannot shade it.
    """
    return -(-int(channels) * int(order) ** 2 // 4)


def eevee_fits(order, channels):
    """True when the bake's attributes fit Eevee's limit of 14 mesh attributes per material."""
    return eevee_attribute_count(order, channels) <= EEVEE_MAX_MESH_ATTRIBUTES


def attribute_names(count):
    return [f"{PREFIX}{j}" for j in range(count)]


def _is_transfer_attr(name):
    return name.startswith(PREFIX) and name[len(PREFIX):].isdigit()


# ----------------------------------------------------------------------------------------------------------------
# Sampling and ray casting

def hemisphere_directions(normals, n, seed):
    """The directions of ``sh.hemisphere_directions(normals, n, seed)`` computed in float32 (to ~1e-5), ~2.5x faster.

    Cosine-weighted Sobol points with a per-vertex digital shift and a per-vertex rotation about the normal
    (folded into the azimuth), mapped with the Shirley-Chiu concentric map and Duff et al. frames. (V, n, 3) float32:
    single precision is ample for visibility rays (unit length to 2e-7) and halves the work of the bake's hot path.
    """
    f32 = np.float32
    F = sh.tangent_frames(normals).astype(f32)
    V = F.shape[0]
    rng = np.random.default_rng(seed)
    shifts = rng.integers(0, 2 ** 32, size=(V, 2), dtype=np.uint64).astype(np.uint32)
    ang = rng.uniform(0.0, 2.0 * np.pi, size=V).astype(f32)
    u = (sh.sobol_2d_uint(n)[None] ^ shifts[:, None, :]).astype(f32)
    u *= f32(2.0 / 2.0 ** 32)
    u -= f32(1.0)
    a, b = u[..., 0], u[..., 1]
    first = np.abs(a) > np.abs(b)
    r = np.where(first, a, b)
    with np.errstate(divide="ignore", invalid="ignore"):
        phi = np.where(first, f32(np.pi / 4.0) * (b / a), f32(np.pi / 2.0) - f32(np.pi / 4.0) * (a / b))
    phi[(a == 0) & (b == 0)] = 0.0
    phi += ang[:, None]
    x = r * np.cos(phi)
    y = r * np.sin(phi)
    z = np.sqrt(np.maximum(f32(0.0), f32(1.0) - x * x - y * y))
    out = F[:, None, :, 0] * x[..., None]
    out += F[:, None, :, 1] * y[..., None]
    out += F[:, None, :, 2] * z[..., None]
    return out


def cast(ray_cast, origins, dirs, need_distance=False):
    """Cast ``len(origins) * S`` rays: origin i with each of its S directions ``dirs[i]`` (V, S, 3).

    The loop is ``map(ray_cast, origins, directions)``: no per-ray Python bytecode. Directions are fed by
    ``zip`` over three coordinate lists (zip reuses its result tuple: no per-ray allocation); origins repeat per
    vertex; only the needed fields of each result are kept; the garbage collector is paused meanwhile (the
    millions of short-lived objects would otherwise trigger needless collections).
    Returns (tri, dist): int64 (V*S,) hit triangle index (-1 = miss) and, when asked, float64 hit distances.
    Without ``need_distance`` only visibility is kept: tri is 0 for a hit (any triangle) and -1 for a miss.
    """
    S = dirs.shape[1]
    n = dirs.shape[0] * S
    d = dirs.reshape(-1, 3)
    gc_was = gc.isenabled()
    gc.disable()
    try:
        olist = origins.tolist()
        dzip = zip(d[:, 0].tolist(), d[:, 1].tolist(), d[:, 2].tolist())
        rays = map(ray_cast, chain.from_iterable(map(repeat, olist, repeat(S))), dzip)
        if not need_distance:
            # Visibility only: a hit has a (positive) distance, a miss None; operator.truth maps them to bool in C.
            hit = np.fromiter(map(truth, map(_DIST, rays)), dtype=bool, count=n)
            return np.where(hit, 0, -1), None
        res = list(map(_INDEX_DIST, rays))
        idx = list(map(_FIRST, res))
        dist = list(map(_SECOND, res))
        return (np.fromiter(map(_MISS_INDEX.get, idx, idx), dtype=np.int64, count=n),
                np.fromiter(map(_MISS_DIST.get, dist, dist), dtype=np.float64, count=n))
    finally:
        if gc_was:
            gc.enable()


def _chunk_seed(seed, name, start):
    return [int(seed) & 0xFFFFFFFF, zlib.crc32(name.encode()), int(start)]


def _segment_sums(rows, values):
    """Sum the rows of ``values`` per run of equal (sorted) ``rows``: (unique rows, sums)."""
    starts = np.flatnonzero(np.concatenate(([True], rows[1:] != rows[:-1])))
    return rows[starts], np.add.reduceat(values, starts, axis=0)


def _barycentric(p, a, b, c):
    """Barycentric coordinates (H, 3) of points p in triangles (a, b, c), clamped to the triangle."""
    v0, v1, v2 = b - a, c - a, p - a
    d00 = np.einsum("ij,ij->i", v0, v0)
    d01 = np.einsum("ij,ij->i", v0, v1)
    d11 = np.einsum("ij,ij->i", v1, v1)
    d20 = np.einsum("ij,ij->i", v2, v0)
    d21 = np.einsum("ij,ij->i", v2, v1)
    den = d00 * d11 - d01 * d01
    den = np.where(np.abs(den) > 0, den, 1.0)
    v = (d11 * d20 - d01 * d21) / den
    w = (d00 * d21 - d01 * d20) / den
    bc = np.stack([1.0 - v - w, v, w], axis=1)
    bc = np.clip(bc, 0.0, 1.0)
    s = bc.sum(axis=1, keepdims=True)
    return np.where(s > 0, bc / np.where(s > 0, s, 1.0), 1.0 / 3.0)


# ----------------------------------------------------------------------------------------------------------------
# Results, storage

class ObjectResult:
    """The bake of one object: ``transfer`` (V, K) float32 (layout above) for its original mesh."""

    def __init__(self, name, mesh_name, transfer, zero_normals):
        self.name = name
        self.mesh_name = mesh_name
        self.transfer = transfer
        self.zero_normals = zero_normals


class BakeResult:
    """What :func:`bake_steps` returns: per-object results, rays cast, seconds, warnings, and whether written."""

    def __init__(self, settings):
        self.settings = settings
        self.objects = []
        self.rays = 0
        self.seconds = 0.0
        self.warnings = []
        self.written = False

    @property
    def rays_per_second(self):
        return self.rays / self.seconds if self.seconds > 0 else 0.0


def read_meta(mesh):
    """The bake metadata of a mesh as a plain dict, or None when it has no (valid) bake."""
    meta = mesh.get(META_KEY)
    if meta is None or not hasattr(meta, "to_dict"):
        return None
    meta = meta.to_dict()
    if meta.get("layout") != LAYOUT:
        return None
    return meta


def is_baked(mesh):
    return read_meta(mesh) is not None


def read_transfer(mesh):
    """(transfer (V, K) float32, meta) of a baked mesh; K = channels * order**2. Raises BakeError."""
    meta = read_meta(mesh)
    if meta is None:
        raise BakeError(f"Mesh '{mesh.name}' has no PRT transfer: bake it first")
    nv = len(mesh.vertices)
    count = int(meta["count"])
    k = int(meta["channels"]) * int(meta["order"]) ** 2
    buf = np.empty((nv, 4 * count), dtype=np.float32)
    tmp = np.empty(nv * 4, dtype=np.float32)
    for j, name in enumerate(attribute_names(count)):
        attr = mesh.attributes.get(name)
        if attr is None or attr.domain != 'POINT' or attr.data_type != 'FLOAT_COLOR':
            raise BakeError(f"Mesh '{mesh.name}': transfer attribute {name!r} is missing: re-bake")
        attr.data.foreach_get("color", tmp)
        buf[:, 4 * j:4 * j + 4] = tmp.reshape(nv, 4)
    return buf[:, :k], meta


def _snapshot(mesh):
    """Everything a bake may change on a mesh: the prt_t* attribute values and the metadata."""
    attrs = {}
    for name in [a.name for a in mesh.attributes if _is_transfer_attr(a.name)]:
        a = mesh.attributes[name]
        n = len(a.data)
        size = 4 if a.data_type in {'FLOAT_COLOR', 'BYTE_COLOR'} else None
        if size is None or a.domain != 'POINT':
            attrs[name] = (a.domain, a.data_type, None)
            continue
        buf = np.empty(n * 4, dtype=np.float32)
        a.data.foreach_get("color", buf)
        attrs[name] = (a.domain, a.data_type, buf)
    meta = mesh.get(META_KEY)
    return attrs, (meta.to_dict() if hasattr(meta, "to_dict") else meta)


def _restore(mesh, snap):
    attrs, meta = snap
    clear_transfer(mesh)
    for name, (domain, dtype, buf) in attrs.items():
        mesh.attributes.new(name, dtype, domain)
        if buf is not None:
            mesh.attributes[name].data.foreach_set("color", buf)
    if meta is not None:
        mesh[META_KEY] = meta


def clear_transfer(mesh):
    """Remove every prt_t* attribute and the metadata from a mesh; returns the number of attributes removed."""
    names = [a.name for a in mesh.attributes if _is_transfer_attr(a.name)]
    for name in names:
        mesh.attributes.remove(mesh.attributes[name])   # re-fetched by name each time
    if META_KEY in mesh:
        del mesh[META_KEY]
    return len(names)


def write_transfer(mesh, transfer, meta):
    """Replace the mesh's transfer by ``transfer`` (V, K) and ``meta`` (see the module docstring)."""
    transfer = np.asarray(transfer, dtype=np.float32)
    nv, k = transfer.shape
    if nv != len(mesh.vertices):
        raise BakeError(f"Mesh '{mesh.name}' has {len(mesh.vertices)} vertices, the bake {nv}: re-bake")
    count = -(-k // 4)
    padded = np.zeros((nv, 4 * count), dtype=np.float32)
    padded[:, :k] = transfer
    clear_transfer(mesh)
    for j, name in enumerate(attribute_names(count)):
        mesh.attributes.new(name, 'FLOAT_COLOR', 'POINT')
        mesh.attributes[name].data.foreach_set("color", np.ascontiguousarray(padded[:, 4 * j:4 * j + 4]).ravel())
    meta = dict(meta, count=count, layout=LAYOUT, version=VERSION, vertex_count=nv)
    mesh[META_KEY] = meta
    mesh.update()


# ----------------------------------------------------------------------------------------------------------------
# Lighting

def vertex_lighting(transfer, meta, coeffs):
    """Per-vertex RGB lighting (V, 3) = transfer . coeffs; coeffs (m*m, 3) SH radiance.

    Uses the common bands min(order, m) (the SH basis is orthonormal, so truncating both sides is exact for the
    common part). Scalar transfer is applied per color channel; RGB transfer channel by channel.
    """
    n = int(meta["order"])
    ch = int(meta["channels"])
    coeffs = np.asarray(coeffs, dtype=np.float64)
    m = int(round(math.sqrt(coeffs.shape[0])))
    k = min(n, m) ** 2
    T = np.asarray(transfer, dtype=np.float64)
    if ch == 1:
        return T[:, :k] @ coeffs[:k]
    T = T.reshape(len(T), 3, n * n)[:, :, :k]
    return np.einsum("vck,kc->vc", T, coeffs[:k])


def write_lighting(mesh, rgb):
    """Write (V, 3) lighting to the FLOAT_COLOR POINT attribute ``prt_lighting`` (alpha 1), replacing it."""
    nv = len(mesh.vertices)
    rgba = np.ones((nv, 4), dtype=np.float32)
    rgba[:, :3] = rgb
    old = mesh.attributes.get(LIGHTING_ATTR)
    if old is not None and (old.domain != 'POINT' or old.data_type != 'FLOAT_COLOR'):
        mesh.attributes.remove(old)
    if mesh.attributes.get(LIGHTING_ATTR) is None:
        mesh.attributes.new(LIGHTING_ATTR, 'FLOAT_COLOR', 'POINT')
    mesh.attributes[LIGHTING_ATTR].data.foreach_set("color", rgba.ravel())
    mesh.update()


# ----------------------------------------------------------------------------------------------------------------
# Checks

def check_receivers(objects, depsgraph=None):
    """Raise BakeError unless every object can be baked: a mesh object whose mesh is local, used by no other
    object, and (given a depsgraph) whose modifiers keep the vertex count."""
    import bpy
    objects = list(objects)
    if not objects:
        raise BakeError("No mesh object selected: select the objects to bake")
    for ob in objects:
        if ob.type != 'MESH':
            raise BakeError(f"'{ob.name}' is not a mesh object")
        me = ob.data
        if me.library is not None or getattr(me, "override_library", None) is not None:
            raise BakeError(f"The mesh of '{ob.name}' is linked from a library: make it local to bake it")
        users = [o.name for o in bpy.data.objects if o.data == me and o != ob]
        if users:
            raise BakeError(f"'{ob.name}' shares its mesh '{me.name}' with {', '.join(sorted(users)[:3])}: each "
                            "needs its own transfer. Make it single user (Object > Relations > Make Single User)")
        if depsgraph is not None:
            nv_eval = len(ob.evaluated_get(depsgraph).data.vertices)
            if nv_eval != len(me.vertices):
                raise BakeError(f"The modifiers of '{ob.name}' change its vertex count ({len(me.vertices)} -> "
                                f"{nv_eval}): apply them (Object > Apply > Visual Geometry to Mesh) or disable them, "
                                "then bake")


def scene_bias(diagonal):
    """Ray origin offset along the normal: BIAS_FACTOR x the scene's bounding-box diagonal."""
    return BIAS_FACTOR * float(diagonal)


# ----------------------------------------------------------------------------------------------------------------
# The bake

def _resolve(context_or_scene):
    import bpy
    if hasattr(context_or_scene, "view_layer") and hasattr(context_or_scene, "scene"):
        ctx = context_or_scene
        return ctx.scene, ctx.view_layer, ctx.evaluated_depsgraph_get()
    scene = context_or_scene
    if bpy.context.scene == scene:
        return scene, bpy.context.view_layer, bpy.context.evaluated_depsgraph_get()
    vl = scene.view_layers[0]
    dg = vl.depsgraph
    dg.update()
    return scene, vl, dg


def bake_steps(context_or_scene, objects, settings, write=True):
    """Bake transfer for ``objects`` (mesh objects); a generator of steps.

    Yields ``(fraction, message, rays)`` after each chunk of work (fraction in [0, 1], rays cast so far) and returns
    a :class:`BakeResult` (``StopIteration.value``; :func:`run` drives it to the end). Results are written to the
    original meshes only after the last step and only if ``write``: closing the generator early (cancel) or an
    exception leaves every mesh as it was. Raises BakeError for problems a user can fix.
    """
    import bpy
    t_start = time.perf_counter()
    settings = BakeSettings(**vars(settings)) if isinstance(settings, BakeSettings) else BakeSettings(**settings)
    settings.validate()
    scene, view_layer, depsgraph = _resolve(context_or_scene)
    objects = list(objects)
    check_receivers(objects, depsgraph)
    result = BakeResult(settings)
    order, S, nn = settings.order, settings.samples, settings.order ** 2
    receiver_names = [ob.name for ob in objects]

    if settings.mode == 'UNSHADOWED':
        geo = meshdata.scene_geometry(depsgraph, objects)
    else:
        occluders = meshdata.occluder_objects(view_layer)
        geo = meshdata.scene_geometry(depsgraph, objects + [o for o in occluders if o.name not in receiver_names])
    bias = scene_bias(geo.diagonal)
    yield 0.0, f"evaluated {len(geo.objects)} objects, {geo.vertex_count} vertices, {len(geo.triangles)} triangles", 0

    # Which vertices get rays (global index ranges): receivers, or every object for interreflection.
    if settings.mode == 'INTERREFLECTED':
        cast_objects = list(range(len(geo.objects)))
    else:
        cast_objects = [geo.index_of(n) for n in receiver_names]
    T0 = {}                      # object index -> (V, nn) float64 bounce-0 transfer
    entries = []                 # interreflection gather entries per chunk: (rows, cols, w (E, 3))
    total_rays = sum(int(geo.objects[i].valid.sum()) for i in cast_objects) * (S if settings.mode != 'UNSHADOWED'
                                                                                 else 0)
    rays = 0
    ray_cast = None
    if settings.mode != 'UNSHADOWED' and total_rays:
        ray_cast = geo.bvh().ray_cast
    chunk_v = max(1, settings.chunk_rays // max(1, S))
    need_hits = settings.mode == 'INTERREFLECTED'
    inv_pi = 1.0 / math.pi

    for oi in cast_objects:
        arr = geo.objects[oi]
        V = arr.vertex_count
        T = np.zeros((V, nn))
        valid_idx = np.flatnonzero(arr.valid)
        if valid_idx.size:
            T[valid_idx] = sh.cosine_lobe(arr.normals[valid_idx], order) * inv_pi
        if settings.mode != 'UNSHADOWED':
            voff = int(geo.vertex_offset[oi])
            for start in range(0, valid_idx.size, chunk_v):
                vi = valid_idx[start:start + chunk_v]
                nrm = arr.normals[vi]
                dirs = hemisphere_directions(nrm, S, _chunk_seed(settings.seed, arr.name, start))
                origins = arr.positions[vi] + bias * nrm
                tri, dist = cast(ray_cast, origins, dirs, need_distance=need_hits)
                hit = np.flatnonzero(tri >= 0)
                if hit.size:
                    rows = hit // S
                    hd = dirs.reshape(-1, 3)[hit]
                    u_rows, sums = _segment_sums(rows, sh.basis(hd, order, assume_unit=True))
                    T[vi[u_rows]] -= sums * (1.0 / S)
                    if need_hits:
                        entries.append(_gather_entries(geo, voff + vi[rows], origins[rows], hd,
                                                       tri[hit], dist[hit], S))
                rays += vi.size * S
                yield (0.95 * rays / total_rays, f"{arr.name}: {min(start + chunk_v, valid_idx.size)}/"
                       f"{valid_idx.size} vertices", rays)
        T0[oi] = T

    if settings.mode == 'INTERREFLECTED':
        Tall0 = np.zeros((geo.vertex_count, nn))
        for oi, T in T0.items():
            Tall0[geo.vertex_offset[oi]:geo.vertex_offset[oi + 1]] = T
        rows = np.concatenate([e[0] for e in entries]) if entries else np.zeros(0, np.int64)
        cols = np.concatenate([e[1] for e in entries]) if entries else np.zeros(0, np.int64)
        w = np.concatenate([e[2] for e in entries]) if entries else np.zeros((0, 3))
        del entries
        X = Tall0[:, None, :]
        for b in range(settings.bounces):
            G = np.zeros((geo.vertex_count, 3, nn))
            for s in range(0, len(rows), ENTRY_CHUNK):
                r, c, ww = rows[s:s + ENTRY_CHUNK], cols[s:s + ENTRY_CHUNK], w[s:s + ENTRY_CHUNK]
                u_rows, sums = _segment_sums(r, ww[:, :, None] * X[c])
                G[u_rows] += sums
            X = Tall0[:, None, :] + G
            yield 0.95 + 0.05 * (b + 1) / max(1, settings.bounces), f"bounce {b + 1}/{settings.bounces}", rays
        X = np.broadcast_to(X, (geo.vertex_count, 3, nn))
        final = {geo.index_of(n): X[geo.vertex_offset[geo.index_of(n)]:geo.vertex_offset[geo.index_of(n) + 1]]
                 .reshape(-1, 3 * nn) for n in receiver_names}
    else:
        final = {geo.index_of(n): T0[geo.index_of(n)] for n in receiver_names}

    result.rays = rays
    for name in receiver_names:
        oi = geo.index_of(name)
        arr = geo.objects[oi]
        zero = int(np.count_nonzero(~arr.valid))
        result.objects.append(ObjectResult(name, arr.mesh_name, np.asarray(final[oi], dtype=np.float32), zero))
        if zero:
            result.warnings.append(f"'{name}': {zero} vertices have no normal (loose or degenerate): zero transfer")
    ch = settings.channels
    count = eevee_attribute_count(order, ch)
    if not eevee_fits(order, ch):
        result.warnings.append(
            f"Order {order} {'RGB' if ch == 3 else 'scalar'} transfer needs {count} attributes: more than Eevee's "
            f"{EEVEE_MAX_MESH_ATTRIBUTES} per material, so it will not shade in Eevee (Cycles and Apply Lighting "
            f"work). Eevee fits scalar up to order 7 and RGB up to order 4")
    result.seconds = time.perf_counter() - t_start
    if write:
        _commit(bpy, result)
    return result


def _gather_entries(geo, rows, origins, dirs, tri, dist, S):
    """Interreflection gather entries for hit rays: (rows, cols, weights (E, 3)), deduplicated and sorted by row.

    Entry (p, q, w) means T_b(p) += w * T_{b-1}(q) (per channel): w = albedo(hit face) * barycentric(q) / S.
    Back-face hits (ray along the face normal) gather nothing.
    """
    front = np.einsum("ij,ij->i", dirs, geo.tri_normals[tri]) < 0
    rows, origins, dirs, tri, dist = rows[front], origins[front], dirs[front], tri[front], dist[front]
    if rows.size == 0:
        return np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros((0, 3))
    corners = geo.triangles[tri]                       # (H, 3) global vertex indices
    p = origins + dirs * dist[:, None]
    P = geo.positions
    bc = _barycentric(p, P[corners[:, 0]], P[corners[:, 1]], P[corners[:, 2]])
    valid = geo.valid[corners]
    bc = np.where(valid, bc, 0.0)                      # vertices without a normal carry no transfer
    key = (np.repeat(rows, 3) * np.int64(geo.vertex_count) + corners.ravel())
    uniq, inv = np.unique(key, return_inverse=True)
    alb = np.repeat(geo.tri_albedo[tri], 3, axis=0) * (bc.ravel() / S)[:, None]
    w = np.stack([np.bincount(inv, alb[:, c], minlength=len(uniq)) for c in range(3)], axis=1)
    return uniq // geo.vertex_count, uniq % geo.vertex_count, w


def _commit(bpy, result):
    """Write every object's transfer, all or nothing (restores every mesh if any write fails)."""
    s = result.settings
    meshes = []
    for r in result.objects:
        me = bpy.data.meshes.get(r.mesh_name)
        ob = bpy.data.objects.get(r.name)
        if me is None or ob is None or ob.data != me:
            raise BakeError(f"'{r.name}' or its mesh changed during the bake: bake again")
        if len(me.vertices) != len(r.transfer):
            raise BakeError(f"The mesh of '{r.name}' was edited during the bake ({len(r.transfer)} -> "
                            f"{len(me.vertices)} vertices): bake again")
        meshes.append(me)
    snaps = [_snapshot(me) for me in meshes]
    done = []
    try:
        for me, r in zip(meshes, result.objects):
            done.append(me)
            write_transfer(me, r.transfer, dict(order=s.order, mode=s.mode, samples=s.samples if s.mode !=
                                                'UNSHADOWED' else 0, bounces=s.bounces if s.mode ==
                                                'INTERREFLECTED' else 0, channels=s.channels,
                                                rays=int(result.rays), seconds=float(result.seconds)))
    except BaseException:
        for me, snap in zip(done, snaps):
            _restore(me, snap)
        raise
    result.written = True


def run(steps, progress=None):
    """Drive a step generator to the end; returns its value. ``progress(fraction, message, rays)`` per step."""
    while True:
        try:
            step = next(steps)
        except StopIteration as stop:
            return stop.value
        if progress is not None:
            progress(*step)


def bake(context_or_scene, objects, settings=None, progress=None, write=True):
    """Run :func:`bake_steps` to the end; returns the BakeResult."""
    return run(bake_steps(context_or_scene, objects, settings or BakeSettings(), write=write), progress)

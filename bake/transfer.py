# SPDX-License-Identifier: GPL-3.0-or-later
"""Transfer baking (Sloan, Kautz and Snyder 2002): per-vertex SH transfer vectors, stored in color attributes.

Semantics
---------
A transfer vector T (per vertex) dotted with the scene's SH *radiance* coefficients L (``lighting.scene_lighting``)
gives the vertex's lighting = (1/pi) int L(w) V(w) max(n.w, 0) dw (+ bounced light), what a Cycles Diffuse bake
without the Color pass returns. Shading = albedo * lighting.

Modes
-----
Every vertex is the mean over its face corners (as Cycles' vertex bake), each sampled just inside its face with its
shading normal n_c (``samples.corner_samples``): right where objects meet and at flat-shaded or sharp edges.

- ``UNSHADOWED``: analytic, no rays: T = mean_c sh.cosine_lobe(n_c) / pi.
- ``SHADOWED``: ray-cast visibility over cosine-weighted, per-vertex randomized Sobol directions w_k (pdf cos/pi,
  ``directions``), the vertex's rays split over its corners (``estimate``). The plain estimator is
  T = (1/N) sum_k V_k y(w_k). The bake uses the unbiased control-variate form
  T = cosine_lobe(n)/pi - (1/N) sum_{k occluded} y(w_k) per corner normal: the unshadowed part is exact (an
  unoccluded vertex gets the analytic transfer, no noise); the sum over occluded rays is ``sh.row_sums`` (masked
  moments for order <= 3, the basis at the occluded rays above).
- ``INTERREFLECTED``: Sloan's multi-bounce transfer, RGB. Bounce 0 is the shadowed transfer T0 of every occluder
  vertex (unselected objects too; computed, not stored). Then ``bounces`` times
  T_b(p) = T0(p) + (1/N) sum_{k hits a front face} albedo(q_k) T_{b-1}(q_k),
  where q_k is the hit point, T_{b-1}(q_k) the barycentric interpolation of the hit triangle's vertex transfer and
  albedo the hit face's material color (``bake.albedo``). No cosine factor appears: the samples are
  cosine-distributed. A ray that hits the **back** of a face (the side its normals point away from) is occluded and
  gathers nothing: per-vertex transfer describes the front side only.

Adaptive sampling (``BakeSettings.adaptive``, default): each vertex casts its Sobol sequence in batches
[0, 32), [32, 64), [64, 128), ... up to ``samples`` (prefixes of length 2^k are (0, k, 2)-nets, so stopping after
any batch keeps the stratification). A vertex stops when none of its first batch's rays hit anything (its transfer
is then exactly the analytic one) or when its estimate changed by less than ``tolerance`` x |cosine_lobe/pi| over
two consecutive batches; the estimate is then (1/N_v) over its own N_v rays (interreflection weights 1/N_v too).
With the same seed, a vertex that casts all ``samples`` rays gets exactly the fixed bake's transfer.

Split suns (``lighting.scene_suns``, ``BakeSettings.sun``): per vertex and sun one ray toward the sun gives
V_s; the stored sun transfer is V_s max(n.s, 0)/pi (plus its bounces, RGB, for INTERREFLECTED), so that
lighting += sun transfer x RGB flux.

Rays start at the sample offset by ``BIAS_FACTOR`` x the scene's bounding-box diagonal along its normal, so tiny and
huge scenes bake the same; where another surface lies within that offset (an object resting on the ground), the
offset shrinks so rays never start beyond it, and a sample lying on another object's surface is occluded
(``rays.contact_origins``). Vertices with a zero normal get zero transfer (counted in the result's warnings).

The stages (each its own module): the plan (``plan``: order, suns, lightings) -> scene geometry (``mesh``) ->
samples (``samples``) -> ray backend (``rays.make_backend``) -> estimators (``estimate``) -> bounces (``bounce``)
-> results and storage (here). :func:`bake_steps` is the one entry point.

Storage (layout ``flat4-v1``, ``domain`` POINT)
-----------------------------------------------
Per vertex (POINT domain: the mean over its corners, what Cycles' vertex bake stores) a flat vector of K values:
K = n*n (scalar transfer, UNSHADOWED/SHADOWED) or K = 3*n*n (RGB transfer, INTERREFLECTED, channel-major: all n*n
red coefficients, then green, then blue; coefficient index i = l(l+1)+m). With S split suns, ``channels`` values per
sun follow (index K + channels*s + c), in the last attribute's padding when it has room (order 3 scalar: 9 + 1 of
12 slots). It is split into chunks of four: FLOAT_COLOR POINT attributes ``prt_t0``, ``prt_t1``, ... where
attribute j holds values 4j..4j+3 as RGBA (the last one zero-padded). ``mesh["prt"]`` holds the metadata: order,
mode, samples, bounces, channels (1 or 3), count (attributes), layout, domain ('POINT'; readers take a missing one
as POINT), sampling ('corners': each vertex the mean of its corner samples; missing: bakes sampled at the vertex),
rays, seconds, version, vertex_count, adaptive, rays_per_vertex (mean over the vertices that cast), no_rays (auto
mode skipped it), suns, sun_directions (flat, world space at bake time),
and for an automatic order auto_order, error_budget, predicted_error (percent; -1 when unknown).

The work is the generator :func:`bake_steps`; results are written only after its last step (all or nothing).
"""

import math
import time

import numpy as np

from .. import sh  # noqa: F401  (bench_bake reads T.sh)
from . import albedo, auto, bounce, estimate, schema
from . import mesh as meshdata
from . import plan as bakeplan
from . import rays as raycast
from . import samples as smp
from .settings import (AUTO_ORDER, CHUNK_RAYS, DEFAULT_TOLERANCE, FIRST_BATCH, MAX_ORDER, MODES,  # noqa: F401
                       SHADOW_AWARE_ORDER, BakeError, BakeSettings)
from .directions import batch_bounds, hemisphere_directions, object_scrambles, sequence_directions  # noqa: F401

LAYOUT = "flat4-v1"
VERSION = "0.1.0"
PREFIX = "prt_t"
META_KEY = "prt"
LIGHTING_ATTR = "prt_lighting"
BIAS_FACTOR = 1e-4
NUDGE_BIASES = 3.0            # vertex samples sit at most this many ray offsets into their faces (samples.NUDGE)
EEVEE_MAX_MESH_ATTRIBUTES = schema.EEVEE_MAX_MESH_ATTRIBUTES


def eevee_attribute_count(order, channels, suns=0):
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
    With ``suns`` split suns, each adds ``channels`` values after the SH transfer (in the padding when it has room).
    """
    return schema.eevee_attribute_count(order, channels, suns)


def eevee_fits(order, channels, suns=0):
    """True when the bake's attributes fit Eevee's limit of 14 mesh attributes per material."""
    return eevee_attribute_count(order, channels, suns) <= EEVEE_MAX_MESH_ATTRIBUTES


def attribute_names(count):
    return [f"{PREFIX}{j}" for j in range(count)]


def _is_transfer_attr(name):
    return name.startswith(PREFIX) and name[len(PREFIX):].isdigit()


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
        self.auto_order = None          # dict(order, predicted, basis) when the order was chosen automatically
        self.no_ray_objects = []        # objects baked without rays (auto_mode: convex and isolated)
        self.rays_per_vertex = 0.0      # mean transfer rays per ray-casting vertex
        self.sun_rays = 0
        self.sun_directions = np.zeros((0, 3))
        self.albedo = None              # bake.albedo.AlbedoReport of an interreflected bake

    @property
    def rays_per_second(self):
        return self.rays / self.seconds if self.seconds > 0 else 0.0


def read_meta(mesh):
    """The bake metadata of a mesh as a plain dict, or None when it has no (valid) bake."""
    return schema.read_record(mesh, META_KEY, LAYOUT, ("order", "channels", "count", "vertex_count"))


def is_baked(mesh):
    return read_meta(mesh) is not None


def read_transfer(mesh):
    """(transfer (V, K) float32, meta) of a baked mesh; K = channels * order**2. Raises BakeError."""
    meta = read_meta(mesh)
    if meta is None:
        raise BakeError(f"Mesh '{mesh.name}' has no PRT transfer: bake it first")
    buf, meta = _read_flat(mesh, meta)
    k = int(meta["channels"]) * int(meta["order"]) ** 2
    return buf[:, :k], meta


def read_sun_transfer(mesh):
    """(sun transfer (V, suns * channels) float32, sun directions (suns, 3)) of a baked mesh; (V, 0) without suns.

    Column ``channels * s + c``: V_s max(n.s, 0) / pi (+ its bounces, channel c, for INTERREFLECTED) of sun s.
    """
    meta = read_meta(mesh)
    if meta is None:
        raise BakeError(f"Mesh '{mesh.name}' has no PRT transfer: bake it first")
    ns = int(meta.get("suns", 0))
    dirs = np.asarray(meta.get("sun_directions", []), dtype=np.float64).reshape(ns, 3)
    if not ns:
        return np.zeros((len(mesh.vertices), 0), np.float32), dirs
    buf, meta = _read_flat(mesh, meta)
    ch = int(meta["channels"])
    k = ch * int(meta["order"]) ** 2
    return buf[:, k:k + ch * ns], dirs


def _read_flat(mesh, meta):
    nv = len(mesh.vertices)
    count = int(meta["count"])
    buf = np.empty((nv, 4 * count), dtype=np.float32)
    tmp = np.empty(nv * 4, dtype=np.float32)
    for j, name in enumerate(attribute_names(count)):
        attr = mesh.attributes.get(name)
        if attr is None or attr.domain != 'POINT' or attr.data_type != 'FLOAT_COLOR':
            raise BakeError(f"Mesh '{mesh.name}': transfer attribute {name!r} is missing: re-bake")
        attr.data.foreach_get("color", tmp)
        buf[:, 4 * j:4 * j + 4] = tmp.reshape(nv, 4)
    return buf, meta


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

def vertex_lighting(transfer, meta, coeffs, sun_transfer=None, sun_fluxes=None):
    """Per-vertex RGB lighting (V, 3) = transfer . coeffs (+ sum_s sun_transfer_s * flux_s); coeffs (m*m, 3).

    Uses the common bands min(order, m) (the SH basis is orthonormal, so truncating both sides is exact for the
    common part). Scalar transfer is applied per color channel; RGB transfer channel by channel. Split suns:
    ``sun_transfer`` (V, suns * channels) from :func:`read_sun_transfer` and ``sun_fluxes`` (suns, 3) RGB.
    Non-finite lighting (a NaN or infinite Strength or rotation) raises BakeError: no NaN is ever written.
    """
    if not np.all(np.isfinite(coeffs)) or (sun_fluxes is not None and not np.all(np.isfinite(sun_fluxes))):
        raise BakeError("The scene's lighting is not finite: its Strength or Environment Rotation is NaN or "
                        "infinite (set by a script or a driver?). Set finite values, then apply again")
    out = _sh_lighting(transfer, meta, coeffs)
    if sun_transfer is not None and sun_fluxes is not None and len(sun_fluxes):
        F = np.asarray(sun_fluxes, dtype=np.float64).reshape(-1, 3)
        ch = int(meta["channels"])
        St = np.asarray(sun_transfer, dtype=np.float64).reshape(len(out), len(F), ch)
        out = out + np.einsum("vsc,sc->vc", np.broadcast_to(St, (len(out), len(F), 3)) if ch == 1 else St, F)
    with np.errstate(over="ignore"):
        overflow = not np.all(np.isfinite(out.astype(np.float32)))
    if overflow:
        raise BakeError("The lighting overflows: its Strength is too large for the stored colors. Set a smaller "
                        "Strength, then apply again")
    return out


def _sh_lighting(transfer, meta, coeffs):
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
    """Raise BakeError unless every object can be baked: a mesh object whose mesh is local and used by no other
    object. (Modifiers are checked when the scene is evaluated: ``mesh.modifiers.ModifierError``.)"""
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


def bake_steps(context_or_scene, objects, settings, write=True, plan=None):
    """Bake transfer for ``objects`` (mesh objects); a generator of steps.

    Yields ``(fraction, message, rays)`` after each chunk of work (fraction in [0, 1], rays cast so far) and returns
    a :class:`BakeResult` (``StopIteration.value``; :func:`run` drives it to the end). Results are written to the
    original meshes only after the last step and only if ``write``: closing the generator early (cancel) or an
    exception leaves every mesh as it was. Raises BakeError for problems a user can fix.

    ``plan``: the :class:`~.plan.BakePlan` (order, suns, lightings) built by the caller; None builds it from the
    scene (``plan.build_plan``). The stages: scene geometry -> samples (``samples.corner_samples``) -> ray backend
    (``rays.make_backend``) -> estimators (``estimate``) -> bounces (``bounce``) -> results and storage.
    """
    t_start = time.perf_counter()
    settings = BakeSettings(**vars(settings)) if isinstance(settings, BakeSettings) else BakeSettings(**settings)
    settings.validate()
    scene, view_layer, depsgraph = _resolve(context_or_scene)
    objects = list(objects)
    check_receivers(objects, depsgraph)
    plan = plan if plan is not None else bakeplan.build_plan(scene, settings)
    settings.order = plan.order
    result = BakeResult(settings)
    result.warnings.extend(plan.warnings)
    result.auto_order = dict(plan.auto) if plan.auto is not None else None
    result.sun_directions = plan.sun_directions
    geo, by_name = _geometry(depsgraph, view_layer, objects, settings, result.warnings)
    if settings.mode == 'INTERREFLECTED':
        measured = albedo.measure(geo, depsgraph)
        result.warnings.extend(measured.warnings)
        result.albedo = measured
        yield 0.0, measured.summary(), 0
    yield 0.0, f"evaluated {len(geo.objects)} objects, {geo.vertex_count} vertices, {len(geo.triangles)} triangles", 0
    cast_objects, skip = _ray_objects(geo, objects, settings, result)
    every = settings.mode == 'INTERREFLECTED'           # interreflection gathers from every evaluated vertex
    nudge = NUDGE_BIASES * scene_bias(geo.diagonal)
    samples = {oi: smp.object_samples(geo.objects[oi], every, by_name.get(geo.objects[oi].name), depsgraph, nudge)
               for oi in cast_objects}
    job, T0 = yield from _bounce0(geo, samples, skip, settings, plan, result.warnings)
    receivers = [geo.index_of(ob.name) for ob in objects]
    if settings.mode == 'INTERREFLECTED':
        final = yield from _interreflect(geo, T0, job.entries, settings.bounces, receivers, plan.order ** 2)
    else:
        final = {oi: T0[oi] for oi in receivers}
    final = {oi: geo.objects[oi].original_values(T) for oi, T in final.items()}   # rows of the original vertices
    if settings.mode != 'INTERREFLECTED':
        if plan.shadow_aware:
            _shadow_aware_order(plan, settings, result, final, receivers)
    _fill_result(result, geo, receivers, final, job)
    result.seconds = time.perf_counter() - t_start
    if write:
        _commit(result)
    return result


def _geometry(depsgraph, view_layer, objects, settings, warnings):
    """The SceneGeometry the bake casts against (receivers first; the occluders ``mesh.occluder_objects`` picks
    and the instances unless UNSHADOWED; its warnings into ``warnings``) and the objects by name."""
    names = [ob.name for ob in objects]
    try:
        if settings.mode == 'UNSHADOWED':
            extra, geo = [], meshdata.scene_geometry(depsgraph, objects, receivers=names)
        else:
            extra = [o for o in meshdata.occluder_objects(view_layer, warnings) if o.name not in names]
            geo = meshdata.scene_geometry(depsgraph, objects + extra, instances=True, receivers=names)
    except meshdata.modifiers.ModifierError as ex:
        raise BakeError(str(ex)) from None
    return geo, {ob.name: ob for ob in objects + extra}


def _ray_objects(geo, objects, settings, result):
    """(objects that get a transfer: the receivers, or every object for interreflection; those of them that need
    no rays: UNSHADOWED, or convex and isolated with ``auto_mode``)."""
    if settings.mode == 'INTERREFLECTED':
        cast_objects = list(range(len(geo.objects)))
    else:
        cast_objects = [geo.index_of(ob.name) for ob in objects]
    if settings.mode == 'UNSHADOWED':
        return cast_objects, set(cast_objects)
    skip = set()
    if settings.auto_mode:
        skip = {oi for oi in cast_objects if auto.needs_no_rays(geo, oi)}
        names = {ob.name for ob in objects}
        result.no_ray_objects = sorted(geo.objects[oi].name for oi in skip if geo.objects[oi].name in names)
        for name in result.no_ray_objects:
            result.warnings.append(f"'{name}' is convex and sees no other geometry: unshadowed transfer, no rays")
    return cast_objects, skip


def _bounce0(geo, samples, skip, settings, plan, warnings):
    """The bounce-0 transfer (E, n*n + suns) of every sampled object (a sub-generator): (estimate.Job, {oi: T});
    a fallback of the ray backend warns into ``warnings``."""
    sun_dirs = plan.sun_directions
    ray_elements = sum(int(np.count_nonzero(s.counts)) for oi, s in samples.items() if oi not in skip)
    backend = raycast.make_backend(geo, settings.backend, warnings) if len(skip) < len(samples) else None
    job = estimate.Job(backend, geo, settings, plan.order, sun_dirs, scene_bias(geo.diagonal),
                       batch_bounds(settings.samples, settings.first_batch if settings.adaptive else None),
                       estimate.Progress(ray_elements))
    T0 = {}
    try:
        for oi, s in samples.items():
            if oi in skip:
                T0[oi] = estimate.unshadowed(s, plan.order, sun_dirs)
            else:
                T0[oi] = yield from estimate.shadowed(job, oi, s)
    finally:
        if backend is not None:
            backend.close()
    return job, T0


def _interreflect(geo, T0, entries, bounces, receivers, nn):
    """The bounced RGB transfer of the receivers (a sub-generator): {oi: (V, 3 (n*n + suns))}, SH channel-major,
    then the suns' channels."""
    kk = next(iter(T0.values())).shape[1] if T0 else nn
    Tall0 = np.zeros((geo.vertex_count, kk))
    for oi, T in T0.items():
        Tall0[geo.vertex_offset[oi]:geo.vertex_offset[oi + 1]] = T
    steps = bounce.bounce_steps(Tall0, entries, bounces)
    while True:
        try:
            b, nb = next(steps)
        except StopIteration as stop:
            X = stop.value
            break
        yield 0.95 + 0.05 * b / max(1, nb), f"bounce {b}/{nb}", 0
    final = {}
    for oi in receivers:
        Xo = X[geo.vertex_offset[oi]:geo.vertex_offset[oi + 1]]
        final[oi] = np.concatenate([Xo[:, :, :nn].reshape(len(Xo), 3 * nn),
                                    Xo[:, :, nn:].transpose(0, 2, 1).reshape(len(Xo), 3 * (kk - nn))], axis=1)
    return final


def _fill_result(result, geo, receivers, final, job):
    """Per-object results, ray counts and warnings into ``result``."""
    result.rays = job.progress.rays
    result.sun_rays = job.progress.sun_rays
    cast_counts = np.concatenate(job.counts) if job.counts else np.zeros(0)
    result.rays_per_vertex = float(cast_counts.mean()) if cast_counts.size else 0.0
    for oi in receivers:
        arr = geo.objects[oi]
        zero = arr.original_invalid()
        result.objects.append(ObjectResult(arr.name, arr.mesh_name, np.asarray(final[oi], dtype=np.float32), zero))
        if arr.vertex_count == 0:
            result.warnings.append(f"'{arr.name}': the mesh has no vertices: nothing to bake")
        elif zero:
            result.warnings.append(f"'{arr.name}': {zero} vertices have no normal or a non-finite position (loose or "
                                   "degenerate): zero transfer")
    s = result.settings
    note = schema.eevee_note(s.order, s.channels, len(result.sun_directions))
    if note:
        result.warnings.append(note)


def _order_errors(T, sets, sun_light, n0, hi):
    """err(n) = max over the lightings of RMS_v |sum_{i >= n^2} T_i L_i| / RMS_v |T . L|, n = n0..hi."""
    errors = {}
    for n in range(n0, hi + 1):
        worst = 0.0
        for L in sets:
            full = T @ L + sun_light
            tail = T[:, n * n:] @ L[n * n:]
            denom = float(np.sqrt(np.mean(np.sum(full * full, axis=1))))
            worst = max(worst, float(np.sqrt(np.mean(np.sum(tail * tail, axis=1)))) / denom if denom > 0 else 0.0)
        errors[n] = worst
    return errors


def _shadow_aware_order(plan, settings, result, final, receivers):
    """Automatic order for SHADOWED bakes, from the baked (order SHADOW_AWARE_ORDER) transfer itself: the lowest
    n >= the lighting-based order with err(n) (:func:`_order_errors`) under the budget for every lighting of the
    plan, the order-SHADOW_AWARE_ORDER bake as the reference, and no more than the stored lighting's order.
    Truncates ``final`` in place (the sun columns are kept) and sets ``settings.order``."""
    hi, ns = plan.order, len(plan.suns)
    n_hi = hi * hi
    if plan.lightings_error is not None:
        result.warnings.append(f"Automatic order: could not check shadows ({plan.lightings_error}); kept order "
                               f"{result.auto_order['lighting_order']}")
    sets = plan.lightings
    T = np.concatenate([final[oi][:, :n_hi] for oi in receivers]) if receivers else None
    n0 = int(result.auto_order["lighting_order"])
    chosen, predicted = n0, result.auto_order.get("predicted")
    if sets and T is not None and len(T):
        budget = float(settings.error_budget) / 100.0
        # The split suns' exact terms belong to the lighting the error is relative to (single lighting only).
        sun_light = 0.0
        if ns and len(sets) == 1:
            Ts = np.concatenate([final[oi][:, n_hi:n_hi + ns] for oi in receivers])
            sun_light = Ts @ np.array([f for _d, f in plan.suns]).reshape(ns, 3)
        errors = _order_errors(T, sets, sun_light, n0, hi)
        ok = [n for n in range(n0, hi + 1) if errors[n] <= budget]
        needed = ok[0] if ok else hi
        # The shading uses the bands the transfer and the lighting share: no more than the stored lighting's.
        chosen = max(n0, min(needed, plan.stored_order))
        predicted = errors[chosen]
        if needed > chosen:
            result.warnings.append(f"Automatic order: the shadows need order {needed} for the "
                                   f"{settings.error_budget:.1f}% budget but the scene's lighting has order "
                                   f"{plan.stored_order}: baked order {chosen} ({100 * predicted:.1f}%); convert the "
                                   f"world at order {needed} or more and bake again")
        elif not ok and plan.limit is not None and hi == plan.limit < SHADOW_AWARE_ORDER:
            result.auto_order["capped"] = dict(limit=hi, by=plan.limit_by, wanted=None, wanted_error=None)
            result.warnings.append(f"Automatic order: the scene's render engine shows at most order {hi} "
                                   f"({plan.limit_by}), which leaves {100 * errors[hi]:.1f}% (against the "
                                   f"order-{hi} bake) above the {settings.error_budget:.1f}% budget")
        elif not ok:
            result.warnings.append(f"Automatic order: even order {hi} leaves {100 * errors[hi]:.1f}% (against the "
                                   f"order-{hi} bake) above the {settings.error_budget:.1f}% budget: hard shadows; "
                                   "Split Sun helps with a strong sun")
    for oi in receivers:
        final[oi] = np.concatenate([final[oi][:, :chosen * chosen], final[oi][:, n_hi:n_hi + ns]], axis=1)
    result.auto_order.update(order=chosen, predicted=predicted,
                             basis=result.auto_order["basis"] + f" and the shadowed transfer (order-{hi} bake)")
    settings.order = chosen


def _commit(result):
    """Write every object's transfer, all or nothing (restores every mesh if any write fails)."""
    import bpy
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
            meta = dict(order=s.order, mode=s.mode, domain='POINT', sampling=smp.SAMPLING,
                        samples=s.samples if s.mode != 'UNSHADOWED' else 0,
                        bounces=s.bounces if s.mode == 'INTERREFLECTED' else 0, channels=s.channels,
                        rays=int(result.rays), seconds=float(result.seconds),
                        adaptive=bool(s.adaptive and s.mode != 'UNSHADOWED'),
                        rays_per_vertex=float(result.rays_per_vertex),
                        no_rays=r.name in result.no_ray_objects,
                        suns=len(result.sun_directions), sun_directions=result.sun_directions.ravel().tolist())
            if result.auto_order is not None:
                meta.update(auto_order=True, error_budget=float(s.error_budget),
                            predicted_error=-1.0 if result.auto_order["predicted"] is None else
                            100.0 * float(result.auto_order["predicted"]))
                meta.update(bakeplan.capped_meta(result.auto_order))
            write_transfer(me, r.transfer, meta)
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


def bake(context_or_scene, objects, settings=None, progress=None, write=True, plan=None):
    """Run :func:`bake_steps` to the end; returns the BakeResult."""
    return run(bake_steps(context_or_scene, objects, settings or BakeSettings(), write=write, plan=plan), progress)

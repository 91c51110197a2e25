# SPDX-License-Identifier: GPL-3.0-or-later
"""Transfer baking (Sloan, Kautz and Snyder 2002): SH transfer vectors per vertex (stored in color attributes) or
per texel of a light map (float images over a UV map: ``light_maps``, ``bake.transfer.lightmap``).

Texels are one more kind of sample point (``samples.Samples.kind`` 'TEXEL', one sample per covered texel): what
follows for vertices holds for them through the same estimators and bounces, except that a texel is one sample (no
corners), texels whose rays mostly hit back faces are filled from their neighbours, and interreflection rays that hit
a light-mapped object gather from its texels (``lightmap.TexelGather``).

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
  albedo the hit face's material color (``bake.scene.albedo``). No cosine factor appears: the samples are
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
lighting += sun transfer x RGB flux. Point, Spot and Area lamps (``lamps.local_lamps``, same switch) get one column
each after the suns': the lighting of a unit of the lamp's Color x Power with its shadows (``bake.transfer.lamplight``,
``estimate._lamp_light``), bounced like the suns', so lighting += lamp transfer x Color x Power; the metadata's
``suns`` counts both kinds of columns and ``lamps`` holds each lamp's ``LocalLamp.key``.

Rays start at the sample offset by ``BIAS_FACTOR`` x the scene's bounding-box diagonal along its normal, so tiny and
huge scenes bake the same; where another surface lies within that offset (an object resting on the ground), the
offset shrinks so rays never start beyond it, and a sample lying on another object's surface is occluded
(``raycast.contact_origins``). Vertices with a zero normal get zero transfer (counted in the result's warnings).

The stages (each its own module): the plan (``planning``: order, suns, lightings) -> scene geometry
(``scene.geometry``) -> samples (``points``) -> ray backend (``raycast.make_backend``) -> estimators (``estimate``)
-> bounces (``bounce``) -> results and storage (here). :func:`bake_steps` is the engine's entry point; a bake whose
objects go to vertices or light maps by the target enters through ``targets.target_steps``.

Storage: the vertex store (``store.vertex_store``: layout, metadata, read/write/snapshot/restore) and the light-map
store (``store.images``, read through ``store.texel_store``).

The work is the generator :func:`bake_steps`; results are written only after its last step (all or nothing).
"""

import functools
import math
import time

import numpy as np

from ... import sh  # noqa: F401  (bench_bake reads T.sh)
from .. import schema
from ..errors import BakeError
from ..scene import albedo, geometry, texels
from ..store import vertex_store
from . import (bounce, convex, denoise, estimate, glossy_bounce, lightmap, parallel, planning, points, raycast,
               sunedges, sungrad)
from .directions import batch_bounds, hemisphere_directions, object_scrambles, sequence_directions  # noqa: F401
from .settings import (AUTO_BOUNCES, AUTO_ORDER, AUTO_SAMPLES, CHUNK_RAYS, DEFAULT_TOLERANCE, FIRST_BATCH,  # noqa: F401
                       MAX_ORDER, MODES, SHADOW_AWARE_ORDER, BakeSettings)

BIAS_FACTOR = 1e-4
ORDER_ERROR_ROWS = 4096       # rows per thread of Auto Order's truncation errors (_order_errors)
NUDGE_BIASES = 3.0            # vertex samples sit at most this many ray offsets into their faces (samples.NUDGE)


# ----------------------------------------------------------------------------------------------------------------
# Results

class ObjectResult:
    """The bake of one object: ``transfer`` (V, K) float32 (layout above) for its original mesh."""

    def __init__(self, name, mesh_name, transfer, zero_normals, gradients=False):
        self.name = name
        self.mesh_name = mesh_name
        self.transfer = transfer
        self.zero_normals = zero_normals
        self.gradients = gradients        # the suns' gradients follow everything else (bake.transfer.sungrad)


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
        self.auto_bounces = None        # dict(bounces, remaining, most) when the bounces were (bounce.Settle)
        self.auto_samples = False       # the samples are the mode's automatic count (schema.auto_samples)
        self.no_ray_objects = []        # objects baked without rays (auto_mode: convex and isolated)
        self.rays_per_vertex = 0.0      # mean transfer rays per ray-casting vertex
        self.sun_rays = 0
        self.sun_directions = np.zeros((0, 3))
        self.sun_bounced = {}             # object name -> per split sun, its bounced share where it shines
        self.sun_gradients = {}           # key -> (texels or vertices, 9 per sun): bake.transfer.sungrad
        self.lamps = []               # the local lamps baked (``lamps.LocalLamp``), a column each after the suns'
        self.albedo = None              # bake.scene.albedo.AlbedoReport of an interreflected bake
        self.backend = None             # the ray backend that cast ('GEOMETRY_NODES', 'BVH'), None without rays
        self.emission = False           # the transfer ends with the emitted lighting's RGB (something emits)

    @property
    def columns(self):
        """The light columns after the SH transfer: one per split sun, then one per local lamp."""
        return len(self.sun_directions) + len(self.lamps)

    @property
    def rays_per_second(self):
        return self.rays / self.seconds if self.seconds > 0 else 0.0

    @property
    def texel_objects(self):
        """The names of the objects baked into light maps."""
        return [r.name for r in self.objects if isinstance(r, lightmap.TexelResult)]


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


VERTEX, TEXEL = 'VERTEX', lightmap.KIND       # the kinds of sample points: keys (kind, object index) of a bake


def bake_steps(context_or_scene, objects, settings, write=True, plan=None, light_maps=None):
    """Bake transfer for ``objects`` (mesh objects); a generator of steps.

    Yields ``(fraction, message, rays)`` after each chunk of work (fraction in [0, 1], rays cast so far) and returns
    a :class:`BakeResult` (``StopIteration.value``; :func:`run` drives it to the end). Results are written to the
    original meshes only after the last step and only if ``write``: closing the generator early (cancel) or an
    exception leaves every mesh as it was. Raises BakeError for problems a user can fix.

    ``plan``: the :class:`~.plan.BakePlan` (order, suns, lightings) built by the caller; None builds it from the
    scene (``plan.build_plan``). ``light_maps``: a :class:`~.lightmap.LightMaps` naming the objects baked per texel
    into light maps (their results are :class:`~.lightmap.TexelResult`); the others bake per vertex. The stages:
    scene geometry -> samples (``samples.corner_samples``, ``lightmap.as_samples``) -> ray backend
    (``rays.make_backend``) -> estimators (``estimate``) -> bounces (``bounce``) -> results and storage.

    Interreflected rays that hit a light-mapped object gather its texel at the hit's UV (``lightmap.NEAREST``), hits
    on the other objects their vertices (``lightmap.TexelGather``); the bounces before the last run per patch of
    texels (``bounce.bounce_steps``' ``nodes``), the last one per texel. numpy runs tuned for the bake's threads
    meanwhile (``parallel.tuned_numpy``: BLAS on one thread, no huge pages, freed memory kept).
    """
    with parallel.tuned_numpy():
        return (yield from _bake_steps(context_or_scene, objects, settings, write, plan, light_maps))


def _bake_steps(context_or_scene, objects, settings, write, plan, light_maps):
    t_start = time.perf_counter()
    settings = BakeSettings(**vars(settings)) if isinstance(settings, BakeSettings) else BakeSettings(**settings)
    settings.validate()
    auto_samples = settings.resolve_samples()
    scene, view_layer, depsgraph = _resolve(context_or_scene)
    objects = list(objects)
    check_receivers(objects, depsgraph)
    light_maps = light_maps if light_maps is not None else lightmap.LightMaps()
    light_maps.check()
    texel_samples = light_maps.samples(objects, depsgraph)          # raises for bad UVs before any work
    plan = plan if plan is not None else planning.build_plan(scene, settings)
    settings.order = plan.order
    result = BakeResult(settings)
    result.auto_samples = auto_samples
    result.warnings.extend(plan.warnings)
    result.auto_order = dict(plan.auto) if plan.auto is not None else None
    result.sun_directions = plan.sun_directions
    result.lamps = list(plan.lamps)
    for ts in texel_samples.values():
        result.warnings.extend(ts.warnings)
    geo, by_name = _geometry(depsgraph, view_layer, objects, settings, result.warnings, set(texel_samples))
    if settings.mode == 'INTERREFLECTED':
        measured = albedo.measure(geo, depsgraph)
        result.warnings.extend(measured.warnings)
        result.albedo = measured
        yield 0.0, measured.summary(), 0
    yield 0.0, f"evaluated {len(geo.objects)} objects, {geo.vertex_count} vertices, {len(geo.triangles)} triangles", 0
    cast_objects, skip = _ray_objects(geo, objects, settings, result)
    samples, receivers, bases, gather = _all_samples(geo, objects, cast_objects, settings, by_name, depsgraph,
                                                     texel_samples)
    wanted = None
    if settings.mode == 'INTERREFLECTED':
        gather = _reflecting(gather, glossy_bounce.reflection(geo, plan.sun_directions, _filter_glossy(scene)))
        if len(plan.suns):                  # the sun gradients' rows (bake.transfer.sungrad)
            wanted = _gradient_rows(geo, receivers, _row_count(geo, samples, bases))
            gather = _directional(gather, wanted)
    edge_sets = {key: texel_samples[geo.objects[key[1]].name] for key in samples
                 if key[0] == TEXEL and key[1] not in skip and settings.mode != 'UNSHADOWED' and len(plan.suns)}
    job, T0 = yield from _bounce0(geo, samples, skip, settings, plan, result.warnings, bases, gather,
                                  (edge_sets, light_maps.margin))
    if settings.mode == 'INTERREFLECTED':
        if settings.bounces == AUTO_BOUNCES:
            result.auto_bounces = {}
        final = yield from _interreflect(geo, T0, job, settings, receivers, plan.order ** 2, bases, samples,
                                         result.auto_bounces, len(plan.suns), result.sun_gradients, texel_samples,
                                         wanted)
        result.sun_bounced = {geo.objects[oi].name: _sun_bounced(T0[(kind, oi)], final[(kind, oi)], plan.order ** 2,
                                                                 len(plan.suns)) for kind, oi in receivers}
    else:
        final = {key: T0[key] for key in receivers}
    result.emission = geo.corner_emission is not None
    final = {(kind, oi): geo.objects[oi].original_values(T) if kind == VERTEX else T   # original vertices' rows
             for (kind, oi), T in final.items()}
    if plan.shadow_aware:
        _shadow_aware_order(plan, settings, result, final, receivers)
    _fill_result(result, geo, receivers, final, job, texel_samples, light_maps.margin)
    result.seconds = time.perf_counter() - t_start
    if write:
        _commit(result, light_maps.margin)
    return result


def _all_samples(geo, objects, cast_objects, settings, by_name, depsgraph, texel_samples):
    """({(kind, object index): samples.Samples}, the receivers' keys, {texel key: first row in the bounce system},
    the gather function of the hit rays).

    Texel samples for the light-mapped objects, their rows after the scene's vertices in the bounce system; vertex
    samples for the objects that get a vertex transfer: the vertex-baked receivers, and for interreflection every
    other object too (it gathers from every evaluated vertex; hits on light-mapped objects gather from their
    texels, ``lightmap.TexelGather``)."""
    samples, receivers, bases, row = {}, [], {}, geo.vertex_count
    for ob in objects:
        oi = geo.index_of(ob.name)
        key = (TEXEL if ob.name in texel_samples else VERTEX, oi)
        if key[0] == TEXEL:
            samples[key] = lightmap.as_samples(texel_samples[ob.name])
            bases[key] = row
            row += samples[key].element_count
        receivers.append(key)
    every = settings.mode == 'INTERREFLECTED'
    gather = bounce.gather_entries
    texel_mapped = {oi for _kind, oi in bases}
    if every and bases:
        gather = lightmap.TexelGather(geo, {oi: (texel_samples[geo.objects[oi].name], bases[(TEXEL, oi)])
                                            for _kind, oi in bases}, row)
        texel_mapped = gather.mapped
    nudge = NUDGE_BIASES * scene_bias(geo.diagonal)
    for oi in cast_objects:
        if oi not in texel_mapped:
            arr = geo.objects[oi]
            samples[(VERTEX, oi)] = points.object_samples(arr, every, by_name.get(arr.name), depsgraph, nudge)
    return samples, receivers, bases, gather


def _filter_glossy(scene):
    """The scene's Cycles Filter Glossy (what blurs a glossy surface's light after a diffuse bounce): 1, Cycles'
    default, when Cycles' settings are not there."""
    import bpy
    if bpy.app.version < (5, 0, 0):         # reading scene.cycles there adds its settings to the scene's data
        group = scene.get("cycles")
        value = group.get("blur_glossy") if group is not None else None
        return 1.0 if value is None else float(value)
    cycles = getattr(scene, "cycles", None)
    return float(getattr(cycles, "blur_glossy", 1.0)) if cycles is not None else 1.0


BOUNCED_PERCENTILE = 95       # a sun's bounced share where it shines: this percentile over the object (_sun_bounced)


def _sun_bounced(T0, final, nn, suns):
    """Per split sun, the bounced share of an object's sun column where the sun shines on it: the
    BOUNCED_PERCENTILE-th percentile of (bounced / direct), over the rows where its direct light is at least half its
    largest (channel mean of the RGB bounced light; 0 without such rows, at most 0.9). A sun's column holds its
    direct light V max(n.s, 0) / pi and its bounces; the glossy highlight wants V alone, and reads
    pi T / max(n.s, 0) with this share taken out (``bake.shading.glossy``): in a shadow the column holds only the
    bounced light, which read as visibility lit the highlight there (the demo's floor beside the table: twice
    Cycles' brightness)."""
    out = []
    for s in range(suns):
        direct = T0[:, nn + s]
        bounced = final[:, 3 * nn + 3 * s:3 * nn + 3 * s + 3].mean(axis=1) - direct
        lit = direct >= 0.5 * direct.max() if len(direct) and direct.max() > 0 else np.zeros(len(direct), bool)
        share = float(np.percentile(bounced[lit] / direct[lit], BOUNCED_PERCENTILE)) if lit.any() else 0.0
        out.append(min(max(share, 0.0), 0.9))
    return out


def _row_count(geo, samples, bases):
    """Rows of the bounce system: every vertex, then the light maps' texels (``bases``: where each map starts)."""
    return geo.vertex_count + sum(samples[key].element_count for key in bases)


def _gradient_rows(geo, receivers, n_rows):
    """(n_rows,) bool: the rows that keep sun gradients (``sungrad``: its module docstring): every light map's
    texels, and the vertices of vertex receivers with a glossy layer (metallic or a dielectric F0 on any triangle;
    :func:`_keep_gradients` drops those the relit layout will not read once the order is known)."""
    wanted = np.zeros(n_rows, dtype=bool)
    wanted[geo.vertex_count:] = True
    for kind, oi in receivers:
        if kind != VERTEX or not sungrad.VERTICES:
            continue
        a, b = int(geo.triangle_offset[oi]), int(geo.triangle_offset[oi + 1])
        spec = geo.tri_specular[a:b]
        if len(spec) and bool(np.any((spec[:, 1] > 0) | (spec[:, 2] > 0))):
            wanted[int(geo.vertex_offset[oi]):int(geo.vertex_offset[oi + 1])] = True
    return wanted


def _directional(gather, wanted):
    """``gather`` that also keeps the ``wanted`` rows' directional entries (the sun gradients' inputs)."""
    if not wanted.any():
        return gather
    if isinstance(gather, lightmap.TexelGather):
        gather.directional = wanted
        return gather
    return functools.partial(gather, directional=wanted)


def _reflecting(gather, reflect):
    """``gather`` that also makes the glossy layers' sun reflection entries of ``reflect`` (a
    ``glossy_bounce.SunReflection``; None: ``gather`` as it is)."""
    if reflect is None:
        return gather
    if isinstance(gather, lightmap.TexelGather):
        gather.reflect = reflect
        return gather
    return functools.partial(gather, reflect=reflect)


def _geometry(depsgraph, view_layer, objects, settings, warnings, texel_names=()):
    """The SceneGeometry the bake casts against (receivers first; the occluders ``mesh.occluder_objects`` picks
    and the instances unless UNSHADOWED; its warnings into ``warnings``) and the objects by name. The original
    vertices are mapped for the vertex-baked receivers only (light maps bake the evaluated surface)."""
    names = [ob.name for ob in objects]
    mapped = [n for n in names if n not in texel_names]
    try:
        if settings.mode == 'UNSHADOWED':
            extra, geo = [], geometry.scene_geometry(depsgraph, objects, receivers=mapped)
        else:
            extra = [o for o in geometry.occluder_objects(view_layer, warnings) if o.name not in names]
            geo = geometry.scene_geometry(depsgraph, objects + extra, instances=True, receivers=mapped)
    except geometry.modifiers.ModifierError as ex:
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
        skip = {oi for oi in cast_objects if convex.needs_no_rays(geo, oi)}
        names = {ob.name for ob in objects}
        result.no_ray_objects = sorted(geo.objects[oi].name for oi in skip if geo.objects[oi].name in names)
        for name in result.no_ray_objects:
            result.warnings.append(f"'{name}' is convex and sees no other geometry: unshadowed transfer, no rays")
    return cast_objects, skip


def _bounds(settings, kind):
    """The Sobol batches elements of sample kind ``kind`` cast (``settings.samples_of``)."""
    return batch_bounds(settings.samples_of(kind), settings.first_batch if settings.adaptive else None)


def _bounce0(geo, samples, skip, settings, plan, warnings, bases, gather, edges=({}, 0)):
    """The bounce-0 transfer (E, n*n + suns) of every sample set (a sub-generator): (estimate.Job,
    {(kind, oi): T}); texel sets gather into the rows ``bases``; a fallback of the ray backend warns into
    ``warnings``. ``edges``: ({texel key: its texels.TexelSamples}, the light maps' margin): those light maps' sun
    edges (``bake.transfer.sunedges``) go to ``job.edges`` (object index: (factor, corrections) or None)."""
    sun_dirs = plan.sun_directions
    ray_elements = sum(int(np.count_nonzero(s.counts)) for (_k, oi), s in samples.items() if oi not in skip)
    cast = any(oi not in skip for _kind, oi in samples)
    backend = raycast.make_backend(geo, settings.backend, warnings) if cast else None
    job = estimate.Job(backend, geo, settings, plan.order, sun_dirs, scene_bias(geo.diagonal),
                       _bounds(settings, 'VERTEX'), estimate.Progress(ray_elements))
    job.texel_bounds = _bounds(settings, 'TEXEL')
    job.gather = gather
    job.sun_discs = np.asarray(plan.sun_discs, dtype=np.float64)
    job.lamps = list(plan.lamps)
    job.world_mis = plan.world_mis
    job.edges = {}
    T0 = {}
    try:
        for key, s in samples.items():
            oi = key[1]
            if oi in skip:
                T0[key] = estimate.unshadowed(s, plan.order, sun_dirs, plan.lamps)
            else:
                T0[key] = yield from estimate.shadowed(job, oi, s, bases.get(key))
                if settings.denoise and not (key[0] == TEXEL and _joint(settings)):
                    T0[key] = _denoised(geo, key, s, T0[key], job, plan.order)
                if key in edges[0]:
                    job.edges[oi] = yield from _sun_edges(job, oi, edges[0][key], T0[key], plan, edges[1])
    finally:
        if backend is not None:
            job.backend_name = backend.name          # after every cast: a fallback may have taken over
            backend.close()
    return job, T0


def _sun_edges(job, oi, ts, T, plan, margin):
    """The sun-edge map of light-map samples ``ts`` (``sunedges.bake``) from their bounce-0 transfer T: its suns'
    columns over the light map's grid as the light map fills them (``lightmap.texel_grid``)."""
    nn, ns = plan.order ** 2, len(plan.suns)
    direct, known = lightmap.texel_grid(ts, T[:, nn:nn + ns], job.back_fraction[oi], margin)
    return (yield from sunedges.bake(job, oi, ts, direct, known, margin))


def _neighbours(geo, key, smp, job):
    """(the element pairs the denoiser averages over, the elements' normals) of sample set ``key``: a mesh's edges,
    or a light map's usable texel neighbours (``lightmap.usable_neighbours``)."""
    kind, oi = key
    if kind == VERTEX:
        arr = geo.objects[oi]
        return denoise.edges(arr.triangles), arr.normals
    return lightmap.usable_neighbours(smp, job.back_fraction[oi])


def _joint(settings):
    """Whether light maps filter their whole Monte Carlo part in the last bounce (``denoise.filter_joint``)
    instead of their occluded part in bounce 0 and their gathered part in the last."""
    return settings.mode == 'INTERREFLECTED' and denoise.TEXEL_JOINT


def _denoised(geo, key, smp, T, job, order):
    """``T`` with its Monte Carlo part (the estimators' residual, ``job.noise_of``) filtered over the sample set's
    neighbours (``bake.transfer.denoise``; texels with the light-map parameters)."""
    hits, residual = job.noise_of(key[0])
    h, rays = hits[key[1]].T
    E, normals = _neighbours(geo, key, smp, job)
    its, kappa = ((denoise.ITERATIONS, denoise.KAPPA) if key[0] == VERTEX else
                  (denoise.TEXEL_ITERATIONS, denoise.TEXEL_KAPPA))
    return denoise.denoise_transfer(T, residual[key[1]], order * order, E, normals, h, rays, its, kappa)


def _bounce_filter(geo, job, samples, bases):
    """The bounces' ``smooth`` hook (``bounce.bounce_steps``): in the last bounce, every object that cast rays gets
    its gathered part (all that the bounces add to its bounce 0) filtered over its neighbours: a vertex-sampled
    object's mesh edges, a light map's texel neighbours (rows ``bases``; ``denoise.filter_gathered``; why the last
    bounce only: ``bake.transfer.denoise``)."""
    parts = []
    for kind, records in ((VERTEX, job.hits), (TEXEL, job.texel_hits)):
        for oi in sorted(records):
            key = (kind, oi)
            E, normals = _neighbours(geo, key, samples.get(key), job)
            if kind == VERTEX:
                rows, its, kappa = (slice(int(geo.vertex_offset[oi]), int(geo.vertex_offset[oi + 1])), None,
                                    denoise.GATHER_KAPPA)
            else:
                rows, its, kappa = (slice(bases[key], bases[key] + len(normals)), denoise.TEXEL_GATHER_ITERATIONS,
                                    denoise.TEXEL_GATHER_KAPPA)
            joint = (job.texel_residual[oi], records[oi][:, 0]) if kind == TEXEL and denoise.TEXEL_JOINT else None
            parts.append((rows, E, normals, records[oi][:, 1], its, kappa, joint))

    def smooth(_b, G, M):                   # called for the last bounce only; the objects in threads (own rows)
        def some(a, b):
            for rows, E, normals, rays, its, kappa, joint in parts[a:b]:
                if joint is None:
                    G[rows] = denoise.filter_gathered(G[rows], M[rows], rays, E, normals, its, kappa)
                else:
                    G[rows] = denoise.filter_joint(G[rows], M[rows], rays, *joint, E, normals, its, kappa)
        parallel.map_pieces(some, len(parts), parts=len(parts))
        return G
    return smooth


def _rows(geo, key, bases, T0):
    """The rows of a sample set in the bounce system: the object's vertices, or its texels after all vertices."""
    kind, oi = key
    if kind == VERTEX:
        return slice(int(geo.vertex_offset[oi]), int(geo.vertex_offset[oi + 1]))
    return slice(bases[key], bases[key] + len(T0[key]))


def _interreflect(geo, T0, job, settings, receivers, nn, bases, samples, auto_bounces, suns=0, gradients=None,
                  texel_samples=None, wanted=None):
    """The bounced RGB transfer of the receivers (a sub-generator): {key: (E, 3 (n*n + suns) [+ 3])}, SH
    channel-major, then the suns' channels, then (when something emits: ``geo.corner_emission``) the emitted
    lighting's RGB. Texels' rows follow the vertices'; they gather from vertices and from texels. With
    ``settings.denoise`` the gathered part of the vertices and texels is filtered (:func:`_bounce_filter`).
    Automatic bounces (``AUTO_BOUNCES``) stop under the error budget (``bounce.Settle``): ``settings.bounces``
    becomes the count that ran and ``auto_bounces`` (a dict) gets bounces, remaining (a fraction) and most. The
    first bounce of the ``suns`` split suns' columns (after the nn SH columns) adds the glossy layers' reflection
    of them (``glossy_bounce.sun_light``). The sun gradients (``sungrad``, from the gather's directional entries of
    the ``wanted`` rows: :func:`_gradient_rows`) go into ``gradients``: {key: (E, 9 per sun)}: the ``suns``
    directional columns (split suns and Sun lamps), for the light maps and the wanted vertex receivers."""
    entries, bounces = job.entries, settings.bounces
    kk = next(iter(T0.values())).shape[1] if T0 else nn
    Tall0 = np.zeros((geo.vertex_count + sum(len(T0[key]) for key in bases), kk))
    for key, T in T0.items():
        Tall0[_rows(geo, key, bases, T0)] = T
    if geo.corner_emission is not None:       # one more, per-channel column: the direct emitted lighting
        Tall0 = np.concatenate([np.repeat(Tall0[:, None, :], 3, axis=1),
                                bounce.direct_emission(entries, len(Tall0))[:, :, None]], axis=2)
    smooth = _bounce_filter(geo, job, samples, bases) if settings.denoise else None
    nodes = job.gather.nodes() if isinstance(job.gather, lightmap.TexelGather) else None
    settle = None
    if bounces == AUTO_BOUNCES:             # judged in the SH DC term and every light's and emission's column,
        owner = np.full(len(Tall0), -1, dtype=np.int64)          # per receiver
        for i, key in enumerate(receivers):
            owner[_rows(geo, key, bases, T0)] = i
        settle = bounce.Settle(settings.error_budget / 100.0, [0, *range(nn, Tall0.shape[-1])], owner)
        bounces = schema.MAX_AUTO_BOUNCES
    extra = None
    if suns and any(len(e) > 6 and e[6] is not None for e in entries):
        extra = glossy_bounce.sun_light(entries, Tall0 if Tall0.ndim == 3 else Tall0[:, None, :], nn, suns)
    steps = bounce.bounce_steps(Tall0, entries, bounces, smooth, nodes, settle, extra)
    while True:
        try:
            b, nb = next(steps)
        except StopIteration as stop:
            X = stop.value
            break
        yield 0.95 + 0.05 * b / max(1, nb), f"bounce {b}" + (f" (automatic, at most {nb})" if settle else f"/{nb}"), 0
    if settle is not None:
        settings.bounces = settle.bounces
        auto_bounces.update(bounces=settle.bounces, remaining=settle.remaining, most=nb)
    parts = [e[7] for e in entries if len(e) > 7 and e[7] is not None]
    if parts and gradients is not None:
        glossy = [(e[6], e[7][3]) for e in entries if len(e) > 7 and e[7] is not None and e[7][3] is not None]
        X0 = Tall0 if Tall0.ndim == 3 else Tall0[:, None, :]
        m = sungrad.moments(parts, X, range(nn, nn + suns), len(X), glossy, X0, suns)
        for key in receivers:
            rows = _rows(geo, key, bases, T0)
            if key[0] == VERTEX and not wanted[rows].any():
                continue
            normals = texel_samples[geo.objects[key[1]].name].normals if key[0] == TEXEL else geo.normals[rows]
            gradients[key] = sungrad.gradients(m, rows, normals)
    final = {}
    for key in receivers:
        Xo = X[_rows(geo, key, bases, T0)]
        final[key] = np.concatenate([Xo[:, :, :nn].reshape(len(Xo), 3 * nn),
                                    Xo[:, :, nn:kk].transpose(0, 2, 1).reshape(len(Xo), 3 * (kk - nn)),
                                    Xo[:, :, kk:].reshape(len(Xo), 3 * (Xo.shape[2] - kk))], axis=1)
    return final


def _keep_gradients(result, key):
    """A vertex receiver's sun gradients when Set Up will shade it relit (``schema.fits_attributes`` false at the
    bake's final order: the CPU's relighting reads them), else None (dropped)."""
    grads = result.sun_gradients.pop(key, None)
    s = result.settings
    if grads is None or schema.fits_attributes(s.order, s.channels, result.columns, result.emission):
        return None
    return grads


def _fill_result(result, geo, receivers, final, job, texel_samples, margin):
    """Per-object results (vertices: ObjectResult; texels: lightmap.TexelResult), ray counts and warnings into
    ``result``."""
    result.rays = job.progress.rays
    result.sun_rays = job.progress.sun_rays
    result.backend = job.backend_name
    cast_counts = np.concatenate(job.counts) if job.counts else np.zeros(0)
    result.rays_per_vertex = float(cast_counts.mean()) if cast_counts.size else 0.0
    for kind, oi in receivers:
        arr = geo.objects[oi]
        if kind == TEXEL:
            ts = texel_samples[arr.name]
            back = job.back_fraction.get(oi, np.zeros(len(ts)))
            T = final[(kind, oi)]
            if result.emission:                   # the emitted lighting's columns: vertex stores only, so far
                T = T[:, :-3]
                result.warnings.append(f"'{arr.name}': light maps do not store emitted light yet: the emitters' "
                                       "light is left out of its light map (bake it to vertices to keep it)")
            if (kind, oi) in result.sun_gradients:   # after the suns' columns (bake.transfer.sungrad)
                T = np.concatenate([T, result.sun_gradients[(kind, oi)]], axis=1)
            result.objects.append(lightmap.texel_result(ts, T, back, margin, result.warnings, job.edges.get(oi)))
            continue
        zero = arr.original_invalid()
        T, grads = np.asarray(final[(kind, oi)], np.float32), _keep_gradients(result, (kind, oi))
        if grads is not None:                    # after everything else (bake.store.vertex_store)
            T = np.concatenate([T, arr.original_values(grads).astype(np.float32)], axis=1)
        result.objects.append(ObjectResult(arr.name, arr.mesh_name, T, zero, grads is not None))
        if arr.vertex_count == 0:
            result.warnings.append(f"'{arr.name}': the mesh has no vertices: nothing to bake")
        elif zero:
            result.warnings.append(f"'{arr.name}': {zero} vertices have no normal or a non-finite position (loose or "
                                   "degenerate): zero transfer")
    s = result.settings
    note = schema.eevee_note(s.order, s.channels, result.columns, result.emission)
    if note:
        result.warnings.append(note)


def _order_errors(T, sets, sun_lights, n0, hi, starts=(0,)):
    """err(n) = max over the lightings and the receivers of RMS_v |sum_{i >= n^2} T_i L_i| / RMS_v |T . L + S| (v
    over one receiver's rows: ``starts``, the first row of each), n = n0..hi; T (V, n*n) scalar, or (V, 3, n*n) per
    channel (interreflected) dotted with each channel of L (n*n, 3); S (V, 3) the split suns' light of each lighting
    (``sun_lights``, exact: no truncation). Per receiver, so a dim wall is not judged by the sunlit floor's light.
    The rows' sums in threads (:func:`_row_squares`), the receivers' in one reduceat."""
    starts = np.asarray(starts, dtype=np.int64)
    counts = np.diff(np.append(starts, len(T)))
    ns = list(range(n0, hi + 1))
    errors = {n: 0.0 for n in ns}
    for L, sun_light in zip(sets, sun_lights):
        sq = np.concatenate(parallel.map_pieces(lambda a, b: _row_squares(T[a:b], L, _row_slice(sun_light, a, b), ns),
                                                len(T), minimum=ORDER_ERROR_ROWS))
        sums = np.stack([np.add.reduceat(np.ascontiguousarray(c), starts) for c in sq.T], 1) / counts[:, None]
        lit = sums[:, 0] > 0
        if not lit.any():
            continue
        for k, n in enumerate(ns):
            errors[n] = max(errors[n], float(np.sqrt(np.max(sums[lit, 1 + k] / sums[lit, 0]))))
    return errors


def _row_slice(x, a, b):
    """Rows a..b of ``x``, or ``x`` itself when it is a scalar (no split suns)."""
    return x[a:b] if np.ndim(x) else x


def _row_squares(T, L, sun_light, ns):
    """(V, 1 + len(ns)): per row, |T . L + S|^2 summed over the channels, then |sum_{i >= n^2} T_i L_i|^2 for each
    n of ``ns`` (:func:`_order_errors`)."""
    tails = _band_tails(T, L)
    full = tails[..., 0] + sun_light
    cols = [np.sum(full * full, axis=1)]
    for n in ns:
        tail = tails[..., min(n, tails.shape[-1] - 1)]
        cols.append(np.sum(tail * tail, axis=1))
    return np.stack(cols, axis=1)


def _band_tails(T, L):
    """(V, C, bands + 1): the part of T . L (:func:`_order_errors`) from SH band l on, l = 0..bands (the last zero),
    from one product and its sums per band (not one product per truncation)."""
    P = T[:, None, :] * L.T[None] if T.ndim == 2 else T * L.T[None]           # (V, C, n*n)
    bands = math.isqrt(P.shape[2])
    tails = np.zeros(P.shape[:2] + (bands + 1,))
    if bands:
        part = np.add.reduceat(P, [l * l for l in range(bands)], axis=2)       # (V, C, bands)
        tails[..., :bands] = np.cumsum(part[..., ::-1], axis=2)[..., ::-1]
    return tails


def _shadow_aware_order(plan, settings, result, final, receivers):
    """Automatic order for SHADOWED and INTERREFLECTED bakes, from the baked (order SHADOW_AWARE_ORDER) transfer
    itself (per channel for interreflected transfer): the lowest
    n >= the lighting-based order with err(n) (:func:`_order_errors`) under the budget for every lighting of the
    plan, the order-SHADOW_AWARE_ORDER bake as the reference, and no more than the stored lighting's order.
    Truncates ``final`` in place (the sun columns are kept) and sets ``settings.order``."""
    hi, ns = plan.order, plan.columns
    n_hi = hi * hi
    rgb = settings.mode == 'INTERREFLECTED'      # channel-major SH (3 n_hi), then the suns' RGB (3 ns), emission
    if plan.lightings_error is not None:
        result.warnings.append(f"Automatic order: could not check shadows ({plan.lightings_error}); kept order "
                               f"{result.auto_order['lighting_order']}")
    sets = [L for L, _F in plan.lightings or ()]
    T = _sh_part(final, receivers, n_hi, rgb)
    n0 = int(result.auto_order["lighting_order"])
    chosen, predicted = n0, result.auto_order.get("predicted")
    if sets and T is not None and len(T):
        budget = float(settings.error_budget) / 100.0
        # The split suns' exact terms belong to the lighting the error is relative to (each key its own sun).
        sun_lights = [0.0] * len(sets)
        if ns:
            k = 3 * n_hi if rgb else n_hi
            Ts = np.concatenate([final[oi][:, k:k + (3 * ns if rgb else ns)] for oi in receivers])
            sun_lights = [np.einsum("vsc,sc->vc", Ts.reshape(len(Ts), ns, 3), F) if rgb else Ts @ F
                          for _L, F in plan.lightings]
        rows = [len(final[oi]) for oi in receivers]
        starts = np.cumsum([0] + rows[:-1])[np.asarray(rows) > 0]
        errors = _order_errors(T, sets, sun_lights, n0, hi, starts)
        ok = [n for n in range(n0, hi + 1) if errors[n] <= budget]
        needed = ok[0] if ok else hi
        # The shading uses the bands the transfer and the lighting share: no more than the stored lighting's.
        chosen = max(n0, min(needed, plan.stored_order))
        limit = plan.limit if plan.limit is not None else hi
        if chosen > limit:
            result.auto_order["capped"] = dict(limit=limit, by=plan.limit_by, wanted=chosen,
                                               wanted_error=float(errors[chosen]))
            result.warnings.append(f"Automatic order: the shadows need order {chosen} for the "
                                   f"{settings.error_budget:.1f}% budget, but the scene's render engine shows at most "
                                   f"order {limit} ({plan.limit_by}): baked order {limit} "
                                   f"({100 * errors[limit]:.1f}% against the order-{hi} bake)")
            chosen = needed = limit
        predicted = errors[chosen]
        if needed > chosen:
            result.warnings.append(f"Automatic order: the shadows need order {needed} for the "
                                   f"{settings.error_budget:.1f}% budget but the scene's lighting has order "
                                   f"{plan.stored_order}: baked order {chosen} ({100 * predicted:.1f}%); convert the "
                                   f"world at order {needed} or more and bake again")
        elif not ok and "capped" not in result.auto_order:
            result.warnings.append(f"Automatic order: even order {hi} leaves {100 * errors[hi]:.1f}% (against the "
                                   f"order-{hi} bake) above the {settings.error_budget:.1f}% budget: hard shadows; "
                                   "Split Sun helps with a strong sun")
    for oi in receivers:
        final[oi] = _truncated(final[oi], n_hi, chosen * chosen, ns, rgb)
    result.auto_order.update(order=chosen, predicted=predicted,
                             basis=result.auto_order["basis"] + f" and the shadowed transfer (order-{hi} bake)")
    settings.order = chosen


def _sh_part(final, receivers, n_hi, rgb):
    """The receivers' SH transfer: (E, n_hi), or (E, 3, n_hi) per channel for RGB layouts; None without receivers."""
    if not receivers:
        return None
    if rgb:
        return np.concatenate([final[oi][:, :3 * n_hi].reshape(-1, 3, n_hi) for oi in receivers])
    return np.concatenate([final[oi][:, :n_hi] for oi in receivers])


def _truncated(F, n_hi, nn, ns, rgb):
    """Transfer rows ``F`` cut from n_hi to nn SH coefficients (per channel for RGB layouts), the suns' (and the
    emitted light's) columns kept."""
    if not rgb:
        return np.concatenate([F[:, :nn], F[:, n_hi:n_hi + ns]], axis=1)
    return np.concatenate([F[:, c * n_hi:c * n_hi + nn] for c in range(3)] + [F[:, 3 * n_hi:]], axis=1)


def _meta(result, r):
    """The metadata both stores record for object result ``r``."""
    s = result.settings
    kind = 'TEXEL' if isinstance(r, lightmap.TexelResult) else 'VERTEX'
    meta = dict(order=s.order, mode=s.mode, samples=s.samples_of(kind) if s.mode != 'UNSHADOWED' else 0,
                bounces=s.bounces if s.mode == 'INTERREFLECTED' else 0, channels=s.channels,
                rays=int(result.rays), seconds=float(result.seconds), adaptive=bool(s.adaptive and s.mode != 'UNSHADOWED'),
                rays_per_vertex=float(result.rays_per_vertex), no_rays=r.name in result.no_ray_objects,
                denoised=bool(s.denoise and s.mode != 'UNSHADOWED'),
                suns=result.columns, sun_directions=result.sun_directions.ravel().tolist())
    if result.lamps:
        meta["lamps"] = [lamp.key for lamp in result.lamps]
    if result.sun_bounced.get(r.name):
        meta["sun_bounced"] = result.sun_bounced[r.name]
    if (kind == 'TEXEL' and result.sun_gradients) or getattr(r, "gradients", False):
        meta[schema.SUN_GRADIENTS_KEY] = len(result.sun_directions)
        meta[schema.SUN_GRADIENT_VALUES_KEY] = schema.SUN_GRADIENT_VALUES
    if result.emission:
        meta["emission"] = 1
    if result.auto_samples:
        meta["auto_samples"] = 1
    if result.auto_bounces:
        meta.update(auto_bounces=1, bounce_remaining=100.0 * float(result.auto_bounces["remaining"] or 0.0))
    if result.auto_order is not None:
        meta.update(auto_order=True, error_budget=float(s.error_budget),
                    predicted_error=-1.0 if result.auto_order["predicted"] is None else
                    100.0 * float(result.auto_order["predicted"]))
        meta.update(planning.capped_meta(result.auto_order))
    return meta


def _commit(result, margin=texels.DEFAULT_MARGIN):
    """Write every object's transfer, all or nothing: the vertex stores (restored if any write fails), then the light
    maps (the vertex stores are restored if they cannot be made); last, the light-map images of vertex-baked objects
    are dropped (their transfer now lives in attributes)."""
    import bpy
    vertex = [r for r in result.objects if not isinstance(r, lightmap.TexelResult)]
    texel = [r for r in result.objects if isinstance(r, lightmap.TexelResult)]
    meshes = []
    for r in vertex:
        me = bpy.data.meshes.get(r.mesh_name)
        ob = bpy.data.objects.get(r.name)
        if me is None or ob is None or ob.data != me:
            raise BakeError(f"'{r.name}' or its mesh changed during the bake: bake again")
        if len(me.vertices) != len(r.transfer):
            raise BakeError(f"The mesh of '{r.name}' was edited during the bake ({len(r.transfer)} -> "
                            f"{len(me.vertices)} vertices): bake again")
        meshes.append(me)
    snaps = [vertex_store.snapshot(me) for me in meshes]
    done = []
    try:
        for me, r in zip(meshes, vertex):
            done.append(me)
            vertex_store.write_transfer(me, r.transfer, dict(_meta(result, r), domain='POINT', sampling=points.SAMPLING))
        if texel:
            result.warnings.extend(lightmap.commit(texel, [dict(_meta(result, r), emission=0) for r in texel],
                                                   margin))
    except BaseException:
        for me, snap in zip(done, snaps):
            vertex_store.restore(me, snap)
        raise
    result.warnings.extend(lightmap.drop_replaced([r.name for r in vertex]))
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


def bake(context_or_scene, objects, settings=None, progress=None, write=True, plan=None, light_maps=None):
    """Run :func:`bake_steps` to the end; returns the BakeResult (what the bake operator does, without the undo
    step and the report)."""
    return run(bake_steps(context_or_scene, objects, settings or BakeSettings(), write=write, plan=plan,
                          light_maps=light_maps), progress)

# SPDX-License-Identifier: GPL-3.0-or-later
"""Read-only status for the sidebar: what the panels show, derived from the stored state in one place.

Nothing here changes the scene. The panels import this module (and ``schema``) only.
"""

import math
import os

from .. import schema
from ..errors import WorldError
from ..scene import geometry, lamps
from ..lighting import auto, daytime, lighting, nodes, world
from ..store import images, vertex_store
from ..transfer import targets
from ..shading import budget, material, stale
from . import props

MAX_LISTED_OBJECTS = 8
PREVIEW_COEFFICIENTS = 9          # bands l = 0..2
Y00 = 0.28209479177387814         # the constant SH basis function: mean radiance = c0 * Y00
DIM_MEAN_RADIANCE = 0.1           # a lighting this dim (mean radiance) is worth a warning


def coefficient_label(i):
    return nodes.coefficient_label(i)


# ----------------------------------------------------------------------------------------------------------------
# The world as Convert World will read it: analysed once, then cached until a world, node tree or image changes

_world_cache = {}       # (scene, world) pointers and name -> (summary text, icon, procedural)


def _world_key(scene):
    w = scene.world
    return scene.as_pointer(), (w.as_pointer() if w is not None else 0), (w.name if w is not None else "")


def _analysed(scene):
    """(text, icon, procedural) of the scene's world: ``world.analyze`` once per world until
    :func:`on_depsgraph_update` (or a file load / undo) says something it depends on changed. Only strings are kept:
    never a reference to an ID that may be freed."""
    key = _world_key(scene)
    hit = _world_cache.get(key)
    if hit is not None:
        return hit
    try:
        source = world.analyze(scene)
    except WorldError as ex:
        hit = (str(ex), 'ERROR', False)
    else:
        if source.kind == 'IMAGE':
            hit = (f"Image '{source.image.name}'", 'IMAGE_DATA', False)
        elif source.kind == 'COLOR':
            hit = ("Constant color", 'COLOR', False)
        else:
            hit = (f"Procedural, rendered with Cycles: {source.reason}", 'RENDER_STILL', True)
    _world_cache[key] = hit
    return hit


def world_summary(scene):
    """(text, icon) telling how Convert World will read the scene's world (cached: :func:`_analysed`)."""
    text, icon, _procedural = _analysed(scene)
    return text, icon


def is_procedural_world(scene):
    """True when Convert World renders the scene's world with Cycles (its render settings matter)."""
    return _analysed(scene)[2]


def forget_world_analysis(*_args):
    """Drop the cached world analyses (a file was loaded, undo or redo ran)."""
    _world_cache.clear()


def on_depsgraph_update(_scene, depsgraph):
    """depsgraph_update_post handler: a changed world, node tree or image invalidates the cached analyses."""
    import bpy
    kinds = (bpy.types.World, bpy.types.NodeTree, bpy.types.Image)
    if _world_cache and any(isinstance(u.id, kinds) for u in depsgraph.updates):
        _world_cache.clear()


_HANDLERS = (("depsgraph_update_post", on_depsgraph_update), ("load_post", forget_world_analysis),
             ("undo_post", forget_world_analysis), ("redo_post", forget_world_analysis))


def register_handlers():
    """Install the handlers that keep the world analysis cache true (once, however often it is called)."""
    import bpy
    for name, fn in _HANDLERS:
        handlers = getattr(bpy.app.handlers, name)
        if fn not in handlers:
            handlers.append(bpy.app.handlers.persistent(fn))      # kept across file loads


def unregister_handlers():
    import bpy
    for name, fn in _HANDLERS:
        handlers = getattr(bpy.app.handlers, name)
        while fn in handlers:
            handlers.remove(fn)
    _world_cache.clear()


class LightingStatus:
    """The scene's stored lighting as the Lighting panel shows it."""

    def __init__(self, scene):
        self.order = lighting.lighting_order(scene)
        self.source = scene.prt.lighting_source
        self.auto = auto.auto_info(scene)
        self.keyed_frames = daytime.keyed_frames()
        self.suns = len(lighting.raw_suns(scene))
        coeffs = lighting.scene_lighting(scene) if self.order else None
        self.mean = None if coeffs is None else coeffs[0] * Y00
        self.dim = self.mean is not None and float(max(self.mean)) < DIM_MEAN_RADIANCE and not self.suns


def current_coefficients(scene):
    """The lighting the materials show at the current frame, (k, 3), or None."""
    return daytime.current_lighting(scene)


def is_animated():
    return daytime.is_animated()


def keyed_frames():
    return daytime.keyed_frames()


def time_key_display_order(keys):
    """For the time key list: the (frame-ordered) position of each key."""
    order = daytime.frame_order(keys)
    neworder = [0] * len(order)
    for pos, i in enumerate(order):
        neworder[i] = pos
    return neworder


def stored_suns(scene):
    """The light columns a bake now would give each its own shadow: the split suns, the Sun lamps and the Point,
    Spot and Area lamps (``lighting.all_fluxes``)."""
    return len(lighting.all_fluxes(scene))


class RenderFit:
    """Whether a bake with the scene's bake settings and ``suns`` split suns renders in Eevee and Cycles, as the Bake
    panel shows it: ``count`` (attributes, None under Auto Order: the order is not chosen yet), ``notes`` (the
    sentences for a fixed order above a renderer's limit, the scene's engine first), ``auto`` (under Auto Order:
    the cap the scene's engine puts on the choice, or None)."""

    def __init__(self, scene, suns):
        settings = scene.prt
        engine = scene.render.engine
        channels = schema.mode_channels(settings.bake_mode)
        self.count, self.notes, self.auto, self.relit = None, [], None, None
        if settings.auto_order:
            top = schema.renderer_max_order(engine, channels, suns)
            if top is not None:
                self.auto = (f"Automatic order: at most order {top}{' with the split suns' if suns else ''} "
                             f"({schema.renderer_limit_name(engine)}); the bake says when the cap binds")
            return
        self.count = schema.eevee_attribute_count(settings.bake_order, channels, suns)
        self.notes = schema.render_notes(engine, settings.bake_order, channels, suns)
        self.relit = schema.eevee_note(settings.bake_order, channels, suns)     # past PRT's attributes: relit


def bake_meta(mesh):
    """The bake metadata of a mesh from either store (vertex attributes or light-map images), or None."""
    return vertex_store.read_meta(mesh) or images.read_meta(mesh)


def object_state(scene, ob, occluders=None):
    """(text, icon) describing whether a mesh object is baked and still up to date, for the object list."""
    me = ob.data
    if me.users - int(me.use_fake_user) > 1:
        return "Mesh shared: make single user", 'ERROR'
    meta = bake_meta(me)
    if meta is None:
        return "Not baked", 'DOT'
    reasons = stale.stale_reasons(scene, ob, meta, occluders)
    if "edited" in reasons:
        return "Edited since the bake", 'ERROR'
    if reasons:
        return f"Out of date: {reasons[0]}", 'ERROR'
    label = f"{schema.MODE_LABELS.get(meta.get('mode'), meta.get('mode', '?'))}, order {meta.get('order', '?')}"
    if material.layout_mismatch(ob, meta):
        return f"{label}: materials of another bake (Set Up again)", 'ERROR'
    return label, 'CHECKMARK'


def occluders(view_layer):
    """The occluder signature of the view layer (``stale.occluder_signature``), computed once per draw."""
    return stale.occluder_signature(view_layer) if view_layer is not None else None


def studio_hdris():
    """[(name, path)] of the HDRIs that ship with Blender (studiolights/world), sorted by name."""
    import bpy
    folder = bpy.utils.system_resource('DATAFILES', path=os.path.join("studiolights", "world"))
    if not folder or not os.path.isdir(folder):
        return []
    return [(os.path.splitext(f)[0], os.path.join(folder, f)) for f in sorted(os.listdir(folder))
            if f.lower().endswith((".exr", ".hdr"))]


def stale_objects(scene, objects, view_layer):
    """The baked mesh objects among ``objects`` whose bake is out of date."""
    occluders = stale.occluder_signature(view_layer)
    out = []
    for ob in objects:
        meta = bake_meta(ob.data) if ob.type == 'MESH' else None
        if meta is not None and stale.stale_reasons(scene, ob, meta, occluders):
            out.append(ob)
    return out


def measured_rays_per_second(meshes):
    """The median rays/s of the stored bakes (their own time and rays), or None when nothing was baked with rays."""
    rates = []
    for me in meshes:
        meta = bake_meta(me)
        if meta is not None and float(meta.get("seconds", 0)) > 0 and int(meta.get("rays", 0)) > 0:
            rates.append(int(meta["rays"]) / float(meta["seconds"]))
    return sorted(rates)[len(rates) // 2] if rates else None


class BakeSummary:
    """What a bake of ``objects`` with the scene's settings will do: receivers, occluders, vertices, the texels of
    those its Target stores in light maps (``texels``, about), the rays it casts at most (samples per vertex or
    texel, plus one per vertex or texel and split sun) and the time they take at the rays/s measured by earlier
    bakes (``seconds`` None until something was baked)."""

    def __init__(self, scene, view_layer, objects, meshes, depsgraph=None):
        settings = scene.prt
        self.receivers = len(objects)
        self.occluders = len(geometry.occluder_objects(view_layer)) if view_layer is not None else 0
        maps = {} if depsgraph is None else targets.light_mapped(
            objects, depsgraph, settings.bake_target, settings.bake_resolution, settings.bake_texel_density)
        self.vertices = sum(len(ob.data.vertices) for ob in objects if ob.name not in maps)
        self.texels = int(round(sum(maps.values())))
        self.suns = stored_suns(scene)                # shadow rays per element and light, about one each
        self.lamps = len(lamps.sun_lamps(scene, view_layer)) + len(lamps.local_lamps(scene, view_layer)) \
            if view_layer is not None else 0
        self.rays = 0
        if settings.bake_mode != 'UNSHADOWED':
            self.rays = (self.vertices * (props.resolved_samples(settings) + self.suns) +
                         self.texels * (props.resolved_samples(settings, texels=True) + self.suns))
        self.adaptive = settings.bake_adaptive and self.rays > 0
        rate = measured_rays_per_second(meshes) if self.rays else None
        self.seconds = self.rays / rate if rate else None

    def lines(self):
        texels = f", {self.texels:,} texels" if self.texels else ""
        lit = f"; {self.lamps} lamp{'s' if self.lamps != 1 else ''}, a baked column each" if self.lamps else ""
        out = [f"{self.receivers} object{'s' if self.receivers != 1 else ''}, {self.vertices:,} vertices{texels}; "
               f"{self.occluders} mesh{'es' if self.occluders != 1 else ''} cast shadows{lit}"]
        if not self.rays:
            out.append("No rays: analytic transfer")
        else:
            when = f", about {self.seconds:.0f} s" if self.seconds is not None else ""
            out.append(f"{'Up to ' if self.adaptive else ''}{self.rays:,} rays{when}")
        return out


class BakeInfo:
    """The stored bake of one object as the Last Bake panel shows it."""

    def __init__(self, scene, ob):
        self.meta = meta = bake_meta(ob.data)
        if meta is None:
            return
        self.mode = meta.get("mode", "?")
        self.mode_label = schema.MODE_LABELS.get(self.mode, self.mode)
        self.order = int(meta.get("order", 0))
        self.channels = int(meta.get("channels", 1))
        self.suns = int(meta.get("suns", 0))
        self.emission = bool(int(meta.get("emission", 0)))
        self.count = int(meta.get("count", schema.eevee_attribute_count(self.order, self.channels, self.suns,
                                                                         self.emission)))
        self.rays = int(meta.get("rays", 0))
        self.seconds = float(meta.get("seconds", 0.0))
        self.samples = int(meta.get("samples", 0))
        self.bounces = int(meta.get("bounces", 0))
        self.auto_bounces = bool(int(meta.get("auto_bounces", 0)))
        self.vertex_count = int(meta.get("vertex_count", 0))
        self.texels = meta.get("target") == images.TARGET     # a light map: resolution, uv_map, images, texels
        self.memory_mb = images.atlas_of(meta).megabytes if self.texels else 0.0
        self.edited = schema.edited_since_bake(ob.name, meta, len(ob.data.vertices))
        self.stale = stale.stale_message(ob.name, [r for r in stale.stale_reasons(scene, ob, meta) if r != "edited"])
        self.render_notes = schema.render_notes(scene.render.engine, self.order, self.channels, self.suns,
                                                self.emission)
        self.capped = None
        if meta.get("capped_by"):
            wanted = f" (the budget asked for order {meta['wanted_order']})" if "wanted_order" in meta else ""
            self.capped = f"Order capped by {meta['capped_by']}{wanted}"

    @property
    def rays_per_second(self):
        return self.rays / self.seconds if self.seconds > 0 else math.nan


def material_costs(ob):
    """[(material name, how it reads the bake, cost sentence, fits Eevee)] of an object's PRT materials, for the
    Shading panel (``bake.shading.budget``)."""
    out = []
    for slot in getattr(ob, "material_slots", ()):
        mat = slot.material
        if not material.is_prt_material(mat):
            continue
        layout = str(mat.get(material.LAYOUT_KEY, ""))
        how = "relit on the CPU" if material.is_relit(mat) else "light map" if layout.startswith("texels:") else \
            "transfer attributes"
        cost = budget.material_cost(mat)
        out.append((mat.name, how, cost.text(), cost.fits_eevee))
    return out


def stale_bake_groups(objects):
    """[(objects, bake_transfer arguments)] that re-bake ``objects`` to the targets their bakes used: light maps
    again as light maps (their resolution and UV map when all alike), vertex bakes to vertices."""
    groups = {}
    for ob in objects:
        meta = bake_meta(ob.data) if ob.type == 'MESH' else None
        if meta is None:
            continue
        texels = meta.get("target") == images.TARGET
        groups.setdefault(texels, []).append((ob, meta))
    out = []
    for texels, items in sorted(groups.items()):
        args = dict(target='TEXELS' if texels else 'VERTICES')
        if texels:
            sizes = {int(m["resolution"]) for _o, m in items}
            maps = {str(m.get("uv_map", "")) for _o, m in items}
            if len(sizes) == 1:
                args.update(resolution=sizes.pop(), texel_density=0.0)
            if len(maps) == 1:
                args.update(uv_map=maps.pop())
        out.append(([o for o, _m in items], args))
    return out

# SPDX-License-Identifier: GPL-3.0-or-later
"""Bounce albedo as Cycles renders it: measured by Cycles per triangle corner of the evaluated mesh, cached.

For an interreflected bake, light arriving at a hit point q is reflected with the albedo of q's material. Any node
tree can drive it (image textures, procedurals, node groups), and the Principled BSDF splits its energy: its
diffuse part is reduced by the specular layer, the white specular layer reflects light too, metallic and
transmission take their share. Cycles knows all of that, so the bake asks it: on a temporary copy of each object's
evaluated mesh (with the object's materials, placed like the object; the user's data is never changed) it bakes
``type='DIFFUSE'`` and ``type='GLOSSY'`` with ``pass_filter={'COLOR'}`` to a corner color attribute. Their sum is
the corner's albedo (Cycles evaluates it for a view along the normal; the grazing-angle Fresnel rise is left out).
The specular part is bounced like diffuse light (a transfer vector has no view direction), but for the split suns'
first bounce: its GLOSSY share goes to ``geo.corner_glossy``, which ``bake.transfer.glossy_bounce`` turns into the
glossy layer's reflection of each sun toward the gathering point.

Emission likewise: an object whose materials may emit (``materials.may_emit``: an Emission shader, a Principled
BSDF's Emission Color x Strength, textured or not) is also baked ``type='EMIT'``; its emitted radiance per corner
goes to ``geo.corner_emission`` (None while nothing emits), which the bounce gathers as emitted lighting.

Results are cached per (material trees, evaluated mesh, placement) hash for the session, so a re-bake does not
pay twice. Objects whose materials use an image that is missing are not measured: their constant albedo
(:func:`bake.scene.materials.constant_albedo`) is used, with a warning naming the material and the image. Instances
(collection, particle, geometry-nodes) use the constant albedo too.
"""

import hashlib
import os
import time

import numpy as np

from . import materials, visibility

ATTR = "prt_albedo"
COPY_NAME = "prt_albedo_copy"
CACHE_SIZE = 64
HUGE_RADIANCE = 1e30          # past this an emitted radiance is an infinite Strength that Blender stored as FLT_MAX
_CACHE = {}


class AlbedoReport:
    """What :func:`measure` did: ``measured`` and ``cached`` object names, ``emitters`` (the objects that emit
    light), ``seconds`` spent in Cycles and ``warnings`` (list of str)."""

    def __init__(self):
        self.measured = []
        self.cached = []
        self.emitters = []
        self.seconds = 0.0
        self.warnings = []

    def summary(self):
        emit = f"; {len(self.emitters)} emit light" if self.emitters else ""
        return (f"bounce albedo measured by Cycles for {len(self.measured)} objects in {self.seconds:.2f} s"
                f"{f', {len(self.cached)} from the cache' if self.cached else ''}{emit}")


def measure(geo, depsgraph):
    """Replace ``geo.corner_albedo`` rows of every view-layer object of ``geo`` with Cycles' albedo, and put the
    emitters' radiance into ``geo.corner_emission`` (allocated at the first emitter); returns an
    :class:`AlbedoReport`."""
    import bpy
    report = AlbedoReport()
    for oi, arr in enumerate(geo.objects):
        ob = bpy.data.objects.get(arr.name)
        if ob is None or ob.type != 'MESH' or not visibility.reflects_light(ob) or not len(arr.triangles):
            continue
        values = corner_albedo(ob, depsgraph, report)
        if values is None or len(values[0]) != len(arr.triangles):
            continue
        rows = slice(geo.triangle_offset[oi], geo.triangle_offset[oi + 1])
        geo.corner_albedo[rows] = values[0]
        if np.any(values[2] > 0):
            if geo.corner_glossy is None:
                geo.corner_glossy = np.zeros_like(geo.corner_albedo)
            geo.corner_glossy[rows] = values[2]
        if values[1] is not None and np.any(values[1] != 0):        # negative light too, as Cycles
            if geo.corner_emission is None:
                geo.corner_emission = np.zeros_like(geo.corner_albedo)
            geo.corner_emission[rows] = values[1]
            report.emitters.append(ob.name)
    if report.measured:
        bpy.context.view_layer.update()       # drop the removed copies' bases (view_layer.objects held a None)
    return report


def corner_albedo(ob, depsgraph, report):
    """(albedo, emission, glossy) of the evaluated mesh's loop-triangle corners, each (T, 3, 3) float64 (emission
    None when the materials cannot emit; glossy: the albedo's share that is the glossy layer's), or None (not
    measurable)."""
    ob_eval = ob.evaluated_get(depsgraph)
    problem = missing_image(ob)
    if problem:
        emits = any(materials.may_emit(m) for m in materials.slot_materials(ob) if m is not None)
        report.warnings.append(problem + ("; it emits no light in the bake" if emits else ""))
        return None
    infinite = sorted(m.name for m in materials.slot_materials(ob_eval) if m is not None and
                      materials.infinite_emission(m))
    if infinite:
        report.warnings.append(f"'{ob.name}': material {', '.join(map(repr, infinite))} has a NaN or infinite "
                               "emission Strength: it adds no light, as in Cycles (give it a finite Strength)")
    key = _key(ob_eval)
    if key in _CACHE:
        report.cached.append(ob.name)
        return _emitted(ob.name, _CACHE[key], report)
    t0 = time.perf_counter()
    values = _bake(ob_eval, depsgraph.scene,
                   any(materials.may_emit(m) for m in materials.slot_materials(ob_eval) if m is not None))
    report.seconds += time.perf_counter() - t0
    report.measured.append(ob.name)
    if len(_CACHE) >= CACHE_SIZE:
        _CACHE.pop(next(iter(_CACHE)))
    _CACHE[key] = values
    return _emitted(ob.name, values, report)


def _emitted(name, values, report):
    """(albedo, emission, glossy) with the emitted radiance that is NaN or infinite (Blender stores an infinite
    Strength as the largest float32) set to 0, as Cycles renders it, said in the report's warnings. A negative
    Strength is kept: Cycles renders it as negative light."""
    albedo, emission, glossy = values
    if emission is None:
        return values
    bad = ~np.isfinite(emission) | (np.abs(emission) > HUGE_RADIANCE)
    if bad.any():
        n = int(np.count_nonzero(bad.any(axis=2)))
        report.warnings.append(f"'{name}': {n:,} triangle corners emit a NaN or infinite radiance (check the "
                               "emission Strength and Color): left out of the bounced light, as Cycles shows none")
    return albedo, np.where(bad, 0.0, emission), glossy


def clear_cache():
    _CACHE.clear()


def missing_image(ob):
    """A message naming the first material of ``ob`` whose tree uses an Image Texture without usable pixels."""
    for mat in {m for m in materials.slot_materials(ob) if m is not None}:
        for tree in materials.trees(materials.node_tree(mat)):
            for node in tree.nodes:
                if node.bl_idname != 'ShaderNodeTexImage' or node.mute:
                    continue
                img = node.image
                if img is None:
                    return (f"Material '{mat.name}' of '{ob.name}': the Image Texture node '{node.name}' has no "
                            "image: its bounce uses the Base Color value; open an image or remove the node")
                if img.source == 'FILE' and img.packed_file is None and \
                        not os.path.exists(_abspath(img.filepath, img)):
                    return (f"Material '{mat.name}' of '{ob.name}': image '{img.name}' is missing "
                            f"({img.filepath}): its bounce uses the Base Color value; find the file "
                            "(File > External Data > Find Missing Files) and bake again")
    return None


def _abspath(path, img):
    import bpy
    return bpy.path.abspath(path, library=img.library)


def _key(ob_eval):
    """Hash of everything the measured albedo depends on: the material trees, the evaluated mesh, the placement."""
    h = hashlib.sha1()
    for mat in materials.slot_materials(ob_eval):
        h.update(_material_signature(mat).encode())
    me = ob_eval.data
    for attr in ("position",):
        a = me.attributes.get(attr)
        if a is not None:
            buf = np.empty(len(a.data) * 3, np.float32)
            a.data.foreach_get("vector", buf)
            h.update(buf.tobytes())
    loops = np.empty(len(me.loops), np.int32)
    me.loops.foreach_get("vertex_index", loops)
    h.update(loops.tobytes())
    for uv in me.uv_layers:
        buf = np.empty(len(uv.data) * 2, np.float32)
        uv.data.foreach_get("uv", buf)
        h.update(uv.name.encode() + buf.tobytes())
    mi = np.empty(len(me.polygons), np.int32)
    me.polygons.foreach_get("material_index", mi)
    h.update(mi.tobytes())
    h.update(np.array(ob_eval.matrix_world, dtype=np.float64).tobytes())
    return h.hexdigest()


def _material_signature(mat):
    if mat is None:
        return "None;"
    parts = [mat.name]
    for tree in materials.trees(materials.node_tree(mat)):
        parts.append(f"[{tree.name}]")
        for node in tree.nodes:
            parts.append(f"{node.bl_idname}:{node.name}:{node.mute}:{_props(node)}")
            for s in node.inputs:
                parts.append(f"{s.identifier}={_value(getattr(s, 'default_value', None))}")
        for link in tree.links:
            parts.append(f"{link.from_node.name}.{link.from_socket.identifier}>{link.to_node.name}."
                         f"{link.to_socket.identifier}:{link.is_muted}")
    return ";".join(parts)


def _props(node):
    """The node's own settings (an image's file, a group's tree, interpolation, ...), not the generic Node ones."""
    import bpy
    base = {p.identifier for p in bpy.types.Node.bl_rna.properties}
    vals = []
    for p in node.bl_rna.properties:
        if p.identifier in base:
            continue
        v = getattr(node, p.identifier, None)
        if hasattr(v, "filepath"):                      # an image: its file and whether it was painted
            v = (v.name, v.filepath, v.source, v.is_dirty, v.packed_file is not None)
        elif hasattr(v, "name"):
            v = v.name
        vals.append(f"{p.identifier}={_value(v)}")
    return ",".join(vals)


def _value(v):
    if v is None or isinstance(v, (str, int, float, bool, tuple)):
        return repr(v)
    try:
        return repr(tuple(v))
    except TypeError:
        return type(v).__name__


def _bake(ob_eval, scene, emits):
    """Cycles DIFFUSE + GLOSSY color of a temporary copy of the evaluated mesh, its EMIT bake when ``emits`` (else
    None) and the GLOSSY color's share of the first: ((T, 3, 3), (T, 3, 3) or None, (T, 3, 3)) per loop-triangle
    corner."""
    import bpy
    me = bpy.data.meshes.new_from_object(ob_eval)
    me.name = COPY_NAME
    me.materials.clear()
    for mat in materials.slot_materials(ob_eval):
        me.materials.append(mat.original if mat is not None else None)
    tmp = bpy.data.objects.new(COPY_NAME, me)
    tmp.matrix_world = ob_eval.matrix_world
    scene.collection.objects.link(tmp)
    state = _render_state(scene)
    try:
        attr = me.color_attributes.new(ATTR, 'FLOAT_COLOR', 'CORNER')
        me.color_attributes.active_color = attr
        me.calc_loop_triangles()
        corners = np.empty(len(me.loop_triangles) * 3, np.int32)
        me.loop_triangles.foreach_get("loops", corners)
        diffuse = _corner_bake(tmp, 'DIFFUSE', ob_eval.name)[corners].reshape(-1, 3, 3)
        glossy = np.clip(_corner_bake(tmp, 'GLOSSY', ob_eval.name)[corners].reshape(-1, 3, 3), 0.0, 1.0)
        albedo = np.clip(diffuse + glossy, 0.0, 1.0)
        glossy = np.minimum(glossy, albedo)
        if not emits:
            return albedo, None, glossy
        emission = _corner_bake(tmp, 'EMIT', ob_eval.name)
        return albedo, emission[corners].reshape(-1, 3, 3).astype(np.float64), glossy      # checked by _emitted
    finally:
        _restore_state(scene, state)
        bpy.data.objects.remove(tmp, do_unlink=True)
        bpy.data.meshes.remove(me)


def _corner_bake(tmp, kind, name):
    """One Cycles bake (``kind``: DIFFUSE or GLOSSY color, or EMIT) of ``tmp`` to its corner attribute: (loops, 3)."""
    import bpy
    _select_only(tmp)
    passes = {} if kind == 'EMIT' else dict(pass_filter={'COLOR'})
    r = bpy.ops.object.bake(type=kind, target='VERTEX_COLORS', **passes)
    if r != {'FINISHED'}:
        raise RuntimeError(f"Cycles could not bake the {'emission' if kind == 'EMIT' else 'albedo'} of '{name}'")
    me = tmp.data
    buf = np.empty(len(me.loops) * 4, np.float32)
    me.color_attributes[ATTR].data.foreach_get("color", buf)
    return buf.reshape(-1, 4)[:, :3].astype(np.float64)


def _select_only(ob):
    import bpy
    vl = bpy.context.view_layer
    for o in vl.objects:
        if o.select_get():
            o.select_set(False)
    ob.select_set(True)
    vl.objects.active = ob


def _render_state(scene):
    """Switch the scene to a 1-sample CPU Cycles without a world; returns what to restore."""
    import bpy
    vl = bpy.context.view_layer
    c = scene.cycles
    state = dict(engine=scene.render.engine, samples=c.samples, device=c.device, world=scene.world,
                 selected=[o.name for o in vl.objects if o.select_get()],
                 active=vl.objects.active.name if vl.objects.active is not None else None)
    scene.render.engine = 'CYCLES'
    scene.world = None              # colors need no lighting: no world importance map to build
    c.samples = 1
    c.device = 'CPU'
    return state


def _restore_state(scene, state):
    import bpy
    vl = bpy.context.view_layer
    scene.render.engine = state["engine"]
    scene.world = state["world"]
    scene.cycles.samples = state["samples"]
    scene.cycles.device = state["device"]
    for o in vl.objects:
        o.select_set(o.name in state["selected"])
    vl.objects.active = bpy.data.objects.get(state["active"]) if state["active"] else None

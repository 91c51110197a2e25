# SPDX-License-Identifier: GPL-3.0-or-later
"""What a bake depended on, and whether it still holds.

Transfer is baked in world space from the evaluated scene: moving, turning or deforming a baked object, or moving,
adding, removing or deforming any mesh that shades it, makes its transfer wrong without changing its vertex count.
After each bake :func:`record` stores on every baked object ``object["prt_baked_with"]``: its world matrix, a hash
of its own evaluated vertex positions (deforming modifiers, shape keys, armatures), a signature of the occluders
(every visible mesh's name, world matrix and evaluated positions, and every mesh instance of the depsgraph:
collection, particle and geometry-nodes instances) and the scene's lighting hash (it matters for bakes with split
suns, whose directions are baked in) and, for a light map, a hash of its UV map's evaluated coordinates; the
metadata holds the baked Point, Spot and Area lamps' keys. :func:`stale_reasons` compares them with the scene now. Records of version 1
(before positions and instances were recorded) are checked for the object's matrix only.
"""

import hashlib

import numpy as np

from .. import schema
from ..scene import geometry, lamps
from ..lighting import lighting
from ..store import images

KEY = "prt_baked_with"
VERSION = 3            # 3: occluders hashed without their names (a rename is not a change); older records skip it
SUN_COS = float(np.cos(np.radians(0.5)))
MATRIX_TOLERANCE = 1e-5
POSITION_DECIMALS = 5        # evaluated positions are compared to 1e-5 (object space)


def _matrix(ob):
    return np.array(ob.matrix_world, dtype=np.float64).ravel()


def _depsgraph(view_layer):
    """The evaluated depsgraph of ``view_layer`` (an unevaluated one has no evaluated meshes to read)."""
    import bpy
    if bpy.context.view_layer == view_layer:
        return bpy.context.evaluated_depsgraph_get()
    depsgraph = view_layer.depsgraph
    depsgraph.update()
    return depsgraph


def _update_positions(h, ob_eval):
    """Hash the evaluated mesh's vertex positions (object space, rounded) into ``h``."""
    me = ob_eval.data
    co = np.empty(len(me.vertices) * 3, dtype=np.float32)
    me.vertices.foreach_get("co", co)
    h.update(str(len(co)).encode())
    h.update(np.round(co, POSITION_DECIMALS).tobytes())


def shape_hash(ob, depsgraph):
    """A hash of the evaluated vertex positions of mesh object ``ob`` (what its modifiers, shape keys and armature
    make of it), in object space."""
    h = hashlib.sha1(b"s1")
    _update_positions(h, ob.evaluated_get(depsgraph))
    return h.hexdigest()


def occluder_signature(view_layer, depsgraph=None):
    """A hash of every visible mesh (world matrix to 1e-6, evaluated positions) and every mesh instance of the
    depsgraph (instance matrix, the instanced object's evaluated positions), in the order of their contents: names
    do not count, so renaming an object changes nothing."""
    depsgraph = depsgraph or _depsgraph(view_layer)
    h = hashlib.sha1(b"v3")
    items = []
    for ob in geometry.occluder_objects(view_layer):
        oh = hashlib.sha1(np.round(_matrix(ob), 6).tobytes())
        _update_positions(oh, ob.evaluated_get(depsgraph))
        items.append(oh.digest())
    for item in sorted(items):                  # by content, not name: renaming an occluder changes nothing
        h.update(item)
    placed, shapes = [], {}
    for inst in depsgraph.object_instances:
        if not inst.is_instance or inst.object.type != 'MESH':
            continue
        name = inst.object.name
        if name not in shapes:
            sh_ = hashlib.sha1()
            _update_positions(sh_, inst.object)
            shapes[name] = sh_.hexdigest()
        M = np.round(np.array(inst.matrix_world, dtype=np.float64).ravel(), 6)
        placed.append(shapes[name].encode() + M.tobytes())
    for item in sorted(placed):
        h.update(item)
    return h.hexdigest()


def uv_hash(ob, depsgraph, uv_name):
    """A hash of the evaluated UV coordinates of mesh object ``ob``'s UV map ``uv_name`` (rounded to 1e-6; its
    name does not count), or "" when the evaluated mesh has no such UV map."""
    layer = ob.evaluated_get(depsgraph).data.uv_layers.get(uv_name)
    if layer is None:
        return ""
    uv = np.empty(2 * len(layer.data), dtype=np.float32)
    layer.data.foreach_get("uv", uv)
    return hashlib.sha1(b"u1" + np.round(uv, 6).tobytes()).hexdigest()


def _light_map_uv(ob):
    """The UV map name of a light-mapped object's bake, or None."""
    meta = images.read_meta(ob.data) if ob.type == 'MESH' else None
    return None if meta is None else str(meta.get("uv_map", ""))


def record(scene, view_layer, objects):
    """Store what the bake of ``objects`` depended on (see the module doc) on each of them."""
    depsgraph = _depsgraph(view_layer)
    occluders = occluder_signature(view_layer, depsgraph)
    for ob in objects:
        rec = dict(version=VERSION, matrix=_matrix(ob).tolist(), shape=shape_hash(ob, depsgraph),
                   occluders=occluders, lighting_hash=scene.prt.lighting_hash)
        uv_name = _light_map_uv(ob)
        if uv_name:
            rec["uv"] = uv_hash(ob, depsgraph, uv_name)
        ob[KEY] = rec


def clear(ob):
    if KEY in ob:
        del ob[KEY]


def _record(ob):
    rec = ob.get(KEY)
    if rec is None or not hasattr(rec, "to_dict"):
        return None
    rec = rec.to_dict()
    try:
        if int(rec.get("version", 0)) not in (1, VERSION) or len(rec["matrix"]) != 16:
            return None
    except (KeyError, TypeError, ValueError):
        return None
    return rec


def stale_reasons(scene, ob, meta, occluders=None, view_layer=None):
    """What changed since the bake of mesh object ``ob`` (``meta``: its bake metadata): a list of short phrases,
    empty when the bake still holds (or when the object has no record of what its bake depended on).

    ``occluders``: :func:`occluder_signature` of the view layer, computed once by callers that check many objects.
    """
    reasons = []
    if schema.edited_since_bake(ob.name, meta, len(ob.data.vertices)):
        reasons.append("edited")
    rec = _record(ob)
    if rec is None:
        return reasons
    view_layer = view_layer or scene.view_layers[0]
    if np.max(np.abs(np.asarray(rec["matrix"], dtype=np.float64) - _matrix(ob))) > MATRIX_TOLERANCE:
        reasons.append("moved")
    elif int(rec["version"]) == VERSION:
        if rec.get("shape") != shape_hash(ob, _depsgraph(view_layer)):
            reasons.append("deformed")
        if occluders is None:
            occluders = occluder_signature(view_layer)
        if rec.get("occluders") != occluders and "deformed" not in reasons:
            reasons.append("the meshes around it changed")
    if int(meta.get("suns", 0)) and rec.get("lighting_hash") != scene.prt.lighting_hash:
        reasons.append("its split suns changed")
    elif _suns_moved(scene, meta):
        reasons.append("its split suns or Sun lamps changed")
    uv_name = str(meta.get("uv_map", "")) if "uv" in rec and meta.get("target") == images.TARGET else None
    if uv_name:
        now = uv_hash(ob, _depsgraph(view_layer), uv_name)
        if now != rec["uv"]:
            reasons.append(f"its UV map {uv_name!r} was {'removed or renamed' if not now else 'edited'}")
    if _lamps_changed(scene, meta):
        reasons.append("its Point, Spot or Area lamps moved, changed, came or went")
    return reasons


def _suns_moved(scene, meta):
    """True when the baked sun directions no longer match the scene's split suns and Sun lamps (a lamp turned,
    added or removed; ``relight.SUN_TOLERANCE_DEGREES``' half a degree)."""
    if "sun_directions" not in meta:
        return False
    baked = np.asarray(meta.get("sun_directions", []), dtype=np.float64).reshape(-1, 3)
    now = [np.asarray(d, dtype=np.float64) / max(np.linalg.norm(d), 1e-12) for d, _f in lighting.all_suns(scene)]
    if len(now) != len(baked):
        return True
    return any(float(np.dot(a, b)) < SUN_COS for a, b in zip(baked, now))


def _lamps_changed(scene, meta):
    """True when the scene's local lamps (``lamps.LocalLamp.key``: all but Color and Power) are not the baked
    ones (``meta["lamps"]``)."""
    baked = sorted(str(k) for k in meta.get("lamps", []))
    return baked != sorted(lamp.key for lamp in lamps.local_lamps(scene))


def stale_message(name, reasons):
    """The sentence for a stale bake, or None."""
    if not reasons:
        return None
    return f"'{name}' is out of date ({', '.join(reasons)} since its bake): bake it again"

# SPDX-License-Identifier: GPL-3.0-or-later
"""What a bake depended on, and whether it still holds.

Transfer is baked in world space: moving or turning a baked object, or moving, adding, removing or editing the
vertex count of any mesh that shades it, makes its transfer wrong without changing its vertex count. After each bake
:func:`record` stores on every baked object ``object["prt_baked_with"]``: its world matrix, a signature of the
occluders (every visible mesh's name, world matrix and vertex count) and the scene's lighting hash (it matters for
bakes with split suns, whose directions are baked in). :func:`stale_reasons` compares them with the scene now.

Not covered: deforming modifiers and shape keys of occluders that keep their vertex count, and instances.
"""

import hashlib

import numpy as np

from . import mesh as meshdata
from . import schema

KEY = "prt_baked_with"
VERSION = 1
MATRIX_TOLERANCE = 1e-5


def _matrix(ob):
    return np.array(ob.matrix_world, dtype=np.float64).ravel()


def occluder_signature(view_layer):
    """A hash of every visible mesh's name, world matrix (to 1e-6) and vertex count."""
    h = hashlib.sha1(b"v1")
    for ob in sorted(meshdata.occluder_objects(view_layer), key=lambda o: o.name):
        h.update(ob.name.encode())
        h.update(np.round(_matrix(ob), 6).tobytes())
        h.update(str(len(ob.data.vertices)).encode())
    return h.hexdigest()


def record(scene, view_layer, objects):
    """Store what the bake of ``objects`` depended on (see the module doc) on each of them."""
    occluders = occluder_signature(view_layer)
    for ob in objects:
        ob[KEY] = dict(version=VERSION, matrix=_matrix(ob).tolist(), occluders=occluders,
                       lighting_hash=scene.prt.lighting_hash)


def clear(ob):
    if KEY in ob:
        del ob[KEY]


def _record(ob):
    rec = ob.get(KEY)
    if rec is None or not hasattr(rec, "to_dict"):
        return None
    rec = rec.to_dict()
    try:
        if int(rec.get("version", 0)) != VERSION or len(rec["matrix"]) != 16:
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
    if np.max(np.abs(np.asarray(rec["matrix"], dtype=np.float64) - _matrix(ob))) > MATRIX_TOLERANCE:
        reasons.append("moved")
    else:
        if occluders is None:
            occluders = occluder_signature(view_layer or scene.view_layers[0])
        if rec.get("occluders") != occluders:
            reasons.append("the meshes around it changed")
    if int(meta.get("suns", 0)) and rec.get("lighting_hash") != scene.prt.lighting_hash:
        reasons.append("its split suns changed")
    return reasons


def stale_message(name, reasons):
    """The sentence for a stale bake, or None."""
    if not reasons:
        return None
    return f"'{name}' is out of date ({', '.join(reasons)} since its bake): bake it again"

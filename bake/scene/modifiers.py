# SPDX-License-Identifier: GPL-3.0-or-later
"""Which evaluated vertex stands for each original vertex of an object with modifiers.

Blender keeps an original-index layer on evaluated meshes (what Cycles' vertex bake uses) but Python cannot read it.
The same mapping is found on a temporary copy of the object: its mesh (a copy too; the user's mesh is never changed)
gets two point attributes, the vertex index (INT) and a per-vertex random code (FLOAT2). Modifiers carry point
attributes along: a vertex that *copies* original vertex i (Subdivision Surface's vertex at i's limit position,
Mirror's and Array's copies, Solidify's shells) carries index i and i's code exactly, while a vertex *mixed* from
several originals (a new edge or face point) carries a blend whose code matches no index's code. Each original
vertex is then stored from the first evaluated copy in loop-triangle order, as Cycles' vertex bake does ("first
triangle wins"), so Mirror and Array copies show their original's lighting, as in a Cycles vertex bake.

Objects whose enabled modifiers only deform (the set ``DEFORM_ONLY``) need no copy: rows are the identity. A stack
that leaves some original vertex (used by a face) without an evaluated copy (Remesh, Decimate, Bevel, Weld, a
Geometry Nodes tree that drops the attributes or fails) is refused with :class:`ModifierError`, naming the first
modifier after which the mapping is lost.
"""

import numpy as np

INDEX_ATTR = "prt_map_index"
CODE_ATTR = "prt_map_code"
COPY_PREFIX = "prt_map_copy"
DEFORM_ONLY = frozenset({
    'ARMATURE', 'CAST', 'CORRECTIVE_SMOOTH', 'CURVE', 'DISPLACE', 'HOOK', 'LAPLACIANDEFORM', 'LAPLACIANSMOOTH',
    'LATTICE', 'MESH_CACHE', 'MESH_DEFORM', 'SHRINKWRAP', 'SIMPLE_DEFORM', 'SMOOTH', 'SURFACE_DEFORM', 'WARP',
    'WAVE', 'VOLUME_DISPLACE', 'UV_PROJECT', 'UV_WARP', 'VERTEX_WEIGHT_EDIT', 'VERTEX_WEIGHT_MIX',
    'VERTEX_WEIGHT_PROXIMITY', 'DATA_TRANSFER', 'NORMAL_EDIT', 'WEIGHTED_NORMAL', 'MESH_SEQUENCE_CACHE',
})


class ModifierError(ValueError):
    """An object whose modifiers keep no evaluated copy of some original vertex: the message says what to do."""


def _enabled(obj, depsgraph):
    flag = "show_render" if getattr(depsgraph, "mode", 'VIEWPORT') == 'RENDER' else "show_viewport"
    return flag, [m for m in obj.modifiers if getattr(m, flag)]


def _codes(n):
    """Per-vertex codes (n, 2) float32 in [1, 2): random, so no blend of several matches one vertex's own code."""
    return (np.random.default_rng(0x505254).random((n, 2)) + 1.0).astype(np.float32)


def original_rows(obj, depsgraph, triangles, evaluated_count):
    """(V_original,) int64: the evaluated vertex each original vertex stores (-1 for vertices no face uses).

    ``triangles``: the evaluated mesh's loop-triangle vertex indices (flat); ``evaluated_count``: its vertices.
    Raises :class:`ModifierError` when a modifier loses original vertices."""
    n = len(obj.data.vertices)
    flag, mods = _enabled(obj, depsgraph)
    if evaluated_count == n and all(m.type in DEFORM_ONLY for m in mods):
        return np.arange(n, dtype=np.int64)
    copy = _mapped_copy(obj, depsgraph.scene)
    try:
        depsgraph.update()
        index, ok, count = _read_mapping(copy, depsgraph, n)
        if count != evaluated_count:
            raise ModifierError(f"'{obj.name}': its modifiers give {evaluated_count} vertices once and {count} the "
                                "next time (a random or time-dependent modifier?): make them repeatable, then bake")
        rows = _first_copies(np.asarray(triangles, dtype=np.int64), index, ok, n)
        lost = np.flatnonzero((rows < 0) & _used_vertices(obj.data))
        if lost.size:
            raise ModifierError(_lost_message(obj, copy, depsgraph, flag, mods, lost.size, n))
        return rows
    finally:
        _remove_copy(copy, depsgraph)


def _mapped_copy(obj, scene):
    """A temporary copy of ``obj`` (and of its mesh) with the mapping attributes, linked to the scene."""
    me = obj.data.copy()
    me.name = f"{COPY_PREFIX}_{obj.name}"
    n = len(me.vertices)
    for name in (INDEX_ATTR, CODE_ATTR):
        if me.attributes.get(name) is not None:
            me.attributes.remove(me.attributes[name])
    me.attributes.new(INDEX_ATTR, 'INT', 'POINT')
    me.attributes[INDEX_ATTR].data.foreach_set("value", np.arange(n, dtype=np.int32))
    me.attributes.new(CODE_ATTR, 'FLOAT2', 'POINT')
    me.attributes[CODE_ATTR].data.foreach_set("vector", _codes(n).ravel())
    copy = obj.copy()
    copy.name = f"{COPY_PREFIX}_{obj.name}"
    copy.data = me
    scene.collection.objects.link(copy)
    return copy


def _remove_copy(copy, depsgraph):
    import bpy
    me = copy.data
    key_name = me.shape_keys.name if me.shape_keys is not None else None
    bpy.data.objects.remove(copy, do_unlink=True)
    bpy.data.meshes.remove(me)
    key = bpy.data.shape_keys.get(key_name) if key_name else None    # the copied shape keys go with the mesh
    if key is not None and key.users == 0:
        bpy.data.shape_keys.remove(key)
    depsgraph.update()


def _read_mapping(copy, depsgraph, n):
    """(index (Ve,) int64, is-a-copy (Ve,) bool, Ve) of the evaluated copy; ok is all False when a modifier dropped
    the attributes."""
    ob_eval = copy.evaluated_get(depsgraph)
    me = ob_eval.to_mesh()
    try:
        ve = len(me.vertices)
        ia, ca = me.attributes.get(INDEX_ATTR), me.attributes.get(CODE_ATTR)
        if ia is None or ca is None or ia.domain != 'POINT' or ca.domain != 'POINT' or ia.data_type != 'INT' \
                or ca.data_type != 'FLOAT2':
            return np.full(ve, -1, np.int64), np.zeros(ve, bool), ve
        index = np.empty(ve, np.int32)
        ia.data.foreach_get("value", index)
        code = np.empty(ve * 2, np.float32)
        ca.data.foreach_get("vector", code)
    finally:
        ob_eval.to_mesh_clear()
    index = index.astype(np.int64)
    inside = (index >= 0) & (index < n)
    ok = inside & np.all(code.reshape(ve, 2) == _codes(n)[np.where(inside, index, 0)], axis=1)
    return index, ok, ve


def _first_copies(triangles, index, ok, n):
    """Per original vertex the first evaluated copy in loop-triangle order (-1: none)."""
    corners = triangles[ok[triangles]] if len(triangles) else np.zeros(0, np.int64)
    rows = np.full(n, -1, np.int64)
    ids, first = np.unique(index[corners], return_index=True)
    rows[ids] = corners[first]
    return rows


def _used_vertices(me):
    loops = np.empty(len(me.loops), np.int32)
    me.loops.foreach_get("vertex_index", loops)
    used = np.zeros(len(me.vertices), bool)
    used[loops] = True
    return used


def _lost_message(obj, copy, depsgraph, flag, mods, lost, n):
    """The error for a stack that loses vertices, naming the first modifier after which some are lost (found by
    enabling the copy's modifiers one at a time)."""
    culprit = mods[-1] if mods else None
    enabled = [m.name for m in mods]
    copy_mods = [m for m in copy.modifiers if m.name in enabled]
    used = _used_vertices(obj.data)
    for k in range(len(copy_mods)):
        for j, m in enumerate(copy_mods):
            setattr(m, flag, j <= k)
        depsgraph.update()
        index, ok, _ = _read_mapping(copy, depsgraph, len(obj.data.vertices))
        have = np.zeros(len(used), bool)
        have[index[ok]] = True
        if (used & ~have).any():
            culprit = mods[k]
            break
    what = f"its {culprit.type.replace('_', ' ').title()} modifier '{culprit.name}'" if culprit else "its modifiers"
    return (f"'{obj.name}': {what} keeps no evaluated copy of {lost} of its {n} vertices, so a vertex bake cannot "
            "store their transfer: apply the modifier (Object > Apply), disable it, or bake this object to a "
            "light-map texture instead of vertices")

# SPDX-License-Identifier: GPL-3.0-or-later
"""A light-map UV map made after an object's modifiers: the Geometry Nodes modifier ``NAME`` ("PRT UV").

A UV map made on the original mesh does not survive modifiers that add faces: Solidify's rim gets zero-area UVs,
its inner shell and Mirror's copies overlap the faces they copy, realized instances stack. For an object with such
a modifier (:func:`needed`: an enabled modifier that is not deform-only, ``modifiers.DEFORM_ONLY``), ``bake.scene.uvmaps``
has this module make the map on the evaluated mesh instead, in two steps:

1. Unwrap: a Geometry Nodes modifier at the end of the object's stack, node group ``UNWRAP_GROUP`` (built for the
   occasion, removed after), unwraps the evaluated mesh with the UV Unwrap node (Angle Based), seams where the
   faces' dominant axes differ (the six charts of a box projection: none closes on itself), packs the islands into
   the 0-1 square with Pack UV Islands (rotation on, margin ``uvmaps``' padding over the resolution) and stores the
   result as a 2D vector on the face corners under ``NAME``.
2. Keep: the UVs read back are written into a helper mesh (``HELPER_PREFIX`` + the object's name: one loose vertex
   per face corner at (u, v, 0); its object is linked to no scene, only the modifier uses it), and the modifier
   switches to the shared node group ``GROUP``, which stores each corner's UV from the helper (Object Info > Sample
   Index by corner index). So the unwrap runs once per bake, not at every evaluation of the object: on Spot with
   Subdivision Surface (2) and Solidify (281k triangles) each evaluation took 11.9 s with the live unwrap against
   0.2 s without it.

Blender's renderers and the bake read ``NAME`` as a UV map of the evaluated mesh. The object's own UV maps, and
which one is active and render-active, are untouched. The map is made again only when the evaluated mesh changed
(the helper mesh's ``KEY`` holds a hash of it, and the margin); an edit of the mesh meanwhile makes the bake out of
date (``bake.shading.stale``), and the next bake a new map. :func:`remove` takes the modifier and the helper away. Node
idnames and inputs are the same on Blender 4.2 and 5.0 except the unwrap method: a property in 4.2, a menu socket in
5.0 (:func:`_angle_based`).

Why no seams at sharp edges too: they cut slits into charts, which the unwrap then folds over themselves. Measured
on a mirrored half Suzanne (128 and 512 texels, islands 6 texels apart): edges over 45 degrees as seams cover 17.4%
and 39.7% of the square with 3 and 71 texels on overlapping triangles, over 30 degrees 11.6% / 35.1% and 15 / 601;
the dominant axes alone 21.9% / 40.4% and 2 / 45. Why not Smart UV Project on the evaluated mesh: an operator edits
the original mesh only; a modifier is the only place a map of the evaluated mesh can live.
"""

import numpy as np

from ..schema import LIGHT_MAP_UV as NAME
from .modifiers import DEFORM_ONLY

GROUP = NAME                      # the node group that keeps the map (shared by every object's modifier)
UNWRAP_GROUP = NAME + " unwrap"   # the node group that makes it (only while it does)
HELPER_PREFIX = NAME + " "        # the helper mesh and object holding an object's map
VERSION_KEY = "prt_uv_nodes"      # on the node groups: the layout version they were built with
VERSION = 2
ROLE_KEY = "prt_uv_role"          # on the node groups: 'KEEP' (GROUP) or 'UNWRAP' (UNWRAP_GROUP)
KEY = "prt_uv"                    # on the helper mesh: {hash, margin} of the map it holds
MARGIN = "Margin"                 # the unwrap group's input: the islands' margin (UV units)
SOURCE = "UVs"                    # the keeping group's input: the helper object
SAME_AXIS = 0.999                 # an edge between faces whose one-hot axes average shorter than this is a seam


def needed(obj):
    """True when an enabled modifier of ``obj`` (other than this one) may add or remove faces, so a UV map made on
    its original mesh may not hold a light map after them."""
    return any(m.type not in DEFORM_ONLY and not _ours(m) and (m.show_viewport or m.show_render)
               for m in obj.modifiers)


def has_modifier(obj):
    """True when ``obj`` carries the modifier that makes its light-map UV map."""
    return any(_ours(m) for m in obj.modifiers)


def ensure(obj, margin, mesh_hash):
    """Give ``obj`` the modifier as the last of its stack, holding a map of its evaluated mesh with islands
    ``margin`` apart (UV units, as Blender's packer takes it): the one made before while the evaluated mesh is the
    same (``mesh_hash`` of it) and its margin as wide, else a new one. Returns the UV map's name."""
    import bpy
    md = _modifier(obj)
    depsgraph = bpy.context.evaluated_depsgraph_get()
    depsgraph.update()
    h = mesh_hash(obj.evaluated_get(depsgraph).data)
    helper = _helper(md)
    rec = helper.data.get(KEY) if helper is not None else None
    if rec is not None and rec.get("hash") == h and float(rec.get("margin", 0.0)) >= margin - 1e-12:
        return NAME
    uv = _unwrapped(obj, md, margin, depsgraph)
    helper = _keep(obj, md, helper, uv)
    helper.data[KEY] = dict(hash=h, margin=float(margin))
    obj.update_tag()
    return NAME


def remove(obj):
    """Remove the modifier and its helper from ``obj`` (and the node group once nothing uses it); True when there
    was one."""
    import bpy
    mods = [m for m in obj.modifiers if _ours(m)]
    for m in mods:
        helper = _helper(m)
        obj.modifiers.remove(m)
        if helper is not None and helper.users == 0:
            me = helper.data
            bpy.data.objects.remove(helper)
            if me.users == 0:
                bpy.data.meshes.remove(me)
    for group in [g for g in bpy.data.node_groups if g.get(VERSION_KEY) is not None and g.users == 0]:
        bpy.data.node_groups.remove(group)
    return bool(mods)


def _ours(m):
    return m.type == 'NODES' and m.node_group is not None and m.node_group.get(VERSION_KEY) is not None


def _modifier(obj):
    """The object's modifier (made if missing), last of its stack, enabled."""
    md = next((m for m in obj.modifiers if _ours(m)), None)
    if md is None:
        md = obj.modifiers.new(NAME, 'NODES')
    keep = _group('KEEP')
    if md.node_group is not keep:                     # new, or a group of an older version
        md.node_group = keep
    index = list(obj.modifiers).index(md)
    if index != len(obj.modifiers) - 1:
        obj.modifiers.move(index, len(obj.modifiers) - 1)
    md.show_viewport = md.show_render = True
    return md


def _helper(md):
    """The helper object the modifier reads its map from, or None."""
    if md.node_group is None or md.node_group.get(ROLE_KEY) != 'KEEP' or md.node_group.get(VERSION_KEY) != VERSION:
        return None
    helper = md.get(_input_key(md.node_group, SOURCE))
    return helper if helper is not None and getattr(helper, "type", None) == 'MESH' else None


def _unwrapped(obj, md, margin, depsgraph):
    """(L, 2) float32: the evaluated mesh's corners unwrapped by the unwrap group (the modifier runs it once)."""
    import bpy
    keep = md.node_group
    md.node_group = _group('UNWRAP')
    try:
        md[_input_key(md.node_group, MARGIN)] = float(margin)
        obj.update_tag()
        depsgraph.update()
        me = obj.evaluated_get(depsgraph).data
        layer = me.uv_layers.get(NAME)
        if layer is None:
            raise RuntimeError("the unwrap made no UV map")
        uv = np.empty(2 * len(me.loops), dtype=np.float32)
        layer.data.foreach_get("uv", uv)
    finally:
        unwrap, md.node_group = md.node_group, keep
        if unwrap.users == 0:
            bpy.data.node_groups.remove(unwrap)
    return uv.reshape(-1, 2)


def _keep(obj, md, helper, uv):
    """Write ``uv`` (L, 2) into the helper mesh (made if missing) and point the modifier at it; the helper."""
    import bpy
    me = bpy.data.meshes.new(HELPER_PREFIX + obj.name)
    me.vertices.add(len(uv))
    me.vertices.foreach_set("co", np.c_[uv, np.zeros(len(uv), np.float32)].astype(np.float32).ravel())
    me.update()
    if helper is None:
        helper = bpy.data.objects.new(HELPER_PREFIX + obj.name, me)
    else:
        old = helper.data
        helper.data = me
        if old.users == 0:
            bpy.data.meshes.remove(old)
    md[_input_key(md.node_group, SOURCE)] = helper
    return helper


def _input_key(group, name):
    item = next(i for i in group.interface.items_tree if i.item_type == 'SOCKET' and i.in_out == 'INPUT'
                and i.name == name)
    return item.identifier


def _group(role):
    """The node group of ``role`` ('KEEP' or 'UNWRAP'), built now unless one of this version exists (found by its
    custom properties: a user's group of the same name is left alone)."""
    import bpy
    for group in bpy.data.node_groups:
        if group.get(ROLE_KEY) == role and group.get(VERSION_KEY) == VERSION and group.bl_idname == 'GeometryNodeTree':
            return group
    group = bpy.data.node_groups.new(GROUP if role == 'KEEP' else UNWRAP_GROUP, 'GeometryNodeTree')
    (_build_keep if role == 'KEEP' else _build_unwrap)(group)
    group[VERSION_KEY], group[ROLE_KEY] = VERSION, role
    return group


def _store(group, value):
    """Group Input -> Store Named Attribute (FLOAT2, CORNER, ``NAME``) <- ``value`` -> Group Output."""
    N, L = group.nodes, group.links
    gi, go = N.new('NodeGroupInput'), N.new('NodeGroupOutput')
    gi.location, go.location = (-1400, 0), (400, 0)
    store = N.new('GeometryNodeStoreNamedAttribute')
    store.location = (100, 0)
    store.data_type, store.domain = 'FLOAT2', 'CORNER'
    store.inputs["Name"].default_value = NAME
    L.new(gi.outputs["Geometry"], store.inputs["Geometry"])
    L.new(value, store.inputs["Value"])
    L.new(store.outputs["Geometry"], go.inputs[0])
    return gi


def _sockets(group, extra):
    face = group.interface
    face.new_socket("Geometry", in_out='INPUT', socket_type='NodeSocketGeometry')
    face.new_socket(extra[0], in_out='INPUT', socket_type=extra[1])
    face.new_socket("Geometry", in_out='OUTPUT', socket_type='NodeSocketGeometry')


def _build_keep(group):
    """Store each corner's UV from the helper: Object Info (``SOURCE``) > Sample Index (points, by corner index)."""
    _sockets(group, (SOURCE, 'NodeSocketObject'))
    N, L = group.nodes, group.links
    info = N.new('GeometryNodeObjectInfo')
    info.transform_space = 'ORIGINAL'
    sample = N.new('GeometryNodeSampleIndex')
    sample.data_type, sample.domain = 'FLOAT_VECTOR', 'POINT'
    L.new(info.outputs["Geometry"], sample.inputs["Geometry"])
    L.new(N.new('GeometryNodeInputPosition').outputs[0], sample.inputs["Value"])
    L.new(N.new('GeometryNodeInputIndex').outputs[0], sample.inputs["Index"])
    gi = _store(group, sample.outputs[0])
    L.new(gi.outputs[SOURCE], info.inputs["Object"])


def _build_unwrap(group):
    """Store the UV Unwrap (seams: :func:`_seams`) of the evaluated mesh, packed by Pack UV Islands."""
    _sockets(group, (MARGIN, 'NodeSocketFloat'))
    N, L = group.nodes, group.links
    unwrap = N.new('GeometryNodeUVUnwrap')
    unwrap.location = (-400, -200)
    L.new(_seams(group), unwrap.inputs["Seam"])
    unwrap.inputs["Margin"].default_value = 0.0
    _angle_based(unwrap)
    pack = N.new('GeometryNodeUVPackIslands')
    pack.location = (-200, -200)
    L.new(unwrap.outputs["UV"], pack.inputs["UV"])
    pack.inputs["Rotate"].default_value = True
    gi = _store(group, pack.outputs["UV"])
    L.new(gi.outputs[MARGIN], pack.inputs["Margin"])


def _angle_based(unwrap):
    """Angle Based unwrapping: the ``method`` property in Blender 4.2, the "Method" menu input in 5.0."""
    if "Method" in unwrap.inputs:
        unwrap.inputs["Method"].default_value = 'Angle Based'
    else:
        unwrap.method = 'ANGLE_BASED'


def _seams(group):
    """The Seam field (edges): the adjacent faces' dominant axes differ (their one-hot axes, evaluated per face and
    read per edge as the faces' mean, average shorter than ``SAME_AXIS``)."""
    N, L = group.nodes, group.links
    normal = N.new('GeometryNodeInputNormal')
    axis = _dominant_axis(group, normal.outputs["Normal"])
    on_faces = N.new('GeometryNodeFieldOnDomain')
    on_faces.domain, on_faces.data_type = 'FACE', 'FLOAT_VECTOR'
    L.new(axis, on_faces.inputs[0])
    length = _math(group, 'ShaderNodeVectorMath', 'LENGTH', on_faces.outputs[0])
    return _compare(group, 'LESS_THAN', length.outputs["Value"], SAME_AXIS)


def _dominant_axis(group, normal):
    """The face normal's dominant axis as a signed unit vector (+-X, +-Y or +-Z; ties to X, then Y)."""
    N, L = group.nodes, group.links
    signed = N.new('ShaderNodeSeparateXYZ')
    L.new(normal, signed.inputs[0])
    size = N.new('ShaderNodeSeparateXYZ')
    L.new(_math(group, 'ShaderNodeVectorMath', 'ABSOLUTE', normal).outputs[0], size.inputs[0])
    x, y, z = size.outputs
    is_x = _boolean(group, 'AND', _compare(group, 'GREATER_EQUAL', x, y), _compare(group, 'GREATER_EQUAL', x, z))
    is_y = _boolean(group, 'AND', _boolean(group, 'NOT', is_x), _compare(group, 'GREATER_EQUAL', y, z))
    is_z = _boolean(group, 'NOR', is_x, is_y)
    out = N.new('ShaderNodeCombineXYZ')
    for k, flag in enumerate((is_x, is_y, is_z)):
        sign = _math(group, 'ShaderNodeMath', 'SIGN', signed.outputs[k])
        L.new(_math(group, 'ShaderNodeMath', 'MULTIPLY', sign.outputs[0], flag).outputs[0], out.inputs[k])
    return out.outputs[0]


def _math(group, idname, operation, a, b=None):
    node = group.nodes.new(idname)
    node.operation = operation
    group.links.new(a, node.inputs[0])
    if b is not None:
        group.links.new(b, node.inputs[1])
    return node


def _compare(group, operation, a, b):
    """A float comparison's output: ``a`` op ``b`` (``b`` a socket or a number)."""
    node = group.nodes.new('FunctionNodeCompare')
    node.data_type, node.operation = 'FLOAT', operation
    group.links.new(a, node.inputs[0])
    if isinstance(b, (int, float)):
        node.inputs[1].default_value = b
    else:
        group.links.new(b, node.inputs[1])
    return node.outputs[0]


def _boolean(group, operation, a, b=None):
    node = group.nodes.new('FunctionNodeBooleanMath')
    node.operation = operation
    group.links.new(a, node.inputs[0])
    if b is not None:
        group.links.new(b, node.inputs[1])
    return node.outputs[0]

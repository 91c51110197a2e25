# SPDX-License-Identifier: GPL-3.0-or-later
"""A light-map UV map made after an object's modifiers: the Geometry Nodes modifier ``NAME`` ("PRT UV").

A UV map made on the original mesh does not survive modifiers that add faces: Solidify's rim gets zero-area UVs,
its inner shell and Mirror's copies overlap the faces they copy, realized instances stack. For an object with such
a modifier (:func:`needed`: an enabled modifier that is not deform-only, ``modifiers.DEFORM_ONLY``), ``bake.uvmaps``
appends this modifier at the end of its stack instead. Its node group (``GROUP``, built once per file and shared)
unwraps the evaluated mesh with the UV Unwrap node (Angle Based), seams where the faces' dominant axes differ
(the six charts of a box projection: none closes on itself), packs the islands into the 0-1 square with Pack UV
Islands (rotation on, margin the modifier's "Margin" input, ``uvmaps``' padding over the resolution) and stores the result as a 2D vector on the face corners under ``NAME``, which
Blender's renderers and the bake read as a UV map of the evaluated mesh. The object's own UV maps, and which one is
active and render-active, are untouched; the modifier is evaluated with the object like any other (the map follows
edits; re-bakes reuse it), and :func:`remove` takes it away. Node idnames and inputs are the same on Blender 4.2 and
5.0 except the unwrap method: a property in 4.2, a menu socket in 5.0 (:func:`_angle_based`).

Why no seams at sharp edges too: they cut slits into charts, which the unwrap then folds over themselves. Measured
on a mirrored half Suzanne (128 and 512 texels, islands 6 texels apart): edges over 45 degrees as seams cover 17.4%
and 39.7% of the square with 3 and 71 texels on overlapping triangles, over 30 degrees 11.6% / 35.1% and 15 / 601;
the dominant axes alone 21.9% / 40.4% and 2 / 45 (Smart UV Project on the same evaluated mesh: 46.5% at 512, none).
Why not Smart UV Project on the evaluated mesh: Blender makes no UV map that way (an operator edits the original
mesh only); a modifier is the only place a map of the evaluated mesh can live.
"""

from .modifiers import DEFORM_ONLY
from .schema import LIGHT_MAP_UV as NAME

GROUP = NAME                      # the node group's name (shared by every object's modifier)
VERSION_KEY = "prt_uv_nodes"      # on the node group: the layout version it was built with
VERSION = 1
MARGIN = "Margin"                 # the group's input: the islands' margin (UV units)
SAME_AXIS = 0.999                 # an edge between faces whose one-hot axes average shorter than this is a seam


def needed(obj):
    """True when an enabled modifier of ``obj`` (other than this one) may add or remove faces, so a UV map made on
    its original mesh may not hold a light map after them."""
    return any(m.type not in DEFORM_ONLY and not _ours(m) and (m.show_viewport or m.show_render)
               for m in obj.modifiers)


def has_modifier(obj):
    """True when ``obj`` carries the modifier that makes its light-map UV map."""
    return any(_ours(m) for m in obj.modifiers)


def ensure(obj, margin):
    """Give ``obj`` the modifier (made, or reused) as the last of its stack, islands ``margin`` apart (UV units, as
    Blender's packer takes it); returns the UV map's name."""
    group = _group()
    md = next((m for m in obj.modifiers if _ours(m)), None)
    if md is None:
        md = obj.modifiers.new(NAME, 'NODES')
        md.node_group = group
    elif md.node_group is not group:
        md.node_group = group
    index = list(obj.modifiers).index(md)
    if index != len(obj.modifiers) - 1:
        obj.modifiers.move(index, len(obj.modifiers) - 1)
    key = _input_key(group, MARGIN)
    if abs(float(md[key]) - margin) > 1e-9:
        md[key] = float(margin)
    md.show_viewport = md.show_render = True
    obj.update_tag()
    return NAME


def remove(obj):
    """Remove the modifier from ``obj`` (and the node group once nothing uses it); True when there was one."""
    import bpy
    mods = [m for m in obj.modifiers if _ours(m)]
    for m in mods:
        obj.modifiers.remove(m)
    group = bpy.data.node_groups.get(GROUP)
    if group is not None and group.get(VERSION_KEY) and group.users == 0:
        bpy.data.node_groups.remove(group)
    return bool(mods)


def _ours(m):
    return m.type == 'NODES' and m.node_group is not None and m.node_group.get(VERSION_KEY) is not None


def _input_key(group, name):
    item = next(i for i in group.interface.items_tree if i.item_type == 'SOCKET' and i.in_out == 'INPUT'
                and i.name == name)
    return item.identifier


def _group():
    """The shared node group, built now unless one of this version exists."""
    import bpy
    group = bpy.data.node_groups.get(GROUP)
    if group is not None and group.bl_idname == 'GeometryNodeTree' and group.get(VERSION_KEY) == VERSION:
        return group
    group = bpy.data.node_groups.new(GROUP, 'GeometryNodeTree')
    _build(group)
    group[VERSION_KEY] = VERSION
    return group


def _build(group):
    """Group Input -> Store Named Attribute (FLOAT2, CORNER, ``NAME``) <- Pack UV Islands <- UV Unwrap (seams)."""
    face = group.interface
    face.new_socket("Geometry", in_out='INPUT', socket_type='NodeSocketGeometry')
    margin = face.new_socket(MARGIN, in_out='INPUT', socket_type='NodeSocketFloat')
    margin.default_value, margin.min_value, margin.max_value = 0.01, 0.0, 1.0
    face.new_socket("Geometry", in_out='OUTPUT', socket_type='NodeSocketGeometry')
    N, L = group.nodes, group.links
    gi, go = N.new('NodeGroupInput'), N.new('NodeGroupOutput')
    gi.location, go.location = (-1400, 0), (400, 0)
    unwrap = N.new('GeometryNodeUVUnwrap')
    unwrap.location = (-400, -200)
    L.new(_seams(group), unwrap.inputs["Seam"])
    unwrap.inputs["Margin"].default_value = 0.0
    _angle_based(unwrap)
    pack = N.new('GeometryNodeUVPackIslands')
    pack.location = (-200, -200)
    L.new(unwrap.outputs["UV"], pack.inputs["UV"])
    L.new(gi.outputs[MARGIN], pack.inputs["Margin"])
    pack.inputs["Rotate"].default_value = True
    store = N.new('GeometryNodeStoreNamedAttribute')
    store.location = (100, 0)
    store.data_type, store.domain = 'FLOAT2', 'CORNER'
    store.inputs["Name"].default_value = NAME
    L.new(gi.outputs["Geometry"], store.inputs["Geometry"])
    L.new(pack.outputs["UV"], store.inputs["Value"])
    L.new(store.outputs["Geometry"], go.inputs[0])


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

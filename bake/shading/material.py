# SPDX-License-Identifier: GPL-3.0-or-later
"""Materials that reconstruct PRT shading per vertex, in Eevee and Cycles.

For a baked mesh (``bake.transfer.engine`` layout ``flat4-v1``) and each of its materials M, :func:`setup` makes (or reuses)
a PRT copy of M whose surface is

    Emission(albedo * (max(transfer . L, 0) + emitted) + own emission)

where L is the shared "PRT Lighting" group (one Vector per SH coefficient, XYZ = RGB), transfer is read from the
``prt_t<j>`` color attributes by a shared group "PRT Transfer o<n> <scalar|rgb>", and albedo is whatever fed the
Principled BSDF's Base Color in M (a texture stays a texture). ``emitted`` is the baked emitted lighting of an
interreflected bake of a scene where something emits (constant: not scaled by the environment's Strength), and
``own emission`` M's own Emission Color x Strength (``materials.surface_emission``), so an emitter still glows. The original material is never modified: the PRT copy
keeps a reference to it (``copy["prt_original"]``) and :func:`remove` puts the originals back.

PRT copies are keyed by (original, order, channels), so a material shared by several objects baked with the same
settings gets one shared PRT copy, and re-running setup is idempotent.
"""

import bpy

from .. import schema
from ..errors import ShadingError
from ..scene import materials
from ..lighting import lighting, nodes
from ..store import images, vertex_store
from . import glossy as glossy_part, relight, treebuild

ORIGINAL_KEY = schema.MATERIAL_ORIGINAL_KEY
LAYOUT_KEY = schema.MATERIAL_LAYOUT_KEY
FRAME_NAME = "PRT Shading"
DEFAULT_ALBEDO = (*materials.DEFAULT_ALBEDO, 1.0)   # objects without a material


# ----------------------------------------------------------------------------------------------------------------
# The transfer group: attributes . lighting

def transfer_group_name(order, channels, suns=0, emission=False):
    return f"PRT Transfer o{order} {'rgb' if channels == 3 else 'scalar'}" + (f" sun{suns}" if suns else "") + \
        (" emit" if emission else "")


def _layout(order, channels, suns=0, emission=False):
    return f"{order}:{channels}" + (f":s{suns}" if suns else "") + (":e" if emission else "")


def _meta_layout(meta):
    """(order, channels, suns, emission) of a bake's metadata."""
    return (int(meta["order"]), int(meta["channels"]), int(meta.get("suns", 0)),
            bool(int(meta.get("emission", 0))))


def _new_group(name):
    group = bpy.data.node_groups.new(name, 'ShaderNodeTree')
    group.interface.new_socket("Albedo", in_out='INPUT', socket_type='NodeSocketColor')
    group.interface.new_socket("Color", in_out='OUTPUT', socket_type='NodeSocketColor')
    group.interface.new_socket("Lighting", in_out='OUTPUT', socket_type='NodeSocketVector')
    for item in group.interface.items_tree:
        if item.name == "Albedo":
            item.default_value = (1.0, 1.0, 1.0, 1.0)
            item.description = "Surface albedo (what fed the Principled BSDF's Base Color)"
        elif item.name == "Color":
            item.description = "albedo * max(lighting, 0): the shaded color"
        elif item.name == "Lighting":
            item.description = "(1/pi) int L V cos (+ bounces) reconstructed from SH: a Cycles Diffuse bake without Color"
    return group


def _framed(group, name, label, location):
    frame = group.nodes.new('NodeFrame')
    frame.name = name
    frame.label = label
    frame.location = location
    return frame


def ensure_transfer_group(order, channels, suns=0, emission=False):
    """The node group computing lighting = transfer . L (+ the baked emitted lighting) from the attributes, for
    this order, channel count, split suns and emission."""
    name = transfer_group_name(order, channels, suns, emission)
    group = nodes.current_group(name, LAYOUT_KEY, vertex_store.LAYOUT)
    if group is not None:
        return group
    group = build_transfer_group(name, order, channels, suns, _attribute_values, emission)
    group[LAYOUT_KEY] = vertex_store.LAYOUT
    return group


def _attribute_values(group, count):
    """One scalar socket per flat transfer value k = 4j + c, read from the ``prt_t<j>`` attributes."""
    N = group.nodes
    f_attr = _framed(group, "Transfer", f"Transfer attributes ({vertex_store.PREFIX}0..{count - 1})", (-600, 200))
    flat = []
    for j in range(count):
        a = N.new('ShaderNodeAttribute')
        a.attribute_type = 'GEOMETRY'
        a.attribute_name = f"{vertex_store.PREFIX}{j}"
        a.label = a.attribute_name
        a.parent = f_attr
        a.location = (-600, -220 * j)
        flat.extend(_four_values(group, f_attr, a.outputs["Vector"], a.outputs["Alpha"], (-400, -220 * j)))
    return flat


def _four_values(group, frame, rgb, alpha, location):
    """The four scalar sockets (R, G, B, A) of an RGBA chunk: a Separate XYZ of ``rgb`` (signed values kept), then
    ``alpha``."""
    sep = _node(group, 'ShaderNodeSeparateXYZ', location, parent=frame, hide=False)
    group.links.new(rgb, sep.inputs[0])
    return [sep.outputs[0], sep.outputs[1], sep.outputs[2], alpha]


def build_transfer_group(name, order, channels, suns, values, emission=False, glossy=0, gradients=0,
                         gradient_values=schema.SUN_GRADIENT_VALUES):
    """A new node group ``name`` computing albedo * (max(transfer . L, 0) + emitted) from the flat transfer sockets
    that ``values(group, count)`` makes inside it (``count`` RGBA chunks, four values each; ``emitted``: the baked
    emitted lighting after the suns' values, with ``emission``); ``values.edges(group)``, when the builder has it,
    makes the suns' edge corrections (a light map's sun edges, ``bake.transfer.sunedges``). The stages: the shared lighting
    node, the dot products (:func:`_scalar_dot` / :func:`_rgb_dot`), the split suns (:func:`_add_suns`), the
    emitted lighting (:func:`_emitted`), the output (:func:`_output`). ``glossy`` > 0 also outputs what the glossy
    part reads (:func:`_glossy_outputs`: the transfer's first ``glossy`` bands and each sun's transfer, and with
    ``gradients`` the first that many suns' gradients, ``bake.transfer.sungrad``, stored after the suns' values,
    ``gradient_values`` per sun)."""
    group = _new_group(name)
    light = nodes.ensure_lighting_group(order * order)
    gin = group.nodes.new('NodeGroupInput')
    gout = group.nodes.new('NodeGroupOutput')
    lnode = group.nodes.new('ShaderNodeGroup')
    lnode.node_tree = light
    lnode.label = "SH Lighting (shared)"
    lnode.location = (-900, 0)
    if suns:
        nodes.ensure_sun_outputs(light, suns)
    frame = _framed(group, "Dot", "transfer . lighting", (-200, 200))
    flat = values(group, vertex_store.eevee_attribute_count(order, channels, suns, emission))
    means = _channel_means(group, flat, channels, order * order, glossy)
    dot = _scalar_dot if channels == 1 else _rgb_dot
    lighting_out = dot(group, frame, lnode, flat, order * order)
    edges = getattr(values, "edges", None)
    sun_transfer = []
    lighting_out = _add_suns(group, lnode, flat, lighting_out, channels, order * order, suns,
                             edges(group) if edges is not None and suns else None, sun_transfer)
    emitted = _emitted(group, flat, channels * (order * order + suns)) if emission else None
    _output(group, gin, gout, lighting_out, emitted)
    if glossy:
        _glossy_outputs(group, gout, means, channels, sun_transfer)
        _gradient_outputs(group, gout, flat, channels * (order * order + suns), gradients, gradient_values)
    treebuild.place(group)
    return group


def _channel_means(group, flat, channels, n2, order_o):
    """The channel means of the transfer's coefficients i < ``order_o``**2 (what a glossy part's specular
    occlusion reads). Made before the dot product, so that Cycles compiles them right after the first tiles' lookups
    (Cycles compiles ready nodes in the order they were made): made after it, those tiles' values waited on the SVM
    stack through the whole dot product, and an order-8 RGB light map with any glossy part ran out of it on Blender
    4.2.23 (measured)."""
    L = group.links
    out = []
    for i in range(order_o * order_o):
        sockets = [flat[c * n2 + i] for c in range(channels)]
        if channels == 1:
            out.append(sockets[0])
            continue
        y = -600 - 40 * i
        a = _node(group, 'ShaderNodeMath', (1100, y), 'ADD')
        b = _node(group, 'ShaderNodeMath', (1200, y), 'ADD')
        c = _node(group, 'ShaderNodeMath', (1300, y), 'MULTIPLY')
        L.new(sockets[0], a.inputs[0])
        L.new(sockets[1], a.inputs[1])
        L.new(a.outputs[0], b.inputs[0])
        L.new(sockets[2], b.inputs[1])
        L.new(b.outputs[0], c.inputs[0])
        c.inputs[1].default_value = 1.0 / 3.0
        out.append(c.outputs[0])
    return out


def _gradient_outputs(group, gout, flat, first, count, per):
    """Outputs of the first ``count`` light columns' gradients (``bake.transfer.sungrad``: ``per`` flat values per
    column from ``first`` on): "Sun<s> Gradient" (the tangential part, a vector), "Sun<s> Gradient N" and, with the
    quadratic part, "Sun<s> Gradient Q" (Q_xx, Q_yy, Q_xy) and "Sun<s> Gradient QB" (Q_xz, Q_yz, 0)."""
    def vector(label, sockets, y):
        vec = _node(group, 'ShaderNodeCombineXYZ', (1100, y))
        vec.label = label
        for c, sock in enumerate(sockets):
            group.links.new(sock, vec.inputs[c])
        return vec.outputs[0]

    def output(name, kind, sock):
        group.interface.new_socket(name, in_out='OUTPUT', socket_type=kind)
        group.links.new(sock, gout.inputs[name])

    for s in range(count):
        k, name = first + per * s, glossy_part.gradient_output(s)
        output(name, 'NodeSocketVector',
               vector(f"sun {s} gradient", [flat[k + i] for i in range(3)], -1200 - 180 * s))
        output(name + " N", 'NodeSocketFloat', flat[k + 3])
        if per >= schema.SUN_GRADIENT_VALUES:
            output(name + " Q", 'NodeSocketVector',
                   vector(f"sun {s} quadratic", [flat[k + i] for i in range(4, 7)], -1260 - 180 * s))
            output(name + " QB", 'NodeSocketVector',
                   vector(f"sun {s} quadratic", [flat[k + i] for i in range(7, 9)], -1320 - 180 * s))


def _glossy_outputs(group, gout, means, channels, sun_transfer):
    """Outputs for the glossy part of a light map's material (``bake.glossy`` reads vertex bakes' attributes, a
    light map's values only inside its group): the channel means ``means`` (:func:`_channel_means`) and each sun's
    transfer's."""
    L = group.links
    for i, mean in enumerate(means):
        group.interface.new_socket(glossy_part.value_output(i), in_out='OUTPUT', socket_type='NodeSocketFloat')
        L.new(mean, gout.inputs[glossy_part.value_output(i)])
    for s, vis in enumerate(sun_transfer):
        group.interface.new_socket(glossy_part.sun_output(s), in_out='OUTPUT', socket_type='NodeSocketFloat')
        if channels == 3:
            dot = _node(group, 'ShaderNodeVectorMath', (1100, -300 - 60 * s), 'DOT_PRODUCT')
            L.new(vis, dot.inputs[0])
            dot.inputs[1].default_value = (1.0 / 3.0,) * 3
            vis = dot.outputs["Value"]
        L.new(vis, gout.inputs[glossy_part.sun_output(s)])


def _node(group, idname, location, operation=None, parent=None, hide=True):
    """A new (hidden) node of ``group`` at ``location``, with its ``operation`` and frame when given
    (``treebuild.node``: the group's builder places it)."""
    return treebuild.node(group, idname, location, operation, parent, hide)


def _scalar_dot(group, frame, lnode, flat, n2):
    """Scalar transfer: sum_i flat[i] * L_i (Vector Math SCALE, summed by :func:`_sum`); returns the RGB lighting
    socket."""
    L = group.links
    terms = []
    for i in range(n2):
        sc = _node(group, 'ShaderNodeVectorMath', (-200, -40 * i), 'SCALE', frame)
        L.new(lnode.outputs[f"L{i}"], sc.inputs[0])
        L.new(flat[i], sc.inputs["Scale"])
        terms.append(sc.outputs[0])
    return _sum(group, frame, terms)


def _rgb_dot(group, frame, lnode, flat, n2):
    """RGB transfer (channel-major): channel c = sum_i flat[c * n2 + i] * L_i[c], as one vector per coefficient
    (Combine XYZ of its three channels) times L_i (Vector Math MULTIPLY), summed by :func:`_sum`: 3 nodes per
    coefficient (7 with a Separate XYZ and a Math node per channel: the same products and sums)."""
    L = group.links
    terms = []
    for i in range(n2):
        t = _node(group, 'ShaderNodeCombineXYZ', (-300, -40 * i), parent=frame)
        for c in range(3):
            L.new(flat[c * n2 + i], t.inputs[c])
        mul = _node(group, 'ShaderNodeVectorMath', (-150, -40 * i), 'MULTIPLY', frame)
        L.new(t.outputs[0], mul.inputs[0])
        L.new(lnode.outputs[f"L{i}"], mul.inputs[1])
        terms.append(mul.outputs[0])
    return _sum(group, frame, terms)


def _sum(group, frame, terms):
    """terms[0] + terms[1] + ... in that order (Vector Math ADD), one node per term after the first."""
    acc = terms[0]
    for i, term in enumerate(terms[1:], start=1):
        add = _node(group, 'ShaderNodeVectorMath', (0, -40 * i), 'ADD', frame)
        group.links.new(acc, add.inputs[0])
        group.links.new(term, add.inputs[1])
        acc = add.outputs[0]
    return acc


def _add_suns(group, lnode, flat, lighting_out, channels, n2, suns, edges=None, transfer_out=None):
    """Split suns: lighting + sum_s (sun transfer: the flat values after the SH transfer, ``channels`` per sun,
    plus the sun's edge correction ``edges[s]`` when given) x the sun's RGB flux; each sun's transfer socket is
    appended to ``transfer_out`` when given."""
    L = group.links
    for s in range(suns):
        k = channels * n2 + channels * s
        y = -300 - 60 * s
        mul = _node(group, 'ShaderNodeVectorMath', (300, y))
        if channels == 1:
            mul.operation = 'SCALE'
            L.new(lnode.outputs[f"Sun{s}"], mul.inputs[0])
            sun = _plus(group, flat[k], edges, s, 'ShaderNodeMath', (200, y))
            L.new(sun, mul.inputs["Scale"])
        else:
            vis = _node(group, 'ShaderNodeCombineXYZ', (150, y))
            for c in range(3):
                L.new(flat[k + c], vis.inputs[c])
            mul.operation = 'MULTIPLY'
            L.new(lnode.outputs[f"Sun{s}"], mul.inputs[0])
            sun = _plus(group, vis.outputs[0], edges, s, 'ShaderNodeVectorMath', (220, y))
            L.new(sun, mul.inputs[1])
        if transfer_out is not None:
            transfer_out.append(sun)
        mul.label = f"sun {s} transfer x flux"
        add = _node(group, 'ShaderNodeVectorMath', (400, y), 'ADD')
        L.new(lighting_out, add.inputs[0])
        L.new(mul.outputs[0], add.inputs[1])
        lighting_out = add.outputs[0]
    return lighting_out


def _plus(group, value, edges, s, idname, location):
    """``value`` + ``edges[s]`` (a Math or Vector Math ADD; a float edge into a vector input is (e, e, e)), or
    ``value`` without edges."""
    if edges is None:
        return value
    add = _node(group, idname, location, 'ADD')
    add.label = f"sun {s} + its edges"
    group.links.new(value, add.inputs[0])
    group.links.new(edges[s], add.inputs[1])
    return add.outputs[0]


def _emitted(group, flat, k):
    """The baked emitted lighting (flat values k, k+1, k+2: RGB) as one vector socket. It is constant: the
    environment's strength and rotation do not scale it."""
    comb = _node(group, 'ShaderNodeCombineXYZ', (300, 150))
    comb.label = "emitted lighting (baked)"
    for c in range(3):
        group.links.new(flat[k + c], comb.inputs[c])
    return comb.outputs[0]


def _output(group, gin, gout, lighting_out, emitted=None):
    """Lighting = max(lighting, 0) (SH ringing clamped) (+ ``emitted``) to the Lighting output; albedo * lighting
    to Color."""
    L = group.links
    clamp = _node(group, 'ShaderNodeVectorMath', (500, 0), 'MAXIMUM', hide=False)
    clamp.label = "Clamp SH ringing below 0"
    clamp.inputs[1].default_value = (0.0, 0.0, 0.0)
    L.new(lighting_out, clamp.inputs[0])
    lit = clamp.outputs[0]
    if emitted is not None:
        add = _node(group, 'ShaderNodeVectorMath', (600, 100), 'ADD')
        add.label = "+ emitted lighting"
        L.new(lit, add.inputs[0])
        L.new(emitted, add.inputs[1])
        lit = add.outputs[0]
    mult = _node(group, 'ShaderNodeVectorMath', (700, 0), 'MULTIPLY', hide=False)
    mult.label = "albedo * lighting"
    L.new(gin.outputs["Albedo"], mult.inputs[0])
    L.new(lit, mult.inputs[1])
    gin.location = (500, 200)
    gout.location = (900, 0)
    L.new(mult.outputs[0], gout.inputs["Color"])
    L.new(lit, gout.inputs["Lighting"])


# ----------------------------------------------------------------------------------------------------------------
# The relit group: a vertex bake past Eevee's attributes, shaded from the CPU's per-vertex lighting

RELIT = "relit"                        # the layout key of relit materials (``schema.fits_attributes``)
RELIT_GROUP_NAME = "PRT Relit"


def ensure_relit_group():
    """The shared group reading the lighting the CPU writes into ``prt_lighting`` (``bake.shading.live`` keeps it current):
    one attribute, whatever the bake's order, channels, suns and emission."""
    group = nodes.current_group(RELIT_GROUP_NAME, LAYOUT_KEY, RELIT)
    if group is not None:
        return group
    group = _new_group(RELIT_GROUP_NAME)
    gin = group.nodes.new('NodeGroupInput')
    gout = group.nodes.new('NodeGroupOutput')
    a = group.nodes.new('ShaderNodeAttribute')
    a.attribute_type = 'GEOMETRY'
    a.attribute_name = vertex_store.LIGHTING_ATTR
    a.label = "lighting relit on the CPU"
    a.location = (200, 0)
    _output(group, gin, gout, a.outputs["Vector"])
    group[LAYOUT_KEY] = RELIT
    return group


# ----------------------------------------------------------------------------------------------------------------
# Materials

def prt_material_name(original, order, channels, suns=0, glossy=None, emission=False, relit=False):
    base = original.name if original is not None else "PRT Default"
    glossy_text = f" glossy{glossy.order}" if glossy is not None else ""
    if relit:
        return f"{base} PRT relit{glossy_text}"
    return f"{base} PRT o{order}{' rgb' if channels == 3 else ''}{f' sun{suns}' if suns else ''}" + \
        (" emit" if emission else "") + glossy_text


def _material_layout(order, channels, suns=0, emission=False, glossy=None, relit=False):
    """The layout key of a PRT material: the transfer it reads (or ``RELIT``) and its glossy plan."""
    return (RELIT if relit else _layout(order, channels, suns, emission)) + (glossy.key if glossy is not None else "")


def _find_prt_copy(original, order, channels, suns=0, glossy=None, emission=False, relit=False):
    layout = _material_layout(order, channels, suns, emission, glossy, relit)
    for m in bpy.data.materials:
        if m.get(ORIGINAL_KEY, None) is original and m.get(LAYOUT_KEY) == layout and \
                (original is not None or m.name.startswith("PRT Default")):
            return m
    return None


def is_prt_material(mat):
    return mat is not None and LAYOUT_KEY in mat


def ensure_prt_material(original, order, channels, suns=0, glossy=None, meta=None, emission=False, relit=False,
                        group=None):
    """The PRT copy of ``original`` (None: a default white material) for this layout; created once, then reused.
    ``glossy``: a ``glossy.Plan`` adds the specular lobe (``meta``: the bake metadata); ``emission``: the bake
    stores the emitted lighting; ``relit``: the material reads the relit ``prt_lighting`` (:func:`ensure_relit_group`)
    instead of the transfer; ``group``: a new copy reading this transfer group (a light map's) instead."""
    mat = _find_prt_copy(original, order, channels, suns, glossy, emission, relit) if group is None else None
    if mat is not None:
        return mat
    if original is not None:
        mat = original.copy()
        mat.name = prt_material_name(original, order, channels, suns, glossy, emission, relit)
    else:
        mat = bpy.data.materials.new(prt_material_name(None, order, channels, suns, emission=emission, relit=relit))
    if mat.node_tree is None or (bpy.app.version < (5, 0, 0) and not mat.use_nodes):
        mat.use_nodes = True
    if original is not None:
        mat[ORIGINAL_KEY] = original
    mat[LAYOUT_KEY] = _material_layout(order, channels, suns, emission, glossy, relit)
    tree = mat.node_tree
    src, default = materials.base_color(mat) if original is not None else (None, DEFAULT_ALBEDO)
    own = materials.surface_emission(mat) if original is not None else None     # before the output is relinked
    out = materials.output_node(tree)
    if out is None:
        out = tree.nodes.new('ShaderNodeOutputMaterial')
        out.location = (600, 0)
    frame = tree.nodes.new('NodeFrame')
    frame.name = FRAME_NAME
    frame.label = "PRT shading (the original nodes are kept, disconnected)"
    g = tree.nodes.new('ShaderNodeGroup')
    g.node_tree = group if group is not None else \
        ensure_relit_group() if relit else ensure_transfer_group(order, channels, suns, emission)
    g.name = "PRT Transfer"
    g.label = "PRT: albedo * SH lighting"
    g.parent = frame
    g.location = (out.location.x - 450, out.location.y - 250)
    g.inputs["Albedo"].default_value = default
    if src is not None:
        tree.links.new(src, g.inputs["Albedo"])
    em = tree.nodes.new('ShaderNodeEmission')
    em.name = "PRT Emission"
    em.parent = frame
    em.location = (out.location.x - 200, out.location.y - 250)
    em.inputs["Strength"].default_value = 1.0
    tree.links.new(g.outputs["Color"], em.inputs["Color"])
    tree.links.new(em.outputs["Emission"], out.inputs["Surface"])
    if glossy is not None:
        cap = glossy_part.RELIT_OCCLUSION_ORDER if relit else \
            glossy_part.texel_occlusion_order(order, channels, suns) if group is not None else \
            glossy_part.OCCLUSION_MAX_ORDER
        glossy_part.build(tree, glossy, g, em, src if src is not None else default, meta, cap, relit)
    if own is not None:
        _add_own_emission(tree, em, own, frame)
    treebuild.place(tree)
    return mat


def _add_own_emission(tree, em, own, frame):
    """The surface's own emission (``materials.surface_emission``: color x strength, textures kept) added to the
    shaded color: an emissive surface still glows in its PRT material."""
    (csrc, cval), (ssrc, sval) = own
    shaded = em.inputs["Color"].links[0].from_socket
    scale = tree.nodes.new('ShaderNodeVectorMath')
    scale.operation = 'SCALE'
    scale.label = "own emission: color x strength"
    scale.parent = frame
    scale.location = (em.location.x - 200, em.location.y - 200)
    scale.inputs[0].default_value = cval
    scale.inputs["Scale"].default_value = sval
    if csrc is not None:
        tree.links.new(csrc, scale.inputs[0])
    if ssrc is not None:
        tree.links.new(ssrc, scale.inputs["Scale"])
    add = tree.nodes.new('ShaderNodeVectorMath')
    add.operation = 'ADD'
    add.label = "+ own emission"
    add.parent = frame
    add.location = (em.location.x - 100, em.location.y - 150)
    tree.links.new(shaded, add.inputs[0])
    tree.links.new(scale.outputs[0], add.inputs[1])
    tree.links.new(add.outputs[0], em.inputs["Color"])


def check_object(obj):
    """Raise ShadingError unless obj is a baked mesh whose vertex count still matches its bake."""
    if obj.type != 'MESH':
        raise ShadingError(f"'{obj.name}' is not a mesh")
    meta = vertex_store.read_meta(obj.data)
    if meta is None:
        raise ShadingError(f"'{obj.name}' has no baked transfer: run Bake Transfer first")
    try:
        baked_vertices, count = int(meta["vertex_count"]), int(meta["count"])
        int(meta["order"]), int(meta["channels"]), int(meta.get("suns", 0))
    except (KeyError, TypeError, ValueError):
        raise ShadingError(f"'{obj.name}': its PRT bake data is damaged (metadata {sorted(meta)}): bake it again") \
            from None
    edited = schema.edited_since_bake(obj.name, meta, len(obj.data.vertices))
    if edited:
        raise ShadingError(edited)
    for name in vertex_store.attribute_names(count):
        attr = obj.data.attributes.get(name)
        if attr is None or attr.domain != 'POINT' or attr.data_type != 'FLOAT_COLOR':
            raise ShadingError(f"'{obj.name}': transfer attribute {name!r} is missing or was changed: bake it again")
    return meta


def setup(objects, glossy=False):
    """Give every baked object PRT materials. Returns warnings (list of str). Checks all objects before changing any.

    ``glossy``: materials whose Principled BSDF has a specular lobe also get it (``bake.shading.glossy``; per-vertex
    transfer), lit by the scene's current SH lighting order."""
    texel_metas = [(obj, check_texel_object(obj)) for obj in objects if images.is_texel_baked(obj.data)]
    metas = [(obj, check_object(obj)) for obj in objects if not images.is_texel_baked(obj.data)]
    conflict = nodes.lighting_group_conflict()
    if conflict:
        raise ShadingError(conflict)
    warnings = []
    coeffs = lighting.scene_lighting(bpy.context.scene) if glossy else None
    env = glossy_part.environment(bpy.context.scene) if glossy else None
    relit = []
    for obj, meta in metas:
        order, channels, suns, emission = _meta_layout(meta)
        is_relit = not schema.fits_attributes(order, channels, suns, emission)
        if is_relit:
            relit.append(obj)
            warnings.append(f"'{obj.name}': {schema.eevee_note(order, channels, suns, emission)}")
        mesh = obj.data
        if not obj.material_slots:
            mesh.materials.append(ensure_prt_material(None, order, channels, suns, emission=emission,
                                                      relit=is_relit))
            continue
        for slot in obj.material_slots:
            cur = slot.material
            original = cur.get(ORIGINAL_KEY) if is_prt_material(cur) else cur
            plan = None
            if glossy and original is not None and original.node_tree is not None:
                plan, notes = glossy_part.plan(original.name, materials.surface_shader(original), coeffs, env, suns)
                warnings += [n for n in notes if n not in warnings]
            if is_prt_material(cur) and cur.get(LAYOUT_KEY) == _material_layout(order, channels, suns, emission,
                                                                                 plan, is_relit):
                continue            # already set up for this bake: idempotent
            slot.material = ensure_prt_material(original, order, channels, suns, plan, meta, emission, is_relit)
    if relit:
        warnings += relight.refresh(bpy.context.scene, relit)
    warnings.extend(setup_texels(texel_metas, (coeffs, env) if glossy else None))
    return warnings


def remove(objects):
    """Put the original materials back on the objects; delete PRT copies no one uses any more."""
    restored = 0
    for obj in objects:
        if obj.type != 'MESH':
            continue
        mesh = obj.data
        for i, slot in enumerate(obj.material_slots):
            cur = slot.material
            if not is_prt_material(cur):
                continue
            original = cur.get(ORIGINAL_KEY)
            if original is None and cur.name.startswith("PRT Default") and slot.link == 'DATA':
                mesh.materials[i] = None
            else:
                slot.material = original
            restored += 1
        # Drop the empty slots we added for objects that had no material. materials.clear(), not pop(): pop()
        # leaves the objects using the mesh with a stale empty material slot (Blender 4.2 and 5.0).
        if len(mesh.materials) and all(m is None for m in mesh.materials) and \
                all(s.link == 'DATA' for s in obj.material_slots):
            mesh.materials.clear()
    for mat in [m for m in bpy.data.materials if is_prt_material(m) and m.users == 0]:
        bpy.data.materials.remove(mat)
    return restored


# ----------------------------------------------------------------------------------------------------------------
# Light maps: the transfer read from Image Texture nodes over the bake's UV map

def texel_group_name(object_name):
    return f"PRT Light Map {object_name}"


def _texel_layout(obj_name, meta):
    return f"texels:{obj_name}:" + _layout(int(meta["order"]), int(meta["channels"]), int(meta.get("suns", 0))) + \
        ":ee"                  # ":ee": the material has its own Eevee output (``_add_eevee_output``)


def _image_values(meta, bilinear=False):
    """A ``values`` builder for :func:`build_transfer_group`: flat sockets from a light map's atlas tiles
    (``images.Atlas``), looked up on its UV map clamped to the tile's outer texel centres (the images are Non-Color,
    alpha channel-packed; every lookup of one image shares one sampler). Linear lookups (Cycles), or with
    ``bilinear`` four Closest lookups per tile at the texel centres around the UV, interpolated in the nodes as
    Cycles' Linear lookup interpolates (Eevee: its Linear lookups take mip levels and an anisotropic footprint, which
    blur a sharp sun edge at grazing angles and can reach past a tile's gutter; Closest ones take neither).
    The 8-bit tiles (``images.Split.byte_tiles``) are decoded after the lookup (:func:`_decoded`: the lookups
    interpolate codes, and the decode is linear). The nodes are named (``PRT tile <j>``, ``PRT tex <j>``, ``PRT dec
    <j>``...) and :func:`_fill_atlas` sets what depends on the atlas's geometry, images and 8-bit scales, so a group
    of the same structure can be copied and filled for another object. Each tile's nodes are made when the dot
    product first reads one of its values (:class:`_LazyTiles`)."""
    atlas = images.atlas_of(meta)
    byte = set(atlas.byte_tiles)
    lookup = _tile_bilinear if bilinear else _tile_linear

    def values(group, count):
        frame = _framed(group, "Transfer", "Light-map atlas", (-800, 200))
        uv = group.nodes.new('ShaderNodeUVMap')
        uv.name, uv.parent, uv.location = "PRT UV", frame, (-1600, 0)
        grid = _texel_grid(group, frame, uv.outputs["UV"])

        def tile(j):
            rgb, alpha = lookup(group, frame, grid, j)
            if j in byte:
                rgb, alpha = _decoded(group, frame, rgb, alpha, j)
            return _four_values(group, frame, rgb, alpha, (-250, -300 * j))
        return _LazyTiles(tile, max(count, atlas.tiles))      # the suns' gradients after the light's values

    def edges(group):
        """The suns' edge corrections: one float socket per sun, from the edge tiles (four suns per tile)."""
        frame = group.nodes["Transfer"]
        grid = _texel_grid(group, frame, group.nodes["PRT UV"].outputs["UV"], EDGE)
        out = []
        for k in range(atlas.edge.tiles):
            rgb, alpha = _decoded(group, frame, *lookup(group, frame, grid, k, EDGE), k, EDGE)
            out.extend(_four_values(group, frame, rgb, alpha, (-250, 300 + 300 * k)))
        return out
    if atlas.edge:
        values.edges = edges
    return values


class _LazyTiles:
    """The flat value sockets of ``count`` tiles, tile j's nodes made by ``tile(j)`` when one of its values is first
    read. Cycles compiles ready nodes in the order they were made, and an output keeps its place on the SVM stack
    (255 floats) until its last reader is compiled: with every lookup made first, every tile's values waited on the
    stack for the dot product (order 8 RGB with 4 suns: 51 tiles x 4 floats), and with the 8-bit tiles' decode
    nodes that material rendered black on Blender 4.2.23 ("out of SVM stack space"; measured); made where the dot
    product first reads them, it renders."""

    def __init__(self, tile, count):
        self.tile, self.count, self.made = tile, int(count), {}

    def __len__(self):
        return 4 * self.count

    def __getitem__(self, k):
        j, c = divmod(int(k), 4)
        if not 0 <= j < self.count:
            raise IndexError(k)
        if j not in self.made:
            self.made[j] = self.tile(j)
        return self.made[j][c]


def _decoded(group, frame, rgb, alpha, j, kind=""):
    """An 8-bit tile's (RGB, alpha) sockets decoded: code / 255 (what the lookup returns) * scale + offset, per
    channel (Vector Math and Math Multiply Add; the scale and offset set by :func:`_fill_atlas`); ``kind``: the
    names' infix (``EDGE``: the sun-edge tiles)."""
    vec = _node(group, 'ShaderNodeVectorMath', (-400, -300 * j), 'MULTIPLY_ADD', frame)
    one = _node(group, 'ShaderNodeMath', (-400, -300 * j - 60), 'MULTIPLY_ADD', frame)
    vec.name, one.name = f"PRT {kind}dec {j}", f"PRT {kind}dec {j} a"
    group.links.new(rgb, vec.inputs[0])
    group.links.new(alpha, one.inputs[0])
    return vec.outputs[0], one.outputs[0]


_CORNERS = ((0, 0), (1, 0), (0, 1), (1, 1))
EDGE = "edge "                         # the node names' infix of a light map's sun-edge lookups


def _fill_atlas(group, meta, bilinear):
    """Set a light-map group's UV map, clamp, tile offsets and scales, images and 8-bit decodes from ``meta``."""
    atlas = images.atlas_of(meta)
    _fill_decode(group, atlas.byte_tiles, *images.decode_of(meta))
    N = group.nodes
    N["PRT UV"].uv_map = meta["uv_map"]
    N["Transfer"].label = f"Light-map atlas on UV map '{meta['uv_map']}'"
    _fill_grid(group, atlas.resolution)
    for j in range(atlas.tiles):
        if f"PRT tile {j}" in N:                        # (a tile nothing reads has no nodes: _LazyTiles)
            _fill_lookup(group, f"tile {j}", f"tex {j}", atlas.tile_lookup(j), atlas, meta, bilinear)
    if atlas.edge and f"PRT {EDGE}UV lo" in N:
        _fill_edges(group, meta, atlas, bilinear)


def _fill_edges(group, meta, atlas, bilinear):
    """Set a light-map group's sun-edge lookups (:func:`_image_values`' ``edges``) from ``meta``."""
    _fill_decode(group, range(atlas.edge.tiles), *images.edge_decode_of(meta), EDGE)
    _fill_grid(group, atlas.edge.resolution, EDGE)
    for k in range(atlas.edge.tiles):
        _fill_lookup(group, f"{EDGE}tile {k}", f"{EDGE}tex {k}", atlas.edge_lookup(k), atlas, meta, bilinear)


def _fill_grid(group, R, kind=""):
    """Set a texel grid's (:func:`_texel_grid`) clamp and scale for ``R`` texels."""
    N = group.nodes
    N[f"PRT {kind}UV lo"].inputs[1].default_value = (0.5 / R, 0.5 / R, 0.0)
    N[f"PRT {kind}UV hi"].inputs[1].default_value = (1 - 0.5 / R, 1 - 0.5 / R, 0.0)
    N[f"PRT {kind}texel t"].inputs[1].default_value = (R, R, 1.0)


def _fill_lookup(group, tile, tex, lookup, atlas, meta, bilinear):
    """Set one tile's lookup nodes (``PRT <tile>``, ``PRT <tex>``: :func:`_tile_linear` / :func:`_tile_bilinear`)
    to its place ``lookup`` (image index, scale, offset) in the atlas's images."""
    N = group.nodes
    i, (sx, sy), (ox, oy) = lookup
    w, h = atlas.image_size(i)
    image = bpy.data.images[meta["images"][i]]
    at = N[f"PRT {tile}"]
    at.inputs[1].default_value = (1.0 / w, 1.0 / h, 1.0) if bilinear else (sx, sy, 1.0)
    at.inputs[2].default_value = (ox, oy, 0.0)
    if not bilinear:
        N[f"PRT {tex}"].image = image
        N[f"PRT {tex}"].label = f"{image.name} {tile}"
        return
    for dx, dy in _CORNERS:
        if dx or dy:
            N[f"PRT {tile} {dx}{dy}"].inputs[1].default_value = (dx / w, dy / h, 0.0)
        t = N[f"PRT {tex} {dx}{dy}"]
        t.image, t.label = image, f"{image.name} {tile} +{dx}{dy}"


def _fill_decode(group, tiles, scale, offset, kind=""):
    """Set each 8-bit tile's decode (:func:`_decoded`) of ``tiles`` to its ``scale`` and ``offset`` (B, 4) from the
    metadata; a tile nothing reads has no decode (:class:`_LazyTiles`: the sun gradients' tiles outside glossy
    parts)."""
    for b, j in enumerate(tiles):
        if f"PRT {kind}dec {j}" not in group.nodes:
            continue
        vec, one = group.nodes[f"PRT {kind}dec {j}"], group.nodes[f"PRT {kind}dec {j} a"]
        vec.inputs[1].default_value = [float(x) for x in scale[b, :3]]
        vec.inputs[2].default_value = [float(x) for x in offset[b, :3]]
        one.inputs[1].default_value, one.inputs[2].default_value = float(scale[b, 3]), float(offset[b, 3])


def _texel_grid(group, frame, uv, kind=""):
    """(the UV clamped to [0.5 / R, 1 - 0.5 / R]; the texel centre below-left of it in tile texels, + 0.5; fx; fy):
    t = uv R - 0.5, centre floor(t) + 0.5, weights t - floor(t) (R and the clamp set by :func:`_fill_grid`);
    ``kind``: the names' infix (``EDGE``: the sun edges' finer grid)."""
    L = group.links
    lo = _node(group, 'ShaderNodeVectorMath', (-1450, 0), 'MAXIMUM', frame)
    hi = _node(group, 'ShaderNodeVectorMath', (-1350, 0), 'MINIMUM', frame)
    lo.name, hi.name, hi.label = f"PRT {kind}UV lo", f"PRT {kind}UV hi", "UV clamped to the tile"
    t = _node(group, 'ShaderNodeVectorMath', (-1250, 0), 'MULTIPLY_ADD', frame)
    t.name = f"PRT {kind}texel t"
    t.inputs[2].default_value = (-0.5, -0.5, 0.0)
    i0 = _node(group, 'ShaderNodeVectorMath', (-1150, 0), 'FLOOR', frame)
    f = _node(group, 'ShaderNodeVectorMath', (-1050, 0), 'SUBTRACT', frame)
    centre = _node(group, 'ShaderNodeVectorMath', (-1050, -60), 'ADD', frame)
    centre.inputs[1].default_value = (0.5, 0.5, 0.0)
    sep = _node(group, 'ShaderNodeSeparateXYZ', (-950, 0), parent=frame)
    L.new(uv, lo.inputs[0])
    L.new(lo.outputs[0], hi.inputs[0])
    L.new(hi.outputs[0], t.inputs[0])
    L.new(t.outputs[0], i0.inputs[0])
    L.new(t.outputs[0], f.inputs[0])
    L.new(i0.outputs[0], f.inputs[1])
    L.new(i0.outputs[0], centre.inputs[0])
    L.new(f.outputs[0], sep.inputs[0])
    return hi.outputs[0], centre.outputs[0], sep.outputs[0], sep.outputs[1]


def _texture(group, frame, interpolation, vector, name, location):
    """An Image Texture node reading at ``vector``, its texture mapping marked the identity (:func:`_unit_mapping`)."""
    tex = treebuild.node(group, 'ShaderNodeTexImage', location, parent=frame, name=name)
    tex.interpolation = interpolation
    tex.extension = 'EXTEND'
    _unit_mapping(tex)
    group.links.new(vector, tex.inputs["Vector"])
    return tex


def _unit_mapping(tex):
    """Mark an Image Texture node's (hidden) texture mapping as the identity it is. A node made through the API
    has an identity matrix without the flag that says so, which Blender sets only when the mapping is edited, so
    Eevee transforms every lookup's coordinate by it (a 4x4 matrix and a clamp per lookup); setting the translation
    sets the flag. Same pixels; Eevee's compile of an order-8 light map's glossy material on llvmpipe 199 s -> 30 s
    (docs/eevee.md)."""
    tex.texture_mapping.translation = (0.0, 0.0, 0.0)


def _tile_linear(group, frame, grid, j, kind=""):
    """Tile j's (RGB, alpha) sockets by one Linear lookup at the clamped UV mapped into the atlas (``kind``: the
    names' infix)."""
    at = _node(group, 'ShaderNodeVectorMath', (-850, -300 * j), 'MULTIPLY_ADD', frame)
    at.name = at.label = f"PRT {kind}tile {j}"
    group.links.new(grid[0], at.inputs[0])
    tex = _texture(group, frame, 'Linear', at.outputs[0], f"PRT {kind}tex {j}", (-700, -300 * j))
    return tex.outputs["Color"], tex.outputs["Alpha"]


def _tile_bilinear(group, frame, grid, j, kind=""):
    """Tile j's (RGB, alpha) sockets interpolated from four Closest lookups at the texel centres around the UV
    (``kind``: the names' infix)."""
    L = group.links
    _uv, centre, fx, fy = grid
    p00 = _node(group, 'ShaderNodeVectorMath', (-900, -300 * j), 'MULTIPLY_ADD', frame)
    p00.name = p00.label = f"PRT {kind}tile {j}"
    L.new(centre, p00.inputs[0])
    corners = []
    for dx, dy in _CORNERS:
        at = p00.outputs[0]
        if dx or dy:
            add = _node(group, 'ShaderNodeVectorMath', (-800, -300 * j - 40 * (dx + 2 * dy)), 'ADD', frame)
            add.name = f"PRT {kind}tile {j} {dx}{dy}"
            L.new(at, add.inputs[0])
            at = add.outputs[0]
        corners.append(_texture(group, frame, 'Closest', at, f"PRT {kind}tex {j} {dx}{dy}",
                                (-650, -300 * j - 40 * (dx + 2 * dy))))
    rgb = _bilinear(group, frame, [t.outputs["Color"] for t in corners], fx, fy, 'VECTOR', (-450, -300 * j))
    alpha = _bilinear(group, frame, [t.outputs["Alpha"] for t in corners], fx, fy, 'FLOAT', (-450, -300 * j - 120))
    return rgb, alpha


def _socket(sockets, identifier):
    return next(s for s in sockets if s.identifier == identifier)


def _bilinear(group, frame, corners, fx, fy, kind, location):
    """lerp(lerp(c00, c10, fx), lerp(c01, c11, fx), fy) of four sockets, ``kind`` VECTOR or FLOAT, each lerp
    a + (b - a) f as a Subtract and a Multiply Add (Vector Math or Math). Not Mix nodes: Eevee keeps every unlinked
    input of a node in the shader's uniform block (64 KB), a Mix node's unused float, vector and color inputs too,
    and an order-8 RGB light map's 51 tiles of four lookups (six interpolations each) filled most of it."""
    L = group.links
    idname = 'ShaderNodeVectorMath' if kind == 'VECTOR' else 'ShaderNodeMath'

    def lerp(a, b, fac, dy):
        loc = (location[0] + 60 * (dy > 0), location[1] - dy)
        d = _node(group, idname, loc, 'SUBTRACT', frame)
        L.new(b, d.inputs[0])
        L.new(a, d.inputs[1])
        m = _node(group, idname, loc, 'MULTIPLY_ADD', frame)
        L.new(d.outputs[0], m.inputs[0])
        L.new(fac, m.inputs[1])
        L.new(a, m.inputs[2])
        return m.outputs[0]
    return lerp(lerp(corners[0], corners[1], fx, 0), lerp(corners[2], corners[3], fx, 40), fy, 80)


STRUCTURE_KEY = "prt_structure"


def ensure_texel_group(obj, meta, eevee=False, glossy=0):
    """The object's own transfer group: lighting = (light-map texels) . L, same shared lighting group; with
    ``eevee`` the one the material's Eevee output reads (``_image_values``' four Closest lookups per tile); with
    ``glossy`` > 0 it also outputs what a glossy part reads (:func:`_glossy_outputs`). A group
    of the same structure (order, channels, suns, tiles, lookups) made for another object is copied and filled
    (``_fill_atlas``) instead of built again: Blender's ``nodes.new`` slows down with every node of a tree, so an
    order-8 light map's groups took seconds each."""
    order, channels, suns = int(meta["order"]), int(meta["channels"]), int(meta.get("suns", 0))
    gradients = int(meta.get(schema.SUN_GRADIENTS_KEY, 0)) if glossy else 0
    per = schema.sun_gradient_values(meta)
    name = texel_group_name(obj.name) + (" Eevee" if eevee else "")
    atlas = images.atlas_of(meta)
    key = _texel_layout(obj.name, meta) + ":" + ",".join(meta["images"]) + ":" + meta["uv_map"] + ":" + \
        repr(atlas) + ":" + str(meta.get("uid", "")) + (":bilinear" if eevee else "") + \
        (f":glossy{glossy}" if glossy else "") + (f":grad{gradients}x{per}" if gradients else "")
    structure = f"{order}:{channels}:{suns}:{atlas.tiles}:{'bilinear' if eevee else 'linear'}:3:" + \
        ",".join(map(str, atlas.byte_tiles)) + f":edges{atlas.edge.tiles if atlas.edge else 0}" + \
        (f":glossy{glossy}" if glossy else "") + (f":grad{gradients}x{per}" if gradients else "")
    group = nodes.current_group(name, LAYOUT_KEY, key)
    if group is not None:
        return group
    donor = next((g for g in bpy.data.node_groups if g.get(STRUCTURE_KEY) == structure), None)
    if donor is not None:
        group = donor.copy()
        group.name = name
    else:
        group = build_transfer_group(name, order, channels, suns, _image_values(meta, bilinear=eevee),
                                     glossy=glossy, gradients=gradients, gradient_values=per)
    _fill_atlas(group, meta, eevee)
    group[STRUCTURE_KEY] = structure
    group[LAYOUT_KEY] = key
    return group


def check_texel_object(obj):
    """The light-map metadata of ``obj``, or ShadingError when its images or UV map are gone."""
    meta = images.read_meta(obj.data)
    atlas = images.atlas_of(meta)
    for i, name in enumerate(meta["images"]):
        img = bpy.data.images.get(name)
        if img is None or tuple(img.size) != atlas.image_size(i):
            raise ShadingError(f"'{obj.name}': light-map image {name!r} is missing or was changed: bake it again")
    if obj.data.uv_layers.get(meta["uv_map"]) is None and not _evaluated_uv_map(obj, meta["uv_map"]):
        raise ShadingError(f"'{obj.name}': the UV map {meta['uv_map']!r} of its light map is gone: bake it again")
    return meta


def _evaluated_uv_map(obj, name):
    """True when ``obj``'s evaluated mesh has the UV map ``name`` (one a modifier makes: ``bake.scene.uvnodes``)."""
    ob_eval = obj.evaluated_get(bpy.context.evaluated_depsgraph_get())
    return ob_eval.type == 'MESH' and ob_eval.data.uv_layers.get(name) is not None


def texel_glossy_order(meta, plans):
    """The occlusion order a light map's groups output for glossy parts (0: no material of it is glossy)."""
    if not any(p is not None for p in plans):
        return 0
    return glossy_part.texel_occlusion_order(*_meta_layout(meta)[:3])


def ensure_texel_material(original, obj, meta, plan=None, glossy=0):
    """The light-mapped PRT copy of ``original`` for ``obj`` (one per object: the images are the object's own);
    ``plan``: its glossy part (``glossy.Plan``), read from the object's groups made with ``glossy``
    (:func:`texel_glossy_order`)."""
    layout = _texel_layout(obj.name, meta) + (plan.key if plan is not None else "")
    group = ensure_texel_group(obj, meta, glossy=glossy)
    for m in bpy.data.materials:
        if m.get(ORIGINAL_KEY, None) is original and m.get(LAYOUT_KEY) == layout and \
                m.node_tree.nodes["PRT Transfer"].node_tree is group:
            return m
    order, channels, suns = int(meta["order"]), int(meta["channels"]), int(meta.get("suns", 0))
    mat = ensure_prt_material(original, order, channels, suns, plan, meta, group=group)
    mat.name = f"{original.name if original is not None else 'PRT Default'} PRT light map {obj.name}" + \
        (f" glossy{plan.order}" if plan is not None else "")
    mat[LAYOUT_KEY] = layout
    mat.node_tree.nodes["PRT Transfer"].label = "PRT: albedo * SH lighting (light map, Cycles)"
    _add_eevee_output(mat.node_tree, mat.node_tree.nodes["PRT Transfer"],
                      ensure_texel_group(obj, meta, eevee=True, glossy=glossy))
    return mat


def _reach(start, forward):
    """The names of the nodes ``start`` feeds (``forward``) or that feed it, itself included."""
    seen, todo = set(), [start]
    while todo:
        node = todo.pop()
        if node.name not in seen:
            seen.add(node.name)
            todo.extend(link.to_node if forward else link.from_node
                        for sock in (node.outputs if forward else node.inputs) for link in sock.links)
    return seen


def _add_eevee_output(tree, transfer_node, eevee_group):
    """Give a light-mapped material a second Material Output for Eevee: a copy of everything between the transfer
    node and the output, with ``eevee_group`` in the copy of the transfer node. The first output becomes Cycles'
    (Cycles keeps its Linear lookups: the four-lookup tiles overflow its shader stack at order 8)."""
    out = materials.output_node(tree)
    between = _reach(transfer_node, forward=True) & _reach(out, forward=False)
    chain = [tree.nodes[n] for n in sorted(between) if n != out.name]
    copies = {n.name: _copy_node(tree, n) for n in chain}
    out.target = 'CYCLES'
    out2 = tree.nodes.new('ShaderNodeOutputMaterial')
    out2.name, out2.label, out2.target = "PRT Eevee Output", "PRT (Eevee)", 'EEVEE'
    out2.location = (out.location.x, out.location.y - 400)
    copies[out.name] = out2
    copies[transfer_node.name].node_tree = eevee_group
    copies[transfer_node.name].label = "PRT: albedo * SH lighting (light map, Eevee)"
    for link in list(tree.links):
        if link.to_node.name in copies and (link.to_node.name != out.name or link.to_socket.name == "Surface"):
            src = copies.get(link.from_node.name, link.from_node)
            src_socket = _socket(src.outputs, link.from_socket.identifier)
            tree.links.new(src_socket, _socket(copies[link.to_node.name].inputs, link.to_socket.identifier))


def _copy_node(tree, node):
    """A new node like ``node`` (its kind, settings, unlinked input values, frame), 400 below it."""
    new = tree.nodes.new(node.bl_idname)
    for prop in ("operation", "data_type", "blend_type", "node_tree", "use_clamp", "clamp_factor", "label", "hide"):
        if hasattr(node, prop):
            setattr(new, prop, getattr(node, prop))
    for a, b in zip(node.inputs, new.inputs):
        if hasattr(a, "default_value") and not a.is_linked:
            try:
                b.default_value = a.default_value
            except (TypeError, AttributeError, ValueError):
                pass
    new.name = node.name + " Eevee"
    new.parent = node.parent
    new.location = (node.location.x, node.location.y - 400)
    return new


def setup_texels(metas, glossy=None):
    """PRT materials reading light maps for checked ``(object, meta)`` pairs; ``glossy``: (the scene's SH
    lighting, its environment) gives materials with a specular lobe their glossy part. Returns warnings."""
    warnings = []
    for obj, meta in metas:
        if not obj.material_slots:
            obj.data.materials.append(ensure_texel_material(None, obj, meta))
            continue
        originals = [s.material.get(ORIGINAL_KEY) if is_prt_material(s.material) else s.material
                     for s in obj.material_slots]
        plans = [None] * len(originals)
        if glossy is not None:
            for i, original in enumerate(originals):
                if original is not None and original.node_tree is not None:
                    plans[i], notes = glossy_part.plan(original.name, materials.surface_shader(original), *glossy,
                                                       int(meta.get("suns", 0)))
                    warnings += [n for n in notes if n not in warnings]
        order_o = texel_glossy_order(meta, plans)
        for slot, original, plan in zip(obj.material_slots, originals, plans):
            slot.material = ensure_texel_material(original, obj, meta, plan, order_o)
    return warnings


def layout_mismatch(obj, meta):
    """True when ``obj`` has PRT materials built for another bake (order, channels, split suns, emission) than
    ``meta``."""
    layout = _meta_layout(meta)
    if meta.get("target") == images.TARGET:
        want = _texel_layout(obj.name, meta)
    else:
        want = RELIT if not schema.fits_attributes(*layout) else _layout(*layout)
    return any(is_prt_material(s.material) and _other_layout(str(s.material.get(LAYOUT_KEY)), want)
               for s in obj.material_slots)


def _other_layout(layout, want):
    """True unless ``layout`` is ``want``, or ``want`` with a glossy plan's key after it (``":g..."``). Not a split
    at ":g": a light map's layout holds its object's name, which may hold ":g" too ("Wall:glass" showed
    "materials of another bake" after every Set Up)."""
    return layout != want and not layout.startswith(want + ":g")


def is_relit(mat):
    """True for a PRT material that reads the relit ``prt_lighting``."""
    return is_prt_material(mat) and str(mat.get(LAYOUT_KEY, "")).startswith(RELIT)

# SPDX-License-Identifier: GPL-3.0-or-later
"""The one lookup of a material's surface BSDF and its color, shared by the bake and the shading setup.

:func:`surface_bsdf` is the Principled BSDF or Diffuse BSDF that feeds the active Material Output's Surface (links
followed through reroutes and muted nodes), else the first Principled, then the first Diffuse BSDF of the tree.
:func:`base_color` is its Base Color (Principled) or Color (Diffuse) input: the socket that drives it, if linked
(a texture), and its value. :func:`constant_albedo` is the color the bounce uses when Cycles did not measure the
material (``bake.scene.albedo``): the unlinked value, else the viewport ``diffuse_color``; no material gives 0.8 grey
(what Cycles renders).
"""

from .. import schema
from ...sh import ggx

DEFAULT_ALBEDO = (0.8, 0.8, 0.8)
BSDF_KINDS = ('ShaderNodeBsdfPrincipled', 'ShaderNodeBsdfDiffuse')
_PASS_THROUGH = 'NodeReroute'


def user_material(mat):
    """The user's material behind ``mat``: the original of a PRT copy Set Up made (None for its default white
    material, as for an empty slot), else ``mat`` itself. A bake measures these, never the add-on's emission copies
    (they would bake the PRT lighting into itself)."""
    if mat is not None and schema.MATERIAL_LAYOUT_KEY in mat:
        original = mat.get(schema.MATERIAL_ORIGINAL_KEY)
        return original if original is not None and hasattr(original, "node_tree") else None
    return mat


def slot_materials(ob):
    """The user's material of every material slot of ``ob`` (:func:`user_material`; None for empty slots)."""
    return [user_material(s.material) for s in ob.material_slots]


def node_tree(mat):
    """The material's node tree, or None when it has none (or does not use it: Blender 4.x ``use_nodes``)."""
    import bpy
    if mat is None:
        return None
    if bpy.app.version >= (5, 0) or mat.use_nodes:       # Blender 5.0 always uses nodes
        return mat.node_tree
    return None


def output_node(tree):
    """The active Material Output of a tree (else the first one), or None."""
    outs = [n for n in tree.nodes if n.bl_idname == 'ShaderNodeOutputMaterial']
    for n in outs:
        if n.is_active_output:
            return n
    return outs[0] if outs else None


def upstream(socket):
    """The output socket that really drives an input ``socket`` (through reroutes and muted nodes; loops and
    invalid links end the walk), or None when it is unlinked."""
    seen = set()
    while socket is not None and socket.is_linked:
        link = socket.links[0]
        if not link.is_valid or link.is_muted:
            return None
        node = link.from_node
        if node.as_pointer() in seen:
            return None
        seen.add(node.as_pointer())
        if node.bl_idname == _PASS_THROUGH or node.mute:
            socket = node.inputs[0] if len(node.inputs) else None
            continue
        return link.from_socket
    return None


def surface_bsdf(mat):
    """The Principled/Diffuse BSDF node that shades the material's surface, or None."""
    tree = node_tree(mat)
    if tree is None:
        return None
    out = output_node(tree)
    if out is not None and out.inputs.get("Surface") is not None:
        src = upstream(out.inputs["Surface"])
        if src is not None and src.node.bl_idname in BSDF_KINDS:
            return src.node
    for kind in BSDF_KINDS:
        node = next((n for n in tree.nodes if n.bl_idname == kind), None)
        if node is not None:
            return node
    return None


def surface_shader(mat):
    """:func:`surface_bsdf`, else whatever shader node feeds the output's Surface (for messages), or None."""
    bsdf = surface_bsdf(mat)
    tree = node_tree(mat)
    if bsdf is not None or tree is None:
        return bsdf
    out = output_node(tree)
    src = upstream(out.inputs["Surface"]) if out is not None and out.inputs.get("Surface") is not None else None
    return src.node if src is not None else None


def color_input(bsdf):
    return bsdf.inputs.get("Base Color") or bsdf.inputs.get("Color")


def base_color(mat):
    """(driving output socket or None, RGBA tuple) of the surface BSDF's color; (None, black) for a surface that is
    only an Emission shader (it reflects nothing, in Cycles too); (None, viewport color) otherwise without one."""
    bsdf = surface_bsdf(mat)
    if bsdf is None:
        if mat is None:
            return None, (*DEFAULT_ALBEDO, 1.0)
        shader = surface_shader(mat)
        if shader is not None and shader.bl_idname == 'ShaderNodeEmission':
            return None, (0.0, 0.0, 0.0, 1.0)
        return None, tuple(float(c) for c in mat.diffuse_color)
    sock = color_input(bsdf)
    return upstream(sock), tuple(float(c) for c in sock.default_value)


def constant_albedo(mat):
    """Linear RGB bounce albedo from the material's settings alone (textures not evaluated: their socket value)."""
    return base_color(mat)[1][:3]


NO_SPECULAR = (1.0, 0.0, 0.0, 1.5)     # (roughness, metallic, dielectric F0, IOR) of a surface without a glossy layer


def specular_params(mat):
    """(roughness, metallic, dielectric F0, its IOR) of the material's Principled BSDF glossy layer, as Cycles
    computes the F0 (Specular IOR Level scales it; ``sh.ggx.principled_f0``), from the sockets' values (a linked
    socket: its unlinked value); NO_SPECULAR for any other surface (F0 0, not metallic: no glossy layer). The color
    of the layer is not here: the bounce reads Cycles' measured glossy color (``bake.scene.albedo``)."""
    bsdf = surface_bsdf(mat)
    if bsdf is None or bsdf.bl_idname != 'ShaderNodeBsdfPrincipled':
        return NO_SPECULAR
    inp = bsdf.inputs

    def value(name, default):
        sock = inp.get(name)
        return float(sock.default_value) if sock is not None else default
    roughness = min(max(value("Roughness", 0.5), 0.0), 1.0)
    metallic = min(max(value("Metallic", 0.0), 0.0), 1.0)
    f0, eta = ggx.principled_f0(max(value("IOR", 1.5), 1.0 + 1e-4), max(value("Specular IOR Level", 0.5), 0.0))
    return roughness, metallic, float(f0), float(eta)


def trees(tree):
    """A node tree and every node group it uses, each once (a group that contains itself cannot loop here)."""
    out, stack, seen = [], [tree] if tree is not None else [], set()
    while stack:
        t = stack.pop()
        if t.as_pointer() in seen:
            continue
        seen.add(t.as_pointer())
        out.append(t)
        stack.extend(n.node_tree for n in t.nodes if getattr(n, "node_tree", None) is not None)
    return out


HUGE_STRENGTH = 1e30        # an emission Strength past this is an infinite one (stored as the largest float32)


def _live(socket):
    """True when an input socket is linked or holds a nonzero value (a color: any nonzero channel)."""
    if socket is None:
        return False
    if socket.is_linked:
        return True
    v = socket.default_value
    return any(float(c) != 0.0 for c in v[:3]) if hasattr(v, "__len__") else float(v) != 0.0


def surface_emission(mat):
    """The surface's own emission as ((color socket or None, RGB), (strength socket or None, value)): the
    Principled BSDF's Emission Color and Strength, or the Emission shader that feeds the output; None when it does
    not emit (either is zero and unlinked)."""
    node = surface_shader(mat)
    if node is None or node.mute:
        return None
    if node.bl_idname == 'ShaderNodeBsdfPrincipled':
        color, strength = node.inputs.get("Emission Color"), node.inputs.get("Emission Strength")
    elif node.bl_idname == 'ShaderNodeEmission':
        color, strength = node.inputs.get("Color"), node.inputs.get("Strength")
    else:
        return None
    if not (_live(color) and _live(strength)):
        return None
    return ((upstream(color), tuple(float(c) for c in color.default_value[:3])),
            (upstream(strength), float(strength.default_value)))


def may_emit(mat):
    """True when the material's trees (node groups included) hold an unmuted Emission shader, or a Principled BSDF
    whose Emission Color and Strength are nonzero or linked: then Cycles must measure its emission (a cheap
    over-estimate: whether that node reaches the output is Cycles' to say)."""
    for tree in trees(node_tree(mat)):
        for n in tree.nodes:
            if n.mute:
                continue
            if n.bl_idname == 'ShaderNodeEmission' and _live(n.inputs.get("Strength")) and \
                    _live(n.inputs.get("Color")):
                return True
            if n.bl_idname == 'ShaderNodeBsdfPrincipled' and _live(n.inputs.get("Emission Strength")) and \
                    _live(n.inputs.get("Emission Color") or n.inputs.get("Emission")):
                return True
    return False


def infinite_emission(mat):
    """True when an unmuted emission of the material has a NaN or infinite Strength (Blender stores an infinite one
    as the largest float32): Cycles shows no light from it."""
    for tree in trees(node_tree(mat)):
        for n in tree.nodes:
            name = {'ShaderNodeEmission': "Strength", 'ShaderNodeBsdfPrincipled': "Emission Strength"}.get(n.bl_idname)
            sock = n.inputs.get(name) if name and not n.mute else None
            if sock is not None and not sock.is_linked and not abs(float(sock.default_value)) < HUGE_STRENGTH:
                return True
    return False


def is_textured(mat):
    """True when something other than a constant drives the surface color (Cycles must measure it)."""
    return base_color(mat)[0] is not None

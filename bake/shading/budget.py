# SPDX-License-Identifier: GPL-3.0-or-later
"""What a material costs the GPU when Eevee compiles it: texture samplers, mesh attributes and nodes, counted on
its node tree (node groups inlined, as Eevee compiles them), against the limits written in ``bake.schema``
(``EEVEE_MAX_SAMPLERS``, ``EEVEE_MAX_MESH_ATTRIBUTES`` and PRT's share of them).

Counted as Eevee counts them: Image and Environment Texture nodes reading one image share one sampler; every
distinct geometry attribute (Attribute nodes of type Geometry, Color Attribute nodes, UV Map nodes, an Image
Texture's default UV map) is one mesh attribute. Eevee's own passes take some samplers too (measured on this
machine: see ``schema``), which is why a PRT material keeps to ``PRT_MAX_SAMPLERS``.
"""

from dataclasses import dataclass

from .. import schema

_TEXTURES = ('ShaderNodeTexImage', 'ShaderNodeTexEnvironment')


@dataclass(frozen=True)
class MaterialCost:
    samplers: int      # distinct images sampled
    attributes: int    # distinct mesh attributes read (UV maps included)
    nodes: int         # nodes feeding the output, groups inlined (frames, reroutes, group inputs/outputs left out)

    @property
    def fits_eevee(self):
        """True when Eevee links this material (attributes) and leaves PRT's sampler share."""
        return self.attributes <= schema.EEVEE_MAX_MESH_ATTRIBUTES and self.samplers <= schema.EEVEE_MAX_SAMPLERS

    def text(self):
        return (f"{self.samplers} texture sampler{'s' if self.samplers != 1 else ''}, {self.attributes} of Eevee's "
                f"{schema.EEVEE_MAX_MESH_ATTRIBUTES} attributes, {self.nodes} nodes")


def _outputs(tree, group):
    """The nodes a tree's result comes from: its Group Output (``group``), else the material output Eevee uses (one
    for Eevee alone first, as Blender picks it, else the active one for all engines)."""
    if group:
        return [n for n in tree.nodes if n.bl_idname == 'NodeGroupOutput' and n.is_active_output]
    outs = [n for n in tree.nodes if n.bl_idname == 'ShaderNodeOutputMaterial']
    own = [n for n in outs if n.target == 'EEVEE']
    return (own or [n for n in outs if n.target == 'ALL' and n.is_active_output])[:1]


def _walk(tree, group, images, attributes, count, depth=0):
    """Count what feeds the tree's output (nodes whose results are not linked onward are left out, as Eevee's
    shader compiler drops them)."""
    seen, todo = set(), list(_outputs(tree, group))
    while todo:
        node = todo.pop()
        if node.name in seen:
            continue
        seen.add(node.name)
        todo.extend(link.from_node for sock in node.inputs for link in sock.links if not link.is_muted)
        kind = node.bl_idname
        if kind in ('NodeFrame', 'NodeReroute', 'NodeGroupInput', 'NodeGroupOutput', 'ShaderNodeOutputMaterial'):
            continue
        count[0] += 1
        if kind == 'ShaderNodeGroup' and node.node_tree is not None and depth < 32:
            _walk(node.node_tree, True, images, attributes, count, depth + 1)
        elif kind in _TEXTURES and node.image is not None:
            images.add(node.image.name)
            if kind == 'ShaderNodeTexImage' and not node.inputs["Vector"].is_linked:
                attributes.add(("uv", ""))
        elif kind == 'ShaderNodeAttribute' and node.attribute_type == 'GEOMETRY':
            attributes.add(("attr", node.attribute_name))
        elif kind == 'ShaderNodeVertexColor':
            attributes.add(("attr", node.layer_name))
        elif kind == 'ShaderNodeUVMap':
            attributes.add(("uv", node.uv_map))


def material_cost(mat):
    """The :class:`MaterialCost` of what feeds a material's output (None material or no tree: all zero)."""
    images, attributes, count = set(), set(), [0]
    if mat is not None and mat.node_tree is not None:
        _walk(mat.node_tree, False, images, attributes, count)
    return MaterialCost(len(images), len(attributes), count[0])

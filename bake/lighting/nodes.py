# SPDX-License-Identifier: GPL-3.0-or-later
"""Node trees built by the add-on. The shared lighting group holds the scene's SH lighting.

"PRT Lighting" (a shader node group) has one Vector output per SH coefficient, named ``L<i>`` with i = l(l+1)+m,
whose X, Y, Z are the coefficient's R, G, B. Inside, each coefficient is a Combine XYZ node named ``L<i>`` (signed
values: an RGB node would clamp negatives to 0). One change, or one keyframe, of this group relights every material
that uses it.
"""

import bpy
import numpy as np

from .. import schema
from ..errors import WorldError

GROUP_NAME = schema.LIGHTING_GROUP_NAME
_OUT = "Group Output"
FLOAT32_MAX = float(np.finfo(np.float32).max)


def require_finite(values, what):
    """``values`` (a number or an array) as float64 when every value is finite and within float32 (what a node
    socket holds; Blender stores an infinite float property as the largest float32), else WorldError naming
    ``what``."""
    a = np.asarray(values, dtype=np.float64)
    with np.errstate(invalid="ignore"):
        ok = bool(np.all(np.abs(a) < FLOAT32_MAX))       # False for NaN too
    if not ok:
        raise WorldError(f"{what} is not finite (NaN or infinite: set by a script or a driver?): set a finite "
                         "value, then try again")
    return a


def coefficient_label(i):
    l = int(i ** 0.5)
    m = i - l * (l + 1)
    return f"L{l},{m:+d}" if m else f"L{l},0"


def _interface_outputs(group):
    return [item for item in group.interface.items_tree
            if getattr(item, "item_type", "SOCKET") == 'SOCKET' and item.in_out == 'OUTPUT']


def lighting_group(count):
    """The shared lighting group, as is when it already holds ``count`` coefficients (the live-update fast path),
    else via :func:`ensure_lighting_group`."""
    group = bpy.data.node_groups.get(GROUP_NAME)
    if group is not None and group.bl_idname == 'ShaderNodeTree' and group.nodes.get(f"L{count - 1}") is not None \
            and group.nodes.get(_OUT) is not None:
        return group
    return ensure_lighting_group(count)


def lighting_group_conflict():
    """A message when the name of the shared lighting group is taken by another kind of node group, else None."""
    group = bpy.data.node_groups.get(GROUP_NAME)
    if group is not None and group.bl_idname != 'ShaderNodeTree':
        return (f"A {group.bl_idname.replace('NodeTree', '').lower()} node group is named '{GROUP_NAME}', the name "
                "PRT Bake needs for its lighting group: rename that node group")
    return None


def check_lighting_group():
    """Raise WorldError (before anything is written) when the lighting group's name is taken by another kind of
    node group."""
    conflict = lighting_group_conflict()
    if conflict:
        raise WorldError(conflict)


def current_group(name, key, stamp):
    """The node group ``name`` when its ``key`` property is ``stamp`` (it is built as the caller needs it now), else
    None after removing an outdated group of that name: the caller builds it again and stamps it (``group[key] =
    stamp``). The one lifecycle of the add-on's node groups (look up, compare the stamp, remove, rebuild, stamp);
    ``envmap.ensure_group`` alone rebuilds inside the same datablock instead, so that materials keep pointing at it."""
    group = bpy.data.node_groups.get(name)
    if group is not None and group.get(key) == stamp:
        return group
    if group is not None:
        bpy.data.node_groups.remove(group)
    return None


def ensure_lighting_group(count):
    """The shared lighting node group with at least ``count`` coefficient outputs (created or grown as needed).

    Raises ``errors.WorldError`` (a message for the user) when another kind of node group has its name.
    """
    check_lighting_group()
    group = bpy.data.node_groups.get(GROUP_NAME)
    if group is None:
        group = bpy.data.node_groups.new(GROUP_NAME, 'ShaderNodeTree')
        group.use_fake_user = True
    nodes = group.nodes
    out = nodes.get(_OUT)
    if out is None:
        out = nodes.new('NodeGroupOutput')
        out.name = _OUT
    have = {item.name for item in _interface_outputs(group)}
    linked = {link.to_socket.name for link in group.links if link.to_node == out}   # one pass over the links
    for i in range(count):
        name = f"L{i}"
        if name not in have:
            sock = group.interface.new_socket(name, in_out='OUTPUT', socket_type='NodeSocketVector')
            sock.description = f"SH lighting coefficient {coefficient_label(i)} (X, Y, Z = R, G, B)"
        node = nodes.get(name)
        if node is None:
            l = int(i ** 0.5)
            m = i - l * (l + 1)
            frame = _band_frame(group, l)
            node = nodes.new('ShaderNodeCombineXYZ')
            node.name = name
            node.label = coefficient_label(i)
            node.parent = frame
            node.location = (200.0 * (m + l), -170.0 * l)
            node.hide = False
        if name not in linked:
            group.links.new(node.outputs[0], out.inputs[name])
    out.location = (200.0 * (2 * _order_of(count)) + 200.0, 0.0)
    return group


def _order_of(count):
    n = int(round(count ** 0.5))
    return n if n * n >= count else n + 1


def _band_frame(group, l):
    name = f"Band {l}"
    frame = group.nodes.get(name)
    if frame is None:
        frame = group.nodes.new('NodeFrame')
        frame.name = name
        frame.label = f"Band l = {l}"
    return frame


def set_lighting_values(group, coeffs):
    """Write (n*n, 3) coefficients into the group; coefficients beyond n*n are set to zero.

    Sockets are written with ``foreach_set`` (~100x faster than one RNA assignment per value, which tags a node tree
    update each time); one ordinary assignment at the end tags the update once so the viewport redraws.
    Non-finite values raise WorldError before anything is written (:func:`require_finite`).
    """
    coeffs = require_finite(coeffs, "The SH lighting")
    nodes = group.nodes
    k = coeffs.shape[0]
    last = None
    i = 0
    while (node := nodes.get(f"L{i}")) is not None:
        rgb = [float(v) for v in coeffs[i]] if i < k else [0.0, 0.0, 0.0]
        node.inputs.foreach_set("default_value", rgb)
        last = (node, rgb)
        i += 1
    if last is not None:
        node, rgb = last
        node.inputs[2].default_value = rgb[2]


def group_values(group=None):
    """The coefficients currently held by the group (count, 3), as node values (no animation evaluated)."""
    group = group or bpy.data.node_groups.get(GROUP_NAME)
    if group is None:
        return None
    vals = []
    i = 0
    while (node := group.nodes.get(f"L{i}")) is not None:
        vals.append([node.inputs[c].default_value for c in range(3)])
        i += 1
    return np.array(vals, dtype=np.float64).reshape(-1, 3)


def ensure_sun_outputs(group, count):
    """Split suns: outputs ``Sun<s>`` (Vector, XYZ = RGB flux of sun s) for s < count, one Combine XYZ node each
    (created as needed, zero until :func:`set_sun_values`). The transfer groups multiply them by the sun transfer."""
    nodes = group.nodes
    out = nodes.get(_OUT)
    for s in range(count):
        name = f"Sun{s}"
        if nodes.get(name) is not None:
            continue
        if not any(item.name == name for item in _interface_outputs(group)):
            sock = group.interface.new_socket(name, in_out='OUTPUT', socket_type='NodeSocketVector')
            sock.description = f"Split sun {s}: RGB flux (X, Y, Z = R, G, B)"
        node = nodes.new('ShaderNodeCombineXYZ')
        node.name = name
        node.label = f"Sun {s} flux"
        node.location = (-300.0, -200.0 * s)
        group.links.new(node.outputs[0], out.inputs[name])
    return group


def set_sun_values(group, fluxes):
    """Write the split suns' RGB fluxes (suns, 3) into ``Sun<s>``; further existing suns are set to zero.
    Non-finite fluxes raise WorldError before anything is written."""
    fluxes = require_finite(fluxes, "The split suns' flux")
    ensure_sun_outputs(group, len(fluxes))
    s = 0
    while (node := group.nodes.get(f"Sun{s}")) is not None:
        rgb = [float(v) for v in fluxes[s][:3]] if s < len(fluxes) else [0.0, 0.0, 0.0]
        for c in range(3):
            node.inputs[c].default_value = rgb[c]
        s += 1


def _sun_path(s, c):
    return f'nodes["Sun{s}"].inputs[{c}].default_value'


def _lamp_drivers(group):
    """{(data path, index): (the light datablock name, its Emission node's name or None)} of the lamp drivers on
    the group's ``Sun<s>`` values."""
    out = {}
    for fc in (group.animation_data.drivers if group.animation_data else ()):
        v, s = fc.driver.variables.get("e"), fc.driver.variables.get("s")
        if fc.data_path.startswith('nodes["Sun') and v is not None and v.targets[0].id is not None:
            node = s.targets[0].data_path.split('"')[1] if s is not None else None
            out[(fc.data_path, fc.array_index)] = (v.targets[0].id.name, node)
    return out


def driven_paths(group):
    """The data paths of the group's driven values (the lamps' ``Sun<s>``: never keyed)."""
    return {fc.data_path for fc in group.animation_data.drivers} if group.animation_data else set()


def drive_sun_values(group, first, lights, emissions=None):
    """Drive ``Sun<first + j>`` by the light datablock ``lights[j]``: each channel = Power (Strength) x Color
    (x 2^Exposure where Blender has it; x the Color and Strength of the Emission node named ``emissions[j]``, when
    not None), a driver per channel, so the materials follow a lamp in every frame of a
    render and in the viewport with no handler (a keyed lamp included). Slots no lamp drives lose their drivers;
    nothing changes when the drivers are already those (a depsgraph handler calls this on every update)."""
    emissions = list(emissions) if emissions is not None else [None] * len(lights)
    want = {(_sun_path(first + j, c), 0): (light.name, emissions[j]) for j, light in enumerate(lights)
            for c in range(3)}
    if _lamp_drivers(group) == want:
        return False
    for (path, _i) in _lamp_drivers(group):
        group.driver_remove(path)
    ensure_sun_outputs(group, first + len(lights))
    for j, (light, emission) in enumerate(zip(lights, emissions)):
        for c in range(3):
            d = group.driver_add(_sun_path(first + j, c)).driver
            d.type = 'SCRIPTED'
            terms = [("e", "energy"), ("c", f"color[{c}]")]
            if hasattr(light, "exposure"):
                terms.append(("x", "exposure"))
            if emission is not None:
                node = f'node_tree.nodes["{emission}"]'
                terms += [("s", f'{node}.inputs["Strength"].default_value'),
                          ("k", f'{node}.inputs["Color"].default_value[{c}]')]
            d.expression = " * ".join("pow(2, x)" if n == "x" else n for n, _p in terms)
            for name, path in terms:
                v = d.variables.new()
                v.name, v.type = name, 'SINGLE_PROP'
                v.targets[0].id_type = 'LIGHT'
                v.targets[0].id = light
                v.targets[0].data_path = path
    return True


# The prefiltered environment groups of glossy materials (``bake.lighting.envmap``) follow the lighting's rotation and strength.
ENV_ROTATION_NODE = "PRT Environment Rotation"
ENV_STRENGTH_NODE = "PRT Environment Strength"
ENV_SCALE_KEY = "prt_env_scale"


def set_environment_rotation(scene):
    """Set every prefiltered environment group's rotation to ``scene.prt.env_rotation`` and its multiplier to the
    world's Background strength times ``scene.prt.strength``."""
    for group in bpy.data.node_groups:
        rot = group.nodes.get(ENV_ROTATION_NODE) if ENV_SCALE_KEY in group else None
        if rot is None:
            continue
        rot.inputs["Rotation"].default_value = tuple(scene.prt.env_rotation)
        scale = np.asarray(group[ENV_SCALE_KEY], dtype=np.float64) * float(scene.prt.strength)
        group.nodes[ENV_STRENGTH_NODE].inputs[1].default_value = tuple(float(s) for s in scale)

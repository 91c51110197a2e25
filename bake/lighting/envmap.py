# SPDX-License-Identifier: GPL-3.0-or-later
"""Prefiltered environment images for sharp glossy lobes, and the shared node group that looks them up.

Where SH truncation loses a sharp lobe's detail (``glossy.plan`` decides), the glossy part looks the world's HDRI
up directly: the image convolved with the GGX lobe (``sh.prefilter``) at a roughness, stored as a packed float image
"PRT Prefiltered r<r>" and read by the shared group "PRT Environment r<r>" (Direction -> Radiance): the direction
rotated by the inverse ``env_rotation`` (a Vector Rotate node whose angles ``nodes.set_environment_rotation`` keeps
in step with the lighting), then the world's own Mapping lookup, an Environment Texture (Linear) and the Background
strength times ``scene.prt.strength``.

Only Environment Texture worlds (``world.analyze`` kind ``IMAGE``) have an image to prefilter; other worlds keep SH.
The image is built from the world's HDRI; converting new lighting from another HDRI (``glossy.refresh_images``,
called by Convert World and Load HDRI) or Setup Shading refills the image and the group in place, so the materials
need no rebuild (rotation and strength stay live).
"""

import bpy
import numpy as np

from ... import sh
from ...sh import prefilter
from ..errors import WorldError
from . import nodes, world

KEY = "prt_env"
VERSION = 1
SOURCE_WIDTH = 1024       # the HDRI is box-averaged to this before prefiltering (lobes >= roughness 0.1 need no more)
DECISION_ORDER = 24       # SH order of the world projection that predicts what order 8 loses
ROUGHNESS_KEY = "prt_roughness"     # on each environment group: the roughness its image is prefiltered at


class Environment:
    """The world's radiance as an equirect array (raw, before the Background strength) and how it is looked up."""

    def __init__(self, pixels, lookup, scale, name):
        self.pixels = pixels
        self.lookup = np.asarray(lookup, dtype=np.float64)
        self.scale = np.asarray(scale, dtype=np.float64)
        self.name = name
        self._coeffs = None

    def coeffs(self):
        """High-order SH of the (unscaled) map, to predict truncation errors of a lighting order."""
        if self._coeffs is None:
            self._coeffs = sh.project_equirect(prefilter.box_down(self.pixels, 256), DECISION_ORDER)
        return self._coeffs


def environment(scene):
    """The scene world's Environment Texture as an :class:`Environment`, or None (other worlds, unreadable images)."""
    try:
        src = world.analyze(scene)
        if src.kind != 'IMAGE':
            return None
        px = np.asarray(world.image_pixels(src.image, max_width=SOURCE_WIDTH), dtype=np.float64)
    except WorldError:
        return None
    px, _bad, _neg = world.sanitize(px)
    if src.projection == 'MIRROR_BALL':
        px = world.mirror_ball_to_equirect(px)
    return Environment(px, src.lookup, src.scale, src.image.name)


def _tag(env, roughness):
    return f"{env.name}|{env.pixels.shape}|{float(env.pixels.sum()):.9g}|{roughness:.3f}"


def image_name(roughness):
    return f"PRT Prefiltered r{roughness:.2f}"


def ensure_image(env, roughness):
    """The packed float image of ``env`` prefiltered at ``roughness``: refilled in place (the same datablock, so the
    groups reading it stay valid) when the world's image changed."""
    name, tag = image_name(roughness), _tag(env, roughness)
    img = bpy.data.images.get(name)
    if img is not None and img.get(KEY) == tag:
        return img
    out = prefilter.prefilter(env.pixels, roughness)
    h, w = out.shape[:2]
    if img is None or not img.is_float:
        img = bpy.data.images.new(name, w, h, alpha=True, float_buffer=True)
    elif tuple(img.size) != (w, h):
        img.scale(w, h)
    rgba = np.ones((h, w, 4), dtype=np.float32)
    rgba[..., :3] = out[::-1]                  # Blender's row 0 is the bottom
    img.pixels.foreach_set(rgba.ravel())
    img.pack()
    img[KEY] = tag
    return img


def group_name(roughness):
    return f"PRT Environment r{roughness:.2f}"


def ensure_group(env, roughness, scene):
    """Shared group Direction -> Radiance: the prefiltered image of ``env`` at ``roughness`` (module docstring)."""
    img = ensure_image(env, roughness)
    name = group_name(roughness)
    g = bpy.data.node_groups.get(name)
    if g is not None and g.get(KEY) == img[KEY] and g.get("lookup") == _lookup_tag(env):
        nodes.set_environment_rotation(scene)
        return g
    if g is None:
        g = bpy.data.node_groups.new(name, 'ShaderNodeTree')
        g.interface.new_socket("Direction", in_out='INPUT', socket_type='NodeSocketVector')
        g.interface.new_socket("Radiance", in_out='OUTPUT', socket_type='NodeSocketVector')
    g.nodes.clear()               # rebuilt inside the same datablock: the materials' group nodes keep pointing at it
    gin, gout = g.nodes.new('NodeGroupInput'), g.nodes.new('NodeGroupOutput')
    rot = g.nodes.new('ShaderNodeVectorRotate')
    rot.name = nodes.ENV_ROTATION_NODE
    rot.rotation_type, rot.invert = 'EULER_XYZ', True
    g.links.new(gin.outputs[0], rot.inputs["Vector"])
    vec = _apply_lookup(g, rot.outputs[0], env.lookup)
    tex = g.nodes.new('ShaderNodeTexEnvironment')
    tex.image, tex.interpolation = img, 'Linear'
    g.links.new(vec, tex.inputs["Vector"])
    mul = g.nodes.new('ShaderNodeVectorMath')
    mul.operation, mul.name = 'MULTIPLY', nodes.ENV_STRENGTH_NODE
    g.links.new(tex.outputs["Color"], mul.inputs[0])
    g.links.new(mul.outputs["Vector"], gout.inputs[0])
    g[KEY], g["lookup"], g[nodes.ENV_SCALE_KEY] = img[KEY], _lookup_tag(env), [float(s) for s in env.scale]
    g[ROUGHNESS_KEY] = float(roughness)
    for i, n in enumerate((gin, rot, tex, mul, gout)):
        n.location = (200 * i, 0)
    nodes.set_environment_rotation(scene)
    return g


def _lookup_tag(env):
    return ",".join(f"{v:.9g}" for v in env.lookup.ravel())


def _apply_lookup(g, vec, lookup):
    """lookup @ vec in nodes (three dot products), or vec itself when the world has no Mapping."""
    if np.allclose(lookup, np.eye(3), atol=1e-12):
        return vec
    comb = g.nodes.new('ShaderNodeCombineXYZ')
    for i in range(3):
        dot = g.nodes.new('ShaderNodeVectorMath')
        dot.operation = 'DOT_PRODUCT'
        dot.inputs[1].default_value = tuple(float(x) for x in lookup[i])
        g.links.new(vec, dot.inputs[0])
        g.links.new(dot.outputs["Value"], comb.inputs[i])
    return comb.outputs[0]


def groups():
    """The shared environment groups in the file (each reads one prefiltered image)."""
    return [g for g in bpy.data.node_groups if g.get(KEY) is not None and g.get(ROUGHNESS_KEY) is not None]


def cost(roughness):
    """(nodes, textures) of the shared environment group of a roughness (0, 0 when it does not exist)."""
    g = bpy.data.node_groups.get(group_name(roughness))
    return (0, 0) if g is None else (len(g.nodes), 1)

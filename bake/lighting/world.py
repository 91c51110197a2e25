# SPDX-License-Identifier: GPL-3.0-or-later
"""Read ``scene.world`` the way Cycles renders it, and convert it to SH lighting.

Three paths, chosen by :func:`analyze`:
- ``IMAGE``: World Output <- Background <- Environment Texture (equirectangular or mirror ball), optionally through a
  Mapping node (Point, Texture or Vector type; rotation and uniform scale; Generated or no Texture Coordinate).
  The image's pixels are projected directly; the Mapping rotation is applied with ``sh.rotation`` and the Background
  Strength (and a constant color multiplier, if any) scales the result.
- ``COLOR``: a constant Background color: one analytic coefficient.
- ``RENDER``: anything else (Sky Texture, gradients, mixes): Cycles renders the world to an equirectangular image with
  a panoramic camera, which is then projected. A Sky Texture's sun disc (far smaller than a pixel) is rendered off
  and added back as an exact directional term: its direction from the node's elevation/rotation, its flux (RGB
  integral of the disc's radiance) measured from a narrow perspective render of the disc, on minus off.

Errors a user can fix raise :class:`WorldError` with a message that says what to do; nothing is changed then.
"""

import hashlib
import math
import os
import tempfile
import time
import zlib

import numpy as np

from ... import sh
from .. import schema
from ..errors import WorldError
from . import lighting

import bpy as _bpy

_HAS_USE_NODES = _bpy.app.version < (5, 0, 0)   # 5.0 deprecates World.use_nodes: worlds always use nodes
MAX_PROJECT_WIDTH = 4096   # wider maps are box-averaged 2x2 (flux preserving) before projection


class WorldSource:
    """What :func:`analyze` found: kind ('IMAGE', 'COLOR', 'RENDER') and the parameters of that path."""

    def __init__(self, kind, **kw):
        self.kind = kind
        self.image = kw.get("image")
        self.projection = kw.get("projection", 'EQUIRECTANGULAR')
        self.lookup = kw.get("lookup", np.eye(3))   # env texture looked up at lookup @ d for world direction d
        self.scale = kw.get("scale", np.ones(3))    # RGB multiplier (Background strength x constant colors)
        self.color = kw.get("color")
        self.reason = kw.get("reason", "")

    def describe(self):
        if self.kind == 'IMAGE':
            return self.image.name
        if self.kind == 'COLOR':
            return "color"
        return "rendered"


# ----------------------------------------------------------------------------------------------------------------
# Analysis of the world node tree

def _active_output(tree):
    outs = [n for n in tree.nodes if n.bl_idname == 'ShaderNodeOutputWorld']
    if not outs:
        return None
    for n in outs:
        if n.is_active_output and n.target in {'ALL', 'CYCLES'}:
            return n
    for n in outs:
        if n.target in {'ALL', 'CYCLES'}:
            return n
    return outs[0]


def _link_from(socket):
    """The (node, output socket) feeding an input socket, skipping reroutes and muted links; or (None, None)."""
    while socket.is_linked:
        link = socket.links[0]
        if link.is_muted or not link.is_valid:
            return None, None
        node = link.from_node
        if node.bl_idname == 'NodeReroute':
            socket = node.inputs[0]
            continue
        if node.mute:
            return None, None
        return node, link.from_socket
    return None, None


def _euler_matrix(rot):
    from mathutils import Euler
    return np.array(Euler(tuple(rot), 'XYZ').to_matrix(), dtype=np.float64)


def _mapping_lookup(node):
    """Direction transform of a Mapping node as a 3x3 matrix, or a reason string when it is not a rotation."""
    vtype = node.vector_type
    loc_in, rot_in, scale_in = node.inputs.get("Location"), node.inputs["Rotation"], node.inputs["Scale"]
    for s in (rot_in, scale_in) + ((loc_in,) if loc_in is not None else ()):
        if s.is_linked:
            return f"the Mapping node's {s.name} is linked"
    R = _euler_matrix(rot_in.default_value)
    S = np.array(scale_in.default_value, dtype=np.float64)
    if vtype in {'POINT', 'TEXTURE'} and loc_in is not None and np.any(np.abs(loc_in.default_value) > 1e-12):
        return "the Mapping node has a Location offset"
    if vtype == 'NORMAL':
        return "Mapping of type Normal"
    if np.any(S <= 0) or np.ptp(S) > 1e-9 * max(1.0, float(np.max(np.abs(S)))):
        return "the Mapping node has a non-uniform or negative scale"
    # A uniform positive scale does not change the normalized lookup direction.
    if vtype == 'TEXTURE':
        return R.T
    return R


def light_sampled(scene):
    """Whether Cycles light-samples ``scene.world`` (the world's MIS): a world that varies over directions, its
    Sampling Method not None. A constant color is not (Cycles disables the world's MIS there: ``scene/light.cpp``,
    ``has_surface_spatial_varying``); then only BSDF samples see it (``bake.transfer.lune``)."""
    world = scene.world
    if world is None:
        return False
    settings = world.get("cycles")            # (not world.cycles: reading it adds Cycles' settings on 4.2)
    if settings is not None and settings.get("sampling_method", 1) == 0:        # 'NONE'
        return False
    try:
        return analyze(scene).kind != 'COLOR'
    except WorldError:
        return True


def analyze(scene):
    """Find how ``scene.world`` lights the scene; raises WorldError when it cannot be converted at all."""
    world = scene.world
    if world is None:
        raise WorldError("The scene has no world: add one in the World properties, or use Load HDRI")
    if world.node_tree is None or (_HAS_USE_NODES and not world.use_nodes):
        # Without nodes (Blender < 5.0) Cycles renders the plain world color.
        return WorldSource('COLOR', color=np.array(world.color[:3], dtype=np.float64))
    tree = world.node_tree
    out = _active_output(tree)
    if out is None:
        raise WorldError(f"World '{world.name}' has no World Output node: add one, connected to a Background")
    node, _sock = _link_from(out.inputs["Surface"])
    if node is None:
        if out.inputs["Surface"].is_linked:
            return WorldSource('RENDER', reason="a muted link or node feeds the World Output")
        # Nothing connected: Cycles renders black.
        return WorldSource('COLOR', color=np.zeros(3))
    if node.bl_idname != 'ShaderNodeBackground':
        return WorldSource('RENDER', reason=f"the World Output is fed by a {node.bl_label} node")
    strength_in = node.inputs["Strength"]
    if strength_in.is_linked:
        return WorldSource('RENDER', reason="the Background Strength is linked")
    strength = float(lighting.require_finite(strength_in.default_value,
                                             f"World '{world.name}': the Background node's Strength"))
    color_in = node.inputs["Color"]
    src, _ = _link_from(color_in)
    if src is None:
        if color_in.is_linked:
            return WorldSource('RENDER', reason="a muted node feeds the Background color")
        color = lighting.require_finite(color_in.default_value[:3], f"World '{world.name}': the Background color")
        return WorldSource('COLOR', color=color * strength)
    if src.bl_idname != 'ShaderNodeTexEnvironment':
        return WorldSource('RENDER', reason=f"the Background color comes from a {src.bl_label} node")
    image = src.image
    if image is None:
        raise WorldError(f"The Environment Texture node '{src.name}' has no image: open an HDRI in it")
    if src.projection not in {'EQUIRECTANGULAR', 'MIRROR_BALL'}:
        raise WorldError(f"Environment Texture projection '{src.projection}' is not supported")
    lookup = np.eye(3)
    vec_node, vec_sock = _link_from(src.inputs["Vector"])
    if vec_node is None and src.inputs["Vector"].is_linked:
        return WorldSource('RENDER', reason="a muted node feeds the Environment Texture vector")
    if vec_node is not None and vec_node.bl_idname == 'ShaderNodeMapping':
        m = _mapping_lookup(vec_node)
        if isinstance(m, str):
            return WorldSource('RENDER', reason=m)
        lookup = m
        vec_node, vec_sock = _link_from(vec_node.inputs["Vector"])
    if vec_node is not None:
        if not (vec_node.bl_idname == 'ShaderNodeTexCoord' and vec_sock.name == 'Generated'):
            return WorldSource('RENDER', reason=f"the texture vector comes from {vec_node.bl_label}")
    return WorldSource('IMAGE', image=image, projection=src.projection, lookup=lookup,
                       scale=np.full(3, strength))


# ----------------------------------------------------------------------------------------------------------------
# Pixels

def _srgb_to_linear(x):
    x = np.asarray(x, dtype=np.float32)
    return np.where(x <= 0.04045, x / 12.92, ((np.maximum(x, 0.04045) + 0.055) / 1.055) ** 2.4).astype(np.float32)


def image_pixels(image, max_width=None):
    """Linear RGB pixels (H, W, 3) float32 with row 0 at the top (+Z), as Cycles sees the image.

    With ``max_width``, an image wider than that is box-averaged 2x2 (flux preserving, in place in the read buffer:
    no further large allocation) until it fits; SH orders up to 16 need nowhere near 8K. The result may be a strided
    view: callers must not assume a contiguous array.
    """
    if image.source == 'FILE' and image.packed_file is None:
        path = image.filepath_from_user() if hasattr(image, "filepath_from_user") else image.filepath
        import bpy
        path = bpy.path.abspath(path)
        if not os.path.isfile(path):
            raise WorldError(f"The image file of '{image.name}' is missing: {path!r}. Relink it "
                             "(File > External Data) or open another HDRI")
    w, h = image.size
    if w == 0 or h == 0 or not image.has_data and not _try_load(image):
        raise WorldError(f"Image '{image.name}' has no pixels (it could not be loaded)")
    w, h = image.size
    ch = image.channels
    buf = np.empty(w * h * ch, dtype=np.float32)
    image.pixels.foreach_get(buf)
    px = buf.reshape(h, w, ch)
    if max_width:
        px = _halve_in_place(px, max_width)
    px = px[::-1]
    if ch >= 3:
        rgb = px[..., :3]
    else:
        rgb = np.repeat(px[..., :1], 3, axis=2)
    if not image.is_float and image.colorspace_settings.name == 'sRGB':
        rgb = _srgb_to_linear(rgb)
    return rgb


def _halve_in_place(px, max_width):
    """2x2 box average, repeated while wider than max_width, writing into px itself; returns a view."""
    scale = 1.0
    while px.shape[1] > max_width and px.shape[0] % 2 == 0 and px.shape[1] % 2 == 0:
        even = px[0::2]
        np.add(even, px[1::2], out=even)
        left = even[:, 0::2]
        np.add(left, even[:, 1::2], out=left)
        px = left
        scale *= 0.25
    if scale != 1.0:
        px *= np.float32(scale)
    return px


def _try_load(image):
    """Make Blender load an image's pixels (has_data stays False until something reads them); True on success."""
    try:
        if image.source == 'FILE':
            image.reload()
        image.pixels[0]
    except (RuntimeError, IndexError, ReferenceError):
        return False
    return image.has_data and image.size[0] > 0


def sanitize(pixels):
    """Replace non-finite pixels by 0; returns (pixels, non-finite count, count of significant negative values).

    Negative values are kept (they are data, and Cycles uses them); they are counted only when their energy exceeds
    1e-4 of the positive energy, so compression noise in ordinary HDRIs raises no warning.
    """
    bad = ~np.isfinite(pixels)
    nbad = int(np.count_nonzero(bad))
    if nbad:
        pixels = np.where(bad, np.float32(0.0), pixels)
    neg = pixels < 0
    nneg = int(np.count_nonzero(neg))
    if nneg:
        # Lossy EXR compression leaves tiny negative values in many HDRIs: only report negatives that matter
        # (more than 0.01% of the positive energy).
        neg_energy = -float(np.sum(pixels[neg], dtype=np.float64))
        pos_energy = float(np.sum(np.maximum(pixels, 0), dtype=np.float64))
        if neg_energy <= 1e-4 * pos_energy:
            nneg = 0
    return pixels, nbad, nneg


def mirror_ball_to_equirect(pixels, height=None):
    """Resample a mirror-ball image (H, W, C; row 0 top) to an equirectangular map (bilinear), as Cycles maps it."""
    h, w, c = pixels.shape
    H = height or max(8, min(h, 1024) // 2 * 2)
    d = sh.equirect_directions(H, 2 * H).reshape(-1, 3)
    # Cycles direction_to_mirrorball: y -= 1; d /= 2 sqrt(max(-y/2, 0)); u = (x+1)/2, v = (z+1)/2.
    x, y, z = d[:, 0], d[:, 1] - 1.0, d[:, 2]
    div = 2.0 * np.sqrt(np.maximum(-0.5 * y, 0.0))
    div = np.where(div > 0, div, 1.0)
    u = 0.5 * (x / div + 1.0)
    v = 0.5 * (z / div + 1.0)
    # image coordinates: v = 0 at the bottom row
    fx = np.clip(u * w - 0.5, 0, w - 1)
    fy = np.clip((1.0 - v) * h - 0.5, 0, h - 1)
    x0, y0 = np.floor(fx).astype(int), np.floor(fy).astype(int)
    x1, y1 = np.minimum(x0 + 1, w - 1), np.minimum(y0 + 1, h - 1)
    tx, ty = (fx - x0)[:, None], (fy - y0)[:, None]
    p = pixels.astype(np.float64)
    out = (p[y0, x0] * (1 - tx) * (1 - ty) + p[y0, x1] * tx * (1 - ty)
           + p[y1, x0] * (1 - tx) * ty + p[y1, x1] * tx * ty)
    return out.reshape(H, 2 * H, c)


# ----------------------------------------------------------------------------------------------------------------
# Hash of the inputs

def input_hash(scene, source, order, extra=()):
    """A hash of everything the conversion depends on, so an unchanged world is not converted again."""
    h = hashlib.sha1()
    h.update(f"v1|{source.kind}|{order}|{source.projection}|".encode())
    h.update(np.asarray(source.lookup, dtype=np.float64).round(12).tobytes())
    h.update(np.asarray(source.scale, dtype=np.float64).round(12).tobytes())
    if source.color is not None:
        h.update(np.asarray(source.color, dtype=np.float64).tobytes())
    img = source.image
    if img is not None:
        h.update(f"{img.name}|{img.filepath}|{tuple(img.size)}|{img.source}|{img.colorspace_settings.name}|"
                 f"{img.is_float}|{img.packed_file.size if img.packed_file else -1}".encode())
        try:
            import bpy
            st = os.stat(bpy.path.abspath(img.filepath))
            h.update(f"{st.st_mtime_ns}|{st.st_size}".encode())
        except (OSError, ValueError):
            pass
        if img.is_dirty or img.source == 'GENERATED':
            buf = np.empty(len(img.pixels), dtype=np.float32)
            img.pixels.foreach_get(buf)
            h.update(zlib.crc32(buf.tobytes()).to_bytes(4, "little"))
    if source.kind == 'RENDER':
        # Everything in the world tree: node types, settings and socket values.
        h.update(_tree_signature(scene.world.node_tree).encode())
    for e in extra:
        h.update(repr(e).encode())
    return h.hexdigest()


def _tree_signature(tree):
    parts = []
    for n in sorted(tree.nodes, key=lambda n: n.name):
        parts.append(f"{n.name}:{n.bl_idname}:{n.mute}")
        for prop in n.bl_rna.properties:
            if prop.identifier in {"rna_type", "location", "width", "height", "dimensions", "select", "name",
                                   "label", "color", "use_custom_color", "show_options", "show_preview", "hide",
                                   "show_texture", "parent", "location_absolute", "warning_propagation"}:
                continue
            if prop.type in {'POINTER', 'COLLECTION'}:
                if prop.type == 'POINTER':
                    v = getattr(n, prop.identifier, None)
                    parts.append(f"{prop.identifier}={getattr(v, 'name', None)}")
                continue
            try:
                v = getattr(n, prop.identifier)
                parts.append(f"{prop.identifier}={v[:] if hasattr(v, '__len__') and not isinstance(v, str) else v}")
            except Exception:
                pass
        for s in n.inputs:
            if hasattr(s, "default_value") and not s.is_linked:
                v = s.default_value
                parts.append(f"{s.identifier}={tuple(v) if hasattr(v, '__len__') else v}")
    for link in tree.links:
        parts.append(f"{link.from_node.name}.{link.from_socket.identifier}>{link.to_node.name}."
                     f"{link.to_socket.identifier}:{link.is_muted}")
    return "|".join(parts)


# ----------------------------------------------------------------------------------------------------------------
# Rendering a procedural world

def render_world(scene, width=512, samples=32, progress=None):
    """Render ``scene.world`` with Cycles to an equirectangular (width/2, width, 3) float32 array, row 0 at top."""
    width = max(8, int(width) // 2 * 2)

    def camera(cam_obj, cam_data):
        cam_data.type = 'PANO'
        if hasattr(cam_data, "panorama_type"):
            cam_data.panorama_type = 'EQUIRECTANGULAR'
        else:
            cam_data.cycles.panorama_type = 'EQUIRECTANGULAR'
        # Looking along +X with +Z up puts +X at the image centre, as the Environment Texture does.
        cam_obj.rotation_euler = (math.pi / 2, 0.0, -math.pi / 2)

    if progress:
        progress(f"rendering world '{scene.world.name}' {width}x{width // 2} at {samples} spp")
    return _render(scene, camera, width, width // 2, samples)


def render_patch(scene, direction, fov, size=48, samples=16):
    """Render the world seen by a square perspective camera looking along ``direction`` with field of view ``fov``.

    Returns (pixels (size, size, 3) float32, per-pixel solid angles (size, size)): sum(pixels * solid angles) is
    the integral of the radiance over the patch.
    """
    from mathutils import Vector

    def camera(cam_obj, cam_data):
        cam_data.type = 'PERSP'
        cam_data.lens_unit = 'FOV'
        cam_data.sensor_fit = 'HORIZONTAL'
        cam_data.angle = fov
        cam_obj.rotation_euler = Vector(direction).to_track_quat('-Z', 'Y').to_euler()

    px = _render(scene, camera, size, size, samples)
    # Pinhole with the image plane at distance 1: half-width t = tan(fov/2); pixel solid angle = A / r^3.
    t = math.tan(fov / 2)
    c = (np.arange(size) + 0.5) / size * 2 * t - t
    x, y = np.meshgrid(c, c)
    d_omega = (2 * t / size) ** 2 / (1 + x * x + y * y) ** 1.5
    return px, d_omega


def _render(scene, setup_camera, width, height, samples):
    """Render only ``scene.world`` (a temporary scene sharing it) with Cycles through a temporary camera.

    The temporary scene, camera, image and file are removed afterwards, whatever happens.
    """
    import bpy
    tmp_scene = bpy.data.scenes.new("PRT World Render")
    cam_data = bpy.data.cameras.new("PRT World Camera")
    cam_obj = bpy.data.objects.new("PRT World Camera", cam_data)
    path = os.path.join(tempfile.mkdtemp(prefix="prt_world_"), "world.exr")
    img = None
    try:
        tmp_scene.world = scene.world
        tmp_scene.collection.objects.link(cam_obj)
        tmp_scene.camera = cam_obj
        setup_camera(cam_obj, cam_data)
        r = tmp_scene.render
        r.engine = 'CYCLES'
        r.resolution_x, r.resolution_y, r.resolution_percentage = int(width), int(height), 100
        r.film_transparent = False
        r.use_compositing = False
        r.use_sequencer = False
        r.image_settings.file_format = 'OPEN_EXR'
        r.image_settings.color_depth = '32'
        r.filepath = path
        c = tmp_scene.cycles
        c.device = 'CPU'
        c.samples = int(samples)
        c.use_denoising = False
        c.pixel_filter_type = 'BOX'
        c.filter_width = 1.0
        c.max_bounces = 0
        if hasattr(c, "use_adaptive_sampling"):
            c.use_adaptive_sampling = False
        tmp_scene.view_settings.view_transform = 'Standard'
        tmp_scene.view_settings.look = 'None'
        tmp_scene.view_settings.exposure = 0.0
        tmp_scene.view_settings.gamma = 1.0
        bpy.ops.render.render(write_still=True, scene=tmp_scene.name)
        img = bpy.data.images.load(path, check_existing=False)
        return image_pixels(img)
    finally:
        if img is not None:
            bpy.data.images.remove(img)
        bpy.data.objects.remove(cam_obj)
        bpy.data.cameras.remove(cam_data)
        bpy.data.scenes.remove(tmp_scene)
        try:
            os.remove(path)
            os.rmdir(os.path.dirname(path))
        except OSError:
            pass


# ----------------------------------------------------------------------------------------------------------------
# Sky Texture suns

SUN_SKY_TYPES = {'NISHITA', 'SINGLE_SCATTERING', 'MULTIPLE_SCATTERING'}
SKY_LIMB = 0.6            # Cycles' limb darkening of a Sky Texture's sun disc (svm_sky.h, every sky type with one):
                          # radiance 1 - 0.6 (1 - sqrt(1 - (theta / radius)^2)), theta from the disc's centre


def sky_sun_direction(node):
    """World direction of a Sky Texture's sun (Cycles: rotation 0 puts the sun at +Y, 90 degrees at +X)."""
    el, rot = float(node.sun_elevation), float(node.sun_rotation)
    return np.array([math.cos(el) * math.sin(rot), math.cos(el) * math.cos(rot), math.sin(el)])


def analytic_suns(tree):
    """Sky Texture nodes whose sun disc can be split out as a directional term: the disc is on, the sky type has one,
    and the texture vector is not remapped (so the sun's direction is known)."""
    return [n for n in tree.nodes if n.bl_idname == 'ShaderNodeTexSky' and not n.mute
            and getattr(n, "sky_type", "") in SUN_SKY_TYPES and getattr(n, "sun_disc", False)
            and not (n.inputs.get("Vector") is not None and n.inputs["Vector"].is_linked)]


def sun_flux(scene, node, samples=16):
    """The integral of the rendered radiance of ``node``'s sun disc (RGB), measured by rendering a small patch
    around the sun with the disc on and off (everything downstream - strength, mixes - included)."""
    d = sky_sun_direction(node)
    fov = max(3.0 * float(node.sun_size), math.radians(0.5))
    on, d_omega = render_patch(scene, d, fov, samples=samples)
    node.sun_disc = False
    try:
        off, _ = render_patch(scene, d, fov, samples=samples)
    finally:
        node.sun_disc = True
    diff = (on.astype(np.float64) - off) * d_omega[..., None]
    return d, diff.reshape(-1, 3).sum(axis=0)


# ----------------------------------------------------------------------------------------------------------------
# Conversion

class Conversion:
    """The result of :func:`convert`: coefficients (order**2, 3) and what happened on the way."""

    def __init__(self, coeffs, source, input_hash, warnings, reused=False, seconds=0.0):
        self.coeffs = coeffs
        self.source = source
        self.input_hash = input_hash
        self.warnings = warnings
        self.reused = reused
        self.seconds = seconds


def check_order(order):
    order = int(order)
    if order < 1 or order > schema.MAX_ORDER:
        raise WorldError(f"Order {order} is out of range: PRT Bake supports orders 1 to {schema.MAX_ORDER}")
    return order


def project_source(scene, source, order, render_width=512, render_samples=32, progress=None, suns=None):
    """SH radiance coefficients (order**2, 3) of an analyzed world source, and a list of warnings.

    ``suns``: a list to split suns out into instead of projecting them: an image's dominant sun (``sh.detect_sun``,
    removed from the pixels) and a Sky Texture's measured sun are appended as (world direction (3,), RGB flux (3,),
    disc (angular radius, limb darkening): a Sky Texture's (Sun Size / 2, ``SKY_LIMB``), an image sun's
    (``sh.Sun.radius``, 0)) and left out of the coefficients. None (default): everything is projected.
    """
    warnings = []
    if source.kind == 'COLOR':
        coeffs = np.zeros((order * order, 3))
        coeffs[0] = np.asarray(source.color, dtype=np.float64) * math.sqrt(4.0 * math.pi)
    else:
        if source.kind == 'IMAGE':
            if source.projection == 'MIRROR_BALL':
                px = mirror_ball_to_equirect(image_pixels(source.image))
            else:
                px = image_pixels(source.image, MAX_PROJECT_WIDTH)
        else:
            px, sky_suns = _render_without_suns(scene, render_width, render_samples, progress, warnings)
        px, nbad, nneg = sanitize(px)
        if nbad:
            warnings.append(f"{nbad} non-finite (NaN/Inf) pixel values were replaced by 0")
        if nneg:
            warnings.append(f"{nneg} negative pixel values were kept (they subtract light)")
        h, w = px.shape[:2]
        if w < 2 or h < 1:
            raise WorldError(f"The world image is too small ({w}x{h}) to convert")
        if h < 2 * order - 1:
            warnings.append(f"the world image has only {h} rows: order {order} needs at least {2 * order - 1} for "
                            "an accurate projection")
        image_sun = None
        if suns is not None and source.kind == 'IMAGE':
            px, image_sun = sh.detect_sun(px)
        coeffs = sh.project_equirect(px, order)
        if source.kind == 'IMAGE':
            if not np.allclose(source.lookup, np.eye(3), atol=1e-12):
                # World direction d sees the image at M d: f(w) = E(M w) = E(R'^T w) with R' = M^T.
                coeffs = sh.rotation(source.lookup.T, order) @ coeffs
            coeffs = coeffs * np.asarray(source.scale, dtype=np.float64)[None, :]
            if image_sun is not None:
                # The image direction u is seen from world direction M^T u.
                suns.append((source.lookup.T @ image_sun.direction,
                             image_sun.flux[:3] * np.asarray(source.scale, dtype=np.float64), (image_sun.radius, 0.0)))
        elif suns is not None:
            suns.extend(sky_suns)
        else:
            for direction, flux, _disc in sky_suns:
                # A directional term: the projection of flux * delta(w - s) is flux * y(s).
                coeffs = coeffs + sh.basis(direction, order)[0][:, None] * flux[None, :]
    return coeffs, warnings


def _render_without_suns(scene, width, samples, progress, warnings):
    """Render the world with every Sky Texture sun disc off; return (pixels, [(direction, flux RGB, disc)])."""
    tree = scene.world.node_tree
    nodes = analytic_suns(tree)
    others = [n for n in tree.nodes if n.bl_idname == 'ShaderNodeTexSky' and getattr(n, "sun_disc", False)
              and n not in nodes]
    if others:
        warnings.append("a Sky Texture with a remapped vector keeps its sun disc in the world render, where a "
                        "disc smaller than a pixel is missed or noisy: raise Render Resolution")
    suns = []
    for node in nodes:
        if progress:
            progress(f"measuring the sun of '{node.name}'")
        d, flux = sun_flux(scene, node)
        if np.any(flux > 0):
            suns.append((d, np.maximum(flux, 0.0), (0.5 * float(node.sun_size), SKY_LIMB)))
    for node in nodes:
        node.sun_disc = False
    try:
        px = render_world(scene, width, samples, progress)
    finally:
        for node in nodes:
            node.sun_disc = True
    return px, suns


def convert(scene, order=3, force=False, render_width=None, render_samples=None, progress=None):
    """Convert ``scene.world`` to (order**2, 3) SH radiance coefficients (unrotated by the scene's env rotation).

    Returns a :class:`Conversion`; stores nothing (see :func:`convert_and_store`). Raises WorldError.
    """
    t0 = time.perf_counter()
    order = check_order(order)
    source = analyze(scene)
    settings = scene.prt
    rw = int(render_width or settings.render_resolution)
    rs = int(render_samples or settings.render_samples)
    key = input_hash(scene, source, order, extra=(rw, rs) if source.kind == 'RENDER' else ())
    if not force and key == settings.lighting_hash and lighting.lighting_order(scene) == order:
        return Conversion(lighting.raw_lighting(scene), source, key, [], reused=True)
    coeffs, warnings = project_source(scene, source, order, rw, rs, progress)
    if not np.all(np.isfinite(coeffs)):
        raise WorldError("The world's SH coefficients are not finite: a NaN or infinite value in its nodes (a "
                         "Mapping, a color, a strength set by a script or a driver?) or values too large: set "
                         "finite values")
    return Conversion(np.asarray(coeffs, dtype=np.float64), source, key, warnings,
                      seconds=time.perf_counter() - t0)


def convert_and_store(scene, order=3, force=False, **kw):
    """Convert the world and store the result on the scene (and in the shared node group)."""
    conv = convert(scene, order, force=force, **kw)
    if not conv.reused:
        lighting.store(scene, conv.coeffs, conv.source.describe(), conv.input_hash)
    else:
        lighting.refresh(scene)
    return conv


def setup_hdri_world(filepath, name=None):
    """A new world lighting the scene with the HDRI file (Environment Texture -> Background); returns it.

    The image is loaded (reusing an already loaded one); a missing or unreadable file raises WorldError and creates
    nothing.
    """
    import bpy
    path = bpy.path.abspath(filepath)
    if not path or not os.path.isfile(path):
        raise WorldError(f"HDRI file not found: {filepath!r}")
    try:
        img = bpy.data.images.load(path, check_existing=True)
    except RuntimeError as ex:
        raise WorldError(f"Cannot read {filepath!r} as an image: {ex}") from None
    if img.size[0] == 0:
        raise WorldError(f"Cannot read {filepath!r} as an image")
    world = bpy.data.worlds.new(name or f"PRT {os.path.basename(path)}")
    if _HAS_USE_NODES:
        world.use_nodes = True
    tree = world.node_tree
    for n in list(tree.nodes):
        tree.nodes.remove(n)
    out = tree.nodes.new('ShaderNodeOutputWorld')
    out.location = (300, 0)
    bg = tree.nodes.new('ShaderNodeBackground')
    bg.location = (100, 0)
    env = tree.nodes.new('ShaderNodeTexEnvironment')
    env.location = (-200, 0)
    env.image = img
    tree.links.new(env.outputs["Color"], bg.inputs["Color"])
    tree.links.new(bg.outputs["Background"], out.inputs["Surface"])
    return world

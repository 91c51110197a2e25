# SPDX-License-Identifier: GPL-3.0-or-later
"""Light-map UV maps: an object's own UV map when it can hold a light map, else one made for the light map.

Artists' UV maps are made for textures: mirrored halves and stacked islands overlap, UDIM tiles leave the 0-1
square, a broken unwrap has NaN coordinates. When the bake is left to choose the UV map (no UV map named), an object
whose render-active UV map has such a problem (``texels.TexelError.kind`` 'missing', 'nan', 'outside', 'zero'),
overlaps in more than ``OVERLAP_LIMIT`` of its texels, or spreads its texels per metre more than ``SPREAD_LIMIT``
times over the surface (islands scaled for texture detail) gets a UV map of its own, ``NAME`` ("PRT UV"), made by
Blender's Smart UV Project (angle-based charts, islands packed ``PADDING_TEXELS`` texels apart at the light map's
resolution) on the original mesh, and its light map uses it. An object with modifiers that add faces (Solidify's
rim and inner shell, Mirror, realized instances: a map made on the original mesh would have zero-area or
overlapping faces after them) gets it after its modifiers instead, on the evaluated mesh, from a Geometry Nodes
modifier at the end of its stack (``bake.scene.uvnodes``). The object's own UV maps, and which one
is active and render-active (what its textures read), are never changed; the mesh's selection is restored.

Why Smart UV Project: Blender's own (no library to ship), on both Blender versions, headless through an Edit Mode
switch, and fast. Measured on the 35k-vertex scan (Spot subdivided and decimated) at 512 x 512: 0.17 s to unwrap
against 13 s for its shadowed bake (1.3%), 55% of the square covered, no overlapping texel at a 45-degree angle limit
(66 degrees, the default: 57% and 1,059 overlapping texels, charts folded over themselves). xatlas (MIT, on the
package index) packs tighter (78% on a 4.7k-vertex version of the scan) but took 25x as long there (0.62 s against
0.024 s) and is a binary wheel per platform.

The map is made again only when the mesh changed (``KEY`` holds a hash of its positions and faces, and the padding):
re-bakes reuse it; an edit of the mesh makes the bake out of date and the next bake a new map.
"""

import contextlib
import hashlib
import math

import numpy as np

from ..schema import LIGHT_MAP_UV as NAME
from . import texels, uvnodes

KEY = "prt_uv"                  # on the mesh: {hash, padding} of the UV map made for it
OVERLAP_LIMIT = 0.01            # more of its covered texels on overlapping triangles than this: a map of its own
SPREAD_LIMIT = 6.0              # texels per metre spread more than this over the surface (density_spread): the same
PADDING_TEXELS = 3              # texels between islands (bilinear lookups, the Eevee output's four taps)
MARGIN_FACTOR = 2.0             # Blender's packers scale the margin asked: a box's faces came out 0.38-0.52 of it apart
ANGLE_LIMIT = math.radians(45.0)   # Smart UV Project's default 66 folds charts: 1,059 overlapping texels on the scan
MAX_UV_MAPS = 8                 # Blender's limit per mesh
CURED = ('missing', 'nan', 'outside', 'zero')


def curable(obj, error):
    """True when a UV map made for the light map cures ``error`` (a ``texels.TexelError``): a missing, NaN,
    outside-0-1 or zero-area UV map (made after the modifiers where they add faces: Solidify's rim)."""
    return getattr(error, "kind", None) in CURED


def how_made(obj):
    """The phrase saying where ``obj``'s made UV map comes from, for the report: after its modifiers (by
    ``bake.scene.uvnodes``' Geometry Nodes modifier) or on its mesh."""
    if uvnodes.has_modifier(obj):
        return f"made after its modifiers by the Geometry Nodes modifier {uvnodes.NAME!r}"
    return "made on its mesh"


def unfit_reason(ts):
    """The phrase saying why texel samples ``ts`` need a UV map of their own, or None: overlapping triangles share
    more than ``OVERLAP_LIMIT`` of the texels, or the texels per metre spread more than ``SPREAD_LIMIT`` times
    between the densest and the sparsest tenth of the surface (:func:`density_spread`: islands scaled for texture
    detail, not by area, so the sparse ones get too few texels for their shadows)."""
    if ts.raster.overlaps > OVERLAP_LIMIT * max(len(ts), 1):
        return f"its UV map {ts.uv_map!r} overlaps in {ts.raster.overlaps:,} texels"
    spread = density_spread(ts)
    if spread > SPREAD_LIMIT:
        return (f"its UV map {ts.uv_map!r} gives a tenth of the surface {spread:.1f}x the texels per metre of "
                "another tenth")
    return None


def density_spread(ts, tenth=0.1):
    """The densest ``tenth`` of the surface's texels per metre over the sparsest tenth's (each texel weighing its
    world area; 1 for a map of one density). A texture atlas such as Spot's: 3.7; the room's light-map UVs: 1.0;
    Suzanne's own UVs: 2.5."""
    size = np.asarray(ts.texel_size)[np.asarray(ts.valid) & (np.asarray(ts.texel_size) > 0)]
    if size.size < 10:
        return 1.0
    density = 1.0 / size
    order = np.argsort(density)
    share = np.cumsum(size[order] ** 2) / np.sum(size ** 2)
    lo, hi = np.searchsorted(share, tenth), min(np.searchsorted(share, 1.0 - tenth), size.size - 1)
    return float(density[order][hi] / density[order][lo])


def mesh_hash(mesh):
    """A hash of the mesh's vertex positions (1e-6) and faces: what a made UV map depends on."""
    co = np.empty(3 * len(mesh.vertices), dtype=np.float32)
    mesh.vertices.foreach_get("co", co)
    loops = np.empty(len(mesh.loops), dtype=np.int32)
    mesh.loops.foreach_get("vertex_index", loops)
    sizes = np.empty(len(mesh.polygons), dtype=np.int32)
    mesh.polygons.foreach_get("loop_total", sizes)
    h = hashlib.sha1(b"m1" + np.round(co, 6).tobytes() + loops.tobytes() + sizes.tobytes())
    return h.hexdigest()


def ensure(obj, resolution):
    """The name of the UV map made for ``obj``'s light map at ``resolution`` texels, made now unless the one made
    before still fits (same mesh, padding at least as wide). Raises TexelError when a mesh holds Blender's most UV
    maps already, or Blender cannot unwrap it."""
    me = obj.data
    padding = MARGIN_FACTOR * PADDING_TEXELS / max(int(resolution), 1)
    if uvnodes.needed(obj):
        try:
            return uvnodes.ensure(obj, padding, mesh_hash)
        except RuntimeError as ex:                    # the unwrap made nothing (a stack that drops everything?)
            raise _refused(obj, ex) from None
    uvnodes.remove(obj)                               # (a modifier left from a stack that added faces then)
    rec = me.get(KEY)
    h = mesh_hash(me)
    if me.uv_layers.get(NAME) is not None and rec is not None and rec.get("hash") == h and \
            float(rec.get("padding", 0.0)) >= padding - 1e-12:
        return NAME
    if me.uv_layers.get(NAME) is None and len(me.uv_layers) >= MAX_UV_MAPS:
        raise texels.TexelError(f"'{obj.name}' needs a UV map for its light map, but its mesh has {MAX_UV_MAPS} UV "
                                "maps already (Blender's most): remove one, or name a UV map that can hold a light map")
    new = me.uv_layers.get(NAME) is None
    try:
        _unwrap(obj, padding)
    except RuntimeError as ex:                        # Edit Mode refused (an object outside the view layer)
        if new and me.uv_layers.get(NAME) is not None:
            me.uv_layers.remove(me.uv_layers[NAME])
        raise _refused(obj, ex) from None
    me[KEY] = dict(hash=h, padding=padding)
    return NAME


def _refused(obj, ex):
    return texels.TexelError(f"Could not make a UV map for the light map of '{obj.name}' ({ex}): give it a UV map "
                             "that can hold one, or bake it to vertices")


def remove(obj):
    """Remove what the add-on made for ``obj``'s light map: the modifier (``bake.scene.uvnodes``), and the UV map ``NAME``
    of its mesh when the add-on made it (``KEY`` says so; a render-active one stays); True when something went."""
    me = obj.data
    gone = uvnodes.remove(obj)
    layer = me.uv_layers.get(NAME)
    if me.get(KEY) is not None and layer is not None and not layer.active_render:
        me.uv_layers.remove(layer)
        gone = True
    if KEY in me:
        del me[KEY]
    return gone


def _unwrap(obj, padding):
    """Smart UV Project of the whole mesh into ``NAME`` (made if missing), islands ``padding`` apart, keeping the
    active and render-active UV maps and the selection as they were."""
    import bpy
    me = obj.data
    active, render = me.uv_layers.active_index, [layer.active_render for layer in me.uv_layers]
    selection = _selection(me)
    if me.uv_layers.get(NAME) is None:
        me.uv_layers.new(name=NAME, do_init=False)
    me.uv_layers.active = me.uv_layers[NAME]          # (layers fetched by name: an Edit Mode switch renews them)
    try:
        with _alone(bpy.context.view_layer, obj), \
                bpy.context.temp_override(active_object=obj, object=obj, selected_objects=[obj],
                                          selected_editable_objects=[obj]):
            bpy.ops.object.mode_set(mode='EDIT')
            try:
                bpy.ops.mesh.select_all(action='SELECT')
                bpy.ops.uv.smart_project(angle_limit=ANGLE_LIMIT, island_margin=padding, area_weight=0.0,
                                         correct_aspect=False, scale_to_bounds=False)
            finally:
                bpy.ops.object.mode_set(mode='OBJECT')
    finally:
        me.uv_layers.active_index = active
        if True in render:                            # the new map never becomes the one textures read
            me.uv_layers[render.index(True)].active_render = True
        _restore_selection(me, selection)


@contextlib.contextmanager
def _alone(view_layer, obj):
    """``obj`` the view layer's only selected object and its active one meanwhile (Edit Mode takes in the active
    and every selected mesh: Smart UV Project would unwrap them too), then the selection and active as before."""
    objects = view_layer.objects
    active, selected = objects.active, [o for o in objects if o.select_get()]
    for o in selected:
        o.select_set(False)
    obj.select_set(True)
    objects.active = obj
    try:
        yield
    finally:
        obj.select_set(False)
        for o in selected:
            o.select_set(True)
        objects.active = active


def _selection(me):
    out = {}
    for name in ("vertices", "edges", "polygons"):
        items = getattr(me, name)
        flags = np.empty(len(items), dtype=bool)
        items.foreach_get("select", flags)
        out[name] = flags
    return out


def _restore_selection(me, selection):
    for name, flags in selection.items():
        getattr(me, name).foreach_set("select", flags)

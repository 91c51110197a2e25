# SPDX-License-Identifier: GPL-3.0-or-later
"""What a glTF export of a PRT bake reads from the scene (docs/gltf.md): the lighting record and its daytime keys,
each baked object's transfer description (its light columns, staleness, the light map's tiles as PNG bytes), and
the user's original materials behind Set Up's PRT copies (swapped in for the export, put back after).

Returns plain data (dicts, numpy arrays, PNG bytes): the glTF exporter's own objects are made by the hook class
(``operators.gltf``), the JSON by :mod:`.format`.
"""

import numpy as np

from .. import schema
from ..errors import BakeError, WorldError
from ..lighting import daytime, lighting
from ..scene import materials
from ..shading import glossy_params, material, relight, stale
from ..store import images, texel_store, vertex_store
from . import format as fmt


# ----------------------------------------------------------------------------------------------------------------
# The lighting

def viewer_base_color(mat):
    """The base color (RGBA) a PRT viewer should read for ``mat`` where Blender's glTF exporter writes none: the
    color of its Diffuse BSDF, or its viewport color without a BSDF (what Set Up shades as the albedo;
    ``scene.materials.base_color``); None for a Principled BSDF (the exporter reads it) and for a textured color."""
    bsdf = materials.surface_bsdf(mat)
    if mat is None or (bsdf is not None and bsdf.bl_idname == 'ShaderNodeBsdfPrincipled'):
        return None
    sock, rgba = materials.base_color(mat)
    return None if sock is not None else [float(c) for c in rgba[:3]] + [1.0]


def _key_interpolation(group, frame):
    for fc in daytime.fcurves(group):
        if daytime._PATH.match(fc.data_path):
            for kp in fc.keyframe_points:
                if abs(kp.co[0] - frame) < 1e-3:
                    return kp.interpolation
    return 'LINEAR'


def lighting_data(scene, yup=True):
    """The root extension's content (``format.root_extension``'s dict) and the current coefficients (k, 3), or
    (None, None) when the scene has no SH lighting. Raises WorldError naming a non-finite Strength or rotation."""
    current = daytime.current_lighting(scene)
    raw = lighting.raw_lighting(scene)
    if current is None:
        return None, None
    if raw is None:                 # keyed lighting only (Key All without a Convert World): no unkeyed record
        raw = np.zeros((0, 3))
    frame = scene.frame_current + scene.frame_subframe
    suns = lighting.scene_suns(scene)
    discs = lighting.sun_discs(scene)
    animated = daytime.is_animated()
    fluxes = daytime.suns_at(frame, len(suns)) if animated else np.array([f for _d, f in suns]).reshape(-1, 3)
    sun_list = [dict(direction=d / max(np.linalg.norm(d), 1e-12), flux=fluxes[s], disc_radius=discs[s][0],
                     limb=discs[s][1]) for s, (d, _f) in enumerate(suns)]
    day = None
    if animated:
        group = daytime._group()
        fps = scene.render.fps / scene.render.fps_base
        day = dict(fps=fps, keys=[dict(frame=f, lighting=daytime.lighting_at(f, group),
                                       sun_flux=daytime.suns_at(f, len(suns), group),
                                       interpolation=_key_interpolation(group, f))
                                  for f in daytime.keyed_frames(group)])
    root = fmt.root_extension(int(round(np.sqrt(len(current)))), current, raw, lighting.strength(scene),
                              tuple(scene.prt.env_rotation), lighting.rotation_matrix(scene), sun_list, frame, yup,
                              day)
    return root, current


# ----------------------------------------------------------------------------------------------------------------
# A baked object

def bake_kind(ob):
    """'TEXELS', 'VERTICES' or None for an object's mesh."""
    me = getattr(ob, "data", None)
    if ob is None or ob.type != 'MESH' or me is None:
        return None
    if texel_store.is_baked(me):
        return 'TEXELS'
    if vertex_store.is_baked(me):
        return 'VERTICES'
    return None


def _columns(scene, ob, meta, sun_dirs, warnings):
    """(columns JSON, world suns matched) of a bake's light columns."""
    keys = list(meta.get("lamps", []))
    ncols = int(meta.get("suns", 0))
    if not ncols:
        return [], True
    fluxes = relight._column_fluxes(scene, ob.name, sun_dirs, keys, warnings)
    world = len(lighting.scene_suns(scene))
    matched = len(sun_dirs) == 0 or relight.sun_fluxes(scene, sun_dirs) is not None
    cols = fmt.columns_json(world if matched else 0, fluxes)
    if len(cols) != ncols:
        raise BakeError(f"'{ob.name}': its bake has {ncols} light column(s), the scene {len(cols)}: bake it again")
    return cols, matched


def describe(scene, ob, view_layer=None, occluders=None):
    """dict(kind, meta, columns, stale, warnings) of a baked object; BakeError for a bake the format cannot hold
    (an old light-map layout, an order past ``format.MAX_ORDER``, an atlas of several images)."""
    kind = bake_kind(ob)
    me = ob.data
    warnings = []
    meta = (images.read_meta(me) if kind == 'TEXELS' else vertex_store.read_meta(me))
    if meta is None:
        raise BakeError(f"'{ob.name}' has no readable bake")
    order = int(meta["order"])
    if order > fmt.MAX_ORDER:
        raise BakeError(f"'{ob.name}': transfer order {order} is past what the glTF format holds ({fmt.MAX_ORDER}): "
                        f"bake at order {fmt.MAX_ORDER} or lower")
    if kind == 'TEXELS' and meta.get("layout") != images.LAYOUT:
        raise BakeError(f"'{ob.name}': a light map of the old layout {meta.get('layout')!r}: bake it again")
    if kind == 'VERTICES' and schema_edited(ob, meta):
        raise BakeError(schema_edited(ob, meta))
    store = texel_store if kind == 'TEXELS' else vertex_store
    _t, sun_dirs = store.read_sun_transfer(me)
    columns, _matched = _columns(scene, ob, meta, sun_dirs, warnings)
    reasons = stale.stale_reasons(scene, ob, meta, occluders, view_layer) if view_layer is not None else []
    message = stale.stale_message(ob.name, reasons) or ""
    if message:
        warnings.append(message)
    return dict(kind=kind, meta=meta, columns=columns, stale=message, warnings=warnings)


def schema_edited(ob, meta):
    return schema.edited_since_bake(ob.name, meta, len(ob.data.vertices))


def light_map(meta):
    """The light map's export images and tiles: dict(images={key: PNG bytes}, tiles=[...], edges=dict or None),
    the tiles' ``texture`` / ``textureLow`` naming keys of ``images`` ('hi', 'lo', 'byte'). Half-float tiles are
    re-coded as 16-bit linear codes per tile channel (``format.quantise_u16``) split in two 8-bit PNGs; the 8-bit
    atlas (with the sun-edge tiles stacked on it) is exported byte for byte. Also returns the largest decode error
    of the 16-bit tiles against the stored half floats (``u16_error``)."""
    import bpy
    split = images.atlas_of(meta)
    if split.half.image_count > 1 or (split.byte and split.byte.image_count > 1):
        raise BakeError("a light map of several atlas images (past 16384 texels a side) is not exported")
    names = list(meta["images"])
    imgs = [bpy.data.images.get(n) for n in names]
    if any(img is None for img in imgs):
        raise BakeError(f"light-map image(s) {[n for n, i in zip(names, imgs) if i is None]} missing: bake again")
    R, g = split.resolution, split.half.gutter
    out = dict(images={}, tiles=[], edges=None, u16_error=0.0)
    # Half-float atlas: per tile channel 16-bit codes.
    half = split.half
    w, h = half.image_size(0)
    px = images.image_pixels(imgs[0]).reshape(h, w, 4).astype(np.float64)
    hi = np.zeros((h, w, 4), np.uint8)
    lo = np.zeros((h, w, 4), np.uint8)
    half_tiles = split.half_tiles
    tile_json = {}
    for k, j in enumerate(half_tiles):
        _i, c, r = half.place(k)
        y0, x0 = r * half.cell, c * half.cell
        cell = px[y0:y0 + half.cell, x0:x0 + half.cell].reshape(-1, 4)
        codes, scale, offset = fmt.quantise_u16(cell)
        back = fmt.dequantise_u16(codes, scale, offset)
        out["u16_error"] = max(out["u16_error"], float(np.abs(back - cell).max()))
        a, b = fmt.split_u16(codes)
        hi[y0:y0 + half.cell, x0:x0 + half.cell] = a.reshape(half.cell, half.cell, 4)
        lo[y0:y0 + half.cell, x0:x0 + half.cell] = b.reshape(half.cell, half.cell, 4)
        tile_json[j] = dict(encoding="U16", texture="hi", textureLow="lo", x=x0 + g, y=y0 + g,
                            scale=[float(v) for v in scale], offset=[float(v) for v in offset])
    out["images"]["hi"] = fmt.png_bytes(hi)
    out["images"]["lo"] = fmt.png_bytes(lo)
    # The 8-bit image (8-bit tiles at the bottom, sun-edge tiles stacked above), byte for byte.
    if split.byte or split.edge:
        bi = half.image_count
        W, H = split.image_size(bi)
        codes = np.rint(images.image_pixels(imgs[bi]).reshape(H, W, 4) * 255).clip(0, 255).astype(np.uint8)
        out["images"]["byte"] = fmt.png_bytes(codes)
        scale, offset = images.decode_of(meta)
        for b, j in enumerate(split.byte_tiles):
            _i, c, r = split.byte.place(b)
            tile_json[j] = dict(encoding="U8", texture="byte", x=c * split.byte.cell + g, y=r * split.byte.cell + g,
                                scale=[float(v) for v in scale[b]], offset=[float(v) for v in offset[b]])
        if split.edge:
            es, eo = images.edge_decode_of(meta)
            hb = split._byte_region()[1]
            e = split.edge
            tiles = []
            for k in range(e.tiles):
                _i, c, r = e.place(k)
                tiles.append(dict(encoding="U8", texture="byte", x=c * e.cell + e.gutter, y=hb + r * e.cell + e.gutter,
                                  scale=[float(v) for v in es[k]], offset=[float(v) for v in eo[k]]))
            out["edges"] = dict(factor=int(split.edge_factor), resolution=int(e.resolution), tiles=tiles)
    out["tiles"] = [tile_json[j] for j in range(split.tiles)]
    return out


def tex_coord_index(ob, uv_map, depsgraph=None):
    """The TEXCOORD index of ``uv_map`` as the exporter writes it (the exported mesh's UV layers in order: the
    evaluated mesh's, so a UV map a modifier makes counts), or -1."""
    mesh = ob.data
    if depsgraph is not None:
        mesh = ob.evaluated_get(depsgraph).data
    return mesh.uv_layers.find(uv_map)


def vertex_values(meta, attributes):
    """(N, 4 * count) float32 flat vectors from the exported float attributes [(N, 4)] in order."""
    return np.concatenate([np.asarray(a, dtype=np.float32).reshape(-1, 4) for a in attributes], axis=1)


def lighting_attribute(ob, count):
    """A function (exported flat transfer (N, 4 * count) float32 -> Apply Lighting's ``prt_lighting`` RGBA (N, 4) of
    the same vertices, or None where one is not found), or None when the mesh has no ``prt_lighting``: the exported
    vertices are matched to the Blender ones by their transfer (equal transfer, equal lighting). Lets the export
    leave out the exporter's COLOR_n copy of it."""
    me = ob.data
    attr = me.attributes.get(vertex_store.LIGHTING_ATTR)
    if attr is None or attr.domain != 'POINT' or attr.data_type != 'FLOAT_COLOR':
        return None
    nv = len(me.vertices)
    lit = np.empty(nv * 4, np.float32)
    attr.data.foreach_get("color", lit)
    lit = lit.reshape(nv, 4)
    flat = np.empty((nv, 4 * count), np.float32)
    tmp = np.empty(nv * 4, np.float32)
    for j, name in enumerate(vertex_store.attribute_names(count)):
        a = me.attributes.get(name)
        if a is None:
            return None
        a.data.foreach_get("color", tmp)
        flat[:, 4 * j:4 * j + 4] = tmp.reshape(nv, 4)
    flat += np.float32(0.0)                  # -0.0 -> 0.0: the exporter writes zeros without their sign
    index = {row.tobytes(): i for i, row in enumerate(flat)}

    def of(exported):
        exported = np.asarray(exported, dtype=np.float32) + np.float32(0.0)
        rows = [index.get(r.tobytes()) for r in exported]
        if any(r is None for r in rows):
            return None
        return lit[rows]
    return of


def quantise_vertices(flat):
    """(codes (N, 4 * count) uint16, scale, offset (4 * count,)) of exported flat vectors."""
    return fmt.quantise_u16(flat)


def glossy(ob, material_name, swapped, kind, meta):
    """The glossy part (``glossy_params.parameters``) of the PRT copy Set Up put in the slot of ``ob`` that exports
    as the user's material ``material_name`` (``swapped``: :func:`swap_to_originals`' records), or None."""
    import bpy
    for ob_name, i, prt_name in swapped:
        if ob_name != ob.name or i >= len(ob.material_slots):
            continue
        user = ob.material_slots[i].material
        if user is None or user.name != material_name:
            continue
        mat = bpy.data.materials.get(prt_name)
        plan, approximated = glossy_params.material_plan(mat)
        if plan is None:
            return None
        relit = str(mat.get(schema.MATERIAL_LAYOUT_KEY, "")).startswith(material.RELIT)
        return glossy_params.parameters(plan, kind, meta, relit, approximated)
    return None


# ----------------------------------------------------------------------------------------------------------------
# Materials: the user's originals for the export

def swap_to_originals(objects):
    """Put the user's original material in every slot of ``objects`` that holds a PRT copy (Set Up's); returns the
    records :func:`restore` puts back."""
    records = []
    for ob in objects:
        for i, slot in enumerate(getattr(ob, "material_slots", ())):
            mat = slot.material
            if mat is None:
                continue
            original = materials.user_material(mat)
            if original is not mat:
                records.append((ob.name, i, mat.name))
                slot.material = original
    return records


def restore(records):
    """Undo :func:`swap_to_originals` (by names: safe after the exporter's own changes)."""
    import bpy
    for ob_name, i, mat_name in records:
        ob = bpy.data.objects.get(ob_name)
        mat = bpy.data.materials.get(mat_name)
        if ob is not None and mat is not None and i < len(ob.material_slots):
            ob.material_slots[i].material = mat


__all__ = ["BakeError", "WorldError", "lighting_data", "describe", "light_map", "swap_to_originals", "restore",
           "tex_coord_index", "bake_kind", "vertex_values", "quantise_vertices"]

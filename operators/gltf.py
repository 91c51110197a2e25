# SPDX-License-Identifier: GPL-3.0-or-later
"""The hooks of Blender's bundled glTF exporter (``io_scene_gltf2``) that carry a PRT bake (docs/gltf.md).

The exporter looks for ``glTF2ExportUserExtension``, ``glTF2_pre_export_callback``, ``glTF2_post_export_callback``
and ``draw_export`` on every enabled add-on's top-level module (the add-on's ``__init__`` imports them from here).

- pre-export: the scene's lighting is read (``bake.export.collect.lighting_data``), the exporter's custom attributes
  are switched on for the transfer (the user's own ``_`` attributes keep the user's choice), Set Up's PRT copies
  are swapped for the user's original materials (put back after the export, or at the next save / load / export
  should the exporter fail in between);
- ``gather_attribute_keep``: ``prt_t<j>`` is exported as ``_PRT_T<j>``;
- ``gather_node_hook``: a baked object's primitives get ``PRTBAKE_transfer``: vertex transfer re-coded as
  normalized UNSIGNED_SHORT, or the light map's textures; an object whose bake cannot be exported keeps none of it
  (a warning in the exporter's report);
- ``gather_scene_hook`` / ``gather_gltf_extensions_hook``: the root extension and EXT_lights_image_based.

Every message also lands in :data:`last_report` (the tests read it).
"""

import importlib
import sys

import bpy

from ..bake.errors import PRTError
from ..bake.export import collect
from ..bake.export import format as fmt

STATE_KEY = "prt_bake_gltf"
NEAREST, CLAMP = 9728, 33071
last_report = []                 # [(level, message)] of the last export
_pending = []                    # material swaps not yet put back (the exporter failed before its post callback)


def _io():
    """The exporter's io modules (names differ between 4.2 and 5.0): (gltf2_io, extensions module, BinaryData)."""
    base = next((n for n in ("io_scene_gltf2",) if n in sys.modules), "io_scene_gltf2")
    gltf2_io = importlib.import_module(f"{base}.io.com.gltf2_io")
    ext = importlib.import_module(f"{base}.io.com.gltf2_io_extensions")
    for name in ("binary_data", "gltf2_io_binary_data"):
        try:
            binary = importlib.import_module(f"{base}.io.exp.{name}")
            break
        except ImportError:
            continue
    return gltf2_io, ext, binary.BinaryData


class _State:
    def __init__(self):
        self.enabled = False
        self.user_attributes = False
        self.root = None
        self.current = None
        self.swapped = []
        self.done = {}                # id(gltf mesh) -> True
        self.baked = 0


def _report(export_settings, level, message):
    last_report.append((level, message))
    log = export_settings.get('log')
    if log is not None:
        try:
            (log.error if level == 'ERROR' else log.warning if level == 'WARNING' else log.info)(message, popup=True)
        except TypeError:              # a logger without popups
            (log.error if level == 'ERROR' else log.warning if level == 'WARNING' else log.info)(message)


def _state(export_settings):
    return export_settings.get(STATE_KEY)


def _restore_pending(*_args):
    while _pending:
        collect.restore(_pending.pop())
    for handlers in (bpy.app.handlers.save_pre, bpy.app.handlers.load_pre):
        if _restore_pending in handlers:
            handlers.remove(_restore_pending)


def enabled(scene):
    settings = getattr(scene, "prt", None)
    return bool(getattr(settings, "gltf_export", True))


def glTF2_pre_export_callback(export_settings):
    _restore_pending()
    last_report.clear()
    state = _State()
    export_settings[STATE_KEY] = state
    scene = bpy.context.scene
    if not enabled(scene):
        return
    state.enabled = True
    state.user_attributes = bool(export_settings.get('gltf_attributes', False))
    export_settings['gltf_attributes'] = True
    try:
        state.root, state.current = collect.lighting_data(scene, bool(export_settings.get('gltf_yup', True)))
    except PRTError as ex:
        _report(export_settings, 'WARNING', f"PRT Bake: the lighting is not exported: {ex}")
    objects = [ob for ob in scene.objects if ob.type == 'MESH']
    state.swapped = collect.swap_to_originals(objects)
    if state.swapped:
        _pending.append(state.swapped)
        for handlers in (bpy.app.handlers.save_pre, bpy.app.handlers.load_pre):
            if _restore_pending not in handlers:
                handlers.append(_restore_pending)


def glTF2_post_export_callback(export_settings):
    state = _state(export_settings)
    if state is None:
        return
    if state.swapped:
        collect.restore(state.swapped)
        if state.swapped in _pending:
            _pending.remove(state.swapped)
        state.swapped = []
    if not _pending:
        _restore_pending()
    if 'gltf_attributes' in export_settings:
        export_settings['gltf_attributes'] = state.user_attributes


def draw_export(context, layout):
    """The exporter's sidebar: a "PRT Bake" panel with the checkbox (scene.prt.gltf_export)."""
    settings = getattr(context.scene, "prt", None)
    if settings is None:
        return
    if hasattr(layout, "panel"):
        header, body = layout.panel("PRT_gltf_export", default_closed=False)
        header.use_property_split = False
        header.prop(settings, "gltf_export", text="")
        header.label(text="PRT Bake")
        if body is not None:
            body.active = settings.gltf_export
            body.label(text="Transfer, light maps and lighting (PRTBAKE_transfer)")
    else:
        layout.prop(settings, "gltf_export")


class glTF2ExportUserExtension:
    """The exporter's user extension: its hooks, called by ``io_scene_gltf2`` during every export."""

    def __init__(self):
        self.gltf2_io, self.ext, self.BinaryData = _io()
        self.Extension = self.ext.Extension

    # -- attributes ----------------------------------------------------------------------------------------------
    def gather_attribute_keep(self, keep_attribute, export_settings):
        state = _state(export_settings)
        if state is None or not state.enabled:
            return
        name = keep_attribute.attr_name
        if name.startswith("prt_t") and name[5:].isdigit():
            keep_attribute.keep = True
            keep_attribute.attr_name = f"{fmt.ATTR_PREFIX}{name[5:]}"
        elif not state.user_attributes:
            keep_attribute.keep = False

    # -- objects -------------------------------------------------------------------------------------------------
    def gather_node_hook(self, gltf_node, blender_object, export_settings):
        state = _state(export_settings)
        mesh = getattr(gltf_node, "mesh", None)
        if state is None or mesh is None or blender_object is None or not hasattr(mesh, "primitives"):
            return
        if id(mesh) in state.done:
            return
        state.done[id(mesh)] = True
        kind = collect.bake_kind(blender_object) if state.enabled else None
        try:
            if kind is None:
                return
            if state.root is None:
                raise PRTError("the scene has no SH lighting (Convert World): its bake is not exported")
            view_layer = bpy.context.view_layer
            info = collect.describe(bpy.context.scene, blender_object, view_layer)
            info["swapped"] = state.swapped          # which PRT copy each exported material stands for (glossy)
            for w in info["warnings"]:
                _report(export_settings, 'WARNING', f"PRT Bake: {w}")
            if kind == 'VERTICES':
                self._vertices(mesh, info, blender_object)
            else:
                self._texels(mesh, info, blender_object, export_settings)
            state.baked += 1
        except PRTError as ex:
            _report(export_settings, 'WARNING', f"PRT Bake: '{blender_object.name}' exported without its bake: {ex}")
            kind = None
        finally:
            if kind is None:
                self._drop_attributes(mesh)

    def _drop_attributes(self, mesh):
        for prim in mesh.primitives:
            for name in [n for n in (prim.attributes or {}) if n.startswith(fmt.ATTR_PREFIX)]:
                del prim.attributes[name]

    def _float_attribute(self, acc):
        import numpy as np
        data = acc.buffer_view.data if hasattr(acc.buffer_view, "data") else None
        if data is None or acc.component_type != 5126:
            raise PRTError("the exporter did not write the transfer attributes as floats")
        return np.frombuffer(data, dtype=np.float32).reshape(acc.count, 4)

    def _vertices(self, mesh, info, ob):
        import numpy as np
        meta = info["meta"]
        count = int(meta["count"])
        names = fmt.attribute_names(count)
        for prim in mesh.primitives:
            attrs = prim.attributes or {}
            if any(n not in attrs for n in names):
                raise PRTError(f"the exporter wrote {sorted(n for n in attrs if n.startswith(fmt.ATTR_PREFIX))} of "
                               f"the {count} transfer attributes")
        lighting = collect.lighting_attribute(ob, count)
        for prim in mesh.primitives:
            floats = [self._float_attribute(prim.attributes[n]) for n in names]
            extra = [lighting(np.concatenate(floats, axis=1))] if lighting is not None else []
            self._drop_color_copies(prim, floats + [e for e in extra if e is not None])
            flat = collect.vertex_values(meta, floats)
            codes, scale, offset = collect.quantise_vertices(flat)
            for j, n in enumerate(names):
                block = codes[:, 4 * j:4 * j + 4].copy()
                prim.attributes[n] = self.gltf2_io.Accessor(
                    buffer_view=self.BinaryData(block.tobytes(), 34962), byte_offset=None, component_type=5123,
                    count=len(block), extensions=None, extras=None, max=None, min=None, name=None, normalized=True,
                    sparse=None, type="VEC4")
            ext = fmt.vertex_primitive(meta, info["columns"], scale, offset, info["stale"], self._glossy(prim, ob, info))
            self._attach(prim, ext)

    def _drop_color_copies(self, prim, floats):
        """Remove the COLOR_n accessors that repeat a transfer attribute (the exporter's "Export All Vertex Colors"
        writes every color attribute, the add-on's ``prt_t<j>`` included, as floats): identified by their values."""
        import numpy as np
        for name in [n for n in prim.attributes if n.startswith("COLOR_")]:
            acc = prim.attributes[name]
            data = getattr(acc.buffer_view, "data", None)
            k = {"VEC3": 3, "VEC4": 4}.get(acc.type)
            if data is None or k is None or acc.count != len(floats[0]):
                continue
            if acc.component_type == 5126:              # 4.2: RGB floats
                values = np.frombuffer(data, dtype=np.float32).reshape(acc.count, k)
                same = any(np.array_equal(values, f[:, :k]) for f in floats)
            elif acc.component_type == 5123:           # 5.0: normalized, clamped to [0, 1], 16 bits
                values = np.frombuffer(data, dtype=np.uint16).reshape(acc.count, k).astype(np.float64)
                same = any(np.abs(values - np.clip(f[:, :k], 0, 1) * 65535).max() <= 1.0 for f in floats)
            else:
                continue
            if same:
                del prim.attributes[name]

    def _glossy(self, prim, ob, info):
        """The glossy part of the primitive's PRT material (Set Up's copy behind the exported original), or None."""
        name = getattr(getattr(prim, "material", None), "name", None)
        return collect.glossy(ob, name, info["swapped"], info["kind"], info["meta"]) if name is not None else None

    def _attach(self, prim, ext):
        if prim.extensions is None:
            prim.extensions = {}
        prim.extensions[fmt.NAME] = self.Extension(fmt.NAME, ext, False)

    def _image(self, data, name):
        return self.gltf2_io.Image(buffer_view=self.BinaryData(data), extensions=None, extras=None,
                                   mime_type="image/png", name=name, uri=None)

    def _texture(self, image):
        sampler = self.gltf2_io.Sampler(extensions=None, extras=None, mag_filter=NEAREST, min_filter=NEAREST,
                                        name=None, wrap_s=CLAMP, wrap_t=CLAMP)
        return self.gltf2_io.Texture(extensions=None, extras=None, name=image.name, sampler=sampler, source=image)

    def _texels(self, mesh, info, ob, export_settings):
        meta = info["meta"]
        # The exporter writes the evaluated mesh's UV maps with Apply Modifiers, the mesh's own without.
        depsgraph = bpy.context.evaluated_depsgraph_get() if export_settings.get('gltf_apply') else None
        tc = collect.tex_coord_index(ob, meta["uv_map"], depsgraph)
        if tc < 0:
            raise PRTError(f"its light map's UV map '{meta['uv_map']}' is not on the exported mesh")
        lm = collect.light_map(meta)
        textures = {k: self._texture(self._image(v, f"{ob.name} PRT {k}")) for k, v in lm["images"].items()}

        def resolved(tile):
            t = dict(tile)
            t["texture"] = textures[tile["texture"]]
            if "textureLow" in t:
                t["textureLow"] = textures[tile["textureLow"]]
            return t
        tiles = [resolved(t) for t in lm["tiles"]]
        edges = None
        if lm["edges"]:
            edges = dict(lm["edges"], tiles=[resolved(t) for t in lm["edges"]["tiles"]])
        for prim in mesh.primitives:
            if f"TEXCOORD_{tc}" not in (prim.attributes or {}):
                raise PRTError(f"the exporter did not write its UV map '{meta['uv_map']}' (TEXCOORD_{tc})")
        for prim in mesh.primitives:
            self._attach(prim, fmt.texel_primitive(meta, info["columns"], tc, tiles, edges, info["stale"],
                                                   self._glossy(prim, ob, info)))

    # -- materials -----------------------------------------------------------------------------------------------
    def gather_material_hook(self, gltf_material, blender_material, export_settings):
        """A Diffuse BSDF's color as glTF's base color (the exporter reads only the Principled BSDF's, and a
        viewer's albedo would be white: docs/gltf.md)."""
        state = _state(export_settings)
        rgba = collect.viewer_base_color(blender_material) if state is not None and state.enabled else None
        pbr = getattr(gltf_material, "pbr_metallic_roughness", None)
        if rgba is None or pbr is None or pbr.base_color_texture is not None:
            return
        if pbr.base_color_factor is None or all(abs(c - 1.0) < 1e-6 for c in pbr.base_color_factor):
            pbr.base_color_factor = rgba

    # -- scene and root ------------------------------------------------------------------------------------------
    def gather_scene_hook(self, gltf_scene, blender_scene, export_settings):
        state = _state(export_settings)
        if state is None or state.root is None:
            return
        if gltf_scene.extensions is None:
            gltf_scene.extensions = {}
        gltf_scene.extensions[fmt.IBL_NAME] = self.Extension(fmt.IBL_NAME, {"light": 0}, False)

    def gather_gltf_extensions_hook(self, gltf, export_settings):
        state = _state(export_settings)
        if state is None or state.root is None:
            return
        if gltf.extensions is None:
            gltf.extensions = {}
        gltf.extensions[fmt.NAME] = self.Extension(fmt.NAME, state.root, False)
        faces = [self._image(data, f"PRT IBL face {i}") for i, data in enumerate(fmt.ibl_faces(state.current))]
        light = {"name": "PRT Bake lighting", "intensity": 1.0, "rotation": [0.0, 0.0, 0.0, 1.0],
                 "irradianceCoefficients": [[float(v) for v in row] for row in fmt.ibl_irradiance(state.current)],
                 "specularImageSize": fmt.IBL_FACE_SIZE, "specularImages": [faces]}
        gltf.extensions[fmt.IBL_NAME] = self.Extension(fmt.IBL_NAME, {"lights": [light]}, False)

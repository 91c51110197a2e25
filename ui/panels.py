# SPDX-License-Identifier: GPL-3.0-or-later
"""The "PRT" tab of the 3D viewport sidebar: Lighting, Bake, Shading and Daytime panels.

Drawing only reads state, through the read-only ``bake.state.status`` layer (and ``scene.prt``,
``window_manager.prt_progress``); every change goes through a ``prt.*`` operator, whose poll says why a button is
disabled. Operator buttons get their properties from ``bake.state.props`` (the scene settings). The tab's name comes from
the add-on preferences (:func:`set_category` re-registers the panels when it changes).
"""

import math
import os
import textwrap

import bpy

from ..bake import schema
from ..bake.state import props, status

DEFAULT_CATEGORY = "PRT"
MAX_LISTED_OBJECTS = status.MAX_LISTED_OBJECTS
PREVIEW_COEFFICIENTS = status.PREVIEW_COEFFICIENTS


# ----------------------------------------------------------------------------------------------------------------
# Helpers (pure reads of the state, shared by the panels)

def _selected_meshes(context):
    return [ob for ob in (context.selected_objects or ()) if ob.type == 'MESH']


def _split(layout):
    layout.use_property_split = True
    layout.use_property_decorate = False
    return layout


def _wrap_width(context):
    region = getattr(context, "region", None)
    if region is None or not getattr(region, "width", 0):
        return 40
    scale = context.preferences.system.ui_scale if context.preferences else 1.0
    return max(20, int(region.width / (7.0 * scale)))


def _label(layout, context, text, icon='NONE'):
    """A label wrapped over several lines (Blender labels do not wrap); the icon on the first line."""
    col = layout.column(align=True)
    lines = textwrap.wrap(text, _wrap_width(context)) or [""]
    for i, line in enumerate(lines):
        col.label(text=line, icon=icon if i == 0 else ('BLANK1' if icon != 'NONE' else 'NONE'))
    return col


def _info(layout, key, value):
    """A "key  value" row aligned like a property-split row."""
    split = layout.split(factor=0.4)
    left = split.row()
    left.alignment = 'RIGHT'
    left.label(text=key)
    split.label(text=value)


def _has_operator(idname):
    module, name = idname.split(".")
    return hasattr(bpy.types, f"{module.upper()}_OT_{name}")


def _set(op, values):
    for name, value in values.items():
        setattr(op, name, value)
    return op


def _file_found(path):
    return bool(path) and os.path.isfile(bpy.path.abspath(path))


def _draw_state(context, box, state):
    n = state.order
    if n:
        _label(box, context, f"Order {n} ({n * n} coefficients) from {state.source or '?'}", 'LIGHT_SUN')
        info = state.auto
        if info is not None and info.get("automatic"):
            _label(box, context, f"Auto: order {info['order']} for unshadowed light "
                   f"({info['predicted_error']:.2f}% predicted); shadowed bakes choose up to order {n}", 'AUTO')
    else:
        box.label(text="No lighting converted yet", icon='INFO')
    frames = state.keyed_frames
    if frames:
        _label(box, context, f"Keyframed at {len(frames)} frame{'s' if len(frames) != 1 else ''}: the "
               "materials follow the Daytime keys", 'KEYFRAME_HLT')
    if state.dim:
        box.alert = True
        _label(box, context, f"The lighting is dim (mean radiance {max(state.mean):.3f}): the objects will look "
               "almost black. Raise Strength, or load one of Blender's HDRIs (below)", 'ERROR')
    if state.suns:
        _label(box, context, f"{state.suns} split sun{'s' if state.suns != 1 else ''}: each has its own baked "
               "shadow, so bake again after rotating the environment", 'LIGHT_SUN')


def _draw_render_fit(context, layout):
    fit = status.RenderFit(context.scene, status.stored_suns(context.scene))
    if fit.auto:
        _label(layout, context, fit.auto, 'INFO')
    if fit.notes:
        box = layout.box()
        box.alert = True
        for note in fit.notes:
            _label(box, context, note, 'ERROR')
    elif fit.relit:
        _label(layout, context, fit.relit, 'INFO')
    elif fit.count is not None:
        layout.label(text=f"{fit.count} of the {schema.PRT_MAX_ATTRIBUTES} attributes a PRT material reads "
                          f"(Eevee: {schema.EEVEE_MAX_MESH_ATTRIBUTES})", icon='INFO')


# ----------------------------------------------------------------------------------------------------------------
# Panels

def _draw_light_map(layout, context, settings):
    """The bake's Target and, for light maps, their Resolution (or Texels per Metre) and UV map."""
    layout.prop(settings, "bake_target")
    if settings.bake_target == 'VERTICES':
        return
    col = layout.column(align=True)
    row = col.row()
    row.active = settings.bake_texel_density <= 0.0          # a texel density sets each object's resolution
    row.prop(settings, "bake_resolution")
    col.prop(settings, "bake_texel_density")
    ob = context.active_object
    if ob is not None and ob.type == 'MESH' and len(ob.data.uv_layers):
        layout.prop_search(settings, "bake_uv_map", ob.data, "uv_layers", text="UV Map")
    else:
        layout.prop(settings, "bake_uv_map", text="UV Map")


def _draw_light_map_info(col, info):
    """The Active Object's Bake rows of a light map: texels, resolution, UV map, images and memory."""
    meta = info.meta
    res = int(meta.get("resolution", 0))
    _info(col, "Target", f"Texels ({res}x{res})")
    _info(col, "UV Map", str(meta.get("uv_map", "")))
    if meta.get("uv_reason"):
        _info(col, "", str(meta["uv_reason"]))
    _info(col, "Texels", f"{int(meta.get('texels', 0)):,} baked, {int(meta.get('invalid_filled', 0)):,} filled")
    images = list(meta.get("images", []))
    _info(col, "Images", f"{len(images)} ({info.memory_mb:.1f} MB)" + (f": '{images[0]}'.." if images else ""))


class _PRTPanel:
    bl_space_type = 'VIEW_3D'
    bl_region_type = 'UI'
    bl_category = DEFAULT_CATEGORY


class _LightingChild(_PRTPanel):
    bl_parent_id = "PRT_PT_lighting"
    bl_options = {'DEFAULT_CLOSED'}


class _BakeChild(_PRTPanel):
    bl_parent_id = "PRT_PT_bake"
    bl_options = {'DEFAULT_CLOSED'}


class PRT_PT_lighting(_PRTPanel, bpy.types.Panel):
    """SH lighting of the scene: convert the world, scale and rotate it"""
    bl_label = "Lighting"
    bl_idname = "PRT_PT_lighting"

    def draw(self, context):
        layout = _split(self.layout)
        scene = context.scene
        settings = scene.prt
        state = status.LightingStatus(scene)
        col = layout.column()
        col.prop(scene, "world")
        text, icon = status.world_summary(scene)
        _label(col, context, text, icon)
        _set(col.operator("prt.load_hdri", icon='FILE_IMAGE'), props.conversion_operator_values(settings))
        col = layout.column()
        row = col.row(align=True, heading="Auto Order")      # the toggle and its value on one headed row
        row.prop(settings, "auto_order", text="")
        sub = row.row(align=True)
        sub.active = settings.auto_order
        sub.prop(settings, "error_budget", text="Budget")
        if not settings.auto_order:
            col.prop(settings, "order")
        col.column(heading="Split Sun").prop(settings, "split_sun", text="")
        col.prop(settings, "strength")
        col.prop(settings, "env_rotation", text="Rotation")
        row = layout.row()
        row.scale_y = 1.3
        values = props.conversion_operator_values(settings)
        del values["order"]
        _set(row.operator("prt.world_to_sh", icon='WORLD'), values)
        _draw_state(context, layout.box(), state)




class PRT_PT_lighting_world_render(_LightingChild, bpy.types.Panel):
    """How procedural worlds (sky textures, gradients) are rendered before conversion"""
    bl_label = "Procedural World"
    bl_idname = "PRT_PT_lighting_world_render"

    @classmethod
    def poll(cls, context):
        return context.scene is not None and status.is_procedural_world(context.scene)

    def draw(self, context):
        layout = _split(self.layout)
        col = layout.column()
        col.prop(context.scene.prt, "render_resolution", text="Resolution")
        col.prop(context.scene.prt, "render_samples", text="Samples")


class PRT_PT_lighting_hdris(_LightingChild, bpy.types.Panel):
    """Blender's bundled HDRIs, one click each: a new world from the file, converted with the settings above"""
    bl_label = "Blender's HDRIs"
    bl_idname = "PRT_PT_lighting_hdris"

    def draw(self, context):
        layout = self.layout
        hdris = status.studio_hdris()
        if not hdris:
            layout.label(text="This Blender has no bundled HDRIs: use Load HDRI", icon='INFO')
            return
        grid = layout.grid_flow(row_major=True, columns=3, even_columns=True, align=True)
        values = props.conversion_operator_values(context.scene.prt)
        for name, path in hdris:
            op = _set(grid.operator("prt.load_hdri", text=name.title()), values)
            op.filepath = path


class PRT_PT_lighting_preview(_LightingChild, bpy.types.Panel):
    """The current SH lighting (rotated and scaled, as the materials see it)"""
    bl_label = "Coefficients"
    bl_idname = "PRT_PT_lighting_preview"

    def draw(self, context):
        layout = self.layout
        coeffs = status.current_coefficients(context.scene)
        if coeffs is None or not len(coeffs):
            layout.label(text="No lighting converted yet", icon='INFO')
            return
        mean = coeffs[0] * status.Y00
        col = layout.column(align=True)
        col.label(text=f"Mean radiance  {mean[0]:.3f}  {mean[1]:.3f}  {mean[2]:.3f}")
        grid = layout.grid_flow(row_major=True, columns=4, even_columns=True, align=True)
        for text in ("", "R", "G", "B"):
            grid.label(text=text)
        for i in range(min(PREVIEW_COEFFICIENTS, len(coeffs))):
            grid.label(text=status.coefficient_label(i))
            for c in range(3):
                grid.label(text=f"{coeffs[i, c]:+.3f}")
        if len(coeffs) > PREVIEW_COEFFICIENTS:
            layout.label(text=f"+ {len(coeffs) - PREVIEW_COEFFICIENTS} coefficients of higher bands")


class PRT_PT_bake(_PRTPanel, bpy.types.Panel):
    """Bake SH transfer of the selected meshes"""
    bl_label = "Bake"
    bl_idname = "PRT_PT_bake"

    def draw_header_preset(self, context):
        self.layout.operator_menu_enum("prt.bake_preset", "preset", text="", icon='PRESET')

    def draw(self, context):
        layout = _split(self.layout)
        settings = context.scene.prt
        wm = context.window_manager
        running = wm.prt_progress >= 0.0
        if running:
            col = layout.column(align=True)
            col.progress(factor=min(1.0, wm.prt_progress), type='BAR',
                         text=wm.prt_progress_text or f"Baking {wm.prt_progress * 100:.0f}%")
            col.label(text="Press Esc to cancel (nothing is changed)", icon='CANCEL')
            if _has_operator("prt.bake_cancel"):
                col.operator("prt.bake_cancel", icon='CANCEL')
        meshes = _selected_meshes(context)
        n = len(meshes)
        if n and not running:
            summary = status.BakeSummary(context.scene, context.view_layer, meshes, bpy.data.meshes,
                                         context.evaluated_depsgraph_get())
            col = layout.column(align=True)
            for line in summary.lines():
                col.label(text=line)
        row = layout.row(align=True)
        row.enabled = not running
        row.scale_y = 1.4
        op = row.operator("prt.bake_transfer", text=f"Bake {n} Object{'s' if n != 1 else ''}" if n else "Bake",
                          icon='RENDER_STILL')
        _set(op, props.bake_operator_values(settings))
        row.operator("prt.clear_transfer", text="", icon='TRASH')
        col = layout.column()
        col.enabled = not running
        col.prop(settings, "bake_mode")
        _draw_light_map(col, context, settings)
        if settings.auto_order:
            col.label(text=f"Order: automatic (budget {settings.error_budget:.1f}%)", icon='AUTO')
        else:
            col.prop(settings, "bake_order")
        sub = col.column()
        sub.active = settings.bake_mode != 'UNSHADOWED'      # no rays without shadows
        _draw_samples(sub, settings)
        sub.column(heading="Adaptive").prop(settings, "bake_adaptive", text="")
        sub.column(heading="Denoise").prop(settings, "bake_denoise", text="")
        sub.column(heading="No Rays").prop(settings, "bake_auto_mode", text="Unoccluded Objects")
        if settings.bake_mode == 'INTERREFLECTED':
            row = col.row(align=True)
            row.prop(settings, "bake_auto_bounces", text="", icon='AUTO')
            if settings.bake_auto_bounces:
                row.label(text=f"Bounces: automatic (budget {settings.error_budget:.1f}%)")
            else:
                row.prop(settings, "bake_bounces")
        _draw_render_fit(context, layout)



def _draw_samples(layout, settings):
    """Auto Samples and the samples field (or what Auto picks)."""
    row = layout.row(align=True)
    row.prop(settings, "bake_auto_samples", text="", icon='AUTO')
    label = "Max Samples" if settings.bake_adaptive else "Samples"
    if settings.bake_auto_samples:
        row.label(text=f"{label}: {props.resolved_samples(settings)} (automatic)")
    else:
        row.prop(settings, "bake_samples", text=label)


class PRT_PT_bake_objects(_BakeChild, bpy.types.Panel):
    """The selected meshes and their bake state"""
    bl_label = "Selected Objects"
    bl_idname = "PRT_PT_bake_objects"

    def draw(self, context):
        layout = self.layout
        selected = list(context.selected_objects or ())
        meshes = _selected_meshes(context)
        if not selected:
            layout.label(text="Select the mesh objects to bake", icon='INFO')
        col = layout.column(align=True)
        occluders = status.occluders(context.view_layer)
        stale = 0
        for ob in meshes[:MAX_LISTED_OBJECTS]:
            text, icon = status.object_state(context.scene, ob, occluders)
            stale += text.startswith(("Out of date", "Edited"))
            split = col.split(factor=0.5)
            split.label(text=ob.name, icon='OUTLINER_OB_MESH')
            split.label(text=text, icon=icon)
        if len(meshes) > MAX_LISTED_OBJECTS:
            col.label(text=f"... and {len(meshes) - MAX_LISTED_OBJECTS} more")
        others = len(selected) - len(meshes)
        if others:
            col.label(text=f"{others} selected object{'s are' if others != 1 else ' is'} not a mesh (ignored)",
                      icon='INFO')
        if stale:
            row = layout.row(align=True)
            row.operator("prt.bake_stale", icon='FILE_REFRESH')
            row.operator("prt.select_stale", text="Select", icon='RESTRICT_SELECT_OFF')


class PRT_PT_bake_info(_BakeChild, bpy.types.Panel):
    """The stored bake of the active object"""
    bl_label = "Active Object's Bake"
    bl_idname = "PRT_PT_bake_info"

    def draw(self, context):
        layout = self.layout
        ob = context.active_object
        if ob is None or ob.type != 'MESH':
            layout.label(text="The active object is not a mesh", icon='INFO')
            return
        info = status.BakeInfo(context.scene, ob)
        if info.meta is None:
            layout.label(text=f"'{ob.name}' is not baked", icon='INFO')
            return
        col = layout.column(align=True)
        _info(col, "Object", ob.name)
        _info(col, "Mode", info.mode_label)
        _info(col, "Order", f"{info.order} ({info.order ** 2} coefficients{' x RGB' if info.channels == 3 else ''})")
        if info.mode != 'UNSHADOWED':
            _info(col, "Samples", f"{info.samples} rays per {'texel' if info.texels else 'vertex'}")
        if info.mode == 'INTERREFLECTED':
            _info(col, "Bounces", str(info.bounces) + (" (automatic)" if info.auto_bounces else ""))
        if info.texels:
            _draw_light_map_info(col, info)
        else:
            _info(col, "Attributes", f"{info.count}" + ("" if info.count <= schema.PRT_MAX_ATTRIBUTES else
                                                          " (relit: the material reads 1)"))
            _info(col, "Vertices", f"{info.vertex_count:,}")
        col = layout.column(align=True)
        _info(col, "Bake Time", f"{info.seconds:.2f} s")
        if info.rays:
            _info(col, "Rays", f"{info.rays:,}")
            _info(col, "Rays/s", f"{info.rays_per_second / 1e6:.2f} M" if info.seconds > 0 else "-")
        else:
            _info(col, "Rays", "none (analytic)")
        layout.label(text="Time and rays of the whole bake this object was part of")
        for problem in (info.edited, info.stale):
            if problem:
                box = layout.box()
                box.alert = True
                _label(box, context, problem, 'ERROR')
        if info.capped:
            _label(layout, context, info.capped, 'INFO')
        for note in info.render_notes:
            _label(layout, context, note, 'ERROR')


class PRT_PT_shading(_PRTPanel, bpy.types.Panel):
    """PRT materials and the lighting attribute of the selected baked objects"""
    bl_label = "Shading"
    bl_idname = "PRT_PT_shading"

    def draw(self, context):
        layout = self.layout
        row = layout.row(align=True)
        row.operator("prt.setup_shading", text="Set Up", icon='MATERIAL')
        row.operator("prt.remove_shading", text="Remove", icon='X')
        row = layout.row(align=True)
        row.operator("prt.apply_lighting", icon='LIGHT_SUN')
        row.operator("prt.preview_lighting", text="", icon='SHADING_SOLID')
        shading = getattr(getattr(context, "space_data", None), "shading", None)
        kind = getattr(shading, "type", None)
        if kind in {'SOLID', 'WIREFRAME'}:
            _label(layout, context, "Use Material Preview or Rendered shading to see PRT", 'INFO')
        elif kind == 'RENDERED' and context.scene.render.engine == 'BLENDER_WORKBENCH':
            _label(layout, context, "Workbench does not show PRT materials: use Eevee or Cycles", 'INFO')
        if status.is_animated():
            _label(layout, context, f"Apply Lighting uses the keyframed lighting at frame "
                   f"{context.scene.frame_current}", 'KEYFRAME_HLT')
        for name, how, cost, fits in status.material_costs(context.active_object):
            box = layout.box()
            box.alert = not fits
            _label(box, context, f"'{name}' ({how}): {cost}", 'MATERIAL' if fits else 'ERROR')


class PRT_UL_time_keys(bpy.types.UIList):
    """Daytime keys in frame order: name, frame and HDRI file"""

    def filter_items(self, context, data, propname):
        return [], status.time_key_display_order(getattr(data, propname))

    def draw_item(self, context, layout, data, item, icon, active_data, active_propname, index=0, flt_flag=0):
        if self.layout_type in {'DEFAULT', 'COMPACT'}:
            split = layout.split(factor=0.45, align=True)
            split.prop(item, "name", text="", emboss=False, icon='TIME')
            row = split.row(align=True)
            row.label(text=str(item.frame))
            if item.source == 'SKY':
                row.label(text=f"Sky, sun {math.degrees(item.sun_elevation):.0f} deg", icon='LIGHT_SUN')
            else:
                row.label(text=os.path.basename(item.filepath) or "no HDRI",
                          icon='IMAGE_DATA' if _file_found(item.filepath) else 'ERROR')
        else:
            layout.alignment = 'CENTER'
            layout.label(text=str(item.frame))


class PRT_PT_daytime(_PRTPanel, bpy.types.Panel):
    """Daytime relighting: HDRIs keyed at frames"""
    bl_label = "Daytime"
    bl_idname = "PRT_PT_daytime"
    bl_options = {'DEFAULT_CLOSED'}

    def draw(self, context):
        layout = self.layout
        scene = context.scene
        settings = scene.prt
        keys = settings.time_keys
        index = settings.time_key_index
        row = layout.row()
        row.template_list("PRT_UL_time_keys", "", settings, "time_keys", settings, "time_key_index",
                          rows=4 if len(keys) else 2)
        col = row.column(align=True)
        col.operator("prt.time_key_add", icon='ADD', text="")
        col.operator("prt.time_key_remove", icon='REMOVE', text="")
        col.separator()
        position = status.time_key_display_order(keys)[index] if 0 <= index < len(keys) else -1
        up = col.row(align=True)
        up.enabled = position > 0
        up.operator("prt.time_key_move", icon='TRIA_UP', text="").direction = 'UP'
        down = col.row(align=True)
        down.enabled = 0 <= position < len(keys) - 1
        down.operator("prt.time_key_move", icon='TRIA_DOWN', text="").direction = 'DOWN'

        body = _split(layout.column())
        if 0 <= index < len(keys):
            key = keys[index]
            col = body.column()
            col.prop(key, "frame")
            col.prop(key, "source")
            if key.source == 'SKY':
                col.prop(key, "sun_elevation")
                col.prop(key, "sun_rotation")
            else:
                col.prop(key, "filepath")
            col.prop(key, "strength")
            col.prop(key, "rotation_z")
            if key.source == 'HDRI' and not key.filepath:
                col.label(text="Choose this key's HDRI file", icon='INFO')
            elif key.source == 'HDRI' and not _file_found(key.filepath):
                col.label(text="HDRI file not found", icon='ERROR')
            if sum(1 for k in keys if k.frame == key.frame) > 1:
                col.label(text=f"Another key is at frame {key.frame}", icon='ERROR')
        col = body.column()
        col.prop(settings, "interpolation")
        row = body.row()
        row.scale_y = 1.3
        _set(row.operator("prt.key_daytime", icon='KEYINGSET'), props.conversion_operator_values(settings))
        row = body.row(align=True)
        row.operator("prt.keyframe_lighting", icon='KEY_HLT').interpolation = settings.interpolation
        row.operator("prt.clear_lighting_keys", icon='KEY_DEHLT')
        frames = status.keyed_frames()
        if frames:
            body.label(text=f"Lighting keyed at {len(frames)} frame{'s' if len(frames) != 1 else ''} "
                       f"({frames[0]:g} to {frames[-1]:g})", icon='KEYFRAME_HLT')


panel_classes = (PRT_PT_lighting, PRT_PT_lighting_world_render, PRT_PT_lighting_hdris, PRT_PT_lighting_preview,
                 PRT_PT_bake, PRT_PT_bake_objects, PRT_PT_bake_info,
                 PRT_PT_shading, PRT_PT_daytime)
classes = (PRT_UL_time_keys,) + panel_classes


def set_category(category):
    """Move the panels to the sidebar tab ``category`` (re-registers them, as Blender requires)."""
    category = category.strip() or DEFAULT_CATEGORY
    registered = [cls for cls in panel_classes if cls.is_registered]
    for cls in reversed(registered):
        bpy.utils.unregister_class(cls)
    for cls in panel_classes:
        cls.bl_category = category
    for cls in registered:
        bpy.utils.register_class(cls)


def register(category=DEFAULT_CATEGORY):
    for cls in panel_classes:
        cls.bl_category = category.strip() or DEFAULT_CATEGORY
    for cls in classes:
        bpy.utils.register_class(cls)


def unregister():
    for cls in reversed(classes):
        bpy.utils.unregister_class(cls)

# SPDX-License-Identifier: GPL-3.0-or-later
"""Shading and daytime operators: PRT materials, lighting keyframes, daytime keys."""

import bpy
from bpy.props import BoolProperty, EnumProperty, IntProperty

from ..bake import schema
from ..bake.errors import PRTError
from ..bake.lighting import auto, daytime, lighting, world
from ..bake.shading import glossy, material
from ..bake.state import props
from .bake import NO_LIGHTING, Undoable, _baked, _selected_meshes, refuse
from .world import ConversionSettings


class PRT_OT_setup_shading(Undoable, bpy.types.Operator):
    """Give the selected baked objects PRT materials: albedo times the per-vertex SH lighting, shown as emission.
The original materials are kept and come back with Remove Shading"""
    bl_idname = "prt.setup_shading"
    bl_label = "Set Up Shading"

    glossy: BoolProperty(name="Glossy", default=True, description="Materials with a specular lobe (Principled "
                         "BSDF) also get it, relit from the SH lighting; off: diffuse only")

    @classmethod
    def poll(cls, context):
        objs = _selected_meshes(context)
        if not objs:
            return refuse(cls, "Select the baked mesh objects")
        if not _baked(context):
            return refuse(cls, "No selected object is baked: run Bake Transfer first")
        return True

    def execute(self, context):
        objs = _baked(context)
        skipped = len(_selected_meshes(context)) - len(objs)
        try:
            warnings = material.setup(objs, glossy=self.glossy)
        except PRTError as ex:
            self.report({'ERROR'}, str(ex))
            return {'CANCELLED'}
        if lighting.lighting_order(context.scene) == 0:
            warnings.append("The scene has no SH lighting yet: run Convert World (the objects show black until then)")
        else:
            lighting.refresh(context.scene) if not daytime.is_animated() else None
        for w in warnings:
            self.report({'WARNING'}, w)
        msg = f"PRT shading on {len(objs)} object{'s' if len(objs) != 1 else ''}" + glossy.summary(objs)
        if skipped:
            msg += f" ({skipped} selected mesh{'es' if skipped != 1 else ''} not baked, skipped)"
        self.report({'INFO'}, msg)
        return {'FINISHED'}


class PRT_OT_remove_shading(Undoable, bpy.types.Operator):
    """Put the original materials back on the selected objects"""
    bl_idname = "prt.remove_shading"
    bl_label = "Remove Shading"

    @classmethod
    def poll(cls, context):
        objs = _selected_meshes(context)
        if not any(material.is_prt_material(s.material) for o in objs for s in o.material_slots):
            return refuse(cls, "No selected object has PRT shading")
        return True

    def execute(self, context):
        n = material.remove(_selected_meshes(context))
        self.report({'INFO'}, f"Restored {n} material slot{'s' if n != 1 else ''}")
        return {'FINISHED'}


class PRT_OT_keyframe_lighting(Undoable, bpy.types.Operator):
    """Keyframe the current SH lighting (every coefficient of the shared "PRT Lighting" group) at a frame"""
    bl_idname = "prt.keyframe_lighting"
    bl_label = "Keyframe Lighting"

    frame: IntProperty(name="Frame", description="Frame to key (default: the current frame)", default=-(2 ** 30),
                       subtype='TIME')
    interpolation: EnumProperty(name="Interpolation", items=schema.INTERPOLATIONS, default='LINEAR',
                                description="Interpolation of the new keys")

    @classmethod
    def poll(cls, context):
        if context.scene is None or lighting.lighting_order(context.scene) == 0:
            return refuse(cls, NO_LIGHTING)
        return True

    def execute(self, context):
        scene = context.scene
        frame = scene.frame_current if self.frame == -(2 ** 30) else self.frame
        try:
            n = daytime.keyframe(frame, lighting.scene_lighting(scene), self.interpolation)
        except PRTError as ex:
            self.report({'ERROR'}, str(ex))
            return {'CANCELLED'}
        self.report({'INFO'}, f"Keyed {n} lighting values at frame {frame}")
        return {'FINISHED'}


class PRT_OT_clear_lighting_keys(Undoable, bpy.types.Operator):
    """Remove every keyframe of the SH lighting (the current values stay)"""
    bl_idname = "prt.clear_lighting_keys"
    bl_label = "Clear Lighting Keys"

    @classmethod
    def poll(cls, context):
        if not daytime.is_animated():
            return refuse(cls, "The lighting has no keyframes")
        return True

    def execute(self, context):
        daytime.clear()
        return {'FINISHED'}


class PRT_OT_time_key_add(Undoable, bpy.types.Operator):
    """Add a daytime key (an HDRI at a frame) after the selected one"""
    bl_idname = "prt.time_key_add"
    bl_label = "Add Time Key"

    def execute(self, context):
        s = context.scene.prt
        last = max((k.frame for k in s.time_keys), default=context.scene.frame_start - 24)
        key = s.time_keys.add()
        key.name = f"Key {len(s.time_keys)}"
        key.frame = last + 24
        s.time_key_index = len(s.time_keys) - 1
        return {'FINISHED'}


class PRT_OT_time_key_remove(Undoable, bpy.types.Operator):
    """Remove the selected daytime key"""
    bl_idname = "prt.time_key_remove"
    bl_label = "Remove Time Key"

    @classmethod
    def poll(cls, context):
        if context.scene is None:
            return False
        s = context.scene.prt
        if not 0 <= s.time_key_index < len(s.time_keys):
            return refuse(cls, "No time key selected")
        return True

    def execute(self, context):
        s = context.scene.prt
        s.time_keys.remove(s.time_key_index)
        s.time_key_index = min(s.time_key_index, max(0, len(s.time_keys) - 1))
        return {'FINISHED'}


class PRT_OT_time_key_move(Undoable, bpy.types.Operator):
    """Move the selected daytime key earlier or later in the day: it swaps frames with its neighbour (the list
shows the keys in frame order)"""
    bl_idname = "prt.time_key_move"
    bl_label = "Move Time Key"

    direction: EnumProperty(items=(('UP', "Up", "Earlier: swap frames with the key before"),
                                   ('DOWN', "Down", "Later: swap frames with the key after")), name="Direction",
                            description="Where to move the key in time")

    @classmethod
    def poll(cls, context):
        if context.scene is None:
            return False
        s = context.scene.prt
        if len(s.time_keys) < 2:
            return refuse(cls, "Needs at least two time keys")
        if not 0 <= s.time_key_index < len(s.time_keys):
            return refuse(cls, "No time key selected")
        return True

    def execute(self, context):
        s = context.scene.prt
        i = s.time_key_index
        if daytime.swap_with_neighbour(s.time_keys, i, -1 if self.direction == 'UP' else 1) is None:
            self.report({'WARNING'}, f"'{s.time_keys[i].name}' is already the "
                        f"{'first' if self.direction == 'UP' else 'last'} time key")
            return {'CANCELLED'}
        return {'FINISHED'}


class PRT_OT_key_daytime(ConversionSettings, Undoable, bpy.types.Operator):
    """Convert every daytime key's HDRI to SH and keyframe the lighting at its frame (replacing earlier lighting
keys), so the animation plays through the day"""
    bl_idname = "prt.key_daytime"
    bl_label = "Key All"

    @classmethod
    def poll(cls, context):
        if context.scene is None or not len(context.scene.prt.time_keys):
            return refuse(cls, "Add time keys first")
        return True

    def execute(self, context):
        scene = context.scene
        props.seed_operator(self, props.conversion_operator_values(scene.prt))
        try:
            order = auto.key_order(scene, self.error_budget, split=self.split_sun) if self.auto_order else \
                world.check_order(self.order or scene.prt.order)
            n, warnings = daytime.key_all(scene, order, scene.prt.interpolation, self.split_sun)
        except PRTError as ex:
            self.report({'ERROR'}, str(ex))
            return {'CANCELLED'}
        for w in warnings + [glossy.daytime_note()]:
            if w:
                self.report({'WARNING'}, w)
        self.report({'INFO'}, f"Keyed {n} time key{'s' if n != 1 else ''} at order {order}")
        return {'FINISHED'}


classes = (PRT_OT_setup_shading, PRT_OT_remove_shading, PRT_OT_keyframe_lighting, PRT_OT_clear_lighting_keys,
           PRT_OT_time_key_add, PRT_OT_time_key_remove, PRT_OT_time_key_move, PRT_OT_key_daytime)

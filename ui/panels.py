# SPDX-License-Identifier: GPL-3.0-or-later
"""The "PRT" tab of the 3D viewport sidebar."""

import bpy

from ..bake import lighting


class PRT_PT_lighting(bpy.types.Panel):
    bl_label = "Lighting"
    bl_idname = "PRT_PT_lighting"
    bl_space_type = 'VIEW_3D'
    bl_region_type = 'UI'
    bl_category = "PRT"

    def draw(self, context):
        layout = self.layout
        layout.use_property_split = True
        layout.use_property_decorate = False
        scene = context.scene
        settings = scene.prt
        layout.prop(scene, "world")
        layout.prop(settings, "order")
        layout.prop(settings, "strength")
        layout.prop(settings, "env_rotation")
        row = layout.row(align=True)
        row.operator("prt.world_to_sh", icon='WORLD')
        row.operator("prt.load_hdri", icon='FILE_IMAGE')
        n = lighting.lighting_order(scene)
        col = layout.column(align=True)
        if n:
            col.label(text=f"Order {n} from {settings.lighting_source}")
        else:
            col.label(text="No lighting converted yet", icon='INFO')


classes = (PRT_PT_lighting,)


def register():
    for cls in classes:
        bpy.utils.register_class(cls)


def unregister():
    for cls in reversed(classes):
        bpy.utils.unregister_class(cls)

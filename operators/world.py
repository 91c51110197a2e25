# SPDX-License-Identifier: GPL-3.0-or-later
"""World lighting operators: convert the world to SH, load an HDRI."""

import bpy
from bpy.props import BoolProperty, IntProperty, StringProperty

from ..bake import lighting, world


def _report_conversion(op, conv, order):
    for w in conv.warnings:
        op.report({'WARNING'}, w)
    if conv.reused:
        op.report({'INFO'}, f"World unchanged: kept the order-{order} lighting from {conv.source.describe()}")
    else:
        op.report({'INFO'}, f"Converted {conv.source.describe()} to order-{order} SH in {conv.seconds * 1e3:.0f} ms")


def _convert(op, context, order, force):
    scene = context.scene
    try:
        conv = world.convert_and_store(scene, order, force=force, progress=lambda s: print(f"PRT: {s}"))
    except world.WorldError as ex:
        op.report({'ERROR'}, str(ex))
        return {'CANCELLED'}
    _report_conversion(op, conv, order)
    return {'FINISHED'}


class PRT_OT_world_to_sh(bpy.types.Operator):
    """Convert the scene's world to SH lighting and store it on the scene (and in the shared "PRT Lighting" group)"""
    bl_idname = "prt.world_to_sh"
    bl_label = "Convert World"
    bl_options = {'REGISTER', 'UNDO'}

    order: IntProperty(name="Order", description="SH order n: bands 0..n-1, n*n coefficients (0 = the scene's "
                       "Lighting order setting)", default=0, min=0, max=64, soft_max=9)
    force: BoolProperty(name="Force", description="Convert even when the world is unchanged since the last "
                        "conversion", default=False)

    @classmethod
    def poll(cls, context):
        if context.scene is None:
            return False
        if context.scene.world is None:
            cls.poll_message_set("The scene has no world")
            return False
        return True

    def execute(self, context):
        order = self.order or context.scene.prt.order
        return _convert(self, context, order, self.force)


class PRT_OT_load_hdri(bpy.types.Operator):
    """Set up a new world from an HDRI file and convert it to SH lighting in one step"""
    bl_idname = "prt.load_hdri"
    bl_label = "Load HDRI"
    bl_options = {'REGISTER', 'UNDO'}

    filepath: StringProperty(name="File Path", description="HDRI image (EXR, HDR, ...)", subtype='FILE_PATH')
    filter_glob: StringProperty(default="*.exr;*.hdr;*.png;*.jpg;*.jpeg;*.tif;*.tiff", options={'HIDDEN'})
    order: IntProperty(name="Order", description="SH order (0 = the scene's Lighting order setting)", default=0,
                       min=0, max=64, soft_max=9)

    @classmethod
    def poll(cls, context):
        return context.scene is not None

    def invoke(self, context, event):
        context.window_manager.fileselect_add(self)
        return {'RUNNING_MODAL'}

    def execute(self, context):
        scene = context.scene
        order = self.order or scene.prt.order
        try:
            world.check_order(order)
            new_world = world.setup_hdri_world(self.filepath)
        except world.WorldError as ex:
            self.report({'ERROR'}, str(ex))
            return {'CANCELLED'}
        old = scene.world
        scene.world = new_world
        result = _convert(self, context, order, force=True)
        if result == {'CANCELLED'}:
            scene.world = old
            bpy.data.worlds.remove(new_world)
        return result


classes = (PRT_OT_world_to_sh, PRT_OT_load_hdri)

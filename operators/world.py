# SPDX-License-Identifier: GPL-3.0-or-later
"""World lighting operators: convert the world to SH, load an HDRI."""

import bpy
from bpy.props import BoolProperty, FloatProperty, IntProperty, StringProperty

from ..bake import auto, lighting, world
from ..bake.errors import PRTError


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
    except PRTError as ex:
        op.report({'ERROR'}, str(ex))
        return {'CANCELLED'}
    _report_conversion(op, conv, order)
    return {'FINISHED'}


def _convert_auto(op, context, order, budget, split_sun):
    """Automatic order and/or sun split (bake.auto.convert_auto); reports the choice and the predicted error."""
    try:
        conv = auto.convert_auto(context.scene, budget, split_sun, order=order, progress=lambda s: print(f"PRT: {s}"))
    except PRTError as ex:
        op.report({'ERROR'}, str(ex))
        return {'CANCELLED'}
    for w in conv.warnings:
        op.report({'WARNING'}, w)
    how = f"automatic order {conv.order} (budget {budget:g}%)" if order is None else f"order {conv.order}"
    sun = ""
    if conv.suns:
        sun = (f", sun split out as a directional light (without the split: "
               f"{100 * conv.predicted_plain:.2f}%)")
    op.report({'INFO'}, f"Converted {conv.source.describe()} to {how} SH in {conv.seconds * 1e3:.0f} ms: predicted "
              f"irradiance error {100 * conv.predicted:.2f}%{sun}")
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
    auto_order: BoolProperty(name="Auto Order", description="Choose the lowest order whose predicted irradiance "
                             "error (relative RMS of the luminance over all normals, from an order-16 analysis) is "
                             "under the error budget; ignores Order", default=False)
    error_budget: FloatProperty(name="Error Budget", description="Automatic order: largest predicted truncation "
                                "error of the unshadowed irradiance, percent", default=auto.DEFAULT_BUDGET,
                                min=0.01, soft_max=10.0, subtype='PERCENTAGE')
    split_sun: BoolProperty(name="Split Sun", description="Take the dominant sun out of the environment as an exact "
                            "directional light (its own shadow ray in the bake) when that lowers the error",
                            default=False)

    @classmethod
    def poll(cls, context):
        if context.scene is None:
            return False
        if context.scene.world is None:
            cls.poll_message_set("The scene has no world")
            return False
        return True

    def execute(self, context):
        if self.auto_order or self.split_sun:
            return _convert_auto(self, context, None if self.auto_order else (self.order or context.scene.prt.order),
                                 self.error_budget, self.split_sun)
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
        images = set(bpy.data.images)

        def drop_new_images():
            for img in set(bpy.data.images) - images:
                bpy.data.images.remove(img)          # loaded by this refused call: leave nothing behind

        try:
            world.check_order(order)
            new_world = world.setup_hdri_world(self.filepath)
        except PRTError as ex:
            drop_new_images()
            self.report({'ERROR'}, str(ex))
            return {'CANCELLED'}
        old = scene.world
        scene.world = new_world
        result = _convert(self, context, order, force=True)
        if result == {'CANCELLED'}:
            scene.world = old
            bpy.data.worlds.remove(new_world)
            drop_new_images()
        return result


classes = (PRT_OT_world_to_sh, PRT_OT_load_hdri)

# SPDX-License-Identifier: GPL-3.0-or-later
"""World lighting operators: convert the world to SH, load an HDRI."""

import bpy
from bpy.props import BoolProperty, FloatProperty, IntProperty, StringProperty

from ..bake import schema
from ..bake.errors import PRTError
from ..bake.lighting import auto, world
from ..bake.shading import glossy
from ..bake.state import props
from .bake import Undoable, refuse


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
    _refresh_images(op, scene)
    return {'FINISHED'}


def _refresh_images(op, scene):
    """Glossy materials reading a prefiltered image follow the new lighting's HDRI (or the report says to set up)."""
    msg = glossy.refresh_images(scene)
    if msg:
        op.report({'WARNING'} if "Set Up Shading" in msg else {'INFO'}, msg)


def _convert_with(op, context, force):
    """Convert the scene's world with the operator's order, Auto Order, error budget and Split Sun."""
    order = op.order or context.scene.prt.order
    if op.auto_order or op.split_sun:
        return _convert_auto(op, context, None if op.auto_order else order, op.error_budget, op.split_sun)
    return _convert(op, context, order, force)


def _convert_auto(op, context, order, budget, split_sun):
    """Automatic order and/or sun split (bake.lighting.auto.convert_auto); reports the choice and the predicted error."""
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
    _refresh_images(op, context.scene)
    return {'FINISHED'}


class ConversionSettings:
    """The lighting settings of every operator that converts lighting (Convert World, Load HDRI, Key All): declared
    once; unset ones default from the scene (``props.conversion_operator_values``)."""

    order: IntProperty(name="Order", description="Detail of the lighting (order n stores n*n coefficients; 0 = the "
                       "scene's Lighting order). Default: the scene's Lighting settings", default=0, min=0,
                       soft_max=schema.MAX_ORDER)          # no hard max: a script's 17 is refused with a message
    auto_order: BoolProperty(name="Auto Order", description="Choose the lowest order whose predicted error of the "
                             "light on the surfaces is under the error budget; ignores Order", default=False)
    error_budget: FloatProperty(name="Error Budget", description="Automatic order: largest predicted error of the "
                                "light on the surfaces, percent", default=schema.DEFAULT_BUDGET, min=0.01,
                                soft_max=10.0, subtype='PERCENTAGE')
    split_sun: BoolProperty(name="Split Sun", description="Take the dominant sun out of the environment as an exact "
                            "directional light with its own shadow, when that lowers the error", default=False)


class PRT_OT_world_to_sh(ConversionSettings, Undoable, bpy.types.Operator):
    """Convert the scene's world to SH lighting and store it on the scene (and in the shared "PRT Lighting" group)"""
    bl_idname = "prt.world_to_sh"
    bl_label = "Convert World"

    force: BoolProperty(name="Force", description="Convert even when the world is unchanged since the last "
                        "conversion", default=False)

    @classmethod
    def poll(cls, context):
        if context.scene is None:
            return False
        if context.scene.world is None:
            return refuse(cls, "The scene has no world")
        return True

    def execute(self, context):
        props.seed_operator(self, props.conversion_operator_values(context.scene.prt))
        return _convert_with(self, context, self.force)


class PRT_OT_load_hdri(ConversionSettings, Undoable, bpy.types.Operator):
    """Set up a new world from an HDRI file and convert it to SH lighting in one step"""
    bl_idname = "prt.load_hdri"
    bl_label = "Load HDRI"

    filepath: StringProperty(name="File Path", description="HDRI image (EXR, HDR, ...)", subtype='FILE_PATH')
    filter_glob: StringProperty(default="*.exr;*.hdr;*.png;*.jpg;*.jpeg;*.tif;*.tiff", options={'HIDDEN'})

    @classmethod
    def poll(cls, context):
        return context.scene is not None

    def invoke(self, context, event):
        if self.filepath:                 # a button that names the file (the bundled HDRIs): no file browser
            return self.execute(context)
        context.window_manager.fileselect_add(self)
        return {'RUNNING_MODAL'}

    def execute(self, context):
        scene = context.scene
        props.seed_operator(self, props.conversion_operator_values(scene.prt))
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
        result = _convert_with(self, context, force=True)
        if result == {'CANCELLED'}:
            scene.world = old
            bpy.data.worlds.remove(new_world)
            drop_new_images()
        return result


classes = (PRT_OT_world_to_sh, PRT_OT_load_hdri)

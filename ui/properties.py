# SPDX-License-Identifier: GPL-3.0-or-later
"""Properties of the add-on: ``scene.prt`` (a PropertyGroup)."""

import bpy
from bpy.props import EnumProperty, FloatProperty, FloatVectorProperty, IntProperty, PointerProperty, StringProperty

from ..bake import lighting


def _rotation_changed(self, context):
    # Live: re-rotates the stored coefficients with sh.rotation and pushes them to the shared node group.
    lighting.refresh(self.id_data)


class PRT_SceneSettings(bpy.types.PropertyGroup):
    order: IntProperty(
        name="Order", description="SH order n for world conversion: bands 0..n-1, n*n coefficients",
        default=3, min=1, max=lighting.MAX_ORDER, soft_max=9)
    strength: FloatProperty(
        name="Strength", description="Multiplier applied to the converted lighting", default=1.0,
        min=0.0, soft_max=10.0, update=_rotation_changed)
    env_rotation: FloatVectorProperty(
        name="Environment Rotation", description="Rotates the stored SH lighting without re-projecting the world",
        subtype='EULER', size=3, default=(0.0, 0.0, 0.0), update=_rotation_changed)
    render_resolution: IntProperty(
        name="Render Resolution", description="Width of the equirectangular render of procedural worlds "
        "(height is half). A small bright sun needs 512 or more", default=512, min=8, soft_max=2048)
    render_samples: IntProperty(
        name="Render Samples", description="Cycles samples per pixel when rendering a procedural world",
        default=32, min=1, soft_max=1024)
    # Read-only state written by world_to_sh (shown in the panel).
    lighting_source: StringProperty(
        name="Source", description="Where the current lighting came from (image name, 'color' or 'rendered')")
    lighting_hash: StringProperty(
        name="Input Hash", description="Hash of the inputs of the current lighting; an unchanged world is not "
        "converted again")


classes = (PRT_SceneSettings,)


def register():
    for cls in classes:
        bpy.utils.register_class(cls)
    bpy.types.Scene.prt = PointerProperty(type=PRT_SceneSettings)


def unregister():
    del bpy.types.Scene.prt
    for cls in reversed(classes):
        bpy.utils.unregister_class(cls)

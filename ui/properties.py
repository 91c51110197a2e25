# SPDX-License-Identifier: GPL-3.0-or-later
"""Properties of the add-on: ``scene.prt`` (a PropertyGroup)."""

import bpy
from bpy.props import (CollectionProperty, EnumProperty, FloatProperty, FloatVectorProperty, IntProperty,
                       PointerProperty, StringProperty)

from ..bake import lighting


def _rotation_changed(self, context):
    # Live: re-rotates the stored coefficients with sh.rotation and pushes them to the shared node group.
    lighting.refresh(self.id_data)


class PRT_TimeKey(bpy.types.PropertyGroup):
    """One key of a daytime relighting animation: an HDRI shown at a frame."""
    # name (the list label) comes from PropertyGroup
    frame: IntProperty(name="Frame", description="Frame at which this lighting is keyed", default=1)
    filepath: StringProperty(name="HDRI", description="HDRI image file for this time of day", subtype='FILE_PATH')
    strength: FloatProperty(name="Strength", description="Multiplier of this key's lighting", default=1.0, min=0.0,
                            soft_max=10.0)
    rotation_z: FloatProperty(name="Rotation", description="Rotation of this key's environment about Z (added to "
                              "the scene's environment rotation)", subtype='ANGLE', default=0.0)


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
    time_keys: CollectionProperty(type=PRT_TimeKey, name="Time Keys",
                                  description="Daytime relighting: HDRIs keyed at frames")
    time_key_index: IntProperty(name="Active Time Key", description="The selected time key", default=0, min=0)
    interpolation: EnumProperty(
        name="Interpolation", description="How the lighting changes between keys",
        items=(('LINEAR', "Linear", "Interpolate SH coefficients linearly, which interpolates the lighting "
                "linearly (default)"),
               ('BEZIER', "Bezier", "Ease in and out between keys"),
               ('CONSTANT', "Constant", "Hold each key's lighting until the next key")),
        default='LINEAR')


classes = (PRT_TimeKey, PRT_SceneSettings)


def register():
    for cls in classes:
        bpy.utils.register_class(cls)
    bpy.types.Scene.prt = PointerProperty(type=PRT_SceneSettings)


def unregister():
    del bpy.types.Scene.prt
    for cls in reversed(classes):
        bpy.utils.unregister_class(cls)

# SPDX-License-Identifier: GPL-3.0-or-later
"""Properties of the add-on: ``scene.prt`` (a PropertyGroup) and the bake progress on the WindowManager.

- ``scene.prt``: lighting conversion settings and state, the bake settings the Bake panel passes to
  ``prt.bake_transfer``, and the daytime time keys. Nothing per object: a bake's settings are stored with the mesh
  (``bake.transfer.read_meta``).
- ``window_manager.prt_progress`` (-1 when idle, 0..1 while the modal bake runs) and ``prt_progress_text``: written by
  the modal bake, drawn by the Bake panel. WindowManager properties are not saved in .blend files.
"""

import bpy
from bpy.props import (BoolProperty, CollectionProperty, EnumProperty, FloatProperty, FloatVectorProperty, IntProperty,
                       PointerProperty, StringProperty)

from ..bake import lighting, transfer

BAKE_MODES = (
    ('UNSHADOWED', "Unshadowed", "Clamped cosine only, no rays: fast, no shadows"),
    ('SHADOWED', "Shadowed", "Visibility from ray casting: shadows from every visible mesh"),
    ('INTERREFLECTED', "Interreflected", "Shadows plus light bounced between the surfaces (RGB transfer, colored "
     "by the materials' base color)"),
)


def _rotation_changed(self, context):
    # Live: re-rotates the stored coefficients with sh.rotation and pushes them to the shared node group.
    lighting.refresh(self.id_data)


class PRT_TimeKey(bpy.types.PropertyGroup):
    """One key of a daytime relighting animation: an HDRI, or a Sky Texture sun position, shown at a frame."""
    # name (the list label) comes from PropertyGroup
    frame: IntProperty(name="Frame", description="Frame at which this lighting is keyed", default=1)
    source: EnumProperty(
        name="Source", description="What lights this time of day",
        items=(('HDRI', "HDRI", "An HDRI image file"),
               ('SKY', "Sky", "Blender's physical Sky Texture at a sun position (rendered by Cycles, the sun disc "
                "added exactly)")),
        default='HDRI')
    filepath: StringProperty(name="HDRI", description="HDRI image file for this time of day", subtype='FILE_PATH')
    sun_elevation: FloatProperty(name="Sun Elevation", description="Sun angle above the horizon (Sky source)",
                                 subtype='ANGLE', default=0.5236, min=-1.5708, max=1.5708)
    sun_rotation: FloatProperty(name="Sun Rotation", description="Sun rotation about the zenith: 0 puts the sun "
                                "at +Y, 90 degrees at +X (Sky source)", subtype='ANGLE', default=0.0)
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
    # Bake settings: the Bake panel passes them to prt.bake_transfer. Add-on preferences seed bake_order and
    # bake_samples (ui/preferences.py: apply_preferences).
    bake_mode: EnumProperty(
        name="Mode", description="What the transfer captures: shadows, and light bounced between surfaces",
        items=BAKE_MODES, default='SHADOWED')
    bake_order: IntProperty(
        name="Order", description="SH order n of the transfer: bands 0..n-1, n*n coefficients per channel. Eevee "
        "shades scalar transfer up to order 7 and RGB (interreflected) transfer up to order 4",
        default=3, min=1, max=transfer.MAX_ORDER, soft_max=8)
    bake_samples: IntProperty(
        name="Samples", description="Rays per vertex (a power of two is best; more rays, less noise)",
        default=256, min=1, soft_min=16, soft_max=4096)
    bake_bounces: IntProperty(
        name="Bounces", description="Indirect bounces of light between the surfaces (Interreflected mode)",
        default=2, min=0, soft_max=8)
    # Model only what the scene needs (automatic settings).
    auto_order: BoolProperty(
        name="Auto Order", description="Pick the lowest SH order whose predicted irradiance truncation error stays "
        "under the error budget (Convert World, and Bake from the scene's lighting or daytime keys)", default=False)
    error_budget: FloatProperty(
        name="Error Budget", description="Largest predicted truncation error (relative RMS, percent) for Auto Order",
        default=2.0, min=0.01, soft_max=20.0, subtype='PERCENTAGE')
    split_sun: BoolProperty(
        name="Split Sun", description="Take the dominant sun out of the environment as an exact directional light "
        "with its own per-vertex shadow (kept only when it lowers the predicted error)", default=False)
    bake_adaptive: BoolProperty(
        name="Adaptive Samples", description="Cast rays in doubling batches and stop per vertex once its rays all "
        "escaped or its transfer converged (Samples is then the maximum)", default=True)
    bake_auto_mode: BoolProperty(
        name="Skip Unshadowed Objects", description="Convex objects that see no other geometry get exact unshadowed "
        "transfer without casting rays", default=False)


classes = (PRT_TimeKey, PRT_SceneSettings)


def register():
    for cls in classes:
        bpy.utils.register_class(cls)
    bpy.types.Scene.prt = PointerProperty(type=PRT_SceneSettings, name="PRT",
                                          description="PRT Bake settings of the scene")
    bpy.types.WindowManager.prt_progress = FloatProperty(
        name="Bake Progress", description="Progress of the running PRT bake (0 to 1), -1 when no bake runs",
        default=-1.0, min=-1.0, max=1.0)
    bpy.types.WindowManager.prt_progress_text = StringProperty(
        name="Bake Status", description="What the running PRT bake is doing")


def unregister():
    del bpy.types.WindowManager.prt_progress_text
    del bpy.types.WindowManager.prt_progress
    del bpy.types.Scene.prt
    for cls in reversed(classes):
        bpy.utils.unregister_class(cls)

# SPDX-License-Identifier: GPL-3.0-or-later
"""The data model: ``scene.prt`` (a PropertyGroup) and the bake progress on the WindowManager.

- ``scene.prt``: lighting conversion settings and state, the bake settings (the operators default from them:
  :func:`bake_operator_values`, :func:`seed_operator`), and the daytime time keys. Nothing per object: a bake's
  settings are stored with the mesh (``bake.store.vertex_store.read_meta``). Settings that animation cannot drive (no update
  runs on playback) are not animatable.
- ``window_manager.prt_progress`` (-1 when idle, 0..1 while the modal bake runs) and ``prt_progress_text``: written by
  the modal bake, drawn by the Bake panel. WindowManager properties are not saved in .blend files.
"""

import bpy
from bpy.props import (BoolProperty, CollectionProperty, EnumProperty, FloatProperty, FloatVectorProperty, IntProperty,
                       PointerProperty, StringProperty)

from .. import schema
from ..errors import WorldError
from ..lighting import lighting

_STATIC = set()           # options: not animatable (an F-curve would not run the update nor reach the bake)


def _rotation_changed(self, context):
    # Live: re-rotates the stored coefficients with sh.rotation and pushes them to the shared node group. A NaN
    # set by a script leaves the group as it was (the operators that read the lighting name the setting).
    try:
        lighting.refresh(self.id_data)
    except WorldError:
        pass


class PRT_TimeKey(bpy.types.PropertyGroup):
    """One key of a daytime relighting animation: an HDRI, or a Sky Texture sun position, shown at a frame."""
    # name (the list label) comes from PropertyGroup
    frame: IntProperty(name="Frame", description="Frame at which this lighting is keyed", default=1, subtype='TIME',
                       options=_STATIC)
    source: EnumProperty(
        name="Source", description="What lights this time of day",
        items=(('HDRI', "HDRI", "An HDRI image file"),
               ('SKY', "Sky", "Blender's physical Sky Texture at a sun position (rendered by Cycles, the sun disc "
                "added exactly)")),
        default='HDRI', options=_STATIC)
    filepath: StringProperty(name="HDRI", description="HDRI image file for this time of day", subtype='FILE_PATH',
                             options=_STATIC)
    sun_elevation: FloatProperty(name="Sun Elevation", description="Sun angle above the horizon (Sky source)",
                                 subtype='ANGLE', default=0.5236, min=-1.5708, max=1.5708, options=_STATIC)
    sun_rotation: FloatProperty(name="Sun Rotation", description="Sun rotation about the zenith: 0 puts the sun "
                                "at +Y, 90 degrees at +X (Sky source)", subtype='ANGLE', default=0.0, options=_STATIC)
    strength: FloatProperty(name="Strength", description="Multiplier of this key's lighting", default=1.0, min=0.0,
                            soft_max=10.0, options=_STATIC)
    rotation_z: FloatProperty(name="Rotation", description="Rotation of this key's environment about Z (added to "
                              "the scene's environment rotation)", subtype='ANGLE', default=0.0, options=_STATIC)


class PRT_SceneSettings(bpy.types.PropertyGroup):
    order: IntProperty(
        name="Order", description="Detail of the converted lighting: higher orders keep sharper light and shadow "
        "(3: the classic 9 coefficients; order n stores n*n)",
        default=3, min=1, max=schema.MAX_ORDER, soft_max=9, options=_STATIC)
    strength: FloatProperty(
        name="Strength", description="Multiplier applied to the converted lighting", default=1.0,
        min=0.0, soft_max=10.0, update=_rotation_changed, options=_STATIC)
    env_rotation: FloatVectorProperty(
        name="Environment Rotation", description="Rotates the stored SH lighting without re-projecting the world",
        subtype='EULER', size=3, default=(0.0, 0.0, 0.0), update=_rotation_changed, options=_STATIC)
    render_resolution: IntProperty(
        name="Render Resolution", description="Width of the equirectangular render of procedural worlds "
        "(height is half). A small bright sun needs 512 or more", default=512, min=8, soft_max=2048, subtype='PIXEL',
        options=_STATIC)
    render_samples: IntProperty(
        name="Render Samples", description="Cycles samples per pixel when rendering a procedural world",
        default=32, min=1, soft_max=1024, options=_STATIC)
    gltf_export: BoolProperty(
        name="PRT Bake", description="File > Export > glTF 2.0 carries the bakes (vertex transfer, light maps) and the "
        "lighting in the PRTBAKE_transfer extension (docs/gltf.md), with an EXT_lights_image_based fallback",
        default=True, options=_STATIC)
    # Read-only: the stored lighting's record (bake.lighting.lighting.record), written by the conversions.
    lighting_source: StringProperty(
        name="Source", description="Where the current lighting came from (image name, 'color' or 'rendered')",
        get=lambda self: lighting.lighting_source(self.id_data), options=_STATIC)
    lighting_hash: StringProperty(
        name="Input Hash", description="Hash of the inputs of the current lighting; an unchanged world is not "
        "converted again", get=lambda self: lighting.lighting_hash(self.id_data), options=_STATIC)
    time_keys: CollectionProperty(type=PRT_TimeKey, name="Time Keys",
                                  description="Daytime relighting: HDRIs keyed at frames", options=_STATIC)
    time_key_index: IntProperty(name="Active Time Key", description="The selected time key", default=0, min=0,
                                options=_STATIC)
    interpolation: EnumProperty(
        name="Interpolation", description="How the lighting changes between keys",
        items=schema.INTERPOLATIONS, default='LINEAR', options=_STATIC)
    # Bake settings: the Bake panel passes them to prt.bake_transfer. Add-on preferences seed bake_order and
    # bake_samples (ui/preferences.py: apply_preferences).
    bake_mode: EnumProperty(
        name="Mode", description="What the transfer captures: shadows, and light bounced between surfaces",
        items=schema.BAKE_MODES, default='SHADOWED', options=_STATIC)
    bake_order: IntProperty(
        name="Order", description="Detail of the baked shadows and bounces: higher orders keep sharper shadows and "
        "cost more attributes (order n stores n*n values per channel). Eevee shades up to order 7 (Shadowed) and 4 "
        "(Interreflected)",
        default=3, min=1, max=schema.MAX_ORDER, soft_max=8, options=_STATIC)
    bake_samples: IntProperty(
        name="Samples", description="Rays per vertex (a power of two is best; more rays, less noise)",
        default=schema.DEFAULT_SAMPLES, min=1, soft_min=16, soft_max=4096, options=_STATIC)
    bake_auto_samples: BoolProperty(
        name="Auto Samples", description=f"Rays per vertex for the mode: {schema.DENOISED_SHADOWED_SAMPLES} for "
        f"Shadowed with Denoise (the filter takes out the noise more rays would), else {schema.DEFAULT_SAMPLES}; "
        f"per light-map texel {schema.DENOISED_TEXEL_SAMPLES} with Denoise. Off: the Samples you set, for both",
        default=True, options=_STATIC)
    bake_bounces: IntProperty(
        name="Bounces", description="Indirect bounces of light between the surfaces (Interreflected mode)",
        default=schema.DEFAULT_BOUNCES, min=0, soft_max=8, options=_STATIC)
    bake_auto_bounces: BoolProperty(
        name="Auto Bounces", description="Bounce light until the light still to come is under the error budget "
        f"(a closed white room needs many, an open scene one or two; at most {schema.MAX_AUTO_BOUNCES}). Off: the "
        "Bounces you set", default=True, options=_STATIC)
    # Model only what the scene needs (automatic settings).
    auto_order: BoolProperty(
        name="Auto Order", description="Pick the lowest SH order whose predicted irradiance truncation error stays "
        "under the error budget (Convert World, Load HDRI, Key All, and Bake from the scene's lighting or daytime "
        "keys). On by default: the automatic flow", default=True, options=_STATIC)
    error_budget: FloatProperty(
        name="Error Budget", description="Largest predicted truncation error (relative RMS, percent) for Auto Order",
        default=2.0, min=0.01, soft_max=20.0, subtype='PERCENTAGE', options=_STATIC)
    split_sun: BoolProperty(
        name="Split Sun", description="Take the dominant sun out of the environment as an exact directional light "
        "with its own per-vertex shadow (kept only when it lowers the predicted error). On by default",
        default=True,
        options=_STATIC)
    bake_adaptive: BoolProperty(
        name="Adaptive Samples", description="Cast rays in doubling batches and stop per vertex once its rays all "
        "escaped or its transfer converged (Samples is then the maximum)", default=True, options=_STATIC)
    bake_auto_mode: BoolProperty(
        name="No Rays for Unoccluded Objects", description="Convex objects that nothing else can shade get their "
        "exact unshadowed transfer without casting rays (still baked, only faster)", default=False, options=_STATIC)
    bake_denoise: BoolProperty(
        name="Denoise", description="Average each vertex's sampling noise with its neighbours', as far as the noise "
        "explains their difference (shadow edges stay sharp): on dense meshes a quarter of the rays gives the same "
        "error. Vertex bakes", default=True, options=_STATIC)
    bake_target: EnumProperty(name="Target", description="Where the transfer is stored", items=schema.BAKE_TARGETS,
                              default='AUTO', options=_STATIC)
    bake_resolution: IntProperty(name="Resolution", description=schema.RESOLUTION_DESCRIPTION,
                                 default=schema.DEFAULT_RESOLUTION, min=1, soft_min=16, soft_max=4096,
                                 options=_STATIC)
    bake_texel_density: FloatProperty(name="Texels per Metre", description=schema.DENSITY_DESCRIPTION,
                                      default=schema.DEFAULT_TEXEL_DENSITY, soft_min=0.0, soft_max=256.0, options=_STATIC)
    bake_uv_map: StringProperty(name="UV Map", description=schema.UV_MAP_DESCRIPTION, default="", options=_STATIC)


# ----------------------------------------------------------------------------------------------------------------
# Operator properties default from the scene settings, here and nowhere else

def bake_operator_values(settings):
    """``prt.bake_transfer``'s properties from the scene's bake settings (order 0 = automatic)."""
    return dict(mode=settings.bake_mode, order=schema.AUTO_ORDER if settings.auto_order else settings.bake_order,
                error_budget=settings.error_budget, samples=bake_samples(settings), adaptive=settings.bake_adaptive,
                auto_mode=settings.bake_auto_mode, target=settings.bake_target,
                bounces=schema.AUTO_BOUNCES if settings.bake_auto_bounces else settings.bake_bounces,
                denoise=settings.bake_denoise,
                resolution=settings.bake_resolution, texel_density=settings.bake_texel_density,
                uv_map=settings.bake_uv_map)


def bake_samples(settings):
    """The samples a bake with the scene's settings asks for: ``schema.AUTO_SAMPLES`` with Auto Samples."""
    return schema.AUTO_SAMPLES if settings.bake_auto_samples else settings.bake_samples


def resolved_samples(settings, texels=False):
    """The rays per vertex (at most), or per light-map texel with ``texels``, a bake with the scene's settings
    casts."""
    if settings.bake_auto_samples:
        return schema.auto_samples(settings.bake_mode, settings.bake_denoise, texels)
    return settings.bake_samples


def conversion_operator_values(settings):
    """The properties of the operators that convert lighting (Convert World, Load HDRI, Key All) from the scene's
    lighting settings."""
    return dict(order=settings.order, auto_order=settings.auto_order, error_budget=settings.error_budget,
                split_sun=settings.split_sun)


def seed_operator(op, values):
    """Set every property of ``op`` its caller did not set from ``values`` (the scene settings): a button, a script
    or the redo panel that sets a property wins, everything else follows the scene, except what a property the
    caller set implies (``schema.IMPLIED_SETTINGS``: ``world_to_sh(order=5)`` is a fixed order 5 under the scene's
    Auto Order, ``bake_transfer(resolution=64)`` a 64 x 64 light map under its Texels per Metre). Returns ``op``."""
    have = op.properties.bl_rna.properties
    for name, implied in schema.IMPLIED_SETTINGS.items():
        if name in have and op.properties.is_property_set(name):
            for other, value in implied:
                if other in have and not op.properties.is_property_set(other):
                    setattr(op, other, value)
    for name, value in values.items():
        if name in op.properties.bl_rna.properties and not op.properties.is_property_set(name):
            setattr(op, name, value)
    return op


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

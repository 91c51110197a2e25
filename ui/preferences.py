# SPDX-License-Identifier: GPL-3.0-or-later
"""Add-on preferences: default SH order and samples, and the sidebar tab the panels live in.

Property defaults are fixed when the properties are defined, before any preference can be read, so the preferences
*seed* the scene settings instead: :func:`apply_preferences` writes the default order (lighting and bake order) and
the default samples into a scene's ``scene.prt`` wherever that scene has not set the value itself
(``is_property_set``), so a value a user has set is never overwritten. It runs after every file load (a persistent
``load_post`` handler; Blender runs it for the startup file too), which is what seeds scenes in a Blender binary, and
from ``register`` for the open file's scenes, which only works where register may touch ``bpy.data`` (the bpy module;
a Blender binary restricts data access during registration, and the call then does nothing). A scene added later with
Scene > New starts from the built-in defaults (order 3, 256 samples) until the next file load.
"""

import bpy
from bpy.app.handlers import persistent
from bpy.props import IntProperty, StringProperty

from ..bake import schema
from . import panels

ADDON_PACKAGE = __package__.rpartition(".")[0]   # "bl_ext.<repo>.prt_bake": the part before ".ui"
DEFAULT_CATEGORY = "PRT"


def get_preferences(context=None):
    """The add-on's preferences, or None while the add-on has no preferences entry (e.g. during its first enable)."""
    prefs = (context or bpy.context).preferences
    addon = prefs.addons.get(ADDON_PACKAGE) if prefs is not None else None
    return addon.preferences if addon is not None else None


def category(context=None):
    """The sidebar tab of the panels: the preference, or "PRT"."""
    prefs = get_preferences(context)
    name = prefs.category.strip() if prefs is not None else ""
    return name or DEFAULT_CATEGORY


def _category_changed(self, context):
    panels.set_category(category(context))


class PRT_AddonPreferences(bpy.types.AddonPreferences):
    bl_idname = ADDON_PACKAGE

    default_order: IntProperty(
        name="Default Order", description="SH order new scenes start with, for the lighting conversion and the bake "
        "(applied to scenes that have not set their own)", default=3, min=1,
        max=schema.MAX_ORDER, soft_max=8)
    default_samples: IntProperty(
        name="Default Samples", description="Rays per vertex new scenes start with for the bake when Auto Samples "
        "is off (applied to scenes that have not set their own)", default=schema.DEFAULT_SAMPLES, min=1, soft_min=16, soft_max=4096)
    category: StringProperty(
        name="Sidebar Tab", description="Name of the 3D viewport sidebar tab that shows the PRT panels",
        default=DEFAULT_CATEGORY, update=_category_changed)

    def draw(self, context):
        layout = self.layout
        layout.use_property_split = True
        layout.use_property_decorate = False
        col = layout.column()
        col.prop(self, "category")
        col = layout.column(heading="New Scenes")
        col.prop(self, "default_order")
        col.prop(self, "default_samples")
        col.label(text="Applied to each opened file's scenes wherever they have not set their own value",
                  icon='INFO')


_SEEDED = (("order", "default_order"), ("bake_order", "default_order"), ("bake_samples", "default_samples"))


def apply_preferences(scene, prefs=None):
    """Seed ``scene.prt`` with the preferences' defaults where the scene has not set the value itself.

    Returns the names of the properties changed. Values a user (or a script) has set are kept.
    """
    prefs = prefs or get_preferences()
    if prefs is None:
        return []
    settings = scene.prt
    changed = []
    for prop, pref in _SEEDED:
        value = getattr(prefs, pref)
        if not settings.is_property_set(prop) and getattr(settings, prop) != value:
            setattr(settings, prop, value)
            changed.append(prop)
    return changed


def apply_to_all_scenes():
    """apply_preferences for every scene of the open file; nothing when data is not accessible (add-on startup)."""
    try:
        scenes = list(bpy.data.scenes)
    except AttributeError:          # bpy.data is restricted while add-ons register at startup
        return
    for scene in scenes:
        try:
            apply_preferences(scene)
        except (AttributeError, RuntimeError):   # data not writable in this context
            return


@persistent
def _load_post(*_args):
    apply_to_all_scenes()
    wm = bpy.context.window_manager
    if wm is not None and hasattr(wm, "prt_progress"):
        wm.prt_progress = -1.0       # no bake survives loading a file
        wm.prt_progress_text = ""


classes = (PRT_AddonPreferences,)


def register():
    for cls in classes:
        bpy.utils.register_class(cls)
    bpy.app.handlers.load_post.append(_load_post)


def unregister():
    for handler in list(bpy.app.handlers.load_post):   # by name too: a reloaded module has a new function object
        if handler is _load_post or (getattr(handler, "__module__", None) == __name__
                                     and getattr(handler, "__name__", None) == "_load_post"):
            bpy.app.handlers.load_post.remove(handler)
    for cls in reversed(classes):
        bpy.utils.unregister_class(cls)

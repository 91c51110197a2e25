# SPDX-License-Identifier: GPL-3.0-or-later
"""Sidebar panels (tab "PRT", or the tab named in the add-on preferences), properties and add-on preferences."""

from . import preferences, properties, panels


def register():
    properties.register()
    preferences.register()
    panels.register(preferences.category())
    preferences.apply_to_all_scenes()


def unregister():
    panels.unregister()
    preferences.unregister()
    properties.unregister()

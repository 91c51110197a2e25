# SPDX-License-Identifier: GPL-3.0-or-later
"""Sidebar panels (tab "PRT", or the tab named in the add-on preferences) and add-on preferences. The data model
they show (``scene.prt``) lives in ``bake.props`` and is registered from here, first."""

from ..bake import props
from . import preferences, panels


def register():
    props.register()
    preferences.register()
    panels.register(preferences.category())
    preferences.apply_to_all_scenes()


def unregister():
    panels.unregister()
    preferences.unregister()
    props.unregister()

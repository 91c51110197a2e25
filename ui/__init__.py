# SPDX-License-Identifier: GPL-3.0-or-later
"""Sidebar panels (tab "PRT", or the tab named in the add-on preferences) and add-on preferences. The data model
they show (``scene.prt``) lives in ``bake.state.props`` and is registered from here, first; the handlers that keep
``bake.state.status``'s cached world analysis true are installed last."""

from ..bake.state import props, status
from . import preferences, panels


def register():
    props.register()
    preferences.register()
    panels.register(preferences.category())
    preferences.apply_to_all_scenes()
    status.register_handlers()           # keeps the panels' cached world analysis true


def unregister():
    status.unregister_handlers()
    panels.unregister()
    preferences.unregister()
    props.unregister()

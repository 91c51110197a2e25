# SPDX-License-Identifier: GPL-3.0-or-later
"""Sidebar panels (tab "PRT") and the add-on's properties."""

from . import properties, panels


def register():
    properties.register()
    panels.register()


def unregister():
    panels.unregister()
    properties.unregister()

# SPDX-License-Identifier: GPL-3.0-or-later
"""Thin bpy operators (``bpy.ops.prt.*``) over ``bake/`` and ``sh/``."""

import bpy

from . import bake, shading, world

_modules = (world, bake, shading)


def register():
    for module in _modules:
        for cls in module.classes:
            bpy.utils.register_class(cls)


def unregister():
    for module in reversed(_modules):
        for cls in reversed(module.classes):
            bpy.utils.unregister_class(cls)

# SPDX-License-Identifier: GPL-3.0-or-later
"""Thin bpy operators (``bpy.ops.prt.*``) over ``bake/`` and ``sh/``, and the handlers that keep Set Up's relit
materials current (``bake.shading.live``)."""

import bpy

from ..bake.shading import live
from . import bake, shading, world

_modules = (world, bake, shading)


def register():
    for module in _modules:
        for cls in module.classes:
            bpy.utils.register_class(cls)
    live.register_handlers()


def unregister():
    live.unregister_handlers()
    for module in reversed(_modules):
        for cls in reversed(module.classes):
            bpy.utils.unregister_class(cls)

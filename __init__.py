# SPDX-License-Identifier: GPL-3.0-or-later
"""PRT Bake: precomputed radiance transfer with spherical harmonics for Blender.

This module only registers; the work lives in ``operators/``, ``ui/``, ``bake/`` and ``sh/``.
"""

from . import operators, ui


def register():
    ui.register()
    operators.register()


def unregister():
    operators.unregister()
    ui.unregister()

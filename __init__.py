# SPDX-License-Identifier: GPL-3.0-or-later
"""PRT Bake: precomputed radiance transfer with spherical harmonics for Blender.

This module only registers; the work lives in ``operators/``, ``ui/``, ``bake/`` and ``sh/``.
"""

from . import operators, ui
# The glTF exporter (io_scene_gltf2) looks for these on every enabled add-on's top-level module (docs/gltf.md).
from .operators.gltf import (draw_export, glTF2_post_export_callback, glTF2_pre_export_callback,  # noqa: F401
                             glTF2ExportUserExtension)


def register():
    ui.register()
    operators.register()


def unregister():
    operators.unregister()
    ui.unregister()

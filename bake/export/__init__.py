# SPDX-License-Identifier: GPL-3.0-or-later
"""The glTF export of a bake (docs/gltf.md): ``format`` (numpy only: quantisation, encodings, the
``PRTBAKE_transfer`` JSON, the documented shading, EXT_lights_image_based) and ``collect`` (what the export reads
from the scene). The exporter's hooks are ``operators.gltf``.

Imports ``bake.scene``, ``bake.lighting``, ``bake.store``, ``bake.shading`` and the leaves.
"""

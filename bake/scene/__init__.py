# SPDX-License-Identifier: GPL-3.0-or-later
"""The evaluated scene as arrays: meshes (``geometry``), modifiers, render visibility, materials and bounce albedo,
lamps, light-map UV maps (``uvmaps``, ``uvnodes``) and their texels (``texels``).

Imports only the leaves (``bake.schema``, ``bake.errors``).
"""

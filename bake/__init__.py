# SPDX-License-Identifier: GPL-3.0-or-later
"""The Blender layer, in the pipeline's stages (one subpackage each; ``tests/test_layout.py`` checks the arrows):

- ``scene``: the evaluated scene -> arrays (meshes, modifiers, render visibility, materials and albedo, lamps, UV maps
  and their texels). Imports only the leaves.
- ``lighting``: the world, the scene's lighting record and the shared lighting group, daytime, Auto Order, the
  prefiltered environment images. Imports ``scene``.
- ``store``: what a bake leaves on a mesh: the vertex store (color attributes), the light-map store and its images.
  Imports only the leaves.
- ``transfer``: the engine: settings, plan, targets, sample points, directions, ray casting, estimators, bounces,
  denoising, the texel-specific part of light maps. Imports ``scene``, ``store``, and ``lighting`` only in its plan.
- ``shading``: the PRT materials, glossy, relighting on the CPU, staleness, the renderer budget, live updates.
  Imports ``scene``, ``lighting``, ``store``; never ``transfer``.
- ``state``: the add-on's data (``scene.prt``) and the read-only status the panels draw. Imports any stage.
- Leaves: ``schema`` (limits, enum items, names and keys, written once) and ``errors``.

Modules here import bpy and the pure math in ``..sh``; they hold no operators or UI.
"""

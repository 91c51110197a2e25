# SPDX-License-Identifier: GPL-3.0-or-later
"""The engine: what a bake is asked (``settings``), its plan (``planning``), where each object goes (``targets``),
sample points (``points``), directions, ray casting (``raycast``, ``rays_gn``), estimators (``estimate``, ``lamplight``),
bounces, denoising, sun edges, the texel-specific part of light maps (``lightmap``), the convexity test (``convex``)
and the bake itself (``engine``).

Imports ``bake.scene``, ``bake.store``, the leaves and ``sh``; ``bake.lighting`` only in ``planning``.
"""

# SPDX-License-Identifier: GPL-3.0-or-later
"""The light-map store: reading, relighting and clearing a texel-baked mesh, the same verbs as the vertex store
(``store.vertex_store``) over the light-map images (``store.images``). What is texel-specific in the bake itself
(samples, gathering, filling, writing a bake's light maps) is ``transfer.lightmap``.
"""

import numpy as np

from . import images


def is_baked(mesh):
    return images.is_texel_baked(mesh)


def read_transfer(mesh):
    """(transfer (R * R, K) float32 per texel, meta) of a texel-baked mesh, K = channels * order**2. Raises
    BakeError."""
    import bpy
    values, meta = images.read_transfer(bpy, mesh)
    return values[:, :meta["channels"] * meta["order"] ** 2], meta


def read_sun_transfer(mesh):
    """(sun transfer (R * R, suns * channels) float32, sun directions (split suns, 3)) of a texel-baked mesh (the
    local lamps' columns after the split suns', as ``storage.read_sun_transfer``)."""
    import bpy
    values, meta = images.read_transfer(bpy, mesh)
    ns = int(meta.get("suns", 0))
    dirs = np.asarray(meta.get("sun_directions", []), dtype=np.float64).reshape(-1, 3)     # lamps: no direction
    k = meta["channels"] * meta["order"] ** 2
    return values[:, k:k + meta["channels"] * ns], dirs


def write_lighting(obj, meta, rgb):
    """Write per-texel RGB lighting (R * R, 3) into the float image "<object name> PRT lighting"."""
    import bpy
    return images.write_lighting(bpy, obj.name, meta, rgb)


def clear(mesh):
    """Remove a mesh's light-map images and metadata; returns the images removed."""
    import bpy
    return images.clear(bpy, mesh)

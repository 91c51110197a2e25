# SPDX-License-Identifier: GPL-3.0-or-later
"""Where a bake is stored, per object: vertices (color attributes) or texels (a light map), and the 'AUTO' choice.

``AUTO`` picks per object: **texels** when the object has a UV map and its evaluated mesh is low-poly for the light
map, fewer than one vertex per ``TEXELS_PER_VERTEX`` texels of the requested resolution (at 512: fewer than 4,096
vertices), so its vertices are too sparse for the shadows a light map of that size shows; **vertices** otherwise.
The bake's report says what it chose for each object and why.

:func:`bake_steps` runs one bake (``transfer.bake_steps``) with the chosen objects light-mapped: all or nothing.
"""

from . import lightmap, transfer
from .schema import TARGETS, TEXELS_PER_VERTEX  # noqa: F401


def choose(objects, depsgraph, resolution):
    """(texel objects, vertex objects, one reason line per object) for an AUTO bake."""
    limit = max(1, int(resolution) ** 2 // TEXELS_PER_VERTEX)
    tex, vert, why = [], [], []
    for ob in objects:
        nv = len(ob.evaluated_get(depsgraph).data.vertices) if ob.type == 'MESH' else 0
        if ob.type == 'MESH' and not len(ob.data.uv_layers):
            vert.append(ob)
            why.append(f"'{ob.name}': vertices (no UV map for a light map)")
        elif nv < limit:
            tex.append(ob)
            why.append(f"'{ob.name}': texels ({nv:,} vertices, fewer than one per {TEXELS_PER_VERTEX} texels of "
                       f"{resolution}x{resolution}: too sparse for its shadows)")
        else:
            vert.append(ob)
            why.append(f"'{ob.name}': vertices ({nv:,} vertices, dense enough for a {resolution}x{resolution} map)")
    return tex, vert, why


def bake_steps(context, objects, settings, target='AUTO', resolution=512, uv_map="", density=0.0, plan=None,
               write=True):
    """A bake of ``objects`` to ``target`` ('VERTICES', 'TEXELS' or 'AUTO': per object by :func:`choose`, the
    reasons first among the result's warnings); a step generator like ``transfer.bake_steps``."""
    objects = list(objects)
    why = []
    if target == 'TEXELS':
        names = [ob.name for ob in objects]
    elif target == 'AUTO':
        tex, _vert, why = choose(objects, context.evaluated_depsgraph_get(), resolution)
        names = [ob.name for ob in tex]
    else:
        names = []
    maps = lightmap.LightMaps(names, resolution, uv_map, density)
    result = yield from transfer.bake_steps(context, objects, settings, write=write, plan=plan, light_maps=maps)
    result.warnings[:0] = [f"Target: {w}" for w in why]
    return result

# SPDX-License-Identifier: GPL-3.0-or-later
"""Where a bake is stored, per object: vertices (color attributes) or texels (a light map), and the 'AUTO' choice.

``AUTO`` picks per object: **texels** when the object has a UV map and its evaluated mesh is low-poly for the light
map, fewer than one vertex per ``TEXELS_PER_VERTEX`` texels (its vertices more than two texels apart), so its
vertices are too sparse for the shadows its light map shows; **vertices** otherwise. The texels an object gets: with
a texel density D (texels per metre) D^2 per square metre of its surface (a 5 m floor at 20 per metre: 8,000), else
the requested resolution squared. An object whose light map would hold more than ``AUTO_MAX_TEXELS`` (a large
terrain at the default density) bakes to vertices: Auto never starts a bake of many millions of texels. The bake's
report says what it chose for each object and why.

:func:`target_steps` runs one bake (``engine.bake_steps``) with the chosen objects light-mapped: all or nothing.
"""

import numpy as np

from ..schema import AUTO_MAX_TEXELS, TARGETS, TEXELS_PER_VERTEX  # noqa: F401
from ..scene import texels, uvmaps
from . import engine, lightmap


world_area = texels.world_area      # (kept here for callers: the surface area of an evaluated mesh object)


def texel_count(ob_eval, resolution, density=0.0):
    """The texels an evaluated mesh object's light map holds: ``density`` per metre over its area, else
    ``resolution`` squared."""
    if density > 0:
        return texels.world_area(ob_eval) * float(density) ** 2 if ob_eval.type == 'MESH' else 0.0
    return float(int(resolution) ** 2)


def light_mapped(objects, depsgraph, target, resolution, density=0.0):
    """{name: texels (about)} of the objects a bake to ``target`` stores in light maps (:func:`choose` for AUTO),
    for estimates before a bake (the panel's summary: dense meshes are not measured)."""
    if target == 'TEXELS':
        return {ob.name: texel_count(ob.evaluated_get(depsgraph), resolution, density) for ob in objects}
    out = {}
    for ob in objects if target == 'AUTO' else ():
        # a mesh of AUTO_MAX_TEXELS / TEXELS_PER_VERTEX vertices or more never gets one
        if ob.type == 'MESH' and len(ob.evaluated_get(depsgraph).data.vertices) * TEXELS_PER_VERTEX < AUTO_MAX_TEXELS:
            count, _why = _auto_target(ob, depsgraph, resolution, density)
            if count:
                out[ob.name] = count
    return out


def choose(objects, depsgraph, resolution, density=0.0):
    """(texel objects, vertex objects, one reason line per object) for an AUTO bake: light maps of ``resolution``
    or, with ``density`` > 0, of that many texels per metre."""
    tex, vert, why = [], [], []
    for ob in objects:
        count, reason = _auto_target(ob, depsgraph, resolution, density, check_uv=True)
        (tex if count else vert).append(ob)
        why.append(reason)
    return tex, vert, why


def _auto_target(ob, depsgraph, resolution, density, check_uv=False):
    """(the texels of its light map, 0 for vertices; the reason line) of one object of an AUTO bake; ``check_uv``:
    also bake to vertices an object whose evaluated UV map cannot hold a light map and no made map cures
    (``uvmaps.curable``: modifiers that drop the UV map), with the reason (the panel's summary skips it)."""
    ob_eval = ob.evaluated_get(depsgraph)
    nv = len(ob_eval.data.vertices) if ob.type == 'MESH' else 0
    if ob.type == 'MESH' and not len(ob.data.uv_layers):
        return 0, f"'{ob.name}': vertices (no UV map for a light map)"
    count = texel_count(ob_eval, resolution, density)
    of = f"{count:,.0f} texels at {density:g} per metre" if density > 0 else f"{resolution}x{resolution} texels"
    if count > AUTO_MAX_TEXELS:
        return 0, (f"'{ob.name}': vertices ({of}: more than an automatic light map holds, {AUTO_MAX_TEXELS:,}; "
                   "choose Target Texels or a lower Texels per Metre for a light map)")
    if nv * TEXELS_PER_VERTEX < count:
        error = texels.light_map_error(ob, depsgraph) if check_uv else None
        if error is not None and not uvmaps.curable(ob, error):
            return 0, f"'{ob.name}': vertices (its UV map cannot hold a light map: {error})"
        made = f"; over a UV map made for it: {error.reason}" if error is not None else ""
        return count, (f"'{ob.name}': texels ({nv:,} vertices for {of}, fewer than one per {TEXELS_PER_VERTEX}: "
                       f"too sparse for its shadows{made})")
    return 0, f"'{ob.name}': vertices ({nv:,} vertices for {of}: dense enough)"


def target_steps(context, objects, settings, target='AUTO', resolution=512, uv_map="", density=0.0, plan=None,
               write=True):
    """A bake of ``objects`` to ``target`` ('VERTICES', 'TEXELS' or 'AUTO': per object by :func:`choose`, the
    reasons first among the result's warnings); a step generator like ``engine.bake_steps``."""
    objects = list(objects)
    density = texels.check_density(density)
    why = []
    if target == 'TEXELS':
        names = [ob.name for ob in objects]
    elif target == 'AUTO':
        tex, _vert, why = choose(objects, context.evaluated_depsgraph_get(), resolution, density)
        names = [ob.name for ob in tex]
    else:
        names = []
    maps = lightmap.LightMaps(names, resolution, uv_map, density)
    result = yield from engine.bake_steps(context, objects, settings, write=write, plan=plan, light_maps=maps)
    result.warnings[:0] = [f"Target: {w}" for w in why]
    return result

# SPDX-License-Identifier: GPL-3.0-or-later
"""Where a bake is stored, per object: vertices (color attributes) or texels (a light map), and the 'AUTO' choice.

``AUTO`` picks per object: **texels** when the object has a UV map and its evaluated mesh is low-poly for the light
map, fewer than one vertex per ``TEXELS_PER_VERTEX`` texels of the requested resolution (at 512: fewer than 4,096
vertices), so its vertices are too sparse for the shadows a light map of that size shows; **vertices** otherwise, and
for every object of an Interreflected bake (light maps bake Unshadowed and Shadowed transfer). The bake's report
says what it chose for each object and why.

:func:`bake_steps` runs the vertex bake and the light-map bake of a mixed selection as one all-or-nothing bake.
"""

import bpy

from . import lightmap, storage, transfer

TARGETS = ('VERTICES', 'TEXELS', 'AUTO')
TEXELS_PER_VERTEX = 64


def choose(objects, depsgraph, settings, resolution):
    """(texel objects, vertex objects, one reason line per object) for an AUTO bake."""
    limit = max(1, int(resolution) ** 2 // TEXELS_PER_VERTEX)
    tex, vert, why = [], [], []
    for ob in objects:
        nv = len(ob.evaluated_get(depsgraph).data.vertices) if ob.type == 'MESH' else 0
        if settings.mode == 'INTERREFLECTED':
            vert.append(ob)
            why.append(f"'{ob.name}': vertices (Interreflected bakes to vertices)")
        elif ob.type == 'MESH' and not len(ob.data.uv_layers):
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


def _scaled(steps, a, b, base=0):
    """Re-yield a step generator's (fraction, message, rays) with fractions mapped to [a, b] and ``base`` rays
    added (those of the part before); returns its value. Closing this closes ``steps``."""
    try:
        while True:
            try:
                f, msg, rays = next(steps)
            except StopIteration as stop:
                return stop.value
            yield a + (b - a) * f, msg, base + rays
    finally:
        steps.close()


def bake_steps(context, objects, settings, resolution=512, uv_map="", density=0.0):
    """An AUTO bake: the objects' targets chosen by :func:`choose`, both bakes run, then written all or nothing.
    Returns the vertex bake's result with the light-map objects appended (or the light-map result alone)."""
    depsgraph = context.evaluated_depsgraph_get()
    tex, vert, why = choose(list(objects), depsgraph, settings, resolution)
    share = len(vert) / max(1, len(vert) + len(tex))
    res_v = res_t = None
    if vert:
        res_v = yield from _scaled(transfer.bake_steps(context, vert, settings, write=False), 0.0, share)
    if tex:
        res_t = yield from _scaled(lightmap.bake_steps(context, tex, settings, resolution, uv_map, write=False,
                                                       density=density),
                                   share, 1.0, res_v.rays if res_v is not None else 0)
    _commit(res_v, res_t)
    result = res_v or res_t
    if res_v is not None and res_t is not None:
        result.objects += res_t.objects
        result.warnings += res_t.warnings
        result.rays += res_t.rays
        result.seconds += res_t.seconds
    result.warnings[:0] = [f"Target: {w}" for w in why]
    return result


def _commit(res_v, res_t):
    """Write both parts; when the light maps cannot be written, the vertex bake's meshes are put back."""
    snaps = []
    if res_v is not None:
        meshes = [bpy.data.meshes[r.mesh_name] for r in res_v.objects if r.mesh_name in bpy.data.meshes]
        snaps = [(me, storage.snapshot(me)) for me in meshes]
        transfer._commit(res_v)
    if res_t is not None:
        try:
            lightmap.commit(res_t)
        except BaseException:
            for me, snap in snaps:
                storage.restore(me, snap)
            if res_v is not None:
                res_v.written = False
            raise

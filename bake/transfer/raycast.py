# SPDX-License-Identifier: GPL-3.0-or-later
"""Ray backends: cast many rays against a :class:`~.mesh.SceneGeometry`, and place ray origins.

A backend is built from a SceneGeometry by :func:`make_backend` (the one place that chooses it) and offers

- ``cast(origins (V, 3) float64, dirs (3, V, S) float32, need_distance=False) -> (tri, dist)``: origin i with each of
  its S directions ``dirs[:, i]``, in vertex-major order. ``tri`` is int64 (V*S,) hit triangle index (a row of
  ``geo.triangles``; -1 = miss) and ``dist`` float64 hit distances (NaN for a miss) when ``need_distance``; without
  it only visibility is kept: ``tri`` is int8, 0 for a hit (any triangle) and -1 for a miss, and ``dist`` is None.
- ``find_nearest_range(points (P, 3), radius) -> list`` of, per point, the (location, normal, triangle, distance)
  of every triangle within ``radius`` (what ``BVHTree.find_nearest_range`` returns).
- ``close()``: free what it holds (called when the bake ends, also on cancel and on exceptions).

:class:`BVHBackend` casts with ``mathutils.bvhtree.BVHTree`` (one core; the reference the others are tested against);
``rays_embree`` through Embree (every core; the default where its wheel imports, see :func:`make_backend`),
``rays_gn`` through Geometry Nodes Raycast (every core; the default where Embree is missing).
"""

import gc
from itertools import chain, repeat
from operator import itemgetter

import numpy as np

from . import rays_embree, rays_gn
from .settings import BACKENDS, DEFAULT_BACKEND

_INDEX = itemgetter(2)
_DIST = itemgetter(3)
_INDEX_DIST = itemgetter(2, 3)
_FIRST, _SECOND = itemgetter(0), itemgetter(1)


def cast(ray_cast, origins, dirs, need_distance=False):
    """Cast ``len(origins) * S`` rays with ``ray_cast`` (a ``BVHTree.ray_cast``): origin i with each of its S
    directions ``dirs[:, i]`` (3, V, S); returns (tri, dist) as the module docstring says.

    The loop is ``map(ray_cast, origins, directions)``: no per-ray Python bytecode. Directions are fed by
    ``zip`` over memoryview iterators of the three float32 components: each float is made as it is used and freed
    right after (the float free list recycles it; building lists of millions of floats first cost 7 % more); zip
    reuses its result tuple; origins repeat per vertex; only the needed fields of each result are kept, by
    numpy.fromiter in C; the garbage collector is paused meanwhile (the millions of short-lived objects would
    otherwise trigger needless collections).
    """
    S = dirs.shape[2]
    n = dirs.shape[1] * S
    gc_was = gc.isenabled()
    gc.disable()
    try:
        olist = origins.tolist()
        comps = [memoryview(np.ravel(dirs[j])) for j in range(3)]
        rays = map(ray_cast, chain.from_iterable(map(repeat, olist, repeat(S))), zip(*comps))
        if not need_distance:
            # Visibility only: a hit has a distance (possibly -0.0: a surface through the origin), a miss None,
            # which fromiter stores as NaN.
            dist = np.fromiter(map(_DIST, rays), dtype=np.float32, count=n)
            return (dist == dist).view(np.int8) - np.int8(1), None     # 0 = hit, -1 = miss
        res = list(map(_INDEX_DIST, rays))
        idx = np.fromiter(map(_FIRST, res), dtype=np.float64, count=n)      # NaN for a miss
        dist = np.fromiter(map(_SECOND, res), dtype=np.float64, count=n)
        miss = np.isnan(idx)                                                # a miss: index -1, distance NaN
        idx[miss] = -1.0
        return idx.astype(np.int64), dist
    finally:
        if gc_was:
            gc.enable()


class BVHBackend:
    """Rays through a ``mathutils.bvhtree.BVHTree`` of every world-space triangle of the scene (one core)."""

    name = 'BVH'

    def __init__(self, geo):
        self.tree = geo.bvh()

    def cast(self, origins, dirs, need_distance=False):
        return cast(self.tree.ray_cast, origins, dirs, need_distance)

    def find_nearest_range(self, points, radius):
        return list(map(self.tree.find_nearest_range, np.asarray(points).tolist(), repeat(float(radius))))

    def close(self):
        self.tree = None


def _auto(geo, warnings):
    """Embree where its wheel imports (a failure to build its scene warns), else Geometry Nodes (rays_gn.AutoRays,
    which falls back to the loop)."""
    if rays_embree.available():
        try:
            return rays_embree.AutoEmbree(geo, BVHBackend)
        except rays_embree.EmbreeError as ex:
            warnings.append(f"{ex}: cast through Geometry Nodes instead (same result)")
    return rays_gn.AutoRays(geo, BVHBackend, warnings)


_MAKERS = {
    'AUTO': _auto,
    'EMBREE': lambda geo, warnings: rays_embree.AutoEmbree(geo, BVHBackend),
    'GEOMETRY_NODES': lambda geo, warnings: rays_gn.AutoRays(geo, BVHBackend, None),
    'BVH': lambda geo, warnings: BVHBackend(geo),
}
assert set(_MAKERS) == set(BACKENDS)


def make_backend(geo, kind=None, warnings=None):
    """The ray backend the bake uses for ``geo``: ``kind`` (one of ``settings.BACKENDS``; default
    ``settings.DEFAULT_BACKEND``). 'AUTO' casts through Embree (``rays_embree``) where its wheel imports, else
    through Geometry Nodes (``rays_gn``), which falls back to the BVHTree loop, appending a warning to ``warnings``
    (a list); 'GEOMETRY_NODES' raises ``rays_gn.RaysError`` instead, 'EMBREE' ``rays_embree.EmbreeError``; 'BVH'
    is the loop alone."""
    return _MAKERS[kind or DEFAULT_BACKEND](geo, [] if warnings is None else warnings)


def cast_near(backend, origins, dirs, need_distance=False, near=None):
    """``backend.cast(origins, dirs, need_distance)``, the rays of the origins ``near`` (V,) bool (origins on another
    surface: ``contact_origins``' contact mask) cast by ``backend.cast_exact`` where the backend has one (Embree:
    whether a surface through the origin is hit is a matter of rounding, and Blender's BVH decides it)."""
    exact = getattr(backend, "cast_exact", None)
    tri, dist = backend.cast(origins, dirs, need_distance)
    if exact is None or near is None or not np.any(near):
        return tri, dist
    v = np.flatnonzero(near)
    t2, d2 = exact(np.asarray(origins)[v], np.ascontiguousarray(dirs[:, v]), need_distance)
    S = dirs.shape[2]
    rays = (v[:, None] * S + np.arange(S)[None, :]).ravel()
    tri[rays] = t2
    if need_distance:
        dist[rays] = d2
    return tri, dist


def cast_pieces(backend, origins, dirs, need_distance, chunk_rays, progress, near=None):
    """``backend.cast`` (:func:`cast_near` with ``near``) in pieces of at most ``chunk_rays`` rays, yielding
    ``progress(rays so far in this call)`` between pieces (a sub-generator); returns (tri, dist) like cast."""
    V, S = dirs.shape[1:]
    per = max(1, int(chunk_rays) // max(1, S))
    tris, dists = [], []
    for s in range(0, V, per):
        t, d = cast_near(backend, origins[s:s + per], dirs[:, s:s + per], need_distance,
                         None if near is None else near[s:s + per])
        tris.append(t)
        dists.append(d)
        if s + per < V:
            yield progress(min(s + per, V) * S)
    tri = np.concatenate(tris) if tris else np.zeros(0, np.int64)
    dist = np.concatenate(dists) if need_distance and dists else None
    return tri, dist


CONTACT = 0.01        # a sample within CONTACT x bias of another object's surface touches it


def ray_origins(backend, geo, owner, positions, normals, bias):
    """The origins of :func:`contact_origins` (without the contact mask)."""
    return contact_origins(backend, geo, owner, positions, normals, bias)[0]


def contact_origins(backend, geo, owner, positions, normals, bias):
    """Ray origins p + b n of sample points of object ``owner`` (an object index of ``geo``, or per point a global
    vertex index of the object it belongs to): b = ``bias``, except where another object's
    surface lies within the bias of the offset point (an object resting on another: a sphere's lowest samples on
    the ground). There the offset would put the origin beyond that surface, whose far side the rays would then see
    through; b shrinks to half the distance from the point to that surface instead (zero for exact contact: rays
    then start on both surfaces and hit them).

    The object's own triangles are not looked for (a surface of its own mesh folded back within 1e-4 of the scene
    size). One range query per point near another object's bounding box.

    Returns (origins (P, 3), contact (P,) bool): ``contact`` marks points lying on another object's surface (within
    ``CONTACT`` x bias): two surfaces pressed together, such as a box's bottom on the floor, where the rays' hits are
    a matter of rounding; their caller counts those rays as occluded.
    """
    starts = positions + bias * normals
    reach = 1.01 * bias         # a surface through the point itself (exact contact) is at distance bias
    if np.ndim(owner):
        owner = np.searchsorted(geo.vertex_offset, np.asarray(owner), side='right') - 1
    owner = np.broadcast_to(np.asarray(owner, dtype=np.int64), (len(starts),))
    lo, hi = geo.object_bounds()
    close = np.zeros(len(starts), dtype=bool)
    for oi in range(len(lo)):
        close |= np.all((starts >= lo[oi] - reach) & (starts <= hi[oi] + reach), axis=1) & (owner != oi)
    idx = np.flatnonzero(close)
    contact = np.zeros(len(starts), dtype=bool)
    if not idx.size:
        return starts, contact
    near = backend.find_nearest_range(starts[idx], reach)
    counts = np.fromiter(map(len, near), dtype=np.int64, count=len(near))
    if not counts.any():
        return starts, contact
    flat = list(chain.from_iterable(near))
    faces = np.fromiter(map(_INDEX, flat), dtype=np.int64, count=len(flat))
    point = idx[np.repeat(np.arange(len(near)), counts)]
    tri_owner = np.searchsorted(geo.triangle_offset, faces, side='right') - 1
    foreign = np.flatnonzero(tri_owner != owner[point])
    if not foreign.size:
        return starts, contact
    offsets = np.full(len(positions), float(bias))
    locs = np.array([flat[i][0] for i in foreign.tolist()], dtype=np.float64)
    rows = point[foreign]
    dist = np.linalg.norm(locs - positions[rows], axis=1)
    np.minimum.at(offsets, rows, 0.5 * dist)
    contact[rows[dist <= CONTACT * bias]] = True
    return positions + offsets[:, None] * normals, contact

# SPDX-License-Identifier: GPL-3.0-or-later
"""Ray casting through Embree, the ray engine inside Cycles (the ``embreex`` binding, bundled as extension wheels).

:class:`EmbreeRays` has the ray backend contract of the BVHTree loop (``raycast.cast``):
``cast(origins (V, 3) float64, dirs (3, V, S) float32, need_distance=False) -> (tri, dist)`` casts origin i with
each of its S directions; without ``need_distance`` tri is int8 (0 = hit, -1 = miss) and dist None, with it tri is
the int64 row of ``SceneGeometry.triangles`` that was hit (-1 = miss) and dist the float64 hit distance.

One Embree scene of every non-degenerate triangle of the scene (world space, float32 like Blender's meshes), built
and committed once; a cast splits its rays into pieces cast in threads (``bake.transfer.parallel``: the binding releases the
GIL while it casts, and a committed Embree scene may be queried from any thread). Visibility uses Embree's occlusion
query (any hit), hits its nearest-hit query. Faces are two-sided, as in Blender's BVH. Nothing of it lives in
Blender's data: the scene is freed with the backend.

Same hits as the BVHTree loop except on ties: Embree's watertight test and Blender's (an epsilon of FLT_EPSILON on
the barycentrics) may disagree for a ray grazing an outline edge within float rounding (tests/test_rays_embree.py
counts them), and a ray whose origin lies on a surface (objects in contact, where the bake starts rays on both
surfaces) hits it or not by the sign of a rounding, which differs between the two engines and decides, for
instance, whether a light-map texel under a cabinet counts as inside. The bake knows those origins
(``raycast.contact_origins``' contact mask): :class:`AutoEmbree` casts their rays through the BVHTree loop
(``cast_exact``, called by ``raycast.cast_near``), as Blender does.

:func:`available` says whether the binding imports (a platform without a wheel: the bake casts through Geometry
Nodes instead, ``raycast.make_backend``).
"""

import threading

import numpy as np

from . import parallel
from ..errors import BakeError
from ..scene import geometry

try:                          # the bundled wheel of this platform; none: the bake casts through Geometry Nodes
    from embreex import mesh_construction as _mesh_construction
    from embreex import rtcore_scene as _rtcore_scene
    _IMPORT_ERROR = None
except Exception as _ex:      # noqa: BLE001 - ImportError, or a wheel for another platform or OS version
    _mesh_construction = _rtcore_scene = None
    _IMPORT_ERROR = f"{type(_ex).__name__}: {_ex}"

MIN_PIECE = 1 << 14        # rays per thread at least (smaller casts stay in one thread)


class EmbreeError(BakeError):
    """Embree is not available here or could not build the scene (an AUTO bake casts through Geometry Nodes)."""


def _binding():
    """(rtcore_scene, mesh_construction) of ``embreex``; raises EmbreeError when it did not import."""
    if _rtcore_scene is None:
        raise EmbreeError(f"Embree (the embreex module) is not available: {_IMPORT_ERROR}")
    return _rtcore_scene, _mesh_construction


def available():
    """Whether Embree casts here (the embreex module imports)."""
    try:
        _binding()
    except EmbreeError:
        return False
    return True


class EmbreeRays:
    """A ray backend over ``geo`` (:class:`bake.scene.geometry.SceneGeometry`) through Embree; ``close()`` frees it."""

    name = 'EMBREE'

    def __init__(self, geo):
        rtcore_scene, mesh_construction = _binding()
        tris = np.asarray(geo.triangles, dtype=np.int64).reshape(-1, 3)
        keep = np.flatnonzero((tris[:, 0] != tris[:, 1]) & (tris[:, 1] != tris[:, 2]) & (tris[:, 0] != tris[:, 2]))
        self._rows = keep                                   # Embree's primitive i = row keep[i] of geo.triangles
        self._scene = None
        if keep.size:
            try:
                scene = rtcore_scene.EmbreeScene()
                mesh_construction.TriangleMesh(scene, np.ascontiguousarray(geo.positions, dtype=np.float32),
                                               np.ascontiguousarray(tris[keep], dtype=np.int32))
                # The first query commits (builds) the scene: do it here, never from two threads at once.
                scene.run(np.zeros((1, 3), np.float32), np.array([[0.0, 0.0, 1.0]], np.float32), query='OCCLUDED')
            except Exception as ex:       # noqa: BLE001
                raise EmbreeError(f"Embree could not build the scene: {type(ex).__name__}: {ex}") from None
            self._scene = scene
        self._open = True

    def cast(self, origins, dirs, need_distance=False):
        """Cast origin i with each of its S directions ``dirs[:, i]`` (3, V, S); (tri, dist) as the BVHTree loop."""
        if not self._open:
            raise EmbreeError("the ray backend is closed")
        S = dirs.shape[2]
        n = dirs.shape[1] * S
        o = np.repeat(np.asarray(origins, dtype=np.float32), S, axis=0)
        d = np.empty((n, 3), dtype=np.float32)
        for j in range(3):
            d[:, j] = np.ravel(dirs[j])
        if self._scene is None or n == 0:
            return (np.full(n, -1, np.int64), np.full(n, np.nan)) if need_distance else (np.full(n, -1, np.int8),
                                                                                         None)
        scene = self._scene
        if not need_distance:
            def piece(a, b):
                return scene.run(o[a:b], d[a:b], query='OCCLUDED')       # int32: 0 hit, -1 miss
            return np.concatenate(parallel.map_pieces(piece, n, MIN_PIECE)).astype(np.int8), None

        def piece(a, b):
            r = scene.run(o[a:b], d[a:b], query='INTERSECT', output=1)
            return r['primID'], r['tfar']
        parts = parallel.map_pieces(piece, n, MIN_PIECE)
        prim = np.concatenate([p[0] for p in parts])
        hit = prim >= 0
        tri = np.full(n, -1, np.int64)
        tri[hit] = self._rows[prim[hit]]
        return tri, np.where(hit, np.concatenate([p[1] for p in parts]), np.nan).astype(np.float64)

    def close(self):
        """Free the Embree scene (idempotent)."""
        self._scene = None
        self._open = False

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


class AutoEmbree:
    """A full backend (``cast``, ``cast_exact``, ``find_nearest_range``, ``close``) that casts with
    :class:`EmbreeRays`; ``fallback(geo)`` (the BVHTree backend, built on first use) answers the range queries of
    the ray origins and casts the rays that start on another surface (``cast_exact``, ``raycast.cast_near``)."""

    name = EmbreeRays.name
    threadsafe = True            # casts and range queries may come from any thread (bake.transfer.chunked)

    def __init__(self, geo, fallback):
        self._geo, self._fallback = geo, fallback
        self._other = None
        self._lock = threading.Lock()
        self._embree = EmbreeRays(geo)

    def _bvh(self):
        with self._lock:
            if self._other is None:
                self._other = self._fallback(self._geo)
            return self._other

    def cast(self, origins, dirs, need_distance=False):
        return self._embree.cast(origins, dirs, need_distance)

    def cast_exact(self, origins, dirs, need_distance=False):
        """Rays from origins on a surface, cast as Blender rounds them (the BVHTree loop)."""
        return self._bvh().cast(origins, dirs, need_distance)

    def find_nearest_range(self, points, radius):
        if self._other is None:          # before the whole scene's tree is built, one of the few triangles near
            near = geometry.nearest_range(self._geo, points, radius)
            if near is not None:
                return near
        return self._bvh().find_nearest_range(points, radius)

    def close(self):
        self._embree.close()
        if self._other is not None:
            self._other.close()

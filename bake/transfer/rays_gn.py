# SPDX-License-Identifier: GPL-3.0-or-later
"""Ray casting through the Geometry Nodes Raycast node: Blender's BVH in C++, on every core.

:class:`GeometryNodesRays` has the ray backend contract of the BVHTree loop (``bake.transfer.raycast.cast``):
``cast(origins (V, 3) float64, dirs (3, V, S) float32, need_distance=False) -> (tri, dist)`` casts origin i with
each of its S directions; without ``need_distance`` tri is int8 (0 = hit, -1 = miss) and dist None, with it tri is
the int64 row of ``SceneGeometry.triangles`` that was hit (-1 = miss) and dist the float64 hit distance.

How: every datablock lives in a temporary ``bpy.data.temp_data()`` database, never in the user's file, so nothing
shows up in ``bpy.data``, the undo history or a saved .blend, and the user's view layer, selection, active object and
frame are untouched. It holds a scene with three objects: the *target* (one mesh of all the scene's triangles in
world space, with a FACE integer attribute holding each triangle's row) and a *rays* object per result kind (a mesh of
loose vertices, one per ray, at the ray origins, with a POINT vector attribute "dir") whose Geometry Nodes modifier
casts Raycast against the target (Object Info) and stores the result on the points. Each :meth:`cast` writes new
positions and directions, updates the temporary scene's depsgraph (only the rays object is re-evaluated; the
target's BVH, built by the first evaluation, is reused) and reads the stored attributes back. :meth:`close` frees
the temporary database; it also runs when the backend is garbage collected and before a file is loaded.
:class:`AutoRays` adds the BVHTree range queries of the ray origins and the fallback to the loop.
"""

import ctypes
import sys
import weakref

import numpy as np

from ..errors import BakeError
from ..scene import geometry

TRI_ATTR = "prt_tri"         # FACE int on the target: the row of SceneGeometry.triangles
DIR_ATTR = "dir"             # POINT float vector on the rays: the ray direction
HIT_ATTR = "prt_hit"         # POINT bool stored by the visibility group
INDEX_ATTR = "prt_index"     # POINT int stored by the hits group: the triangle row, -1 for a miss
DIST_ATTR = "prt_dist"       # POINT float stored by the hits group: the hit distance


class RaysError(BakeError):
    """The Geometry Nodes backend could not be built or evaluated (an AUTO bake falls back to the BVHTree loop)."""


def _target_mesh(data, geo):
    """A mesh of every triangle of ``geo`` (world space) with TRI_ATTR = its row; degenerate rows (a repeated
    vertex, never hit) are left out."""
    tris = np.asarray(geo.triangles, dtype=np.int64).reshape(-1, 3)
    keep = np.flatnonzero((tris[:, 0] != tris[:, 1]) & (tris[:, 1] != tris[:, 2]) & (tris[:, 0] != tris[:, 2]))
    me = data.meshes.new("prt_rays_target")
    me.vertices.add(len(geo.positions))
    me.vertices.foreach_set("co", np.asarray(geo.positions, dtype=np.float32).ravel())
    me.loops.add(3 * len(keep))
    me.loops.foreach_set("vertex_index", tris[keep].astype(np.int32).ravel())
    me.polygons.add(len(keep))
    me.polygons.foreach_set("loop_start", (3 * np.arange(len(keep))).astype(np.int32))
    me.update(calc_edges=True)
    me.attributes.new(TRI_ATTR, 'INT', 'FACE')
    me.attributes[TRI_ATTR].data.foreach_set("value", keep.astype(np.int32))
    return me


def _enabled(sockets, name):
    """The enabled socket called ``name`` (Blender 4.2 keeps one hidden socket per data type)."""
    for s in sockets:
        if s.name == name and s.enabled:
            return s
    raise RaysError(f"the Raycast node has no socket '{name}' in Blender this version")


def _raycast_node(nodes, links, target, ray_length, need_index):
    """Object Info (target) -> Raycast with Ray Direction = the "dir" attribute and (``need_index``) the nearest face
    attribute lookup of TRI_ATTR; returns the Raycast node."""
    import bpy
    info = nodes.new('GeometryNodeObjectInfo')
    info.transform_space = 'RELATIVE'
    info.inputs["Object"].default_value = target
    ray = nodes.new('GeometryNodeRaycast')
    ray.data_type = 'INT'
    if bpy.app.version >= (5, 0):
        ray.inputs["Interpolation"].default_value = 'Nearest'
    else:
        ray.mapping = 'NEAREST'
    direction = nodes.new('GeometryNodeInputNamedAttribute')
    direction.data_type = 'FLOAT_VECTOR'
    direction.inputs["Name"].default_value = DIR_ATTR
    if need_index:
        index = nodes.new('GeometryNodeInputNamedAttribute')
        index.data_type = 'INT'
        index.inputs["Name"].default_value = TRI_ATTR
    links.new(info.outputs["Geometry"], ray.inputs["Target Geometry"])
    links.new(_enabled(direction.outputs, "Attribute"), ray.inputs["Ray Direction"])
    if need_index:
        links.new(_enabled(index.outputs, "Attribute"), _enabled(ray.inputs, "Attribute"))
    _enabled(ray.inputs, "Ray Length").default_value = ray_length
    return ray


def _store(nodes, links, geometry_socket, name, data_type, value_socket):
    """A Store Named Attribute node (POINT) after ``geometry_socket``; returns its geometry output."""
    store = nodes.new('GeometryNodeStoreNamedAttribute')
    store.data_type = data_type
    store.domain = 'POINT'
    store.inputs["Name"].default_value = name
    links.new(geometry_socket, store.inputs["Geometry"])
    links.new(value_socket, _enabled(store.inputs, "Value"))
    return store.outputs["Geometry"]


def _node_group(data, target, ray_length, need_distance):
    """The Geometry Nodes group of a rays object: visibility (HIT_ATTR) or hits (INDEX_ATTR, DIST_ATTR)."""
    ng = data.node_groups.new(_RAYS_OBJECT[need_distance], 'GeometryNodeTree')
    ng.interface.new_socket(name="Geometry", in_out='INPUT', socket_type='NodeSocketGeometry')
    ng.interface.new_socket(name="Geometry", in_out='OUTPUT', socket_type='NodeSocketGeometry')
    nodes, links = ng.nodes, ng.links
    gin, gout = nodes.new('NodeGroupInput'), nodes.new('NodeGroupOutput')
    ray = _raycast_node(nodes, links, target, ray_length, need_distance)
    if not need_distance:
        geom = _store(nodes, links, gin.outputs[0], HIT_ATTR, 'BOOLEAN', ray.outputs["Is Hit"])
    else:
        switch = nodes.new('GeometryNodeSwitch')
        switch.input_type = 'INT'
        links.new(ray.outputs["Is Hit"], switch.inputs["Switch"])
        _enabled(switch.inputs, "False").default_value = -1
        links.new(_enabled(ray.outputs, "Attribute"), _enabled(switch.inputs, "True"))
        # One Capture Attribute evaluates both fields together: two Store nodes fed by the Raycast directly would
        # each evaluate their own field, casting every ray twice.
        capture = nodes.new('GeometryNodeCaptureAttribute')
        capture.domain = 'POINT'
        capture.capture_items.new('INT', "index")
        capture.capture_items.new('FLOAT', "dist")
        links.new(gin.outputs[0], capture.inputs["Geometry"])
        links.new(_enabled(switch.outputs, "Output"), capture.inputs["index"])
        links.new(ray.outputs["Hit Distance"], capture.inputs["dist"])
        geom = _store(nodes, links, capture.outputs["Geometry"], INDEX_ATTR, 'INT', capture.outputs["index"])
        geom = _store(nodes, links, geom, DIST_ATTR, 'FLOAT', capture.outputs["dist"])
    links.new(geom, gout.inputs[0])
    return ng


def _entered(context):
    """``context.__enter__()``: the temporary database. Blender 4.2-5.0 return it without a reference of its own
    (the context keeps it too), so releasing it would free it under the context and crash later: add the missing
    reference when it is missing (Python's refcount of a fresh local is 2 then, 3 when Blender counts its own)."""
    data = context.__enter__()
    if sys.getrefcount(data) <= 2:
        ctypes.pythonapi.Py_IncRef(ctypes.py_object(data))
    return data


_OPEN = weakref.WeakSet()      # backends whose database is alive


def _close_all(*_args):
    """load_pre handler: a file about to be loaded frees the database the depsgraphs were made with: close every
    open backend first (a bake in progress is cancelled by the load anyway; later casts raise RaysError)."""
    for backend in list(_OPEN):
        backend.close()


def _watch_file_loads(backend):
    import bpy
    _OPEN.add(backend)
    handlers = bpy.app.handlers.load_pre
    if not any(getattr(h, "__name__", "") == _close_all.__name__ and getattr(h, "__module__", "") == __name__
               for h in handlers):
        handlers.append(bpy.app.handlers.persistent(_close_all))       # stays registered across loads


def _free(context):
    """Free a temporary database (idempotent)."""
    try:
        context.__exit__(None, None, None)
    except Exception:
        pass


class GeometryNodesRays:
    """A ray backend over ``geo`` (:class:`bake.scene.geometry.SceneGeometry`) through Geometry Nodes Raycast.

    Build it, :meth:`cast` any number of times (the target's BVH is built by the first cast and reused), then
    :meth:`close` (or use it as a context manager). Raises :class:`RaysError` when Blender cannot build or
    evaluate the node setup.

    No Python reference to a temporary datablock outlives a method call (the datablocks are looked up by name
    each time, and errors are re-raised without the failing frames): a reference alive after the database is
    freed would crash Blender when Python releases it.
    """

    name = 'GEOMETRY_NODES'

    def __init__(self, geo):
        import bpy
        self._context = bpy.data.temp_data()
        self._data = _entered(self._context)
        self._finalizer = weakref.finalize(self, _free, self._context)
        _watch_file_loads(self)
        self._depsgraph = None
        error = _guarded(self._build, geo)
        if error is not None:
            self.close()
            raise RaysError(f"could not build the Geometry Nodes ray setup: {error}")

    def _build(self, geo):
        data = self._data
        scene = data.scenes.new("prt_rays")
        target = data.objects.new("prt_rays_target", _target_mesh(data, geo))
        scene.collection.objects.link(target)
        # Every origin lies within the scene's bounding box (or a ray offset beyond it): no hit is farther away.
        ray_length = 4.0 * float(geo.diagonal) + 1.0
        for need_distance in (False, True):
            ob = data.objects.new(_RAYS_OBJECT[need_distance], data.meshes.new(_RAYS_OBJECT[need_distance]))
            ob.modifiers.new("prt_rays", 'NODES').node_group = _node_group(data, target, ray_length, need_distance)
            scene.collection.objects.link(ob)
        # Blender's API syncs the user's view layers after a link, not this scene's: a view layer made now holds
        # the objects linked so far. (Overriding the context's blend_data instead would drop the user's window.)
        view_layer = scene.view_layers.new("prt_rays")
        view_layer.update()
        depsgraph = view_layer.depsgraph
        if depsgraph is None or len(depsgraph.objects) != 3:
            raise RaysError("the temporary scene's depsgraph does not hold the ray objects")
        self._depsgraph = depsgraph

    def cast(self, origins, dirs, need_distance=False):
        """Cast origin i with each of its S directions ``dirs[:, i]`` (3, V, S); (tri, dist) as the BVHTree loop."""
        if self._data is None:
            raise RaysError("the ray backend is closed")
        n = dirs.shape[1] * dirs.shape[2]
        if n == 0:
            return (np.zeros(0, np.int64), np.zeros(0)) if need_distance else (np.zeros(0, np.int8), None)
        out = []
        error = _guarded(self._evaluate, origins, dirs, need_distance, out)
        if error is not None:
            raise RaysError(f"the Geometry Nodes ray cast failed: {error}")
        return out[0]

    def _evaluate(self, origins, dirs, need_distance, out):
        ob = self._data.objects[_RAYS_OBJECT[need_distance]]
        n = _upload(ob.data, origins, dirs)
        self._depsgraph.update()
        attrs = ob.evaluated_get(self._depsgraph).data.attributes
        if not need_distance:
            hit = np.empty(n, dtype=bool)
            attrs[HIT_ATTR].data.foreach_get("value", hit)
            out.append((hit.view(np.int8) - np.int8(1), None))
            return
        tri = np.empty(n, dtype=np.int32)
        attrs[INDEX_ATTR].data.foreach_get("value", tri)
        dist = np.empty(n, dtype=np.float32)
        attrs[DIST_ATTR].data.foreach_get("value", dist)
        out.append((tri.astype(np.int64), np.where(tri >= 0, dist, np.nan).astype(np.float64)))

    def close(self):
        """Free every temporary datablock (idempotent)."""
        self._data = self._depsgraph = None
        self._finalizer()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


_RAYS_OBJECT = {False: "prt_rays_visibility", True: "prt_rays_hits"}


def _guarded(fn, *args):
    """Run ``fn(*args)``; None, or the message of the exception it raised (whose traceback, holding the frames'
    references to temporary datablocks, is dropped here)."""
    try:
        fn(*args)
    except Exception as ex:          # noqa: BLE001 - any failure of Blender's evaluation means "fall back"
        return f"{type(ex).__name__}: {ex}"
    return None


def _upload(me, origins, dirs):
    """Write the rays into the points mesh ``me``: origin i repeated S times, directions interleaved; returns the
    number of rays."""
    S = dirs.shape[2]
    n = dirs.shape[1] * S
    if len(me.vertices) != n:
        me.clear_geometry()
        me.vertices.add(n)
        me.attributes.new(DIR_ATTR, 'FLOAT_VECTOR', 'POINT')
    pos = np.repeat(np.asarray(origins, dtype=np.float32), S, axis=0)
    me.attributes["position"].data.foreach_set("vector", pos.ravel())
    inter = np.empty((n, 3), dtype=np.float32)
    for j in range(3):
        inter[:, j] = np.ravel(dirs[j])
    me.attributes[DIR_ATTR].data.foreach_set("vector", inter.ravel())
    me.update()
    return n


class AutoRays:
    """A full backend (``cast``, ``find_nearest_range``, ``close``) that casts with :class:`GeometryNodesRays`.

    ``fallback(geo)`` builds the BVHTree backend, which answers the range queries of the ray origins (Geometry
    Nodes has none; built on first use) and, when ``warnings`` is a list, takes over the casts when Geometry Nodes
    cannot be built or a cast fails (the same hits, one core), appending a warning. With ``warnings=None`` such a
    failure raises :class:`RaysError`. ``name``: the backend casting now.
    """

    def __init__(self, geo, fallback, warnings=None):
        self._geo, self._fallback, self._warnings = geo, fallback, warnings
        self._other = None
        self._gn = None
        try:
            self._gn = GeometryNodesRays(geo)
        except RaysError as ex:
            self._failed(ex)

    @property
    def name(self):
        return GeometryNodesRays.name if self._gn is not None else self._bvh().name

    def _failed(self, ex):
        if self._warnings is None:
            raise RaysError(f"{ex}; bake with the ray backend AUTO or BVH instead") from None
        self._warnings.append(f"Geometry Nodes ray casting failed ({ex}): baked with the single-core BVHTree loop "
                              "instead (same result, slower)")

    def _bvh(self):
        if self._other is None:
            self._other = self._fallback(self._geo)
        return self._other

    def cast(self, origins, dirs, need_distance=False):
        if self._gn is not None:
            try:
                return self._gn.cast(origins, dirs, need_distance)
            except RaysError as ex:
                self._gn.close()
                self._gn = None
                self._failed(ex)
        return self._bvh().cast(origins, dirs, need_distance)

    def find_nearest_range(self, points, radius):
        if self._other is None:          # before the whole scene's tree is built, one of the few triangles near
            near = geometry.nearest_range(self._geo, points, radius)
            if near is not None:
                return near
        return self._bvh().find_nearest_range(points, radius)

    def close(self):
        if self._gn is not None:
            self._gn.close()
        if self._other is not None:
            self._other.close()

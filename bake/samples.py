# SPDX-License-Identifier: GPL-3.0-or-later
"""Sample points: where the bake estimates transfer, and which stored element each estimate belongs to.

A :class:`Samples` holds, for one object, N sample points in world space:

- ``positions`` (N, 3) float64 and ``normals`` (N, 3) float64 (unit shading normals);
- ``element`` (N,) int64: the stored element the sample belongs to (a vertex of the original mesh for ``kind``
  'VERTEX'; a texel for light maps), sorted ascending, every valid element has at least one sample;
- ``weights`` (N,) float64: the sample's share of its element (they sum to 1 per element);
- ``rank`` (N,) int64: the sample's index among its element's samples (0, 1, ...), and ``counts`` (E,) int64 the
  number of samples of each element; an element's ray budget is split over its samples round-robin (ray j of the
  element's sequence goes to its sample ``j mod counts``), so the rays per element stay ``samples``.

``element_count`` is the number of stored elements (E); ``valid`` (E,) bool marks those that get a transfer.

Vertex samples at junctions (:func:`corner_samples`, what the bake uses): Cycles bakes a vertex color as the mean
over the vertex's face corners, each shaded at a point inside the corner's (first) triangle with the corner's
normal. Sampling exactly at the vertex is ambiguous where the vertex lies on another object's surface (a floor
vertex under a wall: rays start on the wall and may or may not see it). So each corner's sample sits ``NUDGE`` (2%)
of the way from the vertex toward the centroid of the first loop triangle holding that corner, with the corner's
shading normal (the vertex normal for smooth faces; the face normal for flat faces, sharp edges' split normals and
custom normals, as the render uses them), and every corner has the same weight 1/corners.
"""

import numpy as np

NUDGE = 0.02        # corner samples: the fraction of the way from the vertex toward its triangle's centroid


class Samples:
    """Sample points of one object (see the module docstring)."""

    def __init__(self, kind, element_count, valid, positions, normals, element, weights):
        self.kind = kind
        self.element_count = int(element_count)
        self.valid = np.asarray(valid, dtype=bool)
        self.positions = np.asarray(positions, dtype=np.float64)
        self.normals = np.asarray(normals, dtype=np.float64)
        self.element = np.asarray(element, dtype=np.int64)
        self.weights = np.asarray(weights, dtype=np.float64)
        self.counts = np.bincount(self.element, minlength=self.element_count).astype(np.int64)
        first = np.concatenate([[0], np.cumsum(self.counts)[:-1]])
        self.rank = np.arange(len(self.element), dtype=np.int64) - first[self.element]

    def __len__(self):
        return len(self.element)


def object_samples(arr, every_vertex, obj=None, depsgraph=None):
    """The samples the bake uses for :class:`~.mesh.MeshArrays` ``arr`` (of ``obj`` when it is an object):
    :func:`vertex_samples`."""
    return vertex_samples(arr, every_vertex)


def vertex_samples(arr, every_vertex=True):
    """One sample per baked vertex of :class:`~.mesh.MeshArrays` ``arr`` (``arr.bake_rows(every_vertex)``), at the
    vertex with its vertex normal."""
    idx = arr.bake_rows(every_vertex)
    valid = np.zeros(arr.vertex_count, dtype=bool)
    valid[idx] = True
    return Samples('VERTEX', arr.vertex_count, valid, arr.positions[idx], arr.normals[idx], idx, np.ones(idx.size))


def _world_normals(n, A):
    """Normals (N, 3) through the linear part ``A`` of a world matrix (inverse transpose), unit; zero where they
    vanish or are not finite: (normals, ok)."""
    try:
        Nm = np.linalg.inv(A).T
    except np.linalg.LinAlgError:
        Nm = np.zeros((3, 3))
    n = n @ Nm.T
    ln = np.sqrt(np.einsum("ij,ij->i", n, n))
    ok = np.isfinite(ln) & (ln > 1e-12)
    return np.where(ok[:, None], n / np.where(ok, ln, 1.0)[:, None], 0.0), ok


def _mesh_loops(ob_eval):
    """(loop triangles' loops (T, 3), loop vertices (L,), corner normals (L, 3)) of an evaluated object's mesh."""
    me = ob_eval.to_mesh()
    try:
        me.calc_loop_triangles()
        nt, nl = len(me.loop_triangles), len(me.loops)
        loops = np.empty(nt * 3, dtype=np.int32)
        me.loop_triangles.foreach_get("loops", loops)
        lv = np.empty(nl, dtype=np.int32)
        me.loops.foreach_get("vertex_index", lv)
        cn = np.empty(nl * 3, dtype=np.float32)
        me.corner_normals.foreach_get("vector", cn)
    finally:
        ob_eval.to_mesh_clear()
    return loops.reshape(nt, 3).astype(np.int64), lv.astype(np.int64), cn.reshape(nl, 3).astype(np.float64)


def corner_samples(arr, obj=None, depsgraph=None, nudge=NUDGE):
    """Junction-safe vertex samples of :class:`~.mesh.MeshArrays` ``arr`` (module docstring): one per face corner
    whose vertex is valid. With ``obj`` and ``depsgraph`` the corners are the evaluated mesh's loops with their
    corner normals; without (mesh instances), every triangle corner is a corner, with the vertex normal."""
    P = arr.positions
    if obj is not None:
        ob_eval = obj.evaluated_get(depsgraph)
        tri_loops, loop_vert, cn = _mesh_loops(ob_eval)
        cn, cn_ok = _world_normals(cn, np.array(ob_eval.matrix_world, dtype=np.float64)[:3, :3])
        tri_verts = loop_vert[tri_loops]
    else:
        tri_verts = arr.triangles.astype(np.int64)
        tri_loops = np.arange(tri_verts.size, dtype=np.int64).reshape(-1, 3)
        loop_vert = tri_verts.ravel()
        cn, cn_ok = arr.normals[loop_vert], arr.valid[loop_vert]
    # The first triangle holding each loop (as Cycles' vertex bake), and the loop's corner in it.
    loops, first = np.unique(tri_loops.ravel(), return_index=True)
    tri = first // 3
    v = loop_vert[loops]
    centroid = P[tri_verts[tri]].mean(axis=1)
    pos = P[v] + nudge * (centroid - P[v])
    keep = arr.valid[v] & np.isfinite(pos).all(axis=1)
    nrm = np.where(cn_ok[loops][:, None], cn[loops], arr.normals[v])      # a degenerate corner: the vertex normal
    order = np.argsort(v[keep], kind="stable")
    v, pos, nrm = v[keep][order], pos[keep][order], nrm[keep][order]
    valid = arr.valid.copy()
    counts = np.bincount(v, minlength=arr.vertex_count)
    lone = np.flatnonzero(valid & (counts == 0))           # valid vertices of no kept corner: sampled at the vertex
    if lone.size:
        v = np.concatenate([v, lone])
        pos = np.concatenate([pos, P[lone]])
        nrm = np.concatenate([nrm, arr.normals[lone]])
        order = np.argsort(v, kind="stable")
        v, pos, nrm = v[order], pos[order], nrm[order]
        counts = np.bincount(v, minlength=arr.vertex_count)
    return Samples('VERTEX', arr.vertex_count, valid, pos, nrm, v, 1.0 / counts[v])

# SPDX-License-Identifier: GPL-3.0-or-later
"""Sample points: where the bake estimates transfer, and which stored element each estimate belongs to.

A :class:`Samples` holds, for one object, N sample points in world space:

- ``positions`` (N, 3) float64 and ``normals`` (N, 3) float64 (unit shading normals);
- ``element`` (N,) int64: the stored element the sample belongs to (a vertex of the evaluated mesh for ``kind``
  'VERTEX'), sorted ascending, every valid element has at least one sample; ``counts`` (E,) samples per element;
- ``weights`` (N,) float64: the sample's share of its element (they sum to 1 per element);
- ``group`` (N,) int64: direction groups, the samples of an element with the same normal (contiguous ids). An
  element's ray budget is split over its groups round-robin, and a group's rays over its samples in turn, so the
  rays per element stay ``samples`` (``estimate``); ``group_first``, ``group_size``, ``group_element``,
  ``group_weight`` (G,) and ``element_groups`` (E,) describe them;
- ``face`` (N, 3, 3) or None: each sample's own triangle (corner samples), for the own-face test of ``estimate``.

``element_count`` is the number of stored elements (E); ``valid`` (E,) bool marks those that get a transfer.

Vertex samples at junctions (:func:`corner_samples`, what the bake uses): Cycles bakes a vertex color as the mean
over the vertex's face corners, each shaded at a point inside the corner's (first) triangle with the corner's
normal. Sampling exactly at the vertex is ambiguous where the vertex lies on another object's surface (a floor
vertex under a wall: rays start on the wall and may or may not see it). So each corner's sample sits inside its
face, ``NUDGE`` (2%) of the way from the vertex toward the centroid of the corner's ear (previous, this and next
corner of the face) but no farther than a few ray offsets (``transfer.NUDGE_BIASES``), with the corner's shading
normal (the vertex normal for smooth faces; the face normal for flat faces, sharp edges' split normals and custom
normals, as the render uses them), and every corner has the same weight 1/corners. The estimators (``estimate``)
ignore a sample's rays that would hit its own face (a smooth normal tilted from the face) and count the rays of a
sample lying on another object's surface (a box's bottom on the floor) as occluded.
"""

import numpy as np

from . import parallel

NUDGE = 0.02        # corner samples: the fraction of the way from the vertex toward its triangle's centroid
SAMPLING = 'corners'        # the bake's vertex samples, recorded in the metadata
SMOOTH_TOLERANCE = 1e-5     # a corner normal this close to the vertex normal (per component) is the vertex normal
MIN_PIECE_VERTICES = 8192   # corner samples are made in threads by ranges of at least this many vertices


class Samples:
    """Sample points of one object (see the module docstring)."""

    def __init__(self, kind, element_count, valid, positions, normals, element, weights, group=None):
        self.kind = kind
        self.element_count = int(element_count)
        self.valid = np.asarray(valid, dtype=bool)
        self.positions = np.asarray(positions, dtype=np.float64)
        self.normals = np.asarray(normals, dtype=np.float64)
        self.element = np.asarray(element, dtype=np.int64)
        self.weights = np.asarray(weights, dtype=np.float64)
        self.counts = np.bincount(self.element, minlength=self.element_count).astype(np.int64)
        # Direction groups: an element's samples with the same normal share one ray sequence (contiguous ids).
        self.group = np.arange(len(self.element), dtype=np.int64) if group is None else np.asarray(group, np.int64)
        G = int(self.group[-1]) + 1 if len(self.group) else 0
        self.group_first = np.searchsorted(self.group, np.arange(G))
        self.group_size = np.bincount(self.group, minlength=G).astype(np.int64)
        self.group_element = self.element[self.group_first]
        self.group_weight = np.bincount(self.group, self.weights, minlength=G)
        self.element_groups = np.bincount(self.group_element, minlength=self.element_count).astype(np.int64)
        self.face = None          # corner samples: EarFaces, rows -> (n, 3, 3) each one's own triangle, NaN for none
        self.footprint = None     # texels: (bary (N, 3), steps (N, 2, 3), corners (N, 3, 3)), see estimate
        self.neighbours = None    # (P, 2) element pairs the denoiser averages over (texels); None: the mesh's edges
        self.texel_size = None    # texels: (N,) the world-space width of each sample's texel (m)

    def __len__(self):
        return len(self.element)


def object_samples(arr, every_vertex, obj=None, depsgraph=None, max_nudge=np.inf):
    """The samples the bake uses for :class:`~.mesh.MeshArrays` ``arr`` (of ``obj`` when it is an object):
    :func:`corner_samples`, nudged at most ``max_nudge`` into the faces."""
    return corner_samples(arr, obj, depsgraph, max_nudge=max_nudge, every_vertex=every_vertex)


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
    """(ears (L, 3): per loop the vertices of its corner's ear (previous, this, next corner of its face), loop
    vertices (L,), corner normals (L, 3)) of an evaluated object's mesh."""
    me = ob_eval.to_mesh()
    try:
        nl, npoly = len(me.loops), len(me.polygons)
        lv = np.empty(nl, dtype=np.int32)
        me.loops.foreach_get("vertex_index", lv)
        start = np.empty(npoly, dtype=np.int32)
        me.polygons.foreach_get("loop_start", start)
        total = np.empty(npoly, dtype=np.int32)
        me.polygons.foreach_get("loop_total", total)
        cn = np.empty(nl * 3, dtype=np.float32)
        me.corner_normals.foreach_get("vector", cn)
    finally:
        ob_eval.to_mesh_clear()
    lv = lv.astype(np.int64)
    face = np.repeat(np.arange(npoly), total)
    i = np.arange(nl) - np.repeat(start, total)                        # the loop's position in its face
    n = total[face]
    s0 = start[face]
    ears = np.stack([lv[s0 + (i - 1) % n], lv, lv[s0 + (i + 1) % n]], axis=1)
    return ears, lv, cn.reshape(nl, 3).astype(np.float64)


def corner_samples(arr, obj=None, depsgraph=None, nudge=NUDGE, max_nudge=np.inf, every_vertex=True):
    """Junction-safe vertex samples of :class:`~.mesh.MeshArrays` ``arr`` (module docstring): one per face corner
    of a baked vertex (``arr.bake_rows(every_vertex)``), at most ``max_nudge`` from the vertex. With ``obj`` and
    ``depsgraph`` the corners are the evaluated mesh's loops with their corner normals; without (mesh instances),
    every triangle corner is a corner, with the vertex normal. A corner's sample moves toward the centroid of its
    ear (the triangle of the previous, this and the next corner of its face: from the topology alone, so the same
    on every evaluation); ``face`` holds each sample's ear (N, 3, 3)."""
    corners = list(_corners(arr, obj, depsgraph))          # ears, v, cn, cn_ok: handed on, then dropped
    baked = np.zeros(arr.vertex_count, dtype=bool)
    baked[arr.bake_rows(every_vertex)] = True
    ranges = parallel.pieces(arr.vertex_count, parallel.threads(), MIN_PIECE_VERTICES)
    if len(ranges) > 1:                                    # the corners of vertices a..b-1 (the vertex leads every key)
        picks = [np.flatnonzero((corners[1] >= a) & (corners[1] < b)) for a, b in ranges]
        corners = [[x[c] for x in corners] for c in picks]
        del picks
    else:
        corners = [corners]
    work = [(cs, a, b) for cs, (a, b) in zip(corners, ranges)]
    del corners
    v, pos, nrm, ears, key = _joined(parallel.map_each(
        lambda job: _sorted_corners(arr, job, baked, nudge, max_nudge), work))
    new = np.ones(len(v), dtype=bool)                 # groups: the samples of a vertex with the same normal
    new[1:] = (v[1:] != v[:-1]) | np.any(key[1:] != key[:-1], axis=1)
    counts = np.bincount(v, minlength=arr.vertex_count)
    out = Samples('VERTEX', arr.vertex_count, baked, pos, nrm, v, 1.0 / counts[v], np.cumsum(new) - 1)
    out.face = EarFaces(arr.positions, ears)
    return out


def _joined(parts):
    """The pieces' arrays, field by field, one after the other (one piece: its own arrays; several: each field's
    pieces freed once joined, so that at most one field is held twice)."""
    if len(parts) == 1:
        return parts[0]
    parts = [list(p) for p in parts]
    out = []
    for k in range(len(parts[0])):
        out.append(np.concatenate([p[k] for p in parts]))
        for p in parts:
            p[k] = None
    return out


def _sorted_corners(arr, job, baked, nudge, max_nudge):
    """(vertices, positions, normals, ears, normal bits) of the samples of vertices a..b-1 from their corners (a
    baked vertex without one: a sample at the vertex), sorted (:func:`corner_samples`). ``job``: ([ears, corner
    vertices, corner normals, normal ok], a, b); the list is emptied (its arrays freed as they are replaced)."""
    corners, a, b = job
    ears, v, cn, cn_ok = corners
    corners.clear()
    P = arr.positions
    face = P[ears]
    step = face.mean(axis=1) - P[v]
    ln = np.linalg.norm(step, axis=1)
    pos = P[v] + np.minimum(nudge, max_nudge / np.where(ln > 0, ln, 1.0))[:, None] * step
    # A smooth corner (its normal the vertex normal, to rounding) or a degenerate one takes the vertex normal.
    smooth = ~cn_ok | (np.abs(cn - arr.normals[v]).max(axis=1) < SMOOTH_TOLERANCE)
    nrm = np.where(smooth[:, None], arr.normals[v], cn)
    keep = baked[v] & np.isfinite(pos).all(axis=1)
    v, pos, nrm, ears = v[keep], pos[keep], nrm[keep], ears[keep]
    lone = a + np.flatnonzero(baked[a:b] & (np.bincount(v - a, minlength=b - a) == 0))    # sampled at the vertex
    v = np.concatenate([v, lone])
    pos = np.concatenate([pos, P[lone]])
    nrm = np.concatenate([nrm, arr.normals[lone]])
    ears = np.concatenate([ears, np.full((lone.size, 3), -1, dtype=ears.dtype)])
    # Sorted by vertex, then normal, then where the corner lies: the order of a mesh's loops, which Blender's own
    # operators may shuffle, does not change which ray goes where.
    key = np.ascontiguousarray(nrm).view(np.int64)                 # exact equality of the normals' bits
    at = pos - P[v]                                                # where the corner lies from its vertex
    order = np.lexsort((at[:, 2], at[:, 1], at[:, 0], key[:, 2], key[:, 1], key[:, 0], v))
    return v[order], pos[order], nrm[order], ears[order], key[order]


class EarFaces:
    """Each corner sample's ear triangle, looked up by rows: ``faces[rows]`` is (n, 3, 3), NaN for a sample with
    none. It holds the ears' vertex indices, not their points (8 times less memory: a 1M-vertex bake keeps
    millions of corner samples)."""

    def __init__(self, points, ears):
        self.points, self.ears = points, ears

    def __getitem__(self, rows):
        ears = self.ears[rows]
        face = self.points[ears]
        face[ears[:, 0] < 0] = np.nan
        return face


def _corners(arr, obj, depsgraph):
    """(ears (C, 3) vertex indices, corner vertices (C,), corner normals (C, 3) world, normal ok (C,))."""
    if obj is None:
        tv = arr.triangles.astype(np.int64)
        ears = np.concatenate([np.roll(tv, 1 - j, axis=1) for j in range(3)])   # each triangle corner in turn
        v = ears[:, 1]
        return ears, v, arr.normals[v], arr.valid[v]
    ob_eval = obj.evaluated_get(depsgraph)
    ears, lv, cn = _mesh_loops(ob_eval)
    cn, ok = _world_normals(cn, np.array(ob_eval.matrix_world, dtype=np.float64)[:3, :3])
    return ears, lv, cn, ok

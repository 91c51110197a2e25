# SPDX-License-Identifier: GPL-3.0-or-later
"""Scene -> numpy arrays for baking: evaluated world-space geometry, normals, triangles and albedo.

Conventions:
- Everything is in **world space**, evaluated with modifiers (the view layer's depsgraph), float64.
- Vertex normals are the evaluated mesh's vertex normals (of vertices used by a face) transformed by the inverse transpose of ``matrix_world`` and
  renormalized. A normal that is zero (loose vertex, degenerate faces) or not finite is returned as (0, 0, 0) and
  flagged in ``valid`` = False; such vertices get zero transfer.
- Triangles are the evaluated mesh's loop triangles, indices into the object's own vertices
  (:class:`MeshArrays`) or into the concatenated scene vertices (:class:`SceneGeometry`).
- Triangle normals are geometric (unit cross products of the world-space corners), oriented like the vertex normals
  (flipped for objects with a negative-determinant ``matrix_world``, whose transform reverses the winding).
- Albedo per triangle (linear RGB) comes from the material at the triangle's ``material_index``:
  :func:`bake.scene.materials.constant_albedo`.
- Modifiers: the geometry is the evaluated mesh. A receiver's bake is stored on its *original* vertices: each
  original vertex takes the transfer of its evaluated copy (``MeshArrays.original_rows``), as a Cycles vertex bake
  does (the first evaluated vertex, in loop-triangle order, that carries the original's data unmixed: for a
  Subdivision Surface the vertex at its limit position, for Mirror and Array the first copy).
"""

from itertools import repeat

import numpy as np

from . import materials, modifiers, visibility

NEAR_SHARE = 0.25     # a range query reaching more of the scene's triangles than this uses the whole scene's BVHTree
NEAR_SCANS = 8        # range queries filter the scene's triangles this many times at most, then use its whole tree
NEAR_BLOCK = 1 << 15  # triangles whose bounding boxes a range query's filter makes at once (SceneGeometry.near_rows)

class MeshArrays:
    """One evaluated object in world space.

    Attributes: ``name`` (object name), ``mesh_name`` (original mesh datablock name), ``positions`` (V, 3),
    ``normals`` (V, 3) unit or zero, ``valid`` (V,) bool, ``triangles`` (T, 3) int32 local vertex indices,
    ``tri_albedo`` (T, 3), ``tri_specular`` (T, 4) the triangle's glossy layer (roughness, metallic, dielectric F0,
    IOR: :func:`bake.scene.materials.specular_params`), ``original_vertex_count`` (vertices of the original, unevaluated mesh),
    ``original_rows`` (original_vertex_count,) int64: the evaluated row whose transfer each original vertex stores
    (-1: a vertex no face uses), or None for objects that are never receivers.
    """

    def __init__(self, name, mesh_name, positions, normals, valid, triangles, tri_albedo, original_vertex_count,
                 original_rows=None, tri_specular=None):
        self.name = name
        self.mesh_name = mesh_name
        self.positions = positions
        self.normals = normals
        self.valid = valid
        self.triangles = triangles
        self.tri_albedo = tri_albedo
        self.tri_specular = (np.tile(materials.NO_SPECULAR, (len(triangles), 1)) if tri_specular is None
                             else tri_specular)
        self.original_vertex_count = original_vertex_count
        self.original_rows = original_rows

    @property
    def vertex_count(self):
        return len(self.positions)

    def bake_rows(self, every_vertex):
        """Rows that need a transfer, sorted: every valid evaluated vertex (interreflection gathers from all of
        them), or only the valid rows the original vertices store."""
        rows = np.flatnonzero(self.valid)
        if every_vertex or self.original_rows is None:
            return rows
        mapped = self.original_rows[self.original_rows >= 0]
        return rows[np.isin(rows, mapped)]

    def original_values(self, values):
        """Per-original-vertex rows of a per-evaluated-vertex array (zeros where no evaluated vertex maps)."""
        rows = self.original_rows if self.original_rows is not None else np.arange(len(values))
        out = np.zeros((len(rows),) + np.shape(values)[1:], dtype=np.asarray(values).dtype)
        out[rows >= 0] = np.asarray(values)[rows[rows >= 0]]
        return out

    def original_invalid(self):
        """Number of original vertices that get zero transfer (no normal, no evaluated copy or not finite)."""
        rows = self.original_rows if self.original_rows is not None else np.arange(self.vertex_count)
        return int(np.count_nonzero(rows < 0) + np.count_nonzero(~self.valid[rows[rows >= 0]]))


def _local_mesh(ob_eval):
    """Local-space arrays of an evaluated object's mesh: (co (V,3) f32, normals (V,3) f32, triangles (T*3,) int32,
    material index (T,) int32, albedo per slot, glossy layer per slot)."""
    me = ob_eval.to_mesh()
    try:
        nv = len(me.vertices)
        co = np.empty(nv * 3, dtype=np.float32)
        me.vertices.foreach_get("co", co)
        nrm = np.empty(nv * 3, dtype=np.float32)
        me.vertex_normals.foreach_get("vector", nrm)
        me.calc_loop_triangles()
        nt = len(me.loop_triangles)
        tris = np.empty(nt * 3, dtype=np.int32)
        me.loop_triangles.foreach_get("vertices", tris)
        mat_idx = np.empty(nt, dtype=np.int32)
        me.loop_triangles.foreach_get("material_index", mat_idx)
        mats = materials.slot_materials(ob_eval)
        slots = [materials.constant_albedo(m) for m in mats] or [materials.DEFAULT_ALBEDO]
        specs = [materials.specular_params(m) for m in mats] or [materials.NO_SPECULAR]
    finally:
        ob_eval.to_mesh_clear()
    return co.reshape(nv, 3), nrm.reshape(nv, 3), tris, mat_idx, slots, specs


def object_arrays(obj, depsgraph, receiver=True):
    """Evaluate a mesh object (modifiers applied) into world-space :class:`MeshArrays`; for a ``receiver``, with
    the original vertices' rows (:func:`bake.scene.modifiers.original_rows`; raises ``ModifierError``)."""
    ob_eval = obj.evaluated_get(depsgraph)
    local = _local_mesh(ob_eval)
    M = np.array(ob_eval.matrix_world, dtype=np.float64)
    rows = modifiers.original_rows(obj, depsgraph, local[2], len(local[0])) if receiver else None
    arr = _world_arrays(local, M, obj.name, obj.data.name, len(obj.data.vertices))
    arr.original_rows = rows
    if not visibility.reflects_light(obj):
        arr.tri_albedo[:] = 0.0
    return arr


def _world_arrays(local, M, name, mesh_name, original_vertex_count):
    co, nrm, tris, mat_idx, slots, specs = local
    nv, nt = len(co), len(tris) // 3
    A, t = M[:3, :3], M[:3, 3]
    pos = co.astype(np.float64) @ A.T + t
    finite = np.isfinite(pos).all(axis=1)
    if not finite.all():
        # NaN/Inf vertices (and their triangles) are left out: no transfer, no shadow, not in the scene's size.
        pos[~finite] = pos[finite][0] if finite.any() else 0.0
        keep = finite[tris.reshape(nt, 3)].all(axis=1)
        tris = tris.reshape(nt, 3)[keep].ravel()
        mat_idx = mat_idx[keep]
        nt = int(keep.sum())
    try:
        N = np.linalg.inv(A).T
    except np.linalg.LinAlgError:
        N = np.zeros((3, 3))        # degenerate (zero-scale) transform: no usable normals
    nrm = nrm.astype(np.float64) @ N.T
    length = np.sqrt(np.einsum("ij,ij->i", nrm, nrm))
    used = np.zeros(nv, dtype=bool)
    used[tris] = True                 # Blender gives loose vertices their normalized position as "normal"
    valid = np.isfinite(length) & (length > 1e-12) & used & finite
    nrm = np.where(valid[:, None], nrm / np.where(valid, length, 1.0)[:, None], 0.0)
    albedo_table = np.array(slots, dtype=np.float64)
    tri_albedo = albedo_table[np.clip(mat_idx, 0, len(albedo_table) - 1)]
    tri_specular = np.array(specs, dtype=np.float64)[np.clip(mat_idx, 0, len(specs) - 1)]
    return MeshArrays(name, mesh_name, pos, nrm, valid, tris.reshape(nt, 3), tri_albedo, original_vertex_count,
                      tri_specular=tri_specular)


def instance_arrays(depsgraph):
    """World-space :class:`MeshArrays` of every mesh *instance* of the depsgraph (collection instances, particle
    and geometry-nodes instances): occluders that are not objects of the view layer. Each instanced mesh is read
    once and placed by each instance's matrix; names are "<instancer>/<object>/<k>"."""
    local, placed = {}, []
    for inst in depsgraph.object_instances:
        if not inst.is_instance:
            continue
        ob = inst.object
        if ob.type != 'MESH' or not visibility.instance_takes_part(inst):
            continue
        key = ob.name
        if key not in local:
            local[key] = _local_mesh(ob)
        parent = inst.parent.name if inst.parent is not None else "instance"
        placed.append((key, np.array(inst.matrix_world, dtype=np.float64), parent, visibility.reflects_light(ob)))
    out = []
    for k, (key, M, parent, reflects) in enumerate(placed):
        arr = _world_arrays(local[key], M, f"{parent}/{key}/{k}", "", 0)
        if not reflects:
            arr.tri_albedo[:] = 0.0
        out.append((arr, 1.0 if np.linalg.det(M[:3, :3]) >= 0 else -1.0))
    return out


class SceneGeometry:
    """All occluding objects concatenated: the arrays the bake casts rays against.

    ``objects``: list of :class:`MeshArrays`; ``vertex_offset[i]`` / ``triangle_offset[i]``: where object i starts in
    the concatenated ``positions``/``normals``/``valid`` (V, ...) and ``triangles`` (T, 3, global vertex indices),
    ``tri_albedo`` (T, 3), ``corner_albedo`` (T, 3, 3) per triangle corner (the triangle's albedo until
    :func:`bake.scene.albedo.measure` puts Cycles' in), ``tri_specular`` (T, 4), ``corner_glossy`` (T, 3, 3) or None:
    the share of ``corner_albedo`` that is the glossy layer's, as Cycles measures it (None until measured),
    ``corner_emission`` (T, 3, 3) or None (likewise, when something
    emits), ``tri_normals`` (T, 3, unit, zero for degenerate triangles). ``diagonal``: length of the
    world-space bounding-box diagonal of all vertices (the scale of the scene, for ray offsets).
    """

    def __init__(self, objects, det_signs):
        self.objects = objects
        counts = [o.vertex_count for o in objects]
        tcounts = [len(o.triangles) for o in objects]
        self.vertex_offset = np.concatenate([[0], np.cumsum(counts)]).astype(np.int64)
        self.triangle_offset = np.concatenate([[0], np.cumsum(tcounts)]).astype(np.int64)
        cat = (lambda xs, shape, dt: np.concatenate(xs) if xs else np.zeros(shape, dt))
        self.positions = cat([o.positions for o in objects], (0, 3), np.float64)
        self.normals = cat([o.normals for o in objects], (0, 3), np.float64)
        self.valid = cat([o.valid for o in objects], (0,), bool)
        self.triangles = cat([o.triangles.astype(np.int64) + off for o, off in zip(objects, self.vertex_offset)],
                             (0, 3), np.int64)
        self.tri_albedo = cat([o.tri_albedo for o in objects], (0, 3), np.float64)
        self.near_scanned = 0                # triangles the range queries' filter has looked at (nearest_range)
        self._corner_albedo = None           # (T, 3, 3), made when first read (bounces only): corner_albedo
        self.tri_specular = cat([o.tri_specular for o in objects], (0, 4), np.float64)
        self.corner_glossy = None            # (T, 3, 3) the glossy layer's share of corner_albedo (bake.scene.albedo)
        self.corner_emission = None          # (T, 3, 3) emitted radiance per corner (bake.scene.albedo); None: none
        p = self.positions[self.triangles] if len(self.triangles) else np.zeros((0, 3, 3))
        n = np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0])
        sign = np.repeat(np.asarray(det_signs, dtype=np.float64), tcounts) if tcounts else np.zeros(0)
        ln = np.sqrt(np.einsum("ij,ij->i", n, n))
        self.tri_normals = np.where(ln[:, None] > 0, n * (sign / np.where(ln > 0, ln, 1.0))[:, None], 0.0)
        if len(self.positions):
            self.diagonal = float(np.linalg.norm(self.positions.max(axis=0) - self.positions.min(axis=0)))
        else:
            self.diagonal = 0.0

    @property
    def corner_albedo(self):
        """(T, 3, 3) per triangle corner: the triangle's albedo until bake.scene.albedo puts Cycles' in (in place)."""
        if self._corner_albedo is None:
            self._corner_albedo = np.repeat(self.tri_albedo[:, None, :], 3, axis=1)
        return self._corner_albedo

    @property
    def vertex_count(self):
        return len(self.positions)

    def object_bounds(self):
        """Per-object world bounding boxes: (lo (objects, 3), hi (objects, 3)); cached."""
        if getattr(self, "_bounds", None) is None:
            lo = np.full((len(self.objects), 3), np.inf)
            hi = np.full((len(self.objects), 3), -np.inf)
            for i, o in enumerate(self.objects):
                if len(o.positions):
                    lo[i], hi[i] = o.positions.min(axis=0), o.positions.max(axis=0)
            self._bounds = (lo, hi)
        return self._bounds

    def barycentric_frames(self):
        """(first corners (T, 3), M (T, 2, 3)): a point p's barycentric (v, w) in triangle t (of its second and third
        corners) is M[t] (p - a[t]), the least-squares solution in the triangle's plane (zero rows for degenerate
        triangles); made when first asked for (the bounces' hit points), cached."""
        if getattr(self, "_frames", None) is None:
            P = self.positions
            a = P.take(self.triangles[:, 0], axis=0)
            e0, e1 = P.take(self.triangles[:, 1], axis=0) - a, P.take(self.triangles[:, 2], axis=0) - a
            d00, d01, d11 = (np.einsum("ij,ij->i", x, y) for x, y in ((e0, e0), (e0, e1), (e1, e1)))
            den = d00 * d11 - d01 * d01
            den = np.where(np.abs(den) > 0, den, np.inf)[:, None]
            M = np.stack([(d11[:, None] * e0 - d01[:, None] * e1) / den,
                          (d00[:, None] * e1 - d01[:, None] * e0) / den], axis=1)
            self._frames = (a, M)
        return self._frames

    def hit_albedo(self, tri, bc):
        """Bounce albedo (H, 3) at hit points: barycentric ``bc`` (H, 3) over triangle ``tri``'s corner albedo."""
        return np.einsum("hk,hkc->hc", bc, self.corner_albedo.take(tri, axis=0))

    def hit_glossy(self, tri, bc):
        """The glossy layer's share (H, 3) of :meth:`hit_albedo`; requires ``corner_glossy``."""
        return np.einsum("hk,hkc->hc", bc, self.corner_glossy.take(tri, axis=0))

    def hit_emission(self, tri, bc):
        """Emitted radiance (H, 3) at hit points (as :meth:`hit_albedo`); requires ``corner_emission``."""
        return np.einsum("hk,hkc->hc", bc, self.corner_emission.take(tri, axis=0))

    def index_of(self, name):
        for i, o in enumerate(self.objects):
            if o.name == name:
                return i
        return -1

    def bvh(self, rows=None):
        """A ``mathutils.bvhtree.BVHTree`` over all world-space triangles (triangle index = row of ``triangles``),
        or over the triangles ``rows`` only (triangle index i = row ``rows[i]``)."""
        from mathutils.bvhtree import BVHTree
        if rows is None:
            return BVHTree.FromPolygons(self.positions.tolist(), self.triangles.tolist(), all_triangles=True,
                                        epsilon=0.0)
        used, local = np.unique(self.triangles[rows], return_inverse=True)
        return BVHTree.FromPolygons(self.positions[used].tolist(), local.reshape(-1, 3).tolist(), all_triangles=True,
                                    epsilon=0.0)

    def near_rows(self, points, radius):
        """The rows of the triangles whose bounding boxes come within ``radius`` of the bounding box of ``points``
        (P, 3): every triangle a range query of those points can find (in blocks of NEAR_BLOCK triangles: the
        corners of all of them would be 72 bytes a triangle at once)."""
        lo, hi = np.min(points, axis=0) - radius, np.max(points, axis=0) + radius
        out = [np.zeros(0, np.int64)]
        for s in range(0, len(self.triangles), NEAR_BLOCK):
            corners = self.positions[self.triangles[s:s + NEAR_BLOCK]]          # (block, 3, 3)
            out.append(s + np.flatnonzero(np.all((corners.max(axis=1) >= lo) & (corners.min(axis=1) <= hi), axis=1)))
        return np.concatenate(out)


def nearest_range(geo, points, radius):
    """``BVHTree.find_nearest_range(point, radius)`` of each of ``points`` (a list per point of (location, normal,
    row of ``geo.triangles``, distance)) through a BVHTree of only the triangles it can find
    (:meth:`SceneGeometry.near_rows`): the answers of the whole scene's tree, in another order, for the cost of a few
    triangles (a bake's ray origins near another object are few: a model's feet on its ground). None when they are
    more than ``NEAR_SHARE`` of the scene's, or once the filter has looked at the scene's triangles ``NEAR_SCANS``
    times (a large scene queried from many chunks): the whole scene's tree does as well then."""
    if geo.near_scanned >= NEAR_SCANS * len(geo.triangles):
        return None
    geo.near_scanned += len(geo.triangles)
    points = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    rows = geo.near_rows(points, radius) if len(points) else np.zeros(0, np.int64)
    if len(rows) > NEAR_SHARE * len(geo.triangles):
        return None
    if not len(rows):
        return [[] for _p in points]
    tree = geo.bvh(rows)
    return [[(loc, nrm, int(rows[i]), d) for loc, nrm, i, d in hits]
            for hits in map(tree.find_nearest_range, points.tolist(), repeat(float(radius)))]


def occluder_objects(view_layer, warnings=None):
    """The mesh objects that cast shadows and reflect light, as in a Cycles render (:mod:`bake.scene.visibility`)."""
    return visibility.occluder_objects(view_layer, warnings)


def scene_geometry(depsgraph, objects, instances=False, receivers=()):
    """:class:`SceneGeometry` of the given mesh objects (order kept, duplicates removed), followed by every mesh
    instance of the depsgraph when ``instances`` (they cast shadows and reflect light, and are never receivers).
    ``receivers``: names of the objects whose original vertices are mapped (vertex bakes store on them)."""
    seen, arrays, signs = set(), [], []
    for ob in objects:
        if ob.name in seen:
            continue
        seen.add(ob.name)
        arr = object_arrays(ob, depsgraph, ob.name in receivers)
        arrays.append(arr)
        signs.append(1.0 if ob.evaluated_get(depsgraph).matrix_world.determinant() >= 0 else -1.0)
    if instances:
        for arr, sign in instance_arrays(depsgraph):
            arrays.append(arr)
            signs.append(sign)
    return SceneGeometry(arrays, signs)

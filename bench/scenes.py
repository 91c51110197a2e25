"""Scenes of the Cycles benchmark (bench_cycles.py): small, smooth-shaded, diffuse, built with bmesh.

Every scene is built into the current (empty) scene by ``build(name, quick)`` and returns a :class:`Scene`:
the objects to bake and evaluate (``objects``, the "objects of interest"), a per-object vertex mask of the vertices
whose error counts (``masks``), and a short description. All meshes are smooth shaded (no hard edges: a vertex
shared by faces of different orientation is ambiguous for a per-vertex bake, in Cycles and in PRT alike) and use a
Diffuse BSDF whose color is also the viewport color, so PRT's interreflection albedo equals what Cycles renders.

- ``sphere``: an isolated UV sphere (no shadows, no bounces).
- ``plane``: a torus lying on a ground plane (contact shadows, the torus shadows itself and the ground).
- ``cluttered``: spheres and tori of several colors, touching and overlapping in view, on a ground plane.
- ``cornell``: a Cornell-style box (floor, ceiling, back wall, red left wall, green right wall; open towards -Y)
  with a sphere and a torus inside; light enters only through the opening (bounces matter). Vertices on the wall
  borders (where two walls meet) are excluded from the error.
"""

import math

import numpy as np

SCENES = ("sphere", "plane", "cluttered", "cornell")
# Objects resting on a surface float GAP above it. (Written when a vertex exactly on another surface started its rays
# behind that surface; the bake's contact-aware ray origins fix that now, the gap keeps the scenes as measured.)
GAP = 0.005


class Scene:
    def __init__(self, name, objects, masks, description):
        self.name = name
        self.objects = objects
        self.masks = masks
        self.description = description

    @property
    def vertex_count(self):
        return sum(len(o.data.vertices) for o in self.objects)

    @property
    def evaluated_count(self):
        return int(sum(int(m.sum()) for m in self.masks))


def _bpy():
    import bpy
    return bpy


def material(name, color):
    """A Diffuse BSDF material of ``color`` (linear RGB), viewport color the same; one per name."""
    import test_bake_support as sup       # tests/ is on sys.path (bench_cycles.py puts it there)
    return _bpy().data.materials.get(name) or sup.diffuse_material(name, color)


def sort_faces(bm):
    """Sort a bmesh's faces by their three lowest vertex indices: ``bmesh.ops.create_uvsphere`` makes its faces in
    an order that varies from process to process (the same faces), and with it the bake's triangle order, so the
    rays' hits at contact and the noise of the corner samples; sorted, every run bakes the same mesh."""
    bm.verts.index_update()
    n = len(bm.verts)
    bm.faces.sort(key=lambda f: sum(i * n ** k for k, i in enumerate(sorted(v.index for v in f.verts)[:3])))


def _object(name, build, location=(0, 0, 0), rotation=(0, 0, 0), color=(0.8, 0.8, 0.8), smooth=True):
    import bmesh
    bpy = _bpy()
    me = bpy.data.meshes.new(name)
    bm = bmesh.new()
    build(bm)
    sort_faces(bm)
    bm.to_mesh(me)
    bm.free()
    me.polygons.foreach_set("use_smooth", [smooth] * len(me.polygons))
    return _finish(name, me, location, rotation, color)


def _mesh_object(name, verts, faces, location, rotation, color, smooth):
    """A mesh object from vertex and face lists, with the bench material of ``color``, linked to the scene."""
    bpy = _bpy()
    me = bpy.data.meshes.new(name)
    me.from_pydata(verts.tolist(), [], faces)
    if smooth:
        me.polygons.foreach_set("use_smooth", [True] * len(me.polygons))
    return _finish(name, me, location, rotation, color)


def _finish(name, me, location, rotation, color):
    """Object ``name`` of mesh ``me``, placed, with the bench material of ``color``, linked to the scene."""
    bpy = _bpy()
    me.update()
    ob = bpy.data.objects.new(name, me)
    ob.location = location
    ob.rotation_euler = rotation
    me.materials.append(material(f"bench {tuple(round(c, 3) for c in color)}", color))
    bpy.context.scene.collection.objects.link(ob)
    return ob


def uv_sphere(name, radius, location, segments, color=(0.8, 0.8, 0.8)):
    import bmesh
    return _object(name, lambda bm: bmesh.ops.create_uvsphere(bm, u_segments=segments, v_segments=segments // 2,
                                                              radius=radius), location, color=color)


def torus(name, major, minor, location, segments, rotation=(0, 0, 0), color=(0.8, 0.8, 0.8)):
    """A torus about Z (major x minor radii), ``segments`` around the ring and segments // 3 around the tube."""
    n_major, n_minor = segments, max(6, segments // 3)
    u = np.arange(n_major) * 2 * math.pi / n_major
    v = np.arange(n_minor) * 2 * math.pi / n_minor
    U, Vv = np.meshgrid(u, v, indexing="ij")
    r = major + minor * np.cos(Vv)
    verts = np.stack([r * np.cos(U), r * np.sin(U), minor * np.sin(Vv)], axis=-1).reshape(-1, 3)
    faces = [(i * n_minor + j, ((i + 1) % n_major) * n_minor + j, ((i + 1) % n_major) * n_minor + (j + 1) % n_minor,
              i * n_minor + (j + 1) % n_minor) for i in range(n_major) for j in range(n_minor)]
    return _mesh_object(name, verts, faces, location, rotation, color, smooth=True)


def grid(name, size, cuts, location=(0, 0, 0), rotation=(0, 0, 0), color=(0.8, 0.8, 0.8)):
    """A square grid in the local XY plane (normal +Z before rotation), (cuts + 1)^2 vertices."""
    n = cuts + 1
    s = np.linspace(-size / 2, size / 2, n)
    X, Y = np.meshgrid(s, s, indexing="ij")
    verts = np.stack([X.ravel(), Y.ravel(), np.zeros(n * n)], axis=1)
    faces = [(i * n + j, (i + 1) * n + j, (i + 1) * n + j + 1, i * n + j + 1) for i in range(cuts) for j in range(cuts)]
    return _mesh_object(name, verts, faces, location, rotation, color, smooth=False)


def _all(ob):
    return np.ones(len(ob.data.vertices), dtype=bool)


def _interior(ob, half):
    """Vertices of a grid not on its border (local |x|, |y| < half)."""
    co = np.empty(len(ob.data.vertices) * 3, dtype=np.float32)
    ob.data.vertices.foreach_get("co", co)
    co = co.reshape(-1, 3)
    return np.all(np.abs(co[:, :2]) < half * 0.999, axis=1)


def build(name, quick=False):
    """Build scene ``name`` into the current scene (expected empty); returns a :class:`Scene`."""
    sc = _build(name, quick)
    _bpy().context.view_layer.update()      # matrix_world of the new objects is valid only after an update
    return sc


def _build(name, quick):
    q = quick
    if name == "sphere":
        ob = uv_sphere("Sphere", 1.0, (0, 0, 0), 16 if q else 48)
        return Scene(name, [ob], [_all(ob)], "UV sphere")
    if name == "plane":
        if q:
            ob = uv_sphere("Sphere", 1.0, (0, 0, 1.0 + GAP), 16)
            ground = grid("Ground", 6.0, 12)
            return Scene(name, [ob, ground], [_all(ob), _all(ground)], "sphere on a ground plane")
        minor = 0.35
        ob = torus("Torus", 0.9, minor, (0, 0, minor + GAP), 48)
        ground = grid("Ground", 5.0, 32)
        return Scene(name, [ob, ground], [_all(ob), _all(ground)], "torus on a ground plane")
    if name == "cluttered":
        seg = 12 if q else 24
        objs = [
            grid("Ground", 4.0, 8 if q else 24),
            uv_sphere("Ball red", 0.6, (-0.55, 0.25, 0.6 + GAP), seg, (0.8, 0.15, 0.1)),
            uv_sphere("Ball blue", 0.45, (0.45, 0.55, 0.45 + GAP), seg, (0.1, 0.3, 0.8)),
            uv_sphere("Ball small", 0.3, (0.15, -0.35, 0.3 + GAP), seg, (0.9, 0.8, 0.3)),
            torus("Ring", 0.45, 0.16, (0.9, -0.5, 0.16 + GAP), 2 * seg, color=(0.3, 0.8, 0.3)),
        ]
        if not q:
            objs.append(torus("Hoop", 0.5, 0.12, (-0.3, -0.1, 1.25), 2 * seg, rotation=(1.2, 0.3, 0),
                              color=(0.8, 0.8, 0.8)))
        return Scene(name, objs, [_all(o) for o in objs], "ground + spheres and tori, occluding each other")
    if name == "cornell":
        cuts = 6 if q else 14
        h = math.pi / 2
        white, red, green = (0.8, 0.8, 0.8), (0.8, 0.1, 0.1), (0.1, 0.8, 0.1)
        walls = [
            grid("Floor", 2.0, cuts, (0, 0, 0), (0, 0, 0), white),
            grid("Ceiling", 2.0, cuts, (0, 0, 2), (math.pi, 0, 0), white),
            grid("Back", 2.0, cuts, (0, 1, 1), (h, 0, 0), white),
            grid("Left", 2.0, cuts, (-1, 0, 1), (0, h, 0), red),
            grid("Right", 2.0, cuts, (1, 0, 1), (0, -h, 0), green),
        ]
        inside = [uv_sphere("Ball", 0.4, (0.35, 0.3, 0.4 + GAP), 12 if q else 32, white)]
        if not q:
            inside.append(torus("Ring", 0.35, 0.12, (-0.4, -0.2, 0.12 + GAP), 40, color=white))
        objs = walls + inside
        masks = [_interior(w, 1.0) for w in walls] + [_all(o) for o in inside]
        return Scene(name, objs, masks, "Cornell-style box open to -Y, with a sphere and a torus inside "
                     "(wall border vertices excluded)")
    raise KeyError(name)

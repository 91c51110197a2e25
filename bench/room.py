"""The room: the scene daytime relighting is for (the demo and the benchmark build it).

A 4 m x 5 m x 2.6 m room made as artists make rooms: a separate floor, ceiling and four walls that meet at their
edges, a window opening in the back wall (+Y) through which the sun shines, and furniture resting on the floor (a
table, a cabinet against a wall, a ball), every surface a Principled BSDF (the floor textured with a checker). Light
enters only through the window: the sky, the sun patch on the floor and the light bounced from it.

``build(quick)`` builds it into the current (empty) scene and returns a :class:`Room`. ``DAY``: the time keys of the
demo's day (Sky Texture sun positions, each at a frame); the sun comes from +Y (``sun_rotation`` 0) and sweeps
across the window.

Every mesh has a light-map UV map (``UV_MAP``) as an artist would lay it out by hand: one island per flat side, no
overlaps, islands at one scale per object (a uniform texel density) with ``UV_GAP`` metres between them and around
them (a few texels at the light maps' density): a panel's island is its planar (s, t) layout, a box's six sides lie
in a 3 x 2 grid, the ball has its UV sphere's map.
"""

import math

import numpy as np

import scenes

WIDTH, DEPTH, HEIGHT = 4.0, 5.0, 2.6
WINDOW = (-0.9, 0.9, 0.8, 2.0)            # x from, x to, z from, z to (the back wall's opening)
# (name, frame, sun elevation deg, sun rotation deg, strength): morning to evening, the sun through the window.
TABLE = ((-0.7, -0.3, 0.0), (0.5, 0.5, 0.75))                                 # box corners lo, hi
CABINET = ((WIDTH / 2 - 0.5, -1.5, 0.0), (WIDTH / 2, 0.2, 1.2))              # against the right wall
UV_MAP = "LightMap"
UV_GAP = 0.15              # metres between light-map islands and around them: 4.8 texels at 32 texels per metre
DAY = (("morning", 1, 12.0, -35.0, 1.0), ("noon", 25, 38.0, -8.0, 1.0), ("afternoon", 49, 28.0, 20.0, 1.0),
       ("evening", 73, 9.0, 40.0, 1.0))


class Room:
    """``objects`` (all meshes), ``floor`` (the floor object), ``receivers`` (what the demo bakes: everything)."""

    def __init__(self, objects, floor):
        self.objects = objects
        self.floor = floor

    @property
    def vertex_count(self):
        return sum(len(o.data.vertices) for o in self.objects)


def principled(name, color, roughness=0.6, checker=None):
    """A Principled BSDF material of ``color`` (linear RGB); ``checker`` = (color2, scale) feeds Base Color from
    a Checker Texture of the two colors. Viewport color the same."""
    import bpy
    mat = bpy.data.materials.new(name)
    if bpy.app.version < (5, 0, 0):
        mat.use_nodes = True
    tree = mat.node_tree
    bsdf = tree.nodes["Principled BSDF"]
    bsdf.inputs["Base Color"].default_value = (*color, 1.0)
    bsdf.inputs["Roughness"].default_value = roughness
    if checker is not None:
        color2, scale = checker
        tex = tree.nodes.new('ShaderNodeTexChecker')
        tex.inputs["Color1"].default_value = (*color, 1.0)
        tex.inputs["Color2"].default_value = (*color2, 1.0)
        tex.inputs["Scale"].default_value = scale
        tree.links.new(tex.outputs["Color"], bsdf.inputs["Base Color"])
    mat.diffuse_color = (*color, 1.0)
    return mat


def _object(name, verts, faces, mat, smooth=False, vertex_uv=None):
    """A mesh object; ``vertex_uv`` (V, 2): its light-map UVs per vertex (every corner of a vertex the same)."""
    import bpy
    me = bpy.data.meshes.new(name)
    me.from_pydata(np.asarray(verts, dtype=np.float64).tolist(), [], faces)
    me.polygons.foreach_set("use_smooth", [smooth] * len(me.polygons))
    if vertex_uv is not None:
        corner_vertex = np.empty(len(me.loops), np.int32)
        me.loops.foreach_get("vertex_index", corner_vertex)
        uv = me.uv_layers.new(name=UV_MAP)
        uv.data.foreach_set("uv", np.asarray(vertex_uv, np.float32)[corner_vertex].ravel())
    me.update()
    ob = bpy.data.objects.new(name, me)
    me.materials.append(mat)
    bpy.context.scene.collection.objects.link(ob)
    return ob


def panel(name, origin, u, v, nu, nv, mat, hole=None):
    """A flat quad grid origin + s u + t v (s, t in [0, 1]), nu x nv faces, facing u x v; ``hole`` = (s0, s1, t0,
    t1) leaves out the faces inside that rectangle (a window)."""
    o, u, v = (np.asarray(a, dtype=np.float64) for a in (origin, u, v))
    s = np.linspace(0.0, 1.0, nu + 1)
    t = np.linspace(0.0, 1.0, nv + 1)
    if hole is not None:           # put grid lines exactly on the hole's border
        s = np.unique(np.r_[s, hole[:2]])
        t = np.unique(np.r_[t, hole[2:]])
    S, T = np.meshgrid(s, t, indexing="ij")
    verts = o + S.reshape(-1, 1) * u + T.reshape(-1, 1) * v
    n_t = len(t)
    faces = []
    for i in range(len(s) - 1):
        for j in range(n_t - 1):
            if hole is not None and hole[0] <= 0.5 * (s[i] + s[i + 1]) <= hole[1] \
                    and hole[2] <= 0.5 * (t[j] + t[j + 1]) <= hole[3]:
                continue
            faces.append((i * n_t + j, (i + 1) * n_t + j, (i + 1) * n_t + j + 1, i * n_t + j + 1))
    used = sorted({k for f in faces for k in f})
    remap = {k: i for i, k in enumerate(used)}
    lu, lv = np.linalg.norm(u), np.linalg.norm(v)
    ext = max(lu, lv) + 2 * UV_GAP                 # one island, true to scale, UV_GAP from the map's edges
    st = np.stack([UV_GAP + S.ravel() * lu, UV_GAP + T.ravel() * lv], axis=1) / ext
    return _object(name, verts[used], [tuple(remap[k] for k in f) for f in faces], mat, vertex_uv=st[used])


def box_uv(size):
    """Where each side of a box of ``size`` (dx, dy, dz) goes in its light map: {(axis, sign): (origin (2,), the two
    world axes it spans)} in metres, and the layout's extent. Columns: the sides facing x, y and z; rows: + and -."""
    dx, dy, dz = size
    spans = {0: (1, 2), 1: (0, 2), 2: (0, 1)}           # the axes a side facing x, y or z spans
    widths = [size[spans[a][0]] for a in range(3)]
    height = max(size[spans[a][1]] for a in range(3))
    place, x = {}, UV_GAP
    for a in range(3):
        for row, sign in enumerate((1, -1)):
            place[(a, sign)] = (np.array([x, UV_GAP + row * (height + UV_GAP)]), spans[a])
        x += widths[a] + UV_GAP
    return place, max(x, 2 * height + 3 * UV_GAP)


def _box_uvs(bm, lo, hi):
    """Set the light-map UVs of a box's bmesh (every face on one of its six sides) from :func:`box_uv`."""
    place, ext = box_uv(hi - lo)
    layer = bm.loops.layers.uv.new(UV_MAP)
    bm.normal_update()
    for face in bm.faces:
        n = np.asarray(face.normal)
        a = int(np.argmax(np.abs(n)))
        origin, (i, j) = place[(a, 1 if n[a] > 0 else -1)]
        for loop in face.loops:
            p = np.asarray(loop.vert.co) - lo
            loop[layer].uv = tuple((origin + (p[i], p[j])) / ext)


def box(name, lo, hi, mat, cuts=2):
    """A closed box from corner ``lo`` to ``hi``, each side a cuts x cuts grid, normals outward (one mesh)."""
    import bmesh
    import bpy
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    bm = bmesh.new()
    bmesh.ops.create_cube(bm, size=1.0)
    if cuts > 1:
        bmesh.ops.subdivide_edges(bm, edges=bm.edges[:], cuts=cuts - 1, use_grid_fill=True)
    for vert in bm.verts:
        vert.co = tuple(lo + (np.asarray(vert.co) + 0.5) * (hi - lo))
    _box_uvs(bm, lo, hi)
    me = bpy.data.meshes.new(name)
    bm.to_mesh(me)
    bm.free()
    ob = bpy.data.objects.new(name, me)
    me.materials.append(mat)
    bpy.context.scene.collection.objects.link(ob)
    return ob


def ball(name, radius, centre, mat, segments=24):
    import bmesh
    import bpy
    bm = bmesh.new()
    bm.loops.layers.uv.new(UV_MAP)
    bmesh.ops.create_uvsphere(bm, u_segments=segments, v_segments=segments // 2, radius=radius, calc_uvs=True)
    scenes.sort_faces(bm)           # its faces come in an order that varies from process to process
    me = bpy.data.meshes.new(name)
    bm.to_mesh(me)
    bm.free()
    me.polygons.foreach_set("use_smooth", [True] * len(me.polygons))
    ob = bpy.data.objects.new(name, me)
    ob.location = centre
    me.materials.append(mat)
    bpy.context.scene.collection.objects.link(ob)
    return ob


def build(quick=False):
    """Build the room into the current scene; returns a :class:`Room`."""
    import bpy
    n = 8 if quick else 20          # faces along a wall
    nf = 12 if quick else 32        # faces along the floor (the sun patch)
    w, d, h = WIDTH / 2, DEPTH / 2, HEIGHT
    plaster = principled("Plaster", (0.75, 0.72, 0.68), 0.8)
    blue = principled("Blue paint", (0.15, 0.3, 0.65), 0.7)
    wood = principled("Wood", (0.45, 0.28, 0.15), 0.5)
    floor_mat = principled("Floor tiles", (0.7, 0.7, 0.68), 0.5, checker=((0.25, 0.22, 0.2), 4.0))
    red = principled("Red ball", (0.7, 0.08, 0.05), 0.4)
    x0, x1, z0, z1 = WINDOW
    hole = ((x0 + w) / WIDTH, (x1 + w) / WIDTH, z0 / h, z1 / h)
    objs = [
        panel("Floor", (-w, -d, 0), (WIDTH, 0, 0), (0, DEPTH, 0), nf, nf, floor_mat),
        panel("Ceiling", (-w, -d, h), (0, DEPTH, 0), (WIDTH, 0, 0), n // 2, n // 2, plaster),
        panel("Back wall", (-w, d, 0), (WIDTH, 0, 0), (0, 0, h), n, n // 2, plaster, hole=hole),
        panel("Front wall", (-w, -d, 0), (0, 0, h), (WIDTH, 0, 0), n // 2, n, plaster),
        panel("Left wall", (-w, -d, 0), (0, DEPTH, 0), (0, 0, h), n, n // 2, blue),
        panel("Right wall", (w, -d, 0), (0, 0, h), (0, DEPTH, 0), n // 2, n, plaster),
        box("Table", *TABLE, wood, cuts=3),
        box("Cabinet", *CABINET, wood, cuts=3),
        ball("Ball", 0.3, (-1.1, -1.2, 0.3), red, 12 if quick else 24),
    ]
    bpy.context.view_layer.update()
    return Room(objs, objs[0])


def in_contact(name, points, eps=1e-4):
    """Which world-space ``points`` (N, 3) on object ``name`` lie where surfaces touch and no camera sees: on or
    inside the other piece of furniture's box (the floor under it, the right wall behind the cabinet) or, on the
    furniture, on the room's bounding planes (a box's bottom on the floor, the cabinet's back on the wall)."""
    p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    hidden = np.zeros(len(p), dtype=bool)
    for other, (lo, hi) in (("Table", TABLE), ("Cabinet", CABINET)):
        if other != name:
            hidden |= np.all((p >= np.asarray(lo) - eps) & (p <= np.asarray(hi) + eps), axis=1)
    if name in ("Table", "Cabinet"):
        hidden |= (p[:, 2] <= eps) | (np.abs(p[:, 0]) >= WIDTH / 2 - eps) | (np.abs(p[:, 1]) >= DEPTH / 2 - eps)
    return hidden


def add_camera(scene):
    """A camera in the front-left corner looking at the window wall."""
    import bpy
    cam = bpy.data.objects.new("Camera", bpy.data.cameras.new("Camera"))
    cam.location = (-1.75, -2.4, 1.8)
    cam.rotation_euler = (math.radians(70), 0.0, math.radians(-30))
    cam.data.lens = 18.0
    scene.collection.objects.link(cam)
    scene.camera = cam
    return cam


def sky_world(scene, elevation_deg, rotation_deg, strength=1.0):
    """The scene's world: Blender's physical Sky Texture with the sun at the given position."""
    import bpy
    world = scene.world or bpy.data.worlds.new("Sky")
    if bpy.app.version < (5, 0, 0):
        world.use_nodes = True
    tree = world.node_tree
    sky = tree.nodes.get("Sky Texture") or tree.nodes.new('ShaderNodeTexSky')
    sky.sun_elevation, sky.sun_rotation = math.radians(elevation_deg), math.radians(rotation_deg)
    bg = tree.nodes["Background"]
    bg.inputs["Strength"].default_value = strength
    tree.links.new(sky.outputs["Color"], bg.inputs["Color"])
    scene.world = world
    return world

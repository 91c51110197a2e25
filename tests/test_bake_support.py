"""Shared helpers for the transfer-bake tests (no tests here): scenes, a band-limited world, Cycles reference bakes.

The world is an equirectangular float image of L(w) = 1 + 0.8 z + 0.5 x + 0.35 y + 0.15 (3 z^2 - 1) + 0.25 x y
(times a strength; positive everywhere, min 0.11): it is band-limited to order 3, so order-3 lighting reproduces it
exactly and any difference to Cycles comes from the transfer and from noise, not from SH truncation of the lighting.
It has y and x y terms (the m = -1 and m = -2 coefficients) and no mirror symmetry, so a sign or mirror bug in y or in
the m < 0 coefficients changes the lighting.

Errors are relative RMS (``rel_rms``): sqrt(mean_v |a_v - r_v|^2) / sqrt(mean_v |r_v|^2) over vertices v, |.| the
Euclidean norm over RGB, the same measure as bench/bench_cycles.py and the tables in docs/.
"""

import math

import numpy as np

import harness


def bpy():
    import bpy as _bpy
    return _bpy


def world_radiance(d, strength=1.0):
    d = np.asarray(d, dtype=np.float64)
    x, y, z = d[..., 0], d[..., 1], d[..., 2]
    return strength * (1.0 + 0.8 * z + 0.5 * x + 0.35 * y + 0.15 * (3.0 * z * z - 1.0) + 0.25 * x * y)


def setup_world(scene, strength=1.0, width=256, tint=(1.0, 1.0, 1.0)):
    """A world with the band-limited environment image; converts it to order-3 SH lighting on the scene."""
    b = bpy()
    H, W = width // 2, width
    j = (np.arange(H) + 0.5) / H           # Blender rows: 0 at the bottom
    i = (np.arange(W) + 0.5) / W
    z = np.sin((j - 0.5) * math.pi)[:, None]
    phi = ((0.5 - i) * 2.0 * math.pi)[None, :]
    r = np.sqrt(1.0 - z * z)
    d = np.stack(np.broadcast_arrays(r * np.cos(phi), r * np.sin(phi), z), axis=-1)
    L = world_radiance(d, strength)
    px = np.ones((H, W, 4), dtype=np.float32)
    px[..., :3] = L[..., None] * np.asarray(tint, dtype=np.float32)
    img = b.data.images.new("prt_test_env", W, H, alpha=True, float_buffer=True)
    img.pixels.foreach_set(px.ravel())
    img.pack()
    world = b.data.worlds.new("prt_test_world")
    if b.app.version < (5, 0):
        world.use_nodes = True
    tree = world.node_tree
    tree.nodes.clear()
    out = tree.nodes.new('ShaderNodeOutputWorld')
    bg = tree.nodes.new('ShaderNodeBackground')
    env = tree.nodes.new('ShaderNodeTexEnvironment')
    env.image = img
    env.interpolation = 'Linear'
    tree.links.new(env.outputs["Color"], bg.inputs["Color"])
    tree.links.new(bg.outputs["Background"], out.inputs["Surface"])
    scene.world = world
    harness.addon_module('bake.lighting.world').convert_and_store(scene, 3, force=True)
    return world


def diffuse_material(name, color=(0.8, 0.8, 0.8)):
    b = bpy()
    mat = b.data.materials.new(name)
    if b.app.version < (5, 0) or mat.node_tree is None:
        mat.use_nodes = True
    tree = mat.node_tree
    tree.nodes.clear()
    out = tree.nodes.new('ShaderNodeOutputMaterial')
    bsdf = tree.nodes.new('ShaderNodeBsdfDiffuse')
    bsdf.inputs["Color"].default_value = (*color, 1.0)
    tree.links.new(bsdf.outputs["BSDF"], out.inputs["Surface"])
    mat.diffuse_color = (*color, 1.0)
    return mat


def link(obj, mat=None):
    b = bpy()
    b.context.scene.collection.objects.link(obj)
    if mat is not None:
        obj.data.materials.append(mat)
    return obj


def bmesh_object(name, build, location=(0, 0, 0), mat=None):
    """A smooth-shaded object in the scene whose mesh ``build(bm, bmesh)`` fills."""
    import bmesh
    b = bpy()
    me = b.data.meshes.new(name)
    bm = bmesh.new()
    build(bm, bmesh)
    bm.to_mesh(me)
    bm.free()
    for p in me.polygons:
        p.use_smooth = True
    ob = b.data.objects.new(name, me)
    ob.location = location
    return link(ob, mat)


def uv_sphere(name="Sphere", radius=1.0, location=(0, 0, 0), segments=16, rings=8, mat=None):
    return bmesh_object(name, lambda bm, bmesh: bmesh.ops.create_uvsphere(bm, u_segments=segments, v_segments=rings,
                                                                          radius=radius), location, mat)


def grid(name, size=2.0, cuts=8, location=(0, 0, 0), rotation=(0, 0, 0), mat=None):
    """A square grid in the XY plane (normal +Z before rotation), (cuts+1)^2 vertices."""
    b = bpy()
    n = cuts + 1
    s = np.linspace(-size / 2, size / 2, n)
    X, Y = np.meshgrid(s, s, indexing="ij")
    verts = np.stack([X.ravel(), Y.ravel(), np.zeros(n * n)], axis=1)
    faces = [(i * n + j, (i + 1) * n + j, (i + 1) * n + j + 1, i * n + j + 1) for i in range(cuts) for j in range(cuts)]
    me = b.data.meshes.new(name)
    me.from_pydata(verts.tolist(), [], faces)
    me.update()
    ob = b.data.objects.new(name, me)
    ob.location = location
    ob.rotation_euler = rotation
    return link(ob, mat)


def wall_beside_floor(sky, elevation, azimuth, strength, cuts, wall_material, order=2, floor_cuts=None):
    """A 4 x 4 m white floor (Diffuse BSDF, albedo 0.8) and a wall standing on its -X edge, facing +X, in a Sun lamp's
    light (white, 1 degree) under a constant sky converted at ``order``: (wall, floor)."""
    b = bpy()
    from test_lamps import sun_lamp
    from test_shading import constant_world
    constant_world(b, b.context.scene, sky)
    assert b.ops.prt.world_to_sh(order=order, auto_order=False, split_sun=False) == {'FINISHED'}
    sun_lamp(elevation=elevation, azimuth=azimuth, strength=strength, color=(1.0, 1.0, 1.0), angle=1.0)
    floor = grid("Floor", size=4.0, cuts=floor_cuts or cuts, mat=diffuse_material("white", (0.8, 0.8, 0.8)))
    b.ops.mesh.primitive_grid_add(x_subdivisions=cuts, y_subdivisions=cuts, size=4.0, location=(-2.0, 0.0, 2.0),
                                  rotation=(0.0, np.pi / 2, 0.0))
    wall = b.context.active_object
    wall.name = "Wall"
    wall.data.materials.append(wall_material)
    return wall, floor


def closed_box(name="Box", size=2.0, cuts=3, inward=True):
    """A closed, welded, subdivided cube, normals facing in (or out)."""
    import bmesh
    b = bpy()
    bm = bmesh.new()
    bmesh.ops.create_cube(bm, size=size)
    bmesh.ops.subdivide_edges(bm, edges=bm.edges[:], cuts=cuts, use_grid_fill=True)
    if inward:
        bmesh.ops.reverse_faces(bm, faces=bm.faces[:])
    me = b.data.meshes.new(name)
    bm.to_mesh(me)
    bm.free()
    return link(b.data.objects.new(name, me))


def select_only(objects, active=None):
    b = bpy()
    vl = b.context.view_layer
    for ob in vl.objects:
        ob.select_set(False)
    for ob in objects:
        ob.select_set(True)
    vl.objects.active = active or (objects[0] if objects else None)


def cycles_settings(scene, samples, seed=1, diffuse_bounces=4, no_clamp=False):
    """Cycles on the CPU at ``samples``, no denoising, no adaptive sampling, ``diffuse_bounces`` (and no sample
    clamping with ``no_clamp``): the settings of every Cycles reference bake."""
    scene.render.engine = 'CYCLES'
    c = scene.cycles
    c.device = 'CPU'
    c.samples = int(samples)
    c.use_denoising = False
    if hasattr(c, "use_adaptive_sampling"):
        c.use_adaptive_sampling = False
    c.diffuse_bounces = diffuse_bounces
    c.max_bounces = max(c.max_bounces, diffuse_bounces)
    c.seed = int(seed)
    if no_clamp:
        c.sample_clamp_direct = c.sample_clamp_indirect = 0.0
    return c


def cycles_bake(obj, samples=128, passes=frozenset({'DIRECT'}), diffuse_bounces=4):
    """Cycles Diffuse bake (no Color) of one object's vertices: (V, 3) = (1/pi) int L V cos (+ indirect)."""
    b = bpy()
    cycles_settings(b.context.scene, samples, 1, diffuse_bounces)
    me = obj.data
    prev_sel = [o for o in b.context.view_layer.objects if o.select_get()]
    prev_active = b.context.view_layer.objects.active
    me.color_attributes.new("cycles_ref", 'FLOAT_COLOR', 'POINT')
    me.color_attributes.active_color = me.color_attributes["cycles_ref"]
    try:
        select_only([obj])
        r = b.ops.object.bake(type='DIFFUSE', pass_filter=set(passes), target='VERTEX_COLORS')
        assert r == {'FINISHED'}, r
        buf = np.empty(len(me.vertices) * 4, dtype=np.float32)
        me.color_attributes["cycles_ref"].data.foreach_get("color", buf)
    finally:
        me.color_attributes.remove(me.color_attributes["cycles_ref"])
        select_only(prev_sel, prev_active)
    return buf.reshape(-1, 4)[:, :3].astype(np.float64)


def prt_lighting(obj):
    """Run bpy.ops.prt.apply_lighting on obj and read prt_lighting (V, 3)."""
    b = bpy()
    select_only([obj])
    r = b.ops.prt.apply_lighting()
    assert r == {'FINISHED'}, r
    me = obj.data
    buf = np.empty(len(me.vertices) * 4, dtype=np.float32)
    me.attributes["prt_lighting"].data.foreach_get("color", buf)
    return buf.reshape(-1, 4)[:, :3].astype(np.float64)


def rel_rms(a, ref, mask=None):
    """Relative RMS over the (masked) vertices: sqrt(mean_v |a_v - ref_v|^2) / sqrt(mean_v |ref_v|^2), RGB norms."""
    a, ref = np.asarray(a, dtype=np.float64), np.asarray(ref, dtype=np.float64)
    if mask is not None:
        a, ref = a[mask], ref[mask]
    return float(np.sqrt(np.mean(np.sum((a - ref) ** 2, axis=-1)) / np.mean(np.sum(ref ** 2, axis=-1))))


def state(mesh):
    """Everything a bake writes on a mesh: attribute names, the metadata and the prt_t* values."""
    names = sorted(a.name for a in mesh.attributes)
    meta = mesh.get("prt")
    meta = meta.to_dict() if hasattr(meta, "to_dict") else meta
    vals = {}
    for n in names:
        if n.startswith("prt_"):
            a = mesh.attributes[n]
            buf = np.empty(len(a.data) * 4, dtype=np.float32)
            a.data.foreach_get("color", buf)
            vals[n] = buf.tobytes()
    return names, meta, vals


def unoccluded_transfer(obj, depsgraph, order):
    """What a vertex bake of a smooth object gives where no ray is occluded, from the mesh's own loops: the cosine
    lobe about each vertex normal less, per face corner tilted ``lune.MIN_TILT`` or more from its polygon, the light
    Cycles drops from below the polygon's plane (``bake.transfer.lune.dropped``; the scene's world), averaged over the
    vertex's corners."""
    import sh
    lune = harness.addon_module("bake.transfer.lune")
    arr = harness.addon_module("bake.scene.geometry").object_arrays(obj, depsgraph)
    me = obj.data
    M = np.array(obj.matrix_world, dtype=np.float64)[:3, :3]
    lv = np.array([lp.vertex_index for lp in me.loops])
    face = np.concatenate([[p.index] * p.loop_total for p in me.polygons])
    fn = np.array([p.normal for p in me.polygons], dtype=np.float64) @ np.linalg.inv(M)
    fn = (fn / np.linalg.norm(fn, axis=1)[:, None])[face]
    n = arr.normals[lv]
    tilted = np.einsum("ij,ij->i", n, fn) <= np.cos(lune.MIN_TILT)
    drop = np.zeros((len(lv), order * order))
    mis = harness.addon_module("bake.lighting.world").light_sampled(obj.users_scene[0])
    drop[tilted] = lune.dropped(n[tilted], fn[tilted], order, mis)
    per_vertex = np.zeros((len(arr.normals), order * order))
    np.add.at(per_vertex, lv, drop)
    per_vertex /= np.bincount(lv, minlength=len(arr.normals))[:, None]
    return sh.cosine_lobe(arr.normals, order) / math.pi - per_vertex

"""Light-map UV maps (#34): an object whose UV map was made for textures (stacked, overlapping islands; none at all)
gets a UV map made for its light map ("PRT UV", ``bake.scene.uvmaps``), its own UV maps untouched, the light map within a
few percent of Cycles over the made map; re-bakes reuse the made map while the mesh is unchanged, and an edit makes
a new one."""

import unittest

import numpy as np

import harness
import test_bake_support as sup
import test_robustness_support as R
import test_robustness_support as R_
from test_lamps import box
from test_lightmap import cycles_image_bake, load_spot
from test_shading import constant_sky


def stacked_grid(name="Ground", size=4.0, cuts=8):
    """A ``cuts`` x ``cuts`` quad grid whose every quad's UVs cover the whole 0-1 square (tiled texture islands,
    all stacked on each other)."""
    b = sup.bpy()
    b.ops.mesh.primitive_grid_add(x_subdivisions=cuts, y_subdivisions=cuts, size=size)
    ob = b.context.active_object
    ob.name = name
    me = ob.data
    corners = np.array([(0, 0), (1, 0), (1, 1), (0, 1)], np.float32)
    uv = np.concatenate([corners[:p.loop_total] for p in me.polygons])
    me.uv_layers.active.data.foreach_set("uv", uv.ravel())
    me.materials.append(sup.diffuse_material(name))
    return ob


def mirrored_suzanne(name="Suzanne"):
    """Suzanne, smooth, whose left half's UVs are its right half's (a mirrored model's overlapping halves)."""
    from mathutils.kdtree import KDTree
    b = sup.bpy()
    b.ops.mesh.primitive_monkey_add()
    ob = b.context.active_object
    ob.name = name
    me = ob.data
    uv = me.uv_layers.active.data
    kd = KDTree(len(me.vertices))
    for v in me.vertices:
        kd.insert(v.co, v.index)
    kd.balance()
    right = {}
    for loop in me.loops:
        if me.vertices[loop.vertex_index].co.x >= 0:
            right.setdefault(loop.vertex_index, tuple(uv[loop.index].uv))
    for loop in me.loops:
        co = me.vertices[loop.vertex_index].co
        if co.x < 0:
            _co, mirror, _d = kd.find((-co.x, co.y, co.z))
            uv[loop.index].uv = right.get(mirror, tuple(uv[loop.index].uv))
    for p in me.polygons:
        p.use_smooth = True
    me.materials.append(sup.diffuse_material(name))
    return ob


def open_box(name="Box", size=1.0, thickness=0.1):
    """A box without its top (its own UV map "UVMap": the cube's cross) on z = 0, made solid by a Solidify
    modifier (inward): its rim's UVs have zero area, its inner shell's overlap the outer one."""
    import bmesh
    b = sup.bpy()
    me = b.data.meshes.new(name)
    bm = bmesh.new()
    bm.loops.layers.uv.new("UVMap")
    bmesh.ops.create_cube(bm, size=size, calc_uvs=True)
    bmesh.ops.delete(bm, geom=[f for f in bm.faces if f.normal.z > 0.9], context='FACES')
    bm.to_mesh(me)
    bm.free()
    ob = b.data.objects.new(name, me)
    ob.location = (0.0, 0.0, size / 2)
    ob.modifiers.new("Solidify", 'SOLIDIFY').thickness = thickness
    return sup.link(ob, sup.diffuse_material(name, (0.6, 0.6, 0.6)))


def cycles_bake_evaluated(ob, R, uv_name, samples=256):
    """A Cycles image bake (``cycles_image_bake``) over the UV map ``uv_name`` of ``ob``'s evaluated mesh: Cycles
    bakes only over a UV map of the original mesh, so over a copy of the evaluated mesh (modifiers applied) in its
    place, ``ob`` hidden from the render meanwhile."""
    b = sup.bpy()
    dg = b.context.evaluated_depsgraph_get()
    me = b.data.meshes.new_from_object(ob.evaluated_get(dg), preserve_all_data_layers=True, depsgraph=dg)
    copy = b.data.objects.new(ob.name + " applied", me)
    copy.matrix_world = ob.matrix_world
    b.context.scene.collection.objects.link(copy)
    me.uv_layers.active = me.uv_layers[uv_name]
    ob.hide_render = True
    try:
        return cycles_image_bake(copy, R, samples=samples)
    finally:
        ob.hide_render = False
        b.data.objects.remove(copy)
        b.data.meshes.remove(me)


def spot_surface(name="Spot"):
    """Spot, triangulated (tests/data/spot.obj.gz, public domain: spot-README.txt), smooth, over its texture
    atlas "UVMap" (islands within 0-1 but for a few triangles just past an edge; none overlapping)."""
    ob = load_spot(name, "spot.obj.gz")
    ob.data.materials.clear()
    ob.data.materials.append(sup.diffuse_material(name))
    return ob


def to_udim(ob):
    """Move the islands of ``ob``'s UV map whose centre lies right of u = 0.5 one tile right (UDIM 1002: u in
    1-2), as a map made for UDIM textures lays them out; returns how many islands moved."""
    from bpy_extras import mesh_utils
    me = ob.data
    uv = uv_of(me, "UVMap").reshape(-1, 2)
    moved = 0
    for island in mesh_utils.mesh_linked_uv_islands(me):
        loops = np.concatenate([list(me.polygons[i].loop_indices) for i in island])
        if uv[loops, 0].mean() > 0.5:
            uv[loops, 0] += 1.0
            moved += 1
    me.uv_layers["UVMap"].data.foreach_set("uv", uv.ravel())
    me.update()
    return moved


def island_gap(ob, name):
    """The smallest distance (UV units) between two islands of UV map ``name`` of ``ob``'s evaluated mesh: over
    the corners of one island and the edges of the others (islands: triangles joined by edges whose two corners
    have the same UVs on both sides)."""
    b = sup.bpy()
    dg = b.context.evaluated_depsgraph_get()
    me = ob.evaluated_get(dg).data
    uv = np.empty(2 * len(me.loops), np.float32)
    me.uv_layers[name].data.foreach_get("uv", uv)
    uv = uv.reshape(-1, 2).astype(np.float64)
    me.calc_loop_triangles()
    lt = np.array([t.loops[:] for t in me.loop_triangles])
    vt = np.array([t.vertices[:] for t in me.loop_triangles])
    parent = list(range(len(lt)))

    def find(a):
        while parent[a] != a:
            parent[a] = parent[parent[a]]
            a = parent[a]
        return a
    seen = {}
    for t in range(len(lt)):
        for k in range(3):
            ends = frozenset((int(vt[t, j]), tuple(np.round(uv[lt[t, j]], 6))) for j in (k, (k + 1) % 3))
            if ends in seen:
                parent[find(t)] = find(seen[ends])
            else:
                seen[ends] = t
    island = np.repeat([find(t) for t in range(len(lt))], 3)
    tri = uv[lt]
    a, d = tri.reshape(-1, 2), (np.roll(tri, -1, axis=1) - tri).reshape(-1, 2)
    best = np.inf
    for i in range(0, len(a), 256):
        p = a[i:i + 256, None, :]
        t = np.clip(((p - a) * d).sum(-1) / np.maximum((d * d).sum(-1), 1e-30), 0.0, 1.0)
        dist = np.linalg.norm(p - (a + t[..., None] * d), axis=-1)
        dist[island[i:i + 256, None] == island[None, :]] = np.inf
        best = min(best, float(dist.min()))
    return best


def uv_of(me, name):
    out = np.empty(2 * len(me.loops), np.float32)
    me.uv_layers[name].data.foreach_get("uv", out)
    return out


class LightMapUvs(unittest.TestCase):
    R = 32

    def setUp(self):
        harness.ensure_addon()
        self.b = sup.bpy()
        self.scene = constant_sky(self.b, 1.0)
        self.images = harness.addon_module("bake.store.images")
        self.uvmaps = harness.addon_module("bake.scene.uvmaps")

    def bake(self, objects, **kw):
        sup.select_only(objects)
        args = dict(mode='SHADOWED', order=3, samples=128, target='TEXELS', resolution=self.R)
        args.update(kw)
        result, text = R.reported(self.b.ops.prt.bake_transfer, **args)
        self.assertEqual(result, {'FINISHED'}, text)
        return text

    def against_cycles_over_made(self, ground):
        """(the light map's relative RMS against a Cycles image bake over the made 'PRT UV', the texels Cycles
        covered) of the selected ``ground`` after Apply Lighting."""
        me = ground.data
        self.assertEqual(self.b.ops.prt.apply_lighting(), {'FINISHED'})
        ours = self.images.image_pixels(self.b.data.images["Ground PRT lighting"])[:, :3].astype(np.float64)
        me.uv_layers.active = me.uv_layers["PRT UV"]
        try:
            ref = cycles_image_bake(ground, self.R, samples=128)
        finally:
            me.uv_layers.active = me.uv_layers["UVMap"]
        covered = ref.sum(axis=1) > 0
        return sup.rel_rms(ours[covered], ref[covered]), covered

    def test_uneven_texel_density_gets_a_map_of_its_own(self):
        """A ground whose UV map squeezes its left half into a sliver (u 0-0.02, as a texture atlas shrinks what
        no one looks at: 49x fewer texels per square metre, 7x per metre, no overlap): a made map, whose density is
        even, and its light map within 5% of Cycles over it, the box's shadow falling on both halves."""
        ground = sup.grid("Ground", size=4.0, cuts=8, mat=sup.diffuse_material("Ground"))
        me = ground.data
        me.uv_layers.new(name="UVMap")
        co = np.array([me.vertices[l.vertex_index].co[:2] for l in me.loops]) / 4.0 + 0.5
        u = np.where(co[:, 0] < 0.5, co[:, 0] * 0.04, 0.02 + (co[:, 0] - 0.5) * 1.96)
        me.uv_layers["UVMap"].data.foreach_set("uv", np.stack([u, co[:, 1]], axis=1).astype(np.float32).ravel())
        floating = box("Box", size=1.0)
        floating.location = (0.0, 0.2, 0.9)
        self.b.context.view_layer.update()
        uvm = harness.addon_module("bake.scene.uvmaps")
        dg = self.b.context.evaluated_depsgraph_get()
        own = uvm.density_spread(harness.addon_module("bake.scene.texels").texel_samples(ground, dg, self.R, "UVMap"))
        self.assertGreater(own, 6.5)
        text = self.bake([ground])
        self.assertIn("'Ground': light map over 'PRT UV', a UV map made for it (its UV map 'UVMap' gives a tenth of "
                      "the surface", text)
        dg = self.b.context.evaluated_depsgraph_get()
        made = uvm.density_spread(harness.addon_module("bake.scene.texels").texel_samples(ground, dg, self.R, "PRT UV"))
        self.assertLess(made, 1.5)
        self.assertTrue(self.images.read_meta(me)["uv_reason"].startswith(
            "made for it: its UV map 'UVMap' gives a tenth of the surface 7.0x"), self.images.read_meta(me))
        sup.select_only([ground])
        e, covered = self.against_cycles_over_made(ground)
        print(f"\nuneven density: the own map's spread {own:.1f}x, the made map's {made:.2f}x; light map over 'PRT UV' "
              f"{100 * e:.2f}% against Cycles")
        self.assertLess(e, 0.05)
        me.uv_layers["UVMap"].data.foreach_set("uv", co.astype(np.float32).ravel())     # one density: its own
        self.bake([ground])
        self.assertEqual(self.images.read_meta(me)["uv_map"], "UVMap")
        self.assertEqual(self.images.read_meta(me)["uv_reason"], "its own UV map")

    def test_stacked_islands_get_a_map_of_their_own(self):
        ground = stacked_grid()
        floating = box("Box", size=1.0)
        floating.location.z = 0.9
        own = uv_of(ground.data, "UVMap")
        text = self.bake([ground])
        self.assertIn("'Ground': light map over 'PRT UV', a UV map made for it (its UV map 'UVMap' overlaps in", text)
        self.assertNotIn("covered by overlapping UV triangles", text)
        me = ground.data
        np.testing.assert_array_equal(uv_of(me, "UVMap"), own)
        self.assertEqual(me.uv_layers.active.name, "UVMap")
        self.assertEqual([l.name for l in me.uv_layers if l.active_render], ["UVMap"])
        self.assertEqual(self.images.read_meta(me)["uv_map"], "PRT UV")
        sup.select_only([ground])
        e, covered = self.against_cycles_over_made(ground)
        print(f"\nstacked islands, light map over 'PRT UV' ({int(covered.sum())} covered texels): {100 * e:.2f}% "
              "against Cycles")
        self.assertGreater(int(covered.sum()), 0.4 * self.R ** 2)
        self.assertLess(e, 0.05)

    def test_mirrored_suzanne_without_seams(self):
        """Suzanne with mirrored (overlapping) halves: over its made map, within 10% of Cycles (measured 7.2%, 96 x 96
        texels, order 4; 7.3% at 64 x 64 before islands were spaced for real, ``uvmaps.MARGIN_FACTOR``), and no
        seams: the median jump across the made map's island borders is no larger than the median change one texel
        inside an island (measured 4.7% against 7.0%)."""
        from test_lightmap import bilinear, inward, seam_points
        ob = mirrored_suzanne()
        R = 96
        text = self.bake([ob], order=4, samples=256, resolution=R)
        self.assertIn("'Suzanne': light map over 'PRT UV', a UV map made for it (its UV map 'UVMap' overlaps in", text)
        sup.select_only([ob])
        self.assertEqual(self.b.ops.prt.apply_lighting(), {'FINISHED'})
        ours = self.images.image_pixels(self.b.data.images["Suzanne PRT lighting"])[:, :3].astype(np.float64)
        me = ob.data
        me.uv_layers.active = me.uv_layers["PRT UV"]
        try:
            self.b.context.view_layer.update()
            ref = cycles_image_bake(ob, R, samples=256)
            a, c, ca, cc = seam_points(ob, self.b.context.evaluated_depsgraph_get())
        finally:
            me.uv_layers.active = me.uv_layers["UVMap"]
        covered = ref.sum(axis=1) > 0
        e = sup.rel_rms(ours[covered], ref[covered])
        la, lc = bilinear(ours, R, a)[:, 0], bilinear(ours, R, c)[:, 0]
        seam = np.median(np.abs(la - lc) / (0.5 * (la + lc)))
        ia, ic = bilinear(ours, R, inward(a, ca, 1.0 / R))[:, 0], bilinear(ours, R, inward(c, cc, 1.0 / R))[:, 0]
        step = np.median(np.concatenate([np.abs(la - ia) / la, np.abs(lc - ic) / lc]))
        print(f"\nmirrored Suzanne over 'PRT UV': {100 * e:.2f}% against Cycles; across its {len(a)} seam points "
              f"{100 * seam:.1f}% (median), one texel inside {100 * step:.1f}%")
        self.assertGreater(len(a), 100)
        self.assertLess(e, 0.10)
        self.assertLessEqual(seam, step)

    def test_made_map_reused_until_the_mesh_changes(self):
        ground = stacked_grid()
        calls = []
        real = self.uvmaps._unwrap

        def counted(*args):
            calls.append(1)
            return real(*args)
        self.uvmaps._unwrap = counted
        try:
            self.bake([ground], samples=16)
            first = uv_of(ground.data, "PRT UV")
            self.bake([ground], samples=16)
            self.assertEqual(len(calls), 1, "a re-bake of the unchanged mesh reuses its map")
            np.testing.assert_array_equal(uv_of(ground.data, "PRT UV"), first)
            ground.data.vertices[0].co.z += 0.2                  # an edit: the map is made again
            ground.data.update()
            self.bake([ground], samples=16)
            self.assertEqual(len(calls), 2)
        finally:
            self.uvmaps._unwrap = real

    def test_broken_unwrap_nan_or_collapsed(self):
        """NaN coordinates, or every face collapsed to a point (zero area, no modifiers): cured by a made map."""
        ground = stacked_grid()
        uv = uv_of(ground.data, "UVMap")
        for bad, words in ((np.nan, "has NaN or infinite coordinates"), (0.5, "has zero-area faces")):
            with self.subTest(bad=bad):
                ground.data.uv_layers["UVMap"].data.foreach_set("uv", np.full_like(uv, bad))
                ground.data.update()
                text = self.bake([ground], samples=16)
                self.assertIn(f"a UV map made for it (its UV map 'UVMap' {words}", text)

    def test_only_its_own_mesh_unwrapped(self):
        """Was a bug (uvmaps._unwrap): making the map of an object that is not the active one put the active mesh
        into Edit Mode too, and Smart UV Project gave it a UV map "UVMap". The selection and active come back."""
        a, c = box("A", size=1.0), box("C", size=1.0)
        c.location.x = 3.0
        sup.select_only([a, c], active=c)
        self.assertEqual(self.uvmaps.ensure(a, self.R), "PRT UV")
        self.assertEqual([l.name for l in a.data.uv_layers], ["PRT UV"])
        self.assertEqual([l.name for l in c.data.uv_layers], [])
        self.assertIs(self.b.context.view_layer.objects.active, c)
        self.assertEqual([o.name for o in self.b.context.view_layer.objects if o.select_get()], ["A", "C"])

    def test_object_without_a_uv_map(self):
        ob = box("Box", size=1.0)
        self.assertEqual(len(ob.data.uv_layers), 0)
        text = self.bake([ob], samples=16)
        self.assertIn("'Box': light map over 'PRT UV', a UV map made for it (it has no UV map", text)
        self.assertEqual([l.name for l in ob.data.uv_layers], ["PRT UV"])
        self.assertEqual(self.images.read_meta(ob.data)["texels"] > 0.3 * self.R ** 2, True)


class _WorldCase(unittest.TestCase):
    """A fresh scene in the suite's band-limited world (``sup.setup_world``)."""

    def setUp(self):
        harness.ensure_addon()
        self.b = sup.bpy()
        self.scene = harness.reset()
        sup.setup_world(self.scene)
        self.images = harness.addon_module("bake.store.images")
        self.texels = harness.addon_module("bake.scene.texels")


class MadeAfterModifiers(_WorldCase):
    """Modifiers that add faces (#34): the light map's UV map is made on the evaluated mesh by the Geometry Nodes
    modifier 'PRT UV' (``bake.scene.uvnodes``)."""
    R = 48

    def test_solidified_open_box(self):
        """An open box with a Solidify modifier on a ground, in the band-limited world (order 3), Target Auto: a
        light map over the evaluated 'PRT UV', no overlap, within 5% of a Cycles image bake over the same map, and
        on its inner floor (a planar receiver the walls shadow) within 1.2x of the order-3 SH floor's error."""
        from test_lightmap import floor_at, plane_with_uv
        import time
        ground = plane_with_uv("Ground", size=4.0)
        ground.data.materials.append(sup.diffuse_material("Ground"))
        ob = open_box()
        own = uv_of(ob.data, "UVMap")
        R = self.R
        sup.select_only([ob])
        t0 = time.time()
        result, text = R_.reported(self.b.ops.prt.bake_transfer, mode='SHADOWED', order=3, samples=1024,
                                   target='AUTO', resolution=R, adaptive=False)
        took = time.time() - t0
        self.assertEqual(result, {'FINISHED'}, text)
        print(text)
        self.assertIn("'Box': light map over 'PRT UV', a UV map made for it (its UV map 'UVMap' has zero-area faces; "
                      "made after its modifiers by the Geometry Nodes modifier 'PRT UV'", text)
        self.assertNotIn("overlapping UV triangles", text)
        me = ob.data
        np.testing.assert_array_equal(uv_of(me, "UVMap"), own)
        self.assertEqual([l.name for l in me.uv_layers], ["UVMap"])
        self.assertEqual([l.name for l in me.uv_layers if l.active_render], ["UVMap"])
        self.assertEqual([m.type for m in ob.modifiers], ['SOLIDIFY', 'NODES'])
        self.assertEqual(self.images.read_meta(me)["uv_map"], "PRT UV")
        sup.select_only([ob])
        self.assertEqual(self.b.ops.prt.apply_lighting(), {'FINISHED'})
        ours = self.images.image_pixels(self.b.data.images["Box PRT lighting"])[:, :3].astype(np.float64)
        ref = cycles_bake_evaluated(ob, R, "PRT UV")
        covered = ref.sum(axis=1) > 0
        e = sup.rel_rms(ours[covered], ref[covered])
        dg = self.b.context.evaluated_depsgraph_get()
        ts = self.texels.texel_samples(ob, dg, R, "PRT UV")
        inner = ~ts.border & (ts.normals[:, 2] > 0.99) & (ts.positions[:, 2] > 0.05) & (ts.positions[:, 2] < 0.5)
        L = harness.addon_module('bake.lighting.lighting').scene_lighting(self.scene)
        floor = floor_at(ts.positions[inner], ob, 3, L, lift=1e-4)
        t = ts.texels[inner]
        e_in, f_in = sup.rel_rms(ours[t], ref[t]), sup.rel_rms(floor, ref[t])
        print(f"\nsolidified open box over the evaluated 'PRT UV' ({int(covered.sum())} covered texels of {R}x{R}, "
              f"bake {took:.1f} s): {100 * e:.2f}% against Cycles; inner floor ({int(inner.sum())} texels) "
              f"{100 * e_in:.2f}%, its order-3 SH floor {100 * f_in:.2f}%")
        self.assertGreater(int(covered.sum()), 0.3 * R * R)
        self.assertGreater(int(inner.sum()), 30)
        self.assertLess(e, 0.05)
        self.assertLessEqual(e_in, 1.2 * f_in)


    def test_shaded_rebaked_and_cleared(self):
        """Set Up Shading reads the evaluated 'PRT UV' (a Cycles Emit bake of the PRT material equals albedo x
        lighting at the texel centres); a re-bake reuses the modifier and its node group; Clear Transfer removes
        them, the object's own UV maps as they were."""
        from test_lightmap import cycles_emit_bake
        ob = open_box()
        R = 32
        sup.select_only([ob])
        args = dict(mode='SHADOWED', order=3, samples=64, target='TEXELS', resolution=R)
        self.assertEqual(self.b.ops.prt.bake_transfer(**args), {'FINISHED'})
        group = ob.modifiers[-1].node_group
        helper = self.b.data.objects["PRT UV Box"]
        self.assertEqual(len(self.b.context.scene.objects), 1)           # the helper is in no scene
        self.assertEqual(self.b.ops.prt.bake_transfer(**args), {'FINISHED'})
        self.assertIs(self.b.data.objects["PRT UV Box"], helper)
        stale = harness.addon_module("bake.shading.stale")
        self.assertEqual(stale.stale_reasons(self.scene, ob, self.images.read_meta(ob.data)), [])
        made = helper.data["prt_uv"]["hash"]
        ob.data.vertices[0].co.z += 0.05                     # an edit: out of date, and the next bake a new map
        ob.data.update()
        self.b.context.view_layer.update()
        self.assertIn("deformed", stale.stale_reasons(self.scene, ob, self.images.read_meta(ob.data)))
        self.assertEqual(self.b.ops.prt.bake_transfer(**args), {'FINISHED'})
        self.assertNotEqual(helper.data["prt_uv"]["hash"], made)
        self.assertEqual([m.type for m in ob.modifiers], ['SOLIDIFY', 'NODES'])
        self.assertIs(ob.modifiers[-1].node_group, group)
        self.assertEqual(len([g for g in self.b.data.node_groups if g.name.startswith("PRT UV")]), 1)
        self.assertEqual(self.b.ops.prt.apply_lighting(), {'FINISHED'})
        lit = self.images.image_pixels(self.b.data.images["Box PRT lighting"])[:, :3].astype(np.float64)
        self.assertEqual(self.b.ops.prt.setup_shading(), {'FINISHED'})
        dg = self.b.context.evaluated_depsgraph_get()
        inside = self.texels.texel_samples(ob, dg, R, "PRT UV")
        inside = inside.texels[~inside.border]
        # Cycles bakes over a UV map of the original mesh only: a placeholder of the name, which the modifier's
        # output replaces in the evaluated mesh (so the bake, like the material, reads the evaluated map).
        me = ob.data
        me.uv_layers.new(name="PRT UV", do_init=False)
        me.uv_layers.active = me.uv_layers["PRT UV"]
        try:
            emit = cycles_emit_bake(ob, R)
        finally:
            me.uv_layers.remove(me.uv_layers["PRT UV"])
            me.uv_layers.active = me.uv_layers["UVMap"]
        rel = np.abs(emit - 0.6 * lit) / np.maximum(0.6 * lit, 1e-3)
        flipped = np.abs(emit - 0.6 * lit.reshape(R, R, 3)[::-1].reshape(-1, 3)) / np.maximum(0.6 * lit, 1e-3)
        # Cycles' samples spread over each texel, and the lookup near an island border reads across it: compare
        # the texels whose 8 neighbours have their centres inside triangles too.
        deep = np.zeros((R, R), bool)
        deep.ravel()[inside] = True
        deep = np.logical_and.reduce([np.roll(np.roll(deep, dy, 0), dx, 1) for dy in (-1, 0, 1) for dx in (-1, 0, 1)])
        deep = np.flatnonzero(deep)
        print(f"\nshaded over the evaluated 'PRT UV': {len(deep)} texels inside its islands, median "
              f"{100 * np.median(rel[deep]):.3f}%, 90th percentile {100 * np.percentile(rel[deep], 90):.2f}% "
              f"(the image flipped: median {100 * np.median(flipped[deep]):.1f}%)")
        self.assertGreater(len(deep), 50)
        self.assertLess(float(np.median(rel[deep])), 2e-3)
        self.assertGreater(float(np.median(flipped[deep])), 0.05)
        self.assertEqual(self.b.ops.prt.remove_shading(), {'FINISHED'})
        self.assertEqual(self.b.ops.prt.clear_transfer(), {'FINISHED'})
        self.assertEqual([m.type for m in ob.modifiers], ['SOLIDIFY'])
        self.assertIsNone(self.b.data.node_groups.get("PRT UV"))
        self.assertEqual([d.name for d in (*self.b.data.objects, *self.b.data.meshes) if d.name.startswith("PRT UV")],
                         [])
        self.assertEqual([(l.name, l.active, l.active_render) for l in me.uv_layers], [("UVMap", True, True)])


def half_suzanne(name="Suzanne"):
    """Suzanne's right half (x >= 0, smooth, its own UV map) with a Mirror modifier (X, merged): after it, the
    two halves' UVs lie on each other."""
    import bmesh
    b = sup.bpy()
    b.ops.mesh.primitive_monkey_add()
    ob = b.context.active_object
    ob.name = name
    bm = bmesh.new()
    bm.from_mesh(ob.data)
    bmesh.ops.delete(bm, geom=[v for v in bm.verts if v.co.x < -1e-6], context='VERTS')
    bm.to_mesh(ob.data)
    bm.free()
    for p in ob.data.polygons:
        p.use_smooth = True
    ob.modifiers.new("Mirror", 'MIRROR').use_clip = True
    ob.location.z = 1.0
    ob.data.materials.append(sup.diffuse_material(name))
    return ob


def realized_copies_group():
    """A Geometry Nodes group that realizes two instances of its input, 1.6 m apart along z (their UVs stacked)."""
    b = sup.bpy()
    g = b.data.node_groups.new("Two copies", 'GeometryNodeTree')
    g.interface.new_socket("Geometry", in_out='INPUT', socket_type='NodeSocketGeometry')
    g.interface.new_socket("Geometry", in_out='OUTPUT', socket_type='NodeSocketGeometry')
    N, L = g.nodes, g.links
    gi, go = N.new('NodeGroupInput'), N.new('NodeGroupOutput')
    line = N.new('GeometryNodeMeshLine')
    line.inputs["Count"].default_value = 2
    line.inputs["Offset"].default_value = (0.0, 0.0, 1.6)
    inst = N.new('GeometryNodeInstanceOnPoints')
    L.new(line.outputs[0], inst.inputs["Points"])
    L.new(gi.outputs[0], inst.inputs["Instance"])
    real = N.new('GeometryNodeRealizeInstances')
    L.new(inst.outputs[0], real.inputs[0])
    L.new(real.outputs[0], go.inputs[0])
    return g


class MadeAfterCopies(unittest.TestCase):
    """Mirror's and Array's copies and realized Geometry Nodes instances (overlapping the faces they copy in UV): a
    light map over the evaluated 'PRT UV', within 9% of Cycles over it (128 x 128, order 3, the band-limited world:
    measured 6.5-7.9%, realized instances the highest on 4.2.23). The unwrap folds a chart of Suzanne a little: 2
    of 3,500 texels on overlapping triangles (warned)."""

    def test_mirror_and_array(self):
        harness.ensure_addon()
        b = sup.bpy()
        images = harness.addon_module("bake.store.images")
        R = 128
        for kind in ('MIRROR', 'ARRAY', 'INSTANCES'):
            with self.subTest(kind=kind):
                scene = harness.reset()
                sup.setup_world(scene)
                ob = half_suzanne()
                if kind == 'ARRAY':
                    ob.modifiers.new("Array", 'ARRAY').relative_offset_displace = (0.0, 0.0, 1.2)
                elif kind == 'INSTANCES':
                    ob.modifiers.new("Two copies", 'NODES').node_group = realized_copies_group()
                b.context.view_layer.update()
                sup.select_only([ob])
                result, text = R_.reported(b.ops.prt.bake_transfer, mode='SHADOWED', order=3, samples=256,
                                           target='TEXELS', resolution=R)
                self.assertEqual(result, {'FINISHED'}, text)
                self.assertIn("'Suzanne': light map over 'PRT UV', a UV map made for it (its UV map 'UVMap' overlaps "
                              "in", text)
                self.assertIn("made after its modifiers by the Geometry Nodes modifier 'PRT UV'", text)
                ts = harness.addon_module("bake.scene.texels").texel_samples(ob, b.context.evaluated_depsgraph_get(), R,
                                                                       "PRT UV")
                self.assertLessEqual(ts.overlaps, 0.001 * len(ts))      # the unwrap folds a chart a little
                sup.select_only([ob])
                self.assertEqual(b.ops.prt.apply_lighting(), {'FINISHED'})
                ours = images.image_pixels(b.data.images["Suzanne PRT lighting"])[:, :3].astype(np.float64)
                ref = cycles_bake_evaluated(ob, R, "PRT UV")
                covered = ref.sum(axis=1) > 0
                e = sup.rel_rms(ours[covered], ref[covered])
                print(f"\n{kind.title()} Suzanne over the evaluated 'PRT UV' ({int(covered.sum())} texels of {R}x{R}, "
                      f"{ts.overlaps} on overlapping triangles): {100 * e:.2f}% against Cycles")
                self.assertGreater(int(covered.sum()), 0.1 * R * R)
                self.assertLess(e, 0.09)


class SpotAgainstTheFloor(_WorldCase):
    """Spot over its texture atlas, and over a UDIM-style map (islands in 0-1 and 1-2, so a made map): light maps
    against Cycles within 1.2x of the SH floor of their order (band-limited world, order-3 lighting; orders 2 and
    3), no overlap warning."""
    R = 64

    def against_the_floor(self, ob, uv_name, what):
        """Bake ``ob`` at orders 2 and 3 and compare with Cycles over ``uv_name`` and the floor at every third
        texel inside an island; returns the bake reports."""
        from test_lightmap import cycles_image_bake, floor_at
        import time
        R, me = self.R, ob.data
        L = harness.addon_module('bake.lighting.lighting').scene_lighting(self.scene)
        texts, errs = [], {}
        for order in (2, 3):
            sup.select_only([ob])
            t0 = time.time()
            result, text = R_.reported(self.b.ops.prt.bake_transfer, mode='SHADOWED', order=order, samples=1024,
                                       target='TEXELS', resolution=R, adaptive=False)
            took = time.time() - t0
            self.assertEqual(result, {'FINISHED'}, text)
            texts.append(text)
            sup.select_only([ob])
            self.assertEqual(self.b.ops.prt.apply_lighting(), {'FINISHED'})
            ours = self.images.image_pixels(self.b.data.images[f"{ob.name} PRT lighting"])[:, :3]
            errs[order] = [ours.astype(np.float64), took]
        active = me.uv_layers.active.name
        me.uv_layers.active = me.uv_layers[uv_name]
        try:
            ref = cycles_image_bake(ob, R, samples=256)
        finally:
            me.uv_layers.active = me.uv_layers[active]
        ts = self.texels.texel_samples(ob, self.b.context.evaluated_depsgraph_get(), R, uv_name)
        pick = np.flatnonzero(~ts.border & ts.valid & (ref[ts.texels].sum(axis=1) > 0))
        pick = pick[::3] if len(pick) > 900 else pick
        t = ts.texels[pick]
        line = []
        for order, (ours, took) in errs.items():
            floor = floor_at(ts.positions[pick], ob, order, L, rays=1024, lift=2e-4, normals=ts.normals[pick])
            e, f = sup.rel_rms(ours[t], ref[t]), sup.rel_rms(floor, ref[t])
            errs[order] = (e, f)
            line.append(f"order {order}: {100 * e:.2f}% against Cycles, SH floor {100 * f:.2f}% ({took:.1f} s)")
        print(f"\n{what} ({len(t)} texels of {len(ts)} at {R}x{R}): " + "; ".join(line))
        self.assertGreater(len(t), 100)
        for order, (e, f) in errs.items():
            self.assertLessEqual(e, 1.2 * f, f"order {order}")
        return texts

    def test_texture_atlas(self):
        ob = spot_surface()
        for text in self.against_the_floor(ob, "UVMap", "Spot over its texture atlas"):
            self.assertIn("UV map 'UVMap'", text)
            self.assertNotIn("a UV map made for it", text)
            self.assertNotIn("overlapping UV triangles", text)

    def test_udim_tiles(self):
        ob = spot_surface()
        self.assertGreater(to_udim(ob), 3)
        own = uv_of(ob.data, "UVMap")
        for text in self.against_the_floor(ob, "PRT UV", "Spot over a map made for its UDIM-style map"):
            self.assertIn("'Spot': light map over 'PRT UV', a UV map made for it (its UV map 'UVMap' lies outside "
                          "the 0-1 square; made on its mesh", text)
            self.assertNotIn("overlapping UV triangles", text)
        np.testing.assert_array_equal(uv_of(ob.data, "UVMap"), own)
        self.assertEqual([l.name for l in ob.data.uv_layers if l.active_render], ["UVMap"])


class IslandGaps(unittest.TestCase):
    """Islands of a made map lie at least 2 texels apart (``uvmaps.PADDING_TEXELS`` 3 asked): each island's ring of
    clamped border texels (``texels.BILINEAR_REACH``, 1 texel) is its own, so lookups near an island's edge never
    read another island's surface. Blender's packers scale the margin they are given (on the box the gap came out
    0.48-0.52 of it), which ``uvmaps.MARGIN_FACTOR`` makes up for."""

    def test_box_faces_apart(self):
        harness.ensure_addon()
        b = sup.bpy()
        uvmaps = harness.addon_module("bake.scene.uvmaps")
        for solid in (False, True):
            for R in (64, 512):
                with self.subTest(solid=solid, R=R):
                    constant_sky(b, 1.0)
                    ob = open_box() if solid else box("Box", size=1.0)
                    self.assertEqual(uvmaps.ensure(ob, R), "PRT UV")
                    b.context.view_layer.update()
                    gap = island_gap(ob, "PRT UV") * R
                    print(f"\n{'solidified open box (made after its modifiers)' if solid else 'box'} at {R}: "
                          f"islands {gap:.2f} texels apart")
                    self.assertGreaterEqual(gap, 2.0)


class MadeMapRefusals(unittest.TestCase):
    def test_unwrap_failure_is_a_clear_error(self):
        """Blender refusing the unwrap (here: injected) is a TexelError naming the object, nothing half made."""
        harness.ensure_addon()
        b = sup.bpy()
        constant_sky(b, 1.0)
        uvmaps, texels = harness.addon_module("bake.scene.uvmaps"), harness.addon_module("bake.scene.texels")
        ob = stacked_grid()
        real = uvmaps._unwrap

        def refused(obj, _padding):
            obj.data.uv_layers.new(name=uvmaps.NAME)          # as far as the real one gets before Edit Mode
            raise RuntimeError("Operator bpy.ops.object.mode_set.poll() failed, context is incorrect")
        uvmaps._unwrap = refused
        try:
            with self.assertRaises(texels.TexelError) as cm:
                uvmaps.ensure(ob, 32)
        finally:
            uvmaps._unwrap = real
        self.assertIn("Could not make a UV map for the light map of 'Ground'", str(cm.exception))
        self.assertNotIn(uvmaps.KEY, ob.data)
        self.assertEqual([l.name for l in ob.data.uv_layers], ["UVMap"])


if __name__ == "__main__":
    unittest.main()

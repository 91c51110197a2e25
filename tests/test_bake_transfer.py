"""Transfer baking without Cycles: storage layout, metadata, refusals, atomicity, invariances, operators."""

import unittest

import numpy as np

import harness
import test_bake_support as sup


class BakeCase(unittest.TestCase):
    @classmethod
    def setUpClass(cls):
        harness.ensure_addon()
        import bpy
        cls.bpy = bpy
        cls.T = harness.addon_module('bake.transfer.engine')
        cls.VS = harness.addon_module('bake.store.vertex_store')
        cls.sh = harness.addon_module('sh')

    def bake_op(self, objects, **kw):
        sup.select_only(objects)
        return self.bpy.ops.prt.bake_transfer(**kw)

    def settings(self, **kw):
        return self.T.BakeSettings(**kw)


class TestLayout(BakeCase):
    def test_eevee_table(self):
        VS = self.VS
        expect = {(1, 1): 1, (3, 1): 3, (4, 1): 4, (7, 1): 13, (8, 1): 16, (3, 3): 7, (4, 3): 12, (5, 3): 19}
        for (n, c), k in expect.items():
            with self.subTest(order=n, channels=c):
                self.assertEqual(VS.eevee_attribute_count(n, c), k)
        self.assertTrue(VS.eevee_fits(7, 1))
        self.assertFalse(VS.eevee_fits(8, 1))
        self.assertTrue(VS.eevee_fits(4, 3))
        self.assertFalse(VS.eevee_fits(5, 3))

    def test_storage_and_metadata(self):
        harness.reset()
        sphere = sup.uv_sphere(segments=8, rings=4)
        for mode, order, ch in (('UNSHADOWED', 3, 1), ('SHADOWED', 4, 1), ('INTERREFLECTED', 2, 3)):
            with self.subTest(mode=mode):
                self.assertEqual(self.bake_op([sphere], mode=mode, order=order, samples=16, bounces=1),
                                 {'FINISHED'})
                me = sphere.data
                meta = me["prt"].to_dict()
                k = ch * order * order
                count = -(-k // 4)
                for key in ("order", "mode", "samples", "bounces", "channels", "count", "layout", "rays", "seconds",
                            "version", "vertex_count"):
                    self.assertIn(key, meta)
                self.assertEqual((meta["order"], meta["mode"], meta["channels"], meta["count"], meta["layout"],
                                  meta["vertex_count"]), (order, mode, ch, count, "flat4-v1", len(me.vertices)))
                names = sorted(a.name for a in me.attributes if a.name.startswith("prt_t"))
                self.assertEqual(names, sorted(f"prt_t{j}" for j in range(count)))
                for n in names:
                    a = me.attributes[n]
                    self.assertEqual((a.domain, a.data_type), ('POINT', 'FLOAT_COLOR'))
                flat, _ = self.VS.read_transfer(me)
                self.assertEqual(flat.shape, (len(me.vertices), k))
                # zero padding of the last attribute
                last = np.empty(len(me.vertices) * 4, np.float32)
                me.attributes[f"prt_t{count - 1}"].data.foreach_get("color", last)
                pad = 4 * count - k
                if pad:
                    self.assertTrue(np.all(last.reshape(-1, 4)[:, 4 - pad:] == 0))
        # RGB transfer of an isolated object is channel-major and identical across channels (no bounce hits).
        flat, _ = self.VS.read_transfer(sphere.data)
        rgb = flat.reshape(-1, 3, 4)
        np.testing.assert_allclose(rgb[:, 0], rgb[:, 1])
        np.testing.assert_allclose(rgb[:, 0], rgb[:, 2])

    def test_unshadowed_is_cosine_lobe(self):
        harness.reset()
        sphere = sup.uv_sphere(segments=8, rings=4, location=(3, 1, 2))
        sphere.scale = (1, 2, 0.5)          # non-uniform: normals need the inverse transpose
        self.bake_op([sphere], mode='UNSHADOWED', order=5)
        flat, _ = self.VS.read_transfer(sphere.data)
        M = np.array(sphere.matrix_world)[:3, :3]
        n = np.array([v.normal for v in sphere.data.vertices]) @ np.linalg.inv(M)
        np.testing.assert_allclose(flat, self.sh.cosine_lobe(n, 5) / np.pi, atol=2e-6)

    def test_fast_directions_match_sh(self):
        rng = np.random.default_rng(3)
        nrm = rng.normal(size=(50, 3))
        nrm[0] = (0, 0, -1)
        nrm[1] = (0, 0, 1)
        a = self.T.hemisphere_directions(nrm, 64, [1, 2, 3])
        b = self.sh.hemisphere_directions(nrm, 64, np.random.default_rng([1, 2, 3]))
        self.assertEqual(a.dtype, np.float32)
        np.testing.assert_allclose(a, b, atol=2e-5)       # the same directions, in single precision
        nrm_u = nrm / np.linalg.norm(nrm, axis=1, keepdims=True)
        np.testing.assert_allclose(np.linalg.norm(a, axis=-1), 1.0, atol=1e-6)
        self.assertTrue(np.all(np.einsum("vk,vsk->vs", nrm_u, a) >= -1e-6), "all in the hemisphere")


class TestCast(BakeCase):
    def test_cast_matches_single_ray_casts(self):
        """cast() over (3, V, S) component-major directions = one ray_cast per ray, in vertex-major order: hits,
        misses, a hit at distance 0 (origin on the surface), unnormalized directions, both result kinds."""
        from mathutils.bvhtree import BVHTree
        bvh = BVHTree.FromPolygons([(-1, -1, 2), (1, -1, 2), (1, 1, 2), (-1, 1, 2),
                                    (-1, -1, 0), (1, -1, 0), (1, 1, 0), (-1, 1, 0)], [(0, 1, 2, 3), (4, 5, 6, 7)])
        origins = np.array([[0.0, 0.0, 1.0], [0.5, 0.5, 0.0], [5.0, 5.0, 1.0]])
        rng = np.random.default_rng(4)
        dirs = rng.normal(size=(3, 3, 16)).astype(np.float32)
        dirs[:, :, 0] = np.array([0, 0, 1], np.float32)[:, None]          # straight up: the top face / none
        dirs[:, :, 1] = np.array([0, 0, -3], np.float32)[:, None]         # down, not unit length
        rays = harness.addon_module('bake.transfer.raycast')
        tri, dist = rays.cast(bvh.ray_cast, origins, dirs, need_distance=True)
        vis, none = rays.cast(bvh.ray_cast, origins, dirs)
        self.assertIsNone(none)
        ref_i, ref_d = [], []
        for v in range(3):
            for k in range(16):
                _loc, _nrm, i, d = bvh.ray_cast(origins[v].tolist(), dirs[:, v, k].tolist())
                ref_i.append(-1 if i is None else i)
                ref_d.append(np.nan if d is None else d)
        np.testing.assert_array_equal(tri, ref_i)
        np.testing.assert_allclose(dist, ref_d, rtol=1e-6)
        np.testing.assert_array_equal(vis, np.where(np.array(ref_i) >= 0, 0, -1))
        self.assertEqual(ref_i[0], 0)                 # (0, 0, 1) up hits the top face at 1
        self.assertEqual(ref_d[17], 0.0)              # origin on the bottom face, straight down: distance 0, a hit
        self.assertEqual(vis[17], 0)
        self.assertTrue(np.all(vis[32:] == -1))       # outside the quads: all miss


    def test_chunking_changes_nothing(self):
        """Per-vertex ray scrambles are a hash of the vertex, not drawn per chunk: a bake in steps of 10 vertices
        equals the one-step bake, fixed and adaptive, and interreflected with Denoise (bounce 0 and the bounces)."""
        sphere = sup.uv_sphere(location=(0, 0, 1.0), segments=32, rings=16)
        ground = sup.grid("Ground", size=4.0, cuts=8)
        self.assertGreater(len(sphere.data.vertices), 256)
        for adaptive, mode, denoise in ((False, 'SHADOWED', False), (True, 'SHADOWED', False),
                                        (True, 'INTERREFLECTED', True)):
            with self.subTest(adaptive=adaptive, mode=mode, denoise=denoise):
                big, small = (self.T.bake(self.bpy.context, [sphere, ground],
                                          self.settings(order=3, samples=64, adaptive=adaptive, tolerance=0.0,
                                                        chunk_rays=c, mode=mode, denoise=denoise), write=False)
                              for c in (1 << 16, 640))
                self.bpy.context.view_layer.update()
                self.assertGreater(big.rays, 0)
                self.assertEqual(big.rays, small.rays)
                for a, b in zip(big.objects, small.objects):
                    np.testing.assert_array_equal(a.transfer, b.transfer)


class TestShadowing(BakeCase):
    def test_closed_box_interior_is_dark(self):
        harness.reset()
        box = sup.closed_box(size=2.0, cuts=2, inward=True)
        ball = sup.uv_sphere(radius=0.4, segments=8, rings=4)
        self.bake_op([box, ball], mode='SHADOWED', order=3, samples=64)
        for ob in (box, ball):
            with self.subTest(ob=ob.name):
                flat, _ = self.VS.read_transfer(ob.data)
                # 0.282 is the DC term of an unoccluded vertex; inside, only the QMC error of the control variate
                # (the flat box's edge and corner vertices split their 64 rays over the normals of 2-3 faces).
                self.assertLess(np.abs(flat[:, 0]).max(), 0.01)
                self.assertLess(np.abs(flat).mean(), 0.005)

    def test_isolated_sphere_shadowed_equals_unshadowed(self):
        harness.reset()
        sphere = sup.uv_sphere(segments=12, rings=6)
        self.bake_op([sphere], mode='UNSHADOWED', order=3)
        ref, _ = self.VS.read_transfer(sphere.data)
        self.bake_op([sphere], mode='SHADOWED', order=3, samples=32)
        got, meta = self.VS.read_transfer(sphere.data)
        # Convex: no ray hits, the analytic part is exact: Unshadowed's cosine lobe less what Cycles drops from below
        # the faces of the low-poly sphere's tilted smooth normals (bake.transfer.lune; Unshadowed keeps it).
        import bpy
        expected = sup.unoccluded_transfer(sphere, bpy.context.evaluated_depsgraph_get(), 3)
        self.assertGreater(np.abs(ref - expected).max(), 1e-3)
        np.testing.assert_allclose(got, expected, atol=1e-6)
        self.assertEqual(meta["rays"], 32 * len(sphere.data.vertices))

    def test_object_resting_on_the_ground(self):
        """A sphere touching the ground: the contact vertex must not see the sky through the ground.

        A plain normal offset would put its ray origins below the ground (bug found by the Cycles benchmark: PRT
        0.141 against Cycles 0.004); origins stop short of surfaces within the offset."""
        harness.reset()
        sup.setup_world(self.bpy.context.scene)
        sphere = sup.uv_sphere(radius=1.0, segments=16, rings=8, location=(0, 0, 1.0))   # pole exactly at z = 0
        ground = sup.grid("Ground", size=6.0, cuts=12)
        self.bake_op([sphere, ground], mode='SHADOWED', order=3, samples=256)
        co = np.empty(len(sphere.data.vertices) * 3, np.float32)
        sphere.data.vertices.foreach_get("co", co)
        bottom = int(np.argmin(co.reshape(-1, 3)[:, 2]))
        self.bpy.ops.prt.apply_lighting()
        lit = sup.prt_lighting(sphere)
        top = int(np.argmax(co.reshape(-1, 3)[:, 2]))
        self.assertLess(np.abs(lit[bottom]).max(), 0.02 * np.abs(lit[top]).max(), (lit[bottom], lit[top]))
        ref = sup.cycles_bake(sphere, samples=64)
        self.assertLess(np.abs(lit[bottom] - ref[bottom]).max(), 0.02 * np.abs(ref[top]).max())

    def test_instanced_collection_casts_shadows(self):
        """A roof that exists only as a collection instance (an empty instancing a hidden collection) shadows."""
        b = self.bpy
        harness.reset()
        scene = b.context.scene
        floor = sup.grid("Floor", size=2.0, cuts=4)
        coll = b.data.collections.new("Props")           # not linked to the scene: only the instance shows it
        roof_me = sup.grid("RoofSrc", size=8.0, cuts=2, location=(0, 0, 0.5))
        scene.collection.objects.unlink(roof_me)
        coll.objects.link(roof_me)
        empty = b.data.objects.new("Roof instance", None)
        empty.instance_type = 'COLLECTION'
        empty.instance_collection = coll
        scene.collection.objects.link(empty)
        b.context.view_layer.update()
        self.bake_op([floor], mode='SHADOWED', order=3, samples=64)
        flat, _ = self.VS.read_transfer(floor.data)
        self.assertLess(np.abs(flat[:, 0]).max(), 0.01, "under an instanced roof: dark")
        empty.hide_viewport = True
        b.context.view_layer.update()
        self.bake_op([floor], mode='SHADOWED', order=3, samples=64)
        flat, _ = self.VS.read_transfer(floor.data)
        self.assertGreater(flat[:, 0].min(), 0.2, "the hidden instance casts nothing")

    def _roof_source(self):
        """A wide roof mesh far below the floor (where it shadows nothing): only its instances can cover the floor.
        It stays visible: the bake leaves out instances of an object hidden from render (bake/scene/visibility.py)."""
        return sup.grid("RoofSrc", size=8.0, cuts=2, location=(0, 0, -50))

    def _floor_dark_under(self, floor, instancer):
        """The floor's DC transfer under the instances, then with the instancer hidden (the open sky)."""
        b = self.bpy
        b.context.view_layer.update()
        self.bake_op([floor], mode='SHADOWED', order=3, samples=64)
        covered = self.VS.read_transfer(floor.data)[0][:, 0].copy()
        instancer.hide_viewport = instancer.hide_render = True
        b.context.view_layer.update()
        self.bake_op([floor], mode='SHADOWED', order=3, samples=64)
        return covered, self.VS.read_transfer(floor.data)[0][:, 0]

    def test_particle_instances_cast_shadows(self):
        """An emitter whose one particle instances the roof 0.5 above the floor (Render As Object) shadows it."""
        b = self.bpy
        harness.reset()
        floor = sup.grid("Floor", size=2.0, cuts=4)
        roof = self._roof_source()
        emitter = sup.grid("Emitter", size=0.01, cuts=1, location=(0, 0, 0.5))
        mod = emitter.modifiers.new("particles", 'PARTICLE_SYSTEM')
        ps = mod.particle_system.settings
        ps.count, ps.frame_start, ps.frame_end, ps.lifetime = 1, 0, 0, 1000
        ps.physics_type = 'NO'
        ps.emit_from = 'FACE'
        ps.render_type = 'OBJECT'
        ps.instance_object = roof
        ps.particle_size = 1.0
        ps.use_rotations, ps.rotation_mode = True, 'NONE'    # the roof stays horizontal
        emitter.show_instancer_for_render = emitter.show_instancer_for_viewport = False
        b.context.scene.frame_set(1)
        covered, open_sky = self._floor_dark_under(floor, emitter)
        self.assertLess(np.abs(covered).max(), 0.01, "under a particle-instanced roof: dark")
        self.assertGreater(open_sky.min(), 0.2, "the hidden emitter's instances cast nothing")

    def test_geometry_nodes_instances_cast_shadows(self):
        """A Geometry Nodes modifier instancing the roof on one point 0.5 above the floor shadows it."""
        b = self.bpy
        harness.reset()
        floor = sup.grid("Floor", size=2.0, cuts=4)
        roof = self._roof_source()
        holder = b.data.objects.new("GN instancer", b.data.meshes.new("GN instancer"))
        holder.location = (0, 0, 0.5)
        b.context.scene.collection.objects.link(holder)
        tree = b.data.node_groups.new("instance roof", 'GeometryNodeTree')
        tree.interface.new_socket("Geometry", in_out='OUTPUT', socket_type='NodeSocketGeometry')
        point = tree.nodes.new('GeometryNodeMeshLine')
        point.inputs["Count"].default_value = 1
        info = tree.nodes.new('GeometryNodeObjectInfo')
        info.inputs["Object"].default_value = roof
        on_points = tree.nodes.new('GeometryNodeInstanceOnPoints')
        out = tree.nodes.new('NodeGroupOutput')
        tree.links.new(point.outputs["Mesh"], on_points.inputs["Points"])
        tree.links.new(info.outputs["Geometry"], on_points.inputs["Instance"])
        tree.links.new(on_points.outputs["Instances"], out.inputs[0])
        holder.modifiers.new("instances", 'NODES').node_group = tree
        covered, open_sky = self._floor_dark_under(floor, holder)
        self.assertLess(np.abs(covered).max(), 0.01, "under a geometry-nodes-instanced roof: dark")
        self.assertGreater(open_sky.min(), 0.2, "the hidden instancer casts nothing")

    def _scene(self, scale=1.0, offset=(0, 0, 0)):
        harness.reset()
        o = np.asarray(offset, dtype=np.float64)
        sphere = sup.uv_sphere(segments=10, rings=5, location=tuple(o + scale * np.array([0, 0, 1.2])))
        ground = sup.grid("Ground", size=4.0, cuts=8, location=tuple(o))
        wall = sup.grid("Wall", size=4.0, cuts=4, location=tuple(o + scale * np.array([0, 1.7, 1.1])),
                        rotation=(np.pi / 2, 0, 0))
        for ob in (sphere, ground, wall):
            ob.scale = (scale,) * 3
        return sphere, ground, wall

    def test_same_bake_whatever_the_loop_order(self):
        """The same mesh with its faces in another order and each face's loops rotated (as Blender's own operators
        may leave them): the same transfer on every vertex. Corner samples are ordered by where they lie, not by
        loop index (before, the rays of a vertex went to its corners in loop order: 0.01 apart on this sphere)."""
        import bpy
        harness.reset()
        sup.setup_world(bpy.context.scene)
        src = sup.uv_sphere("Src", segments=10, rings=5)
        verts = [tuple(v.co) for v in src.data.vertices]
        faces = [tuple(p.vertices) for p in src.data.polygons]
        bpy.data.objects.remove(src)
        rng = np.random.default_rng(7)
        shuffled = [faces[i][k:] + faces[i][:k] for i, k in zip(rng.permutation(len(faces)),
                                                              rng.integers(0, 3, len(faces)))]
        sup.grid("Ground", size=4.0, cuts=8)
        out = []
        for fs in (faces, shuffled):
            me = bpy.data.meshes.new("Ball")            # the same names: the rays' scrambles follow the name
            me.from_pydata(verts, [], fs)
            me.polygons.foreach_set("use_smooth", [True] * len(fs))
            me.update()
            ob = sup.link(bpy.data.objects.new("Ball", me))
            ob.location = (0.0, 0.0, 1.2)
            bpy.context.view_layer.update()
            self.assertEqual(self.bake_op([ob], mode='SHADOWED', order=3, samples=64), {'FINISHED'})
            out.append(self.VS.read_transfer(me)[0])
            bpy.data.objects.remove(ob)
            bpy.data.meshes.remove(me)
        self.assertGreater(np.abs(out[0]).max(), 0.1)
        np.testing.assert_allclose(out[1], out[0], atol=1e-6)

    def test_invariance_move_and_scale(self):
        results = {}
        for label, scale, offset in (("ref", 1.0, (0, 0, 0)), ("moved", 1.0, (30.0, -20.0, 5.0)),
                                     ("1e-3", 1e-3, (0, 0, 0)), ("1e3", 1e3, (0, 0, 0))):
            objs = self._scene(scale, offset)
            self.assertEqual(self.bake_op(objs[:2], mode='INTERREFLECTED', order=3, samples=64, bounces=1),
                             {'FINISHED'})
            results[label] = np.concatenate([self.VS.read_transfer(o.data)[0] for o in objs[:2]])
        ref = results.pop("ref")
        for label, got in results.items():
            with self.subTest(case=label):
                diff = np.abs(got - ref)
                print(f"\ninvariance {label}: max |dT| {diff.max():.2e}, mean {diff.mean():.2e}")
                # Same seeds -> the same rays; only float32 BVH rounding remains (rare grazing flips allowed: one
                # flipped ray moves its vertex by ~1/64 of a basis value, and the vertices that gather from it).
                self.assertLess(np.median(diff), 1e-6)
                self.assertLess(np.mean(diff.max(axis=1) > 1e-3), 0.025)

    def test_bias_scales_with_scene(self):
        self.assertAlmostEqual(self.T.scene_bias(10.0), 1e-3)
        self.assertAlmostEqual(self.T.scene_bias(1e-2), 1e-6)


class TestSafety(BakeCase):
    def _two(self):
        harness.reset()
        sphere = sup.uv_sphere(segments=8, rings=4, location=(0, 0, 1))
        ground = sup.grid("Ground", size=4.0, cuts=4)
        return sphere, ground

    def test_cancel_leaves_meshes_unchanged(self):
        sphere, ground = self._two()
        self.bake_op([sphere], mode='SHADOWED', order=2, samples=8)
        before = [sup.state(o.data) for o in (sphere, ground)]
        steps = self.T.bake_steps(self.bpy.context, [sphere, ground],
                                  self.settings(order=3, samples=64, mode='INTERREFLECTED', chunk_rays=512))
        n = 0
        for _ in range(4):
            next(steps)
            n += 1
        steps.close()
        self.assertEqual([sup.state(o.data) for o in (sphere, ground)], before)

    def test_exception_in_step_rolls_back(self):
        sphere, ground = self._two()
        self.bake_op([sphere], mode='SHADOWED', order=2, samples=8)
        before = [sup.state(o.data) for o in (sphere, ground)]
        T = self.T
        rays = harness.addon_module('bake.transfer.raycast')
        # 1) failure while casting (the BVH loop's cast, and the Geometry Nodes backend's)
        gn = harness.addon_module('bake.transfer.rays_gn').GeometryNodesRays
        em = harness.addon_module('bake.transfer.rays_embree')
        parallel = harness.addon_module('bake.transfer.parallel')
        cases = [(rays, "cast", 'BVH'), (gn, "cast", 'GEOMETRY_NODES')]
        if em.available():
            cases.append((em.EmbreeRays, "cast", 'AUTO'))
        self.addCleanup(setattr, parallel, "THREADS", parallel.THREADS)
        parallel.THREADS = 1         # Embree casts in the chunks' threads: count the calls of one
        for owner, name, backend in cases:
            orig_cast = getattr(owner, name)
            calls = [0]

            def failing_cast(*a, **k):
                calls[0] += 1
                if calls[0] == 2:
                    raise RuntimeError("boom")
                return orig_cast(*a, **k)
            setattr(owner, name, failing_cast)
            try:
                with self.assertRaises(RuntimeError):
                    T.bake(self.bpy.context, [sphere, ground], self.settings(order=3, samples=32, chunk_rays=256,
                                                                             backend=backend))
            finally:
                setattr(owner, name, orig_cast)
            self.assertEqual(calls[0], 2)
            self.assertEqual([sup.state(o.data) for o in (sphere, ground)], before)
        # 2) failure while writing the second mesh: the first one is restored too
        store = harness.addon_module('bake.store.vertex_store')
        orig_write = store.write_transfer
        written = [0]

        def failing_write(mesh, *a, **k):
            written[0] += 1
            orig_write(mesh, *a, **k)
            if written[0] == 2:
                raise RuntimeError("disk full")
        store.write_transfer = failing_write
        try:
            with self.assertRaises(RuntimeError):
                T.bake(self.bpy.context, [sphere, ground], self.settings(order=3, samples=8))
        finally:
            store.write_transfer = orig_write
        self.assertEqual([sup.state(o.data) for o in (sphere, ground)], before)

    def test_rebake_leaks_nothing(self):
        sphere, ground = self._two()
        for i, (mode, order) in enumerate([('INTERREFLECTED', 4), ('SHADOWED', 2), ('UNSHADOWED', 5)] * 3):
            self.bake_op([sphere], mode=mode, order=order, samples=4, bounces=1)
        names = [a.name for a in sphere.data.attributes if a.name.startswith("prt_")]
        self.assertEqual(sorted(names), [f"prt_t{j}" for j in range(7)])   # order 5 scalar: 25 -> 7
        self.assertEqual(len(self.bpy.data.meshes), 2)

    def test_shared_mesh_refused(self):
        sphere, ground = self._two()
        twin = self.bpy.data.objects.new("Twin", sphere.data)
        self.bpy.context.scene.collection.objects.link(twin)
        before = sup.state(sphere.data)
        with self.assertRaises(RuntimeError) as cm:
            self.bake_op([sphere], mode='UNSHADOWED')
        self.assertIn("single user", str(cm.exception))
        self.assertEqual(sup.state(sphere.data), before)

    def test_topology_modifier_baked_deform_accepted(self):
        sphere, ground = self._two()
        mod = sphere.modifiers.new("sub", 'SUBSURF')
        mod.levels = 1
        # A subdivided object bakes its original vertices at their evaluated (limit) normals.
        self.assertEqual(self.bake_op([sphere], mode='UNSHADOWED', order=2), {'FINISHED'})
        flat, _ = self.VS.read_transfer(sphere.data)
        ev = sphere.evaluated_get(self.bpy.context.evaluated_depsgraph_get()).data
        n = np.array([v.normal for v in ev.vertices])[:len(sphere.data.vertices)]
        np.testing.assert_allclose(flat, self.sh.cosine_lobe(n, 2) / np.pi, atol=2e-6)
        sphere.modifiers.remove(mod)
        # A deform-only modifier: baked at the evaluated (displaced) normals, written to the original mesh.
        sphere.modifiers.new("tw", 'SIMPLE_DEFORM').deform_method = 'TWIST'
        sphere.modifiers["tw"].angle = 1.0
        self.assertEqual(self.bake_op([sphere], mode='UNSHADOWED', order=2), {'FINISHED'})
        flat, _ = self.VS.read_transfer(sphere.data)
        dg = self.bpy.context.evaluated_depsgraph_get()
        ev = sphere.evaluated_get(dg).data
        n = np.array([v.normal for v in ev.vertices])
        np.testing.assert_allclose(flat, self.sh.cosine_lobe(n, 2) / np.pi, atol=2e-6)

    def test_zero_normals_get_zero_transfer(self):
        harness.reset()
        me = self.bpy.data.meshes.new("loose")
        me.from_pydata([(0, 0, 0), (1, 0, 0), (0, 1, 0), (5, 5, 5)], [], [(0, 1, 2)])
        ob = sup.link(self.bpy.data.objects.new("loose", me))
        result = self.T.bake(self.bpy.context, [ob], self.settings(order=2, samples=8))
        self.assertTrue(any("no normal" in w for w in result.warnings), result.warnings)
        flat, _ = self.VS.read_transfer(me)
        self.assertTrue(np.all(flat[3] == 0))
        self.assertGreater(flat[0, 0], 0.2)

    def test_eevee_limit_warns(self):
        harness.reset()
        sphere = sup.uv_sphere(segments=6, rings=3)
        result = self.T.bake(self.bpy.context, [sphere], self.settings(order=5, samples=4, mode='INTERREFLECTED',
                                                                         bounces=0))
        self.assertTrue(any("Eevee" in w for w in result.warnings), result.warnings)
        self.assertEqual(sphere.data["prt"]["count"], 19)


class TestOperators(BakeCase):
    def test_polls(self):
        harness.reset()
        ops = self.bpy.ops.prt
        self.assertFalse(ops.bake_transfer.poll())
        cam = sup.link(self.bpy.data.objects.new("Empty", None))
        sup.select_only([cam])
        self.assertFalse(ops.bake_transfer.poll())
        sphere = sup.uv_sphere(segments=6, rings=3)
        sup.select_only([sphere])
        self.assertTrue(ops.bake_transfer.poll())
        self.assertFalse(ops.apply_lighting.poll())
        self.assertFalse(ops.clear_transfer.poll())
        ops.bake_transfer(mode='UNSHADOWED')
        self.assertFalse(ops.apply_lighting.poll(), "baked, but no lighting converted yet")
        harness.addon_module("bake.lighting.lighting").store(self.bpy.context.scene, np.ones((9, 3)), "test", "h")
        self.assertTrue(ops.apply_lighting.poll())
        self.assertEqual(ops.clear_transfer(), {'FINISHED'})
        self.assertNotIn("prt", sphere.data)
        self.assertFalse([a.name for a in sphere.data.attributes if a.name.startswith("prt_t")])

    def test_apply_lighting_errors_and_values(self):
        scene = harness.reset()
        sphere = sup.uv_sphere(segments=8, rings=4)
        self.bake_op([sphere], mode='UNSHADOWED', order=3)
        with self.assertRaises(RuntimeError) as cm:
            self.bpy.ops.prt.apply_lighting()
        self.assertIn("Convert World", str(cm.exception))
        lighting = harness.addon_module('bake.lighting.lighting')
        L = np.zeros((9, 3))
        L[0] = (1.0, 2.0, 3.0)
        L[2] = (0.5, 0.0, -0.5)
        lighting.store(scene, L, "test", "x")
        got = sup.prt_lighting(sphere)
        flat, _ = self.VS.read_transfer(sphere.data)
        np.testing.assert_allclose(got, flat @ L, rtol=1e-5, atol=1e-6)
        # RGB transfer, lighting of a higher order: the common bands are used.
        self.bake_op([sphere], mode='INTERREFLECTED', order=2, samples=4, bounces=1)
        L4 = np.zeros((16, 3))
        L4[:9] = L
        L4[10] = 5.0
        lighting.store(scene, L4, "test", "y")
        got = sup.prt_lighting(sphere)
        flat, _ = self.VS.read_transfer(sphere.data)
        expect = np.einsum("vck,kc->vc", flat.reshape(-1, 3, 4), L4[:4])
        np.testing.assert_allclose(got, expect, rtol=1e-5, atol=1e-6)
        # edited mesh -> re-bake message
        import bmesh
        bm = bmesh.new()
        bm.from_mesh(sphere.data)
        bm.verts.new((0, 0, 5))
        bm.to_mesh(sphere.data)
        bm.free()
        with self.assertRaises(RuntimeError) as cm:
            sup.select_only([sphere])
            self.bpy.ops.prt.apply_lighting()
        self.assertIn("bake it again", str(cm.exception))


if __name__ == "__main__":
    unittest.main()

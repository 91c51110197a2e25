"""The Geometry Nodes ray backend (bake/transfer/rays_gn.py) against the BVHTree loop (bake.transfer.engine.cast, the oracle):
same hits, triangles and distances on the bake's own rays; no trace in the user's file, undo history or saved .blend;
the user's scene untouched."""

import unittest

import numpy as np

import harness
import test_bake_support as sup


def _id_names(bpy):
    """Every datablock of the user's file: {collection name: sorted names}."""
    out = {}
    for attr in dir(bpy.data):
        coll = getattr(bpy.data, attr, None)
        if isinstance(coll, bpy.types.bpy_prop_collection) and attr not in ("window_managers", "workspaces"):
            try:
                out[attr] = sorted(getattr(i, "name", "") for i in coll)
            except TypeError:
                continue
    return out


class RaysCase(unittest.TestCase):
    @classmethod
    def setUpClass(cls):
        harness.ensure_addon()
        import bpy
        cls.bpy = bpy
        cls.T = harness.addon_module('bake.transfer.engine')
        cls.R = harness.addon_module('bake.transfer.raycast')
        cls.M = harness.addon_module('bake.scene.geometry')
        cls.G = harness.addon_module('bake.transfer.rays_gn')

    def geometry(self, objects):
        return self.M.scene_geometry(self.bpy.context.evaluated_depsgraph_get(), objects)

    def sphere_and_ground(self):
        """A sphere resting on a ground (the backends' bake tests)."""
        harness.reset()
        sphere = sup.uv_sphere(radius=0.6, location=(0, 0, 0.62), segments=16, rings=8)
        ground = sup.grid("Ground", size=3, cuts=6)
        return sphere, ground

    def bake(self, objects, **kw):
        """An unwritten shadowed order-3 bake of ``objects`` (32 rays, no split sun), ``kw`` overriding."""
        kw = dict(dict(order=3, samples=32, mode='SHADOWED', sun=False), **kw)
        return self.T.bake(self.bpy.context, objects, self.T.BakeSettings(**kw), write=False)

    def oracle(self, geo):
        return self.R.BVHBackend(geo)

    def bake_rays(self, geo, oi, S, count=None, offset=1e-4, seed=0):
        """Rays like the bake's for object ``oi``: origins offset ``offset`` x the scene size along the normals and
        S cosine-distributed directions about each normal (3, V, S) float32."""
        arr = geo.objects[oi]
        vi = np.flatnonzero(arr.valid)[:count]
        n = arr.normals[vi]
        rng = np.random.default_rng(seed)
        u1, u2 = rng.random((2, vi.size, S))
        r, phi = np.sqrt(u1), 2 * np.pi * u2
        local = np.stack([r * np.cos(phi), r * np.sin(phi), np.sqrt(1 - u1)])          # (3, V, S)
        t = np.cross(n, np.where(np.abs(n[:, :1]) < 0.9, [[1.0, 0, 0]], [[0, 1.0, 0]]))
        t /= np.linalg.norm(t, axis=1, keepdims=True)
        b = np.cross(n, t)
        dirs = np.empty_like(local)
        for k in range(3):
            dirs[k] = t[:, k, None] * local[0] + b[:, k, None] * local[1] + n[:, k, None] * local[2]
        origins = arr.positions[vi] + offset * geo.diagonal * n
        return origins, np.ascontiguousarray(dirs, dtype=np.float32)

    def assert_same_hits(self, geo, rays, origins, dirs, bvh):
        """Both kinds of cast equal the BVHTree loop; returns the number of hits.

        Where two triangles are hit at the same distance either is the nearest: there the triangles may differ
        (at most 1% of the hits), but only for a ray through their shared edge or vertex, or from an origin lying
        on both (a contact vertex of an object resting on the ground starts on its own faces and the ground's)."""
        ref_tri, ref_dist = bvh.cast(origins, dirs, True)
        vis, none = rays.cast(origins, dirs)
        self.assertIsNone(none)
        self.assertEqual((vis.dtype, vis.shape), (np.int8, (dirs.shape[1] * dirs.shape[2],)))
        self.assertTrue(set(np.unique(vis).tolist()) <= {0, -1})
        tri, dist = rays.cast(origins, dirs, need_distance=True)
        self.assertEqual((tri.dtype, dist.dtype), (np.int64, np.float64))
        ref_hit = ref_tri >= 0
        np.testing.assert_array_equal(vis >= 0, ref_hit)
        np.testing.assert_array_equal(tri >= 0, ref_hit)
        np.testing.assert_allclose(dist[ref_hit], ref_dist[ref_hit], rtol=1e-5, atol=1e-6 * geo.diagonal)
        tie = np.flatnonzero(tri != ref_tri)
        tie = tie[np.abs(ref_dist[tie]) >= 1e-6 * geo.diagonal]        # else the origin lies on both triangles
        self.assertLessEqual(tie.size, 0.01 * ref_hit.sum())
        shared = (geo.triangles[tri[tie]][:, :, None] == geo.triangles[ref_tri[tie]][:, None, :]).any(axis=(1, 2))
        self.assertTrue(shared.all(), "a different triangle that is no neighbour")
        self.assertTrue(np.isnan(dist[tri < 0]).all())
        return int(ref_hit.sum())


class TestSameHits(RaysCase):
    def test_suzanne_subsurf_on_plane(self):
        bpy = self.bpy
        harness.reset()
        bpy.ops.mesh.primitive_monkey_add(location=(0, 0, 1))
        suz = bpy.context.object
        suz.modifiers.new("sub", 'SUBSURF').levels = 2
        plane = sup.grid("Plane", size=8, cuts=10)
        geo = self.geometry([suz, plane])
        self.assertGreater(len(geo.triangles), 15000)
        bvh = self.oracle(geo)
        with self.G.GeometryNodesRays(geo) as rays:
            # Several casts of different sizes through one backend: every one is re-evaluated, none reuses old rays.
            for oi, S, count, seed in ((0, 32, 3000, 0), (1, 16, None, 1), (0, 8, 500, 2), (0, 1, 400, 3)):
                with self.subTest(object=oi, S=S):
                    origins, dirs = self.bake_rays(geo, oi, S, count, seed=seed)
                    hits = self.assert_same_hits(geo, rays, origins, dirs, bvh)
                    n = dirs.shape[1] * S
                    self.assertTrue(0 < hits < n, (hits, n))        # both hits and misses are compared
            empty = rays.cast(np.zeros((0, 3)), np.zeros((3, 0, 4), np.float32), True)
            self.assertEqual((empty[0].size, empty[1].size), (0, 0))

    def test_object_resting_on_plane(self):
        """A sphere touching the ground: the same hits in both backends, also from the contact vertex itself (on
        both surfaces: faces at distance ~0 count as hits in both)."""
        harness.reset()
        sphere = sup.uv_sphere(radius=1.0, location=(0, 0, 1.0), segments=24, rings=12)
        plane = sup.grid("Ground", size=6, cuts=12)
        geo = self.geometry([sphere, plane])
        bvh = self.oracle(geo)
        with self.G.GeometryNodesRays(geo) as rays:
            for oi in (0, 1):
                self.assert_same_hits(geo, rays, *self.bake_rays(geo, oi, 64), bvh)
            # From the sphere's lowest vertex, exactly on the ground (the bake's origin at a contact), all around.
            low = int(np.argmin(geo.objects[0].positions[:, 2]))
            o = geo.objects[0].positions[low:low + 1]
            ball = np.random.default_rng(5).normal(size=(3, 1, 256))
            self.assert_same_hits(geo, rays, o, (ball / np.linalg.norm(ball, axis=0)).astype(np.float32), bvh)
            # Straight down: the ground at distance ~0.
            d = np.array([0.0, 0.0, -1.0], np.float32).reshape(3, 1, 1)
            tri, dist = rays.cast(o, d, True)
            ref_tri, ref_dist = bvh.cast(o, d, True)
            ground = int(geo.triangle_offset[1])
            self.assertGreaterEqual(min(tri[0], ref_tri[0]), ground)      # a ground triangle (a tie: any of them)
            self.assertLess(max(abs(dist[0]), abs(ref_dist[0])), 1e-6)

    def test_rows_with_degenerate_and_no_triangles(self):
        """Hit indices are rows of ``triangles`` even when degenerate rows (left out of the target) come first;
        a scene without triangles misses everything."""
        from types import SimpleNamespace
        P = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [1, 1, 0], [0, 0, 1], [1, 0, 1], [0, 1, 1]], float)
        tris = np.array([[0, 0, 1], [4, 5, 6], [1, 1, 1], [0, 1, 2], [1, 3, 2]], np.int64)
        geo = SimpleNamespace(positions=P, triangles=tris, diagonal=float(np.sqrt(3)))
        o = np.array([[0.2, 0.2, 2.0], [0.8, 0.8, 0.5], [0.2, 0.2, 0.5], [5.0, 5.0, 2.0]])
        d = np.tile(np.array([0, 0, -1], np.float32)[:, None, None], (1, 4, 1))
        with self.G.GeometryNodesRays(geo) as rays:
            tri, dist = rays.cast(o, d, True)
        np.testing.assert_array_equal(tri, [1, 4, 3, -1])
        np.testing.assert_allclose(dist[:3], [1.0, 0.5, 0.5], rtol=1e-6)
        empty = SimpleNamespace(positions=np.zeros((0, 3)), triangles=np.zeros((0, 3), np.int64), diagonal=0.0)
        with self.G.GeometryNodesRays(empty) as rays:
            vis, _ = rays.cast(o, d)
        np.testing.assert_array_equal(vis, [-1, -1, -1, -1])


class TestNearestRange(RaysCase):
    def test_small_tree_answers_as_the_whole_scene(self):
        """Range queries near the ground (a sphere's lowest points, a box's foot) through a tree of only the
        triangles they can reach: the same (triangle, location, distance) sets as the whole scene's BVHTree; the
        Geometry Nodes and Embree backends answer so without building the whole tree; a query over most of the
        scene, or past NEAR_SCANS filters of the scene's triangles, is left to the whole tree."""
        harness.reset()
        sphere = sup.uv_sphere(radius=0.6, location=(0, 0, 0.6), segments=16, rings=8)
        self.bpy.ops.mesh.primitive_cube_add(size=0.5, location=(1.0, 0.5, 0.25))
        box = self.bpy.context.object
        ground = sup.grid("Ground", size=3, cuts=30)
        geo = self.geometry([sphere, box, ground])
        rng = np.random.default_rng(3)
        mine = geo.positions[:geo.vertex_offset[2]]                         # the sphere's and the box's
        pts = np.concatenate([mine[mine[:, 2] < 0.05] + [0, 0, 1e-4],
                              rng.uniform([0.7, 0.2, -0.01], [1.3, 0.8, 0.01], (20, 3))])
        whole = self.oracle(geo)

        def key(hits):
            return sorted((int(i), tuple(loc), float(d)) for loc, _n, i, d in hits)
        want = [key(h) for h in whole.find_nearest_range(pts, 0.05)]
        self.assertGreater(sum(map(len, want)), len(pts))                  # points with several triangles near
        got = self.M.nearest_range(geo, pts, 0.05)
        self.assertEqual([key(h) for h in got], want)
        self.assertLess(len(geo.near_rows(pts, 0.05)), 0.25 * len(geo.triangles))
        backends = [self.G.AutoRays(geo, self.R.BVHBackend, [])]
        try:
            backends.append(harness.addon_module('bake.transfer.rays_embree').AutoEmbree(geo, self.R.BVHBackend))
        except Exception:                                                   # noqa: BLE001 - no Embree wheel here
            pass
        for b in backends:
            try:
                self.assertEqual([key(h) for h in b.find_nearest_range(pts, 0.05)], want)
                self.assertIsNone(b._other)                                 # the whole tree not built
            finally:
                b.close()
        spread = geo.positions[::3]
        self.assertIsNone(self.M.nearest_range(geo, spread, 0.05))
        # Queried from many chunks, the filter's scans of every triangle stop at NEAR_SCANS (then the whole tree).
        geo = self.geometry([sphere, box, ground])
        got = [self.M.nearest_range(geo, pts, 0.05) for _ in range(self.M.NEAR_SCANS + 1)]
        self.assertEqual([g is None for g in got], [False] * self.M.NEAR_SCANS + [True])


class TestNoTrace(RaysCase):
    def scene(self):
        bpy = self.bpy
        harness.reset()
        a = sup.uv_sphere(location=(0, 0, 1.5))
        b = sup.grid("Ground", size=4, cuts=4)
        sup.select_only([b], active=a)
        bpy.context.scene.frame_set(7)
        return a, b

    def user_state(self):
        bpy = self.bpy
        vl = bpy.context.view_layer
        return (_id_names(bpy), bpy.context.window is not None, bpy.context.scene.frame_current, vl.objects.active.name,
                sorted(o.name for o in vl.objects if o.select_get()), len(bpy.context.scene.view_layers),
                sorted(o.name for o in bpy.context.evaluated_depsgraph_get().objects))

    def test_user_file_untouched_and_save(self):
        bpy = self.bpy
        a, b = self.scene()
        before = self.user_state()
        geo = self.geometry([a, b])
        rays = self.G.GeometryNodesRays(geo)
        try:
            o, d = self.bake_rays(geo, 0, 8)
            self.assertGreater(int((rays.cast(o, d)[0] >= 0).sum()), 0)
            self.assertEqual(self.user_state(), before)
            path = harness.tmp_path("rays_open.blend")
            bpy.ops.wm.save_as_mainfile(filepath=path, copy=True)
            with bpy.data.libraries.load(path) as (src, _dst):
                saved = {k: sorted(getattr(src, k)) for k in ("objects", "meshes", "node_groups", "scenes")}
            self.assertEqual(saved, {k: before[0][k] for k in saved})
            self.assertEqual(saved["objects"], sorted([a.name, b.name]))
        finally:
            rays.close()
        rays.close()                                   # idempotent
        self.assertEqual(self.user_state(), before)
        with self.assertRaises(self.G.RaysError):
            rays.cast(o, d)

    def test_file_load_closes_open_backends(self):
        a, b = self.scene()
        geo = self.geometry([a, b])
        o, d = self.bake_rays(geo, 0, 4)
        rays = self.G.GeometryNodesRays(geo)
        self.assertEqual(len(rays.cast(o, d)[0]), d.shape[1] * 4)
        harness.reset()                                  # loads the empty startup file
        self.assertFalse(rays._finalizer.alive)
        with self.assertRaises(self.G.RaysError):
            rays.cast(o, d)
        rays.close()

    def test_undo_history(self):
        bpy = self.bpy
        a, b = self.scene()
        before = _id_names(bpy)
        geo = self.geometry([a, b])
        with self.G.GeometryNodesRays(geo) as rays:
            bpy.ops.ed.undo_push(message="while casting")
            a.location.x += 1.0
            bpy.ops.ed.undo_push(message="moved")
            rays.cast(*self.bake_rays(geo, 0, 4))
            name = a.name
            bpy.ops.ed.undo()
            self.assertEqual(bpy.data.objects[name].location.x, 0.0)       # the undo step was really applied
            self.assertEqual(_id_names(bpy), before)
            bpy.ops.ed.redo()
            self.assertEqual(bpy.data.objects[name].location.x, 1.0)
            self.assertEqual(_id_names(bpy), before)
        bpy.ops.ed.undo()
        self.assertEqual(_id_names(bpy), before)

    def test_cancel_and_exception_free_everything(self):
        a, b = self.scene()
        geo = self.geometry([a, b])
        made = []

        def steps(fail):
            with self.G.GeometryNodesRays(geo) as rays:
                made.append(rays)
                o, d = self.bake_rays(geo, 0, 4)
                yield rays.cast(o, d)
                if fail:
                    raise ValueError("boom")
                yield rays.cast(o, d)

        gen = steps(False)
        next(gen)
        gen.close()                                        # cancel between steps
        with self.assertRaises(ValueError):
            list(steps(True))
        self.assertEqual(len(made), 2)
        for rays in made:
            self.assertFalse(rays._finalizer.alive)
        # Dropped without close(): the garbage collector frees the temporary database.
        rays = self.G.GeometryNodesRays(geo)
        fin = rays._finalizer
        del rays
        import gc
        gc.collect()
        self.assertFalse(fin.alive)


class TestBakeBackends(RaysCase):
    """Where Embree is missing the bake casts through Geometry Nodes by default, with the same result as the BVHTree
    loop (the Embree default: test_rays_embree)."""

    def setUp(self):
        E = harness.addon_module('bake.transfer.rays_embree')
        was = E._rtcore_scene
        E._rtcore_scene = None                   # a platform without the embreex wheel
        self.addCleanup(setattr, E, "_rtcore_scene", was)

    def made_backends(self):
        """Record every GeometryNodesRays the bake builds."""
        made = []
        cls = self.G.GeometryNodesRays
        init = cls.__init__

        def recording(obj, geo):
            made.append(obj)
            init(obj, geo)

        cls.__init__ = recording
        self.addCleanup(setattr, cls, "__init__", init)
        return made

    def test_default_is_geometry_nodes_and_equals_bvh(self):
        sphere, ground = self.sphere_and_ground()
        self.assertEqual(self.T.BakeSettings().backend, 'AUTO')
        for mode in ('SHADOWED', 'INTERREFLECTED'):
            with self.subTest(mode=mode):
                made = self.made_backends()
                gn = self.bake([sphere, ground], mode=mode, bounces=1)
                self.assertEqual(len(made), 1)                 # the default cast through Geometry Nodes
                self.assertFalse(made[0]._finalizer.alive)      # and freed it
                self.assertEqual(gn.warnings, [])
                self.assertEqual(gn.backend, 'GEOMETRY_NODES')  # what the result says cast
                ref = self.bake([sphere, ground], mode=mode, bounces=1, backend='BVH')
                self.assertEqual(ref.backend, 'BVH')
                self.assertEqual(len(made), 1)
                self.assertEqual(gn.rays, ref.rays)
                for a, b in zip(gn.objects, ref.objects):
                    self.assertGreater(float(np.abs(b.transfer).max()), 0.0)
                    if mode == 'SHADOWED':             # visibility only: identical bits
                        np.testing.assert_array_equal(a.transfer, b.transfer)
                    else:                               # hit points from float32 distances (1e-7 relative)
                        np.testing.assert_allclose(a.transfer, b.transfer, rtol=0, atol=1e-5)

    def test_fallback_when_geometry_nodes_fails(self):
        sphere, ground = self.sphere_and_ground()
        ref = self.bake([sphere, ground], backend='BVH')
        cls = self.G.GeometryNodesRays
        for where in ("__init__", "cast"):
            with self.subTest(failing=where):
                original = getattr(cls, where)

                def broken(*args, **kw):
                    raise self.G.RaysError("no Geometry Nodes here")

                setattr(cls, where, broken)
                try:
                    res = self.bake([sphere, ground])
                    with self.assertRaises(self.G.RaysError):
                        self.bake([sphere, ground], backend='GEOMETRY_NODES')
                finally:
                    setattr(cls, where, original)
                self.assertEqual(len(res.warnings), 1)
                self.assertIn("Geometry Nodes ray casting failed (no Geometry Nodes here)", res.warnings[0])
                self.assertIn("BVHTree", res.warnings[0])
                self.assertEqual(res.backend, 'BVH', "the fallback cast, and the result says so")
                for a, b in zip(res.objects, ref.objects):
                    np.testing.assert_array_equal(a.transfer, b.transfer)
        with self.assertRaises(self.T.BakeError) as cm:
            self.bake([sphere, ground], backend='OPTIX')
        self.assertIn("use one of AUTO, GEOMETRY_NODES, BVH, EMBREE", str(cm.exception))

    def test_cancelled_bake_frees_the_backend(self):
        sphere, ground = self.sphere_and_ground()
        before = _id_names(self.bpy)
        made = self.made_backends()
        steps = self.T.bake_steps(self.bpy.context, [sphere, ground],
                                  self.T.BakeSettings(order=3, samples=64, mode='SHADOWED', sun=False, chunk_rays=256))
        for _ in range(3):
            next(steps)
        self.assertEqual(len(made), 1)
        self.assertTrue(made[0]._finalizer.alive)
        steps.close()                                         # cancel
        self.assertFalse(made[0]._finalizer.alive)
        self.assertEqual(_id_names(self.bpy), before)


if __name__ == "__main__":
    unittest.main()

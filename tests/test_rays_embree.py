"""The Embree ray backend (bake/rays_embree.py) against the BVHTree loop (the oracle), as test_rays does for Geometry
Nodes: the same visibility and hits on the bake's own rays (ties aside), the same bakes; results independent of the
thread count. Skipped where the embreex module does not import (no wheel for the platform)."""

import unittest

import numpy as np

import harness
import test_bake_support as sup
from test_rays import RaysCase

try:
    import embreex  # noqa: F401
    HAVE_EMBREE = True
except ImportError:
    HAVE_EMBREE = False


@unittest.skipUnless(HAVE_EMBREE, "embreex is not installed")
class EmbreeCase(RaysCase):
    @classmethod
    def setUpClass(cls):
        super().setUpClass()
        cls.E = harness.addon_module('bake.transfer.rays_embree')
        cls.P = harness.addon_module('bake.transfer.parallel')

    def threads(self, n):
        was = self.P.THREADS
        self.P.THREADS = n
        self.addCleanup(setattr, self.P, "THREADS", was)

    def assert_near_hits(self, geo, rays, origins, dirs, bvh, ties=1e-4):
        """Both kinds of cast equal the BVHTree loop but for ties (at most ``ties`` of the rays): a ray grazing an
        edge within rounding, where Embree's watertight test and Blender's epsilon test may disagree, and a ray from
        an origin on a surface (distance ~0). Returns (hits, rays whose visibility differs)."""
        ref_tri, ref_dist = bvh.cast(origins, dirs, True)
        vis, none = rays.cast(origins, dirs)
        self.assertIsNone(none)
        n = dirs.shape[1] * dirs.shape[2]
        self.assertEqual((vis.dtype, vis.shape), (np.int8, (n,)))
        self.assertTrue(set(np.unique(vis).tolist()) <= {0, -1})
        tri, dist = rays.cast(origins, dirs, need_distance=True)
        self.assertEqual((tri.dtype, dist.dtype, tri.shape), (np.int64, np.float64, (n,)))
        ref_hit = ref_tri >= 0
        np.testing.assert_array_equal(vis >= 0, tri >= 0)           # occlusion and nearest hit agree
        differ = np.flatnonzero((tri >= 0) != ref_hit)
        self.assertLessEqual(differ.size, max(2, ties * n), differ)
        both = np.flatnonzero((tri >= 0) & ref_hit)
        np.testing.assert_allclose(dist[both], ref_dist[both], rtol=1e-5, atol=1e-6 * geo.diagonal)
        tie = both[tri[both] != ref_tri[both]]
        tie = tie[np.abs(ref_dist[tie]) >= 1e-6 * geo.diagonal]
        self.assertLessEqual(tie.size, 0.01 * ref_hit.sum())
        shared = (geo.triangles[tri[tie]][:, :, None] == geo.triangles[ref_tri[tie]][:, None, :]).any(axis=(1, 2))
        self.assertTrue(shared.all(), "a different triangle that is no neighbour")
        self.assertTrue(np.isnan(dist[tri < 0]).all())
        return int(ref_hit.sum()), differ.size


class TestEmbreeHits(EmbreeCase):
    def test_suzanne_subsurf_on_plane(self):
        bpy = self.bpy
        harness.reset()
        bpy.ops.mesh.primitive_monkey_add(location=(0, 0, 1))
        suz = bpy.context.object
        suz.modifiers.new("sub", 'SUBSURF').levels = 2
        plane = sup.grid("Plane", size=8, cuts=10)
        geo = self.geometry([suz, plane])
        bvh = self.oracle(geo)
        total = differ = 0
        with self.E.EmbreeRays(geo) as rays:
            for oi, S, count, seed in ((0, 32, 3000, 0), (1, 16, None, 1), (0, 8, 500, 2), (0, 1, 400, 3)):
                with self.subTest(object=oi, S=S):
                    origins, dirs = self.bake_rays(geo, oi, S, count, seed=seed)
                    hits, d = self.assert_near_hits(geo, rays, origins, dirs, bvh)
                    n = dirs.shape[1] * S
                    self.assertTrue(0 < hits < n, (hits, n))
                    total, differ = total + n, differ + d
            empty = rays.cast(np.zeros((0, 3)), np.zeros((3, 0, 4), np.float32), True)
            self.assertEqual((empty[0].size, empty[1].size), (0, 0))
        self.assertLessEqual(differ, 1e-4 * total)

    def test_object_resting_on_plane(self):
        """A sphere touching the ground, also from the contact vertex itself (on both surfaces)."""
        harness.reset()
        sphere = sup.uv_sphere(radius=1.0, location=(0, 0, 1.0), segments=24, rings=12)
        plane = sup.grid("Ground", size=6, cuts=12)
        geo = self.geometry([sphere, plane])
        bvh = self.oracle(geo)
        low = int(np.argmin(geo.objects[0].positions[:, 2]))
        o = geo.objects[0].positions[low:low + 1]
        ball = np.random.default_rng(5).normal(size=(3, 1, 256))
        ball = (ball / np.linalg.norm(ball, axis=0)).astype(np.float32)
        with self.E.EmbreeRays(geo) as rays:
            for oi in (0, 1):
                self.assert_near_hits(geo, rays, *self.bake_rays(geo, oi, 64), bvh)
            self.assert_near_hits(geo, rays, o, ball, bvh, ties=0.5)    # on a surface: rounding decides
        # The bake marks such origins (contact_origins' contact): their rays are cast as Blender rounds them.
        _starts, contact = self.R.contact_origins(bvh, geo, 0, o, geo.objects[0].normals[low:low + 1], 1e-4)
        self.assertTrue(contact.all())
        auto = self.E.AutoEmbree(geo, self.R.BVHBackend)
        try:
            for nd in (False, True):
                got = self.R.cast_near(auto, o, ball, nd, contact)
                ref = bvh.cast(o, ball, nd)
                np.testing.assert_array_equal(got[0] >= 0, ref[0] >= 0)
                if nd:
                    np.testing.assert_array_equal(got[0], ref[0])
            free = self.R.cast_near(auto, o, ball, False, ~contact)       # not marked: Embree's rounding
            np.testing.assert_array_equal(free[0], auto.cast(o, ball)[0])
        finally:
            auto.close()

    def test_rows_with_degenerate_and_no_triangles(self):
        from types import SimpleNamespace
        P = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [1, 1, 0], [0, 0, 1], [1, 0, 1], [0, 1, 1]], float)
        tris = np.array([[0, 0, 1], [4, 5, 6], [1, 1, 1], [0, 1, 2], [1, 3, 2]], np.int64)
        geo = SimpleNamespace(positions=P, triangles=tris, diagonal=float(np.sqrt(3)))
        o = np.array([[0.2, 0.2, 2.0], [0.8, 0.8, 0.5], [0.2, 0.2, 0.5], [5.0, 5.0, 2.0]])
        d = np.tile(np.array([0, 0, -1], np.float32)[:, None, None], (1, 4, 1))
        with self.E.EmbreeRays(geo) as rays:
            tri, dist = rays.cast(o, d, True)
            vis, _ = rays.cast(o, d)
        np.testing.assert_array_equal(tri, [1, 4, 3, -1])
        np.testing.assert_array_equal(vis, [0, 0, 0, -1])
        np.testing.assert_allclose(dist[:3], [1.0, 0.5, 0.5], rtol=1e-6)
        empty = SimpleNamespace(positions=np.zeros((0, 3)), triangles=np.zeros((0, 3), np.int64), diagonal=0.0)
        with self.E.EmbreeRays(empty) as rays:
            vis, _ = rays.cast(o, d)
        np.testing.assert_array_equal(vis, [-1, -1, -1, -1])
        with self.assertRaises(self.E.EmbreeError):
            rays.cast(o, d)                                  # closed

    def test_threads_give_the_same_hits(self):
        """The cast split over 1, 2 or 3 threads: the same bits."""
        harness.reset()
        sphere = sup.uv_sphere(radius=1.0, location=(0, 0, 1.0), segments=24, rings=12)
        plane = sup.grid("Ground", size=6, cuts=12)
        geo = self.geometry([sphere, plane])
        origins, dirs = self.bake_rays(geo, 1, 256)
        self.assertGreater(dirs.shape[1] * 256, 2 * self.E.MIN_PIECE)
        out = []
        with self.E.EmbreeRays(geo) as rays:
            for n in (1, 2, 3):
                self.threads(n)
                out.append((rays.cast(origins, dirs)[0], *rays.cast(origins, dirs, True)))
        for got in out[1:]:
            for a, b in zip(out[0], got):
                np.testing.assert_array_equal(a, b)


class TestEmbreeBakes(EmbreeCase):
    def test_bakes_match_the_loop(self):
        sphere, ground = self.sphere_and_ground()
        for mode in ('SHADOWED', 'INTERREFLECTED'):
            with self.subTest(mode=mode):
                em = self.bake([sphere, ground], mode=mode, bounces=1, backend='EMBREE')
                self.assertEqual(em.backend, 'EMBREE')
                self.assertEqual(em.warnings, [])
                ref = self.bake([sphere, ground], mode=mode, bounces=1, backend='BVH')
                self.assertEqual(em.rays, ref.rays)
                for a, b in zip(em.objects, ref.objects):
                    self.assertGreater(float(np.abs(b.transfer).max()), 0.0)
                    np.testing.assert_allclose(a.transfer, b.transfer, rtol=0, atol=1e-5)


    def test_default_is_embree(self):
        sphere, ground = self.sphere_and_ground()
        self.assertEqual(self.T.BakeSettings().backend, 'AUTO')
        res = self.bake([sphere, ground])
        self.assertEqual((res.backend, res.warnings), ('EMBREE', []))

    def test_auto_without_embree_casts_through_geometry_nodes(self):
        sphere, ground = self.sphere_and_ground()
        ref = self.bake([sphere, ground], backend='BVH')
        was = self.E._rtcore_scene
        self.E._rtcore_scene = None               # no wheel for this platform: no warning
        try:
            res = self.bake([sphere, ground])
            self.assertEqual((res.backend, res.warnings), ('GEOMETRY_NODES', []))
            with self.assertRaises(self.E.EmbreeError):
                self.bake([sphere, ground], backend='EMBREE')
        finally:
            self.E._rtcore_scene = was
        original = self.E.EmbreeRays.__init__

        def broken(*args, **kw):
            raise self.E.EmbreeError("no Embree scene")
        self.E.EmbreeRays.__init__ = broken           # the scene cannot be built: a warning
        try:
            res2 = self.bake([sphere, ground])
        finally:
            self.E.EmbreeRays.__init__ = original
        self.assertEqual(res2.backend, 'GEOMETRY_NODES')
        self.assertEqual(len(res2.warnings), 1)
        self.assertIn("no Embree scene", res2.warnings[0])
        for a, b, c in zip(res.objects, res2.objects, ref.objects):
            np.testing.assert_array_equal(a.transfer, c.transfer)
            np.testing.assert_array_equal(b.transfer, c.transfer)


if __name__ == "__main__":
    unittest.main()

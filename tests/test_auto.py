"""Automatic order (world_to_sh and bake), adaptive samples, auto mode, split suns (against Cycles)."""

import math
import os
import unittest

import numpy as np

import harness
import test_bake_support as sup
import sh

HDRI = os.path.join(harness.DATA, "hdri")


def hdri_world(bpy, name):
    world = bpy.data.worlds.new(name)
    if bpy.app.version < (5, 0, 0):
        world.use_nodes = True
    tree = world.node_tree
    env = tree.nodes.new('ShaderNodeTexEnvironment')
    env.image = bpy.data.images.load(os.path.join(HDRI, f"{name}.exr"), check_existing=True)
    tree.links.new(env.outputs["Color"], tree.nodes["Background"].inputs["Color"])
    bpy.context.scene.world = world
    return world


class AutoCase(unittest.TestCase):
    @classmethod
    def setUpClass(cls):
        harness.ensure_addon()
        import bpy
        cls.bpy = bpy
        cls.T = harness.addon_module("bake.transfer.engine")
        cls.VS = harness.addon_module("bake.store.vertex_store")
        cls.L = harness.addon_module("bake.lighting.lighting")
        cls.auto = harness.addon_module("bake.lighting.auto")

    def setUp(self):
        self.scene = harness.reset()

    def lighting_of(self, obj):
        """What apply_lighting computes (SH + split suns) for obj."""
        T, meta = self.VS.read_transfer(obj.data)
        st, dirs = self.VS.read_sun_transfer(obj.data)
        fl = np.array([f for _d, f in self.L.scene_suns(self.scene)]) if len(dirs) else None
        return self.VS.vertex_lighting(T, meta, self.L.scene_lighting(self.scene), st, fl)


class TestWorldAutoOrder(AutoCase):
    def test_auto_order_per_hdri(self):
        expect = {"sunset": 3, "sunrise": 7}
        for name, order in expect.items():
            with self.subTest(hdri=name):
                hdri_world(self.bpy, name)
                self.assertEqual(self.bpy.ops.prt.world_to_sh(auto_order=True, error_budget=2.0), {'FINISHED'})
                info = self.auto.auto_info(self.scene)
                self.assertIsNotNone(info)
                # Stored with at least 8 bands (shadowed bakes may need them); the choice is in prt_auto.
                self.assertEqual(self.L.lighting_order(self.scene), max(info["order"], self.auto.STORE_MIN_ORDER))
                self.assertLessEqual(info["predicted_error"], 2.0)
                L16 = sh.project_equirect(sh.read_exr(os.path.join(HDRI, f"{name}.exr"))[..., :3], 16)
                self.assertEqual(info["order"], sh.choose_order([L16], 0.02)[0])
                self.assertAlmostEqual(info["order"], order, delta=1)
                kept = self.L.lighting_order(self.scene)
                np.testing.assert_allclose(self.L.scene_lighting(self.scene), L16[:kept ** 2], rtol=1e-5,
                                           atol=1e-6 * abs(L16[0]).max())

    def test_order_zero_still_means_scene_setting(self):
        hdri_world(self.bpy, "sunrise")
        self.scene.prt.order = 4
        self.bpy.ops.prt.world_to_sh(order=0)
        self.assertEqual(self.L.lighting_order(self.scene), 4)
        self.assertIsNone(self.auto.auto_info(self.scene), "a plain conversion is not described by prt_auto")

    def test_split_sun_lowers_the_order(self):
        hdri_world(self.bpy, "sunrise")
        self.bpy.ops.prt.world_to_sh(auto_order=True, split_sun=True, error_budget=2.0)
        info = self.auto.auto_info(self.scene)
        self.assertEqual(info["suns"], 1)
        self.assertLessEqual(info["order"], 3)
        self.assertGreater(info["predicted_error_without_split"], 5.0)
        (d, f), = self.L.scene_suns(self.scene)
        self.assertAlmostEqual(float(np.linalg.norm(d)), 1.0, places=6)
        self.assertTrue(0.05 < d[2] < 0.25, d)             # a low sunrise sun
        # A plain conversion afterwards drops the sun.
        self.bpy.ops.prt.world_to_sh(order=3)
        self.assertEqual(self.L.scene_suns(self.scene), [])

    def test_smooth_world_keeps_no_sun(self):
        hdri_world(self.bpy, "courtyard")
        self.bpy.ops.prt.world_to_sh(order=3, split_sun=True)
        self.assertEqual(self.L.scene_suns(self.scene), [], "a split that does not help is not kept")


class TestBakeAutoOrder(AutoCase):
    def test_order_from_lighting_and_fallback(self):
        sphere = sup.uv_sphere()
        sup.select_only([sphere])
        res = self.T.bake(self.bpy.context, [sphere], self.T.BakeSettings(order=0, mode='UNSHADOWED'))
        self.assertEqual(res.settings.order, 3)
        self.assertTrue(any("no SH lighting" in w for w in res.warnings), res.warnings)
        hdri_world(self.bpy, "sunrise")
        self.bpy.ops.prt.world_to_sh(auto_order=True, error_budget=4.0)
        n = self.auto.auto_info(self.scene)["order"]
        self.assertEqual(self.bpy.ops.prt.bake_transfer(order=0, error_budget=4.0, mode='UNSHADOWED'), {'FINISHED'})
        meta = self.VS.read_meta(sphere.data)
        self.assertEqual(meta["order"], n)
        self.assertTrue(meta["auto_order"])
        self.assertLessEqual(meta["predicted_error"], 4.0)
        # From a fixed-order lighting: the order cannot exceed it; band 3 adds nothing to irradiance (A_3 = 0),
        # so order 3 is as good as 4.
        self.bpy.ops.prt.world_to_sh(order=4)
        res = self.T.bake(self.bpy.context, [sphere], self.T.BakeSettings(order=0, mode='UNSHADOWED',
                                                                          error_budget=0.5))
        self.assertEqual(res.settings.order, 3)
        self.bpy.ops.prt.world_to_sh(order=6)
        res = self.T.bake(self.bpy.context, [sphere], self.T.BakeSettings(order=0, mode='UNSHADOWED',
                                                                          error_budget=0.01))
        self.assertEqual(res.settings.order, 5, "the budget cannot be met: the stored order's irradiance")


class TestShadowAwareOrder(AutoCase):
    def test_shadowed_auto_order_meets_the_budget(self):
        """Sunset, sphere on a plane: the lighting alone says order 3 (unshadowed 1.2%), but the contact shadows
        need more; the shadowed AUTO bake raises the order from its own transfer and lands near the budget."""
        hdri_world(self.bpy, "sunset")
        sphere = sup.uv_sphere(radius=0.5, location=(0, 0, 0.5), segments=24, rings=12)
        ground = sup.grid("Ground", size=4.0, cuts=12)
        objs = [sphere, ground]
        ref = np.concatenate([sup.cycles_bake(o, samples=128) for o in objs])
        self.bpy.ops.prt.world_to_sh(auto_order=True, error_budget=2.0)
        self.assertEqual(self.auto.auto_info(self.scene)["order"], 3)
        self.bpy.ops.prt.world_to_sh(order=8)               # the shading needs the bands the bake keeps
        sup.select_only(objs)
        res = self.T.bake(self.bpy.context, objs, self.T.BakeSettings(order=0, samples=256, mode='SHADOWED',
                                                                      error_budget=2.0))
        chosen = res.settings.order
        self.assertGreater(chosen, 3)
        self.assertLess(chosen, 8)
        meta = self.VS.read_meta(sphere.data)
        self.assertEqual(meta["order"], chosen)
        self.assertEqual(meta["count"], -(-chosen * chosen // 4))
        self.assertIn("shadowed transfer", res.auto_order["basis"])
        self.bpy.ops.prt.apply_lighting()
        got = np.concatenate([sup.prt_lighting(o) for o in objs])
        err = np.sqrt(np.mean((got - ref) ** 2)) / np.sqrt(np.mean(ref ** 2))
        print(f"\nshadow-aware auto order: {chosen} (predicted {100 * res.auto_order['predicted']:.2f}%), "
              f"vs Cycles {100 * err:.2f}%")
        self.assertLess(err, 0.03)


    def test_interreflected_auto_order_from_its_transfer(self):
        """The same scene interreflected: the lighting alone says order 3, the bounced transfer's own truncation
        raises it (as for shadowed), the stored RGB layout follows the chosen order, and the bake is closer to
        Cycles Direct+Indirect than an order-3 bake of the same rays."""
        hdri_world(self.bpy, "sunset")
        sphere = sup.uv_sphere(radius=0.5, location=(0, 0, 0.5), segments=24, rings=12)
        ground = sup.grid("Ground", size=4.0, cuts=12)
        objs = [sphere, ground]
        passes = frozenset({'DIRECT', 'INDIRECT'})
        ref = np.concatenate([sup.cycles_bake(o, samples=128, passes=passes, diffuse_bounces=2) for o in objs])
        self.bpy.ops.prt.world_to_sh(order=8)
        sup.select_only(objs)

        def bake(order):
            res = self.T.bake(self.bpy.context, objs, self.T.BakeSettings(order=order, samples=256, bounces=2,
                                                                          mode='INTERREFLECTED', error_budget=2.0))
            self.bpy.ops.prt.apply_lighting()
            got = np.concatenate([sup.prt_lighting(o) for o in objs])
            return res, np.sqrt(np.mean((got - ref) ** 2)) / np.sqrt(np.mean(ref ** 2))

        res, err = bake(0)
        chosen = res.settings.order
        self.assertGreater(chosen, 3)
        self.assertLessEqual(chosen, 8)
        self.assertIn("shadowed transfer", res.auto_order["basis"])
        meta = self.VS.read_meta(sphere.data)
        self.assertEqual(meta["order"], chosen)
        T, _m = self.VS.read_transfer(sphere.data)
        self.assertEqual(T.shape[1], 3 * chosen * chosen)
        _res3, err3 = bake(3)
        print(f"\ninterreflected auto order: {chosen}, vs Cycles {100 * err:.2f}% (order 3: {100 * err3:.2f}%)")
        self.assertLess(err, 0.8 * err3)
        self.assertLess(err, 0.04)


class TestOrderErrorsPerReceiver(unittest.TestCase):
    def test_a_dim_receiver_is_judged_by_its_own_light(self):
        """A bright receiver whose transfer is all band 0 and a dim one (1% of the light) half of whose light is
        band 1: the error at order 1 is the dim receiver's 50%, not the 0.5% of the two together."""
        T = harness.addon_module("bake.transfer.engine")
        L = np.zeros((4, 3))
        L[0], L[2] = 1.0, 1.0
        bright = np.tile([100.0, 0.0, 0.0, 0.0], (10, 1))
        dim = np.tile([1.0, 0.0, 1.0, 0.0], (10, 1))
        Tr = np.concatenate([bright, dim])
        got = T._order_errors(Tr, [L], [0.0], 1, 2, starts=[0, 10])
        self.assertAlmostEqual(got[1], 0.5, places=12)          # the dim one: band 1 gives 1 of its 2
        self.assertEqual(got[2], 0.0)
        together = T._order_errors(Tr, [L], [0.0], 1, 2)
        self.assertLess(together[1], 0.01)


    def test_order_errors_in_threads_are_the_definition(self):
        """err(n) in pieces of rows in threads (pieces that cut across receivers, 1-3 threads) equals the definition
        computed directly (per receiver and lighting the RMS of the truncated tail over the RMS of T . L + S, the
        largest), and is the same bits for every thread count and piece size."""
        T = harness.addon_module("bake.transfer.engine")
        P = harness.addon_module("bake.transfer.parallel")
        rng = np.random.default_rng(4)
        Tr = rng.normal(size=(70, 3, 16)) * np.exp(-np.arange(16) / 4.0)
        sets = [rng.normal(size=(16, 3)) for _ in range(2)]
        suns = [rng.normal(size=(70, 3)), rng.normal(size=(70, 3))]
        starts = [0, 9, 40, 41]
        want = {}
        for n in (1, 2, 3, 4):
            worst = 0.0
            for L, S in zip(sets, suns):
                full = np.einsum("vci,ic->vc", Tr, L) + S
                tail = np.einsum("vci,ic->vc", Tr[..., n * n:], L[n * n:])
                for a, b in zip(starts, starts[1:] + [70]):
                    worst = max(worst, np.sqrt(np.mean(np.sum(tail[a:b] ** 2, 1)) / np.mean(np.sum(full[a:b] ** 2, 1))))
            want[n] = worst
        saved = T.ORDER_ERROR_ROWS, P.THREADS
        try:
            got = []
            for rows, threads in ((4096, 1), (7, 2), (5, 3), (1, 2)):
                T.ORDER_ERROR_ROWS, P.THREADS = rows, threads
                got.append(T._order_errors(Tr, sets, suns, 1, 4, starts))
        finally:
            T.ORDER_ERROR_ROWS, P.THREADS = saved
        for n in want:
            self.assertAlmostEqual(got[0][n], want[n], places=12)
        self.assertGreater(want[1], want[3])
        self.assertGreater(want[3], 0.0)
        self.assertEqual(got[0][4], 0.0)                        # order 4 keeps all 16 columns
        self.assertTrue(all(g == got[0] for g in got))

    def test_band_tails_are_the_truncated_dot_products(self):
        """Every order's tail (the part of T . L from band n on) from one product per lighting equals the dot
        product of the truncated columns, for per-channel (V, 3, n*n) and scalar (V, n*n) transfer."""
        T = harness.addon_module("bake.transfer.engine")
        rng = np.random.default_rng(2)
        L = rng.normal(size=(25, 3))
        for Tr in (rng.normal(size=(30, 3, 25)), rng.normal(size=(30, 25))):
            tails = T._band_tails(Tr, L)
            self.assertEqual(tails.shape, (30, 3, 6))
            for n in range(6):
                want = np.einsum("vci,ic->vc", Tr[..., n * n:], L[n * n:]) if Tr.ndim == 3 else Tr[:, n * n:] @ L[n * n:]
                np.testing.assert_allclose(tails[..., n], want, rtol=1e-12, atol=1e-12)


class TestAdaptive(AutoCase):
    def test_isolated_object_stops_after_first_batch_exactly(self):
        sup.setup_world(self.scene)
        sphere = sup.uv_sphere()
        res = self.T.bake(self.bpy.context, [sphere], self.T.BakeSettings(order=3, samples=256), write=False)
        self.assertEqual(res.rays_per_vertex, 32.0)
        T = res.objects[0].transfer
        expected = sup.unoccluded_transfer(sphere, self.bpy.context.evaluated_depsgraph_get(), 3)
        np.testing.assert_allclose(T, expected, atol=1e-6)

    def test_adaptive_matches_fixed_where_it_casts_everything(self):
        """Same per-vertex Sobol sequences: with tolerance 0 an adaptive bake equals the fixed one on every vertex
        that kept casting, and is exactly analytic on those whose first batch escaped."""
        sup.setup_world(self.scene)
        sphere = sup.uv_sphere(location=(0, 0, 1.0))
        ground = sup.grid("Ground", size=4.0, cuts=8)
        objs = [sphere, ground]
        fixed = self.T.bake(self.bpy.context, objs, self.T.BakeSettings(order=3, samples=128, adaptive=False),
                            write=False)
        ada = self.T.bake(self.bpy.context, objs, self.T.BakeSettings(order=3, samples=128, tolerance=0.0),
                          write=False)
        self.assertEqual(fixed.rays_per_vertex, 128.0)
        self.assertLess(ada.rays_per_vertex, 128.0)
        for f, a in zip(fixed.objects, ada.objects):
            same = np.all(np.abs(f.transfer - a.transfer) < 1e-6, axis=1)
            self.assertGreater(same.mean(), 0.3)
            expected = sup.unoccluded_transfer(self.bpy.data.objects[f.name], self.bpy.context.evaluated_depsgraph_get(), 3)
            analytic = np.all(np.abs(a.transfer - expected) < 1e-6, axis=1)
            self.assertTrue(np.all(same | analytic))

    def test_error_against_reference_for_fewer_rays(self):
        sup.setup_world(self.scene)
        sphere = sup.uv_sphere(location=(0, 0, 1.0))
        ground = sup.grid("Ground", size=4.0, cuts=8)
        objs = [sphere, ground]

        def bake(**kw):
            r = self.T.bake(self.bpy.context, objs, self.T.BakeSettings(order=3, **kw), write=False)
            return np.concatenate([o.transfer for o in r.objects]), r

        ref, _ = bake(samples=2048, adaptive=False, seed=99)
        L = self.L.scene_lighting(self.scene)

        def err(T):
            return np.sqrt(np.mean(((T - ref) @ L) ** 2)) / np.sqrt(np.mean((ref @ L) ** 2))
        # One seed's ratio scatters 1.05-1.8 (both errors are noise): compare the means over four seeds.
        e_fixed, e_ada, rays = [], [], []
        for seed in range(4):
            fixed, _ = bake(samples=256, adaptive=False, seed=seed)
            ada, ra = bake(samples=256, seed=seed)
            e_fixed.append(err(fixed))
            e_ada.append(err(ada))
            rays.append(ra.rays_per_vertex)
        print(f"\nadaptive {np.mean(rays):.1f} rays/vertex error {np.mean(e_ada):.4f}; fixed 256: {np.mean(e_fixed):.4f}")
        self.assertLess(max(rays), 0.85 * 256)                  # every ground vertex sees the sphere here
        self.assertLess(np.mean(e_ada), 1.5 * np.mean(e_fixed))
        self.assertLess(np.mean(e_ada), 0.012)                  # 32 rays per vertex: 0.025-0.032

    def test_interreflected_adaptive(self):
        sup.setup_world(self.scene)
        walls = [sup.grid("Floor", size=2.0, cuts=4, mat=sup.diffuse_material("w", (0.8, 0.2, 0.2))),
                 sup.grid("Wall", size=2.0, cuts=4, location=(0, 1, 1), rotation=(math.pi / 2, 0, 0))]

        def bake(**kw):
            r = self.T.bake(self.bpy.context, walls, self.T.BakeSettings(order=3, mode='INTERREFLECTED', bounces=2,
                                                                         **kw), write=False)
            return np.concatenate([o.transfer for o in r.objects]), r
        ref, _ = bake(samples=1024, adaptive=False, seed=3)
        fixed, _ = bake(samples=128, adaptive=False)
        ada, ra = bake(samples=128)
        self.assertLessEqual(ra.rays_per_vertex, 128)
        L = self.L.scene_lighting(self.scene)

        def light(T):
            n = T.shape[0]
            return np.einsum("vck,kc->vc", T.reshape(n, 3, 9), L)

        def err(T):
            return np.sqrt(np.mean((light(T) - light(ref)) ** 2)) / np.sqrt(np.mean(light(ref) ** 2))
        self.assertLess(err(ada), 1.5 * err(fixed) + 0.003)
        # Bounced light is there (the red floor tints the wall's red channel).
        self.assertGreater(light(ada)[25:, 0].mean(), light(ada)[25:, 1].mean())


class TestAutoMode(AutoCase):
    def test_convex_isolated_object_needs_no_rays(self):
        sup.setup_world(self.scene)
        sphere = sup.uv_sphere()
        sup.select_only([sphere])
        res = self.T.bake(self.bpy.context, [sphere], self.T.BakeSettings(order=3, auto_mode=True))
        self.assertEqual(res.rays, 0)
        self.assertEqual(res.no_ray_objects, ["Sphere"])
        self.assertTrue(self.VS.read_meta(sphere.data)["no_rays"])

    def test_shadowed_or_concave_objects_cast(self):
        sup.setup_world(self.scene)
        sphere = sup.uv_sphere(location=(0, 0, 1.0))
        ground = sup.grid("Ground", size=4.0, cuts=4)
        res = self.T.bake(self.bpy.context, [sphere, ground], self.T.BakeSettings(order=3, auto_mode=True),
                          write=False)
        self.assertEqual(res.no_ray_objects, [], "the ground is in the sphere's lower hemispheres")
        self.scene.collection.objects.unlink(ground)
        self.bpy.context.view_layer.update()   # a stale view layer after unlink can crash the next bake (4.2)
        box = sup.closed_box(inward=True)
        res = self.T.bake(self.bpy.context, [box], self.T.BakeSettings(order=3, auto_mode=True), write=False)
        self.assertEqual(res.no_ray_objects, [], "an inward box sees itself")
        self.bpy.data.objects.remove(box)
        self.bpy.data.objects.remove(sphere)
        out_box = sup.closed_box("OutBox", inward=False)
        res = self.T.bake(self.bpy.context, [out_box], self.T.BakeSettings(order=3, auto_mode=True), write=False)
        self.assertEqual(res.no_ray_objects, ["OutBox"], "a convex box alone needs no rays")


    def test_convexity_check_finds_a_single_dent(self):
        """is_convex against an independent answer: a 4,000-vertex sphere is convex; pushing ONE vertex inward (a
        vertex neither sampled stage looks at) or outward makes it concave; a torus is concave."""
        A = harness.addon_module("bake.transfer.convex")

        def sphere(rings=40, segs=100):
            th = np.linspace(0, np.pi, rings + 1)[1:-1]
            ph = np.linspace(0, 2 * np.pi, segs, endpoint=False)
            P = np.concatenate([[[0, 0, 1.0]], np.stack([np.outer(np.sin(th), np.cos(ph)).ravel(),
                                np.outer(np.sin(th), np.sin(ph)).ravel(),
                                np.repeat(np.cos(th), segs)], axis=1), [[0, 0, -1.0]]])
            tris = []
            for r in range(rings - 2):
                for k in range(segs):
                    a, b = 1 + r * segs + k, 1 + r * segs + (k + 1) % segs
                    tris += [(a, a + segs, b), (b, a + segs, b + segs)]
            for k in range(segs):
                tris += [(0, 1 + k, 1 + (k + 1) % segs)]
                last = 1 + (rings - 2) * segs
                tris += [(last + k, len(P) - 1, last + (k + 1) % segs)]
            return P, np.array(tris)

        def normals(P, tris):
            n = np.cross(P[tris[:, 1]] - P[tris[:, 0]], P[tris[:, 2]] - P[tris[:, 0]])
            n /= np.linalg.norm(n, axis=1, keepdims=True)
            return np.where((np.einsum("ij,ij->i", n, P[tris].mean(axis=1)) < 0)[:, None], -n, n)

        P, tris = sphere()
        self.assertGreater(len(P), 3900)
        self.assertTrue(A.is_convex(P, tris, normals(P, tris), 1e-9))
        probe = 1777                                   # not one of the spread-out sample vertices
        self.assertNotIn(probe, A._spread(len(P)))
        for scale in (0.97, 1.03):
            Q = P.copy()
            Q[probe] *= scale
            self.assertFalse(A.is_convex(Q, tris, normals(Q, tris), 1e-9), scale)
        R, r = 1.0, 0.3                                 # a torus: concave on its inner side
        u, v = np.meshgrid(np.linspace(0, 2 * np.pi, 40, endpoint=False), np.linspace(0, 2 * np.pi, 20,
                                                                                  endpoint=False), indexing="ij")
        T = np.stack([(R + r * np.cos(v)) * np.cos(u), (R + r * np.cos(v)) * np.sin(u), r * np.sin(v)], -1)
        idx = np.arange(800).reshape(40, 20)
        a, b = idx, np.roll(idx, -1, 0)
        c, d = np.roll(idx, -1, 1), np.roll(b, -1, 1)
        tt = np.concatenate([np.stack([a, b, d], -1).reshape(-1, 3), np.stack([a, d, c], -1).reshape(-1, 3)])
        T = T.reshape(-1, 3)
        n = np.cross(T[tt[:, 1]] - T[tt[:, 0]], T[tt[:, 2]] - T[tt[:, 0]])
        self.assertFalse(A.is_convex(T, tt, n / np.linalg.norm(n, axis=1, keepdims=True), 1e-9))


class TestSunAgainstCycles(AutoCase):
    def test_sunrise_split_sun_vs_cycles(self):
        """Cycles Direct bake of a sphere on a plane under sunrise.exr: order 3 with the sun split out (its own
        shadow ray) against plain order 3 and order 5; and the isolated sphere (unshadowed) under 2%."""
        hdri_world(self.bpy, "sunrise")
        sphere = sup.uv_sphere(radius=0.5, location=(0, 0, 0.5), segments=24, rings=12)
        ground = sup.grid("Ground", size=4.0, cuts=12)
        objs = [sphere, ground]
        ref = np.concatenate([sup.cycles_bake(o, samples=128) for o in objs])
        scale = np.sqrt(np.mean(ref ** 2))
        errors = {}
        for split, order in ((False, 3), (False, 5), (True, 3)):
            sup.select_only(objs)
            self.assertEqual(self.bpy.ops.prt.world_to_sh(order=order, split_sun=split, force=True), {'FINISHED'})
            self.assertEqual(len(self.L.scene_suns(self.scene)), int(split))
            self.assertEqual(self.bpy.ops.prt.bake_transfer(order=order, samples=256, mode='SHADOWED'), {'FINISHED'})
            if split:
                meta = self.VS.read_meta(sphere.data)
                self.assertEqual((meta["suns"], meta["count"]), (1, 3), "the sun visibility fits in the padding")
            got = np.concatenate([sup.prt_lighting(o) for o in objs])
            errors[(split, order)] = np.sqrt(np.mean((got - ref) ** 2)) / scale
        print("\nsunrise, sphere on a plane, vs Cycles (relative RMS): " +
              ", ".join(f"order {o}{' + sun' if s else ''}: {e:.4f}" for (s, o), e in errors.items()))
        self.assertLess(errors[(True, 3)], 0.5 * errors[(False, 5)])
        self.assertLess(errors[(True, 3)], 0.06)
        self.assertGreater(errors[(False, 3)], 0.12)
        # The isolated sphere (no plane): unshadowed irradiance, order 3 + sun under 2%.
        self.scene.collection.objects.unlink(ground)
        self.bpy.context.view_layer.update()   # a stale view layer after unlink can crash the next bake (4.2)
        ref_s = sup.cycles_bake(sphere, samples=128)
        sup.select_only([sphere])
        self.bpy.ops.prt.bake_transfer(order=3, samples=64, mode='SHADOWED')
        got = sup.prt_lighting(sphere)
        e = np.sqrt(np.mean((got - ref_s) ** 2)) / np.sqrt(np.mean(ref_s ** 2))
        print(f"isolated sphere, order 3 + sun vs Cycles: {e:.4f}")
        self.assertLess(e, 0.02)
        # Shading: the material groups read the sun transfer and the shared group holds the flux.
        self.assertEqual(self.bpy.ops.prt.setup_shading(), {'FINISHED'})
        group = self.bpy.data.node_groups["PRT Lighting"]
        flux = [group.nodes["Sun0"].inputs[c].default_value for c in range(3)]
        np.testing.assert_allclose(flux, self.L.scene_suns(self.scene)[0][1], rtol=1e-5)
        tg = self.bpy.data.node_groups.get("PRT Transfer o3 scalar sun1")
        self.assertIsNotNone(tg)
        self.assertTrue(any(n.bl_idname == 'ShaderNodeGroup' and n.outputs.get("Sun0") is not None
                            and n.outputs["Sun0"].is_linked for n in tg.nodes))


class TestDaytimeSuns(AutoCase):
    def test_each_key_sun_gets_its_own_shadow_and_fades_linearly(self):
        """Daytime keys with Split Sun: each key's sun is an exact directional light with its own baked
        visibility, keyed to shine at its key only; lighting between keys is the linear blend; at a key the result
        matches a Cycles bake of that key's HDRI."""
        hdri_world(self.bpy, "sunrise")          # the world Cycles renders for the reference at frame 1
        sphere = sup.uv_sphere(radius=0.5, location=(0, 0, 0.5), segments=24, rings=12)
        ground = sup.grid("Ground", size=4.0, cuts=12)
        objs = [sphere, ground]
        ref = np.concatenate([sup.cycles_bake(o, samples=128) for o in objs])
        s = self.scene.prt
        s.split_sun = True
        for name, frame in (("sunrise", 1), ("sunset", 11)):
            k = s.time_keys.add()
            k.name, k.frame, k.filepath = name, frame, os.path.join(HDRI, f"{name}.exr")
        self.assertEqual(self.bpy.ops.prt.key_daytime(order=3), {'FINISHED'})
        suns = self.L.scene_suns(self.scene)
        self.assertEqual(len(suns), 2)
        D = harness.addon_module("bake.lighting.daytime")
        np.testing.assert_allclose(D.suns_at(1, 2)[1], 0.0)
        np.testing.assert_allclose(D.suns_at(11, 2)[0], 0.0)
        np.testing.assert_allclose(D.suns_at(1, 2)[0], suns[0][1], rtol=1e-5)
        sup.select_only(objs)
        self.assertEqual(self.bpy.ops.prt.bake_transfer(order=3, samples=256, mode='SHADOWED'), {'FINISHED'})
        self.assertEqual(self.VS.read_meta(sphere.data)["suns"], 2)
        lit = {}
        for frame in (1, 6, 11):
            self.scene.frame_set(frame)
            self.assertEqual(self.bpy.ops.prt.apply_lighting(), {'FINISHED'})
            lit[frame] = np.concatenate([sup.prt_lighting(o) for o in objs])
        np.testing.assert_allclose(lit[6], 0.5 * (lit[1] + lit[11]), rtol=1e-4, atol=1e-5)
        err = np.sqrt(np.mean((lit[1] - ref) ** 2)) / np.sqrt(np.mean(ref ** 2))
        print(f"\ndaytime key 1 (sunrise, order 3 + its sun) vs Cycles: {err:.4f}")
        self.assertLess(err, 0.06)
        self.assertGreater(np.abs(lit[11] - lit[1]).max(), 0.05, "the keys differ")


# ----------------------------------------------------------------------------------------------------------------
# The automatic order respects the renderers' limits

def sun_hdri(bpy, path, elevation_deg, rotation_deg, width=256):
    """Write an equirect EXR: a soft blue sky and a small bright sun (about 2.5 degrees across) at the given
    elevation, rotated from +Y towards +X (as the room's window faces +Y). Blender's mapping, row 0 at the bottom."""
    H, W = width // 2, width
    z = np.sin(((np.arange(H) + 0.5) / H - 0.5) * math.pi)[:, None]
    phi = ((0.5 - (np.arange(W) + 0.5) / W) * 2.0 * math.pi)[None, :]
    r = np.sqrt(1.0 - z * z)
    d = np.stack(np.broadcast_arrays(r * np.cos(phi), r * np.sin(phi), z), axis=-1)
    e, a = math.radians(elevation_deg), math.radians(rotation_deg)
    sun = np.array([math.sin(a) * math.cos(e), math.cos(a) * math.cos(e), math.sin(e)])
    sky = (0.02 + 0.03 * np.clip(d[..., 2], 0.0, 1.0))[..., None] * np.array([0.6, 0.75, 1.0])
    disc = (d @ sun > math.cos(math.radians(1.3)))[..., None] * np.array([4000.0, 3800.0, 3400.0])
    px = np.ones((H, W, 4), dtype=np.float32)
    px[..., :3] = sky + disc
    img = bpy.data.images.new("prt_sun_hdri", W, H, alpha=True, float_buffer=True)
    img.pixels.foreach_set(px.ravel())
    scene = bpy.context.scene            # Image.save() of 4.2 changes float values; save_render keeps them
    view, settings = scene.view_settings, scene.render.image_settings
    was = view.view_transform, settings.file_format, settings.color_depth
    view.view_transform, settings.file_format, settings.color_depth = 'Standard', 'OPEN_EXR', '32'
    img.save_render(path, scene=scene)
    view.view_transform, settings.file_format, settings.color_depth = was
    bpy.data.images.remove(img)
    return path


class TestRendererLimits(AutoCase):
    """The room with a sunny day keyed through its window (four HDRI keys, each with its sun split out) and a budget
    that no order the scene's renderer shows with four suns meets (half the keys' predicted error at that order);
    the automatic bake stays within the scene's engine and says what it cost."""

    def sunny_room(self, engine):
        import sys
        sys.path.insert(0, os.path.join(harness.ROOT, "bench"))
        import room
        self.scene.prt.auto_order, self.scene.prt.split_sun = True, True
        rm = room.build(quick=True)
        for name, frame, elevation, rotation, _strength in room.DAY:
            k = self.scene.prt.time_keys.add()
            k.name, k.frame = name, frame
            k.filepath = sun_hdri(self.bpy, harness.tmp_path(f"sun_{name}.exr"), elevation, rotation)
        self.assertEqual(self.bpy.ops.prt.key_daytime(), {'FINISHED'})
        self.assertEqual(len(self.L.scene_suns(self.scene)), 4)
        self.scene.render.engine = engine
        room.add_camera(self.scene)
        return rm

    def tight(self, limit):
        """A budget (percent) half the keys' predicted error at order ``limit``."""
        errs = harness.addon_module("bake.lighting.auto")._error_curve(self.scene, 16)[0]
        self.assertGreater(errs[limit - 1], 0.0)
        return 50.0 * float(errs[limit - 1])

    def plan(self, mode, budget):
        plan = harness.addon_module("bake.transfer.planning")
        return plan.build_plan(self.scene, self.T.BakeSettings(order=0, mode=mode, error_budget=budget))

    def bake(self, ob, budget, **kw):
        settings = self.T.BakeSettings(order=0, samples=16, error_budget=budget, **kw)
        plan = harness.addon_module("bake.transfer.planning").build_plan(self.scene, settings)
        self.T.bake(self.bpy.context, [ob], settings, plan=plan)
        return self.VS.read_meta(ob.data)

    def test_limits_as_measured(self):
        schema = harness.addon_module("bake.schema")
        self.assertEqual([schema.renderer_max_order('CYCLES', 3, s) for s in range(6)], [8] * 6)
        self.assertEqual(schema.renderer_max_order('CYCLES', 1, 4), 8)
        for engine in ('BLENDER_EEVEE', 'BLENDER_EEVEE_NEXT'):        # one rule: Set Up's materials render in both
            self.assertEqual([schema.renderer_max_order(engine, 3, s) for s in (0, 2, 3, 4)], [8] * 4)
            self.assertEqual(schema.renderer_max_order(engine, 1, 4), 8)
        self.assertIsNone(schema.renderer_max_order('BLENDER_WORKBENCH', 1, 0))
        self.assertIsNone(schema.cycles_note(8, 3, 4))
        self.assertEqual(schema.render_notes('CYCLES', 4, 3, 2), [], "order 4 RGB with 2 suns: 14 attributes")
        notes = schema.render_notes('BLENDER_EEVEE', 9, 3, 4)
        self.assertEqual(len(notes), 1)
        self.assertIn("Cycles renders RGB transfer with 4 split suns up to order 8", notes[0])
        # Past PRT's 12 of Eevee's 14 attributes a vertex bake is relit: said, not refused.
        self.assertEqual([schema.fits_attributes(4, 3, s) for s in (0, 1)], [True, False])
        self.assertEqual([schema.fits_attributes(o, 1) for o in (6, 7)], [True, False])
        self.assertIsNone(schema.eevee_note(4, 3))
        self.assertIn("needs 13 attributes, more than the 12", schema.eevee_note(4, 3, 1))

    def test_sunny_room_renders_in_cycles(self):
        rm = self.sunny_room('CYCLES')
        budget = self.tight(8)
        p = self.plan('INTERREFLECTED', budget)
        self.assertEqual((p.order, p.limit, len(p.suns)), (8, 8, 4))
        self.assertGreater(p.auto["capped"]["wanted"], 8, "the budget asks for more than Cycles renders")
        self.assertGreater(p.auto["predicted"], p.auto["capped"]["wanted_error"])
        sup.select_only([rm.floor])
        meta = self.bake(rm.floor, budget, mode='INTERREFLECTED', bounces=1)
        self.assertEqual((meta["order"], meta["suns"], meta["capped_by"]), (8, 4, "Cycles' shader stack"))
        self.assertEqual(meta["wanted_order"], p.auto["capped"]["wanted"])
        self.assertEqual(self.bpy.ops.prt.setup_shading(), {'FINISHED'})
        c = self.scene.cycles
        c.device, c.samples, c.use_denoising = 'CPU', 2, False
        r = self.scene.render
        r.resolution_x, r.resolution_y, r.resolution_percentage = 48, 27, 100
        r.filepath = harness.tmp_path("sunny_room.png")
        self.scene.frame_set(25)
        with harness.CapturedOutput() as log:
            self.bpy.ops.render.render(write_still=True)
        self.assertNotIn("SVM stack", log.text)
        img = self.bpy.data.images.load(r.filepath)
        px = np.array(img.pixels[:]).reshape(r.resolution_y, r.resolution_x, 4)
        floor_rows = px[: r.resolution_y // 3, :, :3]          # the bottom of the picture: the lit floor
        print(f"\nsunny room in Cycles: floor rows mean {floor_rows.mean():.4f}, max {floor_rows.max():.4f}")
        self.assertGreater(float(floor_rows.mean()), 0.004, "the PRT floor renders, not black")
        self.assertGreater(float(floor_rows.max()), 0.1, "the sun patch on the floor")

    def test_split_keys_are_judged_with_exact_suns(self):
        """With each key's sun split out, the order is judged on the rest of the sky (the suns are exact): the plan
        is shadow-aware from a low lighting order, and each key's lighting holds its own sun's flux only."""
        self.sunny_room('CYCLES')
        p = self.plan('INTERREFLECTED', 2.0)
        self.assertTrue(p.shadow_aware)
        self.assertLess(p.auto["lighting_order"], 8)
        self.assertEqual(len(p.lightings), 4)
        suns = self.L.scene_suns(self.scene)
        for j, (L, F) in enumerate(p.lightings):
            self.assertEqual(L.shape, (64, 3))
            np.testing.assert_allclose(F[j], suns[j][1], rtol=1e-5)
            self.assertEqual(float(np.abs(np.delete(F, j, axis=0)).max()), 0.0)

    def test_eevee_plan_keeps_the_one_rule(self):
        """An Eevee scene's automatic order is capped like a Cycles scene's (vertex bakes past Eevee's attributes are
        relit), never at Eevee's attribute count."""
        rm = self.sunny_room('BLENDER_EEVEE' if self.bpy.app.version >= (5, 0, 0) else 'BLENDER_EEVEE_NEXT')
        p = self.plan('INTERREFLECTED', self.tight(3))
        self.assertGreater(p.order, 3)
        self.assertLessEqual(p.order, 8)
        meta = self.bake(rm.floor, self.tight(7), mode='SHADOWED')
        self.assertGreaterEqual(meta["order"], 7)                  # was capped at 7 by Eevee's 14 attributes
        self.assertIn(meta.get("capped_by", "Cycles' shader stack"), ("Cycles' shader stack",))
        plan = harness.addon_module("bake.transfer.planning")
        fixed = plan.build_plan(self.scene, self.T.BakeSettings(order=5, mode='INTERREFLECTED'))
        self.assertEqual(fixed.notes, [])


if __name__ == "__main__":
    unittest.main()

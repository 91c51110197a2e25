"""Transfer bakes against Cycles as the ground truth (small meshes, few samples: ~30 s in all).

The world is band-limited to order 3 (see test_bake_support), so with order-3 lighting the remaining error is the
transfer's Monte-Carlo error plus Cycles noise (~1-2 % at 128-256 spp), and, for interreflection, the bounce count
and per-vertex interpolation.
"""

import unittest

import numpy as np

import harness
import test_bake_support as sup


class CyclesCase(unittest.TestCase):
    @classmethod
    def setUpClass(cls):
        harness.ensure_addon()
        import bpy
        cls.bpy = bpy
        cls.transfer = harness.addon_module('bake.transfer.engine')
        cls.vertex_store = harness.addon_module('bake.store.vertex_store')
        cls.lighting = harness.addon_module('bake.lighting.lighting')

    def bake(self, objects, **kw):
        sup.select_only(objects)
        r = self.bpy.ops.prt.bake_transfer(**kw)
        self.assertEqual(r, {'FINISHED'})


class TestUnshadowedSphere(CyclesCase):
    def test_isolated_sphere(self):
        scene = harness.reset()
        sup.setup_world(scene)
        mat = sup.diffuse_material("white")
        sphere = sup.uv_sphere(mat=mat)
        self.bake([sphere], mode='UNSHADOWED', order=3)
        ours = sup.prt_lighting(sphere)
        # Analytic: lighting = irradiance(L)(n) / pi at the vertex normals.
        from bl_ext.prt_dev.prt_bake import sh  # noqa: the add-on's own sh package
        L = self.lighting.scene_lighting(scene)
        nrm = np.array([v.normal for v in sphere.data.vertices])
        analytic = sh.evaluate(sh.irradiance(L), nrm) / np.pi
        np.testing.assert_allclose(ours, analytic, rtol=1e-5, atol=1e-5)
        ref = sup.cycles_bake(sphere, samples=256)
        err = sup.rel_rms(ours, ref)
        print(f"\nunshadowed sphere vs Cycles Direct 256 spp: {err * 100:.2f} %")
        self.assertLess(err, 0.03)


class TestShadowedConvergence(CyclesCase):
    def test_sphere_on_plane(self):
        scene = harness.reset()
        sup.setup_world(scene)
        mat = sup.diffuse_material("white")
        sphere = sup.uv_sphere(location=(0, 0, 1.0), mat=mat)
        ground = sup.grid("Ground", size=6.0, cuts=12, mat=mat)
        refs = [sup.cycles_bake(o, samples=256) for o in (sphere, ground)]
        unshadowed = []
        self.bake([sphere, ground], mode='UNSHADOWED', order=3)
        unshadowed = [sup.prt_lighting(o) for o in (sphere, ground)]
        err_u = sup.rel_rms(np.concatenate(unshadowed), np.concatenate(refs))
        table = []
        for samples in (4, 16, 256):
            self.bake([sphere, ground], mode='SHADOWED', order=3, samples=samples)
            ours = np.concatenate([sup.prt_lighting(o) for o in (sphere, ground)])
            table.append((samples, sup.rel_rms(ours, np.concatenate(refs))))
        print("\nshadowed sphere on plane vs Cycles Direct 256 spp (order 3, band-limited world)")
        print(f"  unshadowed transfer: {err_u * 100:6.2f} %")
        for s, e in table:
            print(f"  {s:4d} samples: {e * 100:6.2f} %")
        errs = [e for _, e in table]
        self.assertLess(errs[-1], errs[0])
        self.assertLess(errs[-1], 0.03)
        self.assertLess(errs[-1], err_u / 3)


class TestInterreflectedCornell(CyclesCase):
    def test_cornell_box(self):
        scene = harness.reset()
        sup.setup_world(scene, strength=2.0)
        white = sup.diffuse_material("white", (0.8, 0.8, 0.8))
        red = sup.diffuse_material("red", (0.8, 0.05, 0.05))
        green = sup.diffuse_material("green", (0.05, 0.8, 0.05))
        h = np.pi / 2
        # Open front (-Y) and open top; walls face inwards, 1 unit from the center.
        floor = sup.grid("Floor", size=2.0, cuts=8, mat=white)
        back = sup.grid("Back", size=2.0, cuts=8, location=(0, 1, 1), rotation=(h, 0, 0), mat=white)
        left = sup.grid("Left", size=2.0, cuts=8, location=(-1, 0, 1), rotation=(0, h, 0), mat=red)
        right = sup.grid("Right", size=2.0, cuts=8, location=(1, 0, 1), rotation=(0, -h, 0), mat=green)
        walls = [floor, back, left, right]
        passes = {'DIRECT', 'INDIRECT'}
        refs = [sup.cycles_bake(o, samples=128, passes=passes, diffuse_bounces=3) for o in walls]
        # Interior vertices only: the edges where walls meet are ambiguous for both renderers.
        masks = []
        for o in walls:
            co = np.array([v.co for v in o.data.vertices])
            masks.append(np.all(np.abs(co[:, :2]) < 0.99, axis=1))
        mask = np.concatenate(masks)
        ref = np.concatenate(refs)
        self.bake(walls, mode='SHADOWED', order=3, samples=128)
        shadowed = np.concatenate([sup.prt_lighting(o) for o in walls])
        self.bake(walls, mode='INTERREFLECTED', order=3, samples=128, bounces=3)
        inter = np.concatenate([sup.prt_lighting(o) for o in walls])
        e_s = sup.rel_rms(shadowed, ref, mask)
        e_i = sup.rel_rms(inter, ref, mask)
        print(f"\nCornell box vs Cycles Direct+Indirect 128 spp: shadowed {e_s * 100:.2f} %, "
              f"interreflected (3 bounces) {e_i * 100:.2f} %")
        self.assertLess(e_i, e_s / 2)
        self.assertLess(e_i, 0.08)
        # Colour bleeding: floor vertices near the red wall (x < -0.5) get more red than green, and vice versa.
        fl = inter[:len(floor.data.vertices)]
        co = np.array([v.co for v in floor.data.vertices])
        near_red = (co[:, 0] < -0.5) & (np.abs(co[:, 1]) < 0.9) & (co[:, 0] > -0.99)
        near_green = (co[:, 0] > 0.5) & (np.abs(co[:, 1]) < 0.9) & (co[:, 0] < 0.99)
        r_red, g_red = fl[near_red, 0].mean(), fl[near_red, 1].mean()
        r_grn, g_grn = fl[near_green, 0].mean(), fl[near_green, 1].mean()
        ref_fl = refs[0]
        print(f"  floor near red wall: R/G ours {r_red / g_red:.3f} Cycles "
              f"{ref_fl[near_red, 0].mean() / ref_fl[near_red, 1].mean():.3f}; near green wall: G/R ours "
              f"{g_grn / r_grn:.3f} Cycles {ref_fl[near_green, 1].mean() / ref_fl[near_green, 0].mean():.3f}")
        self.assertGreater(r_red, 1.03 * g_red)
        self.assertGreater(g_grn, 1.03 * r_grn)



class TestSplitSunInterreflected(CyclesCase):
    def test_sun_bounces_and_albedo_from_the_bsdf(self):
        """Under sunrise.exr with its sun split out: a floor next to a red wall, interreflected (2 bounces) against
        Cycles Direct+Indirect. The wall's viewport color (diffuse_color) is green while its BSDF is red: Cycles
        bleeds red, and so must the bake (the BSDF color comes first in the albedo lookup)."""
        import test_auto
        scene = harness.reset()
        test_auto.hdri_world(self.bpy, "sunrise")
        white = sup.diffuse_material("white", (0.8, 0.8, 0.8))
        red = sup.diffuse_material("red", (0.8, 0.05, 0.05))
        red.diffuse_color = (0.05, 0.8, 0.05, 1.0)        # differs from the BSDF: a wrong lookup bleeds green
        h = np.pi / 2
        floor = sup.grid("Floor", size=2.0, cuts=8, mat=white)
        wall = sup.grid("Wall", size=2.0, cuts=8, location=(-1, 0, 1), rotation=(0, h, 0), mat=red)
        objs = [floor, wall]
        refs = [sup.cycles_bake(o, samples=64, passes={'DIRECT', 'INDIRECT'}, diffuse_bounces=2) for o in objs]
        co = [np.array([v.co for v in o.data.vertices]) for o in objs]
        mask = np.concatenate([np.all(np.abs(c[:, :2]) < 0.99, axis=1) for c in co])
        ref = np.concatenate(refs)
        sup.select_only(objs)
        self.assertEqual(self.bpy.ops.prt.world_to_sh(order=3, split_sun=True, force=True), {'FINISHED'})
        self.assertEqual(len(self.lighting.scene_suns(scene)), 1)
        got = {}
        for mode in ('SHADOWED', 'INTERREFLECTED'):
            self.bake(objs, mode=mode, order=3, samples=64, bounces=2)
            self.assertEqual(self.vertex_store.read_meta(floor.data)["suns"], 1)
            got[mode] = np.concatenate([sup.prt_lighting(o) for o in objs])
        e_s, e_i = (sup.rel_rms(got[m], ref, mask) for m in ('SHADOWED', 'INTERREFLECTED'))
        near = (co[0][:, 0] < -0.5) & (co[0][:, 0] > -0.99) & (np.abs(co[0][:, 1]) < 0.9)
        fl, rf = got['INTERREFLECTED'][:len(co[0])], refs[0]
        ours_rg, cyc_rg = fl[near, 0].mean() / fl[near, 1].mean(), rf[near, 0].mean() / rf[near, 1].mean()
        print(f"\nsunrise + split sun, floor and red wall vs Cycles Direct+Indirect 64 spp (relative RMS): "
              f"shadowed {e_s * 100:.2f} %, interreflected {e_i * 100:.2f} %; floor near the wall R/G ours "
              f"{ours_rg:.3f}, Cycles {cyc_rg:.3f}")
        self.assertLess(e_i, 0.06)
        self.assertLess(e_i, e_s / 2)
        self.assertGreater(cyc_rg, 1.05, "the test needs visible bleeding")
        self.assertAlmostEqual(ours_rg, cyc_rg, delta=0.25 * (cyc_rg - 1.0))


if __name__ == "__main__":
    unittest.main()

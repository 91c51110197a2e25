"""The defaults are the automatic flow: a new scene, the panel and the operators called without settings use Auto
Order (2% budget), Split Sun and adaptive samples, and the reports say what was chosen.

Measured for the choice (README, bench/bench_auto.py): the automatic flow is the better setting almost everywhere
(a sphere on a plane under sunrise: 1.8% with 7 attributes against 7.6% with 13 at a fixed order 7).
"""

import os
import unittest

import harness
import test_bake_support as sup

HDRI = os.path.join(harness.DATA, "hdri")


class TestAutomaticDefaults(unittest.TestCase):
    def setUp(self):
        self.bpy = harness.import_bpy()
        harness.ensure_addon()
        self.scene = harness.reset(automatic=True)
        self.lighting = harness.addon_module("bake.lighting")
        self.transfer = harness.addon_module("bake.transfer")

    def test_new_scene_settings(self):
        s = self.scene.prt
        self.assertTrue(s.auto_order)
        self.assertTrue(s.split_sun)
        self.assertTrue(s.bake_adaptive)
        self.assertTrue(s.bake_denoise)
        self.assertEqual(s.bake_samples, 256)
        self.assertAlmostEqual(s.error_budget, 2.0)

    def test_operators_without_settings_run_the_automatic_flow(self):
        bpy = self.bpy
        ball = sup.uv_sphere("Ball", 1.0, (0, 0, 1.01), segments=16, rings=8)
        ground = sup.grid("Ground", size=6.0, cuts=6)
        r = bpy.ops.prt.load_hdri(filepath=os.path.join(HDRI, "sunrise.exr"))
        self.assertEqual(r, {'FINISHED'})
        # Auto Order stores at least 8 bands; Split Sun takes sunrise's sun out (it lowers the error there).
        self.assertGreaterEqual(self.lighting.lighting_order(self.scene), 8)
        suns = self.lighting.scene_suns(self.scene)
        self.assertEqual(len(suns), 1)
        self.assertGreater(float(suns[0][1].sum()), 0.0)
        sup.select_only([ball, ground], active=ball)
        r = bpy.ops.prt.bake_transfer()
        self.assertEqual(r, {'FINISHED'})
        meta = self.transfer.read_meta(ball.data)
        self.assertTrue(meta.get("auto_order"))
        self.assertEqual(int(meta["suns"]), 1)
        self.assertTrue(meta.get("adaptive"))
        self.assertTrue(meta.get("denoised"))
        self.assertLess(int(meta["order"]), 9)          # chosen, not the fixed order-8 cast
        self.assertGreaterEqual(int(meta["order"]), 2)


if __name__ == "__main__":
    unittest.main()

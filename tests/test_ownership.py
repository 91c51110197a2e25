"""Bakes own their data: re-bakes after Set Up measure the user's materials, copies and renames keep every bake's
data (the cases of the "bakes own their data" issue, each failing before its fix)."""

import unittest

import numpy as np

import harness
import test_bake_support as sup
from test_eevee import uv_grid


class OwnershipCase(unittest.TestCase):
    @classmethod
    def setUpClass(cls):
        harness.ensure_addon()
        cls.T = harness.addon_module("bake.transfer")
        cls.images = harness.addon_module("bake.images")
        cls.lm = harness.addon_module("bake.lightmap")

    def setUp(self):
        self.scene = harness.reset()
        sup.setup_world(self.scene)
        self.ground = uv_grid("Ground", (0, 0, 0), sup.diffuse_material("ground", (0.8, 0.8, 0.8)))
        self.ground.scale = (4, 4, 1)
        self.sphere = sup.uv_sphere("Sphere", 0.5, (0, 0, 0.6), mat=sup.diffuse_material("red", (0.8, 0.2, 0.1)))
        sup.bpy().context.view_layer.update()

    def bake(self, objs, **kw):
        b = sup.bpy()
        sup.select_only(objs)
        args = dict(mode='INTERREFLECTED', order=3, samples=32, bounces=1, adaptive=False, denoise=False)
        args.update(kw)
        with harness.CapturedOutput() as out:
            self.assertEqual(b.ops.prt.bake_transfer(**args), {'FINISHED'})
        return out.text


class TestRebakeAfterSetUp(OwnershipCase):
    def test_rebake_measures_the_original_materials(self):
        """Was a bug (bake/albedo.py, bake/mesh.py): after Set Up an Interreflected re-bake measured the PRT
        materials (emission shaders) as the scene's materials: the lighting was baked into itself (with the world
        at strength 0 the ground still got light) and light maps warned of emitters. Now the re-bake is the same
        bake as before Set Up, value for value."""
        b = sup.bpy()
        self.bake([self.ground, self.sphere])
        before = self.T.read_transfer(self.ground.data)[0].copy(), self.T.read_transfer(self.sphere.data)[0].copy()
        sup.select_only([self.ground, self.sphere])
        self.assertEqual(b.ops.prt.setup_shading(glossy=False), {'FINISHED'})
        self.assertTrue(all(s.material.get("prt_layout") for s in self.ground.material_slots))
        log = self.bake([self.ground, self.sphere])
        self.assertNotIn("emit", log.lower())
        np.testing.assert_array_equal(self.T.read_transfer(self.ground.data)[0], before[0])
        np.testing.assert_array_equal(self.T.read_transfer(self.sphere.data)[0], before[1])
        # With no light at all nothing is lit: nothing of the old lighting comes back through the materials.
        self.scene.prt.strength = 0.0
        sup.select_only([self.ground, self.sphere])
        self.bake([self.ground, self.sphere])
        sup.select_only([self.ground, self.sphere])
        self.assertEqual(b.ops.prt.apply_lighting(), {'FINISHED'})
        self.assertEqual(float(np.abs(sup.prt_lighting(self.ground)).max()), 0.0)

    def test_light_map_rebake_after_set_up(self):
        """The same on a light map (Target Auto: the ground to texels, the sphere, without a UV map, to vertices):
        no false "emitters' light is left out", the same light map."""
        b = sup.bpy()
        both = [self.ground, self.sphere]
        self.bake(both, target='AUTO', resolution=16, texel_density=0.0)
        self.assertTrue(self.lm.is_baked(self.ground.data))
        before = self.lm.read_transfer(self.ground.data)[0].copy()
        sup.select_only(both)
        self.assertEqual(b.ops.prt.setup_shading(glossy=False), {'FINISHED'})
        log = self.bake(both, target='AUTO', resolution=16, texel_density=0.0)
        self.assertNotIn("emit", log.lower())
        np.testing.assert_array_equal(self.lm.read_transfer(self.ground.data)[0], before)


if __name__ == "__main__":
    unittest.main()

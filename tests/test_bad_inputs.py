"""Bad numbers a user can type are refused or said, never used silently (#30 item 9): a negative or NaN Texels per
Metre; infinite and negative emission strengths as Cycles renders them."""

import math
import unittest

import numpy as np

import harness
import test_bake_support as sup
import test_robustness_support as R
from test_content import emission_material
from test_lightmap import plane_with_uv
from test_shading import constant_sky


class BadInputs(unittest.TestCase):
    def setUp(self):
        harness.ensure_addon()
        self.b = sup.bpy()
        self.scene = constant_sky(self.b, 0.5, order=2)

    def run_bake(self, objects, **kw):
        sup.select_only(objects)
        return R.reported(self.b.ops.prt.bake_transfer, **kw)

    def test_texel_density_must_be_zero_or_more(self):
        floor = plane_with_uv("Floor", size=2.0)
        floor.data.materials.append(sup.diffuse_material("floor"))
        for density in (-1.0, float("nan")):
            with self.subTest(density=density):
                result, text = self.run_bake([floor], mode='SHADOWED', order=2, samples=16, target='TEXELS',
                                             texel_density=density)
                self.assertEqual(result, {'CANCELLED'})
                self.assertIn("Texels per Metre must be", text)
                self.assertIsNone(harness.addon_module("bake.store.images").read_meta(floor.data))
        self.scene.prt.bake_texel_density = -3.0       # the scene's setting typed below 0: refused, not clamped
        self.assertEqual(self.scene.prt.bake_texel_density, -3.0)
        result, text = self.run_bake([floor], mode='SHADOWED', order=2, samples=16, target='TEXELS')
        self.assertEqual(result, {'CANCELLED'})
        self.assertIn("Texels per Metre must be a number of 0 or more", text)

    def test_emission_strengths_as_cycles_renders_them(self):
        """An infinite Strength (Blender stores it as the largest float32; Cycles shows no light) is left out with a
        warning; a negative one is negative light in Cycles (measured: -2 gives -0.4x the light of 5) and in the
        bake."""
        ground = sup.grid("Ground", size=4.0, cuts=8, mat=sup.diffuse_material("ground"))
        lamp = sup.grid("Panel", size=1.0, cuts=2, mat=emission_material("panel", (1.0, 0.9, 0.8), 0.0))
        lamp.location.z, lamp.rotation_euler.x = 1.0, math.pi       # facing the ground
        self.b.context.view_layer.update()
        node = lamp.data.materials[0].node_tree.nodes["Emission"]
        args = dict(mode='INTERREFLECTED', order=2, samples=64, target='VERTICES', adaptive=False)
        lit = {}
        for strength in (0.0, 5.0, -2.0, float("inf")):
            node.inputs["Strength"].default_value = strength
            result, text = self.run_bake([ground], **args)
            self.assertEqual(result, {'FINISHED'})
            lit[strength] = sup.prt_lighting(ground)
            said = "'Panel': material 'panel' has a NaN or infinite emission Strength" in text
            self.assertEqual(said, strength == float("inf"), text)
        glow = lit[5.0] - lit[0.0]
        self.assertGreater(float(glow.mean()), 0.05)
        np.testing.assert_allclose(lit[-2.0] - lit[0.0], -0.4 * glow, atol=1e-5)
        np.testing.assert_allclose(lit[float("inf")], lit[0.0], atol=1e-5)


if __name__ == "__main__":
    unittest.main()

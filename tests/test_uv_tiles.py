"""Light maps and UV maps that leave the 0-1 square (#30 item 6, #34): a UDIM-style tile or a map spanning 0-2 named
for the bake is refused (naming the object and the fix, the earlier light map kept as it was); not named, the light
map goes over a UV map made for it ("PRT UV", Target Texels and Auto); a few triangles past an edge (Spot's UV map reaches u = -0.05) bake with a warning;
the pure check's tolerance; a light map whose UV map was edited or removed is out of date."""

import unittest

import numpy as np

import harness
import test_bake_support as sup
import test_robustness_support as R
from test_lightmap import plane_with_uv
from test_shading import constant_sky


def shift_uvs(ob, scale=1.0, offset=(0.0, 0.0)):
    uv = ob.data.uv_layers.active.data
    co = np.empty(2 * len(uv), np.float32)
    uv.foreach_get("uv", co)
    co = co.reshape(-1, 2) * scale + np.asarray(offset, np.float32)
    uv.foreach_set("uv", co.ravel())
    ob.data.update()


class UnitSquareCheck(unittest.TestCase):
    def test_tolerance(self):
        harness.ensure_addon()
        texels = harness.addon_module("bake.scene.texels")
        tri = np.array([[[0.0, 0.0], [1.0, 0.0], [1.0, 1.0]],
                        [[0.0, 0.0], [1.0 + 5e-5, 0.0], [1.0, 1.0]],      # unwrap rounding: inside
                        [[0.5, 0.5], [1.2, 0.5], [0.5, 0.9]],             # past the right edge
                        [[1.1, 0.1], [1.9, 0.1], [1.5, 0.9]],             # the next UDIM tile
                        [[-0.01, 0.2], [0.3, 0.2], [0.2, 0.4]]])
        np.testing.assert_array_equal(texels.outside_unit_square(tri), [False, False, True, True, True])
        np.testing.assert_array_equal(texels.outside_unit_square(tri, area3d=[1, 1, 0, 1, 1]),
                                      [False, False, False, True, True])


class UvTilesBake(unittest.TestCase):
    def setUp(self):
        harness.ensure_addon()
        self.b = sup.bpy()
        self.scene = constant_sky(self.b, 0.5)
        self.plane = plane_with_uv("Floor", size=2.0)
        self.plane.data.materials.append(sup.diffuse_material("floor"))
        self.images = harness.addon_module("bake.store.images")

    def bake(self, target, **kw):
        sup.select_only([self.plane])
        return R.reported(self.b.ops.prt.bake_transfer, mode='SHADOWED', order=2, samples=16, target=target,
                          resolution=16, **kw)

    def test_named_map_refused_and_the_earlier_light_map_kept(self):
        """A UV map past 0-1 named explicitly is refused (the bake does not pick another behind the user's back)."""
        self.assertEqual(self.bake('TEXELS')[0], {'FINISHED'})
        before = dict(self.images.read_meta(self.plane.data))
        pixels = [self.images.image_pixels(self.b.data.images[n]).copy() for n in before["images"]]
        for name, scale, offset in (("spanning 0-2", 2.0, (0.0, 0.0)), ("UDIM tile 1002", 1.0, (1.0, 0.0))):
            with self.subTest(name):
                shift_uvs(self.plane, scale, offset)
                try:
                    result, text = self.bake('TEXELS', uv_map="UVMap")
                finally:
                    shift_uvs(self.plane, 1.0 / scale, (-offset[0] / scale, -offset[1] / scale))
                self.assertEqual(result, {'CANCELLED'})
                self.assertIn("'Floor' (UV map 'UVMap'): 2 triangles lie outside the 0-1 UV square", text)
                self.assertIn("bake it to vertices", text)
                self.assertEqual(dict(self.images.read_meta(self.plane.data)), before)
                for n, px in zip(before["images"], pixels):
                    np.testing.assert_array_equal(self.images.image_pixels(self.b.data.images[n]), px)

    def test_unnamed_map_past_the_square_gets_a_map_of_its_own(self):
        """Not named (the panel's default): a UDIM tile bakes over "PRT UV", a UV map made for the light map; the
        object's own map stays as it was."""
        shift_uvs(self.plane, 1.0, (1.0, 0.0))
        own = np.empty(2 * len(self.plane.data.loops), np.float32)
        self.plane.data.uv_layers["UVMap"].data.foreach_get("uv", own)
        result, text = self.bake('TEXELS')
        self.assertEqual(result, {'FINISHED'})
        self.assertIn("'Floor': light map over 'PRT UV', a UV map made for it (its UV map 'UVMap' lies outside "
                      "the 0-1 square", text)
        self.assertEqual(self.images.read_meta(self.plane.data)["uv_map"], "PRT UV")
        after = np.empty_like(own)
        self.plane.data.uv_layers["UVMap"].data.foreach_get("uv", after)
        np.testing.assert_array_equal(after, own)

    def test_a_few_triangles_past_an_edge_bake_with_a_warning(self):
        self.b.data.objects.remove(self.plane)
        self.b.ops.mesh.primitive_grid_add(x_subdivisions=21, y_subdivisions=21, size=2.0)   # 400 quads
        self.plane = self.b.context.active_object
        self.plane.name = "Floor"
        self.plane.data.materials.append(sup.diffuse_material("floor"))
        uv = self.plane.data.uv_layers.active.data
        corner = min(range(len(uv)), key=lambda i: uv[i].uv[0] + uv[i].uv[1])
        uv[corner].uv = (-0.05, 0.0)                 # one quad's corner past the edge: 0.25% of the surface
        result, text = self.bake('TEXELS')
        self.assertEqual(result, {'FINISHED'})
        self.assertIn("'Floor' (UV map 'UVMap'): ", text)
        self.assertIn("triangles reach past the 0-1 UV square", text)
        self.assertIsNotNone(self.images.read_meta(self.plane.data))

    def test_edited_or_removed_uv_map_is_out_of_date(self):
        """#30 item 8: a light map baked over a UV map no longer matches it once the UVs are edited or the map is
        removed or renamed; a rename of the object changes nothing."""
        status = harness.addon_module("bake.state.status")
        self.assertEqual(self.bake('TEXELS')[0], {'FINISHED'})
        self.assertEqual(status.object_state(self.scene, self.plane)[1], 'CHECKMARK')
        self.plane.name = "Renamed floor"
        self.assertEqual(status.object_state(self.scene, self.plane)[1], 'CHECKMARK')
        shift_uvs(self.plane, 0.9, (0.05, 0.05))
        text, icon = status.object_state(self.scene, self.plane)
        self.assertEqual(icon, 'ERROR')
        self.assertIn("its UV map 'UVMap' was edited", text)
        shift_uvs(self.plane, 1 / 0.9, (-0.05 / 0.9, -0.05 / 0.9))
        self.assertEqual(status.object_state(self.scene, self.plane)[1], 'CHECKMARK')
        self.plane.data.uv_layers.active.name = "Other"
        text, icon = status.object_state(self.scene, self.plane)
        self.assertEqual(icon, 'ERROR')
        self.assertIn("its UV map 'UVMap' was removed or renamed", text)

    def test_auto_makes_a_map_for_a_sparse_object(self):
        shift_uvs(self.plane, 2.0)
        sup.select_only([self.plane])
        result, text = self.bake('AUTO', texel_density=0.0)
        self.assertEqual(result, {'FINISHED'})
        self.assertEqual(self.images.read_meta(self.plane.data)["uv_map"], "PRT UV")
        self.assertIn("over a UV map made for it: its UV map 'UVMap' lies outside the 0-1 square", text)


if __name__ == "__main__":
    unittest.main()

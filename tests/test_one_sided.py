"""One-sided planes in light maps (#35's first defect): a texel that sees the back of a one-sided plane at a
distance (an awning or roof seen from below, a panel with a window) is an occluder's shadow, as Cycles renders it,
not a texel inside geometry; the texels under a box standing on the ground stay filled from their neighbours
(test_lightmap's wall test)."""

import unittest

import numpy as np

import harness
import test_bake_support as sup
from test_lightmap import cycles_image_bake, plane_with_uv
from test_shading import constant_sky


def awning(name, size=2.4, height=1.0, facing_up=True):
    """A one-sided 3 x 3-quad plane with the middle quad cut out (a window), ``height`` above the ground."""
    def build(bm, bmesh):
        bmesh.ops.create_grid(bm, x_segments=3, y_segments=3, size=size / 2)
        bm.faces.ensure_lookup_table()
        middle = min(bm.faces, key=lambda f: f.calc_center_median().length)
        bmesh.ops.delete(bm, geom=[middle], context='FACES_ONLY')
        if not facing_up:
            bmesh.ops.reverse_faces(bm, faces=bm.faces[:])
    ob = sup.bmesh_object(name, build, mat=sup.diffuse_material(name, (0.5, 0.5, 0.5)))
    ob.location = (0.2, -0.1, height)
    return ob


class OneSidedPlanes(unittest.TestCase):
    R = 32

    def setUp(self):
        harness.ensure_addon()
        self.b = sup.bpy()
        self.scene = constant_sky(self.b, 1.0, order=4)
        self.ground = plane_with_uv("Ground", size=4.0)
        self.ground.data.materials.append(sup.diffuse_material("ground"))
        self.images = harness.addon_module("bake.store.images")

    def light_map(self):
        sup.select_only([self.ground])
        self.assertEqual(self.b.ops.prt.bake_transfer(mode='SHADOWED', order=4, samples=256, target='TEXELS',
                                                      resolution=self.R, adaptive=False), {'FINISHED'})
        self.assertEqual(self.b.ops.prt.apply_lighting(), {'FINISHED'})
        meta = self.images.read_meta(self.ground.data)
        ours = self.images.image_pixels(self.b.data.images["Ground PRT lighting"])[:, :3].astype(np.float64)
        return ours, int(meta["invalid_filled"])

    def test_awning_seen_from_below_against_cycles(self):
        """The awning's back toward the ground (one-sided, as modelled) and its front toward it: both light maps
        within 4% of Cycles, with no texel taken for inside geometry (before: most texels under the awning were
        filled from lit neighbours)."""
        errors = {}
        for facing_up in (True, False):
            ob = awning("Awning", facing_up=facing_up)
            self.b.context.view_layer.update()
            ours, filled = self.light_map()
            ref = cycles_image_bake(self.ground, self.R, samples=256)
            errors[facing_up] = sup.rel_rms(ours, ref)
            print(f"\nawning {'back' if facing_up else 'front'} toward the ground: {100 * errors[facing_up]:.2f}% "
                  f"against Cycles, {filled} texels filled")
            self.assertEqual(filled, 0)
            shade = ref.sum(axis=1) < 0.75 * ref.sum(axis=1).max()
            self.assertGreater(int(shade.sum()), 100, "the awning shades the ground")
            self.assertLess(sup.rel_rms(ours[shade], ref[shade]), 0.06)
            self.b.data.objects.remove(ob)
        self.assertLess(errors[True], 0.04)
        self.assertLess(abs(errors[True] - errors[False]), 0.01)


if __name__ == "__main__":
    unittest.main()

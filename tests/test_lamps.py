"""The scene's Sun lamps light PRT objects as Cycles lights them: exact directional lights with their Angle as the
disc, shadows baked per vertex, Strength and Color live (no re-bake), a turned lamp out of date; other lamps named.

Scene: a 4 m ground (17 x 17 vertices) with a 1 m box standing on it, a dim grey world (0.05) and one Sun lamp
(Strength 3, warm color) at 40 degrees elevation. References are Cycles Diffuse bakes (Direct, 256 spp) of the same
scene.
"""

import math
import unittest

import numpy as np

import harness
import test_bake_support as sup
import test_robustness_support as R
from test_shading import constant_world


def box(name, size=1.0):
    b = sup.bpy()
    import bmesh
    me = b.data.meshes.new(name)
    bm = bmesh.new()
    bmesh.ops.create_cube(bm, size=size)
    bm.to_mesh(me)
    bm.free()
    ob = b.data.objects.new(name, me)
    ob.location = (0.3, 0.2, size / 2)
    return sup.link(ob, sup.diffuse_material("box", (0.6, 0.6, 0.6)))


def sun_lamp(name="Sun", elevation=40.0, azimuth=30.0, strength=3.0, color=(1.0, 0.85, 0.7), angle=2.0):
    b = sup.bpy()
    light = b.data.lights.new(name, 'SUN')
    light.energy, light.color, light.angle = strength, color, math.radians(angle)
    ob = b.data.objects.new(name, light)
    # The lamp shines along its -Z: +Z points at the sun (elevation above the horizon, azimuth from +X).
    ob.rotation_euler = (0.0, math.radians(90.0 - elevation), math.radians(azimuth))
    b.context.scene.collection.objects.link(ob)
    b.context.view_layer.update()
    return ob


class LampCase(unittest.TestCase):
    @classmethod
    def setUpClass(cls):
        harness.ensure_addon()
        cls.lamps = harness.addon_module("bake.lamps")
        cls.T = harness.addon_module("bake.transfer")

    def setUp(self):
        b = sup.bpy()
        self.scene = harness.reset()
        constant_world(b, self.scene, 0.05)
        self.assertEqual(b.ops.prt.world_to_sh(order=3, auto_order=False, split_sun=False), {'FINISHED'})
        self.ground = sup.grid("Ground", size=4.0, cuts=16, mat=sup.diffuse_material("ground"))
        self.box = box("Box")

    def bake(self, **kw):
        b = sup.bpy()
        sup.select_only([self.ground])
        args = dict(mode='SHADOWED', order=3, samples=128, target='VERTICES')
        args.update(kw)
        self.assertEqual(b.ops.prt.bake_transfer(**args), {'FINISHED'})


class TestSunLamp(LampCase):
    def test_direction_flux_and_disc(self):
        lamp = sun_lamp(elevation=40.0, azimuth=30.0, angle=3.0)
        (name, d, flux, disc), = self.lamps.sun_lamps(self.scene)
        el, az = math.radians(40.0), math.radians(30.0)
        np.testing.assert_allclose(d, [math.cos(el) * math.cos(az), math.cos(el) * math.sin(az), math.sin(el)],
                                   atol=1e-6)
        np.testing.assert_allclose(flux, [3.0, 2.55, 2.1], rtol=1e-6)
        np.testing.assert_allclose(disc, [math.radians(1.5), 0.0], rtol=1e-6)
        lamp.hide_render = True
        self.assertEqual(self.lamps.sun_lamps(self.scene), [])
        lamp.hide_render = False
        lamp.visible_diffuse = False                 # Cycles counts no diffuse light from it
        self.assertEqual(self.lamps.sun_lamps(self.scene), [])

    def test_sun_lamps_against_cycles(self):
        """Each Angle: the ground within 5% of Cycles; then Strength doubled and another Color, no re-bake: within 5%
        of Cycles again."""
        for angle in (0.5, 5.0):
            with self.subTest(angle=angle):
                lamp = sun_lamp(angle=angle)
                self.bake()
                meta = self.T.read_meta(self.ground.data)
                self.assertEqual(int(meta["suns"]), 1)
                ours, ref = sup.prt_lighting(self.ground), sup.cycles_bake(self.ground, samples=256)
                e = sup.rel_rms(ours, ref)
                lamp.data.energy, lamp.data.color = 6.0, (0.6, 0.8, 1.0)
                ours2, ref2 = sup.prt_lighting(self.ground), sup.cycles_bake(self.ground, samples=256)
                e2 = sup.rel_rms(ours2, ref2)
                print(f"\nSun lamp, Angle {angle} deg: {100 * e:.2f}% against Cycles; Strength x2 and a new Color, "
                      f"no re-bake: {100 * e2:.2f}%")
                self.assertGreater(float(np.mean(ref2)), 2 * float(np.mean(ref)) * 0.8)
                lum = ref.sum(axis=1)
                shadowed = lum < 0.3 * lum.max()
                self.assertGreater(int(shadowed.sum()), 8, "the box's shadow lies on the ground")
                self.assertLess(sup.rel_rms(ours[shadowed], ref[shadowed]), 0.1)
                self.assertLess(e, 0.05)
                self.assertLess(e2, 0.05)
                sup.bpy().data.objects.remove(lamp)

    def test_material_follows_the_lamp_and_a_turned_lamp_is_out_of_date(self):
        b = sup.bpy()
        lamp = sun_lamp()
        self.bake()
        sup.select_only([self.ground])
        self.assertEqual(b.ops.prt.setup_shading(glossy=False), {'FINISHED'})
        group = b.data.node_groups["PRT Lighting"]
        sun0 = [group.nodes["Sun0"].inputs[c].default_value for c in range(3)]
        np.testing.assert_allclose(sun0, [3.0, 2.55, 2.1], rtol=1e-5)
        lamp.data.energy = 1.5
        b.context.view_layer.update()                # the live handler pushes the lamp into the group
        sun0 = [group.nodes["Sun0"].inputs[c].default_value for c in range(3)]
        np.testing.assert_allclose(sun0, [1.5, 1.275, 1.05], rtol=1e-5)
        status = harness.addon_module("bake.status")
        self.assertEqual(status.object_state(self.scene, self.ground)[1], 'CHECKMARK')
        lamp.rotation_euler.z += math.radians(20.0)
        b.context.view_layer.update()
        text, icon = status.object_state(self.scene, self.ground)
        self.assertEqual(icon, 'ERROR')
        self.assertIn("Sun lamps changed", text)

    def test_other_lamps_are_named(self):
        b = sup.bpy()
        point = b.data.objects.new("Bulb", b.data.lights.new("Bulb", 'POINT'))
        self.scene.collection.objects.link(point)
        sup.select_only([self.ground])
        out = []
        with R.captured_output(out):
            self.assertEqual(b.ops.prt.bake_transfer(mode='SHADOWED', order=3, samples=16), {'FINISHED'})
        self.assertIn("'Bulb' (Point): Point, Spot and Area lamps are not baked yet", out[0])


if __name__ == "__main__":
    unittest.main()

"""The defaults are the automatic flow: a new scene, the panel and the operators called without settings use Auto
Order (2% budget), Split Sun, adaptive and automatic samples (128 rays for Shadowed with Denoise, else 256) and Target
Auto at 20 texels per metre, and the reports say what was chosen.

Measured for the choice (docs/auto.md, bench/bench_auto.py, bench/bench_room.py): the automatic flow is the better setting
almost everywhere (a sphere on a plane under sunrise: 1.8% with 7 attributes against 7.6% with 13 at a fixed order
7); light maps for the room's low-poly walls, floor and boxes (their vertices 12-40 cm apart, shared across the
boxes' edges), vertices for its dense ball.
"""

import os
import sys
import unittest

import numpy as np

import harness
import test_bake_support as sup

HDRI = os.path.join(harness.DATA, "hdri")


class TestAutomaticDefaults(unittest.TestCase):
    def setUp(self):
        self.bpy = harness.import_bpy()
        harness.ensure_addon()
        self.scene = harness.reset(automatic=True)
        self.lighting = harness.addon_module("bake.lighting.lighting")
        self.transfer = harness.addon_module("bake.transfer.engine")
        self.vertex_store = harness.addon_module("bake.store.vertex_store")

    def test_new_scene_settings(self):
        s = self.scene.prt
        self.assertTrue(s.auto_order)
        self.assertTrue(s.split_sun)
        self.assertTrue(s.bake_adaptive)
        self.assertTrue(s.bake_denoise)
        self.assertEqual(s.bake_samples, 256)
        self.assertTrue(s.bake_auto_samples)
        self.assertAlmostEqual(s.error_budget, 2.0)
        self.assertEqual(s.bake_target, 'AUTO')
        self.assertAlmostEqual(s.bake_texel_density, 20.0)

    def test_operator_defaults(self):
        props = self.bpy.ops.prt.bake_transfer.get_rna_type().properties
        self.assertEqual(props["target"].default, 'AUTO')
        self.assertAlmostEqual(props["texel_density"].default, 20.0)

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
        meta = self.vertex_store.read_meta(ball.data)
        self.assertTrue(meta.get("auto_order"))
        self.assertEqual(int(meta["suns"]), 1)
        self.assertTrue(meta.get("adaptive"))
        self.assertTrue(meta.get("denoised"))
        self.assertLess(int(meta["order"]), 9)          # chosen, not the fixed order-8 cast
        self.assertGreaterEqual(int(meta["order"]), 2)
        self.assertEqual((int(meta["samples"]), int(meta["auto_samples"])), (128, 1))   # Shadowed with Denoise
        self.assertLessEqual(float(meta["rays_per_vertex"]), 128.0)


class TestAutoSamples(unittest.TestCase):
    """Auto Samples: 128 rays per vertex at most for Shadowed with Denoise, 256 otherwise, 128 per light-map texel
    with Denoise; off, the Samples set; the panel's button, the presets and the report follow."""

    def setUp(self):
        self.bpy = harness.import_bpy()
        harness.ensure_addon()
        self.scene = harness.reset(automatic=True)
        self.transfer = harness.addon_module("bake.transfer.engine")
        self.vertex_store = harness.addon_module("bake.store.vertex_store")
        self.props = harness.addon_module("bake.state.props")
        self.ball = sup.uv_sphere("Ball", 1.0, (0, 0, 1.01), segments=8, rings=4)
        self.ground = sup.grid("Ground", size=6.0, cuts=3)
        sup.select_only([self.ball, self.ground], active=self.ball)
        sup.setup_world(self.scene, 1.0, width=32)

    def bake(self, **kw):
        r = self.bpy.ops.prt.bake_transfer(order=2, target='VERTICES', **kw)
        self.assertEqual(r, {'FINISHED'})
        meta = self.vertex_store.read_meta(self.ball.data)
        return int(meta["samples"]), int(meta.get("auto_samples", 0))

    def test_per_mode(self):
        s = self.scene.prt
        for mode, denoise, want in (('SHADOWED', True, 128), ('SHADOWED', False, 256), ('INTERREFLECTED', True, 256)):
            with self.subTest(mode=mode, denoise=denoise):
                s.bake_mode, s.bake_denoise = mode, denoise
                self.assertEqual(self.props.bake_operator_values(s)["samples"], 0)
                self.assertEqual(self.props.resolved_samples(s), want)
                self.assertEqual(self.bake(bounces=1), (want, 1))
        s.bake_mode, s.bake_auto_samples, s.bake_samples = 'SHADOWED', False, 64
        self.assertEqual(self.props.resolved_samples(s), 64)
        self.assertEqual(self.bake(), (64, 0))
        self.assertEqual(self.bake(samples=0), (128, 1))       # 0 asks the operator for the automatic count

    def test_api(self):
        settings = self.transfer.BakeSettings(order=2, samples=0, denoise=True)
        result = self.transfer.bake(self.bpy.context, [self.ball], settings, write=False)
        self.assertTrue(result.auto_samples)
        self.assertEqual(result.settings.samples, 128)
        with self.assertRaisesRegex(self.transfer.BakeError, "at least 1"):
            self.transfer.BakeSettings(samples=-1).validate()

    def test_per_target(self):
        """Light-map texels cast their own count: 128 at most with Denoise in every mode (schema.auto_samples), the
        vertices their mode's; a fixed count is both; the stored metadata and the report say which."""
        lm = harness.addon_module("bake.transfer.lightmap")
        texel_store = harness.addon_module("bake.store.texel_store")
        s = self.scene.prt
        s.bake_mode, s.bake_denoise, s.bake_texel_density = 'INTERREFLECTED', True, 8.0
        self.bpy.data.objects.remove(self.ground)
        self.bpy.ops.mesh.primitive_plane_add(size=6.0)              # 4 vertices, a UV map: a light map
        self.ground = self.bpy.context.active_object
        sup.select_only([self.ball, self.ground], active=self.ball)
        self.assertEqual(self.bpy.ops.prt.bake_transfer(order=2, bounces=1, target='AUTO'), {'FINISHED'})
        self.assertTrue(texel_store.is_baked(self.ground.data))
        self.assertEqual(int(texel_store.read_transfer(self.ground.data)[1]["samples"]), 128)
        self.assertEqual(int(self.vertex_store.read_meta(self.ball.data)["samples"]), 256)
        rays = {}
        for texel_samples in (None, 16):
            settings = self.transfer.BakeSettings(order=2, samples=64, adaptive=False, texel_samples=texel_samples)
            result = self.transfer.bake(self.bpy.context, [self.ground], settings, write=False,
                                        light_maps=lm.LightMaps([self.ground.name], 16))
            rays[texel_samples] = result.rays
        self.assertEqual(rays[16] * 4, rays[None])                # every texel casts them all (not adaptive)
        auto = self.transfer.BakeSettings(order=2, samples=0, denoise=True, mode='INTERREFLECTED', bounces=1)
        result = self.transfer.bake(self.bpy.context, [self.ground, self.ball], auto, write=False,
                                    light_maps=lm.LightMaps([self.ground.name], 16))
        self.assertEqual((result.settings.samples, result.settings.samples_of('TEXEL')), (256, 128))
        ops = harness.addon_module("operators.bake")
        self.assertIn("(adaptive, max 256 per vertex, 128 per texel, automatic)", ops.finish_message(result))
        with self.assertRaisesRegex(self.transfer.BakeError, "at least 1"):
            self.transfer.BakeSettings(texel_samples=0).validate()

    def test_presets_and_report(self):
        s = self.scene.prt
        ops = harness.addon_module("operators.bake")
        self.assertEqual(self.bpy.ops.prt.bake_preset(preset='FINAL'), {'FINISHED'})
        self.assertEqual((s.bake_auto_samples, s.bake_samples), (False, 1024))
        self.assertEqual(self.bpy.ops.prt.bake_preset(preset='PREVIEW'), {'FINISHED'})
        self.assertEqual((s.bake_auto_samples, s.bake_samples), (True, 1024))     # the fixed value kept for later
        result = self.transfer.bake(self.bpy.context, [self.ball], self.transfer.BakeSettings(order=2, samples=0),
                                    write=False)
        self.assertIn("(adaptive, max 256, automatic)", ops.finish_message(result))


class TestRoomTargets(unittest.TestCase):
    """The automatic target on the room of bench/room.py (its hand-made light-map UVs): texels for the low-poly
    panels and boxes, vertices for the dense ball, and the default texel density gives every light map the same
    texel size (a 5 m floor and a 1 m table alike)."""

    @classmethod
    def setUpClass(cls):
        cls.bpy = harness.import_bpy()
        harness.ensure_addon()
        sys.path.insert(0, os.path.join(harness.ROOT, "bench"))
        import room
        cls.room = room
        cls.targets = harness.addon_module("bake.transfer.targets")
        cls.texels = harness.addon_module("bake.scene.texels")
        cls.schema = harness.addon_module("bake.schema")

    def setUp(self):
        self.scene = harness.reset(automatic=True)
        self.rm = self.room.build(quick=False)
        self.dg = self.bpy.context.evaluated_depsgraph_get()
        self.density = self.scene.prt.bake_texel_density

    def test_auto_choice(self):
        tex, vert, why = self.targets.choose(self.rm.objects, self.dg, self.scene.prt.bake_resolution, self.density)
        self.assertEqual([o.name for o in vert], ["Ball"])
        self.assertEqual(sorted(o.name for o in tex), sorted(o.name for o in self.rm.objects if o.name != "Ball"))
        self.assertIn("'Floor': texels (1,089 vertices for 8,000 texels at 20 per metre", why[0])
        self.assertIn("'Ball': vertices (266 vertices for", why[-1])

    def test_huge_surface_stays_on_vertices(self):
        """A 200 m ground with a UV map at the default density would be a 4000 x 4000 light map: Auto keeps it on
        vertices and says why; the same ground at 5 texels per metre (1000 x 1000) gets its light map."""
        self.bpy.ops.mesh.primitive_grid_add(x_subdivisions=10, y_subdivisions=10, size=200.0)
        ground = self.bpy.context.object
        tex, vert, why = self.targets.choose([ground], self.dg, self.scene.prt.bake_resolution, self.density)
        self.assertEqual((tex, [o.name for o in vert]), ([], [ground.name]))
        self.assertIn("more than an automatic light map holds", why[0])
        tex, _vert, _why = self.targets.choose([ground], self.dg, self.scene.prt.bake_resolution, 5.0)
        self.assertEqual([o.name for o in tex], [ground.name])

    def test_even_texels(self):
        """Texel centres inside the islands per square metre of surface: the density squared (within the ceiling
        of the resolution), on every light-mapped object."""
        for ob in self.rm.objects[:-1]:
            with self.subTest(ob=ob.name):
                ts = self.texels.texel_samples(ob, self.dg, 0, "", self.density)
                inside = int(np.count_nonzero(~ts.border))
                area = self.targets.world_area(ob.evaluated_get(self.dg))
                self.assertEqual(ts.overlaps, 0)
                self.assertGreater(inside / area / self.density ** 2, 0.97)
                self.assertLess(inside / area / self.density ** 2, 1.12)

    def test_box_islands_apart(self):
        """The six sides of a box are islands far enough apart that no texel (with the texels a bilinear lookup
        reaches) belongs to two of them at the default density."""
        for ob in (self.bpy.data.objects["Table"], self.bpy.data.objects["Cabinet"]):
            with self.subTest(ob=ob.name):
                R = self.texels.texel_samples(ob, self.dg, 0, "", self.density).resolution
                me = ob.data
                me.calc_loop_triangles()
                uv = np.array([[me.uv_layers[self.room.UV_MAP].data[i].uv[:] for i in t.loops]
                               for t in me.loop_triangles])
                side = np.array([tuple(np.round(me.polygons[t.polygon_index].normal)) for t in me.loop_triangles])
                seen = []
                for n in np.unique(side, axis=0):
                    r = self.texels.rasterize(uv[np.all(side == n, axis=1)], R)
                    seen.append(set(r.texels.tolist()))
                self.assertEqual(len(seen), 6)
                self.assertEqual(sum(map(len, seen)), len(set().union(*seen)))

    def test_operator_bakes_light_maps(self):
        """A bake without target settings on a low-poly UV-mapped plane and a UV-less sphere: the plane gets a light
        map of 20 texels per metre, the sphere vertices."""
        bpy = self.bpy
        harness.reset(automatic=True)
        bpy.ops.mesh.primitive_plane_add(size=4.0)
        plane = bpy.context.active_object
        ball = sup.uv_sphere("Ball", 0.5, (0, 0, 0.6), segments=16, rings=8)
        sup.select_only([plane, ball], active=plane)
        r = bpy.ops.prt.bake_transfer(mode='SHADOWED', order=2, samples=16, adaptive=False)
        self.assertEqual(r, {'FINISHED'})
        lm = harness.addon_module("bake.transfer.lightmap")
        texel_store = harness.addon_module("bake.store.texel_store")
        self.assertTrue(texel_store.is_baked(plane.data))
        self.assertEqual(texel_store.read_transfer(plane.data)[1]["resolution"], 80)        # 4 m at 20 per metre
        self.assertFalse(texel_store.is_baked(ball.data))
        self.assertIsNotNone(harness.addon_module("bake.store.vertex_store").read_meta(ball.data))


if __name__ == "__main__":
    unittest.main()

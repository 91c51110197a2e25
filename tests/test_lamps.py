"""The scene's lamps light PRT objects as Cycles lights them: Sun lamps as exact directional lights with their Angle
as the disc; Point, Spot and Area lamps as a baked column each (shadows, bounces, vertices and light maps); Strength
(Power) and Color live (no re-bake), a turned or moved lamp out of date; what is not modelled named.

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
        cls.lamps = harness.addon_module("bake.scene.lamps")
        cls.T = harness.addon_module("bake.transfer.engine")
        cls.VS = harness.addon_module("bake.store.vertex_store")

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
                meta = self.VS.read_meta(self.ground.data)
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
        status = harness.addon_module("bake.state.status")
        self.assertEqual(status.object_state(self.scene, self.ground)[1], 'CHECKMARK')
        lamp.rotation_euler.z += math.radians(20.0)
        b.context.view_layer.update()
        text, icon = status.object_state(self.scene, self.ground)
        self.assertEqual(icon, 'ERROR')
        self.assertIn("Sun lamps changed", text)

    def test_what_is_left_out_is_named(self):
        b = sup.bpy()
        spot = b.data.lights.new("Square", 'SPOT')
        spot.use_square = True
        ob = b.data.objects.new("Square", spot)
        self.scene.collection.objects.link(ob)
        sup.select_only([self.ground])
        out = []
        with R.captured_output(out):
            self.assertEqual(b.ops.prt.bake_transfer(mode='SHADOWED', order=3, samples=16), {'FINISHED'})
        self.assertIn("'Square': a square spot is baked as a round one", out[0])
        self.assertIn("1 lamp", out[0])
        ob.light_linking.receiver_collection = b.data.collections.new("Lit")
        with R.captured_output(out):
            self.assertEqual(b.ops.prt.bake_transfer(mode='SHADOWED', order=3, samples=16), {'FINISHED'})
        self.assertIn("'Square': the lamp's Light Linking is left out", out[1])
        status = harness.addon_module("bake.state.status")
        summary = status.BakeSummary(self.scene, b.context.view_layer, [self.ground], [self.ground.data])
        self.assertIn("1 lamp, a baked column each", summary.lines()[0])


def local_lamp(kind, location=(1.2, -0.4, 1.6), rotation=(0.0, 0.0, 0.0), **settings):
    b = sup.bpy()
    light = b.data.lights.new(kind.title(), kind)
    for k, v in settings.items():
        setattr(light, k, v)
    ob = b.data.objects.new(kind.title(), light)
    ob.location, ob.rotation_euler = location, rotation
    b.context.scene.collection.objects.link(ob)
    b.context.view_layer.update()
    return ob


# Each lamp as artists use them: a bare bulb, a bulb with a radius, a tilted spot with a soft edge, a tilted
# rectangular area light (soft box).
LOCAL_CASES = (
    ("bulb", 'POINT', (0.0, 0.0, 0.0), dict(energy=200.0, shadow_soft_size=0.0)),
    ("round bulb", 'POINT', (0.0, 0.0, 0.0), dict(energy=200.0, shadow_soft_size=0.3)),
    ("spot", 'SPOT', (math.radians(30), 0.0, 0.0), dict(energy=300.0, shadow_soft_size=0.1,
                                                         spot_size=math.radians(70), spot_blend=0.4)),
    ("soft box", 'AREA', (math.radians(20), math.radians(-15), 0.0), dict(energy=150.0, size=0.8, size_y=0.4,
                                                                          shape='RECTANGLE')),
    ("small bulb", 'POINT', (0.0, 0.0, 0.0), dict(energy=200.0, shadow_soft_size=0.1)),
    ("disc", 'AREA', (math.radians(-25), 0.0, 0.0), dict(energy=150.0, size=0.6, shape='DISK')),
)
# An area light turned almost on its side: its plane cuts the ground (y < -0.83 m is behind it), which an Area lamp
# (one-sided) leaves dark.
BEHIND_CASE = ("soft box on its side", 'AREA', (math.radians(75), 0.0, 0.0), dict(energy=150.0, size=0.8,
                                                                                    size_y=0.4, shape='RECTANGLE'))


def fine_box(name="Box"):
    """The 1 m box with 8 cuts per edge: bounced lamp light is interpolated over an occluder's vertices."""
    import bmesh
    ob = box(name)
    bm = bmesh.new()
    bm.from_mesh(ob.data)
    bmesh.ops.subdivide_edges(bm, edges=bm.edges[:], cuts=8, use_grid_fill=True)
    bm.to_mesh(ob.data)
    bm.free()
    return ob


class TestLocalLamps(LampCase):
    """Point, Spot and Area lamps against Cycles Diffuse bakes of the same scene (the world black)."""

    def setUp(self):
        super().setUp()
        constant_world(sup.bpy(), self.scene, 0.0)
        self.assertEqual(sup.bpy().ops.prt.world_to_sh(order=3, auto_order=False, split_sun=False), {'FINISHED'})

    def test_lamp_geometry_matches_cycles_unshadowed(self):
        """The unshadowed lighting of each lamp (``lamplight``) against Cycles with nothing in the way: the units,
        the spot cone sampled over the lamp's disc, the area's shape and tilt (measured 0.003-0.03%)."""
        b = sup.bpy()
        b.data.objects.remove(self.box)
        ll = harness.addon_module("bake.transfer.lamplight")
        mw = np.array(self.ground.matrix_world)
        P = np.array([v.co[:] for v in self.ground.data.vertices]) @ mw[:3, :3].T + mw[:3, 3]
        N = np.tile([0.0, 0.0, 1.0], (len(P), 1))
        for name, kind, rot, settings in LOCAL_CASES + (BEHIND_CASE,):
            with self.subTest(name):
                ob = local_lamp(kind, rotation=rot, **settings)
                try:
                    lamp, = self.lamps.local_lamps(self.scene)
                    xi = np.random.default_rng(3).random((len(P), 1024, 2))
                    _d, _t, w, att = ll.points(lamp, P, N, xi)
                    ws = w.sum(1)                              # 0 where no point of the lamp faces the vertex
                    spot = np.divide((w * att).sum(1), ws, out=np.ones(len(P)), where=ws > 0)
                    ours = ll.unshadowed(lamp, P, N) * spot * settings["energy"]
                    ref = sup.cycles_bake(self.ground, samples=64)[:, 0]
                    e = sup.rel_rms(ours, ref)
                    print(f"\n{name}: unshadowed {100 * e:.3f}% against Cycles")
                    self.assertLess(e, 0.005)
                    if name == BEHIND_CASE[0]:                 # the case is real: Cycles leaves the back dark
                        behind = P[:, 1] < -0.9
                        self.assertGreater(int(behind.sum()), 30)
                        self.assertLess(float(np.abs(ref[behind]).max()), 1e-3 * float(ref.max()))
                finally:
                    b.data.objects.remove(ob)

    def test_shadowed_vertices_against_cycles(self):
        """Each lamp with the box's shadow: within 3% of Cycles (measured 0.06 / 0.84 / 0.97 / 0.48% for the first
        four), the shadowed vertices within 8%; no lamp: black."""
        b = sup.bpy()
        for name, kind, rot, settings in LOCAL_CASES:
            with self.subTest(name):
                ob = local_lamp(kind, rotation=rot, **settings)
                self.addCleanup(lambda n=ob.name: n in b.data.objects and b.data.objects.remove(b.data.objects[n]))
                self.bake()
                self.assertEqual(self.VS.read_meta(self.ground.data)["lamps"], [self.lamps.local_lamps(self.scene)[0].key])
                ours, ref = sup.prt_lighting(self.ground), sup.cycles_bake(self.ground, samples=256)
                lum = ref.sum(axis=1)
                dark = lum < 0.3 * lum.max()
                e, e_dark = sup.rel_rms(ours, ref), sup.rel_rms(ours[dark], ref[dark])
                print(f"\n{name}: shadowed vertices {100 * e:.2f}% against Cycles, the dark ones {100 * e_dark:.1f}%")
                self.assertGreater(float(ref.mean()), 0.05)
                self.assertLess(e, 0.03)
                self.assertLess(e_dark, 0.08)
                b.data.objects.remove(ob)
        self.bake()
        self.assertLess(float(np.abs(sup.prt_lighting(self.ground)).max()), 1e-6)

    def test_power_and_color_are_live_and_a_moved_lamp_is_out_of_date(self):
        b = sup.bpy()
        ob = local_lamp('SPOT', rotation=LOCAL_CASES[2][2], **LOCAL_CASES[2][3])
        self.bake()
        ob.data.energy, ob.data.color = 120.0, (0.3, 0.6, 1.0)
        sup.select_only([self.ground])
        self.assertEqual(b.ops.prt.apply_lighting(), {'FINISHED'})
        ours, ref = sup.prt_lighting(self.ground), sup.cycles_bake(self.ground, samples=256)
        e = sup.rel_rms(ours, ref)
        print(f"\nspot at a new Power and Color, no re-bake: {100 * e:.2f}% against Cycles")
        self.assertLess(e, 0.03)
        self.assertEqual(b.ops.prt.setup_shading(glossy=False), {'FINISHED'})
        ob.data.energy = 60.0
        b.context.view_layer.update()                # the live handler pushes the lamp into the group
        group = b.data.node_groups["PRT Lighting"]
        np.testing.assert_allclose([group.nodes["Sun0"].inputs[c].default_value for c in range(3)],
                                   [18.0, 36.0, 60.0], rtol=1e-5)
        status = harness.addon_module("bake.state.status")
        self.assertEqual(status.object_state(self.scene, self.ground)[1], 'CHECKMARK')
        ob.name = "Renamed"                          # a rename changes nothing
        self.assertEqual(status.object_state(self.scene, self.ground)[1], 'CHECKMARK')
        ob.location.x += 0.5
        b.context.view_layer.update()
        text, icon = status.object_state(self.scene, self.ground)
        self.assertEqual(icon, 'ERROR')
        self.assertIn("lamps moved", text)
        out = []
        sup.select_only([self.ground])
        with R.captured_output(out):
            self.assertEqual(b.ops.prt.apply_lighting(), {'FINISHED'})
        self.assertIn("their light is left out", out[0])
        b.data.objects.remove(ob)
        b.context.view_layer.update()
        self.assertEqual(status.object_state(self.scene, self.ground)[1], 'ERROR')

    def test_keyed_lamp_drives_the_material_in_every_frame(self):
        """A practical lamp keyed to come on (Power 0 -> 400 W, its Color keyed too): the lighting group's value
        follows the lamp in every frame through drivers (no handler, no frame's lag); daytime keys leave it alone."""
        b = sup.bpy()
        ob = local_lamp('POINT', **LOCAL_CASES[1][3])
        light = ob.data
        light.energy, light.color = 0.0, (1.0, 0.8, 0.6)
        light.keyframe_insert("energy", frame=1)
        light.keyframe_insert("color", frame=1)
        light.energy, light.color = 400.0, (1.0, 0.5, 0.2)
        light.keyframe_insert("energy", frame=21)
        light.keyframe_insert("color", frame=21)
        self.scene.frame_set(1)
        self.bake()
        self.assertEqual(len(self.VS.read_meta(self.ground.data)["lamps"]), 1)      # baked though dark at bake time
        sup.select_only([self.ground])
        self.assertEqual(b.ops.prt.setup_shading(glossy=False), {'FINISHED'})
        group = b.data.node_groups["PRT Lighting"]
        daytime = harness.addon_module("bake.lighting.daytime")
        daytime.keyframe(1, harness.addon_module("bake.lighting.lighting").scene_lighting(self.scene))
        for frame in (1, 8, 15, 21):
            self.scene.frame_set(frame)
            want = [light.energy * light.color[c] for c in range(3)]
            got = [group.nodes["Sun0"].inputs[c].default_value for c in range(3)]
            np.testing.assert_allclose(got, want, rtol=1e-5, atol=1e-6, err_msg=f"frame {frame}")
        self.assertGreater(want[0], 399.0)
        drivers = group.animation_data.drivers
        self.assertEqual(len(drivers), 3)
        self.assertTrue(all(fc.driver.is_simple_expression and fc.driver.is_valid for fc in drivers),
                        "no Python runs: the file relights with Auto Run Python Scripts off")

    def test_lamp_node_tree_of_one_emission_node(self):
        """A lamp's node tree of one Emission node multiplies Color x Power by its Color and Strength, as Cycles
        does (measured: x2 Strength and a tint give exactly that in Cycles); a bigger tree is named as left out."""
        b = sup.bpy()
        ob = local_lamp('POINT', **LOCAL_CASES[1][3])
        ob.data.use_nodes = True
        em = next(n for n in ob.data.node_tree.nodes if n.bl_idname == 'ShaderNodeEmission')
        em.inputs["Strength"].default_value, em.inputs["Color"].default_value = 2.0, (1.0, 0.5, 0.25, 1.0)
        self.bake()
        ours, ref = sup.prt_lighting(self.ground), sup.cycles_bake(self.ground, samples=256)
        e = sup.rel_rms(ours, ref)
        print(f"\nround bulb with an Emission node tree: {100 * e:.2f}% against Cycles")
        self.assertLess(e, 0.03)
        sup.select_only([self.ground])
        self.assertEqual(b.ops.prt.setup_shading(glossy=False), {'FINISHED'})
        em.inputs["Strength"].default_value = 0.5
        b.context.view_layer.update()
        group = b.data.node_groups["PRT Lighting"]
        np.testing.assert_allclose([group.nodes["Sun0"].inputs[c].default_value for c in range(3)],
                                   [100.0, 50.0, 25.0], rtol=1e-5)
        value = ob.data.node_tree.nodes.new('ShaderNodeValue')
        ob.data.node_tree.links.new(value.outputs[0], em.inputs["Strength"])
        out = []
        sup.select_only([self.ground])
        with R.captured_output(out):
            self.assertEqual(b.ops.prt.bake_transfer(mode='SHADOWED', order=3, samples=16), {'FINISHED'})
        self.assertIn("'Point': the lamp's node tree is left out", out[0])
        b.data.objects.remove(ob)

    def test_interreflected_vertices_against_cycles(self):
        """Bounced lamp light (the box subdivided): within 4% of Cycles (measured 2.1-2.4%; with the plain 8-vertex
        box 6.5%: a bounce interpolates the occluder's lamp light over its vertices)."""
        b = sup.bpy()
        b.data.objects.remove(self.box)
        self.box = fine_box()
        ob = local_lamp('SPOT', rotation=LOCAL_CASES[2][2], **LOCAL_CASES[2][3])
        self.bake(mode='INTERREFLECTED')
        ours = sup.prt_lighting(self.ground)
        ref = sup.cycles_bake(self.ground, samples=256, passes=frozenset({'DIRECT', 'INDIRECT'}))
        direct = sup.cycles_bake(self.ground, samples=64)
        e = sup.rel_rms(ours, ref)
        print(f"\nspot, interreflected: {100 * e:.2f}% against Cycles")
        self.assertGreater(float((ref - direct).mean()), 0.02 * float(ref.mean()), "the bounce is real")
        self.assertLess(e, 0.04)
        b.data.objects.remove(ob)

    def test_light_map_against_cycles(self):
        """A light map of the ground under the round bulb and a floating box's soft shadow: within 3% of a Cycles
        image bake (a box standing on the ground would leave texels inside it, filled from their neighbours: #35)."""
        from test_lightmap import cycles_image_bake, plane_with_uv
        b = sup.bpy()
        self.box.location.z, self.box.scale = 0.8, (0.5, 0.5, 0.5)
        b.data.objects.remove(self.ground)
        self.ground = plane_with_uv("Ground", size=4.0)
        self.ground.data.materials.append(sup.diffuse_material("ground"))
        ob = local_lamp('POINT', **LOCAL_CASES[1][3])
        R = 32
        sup.select_only([self.ground])
        self.assertEqual(b.ops.prt.bake_transfer(mode='SHADOWED', order=3, samples=128, target='TEXELS',
                                                 resolution=R), {'FINISHED'})
        self.assertEqual(b.ops.prt.apply_lighting(), {'FINISHED'})
        images = harness.addon_module("bake.store.images")
        ours = images.image_pixels(b.data.images["Ground PRT lighting"])[:, :3].astype(np.float64)
        ref = cycles_image_bake(self.ground, R, samples=128)
        e = sup.rel_rms(ours, ref)
        print(f"\nround bulb, light map {R}x{R}: {100 * e:.2f}% against Cycles")
        self.assertLess(e, 0.03)
        b.data.objects.remove(ob)


class TestDaytimeWithAKeyedLamp(LampCase):
    """A daytime animation: two keys of the forest HDRI (day at frame 1, dusk at a tenth of its strength at frame
    21) and a bulb keyed from off (frame 1) to 300 W (frame 21): at each key, Apply Lighting within 5% of a Cycles
    bake of that key's world and the lamp at its keyed Power, with one bake."""

    def test_each_key_against_cycles(self):
        from test_auto import hdri_world
        from test_composition import hdri_path
        b = sup.bpy()
        world = hdri_world(b, "forest")
        s = self.scene.prt
        for name, frame, strength in (("day", 1, 1.0), ("dusk", 21, 0.1)):
            k = s.time_keys.add()
            k.name, k.frame, k.filepath, k.strength = name, frame, hdri_path("forest"), strength
        self.assertEqual(b.ops.prt.key_daytime(order=5, auto_order=False, split_sun=False), {"FINISHED"})
        ob = local_lamp('POINT', **LOCAL_CASES[1][3])
        for frame, power in ((1, 0.0), (21, 300.0)):
            ob.data.energy = power
            ob.data.keyframe_insert("energy", frame=frame)
        self.scene.frame_set(1)
        self.bake(samples=256, order=5)
        background = world.node_tree.nodes["Background"].inputs["Strength"]
        for frame, strength in ((1, 1.0), (21, 0.1)):
            with self.subTest(frame=frame):
                self.scene.frame_set(frame)
                sup.select_only([self.ground])
                self.assertEqual(b.ops.prt.apply_lighting(), {'FINISHED'})
                ours = sup.prt_lighting(self.ground)
                background.default_value = strength
                ref = sup.cycles_bake(self.ground, samples=256)
                e = sup.rel_rms(ours, ref)
                print(f"\ndaytime key at frame {frame} (lamp {ob.data.energy:.0f} W): {100 * e:.2f}% against Cycles")
                self.assertLess(e, 0.05)


def _blocks(values, R, k=4):
    """(blocks, k * k[, C]) the R x R texels' values in k x k blocks (the last rows and columns past a multiple of
    k dropped): the mean over a block averages both renderers' sampling noise away."""
    v = np.asarray(values).reshape(R, R, -1)[:R - R % k, :R - R % k]
    n = (R - R % k) // k
    return v.reshape(n, k, n, k, -1).transpose(0, 2, 1, 3, 4).reshape(n * n, k * k, -1).squeeze(-1) \
        if v.shape[-1] == 1 else v.reshape(n, k, n, k, -1).transpose(0, 2, 1, 3, 4).reshape(n * n, k * k, -1)


class TestLampLitRoom(unittest.TestCase):
    """The demo's room (``bench/room.py``, quick) at night: no sky, a ceiling lamp (a 0.1 m bulb, 300 W), light maps
    on the floor, ceiling and walls at 6 texels per metre. The light bounced off the walls (Interreflected minus Shadowed, ours and
    Cycles' Direct + Indirect minus Direct image bakes, in 4 x 4 texel blocks: both renderers' sampling noise
    averaged away) within 8% of Cycles (the furniture bounces from its vertices)."""

    def test_bounced_lamp_light_against_cycles(self):
        import os
        import sys
        from test_lightmap import cycles_image_bake
        harness.ensure_addon()
        b = sup.bpy()
        sys.path.insert(0, os.path.join(harness.ROOT, "bench"))
        import room
        scene = harness.reset()
        constant_world(b, scene, 0.0)
        self.assertEqual(b.ops.prt.world_to_sh(order=3, auto_order=False, split_sun=False), {'FINISHED'})
        rm = room.build(quick=True)
        local_lamp('POINT', location=(0.3, -0.4, 2.3), energy=300.0, shadow_soft_size=0.1)
        scene.prt.bake_texel_density = 6.0
        images = harness.addon_module("bake.store.images")
        walls = [ob for ob in rm.objects if ob.name.endswith("wall") or ob.name in ("Floor", "Ceiling")]

        def ours(mode):
            sup.select_only(walls)
            self.assertEqual(b.ops.prt.bake_transfer(mode=mode, order=3, samples=128, bounces=4, target='TEXELS'),
                             {'FINISHED'})
            sup.select_only(walls)
            self.assertEqual(b.ops.prt.apply_lighting(), {'FINISHED'})
            return {ob.name: images.image_pixels(b.data.images[f"{ob.name} PRT lighting"])[:, :3].astype(np.float64)
                    for ob in walls}
        direct, full = ours('SHADOWED'), ours('INTERREFLECTED')
        errors, ref_bounce, our_bounce = {}, [], []
        for ob in walls:
            R = int(images.read_meta(ob.data)["resolution"])
            ref_full = cycles_image_bake(ob, R, samples=64, passes=frozenset({'DIRECT', 'INDIRECT'}))
            ref_direct = cycles_image_bake(ob, R, samples=64)
            covered = _blocks(ref_full.sum(axis=1) > 0, R).min(axis=1) > 0       # 4 x 4 blocks, all covered
            ref_bounce.append(_blocks(ref_full - ref_direct, R).mean(axis=1)[covered])
            our_bounce.append(_blocks(full[ob.name] - direct[ob.name], R).mean(axis=1)[covered])
            errors[ob.name] = sup.rel_rms(our_bounce[-1], ref_bounce[-1])
        e = sup.rel_rms(np.concatenate(our_bounce), np.concatenate(ref_bounce))
        print("\nlamp-lit room, bounced light against Cycles in 4 x 4 texel blocks: " +
              ", ".join(f"{n} {100 * v:.1f}%" for n, v in errors.items()) + f"; all {100 * e:.1f}%")
        self.assertGreater(float(np.concatenate(ref_bounce).mean()), 0.01)
        self.assertLess(e, 0.08)


if __name__ == "__main__":
    unittest.main()

"""Relighting in the material: node setup rendered by Cycles and Eevee, idempotency, restore, daytime keyframes."""

import math
import os
import unittest

import numpy as np

import harness
import sh

HDRI = os.path.join(harness.DATA, "hdri")


def constant_world(bpy, scene, value):
    world = scene.world or bpy.data.worlds.new("const")
    if bpy.app.version < (5, 0, 0):
        world.use_nodes = True
    bg = world.node_tree.nodes["Background"]
    bg.inputs["Color"].default_value = (value, value, value, 1.0)
    bg.inputs["Strength"].default_value = 1.0
    scene.world = world
    return world


def constant_sky(bpy, value, order=3):
    """A fresh scene (``harness.reset``) under a constant world of ``value``, converted at a fixed ``order``."""
    scene = harness.reset()
    constant_world(bpy, scene, value)
    assert bpy.ops.prt.world_to_sh(order=order, auto_order=False, split_sun=False) == {'FINISHED'}
    return scene


def principled_material(bpy, name, color):
    mat = bpy.data.materials.new(name)
    if bpy.app.version < (5, 0, 0):
        mat.use_nodes = True
    mat.node_tree.nodes["Principled BSDF"].inputs["Base Color"].default_value = (*color, 1.0)
    return mat


def grid(bpy, scene, name="grid", size=5, material=None, location=(0, 0, 0)):
    """A size x size vertex grid spanning [-1, 1]^2 at z = 0, facing +Z."""
    import bmesh
    mesh = bpy.data.meshes.new(name)
    bm = bmesh.new()
    bmesh.ops.create_grid(bm, x_segments=size - 1, y_segments=size - 1, size=1.0)
    bm.to_mesh(mesh)
    bm.free()
    obj = bpy.data.objects.new(name, mesh)
    obj.location = location
    scene.collection.objects.link(obj)
    if material is not None:
        mesh.materials.append(material)
    return obj


def fake_bake(store, obj, T, order, channels=1, mode='SHADOWED'):
    store.write_transfer(obj.data, T, dict(order=order, mode=mode, samples=0, bounces=0,
                                           channels=channels, rays=0, seconds=0.0))


def top_camera(bpy, scene, ortho_scale=2.5, res=5):
    cam_data = bpy.data.cameras.new("cam")
    cam_data.type = 'ORTHO'
    cam_data.ortho_scale = ortho_scale
    cam = bpy.data.objects.new("cam", cam_data)
    cam.location = (0, 0, 5)
    scene.collection.objects.link(cam)
    scene.camera = cam
    r = scene.render
    r.resolution_x = r.resolution_y = res
    r.resolution_percentage = 100
    r.image_settings.file_format = 'OPEN_EXR'
    r.image_settings.color_depth = '32'
    scene.view_settings.view_transform = 'Standard'
    return cam


def render(bpy, scene, engine, path, samples=1):
    """Render to an EXR and return (H, W, C) float32, row 0 at the top."""
    scene.render.engine = engine
    if engine == 'CYCLES':
        scene.cycles.device = 'CPU'
        scene.cycles.samples = samples
        scene.cycles.use_denoising = False
        scene.cycles.pixel_filter_type = 'BOX'
        scene.cycles.filter_width = 0.01       # sample pixel centres: exact vertex values on the grid
    else:
        ee = scene.eevee
        if hasattr(ee, "taa_render_samples"):
            ee.taa_render_samples = 1
        scene.render.filter_size = 0.01
    scene.render.filepath = path
    bpy.ops.render.render(write_still=True)
    return sh.read_exr(path)


def eevee_engine(bpy):
    items = {e.identifier for e in bpy.types.RenderSettings.bl_rna.properties["engine"].enum_items}
    return 'BLENDER_EEVEE_NEXT' if 'BLENDER_EEVEE_NEXT' in items else 'BLENDER_EEVEE'


class ShadingCase(unittest.TestCase):
    @classmethod
    def setUpClass(cls):
        harness.ensure_addon()
        import bpy
        cls.bpy = bpy
        cls.transfer = harness.addon_module("bake.transfer.engine")
        cls.vertex_store = harness.addon_module("bake.store.vertex_store")
        cls.shading = harness.addon_module("bake.shading.material")
        cls.lighting = harness.addon_module("bake.lighting.lighting")
        cls.daytime = harness.addon_module("bake.lighting.daytime")
        cls.nodes = harness.addon_module("bake.lighting.nodes")

    def setUp(self):
        self.scene = harness.reset()

    def select(self, *objs):
        for o in self.scene.objects:
            o.select_set(o in objs)
        if objs:
            self.bpy.context.view_layer.objects.active = objs[0]

    def unshadowed_plane(self, color=(0.8, 0.2, 0.1), order=3):
        mat = principled_material(self.bpy, "paint", color)
        obj = grid(self.bpy, self.scene, material=mat)
        normals = np.tile([0.0, 0.0, 1.0], (len(obj.data.vertices), 1))
        fake_bake(self.vertex_store, obj, sh.cosine_lobe(normals, order) / math.pi, order, mode='UNSHADOWED')
        return obj, mat


class TestRenders(ShadingCase):
    def _plane_halves(self, engine):
        constant_world(self.bpy, self.scene, 1.0)
        self.bpy.ops.prt.world_to_sh(order=3)
        obj, _ = self.unshadowed_plane()
        self.select(obj)
        self.assertEqual(self.bpy.ops.prt.setup_shading(glossy=False), {'FINISHED'})
        top_camera(self.bpy, self.scene)
        img = render(self.bpy, self.scene, engine, harness.tmp_path(f"{engine}_1.exr"))
        np.testing.assert_allclose(img[2, 2, :3], [0.8, 0.2, 0.1], rtol=2e-3, atol=1e-3)
        constant_world(self.bpy, self.scene, 0.5)
        self.bpy.ops.prt.world_to_sh(order=3)
        img = render(self.bpy, self.scene, engine, harness.tmp_path(f"{engine}_2.exr"))
        np.testing.assert_allclose(img[2, 2, :3], [0.4, 0.1, 0.05], rtol=2e-3, atol=1e-3)

    def test_plane_cycles(self):
        self._plane_halves('CYCLES')

    def test_plane_eevee(self):
        self._plane_halves(eevee_engine(self.bpy))

    def test_render_matches_prt_lighting_times_albedo(self):
        """Vertex-varying RGB transfer under an HDRI: each pixel centre sits on a vertex of the grid."""
        for channels, order in ((1, 4), (3, 3)):
            with self.subTest(channels=channels, order=order):
                self.scene = harness.reset()
                self.bpy.ops.prt.load_hdri(filepath=os.path.join(HDRI, "sunset.exr"), order=order)
                self.scene.prt.env_rotation = (0.3, 0.0, 1.0)
                albedo = (0.7, 0.5, 0.3)
                obj = grid(self.bpy, self.scene, size=9, material=principled_material(self.bpy, "m", albedo))
                rng = np.random.default_rng(3)
                nv = len(obj.data.vertices)
                T = sh.cosine_lobe(np.tile([0.0, 0.0, 1.0], (nv, 1)), order) / math.pi
                T = np.tile(T, (1, channels)) * rng.uniform(0.2, 1.0, (nv, 1))
                T += rng.normal(0, 0.02, T.shape)
                fake_bake(self.vertex_store, obj, T, order, channels)
                self.select(obj)
                self.bpy.ops.prt.setup_shading(glossy=False)
                self.assertEqual(self.bpy.ops.prt.apply_lighting(), {'FINISHED'})
                lit = np.empty(nv * 4, np.float32)
                obj.data.attributes["prt_lighting"].data.foreach_get("color", lit)
                lit = lit.reshape(nv, 4)[:, :3]
                # 7x7 pixels of 0.25 over [-0.875, 0.875]^2: pixel centres on the interior vertices (spacing 0.25).
                top_camera(self.bpy, self.scene, ortho_scale=1.75, res=7)
                img = render(self.bpy, self.scene, 'CYCLES', harness.tmp_path(f"grid{channels}.exr"), samples=1)
                co = np.empty(nv * 3, np.float32)
                obj.data.vertices.foreach_get("co", co)
                co = co.reshape(nv, 3)
                inner = np.all(np.abs(co[:, :2]) < 0.9, axis=1)
                col = np.rint((co[inner, 0] + 0.75) * 4).astype(int)
                row = np.rint((0.75 - co[inner, 1]) * 4).astype(int)      # image row 0 at the top (+Y)
                expect = np.maximum(lit[inner], 0) * np.array(albedo)
                self.assertEqual(len(expect), 49)
                np.testing.assert_allclose(img[row, col, :3], expect, rtol=3e-3, atol=2e-4)
                self.assertGreater(np.ptp(expect[:, 0]), 0.05, "the test needs varying lighting")


class TestSetup(ShadingCase):
    def test_idempotent_and_restorable(self):
        constant_world(self.bpy, self.scene, 1.0)
        self.bpy.ops.prt.world_to_sh(order=3)
        obj, mat = self.unshadowed_plane()
        self.select(obj)
        self.bpy.ops.prt.setup_shading()
        prt_mat = obj.material_slots[0].material
        self.assertIsNot(prt_mat, mat)
        self.assertTrue(self.shading.is_prt_material(prt_mat))
        n_mats, n_groups = len(self.bpy.data.materials), len(self.bpy.data.node_groups)
        self.bpy.ops.prt.setup_shading()
        self.assertIs(obj.material_slots[0].material, prt_mat)
        self.assertEqual((len(self.bpy.data.materials), len(self.bpy.data.node_groups)), (n_mats, n_groups))
        # The original is untouched: its output is still the Principled BSDF.
        out = mat.node_tree.nodes["Material Output"]
        self.assertEqual(out.inputs["Surface"].links[0].from_node.bl_idname, 'ShaderNodeBsdfPrincipled')
        prt_name = prt_mat.name
        self.bpy.ops.prt.remove_shading()
        self.assertIs(obj.material_slots[0].material, mat)
        self.assertNotIn(prt_name, [m.name for m in self.bpy.data.materials], "the unused PRT copy is deleted")

    def test_shared_and_multiple_materials(self):
        red = principled_material(self.bpy, "red", (1, 0, 0))
        blue = principled_material(self.bpy, "blue", (0, 0, 1))
        a = grid(self.bpy, self.scene, "a", material=red)
        a.data.materials.append(blue)
        b = grid(self.bpy, self.scene, "b", material=red, location=(3, 0, 0))
        for o in (a, b):
            n = len(o.data.vertices)
            fake_bake(self.vertex_store, o, sh.cosine_lobe(np.tile([0, 0, 1.0], (n, 1)), 3) / math.pi, 3)
        self.select(a, b)
        self.bpy.ops.prt.setup_shading()
        self.assertIs(a.material_slots[0].material, b.material_slots[0].material, "one shared PRT copy")
        self.assertEqual(a.material_slots[1].material.get("prt_original"), blue)
        self.select(a, b)
        self.bpy.ops.prt.remove_shading()
        self.assertEqual([s.material for s in a.material_slots], [red, blue])
        self.assertEqual([s.material for s in b.material_slots], [red])

    def test_texture_albedo_stays_a_texture(self):
        mat = principled_material(self.bpy, "tex", (1, 1, 1))
        tree = mat.node_tree
        tex = tree.nodes.new('ShaderNodeTexChecker')
        tree.links.new(tex.outputs["Color"], tree.nodes["Principled BSDF"].inputs["Base Color"])
        obj = grid(self.bpy, self.scene, material=mat)
        n = len(obj.data.vertices)
        fake_bake(self.vertex_store, obj, sh.cosine_lobe(np.tile([0, 0, 1.0], (n, 1)), 3) / math.pi, 3)
        self.select(obj)
        self.bpy.ops.prt.setup_shading()
        prt = obj.material_slots[0].material
        g = prt.node_tree.nodes["PRT Transfer"]
        self.assertEqual(g.inputs["Albedo"].links[0].from_node.bl_idname, 'ShaderNodeTexChecker')

    def test_object_without_material(self):
        obj = grid(self.bpy, self.scene)
        n = len(obj.data.vertices)
        fake_bake(self.vertex_store, obj, sh.cosine_lobe(np.tile([0, 0, 1.0], (n, 1)), 3) / math.pi, 3)
        self.select(obj)
        self.bpy.ops.prt.setup_shading()
        self.assertTrue(self.shading.is_prt_material(obj.material_slots[0].material))
        self.bpy.ops.prt.remove_shading()
        self.assertEqual(len(obj.data.materials), 0)

    def test_past_eevee_attributes_is_relit(self):
        """An order-8 scalar bake (16 attributes) is shaded from the relit prt_lighting, said in the report, and
        follows the lighting with no Apply Lighting (the live handlers: a depsgraph update)."""
        constant_world(self.bpy, self.scene, 1.0)
        self.bpy.ops.prt.world_to_sh(order=8)
        obj, _mat = self.unshadowed_plane(order=8)
        warnings = self.shading.setup([obj])
        self.assertTrue(any("'grid': Order 8 scalar transfer needs 16 attributes, more than the 12 of Eevee's 14" in w
                            for w in warnings), warnings)
        mat = obj.material_slots[0].material
        self.assertTrue(self.shading.is_relit(mat))
        self.assertEqual(mat.name, "paint PRT relit")
        lit = np.empty(len(obj.data.vertices) * 4, np.float32)
        obj.data.attributes["prt_lighting"].data.foreach_get("color", lit)
        np.testing.assert_allclose(lit.reshape(-1, 4)[:, :3], 1.0, rtol=2e-3)      # a constant white world
        self.scene.prt.strength = 0.25
        self.bpy.context.view_layer.update()
        obj.data.attributes["prt_lighting"].data.foreach_get("color", lit)
        np.testing.assert_allclose(lit.reshape(-1, 4)[:, :3], 0.25, rtol=2e-3)
        top_camera(self.bpy, self.scene)
        img = render(self.bpy, self.scene, 'CYCLES', harness.tmp_path("relit.exr"))
        np.testing.assert_allclose(img[2, 2, :3], [0.2, 0.05, 0.025], rtol=2e-3, atol=1e-3)

    def test_edited_mesh_refused(self):
        obj, _ = self.unshadowed_plane()
        obj.data.vertices.add(1)
        with self.assertRaisesRegex(self.shading.ShadingError, "edited since the bake"):
            self.shading.setup([obj])
        self.assertEqual(obj.material_slots[0].material.name, "paint", "nothing changed")


class TestDaytime(ShadingCase):
    def _two_keys(self, interpolation='LINEAR'):
        s = self.scene.prt
        s.interpolation = interpolation
        for name, frame in (("sunrise", 1), ("night", 11)):
            k = s.time_keys.add()
            k.name, k.frame, k.filepath = name, frame, os.path.join(HDRI, f"{name}.exr")
        self.assertEqual(self.bpy.ops.prt.key_daytime(order=3), {'FINISHED'})
        k1 = sh.project_equirect(sh.read_exr(os.path.join(HDRI, "sunrise.exr"))[..., :3], 3)
        k2 = sh.project_equirect(sh.read_exr(os.path.join(HDRI, "night.exr"))[..., :3], 3)
        return k1, k2

    def test_linear_keys_interpolate_the_lighting(self):
        obj, _ = self.unshadowed_plane()
        self.select(obj)
        self.bpy.ops.prt.setup_shading()
        k1, k2 = self._two_keys()
        for frame, t in ((1, 0.0), (6, 0.5), (3, 0.2), (11, 1.0)):
            with self.subTest(frame=frame):
                expect = (1 - t) * k1 + t * k2
                np.testing.assert_allclose(self.daytime.lighting_at(frame)[:9], expect, rtol=1e-5, atol=1e-6)
                self.scene.frame_set(frame)
                # A material uses the group, so frame_set evaluates its animation into the node values.
                np.testing.assert_allclose(self.nodes.group_values()[:9], expect, rtol=1e-5, atol=1e-6)
                self.assertEqual(self.bpy.ops.prt.apply_lighting(), {'FINISHED'})
                nv = len(obj.data.vertices)
                lit = np.empty(nv * 4, np.float32)
                obj.data.attributes["prt_lighting"].data.foreach_get("color", lit)
                T, meta = self.vertex_store.read_transfer(obj.data)
                np.testing.assert_allclose(lit.reshape(nv, 4)[:, :3], T @ expect, rtol=1e-4, atol=1e-5)

    def test_apply_lighting_without_material_using_group(self):
        """frame_set does not animate an unused group: apply_lighting evaluates the F-curves itself."""
        obj, _ = self.unshadowed_plane()
        k1, k2 = self._two_keys()
        self.scene.frame_set(6)
        self.select(obj)
        self.bpy.ops.prt.apply_lighting()
        nv = len(obj.data.vertices)
        lit = np.empty(nv * 4, np.float32)
        obj.data.attributes["prt_lighting"].data.foreach_get("color", lit)
        T, _ = self.vertex_store.read_transfer(obj.data)
        np.testing.assert_allclose(lit.reshape(nv, 4)[:, :3], T @ (0.5 * (k1 + k2)), rtol=1e-4, atol=1e-5)

    def test_bezier_differs_off_midpoint(self):
        k1, k2 = self._two_keys('BEZIER')
        mid = self.daytime.lighting_at(6)[:9]
        np.testing.assert_allclose(mid, 0.5 * (k1 + k2), rtol=1e-5, atol=1e-6)
        off = self.daytime.lighting_at(3)[:9]
        self.assertGreater(np.abs(off - (0.8 * k1 + 0.2 * k2)).max(), 1e-3)

    def test_sky_key(self):
        """A Sky Texture key: the sun, measured exactly, dominates the l = 1 band; the scene's world is untouched."""
        s = self.scene.prt
        s.render_resolution, s.render_samples = 128, 4
        world = constant_world(self.bpy, self.scene, 0.2)
        n_worlds = len(self.bpy.data.worlds)
        k = s.time_keys.add()
        k.name, k.frame, k.source = "noon", 1, 'SKY'
        k.sun_elevation, k.sun_rotation = math.radians(40), math.radians(120)
        self.assertEqual(self.bpy.ops.prt.key_daytime(order=2), {'FINISHED'})
        c = self.daytime.lighting_at(1)[:4] @ np.array([0.2126, 0.7152, 0.0722])
        d = np.array([-c[3], -c[1], c[2]])
        sun = np.array([math.cos(math.radians(40)) * math.sin(math.radians(120)),
                        math.cos(math.radians(40)) * math.cos(math.radians(120)), math.sin(math.radians(40))])
        self.assertGreater(d @ sun / np.linalg.norm(d), math.cos(math.radians(15)))
        self.assertIs(self.scene.world, world)
        self.assertEqual(len(self.bpy.data.worlds), n_worlds, "the temporary sky world is removed")

    def test_sky_keys_render_once(self):
        """Key All with Auto Order (the order choice and the keys) and a bake's automatic order render each Sky key
        once; the keys are what a fresh render at the chosen order gives."""
        s = self.scene.prt
        s.render_resolution, s.render_samples = 64, 2
        constant_world(self.bpy, self.scene, 0.2)
        for name, frame, elev in (("morning", 1, 15), ("noon", 9, 50)):
            k = s.time_keys.add()
            k.name, k.frame, k.source = name, frame, 'SKY'
            k.sun_elevation, k.sun_rotation = math.radians(elev), math.radians(30)
        world = harness.addon_module("bake.lighting.world")
        auto = harness.addon_module("bake.lighting.auto")
        self.daytime.clear_sky_cache()
        renders = []
        real = world.render_world
        world.render_world = lambda *a, **kw: renders.append(1) or real(*a, **kw)
        try:
            self.assertEqual(self.bpy.ops.prt.key_daytime(auto_order=True, split_sun=True), {'FINISHED'})
            self.assertGreaterEqual(auto.bake_order(self.scene).order, 1)
            self.assertEqual(len(renders), 2)
            n = self.lighting.lighting_order(self.scene)
            self.daytime.clear_sky_cache()
            suns = []
            fresh, _w = self.daytime.key_coefficients(self.scene, s.time_keys[1], n, suns)
        finally:
            world.render_world = real
        self.assertEqual(len(renders), 3)
        np.testing.assert_allclose(self.daytime.lighting_at(9)[:n * n], fresh, rtol=1e-5, atol=1e-6)
        self.assertEqual(len(suns), 1)

    def test_missing_hdri_changes_nothing(self):
        k1, k2 = self._two_keys()
        frames = self.daytime.keyed_frames()
        k = self.scene.prt.time_keys.add()
        k.name, k.frame, k.filepath = "gone", 20, "/nonexistent/x.exr"
        with self.assertRaisesRegex(RuntimeError, "not found"):
            self.bpy.ops.prt.key_daytime(order=3)
        self.assertEqual(self.daytime.keyed_frames(), frames)

    def test_keyframe_lighting_operator(self):
        constant_world(self.bpy, self.scene, 1.0)
        self.bpy.ops.prt.world_to_sh(order=2)
        self.bpy.ops.prt.keyframe_lighting(frame=1)
        constant_world(self.bpy, self.scene, 0.5)
        self.bpy.ops.prt.world_to_sh(order=2)
        self.bpy.ops.prt.keyframe_lighting(frame=5)
        self.assertEqual(self.daytime.keyed_frames(), [1.0, 5.0])
        c0 = self.daytime.lighting_at(3)[0]
        np.testing.assert_allclose(c0, 0.75 * math.sqrt(4 * math.pi), rtol=1e-5)


if __name__ == "__main__":
    unittest.main()

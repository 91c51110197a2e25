"""World lighting: world_to_sh against OpenEXR + sh.project_equirect, Mapping rotations, Cycles, bad input."""

import math
import os
import unittest

import numpy as np

import harness
import sh
from sh import exr

HDRI = os.path.join(harness.DATA, "hdri")
NAMES = ("sunrise", "sunset", "forest", "courtyard", "studio")


def hdri_path(name):
    return os.path.join(HDRI, f"{name}.exr")


def new_world(bpy, name):
    """A new world using nodes (Blender 5.0 worlds always do; World.use_nodes is deprecated there)."""
    world = bpy.data.worlds.new(name)
    if bpy.app.version < (5, 0, 0):
        world.use_nodes = True
    return world


def image_world(bpy, path, mapping=None, strength=1.0, name="Test World"):
    """A world Background <- Environment Texture (<- Mapping <- Texture Coordinate Generated)."""
    world = new_world(bpy, name)
    tree = world.node_tree
    tree.nodes.clear()
    out = tree.nodes.new('ShaderNodeOutputWorld')
    bg = tree.nodes.new('ShaderNodeBackground')
    env = tree.nodes.new('ShaderNodeTexEnvironment')
    env.image = bpy.data.images.load(path, check_existing=True)
    bg.inputs["Strength"].default_value = strength
    tree.links.new(env.outputs["Color"], bg.inputs["Color"])
    tree.links.new(bg.outputs["Background"], out.inputs["Surface"])
    if mapping is not None:
        vtype, rot = mapping
        mp = tree.nodes.new('ShaderNodeMapping')
        mp.vector_type = vtype
        mp.inputs["Rotation"].default_value = rot
        tc = tree.nodes.new('ShaderNodeTexCoord')
        tree.links.new(tc.outputs["Generated"], mp.inputs["Vector"])
        tree.links.new(mp.outputs["Vector"], env.inputs["Vector"])
    bpy.context.scene.world = world
    return world


def euler(rot):
    from mathutils import Euler
    return np.array(Euler(rot, 'XYZ').to_matrix())


class WorldTestCase(unittest.TestCase):
    @classmethod
    def setUpClass(cls):
        harness.ensure_addon()
        import bpy
        cls.bpy = bpy
        cls.world = harness.addon_module("bake.lighting.world")
        cls.lighting = harness.addon_module("bake.lighting.lighting")
        cls.nodes = harness.addon_module("bake.lighting.nodes")

    def setUp(self):
        self.scene = harness.reset()


class TestImageWorld(WorldTestCase):
    def test_matches_openexr_projection(self):
        """world_to_sh == sh.project_equirect on the same pixels read with OpenEXR (orientation, flips, mapping)."""
        for name in NAMES[:4]:
            with self.subTest(hdri=name):
                image_world(self.bpy, hdri_path(name))
                self.assertEqual(self.bpy.ops.prt.world_to_sh(order=5), {'FINISHED'})
                got = self.lighting.scene_lighting(self.scene)
                ref = sh.project_equirect(exr.read_exr(hdri_path(name))[..., :3], 5)
                self.assertEqual(got.shape, (25, 3))
                np.testing.assert_allclose(got, ref, rtol=1e-6, atol=1e-6 * np.abs(ref[0]).max())
                self.assertEqual(self.scene.prt.lighting_source, f"{name}.exr")

    def test_strength_scales(self):
        image_world(self.bpy, hdri_path("studio"), strength=2.5)
        self.bpy.ops.prt.world_to_sh(order=3)
        ref = sh.project_equirect(exr.read_exr(hdri_path("studio"))[..., :3], 3)
        np.testing.assert_allclose(self.lighting.scene_lighting(self.scene), 2.5 * ref, rtol=1e-6, atol=1e-7)

    def test_mapping_rotation_equals_sh_rotation(self):
        rot = (0.3, -0.5, 1.2)
        base = sh.project_equirect(exr.read_exr(hdri_path("sunset"))[..., :3], 6)
        R = euler(rot)
        # Point (and Vector) mapping looks the image up at R d: L(d) = E(R d) = E((R^T)^T d).
        # Texture mapping is the inverse: E(R^T d).
        for vtype, rot_env in (('POINT', R.T), ('VECTOR', R.T), ('TEXTURE', R)):
            with self.subTest(vector_type=vtype):
                image_world(self.bpy, hdri_path("sunset"), mapping=(vtype, rot))
                self.bpy.ops.prt.world_to_sh(order=6)
                got = self.lighting.scene_lighting(self.scene)
                np.testing.assert_allclose(got, sh.rotation(rot_env, 6) @ base, rtol=1e-6, atol=1e-6)

    def test_mapping_about_z_moves_the_sun(self):
        """A Point mapping of +90 degrees about Z turns the bright +X centre... check a sun's direction moves."""
        px = np.full((32, 64, 3), 0.1, dtype=np.float32)
        px[15:17, 47:49, :] = 500.0         # centred on u = 0.75 -> -Y (phi = -90 degrees)
        img = self.bpy.data.images.new("sun", 64, 32, float_buffer=True)
        img.pixels.foreach_set(np.concatenate([px[::-1], np.ones((32, 64, 1), np.float32)], axis=2).ravel())
        world = image_world(self.bpy, hdri_path("studio"), mapping=('POINT', (0.0, 0.0, math.pi / 2)))
        world.node_tree.nodes["Environment Texture"].image = img
        self.bpy.ops.prt.world_to_sh(order=2)
        c = self.lighting.scene_lighting(self.scene)[:, 0]
        # l = 1: (c[1], c[2], c[3]) = k (-y, z, -x) of the mean direction.
        d = np.array([-c[3], -c[1], c[2]])
        d /= np.linalg.norm(d)
        # The world direction d sees the image at Rz(90) d; the sun is at -Y in the image, so at Rz(-90)(-Y) = -X.
        np.testing.assert_allclose(d, [-1.0, 0.0, 0.0], atol=0.02)


class TestConstantAndHash(WorldTestCase):
    def test_constant_color(self):
        world = new_world(self.bpy, "c")
        bg = world.node_tree.nodes["Background"]
        bg.inputs["Color"].default_value = (0.2, 0.5, 1.0, 1.0)
        bg.inputs["Strength"].default_value = 2.0
        self.scene.world = world
        self.bpy.ops.prt.world_to_sh(order=3)
        c = self.lighting.scene_lighting(self.scene)
        np.testing.assert_allclose(c[0], np.array([0.4, 1.0, 2.0]) * math.sqrt(4 * math.pi), rtol=1e-6)
        np.testing.assert_array_equal(c[1:], 0.0)
        # Irradiance of a constant radiance L is pi L; stored lighting (1/pi) E = L.
        e = sh.evaluate(sh.irradiance(c), np.array([[0.0, 0.0, 1.0], [0.3, -0.2, 0.9]])) / math.pi
        np.testing.assert_allclose(e, [[0.4, 1.0, 2.0]] * 2, rtol=1e-6)
        self.assertEqual(self.scene.prt.lighting_source, "color")

    @unittest.skipIf(harness.import_bpy().app.version >= (5, 0, 0), "Blender 5.0 worlds always use nodes")
    def test_world_without_nodes_uses_world_color(self):
        world = self.bpy.data.worlds.new("plain")
        world.use_nodes = False
        world.color = (0.25, 0.5, 0.75)
        self.scene.world = world
        self.assertEqual(self.bpy.ops.prt.world_to_sh(order=2), {'FINISHED'})
        np.testing.assert_allclose(self.lighting.scene_lighting(self.scene)[0],
                                   np.array([0.25, 0.5, 0.75]) * math.sqrt(4 * math.pi), rtol=1e-6)

    def test_unchanged_world_not_recomputed(self):
        image_world(self.bpy, hdri_path("forest"))
        conv1 = self.world.convert_and_store(self.scene, 4)
        conv2 = self.world.convert_and_store(self.scene, 4)
        self.assertFalse(conv1.reused)
        self.assertTrue(conv2.reused)
        self.scene.world.node_tree.nodes["Background"].inputs["Strength"].default_value = 3.0
        conv3 = self.world.convert_and_store(self.scene, 4)
        self.assertFalse(conv3.reused)
        np.testing.assert_allclose(conv3.coeffs, 3.0 * conv1.coeffs, rtol=1e-6)
        conv4 = self.world.convert_and_store(self.scene, 5)
        self.assertFalse(conv4.reused)

    def test_group_holds_the_lighting(self):
        image_world(self.bpy, hdri_path("courtyard"))
        self.bpy.ops.prt.world_to_sh(order=4)
        vals = self.nodes.group_values()
        np.testing.assert_allclose(vals[:16], self.lighting.scene_lighting(self.scene), rtol=1e-6, atol=1e-6)
        # Negative coefficients survive (Combine XYZ, not RGB).
        self.assertTrue((vals < 0).any())


class TestLiveRotation(WorldTestCase):
    def test_env_rotation_rerotates_without_reprojecting(self):
        image_world(self.bpy, hdri_path("sunrise"))
        self.bpy.ops.prt.world_to_sh(order=9)
        raw = self.lighting.raw_lighting(self.scene).copy()
        rot = (0.2, 0.1, 2.0)
        self.scene.prt.env_rotation = rot
        got = self.lighting.scene_lighting(self.scene)
        np.testing.assert_allclose(got, sh.rotation(euler(rot), 9) @ raw, atol=1e-9)
        np.testing.assert_allclose(self.nodes.group_values()[:81], got, rtol=1e-5, atol=1e-5)
        # Rotating the scene's environment by R equals a world Mapping (Texture type) by R.
        image_world(self.bpy, hdri_path("sunrise"), mapping=('TEXTURE', rot))
        self.scene.prt.env_rotation = (0.0, 0.0, 0.0)
        self.bpy.ops.prt.world_to_sh(order=9)
        np.testing.assert_allclose(self.lighting.scene_lighting(self.scene), got, rtol=1e-6, atol=1e-6)

    def test_rotation_update_is_fast(self):
        """Not a timing assertion (see bench/): only that an update runs and changes the group."""
        image_world(self.bpy, hdri_path("sunset"))
        self.bpy.ops.prt.world_to_sh(order=9)
        before = self.nodes.group_values().copy()
        self.scene.prt.env_rotation.z = 1.0
        self.assertGreater(np.abs(self.nodes.group_values() - before).max(), 1e-3)


class TestRenderedWorld(WorldTestCase):
    def _procedural(self, a, b):
        """A world radiance L(w) = a + b . w built from nodes: needs the render path."""
        world = new_world(self.bpy, "proc")
        tree = world.node_tree
        bg = tree.nodes["Background"]
        tc = tree.nodes.new('ShaderNodeTexCoord')
        dot = tree.nodes.new('ShaderNodeVectorMath')
        dot.operation = 'DOT_PRODUCT'
        dot.inputs[1].default_value = b
        add = tree.nodes.new('ShaderNodeMath')
        add.operation = 'ADD'
        add.inputs[1].default_value = a
        tree.links.new(tc.outputs["Generated"], dot.inputs[0])
        tree.links.new(dot.outputs["Value"], add.inputs[0])
        tree.links.new(add.outputs["Value"], bg.inputs["Color"])
        self.scene.world = world
        return world

    def test_procedural_world_is_rendered_in_blender_orientation(self):
        a, b = 0.5, (0.25, 0.1, 0.15)
        self._procedural(a, b)
        self.scene.prt.render_resolution = 64
        self.scene.prt.render_samples = 4
        self.assertEqual(self.bpy.ops.prt.world_to_sh(order=2), {'FINISHED'})
        self.assertEqual(self.scene.prt.lighting_source, "rendered")
        c = self.lighting.scene_lighting(self.scene)
        k = math.sqrt(4 * math.pi / 3)
        expect = np.array([a * math.sqrt(4 * math.pi), -b[1] * k, b[2] * k, -b[0] * k])
        for ch in range(3):
            np.testing.assert_allclose(c[:, ch], expect, atol=0.01)
        self.assertEqual(len(self.bpy.data.scenes), 1, "the temporary render scene is removed")
        self.assertFalse([o for o in self.bpy.data.objects if o.name.startswith("PRT World")])

    def test_mirror_ball_matches_cycles(self):
        """A mirror-ball Environment Texture: our resampling to equirect vs Cycles rendering the same world."""
        n = 256
        v, u = np.meshgrid((np.arange(n) + 0.5) / n, (np.arange(n) + 0.5) / n, indexing="ij")
        px = np.stack([0.5 + 0.4 * u, 0.3 + 0.6 * v, 0.2 + 0.3 * u * v], axis=-1).astype(np.float32)
        px[100:110, 180:190] = 30.0          # a bright spot, so direction errors show in the l = 1 bands
        world = image_world(self.bpy, hdri_path("studio"))
        env = world.node_tree.nodes["Environment Texture"]
        img = self.bpy.data.images.new("ball", n, n, float_buffer=True, alpha=True)
        img.pixels.foreach_set(np.concatenate([px[::-1], np.ones((n, n, 1), np.float32)], 2).ravel())
        env.image = img
        env.projection = 'MIRROR_BALL'
        conv = self.world.convert(self.scene, 3, force=True)
        self.assertEqual(conv.source.kind, 'IMAGE')
        ours = conv.coeffs
        rend = sh.project_equirect(self.world.render_world(self.scene, 512, 32), 3)
        # The same image read as equirectangular would be far off: the test can tell the projections apart.
        env.projection = 'EQUIRECTANGULAR'
        wrong = self.world.convert(self.scene, 3, force=True).coeffs
        self.assertGreater(np.abs(wrong - rend).max() / np.abs(rend[0]).max(), 0.1)
        err = np.abs(ours - rend).max() / np.abs(rend[0]).max()
        print(f"\nmirror ball, order 3: max |dc| / c0 = {err:.2e}")
        self.assertLess(err, 0.02)

    def test_render_path_agrees_with_image_path(self):
        """Cycles rendering the world tree (the render path) against the image path's analytic rotation, for each
        Mapping type (Texture is the inverse of Point and Vector: mixing them up is off by > 5% of c0 here)."""
        rot = (0.1, 0.2, 0.7)
        R = euler(rot)
        base = sh.project_equirect(exr.read_exr(hdri_path("sunset"))[..., :3], 3)
        scale = np.abs(base[0]).max()
        self.assertGreater(np.abs(sh.rotation(R, 3) @ base - sh.rotation(R.T, 3) @ base).max() / scale, 0.05)
        for name, vtype in (("sunset", 'POINT'), ("forest", 'POINT'), ("sunset", 'VECTOR'), ("sunset", 'TEXTURE')):
            with self.subTest(hdri=name, vector_type=vtype):
                image_world(self.bpy, hdri_path(name), mapping=(vtype, rot))
                img = self.world.convert(self.scene, 3, force=True).coeffs
                # A sun needs resolution and samples (at 256 px / 8 spp sunset is off by 7% in c1).
                px = self.world.render_world(self.scene, 512, 32)
                rend = sh.project_equirect(px, 3)
                scale = np.abs(img[0]).max()
                err = np.abs(rend - img).max() / scale
                print(f"\nrender vs image path, {name}, {vtype} mapping, order 3: max |dc| / c0 = {err:.4f}")
                self.assertLess(err, 0.01)


class CyclesSphere:
    """An isolated UV sphere and its Cycles Diffuse Direct bake (no Color): (1/pi) int L max(n.w, 0)."""

    def _sphere(self):
        bpy = self.bpy
        import bmesh
        mesh = bpy.data.meshes.new("sphere")
        bm = bmesh.new()
        bmesh.ops.create_uvsphere(bm, u_segments=24, v_segments=12, radius=1.0)
        bm.to_mesh(mesh)
        bm.free()
        mesh.polygons.foreach_set("use_smooth", [True] * len(mesh.polygons))
        obj = bpy.data.objects.new("sphere", mesh)
        self.scene.collection.objects.link(obj)
        mat = bpy.data.materials.new("white")
        if bpy.app.version < (5, 0, 0):
            mat.use_nodes = True
        mesh.materials.append(mat)
        return obj

    def _cycles_bake(self, obj, samples):
        bpy = self.bpy
        mesh = obj.data
        attr = mesh.color_attributes.new("cycles", 'FLOAT_COLOR', 'POINT')
        mesh.color_attributes.active_color = mesh.color_attributes["cycles"]
        for o in self.scene.objects:
            o.select_set(o == obj)
        bpy.context.view_layer.objects.active = obj
        self.scene.render.engine = 'CYCLES'
        self.scene.cycles.device = 'CPU'
        self.scene.cycles.samples = samples
        bpy.ops.object.bake(type='DIFFUSE', pass_filter={'DIRECT'}, target='VERTEX_COLORS')
        out = np.empty(len(mesh.vertices) * 4, dtype=np.float32)
        mesh.color_attributes["cycles"].data.foreach_get("color", out)
        return out.reshape(-1, 4)[:, :3].astype(np.float64)


# The SH truncation of each (HDRI, order) on the 24x12 sphere: relative RMS of the stored lighting's irradiance / pi
# against the exact per-pixel integral (deterministic: the pinned HDRIs and the mesh fix it; bpy 5.0.1 and 4.2.23).
KNOWN_TRUNCATION = {
    ("sunset", 3): 0.0162, ("sunset", 5): 0.0052, ("sunset", 9): 0.0013,
    ("forest", 3): 0.0241, ("forest", 5): 0.0107, ("forest", 9): 0.0033,
    ("courtyard", 3): 0.0415, ("courtyard", 5): 0.0111, ("courtyard", 9): 0.0022,
    ("sunrise", 3): 0.0739, ("sunrise", 5): 0.0353, ("sunrise", 9): 0.0142,
}


def within_truncation_and_noise(test, vs_cycles, trunc, noise, margin=0.003):
    """PRT vs Cycles is at most the two independent errors added in quadrature, plus a small margin."""
    test.assertLessEqual(vs_cycles, math.hypot(trunc, noise) + margin, (vs_cycles, trunc, noise))


class TestAgainstCycles(CyclesSphere, WorldTestCase):
    def test_sphere_irradiance_matches_cycles(self):
        report = []
        for name in ("sunset", "forest", "courtyard", "sunrise"):
            with self.subTest(hdri=name):
                self.scene = harness.reset()
                image_world(self.bpy, hdri_path(name))
                obj = self._sphere()
                cyc = self._cycles_bake(obj, 256)
                n = np.empty(len(obj.data.vertices) * 3, dtype=np.float32)
                obj.data.vertices.foreach_get("normal", n)
                normals = n.reshape(-1, 3).astype(np.float64)
                # Exact reference (no truncation): sum over every pixel of L max(n.w, 0) dOmega / pi.
                px = exr.read_exr(hdri_path(name))[..., :3].astype(np.float64)
                H, W = px.shape[:2]
                dirs = sh.equirect_directions(H, W).reshape(-1, 3)
                w = (sh.fejer1_weights(H)[:, None] * np.full(W, 2 * math.pi / W)[None, :]).ravel()
                exact = np.maximum(normals @ dirs.T, 0.0) @ (px.reshape(-1, 3) * w[:, None]) / math.pi
                scale = np.sqrt(np.mean(exact ** 2))
                noise = np.sqrt(np.mean((cyc - exact) ** 2)) / scale
                for order in (3, 5, 9):
                    self.bpy.ops.prt.world_to_sh(order=order)
                    L = self.lighting.scene_lighting(self.scene)
                    prt = sh.evaluate(sh.irradiance(L), normals) / math.pi
                    trunc = np.sqrt(np.mean((prt - exact) ** 2)) / scale
                    vs_cycles = np.sqrt(np.mean((prt - cyc) ** 2)) / scale
                    report.append(f"{name:10s} order {order}: PRT vs Cycles {vs_cycles:.4f}, "
                                  f"truncation {trunc:.4f}, Cycles noise {noise:.4f} (relative RMS)")
                    # Each term on its own: the truncation is its known value (zeros from world_to_sh give 1.0), and
                    # Cycles is off by no more than the truncation and its own noise in quadrature.
                    self.assertAlmostEqual(trunc, KNOWN_TRUNCATION[name, order],
                                           delta=0.05 * KNOWN_TRUNCATION[name, order] + 2e-4)
                    within_truncation_and_noise(self, vs_cycles, trunc, noise)
                self.assertLess(noise, 0.03)
        print("\n" + "\n".join(report))


class TestSkySun(CyclesSphere, WorldTestCase):
    def _sky_world(self, elevation, rotation):
        world = new_world(self.bpy, "sky")
        tree = world.node_tree
        sky = tree.nodes.new('ShaderNodeTexSky')
        sky.sun_elevation, sky.sun_rotation = math.radians(elevation), math.radians(rotation)
        tree.links.new(sky.outputs[0], tree.nodes["Background"].inputs["Color"])
        self.scene.world = world
        return sky

    def test_sun_direction_convention(self):
        """The disc really is where sky_sun_direction says: the centroid of (disc on - disc off) in a wide patch."""
        sky = self._sky_world(35, 60)
        sky.sun_size = math.radians(4)
        d = self.world.sky_sun_direction(sky)
        np.testing.assert_allclose(d, [math.cos(math.radians(35)) * math.sin(math.radians(60)),
                                       math.cos(math.radians(35)) * math.cos(math.radians(60)),
                                       math.sin(math.radians(35))], atol=1e-12)
        on = self.world.render_world(self.scene, 128, 4)
        sky.sun_disc = False
        off = self.world.render_world(self.scene, 128, 4)
        sky.sun_disc = True
        diff = np.clip((on - off).sum(-1), 0, None)
        dirs = sh.equirect_directions(*diff.shape)
        m = (dirs * diff[..., None]).sum((0, 1))
        np.testing.assert_allclose(m / np.linalg.norm(m), d, atol=0.01)

    def test_sky_irradiance_matches_cycles(self):
        """A Nishita-type sky with its sun: SH + analytic sun vs a Cycles Direct bake of an isolated sphere."""
        sky = self._sky_world(30, 120)
        obj = self._sphere()
        cyc = self._cycles_bake(obj, 256)
        n = np.empty(len(obj.data.vertices) * 3, dtype=np.float32)
        obj.data.vertices.foreach_get("normal", n)
        normals = n.reshape(-1, 3).astype(np.float64)
        conv = self.world.convert_and_store(self.scene, 5, force=True)
        self.assertEqual(sky.sun_disc, True, "the node is restored")
        scale = np.sqrt(np.mean(cyc ** 2))

        def rel(x):
            return np.sqrt(np.mean((x - cyc) ** 2)) / scale

        def exact(px):
            H, W = px.shape[:2]
            dirs = sh.equirect_directions(H, W).reshape(-1, 3)
            w = (sh.fejer1_weights(H)[:, None] * np.full(W, 2 * math.pi / W)[None, :]).ravel()
            return np.maximum(normals @ dirs.T, 0.0) @ (px.reshape(-1, 3).astype(np.float64) * w[:, None]) / math.pi

        # No SH truncation: the sun-less render integrated exactly, plus the measured sun as a directional light.
        sky.sun_disc = False
        sky_only = exact(self.world.render_world(self.scene, 256, 16))
        sky.sun_disc = True
        d, flux = self.world.sun_flux(self.scene, sky)
        with_sun = sky_only + np.maximum(normals @ d, 0.0)[:, None] * flux[None, :] / math.pi
        # The disc left in a 512 px, 32 spp render instead.
        naive = exact(self.world.render_world(self.scene, 512, 32))
        prt = sh.evaluate(sh.irradiance(conv.coeffs), normals) / math.pi
        trunc = np.sqrt(np.mean((prt - with_sun) ** 2)) / scale
        print(f"\nsky with sun vs Cycles (relative RMS): sky + measured sun {rel(with_sun):.4f}, "
              f"sky without its sun {rel(sky_only):.4f}, disc left in the render {rel(naive):.4f}; "
              f"order-5 SH {rel(prt):.4f} (truncation {trunc:.4f})")
        self.assertLess(rel(with_sun), 0.01)
        self.assertLess(rel(with_sun), rel(naive))
        self.assertGreater(rel(sky_only), 0.1, "the sun matters in this test")
        # The converted SH with its sun added back: its truncation is the known one (a lost or doubled sun, or a
        # zero conversion, is far off), and against Cycles within that truncation and the reference's own error.
        self.assertAlmostEqual(trunc, 0.040, delta=0.006)
        within_truncation_and_noise(self, rel(prt), trunc, rel(with_sun))


class TestBadInput(WorldTestCase):
    def assertCancelled(self, pattern, **kw):
        before = (self.lighting.record(self.scene)["raw"].tolist(), self.scene.prt.lighting_hash)
        with self.assertRaisesRegex(RuntimeError, pattern):
            self.bpy.ops.prt.world_to_sh(**kw)
        after = (self.lighting.record(self.scene)["raw"].tolist(), self.scene.prt.lighting_hash)
        self.assertEqual(before, after, "nothing changed on failure")

    def test_no_world(self):
        self.scene.world = None
        self.assertFalse(self.bpy.ops.prt.world_to_sh.poll())
        with self.assertRaisesRegex(self.world.WorldError, "no world"):
            self.world.convert(self.scene, 3)

    def test_world_with_empty_node_tree(self):
        world = new_world(self.bpy, "empty")
        world.node_tree.nodes.clear()
        self.scene.world = world
        self.assertCancelled("no World Output")

    def test_env_texture_without_image(self):
        world = image_world(self.bpy, hdri_path("studio"))
        world.node_tree.nodes["Environment Texture"].image = None
        self.assertCancelled("has no image")

    def test_missing_file(self):
        world = image_world(self.bpy, hdri_path("studio"))
        img = self.bpy.data.images.new("gone", 4, 2, float_buffer=True)
        img.source = 'FILE'
        img.filepath = "/nonexistent/gone.exr"
        world.node_tree.nodes["Environment Texture"].image = img
        self.assertCancelled("missing")

    def _float_image(self, px, name="px"):
        h, w = px.shape[:2]
        img = self.bpy.data.images.new(name, w, h, float_buffer=True, alpha=True)
        rgba = np.concatenate([px[::-1], np.ones((h, w, 1), np.float32)], axis=2)
        img.pixels.foreach_set(rgba.astype(np.float32).ravel())
        return img

    def test_nan_inf_pixels_sanitized_with_count(self):
        px = np.ones((16, 32, 3), np.float32)
        px[3, 4, 0] = np.nan
        px[7, 9, :] = np.inf
        world = image_world(self.bpy, hdri_path("studio"))
        world.node_tree.nodes["Environment Texture"].image = self._float_image(px)
        conv = self.world.convert_and_store(self.scene, 3)
        self.assertTrue(any("4 non-finite" in w for w in conv.warnings), conv.warnings)
        c = self.lighting.scene_lighting(self.scene)
        self.assertTrue(np.all(np.isfinite(c)))
        clean = px.copy()
        clean[~np.isfinite(clean)] = 0
        np.testing.assert_allclose(c, sh.project_equirect(clean, 3), rtol=1e-6, atol=1e-7)

    def test_negative_pixels_kept_with_warning(self):
        px = np.ones((16, 32, 3), np.float32)
        px[:4] = -0.5
        world = image_world(self.bpy, hdri_path("studio"))
        world.node_tree.nodes["Environment Texture"].image = self._float_image(px)
        conv = self.world.convert_and_store(self.scene, 3)
        self.assertTrue(any("negative" in w for w in conv.warnings))
        np.testing.assert_allclose(conv.coeffs, sh.project_equirect(px, 3), rtol=1e-6, atol=1e-7)

    def test_byte_srgb_image_is_linearized(self):
        h, w = 8, 16
        img = self.bpy.data.images.new("byte", w, h, float_buffer=False)
        self.assertFalse(img.is_float)
        img.colorspace_settings.name = 'sRGB'
        img.pixels.foreach_set(np.tile([0.5, 0.5, 0.5, 1.0], h * w).astype(np.float32))
        world = image_world(self.bpy, hdri_path("studio"))
        world.node_tree.nodes["Environment Texture"].image = img
        self.bpy.ops.prt.world_to_sh(order=1)
        # sRGB 128/255 -> linear 0.21586
        lin = ((128 / 255 + 0.055) / 1.055) ** 2.4
        np.testing.assert_allclose(self.lighting.scene_lighting(self.scene)[0] / math.sqrt(4 * math.pi),
                                   lin, rtol=2e-3)

    def test_tiny_image(self):
        px = np.array([[[1.0, 2.0, 3.0], [4.0, 5.0, 6.0]]], np.float32)  # 1 x 2
        world = image_world(self.bpy, hdri_path("studio"))
        world.node_tree.nodes["Environment Texture"].image = self._float_image(px)
        conv = self.world.convert_and_store(self.scene, 2)
        self.assertTrue(np.all(np.isfinite(conv.coeffs)))
        np.testing.assert_allclose(conv.coeffs[0], np.array([2.5, 3.5, 4.5]) * math.sqrt(4 * math.pi), rtol=1e-6)
        self.assertTrue(any("rows" in w for w in conv.warnings))

    def test_orders_out_of_range(self):
        image_world(self.bpy, hdri_path("studio"))
        with self.assertRaisesRegex(self.world.WorldError, "orders 1 to 16"):
            self.world.convert(self.scene, 17)
        with self.assertRaisesRegex(self.world.WorldError, "orders 1 to 16"):
            self.world.convert(self.scene, -1)
        with self.assertRaisesRegex(RuntimeError, "orders 1 to 16"):
            self.bpy.ops.prt.world_to_sh(order=17)

    def test_large_map_downsampled_flux_preserved(self):
        """A map wider than MAX_PROJECT_WIDTH is box-averaged before projection: same coefficients to 5e-4 of c0."""
        rng = np.random.default_rng(1)
        px = rng.random((256, 8192, 3), dtype=np.float32)
        px[100:102, 3000:3002] = 2e4                       # a sun survives the averaging (flux preserved)
        world = image_world(self.bpy, hdri_path("studio"))
        world.node_tree.nodes["Environment Texture"].image = self._float_image(px, "wide")
        conv = self.world.convert(self.scene, 6, force=True)
        self.assertGreater(px.shape[1], self.world.MAX_PROJECT_WIDTH)
        ref = sh.project_equirect(px, 6)
        np.testing.assert_allclose(conv.coeffs, ref, rtol=0, atol=5e-4 * np.abs(ref[0]).max())
        # The averaging really happened (a 2x2 box): the half-resolution image projects to the same numbers.
        half = px.reshape(128, 2, 4096, 2, 3).mean(axis=(1, 3))
        np.testing.assert_allclose(conv.coeffs, sh.project_equirect(half, 6), rtol=1e-5, atol=1e-5)

    def test_load_hdri_missing_file_changes_nothing(self):
        worlds = len(self.bpy.data.worlds)
        with self.assertRaisesRegex(RuntimeError, "not found"):
            self.bpy.ops.prt.load_hdri(filepath="/nonexistent/file.exr")
        self.assertEqual(len(self.bpy.data.worlds), worlds)

    def test_load_hdri_sets_up_and_converts(self):
        self.assertEqual(self.bpy.ops.prt.load_hdri(filepath=hdri_path("night"), order=3), {'FINISHED'})
        ref = sh.project_equirect(exr.read_exr(hdri_path("night"))[..., :3], 3)
        np.testing.assert_allclose(self.lighting.scene_lighting(self.scene), ref, rtol=1e-6, atol=1e-7)
        self.assertIn("night", self.scene.world.name)


if __name__ == "__main__":
    unittest.main()

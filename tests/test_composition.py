"""How the scene's multipliers and rotations compose: scene strength, a time key's strength and rotation against the
scene's environment rotation (SH and split-sun directions), and apply_lighting after rotating a split-sun world.

Expected values are built here from the HDRI pixels (OpenEXR + sh.project_equirect) and explicit matrices, not from
the add-on's own lighting functions.
"""

import math
import os
import unittest

import numpy as np

import harness
import sh
import test_bake_support as sup
from test_auto import hdri_world

HDRI = os.path.join(harness.DATA, "hdri")


def hdri_path(name):
    return os.path.join(HDRI, f"{name}.exr")


def projected(name, order):
    return sh.project_equirect(sh.read_exr(hdri_path(name))[..., :3], order)


def brightest_direction(name):
    """The direction of the brightest pixel of an HDRI (its sun), by the documented equirect mapping."""
    px = sh.read_exr(hdri_path(name))[..., :3].sum(-1)
    j, i = np.unravel_index(int(np.argmax(px)), px.shape)
    return sh.equirect_directions(*px.shape)[j, i]


def euler(rot):
    from mathutils import Euler
    return np.array(Euler(rot, 'XYZ').to_matrix(), dtype=np.float64)


def rot_z(angle):
    c, s = math.cos(angle), math.sin(angle)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


class CompositionCase(unittest.TestCase):
    @classmethod
    def setUpClass(cls):
        harness.ensure_addon()
        import bpy
        cls.bpy = bpy
        cls.L = harness.addon_module("bake.lighting.lighting")
        cls.T = harness.addon_module("bake.transfer.engine")
        cls.VS = harness.addon_module("bake.store.vertex_store")
        cls.daytime = harness.addon_module("bake.lighting.daytime")
        cls.nodes = harness.addon_module("bake.lighting.nodes")

    def setUp(self):
        self.scene = harness.reset()

    def bake_plane(self, **kw):
        plane = sup.grid("Plane", size=2.0, cuts=4)
        sup.select_only([plane])
        self.assertEqual(self.bpy.ops.prt.bake_transfer(**dict(dict(order=3, mode='UNSHADOWED'), **kw)),
                         {'FINISHED'})
        return plane


class TestSceneStrength(CompositionCase):
    def test_strength_scales_group_apply_and_suns(self):
        """scene.prt.strength multiplies the node group's values, apply_lighting and the split sun's flux."""
        hdri_world(self.bpy, "sunset")
        self.assertEqual(self.bpy.ops.prt.world_to_sh(order=3, force=True), {'FINISHED'})
        ref = projected("sunset", 3)
        plane = self.bake_plane()
        T, _ = self.VS.read_transfer(plane.data)
        self.scene.prt.strength = 2.5
        np.testing.assert_allclose(self.nodes.group_values()[:9], 2.5 * ref, rtol=1e-5, atol=1e-6)
        np.testing.assert_allclose(sup.prt_lighting(plane), T @ (2.5 * ref), rtol=1e-4, atol=1e-5)
        self.scene.prt.strength = 1.0
        self.assertEqual(self.bpy.ops.prt.world_to_sh(order=3, split_sun=True, force=True), {'FINISHED'})
        (_, flux1), = self.L.scene_suns(self.scene)
        self.scene.prt.strength = 0.4
        (_, flux2), = self.L.scene_suns(self.scene)
        np.testing.assert_allclose(flux2, 0.4 * flux1, rtol=1e-6)
        group = self.bpy.data.node_groups[self.nodes.GROUP_NAME]
        np.testing.assert_allclose([group.nodes["Sun0"].inputs[c].default_value for c in range(3)], flux2,
                                   rtol=1e-5)


class TestTimeKeyComposition(CompositionCase):
    ENV = (0.5, 0.0, 0.0)          # the scene's environment rotation: about X, so the order of composition matters
    KEY_Z = 0.9                    # the key's own rotation about Z
    KEY_STRENGTH, SCENE_STRENGTH = 1.7, 1.3

    def _keyed(self, split):
        s = self.scene.prt
        s.env_rotation = self.ENV
        s.strength = self.SCENE_STRENGTH
        s.split_sun = split
        k = s.time_keys.add()
        k.name, k.frame, k.filepath = "sunrise", 1, hdri_path("sunrise")
        k.strength, k.rotation_z = self.KEY_STRENGTH, self.KEY_Z
        self.assertEqual(self.bpy.ops.prt.key_daytime(order=3), {'FINISHED'})

    def test_key_strength_and_rotation_compose_with_the_scene(self):
        """Keyed lighting = scene strength * key strength * D(env rotation @ Rz(key rotation)) @ SH(HDRI)."""
        self._keyed(split=False)
        base = projected("sunrise", 3)
        R = euler(self.ENV) @ rot_z(self.KEY_Z)
        expect = self.SCENE_STRENGTH * self.KEY_STRENGTH * (sh.rotation(R, 3) @ base)
        got = self.daytime.lighting_at(1)[:9]
        np.testing.assert_allclose(got, expect, rtol=1e-5, atol=1e-6 * np.abs(expect).max())
        # The other order of composition is measurably different: the test can tell them apart.
        wrong = self.SCENE_STRENGTH * self.KEY_STRENGTH * (sh.rotation(rot_z(self.KEY_Z) @ euler(self.ENV), 3) @ base)
        self.assertGreater(np.abs(wrong - expect).max(), 0.05 * np.abs(expect).max())

    def test_key_sun_direction_and_flux(self):
        """The key's split sun points at env rotation @ Rz(key rotation) @ (the HDRI's brightest pixel), with its
        flux scaled by both strengths; keyed at its frame in the node group."""
        self._keyed(split=True)
        (d, flux), = self.L.scene_suns(self.scene)
        want = euler(self.ENV) @ rot_z(self.KEY_Z) @ brightest_direction("sunrise")
        self.assertGreater(float(d @ want) / np.linalg.norm(d), math.cos(math.radians(1.0)), (d, want))
        # The flux of the same sun split from an unrotated, unscaled world.
        scene = harness.reset()
        hdri_world(self.bpy, "sunrise")
        self.assertEqual(self.bpy.ops.prt.world_to_sh(order=3, split_sun=True, force=True), {'FINISHED'})
        (d0, flux0), = self.L.scene_suns(scene)
        np.testing.assert_allclose(flux, self.SCENE_STRENGTH * self.KEY_STRENGTH * flux0, rtol=1e-4)
        np.testing.assert_allclose(d0, brightest_direction("sunrise"), atol=0.02)


class TestRotatedSplitSun(CompositionCase):
    def test_apply_lighting_after_rotating_the_environment(self):
        """A split-sun bake, then the environment turned: apply_lighting uses the rotated SH, leaves the sun (whose
        baked visibility points the old way) out with a warning; turned back, the sun is in again."""
        hdri_world(self.bpy, "sunrise")
        self.assertEqual(self.bpy.ops.prt.world_to_sh(order=3, split_sun=True, force=True), {'FINISHED'})
        plane = self.bake_plane(mode='SHADOWED', samples=16)
        T, _ = self.VS.read_transfer(plane.data)
        st, dirs = self.VS.read_sun_transfer(plane.data)
        self.assertEqual(len(dirs), 1)
        (d, flux), = self.L.scene_suns(self.scene)
        raw = self.L.raw_lighting(self.scene).copy()
        with_sun = sup.prt_lighting(plane)
        # The isolated plane sees all of the sun: transfer max(n.s, 0) / pi with n = +Z.
        np.testing.assert_allclose(st[:, 0], max(d[2], 0.0) / math.pi, rtol=1e-5)
        np.testing.assert_allclose(with_sun, T @ raw + st[:, :1] * flux[None, :], rtol=1e-4, atol=1e-5)
        self.scene.prt.env_rotation = (0.0, 0.0, 1.2)
        got = sup.prt_lighting(plane)
        np.testing.assert_allclose(got, T @ (sh.rotation(rot_z(1.2), 3) @ raw), rtol=1e-4, atol=1e-5)
        self.scene.prt.env_rotation = (0.0, 0.0, 0.0)
        np.testing.assert_allclose(sup.prt_lighting(plane), with_sun, rtol=1e-5, atol=1e-6)



class TestSunInShading(CompositionCase):
    def test_render_includes_the_sun_term(self):
        """Set Up Shading on a split-sun bake, rendered by Cycles: albedo x (SH + sun transfer x flux), the value
        apply_lighting writes; the sun is over a third of it, so shading nodes that dropped it would be far off."""
        import test_shading as ts
        hdri_world(self.bpy, "sunrise")
        self.assertEqual(self.bpy.ops.prt.world_to_sh(order=3, split_sun=True, force=True), {'FINISHED'})
        albedo = (0.7, 0.5, 0.3)
        obj = ts.grid(self.bpy, self.scene, material=ts.principled_material(self.bpy, "paint", albedo))
        sup.select_only([obj])
        self.assertEqual(self.bpy.ops.prt.bake_transfer(order=3, mode='SHADOWED', samples=16), {'FINISHED'})
        lit = sup.prt_lighting(obj)
        st, _ = self.VS.read_sun_transfer(obj.data)
        (_, flux), = self.L.scene_suns(self.scene)
        sun_part = st[:, :1] * flux[None, :]
        self.assertGreater(float(sun_part[:, 1].mean()), 0.33 * float(lit[:, 1].mean()), "the sun matters here")
        self.assertEqual(self.bpy.ops.prt.setup_shading(glossy=False), {'FINISHED'})    # the diffuse part only
        ts.top_camera(self.bpy, self.scene)
        img = ts.render(self.bpy, self.scene, 'CYCLES', harness.tmp_path("sun_shading.exr"))
        centre = int(np.argmin(np.linalg.norm(np.array([v.co for v in obj.data.vertices]), axis=1)))
        np.testing.assert_allclose(img[2, 2, :3], lit[centre] * np.array(albedo), rtol=3e-3, atol=2e-4)


if __name__ == "__main__":
    unittest.main()

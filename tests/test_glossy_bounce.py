"""The glossy layer's bounce: a wall beside a sunlit glossy floor gets the floor's glossy reflection of the sun, as
Cycles renders it (bake.transfer.glossy_bounce).

Scene: a 4 m floor (Principled, base 0.3, roughness 0.3, Specular IOR Level 1: F0 0.08) and a 4 m wall standing at
its -X edge, facing +X; a black world and one Sun lamp at 25 degrees elevation from +X, so the floor reflects the
sun up toward the wall. The wall's bounced light is the Interreflected bake minus the Shadowed one (Apply
Lighting), against Cycles' Diffuse bake of the wall with only the Indirect pass (512 spp). Cycles' Filter Glossy
(1 by default) blurs the floor's glossy layer after the wall's diffuse bounce; the bake follows it.
"""

import math
import unittest

import numpy as np

import harness
import test_bake_support as sup
from test_lamps import sun_lamp
from test_shading import constant_world


def glossy_floor(b, roughness=0.3, level=1.0):
    mat = b.data.materials.new("glossy_floor")
    if b.app.version < (5, 0):
        mat.use_nodes = True
    bsdf = mat.node_tree.nodes["Principled BSDF"]
    bsdf.inputs["Base Color"].default_value = (0.3, 0.3, 0.3, 1.0)
    bsdf.inputs["Roughness"].default_value = roughness
    bsdf.inputs["Specular IOR Level"].default_value = level
    return mat, bsdf


class GlossyBounceMath(unittest.TestCase):
    """The reflection's weights without Blender's renderers."""

    @classmethod
    def setUpClass(cls):
        harness.ensure_addon()
        cls.G = harness.addon_module("bake.transfer.glossy_bounce")
        from sh import ggx
        cls.ggx = ggx

    def test_filter_glossy_blur(self):
        """Cycles' blur 0.5 sqrt(1 - cos / (pi g)) averaged over cosine-distributed rays: between its values at
        cos 1 and cos 0 (0.41 and 0.5 for g = 1), none for g = 0, sharper for a smaller g."""
        a = self.G.blur_alpha(1.0)
        self.assertAlmostEqual(a, 0.4435, delta=0.002)
        self.assertTrue(0.5 * math.sqrt(1 - 1 / math.pi) < a < 0.5)
        self.assertEqual(self.G.blur_alpha(0.0), 0.0)
        self.assertLess(self.G.blur_alpha(0.5), a)

    def test_reflected_energy_is_the_sun_angle_albedo(self):
        """Over cosine-distributed view directions the weight pi f(o, s) / S(1) averages to E(mu_s) / S(1)
        (reciprocity: all the layer reflects of a sun at mu_s); the diffuse bounce's weight is 1."""
        ggx, rng = self.ggx, np.random.default_rng(3)
        u = rng.random((200000, 2))
        c = np.sqrt(u[:, 0])
        s_ = np.sqrt(1 - c * c)
        o = np.stack([s_ * np.cos(2 * np.pi * u[:, 1]), s_ * np.sin(2 * np.pi * u[:, 1]), c], axis=1)
        n = np.broadcast_to([0.0, 0.0, 1.0], o.shape)
        for elevation in (25.0, 60.0):
            e = math.radians(elevation)
            sun = np.array([[math.cos(e), 0.0, math.sin(e)]])
            f0, eta = ggx.principled_f0(1.5, 1.0)
            lobe = self.G._Lobe(0.5, 0.0, f0, eta, 0.25)
            r = lobe.ratio(o.astype(np.float32), n.astype(np.float32), sun)[:, 0].astype(np.float64)
            want = float(ggx.directional_albedo(0.5, math.sin(e), f0, round(eta, 6))) / \
                float(ggx.directional_albedo(0.5, 1.0, f0, round(eta, 6)))
            self.assertAlmostEqual(float(r.mean()), want, delta=0.02 * want)
            self.assertGreater(want, 1.1 if elevation < 30 else 1.0)


    def test_sun_bounced_share(self):
        """The bounced share of a sun's column where it shines (the highlight's visibility leaves it out): the 95th
        percentile of bounced / direct over the rows lit at half the largest direct light or more; rows in the shadow
        (direct 0) and dim rows are not counted; none lit: 0."""
        E = harness.addon_module("bake.transfer.engine")
        nn, rng = 4, np.random.default_rng(2)
        direct = np.concatenate([np.full(100, 0.3), np.full(50, 0.05), np.zeros(50)])     # lit, dim, shadow
        ratio = np.concatenate([rng.uniform(0.1, 0.2, 100), np.full(50, 5.0), np.zeros(50)])
        bounced = direct * ratio + np.concatenate([np.zeros(150), np.full(50, 0.04)])      # the shadow's bounce
        T0 = np.zeros((200, nn + 1))
        T0[:, nn] = direct
        final = np.zeros((200, 3 * nn + 3))
        final[:, 3 * nn:] = (direct + bounced)[:, None] * np.array([0.9, 1.0, 1.1])
        want = float(np.percentile(ratio[:100], 95))
        self.assertAlmostEqual(E._sun_bounced(T0, final, nn, 1)[0], want, places=6)
        self.assertEqual(E._sun_bounced(np.zeros((5, nn + 1)), np.zeros((5, 3 * nn + 3)), nn, 1), [0.0])

    def test_fast_lobe_is_sh_ggx(self):
        """The bake's float32 lobe (tabulated Fresnel and multiple scattering) against ``sh.ggx.sun_highlight``:
        a dielectric and a half-metal, random views, normals and suns, within 0.5% of the largest value."""
        ggx, rng = self.ggx, np.random.default_rng(5)
        n = rng.normal(size=(4000, 3))
        n /= np.linalg.norm(n, axis=1, keepdims=True)
        o = rng.normal(size=(4000, 3))
        o /= np.linalg.norm(o, axis=1, keepdims=True)
        o = np.where((np.sum(o * n, axis=1) < 0)[:, None], -o, o)
        suns = np.array([[0.6, 0.0, 0.8], [-0.3, 0.9, 0.3]])
        suns /= np.linalg.norm(suns, axis=1, keepdims=True)
        f0, eta = ggx.principled_f0(1.45, 0.7)
        for metallic in (0.0, 0.5):
            lobe = self.G._Lobe(0.4, metallic, f0, eta, 0.0)
            got = lobe.ratio(o.astype(np.float32), n.astype(np.float32), suns)
            parts = [(1 - metallic, f0, round(eta, 6))] + ([(metallic, self.G.METAL_F0, "schlick")] if metallic else [])
            S1 = sum(w * float(ggx.directional_albedo(0.4, 1.0, f, shape)) for w, f, shape in parts)
            for s, d in enumerate(suns):
                mu_s = n @ d
                want = sum(w * ggx.sun_highlight(o, n, d, 0.4, f, shape) for w, f, shape in parts)
                want = np.where(mu_s > 1e-6, np.pi * want / np.maximum(mu_s, 1e-6) / S1, 0.0)
                np.testing.assert_allclose(got[:, s], want, atol=5e-3 * want.max())


class GlossyBounceCase(unittest.TestCase):
    @classmethod
    def setUpClass(cls):
        harness.ensure_addon()
        cls.G = harness.addon_module("bake.transfer.glossy_bounce")

    def setUp(self):
        b = sup.bpy()
        self.scene = harness.reset()
        constant_world(b, self.scene, 0.0)
        self.assertEqual(b.ops.prt.world_to_sh(order=3, auto_order=False, split_sun=False), {'FINISHED'})
        self.mat, self.bsdf = glossy_floor(b)
        sun_lamp(elevation=25.0, azimuth=0.0, strength=3.0, color=(1.0, 1.0, 1.0), angle=1.0)

    def bounced(self, receiver, **bake):
        """The receiver's bounced light: Interreflected (4 bounces) minus Shadowed, per vertex or texel."""
        b = sup.bpy()
        out = []
        for mode in ('SHADOWED', 'INTERREFLECTED'):
            sup.select_only([receiver])
            self.assertEqual(b.ops.prt.bake_transfer(mode=mode, order=3, bounces=4, **bake), {'FINISHED'})
            out.append(self.lighting(receiver, bake.get('target', 'VERTICES')))
        return out[1] - out[0]

    def lighting(self, ob, target):
        if target == 'VERTICES':
            return sup.prt_lighting(ob)
        b = sup.bpy()
        sup.select_only([ob])
        self.assertEqual(b.ops.prt.apply_lighting(), {'FINISHED'})
        images = harness.addon_module("bake.store.images")
        return images.image_pixels(b.data.images[f"{ob.name} PRT lighting"])[:, :3].astype(np.float64)

    def without_reflection(self, fn):
        """``fn()`` with the bake's glossy sun reflection off (the glossy share bounced diffusely, as before it)."""
        saved = self.G.reflection
        self.G.reflection = lambda *a, **k: None
        try:
            return fn()
        finally:
            self.G.reflection = saved


class TestWallBesideAGlossyFloor(GlossyBounceCase):
    def setUp(self):
        super().setUp()
        self.floor = sup.grid("Floor", size=4.0, cuts=16, mat=self.mat)
        self.wall = sup.grid("Wall", size=4.0, cuts=24, location=(-2.0, 0.0, 2.0),
                             rotation=(0.0, math.pi / 2, 0.0), mat=sup.diffuse_material("wall"))
        sup.bpy().context.view_layer.update()
        n = self.wall.matrix_world.to_3x3() @ self.wall.data.vertices[0].normal
        self.assertGreater(n.x, 0.99, "the wall faces the floor")

    def test_vertices_against_cycles_indirect(self):
        """Cycles' defaults (Filter Glossy 1): the wall's bounced light within 8% of Cycles' mean and 12% per vertex
        (measured 1.055, 8.2%); the glossy share bounced diffusely is 0.79 of it (23%). Filter Glossy 0: the
        floor reflects the sun sharper, up the wall's foot, and the bake follows (measured 1.06, 13.6%)."""
        ref = sup.cycles_bake(self.wall, samples=512, passes=frozenset({'INDIRECT'}))
        ours = self.bounced(self.wall, samples=256, target='VERTICES')
        diffuse = self.without_reflection(lambda: self.bounced(self.wall, samples=256, target='VERTICES'))
        ratio, e = float(ours.mean() / ref.mean()), sup.rel_rms(ours, ref)
        ratio0, e0 = float(diffuse.mean() / ref.mean()), sup.rel_rms(diffuse, ref)
        self.scene.cycles.blur_glossy = 0.0
        ref_sharp = sup.cycles_bake(self.wall, samples=512, passes=frozenset({'INDIRECT'}))
        sharp = self.bounced(self.wall, samples=256, target='VERTICES')
        ratio_s, e_s = float(sharp.mean() / ref_sharp.mean()), sup.rel_rms(sharp, ref_sharp)
        print(f"\nwall beside a glossy floor, bounced light against Cycles' Indirect: {ratio:.3f} of its mean, "
              f"{100 * e:.1f}% (glossy share bounced diffusely: {ratio0:.3f}, {100 * e0:.1f}%); Filter Glossy 0: "
              f"{ratio_s:.3f}, {100 * e_s:.1f}% (Cycles' mean {ref_sharp.mean() / ref.mean():.2f}x its default's)")
        self.assertGreater(ref_sharp.mean(), 1.3 * ref.mean(), "Filter Glossy 0 reflects more up the wall")
        self.assertLess(ratio0, 0.85, "the diffuse bounce alone misses the reflection")
        self.assertLess(abs(ratio - 1.0), 0.08)
        self.assertLess(e, 0.12)
        self.assertLess(abs(ratio_s - 1.0), 0.1)
        self.assertLess(e_s, 0.18)

    def test_no_glossy_layer_no_change(self):
        """Specular IOR Level 0: nothing to reflect; the bake is the diffuse bounce's, within 3% of Cycles."""
        self.bsdf.inputs["Specular IOR Level"].default_value = 0.0
        ref = sup.cycles_bake(self.wall, samples=512, passes=frozenset({'INDIRECT'}))
        ours = self.bounced(self.wall, samples=256, target='VERTICES')
        self.assertLess(abs(float(ours.mean() / ref.mean()) - 1.0), 0.03)
        self.assertLess(sup.rel_rms(ours, ref), 0.07)


class TestLightMappedWallAndFloor(GlossyBounceCase):
    def test_light_maps_against_cycles_indirect(self):
        """Both light-mapped (the reflection gathered from the floor's texels): the wall's 32 x 32 map within 8% of
        a Cycles image bake's mean (Indirect pass) and 15% per texel; diffusely bounced glossy share below 0.85."""
        from test_lightmap import cycles_image_bake, plane_with_uv
        b = sup.bpy()
        floor = plane_with_uv("Floor", size=4.0)
        floor.data.materials.append(self.mat)
        wall = plane_with_uv("Wall", size=4.0, location=(-2.0, 0.0, 2.0))
        wall.rotation_euler = (0.0, math.pi / 2, 0.0)
        wall.data.materials.append(sup.diffuse_material("wall"))
        b.context.view_layer.update()
        R = 32
        bake = dict(samples=256, target='TEXELS', resolution=R)
        sup.select_only([floor, wall])

        def both():
            out = []
            for mode in ('SHADOWED', 'INTERREFLECTED'):
                sup.select_only([floor, wall])
                self.assertEqual(b.ops.prt.bake_transfer(mode=mode, order=3, bounces=4, **bake), {'FINISHED'})
                out.append(self.lighting(wall, 'TEXELS'))
            return out[1] - out[0]
        ours = both()
        diffuse = self.without_reflection(both)
        ref = cycles_image_bake(wall, R, samples=256, passes=frozenset({'INDIRECT'}))
        ratio, e = float(ours.mean() / ref.mean()), sup.rel_rms(ours, ref)
        ratio0 = float(diffuse.mean() / ref.mean())
        print(f"\nlight-mapped wall beside a glossy floor: {ratio:.3f} of Cycles' mean, {100 * e:.1f}% per texel "
              f"(glossy share bounced diffusely: {ratio0:.3f})")
        self.assertLess(ratio0, 0.85)
        self.assertLess(abs(ratio - 1.0), 0.08)
        self.assertLess(e, 0.15)


if __name__ == "__main__":
    unittest.main()

"""Glossy parts on light maps: a light-mapped Principled BSDF shaded with its specular lobe, as vertex bakes are.

The glossy part reads the light map's transfer through its group's outputs (the specular occlusion's first bands,
each split sun's transfer with its edges) instead of vertex attributes. Checked against Cycles' render of the real
material, against the same ground baked per vertex, and in Eevee against Cycles (the same PRT material).
"""

import os
import unittest

import numpy as np

from test_glossy import HDRI, GlossyCase, eevee_engine, rel_rms

RES = 64


class GlossyGround(GlossyCase):
    """A glossy dielectric ground under a dark box, the low sunrise sun split out, seen from where the ground
    mirrors the sun (orthographic, the sun's highlight in the middle of the picture)."""

    def scene_with_sun(self, roughness=0.5, metallic=0.0):
        bpy = self.bpy
        self.assertEqual(bpy.ops.prt.load_hdri(filepath=os.path.join(HDRI, "sunrise.exr"), order=8), {'FINISHED'})
        self.assertEqual(bpy.ops.prt.world_to_sh(order=8, split_sun=True, force=True), {'FINISHED'})
        s = np.array(self.lighting.scene_suns(self.scene)[0][0], dtype=np.float64)
        s /= np.linalg.norm(s)
        bpy.ops.mesh.primitive_grid_add(x_subdivisions=48, y_subdivisions=48, size=4.0)
        ground = bpy.context.active_object
        ground.name = "Ground"
        ground.data.materials.append(self.material("floor", Roughness=roughness, Metallic=metallic,
                                                   Base_Color=(0.6, 0.6, 0.6, 1.0)))
        box = self.sup.bmesh_object("Box", lambda bm, bmesh: bmesh.ops.create_cube(bm, size=0.8), (0.4, 0.4, 0.4),
                                    self.sup.diffuse_material("dark", (0.1, 0.1, 0.1)))
        box.data.polygons.foreach_set("use_smooth", [False] * len(box.data.polygons))
        view = np.array([-s[0], -s[1], s[2]])           # the ground mirrors the sun toward the camera at its centre
        view /= np.linalg.norm(view)
        pitch, yaw = np.arccos(view[2]), np.arctan2(view[1], view[0]) + np.pi / 2
        self.camera(tuple(6.0 * view), (pitch, 0.0, yaw), 4.5, res=RES)
        return ground, box

    def bake(self, objects, target, **kw):
        """Interreflected (RGB transfer: the glossy part reads channel means), one bounce."""
        self.sup.select_only(objects)
        self.assertEqual(self.bpy.ops.prt.bake_transfer(order=5, mode='INTERREFLECTED', bounces=1, samples=64,
                                                        target=target, **kw), {'FINISHED'})
        self.assertEqual(self.bpy.ops.prt.setup_shading(glossy=True), {'FINISHED'})


class TestGlossyLightMap(GlossyGround):
    def test_light_map_against_cycles_vertices_and_eevee(self):
        ground, box = self.scene_with_sun()
        ref = self.render("gl_ref", 256)
        self.bake([ground, box], 'TEXELS', resolution=64, texel_density=0.0)
        nodes = ground.material_slots[0].material.node_tree.nodes
        self.assertIsNotNone(nodes.get("PRT Glossy"))
        self.assertTrue(any(n.label == "sun 0 highlight" for n in nodes))
        self.assertIsNotNone(nodes.get("PRT Specular Occlusion"))
        self.assertIsNotNone(nodes.get("PRT Specular Occlusion Eevee"), "the Eevee output has its own copy")
        lm = self.render("gl_lm", 1)
        ee = self.render("gl_ee", 1, eevee_engine(self.bpy))
        self.assertEqual(self.bpy.ops.prt.setup_shading(glossy=False), {'FINISHED'})
        self.assertIsNone(ground.material_slots[0].material.node_tree.nodes.get("PRT Glossy"))
        diffuse = self.render("gl_diffuse", 1)
        self.assertEqual(self.bpy.ops.prt.remove_shading(), {'FINISHED'})
        self.bake([ground, box], 'VERTICES')
        vx = self.render("gl_vx", 1)
        m = (ref[..., 3] > 0.999) & (lm[..., 3] > 0.999) & (vx[..., 3] > 0.999) & (ee[..., 3] > 0.999)
        e_lm, e_vx = rel_rms(lm[m][:, :3], ref[m][:, :3]), rel_rms(vx[m][:, :3], ref[m][:, :3])
        e_ee, e_d = rel_rms(ee[m][:, :3], lm[m][:, :3]), rel_rms(diffuse[m][:, :3], ref[m][:, :3])
        print(f"glossy ground: light map vs Cycles {100 * e_lm:.2f}%, vertices vs Cycles {100 * e_vx:.2f}%, "
              f"Eevee vs Cycles (light map) {100 * e_ee:.2f}%, the light map shaded diffuse {100 * e_d:.1f}%")
        self.assertGreater(e_d, 0.3)                    # the sun's highlight: what the glossy part adds
        self.assertLess(e_lm, 0.04)                     # measured 2.8% (the vertices' coarser sun shadow: 5.9%)
        self.assertLess(e_lm, e_vx)
        self.assertLess(e_ee, 0.005)                    # measured 0.04%


class TestSunLampHighlight(GlossyGround):
    """A Sun lamp's highlight on a glossy light map whose glossy part reads the world's HDRI prefiltered (the sunrise
    HDRI at order 8, its sun not split; roughness 0.3): a white box on the ground under a Sun lamp at 35 degrees,
    seen orthographically from the lamp's mirror direction (the highlight over the whole ground but in the box's
    shadow). The prefiltered image holds the world's suns, not the lamps: their highlights stay (they were left
    out with the world's, and the ground was 88% from Cycles' render)."""

    def test_sun_lamp_highlight_against_cycles(self):
        from test_lamps import sun_lamp
        bpy = self.bpy
        self.assertEqual(bpy.ops.prt.load_hdri(filepath=os.path.join(HDRI, "sunrise.exr"), order=8), {'FINISHED'})
        self.assertEqual(bpy.ops.prt.world_to_sh(order=8, split_sun=False, force=True), {'FINISHED'})
        sun_lamp(elevation=35.0, azimuth=0.0, strength=4.0, color=(1.0, 1.0, 1.0), angle=1.0)
        bpy.ops.mesh.primitive_grid_add(x_subdivisions=48, y_subdivisions=48, size=4.0)
        ground = bpy.context.active_object
        ground.name = "Ground"
        ground.data.materials.append(self.material("floor", Roughness=0.3, Base_Color=(0.5, 0.5, 0.5, 1.0)))
        box = self.sup.bmesh_object("Box", lambda bm, bmesh: bmesh.ops.create_cube(bm, size=0.8), (0.4, 0.0, 0.4),
                                    self.sup.diffuse_material("white", (0.9, 0.9, 0.9)))
        box.data.polygons.foreach_set("use_smooth", [False] * len(box.data.polygons))
        e = np.radians(35.0)
        view = np.array([-np.cos(e), 0.0, np.sin(e)])      # the ground mirrors the lamp toward the camera
        self.camera(tuple(6.0 * view), (np.arccos(view[2]), 0.0, np.arctan2(view[1], view[0]) + np.pi / 2), 4.5,
                    res=RES)
        ref = self.render("sl_ref", 256)
        self.bake([ground, box], 'TEXELS', resolution=RES, texel_density=0.0)
        nodes = ground.material_slots[0].material.node_tree.nodes
        self.assertTrue(any(n.label == "sun 0 highlight" for n in nodes), "the lamp's highlight is there")
        meta = self.harness.addon_module("bake.store.texel_store").read_transfer(ground.data)[1]
        share = meta["sun_bounced"][0]
        self.assertTrue(any(n.label.startswith("sun 0: bounced share") for n in nodes))
        lm = self.render("sl_lm", 1)
        m = (ref[..., 3] > 0.999) & (lm[..., 3] > 0.999)
        e_lm = rel_rms(lm[m][:, :3], ref[m][:, :3])
        print(f"a Sun lamp's highlight on a light map with the HDRI prefiltered: {100 * e_lm:.2f}% against Cycles "
              f"(the sun's bounced share {share:.3f})")
        self.assertTrue(0.02 < share < 0.5, share)
        self.assertLess(e_lm, 0.08)                      # measured 5.8% (88% without the lamp's highlight)


class TestGlossyWallReflectsTheRoom(GlossyGround):
    """A glossy wall (dark, roughness 0.4) beside a white floor in a Sun lamp's light, seen at a grazing angle, where
    its glossy layer mirrors the sunlit floor: the part of its lobe the floor occludes from the sky reflects the
    floor's light (the surroundings' light: the point's lighting less the suns' direct light), not nothing."""

    def wall_beside_floor(self):
        """(wall, floor, Cycles' render of the real materials, masks: the wall, its foot, the wall above it)."""
        wall, floor = self.sup.wall_beside_floor(0.1, 40.0, 20.0, 4.0, 24,
                                                 self.material("wall", Roughness=0.4, Base_Color=(0.1, 0.1, 0.1, 1.0)),
                                                 order=3, floor_cuts=16)
        d = np.array([0.35, -0.9, 0.25])                   # from the wall's middle toward the camera: grazing
        d /= np.linalg.norm(d)
        self.camera(tuple(np.array([-2.0, 0.0, 1.2]) + 6.0 * d),
                    (np.arccos(d[2]), 0.0, np.arctan2(d[1], d[0]) + np.pi / 2), 3.0, res=RES)
        ref = self.render("fw_ref", 256)
        cols, rows = np.arange(RES)[None, :], np.arange(RES)[:, None]
        m = ref[..., 3] > 0.999
        middle = m & (cols > 17) & (cols < 45)
        return wall, floor, ref, (m, middle & (rows >= 30) & (rows < 46), middle & (rows < 30))

    @staticmethod
    def errors(ref, shots, masks):
        """{(region, key): (relative RMS, mean ratio)} of ``shots`` {False: .., True: ..} against ``ref`` over the
        wall, its foot and the wall above it (``masks``), where both pictures see the wall."""
        seen = shots[True][..., 3] > 0.999
        out = {}
        for region, mask in zip(("wall", "foot", "top"), masks):
            for key, shot in shots.items():
                x, r = shot[mask & seen][:, :3], ref[mask & seen][:, :3]
                out[region, key] = (rel_rms(x, r), float(x.mean() / r.mean()))
        return out

    def test_occluded_lobe_reflects_the_surroundings(self):
        bpy = self.bpy
        wall, floor, ref, (m, foot, top) = self.wall_beside_floor()
        glossy = self.harness.addon_module("bake.shading.glossy")
        self.sup.select_only([wall, floor])
        self.assertEqual(bpy.ops.prt.bake_transfer(order=3, mode='INTERREFLECTED', bounces=3, samples=128,
                                                   target='TEXELS', resolution=RES, texel_density=0.0), {'FINISHED'})
        shots = {}
        for fill in (False, True):
            glossy.FILL_OCCLUDED = fill
            try:
                if fill:
                    self.assertEqual(bpy.ops.prt.remove_shading(), {'FINISHED'})
                self.assertEqual(bpy.ops.prt.setup_shading(glossy=True), {'FINISHED'})
            finally:
                glossy.FILL_OCCLUDED = True
            shots[fill] = self.render(f"fw_{fill}", 1)
        E = self.errors(ref, shots, (m, foot, top))
        (e0, r0), (e1, r1), (f0, q0), (f1, q1) = E["wall", False], E["wall", True], E["foot", False], E["foot", True]
        t1 = E["top", True]
        print(f"glossy wall at a grazing view beside a sunlit floor, against Cycles: the picture {100 * e0:.1f}% -> "
              f"{100 * e1:.1f}% ({r0:.3f} -> {r1:.3f} of the mean), the wall's foot {100 * f0:.1f}% -> {100 * f1:.1f}% "
              f"({q0:.3f} -> {q1:.3f}), the wall above it {100 * t1[0]:.1f}% ({t1[1]:.3f}) with the fill")
        self.assertLess(e1, 0.92 * e0)                   # measured 9.0% -> 7.4%
        self.assertLess(f1, 0.72 * f0)                   # measured 11.0% -> 7.1% (8.1% without the sun gradients,
        self.assertLess(abs(r1 - 1.0), abs(r0 - 1.0))    # 7.5% without their quadratic part)
        self.assertLess(t1[0], 0.064)                    # the wall above: 5.9% (6.7% without the gradients' quadratic)

    def test_relit_vertices_reflect_the_sunlit_floor(self):
        """The same wall baked to vertices at order 5 (RGB past Eevee's attributes: relit): its suns' gradients,
        kept per vertex and summed under the suns' fluxes on the CPU into three attributes, bring its glossy
        reflection of the sunlit floor closer to Cycles', as the light map's do."""
        bpy = self.bpy
        wall, floor, ref, (m, foot, top) = self.wall_beside_floor()
        sungrad = self.harness.addon_module("bake.transfer.sungrad")
        vertex_store = self.harness.addon_module("bake.store.vertex_store")
        shots = {}
        for kept in (False, True):
            sungrad.VERTICES = kept
            try:
                self.sup.select_only([wall, floor])
                self.assertEqual(bpy.ops.prt.bake_transfer(order=5, mode='INTERREFLECTED', bounces=3, samples=256,
                                                           target='VERTICES'), {'FINISHED'})
            finally:
                sungrad.VERTICES = True
            meta = vertex_store.read_meta(wall.data)
            self.assertEqual(meta.get("sun_gradients", 0), 1 if kept else 0)
            self.assertNotIn("sun_gradients", vertex_store.read_meta(floor.data))     # no glossy layer: none kept
            if kept:
                self.assertEqual(bpy.ops.prt.remove_shading(), {'FINISHED'})
            self.assertEqual(bpy.ops.prt.setup_shading(glossy=True), {'FINISHED'})
            self.assertTrue(self.shading.is_relit(wall.material_slots[0].material))
            fills = [a.name for a in wall.data.attributes if a.name in vertex_store.FILL_ATTRS]
            self.assertEqual(fills, list(vertex_store.FILL_ATTRS) if kept else [])
            shots[kept] = self.render(f"fv_{kept}", 1)
        E = self.errors(ref, shots, (m, foot, top))
        (e0, r0), (e1, r1), (f0, q0), (f1, q1) = E["wall", False], E["wall", True], E["foot", False], E["foot", True]
        t0, t1 = E["top", False], E["top", True]
        print(f"relit glossy wall beside a sunlit floor, against Cycles, without -> with the vertices' sun gradients: "
              f"the wall {100 * e0:.1f}% -> {100 * e1:.1f}% ({r0:.3f} -> {r1:.3f} of the mean), its foot "
              f"{100 * f0:.1f}% -> {100 * f1:.1f}% ({q0:.3f} -> {q1:.3f}), above it {100 * t0[0]:.1f}% -> "
              f"{100 * t1[0]:.1f}%")
        self.assertLess(f1, 0.95 * f0)                   # measured 8.4% -> 7.6%
        self.assertLess(e1, 0.98 * e0)                   # measured 8.0% -> 7.8%
        self.assertLess(t1[0], t0[0])                    # measured 5.9% -> 5.6%


class TestGlossyLightMapStack(GlossyGround):
    """The largest light-map layouts with a glossy part: order-8 RGB interreflected transfer, order-8 glossy
    lighting with two zonal lobes, the split sun and up to three Sun lamps. Cycles renders them as Eevee does
    (Cycles' SVM stack: a layout past it renders black there, not in Eevee)."""

    def check(self, sun_lamps, occlusion, eevee):
        ground, box = self.scene_with_sun()
        for k, (rx, rz) in enumerate(((0.6, 0.5), (0.9, 2.5), (0.3, 4.0))[:sun_lamps]):
            lamp = self.bpy.data.lights.new(f"sun{k}", 'SUN')
            lamp.energy = 2.0
            ob = self.bpy.data.objects.new(f"sun{k}", lamp)
            ob.rotation_euler = (rx, 0.0, rz)
            self.scene.collection.objects.link(ob)
        self.sup.select_only([ground, box])
        self.assertEqual(self.bpy.ops.prt.bake_transfer(order=8, mode='INTERREFLECTED', samples=16, bounces=1,
                                                        target='TEXELS', resolution=32, texel_density=0.0),
                         {'FINISHED'})
        self.assertEqual(self.bpy.ops.prt.setup_shading(glossy=True), {'FINISHED'})
        meta = self.harness.addon_module("bake.store.images").read_meta(ground.data)
        self.assertEqual((meta["order"], meta["channels"], meta["suns"]), (8, 3, 1 + sun_lamps))
        nodes = ground.material_slots[0].material.node_tree.nodes
        self.assertEqual(sum(n.label.endswith(" highlight") and not n.name.endswith(" Eevee") for n in nodes),
                         1 + sun_lamps)
        self.assertIn(f"o{occlusion} inputs", nodes["PRT Specular Occlusion"].node_tree.name)
        self.assertEqual(nodes["PRT Glossy Radiance 2"].node_tree.name, "PRT Glossy o8")
        with self.harness.CapturedOutput() as log:
            cy = self.render("stack_cy", 1)
        self.assertNotIn("SVM stack", log.text)
        m = cy[..., 3] > 0.999
        self.assertGreater(m.sum(), 0.1 * RES * RES)
        self.assertGreater(float(cy[m][:, :3].mean()), 1.0)       # measured 4.9-5.5; black (out of stack): 0.02
        if eevee:                   # slow: Eevee compiles this shader for minutes under software GL
            ee = self.render("stack_ee", 1, eevee_engine(self.bpy))
            m &= ee[..., 3] > 0.999
            e = rel_rms(cy[m][:, :3], ee[m][:, :3])
            print(f"order-8 RGB light map, {1 + sun_lamps} suns, glossy: Cycles vs Eevee {100 * e:.2f}%")
            self.assertLess(e, 0.005)                               # measured 0.04%

    def test_one_sun(self):
        self.check(0, 3, eevee=False)

    def test_four_suns(self):
        self.check(3, 1, eevee=True)


if __name__ == "__main__":
    unittest.main()

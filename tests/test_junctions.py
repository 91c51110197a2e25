"""Vertex samples where surfaces meet, against Cycles vertex bakes (DIRECT, shadowed transfer, order 3).

Cycles bakes a vertex as the mean over its face corners, each shaded just inside the corner's triangle with the
corner's normal; the bake's corner samples do the same, so vertices on another object's surface (a floor vertex at
the foot of a wall) and the edges of flat-shaded meshes agree with Cycles. Small meshes and 64 Cycles samples.
"""

import os
import unittest

import numpy as np

import harness
import test_bake_support as sup

CYCLES_SPP = 64


class JunctionCase(unittest.TestCase):
    @classmethod
    def setUpClass(cls):
        harness.ensure_addon()
        import bpy
        cls.bpy = bpy

    def bake(self, objects, **kw):
        sup.select_only(objects)
        self.assertEqual(self.bpy.ops.prt.bake_transfer(**kw), {'FINISHED'})

    @staticmethod
    def luminance(rgb):
        return np.asarray(rgb) @ np.array([0.2126, 0.7152, 0.0722])

    def junction_ratios(self, ours, ref, co, lines):
        """Median ours/Cycles luminance over the vertices of each junction line {label: mask}."""
        out = {}
        for label, mask in lines.items():
            self.assertGreater(int(mask.sum()), 2, label)
            out[label] = float(np.median(self.luminance(ours[mask]) / self.luminance(ref[mask])))
        return out


class TestRoomFloor(JunctionCase):
    def test_floor_of_an_open_room(self):
        """Floor and three walls as separate objects meeting at the floor's edges: every junction line within
        15% of Cycles (median), the whole floor within 8%."""
        scene = harness.reset()
        sup.setup_world(scene)
        mat = sup.diffuse_material("white")
        h = np.pi / 2
        floor = sup.grid("Floor", size=2.0, cuts=8, mat=mat)
        walls = [sup.grid("Back", size=2.0, cuts=4, location=(0, 1, 1), rotation=(h, 0, 0), mat=mat),
                 sup.grid("Left", size=2.0, cuts=4, location=(-1, 0, 1), rotation=(0, h, 0), mat=mat),
                 sup.grid("Right", size=2.0, cuts=4, location=(1, 0, 1), rotation=(0, -h, 0), mat=mat)]
        ref = sup.cycles_bake(floor, samples=CYCLES_SPP)
        self.bake([floor], mode='SHADOWED', order=3, samples=256)
        ours = sup.prt_lighting(floor)
        co = np.array([v.co for v in floor.data.vertices])
        inner = np.abs(co[:, 0]) < 0.99
        lines = {"back": (co[:, 1] > 0.99) & inner, "left": (co[:, 0] < -0.99) & (co[:, 1] < 0.99),
                 "right": (co[:, 0] > 0.99) & (co[:, 1] < 0.99)}
        ratios = self.junction_ratios(ours, ref, co, lines)
        err = sup.rel_rms(ours, ref)
        print(f"\nroom floor vs Cycles {CYCLES_SPP} spp: junction medians "
              + ", ".join(f"{k} {v:.3f}" for k, v in ratios.items()) + f"; floor {100 * err:.2f} %")
        for label, r in ratios.items():
            with self.subTest(wall=label):
                self.assertLess(abs(r - 1.0), 0.15)
        self.assertLess(err, 0.08)
        self.assertTrue(all(w.data.get("prt") is None for w in walls), "only the floor was baked")


class TestBoxOnFloor(JunctionCase):
    def test_box_resting_on_a_floor(self):
        """A box resting on a floor (its sides between two rows of floor vertices): the floor vertices next to each
        side within 15% of Cycles (median per side), the floor within 8%, the floor under the box dark (the contact
        shadow is kept), and the box's lowest vertices, which lie on the floor, within 15% (median per side).

        (Floor vertices exactly on a box edge are left out: half their corners lie under the box, and Cycles'
        shading points there sit on the box's bottom edge, where its hits are a matter of rounding.)"""
        scene = harness.reset()
        sup.setup_world(scene)
        mat = sup.diffuse_material("white")
        floor = sup.grid("Floor", size=4.0, cuts=16, mat=mat)          # vertex rows every 0.25
        box = sup.closed_box("Box", size=1.1, cuts=1, inward=False)     # sides at +-0.55
        box.location = (0, 0, 0.55)
        box.data.materials.append(mat)
        refs = [sup.cycles_bake(o, samples=CYCLES_SPP) for o in (floor, box)]
        self.bake([floor, box], mode='SHADOWED', order=3, samples=256)
        ours = [sup.prt_lighting(o) for o in (floor, box)]
        co = np.array([v.co for v in floor.data.vertices])
        ax, ay = np.abs(co[:, 0]), np.abs(co[:, 1])
        next_to = lambda a, b, s: (np.abs(a - 0.75) < 1e-6) & (b < 0.6) & (np.sign(s) > 0)
        lines = {"+x": next_to(ax, ay, co[:, 0]), "-x": next_to(ax, ay, -co[:, 0]),
                 "+y": next_to(ay, ax, co[:, 1]), "-y": next_to(ay, ax, -co[:, 1])}
        ratios = self.junction_ratios(ours[0], refs[0], co, lines)
        bco = np.array([v.co for v in box.data.vertices])
        low = np.abs(bco[:, 2] + 0.55) < 1e-6
        sides = {f"box {k}": low & (bco[:, i] * s > 0.54) for k, i, s in
                 (("+x", 0, 1), ("-x", 0, -1), ("+y", 1, 1), ("-y", 1, -1))}
        ratios.update(self.junction_ratios(ours[1], refs[1], bco, sides))
        err = sup.rel_rms(ours[0], refs[0])
        under = np.all(np.abs(co[:, :2]) < 0.55, axis=1)
        open_floor = np.all(np.abs(co[:, :2]) > 1.5, axis=1)
        print(f"\nbox on floor vs Cycles {CYCLES_SPP} spp: junction medians "
              + ", ".join(f"{k} {v:.3f}" for k, v in ratios.items()) + f"; floor {100 * err:.2f} %; under the box "
              f"{self.luminance(ours[0][under]).max():.4f} "
              f"(open floor {self.luminance(ours[0][open_floor]).mean():.3f})")
        for label, r in ratios.items():
            with self.subTest(side=label):
                self.assertLess(abs(r - 1.0), 0.15)
        self.assertLess(err, 0.08)
        self.assertLess(self.luminance(ours[0][under]).max(), 0.02 * self.luminance(ours[0][open_floor]).mean())


class TestFlatCube(JunctionCase):
    def test_flat_shaded_cube_edges_and_corners(self):
        """A flat-shaded cube: Cycles bakes its edge and corner vertices as the mean over their faces' normals;
        the bake agrees within 5% there (the vertex normal alone was ~30% off)."""
        scene = harness.reset()
        sup.setup_world(scene)
        cube = sup.closed_box("Cube", size=1.0, cuts=2, inward=False)
        cube.data.materials.append(sup.diffuse_material("white"))
        self.assertFalse(any(p.use_smooth for p in cube.data.polygons))
        ref = sup.cycles_bake(cube, samples=CYCLES_SPP)
        self.bake([cube], mode='SHADOWED', order=3, samples=128)
        ours = sup.prt_lighting(cube)
        co = np.array([v.co for v in cube.data.vertices])
        edge = np.count_nonzero(np.abs(np.abs(co) - 0.5) < 1e-6, axis=1) >= 2       # on an edge or a corner
        err_edge = sup.rel_rms(ours, ref, edge)
        err_face = sup.rel_rms(ours, ref, ~edge)
        print(f"\nflat cube vs Cycles {CYCLES_SPP} spp: edge and corner vertices {100 * err_edge:.2f} %, face "
              f"interiors {100 * err_face:.2f} %")
        self.assertGreater(int(edge.sum()), 8)
        self.assertLess(err_edge, 0.05)
        self.assertLess(err_face, 0.05)


class TestLune(unittest.TestCase):
    """bake.transfer.lune: the light Cycles drops from below a tilted normal's face, against Monte Carlo sums."""

    @classmethod
    def setUpClass(cls):
        harness.ensure_addon()
        cls.lune = harness.addon_module("bake.transfer.lune")

    def test_dropped_against_monte_carlo(self):
        """The lune's integral at orders 3 and 8, with and without the world's light sampling, for a smooth box's
        corner (54.7 degrees: DC 0.211 of the lobe without, 0.153 with) and a 17-degree tilt, within the sums'
        noise (2M directions)."""
        import sh
        rng = np.random.default_rng(3)
        d = rng.normal(size=(2_000_000, 3))
        d /= np.linalg.norm(d, axis=1)[:, None]
        y00 = 0.5 / np.sqrt(np.pi)
        for n, dc_none, dc_mis in ((np.ones(3) / np.sqrt(3), 0.2113, 0.1533), (np.array([0.3, 0.0, 0.954]), None, None)):
            n = n / np.linalg.norm(n)
            g = np.array([0.0, 0.0, 1.0])
            for order in (3, 8):
                for mis in (False, True):
                    A = self.lune.dropped(n[None], g[None], order, mis)[0]
                    c = d @ n
                    m = (c > 0) & (d @ g < 0)
                    f = (1.0 - self.lune.share(c[m], mis)) * c[m] / np.pi * 4.0 * np.pi / len(d)
                    ref = (sh.basis(d[m], order, assume_unit=True) * f[:, None]).sum(axis=0)
                    np.testing.assert_allclose(A, ref, atol=6e-4)
                    if dc_none is not None:
                        self.assertAlmostEqual(A[0] / y00, dc_mis if mis else dc_none, places=3)

    def test_share(self):
        """No world light sampling: nothing kept; else the power heuristic of a uniform light pdf 1/(4 pi) against
        cos/pi."""
        c = np.array([0.0, 0.25, 1.0])
        np.testing.assert_allclose(self.lune.share(c, False), 0.0)
        np.testing.assert_allclose(self.lune.share(c, True), [1.0, 0.5, 1.0 / 17.0])


class TestSplitNormals(JunctionCase):
    """Smooth meshes whose render normals are not the vertex normals: sharp edges split them, custom normals replace
    them. Cycles bakes each corner with its own normal; so does the bake (the vertex normal alone is off)."""

    def sharp_box(self, constant_world=False):
        scene = harness.reset()
        sup.setup_world(scene)
        if constant_world:                 # a constant white Background: Cycles does not light-sample it
            tree = scene.world.node_tree
            tree.nodes.remove(next(n for n in tree.nodes if n.bl_idname == 'ShaderNodeTexEnvironment'))
            next(n for n in tree.nodes if n.bl_idname == 'ShaderNodeBackground').inputs["Color"].default_value = (
                1.0, 1.0, 1.0, 1.0)
            self.assertEqual(self.bpy.ops.prt.world_to_sh(order=3, force=True), {'FINISHED'})
        box = sup.closed_box("Box", size=1.0, cuts=3, inward=False)
        box.data.materials.append(sup.diffuse_material("white"))
        me = box.data
        me.polygons.foreach_set("use_smooth", [True] * len(me.polygons))
        co = np.array([v.co for v in me.vertices])
        on_box_edge = np.count_nonzero(np.abs(np.abs(co) - 0.5) < 1e-6, axis=1)
        side = np.all(np.abs(np.abs(co[:, :2]) - 0.5) < 1e-6, axis=1)          # the four vertical edges
        for e in me.edges:
            e.use_edge_sharp = bool(side[e.vertices[0]] and side[e.vertices[1]])
        me.update()
        self.assertGreater(sum(e.use_edge_sharp for e in me.edges), 8)
        ref = sup.cycles_bake(box, samples=CYCLES_SPP)
        self.bake([box], mode='SHADOWED', order=3, samples=128)
        return sup.prt_lighting(box), ref, side & (on_box_edge == 2), on_box_edge == 1, on_box_edge == 3

    def test_smooth_box_with_sharp_vertical_edges(self):
        """On the sharp edges each side's corners keep their side's normal (the vertex normal, their mean, would
        point between the sides); inside the faces the normals are the vertex normals."""
        ours, ref, sharp, inside, _corners = self.sharp_box()
        err_sharp, err_inside = sup.rel_rms(ours, ref, sharp), sup.rel_rms(ours, ref, inside)
        print(f"\nsmooth box, sharp vertical edges, vs Cycles {CYCLES_SPP} spp: on the sharp edges "
              f"{100 * err_sharp:.2f} %, inside the faces {100 * err_inside:.2f} %")
        self.assertGreater(int(sharp.sum()), 8)
        self.assertLess(err_sharp, 0.03)            # measured 0.14% at 256 spp
        self.assertLess(err_inside, 0.03)

    def test_normals_tilted_45_degrees_from_their_face(self):
        """A smooth box's corner vertices (normals 45 degrees and more from each face). Cycles drops part of the
        light from below the face's plane (its diffuse BSDF's own samples there count zero; its light samples of
        an image world count with their MIS weight: bake.transfer.lune): 1.7% at 256 spp (counting all of it, as
        the bake did, was 17% high; none of it 7.3% low)."""
        ours, ref, _sharp, _inside, corners = self.sharp_box()
        err = sup.rel_rms(ours, ref, corners)
        print(f"\nsmooth box corners vs Cycles {CYCLES_SPP} spp: {100 * err:.2f} %")
        self.assertLess(err, 0.04)

    def test_box_corners_under_a_constant_world(self):
        """The same corners under a constant white world, which Cycles does not light-sample (its MIS is off): none
        of the light from below the faces is kept, 0.79 of the sky at every corner (0.85 with the light sampling,
        1.0 counting all of it); measured 1.3% at 64 spp (0.44% at 256)."""
        ours, ref, _sharp, _inside, corners = self.sharp_box(constant_world=True)
        err = sup.rel_rms(ours, ref, corners)
        print(f"\nsmooth box corners, constant world, vs Cycles {CYCLES_SPP} spp: {100 * err:.2f} % "
              f"(Cycles {ref[corners].mean():.3f})")
        self.assertLess(abs(ref[corners].mean() - 0.788), 0.02)          # (1 + cos 54.7 degrees) / 2
        self.assertLess(err, 0.02)

    def test_custom_normals_tilted_toward_the_sun(self):
        """Custom normals tilted 30 degrees toward the sunset's sun: the sun's cosine changes, which Cycles and the
        bake both see (the vertex normals, straight up, would be far off). Order-8 lighting: at order 3 its truncation
        (1-3%) hides what the bake keeps of the light from below the plane (bake.transfer.lune)."""
        bpy = self.bpy
        harness.reset()
        self.assertEqual(bpy.ops.prt.load_hdri(filepath=os.path.join(harness.DATA, "hdri", "sunset.exr"), order=8,
                                               split_sun=True), {'FINISHED'})
        lighting = harness.addon_module("bake.lighting.lighting")
        s = np.array(lighting.scene_suns(bpy.context.scene)[0][0], dtype=np.float64)
        az = np.array([s[0], s[1], 0.0]) / np.hypot(s[0], s[1])
        tilt = np.radians(30.0)
        normal = np.cos(tilt) * np.array([0.0, 0.0, 1.0]) + np.sin(tilt) * az
        ground = sup.grid("Ground", size=2.0, cuts=6, mat=sup.diffuse_material("white"))
        me = ground.data
        me.polygons.foreach_set("use_smooth", [True] * len(me.polygons))
        if hasattr(me, "use_auto_smooth"):
            me.use_auto_smooth = True
        me.normals_split_custom_set([tuple(normal)] * len(me.loops))
        ref = sup.cycles_bake(ground, samples=CYCLES_SPP)
        self.bake([ground], mode='SHADOWED', order=8, samples=128)
        ours = sup.prt_lighting(ground)
        err = sup.rel_rms(ours, ref)
        me.normals_split_custom_set([(0.0, 0.0, 1.0)] * len(me.loops))
        up = sup.cycles_bake(ground, samples=CYCLES_SPP)
        gap = sup.rel_rms(up, ref)
        print(f"\ncustom normals tilted 30 degrees toward the sun vs Cycles {CYCLES_SPP} spp: {100 * err:.2f} % "
              f"(Cycles with the normals straight up differs by {100 * gap:.1f} %)")
        self.assertGreater(gap, 0.15)
        self.assertLess(err, 0.03)                  # measured 1.5% / 1.9% (5.0.1 / 4.2.23; order-8 SH, 64 spp)


if __name__ == "__main__":
    unittest.main()

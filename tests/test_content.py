"""Scene content as Cycles sees it: modifier stacks (bake of the original vertices at their evaluated positions).

Cycles' vertex bake of an object with modifiers writes each original vertex's value computed at its evaluated copy
(Subdivision Surface: the limit position); these tests compare against it directly.
"""

import os
import unittest

import numpy as np

import harness
import test_bake_support as sup


class ContentCase(unittest.TestCase):
    @classmethod
    def setUpClass(cls):
        harness.ensure_addon()
        import bpy
        cls.bpy = bpy
        cls.transfer = harness.addon_module('bake.transfer.engine')
        cls.vertex_store = harness.addon_module('bake.store.vertex_store')
        cls.storage = harness.addon_module('bake.store.vertex_store')
        cls.mesh = harness.addon_module('bake.scene.geometry')

    def bake(self, objects, **kw):
        sup.select_only(objects)
        r = self.bpy.ops.prt.bake_transfer(**kw)
        self.assertEqual(r, {'FINISHED'})

    def monkey(self, name="Suzanne", location=(0, 0, 1.0)):
        b = self.bpy
        b.ops.mesh.primitive_monkey_add(location=location)
        ob = b.context.object
        ob.name = name
        for p in ob.data.polygons:
            p.use_smooth = True
        ob.data.materials.append(sup.diffuse_material("white"))
        return ob

    def ground(self):
        return sup.grid("Ground", size=6.0, cuts=6, mat=sup.diffuse_material("grey", (0.5, 0.5, 0.5)))

    def data_counts(self):
        b = self.bpy
        return len(b.data.objects), len(b.data.meshes), len(b.data.shape_keys)


class TestModifierMapping(ContentCase):
    def test_subsurf_rows_are_the_applied_mesh_first_vertices(self):
        """The rows stored for the original vertices are the evaluated vertices at their limit positions: the first
        507 vertices of the applied mesh (what Cycles writes)."""
        harness.reset()
        ob = self.monkey()
        ob.shape_key_add(name="Basis")
        ob.shape_key_add(name="Key").value = 0.5          # the temporary copy's shape keys must go too
        mod = ob.modifiers.new("Subdivision", 'SUBSURF')
        mod.levels = 2
        before = self.data_counts()
        dg = self.bpy.context.evaluated_depsgraph_get()
        arr = self.mesh.object_arrays(ob, dg)
        self.assertEqual(self.data_counts(), before)           # the temporary copy is gone
        self.assertEqual(len(arr.original_rows), 507)
        applied = np.array([v.co for v in ob.evaluated_get(dg).data.vertices])[:507]
        world = applied + np.array([0.0, 0.0, 1.0])
        np.testing.assert_allclose(arr.positions[arr.original_rows], world, atol=1e-6)
        self.assertNotIn(self.mesh.modifiers.INDEX_ATTR, ob.data.attributes)

    def test_mirror_array_first_copy(self):
        harness.reset()
        ob = self.monkey()
        ob.modifiers.new("Mirror", 'MIRROR').use_axis = (False, True, False)
        ob.modifiers.new("Array", 'ARRAY').count = 2
        self.bpy.context.view_layer.update()
        dg = self.bpy.context.evaluated_depsgraph_get()
        arr = self.mesh.object_arrays(ob, dg)
        orig = np.array([v.co for v in ob.data.vertices]) + np.array([0.0, 0.0, 1.0])
        np.testing.assert_allclose(arr.positions[arr.original_rows], orig, atol=1e-6)
        self.assertGreater(arr.vertex_count, 3 * 507)

    def test_lost_vertices_refused_naming_the_modifier(self):
        harness.reset()
        sup.setup_world(self.bpy.context.scene)
        ob = self.monkey()
        ob.modifiers.new("Smooth it", 'SUBSURF').levels = 1
        ob.modifiers.new("Melt", 'DECIMATE').ratio = 0.3
        before = sup.state(ob.data), self.data_counts()
        with self.assertRaises(RuntimeError) as cm:
            self.bake([ob], mode='SHADOWED', order=2, samples=8)
        msg = str(cm.exception)
        self.assertIn("'Melt'", msg)
        self.assertIn("Decimate", msg)
        self.assertIn("light-map", msg)
        self.assertEqual((sup.state(ob.data), self.data_counts()), before)

    def test_remesh_refused(self):
        harness.reset()
        sup.setup_world(self.bpy.context.scene)
        ob = self.monkey()
        ob.modifiers.new("Voxels", 'REMESH')
        with self.assertRaises(RuntimeError) as cm:
            self.bake([ob], mode='UNSHADOWED', order=2)
        self.assertIn("'Voxels'", str(cm.exception))


    def test_occluder_modifiers_need_no_mapping(self):
        """Only receivers are mapped: a remeshed occluder shadows a selected ground without a refusal."""
        harness.reset()
        sup.setup_world(self.bpy.context.scene)
        ob = self.monkey()
        ob.modifiers.new("Voxels", 'REMESH')
        ground = self.ground()
        self.bake([ground], mode='SHADOWED', order=2, samples=16)
        self.assertEqual(len(self.vertex_store.read_transfer(ground.data)[0]), len(ground.data.vertices))
        self.bpy.ops.mesh.primitive_plane_add(size=6.0)          # has a UV map
        self.bake([self.bpy.context.object], mode='SHADOWED', order=2, samples=16, target='TEXELS', resolution=16)


class TestModifiersAgainstCycles(ContentCase):
    def check_against_cycles(self, ob, label):
        ground = self.ground()
        ref = sup.cycles_bake(ob, samples=256)
        self.bake([ob], mode='SHADOWED', order=5, samples=256)
        ours = sup.prt_lighting(ob)
        self.bake([ob], mode='UNSHADOWED', order=5)
        unshadowed = sup.prt_lighting(ob)
        err, err_u = sup.rel_rms(ours, ref), sup.rel_rms(unshadowed, ref)
        print(f"\n{label} over a ground, shadowed order 5 vs Cycles 256 spp: {err * 100:.2f} % "
              f"(unshadowed {err_u * 100:.2f} %)")
        self.assertEqual(ours.shape, (len(ob.data.vertices), 3))
        self.assertLess(err, 0.06)
        self.assertLess(err, err_u / 2)           # the shadows matter here: a wrong mapping could not pass
        return ground

    def test_subsurf_suzanne(self):
        harness.reset()
        sup.setup_world(self.bpy.context.scene)
        ob = self.monkey(location=(0, 0, 0.75))
        mod = ob.modifiers.new("Subdivision", 'SUBSURF')
        mod.levels = mod.render_levels = 2
        self.check_against_cycles(ob, "subsurf Suzanne")

    def test_mirror_array(self):
        harness.reset()
        sup.setup_world(self.bpy.context.scene)
        ob = self.monkey(location=(-0.9, -0.6, 0.5))
        ob.scale = (0.5, 0.5, 0.5)
        smooth = ob.modifiers.new("Subdivision", 'SUBSURF')
        smooth.levels = smooth.render_levels = 1
        plane = self.bpy.data.objects.new("MirrorPlane", None)       # an empty at x = 0: the copy at x = +0.9
        sup.link(plane)
        mirror = ob.modifiers.new("Mirror", 'MIRROR')
        mirror.mirror_object = plane
        array = ob.modifiers.new("Array", 'ARRAY')
        array.count = 2
        array.relative_offset_displace = (0.0, 1.6, 0.0)
        self.check_against_cycles(ob, "Subsurf + Mirror + Array Suzanne")


class TestShadingThroughModifiers(ContentCase):
    def test_subdivided_render_interpolates_the_bake(self):
        """The render of a subsurf object interpolates the attributes baked on its original vertices: the evaluated
        mesh carries every prt_t* attribute, and its interpolated lighting is close to a Cycles bake of the applied
        (subdivided) mesh at all of its vertices."""
        harness.reset()
        sup.setup_world(self.bpy.context.scene)
        ob = self.monkey(location=(0, 0, 0.75))
        mod = ob.modifiers.new("Subdivision", 'SUBSURF')
        mod.levels = mod.render_levels = 1
        self.ground()
        self.bake([ob], mode='SHADOWED', order=3, samples=128)
        sup.prt_lighting(ob)
        dg = self.bpy.context.evaluated_depsgraph_get()
        ev = ob.evaluated_get(dg).data
        names = {a.name for a in ev.attributes}
        count = ob.data["prt"]["count"]
        self.assertTrue({f"prt_t{j}" for j in range(count)} <= names, names)
        buf = np.empty(len(ev.vertices) * 4, np.float32)
        ev.attributes["prt_lighting"].data.foreach_get("color", buf)
        interpolated = buf.reshape(-1, 4)[:, :3]
        applied = self.bpy.data.objects.new("Applied", self.bpy.data.meshes.new_from_object(ob.evaluated_get(dg)))
        applied.matrix_world = ob.matrix_world
        sup.link(applied)
        ob.hide_render = True                                  # the applied copy stands in for it
        ref = sup.cycles_bake(applied, samples=128)
        err = sup.rel_rms(interpolated, ref)
        flat = sup.rel_rms(np.broadcast_to(interpolated.mean(axis=0), ref.shape), ref)
        print(f"\nsubsurf Suzanne: interpolated bake vs Cycles at the {len(ref)} subdivided vertices: {err * 100:.2f} % "
              f"(one mean colour: {flat * 100:.2f} %)")
        # The interpolation over the coarse faces costs a few percent (the bake of the vertices themselves: ~1 %).
        self.assertLess(err, 0.11)                # relative RMS (9.5% here; 0.08 was for a mean absolute error)
        self.assertLess(err, flat / 3)


class TestRenderVisibility(ContentCase):
    """A blocker over a ground: hidden from render (object, collection, instance) or with shadow rays off, it casts
    no shadow; with diffuse rays off it shadows but reflects nothing."""

    def scene(self, blocked=True):
        harness.reset()
        sup.setup_world(self.bpy.context.scene)
        ground = sup.grid("Ground", size=2.0, cuts=4, mat=sup.diffuse_material("grey", (0.5, 0.5, 0.5)))
        if not blocked:
            return ground, None
        blocker = sup.grid("Blocker", size=3.0, cuts=1, location=(0, 0, 0.5),
                           mat=sup.diffuse_material("red", (0.9, 0.1, 0.1)))
        blocker.rotation_euler = (np.pi, 0, 0)           # facing the ground: its front side bounces light down
        return ground, blocker

    def ground_lighting(self, ground, mode='SHADOWED'):
        self.bake([ground], mode=mode, order=3, samples=64, adaptive=False)
        return sup.prt_lighting(ground)

    def test_hidden_blockers_cast_no_shadow(self):
        ground, blocker = self.scene()
        shadowed = self.ground_lighting(ground)
        ground, _ = self.scene(blocked=False)
        free = self.ground_lighting(ground)
        self.assertGreater(sup.rel_rms(shadowed, free), 0.3)
        hidings = {
            "hide_render": lambda ob: setattr(ob, "hide_render", True),
            "visible_shadow": lambda ob: setattr(ob, "visible_shadow", False),
            "collection hide_render": self._in_hidden_collection,
            "instance of a hidden instancer": self._hidden_instance,
        }
        for label, hide in hidings.items():
            with self.subTest(label):
                ground, blocker = self.scene()
                hide(blocker)
                self.assertLess(sup.rel_rms(self.ground_lighting(ground), free), 1e-3)
        with self.subTest("eye-hidden blocker still shadows (as in a render)"):
            ground, blocker = self.scene()
            blocker.hide_set(True)
            self.assertLess(sup.rel_rms(self.ground_lighting(ground), shadowed), 1e-6)

    def _in_hidden_collection(self, ob):
        coll = self.bpy.data.collections.new("Hidden")
        self.bpy.context.scene.collection.children.link(coll)
        coll.objects.link(ob)
        self.bpy.context.scene.collection.objects.unlink(ob)
        coll.hide_render = True

    def _hidden_instance(self, ob):
        coll = self.bpy.data.collections.new("Source")
        coll.objects.link(ob)
        self.bpy.context.scene.collection.objects.unlink(ob)
        inst = sup.link(self.bpy.data.objects.new("Instancer", None))
        inst.instance_type = 'COLLECTION'
        inst.instance_collection = coll
        inst.hide_render = True

    def test_diffuse_rays_off_reflects_nothing(self):
        ground, blocker = self.scene()
        lit = self.ground_lighting(ground, 'INTERREFLECTED')
        blocker.visible_diffuse = False
        dark = self.ground_lighting(ground, 'INTERREFLECTED')
        blocker.visible_diffuse = True
        blocker.data.materials[0] = sup.diffuse_material("black", (0.0, 0.0, 0.0))
        black = self.ground_lighting(ground, 'INTERREFLECTED')
        np.testing.assert_allclose(dark, black, atol=1e-6)
        self.assertGreater(float(np.mean(lit[:, 0] - dark[:, 0])), 0.02)     # the red bounce is gone


def principled(name, color=None, image=None):
    """A Principled BSDF material (the default roughness 0.5, IOR 1.5); Base Color from ``image`` over the
    Generated coordinates when given."""
    b = sup.bpy()
    mat = b.data.materials.new(name)
    if b.app.version < (5, 0) or mat.node_tree is None:
        mat.use_nodes = True
    tree = mat.node_tree
    bsdf = next(n for n in tree.nodes if n.bl_idname == 'ShaderNodeBsdfPrincipled')
    if color is not None:
        bsdf.inputs["Base Color"].default_value = (*color, 1.0)
    if image is not None:
        tex = tree.nodes.new('ShaderNodeTexImage')
        tex.image = image
        coords = tree.nodes.new('ShaderNodeTexCoord')
        reroute = tree.nodes.new('NodeReroute')              # the lookup follows reroutes
        tree.links.new(coords.outputs["Generated"], tex.inputs["Vector"])
        tree.links.new(tex.outputs["Color"], reroute.inputs[0])
        tree.links.new(reroute.outputs[0], bsdf.inputs["Base Color"])
        bsdf.inputs["Base Color"].default_value = (1.0, 1.0, 1.0, 1.0)   # what an unmeasured bounce would use
    return mat


def gradient_image(name, left, right, width=16):
    b = sup.bpy()
    img = b.data.images.new(name, width, 4, float_buffer=True)
    t = np.linspace(0.0, 1.0, width)[None, :, None]
    rgb = (1 - t) * np.asarray(left) + t * np.asarray(right)
    px = np.ones((4, width, 4), np.float32)
    px[..., :3] = rgb
    img.pixels.foreach_set(px.ravel())
    img.pack()
    return img


class TestBounceAlbedoAgainstCycles(ContentCase):
    def test_open_box_textured_and_principled_walls(self):
        """Open box under the band-limited sky: left wall a red image texture, right wall plain Principled green,
        back and floor Principled white. The floor's colour bleeding and level follow Cycles."""
        scene = harness.reset()
        sup.setup_world(scene, strength=2.0)
        h = np.pi / 2
        white = principled("white", (0.8, 0.8, 0.8))
        red_tex = principled("red texture", image=gradient_image("red", (0.8, 0.05, 0.05), (0.9, 0.25, 0.05)))
        green = principled("green", (0.05, 0.8, 0.05))
        floor = sup.grid("Floor", size=2.0, cuts=12, mat=white)
        back = sup.grid("Back", size=2.0, cuts=12, location=(0, 1, 1), rotation=(h, 0, 0), mat=white)
        left = sup.grid("Left", size=2.0, cuts=12, location=(-1, 0, 1), rotation=(0, h, 0), mat=red_tex)
        right = sup.grid("Right", size=2.0, cuts=12, location=(1, 0, 1), rotation=(0, -h, 0), mat=green)
        walls = [floor, back, left, right]
        ref = sup.cycles_bake(floor, samples=256, passes={'DIRECT', 'INDIRECT'}, diffuse_bounces=3)
        self.bake(walls, mode='INTERREFLECTED', order=3, samples=256, bounces=3)
        vl = self.bpy.context.view_layer        # the albedo measurement's temporary copies leave no trace
        self.assertEqual(sorted(o.name for o in vl.objects if o is not None), ["Back", "Floor", "Left", "Right"])
        self.assertEqual(len(vl.objects), 4)
        self.assertEqual(sorted(o.name for o in vl.objects if o.select_get()), sorted(o.name for o in walls))
        ours = sup.prt_lighting(floor)
        co = np.array([v.co for v in floor.data.vertices])
        inner = np.all(np.abs(co[:, :2]) < 0.99, axis=1)          # junction vertices left out
        rms = float(np.sqrt(np.mean((ours[inner] - ref[inner]) ** 2)) / np.sqrt(np.mean(ref[inner] ** 2)))
        near_red = inner & (co[:, 0] < -0.5)
        near_green = inner & (co[:, 0] > 0.5)

        def ratio(x, mask, a, b):
            return x[mask, a].mean() / x[mask, b].mean()

        rg_ours, rg_ref = ratio(ours, near_red, 0, 1), ratio(ref, near_red, 0, 1)
        gr_ours, gr_ref = ratio(ours, near_green, 1, 0), ratio(ref, near_green, 1, 0)
        print(f"\nopen box, floor vs Cycles D+I 256 spp: rel RMS {rms * 100:.2f} %; near the textured red wall R/G "
              f"ours {rg_ours:.3f} Cycles {rg_ref:.3f}; near the Principled green wall G/R ours {gr_ours:.3f} "
              f"Cycles {gr_ref:.3f}")
        self.assertLess(rms, 0.08)
        self.assertLess(abs(rg_ours - rg_ref), 0.2 * (rg_ref - 1.0))
        self.assertLess(abs(gr_ours - gr_ref), 0.2 * (gr_ref - 1.0))


class TestBadSceneSettings(ContentCase):
    def test_nan_strength_writes_no_nan(self):
        """A script or driver sets the lighting Strength to NaN or infinity (stored as the largest float): Apply
        Lighting refuses with a message naming the Strength and leaves the mesh as it was."""
        scene = harness.reset()
        sup.setup_world(scene)
        sphere = sup.uv_sphere(mat=sup.diffuse_material("white"))
        self.bake([sphere], mode='UNSHADOWED', order=3)
        sup.prt_lighting(sphere)
        for label, value, words in (("NaN", float("nan"), "Strength is not finite"),
                                    ("inf", float("inf"), "Strength is not finite")):
            with self.subTest(label):
                scene.prt.strength = value
                before = sup.state(sphere.data)
                sup.select_only([sphere])
                with self.assertRaises(RuntimeError) as cm:
                    self.bpy.ops.prt.apply_lighting()
                self.assertIn(words, str(cm.exception))
                self.assertEqual(sup.state(sphere.data), before)
                buf = np.empty(len(sphere.data.vertices) * 4, np.float32)
                sphere.data.attributes["prt_lighting"].data.foreach_get("color", buf)
                self.assertTrue(np.all(np.isfinite(buf)))
                scene.prt.strength = 1.0


def emission_material(name, color, strength):
    """An Emission shader material (no BSDF: it reflects nothing)."""
    mat = sup.diffuse_material(name, color)
    tree = mat.node_tree
    tree.nodes.remove(next(n for n in tree.nodes if n.bl_idname == 'ShaderNodeBsdfDiffuse'))
    out = next(n for n in tree.nodes if n.bl_idname == 'ShaderNodeOutputMaterial')
    em = tree.nodes.new('ShaderNodeEmission')
    em.inputs["Color"].default_value = (*color, 1.0)
    em.inputs["Strength"].default_value = strength
    tree.links.new(em.outputs[0], out.inputs["Surface"])
    return mat


def textured_emission(name, image, strength):
    """A Principled BSDF whose Emission Color comes from ``image`` x ``strength``, over the Object coordinates
    moved by +0.5 (a panel of size 1 or less spans the image once). Not Generated coordinates: in Cycles' vertex
    bakes an Image Texture over them reads one value (measured: a gradient image bakes to its middle value)."""
    mat = principled(name, (0.3, 0.3, 0.3))
    tree = mat.node_tree
    bsdf = next(n for n in tree.nodes if n.bl_idname == 'ShaderNodeBsdfPrincipled')
    tex = tree.nodes.new('ShaderNodeTexImage')
    tex.image = image
    coords = tree.nodes.new('ShaderNodeTexCoord')
    shift = tree.nodes.new('ShaderNodeMapping')
    shift.inputs["Location"].default_value = (0.5, 0.5, 0.0)
    tree.links.new(coords.outputs["Object"], shift.inputs["Vector"])
    tree.links.new(shift.outputs["Vector"], tex.inputs["Vector"])
    tree.links.new(tex.outputs["Color"], bsdf.inputs["Emission Color"])
    bsdf.inputs["Emission Strength"].default_value = strength
    return mat


class TestEmission(ContentCase):
    def test_emissive_panels_light_a_closed_box(self):
        """A closed box (inward normals, grey) lit only by two panels inside it: an Emission shader under the
        ceiling (its back lights the ceiling: Cycles' emission is two-sided) and a Principled BSDF with a textured
        Emission Color by a wall. The interior's lighting follows Cycles Diffuse Direct+Indirect; it is baked
        emitted lighting: the environment's Strength does not scale it."""
        scene = harness.reset()
        sup.setup_world(scene)
        box = sup.closed_box("Box", size=2.0, cuts=5)
        box.data.materials.append(sup.diffuse_material("grey", (0.5, 0.5, 0.5)))
        lamp = sup.grid("Lamp", size=0.8, cuts=2, location=(0.2, 0, 0.9), rotation=(np.pi, 0, 0),
                        mat=emission_material("lamp", (1.0, 0.8, 0.6), 3.0))
        glow = sup.grid("Glow", size=0.8, cuts=2, location=(-0.9, 0, 0), rotation=(0, np.pi / 2, 0),
                        mat=textured_emission("glow", gradient_image("glow", (0.1, 0.9, 0.2), (0.1, 0.3, 0.9)), 2.0))
        ref = sup.cycles_bake(box, samples=256, passes={'DIRECT', 'INDIRECT'}, diffuse_bounces=3)
        self.bake([box, lamp, glow], mode='INTERREFLECTED', order=2, samples=256, bounces=3)
        meta = self.vertex_store.read_meta(box.data)
        self.assertEqual(meta["emission"], 1)
        self.assertEqual(meta["count"], self.vertex_store.eevee_attribute_count(2, 3, 0, emission=True))
        ours = sup.prt_lighting(box)
        err = sup.rel_rms(ours, ref)
        print(f"\nclosed box lit by two emissive panels: rel RMS vs Cycles D+I {100 * err:.2f} %, mean ours "
              f"{ours.mean(axis=0).round(3)} Cycles {ref.mean(axis=0).round(3)}")
        self.assertLess(err, 0.10)
        np.testing.assert_allclose(ours.mean(axis=0), ref.mean(axis=0), rtol=0.05)
        emitted = self.storage.read_emission(box.data)
        scene.prt.strength = 0.0                 # the closed box sees no environment: all of it is emitted
        np.testing.assert_allclose(sup.prt_lighting(box), emitted, rtol=1e-6, atol=1e-7)
        self.assertGreater(float(emitted.mean()), 0.1)

    def test_no_emission_stores_nothing_new(self):
        scene = harness.reset()
        sup.setup_world(scene)
        floor = sup.grid("Floor", size=2.0, cuts=4, mat=sup.diffuse_material("white"))
        wall = sup.grid("Wall", size=2.0, cuts=4, location=(-1, 0, 1), rotation=(0, np.pi / 2, 0),
                        mat=principled("green", (0.1, 0.8, 0.1)))
        self.bake([floor, wall], mode='INTERREFLECTED', order=2, samples=32, bounces=1)
        meta = self.vertex_store.read_meta(floor.data)
        self.assertNotIn("emission", meta)
        self.assertEqual(meta["count"], 3)                          # 3 x 4 RGB values: no room taken
        self.assertEqual(sorted(a.name for a in floor.data.attributes if a.name.startswith("prt_t")),
                         ["prt_t0", "prt_t1", "prt_t2"])
        self.assertIsNone(self.storage.read_emission(floor.data))

    def test_shading_adds_the_emitted_lighting(self):
        """The PRT material renders albedo * (max(transfer . L, 0) + emitted) + its own emission (a Principled
        BSDF's Emission Color x Strength, the Strength linked from a node) in Cycles; doubling the Strength doubles
        only the environment's part."""
        import test_shading as shd
        scene = harness.reset()
        self.bpy.ops.prt.load_hdri(filepath=os.path.join(harness.DATA, "hdri", "sunset.exr"), order=2)
        albedo = (0.7, 0.5, 0.3)
        mat = shd.principled_material(self.bpy, "m", albedo)
        glow, k_glow = (0.2, 0.1, 0.05), 0.5
        bsdf = mat.node_tree.nodes["Principled BSDF"]
        bsdf.inputs["Emission Color"].default_value = (*glow, 1.0)
        bsdf.inputs["Emission Strength"].default_value = 10 * k_glow       # unused: the Strength is linked
        linked = mat.node_tree.nodes.new('ShaderNodeMath')
        linked.operation = 'MULTIPLY'
        linked.inputs[0].default_value, linked.inputs[1].default_value = 0.25 * k_glow, 4.0
        mat.node_tree.links.new(linked.outputs[0], bsdf.inputs["Emission Strength"])
        obj = shd.grid(self.bpy, scene, size=9, material=mat)
        nv = len(obj.data.vertices)
        rng = np.random.default_rng(5)
        T = np.tile([0.3, 0.0, 0.15, 0.0], (nv, 3)) * rng.uniform(0.3, 1.0, (nv, 1))
        E = rng.uniform(0.0, 0.4, (nv, 3))
        self.vertex_store.write_transfer(obj.data, np.concatenate([T, E], axis=1),
                                     dict(order=2, mode='INTERREFLECTED', samples=0, bounces=1, channels=3, rays=0,
                                          seconds=0.0, emission=1))
        sup.select_only([obj])
        self.assertEqual(self.bpy.ops.prt.setup_shading(glossy=False), {'FINISHED'})
        co = np.empty(nv * 3, np.float32)
        obj.data.vertices.foreach_get("co", co)
        co = co.reshape(nv, 3)
        inner = np.all(np.abs(co[:, :2]) < 0.9, axis=1)
        col = np.rint((co[inner, 0] + 0.75) * 4).astype(int)
        row = np.rint((0.75 - co[inner, 1]) * 4).astype(int)
        shd.top_camera(self.bpy, scene, ortho_scale=1.75, res=7)
        coeffs = harness.addon_module('bake.lighting.lighting').scene_lighting(scene)
        for k in (1.0, 2.0):
            with self.subTest(strength=k):
                scene.prt.strength = k
                env = np.maximum(np.stack([T[:, c * 4:(c + 1) * 4] @ coeffs[:, c] for c in range(3)], axis=1), 0)
                expect = (k * env + E)[inner] * np.array(albedo) + k_glow * np.array(glow)
                img = shd.render(self.bpy, scene, 'CYCLES', harness.tmp_path(f"emit{k}.exr"))
                np.testing.assert_allclose(img[row, col, :3], expect, rtol=3e-3, atol=2e-4)
                self.assertGreater(float(E.mean()), 0.1 * float(env.mean()))


class TestWhatEmits(ContentCase):
    def test_may_emit_and_own_emission(self):
        """Which materials Cycles is asked to measure for emission, and what the PRT material adds as its own."""
        harness.reset()
        M = harness.addon_module('bake.scene.materials')
        lamp = emission_material("lamp", (1.0, 0.5, 0.25), 2.0)
        self.assertTrue(M.may_emit(lamp))
        self.assertEqual(M.constant_albedo(lamp), (0.0, 0.0, 0.0))          # an Emission shader reflects nothing
        (csrc, color), (ssrc, strength) = M.surface_emission(lamp)
        self.assertEqual((csrc, ssrc), (None, None))
        np.testing.assert_allclose(color, (1.0, 0.5, 0.25))
        self.assertEqual(strength, 2.0)
        plain = principled("plain", (0.5, 0.5, 0.5))                     # Emission Strength 0 by default
        self.assertFalse(M.may_emit(plain))
        self.assertIsNone(M.surface_emission(plain))
        glow = textured_emission("glow", gradient_image("g", (0, 0, 0), (1, 1, 1)), 1.5)
        self.assertTrue(M.may_emit(glow))
        self.assertIsNotNone(M.surface_emission(glow)[0][0])              # the texture drives it
        grouped = principled("grouped", (0.5, 0.5, 0.5))                   # an Emission shader inside a node group
        group = self.bpy.data.node_groups.new("emitter", 'ShaderNodeTree')
        em = group.nodes.new('ShaderNodeEmission')
        node = grouped.node_tree.nodes.new('ShaderNodeGroup')
        node.node_tree = group
        self.assertTrue(M.may_emit(grouped))
        em.mute = True
        self.assertFalse(M.may_emit(grouped))


class TestNonFiniteSettings(ContentCase):
    """NaN or infinite settings (a script or a driver can set them; Blender stores an infinite float as the largest
    one): a clear error naming the setting and nothing changed, or the lighting group kept as it was. The group
    never holds a non-finite value."""

    def setUp(self):
        self.scene = harness.reset()
        sup.setup_world(self.scene)
        self.nodes = harness.addon_module('bake.lighting.nodes')
        self.before = self.nodes.group_values().copy()

    def assert_group_kept(self):
        vals = self.nodes.group_values()
        self.assertTrue(np.all(np.isfinite(vals.astype(np.float32))))
        np.testing.assert_array_equal(vals, self.before)

    def test_live_strength_and_rotation_keep_the_group(self):
        s = self.scene.prt
        for prop, value, good in (("strength", float("nan"), 1.0), ("strength", float("inf"), 1.0),
                                  ("env_rotation", (float("nan"), 0.0, 0.0), (0.0, 0.0, 0.0))):
            with self.subTest(prop=prop, value=value):
                setattr(s, prop, value)
                self.assert_group_kept()
                setattr(s, prop, good)

    def test_apply_lighting_names_the_rotation(self):
        sphere = sup.uv_sphere(mat=sup.diffuse_material("white"))
        self.bake([sphere], mode='UNSHADOWED', order=3)
        sup.prt_lighting(sphere)
        self.scene.prt.env_rotation = (0.0, float("nan"), 0.0)
        before = sup.state(sphere.data)
        sup.select_only([sphere])
        with self.assertRaisesRegex(RuntimeError, "Environment Rotation"):
            self.bpy.ops.prt.apply_lighting()
        self.assertEqual(sup.state(sphere.data), before)
        with self.assertRaisesRegex(RuntimeError, "Environment Rotation"):     # the bake reads the suns' directions
            self.bpy.ops.prt.bake_transfer(mode='SHADOWED', order=2, samples=16)
        self.assertEqual(sup.state(sphere.data), before)
        self.assert_group_kept()

    def test_nan_keyed_value_refused(self):
        """A keyframe value set to NaN by a script: Apply Lighting refuses, nothing is written."""
        daytime = harness.addon_module('bake.lighting.daytime')
        sphere = sup.uv_sphere(mat=sup.diffuse_material("white"))
        self.bake([sphere], mode='UNSHADOWED', order=3)
        sup.prt_lighting(sphere)
        daytime.keyframe(1, self.before)
        daytime.keyframe(10, self.before)
        fc = daytime.fcurves(daytime._group())[0]
        fc.keyframe_points[0].co[1] = float("nan")
        fc.update()
        before = sup.state(sphere.data)
        sup.select_only([sphere])
        with self.assertRaisesRegex(RuntimeError, "not finite"):
            self.bpy.ops.prt.apply_lighting()
        self.assertEqual(sup.state(sphere.data), before)

    def test_world_strength_named(self):
        """A NaN Background Strength (a driver on the world) is refused naming it; the stored lighting stays."""
        rec = dict(self.scene["prt_lighting"].to_dict())
        self.scene.world.node_tree.nodes["Background"].inputs["Strength"].default_value = float("nan")
        with self.assertRaisesRegex(RuntimeError, "Background.*Strength"):
            self.bpy.ops.prt.world_to_sh(order=3)
        self.assertEqual(self.scene["prt_lighting"].to_dict(), rec)
        self.assert_group_kept()

    def test_time_key_strength_named(self):
        daytime = harness.addon_module('bake.lighting.daytime')
        k = self.scene.prt.time_keys.add()
        k.name, k.frame, k.filepath = "dawn", 1, os.path.join(harness.DATA, "hdri", "sunrise.exr")
        k.strength = float("nan")
        with self.assertRaisesRegex(RuntimeError, "'dawn'.*Strength"):
            self.bpy.ops.prt.key_daytime(order=3)
        self.assertEqual(daytime.keyed_frames(), [])
        self.assert_group_kept()

    def test_non_finite_values_never_enter_the_group(self):
        """The one guard where values enter the group: non-finite (or beyond float32) coefficients or sun fluxes
        raise WorldError and leave the group as it was."""
        lighting = harness.addon_module('bake.lighting.lighting')
        errors = harness.addon_module('bake.errors')
        group = self.bpy.data.node_groups[self.nodes.GROUP_NAME]
        for bad in (np.full((9, 3), np.nan), np.full((9, 3), 1e39)):
            with self.assertRaisesRegex(errors.WorldError, "not finite"):
                lighting.push_to_group(bad)
            self.assert_group_kept()
        with self.assertRaisesRegex(errors.WorldError, "not finite"):
            self.nodes.set_sun_values(group, [(float("inf"), 0.0, 0.0)])
        self.assert_group_kept()


class TestBadMaterials(ContentCase):
    def box_with(self, make_material):
        scene = harness.reset()
        sup.setup_world(scene)
        floor = sup.grid("Floor", size=2.0, cuts=4, mat=sup.diffuse_material("white"))
        wall = sup.grid("Wall", size=2.0, cuts=4, location=(-1, 0, 1), rotation=(0, np.pi / 2, 0),
                        mat=make_material())
        run = self.transfer.bake(self.bpy.context, [floor, wall],
                                 dict(mode='INTERREFLECTED', order=2, samples=32, bounces=1), write=False)
        self.assertTrue(all(np.all(np.isfinite(o.transfer)) for o in run.objects))
        return wall.data.materials[0], run

    def test_missing_image_warns_and_bounces_the_base_color(self):
        def lost():
            mat = principled("lost", (0.2, 0.7, 0.2))
            tex = mat.node_tree.nodes.new('ShaderNodeTexImage')
            tex.image = self.bpy.data.images.new("gone", 4, 4)
            tex.image.source = 'FILE'
            tex.image.filepath = harness.tmp_path("nowhere.png")
            bsdf = next(n for n in mat.node_tree.nodes if n.bl_idname == 'ShaderNodeBsdfPrincipled')
            mat.node_tree.links.new(tex.outputs["Color"], bsdf.inputs["Base Color"])
            return mat
        _, run = self.box_with(lost)
        self.assertTrue(any("'gone' is missing" in w and "'lost'" in w for w in run.warnings), run.warnings)
        self.assertIn("Floor", run.albedo.measured + run.albedo.cached)
        self.assertNotIn("Wall", run.albedo.measured + run.albedo.cached)

    def test_link_and_reroute_loops(self):
        """Loops in the tree feeding Base Color: the lookup stops (no hang), the bake measures and stays finite."""
        def loopy():
            mat = principled("loopy", (0.7, 0.2, 0.2))
            tree = mat.node_tree
            bsdf = next(n for n in tree.nodes if n.bl_idname == 'ShaderNodeBsdfPrincipled')
            r1, r2 = tree.nodes.new('NodeReroute'), tree.nodes.new('NodeReroute')
            tree.links.new(r1.outputs[0], r2.inputs[0])
            tree.links.new(r2.outputs[0], r1.inputs[0])
            tree.links.new(r2.outputs[0], bsdf.inputs["Base Color"])
            return mat
        mat, run = self.box_with(loopy)
        self.assertIsNone(harness.addon_module('bake.scene.materials').base_color(mat)[0])
        self.assertEqual(sorted(run.albedo.measured + run.albedo.cached), ["Floor", "Wall"])


if __name__ == "__main__":
    unittest.main()

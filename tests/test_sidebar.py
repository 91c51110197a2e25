"""The sidebar as an artist meets it: no dead ends, no silent staleness (each test reproduces one dead end).

Stale bakes (moved objects and occluders), Edit Mode, settings every conversion path honours (Load HDRI, Key All,
a script's operator call), the Eevee attribute count with split suns and Auto Order, Clear Transfer and the PRT
materials, the bake operator's redo, the dim default world, animatable settings, new time keys.
"""

import math
import os
import unittest
from types import SimpleNamespace

import numpy as np

import harness
import test_bake_support as tb
from test_robustness_support import run_op
from test_ui import FakeLayout, Recorder, constant_world, make_context, panel_self

HDRI = os.path.join(harness.DATA, "hdri")


class SidebarCase(unittest.TestCase):
    @classmethod
    def setUpClass(cls):
        harness.ensure_addon()
        import bpy
        cls.bpy = bpy
        cls.panels = harness.addon_module("ui.panels")
        cls.transfer = harness.addon_module("bake.transfer.engine")
        cls.vertex_store = harness.addon_module("bake.store.vertex_store")
        cls.lighting = harness.addon_module("bake.lighting.lighting")
        cls.shading = harness.addon_module("bake.shading.material")
        cls.status = harness.addon_module("bake.state.status")

    def setUp(self):
        self.scene = harness.reset()

    def draw(self, cls):
        fake, rec = panel_self(self.bpy, cls)
        cls.draw(fake, make_context(self.bpy))
        return rec

    def bake(self, objects, **kw):
        tb.select_only(objects)
        kw.setdefault("mode", 'UNSHADOWED')
        kw.setdefault("order", 2)
        self.assertEqual(self.bpy.ops.prt.bake_transfer(**kw), {'FINISHED'})


class TestStale(SidebarCase):
    """Transfer is in world space: moving a baked object or its occluder must not go unnoticed."""

    def setUp(self):
        super().setUp()
        constant_world(self.bpy, self.scene, 0.5)
        self.assertEqual(self.bpy.ops.prt.world_to_sh(order=2), {'FINISHED'})
        self.ground = tb.grid("ground", size=4.0, cuts=3)
        self.blocker = tb.grid("blocker", size=1.0, cuts=1, location=(0, 0, 0.5))
        self.bake([self.ground], mode='SHADOWED', samples=16, adaptive=False)
        tb.select_only([self.ground])

    def state(self, ob):
        return self.status.object_state(self.scene, ob)[0]

    def test_fresh_bake_is_up_to_date(self):
        self.assertEqual(self.state(self.ground), "Shadowed, order 2")
        out = run_op("apply_lighting")
        self.assertEqual(out.status, 'FINISHED', out)
        self.assertFalse([w for w in out.warnings if "out of date" in w], out)

    def test_moved_occluder_is_flagged(self):
        self.blocker.location.x = 10.0
        self.bpy.context.view_layer.update()
        self.assertEqual(self.state(self.ground), "Out of date: the meshes around it changed")
        out = run_op("apply_lighting")
        self.assertEqual(out.status, 'FINISHED', out)
        self.assertTrue(any("'ground' is out of date" in w and "bake it again" in w for w in out.warnings), out)
        labels = self.draw(self.panels.PRT_PT_bake_objects)
        self.assertIn("prt.select_stale", [o for o, _ in labels.operators()])

    def test_turned_object_is_flagged_and_selected(self):
        self.ground.rotation_euler.x = math.pi
        self.bpy.context.view_layer.update()
        self.assertEqual(self.state(self.ground), "Out of date: moved")
        self.assertIn("moved", self.draw(self.panels.PRT_PT_bake_info).text())
        tb.select_only([self.blocker])
        self.assertEqual(self.bpy.ops.prt.select_stale(), {'FINISHED'})
        self.assertEqual([o.name for o in self.bpy.context.selected_objects], ["ground"])
        self.bake([self.ground], mode='SHADOWED', samples=16, adaptive=False)
        self.assertEqual(self.state(self.ground), "Shadowed, order 2", "a new bake is up to date again")

    def test_one_click_rebakes_the_stale_ones(self):
        other = tb.grid("other", size=1.0, cuts=1, location=(5, 0, 0))
        self.bake([other])
        self.ground.location.z = 0.01                      # the ground moved: both bakes are out of date now
        self.bpy.context.view_layer.update()
        self.assertTrue(self.state(self.ground).startswith("Out of date"))
        s = self.scene.prt
        s.bake_mode, s.bake_order = 'UNSHADOWED', 2
        tb.select_only([self.blocker])
        self.assertEqual(self.bpy.ops.prt.bake_stale(), {'FINISHED'})
        self.assertEqual(sorted(o.name for o in self.bpy.context.selected_objects), ["ground", "other"])
        for ob in (self.ground, other):
            self.assertEqual(self.state(ob), "Unshadowed, order 2", ob.name)
        self.assertIsNone(self.vertex_store.read_meta(self.blocker.data), "the unbaked occluder is left alone")
        self.assertEqual(self.bpy.ops.prt.bake_stale(), {'CANCELLED'}, "nothing left to bake again")

    def test_deformed_occluder_is_flagged(self):
        """A deforming modifier keeps the occluder's vertex count and matrix but moves its surface."""
        self.blocker.modifiers.new("Displace", 'DISPLACE').strength = 0.6
        self.bpy.context.view_layer.update()
        self.assertEqual(self.state(self.ground), "Out of date: the meshes around it changed")

    def test_shape_key_of_the_object_is_flagged(self):
        ob = self.ground
        ob.shape_key_add(name="Basis")
        self.bpy.context.view_layer.update()
        self.assertEqual(self.state(ob), "Shadowed, order 2", "a basis alone changes nothing")
        key = ob.shape_key_add(name="Bump")
        key.data[0].co.z += 0.5
        key.value = 1.0
        self.bpy.context.view_layer.update()
        self.assertEqual(self.state(ob), "Out of date: deformed")
        self.assertIn("deformed", self.draw(self.panels.PRT_PT_bake_info).text())

    def test_posed_armature_is_flagged(self):
        bpy = self.bpy
        rig = bpy.data.objects.new("rig", bpy.data.armatures.new("rig"))
        self.scene.collection.objects.link(rig)
        bpy.context.view_layer.objects.active = rig
        bpy.ops.object.mode_set(mode='EDIT')
        bone = rig.data.edit_bones.new("Bone")
        bone.head, bone.tail = (0, 0, 0), (0, 0, 1)
        bpy.ops.object.mode_set(mode='OBJECT')
        group = self.blocker.vertex_groups.new(name="Bone")
        group.add(range(len(self.blocker.data.vertices)), 1.0, 'REPLACE')
        self.blocker.modifiers.new("Armature", 'ARMATURE').object = rig
        bpy.context.view_layer.update()
        self.assertEqual(self.state(self.ground), "Shadowed, order 2", "the rest pose deforms nothing")
        rig.pose.bones["Bone"].location = (0.0, 3.0, 0.0)
        bpy.context.view_layer.update()
        self.assertEqual(self.state(self.ground), "Out of date: the meshes around it changed")

    def test_moved_instance_is_flagged(self):
        bpy = self.bpy
        props = bpy.data.collections.new("props")
        props.objects.link(tb.grid("prop", size=1.0, cuts=1))
        self.scene.collection.objects.unlink(bpy.data.objects["prop"])
        empty = bpy.data.objects.new("props instance", None)
        empty.instance_type, empty.instance_collection = 'COLLECTION', props
        empty.location = (1.0, 0.0, 0.4)
        self.scene.collection.objects.link(empty)
        bpy.context.view_layer.update()
        self.assertEqual(self.state(self.ground), "Out of date: the meshes around it changed", "a new instance")
        self.bake([self.ground], mode='SHADOWED', samples=16, adaptive=False)
        self.assertEqual(self.state(self.ground), "Shadowed, order 2")
        empty.location.x = 8.0
        bpy.context.view_layer.update()
        self.assertEqual(self.state(self.ground), "Out of date: the meshes around it changed", "a moved instance")

    def test_preview_shows_the_lighting_attribute(self):
        constant_world(self.bpy, self.scene, 0.5)
        self.bpy.ops.prt.world_to_sh(order=2)
        ob = tb.grid("g", cuts=2)
        self.bake([ob])
        ob.data.color_attributes.new("paint", 'BYTE_COLOR', 'CORNER')
        ob.data.color_attributes.active_color = ob.data.color_attributes["paint"]
        self.assertEqual(self.bpy.ops.prt.preview_lighting(), {'FINISHED'})
        self.assertEqual(ob.data.color_attributes.active_color.name, "prt_lighting")
        rgb = tb.prt_lighting(ob)
        np.testing.assert_allclose(rgb, 0.5, atol=1e-4, err_msg="a grey sky of 0.5 lights an open grid at 0.5")

    def test_presets_set_the_bake_settings(self):
        s = self.scene.prt
        for preset, values in (('DRAFT', (32, True, False, 1)), ('FINAL', (1024, False, True, 1))):
            self.assertEqual(self.bpy.ops.prt.bake_preset(preset=preset), {'FINISHED'})
            self.assertEqual((s.bake_samples, s.bake_adaptive, s.bake_auto_bounces, s.bake_bounces), values)
        rec = Recorder(self.bpy)
        fake = SimpleNamespace(layout=FakeLayout(rec))
        self.panels.PRT_PT_bake.draw_header_preset(fake, make_context(self.bpy))
        self.assertEqual(rec.of("operator_menu_enum")[0].args["operator"], "prt.bake_preset")

    def test_unchanged_scene_selects_nothing(self):
        self.assertEqual(self.bpy.ops.prt.select_stale(), {'CANCELLED'})


class TestDeadEnds(SidebarCase):
    def test_edit_mode_is_refused_by_poll(self):
        ob = tb.grid("cube", cuts=2)
        tb.select_only([ob])
        self.bpy.ops.object.mode_set(mode='EDIT')
        try:
            self.assertEqual(self.bpy.context.mode, 'EDIT_MESH')
            out = run_op("bake_transfer", mode='UNSHADOWED', order=2)
            self.assertEqual(out.status, 'POLL', out)
            self.assertIn("Object Mode", out.message)
        finally:
            self.bpy.ops.object.mode_set(mode='OBJECT')
        self.assertTrue(self.bpy.ops.prt.bake_transfer.poll())

    def test_bake_operator_has_no_redo(self):
        rna = self.bpy.ops.prt.bake_transfer.get_rna_type()
        options = self.bpy.types.Operator.bl_rna_get_subclass_py(rna.identifier).bl_options
        self.assertNotIn('REGISTER', options)
        self.assertIn('UNDO', options)

    def test_script_bake_follows_the_scene_settings(self):
        s = self.scene.prt
        s.bake_mode, s.bake_order = 'UNSHADOWED', 2
        ob = tb.grid("g", cuts=2)
        tb.select_only([ob])
        self.assertEqual(self.bpy.ops.prt.bake_transfer(), {'FINISHED'})
        meta = self.vertex_store.read_meta(ob.data)
        self.assertEqual((meta["mode"], meta["order"]), ('UNSHADOWED', 2))
        self.assertEqual(self.bpy.ops.prt.bake_transfer(order=3), {'FINISHED'})
        self.assertEqual(self.vertex_store.read_meta(ob.data)["order"], 3, "a property the caller sets wins")

    def test_load_hdri_honours_auto_order(self):
        s = self.scene.prt
        s.order, s.auto_order, s.error_budget = 2, True, 2.0
        self.assertEqual(self.bpy.ops.prt.load_hdri(filepath=os.path.join(HDRI, "sunset.exr")), {'FINISHED'})
        info = self.scene.get("prt_auto")
        self.assertIsNotNone(info, "the automatic conversion ran")
        self.assertTrue(info["automatic"])
        self.assertGreaterEqual(self.lighting.lighting_order(self.scene), 8, "stored with at least 8 bands")

    def test_key_all_honours_auto_order(self):
        s = self.scene.prt
        s.order, s.auto_order = 2, True
        for name, frame in (("sunrise", 1), ("sunset", 11)):
            key = s.time_keys.add()
            key.name, key.frame, key.filepath = name, frame, os.path.join(HDRI, f"{name}.exr")
        self.assertEqual(self.bpy.ops.prt.key_daytime(), {'FINISHED'})
        group = self.bpy.data.node_groups["PRT Lighting"]
        self.assertIsNotNone(group.nodes.get("L63"), "keyed at order 8 or more, not the hidden Order 2")

    def test_eevee_count_with_split_suns(self):
        s = self.scene.prt
        suns = [(np.array([0.0, 0.0, 1.0]), np.ones(3))] * 3
        self.lighting.store(self.scene, np.ones((16, 3)), "test", "h", suns=suns)
        s.bake_mode, s.bake_order = 'INTERREFLECTED', 4
        text = self.draw(self.panels.PRT_PT_bake).text()
        self.assertIn("needs 15 attributes", text, "3 x (16 + 3) values in color attributes of 4")
        self.assertIn("relit on the CPU", text)
        s.auto_order = True
        text = self.draw(self.panels.PRT_PT_bake).text()
        self.assertIn("Automatic order", text)
        self.assertNotIn("attributes a PRT material reads", text, "no count of the hidden order")

    def test_clear_transfer_removes_prt_materials(self):
        constant_world(self.bpy, self.scene, 0.5)
        self.bpy.ops.prt.world_to_sh(order=2)
        mat = tb.diffuse_material("paint")
        ob = tb.grid("g", cuts=2, mat=mat)
        self.bake([ob])
        self.assertEqual(self.bpy.ops.prt.setup_shading(), {'FINISHED'})
        self.assertTrue(self.shading.is_prt_material(ob.material_slots[0].material))
        self.assertEqual(self.bpy.ops.prt.clear_transfer(), {'FINISHED'})
        self.assertIs(ob.material_slots[0].material, mat, "the original material is back")
        self.assertIsNone(self.vertex_store.read_meta(ob.data))

    def test_material_layout_mismatch_is_shown(self):
        ob = tb.grid("g", cuts=2)
        self.bake([ob], order=3)
        self.assertEqual(self.bpy.ops.prt.setup_shading(), {'FINISHED'})
        self.assertEqual(self.status.object_state(self.scene, ob)[0], "Unshadowed, order 3")
        self.bake([ob], order=2)
        text, icon = self.status.object_state(self.scene, ob)
        self.assertEqual((text, icon), ("Unshadowed, order 2: materials of another bake (Set Up again)", 'ERROR'))

    def test_light_map_of_an_object_named_with_colon_g(self):
        """Was a bug: a light-mapped object whose name holds ":g" ("Wall:glass") showed "materials of another bake"
        after every Set Up (its layout was cut at ":g", where a glossy plan's key starts)."""
        ob = tb.grid("Wall:glass", cuts=2)
        tb.select_only([ob])
        self.assertEqual(self.bpy.ops.prt.bake_transfer(mode='UNSHADOWED', order=2, target='TEXELS', resolution=8,
                                                        texel_density=0.0), {'FINISHED'})
        self.assertEqual(self.bpy.ops.prt.setup_shading(), {'FINISHED'})
        self.assertEqual(self.status.object_state(self.scene, ob), ("Unshadowed, order 2", 'CHECKMARK'))
        self.assertEqual(self.bpy.ops.prt.bake_transfer(mode='UNSHADOWED', order=3, target='TEXELS', resolution=8,
                                                        texel_density=0.0), {'FINISHED'})
        self.assertEqual(self.status.object_state(self.scene, ob)[1], 'ERROR')

    def test_summary_above_bake(self):
        ob = tb.grid("g", cuts=2)                      # 9 vertices
        tb.grid("wall", cuts=1, location=(0, 0, 2))
        tb.select_only([ob])
        s = self.scene.prt
        s.bake_mode, s.bake_samples, s.bake_adaptive, s.bake_order = 'SHADOWED', 64, False, 2
        rec = self.draw(self.panels.PRT_PT_bake)
        labels = rec.labels()
        self.assertIn("1 object, 9 vertices; 2 meshes cast shadows", labels)
        self.assertIn(f"{9 * 64:,} rays", labels, "no time before anything was measured")
        where = [i for i, c in enumerate(rec.calls) if c.method == "label" and c.args.get("text") == f"{9 * 64:,} rays"]
        bake = [i for i, c in enumerate(rec.calls) if c.method == "operator"
                and c.args["operator"] == "prt.bake_transfer"]
        self.assertLess(where[0], bake[0], "the summary stands above the Bake button")
        self.assertEqual(self.bpy.ops.prt.bake_transfer(), {'FINISHED'})
        meta = self.vertex_store.read_meta(ob.data)
        rate = meta["rays"] / meta["seconds"]
        labels = self.draw(self.panels.PRT_PT_bake).labels()
        self.assertIn(f"{9 * 64:,} rays, about {9 * 64 / rate:.0f} s", labels)
        s.bake_mode = 'UNSHADOWED'
        self.assertIn("No rays: analytic transfer", self.draw(self.panels.PRT_PT_bake).labels())

    def test_summary_counts_light_map_texels(self):
        """A low-poly mesh with a UV map bakes to a light map under Target Auto: the summary counts its texels
        (density^2 x area) and their rays (Auto Samples: 128 per texel with Denoise), not its 4 vertices."""
        self.bpy.ops.mesh.primitive_plane_add(size=4.0)                 # 4 vertices, 16 m^2, a UV map
        ob = self.bpy.context.active_object
        tb.select_only([ob])
        s = self.scene.prt
        s.bake_mode, s.bake_target, s.bake_texel_density = 'SHADOWED', 'AUTO', 10.0
        s.bake_auto_samples, s.bake_denoise = True, True
        labels = self.draw(self.panels.PRT_PT_bake).labels()
        self.assertIn("1 object, 0 vertices, 1,600 texels; 1 mesh cast shadows", labels)
        self.assertIn(f"Up to {1600 * 128:,} rays", labels)
        s.bake_target, s.bake_texel_density, s.bake_resolution = 'TEXELS', 0.0, 64
        s.bake_auto_samples, s.bake_samples = False, 32
        self.assertIn(f"Up to {64 * 64 * 32:,} rays", self.draw(self.panels.PRT_PT_bake).labels())
        s.bake_target = 'VERTICES'
        self.assertIn(f"Up to {4 * 32:,} rays", self.draw(self.panels.PRT_PT_bake).labels())

    def test_dim_world_offers_bundled_hdris(self):
        constant_world(self.bpy, self.scene, 0.05)
        self.assertEqual(self.bpy.ops.prt.world_to_sh(order=2), {'FINISHED'})
        self.assertIn("The lighting is dim", self.draw(self.panels.PRT_PT_lighting).text())
        hdris = self.draw(self.panels.PRT_PT_lighting_hdris).operators()
        paths = [v["filepath"] for o, v in hdris if o == "prt.load_hdri"]
        self.assertGreaterEqual(len(paths), 4)
        self.assertTrue(all(os.path.isfile(p) for p in paths), paths)
        sunset = [p for p in paths if os.path.basename(p) == "sunset.exr"][0]
        self.assertEqual(self.bpy.ops.prt.load_hdri('INVOKE_DEFAULT', filepath=sunset, order=2), {'FINISHED'},
                         "a named file converts at once (no file browser)")
        self.assertNotIn("The lighting is dim", self.draw(self.panels.PRT_PT_lighting).text())

    def test_settings_are_not_animatable(self):
        props = self.scene.prt.bl_rna.properties
        for name in ("env_rotation", "strength", "order", "bake_order", "split_sun"):
            self.assertFalse(props[name].is_animatable, name)
        with self.assertRaises(TypeError):
            self.scene.prt.keyframe_insert("env_rotation")

    def test_render_resolution_is_in_pixels(self):
        self.assertEqual(self.scene.prt.bl_rna.properties["render_resolution"].subtype, 'PIXEL')

    def test_frames_are_times(self):
        key = self.scene.prt.time_keys.add()
        self.assertEqual(key.bl_rna.properties["frame"].subtype, 'TIME')
        op = self.bpy.ops.prt.keyframe_lighting.get_rna_type().properties["frame"]
        self.assertEqual(op.subtype, 'TIME')

    def test_toggles_sit_on_headed_rows(self):
        """Blender's property-split convention: a toggle's label is the row's heading, its value beside it."""
        s = self.scene.prt
        for panel, toggles in ((self.panels.PRT_PT_lighting, ("auto_order", "split_sun")),
                               (self.panels.PRT_PT_bake, ("bake_adaptive", "bake_denoise", "bake_auto_mode"))):
            rec = self.draw(panel)
            for name in toggles:
                call = rec.prop_call(name)
                self.assertIsNotNone(call, name)
                parent = [c for c in rec.calls if c.result is call.layout]
                self.assertTrue(parent and parent[0].args.get("heading"), f"{name}: no heading")
                self.assertNotEqual(call.args.get("text"), None, f"{name}: its own label repeats the heading")
        rec = self.draw(self.panels.PRT_PT_lighting)
        budget = rec.prop_call("error_budget")
        self.assertIs(budget.layout._parent, rec.prop_call("auto_order").layout, "the budget sits beside Auto Order")
        s.auto_order = False
        self.assertIsNotNone(self.draw(self.panels.PRT_PT_lighting).prop_call("order"))

    def test_new_time_key_asks_for_a_file(self):
        self.assertEqual(self.bpy.ops.prt.time_key_add(), {'FINISHED'})
        labels = self.draw(self.panels.PRT_PT_daytime).labels()
        self.assertIn("Choose this key's HDRI file", labels)
        self.assertNotIn("HDRI file not found", labels)


class TestLightingRecord(SidebarCase):
    """The scene's lighting is one versioned record; files from before it still read; damage reads as none."""

    def test_one_record(self):
        suns = [(np.array([0.0, 0.0, 1.0]), np.array([1.0, 2.0, 3.0]))]
        self.lighting.store(self.scene, np.arange(27.0).reshape(9, 3), "test", "h1", suns=suns)
        rec = self.scene["prt_lighting"].to_dict()
        self.assertEqual((rec["version"], rec["order"], rec["source"], rec["hash"]), (1, 3, "test", "h1"))
        self.assertEqual(list(rec["raw"]), list(np.arange(27.0)))
        self.assertEqual(list(rec["suns"]), [0.0, 0.0, 1.0, 1.0, 2.0, 3.0])
        self.assertEqual((self.scene.prt.lighting_source, self.scene.prt.lighting_hash), ("test", "h1"))
        for key in ("prt_lighting_raw", "prt_lighting_order", "prt_suns"):
            self.assertNotIn(key, self.scene)
        with self.assertRaises((AttributeError, TypeError)):
            self.scene.prt.lighting_hash = "x"             # read-only state

    def test_sun_discs(self):
        """Each split sun's disc (angular radius, limb darkening) is kept beside it: a point sun without one, the
        given disc with one; a record without discs (older files) or with damaged ones reads as point suns."""
        d, f = np.array([0.0, 0.0, 1.0]), np.array([1.0, 2.0, 3.0])
        self.lighting.store(self.scene, np.zeros((9, 3)), "test", "h1", suns=[(d, f), (d, f, (0.01, 0.6))])
        np.testing.assert_array_equal(self.lighting.sun_discs(self.scene), [[0.0, 0.0], [0.01, 0.6]])
        self.assertEqual(list(self.scene["prt_lighting"].to_dict()["sun_discs"]), [0.0, 0.0, 0.01, 0.6])
        self.lighting.store_suns(self.scene, [(d, f, (0.02, 0.0))])
        np.testing.assert_array_equal(self.lighting.sun_discs(self.scene), [[0.02, 0.0]])
        for damaged in (None, [0.01], [float("nan"), 0.0], [0.01, 2.0]):
            rec = self.scene["prt_lighting"].to_dict()
            if damaged is None:
                del rec["sun_discs"]
            else:
                rec["sun_discs"] = damaged
            self.scene["prt_lighting"] = rec
            np.testing.assert_array_equal(self.lighting.sun_discs(self.scene), [[0.0, 0.0]])
            self.assertEqual(len(self.lighting.scene_suns(self.scene)), 1)       # the sun itself still reads

    def test_files_before_the_record_still_read(self):
        self.scene["prt_lighting_raw"] = list(np.arange(12.0))
        self.scene["prt_lighting_order"] = 2
        self.scene["prt_suns"] = [0.0, 1.0, 0.0, 4.0, 5.0, 6.0]
        self.assertEqual(self.lighting.lighting_order(self.scene), 2)
        np.testing.assert_array_equal(self.lighting.raw_lighting(self.scene), np.arange(12.0).reshape(4, 3))
        self.assertEqual(len(self.lighting.raw_suns(self.scene)), 1)

    def test_damaged_record_reads_as_no_lighting(self):
        self.scene["prt_lighting"] = dict(version=1, order=3, raw=[1.0, 2.0])
        self.assertEqual(self.lighting.lighting_order(self.scene), 0)
        self.assertIsNone(self.lighting.scene_lighting(self.scene))
        self.assertIn("No lighting converted yet", self.draw(self.panels.PRT_PT_lighting).labels())


class TestTimeKeyOrder(SidebarCase):
    """The list shows the keys in frame order, and Move Up/Down moves a key in time."""

    def keys(self, *frames):
        s = self.scene.prt
        for i, f in enumerate(frames):
            key = s.time_keys.add()
            key.name, key.frame = f"k{i}", f
        return s

    def test_list_shows_frame_order(self):
        s = self.keys(30, 1, 12)
        ul = self.panels.PRT_UL_time_keys
        flags, order = ul.filter_items(None, None, s, "time_keys")
        self.assertEqual(list(order), [2, 0, 1], "frame 30 last, frame 1 first")
        self.assertEqual(list(flags), [])

    def test_move_swaps_frames_with_the_neighbour_in_time(self):
        s = self.keys(30, 1, 12)
        s.time_key_index = 0                                   # k0, frame 30: the last in time
        self.assertEqual(self.bpy.ops.prt.time_key_move(direction='UP'), {'FINISHED'})
        self.assertEqual([k.frame for k in s.time_keys], [12, 1, 30])
        out = run_op("time_key_move", direction='UP')
        self.assertEqual(out.status, 'FINISHED')
        self.assertEqual([k.frame for k in s.time_keys], [1, 12, 30])
        self.assertIn("already the first", run_op("time_key_move", direction='UP').message)
        day = self.draw(self.panels.PRT_PT_daytime)
        moves = [c for c in day.of("operator") if c.args["operator"] == "prt.time_key_move"]
        self.assertFalse(moves[0].layout.effective("enabled"), "the first in time cannot move up")
        self.assertTrue(moves[1].layout.effective("enabled"))


class TestLayoutRules(SidebarCase):
    def test_panels_import_only_the_status_layer(self):
        import ast
        path = os.path.join(harness.ROOT, "ui", "panels.py")
        tree = ast.parse(open(path).read())
        names = {f"{n.module}.{a.name}" for n in ast.walk(tree)
                 if isinstance(n, ast.ImportFrom) and (n.module or "").split(".")[0] == "bake" for a in n.names}
        self.assertEqual(names, {"bake.state.props", "bake.schema", "bake.state.status"})

    def test_one_max_order(self):
        """MAX_ORDER is one value: the fields stop there; a script asking a conversion for more gets a message that
        says so, a bake is clamped to it (and warns that Eevee cannot shade it)."""
        schema = harness.addon_module("bake.schema")
        for idname in ("prt.world_to_sh", "prt.load_hdri", "prt.key_daytime"):
            module, name = idname.split(".")
            rna = getattr(getattr(self.bpy.ops, module), name).get_rna_type()
            self.assertEqual(rna.properties["order"].soft_max, schema.MAX_ORDER, idname)
        rna = self.bpy.ops.prt.bake_transfer.get_rna_type()
        self.assertEqual(rna.properties["order"].hard_max, schema.MAX_ORDER)
        for name in ("order", "bake_order"):
            self.assertEqual(self.scene.prt.bl_rna.properties[name].hard_max, schema.MAX_ORDER, name)
        self.assertEqual(self.transfer.MAX_ORDER, schema.MAX_ORDER)
        constant_world(self.bpy, self.scene, 0.5)
        out = run_op("world_to_sh", order=schema.MAX_ORDER + 1)
        self.assertEqual(out.status, 'CANCELLED', out)
        self.assertIn(f"orders 1 to {schema.MAX_ORDER}", out.message)

class TestWorldAnalysisCache(SidebarCase):
    """The Lighting panel analyses the world once: a redraw costs nothing, a changed world is analysed again."""

    def counting(self):
        world = harness.addon_module("bake.lighting.world")
        calls = []
        real = world.analyze

        def analyze(scene):
            calls.append(scene.world.name if scene.world else None)
            return real(scene)

        world.analyze = analyze
        self.addCleanup(setattr, world, "analyze", real)
        return calls

    def test_redraw_does_not_analyse_again(self):
        from test_auto import hdri_world
        world = hdri_world(self.bpy, "sunset")
        self.bpy.context.view_layer.update()
        calls = self.counting()
        for _ in range(3):
            text = self.draw(self.panels.PRT_PT_lighting).text()
            self.assertTrue(self.panels.PRT_PT_lighting_world_render.poll(self.bpy.context) is False)
        self.assertIn("Image 'sunset.exr'", text)
        self.assertEqual(calls, ["sunset"], "one analysis for three redraws and three polls")
        # A changed world (its Background strength now linked: rendered by Cycles) is analysed again.
        tree = world.node_tree
        value = tree.nodes.new('ShaderNodeValue')
        tree.links.new(value.outputs[0], tree.nodes["Background"].inputs["Strength"])
        self.bpy.context.view_layer.update()
        text = self.draw(self.panels.PRT_PT_lighting).text()
        self.assertIn("the Background Strength is linked", text)
        self.assertTrue(self.panels.PRT_PT_lighting_world_render.poll(self.bpy.context))
        self.assertEqual(calls, ["sunset", "sunset"])
        # Another world is another entry; a file load forgets them all.
        other = self.bpy.data.worlds.new("Other")
        self.scene.world = other
        self.assertIn("Constant color", self.draw(self.panels.PRT_PT_lighting).text())
        self.assertEqual(calls[-1], "Other")
        status = self.status
        self.assertTrue(status._world_cache)
        harness.reset()
        self.assertFalse(status._world_cache, "load_post cleared the cache")

    def test_handlers_installed_once_and_removed(self):
        handlers = self.bpy.app.handlers.depsgraph_update_post
        self.assertEqual(sum(h is self.status.on_depsgraph_update for h in handlers), 1)
        self.status.register_handlers()
        self.assertEqual(sum(h is self.status.on_depsgraph_update for h in handlers), 1)
        self.status.unregister_handlers()
        self.addCleanup(self.status.register_handlers)
        self.assertFalse(any(h is self.status.on_depsgraph_update for h in handlers))


if __name__ == "__main__":
    unittest.main()

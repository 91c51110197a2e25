"""Regression tests for the bugs the hostile-input suite found, all fixed (each test names the bug and the file it
was in)."""

import os
import unittest

import numpy as np

import harness
import test_robustness_support as R


class BugCase(R.SkyCase):

    def bake(self, objs, **kw):
        R.select_only(objs)
        out = R.run_op("bake_transfer", **dict(dict(mode='SHADOWED', order=3, samples=16), **kw))
        self.assertEqual(out.status, 'FINISHED', out)
        return out


def _take_group_name(self):
    """A user's geometry node group named 'PRT Lighting' (the add-on's own group removed first)."""
    g = self.bpy.data.node_groups.get("PRT Lighting")
    if g is not None:
        self.bpy.data.node_groups.remove(g)
    g = self.bpy.data.node_groups.new("PRT Lighting", 'GeometryNodeTree')
    self.assertEqual(g.name, "PRT Lighting")


BugCase.take_group_name = _take_group_name


class TestFoundBugs(BugCase):
    """Bugs in files owned elsewhere, found by the robustness matrix and since fixed there."""

    def test_load_hdri_refusal_leaves_no_image(self):
        """Was a bug (operators/world.py, bake/lighting/world.py setup_hdri_world): a refused Load HDRI (unreadable file,
        image too small to convert, ...) left the image datablock it loaded in bpy.data.images."""
        for name, data in (("robust_bug_notimage.exr", "text"), ("robust_bug_tiny.exr", "tiny")):
            with self.subTest(file=name):
                path = harness.tmp_path(name)
                if data == "text":
                    with open(path, "w") as f:
                        f.write("not an image")
                else:
                    R.write_hdri(path, np.ones((1, 1, 3), np.float32))
                images = sorted(i.name for i in self.bpy.data.images)
                out = R.run_op("load_hdri", filepath=path, order=3)
                self.assertEqual(out.status, 'CANCELLED')
                self.assertEqual(sorted(i.name for i in self.bpy.data.images), images)

    def test_damaged_bake_metadata_gives_a_message(self):
        """Was a bug (bake/transfer/engine.py read_meta): metadata with a wrong or missing field (a damaged or future .blend)
        makes apply_lighting fail with a Python traceback instead of a message."""
        ob = R.ico("Sphere")
        self.bake([ob])
        meta = ob.data["prt"]
        meta["order"] = "three"
        out = R.run_op("apply_lighting")
        self.assertNotIn("Traceback", out.output)
        self.assertIn(out.status, ('CANCELLED', 'POLL'))
        self.assertIn("bake", out.message.lower())

    def test_lighting_group_name_conflict_changes_nothing(self):
        """Was a bug (bake/lighting/lighting.py store): with a non-shader node group named 'PRT Lighting', world_to_sh is refused
        (now with a clear message, bake/lighting/nodes.py) but the scene's stored lighting and hash were already
        overwritten: store() writes the scene properties before pushing to the node group."""
        self.take_group_name()
        R.image_world(R.float_image("other", R.sky_pixels(value=lambda p: p.__setitem__(slice(None), 3.0))))
        before = R.snapshot()
        out = R.run_op("world_to_sh", order=3, force=True)
        self.assertEqual(out.status, 'CANCELLED')
        self.assertIn("rename", out.message)
        self.assertEqual(R.diff(before, R.snapshot()), [])

    def test_non_finite_vertex_position_does_not_disable_shadows(self):
        """Was a bug (bake/scene/geometry.py SceneGeometry.diagonal / bake/transfer/engine.py bias): one NaN vertex anywhere in the scene
        makes the scene diagonal NaN, so every ray origin is NaN, every ray misses, and the whole bake is silently
        unshadowed (no warning). Vertices with non-finite positions should be invalid (zero transfer) and left out
        of the diagonal and the BVH."""
        ground = R.grid_object("Ground", cuts=6, size=6.0, location=(0, 0, -1.0))
        sphere = R.ico("Sphere", subdivisions=2)
        self.bake([sphere], mode='SHADOWED')
        T_ok, _ = self.storage.read_transfer(sphere.data)
        ground.data.vertices[0].co = (float("nan"), 0.0, 0.0)
        ground.data.update()
        self.bake([sphere], mode='SHADOWED')
        T_nan, _ = self.storage.read_transfer(sphere.data)
        # The ground still shadows the sphere's underside: the bake must not change much.
        self.assertLess(np.abs(T_nan - T_ok).max(), 0.05, "shadows vanished")

    def test_empty_mesh_bake_warns(self):
        """Was a bug (bake/transfer/engine.py bake_steps): baking a mesh without vertices succeeds silently (writes zero-length
        attributes). It should warn that there was nothing to bake."""
        ob = R.mesh_object("Void", [])
        out = self.bake([ob])
        self.assertTrue(any("no vertices" in w for w in out.warnings), out)

    def test_apply_lighting_is_all_or_nothing(self):
        """Was a bug (operators/bake.py PRT_OT_apply_lighting): with one selected object refused (edited since its bake)
        the others are still written, while the call fails (its error report makes bpy.ops raise): a refusal that
        changed the scene. Check every object first, write none on refusal."""
        a, b = R.ico("A"), R.ico("B", location=(3, 0, 0))
        self.bake([a, b])
        a.data.vertices.add(1)
        before = R.snapshot()
        out = R.run_op("apply_lighting")
        self.assertEqual(out.status, 'CANCELLED')
        self.assertIn("edited", out.message)
        self.assertEqual(R.diff(before, R.snapshot()), [])


class TestFixed(BugCase):
    """Regressions for the bugs fixed in files owned by the robustness work."""

    def test_setup_shading_refuses_damaged_metadata(self):
        ob = R.ico("Sphere")
        self.bake([ob])
        ob.data["prt"]["count"] = "x"
        before = R.snapshot()
        out = R.run_op("setup_shading")
        # CANCELLED by shading.check_object; or, once vertex_store.read_meta rejects damaged metadata, poll() False.
        self.assertIn(out.status, ('CANCELLED', 'POLL'), out)
        self.assertTrue("damaged" in out.message or "not baked" in out.message or "No selected object is baked"
                        in out.message, out)
        self.assertNotIn("Traceback", out.output)
        self.assertEqual(R.diff(before, R.snapshot()), [])

    def test_setup_shading_refuses_missing_transfer_attribute(self):
        ob = R.ico("Sphere")
        self.bake([ob])
        ob.data.attributes.remove(ob.data.attributes["prt_t2"])
        out = R.run_op("setup_shading")
        self.assertEqual(out.status, 'CANCELLED', out)
        self.assertIn("'prt_t2' is missing", out.message)

    def test_remove_shading_leaves_no_empty_slot(self):
        """bake/shading/material.py remove: mesh.materials.pop() left the object with a stale empty material slot."""
        ob = R.ico("Sphere")
        self.bake([ob])
        self.assertEqual(R.run_op("setup_shading").status, 'FINISHED')
        self.assertEqual(len(ob.material_slots), 1)
        self.assertEqual(R.run_op("remove_shading").status, 'FINISHED')
        self.assertEqual(len(ob.material_slots), 0)
        self.assertEqual(len(ob.data.materials), 0)

    def test_lighting_group_name_conflict_is_a_clear_refusal(self):
        ob = R.ico("Sphere")
        self.bake([ob])
        self.take_group_name()
        for op, kw in (("setup_shading", {}), ("keyframe_lighting", dict(frame=1))):
            with self.subTest(op=op):
                before = R.snapshot()
                out = R.run_op(op, **kw)
                self.assertEqual(out.status, 'CANCELLED', out)
                self.assertIn("rename that node group", out.message)
                self.assertNotIn("Traceback", out.output)
                self.assertEqual(R.diff(before, R.snapshot()), [])
        out = R.run_op("world_to_sh", order=3, force=True)
        self.assertEqual(out.status, 'CANCELLED', out)
        self.assertIn("rename that node group", out.message)

    def test_key_daytime_leaves_no_images(self):
        path = harness.tmp_path("robust_fixed_key.exr")
        R.write_hdri(path, R.sky_pixels())
        for frame, p in ((1, path), (5, path), (9, harness.tmp_path("robust_fixed_missing.exr"))):
            k = self.scene.prt.time_keys.add()
            k.frame, k.filepath = frame, p
        images = sorted(i.name for i in self.bpy.data.images)
        out = R.run_op("key_daytime", order=2)
        self.assertEqual(out.status, 'CANCELLED', out)
        self.assertEqual(sorted(i.name for i in self.bpy.data.images), images, "a refused Key All left images")
        self.scene.prt.time_keys.remove(2)
        self.assertEqual(R.run_op("key_daytime", order=2).status, 'FINISHED')
        self.assertEqual(sorted(i.name for i in self.bpy.data.images), images, "Key All left images")

    def test_time_key_move_explains_refusal(self):
        s = self.scene.prt
        for f in (1, 2):
            s.time_keys.add().frame = f
        s.time_key_index = 1
        out = R.run_op("time_key_move", direction='DOWN')
        self.assertEqual(out.status, 'CANCELLED')
        self.assertIn("already the last", out.message)
        s.time_key_index = 0
        self.assertIn("already the first", R.run_op("time_key_move", direction='UP').message)
        s.time_key_index = 9
        self.assertEqual(R.run_op("time_key_move", direction='UP').status, 'POLL')


if __name__ == "__main__":
    unittest.main()

"""Light-map commits are all or nothing at every step (#30 item 5), with faults injected: a failure while the
images are made or the meshes written changes nothing (a vertex bake it replaces included); a failure while the replaced images are removed leaves every new light map
complete under its own name, no staging image behind, a warning instead of a traceback, and the old images to the
next clean-up."""

import unittest

import numpy as np

import harness
import test_bake_support as sup
import test_robustness_support as R
from test_lightmap import plane_with_uv
from test_shading import constant_sky


class CommitFaults(unittest.TestCase):
    def setUp(self):
        harness.ensure_addon()
        self.b = sup.bpy()
        self.scene = constant_sky(self.b, 0.5)
        self.images = harness.addon_module("bake.store.images")
        self.planes = []
        for i, name in enumerate(("Left", "Right")):
            ob = plane_with_uv(name, size=2.0, location=(3.0 * i, 0.0, 0.0))
            ob.data.materials.append(sup.diffuse_material(name))
            self.planes.append(ob)

    def bake(self, order):
        sup.select_only(self.planes)
        return R.reported(self.b.ops.prt.bake_transfer, mode='SHADOWED', order=order, samples=16, target='TEXELS',
                          resolution=16)

    def state(self):
        return {ob.name: dict(self.images.read_meta(ob.data) or {}) for ob in self.planes}

    def staging_images(self):
        return [i.name for i in self.b.data.images if i.name.startswith("PRT tmp")]

    def test_failure_while_the_replaced_images_are_removed(self):
        self.assertEqual(self.bake(2)[0], {'FINISHED'})
        old = sum(len(m["images"]) for m in self.state().values())
        real = self.images._remove_images

        def broken(bpy, names):
            if names:
                raise RuntimeError("injected")
            return real(bpy, names)
        self.images._remove_images = broken
        try:
            result, text = self.bake(3)
        finally:
            self.images._remove_images = real
        self.assertEqual(result, {'FINISHED'}, text)
        self.assertIn("removing what they replace failed (injected)", text)
        self.assertNotIn("Traceback", text)
        for ob in self.planes:
            meta = self.images.read_meta(ob.data)
            self.assertEqual(meta["order"], 3)
            self.assertEqual(meta["images"], [f"{ob.name} PRT atlas", f"{ob.name} PRT atlas 8-bit"])
            values, _m = self.images.read_transfer(self.b, ob.data)
            self.assertEqual(values.shape, (16 * 16, 9))
        self.assertEqual(self.staging_images(), [])
        self.assertEqual(self.images.collect(self.b), old)       # the old atlases, removed at the next clean-up
        self.assertEqual(self.images.collect(self.b), 0)

    def test_failure_while_the_images_are_made_changes_nothing(self):
        self.assertEqual(self.bake(2)[0], {'FINISHED'})
        before = self.state()
        names = sorted(i.name for i in self.b.data.images)
        real, calls = self.images._stage, []

        def broken(bpy, entry, uid, tmp):
            calls.append(entry["object"])
            if len(calls) == 2:
                raise RuntimeError("injected")
            return real(bpy, entry, uid, tmp)
        self.images._stage = broken
        try:
            result, text = self.bake(3)
        finally:
            self.images._stage = real
        self.assertEqual(result, {'CANCELLED'})
        self.assertIn("Could not make the light-map images (injected): nothing was changed", text)
        self.assertEqual(self.state(), before)
        self.assertEqual(sorted(i.name for i in self.b.data.images), names)


    def test_failure_while_the_meshes_are_written_changes_nothing(self):
        """A failure after the first object's metadata is written (injected in the second's): every mesh, vertex
        bake and image as before, no staging image."""
        self.assertEqual(self.bake(2)[0], {'FINISHED'})
        storage = harness.addon_module("bake.store.vertex_store")
        sup.select_only([self.planes[1]])
        self.assertEqual(self.b.ops.prt.bake_transfer(mode='SHADOWED', order=2, samples=16, target='VERTICES'),
                         {'FINISHED'})
        before = self.state()
        vertex = storage.read_transfer(self.planes[1].data)[0].copy()
        names = sorted(i.name for i in self.b.data.images)
        real, calls = self.images._record, []

        def broken(*args):
            calls.append(1)
            if len(calls) == 2:
                raise RuntimeError("injected")
            return real(*args)
        self.images._record = broken
        try:
            result, text = self.bake(3)
        finally:
            self.images._record = real
        self.assertEqual(result, {'CANCELLED'})
        self.assertIn("Could not write the light maps (injected): nothing was changed", text)
        self.assertEqual(self.state(), before)
        self.assertEqual(sorted(i.name for i in self.b.data.images), names)
        np.testing.assert_array_equal(storage.read_transfer(self.planes[1].data)[0], vertex)
        self.assertEqual(self.staging_images(), [])


if __name__ == "__main__":
    unittest.main()

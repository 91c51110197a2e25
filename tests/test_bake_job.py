"""The modal bake's job: progress published for the panel, one bake at a time, cancel leaves nothing written."""

import unittest

import harness
import test_bake_support as sup


class TestBakeJob(unittest.TestCase):
    @classmethod
    def setUpClass(cls):
        harness.ensure_addon()
        import bpy
        cls.bpy = bpy
        cls.ops_bake = harness.addon_module("operators.bake")
        cls.transfer = harness.addon_module("bake.transfer.engine")
        cls.vertex_store = harness.addon_module("bake.store.vertex_store")

    def setUp(self):
        self.scene = harness.reset()
        sup.setup_world(self.scene)
        self.sphere = sup.uv_sphere(segments=24, rings=12)
        self.ground = sup.grid("Ground", size=6.0, cuts=10, location=(0, 0, -1.0))
        sup.select_only([self.sphere])
        self.wm = self.bpy.context.window_manager

    def tearDown(self):
        job = self.ops_bake.BakeJob.current
        if job is not None:
            job.cancel(self.bpy.context)

    def _job(self):
        settings = self.transfer.BakeSettings(order=3, samples=64, mode='SHADOWED', chunk_rays=2048)
        return self.ops_bake.BakeJob(self.bpy.context, [self.sphere], settings)

    def test_progress_published_while_running(self):
        self.assertEqual(self.wm.prt_progress, -1.0)
        job = self._job()
        self.assertEqual(self.wm.prt_progress, 0.0)
        self.assertFalse(self.bpy.ops.prt.bake_transfer.poll(), "one bake at a time")
        self.assertTrue(self.bpy.ops.prt.bake_cancel.poll())
        fractions = []
        result = None
        while result is None:
            result = job.step(self.bpy.context)
            if result is None:
                fractions.append(self.wm.prt_progress)
                self.assertIn("M rays/s", self.wm.prt_progress_text)
                self.assertIn("ETA", self.wm.prt_progress_text)
        self.assertGreater(len(fractions), 2)
        self.assertEqual(fractions, sorted(fractions))
        self.assertTrue(0.0 <= fractions[0] < fractions[-1] <= 1.0)
        self.assertEqual(self.wm.prt_progress, -1.0)
        self.assertEqual(self.wm.prt_progress_text, "")
        self.assertIsNone(self.ops_bake.BakeJob.current)
        self.assertTrue(self.vertex_store.is_baked(self.sphere.data))
        self.assertTrue(self.bpy.ops.prt.bake_transfer.poll())
        self.assertFalse(self.bpy.ops.prt.bake_cancel.poll())

    def test_cancel_leaves_nothing(self):
        before = sup.state(self.sphere.data)
        job = self._job()
        for _ in range(3):
            self.assertIsNone(job.step(self.bpy.context))
        self.assertEqual(self.bpy.ops.prt.bake_cancel(), {'FINISHED'})
        self.assertTrue(job.cancel_requested)   # the modal operator sees this on its next event
        job.cancel(self.bpy.context)
        self.assertEqual(sup.state(self.sphere.data), before)
        self.assertEqual(self.wm.prt_progress, -1.0)
        self.assertIsNone(self.ops_bake.BakeJob.current)

    def test_second_job_refused(self):
        self._job()
        with self.assertRaisesRegex(self.transfer.BakeError, "already running"):
            self._job()


if __name__ == "__main__":
    unittest.main()

"""Faults: a bake cancelled at any step or failing mid-way leaves nothing half-written; undo; no leaks on re-bake.

Undo: ``bpy.ops.ed.undo`` cannot run headless (its poll() is False in background mode: there is no window and no
undo stack), so it is tested as far as possible: every operator that changes data has 'UNDO' in bl_options (so the
UI pushes an undo step), and the bake's own snapshot/restore path (what the bake uses to roll back) restores the
previous attributes byte for byte.
"""

import gc
import tracemalloc
import unittest

import numpy as np

import harness
import test_robustness_support as R


class FaultCase(R.SkyCase):
    def setUp(self):
        super().setUp()
        self.sphere = R.ico("Sphere", subdivisions=2)
        self.ground = R.grid_object("Ground", cuts=8, size=4.0, location=(0, 0, -1.0))
        R.select_only([self.sphere, self.ground])

    def tearDown(self):
        job = self.ops_bake.BakeJob.current
        if job is not None:
            job.cancel(self.bpy.context)

    def settings(self, mode='SHADOWED', **kw):
        kw = dict(dict(order=3, samples=8, mode=mode, bounces=1, chunk_rays=256), **kw)
        return self.transfer.BakeSettings(**kw)

    def prebake(self, order=2, mode='UNSHADOWED'):
        """An earlier bake (and a user attribute) that a failed or cancelled bake must leave intact."""
        for ob in (self.sphere, self.ground):
            ca = ob.data.color_attributes
            ca.new("Col", 'BYTE_COLOR', 'CORNER')
            ca.active_color_name = "Col"
            ca.render_color_index = ca.find("Col")
        self.transfer.bake(self.bpy.context, [self.sphere, self.ground], self.settings(mode=mode, order=order))
        self.sphere.data.attributes.new("user_weight", 'FLOAT', 'POINT')
        w = np.linspace(0, 1, len(self.sphere.data.vertices), dtype=np.float32)
        self.sphere.data.attributes["user_weight"].data.foreach_set("value", w)


class TestCancel(FaultCase):
    def test_cancel_after_k_steps_leaves_nothing(self):
        for mode in ('SHADOWED', 'INTERREFLECTED'):
            for prebaked in (False, True):
                steps = list(self.transfer.bake_steps(self.bpy.context, [self.sphere, self.ground],
                                                      self.settings(mode=mode), write=False))
                n = len(steps)
                self.assertGreater(n, 3, "the bake must be split into several steps")
                for k in sorted({0, 1, 2, n // 2, n - 1, n}):
                    with self.subTest(mode=mode, prebaked=prebaked, k=k, steps=n):
                        self.setUp()
                        if prebaked:
                            self.prebake()
                        before = R.snapshot()
                        gen = self.transfer.bake_steps(self.bpy.context, [self.sphere, self.ground],
                                                       self.settings(mode=mode))
                        for _ in range(k):
                            next(gen)
                        gen.close()
                        self.assertEqual(R.diff(before, R.snapshot()), [])

    def test_job_cancel_at_every_stage(self):
        """The modal operator's job (what Esc does), cancelled after k steps."""
        for k in (0, 1, 3, 6):
            with self.subTest(k=k):
                self.setUp()
                self.prebake()
                before = R.snapshot()
                job = self.ops_bake.BakeJob(self.bpy.context, [self.sphere, self.ground], self.settings())
                for _ in range(k):
                    if job.step(self.bpy.context) is not None:
                        break
                job.cancel(self.bpy.context)
                self.assertIsNone(self.ops_bake.BakeJob.current)
                self.assertEqual(self.bpy.context.window_manager.prt_progress, -1.0)
                self.assertEqual(R.diff(before, R.snapshot()), [])


class Boom(RuntimeError):
    pass


class TestExceptions(FaultCase):
    def _patched(self, module, name, after):
        """Replace module.name by a wrapper that raises Boom on call number ``after`` (0-based)."""
        orig = getattr(module, name)
        calls = [0]

        def wrapper(*a, **kw):
            calls[0] += 1
            if calls[0] > after:
                raise Boom(f"injected failure in {name}")
            return orig(*a, **kw)
        setattr(module, name, wrapper)
        self.addCleanup(setattr, module, name, orig)
        return calls

    def test_exception_mid_bake_rolls_back(self):
        sh = harness.addon_module("sh")
        rays = harness.addon_module("bake.transfer.raycast")
        targets = [(rays, "cast_pieces", 'SHADOWED'), (rays, "cast_pieces", 'INTERREFLECTED'),
                   (harness.addon_module("bake.transfer.bounce"), "_barycentric", 'INTERREFLECTED'), (sh, "cosine_lobe", 'UNSHADOWED'),
                   (self.storage, "write_transfer", 'SHADOWED')]
        for module, name, mode in targets:
            self.assertTrue(hasattr(module, name), f"{module.__name__}.{name} is gone: update this test")
            for after in (0, 1):
                with self.subTest(function=name, mode=mode, after=after):
                    self.setUp()
                    self.prebake()
                    before = R.snapshot()
                    calls = self._patched(module, name, after)
                    try:
                        with self.assertRaises(Boom):
                            self.transfer.bake(self.bpy.context, [self.sphere, self.ground],
                                               self.settings(mode=mode))
                    finally:
                        self.doCleanups()
                    self.assertGreater(calls[0], after, f"{name} was not used by a {mode} bake")
                    self.assertEqual(R.diff(before, R.snapshot()), [])

    def test_exception_inside_operator_reports_and_rolls_back(self):
        """Through bpy.ops: the failure surfaces as an error, the scene is unchanged, the next bake works."""
        self.prebake()
        before = R.snapshot()
        self._patched(self.storage, "write_transfer", 1)      # the second object's write fails
        out = R.run_op("bake_transfer", mode='SHADOWED', order=3, samples=4)
        self.assertEqual(out.status, 'CANCELLED')
        self.assertIn("injected failure", out.output)
        self.assertEqual(R.diff(before, R.snapshot()), [])
        self.doCleanups()
        self.assertEqual(R.run_op("bake_transfer", mode='SHADOWED', order=3, samples=4).status, 'FINISHED')


class TestUndo(FaultCase):
    MODIFYING = ("world_to_sh", "load_hdri", "bake_transfer", "apply_lighting", "clear_transfer", "setup_shading",
                 "remove_shading", "keyframe_lighting", "clear_lighting_keys", "key_daytime", "time_key_add",
                 "time_key_remove", "time_key_move")

    def test_undo_is_unavailable_headless(self):
        """Documented limitation of background mode: if this starts passing, test a real undo here."""
        self.assertFalse(self.bpy.ops.ed.undo.poll())

    def test_modifying_operators_push_undo(self):
        for name in self.MODIFYING:
            with self.subTest(op=name):
                cls = getattr(self.bpy.types, f"PRT_OT_{name}")
                self.assertIn('UNDO', cls.bl_options)

    def test_snapshot_restore_restores_previous_attributes(self):
        """The bake's rollback primitive: after a re-bake at another order, restore brings back the old bytes."""
        self.prebake(order=2)
        me = self.sphere.data
        old = R.mesh_signature(me)
        snap = self.storage.snapshot(me)
        self.transfer.bake(self.bpy.context, [self.sphere, self.ground], self.settings(order=4))
        self.assertNotEqual(R.mesh_signature(me), old)
        self.storage.restore(me, snap)
        self.assertEqual(R.diff(old, R.mesh_signature(me)), [])


class TestLeaks(FaultCase):
    def test_rebaking_leaks_no_attributes_or_memory(self):
        counts = []
        meshes = len(self.bpy.data.meshes)
        gc.collect()
        tracemalloc.start()
        try:
            for i in range(12):
                order = 2 + i % 3
                mode = ('UNSHADOWED', 'SHADOWED', 'INTERREFLECTED')[i % 3]
                self.transfer.bake(self.bpy.context, [self.sphere, self.ground], self.settings(mode=mode,
                                                                                                 order=order))
                if i == 2:
                    gc.collect()
                    base, _ = tracemalloc.get_traced_memory()
                if i % 3 == 2:
                    counts.append(len(self.sphere.data.attributes))
            gc.collect()
            current, peak = tracemalloc.get_traced_memory()
        finally:
            tracemalloc.stop()
        self.assertEqual(len(set(counts)), 1, f"attribute count grows: {counts}")
        self.assertEqual(len(self.bpy.data.meshes), meshes, "temporary meshes left behind")
        print(f"\nre-bake x12: traced memory growth {(current - base) / 1e3:.0f} kB, peak {peak / 1e6:.1f} MB")
        self.assertLess(current - base, 2_000_000, "memory grows with every re-bake")

    def test_repeated_shading_and_lighting_leak_nothing(self):
        self.transfer.bake(self.bpy.context, [self.sphere, self.ground], self.settings())
        R.select_only([self.sphere, self.ground])
        first = None
        for i in range(5):
            for op in ("setup_shading", "apply_lighting", "keyframe_lighting", "remove_shading"):
                kw = dict(frame=i + 1) if op == "keyframe_lighting" else {}
                self.assertEqual(R.run_op(op, **kw).status, 'FINISHED', op)
            sizes = (len(self.bpy.data.materials), len(self.bpy.data.node_groups), len(self.bpy.data.images),
                     len(self.sphere.data.attributes), len(self.sphere.material_slots))
            first = first or sizes
            self.assertEqual(sizes, first)


if __name__ == "__main__":
    unittest.main()

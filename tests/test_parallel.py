"""Bakes on every core (bake/parallel.py, bake/chunked.py): the same result, bit for bit, with 1, 2 or 3 threads and
any step size, through every ray backend; a cancelled threaded bake stops its threads and frees its backend."""

import math
import platform
import resource
import unittest

import numpy as np

import harness
import test_bake_support as sup
import test_lightmap

try:
    import embreex  # noqa: F401
    BACKENDS = ('EMBREE', 'GEOMETRY_NODES')
except ImportError:
    BACKENDS = ('GEOMETRY_NODES',)


class ThreadsCase(unittest.TestCase):
    @classmethod
    def setUpClass(cls):
        harness.ensure_addon()
        import bpy
        cls.bpy = bpy
        cls.T = harness.addon_module('bake.transfer.engine')
        cls.P = harness.addon_module('bake.transfer.parallel')
        cls.TS = harness.addon_module('bake.store.texel_store')

    def threads(self, n):
        was = self.P.THREADS
        self.P.THREADS = n
        self.addCleanup(setattr, self.P, "THREADS", was)

    def scene(self):
        bpy = self.bpy
        scene = harness.reset()
        sup.setup_world(scene)
        mat = sup.diffuse_material("Grey")
        sphere = sup.uv_sphere(radius=0.6, location=(0.2, 0.1, 0.62), segments=16, rings=8, mat=mat)
        ground = sup.grid("Ground", size=3, cuts=14, mat=mat)
        sun = bpy.data.objects.new("Sun", bpy.data.lights.new("Sun", 'SUN'))
        sun.data.angle = math.radians(8.0)
        sun.rotation_euler = (math.radians(40), 0.0, math.radians(30))
        scene.collection.objects.link(sun)
        lamp = bpy.data.objects.new("Lamp", bpy.data.lights.new("Lamp", 'POINT'))
        lamp.data.shadow_soft_size = 0.2
        lamp.location = (1.0, -1.0, 1.5)
        scene.collection.objects.link(lamp)
        return sphere, ground

    def bake(self, objects, **kw):
        kw = dict(dict(order=3, samples=64, mode='SHADOWED', sun=True, chunk_rays=512, denoise=True), **kw)
        return self.T.bake(self.bpy.context, objects, self.T.BakeSettings(**kw), write=False)


class TestSameBitsAnyThreads(ThreadsCase):
    def test_corner_samples(self):
        """The vertex samples of a mesh with flat faces (a bevelled, subdivided cube: split normals) made by
        ranges of vertices in 1-3 threads: the same samples (positions, normals, vertices, weights, groups, ears) as
        in one piece, sorted by vertex."""
        bpy = self.bpy
        harness.reset()
        bpy.ops.mesh.primitive_cube_add(size=1.0)
        cube = bpy.context.object
        cube.modifiers.new("bevel", 'BEVEL').segments = 3
        cube.modifiers.new("sub", 'SUBSURF').levels = 1
        G = harness.addon_module('bake.scene.geometry')
        pts = harness.addon_module('bake.transfer.points')
        dg = bpy.context.evaluated_depsgraph_get()
        arr = G.object_arrays(cube, dg, receiver=False)

        def samples():
            smp = pts.object_samples(arr, True, cube, dg)
            return [smp.positions, smp.normals, smp.element, smp.weights, smp.group, smp.face.ears]
        self.threads(1)
        whole = samples()
        self.assertGreater(len(np.unique(whole[4])), arr.vertex_count)          # vertices with several normals
        self.assertTrue(np.all(np.diff(whole[2]) >= 0))
        saved = pts.MIN_PIECE_VERTICES
        self.addCleanup(setattr, pts, "MIN_PIECE_VERTICES", saved)
        for threads, least in ((2, 7), (3, 50), (2, saved)):
            self.P.THREADS, pts.MIN_PIECE_VERTICES = threads, least
            for got, want in zip(samples(), whole):
                np.testing.assert_array_equal(got, want, err_msg=f"threads {threads}, pieces of {least}")

    def test_vertex_bakes(self):
        sphere, ground = self.scene()
        for backend in BACKENDS:
            for mode in ('SHADOWED', 'INTERREFLECTED'):
                with self.subTest(backend=backend, mode=mode):
                    out = {}
                    for n, chunk in ((1, 512), (2, 512), (3, 512), (2, 4096)):
                        self.threads(n)
                        res = self.bake([sphere, ground], mode=mode, bounces=2, backend=backend, chunk_rays=chunk)
                        self.assertEqual(res.backend, backend)
                        out[n, chunk] = res
                    ref = out[1, 512]
                    self.assertGreater(len(ref.objects[0].transfer), 100)
                    for key, res in out.items():
                        self.assertEqual((res.rays, res.sun_rays), (ref.rays, ref.sun_rays), key)
                        for a, b in zip(res.objects, ref.objects):
                            np.testing.assert_array_equal(a.transfer, b.transfer, err_msg=str(key))

    def test_every_chunk_step_is_yielded(self):
        """The chunks' steps come out of a threaded bake one for one, as one thread makes them (what a cancel and the
        modal operator count), with the same rays at the end."""
        sphere, ground = self.scene()
        counts = {}
        for n in (1, 2, 3):
            self.threads(n)
            steps = list(self.T.bake_steps(self.bpy.context, [sphere, ground], self.T.BakeSettings(
                order=3, samples=64, mode='SHADOWED', sun=True, chunk_rays=256), write=False))
            counts[n] = (len(steps), steps[-1][2])
        self.assertGreater(counts[1][0], 20)
        self.assertEqual(counts[2], counts[1])
        self.assertEqual(counts[3], counts[1])

    def test_light_map_bakes(self):
        """Texels with sun edges (fine texels) and bounces gathered from texels; every stored value (the SH
        transfer, the two suns' columns and their gradients, whose moments split over the threads by sun)."""
        sphere, _ground = self.scene()
        plane = test_lightmap.plane_with_uv("Floor", size=3.0)
        plane.data.materials.append(sphere.data.materials[0])
        sun = self.bpy.data.objects.new("Sun 2", self.bpy.data.lights.new("Sun 2", 'SUN'))
        sun.rotation_euler = (math.radians(60), 0.0, math.radians(-50))
        self.bpy.context.scene.collection.objects.link(sun)
        images = harness.addon_module('bake.store.images')
        for backend in BACKENDS:
            with self.subTest(backend=backend):
                out = []
                for n in (1, 2):
                    self.threads(n)
                    sup.select_only([plane, sphere], active=plane)
                    self.assertEqual(self.bpy.ops.prt.bake_transfer(
                        target='TEXELS', resolution=40, order=3, samples=64, mode='INTERREFLECTED', bounces=2,
                        adaptive=True), {'FINISHED'})
                    meta = images.read_meta(plane.data)
                    pixels = [images.image_pixels(self.bpy.data.images[n]) for n in meta["images"]]
                    out.append(images.atlas_of(meta).unpack(pixels, *images.decode_of(meta)))
                self.assertEqual(meta["sun_gradients"], 2)
                self.assertGreater(float(np.abs(out[0]).max()), 0.0)
                np.testing.assert_array_equal(out[0], out[1])


class TestCancel(ThreadsCase):
    def test_cancel_stops_the_threads_and_frees_the_backend(self):
        import threading
        sphere, ground = self.scene()
        self.threads(2)
        E = harness.addon_module('bake.transfer.rays_embree') if 'EMBREE' in BACKENDS else None
        for backend in BACKENDS:
            with self.subTest(backend=backend):
                steps = self.T.bake_steps(self.bpy.context, [sphere, ground], self.T.BakeSettings(
                    order=3, samples=64, mode='SHADOWED', sun=True, chunk_rays=256, backend=backend), write=False)
                for _ in range(3):
                    next(steps)
                steps.close()
                self.assertEqual([t.name for t in threading.enumerate() if t.name.startswith("prt_chunk")], [])
        if E is not None:
            self.assertTrue(E.available())


class TestTunedNumpy(ThreadsCase):
    def test_tuned_numpy_while_a_bake_runs(self):
        """numpy's OpenBLAS (the PyPI wheels') runs on one thread and numpy's large arrays get no huge pages from a
        bake's first step to its close, and both are as they were after; nested scopes restore only at the
        outermost."""
        before, huge = self.P.blas_threads(), self.P.huge_pages()
        self.assertIsNotNone(before, "numpy's OpenBLAS not found")
        self.assertIsNotNone(huge, "numpy's huge-page switch not found")
        sphere, ground = self.scene()
        self.P._openblas()[0](2)                  # as on a 2-core machine, whatever this one has
        self.addCleanup(self.P._openblas()[0], before)
        was = self.P._hugepage_setter()(True)
        self.addCleanup(self.P._hugepage_setter(), was)
        steps = self.T.bake_steps(self.bpy.context, [sphere, ground], self.T.BakeSettings(
            order=3, samples=64, mode='SHADOWED', sun=True, chunk_rays=256), write=False)
        next(steps)
        self.assertEqual((self.P.blas_threads(), self.P.huge_pages()), (1, False))
        with self.P.tuned_numpy():
            pass
        self.assertEqual((self.P.blas_threads(), self.P.huge_pages()), (1, False))
        steps.close()
        self.assertEqual((self.P.blas_threads(), self.P.huge_pages()), (2, True))
        self.T.run(self.T.bake_steps(self.bpy.context, [sphere], self.T.BakeSettings(order=2, samples=16),
                                     write=False))
        self.assertEqual((self.P.blas_threads(), self.P.huge_pages()), (2, True))

    def refault(self):
        """Minor page faults of writing a fresh 64 MB numpy array after one of that size was written and freed
        (huge pages off: every 4 KB page counts)."""
        was = self.P._hugepage_setter()(False)
        try:
            a = np.ones(8 << 20)
            del a
            start = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
            b = np.ones(8 << 20)
            faults = resource.getrusage(resource.RUSAGE_SELF).ru_minflt - start
            del b
            return faults
        finally:
            self.P._hugepage_setter()(was)

    @unittest.skipUnless(platform.system() == "Linux" and platform.libc_ver()[0] == "glibc", "glibc's malloc only")
    def test_freed_memory_reused_during_a_bake(self):
        """From a bake's first step glibc's malloc keeps the large arrays the bake frees (``parallel.DURING``): a new
        one reuses their pages, no fresh page faults. At its close the thresholds glibc's own adaptive ones settle at
        (``parallel.AFTER``) and ``malloc_trim`` (whether a later array is mapped afresh depends on what the process
        has left free, so the calls are what is checked there)."""
        libc = self.P._glibc()
        self.assertIsNotNone(libc)
        self.assertEqual(dict(self.P.AFTER)[self.P.M_MMAP_THRESHOLD], 32 << 20)     # glibc's 64-bit maximum
        calls = []
        self.P._LIBC[0] = (lambda p, v: calls.append(("mallopt", p, v)) or libc[0](p, v),
                           lambda pad: calls.append(("trim", pad)) or libc[1](pad))
        self.addCleanup(self.P._LIBC.__setitem__, 0, libc)
        sphere, ground = self.scene()
        steps = self.T.bake_steps(self.bpy.context, [sphere, ground], self.T.BakeSettings(
            order=3, samples=64, mode='SHADOWED', sun=True, chunk_rays=256), write=False)
        next(steps)
        during = [("mallopt", p, v) for p, v in self.P.DURING]
        self.assertEqual(calls, during)
        self.assertLess(self.refault(), 200)
        steps.close()
        self.assertEqual(calls, during + [("mallopt", p, v) for p, v in self.P.AFTER] + [("trim", 0)])

if __name__ == "__main__":
    unittest.main()

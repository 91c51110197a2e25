"""Scale: a big mesh bakes with memory linear in its vertices and working progress/cancel; a scene with 200 objects
works.

A 40k- and a 160k-vertex bake print their peak traced memory; the 1M-vertex bake is a benchmark
(`bench/bench_scale.py`: 1,740 bytes per vertex and about a minute on 2 cores, 2026-12-24).
"""

import time
import tracemalloc
import unittest

import numpy as np

import test_robustness_support as R

# Peak traced memory per vertex of a shadowed order-3 bake (measured 1,727 at 40k, 1,740 at 1M vertices; 2,066
# before the corner samples kept their ears' indices instead of their points and the corner albedo was made lazily).
BYTES_PER_VERTEX = 2000


def big_grid(name, n):
    """An n x n vertex grid (n*n vertices, one mesh), built with foreach_set (fast at 1M vertices)."""
    b = R.bpy()
    s = np.linspace(-1.0, 1.0, n, dtype=np.float32)
    X, Y = np.meshgrid(s, s, indexing="ij")
    Z = 0.1 * np.sin(4 * X) * np.cos(3 * Y)
    co = np.stack([X.ravel(), Y.ravel(), Z.ravel()], axis=1).astype(np.float32)
    i, j = np.meshgrid(np.arange(n - 1), np.arange(n - 1), indexing="ij")
    a = (i * n + j).ravel()
    quads = np.stack([a, a + n, a + n + 1, a + 1], axis=1).astype(np.int32)
    me = b.data.meshes.new(name)
    me.vertices.add(len(co))
    me.vertices.foreach_set("co", co.ravel())
    me.loops.add(quads.size)
    me.loops.foreach_set("vertex_index", quads.ravel())
    me.polygons.add(len(quads))
    me.polygons.foreach_set("loop_start", np.arange(0, quads.size, 4, dtype=np.int32))
    me.update(calc_edges=True)
    me.validate()
    return R.link(b.data.objects.new(name, me))


class ScaleCase(R.SkyCase):

    def _big_bake(self, n, samples):
        """The bake's peak traced memory per vertex (bytes)."""
        ob = big_grid("Big", n)
        V = len(ob.data.vertices)
        R.select_only([ob])
        settings = self.transfer.BakeSettings(order=3, samples=samples, mode='SHADOWED')
        # Progress and cancel: a few steps, fractions rising, then cancel: nothing written.
        before = R.mesh_signature(ob.data)
        gen = self.transfer.bake_steps(self.bpy.context, [ob], settings)
        fractions = [next(gen)[0] for _ in range(3)]
        gen.close()
        self.assertEqual(fractions, sorted(fractions))
        self.assertEqual(R.diff(before, R.mesh_signature(ob.data)), [], "a cancelled big bake wrote something")
        # The full bake, memory traced (numpy and Python allocations).
        tracemalloc.start()
        t0 = time.perf_counter()
        steps = 0
        try:
            gen = self.transfer.bake_steps(self.bpy.context, [ob], settings)
            while True:
                try:
                    f, _msg, _rays = next(gen)
                    steps += 1
                except StopIteration as stop:
                    result = stop.value
                    break
            _cur, peak = tracemalloc.get_traced_memory()
        finally:
            tracemalloc.stop()
        seconds = time.perf_counter() - t0
        print(f"\n{V:,}-vertex SHADOWED bake ({samples} spp): {seconds:.1f} s, {steps} steps, peak traced memory "
              f"{peak / 1e6:.0f} MB ({peak / V:.0f} bytes/vertex)")
        self.assertTrue(result.written)
        self.assertGreater(steps, 3, "no progress steps")
        self.assertLess(peak, BYTES_PER_VERTEX * V, "bake memory is not bounded per vertex")
        T, meta = self.storage.read_transfer(ob.data)
        self.assertEqual(T.shape[0], V)
        self.assertTrue(np.isfinite(T).all())
        return peak / V

    def test_memory_linear_in_vertices(self):
        """40k and 160k vertices: under BYTES_PER_VERTEX each, and the larger no more per vertex than 1.05x the
        smaller (a cost that grows faster than the mesh shows here, long before a 1M-vertex bake runs out)."""
        small = self._big_bake(200, samples=4)
        self.setUp()
        large = self._big_bake(400, samples=4)
        self.assertLess(large, 1.05 * small, (small, large))

    def test_200_objects(self):
        objs = []
        for k in range(200):
            x, y = k % 20, k // 20
            objs.append(R.ico(f"Ico{k:03d}", radius=0.4, subdivisions=1, location=(x, y, 0.0)))
        ground = R.grid_object("Ground", cuts=10, size=25.0, location=(9.5, 4.5, -0.5))
        mat = R.principled("Paint")
        for ob in objs[::3]:
            ob.data.materials.append(mat)
        R.select_only(objs + [ground])
        t0 = time.perf_counter()
        out = R.run_op("bake_transfer", mode='SHADOWED', order=3, samples=4)
        self.assertEqual(out.status, 'FINISHED', out)
        t1 = time.perf_counter()
        out = R.run_op("setup_shading")
        self.assertEqual(out.status, 'FINISHED', out)
        self.assertIn("201 objects", out.text())
        out = R.run_op("apply_lighting")
        self.assertEqual(out.status, 'FINISHED', out)
        t2 = time.perf_counter()
        print(f"\n200 objects: bake {t1 - t0:.1f} s, setup + apply {t2 - t1:.1f} s")
        for ob in objs + [ground]:
            self.assertTrue(self.storage.is_baked(ob.data), ob.name)
            self.assertIsNotNone(ob.data.attributes.get("prt_lighting"), ob.name)
        # One shared PRT copy per (material, layout): 2 (Paint + default), not one per object.
        prt = [m for m in self.bpy.data.materials if m.get("prt_layout")]
        self.assertEqual(len(prt), 2, [m.name for m in prt])
        self.assertEqual(R.run_op("remove_shading").status, 'FINISHED')
        self.assertEqual([m.name for m in self.bpy.data.materials], ["Paint"])


if __name__ == "__main__":
    unittest.main()

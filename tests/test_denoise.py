"""Denoising the Monte Carlo part of vertex transfer (bake/denoise.py): the filter's numbers, then bakes against a
many-ray bake and Cycles (a dense ground, and a low-poly ground where shadow edges fall between vertices)."""

import math
import unittest

import numpy as np

import harness
import test_bake_support as sup


def grid_triangles(n):
    """Triangles of an n x n vertex grid (row-major)."""
    idx = np.arange(n * n).reshape(n, n)
    a, b, c, d = idx[:-1, :-1].ravel(), idx[1:, :-1].ravel(), idx[:-1, 1:].ravel(), idx[1:, 1:].ravel()
    return np.concatenate([np.stack([a, b, d], 1), np.stack([a, d, c], 1)])


class DenoiseCase(unittest.TestCase):
    @classmethod
    def setUpClass(cls):
        harness.ensure_addon()
        cls.D = harness.addon_module("bake.denoise")
        cls.T = harness.addon_module("bake.transfer")


class TestFilter(DenoiseCase):
    def test_edges(self):
        E = self.D.edges(np.array([[0, 1, 2], [0, 2, 3], [2, 2, 3]]))
        self.assertEqual(E.tolist(), [[0, 1], [0, 2], [0, 3], [1, 2], [2, 3]])

    def test_variance_bound_against_monte_carlo(self):
        """noise_variance against the empirical variance of the occluded estimate (1/N) sum_occluded y(w) over
        2,000 seeds, cosine rays, the lower half-space z < 0.3 occluded: the bound holds and is within 2x."""
        sh = harness.addon_module("sh")
        rng = np.random.default_rng(1)
        N, order, runs = 64, 4, 2000
        est, hits = np.zeros((runs, order * order)), np.zeros(runs)
        for r in range(runs):
            u1, u2 = rng.random((2, N))
            s, phi = np.sqrt(u1), 2 * np.pi * u2
            d = np.stack([s * np.cos(phi), s * np.sin(phi), np.sqrt(1 - u1)], 1)
            occ = d[:, 2] < 0.3
            est[r] = sh.basis(d[occ], order).sum(axis=0) / N if occ.any() else 0.0
            hits[r] = occ.sum()
        empirical = est.var(axis=0).sum()
        bound = float(self.D.noise_variance(np.array([hits.mean()]), np.array([N]), order * order)[0])
        self.assertGreaterEqual(bound, empirical)
        self.assertLess(bound, 2.0 * empirical)

    def test_noise_is_averaged_and_a_real_edge_kept(self):
        """A flat 40 x 40 grid whose true residual is 0 on the left half and 1 (20 sigma) on the right, plus
        Gaussian noise of the stated variance: the noise's RMS drops by more than 1.33x away from the edge, and the
        two columns at the edge keep their means within 0.1 (a plain average would move them by ~0.25)."""
        n, K = 40, 9
        rng = np.random.default_rng(3)
        truth = np.zeros((n, n, K))
        truth[:, n // 2:, :] = 1.0 / math.sqrt(K)       # |step| = 1 over the K coefficients
        var = np.full(n * n, 0.05 ** 2)                   # summed over K: sigma = 0.05 per vertex
        R = truth.reshape(-1, K) + rng.normal(scale=0.05 / math.sqrt(K), size=(n * n, K))
        normals = np.tile([0.0, 0.0, 1.0], (n * n, 1))
        out = self.D.filter_residual(R, var, self.D.edges(grid_triangles(n)), normals)
        err_in = np.linalg.norm((R - truth.reshape(-1, K)).reshape(n, n, K)[:, :n // 2 - 3], axis=2)
        err_out = np.linalg.norm((out - truth.reshape(-1, K)).reshape(n, n, K)[:, :n // 2 - 3], axis=2)
        self.assertLess(np.sqrt(np.mean(err_out ** 2)), 0.75 * np.sqrt(np.mean(err_in ** 2)))
        o = out.reshape(n, n, K)
        left, right = np.linalg.norm(o[:, n // 2 - 1], axis=1).mean(), np.linalg.norm(o[:, n // 2], axis=1).mean()
        self.assertLess(left, 0.1)
        self.assertGreater(right, 0.9)

    def test_noise_free_region_stays_exact(self):
        """Vertices with no occluded ray (R = 0, no noise) more than ITERATIONS edges from any noisy vertex stay
        exactly 0 (the filter moves a value only by what a neighbour's noise explains)."""
        n, K = 12, 4
        R = np.zeros((n, n, K))
        var = np.zeros((n, n))
        R[:, 8:] = np.random.default_rng(2).normal(scale=0.1, size=(n, 4, K))
        var[:, 8:] = 0.01
        out = self.D.filter_residual(R.reshape(-1, K), var.ravel(), self.D.edges(grid_triangles(n)),
                                     np.tile([0, 0, 1.0], (n * n, 1))).reshape(n, n, K)
        reach = self.D.ITERATIONS                       # each pass reaches one edge further
        self.assertTrue(np.all(out[:, :8 - reach] == 0.0))
        self.assertTrue(np.any(out[:, 8 - reach] != 0.0))

    def test_no_noise_no_change(self):
        R = np.random.default_rng(0).normal(size=(16, 4))
        out = self.D.filter_residual(R, np.zeros(16), self.D.edges(grid_triangles(4)), np.tile([0, 0, 1.0], (16, 1)))
        self.assertIs(out, R)


class TestBakes(DenoiseCase):
    def scene(self, cuts):
        import bpy
        scene = harness.reset()
        sup.setup_world(scene)
        sphere = sup.uv_sphere(radius=0.5, location=(0, 0, 0.8), segments=16, rings=8)
        ground = sup.grid("Ground", size=4.0, cuts=cuts)
        bpy.context.view_layer.update()
        return bpy, ground, sphere

    def lighting(self, bpy, ground, samples, denoise, seed=0):
        s = self.T.BakeSettings(order=3, samples=samples, adaptive=False, denoise=denoise, seed=seed)
        self.T.bake(bpy.context, [ground], s)
        return sup.prt_lighting(ground)

    def test_dense_ground_closer_to_many_rays(self):
        """A 41 x 41 ground under a hovering sphere, 32 rays: denoised, the error against a 2,048-ray bake is under
        70% of the plain bake's."""
        bpy, ground, _s = self.scene(40)
        ref = self.lighting(bpy, ground, 2048, False, seed=5)
        plain = self.lighting(bpy, ground, 32, False)
        dn = self.lighting(bpy, ground, 32, True)
        e_plain, e_dn = sup.rel_rms(plain, ref), sup.rel_rms(dn, ref)
        self.assertLess(e_dn, 0.7 * e_plain, (e_plain, e_dn))

    def test_low_poly_ground_against_cycles(self):
        """A 9 x 9 ground (50 cm between vertices) under the sphere: the shadow's edge falls between vertices, where
        a plain neighbour average would blur it; denoised stays within 0.3 points of the plain bake against Cycles."""
        bpy, ground, _s = self.scene(8)
        ref = sup.cycles_bake(ground, samples=128)
        plain = sup.rel_rms(self.lighting(bpy, ground, 256, False), ref)
        dn = sup.rel_rms(self.lighting(bpy, ground, 256, True), ref)
        self.assertLess(dn, plain + 0.003, (plain, dn))


if __name__ == "__main__":
    unittest.main()

import os, sys; sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))  # noqa: E401,E702
import sh  # noqa: E402

import unittest  # noqa: E402

import numpy as np  # noqa: E402


def random_dirs(n, seed=0):
    d = np.random.default_rng(seed).normal(size=(n, 3))
    return d / np.linalg.norm(d, axis=1)[:, None]


def is_net(pts, m):
    """(0, m, 2)-net in base 2: every elementary interval of area 2^-m holds exactly one point."""
    n = 1 << m
    for k in range(m + 1):
        a = np.floor(pts[:, 0] * (1 << k)).astype(np.int64)
        b = np.floor(pts[:, 1] * (1 << (m - k))).astype(np.int64)
        counts = np.bincount(a * (1 << (m - k)) + b, minlength=n)
        if not np.all(counts == 1):
            return False
    return True


class TestFibonacci(unittest.TestCase):
    def test_unit_and_integration(self):
        p = sh.fibonacci_sphere(4096)
        self.assertEqual(p.shape, (4096, 3))
        np.testing.assert_allclose(np.linalg.norm(p, axis=1), 1, atol=1e-15)
        G = sh.project_samples(p, sh.basis(p, 4), 4 * np.pi / len(p), 4)
        self.assertLess(np.abs(G - np.eye(16)).max(), 2e-3)
        R = sh.random_rotation(3)
        np.testing.assert_allclose(sh.fibonacci_sphere(100, R), sh.fibonacci_sphere(100) @ R.T, atol=0)
        # A seed means the random rotation of that seed (a seed that were ignored would give the unrotated set).
        np.testing.assert_allclose(sh.fibonacci_sphere(50, 7), sh.fibonacci_sphere(50) @ sh.random_rotation(7).T,
                                   atol=1e-15)
        self.assertGreater(np.abs(sh.fibonacci_sphere(50, 7) - sh.fibonacci_sphere(50, 8)).max(), 0.1)
        self.assertGreater(np.abs(sh.fibonacci_sphere(50, 7) - sh.fibonacci_sphere(50)).max(), 0.1)
        with self.assertRaises(ValueError):
            sh.fibonacci_sphere(0)


class TestSobol(unittest.TestCase):
    def test_first_points(self):
        p = sh.sobol_2d(8)
        np.testing.assert_array_equal(p[:, 0], [0, .5, .25, .75, .125, .625, .375, .875])
        # natural (not Gray-code) order of the 2nd Sobol dimension (Pascal matrix)
        np.testing.assert_array_equal(p[:, 1], [0, .5, .75, .25, .625, .125, .375, .875])

    def test_nets(self):
        for m in range(0, 13):
            with self.subTest(m=m):
                self.assertTrue(is_net(sh.sobol_2d(1 << m), m))
        shifts = np.array([[123456789, 987654321], [0xFFFFFFFF, 1]], dtype=np.uint64)
        P = sh.sobol_2d(1024, shifts)
        self.assertEqual(P.shape, (2, 1024, 2))
        for v in range(2):
            with self.subTest(shift=v):
                self.assertTrue(is_net(P[v], 10))
                self.assertTrue(np.all((P[v] >= 0) & (P[v] < 1)))
        P1 = sh.sobol_2d(256, np.array([5, 77], dtype=np.uint32))
        self.assertEqual(P1.shape, (2, 256, 2))
        self.assertTrue(is_net(P1[1], 8))
        self.assertTrue(is_net(sh.sobol_2d(64, 0xDEADBEEF), 6))
        # a random set is not a net (the test can fail)
        self.assertFalse(is_net(np.random.default_rng(0).random((256, 2)), 8))

    def test_validation(self):
        with self.assertRaises(ValueError):
            sh.sobol_2d(8, np.array([-1]))
        with self.assertRaises(ValueError):
            sh.sobol_2d(8, np.ones((2, 3), dtype=np.uint32))


class TestCosineHemisphere(unittest.TestCase):
    def test_moments(self):
        d = sh.cosine_hemisphere(sh.sobol_2d(1 << 14))
        np.testing.assert_allclose(np.linalg.norm(d, axis=-1), 1, atol=1e-14)
        self.assertTrue(np.all(d[:, 2] >= 0))
        self.assertAlmostEqual(d[:, 2].mean(), 2 / 3, delta=2e-4)  # E[cos] under pdf cos/pi
        self.assertAlmostEqual((d[:, 2] ** 2).mean(), 1 / 2, delta=2e-4)
        self.assertLess(abs(d[:, 0].mean()) + abs(d[:, 1].mean()), 1e-3)
        np.testing.assert_allclose(sh.cosine_hemisphere([0.5, 0.5]), [0, 0, 1])
        self.assertEqual(sh.cosine_hemisphere(np.zeros((4, 5, 2))).shape, (4, 5, 3))


class TestTangentFrames(unittest.TestCase):
    def test_orthonormal_including_minus_z(self):
        n = np.concatenate([random_dirs(1000, seed=1),
                            [[0, 0, -1], [0, 0, 1], [1e-9, 0, -1], [0, 1e-12, -1], [1e-5, -1e-5, -1],
                             [0, 0, -0.0 - 1e-300], [1, 0, 0], [0, -1, 0], [0, 0, 1e-30]]])
        F = sh.tangent_frames(n)
        nn = n / np.abs(n).max(axis=1)[:, None]
        nn /= np.linalg.norm(nn, axis=1)[:, None]
        np.testing.assert_allclose(np.einsum("nji,njk->nik", F, F), np.broadcast_to(np.eye(3), F.shape),
                                   rtol=0, atol=1e-12)
        np.testing.assert_allclose(F[:, :, 2], nn, atol=1e-15)
        np.testing.assert_allclose(np.linalg.det(F), 1, atol=1e-12)
        with self.assertRaises(ValueError):
            sh.tangent_frames([0, 0, 0])


class TestHemisphereDirections(unittest.TestCase):
    def test_shape_determinism_and_hemisphere(self):
        n = random_dirs(6, seed=2)
        n[0] = [0, 0, -1]
        d = sh.hemisphere_directions(n, 256, 42)
        self.assertEqual(d.shape, (6, 256, 3))
        np.testing.assert_array_equal(d, sh.hemisphere_directions(n, 256, 42))
        self.assertFalse(np.array_equal(d, sh.hemisphere_directions(n, 256, 43)))
        cos = np.einsum("vkj,vj->vk", d, n)
        self.assertTrue(np.all(cos >= -1e-12))
        np.testing.assert_allclose(cos.mean(axis=1), 2 / 3, atol=1e-2)
        # per-vertex randomization: vertices with the same normal get different directions
        d2 = sh.hemisphere_directions(np.tile([0, 0, 1.0], (2, 1)), 16, 0)
        self.assertFalse(np.allclose(d2[0], d2[1]))

    def test_qmc_beats_iid(self):
        """Cosine-weighted projection of max(n.w, 0) (i.e. of a constant under the cosine pdf)."""
        order, N, V = 3, 1024, 24
        normals = random_dirs(V, seed=3)
        exact = sh.cosine_lobe(normals, order)
        qmc = sh.hemisphere_directions(normals, N, 7)
        est_q = np.stack([np.pi / N * sh.basis(qmc[v], order).sum(0) for v in range(V)])
        rng = np.random.default_rng(7)
        F = sh.tangent_frames(normals)
        iid = np.einsum("vij,vkj->vki", F, sh.cosine_hemisphere(rng.random((V, N, 2))))
        est_i = np.stack([np.pi / N * sh.basis(iid[v], order).sum(0) for v in range(V)])
        err_q = np.sqrt(np.mean((est_q - exact) ** 2))
        err_i = np.sqrt(np.mean((est_i - exact) ** 2))
        self.assertLess(err_q * 5, err_i, f"QMC rms {err_q:.3g} vs iid {err_i:.3g}")


if __name__ == "__main__":
    unittest.main()

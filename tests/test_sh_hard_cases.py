import os, sys; sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))  # noqa: E401,E702
import sh  # noqa: E402

import unittest  # noqa: E402

import numpy as np  # noqa: E402


def random_dirs(n, seed=0):
    d = np.random.default_rng(seed).normal(size=(n, 3))
    return d / np.linalg.norm(d, axis=1)[:, None]


class TestSunsAndBadPixels(unittest.TestCase):
    def test_sun_1e5_single_pixel(self):
        H, W, order = 256, 512, 9
        img = np.full((H, W, 3), 0.2, dtype=np.float32)
        j, i = 40, 300
        img[j, i] = 1e5
        c = sh.project_equirect(img, order)
        a = float(np.float32(0.2))  # the stored ambient value
        self.assertTrue(np.isfinite(c).all())
        wpix = sh.fejer1_weights(H)[j] * 2 * np.pi / W
        centre = sh.equirect_directions(H, W)[j, i]
        sun = (1e5 - a) * wpix * sh.basis(centre, order)[0]
        ambient = np.zeros(order * order)
        ambient[0] = a * np.sqrt(4 * np.pi)
        for ch in range(3):
            with self.subTest(channel=ch):
                np.testing.assert_allclose(c[:, ch], sun + ambient, rtol=0, atol=1e-12 * 1e5 * wpix)
        flux = c[0, 0] * np.sqrt(4 * np.pi)  # integral of L
        exact_flux = a * 4 * np.pi + (1e5 - a) * wpix
        self.assertAlmostEqual(flux / exact_flux, 1.0, delta=1e-13)

    def test_nonfinite_counted(self):
        img = np.ones((16, 32, 3), dtype=np.float32)
        img[0, 0, 0] = np.nan
        img[2, 3] = [np.inf, -np.inf, np.nan]
        with self.assertRaises(ValueError) as cm:
            sh.project_equirect(img, 3)
        self.assertIn("4 non-finite", str(cm.exception))
        half = np.ones((4, 8), dtype=np.float16)
        with np.errstate(over="ignore"):
            half[1, 1] = 1e5  # float16 stores 1e5 as inf
        with self.assertRaisesRegex(ValueError, "1 non-finite"):
            sh.project_equirect(half, 2)

    def test_negative_pixels_linear(self):
        rng = np.random.default_rng(1)
        A = rng.normal(size=(12, 24, 2))  # half the pixels negative
        B = -np.abs(rng.normal(size=(12, 24, 2)))
        pa, pb = sh.project_equirect(A, 5), sh.project_equirect(B, 5)
        np.testing.assert_allclose(sh.project_equirect(2 * A - 3 * B, 5), 2 * pa - 3 * pb, atol=1e-13)
        self.assertLess(pb[0, 0], 0)


class TestDirectionsAndNormals(unittest.TestCase):
    def test_pole_directions(self):
        for d, ref in (([0, 0, 1e-300], [0, 0, 1]), ([0, 0, -5], [0, 0, -1]), ([1e-200, 0, 0], [1, 0, 0]),
                       ([1e200, 1e200, 0], [1, 1, 0])):
            with self.subTest(d=d):
                np.testing.assert_allclose(sh.basis(d, 8), sh.basis(ref, 8), atol=1e-15)
        uv = sh.direction_to_equirect_uv(np.array([[0, 0, 1.0], [0, 0, -1.0]]))
        np.testing.assert_allclose(uv[:, 1], [1, 0])
        self.assertTrue(np.isfinite(sh.tangent_frames([[0, 0, 1], [0, 0, -1]])).all())

    def test_non_unit_normals(self):
        L = np.random.default_rng(2).normal(size=(9, 3))
        L[0] += 4
        n = random_dirs(20, seed=3)
        for fn in (lambda v: sh.evaluate(sh.irradiance(L), v), lambda v: sh.cosine_lobe(v, 3),
                   lambda v: sh.rh_irradiance(sh.convert_phase(L), v), sh.tangent_frames):
            np.testing.assert_allclose(fn(0.707 * n), fn(n), atol=1e-14)
        # ... and the values at unit normals are the irradiance: int L(w) max(n.w, 0) dw by quadrature over
        # 2^18 Fibonacci points (so a function ignoring its normals would fail here, not above).
        w = sh.fibonacci_sphere(1 << 18)
        radiance = sh.basis(w, 3) @ L
        E = np.maximum(n @ w.T, 0.0) @ radiance * (4 * np.pi / len(w))
        np.testing.assert_allclose(sh.evaluate(sh.irradiance(L), n), E, rtol=0, atol=1e-5 * np.abs(E).max())

    def test_zero_normals_raise(self):
        n = random_dirs(5)
        n[2] = 0
        for fn in (lambda v: sh.cosine_lobe(v, 3), sh.tangent_frames, lambda v: sh.evaluate(np.ones(4), v),
                   lambda v: sh.hemisphere_directions(v, 4, 0), lambda v: sh.rh_irradiance(np.ones(9), v)):
            with self.assertRaisesRegex(ValueError, "zero"):
                fn(n)


class TestOrdersAndTinyMaps(unittest.TestCase):
    def test_order1(self):
        img = np.full((4, 8, 3), 2.0)
        c = sh.project_equirect(img, 1)
        np.testing.assert_allclose(c, [[2 * np.sqrt(4 * np.pi)] * 3], rtol=1e-14)
        np.testing.assert_allclose(sh.rotation(sh.random_rotation(0), 1), [[1.0]])
        np.testing.assert_allclose(sh.evaluate(sh.irradiance(c), [0, 0, 1]), [[2 * np.pi] * 3], rtol=1e-14)
        np.testing.assert_allclose(sh.basis([1, 2, 3], 1), [[0.5 / np.sqrt(np.pi)]])

    def test_high_orders(self):
        img = np.random.default_rng(4).random((64, 128)) + 1
        c = sh.project_equirect(img, sh.MAX_ORDER)
        self.assertTrue(np.isfinite(c).all())
        self.assertEqual(c.shape, (sh.MAX_ORDER ** 2,))
        with self.assertRaisesRegex(ValueError, "MAX_ORDER"):
            sh.project_equirect(img, sh.MAX_ORDER + 1)
        with self.assertRaisesRegex(ValueError, "MAX_ORDER"):
            sh.rotation(np.eye(3), sh.MAX_ORDER + 1)
        E = sh.irradiance(c)
        self.assertTrue(np.isfinite(E).all())

    def test_tiny_maps(self):
        for shape in ((1, 2), (2, 1), (2, 4), (1, 1, 3), (2, 4, 4)):
            for order in (1, 3, 6):
                with self.subTest(shape=shape, order=order):
                    c = sh.project_equirect(np.ones(shape, dtype=np.float32), order)
                    self.assertTrue(np.isfinite(c).all())
                    np.testing.assert_allclose(c[0], np.sqrt(4 * np.pi), rtol=1e-14)
        # a 2x4 map resolves order 1 exactly, l=1 direction roughly
        img = np.zeros((2, 4))
        img[0] = 1  # top half bright
        c = sh.project_equirect(img, 2)
        self.assertGreater(c[2], 0)
        self.assertLess(np.abs(c[[1, 3]]).max(), 1e-15)


# The windows of order 5 (strength 0.1), written out from their definitions (sh.window's docstring), l = 0..4:
# sloan 1 / (1 + 0.1 l^2 (l+1)^2) = 1, 1/1.4, 1/4.6, 1/15.4, 1/41; hann (1 + cos(pi l / 5)) / 2;
# lanczos sin(pi l / 5) / (pi l / 5); gaussian exp(-0.1 l (l+1)) = exp(0, -0.2, -0.6, -1.2, -2).
WINDOWS_ORDER5 = {
    "sloan": [1.0, 1 / 1.4, 1 / 4.6, 1 / 15.4, 1 / 41],
    "hann": [1.0, 0.9045084971874737, 0.6545084971874737, 0.3454915028125263, 0.0954915028125263],
    "lanczos": [1.0, 0.9354892837886393, 0.7568267286406570, 0.5045511524271047, 0.2338723209471598],
    "gaussian": [1.0, 0.8187307530779818, 0.5488116360940264, 0.3011942119122021, 0.1353352832366127],
}


class TestDering(unittest.TestCase):
    def sun_irradiance(self, d, order=3):
        return sh.irradiance(sh.basis(d, order)[0])

    def test_sun_ringing_and_fix(self):
        d = np.array([0.3, 0.2, 0.93])
        d /= np.linalg.norm(d)
        E = self.sun_irradiance(d)
        check = sh.fibonacci_sphere(sh.windowing.default_check_count(3))
        dense = random_dirs(50000, seed=5)
        self.assertAlmostEqual(sh.evaluate(E, dense).min(), -19 / 480, delta=2e-4)  # rings negative
        Ed, lam = sh.dering(E, return_lambda=True)
        self.assertGreater(lam, 0)
        self.assertGreaterEqual(sh.evaluate(Ed, check).min(), -1e-12)
        self.assertGreater(sh.evaluate(Ed, dense).min(), -1e-4)  # between check points
        self.assertEqual(Ed[0], E[0])  # band 0 (flux) untouched
        # minimal: 1% less window strength goes negative again
        h = sh.window(3, "sloan", lam * 0.99)
        self.assertLess(sh.evaluate(sh.apply_window(E, h), check).min(), 0)
        # windows commute with the cosine convolution
        Ld, lamL = sh.dering(sh.basis(d, 3)[0] * sh.per_coefficient(sh.cosine_convolution_weights(3)),
                             return_lambda=True)
        np.testing.assert_allclose(Ld, Ed, atol=1e-15)

    def test_nonnegative_unchanged_and_per_channel(self):
        L = np.zeros((16, 2))
        L[0] = np.sqrt(4 * np.pi)
        L[2] = 0.3  # 1 + small z term: positive
        sun = self.sun_irradiance([0, 0, 1], 4)
        L[:, 1] = sun
        out, lam = sh.dering(L, return_lambda=True)
        np.testing.assert_array_equal(out[:, 0], L[:, 0])
        self.assertEqual(lam[0], 0)
        self.assertGreater(lam[1], 0)
        self.assertGreaterEqual(sh.evaluate(out[:, 1], sh.fibonacci_sphere(2048)).min(), -1e-12)
        np.testing.assert_array_equal(sh.dering(L[:, 0]), L[:, 0])

    def test_order9_and_negative_mean(self):
        E = self.sun_irradiance(random_dirs(1, 6)[0], 9)
        L = sh.basis(random_dirs(1, 7)[0], 9)[0]  # raw delta at order 9 rings strongly
        for c in (E, L):
            out = sh.dering(c)
            self.assertGreaterEqual(sh.evaluate(out, sh.fibonacci_sphere(sh.windowing.default_check_count(9))).min(),
                                    -1e-12 * abs(c[0]))
        neg = -sh.clamped_cosine_coeffs(3)
        with self.assertRaisesRegex(ValueError, "mean"):
            sh.dering(neg)

    def test_window_kinds(self):
        for kind in ("sloan", "hann", "lanczos", "gaussian"):
            with self.subTest(kind=kind):
                w = sh.window(5, kind, 0.1)
                self.assertEqual(w[0], 1.0)
                self.assertTrue(np.all(np.diff(w) <= 0))
                np.testing.assert_allclose(w, WINDOWS_ORDER5[kind], rtol=1e-12)
        with self.assertRaises(ValueError):
            sh.window(5, "box")


if __name__ == "__main__":
    unittest.main()

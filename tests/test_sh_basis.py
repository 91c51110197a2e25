import os, sys; sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))  # noqa: E401,E702
import sh  # noqa: E402

import unittest  # noqa: E402

import numpy as np  # noqa: E402

try:
    import scipy.special as _sps
    HAVE_SCIPY = hasattr(_sps, "sph_harm_y") or hasattr(_sps, "sph_harm")
except ImportError:  # pragma: no cover
    HAVE_SCIPY = False


def random_dirs(n, seed=0):
    d = np.random.default_rng(seed).normal(size=(n, 3))
    return d / np.linalg.norm(d, axis=1)[:, None]


def scipy_real_sh(order, dirs):
    """Independent oracle: y_l^m = sqrt2 Re Y_l^m, y_l^-m = sqrt2 Im Y_l^m (CS phase in Y)."""
    theta = np.arctan2(np.hypot(dirs[:, 0], dirs[:, 1]), dirs[:, 2])  # accurate near the poles
    phi = np.arctan2(dirs[:, 1], dirs[:, 0])
    out = np.empty((len(dirs), order * order))
    for l in range(order):
        for m in range(0, l + 1):
            if hasattr(_sps, "sph_harm_y"):
                Y = _sps.sph_harm_y(l, m, theta, phi)
            else:  # older scipy: sph_harm(m, l, azimuth, polar)
                Y = _sps.sph_harm(m, l, phi, theta)
            if m == 0:
                out[:, l * l + l] = Y.real
            else:
                out[:, l * l + l + m] = np.sqrt(2) * Y.real
                out[:, l * l + l - m] = np.sqrt(2) * Y.imag
    return out


def sphere_quadrature(order):
    """Gauss-Legendre (cos theta) x uniform phi, exact for polynomials of degree <= 2(order-1)+1."""
    x, w = np.polynomial.legendre.leggauss(order + 1)
    nphi = 2 * order + 1
    phi = 2 * np.pi * (np.arange(nphi) + 0.25) / nphi
    st = np.sqrt(1 - x * x)
    d = np.stack([np.outer(st, np.cos(phi)), np.outer(st, np.sin(phi)), np.outer(x, np.ones(nphi))], -1)
    return d.reshape(-1, 3), np.repeat(w * 2 * np.pi / nphi, nphi)


class TestExplicitConstants(unittest.TestCase):
    def test_order3_constants_and_signs(self):
        d = random_dirs(200, seed=1)
        x, y, z = d.T
        B = sh.basis(d, 3)
        expect6 = [0.282095 * np.ones_like(x), -0.488603 * y, 0.488603 * z, -0.488603 * x,
                   1.092548 * x * y, -1.092548 * y * z, 0.315392 * (3 * z * z - 1),
                   -1.092548 * x * z, 0.546274 * (x * x - y * y)]
        exact = [0.5 / np.sqrt(np.pi) * np.ones_like(x), -np.sqrt(3 / (4 * np.pi)) * y,
                 np.sqrt(3 / (4 * np.pi)) * z, -np.sqrt(3 / (4 * np.pi)) * x,
                 0.5 * np.sqrt(15 / np.pi) * x * y, -0.5 * np.sqrt(15 / np.pi) * y * z,
                 0.25 * np.sqrt(5 / np.pi) * (3 * z * z - 1), -0.5 * np.sqrt(15 / np.pi) * x * z,
                 0.25 * np.sqrt(15 / np.pi) * (x * x - y * y)]
        for i in range(9):
            with self.subTest(i=i):
                np.testing.assert_allclose(B[:, i], exact[i], rtol=0, atol=1e-15)
                np.testing.assert_allclose(B[:, i], expect6[i], rtol=0, atol=2e-6)

    def test_axis_values(self):
        c = 0.4886025119029199
        np.testing.assert_allclose(sh.basis([1, 0, 0], 2)[0], [0.5 / np.sqrt(np.pi), 0, 0, -c], atol=1e-16)
        np.testing.assert_allclose(sh.basis([0, 1, 0], 2)[0], [0.5 / np.sqrt(np.pi), -c, 0, 0], atol=1e-16)
        np.testing.assert_allclose(sh.basis([0, 0, 1], 2)[0], [0.5 / np.sqrt(np.pi), 0, c, 0], atol=1e-16)


@unittest.skipUnless(HAVE_SCIPY, "scipy not available (test-only oracle)")
class TestAgainstScipy(unittest.TestCase):
    def test_up_to_l40(self):
        d = np.concatenate([random_dirs(300, seed=2),
                            [[0, 0, 1], [0, 0, -1], [1, 0, 0], [0, -1, 0],
                             [1e-7, 0, 1], [0, 1e-9, -1], [-1, -1e-12, 0]]])
        d = d / np.linalg.norm(d, axis=1)[:, None]
        order = 41
        B = sh.basis(d, order)
        ref = scipy_real_sh(order, d)
        for l in (0, 1, 2, 5, 10, 20, 30, 40):
            s = slice(l * l, (l + 1) ** 2)
            with self.subTest(l=l):
                np.testing.assert_allclose(B[:, s], ref[:, s], rtol=0, atol=1e-12)
        self.assertLess(np.abs(B - ref).max(), 1e-12)


class TestOrthonormality(unittest.TestCase):
    def test_exact_quadrature_up_to_order16(self):
        for order in (1, 2, 3, 5, 9, 16):
            with self.subTest(order=order):
                d, w = sphere_quadrature(order)
                B = sh.basis(d, order)
                G = B.T @ (B * w[:, None])
                np.testing.assert_allclose(G, np.eye(order * order), rtol=0, atol=1e-12)


# Golden values of the real SH basis above l = 2, computed once with scipy 1.17.1 (`scipy_real_sh` above:
# y_l^m = sqrt2 Re Y_l^m, y_l^-m = sqrt2 Im Y_l^m with scipy.special.sph_harm_y, which carries the Condon-Shortley
# phase), so that basis signs and normalization above l = 2 are checked where scipy is missing (a Blender binary).
# Direction 0 is (2, -3, 6) / 7, direction 1 is (-6, 3, -2) / 7; each row is m = -l..l.
GOLDEN_DIRS = np.array([[2.0, -3.0, 6.0], [-6.0, 3.0, -2.0]]) / 7.0
GOLDEN = {
    (0, 3): [1.548219332169038e-02, -3.033877898981341e-01, 5.236705515729887e-01, 2.154195739149934e-01,
             -3.491137010486592e-01, -1.264115791242225e-01, 7.913121031086184e-02],
    (0, 4): [3.127875395830951e-02, 3.981135425577525e-02, -4.799836649032523e-01, 5.266547135873708e-01,
             -1.572904633433098e-02, -3.511031423915807e-01, -1.999931937096883e-01, 2.034802550850733e-01,
             -3.101809767532364e-02],
    (0, 5): [-2.331529052975438e-02, 8.891990639104838e-02, 7.204526632368932e-02, -6.057875963160197e-01,
             3.978610942822682e-01, -2.428631019378470e-01, -2.652407295215122e-01, -2.524114984650080e-01,
             3.682313612099673e-01, -8.817890717112306e-02, -4.764598734723655e-03],
    (1, 6): [-1.862643401825404e-01, 4.008300404306873e-01, 4.168646427154664e-02, -4.790621270698610e-01,
             8.442430541772494e-02, 1.976819144151054e-01, 1.015813687928660e-01, -3.953638288302106e-01,
             -6.331822906329368e-02, 8.710220492179223e-02, 1.215855207920113e-02, 3.715010130821004e-01,
             -4.952938136672138e-01],
    (1, 7): [5.446027952991934e-02, 2.061139107197977e-01, -1.883310007172661e-02, -4.654684895776308e-01,
             1.943836631058904e-01, 3.238880001479321e-01, -1.144045192776385e-01, 2.667070297109527e-01,
             2.288090385552770e-01, -2.429160001109489e-01, -3.534248420107070e-02, -1.357616427934759e-01,
             -1.745506835916125e-02, 5.480756262321939e-01, -5.220675072178375e-01],
    (1, 8): [2.787461191893312e-01, -6.415585282929165e-02, -3.258155205103937e-02, -3.458132644339122e-01,
             2.670029812718064e-01, 3.476036815228499e-01, -2.743835118700766e-01, -1.315575367176975e-01,
             -2.537484585815473e-01, 2.631150734353948e-01, 2.057876339025574e-01, -6.320066936779040e-02,
             7.787586953761036e-02, -3.205098548411868e-01, -8.663730886299174e-02, 6.150112788463014e-01,
             -4.372000143237414e-01],
}


class TestGoldenValues(unittest.TestCase):
    def test_bands_3_to_8_against_scipy_values(self):
        """Runs without scipy: a wrong sign (m < 0, odd m, the phase) or normalization above l = 2 fails here."""
        B = sh.basis(GOLDEN_DIRS, 9)
        for (k, l), ref in GOLDEN.items():
            with self.subTest(direction=k, l=l):
                np.testing.assert_allclose(B[k, l * l:(l + 1) ** 2], ref, rtol=0, atol=1e-14)

    @unittest.skipUnless(HAVE_SCIPY, "scipy not available (test-only oracle)")
    def test_golden_values_are_scipy(self):
        ref = scipy_real_sh(9, GOLDEN_DIRS)
        for (k, l), vals in GOLDEN.items():
            np.testing.assert_allclose(vals, ref[k, l * l:(l + 1) ** 2], rtol=0, atol=1e-14)


class TestPolesAndHighOrder(unittest.TestCase):
    def test_pole_values_exact(self):
        order = 30
        for sgn in (1.0, -1.0):
            with self.subTest(pole=sgn):
                B = sh.basis([0, 0, sgn], order)[0]
                for l in range(order):
                    row = B[l * l:(l + 1) ** 2]
                    ref = np.sqrt((2 * l + 1) / (4 * np.pi)) * sgn ** l
                    self.assertAlmostEqual(row[l], ref, delta=1e-13 * max(1, abs(ref)))
                    others = np.delete(row, l)
                    self.assertTrue(np.all(others == 0.0), f"l={l}: non-zero m != 0 at the pole")

    def test_order65_addition_theorem(self):
        order = 65
        d = np.concatenate([random_dirs(50, seed=3), [[0, 0, 1], [0, 0, -1], [1e-8, 0, 1], [1, 0, 0]]])
        B = sh.basis(d, order)
        self.assertTrue(np.isfinite(B).all())
        for l in (0, 1, 20, 40, 63, 64):
            with self.subTest(l=l):
                s = (B[:, l * l:(l + 1) ** 2] ** 2).sum(axis=1)
                np.testing.assert_allclose(s, (2 * l + 1) / (4 * np.pi), rtol=1e-11)
        # no silent zeros: the highest band is genuinely non-zero at generic directions
        top = B[:50, 64 * 64:]
        self.assertTrue(np.all(np.abs(top).max(axis=1) > 0.1))

    def test_max_order_finite(self):
        d = np.concatenate([random_dirs(4, seed=4), [[0, 0, 1], [0, 0, -1], [1e-3, 0, 1]]])
        B = sh.basis(d, sh.MAX_ORDER)
        self.assertTrue(np.isfinite(B).all())
        l = sh.MAX_ORDER - 1
        s = (B[:, l * l:] ** 2).sum(axis=1)
        np.testing.assert_allclose(s, (2 * l + 1) / (4 * np.pi), rtol=1e-10)

    def test_max_order_at_least_64(self):
        self.assertGreaterEqual(sh.MAX_ORDER, 65)


class TestValidation(unittest.TestCase):
    def test_bad_orders(self):
        for order in (0, -1, sh.MAX_ORDER + 1, 2.5, True):
            with self.subTest(order=order):
                with self.assertRaises(ValueError) as cm:
                    sh.basis([0, 0, 1], order)
                if order == sh.MAX_ORDER + 1:
                    self.assertIn(str(sh.MAX_ORDER), str(cm.exception))

    def test_zero_and_nonfinite_dirs(self):
        d = random_dirs(10)
        d[3] = 0
        d[5, 1] = np.nan
        d[7, 2] = np.inf
        with self.assertRaises(ValueError) as cm:
            sh.basis(d, 3)
        msg = str(cm.exception)
        self.assertIn("3 of 10", msg)
        self.assertIn("2 non-finite", msg)
        self.assertIn("1 zero", msg)

    def test_shapes(self):
        self.assertEqual(sh.basis([0.3, 0.1, 2.0], 4).shape, (1, 16))
        self.assertEqual(sh.basis(np.zeros((0, 3)), 4).shape, (0, 16))
        for bad in (np.ones((5, 2)), np.ones((2, 3, 3)), np.ones(4)):
            with self.subTest(shape=bad.shape):
                with self.assertRaises(ValueError):
                    sh.basis(bad, 3)

    def test_non_unit_normalized(self):
        d = random_dirs(20, seed=5)
        scales = np.array([1e-200, 1e-5, 0.707, 3.0, 1e150])[np.arange(20) % 5]
        np.testing.assert_allclose(sh.basis(d * scales[:, None], 6), sh.basis(d, 6), rtol=0, atol=1e-14)


class TestEvaluateAndSamples(unittest.TestCase):
    def test_evaluate_shapes_and_values(self):
        rng = np.random.default_rng(6)
        c = rng.normal(size=16)
        c3 = rng.normal(size=(16, 3))
        d = random_dirs(7000, seed=7)  # > one chunk
        B = sh.basis(d, 4)
        np.testing.assert_allclose(sh.evaluate(c, d), B @ c, atol=1e-13)
        np.testing.assert_allclose(sh.evaluate(c3, d), B @ c3, atol=1e-13)
        self.assertEqual(sh.evaluate(c, [0, 0, 1]).shape, (1,))
        with self.assertRaises(ValueError):
            sh.evaluate(np.ones(15), d)
        with self.assertRaises(ValueError):
            sh.evaluate(np.array([1.0, np.nan, 0, 0]), d)

    def test_project_samples_quadrature_is_exact(self):
        order = 6
        rng = np.random.default_rng(8)
        c = rng.normal(size=(order * order, 2))
        d, w = sphere_quadrature(order)
        vals = sh.evaluate(c, d)
        np.testing.assert_allclose(sh.project_samples(d, vals, w, order), c, atol=1e-12)
        np.testing.assert_allclose(sh.project_samples(d, vals[:, 0], w, order), c[:, 0], atol=1e-12)

    def test_project_samples_validation(self):
        d = random_dirs(10)
        with self.assertRaises(ValueError):
            sh.project_samples(d, np.ones(9), 1.0, 3)
        with self.assertRaises(ValueError):
            sh.project_samples(d, np.ones(10), np.ones(3), 3)
        v = np.ones(10)
        v[2] = np.nan
        with self.assertRaisesRegex(ValueError, "1 non-finite"):
            sh.project_samples(d, v, 1.0, 3)


class TestRowSums(unittest.TestCase):
    """sh.row_sums (the shadowed bake's sum of the basis over occluded rays) against an explicit per-row loop."""

    def _case(self, V=37, K=64, seed=11):
        rng = np.random.default_rng(seed)
        d = random_dirs(V * K, seed=seed).reshape(V, K, 3)
        mask = rng.random((V, K)) < 0.6
        mask[0] = False                     # a row with no masked entry
        mask[1] = True                      # a row with all of them
        return d, mask

    def _loop(self, d, mask, order):
        return np.array([sh.basis(d[v][mask[v]], order).sum(axis=0) if mask[v].any() else np.zeros(order * order)
                         for v in range(len(d))])

    def test_every_order_float64(self):
        d, mask = self._case()
        for order in (1, 2, 3, 4, 6):
            got = sh.row_sums(d[..., 0], d[..., 1], d[..., 2], mask, order)
            self.assertEqual(got.shape, (len(d), order * order))
            np.testing.assert_allclose(got, self._loop(d, mask, order), atol=1e-12, err_msg=f"order {order}")
            np.testing.assert_array_equal(got[0], 0.0)

    def test_float32_components(self):
        d, mask = self._case(V=300, K=256, seed=12)
        d32 = d.astype(np.float32)
        for order in (3, 5):
            got = sh.row_sums(d32[..., 0], d32[..., 1], d32[..., 2], mask, order)
            ref = self._loop(d32.astype(np.float64), mask, order)
            # float32 moments: ~1e-7 relative to a sum of up to 256 values of size <= 1
            np.testing.assert_allclose(got, ref, rtol=0, atol=256 * 2e-7)
            self.assertGreater(np.abs(ref).max(), 10.0)

    def test_empty(self):
        z = np.zeros((0, 4))
        self.assertEqual(sh.row_sums(z, z, z, z.astype(bool), 3).shape, (0, 9))
        z = np.zeros((5, 0))
        np.testing.assert_array_equal(sh.row_sums(z, z, z, z.astype(bool), 2), np.zeros((5, 4)))


if __name__ == "__main__":
    unittest.main()

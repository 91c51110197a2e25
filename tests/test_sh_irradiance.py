import os, sys; sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))  # noqa: E401,E702
import sh  # noqa: E402

import unittest  # noqa: E402

import numpy as np  # noqa: E402
from numpy.polynomial import legendre as npleg  # noqa: E402


def random_dirs(n, seed=0):
    d = np.random.default_rng(seed).normal(size=(n, 3))
    return d / np.linalg.norm(d, axis=1)[:, None]


def legendre_P(l, t):
    return npleg.legval(t, [0] * l + [1])


def hemisphere_quadrature(normal, order):
    """Exact for polynomials of degree <= 2*order on the hemisphere about `normal`."""
    x, w = np.polynomial.legendre.leggauss(order + 2)
    t, wt = 0.5 * (x + 1), 0.5 * w  # cos theta in [0, 1]
    nphi = 2 * order + 3
    phi = 2 * np.pi * np.arange(nphi) / nphi
    st = np.sqrt(1 - t * t)
    local = np.stack([np.outer(st, np.cos(phi)), np.outer(st, np.sin(phi)), np.outer(t, np.ones(nphi))], -1)
    F = sh.tangent_frames(normal)[0]
    return local.reshape(-1, 3) @ F.T, np.repeat(wt * 2 * np.pi / nphi, nphi), np.repeat(t, nphi)


class TestCosineWeights(unittest.TestCase):
    def test_known_values(self):
        A = sh.cosine_convolution_weights(9)
        ref = [np.pi, 2 * np.pi / 3, np.pi / 4, 0, -np.pi / 24, 0, np.pi / 64, 0, -np.pi / 128]
        np.testing.assert_allclose(A, ref, atol=1e-15)

    def test_against_legendre_integral(self):
        # A_l = 2 pi int_0^1 P_l(t) t dt, integrated exactly by Gauss-Legendre on [0, 1]
        order = 30
        x, w = np.polynomial.legendre.leggauss(40)
        t, wt = 0.5 * (x + 1), 0.5 * w
        ref = [2 * np.pi * np.sum(wt * legendre_P(l, t) * t) for l in range(order)]
        np.testing.assert_allclose(sh.cosine_convolution_weights(order), ref, atol=1e-13)

    def test_clamped_cosine_coeffs(self):
        k = sh.clamped_cosine_coeffs(4)
        np.testing.assert_allclose(k[[0, 2, 6, 12]], [0.886227, 1.023327, 0.495416, 0], atol=1e-6)
        self.assertTrue(np.all(np.delete(k, [0, 2, 6, 12]) == 0))
        # equals the projection of max(z, 0) (exact hemisphere quadrature)
        order = 8
        d, w, t = hemisphere_quadrature([0, 0, 1], order)
        ref = sh.project_samples(d, t, w, order)
        np.testing.assert_allclose(sh.clamped_cosine_coeffs(order), ref, atol=1e-13)

    def test_cosine_lobe(self):
        order = 7
        for i, n in enumerate(random_dirs(4, seed=1)):
            with self.subTest(normal=i):
                d, w, t = hemisphere_quadrature(n, order)
                ref = sh.project_samples(d, t, w, order)  # projection of max(n.w, 0)
                np.testing.assert_allclose(sh.cosine_lobe(n, order)[0], ref, atol=1e-13)
                # = the +Z lobe rotated to n
                F = sh.tangent_frames(n)[0]
                np.testing.assert_allclose(sh.rotation(F, order) @ sh.clamped_cosine_coeffs(order), ref, atol=1e-12)


class TestIrradiance(unittest.TestCase):
    def test_constant_radiance(self):
        n = random_dirs(100, seed=2)
        for order in (1, 2, 3, 8):
            with self.subTest(order=order):
                L = np.zeros((order * order, 3))
                L[0] = np.sqrt(4 * np.pi)  # L = 1 everywhere
                E = sh.evaluate(sh.irradiance(L), n)
                np.testing.assert_allclose(E, np.pi, rtol=1e-14)
                np.testing.assert_allclose(sh.cosine_lobe(n, order) @ L[:, 0], np.pi, rtol=1e-14)

    def test_matches_brute_force_for_band_limited_radiance(self):
        rng = np.random.default_rng(3)
        order = 6
        L = rng.normal(size=order * order)
        for i, n in enumerate(random_dirs(5, seed=4)):
            with self.subTest(normal=i):
                d, w, t = hemisphere_quadrature(n, order + 1)
                ref = np.sum(w * t * sh.evaluate(L, d))
                self.assertAlmostEqual(float(sh.evaluate(sh.irradiance(L), n)[0]), ref, delta=1e-12)

    def test_directional_light(self):
        sun = np.array([0.2, -0.4, 0.9])
        sun /= np.linalg.norm(sun)
        n = random_dirs(300, seed=5)
        t = n @ sun
        for order in (2, 3, 5, 12):
            with self.subTest(order=order):
                L = sh.basis(sun, order)[0]  # coefficients of a unit-flux delta light
                E = sh.evaluate(sh.irradiance(L), n)
                A = sh.cosine_convolution_weights(order)
                ref = sum(A[l] * (2 * l + 1) / (4 * np.pi) * legendre_P(l, t) for l in range(order))
                np.testing.assert_allclose(E, ref, atol=1e-13)
        # converges towards max(cos, 0) at high order
        err = [np.abs(sh.evaluate(sh.irradiance(sh.basis(sun, o)[0]), n) - np.maximum(t, 0)).max()
               for o in (3, 9, 33)]
        self.assertLess(err[2], err[1])
        self.assertLess(err[1], err[0])
        self.assertLess(err[2], 0.01)

    def test_multichannel_and_validation(self):
        L = np.random.default_rng(6).normal(size=(16, 3))
        E = sh.irradiance(L)
        np.testing.assert_allclose(E[:, 1], sh.irradiance(L[:, 1]))
        with self.assertRaises(ValueError):
            sh.irradiance(np.ones(10))


class TestPhaseConventionAndRH(unittest.TestCase):
    def test_convert_phase(self):
        c = np.arange(1, 17, dtype=float)
        p = sh.convert_phase(c)
        m = np.concatenate([np.arange(-l, l + 1) for l in range(4)])
        np.testing.assert_array_equal(p, np.where(m % 2 != 0, -c, c))
        np.testing.assert_array_equal(sh.convert_phase(p), c)
        T = np.tile(c, (5, 1))
        np.testing.assert_array_equal(sh.convert_phase(T, axis=-1)[2], p)

    def test_no_phase_basis_matches_rh(self):
        v = random_dirs(20, seed=7)
        x, y, z = v.T
        B = sh.convert_phase(sh.basis(v, 3), axis=-1)  # RH / no-phase basis
        np.testing.assert_allclose(B[:, 1], 0.488603 * y, atol=1e-6)
        np.testing.assert_allclose(B[:, 3], 0.488603 * x, atol=1e-6)
        np.testing.assert_allclose(B[:, 5], 1.092548 * y * z, atol=1e-6)
        np.testing.assert_allclose(B[:, 7], 1.092548 * x * z, atol=1e-6)

    def test_rh_quadratic_form(self):
        # sky: ambient + strong sun with x, y and z components (odd-m content matters)
        sun = np.array([0.6, 0.5, 0.62])
        sun /= np.linalg.norm(sun)
        L = 3.0 * sh.basis(sun, 3)[0]
        L[0] += 0.5
        L3 = np.stack([L, 0.5 * L, np.roll(L, 0)], -1)
        n = random_dirs(500, seed=8)
        ours = sh.evaluate(sh.irradiance(L3), n)
        rh = sh.rh_irradiance(sh.convert_phase(L3), n)
        scale = np.abs(ours).max()
        self.assertLess(np.abs(rh - ours).max() / scale, 2e-6)
        wrong = sh.rh_irradiance(L3, n)  # forgetting the phase conversion
        self.assertGreater(np.abs(wrong - ours).max() / scale, 0.3)
        with self.assertRaises(ValueError):
            sh.rh_irradiance(np.ones(16), n)


if __name__ == "__main__":
    unittest.main()

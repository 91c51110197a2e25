"""Glossy relighting: the GGX lobe math (sh.ggx) against brute-force quadrature, and the Principled PRT material
against Cycles renders of the real material."""

import os, sys; sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))  # noqa: E401,E702
import sh  # noqa: E402
from sh import ggx  # noqa: E402

import unittest  # noqa: E402

import numpy as np  # noqa: E402

HDRI = os.path.join(os.path.dirname(os.path.abspath(__file__)), "data", "hdri")


def sphere_points(n):
    return sh.fibonacci_sphere(n), np.full(n, 4.0 * np.pi / n)


def view(mu):
    return np.array([np.sqrt(1.0 - mu * mu), 0.0, mu])


class TestLobe(unittest.TestCase):
    N = np.array([0.0, 0.0, 1.0])

    def test_band_factors_against_projection_of_the_brdf(self):
        """g_l from the xi quadrature equal the SH projection of f cos sampled on 400k sphere points."""
        l, w = sphere_points(400000)
        for r in (0.3, 0.5, 1.0):
            f = ggx.brdf_cos(np.broadcast_to(self.N, l.shape), l, self.N, r)
            c = sh.project_samples(l, f, w, 6)
            ref = np.array([c[k * (k + 1)] / np.sqrt((2 * k + 1) / (4 * np.pi)) for k in range(6)])
            np.testing.assert_allclose(ggx.lobe_band_factors(r, 6), ref / ref[0], atol=2e-4)

    def test_single_scatter_albedo_at_roughness_one_is_one_minus_ln2(self):
        """alpha = 1, view along n: D = 1/pi and int G2 / (4 pi) dw = 1 - ln 2 exactly."""
        fit = ggx.env_brdf(1.0)
        self.assertAlmostEqual(float(fit.albedo(1.0, 1.0, multiscatter=False)), 1.0 - np.log(2.0), delta=3e-4)

    def test_albedo_against_brute_force(self):
        """Split-sum A, B (Schlick and exact dielectric) against direct sums of f cos over 400k directions."""
        l, w = sphere_points(400000)
        for r, shape, f0 in ((0.4, 1.5, 0.04), (0.5, "schlick", 0.9), (0.8, "schlick", 0.3)):
            for mu in (0.15, 0.5, 0.95):
                v = view(mu)
                ref = (ggx.brdf_cos(np.broadcast_to(v, l.shape), l, self.N, r, f0, shape) * w).sum()
                got = float(ggx.env_brdf(r, shape).albedo(mu, f0, multiscatter=False))
                self.assertAlmostEqual(got, ref, delta=2e-3 * ref + 2e-5, msg=f"r={r} shape={shape} mu={mu}")

    def test_multiscatter_white_furnace(self):
        """With F = 1 the energy-preserving lobe reflects everything: albedo 1 at every roughness and view."""
        for r in (0.2, 0.5, 1.0):
            for mu in (0.1, 0.5, 1.0):
                self.assertAlmostEqual(float(ggx.env_brdf(r).albedo(mu, 1.0)), 1.0, delta=1e-3)

    def test_dielectric_fresnel(self):
        self.assertAlmostEqual(float(ggx.fresnel_dielectric(1.0, 1.5)), 0.04, places=12)
        self.assertAlmostEqual(float(ggx.fresnel_dielectric(0.0, 1.5)), 1.0, places=12)
        np.testing.assert_allclose(ggx.fresnel_shape([1.0, 0.0], 1.5), [0.0, 1.0], atol=1e-12)
        f0, eta = ggx.principled_f0(1.5, 0.25)
        self.assertAlmostEqual(f0, 0.02, places=12)
        self.assertAlmostEqual(float(ggx.f0_from_ior(eta)), 0.02, places=9)

    def test_polynomials_fit_the_tables(self):
        fit = ggx.env_brdf(0.5, 1.5)
        p = fit.polynomials()
        ok = fit.mu >= 0.05
        for k in ("A", "B", "M"):
            got = np.polynomial.polynomial.polyval(fit.mu[ok], p[k])
            self.assertLess(np.abs(got - getattr(fit, k)[ok]).max(), 3e-3, k)

    def test_prefiltered_radiance_equals_direct_convolution(self):
        """P(R) from band factors = the lobe about R integrated against a band-limited environment (order 6)."""
        rng = np.random.default_rng(3)
        L = rng.normal(size=36)
        l, w = sphere_points(200000)
        env = sh.basis(l, 6) @ L
        g = ggx.lobe_band_factors(0.6, 6)
        bands = np.repeat(np.arange(6), 2 * np.arange(6) + 1)
        for R in (np.array([0.0, 0.0, 1.0]), np.array([0.6, -0.48, 0.64])):
            frame = sh.tangent_frames(R[None])[0]            # columns: t, b, n
            local = l @ frame
            lobe = ggx.brdf_cos(np.broadcast_to(self.N, l.shape), local, self.N, 0.6)
            ref = (lobe * env * w).sum() / (lobe * w).sum()
            got = sh.basis(R[None], 6)[0] @ (g[bands] * L)
            self.assertAlmostEqual(got, ref, delta=2e-3 * np.abs(L).max())

    def test_truncation_error_is_parseval(self):
        """Predicted order-n error equals the RMS difference of truncated and full prefiltered radiance."""
        img = sh.read_exr(os.path.join(HDRI, "courtyard.exr"))[..., :3]
        c = sh.project_equirect(img, 12)
        lum = c @ np.array([0.2126, 0.7152, 0.0722])
        d = sh.fibonacci_sphere(20000)
        B = sh.basis(d, 12)
        bands = np.repeat(np.arange(12), 2 * np.arange(12) + 1)
        for r in (0.4, 0.7):
            full = B @ (ggx.lobe_band_factors(r, 12)[bands] * lum)
            for n in (3, 6):
                cut = B[:, :n * n] @ (ggx.lobe_band_factors(r, 12)[bands][:n * n] * lum[:n * n])
                meas = np.sqrt(np.mean((cut - full) ** 2) / np.mean(full ** 2))
                pred = ggx.truncation_error(c, r, [n])[0]
                self.assertAlmostEqual(pred, meas, delta=0.03 * meas + 1e-4)
        self.assertLess(ggx.min_roughness(c, 8, 0.02), ggx.min_roughness(c, 4, 0.02))

    def test_basis_program_equals_sh_basis(self):
        d = sh.fibonacci_sphere(300)
        for order in (1, 2, 3, 8):
            ops, out = ggx.basis_program(order)
            np.testing.assert_allclose(ggx.run_program(ops, out, d), sh.basis(d, order), atol=1e-12)

    def test_bad_roughness(self):
        for bad in (0.0, -1.0, 1.5, float("nan")):
            with self.assertRaises(ValueError):
                ggx.lobe_band_factors(bad, 4)


if __name__ == "__main__":
    unittest.main()

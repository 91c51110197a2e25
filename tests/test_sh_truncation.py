"""sh.truncation (Parseval irradiance truncation error, order choice) and sh.sun (sun split), against brute force."""
import os, sys; sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))  # noqa: E401,E702
import sh  # noqa: E402

import math  # noqa: E402
import unittest  # noqa: E402

import numpy as np  # noqa: E402

HDRI = os.path.join(os.path.dirname(os.path.abspath(__file__)), "data", "hdri")
PTS = sh.fibonacci_sphere(3000)          # dense, near-uniform sphere point set (normals)
LUM = sh.truncation.LUMINANCE


def measured(coeffs, order, exact_lum):
    """Relative RMS over PTS of the luminance irradiance of the order-n truncation against an exact one."""
    e = sh.evaluate(sh.irradiance(coeffs[:order * order] @ LUM), PTS)
    return math.sqrt(np.mean((e - exact_lum) ** 2) / np.mean(exact_lum ** 2))


def exact_irradiance(px, normals=PTS):
    """Per-pixel exact luminance irradiance integral at the normals (no SH): sum L max(n.w, 0) dOmega."""
    H, W = px.shape[:2]
    D = sh.equirect_directions(H, W).reshape(-1, 3)
    w = sh.sun.pixel_solid_angles(H, W).ravel()
    y = (px.reshape(-1, 3) @ LUM) * w
    return np.concatenate([np.maximum(normals[i:i + 500] @ D.T, 0.0) @ y for i in range(0, len(normals), 500)])


def load(name, factor=4):
    """A bundled HDRI box-averaged by ``factor`` (flux preserving) to keep brute force quick."""
    px = sh.read_exr(os.path.join(HDRI, f"{name}.exr"))[..., :3].astype(np.float64)
    H, W = px.shape[:2]
    return px.reshape(H // factor, factor, W // factor, factor, 3).mean(axis=(1, 3))


class TestParseval(unittest.TestCase):
    def test_matches_dense_evaluation_random_coefficients(self):
        rng = np.random.default_rng(3)
        for decay in (0.0, 1.0, 2.5):
            with self.subTest(decay=decay):
                l = np.sqrt(np.arange(144)).astype(int)
                c = rng.normal(size=(144, 3)) / (1.0 + l[:, None]) ** decay
                ref = sh.evaluate(sh.irradiance(c @ LUM), PTS)
                for n in (1, 2, 3, 5, 8):
                    pred = sh.irradiance_truncation_error(c, n)
                    meas = measured(c, n, ref)
                    self.assertAlmostEqual(pred, meas, delta=0.02 * meas + 1e-4)

    def test_channels(self):
        c = np.zeros((25, 3))
        c[0] = [1.0, 1.0, 1.0]
        c[6, 2] = 0.5                                  # band 2 energy in blue only
        c[20, 0] = 2.0                                 # band 4 energy in red only
        lum = sh.irradiance_truncation_error(c, 3)
        mx = sh.irradiance_truncation_error(c, 3, channels="max")
        rgb = sh.irradiance_truncation_error(c, 3, channels="rgb")
        A = sh.cosine_convolution_weights(5)
        red = math.sqrt(A[4] ** 2 * 4 / (A[0] ** 2 + A[4] ** 2 * 4))
        self.assertAlmostEqual(mx, red, places=12)
        self.assertLess(lum, mx)
        self.assertLess(rgb, mx)
        self.assertEqual(sh.irradiance_truncation_error(c, 5), 0.0)
        np.testing.assert_allclose(sh.irradiance_truncation_error(c, [1, 3, 5, 9]), [
            sh.irradiance_truncation_error(c, n) for n in (1, 3, 5, 9)])

    def test_odd_bands_above_one_cost_nothing(self):
        c = np.zeros(16)
        c[0] = 1.0
        c[9:16] = 5.0                                 # band 3: A_3 = 0
        self.assertEqual(sh.irradiance_truncation_error(c, 3), 0.0)

    def test_choose_order_worst_set_and_budget(self):
        sunrise = sh.project_equirect(load("sunrise"), 16)
        sunset = sh.project_equirect(load("sunset"), 16)
        n_set, e_set = sh.choose_order([sunset], 0.02)
        n_both, e_both = sh.choose_order([sunset, sunrise], 0.02)
        self.assertEqual(n_set, 3)                    # sunset ~1.2% at order 3
        self.assertLessEqual(e_set, 0.02)
        self.assertGreater(n_both, n_set)             # the worst key (sunrise) decides
        self.assertLessEqual(e_both, 0.02)
        self.assertGreater(sh.irradiance_truncation_error(sunrise, n_both - 1), 0.02, "lowest such order")
        n, e = sh.choose_order([sunrise], 1e-9, max_order=5)
        self.assertEqual(n, 5)                        # budget unreachable: the cap and its error
        self.assertAlmostEqual(e, sh.irradiance_truncation_error(sunrise, 5))


class TestBundledHdris(unittest.TestCase):
    def test_predicted_matches_exact_per_pixel_integral(self):
        """Predicted (order-16 Parseval) vs measured (SH order n vs exact pixel integral) on the bundled HDRIs."""
        lines = []
        expect3 = {"sunrise": (0.05, 0.09), "sunset": (0.005, 0.02)}
        for name in ("sunrise", "sunset", "forest", "courtyard", "studio"):
            px = load(name)
            L = sh.project_equirect(px, 16)
            ex = exact_irradiance(px)
            for n in (3, 5, 9):
                with self.subTest(hdri=name, order=n):
                    pred = sh.irradiance_truncation_error(L, n)
                    meas = measured(L, n, ex)
                    lines.append(f"{name:10s} order {n}: predicted {pred:.4f} measured {meas:.4f}")
                    self.assertAlmostEqual(pred, meas, delta=0.1 * meas + 0.002)
                    if n == 3 and name in expect3:
                        lo, hi = expect3[name]
                        self.assertTrue(lo < meas < hi, (name, meas))
        print("\n" + "\n".join(lines))


class TestSunSplit(unittest.TestCase):
    def test_synthetic_sun_recovered(self):
        H, W = 128, 256
        D = sh.equirect_directions(H, W)
        px = np.repeat((0.5 + 0.3 * D[..., 2])[..., None], 3, axis=2) * [1.0, 0.9, 0.8]
        s = np.array([0.6, -0.3, 0.5])
        s /= np.linalg.norm(s)
        disc = D @ s > math.cos(math.radians(1.5))
        dO = sh.sun.pixel_solid_angles(H, W)
        sun_rgb = np.array([3000.0, 2500.0, 2000.0])
        px[disc] += sun_rgb
        flux = sun_rgb * dO[disc].sum()
        rem, sun = sh.detect_sun(px)
        self.assertIsNotNone(sun)
        np.testing.assert_allclose(sun.flux, flux, rtol=0.01)
        self.assertGreater(float(sun.direction @ s), math.cos(math.radians(0.5)))
        self.assertLess(rem.max(), 1.0, "the disc is gone from the remaining pixels")
        # Remaining + directional term integrates (irradiance) like the original, to the disc-width error.
        ex = exact_irradiance(px)
        approx = exact_irradiance(rem) + sh.sun_lighting(PTS, sun.direction, sun.flux @ LUM * np.ones(1))[:, 0] \
            * math.pi
        self.assertLess(np.sqrt(np.mean((approx - ex) ** 2) / np.mean(ex ** 2)), 0.003)

    def test_sun_disc_radius(self):
        # A (nearly) uniform disc of 2.5 degrees on a 1024 x 512 map (0.35-degree pixels) reads as a 2.5-degree disc
        # (within a pixel); a disc narrower than a pixel as about the pixel's size.
        H, W = 512, 1024
        D = sh.equirect_directions(H, W)
        s = np.array([0.2, 0.7, 0.5]) / np.linalg.norm([0.2, 0.7, 0.5])
        for radius, lo, hi in ((2.5, 2.15, 2.85), (1.0, 0.7, 1.3), (0.01, 0.05, 0.5)):
            px = np.full((H, W, 3), 0.5)
            disc = D @ s >= math.cos(math.radians(radius))
            if not disc.any():
                disc.flat[np.argmax(D.reshape(-1, 3) @ s)] = True
            px[disc] += 1e4 * (1.0 + 1e-3 * (D[disc] @ s))[:, None]      # its peak at the centre
            _rem, sun = sh.detect_sun(px)
            self.assertTrue(lo < math.degrees(sun.radius) < hi, (radius, math.degrees(sun.radius)))

    def test_disc_directions(self):
        # Uniform in solid angle over the cap: every direction within the radius, mean theta^2 = a^2 / 2 (small
        # cap), the mean direction the centre; radius 0 gives the centre. Limb-darkened (Cycles' 0.6): the
        # directions' density follows the radiance 1 - 0.6 (1 - sqrt(1 - q^2)), q = theta / a, so mean q^2 is
        # (0.4 / 2 + 0.6 * 4 / 15) / (0.4 + 0.6 * 2 / 3) = 0.45.
        c = np.array([0.3, -0.4, 0.866])
        c /= np.linalg.norm(c)
        a = math.radians(2.0)
        xi = np.random.default_rng(1).random((20000, 2))
        for limb, q2 in ((0.0, 0.5), (0.6, 0.45)):
            d = sh.disc_directions(c, a, limb, xi)
            np.testing.assert_allclose(np.linalg.norm(d, axis=1), 1.0, atol=1e-12)
            theta = np.arccos(np.clip(d @ c, -1, 1))
            self.assertLessEqual(theta.max(), a + 1e-12)
            self.assertAlmostEqual(float(np.mean((theta / a) ** 2)) / q2, 1.0, delta=0.02)
            m = d.mean(axis=0)
            self.assertGreater(float(m @ c) / np.linalg.norm(m), math.cos(0.02 * a))
            if not limb:
                self.assertAlmostEqual(sh.disc_radius(d, np.ones(len(d)), c) / a, 1.0, delta=0.01)
            # The radiance profile: the fraction of directions beyond q = 0.9 (the limb) is the radiance's.
            q = np.linspace(0, 1, 4001)
            w = (1 - limb * (1 - np.sqrt(1 - q ** 2))) * q
            self.assertAlmostEqual(np.mean(theta / a > 0.9), w[q > 0.9].sum() / w.sum(), delta=0.01)
        np.testing.assert_allclose(sh.disc_directions(c, 0.0, 0.6, xi[:3]), np.tile(c, (3, 1)), atol=1e-15)

    def test_sunrise_split_below_two_percent_at_order_3(self):
        px = load("sunrise")
        L = sh.project_equirect(px, 16)
        rem, sun = sh.detect_sun(px)
        R = sh.project_equirect(rem, 16)
        before = sh.irradiance_truncation_error(L, 3)
        after = sh.irradiance_truncation_error(R, 3, total=L)
        # Measured: order-3 remainder + exact sun vs the exact integral of the original pixels.
        ex = exact_irradiance(px)
        e = sh.evaluate(sh.irradiance(R[:9] @ LUM), PTS) + np.maximum(PTS @ sun.direction, 0) * float(sun.flux @ LUM)
        meas = math.sqrt(np.mean((e - ex) ** 2) / np.mean(ex ** 2))
        print(f"\nsunrise order 3: {before:.4f} without the split, {after:.4f} predicted / {meas:.4f} measured with it"
              f" (sun: {sun.fraction:.2f} of the flux)")
        self.assertGreater(before, 0.05)
        self.assertLess(after, 0.02)
        self.assertLess(meas, 0.02)

    def test_no_peak(self):
        px = np.ones((16, 32, 3))
        rem, sun = sh.detect_sun(px)
        self.assertIsNone(sun)
        np.testing.assert_array_equal(rem, px)


if __name__ == "__main__":
    unittest.main()

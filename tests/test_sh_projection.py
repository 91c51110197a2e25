import os, sys; sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))  # noqa: E401,E702
import sh  # noqa: E402

import json  # noqa: E402
import tempfile  # noqa: E402
import unittest  # noqa: E402

import numpy as np  # noqa: E402

try:
    import OpenEXR  # noqa: F401
    HAVE_EXR = True
except ImportError:  # pragma: no cover
    HAVE_EXR = False

SQRT4PI = np.sqrt(4 * np.pi)


def band_limited_map(coeffs, H, W):
    d = sh.equirect_directions(H, W).reshape(-1, 3)
    v = sh.evaluate(coeffs, d)
    return v.reshape((H, W) + np.shape(coeffs)[1:])


def pixel_weights(H, W):
    return np.outer(sh.fejer1_weights(H), np.full(W, 2 * np.pi / W))


class TestDirections(unittest.TestCase):
    def test_blender_mapping(self):
        H, W = 8, 16
        D = sh.equirect_directions(H, W)
        np.testing.assert_allclose(np.linalg.norm(D, axis=-1), 1, atol=1e-15)
        uv = sh.direction_to_equirect_uv(D.reshape(-1, 3)).reshape(H, W, 2)
        np.testing.assert_allclose(uv[..., 0], ((np.arange(W) + 0.5) / W)[None, :].repeat(H, 0), atol=1e-14)
        np.testing.assert_allclose(uv[..., 1], (1 - (np.arange(H) + 0.5) / H)[:, None].repeat(W, 1), atol=1e-14)
        for d, uv_ref in (([1, 0, 0], (0.5, 0.5)), ([0, 1, 0], (0.25, 0.5)), ([0, -1, 0], (0.75, 0.5)),
                          ([0, 0, 1], (0.5, 1.0)), ([0, 0, -1], (0.5, 0.0))):
            with self.subTest(d=d):
                np.testing.assert_allclose(sh.direction_to_equirect_uv(d), uv_ref, atol=1e-15)
        # -X is at the seam: u -> 0 just on the +Y side, u -> 1 just on the -Y side
        self.assertAlmostEqual(float(sh.direction_to_equirect_uv([-1, 1e-9, 0])[0]), 0.0, delta=1e-9)
        self.assertAlmostEqual(float(sh.direction_to_equirect_uv([-1, -1e-9, 0])[0]), 1.0, delta=1e-9)
        # row 0 is the top
        self.assertGreater(D[0, 0, 2], 0.9)
        self.assertLess(D[-1, 0, 2], -0.9)

    def test_fejer_weights(self):
        for H in (1, 2, 3, 7, 64, 513):
            with self.subTest(H=H):
                w = sh.fejer1_weights(H)
                self.assertAlmostEqual(w.sum(), 2.0, delta=1e-13)
                self.assertTrue(np.all(w > 0))
                x = np.cos((np.arange(H) + 0.5) * np.pi / H)
                for k in range(H):  # exact for degree < H
                    ref = (1 - (-1) ** (k + 1)) / (k + 1)
                    self.assertAlmostEqual(float(w @ x ** k), ref, delta=1e-13)


class TestBandLimitedRecovery(unittest.TestCase):
    """Accuracy vs resolution: exact (rounding only) once H >= 2*order-1 (and W >= 2*order-1).

    For H below that, Fejer cannot integrate y_i * f (degree 2*order-2) and aliasing appears.
    """

    def test_exact_when_resolution_suffices(self):
        rng = np.random.default_rng(0)
        for order in (1, 2, 3, 5, 9, 12):
            c = rng.normal(size=(order * order, 3))
            for H in (2 * order - 1, 2 * order, 2 * order + 9):
                for W in (2 * order - 1, 2 * H):
                    with self.subTest(order=order, H=H, W=W):
                        img = band_limited_map(c, H, W)
                        np.testing.assert_allclose(sh.project_equirect(img, order), c, rtol=0, atol=1e-12)

    def test_not_exact_below_threshold(self):
        rng = np.random.default_rng(1)
        order = 9
        c = rng.normal(size=order * order)
        err = np.abs(sh.project_equirect(band_limited_map(c, 2 * order - 3, 64), order) - c).max()
        self.assertGreater(err, 1e-4)

    def test_smooth_non_band_limited_converges(self):
        # f = exp(2 w.a): coefficients decay fast; projection error shrinks spectrally with H.
        # Measured here: H = 8: ~1e-3, H = 16: ~1e-9, H = 32: ~1e-15 (vs a 512-row reference).
        a = np.array([0.3, -0.5, 0.81])
        a /= np.linalg.norm(a)

        def proj(H):
            d = sh.equirect_directions(H, 2 * H)
            return sh.project_equirect(np.exp(2 * d @ a), 4)

        ref = proj(512)
        errs = [np.abs(proj(H) - ref).max() for H in (8, 16, 32)]
        self.assertLess(errs[1], errs[0] * 1e-3)
        self.assertLess(errs[2], 1e-12)

    def test_separable_equals_per_pixel(self):
        rng = np.random.default_rng(2)
        H, W, order = 24, 40, 7
        img = rng.normal(size=(H, W, 2))
        d = sh.equirect_directions(H, W).reshape(-1, 3)
        w = pixel_weights(H, W).reshape(-1)
        ref = sh.basis(d, order).T @ (img.reshape(-1, 2) * w[:, None])
        np.testing.assert_allclose(sh.project_equirect(img, order), ref, rtol=0, atol=1e-12)
        np.testing.assert_allclose(sh.project_samples(d, img.reshape(-1, 2), w, order), ref, atol=1e-12)


class TestSolidAngleAndPrecision(unittest.TestCase):
    def test_constant_map(self):
        for H, W in ((1, 1), (1, 2), (2, 4), (3, 5), (64, 128), (100, 37)):
            with self.subTest(H=H, W=W):
                c = sh.project_equirect(np.ones((H, W, 3)), 3)
                np.testing.assert_allclose(c[0], SQRT4PI, rtol=1e-14)
                self.assertEqual(c.shape, (9, 3))
                self.assertTrue(np.isfinite(c).all())
                self.assertAlmostEqual(pixel_weights(H, W).sum(), 4 * np.pi, delta=1e-12)

    def test_large_float32_accumulated_in_float64(self):
        img = np.full((2048, 4096), 1.0, dtype=np.float32)
        c = sh.project_equirect(img, 3)
        self.assertEqual(c.dtype, np.float64)
        self.assertLess(abs(c[0] / SQRT4PI - 1), 1e-9)
        self.assertLess(np.abs(c[1:]).max(), 1e-9)
        # 0.1 is not exact in float32: result must equal the float64 value of that float32
        img[:] = 0.1
        c = sh.project_equirect(img, 1)
        self.assertLess(abs(c[0] / (SQRT4PI * float(np.float32(0.1))) - 1), 1e-9)

    def test_dtypes(self):
        rng = np.random.default_rng(3)
        img = rng.random((16, 32, 3))
        ref = sh.project_equirect(img.astype(np.float32).astype(np.float64), 4)
        np.testing.assert_array_equal(sh.project_equirect(img.astype(np.float32), 4), ref)
        c16 = sh.project_equirect(img.astype(np.float16), 4)
        np.testing.assert_allclose(c16, sh.project_equirect(img.astype(np.float16).astype(float), 4), atol=1e-14)
        self.assertEqual(sh.project_equirect(img[..., 0], 4).shape, (16,))


class TestOrientation(unittest.TestCase):
    Y1 = np.sqrt(3 / (4 * np.pi))

    def bright(self, H, W, rows, cols):
        img = np.zeros((H, W))
        for r in rows:
            img[r, cols] = 1.0
        return sh.project_equirect(img, 2)

    def test_centre_column_is_plus_x(self):
        H, W = 64, 128
        c = self.bright(H, W, [H // 2 - 1, H // 2], [W // 2 - 1, W // 2])  # u = 0.5, equator
        # y_1^1 = -0.4886 x -> c3 < 0; y_1^-1, y_1^0 ~ 0 by symmetry
        self.assertLess(c[3], 0)
        self.assertLess(abs(c[1]), 1e-12 + 1e-9 * abs(c[3]))
        self.assertLess(abs(c[2]), 1e-12 + 1e-9 * abs(c[3]))
        peak = np.array([-c[3], -c[1], c[2]])
        np.testing.assert_allclose(peak / np.linalg.norm(peak), [1, 0, 0], atol=1e-9)

    def test_quarter_column_is_plus_y(self):
        H, W = 64, 128
        c = self.bright(H, W, [H // 2 - 1, H // 2], [W // 4 - 1, W // 4])  # u = 0.25
        peak = np.array([-c[3], -c[1], c[2]])
        np.testing.assert_allclose(peak / np.linalg.norm(peak), [0, 1, 0], atol=1e-9)
        self.assertLess(c[1], 0)  # y_1^-1 = -0.4886 y

    def test_top_rows_are_plus_z(self):
        H, W = 32, 64
        c = self.bright(H, W, [0, 1], slice(None))
        peak = np.array([-c[3], -c[1], c[2]])
        np.testing.assert_allclose(peak / np.linalg.norm(peak), [0, 0, 1], atol=1e-12)
        self.assertGreater(c[2], 0)

    def test_poles_and_seam(self):
        # a zonal (z-only) function has only m = 0 coefficients; a map continuous across the
        # seam (-X) is recovered exactly (covered in band-limited tests); here: the seam pixel
        # columns (u ~ 0 and u ~ 1) point to -X.
        H, W = 33, 64
        d = sh.equirect_directions(H, W)
        img = np.exp(d[..., 2] * 2)
        c = sh.project_equirect(img, 6)
        m = np.concatenate([np.arange(-l, l + 1) for l in range(6)])
        self.assertLess(np.abs(c[m != 0]).max(), 1e-14)
        c = self.bright(64, 128, [31, 32], [0, 127])
        peak = np.array([-c[3], -c[1], c[2]])
        np.testing.assert_allclose(peak / np.linalg.norm(peak), [-1, 0, 0], atol=1e-9)


class TestValidationAndCache(unittest.TestCase):
    def test_nonfinite_pixels_counted(self):
        img = np.ones((8, 16, 3), dtype=np.float32)
        img[1, 2, 0] = np.nan
        img[3, 4, :] = np.inf
        img[5, 5, 1] = -np.inf
        with self.assertRaisesRegex(ValueError, r"\b5 non-finite"):
            sh.project_equirect(img, 3)

    def test_bad_shapes(self):
        for bad in (np.ones(5), np.ones((2, 2, 2, 2)), np.ones((0, 4, 3)), np.ones((4, 8, 0))):
            with self.subTest(shape=bad.shape):
                with self.assertRaises(ValueError):
                    sh.project_equirect(bad, 2)
        with self.assertRaises(ValueError):
            sh.project_equirect(np.ones((4, 8)), 0)

    def test_tables_cached(self):
        from sh import projection

        img = np.ones((10, 20, 3))
        sh.project_equirect(img, 3)
        before = projection._tables.cache_info().hits
        sh.project_equirect(img * 2, 3)
        self.assertEqual(projection._tables.cache_info().hits, before + 1)


@unittest.skipUnless(HAVE_EXR, "OpenEXR python module not installed")
class TestExrAndCli(unittest.TestCase):
    def test_roundtrip_and_cli(self):
        rng = np.random.default_rng(4)
        order = 3
        c = rng.normal(size=(order * order, 3))
        c[0] += 5
        img = band_limited_map(c, 16, 32).astype(np.float32)
        with tempfile.TemporaryDirectory() as tmp:
            p = os.path.join(tmp, "env.exr")
            sh.write_exr(p, img)
            back = sh.read_exr(p)
            self.assertEqual(back.dtype, np.float32)
            np.testing.assert_array_equal(back, img)
            import OpenEXR

            p2 = os.path.join(tmp, "sep.exr")
            hdr = {"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage}
            with OpenEXR.File(hdr, {"R": img[..., 0].copy(), "G": img[..., 1].copy(),
                                    "B": img[..., 2].copy()}) as f:
                f.write(p2)
            np.testing.assert_array_equal(sh.read_exr(p2), img)

            from sh.__main__ import main

            out = os.path.join(tmp, "c.json")
            self.assertEqual(main([p, "--order", "3", "--json", out, "--rotate-z", "90"]), 0)
            with open(out) as f:
                doc = json.load(f)
            self.assertEqual(doc["order"], 3)
            got = np.array(doc["coefficients"])
            ref = sh.rotation(sh.rotation_z(np.pi / 2), 3) @ sh.project_equirect(img, 3)
            np.testing.assert_allclose(got, ref, atol=1e-12)
            np.testing.assert_allclose(got, sh.rotation(sh.rotation_z(np.pi / 2), 3) @ c, atol=1e-5)


if __name__ == "__main__":
    unittest.main()

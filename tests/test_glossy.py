"""Glossy relighting: the GGX lobe math (sh.ggx) against brute-force quadrature, and the Principled PRT material
against Cycles renders of the real material."""

import os, sys; sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))  # noqa: E401,E702
import sh  # noqa: E402
from sh import ggx, prefilter  # noqa: E402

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

    def test_prefilter_equals_direct_sums(self):
        """The FFT row convolution equals the direct lobe-weighted sum over the map's pixels; constants stay exact."""
        img = prefilter.box_down(sh.read_exr(os.path.join(HDRI, "courtyard.exr"))[..., :3], 256)
        for r in (0.2, 0.35):
            out = prefilter.prefilter(img, r, width=128)          # the input's own columns are averaged in pairs
            H, W = out.shape[:2]
            d = sh.equirect_directions(H, W)
            rows, cols = [2, H // 3, H // 2, H - 1], [0, W // 5, W // 2 + 3, W - 1]
            ref = 0.5 * sum(prefilter.prefilter_direct(img, r, sh.equirect_directions(H, 2 * W)[rows, 2 * np.array(cols) + k])
                            for k in (0, 1))
            np.testing.assert_allclose(out[rows, cols], ref, rtol=1e-9)
        flat = prefilter.prefilter(np.full((64, 128, 3), 2.5), 0.3, width=64)
        np.testing.assert_allclose(flat, 2.5, rtol=1e-12)
        odd = prefilter.prefilter(np.full((101, 203, 3), 2.5), 0.3, width=64)     # odd sizes are box-resampled
        self.assertEqual(odd.shape, (32, 64, 3))
        np.testing.assert_allclose(odd, 2.5, rtol=1e-12)
        np.testing.assert_allclose(prefilter.resample(img, 64, 128).mean((0, 1)), img.mean((0, 1)), rtol=1e-9)

    def test_prefilter_is_the_lobe_of_the_band_factors(self):
        """On a band-limited map the prefiltered image equals sum_l g_l sum_m L_lm y_lm (the SH path's lobe)."""
        rng = np.random.default_rng(5)
        L = rng.normal(size=(36, 3))
        img = sh.evaluate(L, sh.equirect_directions(256, 512).reshape(-1, 3)).reshape(256, 512, 3)
        out = prefilter.prefilter(img, 0.5, width=128)
        d = sh.equirect_directions(*out.shape[:2]).reshape(-1, 3)
        bands = np.repeat(np.arange(6), 2 * np.arange(6) + 1)
        ref = sh.basis(d, 6) @ (ggx.lobe_band_factors(0.5, 6)[bands, None] * L)
        self.assertLess(np.abs(out.reshape(-1, 3) - ref).max(), 5e-3 * np.abs(L).max())

    def test_view_projection_against_brute_force(self):
        """F_lm of the oblique lobe (xi quadrature) equal the SH projection of f cos on 400k sphere points."""
        l, w = sphere_points(400000)
        for r, mu in ((0.5, 0.3), (0.3, 0.8)):
            v = view(mu)
            f = ggx.brdf_cos(np.broadcast_to(v, l.shape), l, self.N, r)
            ref = sh.project_samples(l, f, w, 6)
            np.testing.assert_allclose(ggx.view_projection(r, mu, 6), ref / (ref[0] / sh.basis(self.N[None], 1)[0, 0]),
                                       atol=2e-3)

    def test_tangential_spread_against_brute_force(self):
        """q(mu) of ``view_lobe``'s polynomials: the lobe f cos (400k sphere points) averages a tangent-plane
        quadratic form w^T Q w (Q n = 0, trace 0) to q R^T Q R, for Q along and across the view plane and mixed."""
        l, w = sphere_points(400000)
        for r, mu in ((0.7, 0.15), (0.5, 0.4), (0.3, 0.8)):
            v = view(mu)
            lobe = ggx.brdf_cos(np.broadcast_to(v, l.shape), l, self.N, r) * w
            R = np.array([-v[0], 0.0, mu])
            q = np.polynomial.polynomial.polyval(mu, ggx.view_lobe(r, 3).polynomials()["q"])
            for Q in (np.diag([1.0, -1.0, 0.0]), np.array([[0.3, 0.8, 0.0], [0.8, -0.3, 0.0], [0.0, 0.0, 0.0]])):
                ref = lobe @ np.einsum("ka,ab,kb->k", l, Q, l) / lobe.sum()
                self.assertAlmostEqual(q * (R @ Q @ R), ref, delta=0.01 * abs(Q).max())

    def test_two_zonal_lobes_match_the_oblique_lobe(self):
        """Prefiltered radiance at oblique views: the lobe integrated against random band-limited lighting with a
        natural spectrum (200k points) against one zonal lobe about the mean direction (``view_lobe``), the fitted
        single lobe and the fitted pair (``multi_lobe``): the pair is several times closer."""
        rng = np.random.default_rng(11)
        order = 8
        bands = np.repeat(np.arange(order), 2 * np.arange(order) + 1)
        L = rng.normal(size=(order * order, 16)) * np.sqrt(ggx.natural_spectrum(order))[bands, None]
        l, w = sphere_points(200000)
        env = sh.basis(l, order) @ L
        r = 0.5
        for mu in (0.2, 0.5):
            v = view(mu)
            lobe = ggx.brdf_cos(np.broadcast_to(v, l.shape), l, self.N, r) * w
            ref = lobe @ env / lobe.sum()
            R = np.array([-v[0], 0.0, mu])
            t, g = ggx.view_lobe(r, order).at(mu)
            mean_dir = sh.basis(ggx.lobe_direction(self.N, R, t)[None], order)[0] * g[bands] @ L
            errs = [np.sqrt(np.mean((mean_dir - ref) ** 2) / np.mean(ref ** 2))]
            for count in (1, 2):
                c = ggx.multi_lobe(r, order, count).coefficients(mu)
                errs.append(np.sqrt(np.mean((c @ L - ref) ** 2) / np.mean(ref ** 2)))
            print(f"mu {mu}: mean-direction lobe {100 * errs[0]:.2f}%, 1 fitted {100 * errs[1]:.2f}%, "
                  f"2 fitted {100 * errs[2]:.2f}%")
            self.assertGreater(errs[0], 0.03)
            self.assertLess(errs[2], 0.25 * errs[0])
            self.assertLess(errs[2], 0.015)
        self.assertEqual(ggx.lobe_count(0.5, order, 0.01), 2)
        self.assertEqual(ggx.lobe_count(1.0, order, 0.01), 1)

    def test_bad_roughness(self):
        for bad in (0.0, -1.0, 1.5, float("nan")):
            with self.assertRaises(ValueError):
                ggx.lobe_band_factors(bad, 4)


# ---------------------------------------------------------------------------------------------------------------
# The PRT material against Cycles renders of the real Principled BSDF

RES = 48


def rel_rms(a, ref):
    return float(np.sqrt(np.mean((a - ref) ** 2) / np.mean(ref ** 2)))


class GlossyCase(unittest.TestCase):
    @classmethod
    def setUpClass(cls):
        import harness
        cls.harness = harness
        harness.ensure_addon()
        import bpy
        import test_bake_support as sup
        cls.bpy, cls.sup = bpy, sup
        cls.lighting = harness.addon_module("bake.lighting.lighting")
        cls.glossy = harness.addon_module("bake.shading.glossy")
        cls.shading = harness.addon_module("bake.shading.material")

    def setUp(self):
        self.scene = self.harness.reset()

    def material(self, name="m", **inputs):
        mat = self.bpy.data.materials.new(name)
        if self.bpy.app.version < (5, 0, 0):
            mat.use_nodes = True
        p = mat.node_tree.nodes["Principled BSDF"]
        for k, v in inputs.items():
            p.inputs[k.replace("_", " ")].default_value = v
        return mat

    def camera(self, location, rotation, ortho_scale, res=RES):
        bpy = self.bpy
        data = bpy.data.cameras.new("cam")
        data.type = 'ORTHO'
        data.ortho_scale = ortho_scale
        cam = bpy.data.objects.new("cam", data)
        cam.location, cam.rotation_euler = location, rotation
        self.scene.collection.objects.link(cam)
        self.scene.camera = cam
        r = self.scene.render
        r.resolution_x = r.resolution_y = res
        r.resolution_percentage = 100
        r.image_settings.file_format = 'OPEN_EXR'
        r.image_settings.color_depth = '32'
        r.film_transparent = True
        self.scene.view_settings.view_transform = 'Standard'
        return cam

    def render(self, name, samples, engine='CYCLES', seed=0):
        """(H, W, 4) float32, row 0 at the top; Cycles samples pixel centres (box filter 0.01), no denoising."""
        scene = self.scene
        scene.render.engine = engine
        if engine == 'CYCLES':
            c = scene.cycles
            c.device, c.samples, c.use_denoising, c.seed = 'CPU', samples, False, seed
            c.pixel_filter_type, c.filter_width, c.max_bounces = 'BOX', 0.01, 3
        else:
            if hasattr(scene.eevee, "taa_render_samples"):
                scene.eevee.taa_render_samples = 1
            scene.render.filter_size = 0.01
        path = self.harness.tmp_path(f"glossy_{name}.exr")
        scene.render.filepath = path
        self.bpy.ops.render.render(write_still=True)
        return sh.read_exr(path)

    def sphere(self, hdri, mat, order=8):
        bpy = self.bpy
        self.assertEqual(bpy.ops.prt.load_hdri(filepath=os.path.join(HDRI, hdri + ".exr"), order=order), {'FINISHED'})
        obj = self.sup.uv_sphere("ball", segments=48, rings=24, mat=mat)
        for poly in obj.data.polygons:
            poly.use_smooth = True
        self.camera((0, -6, 0), (np.pi / 2, 0, 0), 2.1)
        self.sup.select_only([obj])
        return obj

    def prt_shade(self, obj, mode='UNSHADOWED', order=3, **kw):
        self.sup.select_only([obj] if not isinstance(obj, (list, tuple)) else obj)
        self.assertEqual(self.bpy.ops.prt.bake_transfer(order=order, mode=mode, **kw), {'FINISHED'})
        self.assertEqual(self.bpy.ops.prt.setup_shading(glossy=True), {'FINISHED'})


def eevee_engine(bpy):
    items = {e.identifier for e in bpy.types.RenderSettings.bl_rna.properties["engine"].enum_items}
    return 'BLENDER_EEVEE_NEXT' if 'BLENDER_EEVEE_NEXT' in items else 'BLENDER_EEVEE'


METAL = dict(Metallic=1.0, Roughness=0.5, Base_Color=(0.9, 0.6, 0.3, 1.0))
DIELECTRIC = dict(Roughness=0.4, Base_Color=(0.8, 0.8, 0.8, 1.0))


# The isolated spheres: name -> (HDRI, Principled inputs, reference spp, lighting order, rim checked, Eevee too).
# Roughness 0.2 and courtyard's 0.3 are sharper than order 8 holds: they read the prefiltered image.
SPHERES = {
    "metal sunset": ("sunset", METAL, 512, 8, False, True),
    "metal forest": ("forest", METAL, 512, 10, False, False),
    "metal city": ("city", METAL, 512, 10, False, True),
    "dielectric sunset": ("sunset", DIELECTRIC, 256, 8, True, False),
    "dielectric forest": ("forest", DIELECTRIC, 256, 8, True, False),
    "dielectric city": ("city", DIELECTRIC, 256, 8, True, False),
    "sharp metal sunset": ("sunset", dict(METAL, Roughness=0.2), 2048, 8, False, True),
    "sharp metal courtyard": ("courtyard", dict(METAL, Roughness=0.3), 256, 8, False, False),
}

# The bars: each sphere's error at the reference's seed 0, measured over seeds 0-7 (2026-12-24) by
# `bench/bench_glossy_bars.py`: the mean + 3 standard deviations of the reference's noise, per Blender (their
# Cycles differ). Keys: the whole sphere ("whole"), its rim ("rim": view cosine under 0.3, where a dielectric's
# Fresnel rises) and Eevee's render of the same PRT material ("eevee").
BARS = {
    (5, 0): {
        "metal sunset": {"whole": 0.0425, "eevee": 0.0428},
        "metal forest": {"whole": 0.0369},
        "metal city": {"whole": 0.0419, "eevee": 0.0421},
        "dielectric sunset": {"whole": 0.0181, "rim": 0.0274},
        "dielectric forest": {"whole": 0.0296, "rim": 0.0642},
        "dielectric city": {"whole": 0.0318, "rim": 0.0409},
        "sharp metal sunset": {"whole": 0.0983, "eevee": 0.1026},
        "sharp metal courtyard": {"whole": 0.1792},
    },
    (4, 2): {
        "metal sunset": {"whole": 0.0466, "eevee": 0.0469},
        "metal forest": {"whole": 0.037},
        "metal city": {"whole": 0.0413, "eevee": 0.0416},
        "dielectric sunset": {"whole": 0.019, "rim": 0.027},
        "dielectric forest": {"whole": 0.0292, "rim": 0.0607},
        "dielectric city": {"whole": 0.0312, "rim": 0.0369},
        "sharp metal sunset": {"whole": 0.1076, "eevee": 0.113},
        "sharp metal courtyard": {"whole": 0.18},
    },
}


def glossy_bar(bpy, name, part):
    return BARS[tuple(bpy.app.version[:2])][name][part]


def rim_mask(mask):
    """The sphere's pixels whose view cosine is under 0.3 (the camera: ortho 2.1 along +Y, a unit sphere)."""
    c = (np.arange(RES) + 0.5) / RES * 2.1 - 1.05
    r2 = c[None, :] ** 2 + c[::-1, None] ** 2
    return mask & (np.sqrt(np.clip(1.0 - r2, 0.0, 1.0)) < 0.3)


class SphereCase(GlossyCase):
    def sphere_errors(self, name, seeds=(0,)):
        """{"whole", "rim", "eevee"}: per seed of the reference, the PRT material's relative RMS error over the
        sphere's pixels against Cycles rendering the real Principled BSDF (the parts the sphere's entry checks)."""
        hdri, inputs, samples, order, rim, eevee = SPHERES[name]
        obj = self.sphere(hdri, self.material(**inputs), order)
        refs = [self.render(f"{hdri}_ref{seed}", samples, seed=seed) for seed in seeds]
        self.prt_shade(obj)
        prts = {"whole": self.render(f"{hdri}_prt", 1)}
        if eevee:
            prts["eevee"] = self.render(f"{hdri}_eevee", 1, eevee_engine(self.bpy))
        errors = {part: [] for part in (("whole", "rim") if rim else ("whole",)) + (("eevee",) if eevee else ())}
        for ref in refs:
            for part in errors:
                prt = prts["eevee" if part == "eevee" else "whole"]
                mask = (ref[..., 3] > 0.999) & (prt[..., 3] > 0.999)
                self.assertGreater(mask.sum(), 0.6 * np.pi / 4 * RES * RES)
                if part == "rim":
                    mask = rim_mask(mask)
                    self.assertGreater(mask.sum(), 40)          # 60 of them at 48 x 48
                errors[part].append(rel_rms(prt[mask][:, :3], ref[mask][:, :3]))
        return obj, errors

    def check(self, name):
        obj, errors = self.sphere_errors(name)
        for part, (e,) in errors.items():
            bar = glossy_bar(self.bpy, name, part)
            print(f"{name} ({part}): PRT glossy vs Cycles {100 * e:.2f}% (bar {100 * bar:.2f}%)")
            self.assertLess(e, bar)
        return obj


class TestSphere(SphereCase):
    """Isolated sphere: the PRT material (order-8 lighting) against Cycles' render of the real Principled BSDF.
    Measured (5.0.1; docs/glossy.md): the rough metal under sunset with two zonal lobes 4.1% (one lobe about the
    mean direction: 6.1%); forest and city hold more than order 8 keeps (their order-8 truncation alone is 4.9% /
    6.0% of this lobe in numpy), so they are lit at order 10; the default dielectric 1.7 / 2.8 / 3.1%, its rim
    2.4 / 4.4 / 3.8% (without Fresnel's rise at grazing views, the split sum's B term, the rim was 6.3% off on sunset
    while the whole sphere stayed within 4%)."""

    def test_rough_metal(self):
        obj = self.check("metal sunset")
        nodes = obj.material_slots[0].material.node_tree.nodes
        self.assertEqual(sum(n.name.startswith("PRT Glossy Radiance") for n in nodes), 2)

    def test_rough_metal_sharper_hdris(self):
        for hdri in ("forest", "city"):
            with self.subTest(hdri=hdri):
                self.setUp()
                obj = self.check(f"metal {hdri}")
                nodes = obj.material_slots[0].material.node_tree.nodes
                self.assertEqual(sum(n.name.startswith("PRT Glossy Radiance") for n in nodes), 2)

    def test_default_dielectric(self):
        for hdri in ("sunset", "forest", "city"):
            with self.subTest(hdri=hdri):
                self.setUp()
                self.check(f"dielectric {hdri}")


class TestPrefiltered(SphereCase):
    """Lobes sharper than order-8 SH holds read the HDRI prefiltered at their roughness (a packed float image):
    metal at roughness 0.2 under sunset is 47% off with order-8 SH, 6.1% (5.0.1) / 4.2% (4.2.23) with the image
    (its reference needs 2048 spp: the sun's sharp reflection leaves Cycles 8% noisy at 256); metal at 0.3 under
    courtyard (a small sun) 28.8% with order-8 SH, 17.0% with the image."""

    def env_group(self, obj):
        node = obj.material_slots[0].material.node_tree.nodes["PRT Glossy Radiance"]
        return node.node_tree if node.node_tree.name.startswith("PRT Environment") else None

    def test_sharp_metal_smooth_sky(self):
        obj = self.check("sharp metal sunset")
        self.assertIsNotNone(self.env_group(obj), "a sharp lobe must read the prefiltered image")

    def test_sharp_metal_sharp_hdri(self):
        obj = self.check("sharp metal courtyard")
        self.assertIsNotNone(self.env_group(obj), "a sharp lobe must read the prefiltered image")

    def test_rough_lobes_keep_sh_and_rotation_follows(self):
        """Roughness 0.6 under sunset stays SH (no texture); the image group follows env_rotation and strength."""
        obj = self.sphere("sunset", self.material(**dict(METAL, Roughness=0.6)))
        self.prt_shade(obj)
        self.assertIsNone(self.env_group(obj))
        self.setUp()
        obj = self.sphere("sunset", self.material(**dict(METAL, Roughness=0.25)))
        self.prt_shade(obj)
        group = self.env_group(obj)
        self.assertEqual(sum(n.bl_idname == 'ShaderNodeTexEnvironment' for n in group.nodes), 1)
        self.scene.prt.env_rotation = (0.1, 0.2, 0.3)
        self.scene.prt.strength = 2.0
        rot = next(n for n in group.nodes if n.bl_idname == 'ShaderNodeVectorRotate')
        np.testing.assert_allclose(tuple(rot.inputs["Rotation"].default_value), (0.1, 0.2, 0.3), rtol=1e-6)
        mul = next(n for n in group.nodes if n.bl_idname == 'ShaderNodeVectorMath')
        np.testing.assert_allclose(tuple(mul.inputs[1].default_value), (2.0, 2.0, 2.0), rtol=1e-6)


    def test_another_hdri_refills_the_image(self):
        """Loading another HDRI refills the image and group in place, without Set Up Shading: the material reads the
        new world's prefiltered pixels (their mean equals numpy's prefilter of the new HDRI); Setup Shading keeps
        them. Lighting that is not from an image says to set the materials up again."""
        obj = self.sphere("sunset", self.material(**dict(METAL, Roughness=0.25)))
        self.prt_shade(obj)
        group = self.env_group(obj)
        img = next(n for n in group.nodes if n.bl_idname == 'ShaderNodeTexEnvironment').image
        before = self.pixel_mean(img)
        self.assertEqual(self.bpy.ops.prt.load_hdri(filepath=os.path.join(HDRI, "courtyard.exr"), order=8),
                         {'FINISHED'})
        src = prefilter.box_down(sh.read_exr(os.path.join(HDRI, "courtyard.exr"))[..., :3], 1024)
        ref = prefilter.prefilter(src, 0.25).reshape(-1, 3).mean(0)
        self.assertGreater(np.abs(before - ref).max(), 0.05 * ref.max(), "the two HDRIs must differ for this test")
        for step in ("load_hdri", "setup_shading"):
            if step == "setup_shading":
                self.assertEqual(self.bpy.ops.prt.setup_shading(glossy=True), {'FINISHED'})
            self.assertIs(self.env_group(obj), group)
            tex = next(n for n in group.nodes if n.bl_idname == 'ShaderNodeTexEnvironment')
            self.assertIs(tex.image, img)
            np.testing.assert_allclose(self.pixel_mean(img), ref, rtol=1e-4, err_msg=step)
        self.assertIn("Refilled 1 prefiltered environment image", self.glossy.refresh_images(self.scene))
        self.scene.world = self.bpy.data.worlds.new("grey")
        self.assertEqual(self.bpy.ops.prt.world_to_sh(order=8, force=True), {'FINISHED'})
        self.assertIn("run Set Up Shading again", self.glossy.refresh_images(self.scene))
        self.assertIn("do not follow the daytime keys", self.glossy.daytime_note())

    @staticmethod
    def pixel_mean(img):
        px = np.empty(len(img.pixels), dtype=np.float32)
        img.pixels.foreach_get(px)
        return px.reshape(-1, 4)[:, :3].mean(0)


class TestSplitSun(GlossyCase):
    """A strong sun split out of the SH: its highlight is an exact GGX lobe times the baked sun visibility."""

    def test_sunrise_metal(self):
        obj = self.sphere("sunrise", self.material(**METAL))
        self.assertEqual(self.bpy.ops.prt.world_to_sh(order=8, split_sun=True, force=True), {'FINISHED'})
        self.assertEqual(len(self.lighting.scene_suns(self.scene)), 1)
        ref = self.render("sun_ref", 256)
        self.prt_shade(obj, mode='SHADOWED', samples=16)
        self.assertTrue(any(n.label == "sun 0 highlight" for n in obj.material_slots[0].material.node_tree.nodes))
        prt = self.render("sun_prt", 1)
        mask = (ref[..., 3] > 0.999) & (prt[..., 3] > 0.999)
        e = rel_rms(prt[mask][:, :3], ref[mask][:, :3])
        print(f"sunrise, split sun, metal 0.5: PRT glossy vs Cycles {100 * e:.1f}%")
        self.assertLess(e, 0.04)


class TestGround(GlossyCase):
    """A glossy metal ground under a dark sphere: where the ground's reflection looks at the sphere (its shadow
    region) it is darker than open ground, in Cycles and in PRT (specular occlusion from the shadowed transfer)."""

    def pixel_mean(self, img, cam, point):
        from bpy_extras.object_utils import world_to_camera_view
        from mathutils import Vector
        p = world_to_camera_view(self.scene, cam, Vector(point))
        col, row = int(p.x * RES), int((1.0 - p.y) * RES)
        return img[row - 1:row + 2, col - 1:col + 2, :3].reshape(-1, 3).mean(0)

    def test_reflection_of_the_shadow_region_is_darker(self):
        bpy, sup = self.bpy, self.sup
        self.assertEqual(bpy.ops.prt.load_hdri(filepath=os.path.join(HDRI, "sunset.exr"), order=8), {'FINISHED'})
        ground = sup.grid("ground", size=6.0, cuts=40, mat=self.material("floor", Metallic=1.0, Roughness=0.5,
                                                                          Base_Color=(0.9, 0.9, 0.9, 1.0)))
        ball = sup.uv_sphere("ball", radius=0.5, location=(0, 0, 0.5), segments=32, rings=16,
                             mat=sup.diffuse_material("dark", (0.05, 0.05, 0.05)))
        e = np.radians(60.0)                        # the camera looks down at 60 degrees from -Y
        cam = self.camera((0, -6 * np.cos(e), 6 * np.sin(e)), (np.pi / 2 - e, 0, 0), 3.0)
        near, far = (0.0, -0.6, 0.0), (1.2, -0.6, 0.0)    # near: its mirror ray hits the sphere
        ref = self.render("ground_ref", 128)
        self.prt_shade([ground, ball], mode='SHADOWED', order=5, samples=64)
        self.assertIsNotNone(ground.material_slots[0].material.node_tree.nodes.get("PRT Specular Occlusion"))
        prt = self.render("ground_prt", 1)
        ratio_ref = self.pixel_mean(ref, cam, near) / self.pixel_mean(ref, cam, far)
        ratio_prt = self.pixel_mean(prt, cam, near) / self.pixel_mean(prt, cam, far)
        print(f"glossy ground, near/open: Cycles {ratio_ref}, PRT {ratio_prt}")
        self.assertTrue(np.all(ratio_ref < 0.8), ratio_ref)
        self.assertTrue(np.all(ratio_prt < 0.8), ratio_prt)
        np.testing.assert_allclose(ratio_prt, ratio_ref, atol=0.15)


class TestRotation(GlossyCase):
    """Rotating the environment (env_rotation, live) rotates the glossy highlight like rotating Cycles' world."""

    def test_rotated_environment(self):
        bpy = self.bpy
        obj = self.sphere("sunset", self.material(**DIELECTRIC))
        world = self.scene.world
        tree = world.node_tree
        env = next(n for n in tree.nodes if n.bl_idname == 'ShaderNodeTexEnvironment')
        coord = tree.nodes.new('ShaderNodeTexCoord')
        mapping = tree.nodes.new('ShaderNodeMapping')
        mapping.vector_type = 'POINT'
        tree.links.new(coord.outputs["Generated"], mapping.inputs["Vector"])
        tree.links.new(mapping.outputs["Vector"], env.inputs["Vector"])
        mapping.inputs["Rotation"].default_value = (0.0, 0.0, np.pi / 2)
        self.assertEqual(bpy.ops.prt.world_to_sh(order=8, force=True), {'FINISHED'})
        rotated = self.lighting.scene_lighting(self.scene)
        ref = self.render("rot_ref", 256)
        mapping.inputs["Rotation"].default_value = (0.0, 0.0, 0.0)
        self.assertEqual(bpy.ops.prt.world_to_sh(order=8, force=True), {'FINISHED'})
        self.prt_shade(obj)
        still = self.render("rot_still", 1)
        self.scene.prt.env_rotation = (0.0, 0.0, -np.pi / 2)     # Mapping looks up R d: the inverse rotation
        np.testing.assert_allclose(self.lighting.scene_lighting(self.scene), rotated, atol=2e-3 * np.abs(rotated).max())
        self.lighting.refresh(self.scene)
        prt = self.render("rot_prt", 1)
        mask = (ref[..., 3] > 0.999) & (prt[..., 3] > 0.999)
        e = rel_rms(prt[mask][:, :3], ref[mask][:, :3])
        e_still = rel_rms(still[mask][:, :3], ref[mask][:, :3])
        print(f"rotated 90 degrees: PRT vs Cycles {100 * e:.1f}% (unrotated PRT: {100 * e_still:.1f}%)")
        self.assertLess(e, 0.04)
        self.assertGreater(e_still, 3 * e, "the rotation must matter for this test")


class TestStack(GlossyCase):
    def test_order_9_rgb_with_a_sun_fits_cycles_stack(self):
        """Glossy over an order-9 interreflected bake with a split sun (order-9 lighting): Cycles rendered it black
        ("out of SVM stack space") before the specular occlusion was capped at order 5; past Eevee's attributes it
        is now relit (the occlusion read at order 2 from 3 attributes), and it shades; order-9 lighting (more bands
        than the glossy lobe reads) picks the highest glossy order."""
        obj = self.sphere("sunrise", self.material(**METAL))
        self.assertEqual(self.bpy.ops.prt.world_to_sh(order=9, split_sun=True, force=True), {'FINISHED'})
        self.prt_shade(obj, mode='INTERREFLECTED', order=9, samples=8)
        mat = obj.material_slots[0].material
        self.assertIn("o2 of o9 rgb", mat.node_tree.nodes["PRT Specular Occlusion"].node_tree.name)
        self.assertTrue(self.shading.is_relit(mat))
        img = self.render("stack", 1)
        lit = img[img[..., 3] > 0.999][:, :3]
        self.assertGreater(len(lit), 0.6 * np.pi / 4 * RES * RES)
        self.assertGreater(float(lit.mean()), 0.1)


class TestSetup(GlossyCase):
    """Which materials get a glossy part, what it says about what it approximates, idempotency."""

    def setup_one(self, mat, order=8, hdri="sunset", glossy=True):
        self.assertEqual(self.bpy.ops.prt.load_hdri(filepath=os.path.join(HDRI, hdri + ".exr"), order=order),
                         {'FINISHED'})
        obj = self.sup.uv_sphere("ball", segments=12, rings=6, mat=mat)
        self.sup.select_only([obj])
        self.assertEqual(self.bpy.ops.prt.bake_transfer(order=3, mode='UNSHADOWED'), {'FINISHED'})
        warnings = self.shading.setup([obj], glossy=glossy)
        return obj, obj.material_slots[0].material, warnings

    def has_glossy(self, mat):
        return mat.node_tree.nodes.get(self.glossy.FRAME_NAME) is not None

    def test_principled_gets_glossy_and_setup_is_idempotent(self):
        obj, prt, warnings = self.setup_one(self.material(**METAL))
        self.assertTrue(self.has_glossy(prt))
        self.assertEqual(warnings, [])
        self.assertIn("glossy", prt.name)
        n_mats, n_groups = len(self.bpy.data.materials), len(self.bpy.data.node_groups)
        self.shading.setup([obj], glossy=True)
        self.assertIs(obj.material_slots[0].material, prt)
        self.assertEqual((len(self.bpy.data.materials), len(self.bpy.data.node_groups)), (n_mats, n_groups))
        self.bpy.ops.prt.remove_shading()
        self.assertEqual(obj.material_slots[0].material.name, "m")

    def test_glossy_off_is_diffuse_only(self):
        _, prt, _ = self.setup_one(self.material(**METAL), glossy=False)
        self.assertFalse(self.has_glossy(prt))
        self.assertNotIn("glossy", prt.name)

    def test_roughness_zero_is_shaded_as_the_sharpest_lobe_the_order_holds(self):
        """With the HDRI's image: the sharpest prefiltered roughness; with order-3 lighting from a color world (no
        image): the sharpest roughness order 3 holds."""
        _, prt, warnings = self.setup_one(self.material(Metallic=1.0, Roughness=0.0))
        self.assertTrue(self.has_glossy(prt))
        self.assertTrue(any("Roughness 0.00" in w and "shaded as roughness 0.10" in w for w in warnings), warnings)
        self.assertTrue(prt[self.shading.LAYOUT_KEY].endswith("r0.100e"), prt[self.shading.LAYOUT_KEY])
        self.setUp()
        self.scene.world = self.bpy.data.worlds.new("grey")
        self.assertEqual(self.bpy.ops.prt.world_to_sh(order=3, force=True), {'FINISHED'})
        obj = self.sup.uv_sphere("ball", segments=12, rings=6, mat=self.material(Metallic=1.0, Roughness=0.0))
        self.sup.select_only([obj])
        self.assertEqual(self.bpy.ops.prt.bake_transfer(order=3, mode='UNSHADOWED'), {'FINISHED'})
        warnings = self.shading.setup([obj], glossy=True)
        self.assertTrue(any("Roughness 0.00" in w and "shaded as roughness" in w for w in warnings), warnings)
        r = float(obj.material_slots[0].material[self.shading.LAYOUT_KEY].split("r")[-1])
        self.assertAlmostEqual(r, self.glossy.sharpest_roughness(3), places=3)

    def test_anisotropic_and_coat_are_reported(self):
        _, prt, warnings = self.setup_one(self.material(Roughness=0.5, Anisotropic=0.5, Coat_Weight=0.3))
        self.assertTrue(self.has_glossy(prt))
        for word in ("Anisotropic", "Coat"):
            self.assertTrue(any(word in w and "not modelled" in w for w in warnings), (word, warnings))

    def test_other_shaders(self):
        """A Glossy BSDF: diffuse only, said so; a Diffuse BSDF: diffuse, nothing to say."""
        for kind, message in (('ShaderNodeBsdfGlossy', "not a Principled BSDF"), ('ShaderNodeBsdfDiffuse', None)):
            with self.subTest(kind=kind):
                self.setUp()
                mat = self.material()
                tree = mat.node_tree
                node = tree.nodes.new(kind)
                tree.nodes.remove(tree.nodes["Principled BSDF"])
                tree.links.new(node.outputs[0], tree.nodes["Material Output"].inputs["Surface"])
                _, prt, warnings = self.setup_one(mat)
                self.assertFalse(self.has_glossy(prt))
                if message:
                    self.assertTrue(any(message in w for w in warnings), warnings)
                else:
                    self.assertEqual(warnings, [])

    def test_low_order_lighting_says_what_to_convert(self):
        _, prt, warnings = self.setup_one(self.material(**METAL), order=3)
        self.assertTrue(self.has_glossy(prt))
        self.assertTrue(any("only 3 SH bands" in w for w in warnings), warnings)


if __name__ == "__main__":
    unittest.main()

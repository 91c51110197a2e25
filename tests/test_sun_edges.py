"""Sun edges (#35): a light map's split-sun shadow edges are baked at 5x its resolution where they are
(``bake.transfer.sunedges``) and the material adds them, so a sun patch's edge is as clean as Cycles' at the finer density
while the SH transfer keeps its resolution. Checked against a Cycles image bake at 4x the light map's density: along
the patch's border (a band of 2 light-map texels) the error drops from 8.0% without the edge map (the staircase) to
2.1% with it (5.0.1; 0.36% at the fine texels' own density, 5x: the rest is a sharp edge looked up between fine
texels at another density), where the patch's inside is exact (0.08%: the ground is flat and lit by the sun alone);
the room's border against its inside is ``bench_room``'s."""

import math
import unittest

import numpy as np

import harness
import test_bake_support as sup
from test_lamps import sun_lamp
from test_lightmap import cycles_emit_bake, cycles_image_bake, plane_with_uv
from test_one_sided import awning
from test_robustness_support import reported
from test_shading import constant_sky


def _grow(mask, n):
    """``mask`` (R, R) grown by ``n`` texels (8 neighbours)."""
    for _ in range(n):
        P = np.pad(mask, 1)
        R = mask.shape[0]
        mask = np.any([P[1 + dy:R + 1 + dy, 1 + dx:R + 1 + dx] for dy in (-1, 0, 1) for dx in (-1, 0, 1)], axis=0)
    return mask


class EdgeTexelsTest(unittest.TestCase):
    """``sunedges.edge_texels``: a hard shadow edge is found (with its neighbours), a penumbra ten texels wide is
    left to the light map's own texels, and texels with the sun behind them or outside the islands count for
    nothing."""

    def test_hard_and_soft(self):
        E = harness.addon_module("bake.transfer.sunedges")
        R = 32
        x = (np.arange(R * R) % R).astype(float)
        cos = np.full((R * R, 1), 0.3)
        covered = np.ones(R * R, dtype=bool)
        hard = E.edge_texels(np.where(x < 12, 0.0, 0.3)[:, None], cos, covered, R).reshape(R, R)
        self.assertEqual(sorted(set(np.flatnonzero(hard.any(axis=0)))), [10, 11, 12, 13])
        self.assertTrue(hard[:, 10:14].all())
        ramp = np.clip((x - 8) / 10, 0, 1) * 0.3
        self.assertFalse(E.edge_texels(ramp[:, None], cos, covered, R).any())
        self.assertFalse(E.edge_texels(np.where(x < 12, 0.0, 0.3)[:, None], 0 * cos, covered, R).any())
        self.assertFalse(E.edge_texels(np.where(x < 12, 0.0, 0.3)[:, None], cos, x < 12, R).any())


class OddFactorTest(unittest.TestCase):
    """Why the factor is odd: the material adds two bilinear lookups, the light map's at R and the edges' at F R.
    With F odd every texel centre is a fine texel's centre, so between fine centres the coarse lookup is bilinear
    too and the sum is exactly the fine texels' bilinear lookup; with F even the coarse lookup bends between fine
    centres and the sum dips below it (the saw-tooth along the demo's sun patch)."""

    def test_coarse_lookup_is_bilinear_between_fine_centres(self):
        E = harness.addon_module("bake.transfer.sunedges")
        R = 8
        rng = np.random.default_rng(3)
        grid = rng.uniform(0, 1, (R * R, 1)) * (rng.uniform(0, 1, (R * R, 1)) > 0.5)    # steps, as at a shadow
        for F, exact in ((5, True), (3, True), (4, False)):
            RF = R * F
            at_fine = E.bilinear(grid, R, np.arange(RF * RF), F).reshape(RF, RF)
            fine_grid = at_fine.reshape(-1, 1)
            pts = rng.uniform(0.5, RF - 0.5, (4000, 2))                  # points in fine texel units
            got = _lookup(grid, R, pts / RF)
            via_fine = _lookup(fine_grid, RF, pts / RF)
            with self.subTest(F=F):
                gap = np.abs(got - via_fine).max()
                (self.assertLess if exact else self.assertGreater)(gap, 1e-9 if exact else 1e-3)


def _lookup(grid, R, uv):
    """The material's bilinear lookup of ``grid`` (R * R, C) at UVs (n, 2) (clamped to the outer texel centres)."""
    t = np.clip(uv, 0.5 / R, 1 - 0.5 / R) * R - 0.5
    i0 = np.clip(np.floor(t).astype(np.int64), 0, R - 1)
    i1 = np.minimum(i0 + 1, R - 1)
    f = t - i0
    G = np.asarray(grid, dtype=np.float64)
    fx, fy = f[:, :1], f[:, 1:]
    return ((G[i0[:, 1] * R + i0[:, 0]] * (1 - fx) + G[i0[:, 1] * R + i1[:, 0]] * fx) * (1 - fy)
            + (G[i1[:, 1] * R + i0[:, 0]] * (1 - fx) + G[i1[:, 1] * R + i1[:, 0]] * fx) * fy)


class SunEdgesTest(unittest.TestCase):
    R = 32                 # light-map texels (12.5 cm on the 4 m ground); the reference at 4 R
    ALBEDO = 0.8
    MODE = 'SHADOWED'

    def setUp(self):
        harness.ensure_addon()
        self.b = sup.bpy()
        constant_sky(self.b, 0.05, order=2)
        self.ground = plane_with_uv("Ground", size=4.0)
        self.ground.data.materials.append(sup.diffuse_material("ground", (self.ALBEDO,) * 3))
        self.panel = awning("Panel", height=1.0)
        self.panel.rotation_euler = (0.0, 0.0, math.radians(27.0))       # edges across the texel grid
        sun_lamp("Sun", elevation=65.0, azimuth=20.0, strength=3.0, color=(1.0, 1.0, 1.0), angle=0.5)
        self.b.context.view_layer.update()
        self.images = harness.addon_module("bake.store.images")
        self.edges = harness.addon_module("bake.transfer.sunedges")

    def shaded(self):
        """Bake the ground's light map, set up its material: (the material's lighting at 4 R (Cycles Emit bake of
        it, over the albedo), the bake's metadata, its report)."""
        sup.select_only([self.ground])
        result, text = reported(self.b.ops.prt.bake_transfer, mode=self.MODE, order=2, samples=128,
                                target='TEXELS', resolution=self.R)
        self.assertEqual(result, {'FINISHED'}, text)
        self.assertEqual(self.b.ops.prt.setup_shading(), {'FINISHED'})
        lit = cycles_emit_bake(self.ground, 4 * self.R, samples=1) / self.ALBEDO
        meta = self.images.read_meta(self.ground.data)
        self.assertEqual(self.b.ops.prt.remove_shading(), {'FINISHED'})
        return lit, meta, text

    def regions(self, ref):
        """(the patch's border band: within 2 light-map texels of the lit patch's edge; inside the patch beyond
        it) over the 4 R grid, from the reference's direct light."""
        RF = 4 * self.R
        lum = ref.sum(axis=1).reshape(RF, RF)
        lit = lum > 0.5 * (lum.max() + np.median(lum))
        edge = lit ^ _grow(lit, 1) | (~lit & _grow(lit, 1))
        band = _grow(edge, 2 * 4)
        return band.ravel(), (lit & ~band).ravel()

    def test_border_as_clean_as_inside(self):
        ref = cycles_image_bake(self.ground, 4 * self.R, samples=256)
        band, inside = self.regions(ref)
        self.assertGreater(int(inside.sum()), 500, "a sun patch with an inside")
        errors = {}
        for factor in (0, 5):          # (evaluated at 4x: between the fine texels' centres too)
            self.edges.FACTOR = factor
            try:
                lit, meta, _text = self.shaded()
            finally:
                self.edges.FACTOR = 5
            self.assertEqual(int(meta["edge_tiles"]), 1 if factor else 0)
            self.assertEqual("sun edges at 5x (160x160)" in _text, bool(factor), _text)
            errors[factor] = (sup.rel_rms(lit[band], ref[band]), sup.rel_rms(lit[inside], ref[inside]))
            print(f"\nsun edges {'5x' if factor else 'off'}: border band {100 * errors[factor][0]:.2f}%, inside the "
                  f"patch {100 * errors[factor][1]:.2f}% against Cycles at 4x the light map's density")
        self.assertLess(errors[5][0], 0.03)
        self.assertGreater(errors[0][0], 3.0 * errors[5][0])
        self.assertLess(abs(errors[5][1] - errors[0][1]), 0.005)    # the inside is the light map's own


class InterreflectedSunEdgesTest(SunEdgesTest):
    MODE = 'INTERREFLECTED'


if __name__ == "__main__":
    unittest.main()

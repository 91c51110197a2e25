"""The light maps' sun gradients (bake.transfer.sungrad): the fit's algebra on known radiance, then a bake's
gradients beside a sunlit floor, then what the glossy wall reflects with them against Cycles (test_glossy_lightmap)."""

import unittest

import numpy as np

import harness


def cosine_directions(n, count, rng):
    """``count`` cosine-distributed unit directions about the unit normal ``n``."""
    u1, u2 = rng.random(count), rng.random(count)
    r, phi = np.sqrt(u1), 2 * np.pi * u2
    local = np.stack([r * np.cos(phi), r * np.sin(phi), np.sqrt(1 - u1)], axis=1)
    t = np.cross(n, [0.0, 0.0, 1.0] if abs(n[2]) < 0.9 else [1.0, 0.0, 0.0])
    t /= np.linalg.norm(t)
    return local @ np.stack([t, np.cross(n, t), n])


class TestFit(unittest.TestCase):
    """One texel whose rays each hit a surface of their own, that surface's light known: the gradient is b1 and the
    tangent-plane quadratic Q of B(w) = b0 + b1 . w + w^T Q w, and 8 / (3 pi) of the light (and no quadratic) for a
    bright half-space below a wall."""

    @classmethod
    def setUpClass(cls):
        harness.ensure_addon()
        cls.sg = harness.addon_module("bake.transfer.sungrad")

    def gradient(self, n, radiance, count=1_000_000, seed=1):
        rng = np.random.default_rng(seed)
        w = cosine_directions(n, count, rng)
        B = radiance(w)                                        # the light each ray brings back (per unit albedo)
        er = np.zeros(count, np.int64)                         # one texel, row 0, after no vertices
        ec = np.arange(1, count + 1)                           # each ray's hit its own row
        weights = np.full((count, 3), 1.0 / count, np.float32)   # albedo 1, one ray in count
        X = np.zeros((count + 1, 3, 2))
        X[1:, :, 1] = B[:, None]                               # column 1: the sun's (column 0: an SH one)
        parts = [self.sg.toward(er, ec, weights, w, np.ones(count + 1, bool))]
        m = self.sg.moments(parts, X, range(1, 2), len(X))
        return self.sg.gradients(m, slice(0, 1), n[None, :])[0]

    def test_linear_radiance_comes_back(self):
        n = np.array([0.3, -0.5, 0.8]) / np.linalg.norm([0.3, -0.5, 0.8])
        b1 = np.array([0.7, 0.2, -0.4])
        b1 -= (b1 @ n) * n                                     # the tangential part is what the fit keeps
        g = self.gradient(n, lambda w: 1.0 + w @ (b1 + 0.9 * n))
        np.testing.assert_allclose(g[:3], b1, atol=0.015)   # 4 sigma of the estimate: 0.0035
        self.assertAlmostEqual(g[3], 0.9, delta=0.03)       # the normal part: 0.007
        np.testing.assert_allclose(g[4:], 0.0, atol=0.02)   # no quadratic part

    def test_quadratic_radiance_comes_back(self):
        """A light with a tangent-plane quadratic part, 1.5 + b1 . w + w^T Q w (Q n = 0, trace 0), over a tilted
        normal: Q's five stored components come back (4 sigma of the estimate: 0.012), b1 still."""
        n = np.array([0.3, -0.5, 0.8]) / np.linalg.norm([0.3, -0.5, 0.8])
        P = np.eye(3) - np.outer(n, n)
        Q = P @ np.array([[0.9, -0.4, 0.2], [-0.4, -0.3, 0.5], [0.2, 0.5, 0.1]]) @ P
        Q -= 0.5 * np.trace(Q) * P
        b1 = P @ np.array([0.2, 0.1, -0.3])
        g = self.gradient(n, lambda w: 1.5 + w @ b1 + np.einsum("ka,ab,kb->k", w, Q, w))
        np.testing.assert_allclose(g[4:], [Q[0, 0], Q[1, 1], Q[0, 1], Q[0, 2], Q[1, 2]], atol=0.012)
        np.testing.assert_allclose(g[:3], b1, atol=0.015)

    def test_a_bright_floor_below_a_wall(self):
        n = np.array([1.0, 0.0, 0.0])                          # a wall facing +X, the floor's light below it
        g = self.gradient(n, lambda w: np.where(w[:, 2] < 0, 2.0, 0.0))
        np.testing.assert_allclose(g, [0.0, 0.0, -2.0 * 8 / (3 * np.pi), 0.0] + [0.0] * 5, atol=0.02)

    def entries(self, rng, rows, V, count):
        """``count`` directional entries of rows ``rows`` (in runs, row order), hitting random rows of V."""
        er = np.sort(rng.choice(rows, count))
        d = rng.normal(size=(count, 3))
        d /= np.linalg.norm(d, axis=1, keepdims=True)
        grey = rng.random(count).astype(np.float32) + 0.1
        wd = np.concatenate([d * grey[:, None], grey[:, None]], axis=1).astype(np.float32)
        return er.astype(np.int32), rng.integers(0, V, count).astype(np.int32), wd

    def glossy(self, rng, er, V, S):
        """A gather's glossy sun reflection entries for rows ``er`` (4 columns, shares, A_g, r) and their rays."""
        E = len(er)
        d = rng.normal(size=(E, 3))
        return ((er, rng.integers(0, V, (E, 4)), rng.random((E, 4)).astype(np.float32),
                 rng.random((E, 3)).astype(np.float32), rng.random((E, S)).astype(np.float32)),
                (d / np.linalg.norm(d, axis=1, keepdims=True)).astype(np.float32))

    def reference(self, parts, glossy, X, cols, X0, suns):
        """The moments summed entry by entry in float64 (np.add.at), from the module docstring's definitions."""
        V, S = len(X), len(cols)
        m = np.zeros((V, S, 10))

        def add(rows, unit, weight, B):
            f = np.concatenate([unit * weight[:, None], weight[:, None]] +
                               [(unit[:, i] * unit[:, j] * weight)[:, None] for i, j in self.sg._PAIRS], axis=1)
            np.add.at(m, rows, f[:, None, :] * B[:, :, None])
        lum = X[:, :, list(cols)].mean(axis=1)
        for er, ec, wd in parts:
            w = wd[:, 3].astype(np.float64)
            add(er, wd[:, :3] / w[:, None], w, lum[ec])
        G = min(suns, S)
        x0 = X0[:, :, list(cols)[:G]].mean(axis=1)
        for (gr, gc, sh, Ag, r), gd in glossy:
            seen = sum(sh[:, j, None] * x0[gc[:, j]] for j in range(4))
            B = np.zeros((len(gr), S))
            B[:, :G] = Ag.mean(axis=1)[:, None] * r[:, :G] * seen
            add(gr, gd.astype(np.float64), np.ones(len(gr)), B)
        return m

    def test_moments_in_threads_by_part_or_by_column(self):
        """The moments of a bake's chunks (each its own rows), with glossy sun reflection entries: by part or by
        column, in 1-3 threads, blocks of 7 entries or 8,192, the same bits, and the sums of their definitions; a
        row in two parts is summed by column."""
        P = harness.addon_module("bake.transfer.parallel")
        rng = np.random.default_rng(3)
        V, cols, suns = 400, range(5, 8), 2
        X, X0 = rng.random((V, 3, 8)), rng.random((V, 1, 8))
        split = np.sort(rng.choice(np.arange(1, 300), 5, replace=False))
        rows = np.split(np.arange(300), split)
        parts = [self.entries(rng, r, V, 40 * len(r)) for r in rows]
        glossy = [self.glossy(rng, p[0], V, len(cols)) for p in parts]
        self.assertTrue(self.sg._one_part_per_row(parts, glossy, V))
        want = self.reference(parts, glossy, X, cols, X0, suns)
        by_part = self.sg._one_part_per_row
        got = []
        for threads, block, mode in ((1, 8192, by_part), (2, 7, by_part), (3, 8192, by_part),
                                     (2, 8192, lambda *a: False), (1, 7, lambda *a: False)):
            with self.subTest(threads=threads, block=block, by_part=mode is by_part):
                for obj, name, value in ((P, "THREADS", threads), (self.sg, "BLOCK", block),
                                         (self.sg, "_one_part_per_row", mode)):
                    self.addCleanup(setattr, obj, name, getattr(obj, name))
                    setattr(obj, name, value)
                index, m = self.sg.moments(parts, X, cols, V, glossy, X0, suns)
                np.testing.assert_array_equal(index, np.where(np.arange(V) < 300, np.arange(V), -1))
                np.testing.assert_allclose(m, want[:300], rtol=1e-5, atol=1e-5 * np.abs(want).max())   # float32 entries
                got.append(m)
        for m in got[1:]:
            np.testing.assert_array_equal(m, got[0])
        shared = [parts[0], (np.concatenate([parts[1][0], parts[0][0][:1]]),) + parts[1][1:]] + parts[2:]
        self.assertFalse(by_part(shared, glossy, V))

    def test_only_the_wanted_rows_are_kept(self):
        rng = np.random.default_rng(0)
        er, ec = np.array([0, 1, 2, 2]), np.array([3, 3, 3, 3])
        w = np.ones((4, 3), np.float32)
        d = cosine_directions(np.array([0.0, 0.0, 1.0]), 4, rng)
        r, c, wd = self.sg.toward(er, ec, w, d, np.array([False, False, True, False]))
        np.testing.assert_array_equal(r, [2, 2])
        np.testing.assert_allclose(wd[:, :3], d[2:], rtol=1e-6)
        np.testing.assert_allclose(wd[:, 3], 1.0)


class TestBake(unittest.TestCase):
    """A wall beside a floor in a Sun lamp's light, both light-mapped: the wall's gradient points down, toward the
    sunlit floor, by about 8 / (3 pi) of its bounced sun light near the floor; stored after the light's values."""

    def test_wall_beside_a_sunlit_floor(self):
        harness.ensure_addon()
        import bpy
        import test_bake_support as sup
        harness.reset()
        wall, floor = sup.wall_beside_floor(0.0, 60.0, 0.0, 3.0, 8, sup.diffuse_material("dark", (0.1, 0.1, 0.1)))
        sup.select_only([wall, floor])
        self.assertEqual(bpy.ops.prt.bake_transfer(order=2, mode='INTERREFLECTED', bounces=1, samples=256,
                                                   target='TEXELS', resolution=16, texel_density=0.0), {'FINISHED'})
        images = harness.addon_module("bake.store.images")
        atlas_values, meta = images.read_transfer(bpy, wall.data)
        self.assertEqual(meta["sun_gradients"], 1)
        atlas = images.atlas_of(meta)
        pixels = [images.image_pixels(bpy.data.images[n]) for n in meta["images"]]
        values = atlas.unpack(pixels, *images.decode_of(meta))
        k = 3 * (4 + 1)                                        # RGB order 2 and one lamp column
        self.assertEqual(values.shape[1], 4 * atlas.tiles)
        grad, sun = values[:, k:k + 4], values[:, 3 * 4:3 * 4 + 3].mean(axis=1)
        normal = np.array([1.0, 0.0, 0.0])                     # the wall faces +X (toward the floor's middle)
        world = np.asarray(wall.matrix_world)[:3, :3]
        if (world @ np.array([0.0, 0.0, 1.0])) @ normal < 0:
            normal = -normal
        lit = sun > 0.5 * sun.max()
        print(f"wall beside a sunlit floor: gradient {grad[lit].mean(axis=0).round(3)}, sun column "
              f"{sun[lit].mean():.3f}")
        self.assertGreater(lit.sum(), 10)
        down = -grad[lit][:, 2]
        self.assertTrue(np.all(np.abs(grad[lit][:, :3] @ normal) < 1e-3))     # tangential
        self.assertGreater(float(np.median(down)), 0.0)                # toward the floor


def random_views(rng, N):
    """(normals (N, 3), view cosines (N,), mirror directions (N, 3)) of random views above random normals."""
    n = rng.normal(size=(N, 3))
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    v = rng.normal(size=(N, 3)) + 2 * n
    v /= np.linalg.norm(v, axis=1, keepdims=True)
    return n, np.sum(n * v, axis=1), 2 * np.sum(n * v, axis=1)[:, None] * n - v


class TestSummed(unittest.TestCase):
    """Relit vertices' gradients are summed under the suns' fluxes before shading (``vertex_store.fill_values``;
    docs/gltf.md, sunGradients.summed): the same as the light maps' per-sun formula for suns of one color, the
    values after the emission's three."""

    def test_summed_is_per_sun_for_suns_of_one_color(self):
        harness.ensure_addon()
        fmt = harness.addon_module("bake.export.format")
        rng = np.random.default_rng(4)
        N, suns = 40, 3
        n, mu, R = random_views(rng, N)
        ext = {"channels": 3, "order": 2, "columns": [{"sun": s} for s in range(suns)], "emission": True}
        grads = rng.normal(size=(N, suns, 9))
        t = np.concatenate([np.full((N, 3 * (4 + suns) + 3), 7.0), grads.reshape(N, -1)], axis=1)
        gl = {"occlusion": {"t": [0.5]}, "sunGradients": {"columns": suns, "values": 9, "g1": [0.7], "q": [0.3]}}
        tint = np.array([1.0, 0.8, 0.6])
        F = np.array([2.0, 0.5, 1.0])[:, None] * tint                   # one color, three strengths
        per_sun = fmt._gradient_fill(gl, t, ext, F, n, R, mu)
        x, y, z = R.T
        A = np.stack([x * x - z * z, y * y - z * z, 2 * x * y, 2 * x * z, 2 * y * z], axis=1)
        d = n + 0.5 * (R - n)
        d /= np.linalg.norm(d, axis=1, keepdims=True)
        dn = 0.7 * np.sum(d * n, axis=1) - 2 / 3
        along = 0.7 * np.einsum("isk,ik->is", grads[..., :3], d) + grads[..., 3] * dn[:, None]
        along += 0.3 * np.einsum("isk,ik->is", grads[..., 4:], A)
        np.testing.assert_allclose(per_sun, along @ F, atol=1e-12)       # after the emission's values
        gl["sunGradients"]["summed"] = True
        np.testing.assert_allclose(fmt._gradient_fill(gl, t, ext, F, n, R, mu), per_sun, rtol=1e-5, atol=1e-5)
        F2 = F * np.array([[1.0, 1.0, 1.0], [1.0, 0.2, 0.2], [0.2, 0.2, 1.0]])      # three colors: the sum's own
        summed = fmt._gradient_fill(gl, t, ext, F2, n, R, mu)
        gl["sunGradients"].pop("summed")
        self.assertGreater(float(np.abs(summed - fmt._gradient_fill(gl, t, ext, F2, n, R, mu)).max()), 1e-3)


class TestOlderBakes(unittest.TestCase):
    """Light maps baked before the quadratic part hold four values per sun and no ``sun_gradient_values``: the
    documented formula reads them at that stride, and Set Up shades them with the linear part alone."""

    def test_formula_reads_four_values_per_sun(self):
        harness.ensure_addon()
        fmt = harness.addon_module("bake.export.format")
        rng = np.random.default_rng(3)
        N, suns = 50, 2
        n, mu, R = random_views(rng, N)
        ext = {"channels": 3, "order": 2, "columns": [{"sun": 0}, {"sun": 1}]}
        k0 = 3 * (4 + suns)
        lin, quad = rng.normal(size=(N, suns, 4)), rng.normal(size=(N, suns, 5))
        old = np.concatenate([np.zeros((N, k0)), lin.reshape(N, -1)], axis=1)
        new = np.concatenate([np.zeros((N, k0)), np.concatenate([lin, quad], axis=2).reshape(N, -1)], axis=1)
        gl = {"occlusion": {"t": [0.5]}, "sunGradients": {"columns": suns, "g1": [0.7]}}
        F = np.array([[1.0, 2.0, 3.0], [0.5, 0.5, 0.5]])
        a = fmt._gradient_fill(gl, old, ext, F, n, R, mu)                       # no "values": four per sun
        gl["sunGradients"].update(values=9, q=[0.3])
        b = fmt._gradient_fill(gl, new, ext, F, n, R, mu)
        x, y, z = R.T
        A = np.stack([x * x - z * z, y * y - z * z, 2 * x * y, 2 * x * z, 2 * y * z], axis=1)
        np.testing.assert_allclose(b - a, 0.3 * np.einsum("isk,ik->is", quad, A) @ F, atol=1e-12)

    def test_set_up_shades_a_light_map_without_the_quadratic(self):
        harness.ensure_addon()
        import bpy
        import test_bake_support as sup
        harness.reset()
        mat = bpy.data.materials.new("glossy wall")
        if bpy.app.version < (5, 0, 0):
            mat.use_nodes = True
        mat.node_tree.nodes["Principled BSDF"].inputs["Roughness"].default_value = 0.4
        wall, floor = sup.wall_beside_floor(0.1, 40.0, 20.0, 4.0, 8, mat)
        sup.select_only([wall, floor])
        self.assertEqual(bpy.ops.prt.bake_transfer(order=2, mode='INTERREFLECTED', bounces=1, samples=64,
                                                   target='TEXELS', resolution=16, texel_density=0.0), {'FINISHED'})
        outputs = {}
        for older in (False, True):
            if older:                    # what a bake before the quadratic part records (its one sun's four
                del wall.data["prt"]["sun_gradient_values"]     # values come first either way)
                self.assertEqual(bpy.ops.prt.remove_shading(), {'FINISHED'})
            sup.select_only([wall, floor])
            self.assertEqual(bpy.ops.prt.setup_shading(glossy=True), {'FINISHED'})
            tree = wall.active_material.node_tree
            group = next(n.node_tree for n in tree.nodes if n.bl_idname == 'ShaderNodeGroup' and
                         n.node_tree is not None and "Sun0 Gradient" in n.node_tree.interface.items_tree)
            outputs[older] = {s.name for s in group.interface.items_tree if s.name.startswith("Sun0 Gradient")}
        self.assertEqual(outputs[False], {"Sun0 Gradient", "Sun0 Gradient N", "Sun0 Gradient Q", "Sun0 Gradient QB"})
        self.assertEqual(outputs[True], {"Sun0 Gradient", "Sun0 Gradient N"})

"""Denoising the Monte Carlo part of vertex transfer (bake/transfer/denoise.py): the filter's numbers, then bakes against a
many-ray bake and Cycles (a dense ground, and a low-poly ground where shadow edges fall between vertices)."""

import math
import unittest

import numpy as np

import harness
import test_bake_support as sup
import test_lightmap


def grid_triangles(n):
    """Triangles of an n x n vertex grid (row-major)."""
    idx = np.arange(n * n).reshape(n, n)
    a, b, c, d = idx[:-1, :-1].ravel(), idx[1:, :-1].ravel(), idx[:-1, 1:].ravel(), idx[1:, 1:].ravel()
    return np.concatenate([np.stack([a, b, d], 1), np.stack([a, d, c], 1)])


class DenoiseCase(unittest.TestCase):
    @classmethod
    def setUpClass(cls):
        harness.ensure_addon()
        cls.D = harness.addon_module("bake.transfer.denoise")
        cls.T = harness.addon_module("bake.transfer.engine")
        cls.VS = harness.addon_module("bake.store.vertex_store")


class TestFilter(DenoiseCase):
    def test_edges(self):
        E = self.D.edges(np.array([[0, 1, 2], [0, 2, 3], [2, 2, 3]]))
        self.assertEqual(E.tolist(), [[0, 1], [0, 2], [0, 3], [1, 2], [2, 3]])

    def test_variance_bound_against_monte_carlo(self):
        """noise_variance against the empirical variance of the occluded estimate (1/N) sum_occluded y(w) over
        2,000 seeds, cosine rays, the lower half-space z < 0.3 occluded: the bound holds and is within 2x."""
        sh = harness.addon_module("sh")
        rng = np.random.default_rng(1)
        N, order, runs = 64, 4, 2000
        est, hits = np.zeros((runs, order * order)), np.zeros(runs)
        for r in range(runs):
            u1, u2 = rng.random((2, N))
            s, phi = np.sqrt(u1), 2 * np.pi * u2
            d = np.stack([s * np.cos(phi), s * np.sin(phi), np.sqrt(1 - u1)], 1)
            occ = d[:, 2] < 0.3
            est[r] = sh.basis(d[occ], order).sum(axis=0) / N if occ.any() else 0.0
            hits[r] = occ.sum()
        empirical = est.var(axis=0).sum()
        bound = float(self.D.noise_variance(np.array([hits.mean()]), np.array([N]), order * order)[0])
        self.assertGreaterEqual(bound, empirical)
        self.assertLess(bound, 2.0 * empirical)

    def test_noise_is_averaged_and_a_real_edge_kept(self):
        """A flat 40 x 40 grid whose true residual is 0 on the left half and 1 (20 sigma) on the right, plus
        Gaussian noise of the stated variance: the noise's RMS drops by more than 1.33x away from the edge, and the
        two columns at the edge keep their means within 0.1 (a plain average would move them by ~0.25)."""
        n, K = 40, 9
        rng = np.random.default_rng(3)
        truth = np.zeros((n, n, K))
        truth[:, n // 2:, :] = 1.0 / math.sqrt(K)       # |step| = 1 over the K coefficients
        var = np.full(n * n, 0.05 ** 2)                   # summed over K: sigma = 0.05 per vertex
        R = truth.reshape(-1, K) + rng.normal(scale=0.05 / math.sqrt(K), size=(n * n, K))
        normals = np.tile([0.0, 0.0, 1.0], (n * n, 1))
        out = self.D.filter_residual(R, var, self.D.edges(grid_triangles(n)), normals)
        err_in = np.linalg.norm((R - truth.reshape(-1, K)).reshape(n, n, K)[:, :n // 2 - 3], axis=2)
        err_out = np.linalg.norm((out - truth.reshape(-1, K)).reshape(n, n, K)[:, :n // 2 - 3], axis=2)
        self.assertLess(np.sqrt(np.mean(err_out ** 2)), 0.75 * np.sqrt(np.mean(err_in ** 2)))
        o = out.reshape(n, n, K)
        left, right = np.linalg.norm(o[:, n // 2 - 1], axis=1).mean(), np.linalg.norm(o[:, n // 2], axis=1).mean()
        self.assertLess(left, 0.1)
        self.assertGreater(right, 0.9)

    def test_noise_free_region_stays_exact(self):
        """Vertices with no occluded ray (R = 0, no noise) more than ITERATIONS edges from any noisy vertex stay
        exactly 0 (the filter moves a value only by what a neighbour's noise explains)."""
        n, K = 12, 4
        R = np.zeros((n, n, K))
        var = np.zeros((n, n))
        R[:, 8:] = np.random.default_rng(2).normal(scale=0.1, size=(n, 4, K))
        var[:, 8:] = 0.01
        out = self.D.filter_residual(R.reshape(-1, K), var.ravel(), self.D.edges(grid_triangles(n)),
                                     np.tile([0, 0, 1.0], (n * n, 1))).reshape(n, n, K)
        reach = self.D.ITERATIONS                       # each pass reaches one edge further
        self.assertTrue(np.all(out[:, :8 - reach] == 0.0))
        self.assertTrue(np.any(out[:, 8 - reach] != 0.0))

    def test_pieces_change_nothing(self):
        """The filter works in pieces of FILTER_CHUNK values (memory), in threads: any piece size and thread count
        gives the same bits."""
        rng = np.random.default_rng(5)
        texels = np.sort(rng.choice(57 * 57, 2500, replace=False))
        E = self.D.grid_edges(texels, 57, True)
        R = rng.normal(size=(len(texels), 13)).astype(np.float32)
        var, normals = 50.0 * (0.5 + rng.random(len(texels))), np.tile([0, 0, 1.0], (len(texels), 1))
        whole = self.D.filter_residual(R, var, E, normals, 3, 0.25)
        self.assertGreater(np.abs(whole - R).max(), 0.1)
        P = harness.addon_module("bake.transfer.parallel")
        saved = self.D.FILTER_CHUNK, P.THREADS
        try:
            for chunk, threads in ((1, 1), (7, 2), (650, 3), (650, 1), (10_000, 2), (100_000, 3)):
                self.D.FILTER_CHUNK, P.THREADS = chunk, threads
                np.testing.assert_array_equal(self.D.filter_residual(R, var, E, normals, 3, 0.25), whole)
        finally:
            self.D.FILTER_CHUNK, P.THREADS = saved

    def test_no_noise_no_change(self):
        R = np.random.default_rng(0).normal(size=(16, 4))
        out = self.D.filter_residual(R, np.zeros(16), self.D.edges(grid_triangles(4)), np.tile([0, 0, 1.0], (16, 1)))
        self.assertIs(out, R)


class TestTexelNeighbours(DenoiseCase):
    """Light-map neighbours (denoise.grid_edges, texel_edges, lightmap.usable_neighbours): pure numpy."""

    def test_grid_edges(self):
        """On a full 3 x 3 grid: 12 edges in the 4-neighbourhood, 20 with the diagonals, each pair once, every pair
        one texel apart (L-infinity); texels missing from the grid have no edges."""
        texels = np.arange(9)
        for diag, count in ((False, 12), (True, 20)):
            E = self.D.grid_edges(texels, 3, diag)
            self.assertEqual(len(E), count)
            self.assertEqual(len({tuple(sorted(e)) for e in E.tolist()}), count)
            i, j = texels % 3, texels // 3
            self.assertTrue(np.all(np.maximum(abs(i[E[:, 0]] - i[E[:, 1]]), abs(j[E[:, 0]] - j[E[:, 1]])) == 1))
        E = self.D.grid_edges(np.array([0, 2, 8]), 3, True)      # corners of a 3 x 3 grid: no neighbours
        self.assertEqual(len(E), 0)
        E = self.D.grid_edges(np.array([2, 3]), 3, True)         # end of one row, start of the next: not neighbours
        self.assertEqual(len(E), 0)

    def test_islands_apart_in_3d_are_no_neighbours(self):
        """Two 4 x 8 islands side by side in UV (columns 0-3 and 4-7 of an 8 x 8 map), 10 cm texels: the same
        surface (continuous positions) gives edges across the seam; the second island moved 3 m away gives none,
        and the edges inside the islands stay. Unusable texels lose their edges."""
        R, size = 8, 0.1
        texels = np.arange(R * R)
        i, j = texels % R, texels // R
        flat = np.stack([i * size, j * size, np.zeros(R * R)], axis=1)
        apart = flat + np.where(i >= 4, 3.0, 0.0)[:, None] * np.array([0.0, 0.0, 1.0])
        sizes, usable = np.full(R * R, size), np.ones(R * R, bool)
        E_all = self.D.texel_edges(texels, R, flat, sizes, usable)
        E_apart = self.D.texel_edges(texels, R, apart, sizes, usable)

        def across(E):
            return int(np.count_nonzero((i[E[:, 0]] >= 4) != (i[E[:, 1]] >= 4)))
        self.assertEqual(len(E_all), len(self.D.grid_edges(texels, R)))
        self.assertEqual(across(E_all), 8 + 2 * 7)            # 8 rows: 8 straight and 2 x 7 diagonal pairs
        self.assertEqual(across(E_apart), 0)
        self.assertEqual(len(E_apart), len(E_all) - across(E_all))
        usable[10] = False
        E = self.D.texel_edges(texels, R, flat, sizes, usable)
        self.assertFalse(np.any(E == 10))
        self.assertEqual(len(E), len(E_all) - 8)                 # an inner texel has 8 neighbours

    def test_usable_neighbours_drop_back_faced_texels(self):
        """Texels whose rays hit back faces (more than lightmap.BACKFACE_LIMIT) lose their edges; the normals are
        the texels' own, zero for texels without a sample."""
        LM = harness.addon_module("bake.transfer.lightmap")
        TS = harness.addon_module("bake.store.texel_store")
        smp = harness.addon_module("bake.transfer.points")
        s = smp.Samples(LM.KIND, 4, [True, True, True, False], np.zeros((3, 3)), np.tile([0, 0, 1.0], (3, 1)),
                        [0, 1, 2], np.ones(3))
        s.neighbours = np.array([[0, 1], [1, 2], [2, 0]])
        E, normals = LM.usable_neighbours(s, np.array([0.0, LM.BACKFACE_LIMIT + 0.01, 0.05, 0.0]))
        self.assertEqual(E.tolist(), [[2, 0]])
        self.assertEqual(normals.tolist(), [[0, 0, 1.0]] * 3 + [[0, 0, 0]])


class TestGathered(DenoiseCase):
    """The gathered (bounced) part's noise estimate: bounce.bounce_steps' second moment, denoise.gathered_variance."""

    def test_variance_against_monte_carlo(self):
        """G = (1/N) sum_k f_k over N = 48 rays, 30% of which hit (f_k = albedo x a random transfer per channel):
        the mean of gathered_variance over 4,000 draws is within 5% of G's empirical variance (summed)."""
        rng = np.random.default_rng(4)
        N, K, runs = 48, 9, 4000
        albedo = np.array([0.8, 0.5, 0.2])
        G, var = np.zeros((runs, 3, K)), np.zeros(runs)
        for r in range(runs):
            hit = rng.random(N) < 0.3
            f = albedo[None, :, None] * (0.5 + rng.normal(size=(N, 1, K))) * hit[:, None, None]
            G[r] = f.mean(axis=0)
            M = np.einsum("nck,nck->c", f, f)[None] / N
            var[r] = self.D.gathered_variance(G[r][None], M, np.array([N]))[0]
        empirical = G.var(axis=0).sum()
        self.assertLess(abs(var.mean() / empirical - 1.0), 0.05, (var.mean(), empirical))

    def test_second_moment_bounds_the_rays(self):
        """Two rows gather from a triangle's corners (bounce.entry_weights, as the gather builds them): the second
        moment M the bounce hands its ``smooth`` hook equals sum_k albedo^2 sum_c bc_c |X_c|^2 / S, which bounds
        (1/S) sum_k |albedo sum_c bc_c X_c|^2 and equals it where the ray hits a corner; X is T0 + the gather."""
        B = harness.addon_module("bake.transfer.bounce")
        rng = np.random.default_rng(6)
        V, K, S = 5, 4, 4.0
        T0 = rng.normal(size=(V, K))
        # rays: (row, corners (3,), barycentric (3,), albedo (3,))
        rays = [(0, (2, 3, 4), (0.2, 0.3, 0.5), (0.9, 0.5, 0.1)), (0, (2, 3, 4), (0.6, 0.2, 0.2), (0.7, 0.7, 0.7)),
                (1, (2, 3, 4), (1.0, 0.0, 0.0), (0.5, 0.6, 0.7))]
        key = np.concatenate([np.int64(r) * V + np.array(c) for r, c, _b, _a in rays])
        alb = np.repeat(np.array([a for *_x, a in rays]), 3, axis=0)
        share = np.concatenate([np.array(b) / S for _r, _c, b, _a in rays])
        w, w2, uniq = B.entry_weights(key, alb, share)
        seen = []

        def smooth(b, G, M):
            seen.append((b, M.copy()))
            return G
        steps = B.bounce_steps(T0, [(uniq // V, uniq % V, w, w2, np.zeros(0, np.int64), np.zeros((0, 3)))], 1,
                               smooth)
        X = self._drain(steps)
        self.assertEqual([b for b, _m in seen], [1])
        M = seen[0][1]
        for row in (0, 1):
            mine = [(np.array(b), np.array(a), list(c)) for r, c, b, a in rays if r == row]
            bound = sum(a ** 2 * sum(bi * T0[ci] @ T0[ci] for bi, ci in zip(b, c)) for b, a, c in mine) / S
            exact = sum(a ** 2 * ((b @ T0[c]) @ (b @ T0[c])) for b, a, c in mine) / S
            np.testing.assert_allclose(M[row], bound, rtol=1e-12)
            np.testing.assert_allclose(X[row, :, :], T0[row] + sum(np.outer(a, b @ T0[c]) for b, a, c in mine) / S,
                                       rtol=1e-12)
            self.assertTrue(np.all(M[row] >= exact - 1e-12))
            if row == 1:
                np.testing.assert_allclose(M[row], exact, rtol=1e-12)
        self.assertTrue(np.all(M[2:] == 0.0))

    @staticmethod
    def _drain(steps):
        while True:
            try:
                next(steps)
            except StopIteration as stop:
                return stop.value


class TestBakes(DenoiseCase):
    def scene(self, cuts):
        import bpy
        scene = harness.reset()
        sup.setup_world(scene)
        sphere = sup.uv_sphere(radius=0.5, location=(0, 0, 0.8), segments=16, rings=8)
        ground = sup.grid("Ground", size=4.0, cuts=cuts)
        bpy.context.view_layer.update()
        return bpy, ground, sphere

    def lighting(self, bpy, ground, samples, denoise, seed=0):
        s = self.T.BakeSettings(order=3, samples=samples, adaptive=False, denoise=denoise, seed=seed)
        self.T.bake(bpy.context, [ground], s)
        return sup.prt_lighting(ground)

    def test_dense_ground_closer_to_many_rays(self):
        """A 41 x 41 ground under a hovering sphere, 32 rays: denoised, the error against a 2,048-ray bake is under
        70% of the plain bake's."""
        bpy, ground, _s = self.scene(40)
        ref = self.lighting(bpy, ground, 2048, False, seed=5)
        plain = self.lighting(bpy, ground, 32, False)
        dn = self.lighting(bpy, ground, 32, True)
        e_plain, e_dn = sup.rel_rms(plain, ref), sup.rel_rms(dn, ref)
        self.assertLess(e_dn, 0.7 * e_plain, (e_plain, e_dn))

    def test_vertices_at_a_sharp_shadow_edge(self):
        """A 2 x 2 m slab 4 cm above the 41 x 41 ground, its edge 5 cm from a vertex column: the lighting jumps from
        ~0.02 to ~1.4 within 10 cm. On the vertices next to the edge (an edge of the mesh across which the 2,048-ray
        bake's lighting changes by more than 0.2) the denoised 32-ray bake is closer to the 2,048-ray bake than the
        plain one (measured 3.5% against 4.3%; the hovering sphere's soft shadow cannot tell: there a plain neighbour
        average wins), and over the ground under 0.85x (0.74x). A plain average across the edge: 31% there."""
        import bpy
        sup.setup_world(harness.reset())
        ground = sup.grid("Ground", size=4.0, cuts=40)

        def build(bm, bmesh):
            bmesh.ops.create_cube(bm, size=1.0)
            bmesh.ops.scale(bm, vec=(2.0, 2.0, 0.02), verts=bm.verts)
            bmesh.ops.translate(bm, vec=(-0.95, 0.05, 0.05), verts=bm.verts)
        sup.bmesh_object("Slab", build)
        bpy.context.view_layer.update()
        ref = self.lighting(bpy, ground, 2048, False, seed=5)
        plain, dn = self.lighting(bpy, ground, 32, False), self.lighting(bpy, ground, 32, True)
        E = np.array([e.vertices[:] for e in ground.data.edges])
        lum = ref.mean(axis=1)
        jump = np.abs(lum[E[:, 0]] - lum[E[:, 1]])
        self.assertGreater(jump.max(), 1.0, "the slab must cast a sharp edge")
        near = np.zeros(len(lum), dtype=bool)
        near[E[jump > 0.2].ravel()] = True
        self.assertGreater(near.sum(), 100)                # 175 of 1,681
        e_plain, e_dn = sup.rel_rms(plain[near], ref[near]), sup.rel_rms(dn[near], ref[near])
        print(f"\nsharp edge, {near.sum()} vertices: plain {100 * e_plain:.2f}%, denoised {100 * e_dn:.2f}% "
              f"against 2,048 rays")
        self.assertLess(e_dn, e_plain)
        self.assertLess(sup.rel_rms(dn, ref), 0.85 * sup.rel_rms(plain, ref))

    def test_low_poly_ground_against_cycles(self):
        """A 9 x 9 ground (50 cm between vertices) under the sphere: the shadow's edge falls between vertices, where
        a plain neighbour average would blur it; denoised stays within 0.3 points of the plain bake against Cycles."""
        bpy, ground, _s = self.scene(8)
        ref = sup.cycles_bake(ground, samples=128)
        plain_lit, dn_lit = self.lighting(bpy, ground, 256, False), self.lighting(bpy, ground, 256, True)
        plain, dn = sup.rel_rms(plain_lit, ref), sup.rel_rms(dn_lit, ref)
        self.assertLess(dn, plain + 0.003, (plain, dn))
        moved = sup.rel_rms(dn_lit, plain_lit)          # the filter ran (with it off this test passed as well)
        print(f"\nlow-poly ground: plain {100 * plain:.2f}%, denoised {100 * dn:.2f}% vs Cycles; denoised vs plain "
              f"{100 * moved:.2f}%")
        self.assertGreater(moved, 1e-4)


class TestBouncedBakes(DenoiseCase):
    """Interreflected bakes whose light is mostly bounced: the gathered part denoised (bounces minus bounce 0 of the
    same seed, so bounce 0's own denoising is left out) against a 2,048-ray bake, a real edge of bounced light, and
    Cycles."""

    def box(self):
        """A closed 2 m box, 12 x 12 faces a side, normals in, an opening of 1 m x 1 m in its top: the floor under
        it is lit by the sky, everything else mostly by light bounced off the floor."""
        import bpy
        scene = harness.reset()
        sup.setup_world(scene)

        def build(bm, bmesh):
            bmesh.ops.create_cube(bm, size=2.0)
            bmesh.ops.subdivide_edges(bm, edges=bm.edges[:], cuts=11, use_grid_fill=True)
            bmesh.ops.reverse_faces(bm, faces=bm.faces[:])
            hole = [f for f in bm.faces if f.calc_center_median().z > 0.99 and f.calc_center_median().x > 0.0
                    and abs(f.calc_center_median().y) < 0.5]
            bmesh.ops.delete(bm, geom=hole, context='FACES')
        box = sup.bmesh_object("Box", build, mat=sup.diffuse_material("Plaster", (0.8, 0.75, 0.7)))
        for p in box.data.polygons:
            p.use_smooth = False
        bpy.context.view_layer.update()
        return bpy, box

    def lighting(self, bpy, ob, samples, denoise, bounces, seed=0):
        s = self.T.BakeSettings(order=3, samples=samples, mode='INTERREFLECTED', bounces=bounces, adaptive=False,
                                denoise=denoise, seed=seed)
        self.T.bake(bpy.context, [ob], s)
        bpy.context.view_layer.update()          # (the albedo measurement's temporary objects are gone)
        return sup.prt_lighting(ob)

    def bounced(self, bpy, ob, samples, denoise, seed=0, bounces=2):
        """(lighting, its bounced part: the lighting minus the same bake's bounce 0)."""
        full = self.lighting(bpy, ob, samples, denoise, bounces, seed)
        return full, full - self.lighting(bpy, ob, samples, denoise, 0, seed)

    def test_box_closer_to_many_rays(self):
        """The box at 32 rays, 2 bounces, against a 2,048-ray bake: denoised, the bounced part's error is under 0.8x
        the plain bake's (measured 0.68x) and under 0.95x that of a bake whose bounce 0 alone is denoised (0.90x:
        here most of the bounced noise comes from the noisy direct light of the floor under the opening, shared by
        neighbours); the whole lighting's error under 0.7x the plain bake's (0.54x)."""
        bpy, box = self.box()
        ref, ref_b = self.bounced(bpy, box, 2048, False, seed=5)
        plain, plain_b = self.bounced(bpy, box, 32, False)
        dn, dn_b = self.bounced(bpy, box, 32, True)
        saved = self.D.GATHER_ITERATIONS
        self.D.GATHER_ITERATIONS = 0                  # bounce 0 denoised, the gathered part not
        try:
            _t, only0_b = self.bounced(bpy, box, 32, True)
        finally:
            self.D.GATHER_ITERATIONS = saved
        e_plain, e_dn, e_only0 = (sup.rel_rms(x, ref_b) for x in (plain_b, dn_b, only0_b))
        self.assertLess(e_dn, 0.8 * e_plain, (e_plain, e_dn))
        self.assertLess(e_dn, 0.95 * e_only0, (e_only0, e_dn))
        self.assertLess(sup.rel_rms(dn, ref), 0.7 * sup.rel_rms(plain, ref))

    def test_box_against_cycles(self):
        """The box at 64 rays and 4 bounces against Cycles Direct + Indirect (4 diffuse bounces, 256 spp): denoised
        under 0.8x the plain bake's error (measured 8.7% against 13.2%)."""
        bpy, box = self.box()
        ref = sup.cycles_bake(box, samples=256, passes=frozenset({'DIRECT', 'INDIRECT'}))
        plain = sup.rel_rms(self.lighting(bpy, box, 64, False, 4), ref)
        dn = sup.rel_rms(self.lighting(bpy, box, 64, True, 4), ref)
        self.assertLess(dn, 0.8 * plain, (plain, dn))

    def test_edge_of_bounced_light_survives(self):
        """A 41 x 41 ground (10 cm between vertices) with a 1 m high, 3 m long wall standing between two vertex
        columns: its face toward -x is black, toward +x white, so the ground's bounced light jumps from ~0 to ~0.33
        between the two columns. At 32 rays the denoised bounced light is closer to a 2,048-ray bake's than the plain
        bake's (0.59x: here bounce 0's denoising alone changes nothing), the black side stays under 0.02 (a plain
        neighbour average gives 0.09) and the jump keeps 90% of the 2,048-ray bake's (a plain average keeps 41%)."""
        import bpy
        scene = harness.reset()
        sup.setup_world(scene)
        ground = sup.grid("Ground", size=4.0, cuts=40, mat=sup.diffuse_material("Grey", (0.5, 0.5, 0.5)))

        def slab(x0, x1):
            def build(bm, bmesh):
                bmesh.ops.create_cube(bm, size=1.0)
                bmesh.ops.scale(bm, vec=(x1 - x0, 3.0, 1.0), verts=bm.verts)
                bmesh.ops.translate(bm, vec=((x0 + x1) / 2, 0.0, 0.5), verts=bm.verts)
            return build
        for name, x0, x1, color in (("Dark", 0.03, 0.05, (0.02,) * 3), ("Bright", 0.05, 0.07, (0.9,) * 3)):
            ob = sup.bmesh_object(name, slab(x0, x1), mat=sup.diffuse_material(name, color))
            for p in ob.data.polygons:
                p.use_smooth = False
        bpy.context.view_layer.update()
        co = np.array([v.co[:] for v in ground.data.vertices])
        mid = np.abs(co[:, 1]) < 1.0
        left, right = mid & np.isclose(co[:, 0], 0.0), mid & np.isclose(co[:, 0], 0.1)
        _r, ref = self.bounced(bpy, ground, 2048, False, seed=5)
        _d, dn = self.bounced(bpy, ground, 32, True)
        _p, plain = self.bounced(bpy, ground, 32, False)
        self.assertLess(sup.rel_rms(dn, ref), 0.7 * sup.rel_rms(plain, ref))
        ref, dn = ref.mean(axis=1), dn.mean(axis=1)
        self.assertLess(ref[left].mean(), 0.01)
        self.assertGreater(ref[right].mean(), 0.25)
        self.assertLess(dn[left].mean(), 0.02, dn[left].mean())
        self.assertGreater(dn[right].mean() - dn[left].mean(), 0.9 * (ref[right].mean() - ref[left].mean()))


class TestLightMapBakes(DenoiseCase):
    """Light maps denoised (texels over their grid neighbours on the same surface) against many-ray light maps."""

    R = 32

    def setUp(self):
        import bpy
        self.bpy = bpy
        self.scene = harness.reset()
        sup.setup_world(self.scene)
        self.LM = harness.addon_module("bake.transfer.lightmap")
        self.TS = harness.addon_module("bake.store.texel_store")
        self.L = harness.addon_module("bake.lighting.lighting").scene_lighting(self.scene)

    def plane(self, name, size=4.0):
        self.bpy.ops.mesh.primitive_plane_add(size=size)
        ob = self.bpy.context.active_object
        ob.name = name
        return ob

    def texel_lighting(self, ob, samples, denoise, seed=0, R=None):
        """The lighting of the bake's own values (float32, before the light-map images round bands 2+ to 8 bits
        per tile: a tile's scale depends on every texel in it)."""
        s = self.T.BakeSettings(order=3, samples=samples, adaptive=False, denoise=denoise, seed=seed)
        result = self.T.bake(self.bpy.context, [ob], s, light_maps=self.LM.LightMaps([ob.name], R or self.R))
        _stored, meta = self.TS.read_transfer(ob.data)
        values = result.objects[0].values[:, :meta["channels"] * meta["order"] ** 2]
        return self.VS.vertex_lighting(values, meta, self.L)

    def test_plane_under_sphere_closer_to_many_rays(self):
        """The tests' 4 x 4 m ground under a hovering sphere, a 32 x 32 light map at 32 rays: denoised, the error
        against a 1,024-ray light map is under 0.7x the plain one's (measured 0.55x; bench_texel_denoise at 64 x 64:
        2.93% -> 1.50%)."""
        ground = self.plane("Ground")
        sup.uv_sphere(location=(0.3, 0.5, 0.9), radius=0.6, segments=32, rings=16)
        self.bpy.context.view_layer.update()
        ref = self.texel_lighting(ground, 1024, False, seed=5)
        plain, dn = self.texel_lighting(ground, 32, False), self.texel_lighting(ground, 32, True)
        e_plain, e_dn = sup.rel_rms(plain, ref), sup.rel_rms(dn, ref)
        self.assertLess(e_dn, 0.7 * e_plain, (e_plain, e_dn))
        self.assertGreater(e_plain, 0.01)                          # there is noise to take out
        self.assert_like_cycles(ground, ref, dn)

    def assert_like_cycles(self, ground, ref, dn):
        """The many-ray reference and the denoised map against an independent one: Cycles' Diffuse image bake of the
        ground (row 0 = v 0, as the light map's texels), so a bug both bakes share (texels in the wrong place, a
        flip) does not pass as agreement; the same bake flipped in V is far from it."""
        R = self.R
        ground.data.materials.append(sup.diffuse_material("Grey"))
        cyc = test_lightmap.cycles_image_bake(ground, R, samples=128)
        flip = cyc.reshape(R, R, 3)[::-1].reshape(-1, 3)
        e_ref, e_dn, e_flip = sup.rel_rms(ref, cyc), sup.rel_rms(dn, cyc), sup.rel_rms(ref, flip)
        print(f"\nagainst Cycles: 1024 rays {100 * e_ref:.2f}%, denoised 32 rays {100 * e_dn:.2f}%, "
              f"flipped {100 * e_flip:.2f}%")
        self.assertLess(e_ref, min(0.02, 0.25 * e_flip))         # measured 0.82%
        self.assertLess(e_dn, min(0.035, 0.25 * e_flip))         # measured 1.76%

    def test_sharp_shadow_edge_keeps_its_jump(self):
        """A 4 x 2 m cover 5 cm above the half x < 0 of the ground: the lighting jumps from ~0 to ~0.5 of the open
        sky's within a texel or two of x = 0 (12.5 cm texels). At 32 rays the denoised light map keeps 95% of the
        1,024-ray jump between the columns two texels either side of the edge (measured 99.7%) and is closer to the
        reference than the plain one over the map (2.08% -> 1.97%); within four columns of the edge it is up to 1.25x
        farther (measured 2.77% -> 3.26%: the edge column, half occluded, is pulled toward its dark neighbour by what
        the noise bound, made for independent rays, allows; stratified rays are less noisy than that)."""
        ground = self.plane("Ground")

        def cover(bm, bmesh):
            bmesh.ops.create_cube(bm, size=1.0)
            bmesh.ops.scale(bm, vec=(2.0, 4.0, 0.02), verts=bm.verts)
            bmesh.ops.translate(bm, vec=(-1.0, 0.0, 0.06), verts=bm.verts)
        sup.bmesh_object("Cover", cover)
        self.bpy.context.view_layer.update()
        R = self.R
        ref, plain, dn = (self.texel_lighting(ground, n, d, seed) for n, d, seed in
                          ((1024, False, 5), (32, False, 0), (32, True, 0)))
        col = [x.mean(axis=1).reshape(R, R)[4:-4].mean(axis=0) for x in (ref, plain, dn)]   # per column (x)
        lo, hi = R // 2 - 3, R // 2 + 2                              # two texels either side of the edge's column
        jump_ref, jump_dn = col[0][hi] - col[0][lo], col[2][hi] - col[2][lo]
        self.assertGreater(jump_ref, 0.3 * col[0][-1])
        band = slice(R // 2 - 4, R // 2 + 4)
        near = np.zeros((R, R), bool)
        near[:, band] = True
        e_dn, e_plain = sup.rel_rms(dn, ref), sup.rel_rms(plain, ref)
        self.assertGreater(jump_dn, 0.95 * jump_ref, (jump_ref, jump_dn))
        self.assertLess(e_dn, e_plain, (e_plain, e_dn))
        self.assertLess(sup.rel_rms(dn, ref, near.ravel()), 1.25 * sup.rel_rms(plain, ref, near.ravel()))
        # The reference's columns against Cycles' Diffuse image bake of the ground (independent of the add-on): the
        # edge where Cycles has it and as high; the denoised map's columns two texels either side of it too.
        ground.data.materials.append(sup.diffuse_material("Grey"))
        cyc = test_lightmap.cycles_image_bake(ground, R, samples=128).mean(axis=1).reshape(R, R)[4:-4].mean(axis=0)
        print(f"\ncolumns {lo}, {hi} against Cycles: {col[0][lo]:.4f} / {cyc[lo]:.4f}, {col[0][hi]:.4f} / "
              f"{cyc[hi]:.4f}; worst column {np.abs(col[0] - cyc).max() / cyc.max():.4f} of the brightest")
        self.assertLess(float(np.abs(col[0] - cyc).max()), 0.04 * float(cyc.max()))          # measured 2.1%
        either_side = [lo, hi]
        self.assertLess(float(np.abs(col[2][either_side] - cyc[either_side]).max()), 0.03 * float(cyc.max()))

    def test_islands_adjacent_in_uv_apart_in_3d_do_not_mix(self):
        """One object, two 2 x 2 m quads side by side in UV (u < 0.5 and u > 0.5): A on the ground under a sphere
        (noisy occlusion up to the seam), B 2 m up and 3 m aside, facing up, that sees only sky: B's texels keep their
        exact analytic transfer (the plain bake's, to float precision) while A's are filtered; its texels next to
        the seam in UV are 3D neighbours of none of B's."""
        def build(bm, bmesh):
            uv = bm.loops.layers.uv.new("UVMap")
            for (x0, y0, z), (u0, u1) in (((-1.0, -1.0, 0.0), (0.0, 0.5)), ((-1.0, 4.0, 2.0), (0.5, 1.0))):
                vs = [bm.verts.new((x0 + dx, y0 + dy, z)) for dx, dy in ((0, 0), (2, 0), (2, 2), (0, 2))]
                f = bm.faces.new(vs)
                for loop, (a, c) in zip(f.loops, ((u0, 0.0), (u1, 0.0), (u1, 1.0), (u0, 1.0))):
                    loop[uv].uv = (a, c)
        ob = sup.bmesh_object("Islands", build)
        sup.uv_sphere(location=(0.6, 0.0, 0.7), radius=0.5, segments=32, rings=16)
        self.bpy.context.view_layer.update()
        R = self.R
        plain, dn = self.texel_lighting(ob, 64, False), self.texel_lighting(ob, 64, True)
        u = (np.arange(R * R) % R + 0.5) / R
        a_side, b_side = u < 0.5, u > 0.5
        np.testing.assert_allclose(dn[b_side], plain[b_side], rtol=1e-5, atol=1e-6)
        seam_a = np.isclose(u, 0.5 - 0.5 / R)
        self.assertGreater(np.abs(dn[a_side] - plain[a_side]).max(), 1e-3)    # A is filtered (noisy up to the seam)
        self.assertGreater(np.abs(dn[seam_a] - plain[seam_a]).max(), 1e-4)


if __name__ == "__main__":
    unittest.main()

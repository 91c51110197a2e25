"""Light maps: texel samples from UV maps (rasterizer, dilation, Blender meshes), float image storage, texel bakes."""

import math
import os
import unittest

import numpy as np

import harness
import test_bake_support as sup


def texels():
    return harness.addon_module('bake.scene.texels')


QUAD = np.array([[[0.25, 0.25], [0.75, 0.25], [0.75, 0.75]],
                 [[0.25, 0.25], [0.75, 0.75], [0.25, 0.75]]])


def brute_coverage(uv, R, sub=16):
    """Which texels' squares overlap the triangles, by point sampling each texel on a sub x sub grid (an
    independent, slow rasterizer): (R * R,) bool."""
    s = (np.arange(sub) + 0.5) / sub
    out = np.zeros(R * R, dtype=bool)
    for t in np.asarray(uv, float) * R:
        a, b, c = t
        den = (b[0] - a[0]) * (c[1] - a[1]) - (c[0] - a[0]) * (b[1] - a[1])
        i0, i1 = int(max(0, math.floor(t[:, 0].min()))), int(min(R - 1, math.floor(t[:, 0].max())))
        j0, j1 = int(max(0, math.floor(t[:, 1].min()))), int(min(R - 1, math.floor(t[:, 1].max())))
        for j in range(j0, j1 + 1):
            for i in range(i0, i1 + 1):
                px = (i + s)[None, :].repeat(sub, 0).ravel()
                py = (j + s)[:, None].repeat(sub, 1).ravel()
                v = ((px - a[0]) * (c[1] - a[1]) - (c[0] - a[0]) * (py - a[1])) / den
                w = ((b[0] - a[0]) * (py - a[1]) - (px - a[0]) * (b[1] - a[1])) / den
                if np.any((v > 0) & (w > 0) & (v + w < 1)):
                    out[j * R + i] = True
    return out


class RasterizerTest(unittest.TestCase):
    """The numpy rasterizer against analytic cases and an independent point-sampling rasterizer."""

    @classmethod
    def setUpClass(cls):
        harness.ensure_addon()

    def test_quad_texel_centres(self):
        # R = 8: the quad spans texel coordinates [2, 6): texels 2..5 in each direction, centres all inside.
        r = texels().rasterize(QUAD, 8, reach=0.5)
        cols, rows = r.texels % 8, r.texels // 8
        self.assertEqual(sorted(set(cols.tolist())), [2, 3, 4, 5])
        self.assertEqual(sorted(set(rows.tolist())), [2, 3, 4, 5])
        self.assertEqual(len(r), 16)
        self.assertFalse(r.border.any())
        self.assertEqual(r.overlaps, 0)              # the shared diagonal is no overlap
        # Each sample point (barycentric in its triangle) is the texel centre.
        p = np.einsum("nk,nkj->nj", r.bary, QUAD[r.tri])
        np.testing.assert_allclose(p, np.stack([(cols + 0.5) / 8, (rows + 0.5) / 8], 1), atol=1e-12)

    def test_border_texels_clamped_into_the_triangle(self):
        # R = 7: the quad spans [1.75, 5.25) texels: 5 x 5 texels overlap it, the outer ring's centres lie outside.
        r = texels().rasterize(QUAD, 7, reach=0.5)
        self.assertEqual(len(r), 25)
        cols, rows = r.texels % 7, r.texels // 7
        ring = (cols == 1) | (cols == 5) | (rows == 1) | (rows == 5)
        np.testing.assert_array_equal(r.border, ring)
        p = np.einsum("nk,nkj->nj", r.bary, QUAD[r.tri])
        centre = np.stack([(cols + 0.5) / 7, (rows + 0.5) / 7], 1)
        # Clamped: the nearest point of the quad, i.e. the centre clipped to [0.25, 0.75]^2.
        np.testing.assert_allclose(p, np.clip(centre, 0.25, 0.75), atol=1e-12)
        self.assertTrue((r.bary >= 0).all())

    def test_reach_covers_what_bilinear_lookups_read(self):
        # Reach 1 texel (the default): also the ring of texels whose centres lie within one texel of the quad.
        r = texels().rasterize(QUAD, 8)
        cols, rows = r.texels % 8, r.texels // 8
        self.assertEqual((cols.min(), cols.max(), rows.min(), rows.max(), len(r)), (1, 6, 1, 6, 36))
        np.testing.assert_array_equal(r.border, (cols == 1) | (cols == 6) | (rows == 1) | (rows == 6))

    def test_coverage_matches_point_sampling(self):
        rng = np.random.default_rng(3)
        uv = rng.uniform(0.05, 0.95, size=(12, 3, 2))
        for R in (16, 23):
            r = texels().rasterize(uv, R, reach=0.5)
            ref = brute_coverage(uv, R)
            cov = r.covered()
            # Nothing point sampling finds is missed; what it misses (slivers of a triangle's corner or edge,
            # thinner than 1/16 texel) is rare and always next to texels it found.
            self.assertEqual(int(np.count_nonzero(ref & ~cov)), 0)
            extra = np.flatnonzero(cov & ~ref)
            self.assertLessEqual(len(extra), cov.sum() // 20)
            grown = texels().dilate(ref[:, None].astype(float), ref, margin=1)[1]
            self.assertTrue(grown[extra].all())

    def test_seam_every_texel_once(self):
        # Two islands sharing a seam line at u = 0.5 in UV (and one texel row of the other island across).
        left = np.array([[[0.1, 0.1], [0.5, 0.1], [0.5, 0.9]], [[0.1, 0.1], [0.5, 0.9], [0.1, 0.9]]])
        right = left + [0.4, 0.0]
        uv = np.concatenate([left, right])
        r = texels().rasterize(uv, 20)
        self.assertEqual(len(np.unique(r.texels)), len(r.texels))
        self.assertEqual(r.overlaps, 0)
        # Texel column 9 (centre u = 0.475) belongs to the left island, column 10 (u = 0.525) to the right one.
        col = r.texels % 20
        self.assertTrue(np.all(r.tri[col == 9] < 2))
        self.assertTrue(np.all(r.tri[col == 10] >= 2))

    def test_overlaps_counted(self):
        r = texels().rasterize(np.concatenate([QUAD, QUAD]), 8)
        self.assertEqual(r.overlaps, 12)            # the 16 texels minus the 4 centres on the diagonal

    def test_chunks_and_threads_change_nothing(self):
        """Overlapping triangles (texels two of them score alike) rasterized in chunks of any size, in the bake's
        threads (1-3) or without: the same texels, triangles, barycentrics and counts."""
        T, P = texels(), harness.addon_module("bake.transfer.parallel")
        rng = np.random.default_rng(8)
        uv = np.concatenate([rng.uniform(0.05, 0.95, size=(40, 3, 2)), np.concatenate([QUAD] * 3)])
        whole = T.rasterize(uv, 40)
        self.assertGreater(whole.overlaps, 50)
        saved = T.CHUNK_CANDIDATES, P.THREADS
        try:
            for chunk, threads, pool in ((1, 1, P), (97, 2, P), (500, 3, P), (500, 2, None), (1 << 21, 3, P)):
                T.CHUNK_CANDIDATES, P.THREADS = chunk, threads
                r = T.rasterize(uv, 40, pool=pool)
                for name in ("texels", "tri", "bary", "border"):
                    np.testing.assert_array_equal(getattr(r, name), getattr(whole, name), err_msg=f"{name} {chunk}")
                self.assertEqual(r.overlaps, whole.overlaps)
        finally:
            T.CHUNK_CANDIDATES, P.THREADS = saved

    def test_uv_problems(self):
        uv = np.concatenate([QUAD, [[[0.1, 0.1], [0.2, 0.2], [0.3, 0.3]]], [[[np.nan, 0], [1, 0], [1, 1]]]])
        bad, zero = texels().uv_problems(uv)
        np.testing.assert_array_equal(bad, [False, False, False, True])
        np.testing.assert_array_equal(zero, [False, False, True, False])
        _, zero = texels().uv_problems(uv, area3d=[1, 1, 0, 1])      # a degenerate face: no problem
        self.assertFalse(zero.any())

    def test_resolution_limits(self):
        T = texels()
        for bad in (0, -1, 65536, "x"):
            with self.assertRaises(T.TexelError) as cm:
                T.check_resolution(bad)
            self.assertIn("resolution", str(cm.exception).lower())
        self.assertEqual(T.check_resolution(512), 512)


class DilationTest(unittest.TestCase):

    @classmethod
    def setUpClass(cls):
        harness.ensure_addon()

    def test_margin_and_values(self):
        R = 12
        known = np.zeros((R, R), bool)
        known[4:8, 4:8] = True
        vals = np.zeros((R * R, 2))
        vals[known.ravel()] = [3.0, -2.0]
        out, kn = texels().dilate(vals, known.ravel(), margin=2)
        kn = kn.reshape(R, R)
        expect = np.zeros((R, R), bool)
        expect[2:10, 2:10] = True                     # 8-neighbour growth: 2 texels each way
        np.testing.assert_array_equal(kn, expect)
        np.testing.assert_allclose(out[kn.ravel()], np.tile([3.0, -2.0], (64, 1)))   # a constant stays constant
        np.testing.assert_array_equal(out[~kn.ravel()], 0.0)

    def test_passes_against_a_per_texel_loop(self):
        """Islands touching the image's edges, random values: every pass's fill is the mean of the texel's known
        8-neighbours (computed here texel by texel), and only the texels next to known ones are filled."""
        R, C, margin = 11, 3, 3
        rng = np.random.default_rng(5)
        known = rng.random((R, R)) < 0.08
        known[0, :3] = known[-1, -2:] = True
        vals = rng.normal(size=(R * R, C))
        out, kn = texels().dilate(vals, known.ravel(), margin=margin)
        img = np.where(known[..., None], vals.reshape(R, R, C), 0.0)
        kref = known.copy()
        for _ in range(margin):
            grown = kref.copy()
            nxt = img.copy()
            for y in range(R):
                for x in range(R):
                    if kref[y, x]:
                        continue
                    nb = [(j, i) for j in range(y - 1, y + 2) for i in range(x - 1, x + 2)
                          if 0 <= j < R and 0 <= i < R and kref[j, i]]
                    if nb:
                        nxt[y, x] = np.mean([img[j, i] for j, i in nb], axis=0)
                        grown[y, x] = True
            img, kref = nxt, grown
        np.testing.assert_array_equal(kn, kref.ravel())
        self.assertFalse(kref.all())                 # the margin stopped it before the map filled
        np.testing.assert_allclose(out, img.reshape(R * R, C), rtol=1e-12, atol=1e-12)

    def test_invalid_texels_filled_from_neighbours(self):
        R = 16
        known = np.ones((R, R), bool)
        known[5:11, 5:11] = False                     # a 6 x 6 hole (a wall on the ground)
        y, x = np.mgrid[0:R, 0:R]
        vals = (x + 0.0).reshape(-1, 1)               # a ramp: filled values lie between the hole's neighbours
        need = ~known.ravel()
        out, kn = texels().dilate(vals, known.ravel(), margin=0, need=need)
        self.assertTrue(kn.all())
        hole = out.reshape(R, R)[5:11, 5:11]
        self.assertTrue(np.all((hole >= 4) & (hole <= 11)))
        np.testing.assert_array_equal(out.reshape(R, R)[known], vals.reshape(R, R)[known])


def plane_with_uv(name="Plane", size=2.0, location=(0, 0, 0)):
    """A 4-vertex plane (bpy.ops.mesh.primitive_plane_add): UV [0, 1]^2 over [-s/2, s/2]^2."""
    b = sup.bpy()
    b.ops.mesh.primitive_plane_add(size=size, location=location)
    ob = b.context.active_object
    ob.name = name
    return ob


class TexelSamplesTest(unittest.TestCase):
    """Samples of Blender meshes: positions and normals from the evaluated mesh, errors for bad UVs."""

    def setUp(self):
        harness.ensure_addon()
        self.scene = harness.reset()

    def dg(self):
        b = sup.bpy()
        return b.context.evaluated_depsgraph_get()

    def test_plane_positions(self):
        ob = plane_with_uv(size=2.0, location=(1.0, 2.0, 0.5))
        s = texels().texel_samples(ob, self.dg(), 8)
        self.assertEqual(len(s), 64)
        cols, rows = s.texels % 8, s.texels // 8
        u, v = (cols + 0.5) / 8, (rows + 0.5) / 8
        np.testing.assert_allclose(s.positions, np.stack([2 * u - 1 + 1.0, 2 * v - 1 + 2.0, np.full_like(u, 0.5)], 1),
                                   atol=1e-6)
        np.testing.assert_allclose(s.normals, np.tile([0, 0, 1.0], (64, 1)), atol=1e-6)
        self.assertEqual(s.uv_map, "UVMap")

    def test_flat_and_smooth_normals(self):
        b = sup.bpy()
        b.ops.mesh.primitive_uv_sphere_add(segments=12, ring_count=6, radius=1.0)
        ob = b.context.active_object
        for smooth in (False, True):
            for p in ob.data.polygons:
                p.use_smooth = smooth
            ob.data.update()
            s = texels().texel_samples(ob, self.dg(), 48)
            self.assertTrue(s.valid.all())
            radial = s.positions / np.linalg.norm(s.positions, axis=1, keepdims=True)
            cosang = np.einsum("ij,ij->i", s.normals, radial)
            if smooth:
                # Interpolated vertex normals: close to radial everywhere (a 12-segment sphere).
                self.assertGreater(cosang.min(), 0.97)
            else:
                # Face normals: constant per triangle, and not radial away from the face centres.
                me = ob.data
                me.calc_loop_triangles()
                fn = np.array([me.polygons[t.polygon_index].normal[:] for t in me.loop_triangles])
                dots = np.abs(s.normals @ fn.T).max(axis=1)
                self.assertGreater(dots.min(), 1 - 1e-5)
                self.assertLess(cosang.min(), 0.97)

    def test_custom_normals(self):
        ob = plane_with_uv()
        me = ob.data
        tilted = np.array([0.6, 0.0, 0.8])
        if hasattr(me, "use_auto_smooth"):
            me.use_auto_smooth = True
        me.normals_split_custom_set([tuple(tilted)] * len(me.loops))
        s = texels().texel_samples(ob, self.dg(), 4)
        np.testing.assert_allclose(s.normals, np.tile(tilted, (len(s), 1)), atol=1e-3)

    def test_texel_density(self):
        # 8 texels per metre: a 2 m plane (UV [0, 1]^2) gets 16 x 16 texels, a 4 m one with half its UV square 23.
        small = plane_with_uv("Small", size=2.0)
        big = plane_with_uv("Big", size=4.0, location=(5, 0, 0))
        me = big.data
        uv = np.empty(len(me.loops) * 2, np.float32)
        me.uv_layers["UVMap"].data.foreach_get("uv", uv)
        uv[0::2] *= 0.5                                      # u in [0, 0.5]: half the texels per metre in u
        me.uv_layers["UVMap"].data.foreach_set("uv", uv)
        me.update()
        T = texels()
        self.assertEqual(T.texel_samples(small, self.dg(), 0, density=8.0).resolution, 16)
        self.assertEqual(T.texel_samples(big, self.dg(), 0, density=8.0).resolution, math.ceil(8 * 4 / 0.5 ** 0.5))
        with self.assertRaises(T.TexelError) as cm:
            T.texel_samples(big, self.dg(), 0, density=1e4)
        self.assertIn("texels per metre", str(cm.exception))

    def test_no_uv_map(self):
        ob = sup.grid("Bare", cuts=1)
        with self.assertRaises(texels().TexelError) as cm:
            texels().texel_samples(ob, self.dg(), 8)
        msg = str(cm.exception)
        self.assertIn("'Bare'", msg)
        self.assertIn("UV", msg)
        self.assertIn("Unwrap", msg)

    def test_missing_uv_name(self):
        ob = plane_with_uv()
        with self.assertRaises(texels().TexelError) as cm:
            texels().texel_samples(ob, self.dg(), 8, uv_map="Lightmap")
        self.assertIn("'Lightmap'", str(cm.exception))
        self.assertIn("'UVMap'", str(cm.exception))

    def test_render_active_uv_map(self):
        ob = plane_with_uv()
        me = ob.data
        second = me.uv_layers.new(name="Second")
        uv = np.empty(len(me.loops) * 2, np.float32)
        me.uv_layers["UVMap"].data.foreach_get("uv", uv)
        second.data.foreach_set("uv", (uv * 0.5).astype(np.float32))      # the lower-left quarter
        second.active_render = True
        me.update()
        s = texels().texel_samples(ob, self.dg(), 8)
        self.assertEqual(s.uv_map, "Second")
        self.assertEqual(len(s), 25)           # 4 x 4 texels inside, and the ring within one texel of it

    def test_nan_and_zero_area_uvs(self):
        for kind in ("nan", "zero"):
            harness.reset()
            ob = plane_with_uv()
            me = ob.data
            uv = np.empty(len(me.loops) * 2, np.float32)
            me.uv_layers["UVMap"].data.foreach_get("uv", uv)
            uv[:] = np.nan if kind == "nan" else 0.5
            me.uv_layers["UVMap"].data.foreach_set("uv", uv)
            me.update()
            with self.assertRaises(texels().TexelError) as cm:
                texels().texel_samples(ob, self.dg(), 8)
            self.assertIn("'Plane'", str(cm.exception))
            self.assertIn("NaN" if kind == "nan" else "zero area", str(cm.exception))


# ----------------------------------------------------------------------------------------------------------------
# Texel bakes

def cycles_image_bake(obj, R, samples=128, passes=frozenset({'DIRECT'}), diffuse_bounces=4):
    """Cycles Diffuse (``passes``, no Color) image bake of obj over its active UV map: (R * R, 3), row 0 = v 0."""
    b = sup.bpy()
    scene = b.context.scene
    scene.render.engine = 'CYCLES'
    c = scene.cycles
    c.device, c.samples, c.use_denoising, c.seed = 'CPU', samples, False, 1
    c.diffuse_bounces = diffuse_bounces
    c.max_bounces = max(c.max_bounces, diffuse_bounces)
    if hasattr(c, "use_adaptive_sampling"):
        c.use_adaptive_sampling = False
    img = b.data.images.new("cycles_ref", R, R, alpha=True, float_buffer=True, is_data=True)
    added = []
    for m in obj.data.materials:
        n = m.node_tree.nodes.new('ShaderNodeTexImage')
        n.image = img
        m.node_tree.nodes.active = n
        added.append((m, n))
    try:
        sup.select_only([obj])
        r = b.ops.object.bake(type='DIFFUSE', pass_filter=set(passes), target='IMAGE_TEXTURES', margin=0)
        assert r == {'FINISHED'}, r
        px = np.empty(R * R * 4, np.float32)
        img.pixels.foreach_get(px)
    finally:
        for m, n in added:
            m.node_tree.nodes.remove(n)
        b.data.images.remove(img)
    return px.reshape(-1, 4)[:, :3].astype(np.float64)


def floor_lighting(obj, occluder, R, order, L, rays=2048, seed=5):
    """The SH floor of an order, computed independently of the add-on's bake: at each texel centre of a planar,
    [0, 1]^2-UV-mapped ``obj`` (position from the UV by its corners), visibility of ``rays`` jittered-stratified
    cosine-weighted directions against ``occluder``'s own BVH, plain estimator T = (1/N) sum V y(w), lighting T . L
    truncated to ``order``: what an exact order-``order`` transfer gives. (R * R, 3)."""
    me = obj.data
    uv = np.array([me.uv_layers.active.data[lp.index].uv[:] for lp in me.loops])
    co = np.array([(obj.matrix_world @ me.vertices[lp.vertex_index].co)[:] for lp in me.loops])
    # The plane's affine map uv -> position from three of its corners.
    A = np.linalg.lstsq(np.c_[uv, np.ones(len(uv))], co, rcond=None)[0]
    i = (np.arange(R) + 0.5) / R
    U, V = np.meshgrid(i, i)                                  # rows: v
    P = np.c_[U.ravel(), V.ravel(), np.ones(R * R)] @ A
    return floor_at(P, occluder, order, L, rays, seed)


def floor_at(P, occluder, order, L, rays=2048, seed=5, lift=0.0, normals=None):
    """The SH floor of an order (:func:`floor_lighting`) at world points ``P`` (N, 3) of a surface facing +Z or
    ``normals`` (N, 3), ray origins lifted ``lift`` along the normal (points on the occluder itself). (N, 3)."""
    from mathutils import Vector
    from mathutils.bvhtree import BVHTree
    sh = harness.addon_module('sh')
    dg = sup.bpy().context.evaluated_depsgraph_get()
    bvh = BVHTree.FromObject(occluder, dg)
    Mo = occluder.matrix_world.inverted()
    P = np.asarray(P, dtype=np.float64)
    Nz = np.tile([0.0, 0.0, 1.0], (len(P), 1)) if normals is None else np.asarray(normals, dtype=np.float64)
    P = P + lift * Nz
    rng = np.random.default_rng(seed)
    # Jittered-stratified cosine-weighted directions (Malley: uniform disc points lifted to the hemisphere).
    nr = int(round(np.sqrt(rays / 2)))
    a, b = np.meshgrid((np.arange(nr) + 0.5) / nr, (np.arange(2 * nr) + 0.5) / (2 * nr))
    u1 = (a.ravel() + rng.uniform(-0.5, 0.5, a.size) / nr) ** 1.0
    u2 = b.ravel() + rng.uniform(-0.5, 0.5, b.size) / (2 * nr)
    r, phi = np.sqrt(u1), 2 * np.pi * u2
    D = np.stack([r * np.cos(phi), r * np.sin(phi), np.sqrt(np.maximum(0, 1 - u1))], 1)   # about the normal: +Z
    rays = len(D)
    Y = sh.basis(D, order) if normals is None else None
    n2 = order * order
    T = np.zeros((len(P), n2))
    Ml = np.array(Mo)
    for k, p in enumerate(P):
        Dk = D if normals is None else D @ _frame(Nz[k])
        Yk = Y if normals is None else sh.basis(Dk, order)
        lp = Ml[:3, :3] @ p + Ml[:3, 3]
        vis = np.array([bvh.ray_cast(Vector(lp), Vector(Ml[:3, :3] @ d))[0] is None for d in Dk])
        T[k] = (Yk * vis[:, None]).sum(axis=0) / rays            # pdf cos/pi: T = (1/N) sum V y
    return T @ L[:n2]


def _frame(n):
    """Rows: a tangent, a bitangent and the unit normal ``n`` (3, 3): local +Z directions times it are about n."""
    n = n / np.linalg.norm(n)
    t = np.cross(n, [1.0, 0.0, 0.0] if abs(n[0]) < 0.9 else [0.0, 1.0, 0.0])
    t /= np.linalg.norm(t)
    return np.stack([t, np.cross(n, t), n])


def vertex_lighting_at_texels(obj, lighting, R):
    """What the render shows of per-vertex lighting at the texel centres: barycentric over each UV triangle."""
    me = obj.data
    me.calc_loop_triangles()
    i = (np.arange(R) + 0.5) / R
    U, V = np.meshgrid(i, i)
    p = np.c_[U.ravel(), V.ravel()]
    out = np.full((R * R, 3), np.nan)
    for t in me.loop_triangles:
        a, b, c = (np.array(me.uv_layers.active.data[li].uv[:]) for li in t.loops)
        m = np.c_[b - a, c - a]
        vw = np.linalg.solve(m, (p - a).T).T
        bc = np.c_[1 - vw.sum(1), vw]
        inside = (bc >= -1e-9).all(1)
        out[inside] = bc[inside] @ lighting[list(t.vertices)]
    return out


class TexelBakeCase(unittest.TestCase):
    """A 4-vertex ground (UV [0, 1]^2) under a hovering sphere, in the band-limited world."""

    R = 24

    @classmethod
    def setUpClass(cls):
        harness.ensure_addon()
        cls.T = harness.addon_module('bake.transfer.engine')
        cls.VS = harness.addon_module('bake.store.vertex_store')
        cls.lm = harness.addon_module('bake.transfer.lightmap')
        cls.texel_store = harness.addon_module('bake.store.texel_store')
        cls.targets = harness.addon_module('bake.transfer.targets')
        cls.images = harness.addon_module('bake.store.images')

    def setUp(self):
        self.scene = harness.reset()
        sup.setup_world(self.scene)
        self.mat = sup.diffuse_material("Grey")
        self.ground = plane_with_uv("Ground", size=4.0)
        self.ground.data.materials.append(self.mat)
        self.sphere = sup.uv_sphere(location=(0.3, 0.5, 0.9), radius=0.6, mat=self.mat)   # off-centre: no symmetry

    def bake(self, objects, expect='FINISHED', **kw):
        b = sup.bpy()
        sup.select_only(objects)
        args = dict(target='TEXELS', resolution=self.R, order=3, samples=256, mode='SHADOWED', adaptive=False)
        args.update(kw)
        self.assertEqual(b.ops.prt.bake_transfer(**args), {expect})

    def texel_lighting(self, obj):
        b = sup.bpy()
        sup.select_only([obj])
        self.assertEqual(b.ops.prt.apply_lighting(), {'FINISHED'})
        img = b.data.images[f"{obj.name} PRT lighting"]
        return self.images.image_pixels(img)[:, :3].astype(np.float64)


class MarginTest(TexelBakeCase):
    """The bake's dilation margin (texels.DEFAULT_MARGIN, 8 texels): an island in the middle of its light map, every
    empty texel within the margin of the island is filled (bilinear lookups and mip maps at the border read the
    surface, not black) and those beyond it stay empty. The island's texels are found here from its UV rectangle,
    independently of the rasterizer."""
    R = 64
    LO, HI = 0.3, 0.6                 # the ground's UV island: [LO, HI]^2

    def test_margin_around_an_island_is_filled(self):
        uv = self.ground.data.uv_layers.active.data
        for loop in uv:
            loop.uv = [self.LO + (self.HI - self.LO) * c for c in loop.uv]
        self.bake([self.ground], mode='UNSHADOWED', resolution=self.R)
        T, meta = self.texel_store.read_transfer(self.ground.data)
        R = self.R
        filled = np.any(T != 0, axis=1).reshape(R, R)                 # rows: v (row 0 is v = 0)
        centres = (np.arange(R) + 0.5) / R
        inside = (centres >= self.LO) & (centres <= self.HI)          # texel centres inside the island, per axis
        lo, hi = np.flatnonzero(inside)[[0, -1]]
        i = np.arange(R)
        # Chebyshev distance (texels) of each texel from the island's inside texels: 8-neighbour dilation passes.
        d1 = np.maximum(np.maximum(lo - i, i - hi), 0)
        dist = np.maximum(d1[:, None], d1[None, :])
        self.assertTrue(filled[dist <= 8].all(), f"unfilled texels within 8 of the island: "
                                                 f"{int((~filled[dist <= 8]).sum())}")
        self.assertFalse(filled[dist > 8 + 2].any())     # the margin (+ the rasterizer's 1-texel reach) and no more
        self.assertEqual(meta["margin"], 8)
        # A filled margin texel holds its island's border values: under the open sky the transfer is the same
        # everywhere on the plane (the cosine lobe of +Z), so the filled texels equal the inside ones.
        inner = T[(dist == 0).ravel()][0]
        np.testing.assert_allclose(T[filled.ravel()], np.broadcast_to(inner, (int(filled.sum()), T.shape[1])),
                                   rtol=1e-3, atol=1e-5)


class MipSeamTest(TexelBakeCase):
    """Mip-like lookups at an island's border: the ground (under the hovering sphere: its shadow) in one UV island
    in the middle of a 64 x 64 map, the lighting box-downsampled 2x and 4x as a renderer's mip map does. Every block
    that covers part of the island stays within one texel's variation (the 99th percentile of the steps between
    adjacent island texels) of the range of the island texels it covers: the margin holds the island's own values,
    not black. Measured: 0.011 / 0.013 outside at 2x / 4x, one texel's variation 0.18; without the margin 0.011 /
    1.20 (the rasterizer's one-texel reach covers 2x). (A map the bake makes packs islands 2-3 texels apart: fine at
    2x, mixed at 4x: docs/lightmaps.md.)"""
    R = 64
    LO, HI = 0.3, 0.6

    def test_downsampled_lookups_at_the_border(self):
        for loop in self.ground.data.uv_layers.active.data:
            loop.uv = [self.LO + (self.HI - self.LO) * c for c in loop.uv]
        self.bake([self.ground], resolution=self.R, samples=128)
        R = self.R
        L = self.texel_lighting(self.ground).reshape(R, R, 3).mean(axis=2)        # rows: v
        c = (np.arange(R) + 0.5) / R
        inside = (c >= self.LO) & (c <= self.HI)
        cov = inside[:, None] & inside[None, :]                  # the island's texels, from its UV rectangle
        steps = np.concatenate([np.abs(np.diff(L, axis=1))[cov[:, 1:] & cov[:, :-1]],
                                np.abs(np.diff(L, axis=0))[cov[1:] & cov[:-1]]])
        step = np.percentile(steps, 99)
        self.assertGreater(np.ptp(L[cov]), 3 * step, "the sphere's shadow must vary the island")
        for k in (2, 4):
            blocks = lambda a: a.reshape(R // k, k, R // k, k).transpose(0, 2, 1, 3).reshape(R // k, R // k, k * k)
            b, v = blocks(cov), blocks(L)
            mip = v.mean(axis=2)
            border = b.any(axis=2) & ~b.all(axis=2)
            lo = np.where(b, v, np.inf).min(axis=2)
            hi = np.where(b, v, -np.inf).max(axis=2)
            outside = np.maximum(np.maximum(lo - mip, mip - hi), 0.0)[border]
            print(f"\n{k}x mip: {int(border.sum())} blocks on the island's border, worst {outside.max():.3f} outside "
                  f"the range of its texels; one texel's variation {step:.3f}")
            self.assertGreater(int(border.sum()), 10)
            self.assertLess(outside.max(), step)


class GroundAgainstCyclesTest(TexelBakeCase):

    def test_ground_under_sphere(self):
        R = self.R
        ref = cycles_image_bake(self.ground, R, samples=128)
        L = harness.addon_module('bake.lighting.lighting').scene_lighting(self.scene)
        errs = {}
        for order in (2, 3):
            self.bake([self.ground], order=order, samples=1024)
            ours = self.texel_lighting(self.ground)
            floor = floor_lighting(self.ground, self.sphere, R, order, L)
            errs[order] = (sup.rel_rms(ours, ref), sup.rel_rms(floor, ref))
        self.bake([self.ground], target='VERTICES', order=3, adaptive=False)
        vert = vertex_lighting_at_texels(self.ground, sup.prt_lighting(self.ground), R)
        err_vertex = sup.rel_rms(vert, ref)
        print(f"\nground under a sphere, {R}x{R} texels (1024 rays) vs a Cycles image bake (128 spp): vertex bake "
              f"{100 * err_vertex:.2f} %; " + "; ".join(f"order {n}: texels {100 * e:.2f} %, SH floor {100 * f:.2f} %"
                                                       for n, (e, f) in errs.items()))
        for n, (e, f) in errs.items():
            self.assertLessEqual(e, 1.15 * f, f"order {n}")
        self.assertLess(errs[3][0], 0.5 * err_vertex)
        self.assertGreater(err_vertex, 0.03)          # the vertex bake cannot show the shadow (the case is real)

    def test_interreflected_ground_under_sphere(self):
        """Interreflected per texel against Cycles Direct+Indirect (2 diffuse bounces). The floor: the order's
        exact shadowed transfer (``floor_lighting``) plus Cycles' own indirect light (Direct+Indirect minus Direct),
        what a perfect order-3 direct part with exact, unlimited-order bounces would give: a lower bound of the SH
        floor (its indirect part has no truncation and shares the reference's noise), hence 1.3x instead of the
        shadowed test's 1.15x. Gathering the ground's bounces from its 4 vertices instead of its texels measured
        1.95 % here (the sphere's underside then sees a lit ground where its shadow lies)."""
        R = self.R
        both = cycles_image_bake(self.ground, R, samples=128, passes={'DIRECT', 'INDIRECT'}, diffuse_bounces=2)
        direct = cycles_image_bake(self.ground, R, samples=128)
        L = harness.addon_module('bake.lighting.lighting').scene_lighting(self.scene)
        floor = floor_lighting(self.ground, self.sphere, R, 3, L) + (both - direct)
        self.bake([self.ground], mode='INTERREFLECTED', bounces=2, samples=1024)
        ours = self.texel_lighting(self.ground)
        mode = self.texel_store.read_transfer(self.ground.data)[1]["mode"]
        self.bake([self.ground], target='VERTICES', mode='INTERREFLECTED', bounces=2, samples=1024)
        vert = vertex_lighting_at_texels(self.ground, sup.prt_lighting(self.ground), R)
        e, f, ev = sup.rel_rms(ours, both), sup.rel_rms(floor, both), sup.rel_rms(vert, both)
        indirect = float(np.mean(both - direct) / np.mean(both))
        print(f"\ninterreflected ground under a sphere, {R}x{R} texels vs Cycles Direct+Indirect (128 spp, indirect "
              f"{100 * indirect:.1f} % of the light): texels {100 * e:.2f} %, floor {100 * f:.2f} %, vertex bake "
              f"{100 * ev:.2f} %")
        self.assertEqual(mode, 'INTERREFLECTED')
        self.assertGreater(indirect, 0.02)               # the bounce is there to be got right
        self.assertLessEqual(e, 1.3 * f)
        self.assertLess(e, 0.5 * ev)


class TexelStorageTest(TexelBakeCase):
    R = 16

    def test_images_metadata_and_reopen(self):
        b = sup.bpy()
        self.bake([self.ground], order=3)
        me = self.ground.data
        meta = self.images.read_meta(me)
        self.assertEqual((meta["target"], meta["resolution"], meta["uv_map"], meta["order"]), ('TEXELS', 16, "UVMap", 3))
        # 3 tiles of 16 + 2 x 4 gutter texels: tile 0 (bands 0-1) half floats, tiles 1-2 (band 2) in 8 bits
        self.assertEqual(meta["layout"], "texel-atlas-v3")
        self.assertEqual(meta["images"], ["Ground PRT atlas", "Ground PRT atlas 8-bit"])
        self.assertEqual((meta["tiles"], meta["cols"], meta["rows"], meta["gutter"]), (3, 1, 1, 4))
        self.assertEqual((meta["byte_tiles"], meta["byte_cols"], meta["byte_rows"]), ([1, 2], 2, 1))
        self.assertEqual(tuple(b.data.images["Ground PRT atlas"].size), (24, 24))
        self.assertEqual(tuple(b.data.images["Ground PRT atlas 8-bit"].size), (48, 24))
        self.assertEqual(meta["texels"], 256)
        self.assertNotIn("prt_t0", me.attributes)
        values, _ = self.images.read_transfer(b, me)
        self.assertEqual(values.shape, (256, 9))
        for name, is_float, fmt in zip(meta["images"], (True, False), ('OPEN_EXR', 'PNG')):
            img = b.data.images[name]
            self.assertEqual(img.colorspace_settings.name, 'Non-Color')
            self.assertEqual(img.alpha_mode, 'CHANNEL_PACKED')
            self.assertEqual((img.is_float, img.file_format), (is_float, fmt))
            self.assertIsNotNone(img.packed_file)
        # Signed values are kept: the sphere's shadow makes the y_1^-1 and y_1^1 transfer change sign across it.
        self.assertLess(values[:, 1].min(), -1e-3)
        self.assertGreater(values[:, 1].max(), 1e-3)
        path = harness.tmp_path("lightmap_reopen.blend")
        b.ops.wm.save_as_mainfile(filepath=path)
        moved = harness.tmp_path("moved_lightmap.blend")
        import shutil
        shutil.copy(path, moved)
        b.ops.wm.open_mainfile(filepath=moved)
        me2 = b.data.objects["Ground"].data
        again, meta2 = self.images.read_transfer(b, me2)
        np.testing.assert_array_equal(again, values)
        self.assertEqual(meta2["images"], meta["images"])

    def test_lighting_image_half_floats(self):
        """Apply Lighting's image is packed as a half-float EXR (its values half floats, a quarter of the 32-bit
        bytes or less); lighting past the half floats' range is kept as 32-bit floats."""
        b = sup.bpy()
        self.bake([self.ground], order=3)
        lit = self.texel_lighting(self.ground)
        img = b.data.images["Ground PRT lighting"]
        self.assertEqual((img.file_format, img.is_float), ('OPEN_EXR', True))
        np.testing.assert_array_equal(lit, lit.astype(np.float16).astype(np.float64))
        self.assertLess(img.packed_file.size, 16 * 16 * 16 / 2)
        meta = self.images.read_meta(self.ground.data)
        big = np.full((256, 3), 1e5, np.float32)
        img = self.images.write_lighting(b, "Ground", meta, big)
        np.testing.assert_array_equal(self.images.image_pixels(img)[:, :3], big)
        self.assertEqual(len([i for i in b.data.images if i.get(self.images.LIGHTING_KEY)]), 1)

    def test_operator_texel_density(self):
        self.bake([self.ground], order=2, samples=8, texel_density=4.0)          # the 4 m ground: 16 texels
        self.assertEqual(self.images.read_meta(self.ground.data)["resolution"], 16)

    def test_rebake_replaces_images(self):
        b = sup.bpy()
        self.bake([self.ground], order=3)
        self.bake([self.ground], order=2, resolution=8)
        names = sorted(i.name for i in b.data.images if "PRT" in i.name)
        self.assertEqual(names, ["Ground PRT atlas"])
        self.assertEqual(tuple(b.data.images["Ground PRT atlas"].size), (16, 16))   # one tile, 4-texel gutter
        self.bake([self.ground], target='VERTICES', order=2)
        self.assertIn("prt_t0", self.ground.data.attributes)
        sup.select_only([self.ground])
        self.assertEqual(b.ops.prt.clear_transfer(), {'FINISHED'})
        self.assertFalse(any("PRT atlas" in i.name for i in b.data.images))

    def snapshot(self):
        b = sup.bpy()
        imgs = {i.name: self.images.image_pixels(i).tobytes() for i in b.data.images if "PRT" in i.name}
        return imgs, sup.state(self.ground.data)

    def test_cancel_and_failure_change_nothing(self):
        b = sup.bpy()
        self.bake([self.ground], order=3)
        before = self.snapshot()
        steps = self.targets.target_steps(b.context, [self.ground], dict(order=2, samples=64), 'TEXELS', 8)
        next(steps)
        next(steps)
        steps.close()                                             # cancel
        self.assertEqual(self.snapshot(), before)
        real = self.images.new_float_image
        calls = []

        def failing(*a, **k):
            calls.append(1)
            if len(calls) == 1:                  # the one atlas image
                raise RuntimeError("disk full")
            return real(*a, **k)
        self.images.new_float_image = failing
        try:
            with self.assertRaises(self.T.BakeError) as cm:
                self.T.run(self.targets.target_steps(b.context, [self.ground], dict(order=3, samples=16), 'TEXELS', 8))
        finally:
            self.images.new_float_image = real
        self.assertIn("nothing was changed", str(cm.exception))
        self.assertEqual(self.snapshot(), before)
        self.assertFalse(any(i.name.startswith("PRT tmp") for i in b.data.images))

    def test_bad_input(self):
        b = sup.bpy()
        self.bake([self.ground], order=3)
        before = self.snapshot()
        for kw, words in ((dict(resolution=0), "resolution 0"), (dict(resolution=65536), "resolution 65536"),
                          (dict(uv_map="Lightmap"), "'Lightmap'")):
            with self.subTest(**kw):
                sup.select_only([self.ground])
                with self.assertRaises(RuntimeError) as cm:         # an operator's error report, in background
                    b.ops.prt.bake_transfer(target='TEXELS', **kw)
                self.assertIn(words, str(cm.exception))
                self.assertEqual(self.snapshot(), before)
        me = self.ground.data
        uv = np.empty(len(me.loops) * 2, np.float32)
        me.uv_layers["UVMap"].data.foreach_get("uv", uv)
        for bad in (np.nan, 0.5):        # named: refused (unnamed, a UV map is made for it: test_light_map_uvs)
            me.uv_layers["UVMap"].data.foreach_set("uv", np.full_like(uv, bad))
            me.update()
            with self.assertRaises(self.T.BakeError) as cm:
                self.T.run(self.targets.target_steps(b.context, [self.ground], dict(order=3), 'TEXELS', 8, "UVMap"))
            self.assertIn("'Ground'", str(cm.exception))
            me.uv_layers["UVMap"].data.foreach_set("uv", uv)
            me.update()
            self.assertEqual(self.snapshot()[0], before[0])



class TexelVisibilityTest(TexelBakeCase):
    R = 32

    def test_split_sun_per_texel(self):
        from mathutils import Vector
        from mathutils.bvhtree import BVHTree
        b = sup.bpy()
        lighting = harness.addon_module('bake.lighting.lighting')
        self.bake([self.ground], order=3, samples=64)
        no_sun = self.texel_lighting(self.ground)
        s = np.array([-0.3, -0.5, 1.0]) / np.linalg.norm([-0.3, -0.5, 1.0])
        flux = np.array([3.0, 2.5, 2.0])
        lighting.store_suns(self.scene, [(s, flux)])
        self.bake([self.ground], order=3, samples=64)
        meta = self.images.read_meta(self.ground.data)
        self.assertEqual(meta["suns"], 1)
        with_sun = self.texel_lighting(self.ground)
        # Independent: each texel's value is the mean over its footprint (the central half-texel box, as Cycles'
        # image bake jitters its samples) of the sun's visibility at the points of the plane (UV [0, 1]^2 over
        # [-2, 2]^2), where the sphere's own BVH blocks the ray or not (a 12 x 12 grid per texel); the sun adds
        # flux * max(n.s, 0) / pi * V.
        bvh = BVHTree.FromObject(self.sphere, b.context.evaluated_depsgraph_get())
        Mi = np.array(self.sphere.matrix_world.inverted())
        G = 12
        i = (np.repeat(np.arange(self.R), G) + 0.5 + 0.5 * ((np.tile(np.arange(G), self.R) + 0.5) / G - 0.5)) / self.R
        U, V = np.meshgrid(i, i)
        P = np.stack([4 * U.ravel() - 2, 4 * V.ravel() - 2, np.zeros(U.size)], 1)
        d = Vector(Mi[:3, :3] @ s)
        vis = np.array([bvh.ray_cast(Vector(Mi[:3, :3] @ p + Mi[:3, 3]), d)[0] is None for p in P])
        vis = vis.reshape(self.R, G, self.R, G).mean(axis=(1, 3)).ravel()        # per texel, row-major like pixels
        self.assertTrue(0.02 < 1 - vis.mean() < 0.5)                  # part of the ground is in the sun's shadow
        got = (with_sun - no_sun) @ np.ones(3) / (flux.sum() * s[2] / np.pi)    # the baked visibility per texel
        edge = (vis > 0) & (vis < 1)
        self.assertGreater(edge.sum(), 10)
        off = np.abs(got - vis)[~edge]
        self.assertGreater(np.mean(off < 1e-3), 0.995)               # fully lit or shadowed: exact (but for slivers
        self.assertLess(off.max(), 1.0 / 16 + 1e-6)                   # the 12 x 12 grid misses: one ray of 16)
        err = np.abs(got - vis)[edge]
        self.assertLess(err.mean(), 0.05)                             # edge texels: 64 stratified rays over the texel
        self.assertLess(err.max(), 0.4)
        # A point-sampled texel (its centre only) would be 0 or 1 on the edge: far from the area mean there.
        self.assertGreater(np.abs(np.round(vis[edge]) - vis[edge]).mean(), 2 * err.mean())

    def sky_sun(self, size_deg):
        """The world a Sky Texture with a sun ``size_deg`` wide, converted with its sun split out: (node, direction,
        flux); the stored disc is the node's (radius Sun Size / 2, Cycles' limb darkening 0.6)."""
        b = sup.bpy()
        lighting = harness.addon_module('bake.lighting.lighting')
        world = b.data.worlds.new("sky")
        if b.app.version < (5, 0, 0):
            world.use_nodes = True
        sky = world.node_tree.nodes.new('ShaderNodeTexSky')
        sky.sun_elevation, sky.sun_rotation, sky.sun_size = math.radians(50), math.radians(30), math.radians(size_deg)
        world.node_tree.links.new(sky.outputs[0], world.node_tree.nodes["Background"].inputs["Color"])
        self.scene.world = world
        self.assertEqual(b.ops.prt.world_to_sh(order=3, split_sun=True, force=True), {'FINISHED'})
        (d, flux), = lighting.scene_suns(self.scene)
        np.testing.assert_allclose(lighting.sun_discs(self.scene), [[math.radians(size_deg / 2), 0.6]], rtol=1e-6)
        return sky, d, flux

    def test_sun_disc_penumbra_vs_cycles(self):
        """A Sky Texture sun 8 degrees wide (a penumbra wider than a texel) split out: the ground's sun light per
        texel (the bake's sun transfer x flux) matches Cycles' (a Direct image bake with the disc on minus one with it
        off, 256 spp) far better than a point sun with the same direction and flux does. (With a uniform disc instead
        of the limb-darkened one, and with 16 rays for every texel instead of up to 64, the penumbra's error against
        512 spp was 1.1x and 1.5x.)"""
        b = sup.bpy()
        lighting = harness.addon_module('bake.lighting.lighting')
        sky, d, flux = self.sky_sun(8.0)
        R = 40
        ref = cycles_image_bake(self.ground, R, samples=256)
        sky.sun_disc = False
        ref = ref - cycles_image_bake(self.ground, R, samples=256)
        sky.sun_disc = True

        def sun_light():
            self.bake([self.ground], order=3, samples=16, resolution=R)
            return self.texel_store.read_sun_transfer(self.ground.data)[0][:, :1].astype(np.float64) * flux[None, :]

        disc = sun_light()
        lighting.store_suns(self.scene, [(d, flux)])                 # the same sun as a point
        self.assertEqual(lighting.sun_discs(self.scene).tolist(), [[0.0, 0.0]])
        point = sun_light()
        full = max(d[2], 0.0) / math.pi * flux
        part = (ref @ np.ones(3) > 0.1 * full.sum()) & (ref @ np.ones(3) < 0.9 * full.sum())
        e_disc, e_point = sup.rel_rms(disc, ref), sup.rel_rms(point, ref)
        p_disc, p_point = sup.rel_rms(disc[part], ref[part]), sup.rel_rms(point[part], ref[part])
        print(f"\nsun light per texel vs Cycles ({R}x{R}, 8-degree sun, {part.sum()} penumbra texels): disc "
              f"{100 * e_disc:.2f}% (penumbra {100 * p_disc:.2f}%), point {100 * e_point:.2f}% (penumbra "
              f"{100 * p_point:.2f}%)")
        self.assertGreater(part.sum(), 40)                            # the penumbra spans texels: the case is real
        self.assertLess(p_disc, 0.5 * p_point)
        self.assertLess(e_disc, 0.7 * e_point)
        np.testing.assert_allclose(np.median(disc[~part & (ref @ np.ones(3) > 0.5 * full.sum())], axis=0), full,
                                   rtol=1e-3)                         # lit texels: the whole sun (half floats)

    def test_sun_disc_penumbra_per_vertex_vs_cycles(self):
        """The same 8-degree sun over a 41 x 41-vertex grid baked to vertices: each vertex's sun light against a
        Cycles vertex bake (disc on minus off) is far closer than a point sun's in the penumbra."""
        b = sup.bpy()
        lighting = harness.addon_module('bake.lighting.lighting')
        b.data.objects.remove(self.ground)
        b.ops.mesh.primitive_grid_add(x_subdivisions=40, y_subdivisions=40, size=4.0)
        grid = b.context.active_object
        grid.data.materials.append(self.mat)
        sky, d, flux = self.sky_sun(8.0)
        ref = sup.cycles_bake(grid, 256)
        sky.sun_disc = False
        ref = ref - sup.cycles_bake(grid, 256)
        sky.sun_disc = True
        store = harness.addon_module('bake.store.vertex_store')

        def sun_light():
            self.bake([grid], target='VERTICES', order=3, samples=16)
            return store.read_sun_transfer(grid.data)[0][:, :1].astype(np.float64) * flux[None, :]

        disc = sun_light()
        lighting.store_suns(self.scene, [(d, flux)])
        point = sun_light()
        full = (max(d[2], 0.0) / math.pi * flux).sum()
        part = (ref.sum(axis=1) > 0.1 * full) & (ref.sum(axis=1) < 0.9 * full)
        p_disc, p_point = sup.rel_rms(disc[part], ref[part]), sup.rel_rms(point[part], ref[part])
        print(f"\nsun light per vertex vs Cycles (41 x 41 grid, 8-degree sun, {part.sum()} penumbra vertices): disc "
              f"{100 * p_disc:.2f}%, point {100 * p_point:.2f}%")
        self.assertGreater(part.sum(), 20)
        self.assertLess(p_disc, 0.5 * p_point)
        self.assertLess(sup.rel_rms(disc, ref), 0.7 * sup.rel_rms(point, ref))

    def test_wall_on_the_ground_backfaces_filled(self):
        import bmesh
        b = sup.bpy()
        b.data.objects.remove(self.sphere)
        # A closed box 1 x 0.5 x 1 standing on the ground: the texels under it start inside it.
        wall = sup.bmesh_object("Wall", lambda bm, bmesh: bmesh.ops.create_cube(bm, size=1.0), mat=self.mat)
        wall.scale = (1.0, 0.5, 1.0)
        wall.location = (0.25, 0.25, 0.5)
        self.bake([self.ground], order=3, samples=64)
        meta = self.images.read_meta(self.ground.data)
        lit = self.texel_lighting(self.ground)[:, 0].reshape(self.R, self.R)
        i = (np.arange(self.R) + 0.5) / self.R * 4 - 2
        X, Y = np.meshgrid(i, i)
        under = (np.abs(X - 0.25) < 0.5) & (np.abs(Y - 0.25) < 0.25)
        clear = (np.abs(X - 0.25) > 0.5 + 0.15) | (np.abs(Y - 0.25) > 0.25 + 0.15)
        self.assertAlmostEqual(meta["invalid_filled"] / under.sum(), 1.0, delta=0.3)
        # Filled from valid neighbours: like the lighting next to the wall, not the black inside of the box.
        ring = ~under & ~clear
        self.assertGreater(lit[under].min(), 0.5 * lit[ring].min())
        self.assertGreater(lit[under].min(), 0.1)
        self.assertLess(lit[under].max(), lit[clear].max())


class TexelEngineTest(TexelBakeCase):
    """Texels are one more kind of sample of the one bake: every mode, adaptive sampling and Auto Order per texel,
    results independent of the step size."""
    R = 16

    def texel_bake(self, **kw):
        b = sup.bpy()
        args = dict(order=3, samples=64, mode='SHADOWED', adaptive=False)
        args.update(kw)
        res = self.T.bake(b.context, [self.ground], args, light_maps=self.lm.LightMaps([self.ground.name], self.R))
        return res, self.texel_store.read_transfer(self.ground.data)

    def test_step_size_independent(self):
        runs = [(mode, adaptive, False) for mode in ('UNSHADOWED', 'SHADOWED', 'INTERREFLECTED')
                for adaptive in (False, True)] + [('SHADOWED', True, True), ('INTERREFLECTED', True, True)]
        for mode, adaptive, denoise in runs:
            with self.subTest(mode=mode, adaptive=adaptive, denoise=denoise):
                _, (big, meta) = self.texel_bake(mode=mode, adaptive=adaptive, chunk_rays=1 << 16,
                                                 denoise=denoise)
                _, (small, _) = self.texel_bake(mode=mode, adaptive=adaptive, chunk_rays=333, denoise=denoise)
                self.assertEqual(big.shape, (self.R ** 2, 9 * (3 if mode == 'INTERREFLECTED' else 1)))
                self.assertEqual(meta["mode"], mode)
                np.testing.assert_array_equal(small, big)

    def test_adaptive_per_texel(self):
        sh = harness.addon_module('sh')
        fixed, (T_fixed, _) = self.texel_bake(samples=256)
        adaptive, (T_ad, meta) = self.texel_bake(samples=256, adaptive=True)
        self.assertTrue(meta["adaptive"])
        self.assertLess(adaptive.rays, 0.9 * fixed.rays)          # texels that see only sky stop after 32 rays
        # A texel whose first batch hits nothing keeps the exact analytic transfer of the plane's normal +Z.
        lobe = sh.cosine_lobe(np.array([[0.0, 0.0, 1.0]]), 3)[0] / np.pi
        tol = 1e-3 * np.abs(lobe).max()                            # the atlas stores half floats
        exact = np.all(np.abs(T_ad - lobe) < tol, axis=1)
        exact_fixed = np.all(np.abs(T_fixed - lobe) < tol, axis=1)
        self.assertGreaterEqual(int(exact.sum()), 16)
        self.assertGreater(int(exact.sum()), int(exact_fixed.sum()))    # 256 rays of the fixed bake see the sphere
        err = np.linalg.norm(T_ad - T_fixed, axis=1).max() / np.linalg.norm(lobe)
        self.assertLess(err, 0.1)

    def test_emitter_with_a_light_map(self):
        """An emitting sphere over the light-mapped ground: the sphere's vertex bake keeps the emitted light, the
        light map leaves it out and says so (nothing half-stored)."""
        import test_content
        b = sup.bpy()
        self.sphere.data.materials.clear()
        self.sphere.data.materials.append(test_content.emission_material("lamp", (1.0, 0.8, 0.6), 3.0))
        res = self.T.bake(b.context, [self.ground, self.sphere], dict(order=2, samples=32, mode='INTERREFLECTED'),
                          light_maps=self.lm.LightMaps([self.ground.name], self.R))
        self.assertTrue(any("do not store emitted light" in w for w in res.warnings))
        T, meta = self.texel_store.read_transfer(self.ground.data)
        self.assertEqual((T.shape, int(meta.get("emission", 0))), ((self.R ** 2, 12), 0))
        self.assertEqual(self.VS.read_meta(self.sphere.data)["emission"], 1)

    def test_auto_order_per_texel(self):
        res, (T, meta) = self.texel_bake(order=0, samples=128)
        self.assertTrue(meta["auto_order"])
        n = int(meta["order"])
        self.assertEqual(res.settings.order, n)
        self.assertGreaterEqual(n, int(res.auto_order["lighting_order"]))
        self.assertEqual(T.shape, (self.R ** 2, n * n))
        self.assertIn("shadowed transfer", res.auto_order["basis"])


class TexelPanelTest(TexelBakeCase):
    """The Bake panel's Target / Resolution / UV map, the scene settings the bake button takes, the Active Object's
    Bake rows of a light map, and the Python API dropping the light maps a vertex bake replaces."""
    R = 16

    def draw(self, cls):
        import test_ui
        b = sup.bpy()
        fake, rec = test_ui.panel_self(b, cls)
        cls.draw(fake, test_ui.make_context(b))
        return rec

    def test_panel_fields_and_last_bake(self):
        b = sup.bpy()
        panels = harness.addon_module('ui.panels')
        settings = self.scene.prt
        sup.select_only([self.ground])
        b.context.view_layer.objects.active = self.ground
        rec = self.draw(panels.PRT_PT_bake)
        drawn = [p for _d, p in rec.props()]
        self.assertIn("bake_target", drawn)
        self.assertNotIn("bake_resolution", drawn)                # vertices: no light-map fields
        settings.bake_target, settings.bake_resolution = 'TEXELS', self.R
        rec = self.draw(panels.PRT_PT_bake)
        drawn = [p for _d, p in rec.props()]
        self.assertIn("bake_resolution", drawn)
        self.assertIn("bake_texel_density", drawn)
        self.assertEqual([c.args["property"] for c in rec.of("prop_search")], ["bake_uv_map"])
        values = dict(rec.operators())["prt.bake_transfer"]
        self.assertEqual((values["target"], values["resolution"], values["uv_map"]), ('TEXELS', self.R, ""))
        settings.bake_mode, settings.auto_order, settings.bake_order = 'SHADOWED', False, 2
        settings.bake_samples = 32
        self.assertEqual(b.ops.prt.bake_transfer(), {'FINISHED'})      # the scene settings: a 16x16 light map
        meta = self.images.read_meta(self.ground.data)
        self.assertEqual((meta["resolution"], meta["uv_map"], meta["order"]), (self.R, "UVMap", 2))
        text = self.draw(panels.PRT_PT_bake_info).text()
        for words in (f"Texels ({self.R}x{self.R})", "UVMap", f"{self.R ** 2:,} baked, 0 filled", "rays per texel",
                      "'Ground PRT atlas'"):
            self.assertIn(words, text)
        self.assertNotIn("edited", text.lower())
        objects_text = self.draw(panels.PRT_PT_bake_objects).text()
        self.assertIn("Shadowed, order 2", objects_text)
        # The Python API: a vertex bake of the light-mapped ground drops its light-map images, as the operator does.
        self.T.bake(b.context, [self.ground], dict(order=2, samples=8))
        self.assertFalse(any(i.name.startswith("Ground PRT atlas") for i in b.data.images))
        self.assertIsNone(self.images.read_meta(self.ground.data))
        self.assertIn("Vertices", self.draw(panels.PRT_PT_bake_info).text())


class AutoTargetTest(TexelBakeCase):
    R = 32

    def test_auto_picks_per_object(self):
        b = sup.bpy()
        targets = harness.addon_module('bake.transfer.targets')
        settings = dict(order=3, samples=32, adaptive=False)
        # Plain bakes first: the sphere (a bmesh UV sphere: no UV map) to vertices, the ground to texels.
        self.bake([self.sphere], target='VERTICES', **settings)
        sphere_T, _ = self.VS.read_transfer(self.sphere.data)
        self.bake([self.ground], **settings)
        ground_T, _ = self.texel_store.read_transfer(self.ground.data)
        sup.select_only([self.sphere])
        b.ops.prt.clear_transfer()
        tex, vert, why = targets.choose([self.ground, self.sphere], b.context.evaluated_depsgraph_get(), self.R)
        self.assertEqual(([o.name for o in tex], [o.name for o in vert]), (["Ground"], ["Sphere"]))
        self.assertIn("no UV map", why[1])
        self.assertIn("texels (4 vertices", why[0])
        self.bake([self.ground, self.sphere], target='AUTO', **settings)
        np.testing.assert_array_equal(self.VS.read_transfer(self.sphere.data)[0], sphere_T)
        np.testing.assert_array_equal(self.texel_store.read_transfer(self.ground.data)[0], ground_T)
        # The light maps cannot be written: the vertex part is put back too.
        before = sup.state(self.sphere.data), sup.state(self.ground.data)
        real = self.images.new_float_image

        def failing(*a, **k):
            raise RuntimeError("out of memory")
        self.images.new_float_image = failing
        try:
            with self.assertRaises(self.T.BakeError):
                self.T.run(targets.target_steps(b.context, [self.ground, self.sphere],
                                              self.T.BakeSettings(order=2, samples=16), 'AUTO', self.R))
        finally:
            self.images.new_float_image = real
        self.assertEqual((sup.state(self.sphere.data), sup.state(self.ground.data)), before)


def cycles_emit_bake(obj, R, samples=4):
    """Cycles Emit image bake of obj's (PRT) materials over its active UV map: (R * R, 3)."""
    b = sup.bpy()
    scene = b.context.scene
    scene.render.engine = 'CYCLES'
    scene.cycles.samples = samples
    img = b.data.images.new("emit_ref", R, R, alpha=True, float_buffer=True, is_data=True)
    added = []
    for slot in obj.material_slots:
        tree = slot.material.node_tree
        n = tree.nodes.new('ShaderNodeTexImage')
        n.image = img
        tree.nodes.active = n
        added.append((tree, n))
    try:
        sup.select_only([obj])
        assert b.ops.object.bake(type='EMIT', target='IMAGE_TEXTURES', margin=0) == {'FINISHED'}
        px = harness.addon_module('bake.store.images').image_pixels(img)[:, :3].astype(np.float64)
    finally:
        for tree, n in added:
            tree.nodes.remove(n)
        b.data.images.remove(img)
    return px


class TexelShadingTest(TexelBakeCase):
    R = 16

    def test_materials_read_the_light_map(self):
        b = sup.bpy()
        self.bake([self.ground], order=3, samples=64)
        stored = self.texel_lighting(self.ground)
        # Apply Lighting's image holds the lighting the CPU computes from the transfer, in half floats; the material
        # is compared with the lighting before that rounding.
        T, meta = self.texel_store.read_transfer(self.ground.data)
        lit = harness.addon_module('bake.store.vertex_store').vertex_lighting(
            T, meta, harness.addon_module('bake.lighting.lighting').scene_lighting(self.scene))
        np.testing.assert_allclose(stored, lit, rtol=2 ** -11, atol=1e-7)
        ref = 0.8 * cycles_image_bake(self.ground, self.R, samples=64)    # before the PRT material replaces it
        sup.select_only([self.ground])
        self.assertEqual(b.ops.prt.setup_shading(), {'FINISHED'})
        mat = self.ground.material_slots[0].material
        group = mat.node_tree.nodes["PRT Transfer"].node_tree
        texs = [n for n in group.nodes if n.bl_idname == 'ShaderNodeTexImage']
        self.assertEqual([t.image.name for t in texs], ["Ground PRT atlas"] + ["Ground PRT atlas 8-bit"] * 2)
        self.assertTrue(all(t.interpolation == 'Linear' for t in texs))
        # The shaded color at every texel centre is albedo * lighting (the grey 0.8 Diffuse color); Cycles' bake
        # samples spread over each texel, so where the shadow's edge crosses a texel the two differ a little.
        emit = cycles_emit_bake(self.ground, self.R)
        rel = np.abs(emit - 0.8 * np.maximum(lit, 0)) / np.maximum(0.8 * lit, 1e-3)
        self.assertLess(float(np.median(rel)), 2e-3)
        self.assertLess(float(rel.max()), 0.06)
        # An independent reference: the material's shading against 0.8 x Cycles' own Diffuse bake of the ground
        # (``ref``; image row 0 is v = 0 in both). Rows written flipped in V would flip both the stored and the shaded
        # light map (the checks above compare the add-on with itself), not Cycles'.
        flip = ref.reshape(self.R, self.R, 3)[::-1].reshape(-1, 3)
        self.assertGreater(sup.rel_rms(flip, ref), 0.1)   # the scene has no symmetry that would hide a flip
        self.assertLess(sup.rel_rms(emit, ref), 0.25 * sup.rel_rms(flip, ref))
        self.assertLess(sup.rel_rms(emit, ref), 0.05)
        # The sphere (vertex-baked or not) keeps its own material; Remove Shading puts the original back.
        self.assertEqual(b.ops.prt.remove_shading(), {'FINISHED'})
        self.assertEqual(self.ground.material_slots[0].material, self.mat)



class EightBitTilesTest(TexelBakeCase):
    """Layout ``texel-atlas-v3``: bands 2 and up in an 8-bit PNG atlas with a scale and offset per tile and channel,
    against the half-float layout ``texel-atlas-v2`` (every tile half floats) of the same values, written as the
    previous code wrote it: packed bytes, lighting against Cycles, and v2 bakes still read and shaded."""
    R = 48

    def bake_values(self, obj, **kw):
        """Bake ``obj`` and return the float32 values the image store was given (before any rounding)."""
        got, real = [], self.images._stage

        def stage(bpy, entry, uid, tmp):
            got.append(np.array(entry["values"], dtype=np.float32))
            return real(bpy, entry, uid, tmp)
        with _patched(self.images, _stage=stage):
            self.bake([obj], **kw)
        return got[0]

    def write_v2(self, obj, values):
        """Replace ``obj``'s light map by a ``texel-atlas-v2`` bake of ``values``: one half-float ZIP EXR atlas of
        every tile and the v2 metadata (no 8-bit fields), as the code before v3 wrote it."""
        b, im = sup.bpy(), self.images
        meta = im.read_meta(obj.data)
        atlas = im.Atlas.plan(meta["resolution"], im.image_count(values.shape[1]))
        uid, names = "v2" + obj.name, []
        for j, px in enumerate(atlas.pack(values)):
            img = im.new_float_image(b, f"{obj.name} PRT atlas v2 {j}", atlas.image_size(j), px, half=True)
            img[im.OWNER_KEY], img[im.UID_KEY] = obj.name, uid
            names.append(img.name)
        old = {k: v for k, v in meta.items() if not k.startswith("byte_") and k != "dither"}
        obj.data[im.META_KEY] = dict(old, layout="texel-atlas-v2", images=names, count=atlas.tiles,
                                     tiles=atlas.tiles, gutter=atlas.gutter, cols=atlas.cols, rows=atlas.rows, uid=uid)
        im.collect(b)                                  # the v3 images: no mesh names them now
        return names

    def packed_bytes(self, obj):
        b = sup.bpy()
        return sum(b.data.images[n].packed_file.size for n in self.images.read_meta(obj.data)["images"])

    def test_footprint_and_lighting_against_cycles(self):
        """An order-8 RGB interreflected light map (48 tiles: 3 half, 45 in 8 bits): its packed bytes against the
        half-float atlas of the same values (measured 0.46 of them: 354 kB / 770 kB), and its lighting (sunset.exr
        at order 8) against a Cycles bake within 0.05 percentage points of the half-float layout's (measured: both
        1.647%, the two layouts' lighting 0.035% apart)."""
        R = self.R
        hdri = os.path.join(harness.DATA, "hdri", "sunset.exr")          # every band of the transfer is lit
        self.assertEqual(sup.bpy().ops.prt.load_hdri(filepath=hdri, order=8), {'FINISHED'})
        values = self.bake_values(self.ground, order=8, mode='INTERREFLECTED', bounces=2, samples=256)
        meta = self.images.read_meta(self.ground.data)
        self.assertEqual((meta["layout"], meta["channels"], meta["tiles"], len(meta["byte_tiles"])),
                         ("texel-atlas-v3", 3, 48, 45))
        size_v3, lit_v3 = self.packed_bytes(self.ground), self.texel_lighting(self.ground)
        names = self.write_v2(self.ground, values)
        size_v2, lit_v2 = self.packed_bytes(self.ground), self.texel_lighting(self.ground)
        self.assertEqual(self.images.read_meta(self.ground.data)["images"], names)
        back, _ = self.images.read_transfer(sup.bpy(), self.ground.data)       # v2 read: the values as half floats
        np.testing.assert_array_equal(back, values.astype(np.float16).astype(np.float32))
        ref = cycles_image_bake(self.ground, R, samples=128, passes={'DIRECT', 'INDIRECT'}, diffuse_bounces=2)
        e3, e2, apart = sup.rel_rms(lit_v3, ref), sup.rel_rms(lit_v2, ref), sup.rel_rms(lit_v3, lit_v2)
        print(f"\norder-8 RGB light map {R}x{R}: packed {size_v3 / 1e3:.0f} kB (8-bit tiles) vs {size_v2 / 1e3:.0f} kB "
              f"(half floats), {size_v3 / size_v2:.2f}x; against Cycles {100 * e3:.3f}% vs {100 * e2:.3f}%, the two "
              f"layouts' lighting {100 * apart:.4f}% apart")
        self.assertLess(size_v3, 0.5 * size_v2)
        self.assertGreater(apart, 0.0)                    # the 8-bit tiles are what was read
        self.assertLess(apart, 0.002)
        self.assertLess(e3, e2 + 0.0005)

    def test_texel4_v1_bake_still_read_and_shaded(self):
        """A bake of the first layout ``texel4-v1`` (one 32-bit float image per tile, no gutter, no bake id) is read
        value for value and shaded in Cycles as the CPU lights it."""
        b, im = sup.bpy(), self.images
        values = self.bake_values(self.ground, order=3, samples=64)
        meta, R = im.read_meta(self.ground.data), self.R
        padded = np.zeros((R * R, 12), np.float32)
        padded[:, :9] = values
        names = []
        for j in range(3):
            img = im.new_float_image(b, f"Ground PRT t{j}", R, padded[:, 4 * j:4 * j + 4])
            img[im.OWNER_KEY] = "Ground"
            names.append(img.name)
        dropped = ("dither", "uid", "tiles", "gutter", "cols", "rows")
        old = {k: v for k, v in meta.items() if not k.startswith("byte_") and k not in dropped}
        self.ground.data[im.META_KEY] = dict(old, layout="texel4-v1", images=names, count=3)
        im.collect(b)
        back, _ = im.read_transfer(b, self.ground.data)
        np.testing.assert_array_equal(back, values)
        lit = self.texel_lighting(self.ground)
        sup.select_only([self.ground])
        self.assertEqual(b.ops.prt.setup_shading(), {'FINISHED'})
        emit = cycles_emit_bake(self.ground, R)
        rel = np.abs(emit - 0.8 * np.maximum(lit, 0)) / np.maximum(0.8 * lit, 1e-3)
        self.assertLess(float(np.median(rel)), 2e-3)
        self.assertLess(float(rel.max()), 0.06)

    def test_v2_and_v3_bakes_shaded_side_by_side(self):
        """A v3 light map and a v2 one of the same structure (order, channels, tiles) set up together: each its
        own group (decode nodes only in v3's, no copy of one filled for the other), both shaded in Cycles as the
        CPU lights them."""
        b = sup.bpy()
        other = plane_with_uv("Other", size=4.0, location=(5, 0, 0))
        other.data.materials.append(self.mat)
        self.bake([self.ground], order=3, samples=64)
        values = self.bake_values(other, order=3, samples=64)
        self.write_v2(other, values)
        lit = {o.name: self.texel_lighting(o) for o in (self.ground, other)}
        sup.select_only([self.ground, other])
        self.assertEqual(b.ops.prt.setup_shading(), {'FINISHED'})
        for obj, decodes in ((self.ground, 4), (other, 0)):        # tiles 1, 2 in 8 bits: RGB and alpha each
            with self.subTest(obj=obj.name):
                for group in (obj.material_slots[0].material.node_tree.nodes[n].node_tree
                              for n in ("PRT Transfer", "PRT Transfer Eevee")):
                    self.assertEqual(sum(n.name.startswith("PRT dec") for n in group.nodes), decodes)
                emit = cycles_emit_bake(obj, self.R)
                rel = np.abs(emit - 0.8 * np.maximum(lit[obj.name], 0)) / np.maximum(0.8 * lit[obj.name], 1e-3)
                self.assertLess(float(np.median(rel)), 2e-3)
                self.assertLess(float(rel.max()), 0.06)


def load_spot(name="Spot", data="spot_control_mesh.obj.gz"):
    """Spot's Catmull-Clark control mesh (tests/data, public domain: spot-README.txt), or another of its files
    ``data``, smooth, with UV seams."""
    import gzip
    import os
    import shutil
    b = sup.bpy()
    path = harness.tmp_path(data[:-3])
    with gzip.open(os.path.join(harness.DATA, data), "rb") as src, open(path, "wb") as dst:
        shutil.copyfileobj(src, dst)
    before = set(b.data.objects)
    b.ops.wm.obj_import(filepath=path, forward_axis='Y', up_axis='Z')
    ob = next(o for o in b.data.objects if o not in before)
    ob.name = name
    for p in ob.data.polygons:
        p.use_smooth = True
    return ob


def bilinear(img, R, uv):
    """Blender's Linear image lookup (texel centres at (i + 0.5) / R, edges extended) of img (R * R, C) at uv."""
    im = np.asarray(img).reshape(R, R, -1)
    x = np.clip(uv[:, 0] * R - 0.5, 0, R - 1)
    y = np.clip(uv[:, 1] * R - 0.5, 0, R - 1)
    x0, y0 = np.minimum(np.floor(x).astype(int), R - 2), np.minimum(np.floor(y).astype(int), R - 2)
    fx, fy = (x - x0)[:, None], (y - y0)[:, None]
    return ((1 - fx) * (1 - fy) * im[y0, x0] + fx * (1 - fy) * im[y0, x0 + 1] +
            (1 - fx) * fy * im[y0 + 1, x0] + fx * fy * im[y0 + 1, x0 + 1])


def seam_points(obj, depsgraph, ts=(0.2, 0.5, 0.8)):
    """Points along every UV seam of obj's evaluated mesh: uv on one side, uv on the other side, and the uv centroid
    of each side's face ((P, 2) each)."""
    me = obj.evaluated_get(depsgraph).to_mesh()
    try:
        uv = np.array([d.uv[:] for d in me.uv_layers.active.data])
        sides = {}
        for p in me.polygons:
            lo = list(p.loop_indices)
            centre = uv[lo].mean(axis=0)
            for a, b in zip(lo, lo[1:] + lo[:1]):
                va, vb = me.loops[a].vertex_index, me.loops[b].vertex_index
                key = (min(va, vb), max(va, vb))
                sides.setdefault(key, []).append((uv[a], uv[b], centre) if va < vb else (uv[b], uv[a], centre))
    finally:
        obj.evaluated_get(depsgraph).to_mesh_clear()
    out = [[], [], [], []]
    for pair in sides.values():
        if len(pair) == 2 and not np.allclose(np.r_[pair[0][:2]], np.r_[pair[1][:2]], atol=1e-6):
            for t in ts:
                out[0].append((1 - t) * pair[0][0] + t * pair[0][1])
                out[1].append((1 - t) * pair[1][0] + t * pair[1][1])
                out[2].append(pair[0][2])
                out[3].append(pair[1][2])
    return [np.array(o) for o in out]


def inward(p, centre, step):
    d = centre - p
    return p + step * d / np.linalg.norm(d, axis=1, keepdims=True)


class SeamTest(TexelBakeCase):
    """Spot (several UV islands, seams) under a Subdivision Surface modifier: no seams in the light map."""
    R = 64

    def test_no_seams(self):
        b = sup.bpy()
        for ob in (self.ground, self.sphere):
            b.data.objects.remove(ob)
        spot = load_spot()
        spot.modifiers.new("Subdivision", 'SUBSURF').levels = 1
        self.bake([spot], order=3, samples=128)
        lit = self.texel_lighting(spot)
        dg = b.context.evaluated_depsgraph_get()
        a, c, ca, cc = seam_points(spot, dg)
        self.assertGreater(len(a), 100)
        la, lc = bilinear(lit, self.R, a)[:, 0], bilinear(lit, self.R, c)[:, 0]
        seam = np.abs(la - lc) / (0.5 * (la + lc))
        # The neighbours' own variation: each side's value one texel further inside its island.
        ia, ic = bilinear(lit, self.R, inward(a, ca, 1.0 / self.R))[:, 0], \
            bilinear(lit, self.R, inward(c, cc, 1.0 / self.R))[:, 0]
        step = np.concatenate([np.abs(la - ia) / la, np.abs(lc - ic) / lc])
        print(f"\nneighbour variation over one texel: median {100 * np.median(step):.2f} %, 90th "
              f"{100 * np.percentile(step, 90):.2f} %")
        # The same light map without its border clamping and dilation (texels outside the islands empty): what a
        # naive rasterizer shows along seams.
        s = harness.addon_module('bake.scene.texels').texel_samples(spot, dg, self.R)
        bare = np.zeros_like(lit)
        bare[s.texels[~s.border]] = lit[s.texels[~s.border]]
        na, nc = bilinear(bare, self.R, a)[:, 0], bilinear(bare, self.R, c)[:, 0]
        naive = np.abs(na - nc) / np.maximum(0.5 * (na + nc), 1e-6)
        print(f"\nSpot seams ({len(a)} points): relative difference across seams median {100 * np.median(seam):.2f} %, "
              f"90th percentile {100 * np.percentile(seam, 90):.2f} %; without clamping and dilation "
              f"{100 * np.median(naive):.2f} % / {100 * np.percentile(naive, 90):.2f} %")
        # Across a seam the light map changes less than between neighbouring points one texel apart inside an
        # island (no visible seam); a map without clamped borders and dilation has seams far above that.
        self.assertLess(np.median(seam), np.median(step))
        self.assertLess(np.percentile(seam, 90), np.percentile(step, 90))
        self.assertGreater(np.median(naive), 5 * np.median(step))
        # Island border texels differ from their interior neighbours no more than interior neighbours do.
        border, interior = self.neighbour_differences(lit[:, 0], s)
        print(f"texel vs interior neighbour: border texels median {100 * np.median(border):.2f} %, interior texels "
              f"{100 * np.median(interior):.2f} % ({len(border)} / {len(interior)} texels)")
        self.assertGreater(len(border), 50)
        self.assertLess(np.median(border), 1.3 * np.median(interior))     # 1.27 in the world with a y term

    def neighbour_differences(self, values, s):
        """Relative differences |v(t) - v(n)| / v(n) over pairs of a covered texel t and a 4-neighbour n that is an
        interior texel: (pairs whose t is a border texel, pairs whose t is interior)."""
        R = self.R
        interior = np.zeros((R, R), bool)
        interior.ravel()[s.texels[~s.border]] = True
        border = np.zeros((R, R), bool)
        border.ravel()[s.texels[s.border]] = True
        img = values.reshape(R, R)
        out = ([], [])
        for dj, di in ((0, 1), (1, 0), (0, -1), (-1, 0)):
            nb_ok = np.roll(np.roll(interior, -dj, 0), -di, 1)           # the neighbour (j + dj, i + di) is interior
            nb = np.roll(np.roll(img, -dj, 0), -di, 1)
            edge = np.zeros((R, R), bool)                                 # no wrap-around at the image edges
            edge[max(0, -dj):R - max(0, dj), max(0, -di):R - max(0, di)] = True
            rel = np.abs(img - nb) / np.maximum(nb, 1e-6)
            out[0].append(rel[border & nb_ok & edge])
            out[1].append(rel[interior & nb_ok & edge])
        return np.concatenate(out[0]), np.concatenate(out[1])


class _patched:
    """Set module attributes for a ``with`` block (restored after)."""

    def __init__(self, module, **values):
        self.module, self.values = module, values

    def __enter__(self):
        self.old = {k: getattr(self.module, k) for k in self.values}
        for k, v in self.values.items():
            setattr(self.module, k, v)

    def __exit__(self, *exc):
        for k, v in self.old.items():
            setattr(self.module, k, v)


def _run_bounces(bounce, T0, entries, bounces, nodes, smooth=None):
    steps = bounce.bounce_steps(T0, entries, bounces, smooth, nodes)
    while True:
        try:
            next(steps)
        except StopIteration as stop:
            return np.array(stop.value)


class PatchBounceTest(unittest.TestCase):
    """``bounce.bounce_steps`` with patches (``nodes``): the bounces before the last on the patches' system, the last
    one over the full entries; checked against every bounce over the full entries (``nodes`` None)."""

    @classmethod
    def setUpClass(cls):
        cls.bounce = harness.addon_module('bake.transfer.bounce')

    def system(self, rng, V, per_row, K=5):
        """A random gather system: (T0 (V, K), entries: one gather_entries-like tuple, rows sorted)."""
        rows = np.repeat(np.arange(V), per_row)
        cols = rng.integers(0, V, rows.size)
        w = rng.uniform(0.0, 0.9 / per_row, (rows.size, 3))          # row sums below 1: the bounces converge
        return rng.standard_normal((V, K)), [(rows, cols, w, w * rng.uniform(0.2, 0.9, w.shape))]

    def test_every_bounce_against_matrix_powers(self):
        """B bounces of a random gather system are X_B = sum_{b=0..B} W^b T0 per channel, W the dense matrix of its
        entries (W[row, col] += w), computed here with plain matrix products: over the full entries and with one
        patch per row, for 1, 2 and 4 bounces (one bounce fewer or more is off by a whole W^B T0)."""
        rng = np.random.default_rng(3)
        V = 80
        T0, entries = self.system(rng, V, 6)
        rows, cols, w, _w2 = entries[0]
        W = np.zeros((3, V, V))
        for c in range(3):
            np.add.at(W[c], (rows, cols), w[:, c])
        for bounces in (1, 2, 4):
            want = np.empty((V, 3, T0.shape[1]))
            for c in range(3):
                term, total = T0.copy(), T0.copy()
                for _ in range(bounces):
                    term = W[c] @ term
                    total += term
                want[:, c] = total
            self.assertGreater(np.abs(term).max(), 1e-3 * np.abs(want).max())     # the last bounce matters
            for nodes, tol in ((None, 1e-9), (np.arange(V), 1e-6)):          # patched bounces gather in float32
                got = _run_bounces(self.bounce, T0, entries, bounces, nodes)
                np.testing.assert_allclose(got, want, rtol=0, atol=tol * np.abs(want).max())

    def test_one_row_per_patch_is_exact(self):
        rng = np.random.default_rng(1)
        T0, entries = self.system(rng, 300, 12)
        moments = {}

        def smooth(tag, bounces):
            def f(b, G, M):              # as transfer's hook: the last bounce only
                moments[tag] = M
                return 0.5 * G if b == bounces else G
            return f
        for bounces in (1, 2, 4):
            exact = _run_bounces(self.bounce, T0, entries, bounces, None, smooth("exact", bounces))
            for dense in (6000, 0):                        # the dense patches' system and the sparse one
                with _patched(self.bounce, DENSE_NODES=dense):
                    alone = _run_bounces(self.bounce, T0, entries, bounces, np.arange(300), smooth("alone", bounces))
                np.testing.assert_allclose(alone, exact, rtol=0, atol=1e-6 * np.abs(exact).max())
                np.testing.assert_allclose(moments["alone"], moments["exact"], rtol=1e-6)

    def test_dense_system_per_entry(self):
        """``bounce.dense_system`` (per block of node rows, the blocks in threads) against a sum over every entry
        into the whole matrix; the same bits for any block size and thread count (the sums keep the entries'
        order)."""
        rng = np.random.default_rng(6)
        V, E = 120, 3000
        nodes = np.sort(np.concatenate([np.arange(23), rng.integers(0, 23, V - 23)]))
        rows = np.repeat(rng.permutation(V), rng.multinomial(E, np.full(V, 1.0 / V)))   # runs, not in row order
        cols = rng.integers(0, V, E)
        cols[rows == 7] = 0                                   # a node row whose rows read one node only
        w = rng.uniform(0.0, 0.1, (E, 3))
        used, U = self.bounce.used_nodes(rows, cols, nodes)
        P = harness.addon_module('bake.transfer.parallel')
        C0, share = self.bounce.dense_system(rows, cols, w, nodes, used, U)
        key = used[rows] * U + used[cols]                    # every element's sum over its entries in their order
        want = np.stack([np.bincount(key, w[:, c] * share[rows, c], minlength=U * U).reshape(U, U)
                         for c in range(3)]).astype(np.float32)
        np.testing.assert_array_equal(C0, want)
        self.assertGreater(U, 20)
        for block, threads in ((5, 1), (5, 3), (U, 2), (1, 2)):
            with _patched(self.bounce, DENSE_BLOCK=block), _patched(P, THREADS=threads):
                C, _share = self.bounce.dense_system(rows, cols, w, nodes, used, U)
            np.testing.assert_array_equal(C, C0, err_msg=f"block {block}, threads {threads}")

    def test_dense_last_bounce_per_entry(self):
        """``bounce._gather_rows`` (the dense patched last bounce: rows in padded batches, threads, the patches'
        part added per row first) against a sum over every entry, rows of different lengths, X per channel."""
        rng = np.random.default_rng(4)
        V, U, K = 200, 17, 6
        lengths = rng.integers(1, 40, V)
        lengths[rng.choice(V, 20, replace=False)] = 0               # rows without entries
        rows = np.repeat(rng.permutation(V), lengths[rng.permutation(V)])   # one run per row, not sorted
        cols = rng.integers(0, V, rows.size)
        w, w2 = rng.uniform(0.0, 0.1, (rows.size, 3)), rng.uniform(0.0, 0.1, (rows.size, 3))
        X, X2, Gu = rng.standard_normal((V, 3, K)), rng.uniform(0, 1, (V, 3)), rng.standard_normal((U, 3, K))
        used = rng.integers(0, U, V)
        want = np.zeros((V, 3, K))
        np.add.at(want, rows, w[:, :, None] * (X[cols] + Gu[used[cols]]))
        want_m = np.zeros((V, 3))
        np.add.at(want_m, rows, w2 * X2[cols])
        for batch, threads in ((64, 2), (7, 3)):
            with _patched(self.bounce, ROW_BATCH=batch), _patched(harness.addon_module('bake.transfer.parallel'),
                                                                THREADS=threads):
                G, M = self.bounce._gather_rows(rows, cols, w, X, w2, X2, used, Gu)
            np.testing.assert_allclose(G, want, rtol=0, atol=1e-5 * np.abs(want).max())
            np.testing.assert_allclose(M, want_m, rtol=1e-5)
        G1, _ = self.bounce._gather_rows(rows, cols, w, X[:, :1], None, None, used, Gu)      # one X for all channels
        want1 = np.zeros((V, 3, K))
        np.add.at(want1, rows, w[:, :, None] * (X[cols, :1] + Gu[used[cols]]))
        np.testing.assert_allclose(G1, want1, rtol=0, atol=1e-5 * np.abs(want1).max())

    def test_rows_in_several_runs_take_the_sparse_path(self):
        """A row whose entries come in two runs (two entry lists) is gathered right (the sparse path)."""
        rng = np.random.default_rng(5)
        T0, entries = self.system(rng, 120, 10)
        r, c, w, w2 = entries[0]
        half = r.size // 2
        split = [(r[:half], c[:half], w[:half], w2[:half]), (r[:half][::-1].copy(), c[half:2 * half], w[half:2 * half],
                                                              w2[half:2 * half])]
        self.assertFalse(self.bounce._one_run_per_row(np.concatenate([e[0] for e in split])))
        nodes = np.arange(120) // 4
        exact = _run_bounces(self.bounce, T0, split, 3, None)
        with _patched(self.bounce, DENSE_NODES=0):
            sparse = _run_bounces(self.bounce, T0, split, 3, nodes)
        patched = _run_bounces(self.bounce, T0, split, 3, nodes)
        np.testing.assert_allclose(patched, sparse, rtol=0, atol=1e-6 * np.abs(exact).max())
        self.assertGreater(np.abs(patched - exact).max(), 1e-4)       # the patches were used

    def test_patches_exact_where_the_light_is_constant_per_patch(self):
        """Rows in patches, T0 the same over each patch and every row of a patch reading each patch with the same
        total weight (split at random over its rows): the bounced light is constant per patch, so the patches'
        system loses nothing, while the weights it reads rows by differ from row to row."""
        rng = np.random.default_rng(2)
        P, size, K = 20, 7, 4
        V = P * size
        nodes = rng.permutation(np.repeat(np.arange(P), size))
        members = [np.flatnonzero(nodes == p) for p in range(P)]
        patch_w = rng.uniform(0.0, 0.9 / P, (P, P, 3))                   # patch -> patch total weights
        rows, cols, w = [], [], []
        for r in range(V):
            for q in range(P):
                split = rng.dirichlet(np.ones(size))
                rows.append(np.full(size, r))
                cols.append(members[q])
                w.append(split[:, None] * patch_w[nodes[r], q][None, :])
        rows, cols, w = np.concatenate(rows), np.concatenate(cols), np.concatenate(w)
        entries = [(rows, cols, w, w)]
        T0 = rng.standard_normal((P, K))[nodes]
        for bounces in (2, 3, 5):
            exact = _run_bounces(self.bounce, T0, entries, bounces, None)
            patched = _run_bounces(self.bounce, T0, entries, bounces, nodes)
            np.testing.assert_allclose(patched, exact, rtol=0, atol=1e-6 * np.abs(exact).max())
            with _patched(self.bounce, KEY_PIECE=997, DENSE_NODES=0):    # sparse, the patches' sums in pieces
                pieces = _run_bounces(self.bounce, T0, entries, bounces, nodes)
            np.testing.assert_allclose(pieces, patched, rtol=0, atol=1e-6 * np.abs(exact).max())
        # A partition the light does not follow changes the result (the test can fail).
        other = _run_bounces(self.bounce, T0, entries, 3, np.arange(V) % P)
        self.assertGreater(np.abs(other - _run_bounces(self.bounce, T0, entries, 3, None)).max(), 1e-3)


class PatchedLightMapTest(TexelBakeCase):
    """Light maps gather the light bounced more than once per patch of texels (``lightmap.PATCH_SIDE``): on the
    ground under the sphere at 64 x 64 texels (patches of 2 x 2), 3 bounces, the same lighting as every bounce per
    texel within a small fraction of the indirect light."""
    R = 64

    def test_patches_against_every_bounce_per_texel(self):
        b = sup.bpy()
        self.sphere.data.materials[0].diffuse_color = (0.8, 0.8, 0.8, 1.0)
        lit = {}
        for side in (0, self.lm.PATCH_SIDE):
            old, self.lm.PATCH_SIDE = self.lm.PATCH_SIDE, side
            try:
                self.bake([self.ground, self.sphere], target='AUTO', texel_density=0.0, mode='INTERREFLECTED',
                          bounces=3, samples=256)
            finally:
                self.lm.PATCH_SIDE = old
            self.assertTrue(self.texel_store.is_baked(self.ground.data))
            lit[side] = self.texel_lighting(self.ground)
        exact, patched = lit[0], lit[self.lm.PATCH_SIDE]
        self.bake([self.ground, self.sphere], target='AUTO', texel_density=0.0, mode='SHADOWED', samples=256)
        direct = self.texel_lighting(self.ground)
        indirect = sup.rel_rms(exact, direct)
        diff = sup.rel_rms(patched, exact)
        print(f"\npatched bounces ({self.R // self.lm.PATCH_SIDE}x{self.R // self.lm.PATCH_SIDE} texels a patch) vs "
              f"every bounce per texel, {self.R}x{self.R}: {100 * diff:.3f} % (indirect light {100 * indirect:.1f} %)")
        self.assertGreater(indirect, 0.02)
        self.assertGreater(diff, 0.0)                    # patches were used
        self.assertLess(diff, 0.05 * indirect)
        self.assertAlmostEqual(float(np.mean(patched) / np.mean(exact)), 1.0, delta=0.002)


class TexelGatherTest(TexelBakeCase):
    """``lightmap.TexelGather``'s entries against a per-hit computation: two light maps (the ground and a wall, so
    two tables) and the sphere's vertices, rays cast with the scene's BVH."""
    R = 12

    def test_entries_per_hit(self):
        b = sup.bpy()
        wall = plane_with_uv("Wall", size=3.0, location=(0.0, -1.5, 1.2))
        wall.rotation_euler = (math.radians(80), 0.0, 0.0)
        wall.data.materials.append(sup.diffuse_material("Green", (0.2, 0.7, 0.3)))
        b.context.view_layer.update()
        settings = self.T.BakeSettings(mode='INTERREFLECTED')
        dg = b.context.evaluated_depsgraph_get()
        objects = [self.ground, wall, self.sphere]
        maps = self.lm.LightMaps([self.ground.name, wall.name], self.R).samples(objects, dg)
        geo, _ = self.T._geometry(dg, b.context.view_layer, objects, settings, [], set(maps))
        harness.addon_module('bake.scene.albedo').measure(geo, dg)
        base, tables = geo.vertex_count, {}
        for name, ts in maps.items():
            tables[geo.index_of(name)] = (ts, base)
            base += len(ts)
        gather = self.lm.TexelGather(geo, tables, base)
        self.assertEqual(gather.mapped, set(tables))
        rng = np.random.default_rng(3)
        n = 400
        origins = np.column_stack([rng.uniform(-1.2, 1.2, n), rng.uniform(-1.0, 1.0, n), rng.uniform(0.05, 2.0, n)])
        dirs = rng.standard_normal((n, 3))
        dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
        bvh = geo.bvh()
        hits = [(k, bvh.ray_cast(origins[k].tolist(), dirs[k].tolist())) for k in range(n)]
        hits = [(k, h[2], h[3]) for k, h in hits if h[2] is not None]
        k = np.array([h[0] for h in hits])
        tri = np.array([h[1] for h in hits], dtype=np.int64)
        dist = np.array([h[2] for h in hits])
        rows = rng.integers(0, 5, len(k))                  # a few gathering rows
        S = rng.uniform(50.0, 100.0, len(k))
        for nearest in (True, False):                      # the nearest texel (the default), then bilinear
            with _patched(self.lm, NEAREST=nearest):
                self.check_entries(gather, geo, tables, rows, origins[k], dirs[k], tri, dist, S, hits, nearest)

    def test_nearest_texel_with_a_sample(self):
        """A hit reads the texel its UV lies in; where that one has no sample, the nearest of the four around the UV
        that has one (the largest bilinear weight among them); bilinear over those four with NEAREST off. One
        triangle over a 4 x 4 map whose texel (1, 1) has no sample."""
        g = object.__new__(self.lm.TexelGather)
        g.tri_res, g.lut_start = np.array([4]), np.array([0])
        g.tri_uv = np.array([[[0.0, 0.0], [1.0, 0.0], [0.0, 1.0]]])            # bc (1 - u - v, u, v) -> UV (u, v)
        g.lut = np.arange(16)
        g.lut[1 * 4 + 1] = -1
        uv = np.array([[0.30, 0.10], [0.30, 0.30], [0.45, 0.33]])             # texel (1, 0); (1, 1) twice
        bc = np.column_stack([1 - uv.sum(axis=1), uv])
        tri = np.zeros(3, np.int64)
        cols, wts = g._texels(tri, bc)
        got = [{int(c): float(w) for c, w in zip(cr, wr) if w > 0} for cr, wr in zip(cols, wts)]
        self.assertEqual(got[0], {1: 1.0})                    # its own texel
        # (0.30, 0.30) * 4 - 0.5 = (0.7, 0.7): the four around are texels (0..1, 0..1); (1, 1) has none, the
        # largest of the rest: (1, 0) and (0, 1) tie at 0.7 * 0.3 (share), (0, 0) 0.09
        self.assertEqual(set(got[1]), {1, 4})
        self.assertAlmostEqual(got[1][1], 0.5)
        # (0.45, 0.33) -> (1.3, 0.82): texels (1..2, 0..1); without (1, 1): (1, 0) 0.7 * 0.18, (2, 0) 0.3 * 0.18,
        # (2, 1) 0.3 * 0.82 = 0.246, the largest
        self.assertEqual(got[2], {6: 1.0})                    # texel (2, 1)
        with _patched(self.lm, NEAREST=False):
            cols, wts = g._texels(tri, bc)
        w = {int(c): float(x) for c, x in zip(cols[2], wts[2]) if x > 0}
        total = 0.7 * 0.18 + 0.3 * 0.18 + 0.3 * 0.82
        self.assertEqual(set(w), {1, 2, 6})
        self.assertAlmostEqual(w[1], 0.7 * 0.18 / total)
        self.assertAlmostEqual(w[6], 0.3 * 0.82 / total)

    def check_entries(self, gather, geo, tables, rows, origins, dirs, tri, dist, S, hits, nearest):
        """The gather's entries of these hits against the per-hit computation (the nearest texel with a sample,
        or the four around the hit's UV bilinearly)."""
        r, c, w, _w2, *_ = gather(geo, rows, origins, dirs, tri, dist, S)
        with _patched(self.lm, SPLIT_HITS=16):          # the hits in two threads
            split = gather(geo, rows, origins, dirs, tri, dist, S)
        np.testing.assert_array_equal(split[0], r)
        np.testing.assert_array_equal(split[1], c)
        np.testing.assert_array_equal(split[2], w)
        np.testing.assert_array_equal(split[3], _w2)
        got = {}
        for i, (a, q) in enumerate(zip(r, c)):               # a (row, texel) pair may repeat: its weights add up
            got[(int(a), int(q))] = got.get((int(a), int(q)), 0.0) + w[i].astype(np.float64)
        self.assertTrue(np.all(np.diff(r) >= 0))
        self.assertTrue(np.all(w > 0))
        want, on_maps = {}, 0
        for i in range(len(tri)):
            if np.dot(dirs[i], geo.tri_normals[tri[i]]) >= 0:
                continue                                     # a back face gathers nothing
            P = geo.positions[geo.triangles[tri[i]]]
            p = origins[i] + dirs[i] * dist[i]
            A = np.column_stack([P[1] - P[0], P[2] - P[0]])
            vw = np.linalg.lstsq(A, p - P[0], rcond=None)[0]
            bc = np.clip([1 - vw.sum(), vw[0], vw[1]], 0, 1)
            bc /= bc.sum()
            alb = geo.hit_albedo(tri[i:i + 1], bc[None])[0]
            oi = int(np.searchsorted(geo.triangle_offset, tri[i], side="right") - 1)
            if oi in tables:
                on_maps += 1
                ts, first = tables[oi]
                a = int(geo.triangle_offset[oi])
                uv = bc @ ts.tri_uv[tri[i] - a]
                x, y = uv * ts.resolution - 0.5
                i0, j0 = int(np.floor(x)), int(np.floor(y))
                cells = []
                for ii, wx in ((i0, 1 - (x - i0)), (i0 + 1, x - i0)):
                    for jj, wy in ((j0, 1 - (y - j0)), (j0 + 1, y - j0)):
                        t = min(max(jj, 0), ts.resolution - 1) * ts.resolution + min(max(ii, 0), ts.resolution - 1)
                        e = np.flatnonzero((ts.texels == t) & ts.valid)
                        if e.size and wx * wy > 0:
                            cells.append((first + int(e[0]), wx * wy))
                if nearest:                                  # the largest bilinear weight alone (ties share)
                    top = max(wt for _q, wt in cells)
                    cells = [(q, wt) for q, wt in cells if wt >= top]
                tot = sum(wt for _q, wt in cells)
                cells = [(q, wt / tot) for q, wt in cells]
            else:
                cells = [(int(q), bc[j]) for j, q in enumerate(geo.triangles[tri[i]]) if geo.valid[q] and bc[j] > 0]
            for q, wt in cells:
                want[(int(rows[i]), q)] = want.get((int(rows[i]), q), 0.0) + alb * wt / S[i]
        self.assertGreater(on_maps, 50)
        self.assertGreater(len(hits) - on_maps, 20)        # the sphere's vertices too
        self.assertEqual(set(got), set(want))
        for key, value in want.items():
            np.testing.assert_allclose(got[key], value, rtol=1e-6, err_msg=str(key))


if __name__ == "__main__":
    unittest.main()

"""The glossy layer in the glTF export and the viewer (#36, docs/gltf.md "Glossy", docs/viewer.md).

A small glossy scene: a metal ball (roughness 0.6, scalar Shadowed vertex bake) on a dielectric floor (roughness
0.55, RGB Interreflected vertex bake) and a glossy dielectric shelf above it (roughness 0.6, an RGB Interreflected
32 x 32 light map with sun edges), the city HDRI at order 3 with its sun split out and turned so that the floor
mirrors it towards the camera; Set Up with glossy; the add-on's glTF export.

- the exported glossy parameters reproduce the add-on's shading: the documented formula (``format.shade`` and
  ``format.shade_glossy``, numpy) at the pixel centres of the vertex-baked objects (Blender's ray cast, the mesh's interpolated normals and
  transfer) against Eevee's render of the PRT materials (one sample at the pixel centre); with the glossy layer left
  out, or the view vector replaced by the normal, it is far off;
- the viewer in headless Chromium (as tests/test_viewer.py) against Eevee's render with 8 anti-aliasing samples,
  within 3%; with ``glossy=0`` (the layer off) far off.
"""

import math
import os
import sys
import unittest

import numpy as np

import harness
import sh
import test_bake_support as sup
from test_gltf import read_glb
from test_viewer import _skip_reason, bake_and_set_up, browser_and_bpy, page_error

sys.path.insert(0, os.path.join(harness.ROOT, "tools"))
sys.path.insert(0, os.path.join(harness.ROOT, "bench"))
import webviewer  # noqa: E402

W, H = 320, 180            # the viewer against Eevee (8 AA samples)
WN, HN = 160, 90           # the formula against Eevee at the pixel centres
ORDER = 3
CITY = os.path.join(harness.DATA, "hdri", "city.exr")
TOLERANCE = 0.03
FORMULA_TOLERANCE = 0.01
STRENGTH = 0.6
METAL = dict(color=(0.9, 0.6, 0.3), roughness=0.6, metallic=1.0)
FLOOR = dict(color=(0.35, 0.4, 0.45), roughness=0.55, metallic=0.0)
SHELF = dict(color=(0.2, 0.45, 0.25), roughness=0.6, metallic=0.0)
LIGHT_MAP = 32


def _material(name, color, roughness, metallic):
    b = sup.bpy()
    mat = b.data.materials.new(name)
    if b.app.version < (5, 0, 0):
        mat.use_nodes = True
    p = mat.node_tree.nodes["Principled BSDF"]
    p.inputs["Base Color"].default_value = (*color, 1.0)
    p.inputs["Roughness"].default_value = roughness
    p.inputs["Metallic"].default_value = metallic
    return mat


def _triangulated(obj):
    """Triangles only (the ray cast's polygon is then the rasterised triangle), smooth shaded."""
    import bmesh
    bm = bmesh.new()
    bm.from_mesh(obj.data)
    bmesh.ops.triangulate(bm, faces=bm.faces[:])
    bm.to_mesh(obj.data)
    bm.free()
    obj.data.polygons.foreach_set("use_smooth", [True] * len(obj.data.polygons))
    return obj


def build_scene(scene):
    b = sup.bpy()
    floor = _triangulated(sup.grid("Floor", size=4.0, cuts=16, mat=_material("Floor", **FLOOR)))
    for p in floor.data.polygons:
        p.use_smooth = False
    ball = _triangulated(sup.uv_sphere("Ball", radius=0.5, location=(0.0, 0.3, 0.5), segments=32, rings=16,
                                       mat=_material("Metal", **METAL)))
    import room
    shelf = room.panel("Shelf", (0.6, -1.2, 0.35), (1.0, 0.0, 0.0), (0.0, 1.0, 0.0), 4, 4, _material("Shelf", **SHELF))
    cam = b.data.objects.new("Camera", b.data.cameras.new("Camera"))
    cam.location = (0.0, -3.2, 2.0)
    cam.rotation_euler = (math.radians(62), 0.0, 0.0)
    cam.data.lens = 24.0
    scene.collection.objects.link(cam)
    scene.camera = cam
    b.context.view_layer.update()
    return floor, ball, shelf


def pixel_rays(scene, cam, w, h):
    """(origin (3,), directions (h, w, 3)) through the pixel centres, row 0 at the top."""
    frame = [cam.matrix_world @ v for v in cam.data.view_frame(scene=scene)]     # TR, BR, BL, TL
    tr, br, bl, tl = (np.array(v) for v in frame)
    o = np.array(cam.matrix_world.translation)
    u = (np.arange(w) + 0.5) / w
    v = (np.arange(h) + 0.5) / h
    top = tl[None] + u[:, None] * (tr - tl)[None]
    bottom = bl[None] + u[:, None] * (br - bl)[None]
    p = top[None] + v[:, None, None] * (bottom - top)[None]
    d = p - o
    return o, d / np.linalg.norm(d, axis=-1, keepdims=True)


def ray_hits(scene, origin, dirs, objects):
    """Per pixel: (object index or -1, position, barycentric weights (3,), the triangle's vertex indices (3,))."""
    from mathutils import Vector
    b = sup.bpy()
    dg = b.context.evaluated_depsgraph_get()
    h, w = dirs.shape[:2]
    which = np.full((h, w), -1)
    pos = np.zeros((h, w, 3))
    bary = np.zeros((h, w, 3))
    tri = np.zeros((h, w, 3), int)
    names = [o.name for o in objects]
    for j in range(h):
        for i in range(w):
            hit, loc, _n, index, ob, _m = scene.ray_cast(dg, Vector(origin), Vector(dirs[j, i]))
            if not hit or ob.name not in names:
                continue
            k = names.index(ob.name)
            me = objects[k].data
            vs = list(me.polygons[index].vertices)
            P = np.array([objects[k].matrix_world @ me.vertices[q].co for q in vs])
            x = np.array(loc)
            T = np.stack([P[1] - P[0], P[2] - P[0]], axis=1)
            ab = np.linalg.lstsq(T, x - P[0], rcond=None)[0]
            which[j, i], pos[j, i], bary[j, i], tri[j, i] = k, x, (1 - ab.sum(), ab[0], ab[1]), vs
    return which, pos, bary, tri


def interior(which, erode=1):
    """Pixels whose object is also every neighbour's (``erode`` pixels in from silhouettes and other objects)."""
    ok = which >= 0
    for _ in range(erode):
        c = ok.copy()
        for sl_a, sl_b in (((slice(1, None),), (slice(None, -1),)), ((slice(None, -1),), (slice(1, None),))):
            c[sl_a] &= ok[sl_b] & (which[sl_a] == which[sl_b])
        c[:, 1:] &= ok[:, :-1] & (which[:, 1:] == which[:, :-1])
        c[:, :-1] &= ok[:, 1:] & (which[:, :-1] == which[:, 1:])
        ok = c
    return ok


class GlossyScene(unittest.TestCase):
    @classmethod
    def setUpClass(cls):
        harness.ensure_addon()
        b = sup.bpy()
        from test_shading import eevee_engine
        cls.fmt = harness.addon_module("bake.export.format")
        cls.scene = scene = harness.reset()
        cls.objects = build_scene(scene)
        scene.prt.split_sun = True
        assert b.ops.prt.load_hdri(filepath=CITY, order=ORDER) == {'FINISHED'}
        lighting = harness.addon_module("bake.lighting.lighting")
        d = lighting.scene_suns(scene)[0][0]
        scene.prt.env_rotation.z = math.pi / 2 - math.atan2(d[1], d[0])       # the sun ahead of the camera
        assert b.ops.prt.load_hdri(filepath=CITY, order=ORDER) == {'FINISHED'}
        scene.prt.strength = STRENGTH
        cls.suns = lighting.scene_suns(scene)
        floor, ball, shelf = cls.objects
        bake_and_set_up(b, [([floor], 'INTERREFLECTED', 'VERTICES'), ([ball], 'SHADOWED', 'VERTICES'),
                            ([shelf], 'INTERREFLECTED', 'TEXELS')], cls.objects, ORDER, LIGHT_MAP, glossy=True)
        r = scene.render
        r.image_settings.file_format, r.image_settings.color_depth = 'OPEN_EXR', '32'
        r.film_transparent = True
        scene.view_settings.view_transform = 'Standard'
        scene.view_settings.look = 'None'
        scene.view_settings.exposure = 0.0
        scene.view_settings.gamma = 1.0
        r.engine = eevee_engine(b)
        cls.centres = cls.render("centres", WN, HN, 1, 0.01)
        cls.eevee = cls.render("aa", W, H, 8, 1.5)
        cls.glb = harness.tmp_path("viewer_glossy.glb")
        with harness.CapturedOutput():
            assert b.ops.export_scene.gltf(filepath=cls.glb, export_format='GLB', export_cameras=True,
                                           export_yup=True) == {'FINISHED'}
        cls.js, _bin = read_glb(cls.glb)
        cls.browser, why = _skip_reason()
        cls.page = None
        if why:
            cls.why = why
            return
        if os.environ.get("PRT_VIEWER_KEEP"):
            import shutil
            shutil.copy(cls.glb, os.environ["PRT_VIEWER_KEEP"])
        server, base = webviewer.serve([cls.glb])
        try:
            url = webviewer.page_url(base, cls.glb) + f"&w={W}&h={H}&bare"
            shots = {k: harness.tmp_path(f"viewer_glossy_{k}.rgba") for k in ("on", "off")}
            cls.page_run = webviewer.drive(url, [
                {"op": "pixels", "out": shots["on"]}, {"op": "glossy", "on": False}, {"op": "pixels", "out": shots["off"]},
                {"op": "info"}], cls.browser)
        finally:
            server.shutdown()
        cls.page = {k: np.fromfile(p, np.uint8).reshape(H, W, 4) for k, p in shots.items()}

    @classmethod
    def render(cls, name, w, h, samples, filter_size):
        b = sup.bpy()
        scene = cls.scene
        r = scene.render
        r.resolution_x, r.resolution_y, r.resolution_percentage = w, h, 100
        r.filter_size = filter_size
        if hasattr(scene.eevee, "taa_render_samples"):
            scene.eevee.taa_render_samples = samples
        path = harness.tmp_path(f"viewer_glossy_{name}.exr")
        r.filepath = path
        b.ops.render.render(write_still=True)
        return sh.read_exr(path)

    def extension(self, name):
        for mesh in self.js["meshes"]:
            if mesh["name"] == name:
                return mesh["primitives"][0]["extensions"]["PRTBAKE_transfer"]
        raise KeyError(name)

    def formula(self, views=None, glossy=True):
        """The documented shading (numpy) at the pixel centres: (linear RGB (HN, WN, 3), interior mask)."""
        vs = harness.addon_module("bake.store.vertex_store")
        scene = self.scene
        root = self.js["extensions"]["PRTBAKE_transfer"]
        L = np.reshape(root["lighting"], (-1, 3))
        sun_flux = np.reshape([s["flux"] for s in root["suns"]], (-1, 3))
        origin, dirs = pixel_rays(scene, scene.camera, WN, HN)
        if not hasattr(self, "_hits"):
            type(self)._hits = ray_hits(scene, origin, dirs, self.objects[:2])     # the shelf: -1
        which, pos, bary, tri = self._hits
        out = np.zeros((HN, WN, 3))
        for k, obj in enumerate(self.objects[:2]):           # the vertex bakes
            sel = which == k
            ext = self.extension(obj.data.name)
            flat, _meta = vs._read_flat(obj.data, vs.read_meta(obj.data))
            normals = np.array([v.normal for v in obj.data.vertices])
            w = bary[sel][..., None]
            t = (flat[tri[sel]] * w).sum(axis=1)
            n = (normals[tri[sel]] * w).sum(axis=1)
            n /= np.linalg.norm(n, axis=1, keepdims=True)
            v = -dirs[sel] if views is None else views(n, -dirs[sel])
            fluxes = np.array([sun_flux[c["sun"]] if "sun" in c else c["flux"] for c in ext["columns"]])
            lit = self.fmt.shade(t, ext, L, sun_flux)
            albedo = np.tile((METAL if obj is self.objects[1] else FLOOR)["color"], (len(t), 1))
            if not glossy:
                out[sel] = albedo * lit
                continue
            weight, spec = self.fmt.shade_glossy(t, ext, L, fluxes, n, v, albedo, lit)
            out[sel] = albedo * lit * weight[:, None] + spec
        return out, interior(which)

    def formula_error(self, **kw):
        got, mask = self.formula(**kw)
        ref = self.centres[..., :3]
        return float(np.abs(got - ref)[mask].mean() / ref[mask].mean()), int(mask.sum())

    def test_file_has_the_glossy_layer(self):
        root = self.js["extensions"]["PRTBAKE_transfer"]
        self.assertEqual(root["version"], 2)
        ball, floor = self.extension("Ball")["glossy"], self.extension("Floor")["glossy"]
        self.assertEqual((ball["metallic"], floor["metallic"]), (1.0, 0.0))
        self.assertEqual([l["f0"] for l in ball["layers"]], ["baseColor"])
        self.assertAlmostEqual(floor["layers"][0]["f0"][0], 0.04, places=4)       # IOR 1.5 (Specular IOR Level 0.5)
        self.assertEqual((ball["roughness"], floor["roughness"]), (0.6, 0.55))
        self.assertEqual(len(ball["suns"]), 1)
        self.assertFalse(ball["fillOccluded"])
        self.assertTrue(floor["fillOccluded"])
        self.assertEqual(ball["occlusion"]["order"], ORDER)

    def test_formula_reproduces_eevee(self):
        err, n = self.formula_error()
        print(f"\nglossy formula (numpy, the file's parameters) vs Eevee at {n} pixel centres: {100 * err:.3f}%")
        self.assertGreater(n, WN * HN // 4)
        self.assertLess(err, FORMULA_TOLERANCE)
        off, _n = self.formula_error(glossy=False)
        normal, _n = self.formula_error(views=lambda n, v: n)
        print(f"without the glossy layer: {100 * off:.2f}%; the view vector replaced by the normal: {100 * normal:.2f}%")
        self.assertGreater(off, 5 * FORMULA_TOLERANCE)
        self.assertGreater(normal, 5 * FORMULA_TOLERANCE)

    def viewer(self):
        if self.page is None:
            self.skipTest(f"the viewer's browser tests: {self.why}")
        return self.page

    def test_viewer_against_eevee(self):
        page = self.viewer()
        errors = [c for c in self.page_run["console"] if c.startswith(("error", "pageerror"))]
        self.assertEqual(errors, [])
        err, n = page_error(page["on"], self.eevee)
        off, _n = page_error(page["off"], self.eevee)
        keep = os.environ.get("PRT_VIEWER_KEEP")
        if keep:
            from test_viewer import srgb8
            png = harness.addon_module("bake.store.png")
            b = self.eevee
            ref = np.concatenate([srgb8(b[..., :3]), np.full(b.shape[:2] + (1,), 255.0)], axis=2).astype(np.uint8)
            both = np.concatenate([page["on"], ref, page["off"]], axis=1)[::-1]
            with open(os.path.join(keep, "viewer_glossy_vs_eevee.png"), "wb") as f:
                f.write(png.encode(np.ascontiguousarray(both)))
        print(f"\nviewer vs Eevee, glossy: {100 * err:.2f}% over {n} pixels; the glossy layer off: {100 * off:.2f}%")
        self.assertGreater(n, W * H // 4)
        self.assertLess(err, TOLERANCE)
        self.assertGreater(off, 2 * TOLERANCE)

    def test_viewer_light_map_against_eevee(self):
        """The light-mapped shelf alone (its pixels: the projected quad, 2 pixels in from its edges)."""
        page = self.viewer()
        from bpy_extras.object_utils import world_to_camera_view
        shelf = self.objects[2]
        from mathutils import Vector
        co = np.array([tuple(shelf.matrix_world @ v.co) for v in shelf.data.vertices])
        (x0, y0, z), (x1, y1, _z) = co.min(axis=0), co.max(axis=0)
        corners = [Vector((x, y, z)) for x, y in ((x0, y0), (x1, y0), (x1, y1), (x0, y1))]
        uv = np.array([tuple(world_to_camera_view(self.scene, self.scene.camera, c))[:2] for c in corners])
        px = np.stack([uv[:, 0] * W, (1 - uv[:, 1]) * H], axis=1)
        lo, hi = px.min(axis=0) + 2, px.max(axis=0) - 2
        yy, xx = np.mgrid[0:H, 0:W] + 0.5
        hull = _convex_mask(px, xx, yy, inset=2.0)
        mask = hull & (xx > lo[0]) & (xx < hi[0]) & (yy > lo[1]) & (yy < hi[1])
        from test_viewer import srgb8
        ref = srgb8(self.eevee[..., :3])[mask]
        err = float(np.abs(page["on"][..., :3][mask] - ref).mean() / ref.mean())
        off = float(np.abs(page["off"][..., :3][mask] - ref).mean() / ref.mean())
        print(f"\nthe light-mapped shelf ({int(mask.sum())} pixels): viewer vs Eevee {100 * err:.2f}%, "
              f"the glossy layer off {100 * off:.2f}%")
        self.assertGreater(mask.sum(), 500)
        self.assertLess(err, TOLERANCE)
        self.assertGreater(off, 2 * TOLERANCE)


HIGH_ORDER = 8              # the lobe tables against the exact per-pixel SH: the file's highest order
SUNRISE = os.path.join(harness.DATA, "hdri", "sunrise.exr")
TABLE_TOLERANCE = 0.003    # mean |tables - exact| / mean over the covered pixels, 8-bit sRGB
TABLE_MAX_LEVELS = 6       # the file's lighting (its sun split out): no pixel further than this in 8-bit levels
TABLE_FAR_SHARE = 0.03     # the sun left in the order-8 SH (the sunrise key, a dropped HDRI): the share of pixels
                           # further than TABLE_MAX_LEVELS (its ringing's sharp rings on the metal ball)


def page_difference(a, b, levels=TABLE_MAX_LEVELS):
    """(mean |a - b| / mean b, the largest |a - b| in 8-bit levels, the share of pixels further than ``levels``)
    over the pixels ``b`` covers (not black)."""
    a, b = a[..., :3].astype(np.float64), b[..., :3].astype(np.float64)
    cover = b.sum(axis=-1) > 0
    d = np.abs(a - b)[cover]
    return float(d.mean() / b[cover].mean()), float(d.max()), float((d.max(axis=-1) > levels).mean())


class GlossyTables(unittest.TestCase):
    """The page's default glossy path (the lobes read from tables of the lobe-filtered radiance, glossy.js
    LobeTable) against its exact path (``?glossy=exact``: the SH of each lobe per pixel) on the same scene at order
    8, sharper materials (the metal ball roughness 0.3, the floor 0.35) and two daytime keys: at the file's
    lighting, the rotation moved 90 and 200 degrees (the tables hold the unrotated lighting: the lookup turns),
    halfway between the keys (two tables mixed) and under a dropped HDRI (a rebuilt table). A table read turned by
    90 degrees about Z (the test hook ``setGlossyTurn``) must be far off."""

    @classmethod
    def setUpClass(cls):
        cls.browser, b = browser_and_bpy()
        cls.scene = scene = harness.reset()
        objects = build_scene(scene)
        for name, rough in (("Metal", 0.3), ("Floor", 0.35)):
            b.data.materials[name].node_tree.nodes["Principled BSDF"].inputs["Roughness"].default_value = rough
        scene.prt.split_sun = True
        assert b.ops.prt.load_hdri(filepath=CITY, order=HIGH_ORDER) == {'FINISHED'}
        lighting = harness.addon_module("bake.lighting.lighting")
        d = lighting.scene_suns(scene)[0][0]
        scene.prt.env_rotation.z = math.pi / 2 - math.atan2(d[1], d[0])
        assert b.ops.prt.load_hdri(filepath=CITY, order=HIGH_ORDER) == {'FINISHED'}
        scene.prt.strength = STRENGTH
        floor, ball, shelf = objects
        bake_and_set_up(b, [([floor], 'INTERREFLECTED', 'VERTICES'), ([ball], 'SHADOWED', 'VERTICES'),
                            ([shelf], 'INTERREFLECTED', 'TEXELS')], objects, HIGH_ORDER, LIGHT_MAP, glossy=True)
        daytime = harness.addon_module("bake.lighting.daytime")
        fluxes = np.array([f for _d, f in lighting.scene_suns(scene)]).reshape(-1, 3)
        daytime.keyframe(1, lighting.scene_lighting(scene), sun_fluxes=fluxes)
        daytime.keyframe(25, sh.project_equirect(sh.read_exr(SUNRISE)[..., :3], HIGH_ORDER), sun_fluxes=fluxes / 3)
        scene.frame_set(1)
        cls.glb = harness.tmp_path("viewer_glossy_tables.glb")
        with harness.CapturedOutput():
            assert b.ops.export_scene.gltf(filepath=cls.glb, export_format='GLB', export_cameras=True,
                                           export_yup=True) == {'FINISHED'}
        cls.js, _bin = read_glb(cls.glb)
        if os.environ.get("PRT_VIEWER_KEEP"):
            import shutil
            shutil.copy(cls.glb, os.environ["PRT_VIEWER_KEEP"])
        views = {"file": (1, 0), "rot90": (1, 90), "rot200": (1, 200), "between": (13, 0), "hdri": None}
        shot = lambda k: harness.tmp_path(f"viewer_glossy_tables_{k}.rgba")   # noqa: E731
        steps = []
        for name, view in views.items():
            for exact in (False, True):
                steps.append({"op": "glossyExact", "on": exact})
                if view is None:
                    steps += [{"op": "rotation", "deg": 0}, {"op": "frame", "frame": 1},
                              {"op": "hdri", "url": "files/sunrise.exr"}]
                else:
                    steps += [{"op": "rotation", "deg": view[1]}, {"op": "frame", "frame": view[0]}]
                steps.append({"op": "pixels", "out": shot(f"{name}_{'exact' if exact else 'tables'}")})
        server, base = webviewer.serve([cls.glb, SUNRISE])
        try:
            # Fresh pages: the dropped HDRI stays.
            run = webviewer.drive(webviewer.page_url(base, cls.glb) + f"&w={W}&h={H}&bare", steps[:-10], cls.browser)
            hdri = webviewer.drive(webviewer.page_url(base, cls.glb) + f"&w={W}&h={H}&bare", steps[-10:], cls.browser)
            turned = webviewer.drive(webviewer.page_url(base, cls.glb) + f"&w={W}&h={H}&bare", [
                {"op": "glossyTurn", "deg": 90}, {"op": "pixels", "out": shot("turned")},
                {"op": "glossyTurn", "deg": 0}, {"op": "glossy", "on": False}, {"op": "pixels", "out": shot("off")}],
                cls.browser)
        finally:
            server.shutdown()
        cls.console = run["console"] + hdri["console"] + turned["console"]
        names = [f"{n}_{m}" for n in views for m in ("tables", "exact")] + ["turned", "off"]
        cls.px = {k: np.fromfile(shot(k), np.uint8).reshape(H, W, 4) for k in names}

    def test_file_is_order_8(self):
        orders = [p["extensions"]["PRTBAKE_transfer"]["glossy"]["order"] for m in self.js["meshes"]
                  for p in m["primitives"] if "glossy" in p.get("extensions", {}).get("PRTBAKE_transfer", {})]
        self.assertEqual(len(orders), 3)
        self.assertEqual(max(orders), HIGH_ORDER)

    def test_tables_match_the_exact_path(self):
        errors = [c for c in self.console if c.startswith(("error", "pageerror"))]
        self.assertEqual(errors, [])
        px = self.px
        glossy = page_difference(px["off"], px["file_exact"])
        print(f"\nthe glossy layer itself (off vs exact): {100 * glossy[0]:.2f}%")
        got = {}
        for view in ("file", "rot90", "rot200", "between", "hdri"):
            got[view] = err, worst, far = page_difference(px[f"{view}_tables"], px[f"{view}_exact"])
            print(f"tables vs exact, {view}: {100 * err:.3f}% (largest {worst:.0f} levels, {100 * far:.2f}% of the "
                  f"pixels further than {TABLE_MAX_LEVELS})")
        turned = page_difference(px["turned"], px["file_exact"])
        print(f"a table read turned 90 degrees about Z vs exact: {100 * turned[0]:.2f}% (largest {turned[1]:.0f} "
              f"levels, {100 * turned[2]:.2f}% further than {TABLE_MAX_LEVELS})")
        for view, (err, worst, far) in got.items():
            self.assertLess(err, TABLE_TOLERANCE, view)
            if view in ("file", "rot90", "rot200"):
                self.assertLessEqual(worst, TABLE_MAX_LEVELS, view)
            else:
                self.assertLess(far, TABLE_FAR_SHARE, view)
        self.assertGreater(turned[0], 3 * TABLE_TOLERANCE)
        self.assertGreater(turned[1], TABLE_MAX_LEVELS)


def _convex_mask(points, xx, yy, inset):
    """Pixels inside the convex hull of ``points`` (N, 2), at least ``inset`` pixels from its edges."""
    c = points.mean(axis=0)
    order = np.argsort(np.arctan2(points[:, 1] - c[1], points[:, 0] - c[0]))
    hull = points[order]
    inside = np.ones(xx.shape, bool)
    for a, b in zip(hull, np.roll(hull, -1, axis=0)):
        e = b - a
        nrm = np.array([e[1], -e[0]]) / np.linalg.norm(e)
        if nrm @ (c - a) < 0:
            nrm = -nrm
        inside &= (xx - a[0]) * nrm[0] + (yy - a[1]) * nrm[1] > inset
    return inside



def eevee_and_glb(b, scene, name):
    """Eevee's render of ``scene`` (W x H, 8 samples, a 1.5 px filter, linear 'Standard' view, transparent film) and
    its .glb export with the camera: (the render (H, W, 4), the .glb's path), both named ``name``."""
    from test_shading import eevee_engine
    r = scene.render
    r.image_settings.file_format, r.image_settings.color_depth = 'OPEN_EXR', '32'
    r.film_transparent = True
    scene.view_settings.view_transform, scene.view_settings.look = 'Standard', 'None'
    scene.view_settings.exposure, scene.view_settings.gamma = 0.0, 1.0
    r.engine = eevee_engine(b)
    r.resolution_x, r.resolution_y, r.resolution_percentage = W, H, 100
    r.filter_size = 1.5
    if hasattr(scene.eevee, "taa_render_samples"):
        scene.eevee.taa_render_samples = 8
    r.filepath = harness.tmp_path(f"{name}.exr")
    b.ops.render.render(write_still=True)
    glb = harness.tmp_path(f"{name}.glb")
    with harness.CapturedOutput():
        assert b.ops.export_scene.gltf(filepath=glb, export_format='GLB', export_cameras=True,
                                       export_yup=True) == {'FINISHED'}
    return sh.read_exr(r.filepath), glb


class DiffuseBsdfFloor(unittest.TestCase):
    """Was a bug: a light-mapped floor whose material is a Diffuse BSDF (albedo 0.8) in a Sun lamp's light exported
    white (Blender's exporter reads only a Principled BSDF's color), so the viewer shaded it 1.25x too bright
    (10.4% from Eevee); the export now writes the Diffuse BSDF's color as the base color."""

    @classmethod
    def setUpClass(cls):
        cls.browser, b = browser_and_bpy()
        from test_lamps import sun_lamp
        from test_shading import constant_world
        scene = harness.reset()
        constant_world(b, scene, 0.1)
        assert b.ops.prt.world_to_sh(order=2, auto_order=False, split_sun=False) == {'FINISHED'}
        sun_lamp(elevation=40.0, azimuth=20.0, strength=4.0, color=(1.0, 1.0, 1.0), angle=1.0)
        floor = sup.grid("Floor", size=4.0, cuts=8, mat=sup.diffuse_material("white", (0.8, 0.8, 0.8)))
        cam = b.data.objects.new("Camera", b.data.cameras.new("Camera"))
        cam.location, cam.rotation_euler = (0.0, -5.0, 3.0), (math.radians(55), 0.0, 0.0)
        scene.collection.objects.link(cam)
        scene.camera = cam
        sup.select_only([floor])
        assert b.ops.prt.bake_transfer(order=2, mode='INTERREFLECTED', bounces=1, samples=32, target='TEXELS',
                                       resolution=16, texel_density=0.0) == {'FINISHED'}
        assert b.ops.prt.setup_shading() == {'FINISHED'}
        cls.eevee, glb = eevee_and_glb(b, scene, "viewer_floor")
        cls.js, _bin = read_glb(glb)
        server, base = webviewer.serve([glb])
        try:
            shot = harness.tmp_path("viewer_floor.rgba")
            webviewer.drive(webviewer.page_url(base, glb) + f"&w={W}&h={H}&bare", [{"op": "pixels", "out": shot}],
                            cls.browser)
        finally:
            server.shutdown()
        cls.page = np.fromfile(shot, np.uint8).reshape(H, W, 4)

    def test_floor_against_eevee(self):
        mat = self.js["materials"][self.js["meshes"][0]["primitives"][0]["material"]]
        np.testing.assert_allclose(mat["pbrMetallicRoughness"]["baseColorFactor"], [0.8, 0.8, 0.8, 1.0], atol=1e-6)
        err, n = page_error(self.page, self.eevee)
        print(f"\nthe Diffuse BSDF floor: viewer vs Eevee {100 * err:.2f}% over {n} pixels")
        self.assertGreater(n, 0.2 * W * H)
        self.assertLess(err, 0.01)


WALL_TOLERANCE = 0.006     # the viewer against Eevee on the wall: both shade the same formula (measured below)


class GradientWall(unittest.TestCase):
    """A dark glossy wall (roughness 0.4) beside a white floor in a Sun lamp's light, both light-mapped and
    Interreflected, seen at a grazing angle: the wall mirrors the sunlit floor through the light maps' sun gradients
    (linear and quadratic parts, ``bake.transfer.sungrad``), which the viewer reads from the file as Eevee does."""

    BAKE = dict(order=3, target='TEXELS', resolution=24, texel_density=0.0)
    WHAT = "light maps"

    @classmethod
    def baked_meta(cls, b, wall):
        return harness.addon_module("bake.store.images").read_transfer(b, wall.data)[1]

    @classmethod
    def setUpClass(cls):
        cls.browser, b = browser_and_bpy()
        scene = cls.scene = harness.reset()
        wall, floor = sup.wall_beside_floor(0.1, 40.0, 20.0, 4.0, 24, _material("Wall", (0.1, 0.1, 0.1), 0.4, 0.0),
                                            order=3, floor_cuts=16)
        d = np.array([0.35, -0.9, 0.25])                   # from the wall's middle toward the camera: grazing
        d /= np.linalg.norm(d)
        cam = b.data.objects.new("Camera", b.data.cameras.new("Camera"))
        cam.location = tuple(np.array([-2.0, 0.0, 1.2]) + 6.0 * d)
        cam.rotation_euler = (np.arccos(d[2]), 0.0, np.arctan2(d[1], d[0]) + np.pi / 2)
        cam.data.lens = 30.0
        scene.collection.objects.link(cam)
        scene.camera = cam
        sup.select_only([wall, floor])
        assert b.ops.prt.bake_transfer(mode='INTERREFLECTED', bounces=2, samples=128, **cls.BAKE) == {'FINISHED'}
        assert b.ops.prt.setup_shading(glossy=True) == {'FINISHED'}
        cls.meta = cls.baked_meta(b, wall)
        cls.eevee, glb = cls.eevee_glb = eevee_and_glb(b, scene, f"viewer_wall_{cls.BAKE['target'].lower()}")
        server, base = webviewer.serve([glb])
        try:
            url = webviewer.page_url(base, glb) + f"&w={W}&h={H}&bare"
            shots = {k: harness.tmp_path(f"viewer_wall_{k}.rgba") for k in ("on", "off")}
            webviewer.drive(url, [{"op": "pixels", "out": shots["on"]}, {"op": "glossy", "on": False},
                                  {"op": "pixels", "out": shots["off"]}], cls.browser)
        finally:
            server.shutdown()
        cls.page = {k: np.fromfile(p, np.uint8).reshape(H, W, 4) for k, p in shots.items()}
        o, dirs = pixel_rays(scene, cam, W, H)
        dg = b.context.evaluated_depsgraph_get()
        from mathutils import Vector
        cls.hit = np.array([[(lambda h: h[4].name if h[0] else "")(scene.ray_cast(dg, Vector(o), Vector(dv)))
                             for dv in row] for row in dirs])

    def error(self, shot, name):
        """Mean |viewer - Eevee| / Eevee's mean over the pixels whose centre ray meets object ``name`` (8-bit)."""
        from test_viewer import srgb8
        m = self.hit == name
        ref = srgb8(self.eevee[..., :3])[m]
        return float(np.abs(self.page[shot][..., :3][m] - ref).mean() / ref.mean()), int(m.sum())

    def test_viewer_against_eevee(self):
        self.assertEqual(self.meta["sun_gradients"], 1)
        self.assertEqual(self.meta["sun_gradient_values"], 9)
        (err, n), (off, _n) = self.error("on", "Wall"), self.error("off", "Wall")
        keep = os.environ.get("PRT_VIEWER_KEEP")
        if keep:
            from test_viewer import srgb8
            png = harness.addon_module("bake.store.png")
            b = self.eevee
            ref = np.concatenate([srgb8(b[..., :3]), np.full(b.shape[:2] + (1,), 255.0)], axis=2).astype(np.uint8)
            both = np.concatenate([self.page["on"], ref, self.page["off"]], axis=1)[::-1]
            with open(os.path.join(keep, "viewer_wall_vs_eevee.png"), "wb") as f:
                f.write(png.encode(np.ascontiguousarray(both)))
        print(f"\nthe glossy wall beside a sunlit floor ({self.WHAT} with sun gradients): viewer vs Eevee "
              f"{100 * err:.2f}% over {n} pixels, the glossy layer off {100 * off:.2f}%")
        self.assertGreater(n, 0.1 * W * H)
        self.assertLess(err, WALL_TOLERANCE)
        self.assertGreater(off, 5 * WALL_TOLERANCE)



class GradientWallRelit(GradientWall):
    """The same wall and floor baked to vertices at order 5 (RGB past Eevee's attributes: the relit layout): the
    wall's suns' gradients are summed under the fluxes on the CPU, by the add-on into its attributes and by the
    viewer on each relight (docs/gltf.md, sunGradients.summed)."""

    BAKE = dict(order=5, target='VERTICES')
    WHAT = "relit vertices"

    @classmethod
    def baked_meta(cls, b, wall):
        return harness.addon_module("bake.store.vertex_store").read_meta(wall.data)

    def test_file_says_summed(self):
        js = read_glb(self.eevee_glb[1])[0]
        exts = [p["extensions"]["PRTBAKE_transfer"] for m in js["meshes"] for p in m["primitives"]
                if "PRTBAKE_transfer" in (p.get("extensions") or {})]
        sgs = [e["glossy"]["sunGradients"] for e in exts if "sunGradients" in (e.get("glossy") or {})]
        self.assertEqual([(sg["columns"], sg["values"], sg["summed"]) for sg in sgs], [(1, 9, True)])   # the wall


if __name__ == "__main__":
    unittest.main()

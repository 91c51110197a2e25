"""The glTF viewer (viewer/, docs/viewer.md) in a real browser against Blender's renders of the same PRT materials.

A small room (floor, a back wall with a window, a side wall, a box and a ball: RGB and scalar light maps, RGB and
scalar vertex bakes) lit by the city HDRI (its sun split out: a column of the transfer), baked
Interreflected, Set Up (diffuse), keyed with two daytime keys (the city at frame 1, the sunrise at frame 25), rendered
by Eevee from its camera (Standard view transform, 8 anti-aliasing samples), exported to .glb by the add-on's
glTF export and opened in headless Chromium (Debian's chromium driven by tests/viewer_driver.mjs with
playwright-core): the page's pixels (8-bit sRGB) against Eevee's render converted to sRGB, as the mean absolute
error over the pixels Blender covers divided by their mean, <= 3%: the file's lighting, the environment rotated
90 degrees further (the file's Environment Rotation is 125 degrees: against Eevee at 215 degrees) and frame 13 between the keys (against
Eevee after frame_set(13)). The page's SH projection of a dropped HDRI against ``sh.project_equirect``.

Skips, naming what is missing, without Node.js/npm (the viewer's bundle) or Chromium (``tools/dev.py test``
installs it with apt-get when it can).
"""

import math
import os
import sys
import unittest

import numpy as np

import harness
import sh
import test_bake_support as sup

sys.path.insert(0, os.path.join(harness.ROOT, "tools"))
sys.path.insert(0, os.path.join(harness.ROOT, "bench"))
import webviewer  # noqa: E402

W, H = 320, 180
ORDER = 3          # RGB with one split sun: 8 attributes, so Set Up reads them in the material (not relit)
SUNSET = os.path.join(harness.DATA, "hdri", "sunset.exr")   # the projection test
CITY = os.path.join(harness.DATA, "hdri", "city.exr")       # the room: a high sun (48 degrees), split out
SUNRISE = os.path.join(harness.DATA, "hdri", "sunrise.exr")
KEYS = (1, 25)
MID = 13
TOLERANCE = 0.03
LIGHT_MAP = 32          # the floor's light map, texels per side
STRENGTH = 0.5         # the file's Strength (nothing clips white)
ENV_ROTATION = math.radians(125)     # the file's Environment Rotation Z: the sun comes in at the window


def _skip_reason():
    _bundle, browser, why = webviewer.ready()
    return browser, why


def browser_and_bpy():
    """(the browser, bpy with the add-on) for a browser test's setUpClass, or SkipTest where the viewer cannot run."""
    browser, why = _skip_reason()
    if why:
        raise unittest.SkipTest(f"the viewer's browser tests: {why}")
    harness.ensure_addon()
    return browser, sup.bpy()


def srgb8(linear):
    """Linear RGB -> 8-bit sRGB codes (float), as the page writes its canvas."""
    x = np.clip(linear, 0.0, 1.0)
    s = np.where(x <= 0.0031308, 12.92 * x, 1.055 * np.power(x, 1 / 2.4) - 0.055)
    return np.round(s * 255.0)


def page_error(page_rgba, blender_rgba, erode=1):
    """Mean |page - Blender| over the pixels Blender covers (alpha 1, ``erode`` pixels away from an uncovered
    one), divided by Blender's mean there: both 8-bit sRGB."""
    cover = blender_rgba[..., 3] > 0.999
    for _ in range(erode):
        c = cover.copy()
        c[1:] &= cover[:-1]
        c[:-1] &= cover[1:]
        c[:, 1:] &= cover[:, :-1]
        c[:, :-1] &= cover[:, 1:]
        cover = c
    ref = srgb8(blender_rgba[..., :3])[cover]
    got = page_rgba[..., :3].astype(np.float64)[cover]
    return float(np.abs(got - ref).mean() / ref.mean()), int(cover.sum())


def build_room(scene):
    """The test's room: (objects). Small enough for CI: ~600 vertices."""
    import room
    plaster = room.principled("Plaster", (0.75, 0.72, 0.68), 0.8)
    blue = room.principled("Blue paint", (0.15, 0.3, 0.65), 0.7)
    wood = room.principled("Wood", (0.45, 0.28, 0.15), 0.5)
    red = room.principled("Red ball", (0.7, 0.08, 0.05), 0.4)
    floor = room.principled("Floor", (0.6, 0.58, 0.55), 0.5)
    objs = [
        room.panel("Floor", (-2, -2, 0), (4, 0, 0), (0, 4, 0), 10, 10, floor),
        room.panel("Back wall", (-2, 2, 0), (4, 0, 0), (0, 0, 2.4), 10, 6, plaster, hole=(0.35, 0.65, 0.35, 0.8)),
        room.panel("Left wall", (-2, -2, 0), (0, 4, 0), (0, 0, 2.4), 10, 6, blue),
        room.box("Box", (0.2, 0.1, 0.0), (1.0, 0.9, 0.7), wood, cuts=3),
        room.ball("Ball", 0.35, (-0.9, -0.2, 0.35), red, 16),
    ]
    b = sup.bpy()
    cam = b.data.objects.new("Camera", b.data.cameras.new("Camera"))
    cam.location = (1.6, -4.2, 1.7)
    cam.rotation_euler = (math.radians(75), 0.0, math.radians(22))
    cam.data.lens = 24.0
    scene.collection.objects.link(cam)
    scene.camera = cam
    b.context.view_layer.update()
    return objs



def bake_and_set_up(b, plan, objects, order, light_map, glossy):
    """Bake each (objects, mode, target) of ``plan`` (64 rays, 1 bounce; light maps at ``light_map`` texels), then
    Set Up every one of ``objects`` (with or without the glossy layer)."""
    for objs, mode, target in plan:
        sup.select_only(objs)
        kw = dict(resolution=light_map) if target == 'TEXELS' else {}
        assert b.ops.prt.bake_transfer(order=order, mode=mode, samples=64, bounces=1, target=target,
                                       **kw) == {'FINISHED'}
    sup.select_only(objects)
    assert b.ops.prt.setup_shading(glossy=glossy) == {'FINISHED'}

class ViewerRoom(unittest.TestCase):
    @classmethod
    def setUpClass(cls):
        cls.browser, b = browser_and_bpy()
        from test_shading import eevee_engine
        cls.scene = scene = harness.reset()
        cls.objects = build_room(scene)
        scene.prt.split_sun = True         # the city's sun as a split sun: a column of the transfer
        scene.prt.env_rotation.z = ENV_ROTATION      # the sun through the window onto the floor
        assert b.ops.prt.load_hdri(filepath=CITY, order=ORDER) == {'FINISHED'}
        lighting = harness.addon_module("bake.lighting.lighting")
        scene.prt.strength = STRENGTH
        cls.suns = lighting.scene_suns(scene)
        print("\nsplit suns (direction, flux):", [(np.round(d, 3).tolist(), np.round(f, 3).tolist()) for d, f in cls.suns])
        # Each layout the viewer decodes: the floor an RGB light map (its sun patch: sun edges), the back wall a
        # scalar (Shadowed) light map, the left wall and the box RGB per vertex, the ball scalar per vertex.
        floor, back, left, box, ball = cls.objects
        bake_and_set_up(b, [([left, box], 'INTERREFLECTED', 'VERTICES'), ([ball], 'SHADOWED', 'VERTICES'),
                            ([floor], 'INTERREFLECTED', 'TEXELS'), ([back], 'SHADOWED', 'TEXELS')],
                        cls.objects, ORDER, LIGHT_MAP, glossy=False)
        r = scene.render
        r.resolution_x, r.resolution_y, r.resolution_percentage = W, H, 100
        r.image_settings.file_format, r.image_settings.color_depth = 'OPEN_EXR', '32'
        r.film_transparent = True
        scene.view_settings.view_transform = 'Standard'
        scene.view_settings.look = 'None'
        scene.view_settings.exposure = 0.0
        scene.view_settings.gamma = 1.0
        if hasattr(scene.eevee, "taa_render_samples"):
            scene.eevee.taa_render_samples = 8
        r.engine = eevee_engine(b)
        scene.frame_set(KEYS[0])
        cls.blender = {"file": cls.render("file")}
        scene.prt.env_rotation.z = ENV_ROTATION + math.radians(90)
        cls.blender["rotated"] = cls.render("rotated")
        scene.prt.env_rotation.z = ENV_ROTATION
        # Two daytime keys: the city's lighting at frame 1, the sunrise's at frame 25 (linear).
        # (the sun's flux at a third at frame 25).
        daytime = harness.addon_module("bake.lighting.daytime")
        fluxes = np.array([f for _d, f in cls.suns]).reshape(-1, 3)
        daytime.keyframe(KEYS[0], lighting.scene_lighting(scene), sun_fluxes=fluxes)
        daytime.keyframe(KEYS[1], STRENGTH * sh.project_equirect(sh.read_exr(SUNRISE)[..., :3], ORDER),
                         sun_fluxes=fluxes / 3)
        scene.frame_set(MID)
        cls.blender["keyed"] = cls.render("keyed")
        scene.frame_set(KEYS[0])
        cls.glb = harness.tmp_path("viewer_room.glb")
        cls.export(cls.glb)
        if os.environ.get("PRT_VIEWER_KEEP"):
            import shutil
            shutil.copy(cls.glb, os.environ["PRT_VIEWER_KEEP"])
        server, base = webviewer.serve([cls.glb, SUNSET])
        try:
            url = webviewer.page_url(base, cls.glb) + f"&w={W}&h={H}&bare"
            shots = {k: harness.tmp_path(f"viewer_{k}.rgba") for k in ("file", "rotated", "keyed")}
            cls.page_run = webviewer.drive(url, [
                {"op": "pixels", "out": shots["file"]},
                {"op": "rotation", "deg": 90}, {"op": "pixels", "out": shots["rotated"]},
                {"op": "rotation", "deg": 0}, {"op": "frame", "frame": MID}, {"op": "pixels", "out": shots["keyed"]},
                {"op": "hdri", "url": "files/sunset.exr"}, {"op": "lighting"},
                {"op": "info"}], cls.browser)
        finally:
            server.shutdown()
        cls.page = {k: np.fromfile(p, np.uint8).reshape(H, W, 4) for k, p in shots.items()}

    @classmethod
    def render(cls, name):
        b = sup.bpy()
        path = harness.tmp_path(f"viewer_blender_{name}.exr")
        cls.scene.render.filepath = path
        b.ops.render.render(write_still=True)
        return sh.read_exr(path)

    @classmethod
    def export(cls, path):
        """The add-on's glTF export (File > Export > glTF 2.0, docs/gltf.md), the camera included."""
        b = sup.bpy()
        with harness.CapturedOutput():
            assert b.ops.export_scene.gltf(filepath=path, export_format='GLB', export_cameras=True,
                                           export_yup=True) == {'FINISHED'}

    def check(self, key):
        err, n = page_error(self.page[key], self.blender[key])
        keep = os.environ.get("PRT_VIEWER_KEEP")        # a folder: write the page's and Blender's pictures there
        if keep:
            png = harness.addon_module("bake.store.png")
            b = self.blender[key]
            ref = np.concatenate([srgb8(b[..., :3]), np.full(b.shape[:2] + (1,), 255.0)], axis=2).astype(np.uint8)
            both = np.concatenate([self.page[key], ref], axis=1)[::-1]
            with open(os.path.join(keep, f"viewer_vs_eevee_{key}.png"), "wb") as f:
                f.write(png.encode(np.ascontiguousarray(both)))
        print(f"\nviewer vs Eevee ({key}): {100 * err:.2f}% mean absolute error over {n} pixels")
        self.assertGreater(n, W * H // 3)
        self.assertLess(err, TOLERANCE)
        return err

    def test_file_lighting(self):
        self.check("file")

    def test_rotated_90_degrees(self):
        self.check("rotated")
        # the rotation changes the picture (the test would pass trivially otherwise)
        a, _n = page_error(self.page["file"], self.blender["rotated"])
        self.assertGreater(a, 2 * TOLERANCE)

    def test_keyed_frame(self):
        self.check("keyed")
        a, _n = page_error(self.page["file"], self.blender["keyed"])
        self.assertGreater(a, 2 * TOLERANCE)

    def test_dropped_hdri_replaces_the_world(self):
        """An HDRI given to the page (as a dropped file is) is projected at the file's order and Strength, and the
        world's split sun is off (its light is in the projection)."""
        got = self.page_run["results"][-2]
        ref = STRENGTH * sh.project_equirect(sh.read_exr(SUNSET)[..., :3], ORDER)
        c = np.asarray(got["coeffs"]).reshape(-1, 3)
        self.assertEqual(c.shape, ref.shape)
        self.assertLess(np.abs(c - ref).max() / np.abs(ref).max(), 1e-5)
        self.assertEqual(got["fluxes"], [0.0, 0.0, 0.0])

    def test_split_sun_is_a_column(self):
        self.assertEqual(len(self.suns), 1)
        self.assertTrue(all(o["suns"] == 1 for o in self.page_run["results"][-1]["objects"]))

    def test_every_layout_is_in_the_file(self):
        got = {o["name"].replace("_", " "): (o["kind"], o["channels"]) for o in self.page_run["results"][-1]["objects"]}
        self.assertEqual(got, {"Floor": ("texel", 3), "Back wall": ("texel", 1), "Left wall": ("vertex", 3),
                               "Box": ("vertex", 3), "Ball": ("vertex", 1)})

    def test_page_loaded_without_errors(self):
        errors = [c for c in self.page_run["console"] if c.startswith(("error", "pageerror"))]
        self.assertEqual(errors, [])
        info = self.page_run["results"][-1]
        self.assertEqual((info["width"], info["height"]), (W, H))
        print(f"\nviewer: loaded in {self.page_run['ready']:.2f} s (page), objects {info['objects']}")


class ViewerProjection(unittest.TestCase):
    """The page's projection of an HDRI (EXRLoader, then sh.js) against sh.project_equirect on the same file."""

    def test_projection_matches_sh(self):
        browser, why = _skip_reason()
        if why:
            self.skipTest(f"the viewer's browser tests: {why}")
        server, base = webviewer.serve([SUNSET])
        try:
            out = webviewer.drive(f"{base}/index.html?bare",
                                  [{"op": "project", "url": "files/sunset.exr", "order": 8}], browser)
        finally:
            server.shutdown()
        page = np.asarray(out["results"][0]).reshape(-1, 3)
        ref = sh.project_equirect(sh.read_exr(SUNSET)[..., :3], 8)
        rel = np.abs(page - ref).max() / np.abs(ref).max()
        print(f"\npage SH projection vs sh: max |difference| / max |coefficient| = {rel:.2e}")
        self.assertLess(rel, 1e-3)


if __name__ == "__main__":
    unittest.main()

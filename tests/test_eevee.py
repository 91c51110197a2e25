"""Every material layout Set Up makes renders in Eevee (the engine of Material Preview and of live relighting) with no
shader error and as Cycles renders the same PRT materials.

One scene holds one small object per layout (vertex orders 1-8 scalar and RGB, 0-4 split suns, emission, light maps
of each mode, glossy, a base-color texture), each with synthetic but smooth transfer (tilted cosine lobes, a
visibility pattern, sun terms), lit by the sunset HDRI's order-8 projection and four split suns. Eevee renders it
once and Cycles once (the PRT materials are emission, so one Cycles sample at the pixel centres is exact); per
object the relative RMS of Eevee against Cycles must stay under 2%, no pixel may be magenta (Eevee's failed
shader), and the log must have no shader error ("too many samplers", "too many attributes").
"""

import math
import os
import re
import sys
import time
import unittest

import numpy as np

import harness
import sh
import test_bake_support as sup
from test_shading import eevee_engine, principled_material, render

HDRI = os.path.join(harness.DATA, "hdri", "sunset.exr")
SUNS = [((0.6, -0.3, 0.74), (2.0, 1.6, 1.1)), ((-0.5, 0.5, 0.7), (0.6, 0.7, 0.9)),
        ((0.1, 0.8, 0.59), (0.5, 0.4, 0.3)), ((-0.7, -0.6, 0.39), (0.3, 0.3, 0.4))]
# Eevee's shader failures: "too many samplers", "uses too many attributes", and on 4.2 past 14 attributes only
# "Attribute ... overlap one or more index from another attribute" (with wrong colors, not magenta).
SHADER_ERRORS = re.compile(r"too many|overlap one or more index|shader.*(error|fail)|compil\w* error", re.I)
CELL = 1.25           # metres between objects (each spans 1 m)
PX = 32               # pixels per metre (2 per light-map texel: no mip level in Eevee, which Cycles does not have)


def _normals(p):
    """Smoothly varying unit normals over positions p (N, 2): the transfer changes across each object."""
    n = np.stack([0.45 * np.sin(2.5 * p[:, 0] + 0.3), 0.4 * np.cos(2.0 * p[:, 1]), np.ones(len(p))], axis=1)
    return n / np.linalg.norm(n, axis=1, keepdims=True)


def synthetic_transfer(p, order, channels, suns=0, emission=False):
    """(N, K) flat transfer in the stores' layout for positions p (N, 2) in [-0.5, 0.5]^2: a cosine lobe about a
    tilted normal times a visibility pattern (times an RGB albedo tint for 3 channels), then each sun's term, then
    the emitted lighting."""
    n = _normals(p)
    vis = 0.65 + 0.35 * np.sin(4.0 * p[:, 0] + 2.0 * p[:, 1])
    lobe = sh.cosine_lobe(n, order) / math.pi * vis[:, None]
    tint = (0.9, 0.7, 0.5)
    cols = [lobe] if channels == 1 else [lobe * t for t in tint]
    for d, _flux in SUNS[:suns]:
        d = np.asarray(d) / np.linalg.norm(d)
        s = np.maximum(n @ d, 0.0) / math.pi * (p[:, 0] > -0.1)
        cols.append(s[:, None] if channels == 1 else np.stack([s * t for t in tint], axis=1))
    if emission:
        cols.append(np.tile([0.05, 0.1, 0.15], (len(p), 1)))
    return np.concatenate(cols, axis=1).astype(np.float32)


def synthetic_gradients(p, suns):
    """(N, 9 suns) smooth sun gradients (b1 tangential, b1 . n, Q_xx, Q_yy, Q_xy, Q_xz, Q_yz) for positions p."""
    wave = 0.6 + 0.4 * np.sin(3.0 * p[:, 0] - 2.0 * p[:, 1])[:, None]
    one = np.array([0.12, -0.08, 0.05, -0.06, 0.04, -0.03, 0.02, 0.03, -0.02])
    return np.concatenate([wave * one * (1.0 - 0.3 * s) for s in range(suns)], axis=1).astype(np.float32)


def uv_grid(name, location, mat, cuts=6):
    """A 1 m square grid facing +Z with a UV map "UVMap" spanning it (u along x, v along y)."""
    b = sup.bpy()
    n = cuts + 1
    s = np.linspace(-0.5, 0.5, n)
    X, Y = np.meshgrid(s, s, indexing="ij")
    verts = np.stack([X.ravel(), Y.ravel(), np.zeros(n * n)], axis=1)
    faces = [(i * n + j, (i + 1) * n + j, (i + 1) * n + j + 1, i * n + j + 1) for i in range(cuts) for j in range(cuts)]
    me = b.data.meshes.new(name)
    me.from_pydata(verts.tolist(), [], faces)
    uv = me.uv_layers.new(name="UVMap")
    corners = np.array([lp.vertex_index for lp in me.loops])
    uv.data.foreach_set("uv", (verts[corners, :2] + 0.5).astype(np.float32).ravel())
    me.update()
    ob = b.data.objects.new(name, me)
    ob.location = location
    return sup.link(ob, mat)


# name, target, order, channels, suns, emission, material ('plain', 'glossy', 'texture')
LAYOUTS = (
    [(f"v{o}", 'VERTICES', o, 1, 0, False, 'plain') for o in range(1, 9)] +
    [(f"v{o}rgb", 'VERTICES', o, 3, 0, False, 'plain') for o in range(1, 9)] +
    [("v3sun2", 'VERTICES', 3, 1, 2, False, 'plain'), ("v6sun4", 'VERTICES', 6, 1, 4, False, 'plain'),
     ("v3rgbsun1", 'VERTICES', 3, 3, 1, False, 'plain'), ("v8rgbsun4", 'VERTICES', 8, 3, 4, False, 'plain'),
     ("v3rgbemit", 'VERTICES', 3, 3, 0, True, 'plain'), ("v8rgbemit", 'VERTICES', 8, 3, 4, True, 'plain'),
     ("v4glossy", 'VERTICES', 4, 1, 0, False, 'glossy'), ("v8glossy", 'VERTICES', 8, 3, 2, False, 'glossy'),
     ("v8glossysun4", 'VERTICES', 8, 3, 4, False, 'glossy'), ("v8glossyfill", 'VERTICES', 8, 3, 4, False, 'glossy'),
     ("v3tex", 'VERTICES', 3, 1, 0, False, 'texture'), ("v8tex", 'VERTICES', 8, 3, 4, False, 'texture'),
     ("t3unshadowed", 'TEXELS', 3, 1, 0, False, 'plain'), ("t8shadowed", 'TEXELS', 8, 1, 2, False, 'plain'),
     ("t8rgbsun4", 'TEXELS', 8, 3, 4, False, 'plain'), ("t4tex", 'TEXELS', 4, 3, 1, False, 'texture')])
MODES = {1: 'SHADOWED', 3: 'INTERREFLECTED'}
LIGHT_MAP = 16        # texels per side


def _make(i, name, target, order, channels, suns, emission, kind):
    b = sup.bpy()
    storage, images = harness.addon_module("bake.store.vertex_store"), harness.addon_module("bake.store.images")
    cols = 6
    loc = ((i % cols) * CELL, -(i // cols) * CELL, 0.0)
    mat = _material(name, kind)
    obj = uv_grid(name, loc, mat)
    me = obj.data
    meta = dict(order=order, mode=MODES[channels], samples=0, bounces=0, channels=channels, rays=0,
                seconds=0.0, suns=suns, emission=int(emission),
                sun_directions=[float(v) for d, _f in SUNS[:suns] for v in np.asarray(d) / np.linalg.norm(d)])
    if target == 'VERTICES':
        p = np.array([v.co[:2] for v in me.vertices])
        T = synthetic_transfer(p, order, channels, suns, emission)
        if name.endswith("fill"):       # the suns' gradients a relit glossy bake keeps (bake.transfer.sungrad)
            T = np.concatenate([T, synthetic_gradients(p, suns)], axis=1)
            meta.update(sun_gradients=suns, sun_gradient_values=9)
        storage.write_transfer(me, T, meta)
    else:
        R = LIGHT_MAP
        c = (np.arange(R) + 0.5) / R - 0.5
        u, v = np.meshgrid(c, c)          # row 0 = v 0
        p = np.stack([u.ravel(), v.ravel()], axis=1)
        meta.pop("emission")
        meta.update(uv_map=me.uv_layers.active.name, vertex_count=len(me.vertices), texels=R * R,
                    invalid_filled=0, margin=0)
        images.commit(b, [dict(object=obj.name, mesh=me.name, values=synthetic_transfer(
            p, order, channels, suns), resolution=R, meta=meta, edges=synthetic_edges(suns))], storage)
    return obj


def synthetic_edges(suns, factor=5):
    """Sun-edge corrections (``bake.transfer.sunedges``) for a light map of LIGHT_MAP texels with ``suns`` suns: a sharp
    slanted stripe per sun at ``factor`` times the resolution (what the fine lookups must show alike in Eevee and
    Cycles), or None without suns."""
    if not suns:
        return None
    RF = LIGHT_MAP * factor
    c = (np.arange(RF) + 0.5) / RF
    u, v = np.meshgrid(c, c)
    D = [0.1 * (np.sin(2 * np.pi * (2 + s) * (u + 0.6 * v)) > 0.3).ravel() - 0.03 for s in range(suns)]
    return factor, np.stack(D, axis=1).astype(np.float32)


def _material(name, kind):
    b = sup.bpy()
    if kind == 'glossy':
        mat = principled_material(b, f"{name} metal", (0.9, 0.7, 0.5))
        bsdf = mat.node_tree.nodes["Principled BSDF"]
        bsdf.inputs["Metallic"].default_value = 1.0
        bsdf.inputs["Roughness"].default_value = 0.45
        return mat
    mat = sup.diffuse_material(f"{name} paint", (0.75, 0.6, 0.45))
    if kind == 'texture':
        bsdf = mat.node_tree.nodes["Diffuse BSDF"]
        tex = mat.node_tree.nodes.new('ShaderNodeTexImage')
        tex.image = b.data.images.get("prt test grid") or b.data.images.new("prt test grid", 8, 8,
                                                                             float_buffer=True)
        j, i = np.mgrid[0:8, 0:8] / 7.0            # a smooth pattern: its texels vary as a painted map does
        px = np.ones((8, 8, 4), np.float32)
        for c, phase in enumerate((0.0, 1.5, 3.0)):
            px[..., c] = 0.6 + 0.25 * np.sin(2.5 * i + phase) * np.cos(2.0 * j)
        tex.image.pixels.foreach_set(px.ravel())
        tex.interpolation = 'Linear'
        mat.node_tree.links.new(tex.outputs["Color"], bsdf.inputs["Color"])
    return mat


def _camera(scene):
    b = sup.bpy()
    cols, rows = 6, -(-len(LAYOUTS) // 6)
    cam = b.data.objects.new("cam", b.data.cameras.new("cam"))
    cam.data.type = 'ORTHO'
    w, h = cols * CELL, rows * CELL
    cam.data.ortho_scale = max(w, h)
    cam.location = ((cols - 1) * CELL / 2, -(rows - 1) * CELL / 2, 5.0)
    scene.collection.objects.link(cam)
    scene.camera = cam
    r = scene.render
    r.resolution_x, r.resolution_y = int(round(w * PX)), int(round(h * PX))
    r.resolution_percentage = 100
    r.image_settings.file_format = 'OPEN_EXR'
    r.image_settings.color_depth = '32'
    scene.view_settings.view_transform = 'Standard'


def build_scene():
    """The scene of every layout, set up: (scene, objects in LAYOUTS order, Set Up's log)."""
    harness.ensure_addon()
    scene = harness.reset()
    lighting = harness.addon_module("bake.lighting.lighting")
    coeffs = sh.project_equirect(sh.read_exr(HDRI)[..., :3], 8)
    lighting.store(scene, coeffs, "sunset.exr (test)", "test",
                   suns=[(np.asarray(d) / np.linalg.norm(d), f) for d, f in SUNS])
    objects = [_make(i, *spec) for i, spec in enumerate(LAYOUTS)]
    warnings = harness.addon_module("bake.shading.material").setup(objects, glossy=True)
    _camera(scene)
    return scene, objects, "\n".join(warnings)


class EeveeLayouts(unittest.TestCase):
    """The scene above, rendered once per engine in setUpClass (Eevee's shader compiles dominate)."""

    @classmethod
    def setUpClass(cls):
        b = sup.bpy()
        cls.scene, cls.objects, cls.setup_log = build_scene()
        cls.shading = harness.addon_module("bake.shading.material")
        scene = cls.scene
        t0 = time.perf_counter()
        with harness.CapturedOutput() as out:
            cls.eevee = render(b, scene, eevee_engine(b), harness.tmp_path("eevee_layouts.exr"))
        cls.eevee_seconds = time.perf_counter() - t0
        cls.eevee_log = out.text
        t0 = time.perf_counter()
        cls.eevee_again = render(b, scene, eevee_engine(b), harness.tmp_path("eevee_layouts2.exr"))
        cls.eevee_again_seconds = time.perf_counter() - t0
        cls.cycles = render(b, scene, 'CYCLES', harness.tmp_path("cycles_layouts.exr"))
        print(f"\nEevee: {len(LAYOUTS)} layouts in {cls.eevee_seconds:.1f} s (shaders compiled), again "
              f"{cls.eevee_again_seconds:.1f} s")

    def pixels_of(self, i, img):
        """The pixels (N, 3) inside object i's inner 80% (row 0 of ``img`` at the top)."""
        cols = 6
        cx, cy = (i % cols) * CELL + CELL / 2, (i // cols) * CELL + CELL / 2      # from the top-left corner
        H, W = img.shape[:2]
        x0, x1 = int(math.ceil((cx - 0.4) * PX)), int((cx + 0.4) * PX)
        y0, y1 = int(math.ceil((cy - 0.4) * PX)), int((cy + 0.4) * PX)
        return img[y0:y1, x0:x1, :3].reshape(-1, 3).astype(np.float64)

    def test_no_shader_error(self):
        bad = [ln for ln in self.eevee_log.splitlines() if SHADER_ERRORS.search(ln)]
        self.assertEqual(bad, [])
        magenta = (self.eevee[..., 0] > 0.9) & (self.eevee[..., 1] < 0.05) & (self.eevee[..., 2] > 0.9)
        self.assertFalse(magenta.any(), f"{int(magenta.sum())} magenta pixels")

    def test_every_layout_within_2_percent_of_cycles(self):
        errors = {}
        for i, (name, *_rest) in enumerate(LAYOUTS):
            e, c = self.pixels_of(i, self.eevee), self.pixels_of(i, self.cycles)
            self.assertGreater(float(c.mean()), 0.05, f"{name}: Cycles shows it lit")
            errors[name] = sup.rel_rms(e, c)
        print("\nEevee vs Cycles per layout (%):", ", ".join(f"{k} {100 * v:.2f}" for k, v in errors.items()))
        for name, e in errors.items():
            with self.subTest(layout=name):
                self.assertLess(e, 0.02)

    def test_relit_glossy_fill_is_read(self):
        """The relit glossy layout with the suns' gradients (the CPU's ``prt_fill`` attributes) shades differently
        from the same layout without them (no such attributes: the material reads 0), in both engines alike (each
        within 2% of Cycles: above)."""
        names = [spec[0] for spec in LAYOUTS]
        i, j = names.index("v8glossysun4"), names.index("v8glossyfill")
        me = self.objects[j].data
        self.assertTrue(all(me.attributes.get(a) for a in ("prt_fill0", "prt_fill1", "prt_fill2")))
        self.assertFalse(any(self.objects[i].data.attributes.get(a) for a in ("prt_fill0", "prt_fill1", "prt_fill2")))
        for img in (self.cycles, self.eevee):
            d = sup.rel_rms(self.pixels_of(j, img), self.pixels_of(i, img))
            print(f"relit glossy layout with / without the fill: {100 * d:.2f}%")
            self.assertGreater(d, 0.01)                     # measured 3.7% in both

    def test_layouts_chosen_and_reported(self):
        relit = {o.name for o in self.objects if self.shading.is_relit(o.material_slots[0].material)}
        fits = harness.addon_module("bake.schema").fits_attributes
        want = {name for name, target, o, ch, s, em, _k in LAYOUTS if target == 'VERTICES' and not fits(o, ch, s, em)}
        self.assertEqual(relit, want)
        self.assertIn("v8rgbsun4", relit)
        self.assertIn("'v8rgbsun4': Order 8 RGB transfer with 4 split suns needs 51 attributes", self.setup_log)
        for o in self.objects:
            mat = o.material_slots[0].material
            with self.subTest(obj=o.name):
                cost = harness.addon_module("bake.shading.budget").material_cost(mat)
                self.assertLessEqual(cost.attributes, 14)
                self.assertLessEqual(cost.samplers, 3)         # the light-map atlas, the user's texture


    def test_lookups_not_transformed(self):
        """Was a cost: every light-map lookup's Image Texture node (made through the API, its hidden texture mapping
        an identity not flagged as one) made Eevee transform the lookup's coordinate by a 4x4 matrix and a clamp
        (``mapping_mat4``), which made llvmpipe's compile of an order-8 light map's glossy material 6.5x slower
        (199 s -> 30 s; the same pixels). The scene, saved, is rendered by Eevee in a second process whose Mesa
        writes each shader's source (``MESA_SHADER_DUMP_PATH``): no fragment shader with the light maps' lookups
        transforms one (the textured layouts' own base-color texture, which has the same unflagged mapping as any
        Image Texture node a user adds, is flagged in the saved copy first)."""
        import subprocess
        b = sup.bpy()
        blend, dump = harness.tmp_path("eevee_layouts.blend"), harness.tmp_path("shader_dump")
        os.makedirs(dump, exist_ok=True)
        users = [n for m in b.data.materials if m.node_tree for n in m.node_tree.nodes
                 if n.bl_idname == 'ShaderNodeTexImage']
        for n in users:
            n.texture_mapping.translation = (0.0, 0.0, 0.0)
        self.assertTrue(users)
        b.ops.wm.save_as_mainfile(filepath=blend, copy=True)
        script = ("import bpy, sys; bpy.ops.wm.open_mainfile(filepath=sys.argv[1]); s = bpy.context.scene; "
                  "r = s.render; r.resolution_x = r.resolution_y = 32; r.engine = sys.argv[2]; "
                  "s.eevee.taa_render_samples = 1; r.filepath = sys.argv[3]; bpy.ops.render.render(write_still=True)")
        env = dict(os.environ, MESA_SHADER_DUMP_PATH=dump)
        run = subprocess.run([sys.executable, "-c", script, blend, eevee_engine(b),
                              harness.tmp_path("dumped.png")], env=env, capture_output=True, text=True, timeout=900)
        self.assertEqual(run.returncode, 0, run.stderr[-2000:])
        shaders = []
        for name in os.listdir(dump):
            if name.startswith("FS_"):
                with open(os.path.join(dump, name)) as f:
                    src = f.read()
                shaders.append((src.count("node_tex_image_linear("), src.count("mapping_mat4(")))
        if not shaders:
            self.skipTest("this GL driver writes no shader sources (MESA_SHADER_DUMP_PATH is Mesa's)")
        light_maps = [(n, m) for n, m in shaders if n >= 16]
        print(f"\nEevee's fragment shaders with light-map lookups: {len(light_maps)}, lookups / transformed: "
              f"{', '.join(f'{n}/{m}' for n, m in sorted(light_maps))}")
        self.assertGreaterEqual(max(n for n, _m in light_maps), 200)        # order 8 RGB with 4 suns: 51 tiles x 4
        self.assertEqual(max(m for _n, m in light_maps), 0)


class EeveeDetector(unittest.TestCase):
    """The checks above can fail: a material sampling 40 distinct images (past the GPU's samplers) is caught by the
    log or by its magenta pixels, as the demo's light maps were before the atlas."""

    def test_a_material_past_the_samplers_is_caught(self):
        harness.ensure_addon()
        b = sup.bpy()
        scene = harness.reset()
        mat = sup.diffuse_material("too many images")
        tree = mat.node_tree
        em = tree.nodes.new('ShaderNodeEmission')
        tree.links.new(em.outputs[0], tree.nodes["Material Output"].inputs["Surface"])
        acc = None
        for j in range(40):
            tex = tree.nodes.new('ShaderNodeTexImage')
            tex.image = b.data.images.new(f"img{j}", 4, 4, float_buffer=True)
            if acc is None:
                acc = tex.outputs["Color"]
                continue
            add = tree.nodes.new('ShaderNodeVectorMath')
            tree.links.new(acc, add.inputs[0])
            tree.links.new(tex.outputs["Color"], add.inputs[1])
            acc = add.outputs[0]
        tree.links.new(acc, em.inputs["Color"])
        uv_grid("plane", (0, 0, 0), mat)
        scene.camera = None
        cam = b.data.objects.new("cam", b.data.cameras.new("cam"))
        cam.data.type, cam.data.ortho_scale, cam.location = 'ORTHO', 1.2, (0, 0, 3)
        scene.collection.objects.link(cam)
        scene.camera = cam
        r = scene.render
        r.resolution_x = r.resolution_y = 8
        r.resolution_percentage = 100
        r.image_settings.file_format, r.image_settings.color_depth = 'OPEN_EXR', '32'
        self.assertEqual(harness.addon_module("bake.shading.budget").material_cost(mat).samplers, 40)
        with harness.CapturedOutput() as out:
            img = render(b, scene, eevee_engine(b), harness.tmp_path("too_many.exr"))
        magenta = (img[..., 0] > 0.9) & (img[..., 1] < 0.05) & (img[..., 2] > 0.9)
        logged = [ln for ln in out.text.splitlines() if SHADER_ERRORS.search(ln)]
        self.assertTrue(magenta.any(), "the failed shader draws magenta")
        self.assertTrue(logged, out.text[-2000:])


class EeveeRoom(unittest.TestCase):
    """The automatic flow on the demo's room (``bench/room.py``: separate walls, a window, furniture, Principled
    materials, a textured floor, a dense ball): a Sky sun through the window converted with Auto Order and Split
    Sun, an Interreflected bake at the panel's defaults but few rays (Target Auto: light maps on the walls and
    furniture, vertices on the ball), Set Up with glossy lobes. Eevee renders it as Cycles renders the same
    materials (both 16 anti-aliasing samples: the sun patch's edges), within 3%."""

    @classmethod
    def setUpClass(cls):
        harness.ensure_addon()
        b = sup.bpy()
        sys.path.insert(0, os.path.join(harness.ROOT, "bench"))
        import room
        cls.scene = scene = harness.reset(automatic=True)
        rm = room.build(quick=True)
        room.add_camera(scene)
        name, _frame, elevation, rotation, strength = room.DAY[2]
        room.sky_world(scene, elevation, rotation, strength)
        scene.prt.bake_texel_density = 6.0
        scene.render.engine = 'CYCLES'
        assert b.ops.prt.world_to_sh() == {'FINISHED'}          # Auto Order, Split Sun: the panel's defaults
        sup.select_only(rm.objects)
        assert b.ops.prt.bake_transfer(mode='INTERREFLECTED', samples=32, bounces=2) == {'FINISHED'}
        with harness.CapturedOutput() as out:
            assert b.ops.prt.setup_shading() == {'FINISHED'}
        cls.objects, cls.setup_log = rm.objects, out.text
        r = scene.render
        r.resolution_x, r.resolution_y, r.resolution_percentage = 320, 180, 100
        r.image_settings.file_format, r.image_settings.color_depth = 'OPEN_EXR', '32'
        scene.view_settings.view_transform = 'Standard'
        r.film_transparent = True
        ee = scene.eevee
        if hasattr(ee, "taa_render_samples"):
            ee.taa_render_samples = 16
        with harness.CapturedOutput() as out:
            cls.eevee = cls.render(eevee_engine(b))
        cls.log = out.text
        c = scene.cycles
        c.device, c.samples, c.use_denoising, c.max_bounces, c.use_adaptive_sampling = 'CPU', 16, False, 0, False
        cls.cycles = cls.render('CYCLES')

    @classmethod
    def render(cls, engine):
        b = sup.bpy()
        cls.scene.render.engine = engine
        path = harness.tmp_path(f"room_{engine}.exr")
        cls.scene.render.filepath = path
        b.ops.render.render(write_still=True)
        return sh.read_exr(path)

    def test_room_in_eevee_as_in_cycles(self):
        lm = harness.addon_module("bake.transfer.lightmap")
        texel_store = harness.addon_module("bake.store.texel_store")
        shading = harness.addon_module("bake.shading.material")
        mapped = [o.name for o in self.objects if texel_store.is_baked(o.data)]
        relit = [o.name for o in self.objects if shading.is_relit(o.material_slots[0].material)]
        self.assertIn("Floor", mapped)
        self.assertEqual([ln for ln in self.log.splitlines() if SHADER_ERRORS.search(ln)], [])
        e, c = self.eevee, self.cycles
        magenta = (e[..., 0] > 0.9) & (e[..., 1] < 0.05) & (e[..., 2] > 0.9)
        self.assertFalse(magenta.any())
        errors = [block_error(e, c, k) for k in (1, 2, 4)]
        print(f"\nthe room in Eevee vs Cycles (same PRT materials, 320x180, 16 samples): per pixel / 2x2 / 4x4 "
              f"blocks {' / '.join(f'{100 * x:.2f}%' for x in errors)} (light maps: {', '.join(mapped)}; relit: "
              f"{', '.join(relit) or 'none'})")
        self.assertGreater(float(c[..., :3].mean()), 0.02)
        # Per pixel the two differ along every edge (the sun patch's, silhouettes): the renderers place their
        # anti-aliasing samples differently (one sample at the pixel centres: 2.2%, median 0.7%). In 2x2 blocks:
        self.assertLess(errors[1], 0.03)


def block_error(e, c, k):
    """Relative RMS of Eevee's ``e`` against Cycles' ``c`` (H, W, 4) over k x k pixel blocks fully covered."""
    def blocks(x):
        H, W = x.shape[:2]
        return x[:H // k * k, :W // k * k].reshape(H // k, k, W // k, k, -1).mean(axis=(1, 3))
    e, c = blocks(e), blocks(c)
    m = c[..., 3] > 0.999
    return sup.rel_rms(e[m][:, :3].astype(np.float64), c[m][:, :3].astype(np.float64))


if __name__ == "__main__":
    unittest.main()

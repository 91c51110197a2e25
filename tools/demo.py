"""The demo: the add-on's main job end to end, headless.

Builds a small scene (a few objects on a ground plane), bakes interreflected SH transfer, sets up PRT shading, keys
a day from the bundled HDRIs (sunrise, courtyard, sunset, night), saves a .blend you can open, renders a strip of
frames to a PNG, and prints the timings. Runs with the bpy module (``python3.11 tools/dev.py demo``) or inside
Blender (``blender -b --factory-startup --python tools/demo.py -- --output DIR``).

    python tools/demo.py [--output DIR] [--samples N] [--order N] [--frames N] [--quick]
"""

import argparse
import math
import os
import sys
import time

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, os.path.join(ROOT, "tests"))
sys.path.insert(0, ROOT)

import harness  # noqa: E402  (registers the add-on from this checkout)

import numpy as np  # noqa: E402

DAY = (("sunrise", 1), ("courtyard", 25), ("sunset", 49), ("night", 73))


class Timer:
    def __init__(self):
        self.rows = []

    def __call__(self, label):
        timer = self

        class _T:
            def __enter__(self):
                self.t0 = time.perf_counter()
                print(f"[demo] {label} ...", flush=True)

            def __exit__(self, *exc):
                dt = time.perf_counter() - self.t0
                timer.rows.append((label, dt))
                print(f"[demo] {label}: {dt:.2f} s", flush=True)
        return _T()


def material(bpy, name, color):
    mat = bpy.data.materials.new(name)
    if bpy.app.version < (5, 0, 0):
        mat.use_nodes = True
    mat.node_tree.nodes["Principled BSDF"].inputs["Base Color"].default_value = (*color, 1.0)
    mat.diffuse_color = (*color, 1.0)
    return mat


def add_mesh(bpy, scene, name, build, location, color, smooth=True):
    import bmesh
    mesh = bpy.data.meshes.new(name)
    bm = bmesh.new()
    build(bm)
    bm.to_mesh(mesh)
    bm.free()
    if smooth:
        mesh.polygons.foreach_set("use_smooth", [True] * len(mesh.polygons))
    obj = bpy.data.objects.new(name, mesh)
    obj.location = location
    mesh.materials.append(material(bpy, f"{name} paint", color))
    scene.collection.objects.link(obj)
    return obj


def build_scene(bpy, scene, quick):
    import bmesh
    seg = 24 if quick else 48
    objs = [
        add_mesh(bpy, scene, "Ground", lambda bm: bmesh.ops.create_grid(bm, x_segments=seg, y_segments=seg, size=4.0),
                 (0, 0, 0), (0.8, 0.8, 0.8), smooth=False),
        add_mesh(bpy, scene, "Sphere", lambda bm: bmesh.ops.create_uvsphere(
            bm, u_segments=seg, v_segments=seg // 2, radius=0.8), (-1.2, 0.3, 0.8), (0.8, 0.15, 0.1)),
        add_mesh(bpy, scene, "Cube", lambda bm: _subdivided_cube(bm, 4 if quick else 8), (1.0, -0.6, 0.6),
                 (0.1, 0.35, 0.8), smooth=False),
        add_mesh(bpy, scene, "Pillar", lambda bm: bmesh.ops.create_cone(
            bm, cap_ends=True, segments=seg, radius1=0.35, radius2=0.35, depth=2.4), (0.6, 1.4, 1.2),
            (0.9, 0.75, 0.2)),
    ]
    cam_data = bpy.data.cameras.new("Camera")
    cam = bpy.data.objects.new("Camera", cam_data)
    cam.location = (9.0, -9.0, 6.4)
    cam.rotation_euler = (math.radians(63), 0, math.radians(45))
    scene.collection.objects.link(cam)
    scene.camera = cam
    return objs


def _subdivided_cube(bm, cuts):
    import bmesh
    bmesh.ops.create_cube(bm, size=1.2)
    bmesh.ops.subdivide_edges(bm, edges=bm.edges[:], cuts=cuts, use_grid_fill=True)


def render_strip(bpy, scene, frames, out_png, width, height):
    """Render each frame with Cycles (emission only: PRT does the lighting) and tile them into one PNG."""
    import tempfile
    r = scene.render
    r.engine = 'CYCLES'
    r.resolution_x, r.resolution_y, r.resolution_percentage = width, height, 100
    r.film_transparent = True
    r.image_settings.file_format = 'OPEN_EXR'
    r.image_settings.color_depth = '32'
    c = scene.cycles
    c.device, c.samples, c.use_denoising, c.max_bounces = 'CPU', 8, False, 0
    scene.view_settings.view_transform = 'Standard'
    tiles = []
    tmp = tempfile.mkdtemp(prefix="prt_demo_")
    for f in frames:
        scene.frame_set(f)
        r.filepath = os.path.join(tmp, f"frame_{f:03d}.exr")
        bpy.ops.render.render(write_still=True)
        img = bpy.data.images.load(r.filepath)
        px = np.empty(width * height * 4, np.float32)
        img.pixels.foreach_get(px)
        bpy.data.images.remove(img)
        os.remove(r.filepath)
        px = px.reshape(height, width, 4)
        bg = np.array([0.05, 0.05, 0.06], np.float32)
        tiles.append(px[..., :3] * px[..., 3:] + bg * (1 - px[..., 3:]))
    os.rmdir(tmp)
    gap = np.ones((height, 4, 3), np.float32)
    strip = np.concatenate(sum(([t, gap] for t in tiles), [])[:-1], axis=1)
    # Linear -> sRGB for the PNG.
    srgb = np.where(strip <= 0.0031308, 12.92 * strip, 1.055 * np.power(np.maximum(strip, 0), 1 / 2.4) - 0.055)
    h, w = strip.shape[:2]
    out = bpy.data.images.new("PRT strip", w, h, alpha=True)
    out.pixels.foreach_set(np.concatenate([np.clip(srgb, 0, 1), np.ones((h, w, 1), np.float32)], 2).ravel())
    out.filepath_raw = out_png
    out.file_format = 'PNG'
    out.save()
    bpy.data.images.remove(out)


def main(argv):
    ap = argparse.ArgumentParser(description="PRT Bake demo")
    ap.add_argument("--output", default=os.path.join(os.getcwd(), "prt_demo"), help="folder for the .blend and PNG")
    ap.add_argument("--samples", type=int, default=256, help="rays per vertex")
    ap.add_argument("--order", type=int, default=3)
    ap.add_argument("--bounces", type=int, default=2)
    ap.add_argument("--frames", type=int, default=7, help="frames in the rendered strip")
    ap.add_argument("--quick", action="store_true", help="a lighter scene and smaller renders (CI smoke run)")
    args = ap.parse_args(argv)
    os.makedirs(args.output, exist_ok=True)
    t = Timer()
    harness.ensure_addon()
    import bpy
    scene = harness.reset()
    print(f"PRT Bake demo on Blender {bpy.app.version_string}\n")
    with t("build scene"):
        objs = build_scene(bpy, scene, args.quick)
    nverts = sum(len(o.data.vertices) for o in objs)
    hdri = os.path.join(harness.DATA, "hdri")
    with t("convert the world (sunset HDRI) to SH"):
        bpy.ops.prt.load_hdri(filepath=os.path.join(hdri, "sunset.exr"), order=args.order)
    for o in scene.objects:
        o.select_set(o in objs)
    bpy.context.view_layer.objects.active = objs[0]
    with t(f"bake interreflected transfer ({nverts} vertices, {args.samples} rays, {args.bounces} bounces)"):
        bpy.ops.prt.bake_transfer(order=args.order, samples=args.samples, mode='INTERREFLECTED',
                                  bounces=args.bounces)
    with t("set up PRT shading"):
        bpy.ops.prt.setup_shading()
    with t("key a day: " + ", ".join(n for n, _ in DAY)):
        for name, frame in DAY:
            k = scene.prt.time_keys.add()
            k.name, k.frame, k.filepath = name, frame, os.path.join(hdri, f"{name}.exr")
        bpy.ops.prt.key_daytime(order=args.order)
    scene.frame_start, scene.frame_end = DAY[0][1], DAY[-1][1]
    lighting = harness.addon_module("bake.lighting")
    with t("relight 24 frames (apply_lighting per frame)"):
        for f in np.linspace(DAY[0][1], DAY[-1][1], 24):
            scene.frame_set(int(f))
            bpy.ops.prt.apply_lighting()
    blend = os.path.join(args.output, "prt_demo.blend")
    with t("save .blend"):
        scene.frame_set(1)
        bpy.ops.wm.save_as_mainfile(filepath=blend, copy=True)
    frames = [int(round(f)) for f in np.linspace(DAY[0][1], DAY[-1][1], args.frames)]
    png = os.path.join(args.output, "prt_demo_strip.png")
    w, h = (160, 90) if args.quick else (320, 180)
    with t(f"render {len(frames)} frames with Cycles to a strip"):
        render_strip(bpy, scene, frames, png, w, h)
    mean = {}
    for f in frames:
        c = daytime.current_lighting(scene, f)
        mean[f] = c[0] / math.sqrt(4 * math.pi)
    print("\n| step | seconds |\n|---|---|")
    for label, dt in t.rows:
        print(f"| {label} | {dt:.2f} |")
    print("\n| frame | mean sky radiance RGB |\n|---|---|")
    for f, m in mean.items():
        print(f"| {f} | {m[0]:.3f} {m[1]:.3f} {m[2]:.3f} |")
    print(f"\nwrote {blend}\nwrote {png}")


if __name__ == "__main__":
    main(sys.argv[sys.argv.index("--") + 1:] if "--" in sys.argv else sys.argv[1:])
    sys.stdout.flush()
    os._exit(0)

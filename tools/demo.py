"""The demo: the add-on's main job end to end, headless, on the scene it is for.

Builds the room of ``bench/room.py`` (separate floor, walls and ceiling, a window, furniture resting on the floor,
Principled materials, a textured floor), keys a day of Sky Texture sun positions through the window with the
automatic lighting settings (Auto Order, Split Sun), bakes interreflected transfer with the panel's defaults (the
automatic order, capped at what Cycles shades; adaptive samples, Denoise; Target Auto: light maps at 20 texels per
metre over the room's light-map UVs where it is low-poly, vertices on the dense ball), sets up PRT shading (light-map
materials for the light-mapped objects), saves a .blend you can open, exports the room with its bake and its day to
``prt_demo.glb`` (Blender's glTF exporter, the ``PRTBAKE_transfer`` extension: docs/gltf.md), and writes pictures:

- ``prt_demo_strip.png``: the day, frame by frame (PRT shading rendered by Eevee, as Material Preview shows it);
- ``prt_demo_eevee_vs_cycles.png``: the same PRT materials in Eevee and in Cycles at one time of day;
- ``prt_demo_vs_cycles.png``: PRT against a Cycles path-traced render of the real materials at one time of day,
  with the error and both times on it.

Prints progress and a table of the steps and their times. Runs with the bpy module (``python3.11 tools/dev.py
demo``) or inside Blender (``blender -b --factory-startup --python tools/demo.py -- --output DIR``).

    python tools/demo.py [--output DIR] [--samples N] [--frames N] [--quick]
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

sys.path.insert(0, os.path.join(ROOT, "bench"))
import room  # noqa: E402  (the demo's scene: bench/room.py)
import renders  # noqa: E402  (bench/renders.py)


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


def eevee_engine(bpy):
    items = {e.identifier for e in bpy.types.RenderSettings.bl_rna.properties["engine"].enum_items}
    return 'BLENDER_EEVEE_NEXT' if 'BLENDER_EEVEE_NEXT' in items else 'BLENDER_EEVEE'


def render(bpy, scene, width, height, samples, prt, eevee=False, seed=0):
    """Render the scene with Cycles: ``prt`` = the PRT materials as they are (emission, no bounces needed), else
    path tracing of the real materials (``REFERENCE_BOUNCES``); with ``eevee``, the PRT materials in Eevee
    (``samples`` anti-aliasing samples: what Material Preview shows). Returns (linear RGBA (H, W, 4) float32, top
    row first, seconds)."""
    if eevee:
        scene.render.engine = eevee_engine(bpy)
        scene.eevee.taa_render_samples = samples
        px, seconds = renders.render_to_array(bpy, scene, width, height)
        return px[::-1], seconds
    scene.render.engine = 'CYCLES'
    c = scene.cycles
    c.device, c.samples, c.use_denoising, c.seed = 'CPU', samples, not prt, seed
    c.max_bounces = 0 if prt else REFERENCE_BOUNCES
    c.diffuse_bounces = REFERENCE_BOUNCES       # converged: the room keeps gaining light past Cycles' default 4
    c.use_adaptive_sampling = False
    px, seconds = renders.render_to_array(bpy, scene, width, height)
    return px[::-1], seconds


def to_srgb(rgba, exposure=1.0, background=(0.05, 0.05, 0.06)):
    """Linear RGBA over a dark background -> sRGB (H, W, 3) in [0, 1]."""
    a = rgba[..., 3:]
    x = np.clip(rgba[..., :3] * exposure * a + np.asarray(background, np.float32) * (1 - a), 0.0, 1.0)
    return np.where(x <= 0.0031308, 12.92 * x, 1.055 * np.power(x, 1 / 2.4) - 0.055)


def rel_rms(a, ref, display=False):
    """Relative RMS error of RGB over the pixels both renders cover: ||a - ref|| / ||ref||, of linear light, or
    with ``display`` of the pictures as shown (``to_srgb`` at EXPOSURE)."""
    m = (a[..., 3] > 0.5) & (ref[..., 3] > 0.5)
    x, y = (to_srgb(a, EXPOSURE), to_srgb(ref, EXPOSURE)) if display else (a[..., :3], ref[..., :3])
    d = x[m] - y[m]
    return float(np.sqrt(np.mean(d * d)) / np.sqrt(np.mean(y[m] ** 2)))


def save_figure(path, images, titles, columns, suptitle=None):
    """Tile sRGB images into one PNG with a title over each (matplotlib)."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    h, w = images[0].shape[:2]
    rows = -(-len(images) // columns)
    fig, axes = plt.subplots(rows, columns, figsize=(columns * w / 100, rows * (h + 40) / 100 + 0.4), dpi=100,
                             squeeze=False)
    for ax in axes.ravel():
        ax.axis("off")
    for ax, img, title in zip(axes.ravel(), images, titles):
        ax.imshow(img, interpolation="nearest")
        ax.set_title(title, fontsize=11)
    if suptitle:
        fig.suptitle(suptitle, fontsize=12)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def add_time_keys(scene):
    for name, frame, elevation, rotation, strength in room.DAY:
        k = scene.prt.time_keys.add()
        k.name, k.frame, k.source = name, frame, 'SKY'
        k.sun_elevation, k.sun_rotation, k.strength = math.radians(elevation), math.radians(rotation), strength


def parse_args(argv):
    ap = argparse.ArgumentParser(description="PRT Bake demo")
    ap.add_argument("--output", default=os.path.join(os.getcwd(), "prt_demo"), help="folder for the .blend and PNGs")
    ap.add_argument("--samples", type=int, default=0,
                    help="rays per vertex and texel (the most, adaptive; 0: Auto Samples, the panel's default)")
    ap.add_argument("--bounces", type=int, default=-1, help="bounces (-1: Auto Bounces, the panel's default)")
    # The automatic order is capped at what the scene's render engine shades (Cycles here: its shader stack).
    ap.add_argument("--order", type=int, default=0, help="transfer order (0 = automatic)")
    ap.add_argument("--frames", type=int, default=6, help="frames in the strip of the day")
    ap.add_argument("--reference-samples", type=int, default=64, help="Cycles samples of the path-traced reference")
    ap.add_argument("--quick", action="store_true", help="a lighter scene and smaller renders (CI smoke run)")
    return ap.parse_args(argv)


def build_and_bake(bpy, scene, args, t):
    """The room, keyed through the day and baked once with the automatic settings: (the light-mapped objects' names,
    the floor's bake metadata)."""
    with t("build the room"):
        rm = room.build(args.quick)
        room.add_camera(scene)
        room.sky_world(scene, *room.DAY[0][2:4])
    if args.quick:
        scene.prt.bake_texel_density = QUICK_DENSITY
    scene.render.engine = 'CYCLES'              # the renders below: the automatic order fits Cycles
    with t("key a day of sun positions (" + ", ".join(d[0] for d in room.DAY) + ")"):
        add_time_keys(scene)
        bpy.ops.prt.key_daytime()
    for o in scene.objects:
        o.select_set(o in rm.objects)
    bpy.context.view_layer.objects.active = rm.floor
    order = f"order {args.order}" if args.order else "Auto Order"
    samples = f"up to {args.samples} rays" if args.samples else "Auto Samples"
    bounces = f"{args.bounces} bounces" if args.bounces >= 0 else "Auto Bounces"
    with t(f"bake interreflected transfer ({rm.vertex_count} vertices, {order}, {samples}, {bounces})"):
        bpy.ops.prt.bake_transfer(order=args.order, samples=args.samples, mode='INTERREFLECTED',
                                  bounces=args.bounces, adaptive=True)
    lm = harness.addon_module("bake.transfer.lightmap")
    texel_store = harness.addon_module("bake.store.texel_store")
    mapped = [o.name for o in rm.objects if texel_store.is_baked(o.data)]
    meta = texel_store.read_transfer(rm.floor.data)[1] if texel_store.is_baked(rm.floor.data) else rm.floor.data.get("prt")
    print(f"[demo] light maps ({scene.prt.bake_texel_density:g} texels per metre): {', '.join(mapped) or 'none'}; "
          f"vertices: {', '.join(o.name for o in rm.objects if o.name not in mapped) or 'none'}")
    return mapped, meta


def shade_relight_save(bpy, scene, output, t):
    """PRT shading, the day relit frame by frame, the .blend saved: its path."""
    with t("set up PRT shading (glossy layers included: the panel's default)"):
        bpy.ops.prt.setup_shading()
    first, last = room.DAY[0][1], room.DAY[-1][1]
    scene.frame_start, scene.frame_end = first, last
    with t("relight 24 frames (apply_lighting per frame)"):
        for f in np.linspace(first, last, 24):
            scene.frame_set(int(f))
            bpy.ops.prt.apply_lighting()
    blend = os.path.join(output, "prt_demo.blend")
    with t("save .blend"):
        scene.frame_set(first)
        bpy.ops.wm.save_as_mainfile(filepath=blend, copy=True)
    return blend


def export_gltf(bpy, output, t):
    """The room as a .glb through Blender's glTF exporter, the bake and the day's lighting in PRTBAKE_transfer
    (docs/gltf.md): its path."""
    import addon_utils
    addon_utils.enable("io_scene_gltf2", default_set=True)
    glb = os.path.join(output, "prt_demo.glb")
    with t("export glTF (prt_demo.glb: the bake and the day in PRTBAKE_transfer)"):
        bpy.ops.export_scene.gltf(filepath=glb, export_format='GLB', export_cameras=True)   # the viewer's view
    return glb


def render_viewer(glb, output, size, t):
    """The glTF viewer's picture of ``prt_demo.glb`` (viewer/, docs/viewer.md; headless Chromium) at the time of
    day of the Eevee and Cycles pictures, at their size and exposure: its path, or None (saying why) without
    Node.js or Chromium."""
    sys.path.insert(0, os.path.join(ROOT, "tools"))
    import webviewer
    png = os.path.join(output, "prt_demo_viewer.png")
    name, frame = room.DAY[2][:2]
    with t(f"the glTF viewer's picture at '{name}' (headless Chromium)"):
        out, why = webviewer.screenshot(glb, png, size, frame=frame, exposure=EXPOSURE)
    if why:
        print(f"[demo] no viewer picture: {why}")
        return None
    print(f"[demo] the viewer (the glossy layer as exported: docs/gltf.md \"Glossy\"): loaded in {out['ready']:.2f} s, relighting "
          f"{out['results'][-1]['median']:.1f} ms a frame (software WebGL)")
    return png


def render_strip(bpy, scene, args, size, t):
    """The day in ``args.frames`` PRT renders, saved side by side: the PNG's path."""
    w, h = size
    frames = [int(round(f)) for f in np.linspace(room.DAY[0][1], room.DAY[-1][1], args.frames)]
    strip, titles = [], []
    with t(f"render {len(frames)} frames of the day in Eevee ({w}x{h}, PRT shading, {EEVEE_SAMPLES} samples)"):
        for f in frames:
            scene.frame_set(f)
            px, sec = render(bpy, scene, w, h, EEVEE_SAMPLES, prt=True, eevee=True)
            strip.append(to_srgb(px, EXPOSURE))
            titles.append(f"frame {f} ({sec:.1f} s)")
    png = os.path.join(args.output, "prt_demo_strip.png")
    save_figure(png, strip, titles, columns=3, suptitle="PRT Bake: a day in the room, relit from one bake (Eevee)")
    return png


def block_rms(a, ref, k=2):
    """Relative RMS of linear RGB over k x k pixel blocks both renders cover fully."""
    def blocks(x):
        H, W = x.shape[:2]
        return x[:H // k * k, :W // k * k].reshape(H // k, k, W // k, k, -1).mean(axis=(1, 3))
    a, ref = blocks(a), blocks(ref)
    m = (a[..., 3] > 0.999) & (ref[..., 3] > 0.999)
    d = a[m][:, :3] - ref[m][:, :3]
    return float(np.sqrt(np.mean(d * d)) / np.sqrt(np.mean(ref[m][:, :3] ** 2)))


def render_eevee_vs_cycles(bpy, scene, args, size, t):
    """The same PRT materials in Eevee and in Cycles at the afternoon key, side by side: (the PNG's path, a line
    saying the difference and both times)."""
    name, frame = room.DAY[2][:2]
    w, h = size
    with t(f"render the PRT materials in Eevee and in Cycles at '{name}' ({COMPARE_SAMPLES} samples each)"):
        scene.frame_set(frame)
        ee_px, ee_s = render(bpy, scene, w, h, COMPARE_SAMPLES, prt=True, eevee=True)
        cy_px, cy_s = render(bpy, scene, w, h, COMPARE_SAMPLES, prt=True)
    err, blocks = rel_rms(ee_px, cy_px), block_rms(ee_px, cy_px)
    png = os.path.join(args.output, "prt_demo_eevee_vs_cycles.png")
    save_figure(png, [to_srgb(ee_px, EXPOSURE), to_srgb(cy_px, EXPOSURE)],
                [f"Eevee ({ee_s:.1f} s)", f"Cycles ({cy_s:.1f} s)"], columns=2,
                suptitle=f"'{name}', the same PRT materials: Eevee against Cycles {100 * err:.1f}% per pixel, "
                f"{100 * blocks:.1f}% in 2x2 blocks (linear light)")
    return png, (f"Eevee vs Cycles (the same PRT materials) at '{name}': relative RMS {100 * err:.1f}% per pixel, "
                 f"{100 * blocks:.1f}% in 2x2 blocks (Eevee {ee_s:.1f} s, Cycles {cy_s:.1f} s)")


def render_comparison(bpy, scene, args, size, t):
    """PRT against Cycles path tracing the real materials at the afternoon key, saved side by side: (the PNG's
    path, a line saying the error and both times)."""
    name, frame, elevation, rotation, strength = room.DAY[2]
    w, h = size
    with t(f"render PRT and path-traced Cycles at '{name}' (frame {frame})"):
        scene.frame_set(frame)
        prt_px, prt_s = render(bpy, scene, w, h, COMPARE_SAMPLES, prt=True)
        bpy.ops.prt.remove_shading()
        room.sky_world(scene, elevation, rotation, strength)
        ref_px, ref_s = render(bpy, scene, w, h, args.reference_samples, prt=False)
    with t(f"render path-traced Cycles at '{name}' again, another seed (the reference's own error)"):
        again_px, _s = render(bpy, scene, w, h, args.reference_samples, prt=False, seed=1)
    err, shown = rel_rms(prt_px, ref_px), rel_rms(prt_px, ref_px, display=True)
    np.savez_compressed(os.path.join(args.output, "prt_demo_vs_cycles.npz"), prt=prt_px, cycles=ref_px,
                        cycles_again=again_px)          # the linear pictures, for a closer look at the error
    r_err, r_shown = rel_rms(again_px, ref_px), rel_rms(again_px, ref_px, display=True)
    png = os.path.join(args.output, "prt_demo_vs_cycles.png")
    bake_s = dict(t.rows)[[k for k, _ in t.rows if k.startswith("bake")][0]]
    save_figure(png, [to_srgb(prt_px, EXPOSURE), to_srgb(ref_px, EXPOSURE)],
                [f"PRT (render {prt_s:.1f} s; bake once {bake_s:.0f} s)",
                 f"Cycles path traced, {args.reference_samples} spp + denoise ({ref_s:.0f} s)"], columns=2,
                suptitle=f"'{name}': relative RMS error of PRT against Cycles {100 * err:.1f}% in linear light, "
                f"{100 * shown:.1f}% as shown")
    return png, (f"PRT vs Cycles at '{name}': relative RMS {100 * err:.1f}% in linear light, {100 * shown:.1f}% of "
                 f"the pictures as shown (PRT render {prt_s:.1f} s, Cycles {ref_s:.1f} s); Cycles against itself "
                 f"with another seed {100 * r_err:.1f}% and {100 * r_shown:.1f}%")


def main(argv):
    args = parse_args(argv)
    os.makedirs(args.output, exist_ok=True)
    t = Timer()
    harness.ensure_addon()
    import bpy
    scene = harness.reset(automatic=True)       # the panel's defaults (Target Auto, Texels per Metre)
    print(f"PRT Bake demo on Blender {bpy.app.version_string}\n")
    mapped, meta = build_and_bake(bpy, scene, args, t)
    blend = shade_relight_save(bpy, scene, args.output, t)
    glb = export_gltf(bpy, args.output, t)
    size = (320, 180) if args.quick else (640, 360)
    png = render_strip(bpy, scene, args, size, t)
    ee_png, ee_verdict = render_eevee_vs_cycles(bpy, scene, args, size, t)
    cmp_png, verdict = render_comparison(bpy, scene, args, size, t)
    viewer_png = render_viewer(glb, args.output, size, t)
    print("\n| step | seconds |\n|---|---|")
    for label, dt in t.rows:
        print(f"| {label} | {dt:.2f} |")
    if meta is not None:
        print(f"\nbake: order {meta.get('order')}, {meta.get('bounces')} bounces"
              f"{' (automatic)' if meta.get('auto_bounces') else ''}, {meta.get('suns', 0)} split suns; light maps: "
              f"{', '.join(mapped) or 'none'}")
    print(ee_verdict)
    print(verdict)
    packed = sum(i.packed_file.size for i in bpy.data.images if i.packed_file is not None and "PRT" in i.name)
    print(f".blend {os.path.getsize(blend) / 2 ** 20:.1f} MB, of which the PRT images packed in it "
          f"{packed / 2 ** 20:.1f} MB")
    print(f"prt_demo.glb {os.path.getsize(glb) / 2 ** 20:.1f} MB (docs/gltf.md)")
    print(f"\nwrote {blend}\nwrote {glb}\nwrote {png}\nwrote {ee_png}\nwrote {cmp_png}" +
          (f"\nwrote {viewer_png}" if viewer_png else ""))


EXPOSURE = 0.5
REFERENCE_BOUNCES = 16    # the path-traced reference's bounces (Auto Bounces stop under the budget of converged)
# Samples of the PRT renders: emission only, so they only anti-alias. The comparisons are rendered at 16.
COMPARE_SAMPLES = 16
EEVEE_SAMPLES = 4         # Eevee's anti-aliasing samples of the strip (software GL here: 16 took 50 s a frame)
QUICK_DENSITY = 6.0       # --quick: texels per metre (a smoke run)


if __name__ == "__main__":
    main(sys.argv[sys.argv.index("--") + 1:] if "--" in sys.argv else sys.argv[1:])
    sys.stdout.flush()
    os._exit(0)

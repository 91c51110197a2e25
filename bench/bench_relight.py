"""What the next lighting costs: PRT relighting against rendering the real materials again.

    .venv/bpy-5.0.1/bin/python bench/bench_relight.py [--quick] [--out DIR]

Scene: a torus on a ground plane (``bench/scenes.py`` "plane"), interreflected (the reference path-traces the
bounces), Auto Order and Split Sun, baked once
(adaptive, up to 256 rays) and shaded with PRT materials. Measured in one run, on this machine:

- one new lighting: Load HDRI (read, project, store, node update) and an environment rotation (node update);
- a frame of a keyed day (four HDRIs keyed with Key All): ``frame_set`` (the lighting group's animation);
- renders at 320x180: Eevee of the PRT materials (16 anti-aliasing samples), first (shader compilation), after an
  environment rotation (node values only) and after a Load HDRI (a new world, whose shader Eevee compiles); Cycles
  of the PRT materials (emission, no bounces, 16 spp). Eevee runs on the GPU; a machine without one (this one)
  renders it through Mesa's software OpenGL, where an Eevee frame is slower than a Cycles CPU frame;
  Cycles path tracing of the real materials at 4-256 spp, and its error against a 1024 spp render, next to the
  error of the PRT render against the same reference (relative RMS over the object pixels, linear RGB).

Prints a table and writes bench_relight.md to --out (default bench/results; --quick: bench/out/quick).
"""

import argparse
import math
import os
import sys
import time

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(HERE)
sys.path.insert(0, os.path.join(ROOT, "tests"))
sys.path.insert(0, HERE)

import harness  # noqa: E402

harness.ensure_addon()
import bpy  # noqa: E402
import numpy as np  # noqa: E402

import renders  # noqa: E402
import scenes  # noqa: E402

HDRI = os.path.join(harness.DATA, "hdri")
EEVEE_ROT = "Eevee render after an environment rotation (node values only), mean of 3"
PRT_CYCLES = "Cycles render of the PRT materials (emission, 16 spp)"
LOAD = "a new lighting: Load HDRI (1K, read + project + store + node update), mean of 3"
DAY = (("sunrise", 1), ("courtyard", 25), ("sunset", 49), ("night", 73))


def log(msg):
    print(f"[bench_relight {time.strftime('%H:%M:%S')}] {msg}", flush=True)


def timed(fn, *a, **kw):
    t0 = time.perf_counter()
    out = fn(*a, **kw)
    return out, time.perf_counter() - t0


def eevee_id():
    items = bpy.types.RenderSettings.bl_rna.properties["engine"].enum_items.keys()
    return 'BLENDER_EEVEE_NEXT' if 'BLENDER_EEVEE_NEXT' in items else 'BLENDER_EEVEE'


def render(scene, engine, size, spp=16, bounces=0, seed=0):
    """Render to a float array (H, W, 4) with ``engine``; returns (pixels, seconds)."""
    scene.render.engine = engine
    if engine != 'CYCLES':
        scene.eevee.taa_render_samples = spp      # as many anti-aliasing samples as the Cycles render of PRT
    else:
        c = scene.cycles
        c.device, c.samples, c.use_denoising, c.max_bounces, c.seed = 'CPU', spp, False, bounces, seed
        c.use_adaptive_sampling = False
    return renders.render_to_array(bpy, scene, size[0], size[1])


def rel_rms(a, ref):
    m = (a[..., 3] > 0.5) & (ref[..., 3] > 0.5)
    d = a[m, :3] - ref[m, :3]
    return float(np.sqrt(np.mean(d * d)) / np.sqrt(np.mean(ref[m, :3] ** 2)))


def camera(scene):
    cam = bpy.data.objects.new("Camera", bpy.data.cameras.new("Camera"))
    cam.location = (5.0, -5.0, 3.6)
    cam.rotation_euler = (math.radians(62), 0, math.radians(45))
    scene.collection.objects.link(cam)
    scene.camera = cam


def run(args):
    scene = harness.reset()
    sc = scenes.build("plane", args.quick)
    camera(scene)
    s = scene.prt
    s.auto_order, s.split_sun = True, True
    rows = []
    _r, t = timed(bpy.ops.prt.load_hdri, filepath=os.path.join(HDRI, "sunset.exr"))
    vl = bpy.context.view_layer
    for o in vl.objects:
        o.select_set(o in sc.objects)
    vl.objects.active = sc.objects[0]
    _r, t_bake = timed(bpy.ops.prt.bake_transfer, order=0, samples=256, mode='INTERREFLECTED', bounces=4,
                       adaptive=True)
    rows.append(("bake once (interreflected, 4 bounces, automatic order, adaptive up to 256 rays)", t_bake))
    bpy.ops.prt.setup_shading()
    size = (160, 90) if args.quick else (320, 180)
    eevee = eevee_id()
    _px, t_first = render(scene, eevee, size)
    rows.append(("Eevee render, first (shader compilation)", t_first))
    loads, rotations, eevee_rot, eevee_load = [], [], [], []
    for k in range(3):
        t0 = time.perf_counter()
        s.env_rotation.z = 0.5 * (k + 1)
        rotations.append(time.perf_counter() - t0)
        eevee_rot.append(render(scene, eevee, size)[1])
    for name in ("forest", "sunrise", "courtyard"):
        loads.append(timed(bpy.ops.prt.load_hdri, filepath=os.path.join(HDRI, f"{name}.exr"))[1])
        eevee_load.append(render(scene, eevee, size)[1])
    rows.append(("a new lighting: environment rotation (node update), mean of 3", np.mean(rotations)))
    rows.append((EEVEE_ROT, np.mean(eevee_rot)))
    rows.append((LOAD, np.mean(loads)))
    rows.append(("Eevee render after Load HDRI (a new world: Eevee compiles the world shader), mean of 3",
                 np.mean(eevee_load)))
    s.env_rotation.z = 0.0
    bpy.ops.prt.world_to_sh()
    prt_px, t_prt_cycles = render(scene, 'CYCLES', size, spp=16)
    rows.append((PRT_CYCLES, t_prt_cycles))
    for name, frame in DAY:
        k = s.time_keys.add()
        k.name, k.frame, k.filepath = name, frame, os.path.join(HDRI, f"{name}.exr")
    _r, t_keys = timed(bpy.ops.prt.key_daytime)
    rows.append((f"Key All ({len(DAY)} HDRIs)", t_keys))
    frames = []
    for f in range(1, 74, 4):
        _r, t = timed(scene.frame_set, f)
        frames.append(t)
    rows.append(("a frame of the keyed day: frame_set, mean of 19", np.mean(frames)))
    bpy.ops.prt.clear_lighting_keys()
    bpy.ops.prt.world_to_sh(force=True)
    bpy.ops.prt.remove_shading()
    ref, t_ref = render(scene, 'CYCLES', size, spp=args.ref_spp, bounces=8, seed=1)
    err_prt = rel_rms(prt_px, ref)
    curve = []
    for spp in (4, 16, 64, 256):
        px, t = render(scene, 'CYCLES', size, spp=spp, bounces=8, seed=2)
        curve.append((spp, rel_rms(px, ref), t))
    match = next(((spp, e, t) for spp, e, t in curve if e <= err_prt), None)
    return dict(rows=rows, err_prt=err_prt, curve=curve, match=match, ref_spp=args.ref_spp, t_ref=t_ref, size=size)


def markdown(res):
    w, h = res["size"]
    out = ["| step | seconds |", "|---|---|"]
    out += [f"| {label} | {t:.3f} |" for label, t in res["rows"]]
    out += ["", f"Cycles path tracing of the real materials at {w}x{h} (error against {res['ref_spp']} spp, "
            f"{res['t_ref']:.1f} s); the PRT render's error against the same reference: "
            f"{100 * res['err_prt']:.1f}%.", "", "| Cycles spp | rel RMS | seconds |", "|---|---|---|"]
    out += [f"| {spp} | {100 * e:.1f}% | {t:.2f} |" for spp, e, t in res["curve"]]
    m = res["match"]
    rows = dict(res["rows"])
    eevee, load, cyc = rows[EEVEE_ROT], rows[LOAD], rows[PRT_CYCLES]
    if m is not None:
        out += ["", f"Matched error: Cycles needs {m[0]} spp ({m[2]:.2f} s) per lighting; PRT needs a new lighting "
                f"({load:.3f} s) and a frame: Eevee {eevee:.2f} s ({m[2] / (load + eevee):.1f}x Cycles' speed per "
                f"lighting), or Cycles rendering the PRT materials {cyc:.2f} s ({m[2] / (load + cyc):.1f}x)."]
    else:
        out += ["", "Cycles reaches the PRT render's error at no sample count measured here."]
    return "\n".join(out) + "\n"


def main(argv):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--ref-spp", type=int, default=1024)
    ap.add_argument("--out", default=None)
    args = ap.parse_args(argv)
    if args.quick:
        args.ref_spp = min(args.ref_spp, 64)
    out = args.out or (os.path.join(HERE, "out", "quick") if args.quick else os.path.join(HERE, "results"))
    res = run(args)
    text = markdown(res)
    print("\n" + text)
    os.makedirs(out, exist_ok=True)
    with open(os.path.join(out, "bench_relight.md"), "w") as f:
        f.write(text)


if __name__ == "__main__":
    main(sys.argv[1:])
    sys.stdout.flush()
    os._exit(0)

"""A scanned-model scene: the automatic shadowed bake against Cycles vertex bakes at matched error (one run).

    python3.11 tools/dev.py bench bench_scan        (or .venv/bpy-5.0.1/bin/python bench/bench_scan.py)
    options after --: [--level 4] [--ratio 0.75] [--hdri sunset] [--ref-spp 512] [--backend AUTO]

Scene: Spot (tests/data, public domain) as a scan comes: its control mesh subdivided (level 4) and decimated (collapse,
ratio 0.75) into an irregular ~35k-vertex triangle mesh, applied, resting on a 24 x 24 ground grid, under a bundled
HDRI. Everything is measured in this one process, one after the other (the machine is shared: ratios, not absolute
times, are what carry over):

1. Reference: the mean of two Cycles Diffuse vertex bakes (Direct only, no Color) of both objects at --ref-spp samples
   with different seeds; its own noise is RMS(a - b) / 2 / RMS(mean). Cached in bench/cache (it is the accuracy
   reference, not a timing).
2. PRT, the automatic flow a new user gets (Auto Order at a 2% budget with Split Sun, adaptive samples, the
   automatic mode; `bake.lighting.auto.convert_auto` + `bake.transfer.engine.bake`): the panel's defaults (Denoise and Auto
   Samples: up to 128 rays for a shadowed bake), up to 256 rays without and with Denoise, and up to 64 with
   Denoise: wall time of world
   conversion + bake, order, attributes, rays, error (relative RMS over both objects' vertices, RGB norm) against
   the reference.
3. Cycles vertex bakes of both objects (one `bpy.ops.object.bake` call, another seed) at 1..256 samples: wall time
   and error against the reference; the time Cycles needs for PRT's error, interpolated log-log between the two
   sample counts that bracket it.
"""

import argparse
import os
import sys
import time

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, os.path.join(os.path.dirname(HERE), "tests"))

import harness  # noqa: E402

harness.ensure_addon()
import bpy  # noqa: E402
import numpy as np  # noqa: E402

import test_auto  # noqa: E402
import test_bake_support as sup  # noqa: E402
import test_lightmap  # noqa: E402

T = harness.addon_module("bake.transfer.engine")
VS = harness.addon_module("bake.store.vertex_store")
L = harness.addon_module("bake.lighting.lighting")
A = harness.addon_module("bake.lighting.auto")

CURVE_SPP = (1, 2, 4, 8, 16, 32, 64, 128, 256)


def load_scan(level, ratio):
    """Spot subdivided ``level`` times and decimated to ``ratio``, applied, smooth, standing on z = 0."""
    ob = test_lightmap.load_spot("Scan")
    ob.modifiers.new("sub", 'SUBSURF').levels = level
    ob.modifiers["sub"].render_levels = level
    ob.modifiers.new("dec", 'DECIMATE').ratio = ratio
    sup.select_only([ob])
    for m in list(ob.modifiers):
        bpy.ops.object.modifier_apply(modifier=m.name)
    for p in ob.data.polygons:
        p.use_smooth = True
    z = min((ob.matrix_world @ v.co).z for v in ob.data.vertices)
    ob.location.z -= z
    return ob


def scene(args):
    harness.reset()
    test_auto.hdri_world(bpy, args.hdri)
    scan = load_scan(args.level, args.ratio)
    ground = sup.grid("Ground", size=6.0, cuts=24)
    return [scan, ground]


def cycles_bake(objs, spp, seed):
    """One Cycles Diffuse (Direct, no Color) vertex bake of all ``objs`` in one call: (sum V, 3), seconds."""
    sup.cycles_settings(bpy.context.scene, spp, seed)
    for o in objs:
        me = o.data
        me.color_attributes.new("cycles_ref", 'FLOAT_COLOR', 'POINT')
        me.color_attributes.active_color = me.color_attributes["cycles_ref"]
    sup.select_only(objs)
    t0 = time.perf_counter()
    r = bpy.ops.object.bake(type='DIFFUSE', pass_filter={'DIRECT'}, target='VERTEX_COLORS')
    seconds = time.perf_counter() - t0
    assert r == {'FINISHED'}, r
    out = []
    for o in objs:
        me = o.data
        buf = np.empty(len(me.vertices) * 4, dtype=np.float32)
        me.color_attributes["cycles_ref"].data.foreach_get("color", buf)
        me.color_attributes.remove(me.color_attributes["cycles_ref"])
        out.append(buf.reshape(-1, 4)[:, :3].astype(np.float64))
    return np.concatenate(out), seconds


def reference(objs, args):
    """The mean of two Cycles bakes at --ref-spp (cached in bench/cache by scene, HDRI, samples and Blender version:
    only the accuracy reference is cached; every timing is measured in this run), its noise, and where it came from."""
    key = f"scan_{args.level}_{args.ratio}_{args.hdri}_{args.ref_spp}_{'.'.join(map(str, bpy.app.version))}"
    path = os.path.join(HERE, "cache", key + ".npz")
    if os.path.exists(path):
        z = np.load(path)
        if len(z["ref"]) == sum(len(o.data.vertices) for o in objs):
            return z["ref"], float(z["noise"]), "cached"
    a, ta = cycles_bake(objs, args.ref_spp, 1)
    b, tb = cycles_bake(objs, args.ref_spp, 2)
    ref = 0.5 * (a + b)
    noise = np.sqrt(np.mean(np.sum((a - b) ** 2, axis=1))) / 2 / np.sqrt(np.mean(np.sum(ref ** 2, axis=1)))
    os.makedirs(os.path.dirname(path), exist_ok=True)
    np.savez(path, ref=ref, noise=noise)
    return ref, noise, f"{ta:.1f} s + {tb:.1f} s"


def prt_lighting(obj):
    Tr, meta = VS.read_transfer(obj.data)
    st, dirs = VS.read_sun_transfer(obj.data)
    fl = np.array([f for _d, f in L.scene_suns(bpy.context.scene)]) if len(dirs) else None
    return VS.vertex_lighting(Tr, meta, L.scene_lighting(bpy.context.scene), st, fl)


def prt_auto(objs, backend, samples=256, denoise=True):
    sc = bpy.context.scene
    sup.select_only(objs)
    t0 = time.perf_counter()
    A.convert_auto(sc, 2.0, split_sun=True)
    t_world = time.perf_counter() - t0
    settings = T.BakeSettings(order=0, samples=samples, error_budget=2.0, adaptive=True, auto_mode=True,
                              backend=backend, denoise=denoise)
    res = T.bake(bpy.context, objs, settings)
    seconds = time.perf_counter() - t0
    got = np.concatenate([prt_lighting(o) for o in objs])
    return got, seconds, t_world, res, VS.read_meta(objs[0].data)


def label(samples, res):
    """'up to N rays' of a run, 'automatic samples (up to N rays)' for ``AUTO_SAMPLES``."""
    n = res.settings.samples
    return f"automatic samples (up to {n} rays)" if samples == T.AUTO_SAMPLES else f"up to {n} rays"


def rel_rms(x, ref):
    return float(np.sqrt(np.mean(np.sum((x - ref) ** 2, axis=1))) / np.sqrt(np.mean(np.sum(ref ** 2, axis=1))))


def matched_time(curve, err):
    """Cycles seconds at error ``err``, log-log between the bracketing points of ``curve`` [(spp, s, err)]."""
    for (n0, s0, e0), (n1, s1, e1) in zip(curve, curve[1:]):
        if e0 >= err >= e1:
            f = np.log(e0 / err) / np.log(e0 / e1) if e0 > e1 else 1.0
            return float(np.exp(np.log(s0) + f * (np.log(s1) - np.log(s0)))), n0, n1
    return None, None, None


def main(argv):
    ap = argparse.ArgumentParser()
    ap.add_argument("--level", type=int, default=4)
    ap.add_argument("--ratio", type=float, default=0.75)
    ap.add_argument("--hdri", default="sunset")
    ap.add_argument("--ref-spp", type=int, default=512)
    ap.add_argument("--backend", default="AUTO")
    args = ap.parse_args(argv)
    objs = scene(args)
    nv = [len(o.data.vertices) for o in objs]
    print(f"scene: Scan {nv[0]:,} vertices, {len(objs[0].data.polygons):,} faces; Ground {nv[1]:,} vertices; "
          f"HDRI {args.hdri}; load average {os.getloadavg()[0]:.1f}", flush=True)
    ref, noise, how = reference(objs, args)
    print(f"reference: 2 x {args.ref_spp} spp Cycles ({how}), noise {100 * noise:.2f}%", flush=True)
    runs = []
    for samples, denoise in ((T.AUTO_SAMPLES, True), (256, False), (256, True), (64, True)):
        got, sec, t_world, res, meta = prt_auto(objs, args.backend, samples, denoise)
        err = rel_rms(got, ref)
        runs.append((label(samples, res), denoise, sec, err))
        print(f"PRT automatic shadowed, {runs[-1][0]}, denoise {'on' if denoise else 'off'}: {sec:.2f} s (world "
              f"{t_world:.2f} s, bake {res.seconds:.2f} s), order {int(meta['order'])}, {int(meta.get('suns', 0))} "
              f"suns, {int(meta['count'])} attributes, {res.rays + res.sun_rays:,} rays ({res.rays_per_vertex:.1f} per "
              f"vertex), {res.rays_per_second / 1e6:.2f} M rays/s; error {100 * err:.2f}% (Scan "
              f"{100 * rel_rms(got[:nv[0]], ref[:nv[0]]):.2f}%); load average {os.getloadavg()[0]:.1f}", flush=True)
    curve = []
    for spp in CURVE_SPP:
        x, s = cycles_bake(objs, spp, 7)
        curve.append((spp, s, rel_rms(x, ref)))
        print(f"  Cycles {spp:4d} spp: {s:6.2f} s, error {100 * curve[-1][2]:.2f}%", flush=True)
    for what, denoise, sec, err in runs:
        tm, n0, n1 = matched_time(curve, err)
        what = f"{what}, denoise {'on' if denoise else 'off'}"
        if tm is None:
            print(f"{what}: Cycles does not reach {100 * err:.2f}% within {CURVE_SPP[-1]} spp")
        else:
            print(f"{what}: Cycles at PRT's error ({100 * err:.2f}%) {tm:.2f} s (between {n0} and {n1} spp); "
                  f"PRT / Cycles time {sec / tm:.2f} (goal <= 0.5)")


if __name__ == "__main__":
    main(sys.argv[sys.argv.index("--") + 1:] if "--" in sys.argv else sys.argv[1:])

"""Light-map bake speed and error against Cycles image bakes (one run, ~8 minutes on 2 busy cores).

    .venv/bpy-5.0.1/bin/python bench/bench_lightmap.py [--resolution 512] [--samples 256] [--error-resolution 64]
                                                        [--picture bench/results/lightmap.png]

Scene: the tests' low-poly ground (4 vertices, 4 x 4 m, UV [0, 1]^2) under a hovering sphere, in the tests'
band-limited world (order 3 is exact for it, so the PRT light map converges to the true Direct lighting).

1. Speed: a ``resolution``^2 SHADOWED order-3 light map at ``samples`` rays per texel: seconds, M rays/s, peak RSS
   growth (MB), image storage (MB).
2. Matched error, at ``error-resolution``^2 texels (so the reference stays affordable): the error (mean |x - ref| /
   mean |ref|) of the PRT light map at ``samples`` rays and of Cycles Diffuse (Direct) image bakes at 16..512 spp
   against a Cycles bake at 2048 spp. The Cycles sample count with the PRT's error is interpolated (log-log), and its
   time at ``resolution``^2 from a fit of the measured times (a fixed cost per bake + a cost per texel-sample): the
   Cycles bake a PRT light map of that quality replaces.
3. ``--picture``: the PRT light map and the Cycles bake of matched error side by side (PNG; matplotlib).
"""

import argparse
import os
import resource
import sys
import time

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, os.path.join(os.path.dirname(HERE), "tests"))

import harness  # noqa: E402

harness.ensure_addon()
import bpy  # noqa: E402
import numpy as np  # noqa: E402

import test_bake_support as sup  # noqa: E402
import test_lightmap as tl  # noqa: E402

T = harness.addon_module("bake.transfer.engine")
VS = harness.addon_module("bake.store.vertex_store")
LM = harness.addon_module("bake.transfer.lightmap")
TS = harness.addon_module("bake.store.texel_store")
IM = harness.addon_module("bake.store.images")
LIGHT = harness.addon_module("bake.lighting.lighting")


def scene():
    sc = harness.reset()
    sup.setup_world(sc)
    mat = sup.diffuse_material("Grey")
    ground = tl.plane_with_uv("Ground", size=4.0)
    ground.data.materials.append(mat)
    sup.uv_sphere(location=(0.3, 0.5, 0.9), radius=0.6, mat=mat, segments=32, rings=16)
    return sc, ground


def prt_map(sc, ground, R, samples):
    """(lighting (R * R, 3), seconds, rays, peak RSS growth MB, image MB)."""
    rss0 = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    t0 = time.perf_counter()
    res = T.bake(bpy.context, [ground], dict(order=3, samples=samples, mode='SHADOWED', adaptive=False),
                 light_maps=LM.LightMaps([ground.name], R))
    secs = time.perf_counter() - t0
    rss = (resource.getrusage(resource.RUSAGE_SELF).ru_maxrss - rss0) / 1024.0
    values, meta = TS.read_transfer(ground.data)
    lit = VS.vertex_lighting(values, meta, LIGHT.scene_lighting(sc))
    return lit, secs, res.rays, rss, meta["count"] * R * R * 16 / 2 ** 20


def cycles_map(ground, R, spp):
    t0 = time.perf_counter()
    out = tl.cycles_image_bake(ground, R, samples=spp)
    return out, time.perf_counter() - t0


def matched(errors, target):
    """The sample count whose error is ``target``, interpolated log-log in (spp, error) pairs."""
    spp = np.array([s for s, _e, _t in errors], float)
    err = np.array([e for _s, e, _t in errors], float)
    o = np.argsort(err)                                    # np.interp needs increasing errors
    return float(np.exp(np.interp(np.log(target), np.log(err[o]), np.log(spp[o]))))


def picture(path, prt, cyc, R, spp, rays):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, ax = plt.subplots(1, 2, figsize=(8, 4.2))
    hi = max(prt.max(), cyc.max())
    for a, img, title in ((ax[0], prt, f"PRT light map (order 3, {rays} rays)"), (ax[1], cyc, f"Cycles bake ({spp} spp)")):
        a.imshow(img[:, 0].reshape(R, R), origin="lower", cmap="gray", vmin=0, vmax=hi)
        a.set_title(title, fontsize=10)
        a.axis("off")
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    print(f"picture: {path}")


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--resolution", type=int, default=512)
    ap.add_argument("--samples", type=int, default=256)
    ap.add_argument("--error-resolution", type=int, default=64)
    ap.add_argument("--reference-spp", type=int, default=2048)
    ap.add_argument("--picture", default="")
    args = ap.parse_args(sys.argv[sys.argv.index("--") + 1:] if "--" in sys.argv else sys.argv[1:])
    sc, ground = scene()
    R, S = args.resolution, args.samples
    _lit, secs, rays, rss, mb = prt_map(sc, ground, R, S)
    print(f"PRT light map {R}x{R}, {S} rays/texel, shadowed order 3: {secs:.1f} s, {rays / secs / 1e6:.2f} M rays/s, "
          f"peak RSS +{rss:.0f} MB, images {mb:.1f} MB")
    r = args.error_resolution
    ref, t_ref = cycles_map(ground, r, args.reference_spp)
    prt, t_prt, _rays, _rss, _mb = prt_map(sc, ground, r, S)
    e_prt = sup.rel_rms(prt, ref)
    print(f"\nerror at {r}x{r} against Cycles {args.reference_spp} spp ({t_ref:.1f} s):")
    print(f"  PRT {S} rays: {100 * e_prt:.2f} % in {t_prt:.1f} s")
    rows, maps = [], {}
    for spp in [s for s in (16, 32, 64, 128, 256, 512) if s < args.reference_spp]:
        img, t = cycles_map(ground, r, spp)
        e = sup.rel_rms(img, ref)
        rows.append((spp, e, t))
        maps[spp] = img
        print(f"  Cycles {spp:4d} spp: {100 * e:.2f} % in {t:.1f} s")
    spp = matched(rows, e_prt)
    # Cycles' time: a fixed cost per bake (scene sync) + a cost per texel-sample, fitted over the rows.
    A = np.array([[1.0, s * r * r] for s, _e, _t in rows])
    fixed, per = np.linalg.lstsq(A, np.array([t for _s, _e, t in rows]), rcond=None)[0]
    t_cyc = fixed + per * spp * R * R
    print(f"\nmatched error ({100 * e_prt:.2f} %): Cycles needs ~{spp:.0f} spp; at {R}x{R} that is ~{t_cyc:.0f} s "
          f"({fixed:.1f} s per bake + {per * 1e9:.0f} ns per texel-sample, fitted) vs the PRT light map's "
          f"{secs:.1f} s ({t_cyc / secs:.1f}x)")
    if args.picture:
        near = min(maps, key=lambda s: abs(np.log(s / spp)))
        picture(args.picture, prt, maps[near], r, near, S)


if __name__ == "__main__":
    main()

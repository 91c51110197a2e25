"""Benchmark of the ray backends (prints everything in one run).

    python3.11 tools/dev.py bench bench_rays            (or .venv/bpy-5.0.1/bin/python bench/bench_rays.py)
    options after --: [--rays 2097152] [--chunk 262144] [--samples 256] [--repeat 3] [--no-bake]

1. Scene: Suzanne with Subdivision Surface level 2 (modifier) on a plane, 16k triangles. Rays like the bake's: from
   every Suzanne vertex (offset 1e-4 x the scene size along its normal), cosine-distributed about the normal.
2. Casting rate of the Geometry Nodes backend (bake/transfer/rays_gn.py) against the best single-threaded BVHTree loop
   (bake.transfer.raycast.cast, the bake's loop: map over memoryviews, no per-ray bytecode) on the same rays, interleaved: each
   chunk of --chunk rays is cast by GN, then by the loop (the two see the same machine load); visibility only and
   with hits (triangle index + distance). Run in child processes with 1 core (``taskset -c 0``: Blender's thread
   pool sizes itself from the process's CPU affinity) and with every core, so the scaling shows.
3. GN rate against the rays per cast (the bake's step size).
4. A whole shadowed bake (Suzanne subsurf 2 on a plane, 256 rays, fixed samples) with both backends, alternated
   --repeat times: seconds, rays/s, and how the GN bake's time splits into casting and the rest (directions,
   ray origins, SH projection, writing: numpy on one core).
"""

import argparse
import os
import subprocess
import sys
import time

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, os.path.join(os.path.dirname(HERE), "tests"))


def setup():
    import harness
    harness.ensure_addon()
    import bpy
    harness.reset()
    bpy.ops.mesh.primitive_monkey_add(location=(0, 0, 1))
    suz = bpy.context.object
    suz.modifiers.new("sub", 'SUBSURF').levels = 2
    bpy.ops.object.shade_smooth()
    bpy.ops.mesh.primitive_plane_add(size=8)
    return bpy, harness, suz, bpy.context.object


def make_rays(geo, count, seed=0):
    """``count`` rays (rounded to whole vertices) from Suzanne's vertices: origins (V, 3), dirs (3, V, S)."""
    import numpy as np
    arr = geo.objects[0]
    V = arr.vertex_count
    S = max(1, count // V)
    n = arr.normals
    rng = np.random.default_rng(seed)
    u1, u2 = rng.random((2, V, S))
    r, phi = np.sqrt(u1), 2 * np.pi * u2
    t = np.cross(n, np.where(np.abs(n[:, :1]) < 0.9, [[1.0, 0, 0]], [[0, 1.0, 0]]))
    t /= np.maximum(np.linalg.norm(t, axis=1, keepdims=True), 1e-12)
    b = np.cross(n, t)
    dirs = np.empty((3, V, S), np.float32)
    for k in range(3):
        dirs[k] = t[:, k, None] * r * np.cos(phi) + b[:, k, None] * r * np.sin(phi) + n[:, k, None] * np.sqrt(1 - u1)
    return arr.positions + 1e-4 * geo.diagonal * n, dirs


def interleaved(gn, bvh, origins, dirs, chunk, need_distance):
    """Cast the rays in chunks, GN then the loop per chunk; returns (gn seconds, loop seconds, rays, hits equal,
    CPU seconds of all threads in GN, in the loop)."""
    import numpy as np
    S = dirs.shape[2]
    per = max(1, chunk // S)
    t_gn = t_bvh = cpu_gn = cpu_bvh = 0.0
    same = True
    for s in range(0, len(origins), per):
        o, d = origins[s:s + per], np.ascontiguousarray(dirs[:, s:s + per])
        c0, t0 = time.process_time(), time.perf_counter()
        a = gn.cast(o, d, need_distance)
        c1, t1 = time.process_time(), time.perf_counter()
        cpu_gn += c1 - c0
        b = bvh.cast(o, d, need_distance)
        c2, t2 = time.process_time(), time.perf_counter()
        cpu_bvh += c2 - c1
        t_gn += t1 - t0
        t_bvh += t2 - t1
        same &= bool(np.array_equal(a[0] >= 0, b[0] >= 0))
    return t_gn, t_bvh, len(origins) * S, same, cpu_gn, cpu_bvh


def child(args):
    """Section 2 and 3 in this process (run under taskset by the parent)."""
    bpy, harness, suz, plane = setup()
    M = harness.addon_module("bake.scene.geometry")
    R = harness.addon_module("bake.transfer.raycast")
    G = harness.addon_module("bake.transfer.rays_gn")
    geo = M.scene_geometry(bpy.context.evaluated_depsgraph_get(), [suz, plane])
    origins, dirs = make_rays(geo, args.rays)
    bvh = R.BVHBackend(geo)
    with G.GeometryNodesRays(geo) as gn:
        t0 = time.perf_counter()
        gn.cast(origins[:64], dirs[:, :64])                     # first evaluation: builds the target's BVH
        print(f"  GN setup + first cast (BVH build) {time.perf_counter() - t0:.3f} s; "
              f"{len(geo.triangles):,} triangles; affinity {sorted(os.sched_getaffinity(0))}")
        for need in (False, True):
            t_gn, t_bvh, n, same, cpu, cpu_bvh = interleaved(gn, bvh, origins, dirs, args.chunk, need)
            print(f"  {'hits' if need else 'visibility'}: {n:,} rays in chunks of {args.chunk:,}: GN "
                  f"{n / t_gn / 1e6:.2f} M rays/s ({cpu / t_gn:.2f} cores busy, {n / cpu / 1e6:.2f} M rays per "
                  f"CPU second), BVHTree loop {n / t_bvh / 1e6:.2f} M rays/s ({cpu_bvh / t_bvh:.2f} cores, "
                  f"{n / cpu_bvh / 1e6:.2f} M per CPU second): {t_bvh / t_gn:.2f}x (same visibility: {same}); "
                  f"load average {os.getloadavg()[0]:.1f}")
        if args.sizes:
            line = []
            for chunk in (1 << 14, 1 << 16, 1 << 18, 1 << 20):
                S = dirs.shape[2]
                per = max(1, chunk // S)
                reps = max(1, (1 << 20) // chunk)
                t0 = time.perf_counter()
                for k in range(reps):
                    s = (k * per) % max(1, len(origins) - per)
                    gn.cast(origins[s:s + per], dirs[:, s:s + per])
                dt = time.perf_counter() - t0
                line.append(f"{chunk:,}: {reps * per * S / dt / 1e6:.2f} M/s ({dt / reps * 1e3:.0f} ms per cast)")
            print("  GN visibility rate by rays per cast: " + "; ".join(line))


def whole_bakes(args):
    import numpy as np
    bpy, harness, suz, plane = setup()
    bpy.context.view_layer.objects.active = suz
    bpy.ops.object.modifier_apply(modifier=suz.modifiers[0].name)      # the bake refuses topology modifiers
    T = harness.addon_module("bake.transfer.engine")
    R = harness.addon_module("bake.transfer.raycast")
    make = R.make_backend
    spent = {}

    class Timed:
        """Wraps the bake's backend: time spent in cast()."""

        def __init__(self, inner):
            self.inner = inner

        def cast(self, *a, **kw):
            t0 = time.perf_counter()
            try:
                return self.inner.cast(*a, **kw)
            finally:
                spent["cast"] = spent.get("cast", 0.0) + time.perf_counter() - t0

        def __getattr__(self, name):
            return getattr(self.inner, name)

    R.make_backend = lambda *a, **kw: Timed(make(*a, **kw))
    print(f"whole shadowed bake: Suzanne subsurf 2 on a plane, {args.samples} rays per vertex (fixed), order 3")
    rows = {}
    try:
        for rep in range(args.repeat):
            for backend in ('AUTO', 'BVH'):
                spent.clear()
                s = T.BakeSettings(order=3, samples=args.samples, mode='SHADOWED', adaptive=False, sun=False,
                                   backend=backend)
                res = T.bake(bpy.context, [suz], s, write=False)
                rows.setdefault(backend, []).append((res.seconds, spent.get("cast", 0.0), res.rays, res.warnings))
                print(f"  run {rep + 1} {backend:4s}: {res.seconds:.2f} s, {res.rays:,} rays, "
                      f"{res.rays / res.seconds / 1e6:.2f} M rays/s; casting {spent.get('cast', 0.0):.2f} s, "
                      f"the rest {res.seconds - spent.get('cast', 0.0):.2f} s {res.warnings or ''}")
    finally:
        R.make_backend = make
    med = {k: np.median([r[0] for r in v]) for k, v in rows.items()}
    cast = {k: np.median([r[1] for r in v]) for k, v in rows.items()}
    print(f"  median: GN bake {med['AUTO']:.2f} s (casting {cast['AUTO']:.2f} s), BVH bake {med['BVH']:.2f} s "
          f"(casting {cast['BVH']:.2f} s): {med['BVH'] / med['AUTO']:.2f}x")


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--rays", type=int, default=1 << 21)
    ap.add_argument("--chunk", type=int, default=1 << 18)
    ap.add_argument("--samples", type=int, default=256)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--no-bake", action="store_true")
    ap.add_argument("--child", action="store_true")
    ap.add_argument("--sizes", action="store_true")
    argv = sys.argv[sys.argv.index("--") + 1:] if "--" in sys.argv else sys.argv[1:]
    args = ap.parse_args(argv)
    if args.child:
        child(args)
        return
    cores = sorted(os.sched_getaffinity(0))
    base = [sys.executable, os.path.abspath(__file__), "--child", "--rays", str(args.rays), "--chunk",
            str(args.chunk)]
    for label, prefix, extra in ((f"{len(cores)} cores", [], ["--sizes"]), ("1 core (taskset -c 0)",
                                                                          ["taskset", "-c", str(cores[0])], [])):
        print(f"casting rate, {label}:", flush=True)
        subprocess.run(prefix + base + extra, check=True)
    if not args.no_bake:
        whole_bakes(args)


if __name__ == "__main__":
    main()

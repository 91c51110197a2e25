"""How the bake scales: time, rays/s and peak memory against vertex count and threads (prints everything in one run).

    python3.11 tools/dev.py bench bench_bake      (or .venv/bpy-5.0.1/bin/python bench/bench_bake.py)
    options after --: [--sizes 10000,100000,1000000] [--one-core-sizes 10000,100000] [--no-interreflected]

Scene: a ground grid of N vertices (10 m square) under Suzanne with Subdivision Surface level 1 (1.9k vertices,
hovering at 1 m): the ground is the receiver, Suzanne the occluder, so the vertices in its shadow cast every ray and
the open ones stop after the first batch, as in users' scenes. The bake is what the panel does by default apart from
the order: SHADOWED, order 3, adaptive samples (up to 256), the default ray backend (Geometry Nodes on every core);
then INTERREFLECTED (2 bounces) for the sizes up to 100k. Printed per size: seconds, rays, rays/s, vertices/s and the
growth of the process' peak resident memory during the bake (VmHWM, reset through /proc/self/clear_refs).
Each configuration runs in a child process: all cores, then one core (``taskset -c 0``: Blender's thread pool sizes
itself from the process' CPU affinity; the bpy module has no other thread setting).
"""

import argparse
import os
import subprocess
import sys
import time

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, os.path.join(os.path.dirname(HERE), "tests"))


def scene(bpy, harness, vertices):
    harness.reset()
    side = max(2, int(round(vertices ** 0.5)))
    bpy.ops.mesh.primitive_grid_add(x_subdivisions=side - 1, y_subdivisions=side - 1, size=10)
    ground = bpy.context.object
    bpy.ops.mesh.primitive_monkey_add(location=(0, 0, 1))
    suz = bpy.context.object
    suz.modifiers.new("sub", 'SUBSURF').levels = 1
    bpy.ops.object.shade_smooth()
    return ground


def child(args):
    import harness
    harness.ensure_addon()
    import bpy
    from bench_cycles import PeakMemory
    T = harness.addon_module("bake.transfer.engine")
    modes = [("SHADOWED", s) for s in args.sizes] + [("INTERREFLECTED", s) for s in args.sizes
                                                      if args.interreflected and s <= 100_000]
    for mode, size in modes:
        ground = scene(bpy, harness, size)
        settings = T.BakeSettings(order=3, samples=256, mode=mode, bounces=2)
        with PeakMemory() as mem:
            t0 = time.perf_counter()
            res = T.bake(bpy.context, [ground], settings)
            sec = time.perf_counter() - t0
        V = len(ground.data.vertices)
        print(f"  {mode:14s} {V:>9,d} vertices: {sec:7.2f} s, {res.rays:>12,d} rays ({res.rays_per_vertex:5.1f} per "
              f"vertex), {res.rays / sec / 1e6:5.2f} M rays/s, {V / sec / 1e3:7.1f} k vertices/s, peak memory "
              f"+{mem.mb:,.0f} MB ({mem.how}); load average {os.getloadavg()[0]:.1f}", flush=True)


def main(argv):
    ap = argparse.ArgumentParser()
    ap.add_argument("--sizes", default="10000,100000,1000000")
    ap.add_argument("--one-core-sizes", default="10000,100000")
    ap.add_argument("--no-interreflected", dest="interreflected", action="store_false")
    ap.add_argument("--child", action="store_true", help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    args.sizes = [int(s) for s in args.sizes.split(",") if s]
    if args.child:
        return child(args)
    cores = sorted(os.sched_getaffinity(0))
    base = [sys.executable, os.path.abspath(__file__), "--child"] + ([] if args.interreflected else
                                                                     ["--no-interreflected"])
    runs = [(f"{len(cores)} cores", [], args.sizes)]
    if args.one_core_sizes:
        runs.append(("1 core (taskset -c 0)", ["taskset", "-c", str(cores[0])],
                     [int(s) for s in args.one_core_sizes.split(",")]))
    for label, prefix, sizes in runs:
        print(f"{label}:", flush=True)
        subprocess.run(prefix + base + ["--sizes", ",".join(map(str, sizes))], check=True)


if __name__ == "__main__":
    main(sys.argv[sys.argv.index("--") + 1:] if "--" in sys.argv else sys.argv[1:])

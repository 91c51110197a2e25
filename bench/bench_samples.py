"""What the junction-safe corner samples cost: the same shadowed bake with vertex samples and with corner samples.

    .venv/bpy-5.0.1/bin/python bench/bench_samples.py [--samples 256] [--repeat 3] [--backend BVH]

Scene: Suzanne with Subdivision level 2 (~7.9k vertices, smooth) on a plane (bench_bake's). Both bakes cast exactly
``samples`` rays per vertex (the corner samples split a vertex's rays over its corners); the corner samples cast
each ray from its own origin, frame and own-face test. Alternated ``--repeat`` times in one run; prints the CPU
seconds of each (process time, BVH backend: single-threaded), rays per CPU second, and the median ratio corner /
vertex (the machine is shared: only the ratio is meaningful).
"""

import argparse
import os
import sys
import time

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, HERE)

import bench_bake  # noqa: E402  (sets up the add-on; its scene)

T, bpy, harness = bench_bake.T, bench_bake.bpy, bench_bake.harness
S = harness.addon_module("bake.transfer.points")


def vertex_samples(arr, every_vertex, obj=None, depsgraph=None, max_nudge=None):
    return S.vertex_samples(arr, every_vertex)


def timed(objects, settings, sampler):
    """(CPU seconds of this process: less sensitive than wall time to other jobs on a shared machine, result)."""
    S.object_samples = sampler
    t0 = time.process_time()
    result = T.bake(bpy.context, objects, settings, write=False)
    return time.process_time() - t0, result


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--samples", type=int, default=256)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--backend", default="BVH")
    args = ap.parse_args(sys.argv[sys.argv.index("--") + 1:] if "--" in sys.argv else sys.argv[1:])
    suz, plane = bench_bake.suzanne_scene()
    settings = T.BakeSettings(order=3, samples=args.samples, mode='SHADOWED', adaptive=False, backend=args.backend)
    corner = S.object_samples
    ratios = []
    for rep in range(args.repeat):
        tv, rv = timed([suz, plane], settings, vertex_samples)
        tc, rc = timed([suz, plane], settings, corner)
        assert rv.rays == rc.rays, (rv.rays, rc.rays)
        ratios.append(tc / tv)
        print(f"run {rep + 1}: vertex samples {tv:.2f} CPU s ({rv.rays / tv / 1e6:.3f} M rays/s), corner samples "
              f"{tc:.2f} CPU s ({rc.rays / tc / 1e6:.3f} M rays/s), {rc.rays:,} rays each: ratio {tc / tv:.3f}")
    S.object_samples = corner
    ratios.sort()
    print(f"corner / vertex samples, {args.backend} backend, {args.samples} rays per vertex (median of "
          f"{len(ratios)}): {ratios[len(ratios) // 2]:.3f} (range {ratios[0]:.3f} .. {ratios[-1]:.3f})")


if __name__ == "__main__":
    main()

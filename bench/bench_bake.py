"""Benchmark of the transfer bake (prints everything in one run).

    .venv/bpy-5.0.1/bin/python bench/bench_bake.py [--samples 256] [--big-vertices 250000] [--repeat 9]

1. Scene: Suzanne with Subdivision level 2 (~7.9k vertices, deform-free modifier -> baked on an applied copy) on a
   plane. Shadowed bake at --samples: wall time, rays/s.
2. The same rays (same seeds, origins, directions) through a bare ``for o, d in zip(O, D): ray_cast(o, d)`` loop over
   pre-built Python lists: the bake's overhead = bake ray phase / bare loop - 1 (target <= 15 %). Measured two ways,
   both printed: (a) interleaved: each step of the bake (one chunk of 65,536 rays: directions, casting, projection;
   the last step also writes the attributes) is followed by the bare loop over the next chunk of the same rays, and
   the two sums of times are compared; neighbours ~0.1 s apart see the same machine load, so this cancels most of
   the noise of a shared machine; (b) whole runs: a full bake, then the bare loop over all its rays, alternated
   --repeat times (median of the per-pair ratios; pairs scatter by +-10 % here).
3. Interreflected bake (2 bounces) of the same scene.
4. Peak Python/numpy memory (tracemalloc) of a shadowed bake of a big grid (--big-vertices, few samples), to show
   the chunked work keeps memory ~ the output, not vertices x samples.
"""

import argparse
import gc
import os
import sys
import time
import tracemalloc

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, os.path.join(os.path.dirname(HERE), "tests"))

import harness  # noqa: E402

harness.ensure_addon()
import bpy  # noqa: E402
import numpy as np  # noqa: E402

T = harness.addon_module("bake.transfer")
M = harness.addon_module("bake.mesh")


def suzanne_scene():
    harness.reset()
    bpy.ops.mesh.primitive_monkey_add(location=(0, 0, 1))
    suz = bpy.context.object
    mod = suz.modifiers.new("sub", 'SUBSURF')
    mod.levels = 2
    bpy.ops.object.modifier_apply(modifier=mod.name)
    bpy.ops.object.shade_smooth()
    bpy.ops.mesh.primitive_plane_add(size=8)
    plane = bpy.context.object
    return suz, plane


def bare_rays(geo, obj_index, settings):
    """The bake's exact rays for one object as bare-loop input: a list per bake chunk of (origins, directions),
    Python lists of 3-lists (built before timing)."""
    arr = geo.objects[obj_index]
    bias = T.scene_bias(geo.diagonal)
    S = settings.samples
    chunk_v = max(1, settings.chunk_rays // S)
    vi_all = np.flatnonzero(arr.valid)
    chunks = []
    for start in range(0, vi_all.size, chunk_v):
        vi = vi_all[start:start + chunk_v]
        shifts, ang = T.object_scrambles(settings.seed, arr.name, start, vi.size)
        F = T.sh.tangent_frames(arr.normals[vi]).astype(np.float32)
        d = np.moveaxis(T.sequence_directions(F, shifts, ang, 0, S), 0, -1)
        o = arr.positions[vi] + bias * arr.normals[vi]
        chunks.append((np.repeat(o, S, axis=0).tolist(), d.reshape(-1, 3).tolist()))
    return chunks


def bare_loop(rc, O, D):
    """``ray_cast`` over the rays (O, D): seconds."""
    t0 = time.perf_counter()
    for o, d in zip(O, D):
        rc(o, d)
    return time.perf_counter() - t0


def interleaved(obj, geo, settings):
    """Bake ``obj`` step by step, running the bare loop over the next chunk of the same rays after each step;
    returns (bake seconds after its first step, bare seconds, rays, result)."""
    rc = geo.bvh().ray_cast
    chunks = bare_rays(geo, geo.index_of(obj.name), settings)
    gc.collect()
    steps = T.bake_steps(bpy.context, [obj], settings)
    next(steps)                                    # scene evaluation and BVH (not part of the ray phase)
    t_bake = t_bare = 0.0
    i = 0
    while True:
        t0 = time.perf_counter()
        try:
            next(steps)
        except StopIteration as stop:
            t_bake += time.perf_counter() - t0
            result = stop.value
            break
        t_bake += time.perf_counter() - t0
        if i < len(chunks):
            t_bare += bare_loop(rc, *chunks[i])
            i += 1
    for O, D in chunks[i:]:
        t_bare += bare_loop(rc, O, D)
    return t_bake, t_bare, sum(len(c[0]) for c in chunks), result


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--samples", type=int, default=256)
    ap.add_argument("--big-vertices", type=int, default=250_000)
    ap.add_argument("--big-samples", type=int, default=4)
    ap.add_argument("--repeat", type=int, default=9, help="bake/bare pairs for the overhead ratio")
    args = ap.parse_args(sys.argv[sys.argv.index("--") + 1:] if "--" in sys.argv else sys.argv[1:])

    suz, plane = suzanne_scene()
    nv = len(suz.data.vertices) + len(plane.data.vertices)
    print(f"scene: Suzanne subsurf 2 ({len(suz.data.vertices)} verts) + plane, samples {args.samples}")
    # Fixed samples: the overhead is measured over exactly the same rays (adaptive sampling is compared below).
    settings = T.BakeSettings(order=3, samples=args.samples, mode='SHADOWED', adaptive=False)

    dg = bpy.context.evaluated_depsgraph_get()
    geo = M.scene_geometry(dg, [suz, plane])
    rc = geo.bvh().ray_cast

    # (a) Interleaved steps.
    ratios = []
    for rep in range(args.repeat):
        t_bake, t_bare, n, result = interleaved(suz, geo, settings)
        assert n == result.rays
        ratios.append(t_bake / t_bare)
        print(f"interleaved run {rep + 1}: bake ray phase {t_bake:.2f} s ({result.rays / t_bake / 1e6:.3f} M rays/s), "
              f"bare loop {t_bare:.2f} s ({n / t_bare / 1e6:.3f} M rays/s): overhead {(t_bake / t_bare - 1) * 100:+.1f} %")
    ratios.sort()
    print(f"bake overhead vs bare loop, interleaved (median of {len(ratios)}): "
          f"{(ratios[len(ratios) // 2] - 1) * 100:+.1f} % (range {(ratios[0] - 1) * 100:+.1f} .. "
          f"{(ratios[-1] - 1) * 100:+.1f} %; target <= 15 %)")

    # (b) Whole runs: the ray phase of a full bake (its first step evaluates the scene and builds the BVH), then the
    # bare loop over all the same rays.
    chunks = bare_rays(geo, 0, settings)
    O = [o for c in chunks for o in c[0]]
    D = [d for c in chunks for d in c[1]]
    del chunks
    ratios = []
    for rep in range(args.repeat):
        gc.collect()
        steps = T.bake_steps(bpy.context, [suz], settings)
        t0 = time.perf_counter()
        next(steps)
        t_setup = time.perf_counter() - t0
        t1 = time.perf_counter()
        result = T.run(steps)
        t_rays = time.perf_counter() - t1
        total = result.seconds
        gc.collect()
        t_bare = bare_loop(rc, O, D)
        assert len(O) == result.rays
        ratios.append(t_rays / t_bare)
        print(f"run {rep + 1}: shadowed bake {total:.2f} s ({t_setup:.2f} s scene+BVH, {t_rays:.2f} s "
              f"rays+projection+write), {result.rays:,} rays, {result.rays / t_rays / 1e6:.3f} M rays/s; "
              f"bare ray_cast loop {t_bare:.2f} s, {len(O) / t_bare / 1e6:.3f} M rays/s; overhead "
              f"{(t_rays / t_bare - 1) * 100:+.1f} %")
    del O, D
    ratios.sort()
    print(f"bake overhead vs bare loop, whole runs (median of {len(ratios)}): "
          f"{(ratios[len(ratios) // 2] - 1) * 100:+.1f} % "
          f"(range {(ratios[0] - 1) * 100:+.1f} .. {(ratios[-1] - 1) * 100:+.1f} %; target <= 15 %)")

    ra = T.bake(bpy.context, [suz], T.BakeSettings(order=3, samples=args.samples, mode='SHADOWED', adaptive=True))
    print(f"adaptive shadowed bake (max {args.samples} rays): {ra.seconds:.2f} s, {ra.rays:,} rays, "
          f"{ra.rays_per_vertex:.0f} rays per vertex on average")
    r2 = T.bake(bpy.context, [suz, plane], T.BakeSettings(order=3, samples=args.samples, mode='INTERREFLECTED',
                                                          bounces=2))
    print(f"interreflected bake (2 bounces, Suzanne + plane as receivers, {nv} verts): {r2.seconds:.2f} s, "
          f"{r2.rays:,} rays")

    # Memory: big grid, chunked.
    harness.reset()
    side = int(round(args.big_vertices ** 0.5))
    bpy.ops.mesh.primitive_grid_add(x_subdivisions=side - 1, y_subdivisions=side - 1, size=10)
    grid = bpy.context.object
    V = len(grid.data.vertices)
    gc.collect()
    tracemalloc.start()
    t0 = time.perf_counter()
    r3 = T.bake(bpy.context, [grid], T.BakeSettings(order=3, samples=args.big_samples, mode='SHADOWED',
                                                    adaptive=False))
    dt = time.perf_counter() - t0
    cur, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    import resource
    rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    out_mb = V * 9 * 4 / 2**20
    naive_mb = V * args.big_samples * 9 * 8 / 2**20
    print(f"big grid {V:,} verts x {args.big_samples} samples: {dt:.1f} s, peak traced memory {peak / 2**20:.0f} MB "
          f"(float64 geometry + result {V * (3 * 8 * 4 + 9 * 12) / 2**20:.0f} MB; output {out_mb:.0f} MB; "
          f"one V x samples x n*n array would be {naive_mb:.0f} MB at these samples, "
          f"{V * 256 * 9 * 8 / 2**20:.0f} MB at 256); process peak RSS {rss:.0f} MB")


if __name__ == "__main__":
    main()

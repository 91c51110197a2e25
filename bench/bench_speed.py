"""Where a whole bake's time goes, and how much of the CPU it keeps busy: ray backends and thread counts compared in
one run (#33).

    .venv/bpy-5.0.1/bin/python bench/bench_speed.py [--scenes scan,room,ground] [--variants gn,embree]
                                                    [--repeats 1] [--profile]
    (or python3.11 tools/dev.py bench bench_speed -- ...; one core: prefix the command with ``taskset -c 0``)

Scenes (as the long benchmarks build them, without their Cycles references):
- ``scan``: bench_scan's Spot scan (35k vertices) on its ground under the sunset HDRI, the automatic shadowed flow a
  new user gets (Auto Order with Split Sun, Auto Samples with Denoise, the automatic mode; world conversion + bake).
- ``room``: bench_room's room, keyed through the day, its Interreflected light-map bake (Target Auto, Auto Order,
  Auto Samples, 4 bounces, Denoise) through the operator.
- ``ground``: bench_bake's 100k-vertex ground under Suzanne, shadowed, order 3, adaptive up to 256 rays.

Variants, each a setting of this one process, run interleaved per scene (``--repeats`` rounds): ``auto`` (the
default), ``gn`` (Geometry Nodes Raycast, the bake's threads as the code has them), ``embree`` (Embree), ``bvh``
(the BVHTree loop), ``gn1`` / ``embree1`` (``bake.transfer.parallel.THREADS = 1``: the bake's own threads off, Blender's
casts keep theirs). The code before #33 (no Embree, no bake.transfer.parallel) runs ``gn`` when this file is copied into its
tree: ``bench/bench_compare.sh`` alternates the two trees' processes. Printed per bake:
wall seconds, CPU seconds of the process (every thread), cores busy (CPU / wall), the load average, and whether the
result equals the first variant's (bit for bit, or the largest difference). ``--profile``: the wall and CPU seconds
per stage (inclusive: the sun rows include their casts).

Measured 2026-12-24 on the 2-core development machine, bpy 5.0.1, ``bench_compare.py`` against main at b6ea410 (the
code before Embree and the chunk threads), each process alone on a machine at load 0.9-1.4 (2 cores) and <= 0.9
(``taskset -c 0``); results bit for bit equal where both cast the same rays (shadowed: identical transfer):

| bake | before, 1 core | now, 1 core | before, 2 cores | now, 2 cores (cores busy) | now / before, 2 cores |
|---|---|---|---|---|---|
| scan, automatic shadowed flow (35,763 vertices) | 6.07 s | 1.87 s | 3.89 s (1.75) | 1.32 s (1.82) | 2.95x faster |
| ground 100k, shadowed | 4.25 s | 2.29 s | 3.21 s (1.50) | 1.52 s (1.75) | 2.11x faster |
| room, interreflected light maps | 19.50 s | 15.38 s | 15.62 s (1.38) | 11.98 s (1.43) | 1.30x faster |

Since then the glossy bounce made the room's bake ~1.3x slower; branch room-speed's work on it (docs/speed.md, "The
room's light-map bake, again"): ``bench_compare.py --old <b6ea410> --old <9b2121a> --old-variants gn,auto --scenes
room --repeats N``, 7 rounds at load 2-6, medians: before 27.80 s (27.4 s CPU), main 31.83 s (33.5 s CPU),
room-speed 28.70 s (26.4 s CPU): 0.97x before, 1.11x main, 21% less CPU than main (2x not met). 2026-12-25, the
light maps' gathers reading a hit's nearest texel (docs/speed.md): ``--old <206b996> --old-variants auto --scenes
room --repeats 4`` at load 1.8-2.5, medians: main 31.67 s (48.7 s CPU), now 23.20 s (37.4 s CPU): 1.37x.

One core's profile (``--profile`` under ``taskset -c 0``) -> the share that runs in the chunk threads and the
bounces' pieces, and what 16 cores would give by Amdahl's law: scan 80% (16 cores: 0.46 s, 4.0x one core), ground
85% (0.46 s, 4.8x), room 78% (4.6 s, 3.2x; its chunks are few per object and a third of the bounces is serial).
"""

import argparse
import os
import sys
import time
from collections import defaultdict
from functools import wraps

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(HERE)
sys.path.insert(0, os.path.join(ROOT, "tests"))
sys.path.insert(0, HERE)

import harness  # noqa: E402

harness.ensure_addon()
import bpy  # noqa: E402
import numpy as np  # noqa: E402

T = harness.addon_module("bake.transfer.engine")
R = harness.addon_module("bake.transfer.raycast")
E = harness.addon_module("bake.transfer.estimate")
B = harness.addon_module("bake.transfer.bounce")
LM = harness.addon_module("bake.transfer.lightmap")
TS = harness.addon_module("bake.store.texel_store")
G = harness.addon_module("bake.transfer.rays_gn")


def _optional(name):
    """A module the code before #33 does not have (this script also times that code: copy it into its tree)."""
    try:
        return harness.addon_module(name)
    except ImportError:
        return None


P = _optional("bake.transfer.parallel")
EM = _optional("bake.transfer.rays_embree")

AUTO_MAKER = R._MAKERS['AUTO']
VARIANTS = {                       # name: (what 'AUTO' casts with, bake.transfer.parallel.THREADS)
    'gn': ('GEOMETRY_NODES', None), 'embree': ('EMBREE', None),
    'gn1': ('GEOMETRY_NODES', 1), 'embree1': ('EMBREE', 1), 'bvh': ('BVH', None), 'auto': ('AUTO', None),
}


class Stages:
    """Wall and CPU seconds per stage, inclusive, by wrapping the bake's functions (generators per step)."""

    def __init__(self):
        self.wall = defaultdict(float)
        self.cpu = defaultdict(float)
        self.undo = []

    def wrap(self, owner, attr, stage):
        fn = getattr(owner, attr, None)
        if fn is None:                  # another tree's code (bench_compare) may not have it
            return
        acc_w, acc_c = self.wall, self.cpu
        import inspect
        if inspect.isgeneratorfunction(fn):
            @wraps(fn)
            def gen(*a, **kw):
                it = fn(*a, **kw)
                value = None
                while True:
                    t0, c0 = time.perf_counter(), time.process_time()
                    try:
                        step = it.send(value) if value is not None else next(it)
                    except StopIteration as stop:
                        acc_w[stage] += time.perf_counter() - t0
                        acc_c[stage] += time.process_time() - c0
                        return stop.value
                    acc_w[stage] += time.perf_counter() - t0
                    acc_c[stage] += time.process_time() - c0
                    value = yield step
            new = gen
        else:
            @wraps(fn)
            def plain(*a, **kw):
                t0, c0 = time.perf_counter(), time.process_time()
                try:
                    return fn(*a, **kw)
                finally:
                    acc_w[stage] += time.perf_counter() - t0
                    acc_c[stage] += time.process_time() - c0
            new = plain
        setattr(owner, attr, new)
        self.undo.append((owner, attr, fn))

    def install(self):
        for cls in (G.GeometryNodesRays, R.BVHBackend) + ((EM.EmbreeRays,) if EM else ()):
            self.wrap(cls, "cast", "ray casting")
        self.wrap(R, "contact_origins", "ray origins (contact range queries)")
        self.wrap(E, "split_directions", "ray directions")
        self.wrap(E, "_add_hits", "SH of the occluded rays")
        self.wrap(E, "_own_face", "own-face test")
        self.wrap(E, "_sun_visibility", "sun visibility (with its casts)")
        self.wrap(E, "_lamp_light", "lamp visibility (with its casts)")
        self.wrap(E, "shadowed", "estimators (all of bounce 0, with casts)")
        self.wrap(B, "gather_entries", "gather entries")
        self.wrap(LM.TexelGather, "__call__", "gather entries")
        self.wrap(B, "bounce_steps", "bounces")
        self.wrap(T, "_denoised", "denoise (bounce 0)")
        self.wrap(T, "_commit", "writing")
        for fn in ("dense_system", "coarse_system", "used_nodes", "_restrict", "_gather_rows",
                   "_gather"):
            self.wrap(B, fn, f"  bounces: {fn}")
        D = harness.addon_module("bake.transfer.denoise")
        for fn in ("filter_gathered", "filter_joint"):
            self.wrap(D, fn, f"  bounces: denoise.{fn}")
        self.wrap(T, "_interreflect", "interreflection (bounces and what they need)")
        self.wrap(T, "_fill_result", "results")
        self.wrap(T, "_shadow_aware_order", "automatic order (shadow-aware)")
        S = harness.addon_module("bake.transfer.sunedges")
        self.wrap(S, "bake", "sun edges (with their casts)")
        self.wrap(E, "sun_only", "  sun edges: estimate.sun_only (casts)")

    def reset(self):
        self.wall.clear()
        self.cpu.clear()

    # Which stages run on every core (bake.transfer.chunked's chunk threads, bake.transfer.parallel's pieces) and up to how many threads
    # (None: any); the rest of a bake is one thread's. Top-level stages only (no overlap).
    PARALLEL = {"estimators (all of bounce 0, with casts)": None, "  sun edges: estimate.sun_only (casts)": None,
                "  bounces: _gather_rows": 8, "  bounces: dense_system": 3}

    def amdahl(self, total_wall, cores=(1, 2, 4, 8, 16)):
        """Predicted wall seconds on ``cores`` from a one-thread profile: the parallel stages divided over the threads
        they can use, the rest as measured."""
        par = {k: self.wall.get(k, 0.0) for k in self.PARALLEL}
        serial = total_wall - sum(par.values())
        out = {}
        for n in cores:
            out[n] = serial + sum(t / min(n, self.PARALLEL[k] or n) for k, t in par.items())
        return serial, sum(par.values()), out

    def report(self, total_wall):
        for stage in sorted(self.wall, key=lambda s: -self.wall[s]):
            w, c = self.wall[stage], self.cpu[stage]
            print(f"      {stage:45s} {w:7.2f} s ({100 * w / total_wall:4.1f}%), {c / max(w, 1e-9):4.2f} cores",
                  flush=True)


def use(variant):
    kind, threads = VARIANTS[variant]
    R._MAKERS['AUTO'] = R._MAKERS[kind] if kind != 'AUTO' else AUTO_MAKER
    if P is not None:
        P.THREADS = threads
    elif threads is not None:
        raise SystemExit("this code has no bake.transfer.parallel")


# --- scenes: build once (returns a bake function: () -> comparable arrays) --------------------------------------

def scan_scene():
    import bench_scan
    objs = bench_scan.scene(argparse.Namespace(level=4, ratio=0.75, hdri="sunset"))

    def bake():
        got, sec, t_world, res, meta = bench_scan.prt_auto(objs, 'AUTO', T.AUTO_SAMPLES, True)
        return [got], f"order {int(meta['order'])}, {res.rays + res.sun_rays:,} rays"
    return f"scan ({sum(len(o.data.vertices) for o in objs):,} vertices)", bake


def room_scene():
    import bench_room
    args = argparse.Namespace(quick=False, denoise=True, texel_density=None)
    _scene, rm = bench_room.setup(args)
    bpy.ops.prt.key_daytime()

    def bake():
        _dt, meta = bench_room.prt_bake(rm, 0)
        out = []
        for o in rm.objects:
            me = o.data
            out.append(np.asarray(TS.read_transfer(me)[0]) if TS.is_baked(me) else
                       np.array([a for a in me.attributes if a.name.startswith("prt")], dtype=object).size)
        return out, f"order {int(meta['order'])}, {int(meta['rays']):,} rays"
    return f"room light maps ({rm.vertex_count:,} vertices)", bake


def ground_scene():
    import bench_bake
    ground = bench_bake.scene(bpy, harness, 100_000)

    def bake():
        res = T.bake(bpy.context, [ground], T.BakeSettings(order=3, samples=256, mode='SHADOWED', bounces=2))
        return [res.objects[0].transfer], f"{res.rays:,} rays"
    return f"ground ({len(ground.data.vertices):,} vertices, shadowed)", bake


SCENES = {"scan": scan_scene, "room": room_scene, "ground": ground_scene}


def same(a, b):
    """'same bits', or the largest absolute difference over every array."""
    worst = 0.0
    for x, y in zip(a, b):
        x, y = np.asarray(x, dtype=np.float64), np.asarray(y, dtype=np.float64)
        if x.shape != y.shape:
            return f"shapes differ {x.shape} {y.shape}"
        if not np.array_equal(x, y):
            worst = max(worst, float(np.max(np.abs(x - y))))
    return "same bits" if worst == 0.0 else f"max |diff| {worst:.2e}"


def main(argv):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--scenes", default="scan,room,ground")
    ap.add_argument("--variants", default="gn,embree")
    ap.add_argument("--repeats", type=int, default=1)
    ap.add_argument("--profile", action="store_true")
    args = ap.parse_args(argv)
    variants = args.variants.split(",")
    stages = Stages()
    if args.profile:
        stages.install()
    import subprocess
    commit = subprocess.run(["git", "-C", ROOT, "log", "-1", "--format=%h"], capture_output=True, text=True).stdout
    print(f"bpy {bpy.app.version_string}, code {commit.strip() or os.path.basename(ROOT)}, "
          f"{len(os.sched_getaffinity(0))} cores (affinity), Embree available: {bool(EM and EM.available())}; load "
          f"average {os.getloadavg()[0]:.2f}", flush=True)
    summary = []
    for name in args.scenes.split(","):
        label, bake = SCENES[name]()
        print(f"{label}:", flush=True)
        first = None
        times = defaultdict(list)
        for r in range(args.repeats):
            for v in variants:
                use(v)
                stages.reset()
                t0, c0 = time.perf_counter(), time.process_time()
                out, what = bake()
                wall, cpu = time.perf_counter() - t0, time.process_time() - c0
                use('auto')
                first = out if first is None else first
                times[v].append((wall, cpu))
                print(f"  {v:8s} {wall:7.2f} s wall, {cpu:7.2f} s CPU, {cpu / wall:4.2f} cores busy; {what}; "
                      f"{same(first, out)}; load average {os.getloadavg()[0]:.2f}", flush=True)
                if args.profile:
                    stages.report(wall)
                    serial, par, pred = stages.amdahl(wall)
                    print(f"      one thread's profile -> serial {serial:.2f} s, parallel {par:.2f} s "
                          f"({100 * par / wall:.0f}%); predicted: " + ", ".join(
                              f"{n} cores {t:.2f} s ({wall / t:.2f}x)" for n, t in pred.items())
                          + " (meaningful for a one-thread variant)", flush=True)
        med = {v: float(np.median([w for w, _c in times[v]])) for v in variants}
        summary.append((label, med))
        print("  median wall: " + ", ".join(f"{v} {med[v]:.2f} s" for v in variants)
              + "".join(f"; {variants[0]} / {v} {med[variants[0]] / med[v]:.2f}x" for v in variants[1:]), flush=True)
    print("summary:")
    for label, med in summary:
        print(f"  {label}: " + ", ".join(f"{v} {s:.2f} s" for v, s in med.items()))


if __name__ == "__main__":
    main(sys.argv[sys.argv.index("--") + 1:] if "--" in sys.argv else sys.argv[1:])

"""Automatic settings against fixed ones, in one run (~2 minutes on 2 cores).

    .venv/bpy-5.0.1/bin/python bench/bench_auto.py

Scenes, each under a bundled HDRI: (a) a sphere on a large ground plane (open sky for most ground vertices), (b) a
sphere alone, (c) two spheres (one occluding the other) with no ground. Reference: a Cycles Diffuse bake, Direct only
(``tests/test_bake_support.cycles_bake``, 128 spp). For every configuration: relative RMS error of the per-vertex
lighting against Cycles, bake time (world conversion + transfer), rays per vertex, storage (prt_t* attributes).

Configurations:
- fixed o3/o5/o7: world and bake at that order, 256 rays per vertex, SHADOWED, no adaptivity, no sun split;
- auto: world_to_sh(auto_order, split_sun), bake_transfer(order=0 (AUTO), adaptive, auto_mode), 2% budget, 256 max.
"""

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

T = harness.addon_module("bake.transfer.engine")
VS = harness.addon_module("bake.store.vertex_store")
L = harness.addon_module("bake.lighting.lighting")
A = harness.addon_module("bake.lighting.auto")


def scene(kind, hdri):
    harness.reset()
    test_auto.hdri_world(bpy, hdri)
    if kind == "sphere+plane":
        return [sup.uv_sphere(radius=0.5, location=(0, 0, 0.5), segments=24, rings=12),
                sup.grid("Ground", size=12.0, cuts=24)]
    if kind == "sphere":
        return [sup.uv_sphere(radius=0.5, segments=24, rings=12)]
    return [sup.uv_sphere("A", radius=0.5, location=(0, 0, 0), segments=24, rings=12),
            sup.uv_sphere("B", radius=0.3, location=(0.9, 0.3, 0.4), segments=16, rings=8)]


def lighting_of(obj):
    Tr, meta = VS.read_transfer(obj.data)
    st, dirs = VS.read_sun_transfer(obj.data)
    fl = np.array([f for _d, f in L.scene_suns(bpy.context.scene)]) if len(dirs) else None
    return VS.vertex_lighting(Tr, meta, L.scene_lighting(bpy.context.scene), st, fl)


def run(objs, auto, order=3):
    sc = bpy.context.scene
    sup.select_only(objs)
    t0 = time.perf_counter()
    if auto:
        A.convert_auto(sc, 2.0, split_sun=True)
        settings = T.BakeSettings(order=0, samples=256, error_budget=2.0, adaptive=True, auto_mode=True)
    else:
        harness.addon_module("bake.lighting.world").convert_and_store(sc, order, force=True)
        settings = T.BakeSettings(order=order, samples=256, adaptive=False)
    res = T.bake(bpy.context, objs, settings)
    seconds = time.perf_counter() - t0
    got = np.concatenate([lighting_of(o) for o in objs])
    meta = VS.read_meta(objs[0].data)
    return got, seconds, res, int(meta["count"]), int(meta["order"]), int(meta.get("suns", 0))


def main():
    rows = []
    for kind, hdri in (("sphere+plane", "sunrise"), ("sphere+plane", "sunset"), ("sphere", "sunrise"),
                       ("two spheres", "forest")):
        objs = scene(kind, hdri)
        t0 = time.perf_counter()
        ref = np.concatenate([sup.cycles_bake(o, samples=128) for o in objs])
        tc = time.perf_counter() - t0
        scale = np.sqrt(np.mean(ref ** 2))
        for label, auto, order in (("fixed o3", False, 3), ("fixed o5", False, 5), ("fixed o7", False, 7),
                                   ("auto", True, 0)):
            got, sec, res, count, n, ns = run(objs, auto, order)
            err = np.sqrt(np.mean((got - ref) ** 2)) / scale
            rows.append((f"{kind} / {hdri}", label, n, ns, err, sec, res.rays + res.sun_rays, res.rays_per_vertex,
                         count, ", ".join(res.no_ray_objects)))
        print(f"  ({kind} / {hdri}: Cycles reference {tc:.1f} s)", flush=True)
    print(f"\n{'scene':24s} {'config':9s} {'order':>5s} {'suns':>4s} {'err vs Cycles':>13s} {'time s':>7s} "
          f"{'rays':>9s} {'rays/vtx':>8s} {'attrs':>5s}  no-ray objects")
    for r in rows:
        print(f"{r[0]:24s} {r[1]:9s} {r[2]:5d} {r[3]:4d} {100 * r[4]:12.2f}% {r[5]:7.2f} {r[6]:9,d} {r[7]:8.1f} "
              f"{r[8]:5d}  {r[9]}")


if __name__ == "__main__":
    main()

"""Denoise for light maps: the error of low-ray light maps against a many-ray light map, plain and denoised, for the
texel filter's parameters (iterations, range scale, 4- or 8-neighbourhood).

    .venv/bpy-5.0.1/bin/python bench/bench_texel_denoise.py [--resolution 64] [--samples 32 128] [--reference 2048]

Scenes (the tests' band-limited world):
- ``shadowed``: the tests' 4-vertex ground (4 x 4 m, UV [0, 1]^2) under a hovering sphere, SHADOWED order 3.
- ``bounced``: the same ground with a bright wall beside it (a light-mapped 0.2 x 3 x 1 m box standing on it, its
  own light map), INTERREFLECTED order 3, 2 bounces: the ground's light is direct plus what the wall and the sphere
  reflect, with a contact shadow at the wall's foot.
- ``cover``: the ground under a 4 x 2 m cover 5 cm above its half x < 0 (tests/test_denoise.py), SHADOWED order 3:
  a sharp shadow edge.

Each line: the relative RMS (over RGB) of the ground's texel lighting against the reference (the same scene at
``--reference`` rays, plain), per variant; ``ratio`` = denoised / plain.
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

import test_bake_support as sup  # noqa: E402
import test_lightmap as tl  # noqa: E402

T = harness.addon_module("bake.transfer.engine")
VS = harness.addon_module("bake.store.vertex_store")
LM = harness.addon_module("bake.transfer.lightmap")
TS = harness.addon_module("bake.store.texel_store")
D = harness.addon_module("bake.transfer.denoise")
LIGHT = harness.addon_module("bake.lighting.lighting")

# (label, TEXEL_ITERATIONS, TEXEL_KAPPA, TEXEL_DIAGONALS); the gathered part's follow the first two
VARIANTS = [("1 pass k0.25 8-nb", 1, 0.25, True), ("1 pass k0.25 4-nb", 1, 0.25, False),
            ("2 passes k0.25 8-nb", 2, 0.25, True), ("3 passes k0.25 8-nb", 3, 0.25, True),
            ("1 pass k0.1 8-nb", 1, 0.1, True), ("2 passes k0.1 8-nb", 2, 0.1, True),
            ("3 passes k0.1 8-nb", 3, 0.1, True), ("2 passes k0.5 8-nb", 2, 0.5, True)]


def scene(kind):
    sc = harness.reset()
    sup.setup_world(sc)
    mat = sup.diffuse_material("Grey")
    ground = tl.plane_with_uv("Ground", size=4.0)
    ground.data.materials.append(mat)
    maps = [ground]
    if kind == "cover":
        def cover(bm, bmesh):
            bmesh.ops.create_cube(bm, size=1.0)
            bmesh.ops.scale(bm, vec=(2.0, 4.0, 0.02), verts=bm.verts)
            bmesh.ops.translate(bm, vec=(-1.0, 0.0, 0.06), verts=bm.verts)
        sup.bmesh_object("Cover", cover, mat=mat)
        bpy.context.view_layer.update()
        return sc, ground, maps
    sup.uv_sphere(location=(0.3, 0.5, 0.9), radius=0.6, mat=mat, segments=32, rings=16)
    if kind == "bounced":
        def build(bm, bmesh):
            bmesh.ops.create_cube(bm, size=1.0)
            bmesh.ops.scale(bm, vec=(0.2, 3.0, 1.0), verts=bm.verts)
            bmesh.ops.translate(bm, vec=(-1.3, 0.0, 0.5), verts=bm.verts)
        wall = sup.bmesh_object("Wall", build, mat=sup.diffuse_material("White", (0.9, 0.9, 0.9)))
        for ob in bpy.context.view_layer.objects:
            ob.select_set(False)
        bpy.context.view_layer.objects.active = wall
        wall.select_set(True)
        bpy.ops.object.mode_set(mode='EDIT')
        bpy.ops.mesh.select_all(action='SELECT')
        bpy.ops.uv.smart_project(island_margin=0.05)
        bpy.ops.object.mode_set(mode='OBJECT')
        maps.append(wall)
    bpy.context.view_layer.update()
    return sc, ground, maps


def ground_map(sc, ground, maps, kind, R, samples, denoise, seed=0):
    s = dict(order=3, samples=samples, mode='INTERREFLECTED' if kind == "bounced" else 'SHADOWED', bounces=2,
             adaptive=False, denoise=denoise, seed=seed)
    T.bake(bpy.context, maps, s, light_maps=LM.LightMaps([m.name for m in maps], R))
    values, meta = TS.read_transfer(ground.data)
    return VS.vertex_lighting(values, meta, LIGHT.scene_lighting(sc))


def run(kind, R, samples, reference):
    sc, ground, maps = scene(kind)
    t0 = time.perf_counter()
    ref = ground_map(sc, ground, maps, kind, R, reference, False, seed=7)
    print(f"{kind}: {R}x{R} texels, reference {reference} rays ({time.perf_counter() - t0:.1f} s)", flush=True)
    saved = (D.TEXEL_ITERATIONS, D.TEXEL_KAPPA, D.TEXEL_DIAGONALS, D.TEXEL_GATHER_ITERATIONS, D.TEXEL_GATHER_KAPPA)
    try:
        for n in samples:
            plain = sup.rel_rms(ground_map(sc, ground, maps, kind, R, n, False), ref)
            cells = []
            for label, its, kappa, diag in VARIANTS:
                D.TEXEL_ITERATIONS, D.TEXEL_KAPPA, D.TEXEL_DIAGONALS = its, kappa, diag
                D.TEXEL_GATHER_ITERATIONS, D.TEXEL_GATHER_KAPPA = its, kappa
                e = sup.rel_rms(ground_map(sc, ground, maps, kind, R, n, True), ref)
                cells.append(f"{label} {100 * e:.2f}% ({e / plain:.2f})")
            print(f"  {n} rays: plain {100 * plain:.2f}% | " + " | ".join(cells), flush=True)
    finally:
        (D.TEXEL_ITERATIONS, D.TEXEL_KAPPA, D.TEXEL_DIAGONALS, D.TEXEL_GATHER_ITERATIONS,
         D.TEXEL_GATHER_KAPPA) = saved


def main(argv):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--resolution", type=int, default=64)
    ap.add_argument("--samples", type=int, nargs="+", default=[32, 128])
    ap.add_argument("--reference", type=int, default=2048)
    ap.add_argument("--scenes", nargs="+", default=["shadowed", "bounced", "cover"])
    args = ap.parse_args(argv)
    for kind in args.scenes:
        run(kind, args.resolution, args.samples, args.reference)


if __name__ == "__main__":
    main(sys.argv[sys.argv.index("--") + 1:] if "--" in sys.argv else sys.argv[1:])

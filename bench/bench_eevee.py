"""Eevee re-renders of every material layout: does a new lighting recompile shaders?

    .venv/bpy-5.0.1/bin/python bench/bench_eevee.py

The scene of ``tests/test_eevee.py`` (30 objects, one per layout Set Up makes: vertex orders 1-8 scalar and RGB,
split suns, emission, glossy, textures, light maps; relit where a bake is past Eevee's attributes), rendered by
Eevee at 240 x 160 with one sample. Timed one after the other in one process: the first render (every shader
compiled), the same again, after an environment rotation (node values, and the relit attributes written again),
after stepping a keyed day (the lighting group's animation), and after new lighting (another HDRI's projection
stored). A re-render close to the second render's time compiled nothing. Also prints each layout's cost as Eevee
sees it (``bake.shading.budget``: samplers, attributes, nodes).
"""

import os
import sys
import time

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(HERE)
sys.path.insert(0, os.path.join(ROOT, "tests"))

import harness          # noqa: E402
import numpy as np      # noqa: E402
import sh               # noqa: E402
import test_eevee as te  # noqa: E402
from test_shading import eevee_engine, render  # noqa: E402


def timed(label, b, scene, rows):
    t0 = time.perf_counter()
    img = render(b, scene, eevee_engine(b), harness.tmp_path("bench_eevee.exr"))
    rows.append((label, time.perf_counter() - t0))
    return img


def main():
    scene, objects, _log = te.build_scene()
    import bpy as b
    budget = harness.addon_module("bake.shading.budget")
    lighting = harness.addon_module("bake.lighting.lighting")
    rows = []
    first = timed("first render (shaders compiled)", b, scene, rows)
    timed("again, nothing changed", b, scene, rows)
    scene.prt.env_rotation[2] = 0.7
    rotated = timed("after Environment Rotation z 0.7", b, scene, rows)
    b.context.scene.frame_set(1)
    b.ops.prt.keyframe_lighting(frame=1)
    scene.prt.strength = 0.5
    b.ops.prt.keyframe_lighting(frame=20)
    scene.frame_set(10)
    timed("after stepping a keyed day to frame 10", b, scene, rows)
    b.ops.prt.clear_lighting_keys()
    coeffs = sh.project_equirect(sh.read_exr(os.path.join(harness.DATA, "hdri", "forest.exr"))[..., :3], 8)
    lighting.store(scene, coeffs, "forest.exr", "forest", suns=lighting.raw_suns(scene))
    timed("after new lighting (forest)", b, scene, rows)
    print(f"bpy {b.app.version_string}: {len(objects)} layouts, Eevee {len(first[0])}x{len(first)} px")
    for label, secs in rows:
        print(f"  {label:45s} {secs:6.2f} s")
    print(f"  rotation changed the picture by {float(np.abs(rotated - first).mean()):.3f} (mean |difference|)")
    print("layout costs (samplers, attributes, nodes):")
    for o in objects:
        c = budget.material_cost(o.material_slots[0].material)
        print(f"  {o.name:14s} {c.samplers:2d} {c.attributes:3d} {c.nodes:5d}")


if __name__ == "__main__":
    main()

"""World lighting and relighting speed: rotation updates, HDRI switches, an 8K HDRI. Prints a markdown table.

    python bench/bench_world.py          (run with a Python that has bpy; tools/dev.py bench world)

Targets: environment rotation -> updated node values <= 5 ms at order 9 (interactive dragging) and <= 50 ms
(the slowest acceptable); a new 1K HDRI -> updated node values <= 150 ms; an 8K HDRI stays fast and within memory.
"""

import math
import os
import resource
import statistics
import sys
import time

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, os.path.join(ROOT, "tests"))
sys.path.insert(0, ROOT)

import harness  # noqa: E402

import numpy as np  # noqa: E402

import sh  # noqa: E402


def median_ms(fn, n=21):
    ts = []
    for _ in range(n):
        t0 = time.perf_counter()
        fn()
        ts.append((time.perf_counter() - t0) * 1e3)
    return statistics.median(ts)


def rss_mb():
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def main():
    harness.ensure_addon()
    import bpy
    lighting = harness.addon_module("bake.lighting.lighting")
    nodes = harness.addon_module("bake.lighting.nodes")
    world = harness.addon_module("bake.lighting.world")
    scene = harness.reset()
    hdri = os.path.join(harness.DATA, "hdri")
    rows = []
    bpy.ops.prt.load_hdri(filepath=os.path.join(hdri, "sunrise.exr"), order=9)

    # 1. Environment rotation at order 9: the property update re-rotates and pushes 81 x 3 node values.
    angles = iter(np.linspace(0, 2 * math.pi, 10_000))

    def rotate():
        scene.prt.env_rotation = (0.1, 0.2, next(angles))
    t_rot = median_ms(rotate, 51)
    R = np.array(scene.prt.env_rotation.to_matrix())
    t_d = median_ms(lambda: sh.rotation(R, 9), 51)
    coeffs = lighting.scene_lighting(scene)
    group = bpy.data.node_groups[nodes.GROUP_NAME]
    t_push = median_ms(lambda: nodes.set_lighting_values(group, coeffs), 51)
    rows += [("env rotation -> node values, order 9 (property update)", t_rot, "<= 5 (dragging), <= 50"),
             ("  of which sh.rotation(R, 9)", t_d, ""),
             ("  of which pushing 81x3 values into the group", t_push, "")]

    # 2. A new 1K HDRI: load the file, set up a world, project to order 9, push.
    names = ["city", "courtyard", "forest", "interior", "night", "studio", "sunset", "sunrise"]
    ts = []
    for name in names:
        for img in list(bpy.data.images):
            bpy.data.images.remove(img)   # a really new file each time: no cached pixels
        t0 = time.perf_counter()
        bpy.ops.prt.load_hdri(filepath=os.path.join(hdri, f"{name}.exr"), order=9)
        ts.append((time.perf_counter() - t0) * 1e3)
    rows.append(("new 1K HDRI (load_hdri: read EXR, new world, order 9, push)", statistics.median(ts), "<= 150"))

    # 3. Re-convert an already loaded 1K image (e.g. after editing the world).
    t_conv = median_ms(lambda: world.convert_and_store(scene, 9, force=True), 11)
    rows.append(("world_to_sh on a loaded 1K image, order 9 (forced)", t_conv, ""))
    t_hash = median_ms(lambda: world.convert_and_store(scene, 9), 11)
    rows.append(("world_to_sh on an unchanged world (hash hit)", t_hash, ""))

    # 4. An 8K HDRI (8192 x 4096, float RGBA: 512 MB in Blender).
    rss0 = rss_mb()
    img = bpy.data.images.new("8k", 8192, 4096, float_buffer=True, alpha=True)
    px = np.random.default_rng(0).random(8192 * 4096 * 4, dtype=np.float32)
    img.pixels.foreach_set(px)
    del px
    scene.world.node_tree.nodes["Environment Texture"].image = img
    rss1 = rss_mb()
    t0 = time.perf_counter()
    conv = world.convert_and_store(scene, 9, force=True)
    t8k = (time.perf_counter() - t0) * 1e3
    rss2 = rss_mb()
    assert np.all(np.isfinite(conv.coeffs))
    rows.append(("8K HDRI (8192x4096) to order 9", t8k,
                 f"peak RSS +{rss2 - rss1:.0f} MB over the image itself ({rss1 - rss0:.0f} MB)"))

    print(f"\nPRT Bake world/relighting benchmark, Blender {bpy.app.version_string}, {os.cpu_count()} cores\n")
    print("| operation | ms (median) | target / note |\n|---|---|---|")
    for label, ms, note in rows:
        print(f"| {label} | {ms:.2f} | {note} |")


if __name__ == "__main__":
    main()
    sys.stdout.flush()
    os._exit(0)

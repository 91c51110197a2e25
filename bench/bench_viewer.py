"""The glTF viewer's speed on the demo's room: load time and relighting frame time in headless Chromium.

    .venv/bpy-5.0.1/bin/python bench/bench_viewer.py [--quick] [--glb FILE]

Builds and bakes the demo's room as ``tools/dev.py demo`` does (``tools/demo.py``: a day of Sky keys, Auto Order,
Split Sun, Target Auto: light maps and a vertex-baked ball; ``--quick``: its smoke settings), Set Up, exports it
with the add-on's glTF export, then opens the viewer (viewer/, docs/viewer.md) in headless Chromium (software
WebGL: SwiftShader) and prints:

- the load time: in the page, from the navigation's start to the first frame on screen (the bundle, the .glb, its
  decoding, the shaders and the light maps' first relighting), median of 3 loads;
- the frame time while relighting: the environment rotation moved every frame, relit (the vertex lighting on the
  CPU, the light maps' texels on the GPU) and drawn, the GPU waited for (a pixel read back), median of 120 frames,
  at 640x360 and 1280x720; the same stepping the time-of-day keys.

Targets (issue #36): a load under 2 s, relighting at 60 frames per second (16.7 ms). Exit status 1 when one is
missed. ``--glb FILE`` measures an existing file instead of baking.
"""

import argparse
import os
import statistics
import sys
import time

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(HERE)
sys.path.insert(0, os.path.join(ROOT, "tests"))
sys.path.insert(0, os.path.join(ROOT, "tools"))
sys.path.insert(0, HERE)

import webviewer  # noqa: E402

LOAD_TARGET, FRAME_TARGET = 2.0, 1000.0 / 60.0


def bake_room(path, quick):
    import harness
    import demo
    harness.ensure_addon()
    import bpy
    scene = harness.reset(automatic=True)
    args = demo.parse_args(["--quick"] if quick else [])
    t = demo.Timer()
    demo.build_and_bake(bpy, scene, args, t)
    with t("set up PRT shading"):
        bpy.ops.prt.setup_shading()
    scene.frame_set(demo.room.DAY[2][1])
    scene.render.resolution_x, scene.render.resolution_y = 640, 360
    with t("export the .glb"):
        assert bpy.ops.export_scene.gltf(filepath=path, export_format='GLB', export_cameras=True) == {'FINISHED'}
    return path


def main(argv):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--glb", help="an existing .glb (skip the bake)")
    ap.add_argument("--frames", type=int, default=120)
    args = ap.parse_args(argv)
    _bundle, browser, why = webviewer.ready()
    if why:
        print(f"bench_viewer: skipped: {why}")
        return 0
    glb = args.glb
    if not glb:
        import tempfile
        glb = bake_room(os.path.join(tempfile.mkdtemp(prefix="prt_bench_viewer_"), "room.glb"), args.quick)
    print(f"\n{os.path.basename(glb)}: {os.path.getsize(glb) / 2 ** 20:.2f} MB")
    server, base = webviewer.serve([glb])
    rows, ok = [], True
    try:
        loads = []
        for _ in range(3):
            out = webviewer.drive(webviewer.page_url(base, glb) + "&w=640&h=360&bare", [{"op": "info"}], browser)
            loads.append(out["ready"])
        info = out["results"][0]
        objects = info["objects"]
        kinds = {}
        for o in objects:
            kinds[o["kind"]] = kinds.get(o["kind"], 0) + 1
        print(f"objects: {', '.join(f'{v} {k}' for k, v in kinds.items())}; lighting order {info.get('order')}, "
              f"{info.get('suns')} split suns, {info.get('keys')} keys")
        load = statistics.median(loads)
        rows.append(("load (navigation to first frame), median of 3", f"{load:.2f} s", load < LOAD_TARGET))
        for w, h in ((640, 360), (1280, 720)):
            t0 = time.perf_counter()
            out = webviewer.drive(webviewer.page_url(base, glb) + f"&w={w}&h={h}&bare",
                                  [{"op": "benchmark", "frames": args.frames},
                                   {"op": "benchmark", "frames": args.frames, "daytime": True}], browser)
            rot, day = out["results"]
            rows.append((f"relight + draw, rotation moving, {w}x{h}, median of {args.frames}",
                         f"{rot['median']:.2f} ms (mean {rot['mean']:.2f})", rot["median"] <= FRAME_TARGET))
            rows.append((f"relight + draw, time of day moving, {w}x{h}, median of {args.frames}",
                         f"{day['median']:.2f} ms (mean {day['mean']:.2f})", day["median"] <= FRAME_TARGET))
            del t0
    finally:
        server.shutdown()
    print("\n| what | measured | target met |\n|---|---|---|")
    for label, value, met in rows:
        ok &= met
        print(f"| {label} | {value} | {'yes' if met else 'NO'} |")
    print(f"\ntargets: load < {LOAD_TARGET:.0f} s, frame <= {FRAME_TARGET:.1f} ms (60 fps); software WebGL "
          "(SwiftShader), 2 cores")
    return 0 if ok else 1


if __name__ == "__main__":
    code = main(sys.argv[1:])
    sys.stdout.flush()
    os._exit(code)

"""The glTF viewer's speed on the demo's room: load time and relighting frame time in headless Chromium.

    .venv/bpy-5.0.1/bin/python bench/bench_viewer.py [--quick] [--glossy] [--glb FILE]

Builds and bakes the demo's room with the demo's bake settings (``bake_room``: Auto Order, Split Sun, Target Auto:
light maps and a vertex-baked ball; ``--quick``: the room's quick build), Set Up (diffuse; ``--glossy``: with the
glossy layer, which the export and the viewer then carry), exports it with the add-on's glTF export, then opens the viewer (viewer/, docs/viewer.md) in headless Chromium (software
WebGL: SwiftShader) and prints:

- the load time: in the page, from the navigation's start to the first frame on screen (the bundle, the .glb, its
  decoding, the shaders and the light maps' first relighting), median of 3 loads;
- the frame time while relighting: the environment rotation moved every frame, relit (the vertex lighting on the
  CPU, the light maps' texels on the GPU) and drawn, the GPU waited for (a pixel read back), median of 120 frames,
  at 640x360 with and without MSAA and at 1280x720; the same stepping the time-of-day keys; the draw alone.

Targets (issue #36): a load under 2 s, relighting at 60 frames per second (16.7 ms); each row says whether it
meets them. Asserted loosely (the machine is shared: numbers move 2x between runs): exit status 1 when the load
takes 4 s or more, or a relit frame at 640x360 without MSAA 33 ms or more (not with ``--glossy``: software WebGL
draws the glossy layer at about 10-15 frames per second here, docs/viewer.md). ``--glb FILE`` measures an existing file instead
of baking.

With ``--glossy`` the speed rows are measured for three ways of drawing the same file, alternated in rounds
(``--rounds``) so that all see the same load of the machine: the glossy layer off (``glossy=0``), its lobes exact
(``glossy=exact``: the SH of each lobe per pixel, the viewer's only path before the lobe tables) and the default (the
lobe tables, viewer/src/glossy.js); ``--before DIR`` adds an older build of viewer/ (a folder with index.html and
dist/viewer.js, e.g. ``git archive <commit> viewer``, built). Also: the frame time when every lobe table is rebuilt
every frame (what a change of the lighting other than the rotation or the time between two keys costs), and the
tables against the exact path on the page (mean |difference| / mean, the largest difference in 8-bit levels).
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


def bake_room(path, quick, glossy=False):
    """The demo's room (``bench/room.py``) baked as the demo bakes it (the panel's defaults: Auto Order, Split Sun,
    Target Auto, Interreflected, adaptive), lit by the city HDRI with its sun split out, two daytime keys (the
    sunrise's SH at frame 25), Set Up, exported: the .glb's path."""
    import harness
    import numpy as np
    import room
    import sh
    harness.ensure_addon()
    import bpy
    scene = harness.reset(automatic=True)
    t0 = time.perf_counter()
    rm = room.build(quick)
    room.add_camera(scene)
    scene.render.engine = 'CYCLES'              # the automatic order fits what Cycles shades (order 8)
    scene.prt.env_rotation.z = np.radians(125)  # the city's sun through the window
    assert bpy.ops.prt.load_hdri(filepath=os.path.join(ROOT, "tests", "data", "hdri", "city.exr")) == {'FINISHED'}
    for o in scene.objects:
        o.select_set(o in rm.objects)
    bpy.context.view_layer.objects.active = rm.floor
    # glTF carries no procedural base color: the floor's checker is replaced by its first color, so that the
    # viewer and Eevee shade the same albedo. Set Up diffuse unless ``glossy``.
    floor = bpy.data.materials["Floor tiles"]
    for link in list(floor.node_tree.nodes["Principled BSDF"].inputs["Base Color"].links):
        floor.node_tree.links.remove(link)
    assert bpy.ops.prt.bake_transfer(mode='INTERREFLECTED', adaptive=True) == {'FINISHED'}
    assert bpy.ops.prt.setup_shading(glossy=glossy) == {'FINISHED'}
    # Eevee before the keys (keyed values override the rotation in Blender), then between them.
    renders = eevee_renders(bpy, scene, [(1, 0.0), (1, 90.0)])
    lighting = harness.addon_module("bake.lighting.lighting")
    daytime = harness.addon_module("bake.lighting.daytime")
    n = lighting.lighting_order(scene)
    fluxes = np.array([f for _d, f in lighting.scene_suns(scene)]).reshape(-1, 3)
    daytime.keyframe(1, lighting.scene_lighting(scene), sun_fluxes=fluxes)
    daytime.keyframe(25, sh.project_equirect(sh.read_exr(os.path.join(ROOT, "tests", "data", "hdri", "sunrise.exr"))
                                             [..., :3], n), sun_fluxes=fluxes / 3)
    renders.update(eevee_renders(bpy, scene, [(13, 0.0)]))
    scene.frame_set(1)
    r = scene.render
    r.resolution_x, r.resolution_y, r.resolution_percentage = 640, 360, 100
    assert bpy.ops.export_scene.gltf(filepath=path, export_format='GLB', export_cameras=True) == {'FINISHED'}
    texel_store = harness.addon_module("bake.store.texel_store")
    mapped = [o.name for o in rm.objects if texel_store.is_baked(o.data)]
    print(f"\nthe room: {rm.vertex_count} vertices, order {n}, {len(fluxes)} split suns, light maps: "
          f"{', '.join(mapped)}; baked, set up, rendered and exported in {time.perf_counter() - t0:.1f} s")
    return path, renders


COMPARE = ((1, 0.0), (13, 0.0), (1, 90.0))     # (frame, the viewer's extra rotation in degrees) against Eevee
COMPARE_SIZE = (320, 180)


def eevee_renders(bpy, scene, views):
    """Eevee's renders of the PRT materials at ``views`` [(frame, degrees added to the Environment Rotation Z)]
    (Standard view, 8 samples): {(frame, rotation): RGBA}."""
    import harness
    import numpy as np
    import sh
    from test_shading import eevee_engine
    r = scene.render
    r.resolution_x, r.resolution_y, r.resolution_percentage = *COMPARE_SIZE, 100
    r.image_settings.file_format, r.image_settings.color_depth = 'OPEN_EXR', '32'
    r.film_transparent = True
    scene.view_settings.view_transform = 'Standard'
    scene.eevee.taa_render_samples = 8
    r.engine = eevee_engine(bpy)
    out = {}
    z0 = scene.prt.env_rotation.z
    for frame, rot in views:
        scene.frame_set(frame)
        scene.prt.env_rotation.z = z0 + np.radians(rot)
        r.filepath = harness.tmp_path(f"bench_viewer_{frame}_{rot:g}.exr")
        bpy.ops.render.render(write_still=True)
        out[(frame, rot)] = sh.read_exr(r.filepath)
    scene.prt.env_rotation.z = z0
    return out


def main(argv):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--glb", help="an existing .glb (skip the bake)")
    ap.add_argument("--glossy", action="store_true", help="Set Up with the glossy layer (exported, shaded by the page)")
    ap.add_argument("--frames", type=int, default=120)
    ap.add_argument("--rounds", type=int, default=2, help="with --glossy: rounds of the alternated variants")
    ap.add_argument("--before", help="with --glossy: an older build of viewer/ to measure too")
    args = ap.parse_args(argv)
    _bundle, browser, why = webviewer.ready()
    if why:
        print(f"bench_viewer: skipped: {why}")
        return 0
    glb, renders = args.glb, None
    if not glb:
        import tempfile
        glb, renders = bake_room(os.path.join(tempfile.mkdtemp(prefix="prt_bench_viewer_"), "room.glb"), args.quick,
                                 args.glossy)
    print(f"\n{os.path.basename(glb)}: {os.path.getsize(glb) / 2 ** 20:.2f} MB")
    server, base = webviewer.serve([glb])
    rows, loose = [], []
    try:
        loads, settles = [], []
        for _ in range(3):
            out = webviewer.drive(webviewer.page_url(base, glb) + "&w=640&h=360&bare", [{"op": "info"}], browser,
                                  settle=True)
            loads.append(out["ready"])
            settles.append(out["settled"])
        info = out["results"][0]
        objects = info["objects"]
        kinds = {}
        for o in objects:
            kinds[o["kind"]] = kinds.get(o["kind"], 0) + 1
        print(f"objects: {', '.join(f'{v} {k}' for k, v in kinds.items())}; lighting order {info.get('order')}, "
              f"{info.get('suns')} split suns, {info.get('keys')} keys")
        if renders:
            import numpy as np
            import test_viewer
            w, h = COMPARE_SIZE
            steps = []
            for k, (frame, rot) in enumerate(COMPARE):
                steps += [{"op": "rotation", "deg": rot}, {"op": "frame", "frame": frame},
                          {"op": "pixels", "out": os.path.join(os.path.dirname(glb), f"page{k}.rgba")}]
            webviewer.drive(webviewer.page_url(base, glb) + f"&w={w}&h={h}&bare", steps, browser)
            for k, (frame, rot) in enumerate(COMPARE):
                page = np.fromfile(os.path.join(os.path.dirname(glb), f"page{k}.rgba"), np.uint8).reshape(h, w, 4)
                err, n = test_viewer.page_error(page, renders[(frame, rot)])
                rows.append((f"the page against Eevee (the same PRT materials), frame {frame}"
                             f"{f', rotated {rot:g} degrees' if rot else ''}, {w}x{h}: mean |error| / mean",
                             f"{100 * err:.2f}% ({n} pixels)", err < 0.03))
        if args.glossy:
            rows += glossy_rows(glb, base, browser, args)
            return finish(rows, loose, args)
        load = statistics.median(loads)
        rows.append(("load (navigation to first frame), median of 3", f"{load:.2f} s", load < LOAD_TARGET))
        loose.append(load < 2 * LOAD_TARGET)
        rows.append(("then the rotation's programs and harmonics prepared (in the background), median of 3",
                     f"{statistics.median(settles):.2f} s", True))
        for w, h, aa in ((640, 360, True), (640, 360, False), (1280, 720, True)):
            out = webviewer.drive(webviewer.page_url(base, glb) + f"&w={w}&h={h}&bare" + ("" if aa else "&aa=0"),
                                  [{"op": "benchmark", "frames": args.frames},
                                   {"op": "benchmark", "frames": args.frames, "daytime": True},
                                   {"op": "benchmark", "frames": args.frames, "drawOnly": True}], browser,
                                  settle=True)
            rot, day, draw = out["results"]
            what = f"{w}x{h}{', MSAA' if aa else ', no MSAA'}, median of {args.frames}"
            rows.append((f"relight + draw, rotation moving, {what}",
                         f"{rot['median']:.2f} ms (mean {rot['mean']:.2f})", rot["median"] <= FRAME_TARGET))
            rows.append((f"relight + draw, time of day moving, {what}",
                         f"{day['median']:.2f} ms (mean {day['mean']:.2f})", day["median"] <= FRAME_TARGET))
            rows.append((f"draw only, {what}", f"{draw['median']:.2f} ms", draw["median"] <= FRAME_TARGET))
            if (w, h, aa) == (640, 360, False):
                loose += [rot["median"] < 2 * FRAME_TARGET, day["median"] < 2 * FRAME_TARGET]
    finally:
        server.shutdown()
    return finish(rows, loose, args)


def finish(rows, loose, args):
    print("\n| what | measured | target met |\n|---|---|---|")
    for label, value, met in rows:
        print(f"| {label} | {value} | {'yes' if met else 'NO'} |")
    print(f"\ntargets: load < {LOAD_TARGET:.0f} s, frame <= {FRAME_TARGET:.1f} ms (60 fps); software WebGL "
          "(SwiftShader), 2 cores")
    ok = all(loose) or args.glossy      # the glossy layer's times are measured, not asserted (docs/viewer.md)
    print(f"loose check (load < {2 * LOAD_TARGET:.0f} s, 640x360 without MSAA < {2 * FRAME_TARGET:.1f} ms): "
          f"{'passed' if all(loose) else 'FAILED'}" + (" (not asserted with --glossy)" if args.glossy else ""))
    return 0 if ok else 1


def glossy_rows(glb, base, browser, args):
    """The glossy file's speed rows: glossy off / exact / tables (/ ``--before``), alternated; and the tables'
    error against the exact path."""
    import numpy as np
    rows = []
    w, h = 640, 360
    steps = []
    for k, (frame, rot) in enumerate(COMPARE):
        for exact in (False, True):
            steps += [{"op": "glossyExact", "on": exact}, {"op": "rotation", "deg": rot}, {"op": "frame", "frame": frame},
                      {"op": "pixels", "out": os.path.join(os.path.dirname(glb), f"tables{k}_{int(exact)}.rgba")}]
    webviewer.drive(webviewer.page_url(base, glb) + f"&w={w}&h={h}&bare", steps, browser)
    for k, (frame, rot) in enumerate(COMPARE):
        a, b = (np.fromfile(os.path.join(os.path.dirname(glb), f"tables{k}_{e}.rgba"), np.uint8).reshape(h, w, 4)
                [..., :3].astype(float) for e in (0, 1))
        cover = b.sum(axis=-1) > 0
        d = np.abs(a - b)[cover]
        rows.append((f"the lobe tables against the exact per-pixel SH, frame {frame}"
                     f"{f', rotated {rot:g} degrees' if rot else ''}, {w}x{h}: mean |difference| / mean, largest",
                     f"{100 * d.mean() / b[cover].mean():.3f}%, {d.max():.0f} levels", True))
    variants = [("glossy off (glossy=0)", "&glossy=0", base), ("glossy exact (glossy=exact, the former path)",
                "&glossy=exact", base), ("glossy from the lobe tables (the default)", "", base)]
    servers = []
    if args.before:
        server, before = webviewer.serve([glb], directory=os.path.abspath(args.before))
        servers.append(server)
        variants.append((f"an older viewer build ({args.before})", "", before))
    times, loads = {}, {}
    try:
        for _round in range(args.rounds):
            for name, query, url_base in variants:
                for aa in (False, True):
                    bench = [{"op": "benchmark", "frames": args.frames},
                             {"op": "benchmark", "frames": args.frames, "daytime": True},
                             {"op": "benchmark", "frames": args.frames, "drawOnly": True}]
                    if query == "" and url_base is base:
                        bench.append({"op": "benchmark", "frames": args.frames, "rebuild": True})
                    out = webviewer.drive(webviewer.page_url(url_base, glb) + f"&w={w}&h={h}&bare{query}" +
                                          ("" if aa else "&aa=0"), bench, browser, settle=True)
                    loads.setdefault(name, []).append(out["ready"])
                    for kind, r in zip(("rotation", "time of day", "draw only", "tables rebuilt"), out["results"]):
                        times.setdefault((name, aa, kind), []).extend(r["times"])
    finally:
        for server in servers:
            server.shutdown()
    for name, _q, _b in variants:
        rows.append((f"{name}: load (navigation to first frame), median of {len(loads[name])}",
                     f"{statistics.median(loads[name]):.2f} s", statistics.median(loads[name]) < LOAD_TARGET))
        for aa in (False, True):
            got = {kind: statistics.median(times[(name, aa, kind)]) for kind in
                   ("rotation", "time of day", "draw only", "tables rebuilt") if (name, aa, kind) in times}
            what = f"{w}x{h}{', MSAA' if aa else ', no MSAA'}"
            rows.append((f"{name}: {what}, rotation / time of day / draw only"
                         + (" / every table rebuilt each frame" if "tables rebuilt" in got else "")
                         + f" (median of {args.rounds} x {args.frames} frames)",
                         " / ".join(f"{v:.1f}" for v in got.values()) + " ms",
                         max(got["rotation"], got["time of day"]) <= FRAME_TARGET))
    return rows


if __name__ == "__main__":
    code = main(sys.argv[1:])
    sys.stdout.flush()
    os._exit(code)

"""The glTF export of the demo's room (docs/gltf.md "Errors and sizes"): built and baked as ``tools/demo.py`` does (the
panel's defaults: Auto Order, Split Sun, Target Auto at 20 texels per metre, Interreflected), Set Up, exported with
Blender's exporter to a .glb; prints the file's size by part and the export's error: the documented shading computed
from the file (``tests/test_gltf.py``'s reader and formulas) against the add-on's own shading of the stored values
(``vertex_store.vertex_lighting``, what Apply Lighting computes, clamped at 0 as the PRT material does), per object, at every daytime key.

    python bench/bench_gltf.py [--output DIR] [--quick]
"""

import argparse
import os
import sys
import time

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
for p in (os.path.join(ROOT, "tests"), os.path.join(ROOT, "tools"), os.path.join(ROOT, "bench")):
    sys.path.insert(0, p)

import numpy as np  # noqa: E402

import harness  # noqa: E402
import demo  # noqa: E402  (tools/demo.py: the room, its day and its bake)
import test_gltf as T  # noqa: E402  (the independent .glb reader and the documented formulas)


def main(argv):
    ap = argparse.ArgumentParser()
    ap.add_argument("--output", default=os.path.join(os.getcwd(), "prt_demo"))
    ap.add_argument("--quick", action="store_true")
    args = ap.parse_args(argv)
    os.makedirs(args.output, exist_ok=True)
    harness.ensure_addon()
    import addon_utils
    import bpy
    addon_utils.enable("io_scene_gltf2", default_set=True)
    scene = harness.reset(automatic=True)
    dargs = demo.parse_args(["--quick"] if args.quick else [])
    t = demo.Timer()
    mapped, _meta = demo.build_and_bake(bpy, scene, dargs, t)
    with t("set up PRT shading"):
        bpy.ops.prt.setup_shading()
    path = os.path.join(args.output, "prt_demo.glb")
    t0 = time.perf_counter()
    bpy.ops.export_scene.gltf(filepath=path, export_format='GLB')
    dt = time.perf_counter() - t0
    js, binary = T.read_glb(path)
    root = js["extensions"][T.NAME]
    vertex_store = harness.addon_module("bake.store.vertex_store")
    texel_store = harness.addon_module("bake.store.texel_store")
    relight = harness.addon_module("bake.shading.relight")
    fmt = harness.addon_module("bake.export.format")

    # Sizes by part.
    views = js["bufferViews"]
    image_views = {img["bufferView"] for img in js.get("images", [])}
    transfer_views = set()
    for m in js["meshes"]:
        for p in m["primitives"]:
            for k, i in p["attributes"].items():
                if k.startswith("_PRT"):
                    transfer_views.add(js["accessors"][i]["bufferView"])
    size = os.path.getsize(path)
    img = sum(views[i]["byteLength"] for i in image_views)
    tra = sum(views[i]["byteLength"] for i in transfer_views)
    print(f"\n{path}: {size / 2 ** 20:.2f} MB in {dt:.1f} s: images {img / 2 ** 20:.2f} MB (light maps and the IBL "
          f"faces), vertex transfer {tra / 2 ** 20:.3f} MB, the rest (geometry, JSON) {(size - img - tra) / 2 ** 20:.2f} MB")

    # Errors per object and key: the file's documented shading against the add-on's shading of the stored values.
    keys = root.get("daytime", {}).get("keys") or [dict(frame=root["frame"], lighting=root["lighting"],
                                                        sunFlux=[s["flux"] for s in root["suns"]])]
    print("\n| object | target | key | max abs / max | rel RMS |\n|---|---|---|---|---|")
    cache = {}
    worst = 0.0
    for ob in scene.objects:
        if ob.type != 'MESH' or ob.name not in [n.get("name") for n in js["nodes"]]:
            continue
        prims = T.VertexExportTest.primitives_of(_Asserts(), js, ob.name)
        ext = (prims[0].get("extensions") or {}).get(T.NAME)
        if ext is None:
            continue
        texels = ext["target"] == "TEXELS"
        store = texel_store if texels else vertex_store
        Tr, meta = store.read_transfer(ob.data)
        sun_t, _dirs = store.read_sun_transfer(ob.data)
        emitted = None if texels else vertex_store.read_emission(ob.data)
        if texels:
            R = ext["resolution"]
            i, j = np.meshgrid(np.arange(R), np.arange(R))
            uv = np.stack([(i.ravel() + 0.5) / R, (j.ravel() + 0.5) / R], 1)
            t = np.concatenate([T.doc_lookup(T.decode_tile(js, binary, tile, cache), tile["x"], tile["y"], R, uv)
                                for tile in ext["tiles"]], 1)
            index = np.arange(R * R)
        else:
            t, index = [], []
            for p in prims:
                t.append(T.VertexExportTest.decoded(_Asserts(), js, binary, p, ext))
                index.append(T.VertexExportTest.vertex_map(_Asserts(), js, binary, p, ob))
            t, index = np.concatenate(t), np.concatenate(index)
        for key in keys:
            r = dict(root, lighting=key["lighting"],
                     suns=[dict(s, flux=f) for s, f in zip(root["suns"], key["sunFlux"])])
            got = T.doc_shading(t, ext, r)
            fluxes = np.array([r["suns"][c["sun"]]["flux"] if "sun" in c else c["flux"] for c in ext["columns"]])
            # The material's clamp of the SH ringing (Apply Lighting writes it unclamped), after the emission.
            ref = vertex_store.vertex_lighting(Tr, meta, np.reshape(key["lighting"], (-1, 3)), sun_t,
                                               fluxes if len(fluxes) else None, None)[index]
            ref = np.maximum(ref, 0.0) + (0.0 if emitted is None else emitted[index])
            peak = float(np.abs(ref).max()) or 1.0
            e_max = float(np.abs(got - ref).max()) / peak
            e_rms = float(np.sqrt(np.mean((got - ref) ** 2)) / max(np.sqrt(np.mean(ref ** 2)), 1e-12))
            worst = max(worst, e_rms)
            print(f"| {ob.name} | {ext['target']} | {key['frame']:g} | {100 * e_max:.4f}% | {100 * e_rms:.5f}% |")
    print(f"\nworst relative RMS {100 * worst:.5f}%; order {root['order']}, {len(root['suns'])} split suns, "
          f"{len(keys)} keys; light maps: {', '.join(mapped)}; the .glb {size / 2 ** 20:.2f} MB "
          f"(MAX_ORDER {fmt.MAX_ORDER})")


class _Asserts:
    """Stands in for the test case whose helpers this reuses."""
    def assertLess(self, a, b):
        assert a < b, (a, b)

    def assertEqual(self, a, b):
        assert a == b, (a, b)


if __name__ == "__main__":
    main(sys.argv[sys.argv.index("--") + 1:] if "--" in sys.argv else sys.argv[1:])
    sys.stdout.flush()
    os._exit(0)

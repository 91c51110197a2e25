"""Measure the largest transfer order Cycles' SVM shader stack renders, per channels and split suns.

Run with a bpy Python: ``python tools/renderer_limits.py [--max-suns 4] [--checker]``. For each (scalar/RGB,
0..max suns) it writes a synthetic bake (random, no zero value) on a small plane, sets up the PRT material, renders 8x8
at 1 sample in Cycles and looks for Cycles' "out of SVM stack space" message (captured from the process's output)
and a black image; the largest order that renders is printed. ``bake.schema.CYCLES_MAX_ORDER`` holds the result.
"""

import argparse
import os
import sys
import tempfile

import numpy as np

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, os.path.join(ROOT, "tests"))

import harness  # noqa: E402

GLOSSY_MAX_ORDER = 8          # bake.shading.glossy.LOBE_MAX_ORDER: the glossy lobe's highest order


def renders(order, channels, suns, checker=False, glossy=False):
    """(ok, mean pixel, log text) of a Cycles render of a plane with an order/channels/suns PRT material."""
    import bpy
    shading = harness.addon_module("bake.shading.material")
    transfer = harness.addon_module("bake.transfer.engine")
    vertex_store = harness.addon_module("bake.store.vertex_store")
    lighting = harness.addon_module("bake.lighting.lighting")
    scene = harness.reset()
    bpy.ops.mesh.primitive_plane_add(size=2.0)
    ob = bpy.context.active_object
    if checker:
        sys.path.insert(0, os.path.join(ROOT, "bench"))
        import room
        ob.data.materials.append(room.principled("Floor", (0.6, 0.5, 0.4), roughness=0.2,
                                                 checker=((0.3, 0.3, 0.3), 8.0)))
    n2 = order * order
    k = channels * (n2 + suns)
    rng = np.random.default_rng(1)
    T = (0.01 * rng.standard_normal((len(ob.data.vertices), k))).astype(np.float32)
    for c in range(channels):
        T[:, c * n2] = 1.0 / 0.2820948              # transfer of the constant band: lighting = L0 * Y00 / Y00
    T[:, channels * n2:] = 0.5
    meta = dict(order=order, mode='INTERREFLECTED' if channels == 3 else 'SHADOWED', domain='POINT', channels=channels,
                suns=suns, sun_directions=[0.0, 0.0, 1.0] * suns, samples=1, bounces=0, rays=0, seconds=0.0)
    vertex_store.write_transfer(ob.data, T, meta)
    # No zero coefficient (Cycles folds products with zero away). With the glossy lobe, the lighting has at least the
    # lobe's highest order and detail in every band, so the lobe takes all its bands (its largest material).
    n_light = max(order, GLOSSY_MAX_ORDER) if glossy else order
    coeffs = (0.1 if glossy else 0.01) * rng.standard_normal((n_light * n_light, 3))
    coeffs[0] = 0.5
    lighting.store(scene, coeffs, "limits", "limits", suns=[((0, 0, 1.0), (1.0, 1.0, 1.0))] * suns)
    shading.setup([ob], glossy=glossy)
    cam = bpy.data.objects.new("Cam", bpy.data.cameras.new("Cam"))
    scene.collection.objects.link(cam)
    cam.location = (0, 0, 3)
    scene.camera = cam
    scene.render.engine = 'CYCLES'
    scene.cycles.samples = 1
    scene.cycles.device = 'CPU'
    scene.render.resolution_x = scene.render.resolution_y = 8
    scene.render.resolution_percentage = 100
    path = os.path.join(tempfile.gettempdir(), f"prt_limits_{os.getpid()}.png")
    scene.render.filepath = path
    with harness.CapturedOutput() as err:
        bpy.ops.render.render(write_still=True)
    img = bpy.data.images.load(path)
    px = np.array(img.pixels[:]).reshape(-1, 4)[:, :3]
    bpy.data.images.remove(img)
    os.remove(path)
    mean = float(px.mean())
    ok = "SVM stack" not in err.text and mean > 0.05
    return ok, mean, err.text


def largest(channels, suns, hi, checker=False, glossy=False):
    """The largest order in 1..hi that renders (bisection: a bigger order never fits where a smaller one failed)."""
    lo = 0
    while lo < hi:
        mid = (lo + hi + 1) // 2
        ok, mean, text = renders(mid, channels, suns, checker, glossy)
        print(f"  {'rgb' if channels == 3 else 'scalar'} suns {suns} order {mid}: "
              f"{'renders' if ok else 'fails'} (mean {mean:.3f}){' SVM' if 'SVM stack' in text else ''}", flush=True)
        if ok:
            lo = mid
        else:
            hi = mid - 1
    return lo


def main(argv):
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--max-suns", type=int, default=4)
    ap.add_argument("--min-suns", type=int, default=0)
    ap.add_argument("--max-order", type=int, default=16)
    ap.add_argument("--checker", action="store_true", help="a textured Principled material (as the room's floor)")
    ap.add_argument("--glossy", action="store_true", help="with the glossy lobe (needs --checker: a Principled BSDF)")
    ap.add_argument("--channels", type=int, nargs="+", default=(1, 3))
    args = ap.parse_args(argv)
    harness.ensure_addon()
    import bpy
    rows = []
    for channels in args.channels:
        for suns in range(args.min_suns, args.max_suns + 1):
            rows.append((channels, suns, largest(channels, suns, args.max_order, args.checker, args.glossy)))
    print(f"\nCycles {bpy.app.version_string}: the largest order that renders")
    for channels, suns, n in rows:
        print(f"  {'RGB' if channels == 3 else 'scalar':6s} {suns} suns: order {n}")


if __name__ == "__main__":
    main(sys.argv[1:])

"""Glossy PRT shading against Cycles, per roughness (docs/glossy.md's table; ~10 minutes on 2 cores).

    .venv/bpy-5.0.1/bin/python bench/bench_glossy.py [--hdri sunset] [--roughness 0.2,0.3,...] [--samples 256]
        [--materials metal,dielectric] [--order 8]

An isolated smooth UV sphere (48x24) under an HDRI converted at order 8 (``--order``), a metal (Base Color 0.9, 0.6,
0.3) and the default grey dielectric (0.8) per roughness. Reference: Cycles rendering the real Principled BSDF (48x48 px, pixel
centres, no denoising). PRT: unshadowed order-3 transfer, ``setup_shading(glossy=True)``, rendered by Cycles (emission,
1 sample). Error: relative RMS over the sphere's pixels; the reference's own noise (two seeds) is printed with it.
"SH order" is "image" where the material reads the prefiltered environment image (``bake.lighting.envmap``).
Cost per material: nodes of its tree and of the shared groups it evaluates, mesh attributes, image textures; and
the time to set it up and to render.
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

import test_glossy as tg  # noqa: E402

G = harness.addon_module("bake.shading.glossy")
T = harness.addon_module("bake.transfer.engine")
VS = harness.addon_module("bake.store.vertex_store")


class Bench(tg.GlossyCase):
    def runTest(self):
        pass


def material_cost(mat, meta):
    """(SH order or "image", own nodes, shared nodes, attributes, textures) of a glossy PRT material."""
    layout = mat[harness.addon_module("bake.shading.material").LAYOUT_KEY]
    plan_order = int(layout.split(":g")[1].split("r")[0].split("x")[0])
    rad = mat.node_tree.nodes["PRT Glossy Radiance"].node_tree
    if layout.endswith("e"):
        shared = len(rad.nodes) + G.cost(plan_order, int(meta["order"]), int(meta["channels"]), meta["mode"]) - \
            G.cost(plan_order, int(meta["order"]), int(meta["channels"]), 'UNSHADOWED')
        kind, textures = "image", 1
    else:
        shared = G.cost(plan_order, int(meta["order"]), int(meta["channels"]), meta["mode"])
        lobes = int(layout.split('x')[1].split('r')[0])
        kind, textures = f"{plan_order} ({lobes} lobe{'s' if lobes != 1 else ''})", 0
    return kind, len(mat.node_tree.nodes), shared, int(meta["count"]), textures


def one(b, hdri, inputs, samples, order=8):
    b.setUp()
    obj = b.sphere(hdri, b.material(**inputs), order)
    t0 = time.perf_counter()
    ref = b.render(f"b_{hdri}_ref", samples)
    t_ref = time.perf_counter() - t0
    ref2 = b.render(f"b_{hdri}_ref2", samples, seed=7)
    b.sup.select_only([obj])
    bpy.ops.prt.bake_transfer(order=3, mode='UNSHADOWED')
    t0 = time.perf_counter()
    bpy.ops.prt.setup_shading(glossy=True)
    t_setup = time.perf_counter() - t0
    t0 = time.perf_counter()
    prt = b.render(f"b_{hdri}_prt", 1)
    t_prt = time.perf_counter() - t0
    mask = (ref[..., 3] > 0.999) & (prt[..., 3] > 0.999) & (ref2[..., 3] > 0.999)
    e = tg.rel_rms(prt[mask][:, :3], ref[mask][:, :3])
    noise = tg.rel_rms(ref2[mask][:, :3], ref[mask][:, :3]) / np.sqrt(2.0)
    cost = material_cost(obj.material_slots[0].material, VS.read_meta(obj.data))
    return e, noise, t_ref, t_setup, t_prt, cost, (ref, prt)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--hdri", default="sunset")
    ap.add_argument("--roughness", default="0.2,0.3,0.4,0.5,0.6,0.7,0.8,1.0")
    ap.add_argument("--samples", type=int, default=256)
    ap.add_argument("--materials", default="metal,dielectric")
    ap.add_argument("--order", type=int, default=8)
    ap.add_argument("--picture", help="write a PNG: Cycles and PRT side by side per roughness and material")
    args = ap.parse_args([a for a in sys.argv[1:] if a != "--"])
    b = Bench()
    Bench.setUpClass()
    print(f"HDRI {args.hdri}, lighting order {args.order}, Cycles reference {args.samples} spp, {tg.RES}x{tg.RES} px")
    print("| roughness | material | PRT vs Cycles | Cycles noise | SH order | nodes (material + shared) | "
          "attributes | textures | setup s | PRT render s | Cycles render s |")
    print("|---|---|---|---|---|---|---|---|---|---|---|")
    shots = []
    for r in [float(x) for x in args.roughness.split(",")]:
        for name, base in (("metal", tg.METAL), ("dielectric", tg.DIELECTRIC)):
            if name not in args.materials.split(","):
                continue
            inputs = dict(base, Roughness=r)
            e, noise, t_ref, t_setup, t_prt, (order, own, shared, attrs, tex), pics = one(b, args.hdri, inputs,
                                                                                          args.samples, args.order)
            shots.append((r, name, e, pics))
            print(f"| {r:.1f} | {name} | {100 * e:.1f}% | {100 * noise:.1f}% | {order} | {own} + {shared} | "
                  f"{attrs} | {tex} | {t_setup:.2f} | {t_prt:.1f} | {t_ref:.1f} |", flush=True)

    if args.picture:
        picture(args.picture, shots, args.hdri, args.order)


def picture(path, shots, hdri, order):
    """Per roughness a row; per material the Cycles render of the real material next to the PRT render."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    rough = sorted({r for r, *_ in shots})
    mats = list(dict.fromkeys(n for _r, n, *_ in shots))
    fig, axes = plt.subplots(len(rough), 2 * len(mats), figsize=(1.9 * 2 * len(mats), 1.9 * len(rough) + 0.6),
                             squeeze=False)
    for (r, name, e, (ref, prt)) in shots:
        i, j = rough.index(r), 2 * mats.index(name)
        for k, (img, label) in enumerate(((ref, "Cycles"), (prt, f"PRT {100 * e:.1f}%"))):
            ax = axes[i, j + k]
            rgb = np.clip(img[:, :, :3] * 0.8, 0.0, 1.0) ** (1 / 2.2)
            ax.imshow(rgb * img[:, :, 3:] + 0.12 * (1 - img[:, :, 3:]), interpolation="nearest")
            ax.set_xticks([])
            ax.set_yticks([])
            ax.set_title(f"{name} {r:.1f}: {label}", fontsize=7)
    fig.suptitle(f"Glossy PRT (right of each pair) against Cycles rendering the real Principled BSDF, {hdri}, "
                 f"lighting order {order}", fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


if __name__ == "__main__":
    main()

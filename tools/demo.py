"""The demo (the README's main command runs this with the bpy module; also runs inside Blender).

For now: convert the pinned bundled HDRIs to SH with the add-on's own world_to_sh and print a table of their
lighting and of the SH truncation error of the irradiance at several orders.
"""

import math
import os
import sys
import time

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, os.path.join(ROOT, "tests"))
sys.path.insert(0, ROOT)

import harness  # noqa: E402

import numpy as np  # noqa: E402

import sh  # noqa: E402


def truncation_error(px, order, normals):
    """Relative RMS error of order-n irradiance against the exact per-pixel integral, over the given normals."""
    H, W = px.shape[:2]
    dirs = sh.equirect_directions(H, W).reshape(-1, 3)
    w = (sh.fejer1_weights(H)[:, None] * np.full(W, 2 * math.pi / W)[None, :]).ravel()
    radiance = px.reshape(-1, 3).astype(np.float64) * w[:, None]
    exact = np.concatenate([np.maximum(normals[i:i + 32] @ dirs.T, 0.0) @ radiance
                            for i in range(0, len(normals), 32)])
    approx = sh.evaluate(sh.irradiance(sh.project_equirect(px, order)), normals)
    return float(np.sqrt(np.mean((approx - exact) ** 2) / np.mean(exact ** 2)))


def main():
    harness.ensure_addon()
    import bpy
    lighting = harness.addon_module("bake.lighting")
    hdri_dir = os.path.join(harness.DATA, "hdri")
    normals = sh.fibonacci_sphere(512)
    print(f"PRT Bake demo on Blender {bpy.app.version_string}: bundled HDRIs converted to SH\n")
    print("| HDRI | world_to_sh order 9 (ms) | mean radiance RGB | dominant direction | "
          "irradiance error order 3 | order 5 | order 9 |")
    print("|---|---|---|---|---|---|---|")
    for name in sorted(f[:-4] for f in os.listdir(hdri_dir) if f.endswith(".exr")):
        harness.reset()
        path = os.path.join(hdri_dir, f"{name}.exr")
        t0 = time.perf_counter()
        bpy.ops.prt.load_hdri(filepath=path, order=9)
        ms = (time.perf_counter() - t0) * 1e3
        c = lighting.scene_lighting(bpy.context.scene)
        mean = c[0] / math.sqrt(4 * math.pi)
        lum = c[:4] @ np.array([0.2126, 0.7152, 0.0722])
        d = np.array([-lum[3], -lum[1], lum[2]])
        d /= np.linalg.norm(d)
        px = sh.read_exr(path)[..., :3]
        errs = [truncation_error(px, n, normals) for n in (3, 5, 9)]
        print(f"| {name} | {ms:.0f} | {mean[0]:.3f} {mean[1]:.3f} {mean[2]:.3f} | "
              f"({d[0]:+.2f}, {d[1]:+.2f}, {d[2]:+.2f}) | " + " | ".join(f"{100 * e:.1f}%" for e in errs) + " |")
    print("\n(load_hdri = load the EXR, set up the world, project to order 9; errors are relative RMS of the "
          "unshadowed irradiance over 512 normals against the exact per-pixel integral.)")


if __name__ == "__main__":
    main()
    sys.stdout.flush()
    os._exit(0)

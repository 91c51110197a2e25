"""The view-dependent glossy lobe in SH against the exact lobe integral over an HDRI (numpy only, no Cycles noise).

    python3.11 bench/bench_lobes.py [--hdri sunset,forest,city] [--roughness 0.5] [--orders 8,10]

A unit sphere seen head on by an orthographic camera (48x48 pixel centres, as tests/test_glossy.py); per pixel the
prefiltered radiance P = int L f cos / int f cos of the GGX lobe (F = 1) summed directly over the HDRI's pixels
(512x256, the exact reference) against: one zonal lobe about the lobe's mean direction (``ggx.view_lobe``), one and
two fitted zonal lobes (``ggx.multi_lobe``), and the floor of any order-n representation (the lobe's exact order-n
projection per pixel). Relative RMS over the sphere's pixels (RGB). About 2 minutes per HDRI on one core.
"""

import argparse
import os
import sys
import time

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, ROOT)

import numpy as np  # noqa: E402

import sh  # noqa: E402
from sh import ggx, prefilter  # noqa: E402

HDRI = os.path.join(ROOT, "tests", "data", "hdri")
RES, SCALE = 48, 2.1
V = np.array([0.0, -1.0, 0.0])


def sphere_normals():
    c = (np.arange(RES) + 0.5) / RES * SCALE - SCALE / 2
    X, Z = np.meshgrid(c, -c)
    r2 = X ** 2 + Z ** 2
    m = r2 < 0.97
    return np.stack([X[m], -np.sqrt(1.0 - r2[m]), Z[m]], -1)


def frames(n):
    mu = np.clip(n @ V, 1e-4, 1.0)
    x = V - mu[:, None] * n
    x /= np.linalg.norm(x, axis=1, keepdims=True)
    return mu, x, np.cross(n, x)


def exact(img, n, r, chunk=16):
    H, W = img.shape[:2]
    d = sh.equirect_directions(H, W).reshape(-1, 3)
    a = np.repeat(prefilter._solid_angles(H, W), W)
    flat = img.reshape(-1, 3)
    out = np.zeros((len(n), 3))
    for i in range(0, len(n), chunk):
        nn = n[i:i + chunk]
        f = ggx.brdf_cos(np.broadcast_to(V, (len(nn), len(d), 3)), d[None], nn[:, None], r) * a
        out[i:i + chunk] = (f @ flat) / f.sum(1)[:, None]
    return out


def floor(L, n, r, order):
    """The lobe's own order-n projection per pixel (world frame) applied to the order-n lighting."""
    mu, X, Y = frames(n)
    out = np.zeros((len(n), 3))
    for i in range(len(n)):
        l, w = ggx._view_samples(r * r, mu[i])
        d = l[:, :1] * X[i] + l[:, 1:2] * Y[i] + l[:, 2:3] * n[i]
        out[i] = (w @ sh.basis(d, order)) @ L[:order * order]
    return out


def zonal(L, n, order, lobes):
    """lobes: per pixel view cosine -> [(t, g (order,))]."""
    mu, _, _ = frames(n)
    R = 2 * mu[:, None] * n - V
    bands = np.repeat(np.arange(order), 2 * np.arange(order) + 1)
    out = np.zeros((len(n), 3))
    for i in range(len(n)):
        for t, g in lobes(mu[i]):
            d = ggx.lobe_direction(n[i], R[i], t)
            out[i] += (sh.basis(d[None], order)[0] * g[bands]) @ L[:order * order]
    return out


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--hdri", default="sunset,forest,city")
    ap.add_argument("--roughness", type=float, default=0.5)
    ap.add_argument("--orders", default="8,10")
    args = ap.parse_args()
    r, n = args.roughness, sphere_normals()
    print(f"roughness {r}, {len(n)} sphere pixels; relative RMS against the exact lobe integral")
    print("| HDRI | order | mean-direction zonal lobe | 1 fitted lobe | 2 fitted lobes | exact order-n lobe (floor) |")
    print("|---|---|---|---|---|---|")
    for hdri in args.hdri.split(","):
        img = prefilter.box_down(sh.read_exr(os.path.join(HDRI, hdri + ".exr"))[..., :3], 512)
        t0 = time.perf_counter()
        ref = exact(img, n, r)
        t_ref = time.perf_counter() - t0
        for order in map(int, args.orders.split(",")):
            L = sh.project_equirect(img, order)
            vl = ggx.view_lobe(r, order)
            fits = {c: ggx.multi_lobe(r, order, c) for c in (1, 2)}
            rows = [zonal(L, n, order, lambda mu: [vl.at(mu)])]
            for c, m in fits.items():
                rows.append(zonal(L, n, order, lambda mu, m=m: list(zip(m.t(mu), m.g(mu)))))
            rows.append(floor(L, n, r, order))
            e = [np.sqrt(np.mean((p - ref) ** 2) / np.mean(ref ** 2)) for p in rows]
            print(f"| {hdri} | {order} | " + " | ".join(f"{100 * x:.1f}%" for x in e) + " |", flush=True)
        print(f"  (exact reference {t_ref:.0f} s)", flush=True)


if __name__ == "__main__":
    main()

"""Benchmark of the sh/ core: python bench/bench_sh.py  (prints a markdown table)."""

import os
import sys
import time

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

import numpy as np  # noqa: E402

import sh  # noqa: E402


def timeit(fn, repeat=7, warmup=1):
    for _ in range(warmup):
        fn()
    t = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        t.append(time.perf_counter() - t0)
    return float(np.median(t))


def main():
    rng = np.random.default_rng(0)
    rows = []
    H, W, order = 512, 1024, 9
    img = rng.random((H, W, 3), dtype=np.float32) * 4
    t_sep = timeit(lambda: sh.project_equirect(img, order), repeat=21)

    def per_pixel():
        d = sh.equirect_directions(H, W).reshape(-1, 3)
        w = np.outer(sh.fejer1_weights(H), np.full(W, 2 * np.pi / W)).reshape(-1)
        return sh.basis(d, order).T @ (img.reshape(-1, 3).astype(np.float64) * w[:, None])

    t0 = time.perf_counter()
    ref = per_pixel()
    t_pix = time.perf_counter() - t0
    err = np.abs(ref - sh.project_equirect(img, order)).max()
    rows.append(("project_equirect 1024x512x3 f32, order 9 (separable, median)", f"{t_sep * 1e3:.2f} ms",
                 "<= 10 ms"))
    rows.append(("per-pixel basis projection, same map (1 run)", f"{t_pix * 1e3:.0f} ms", ""))
    rows.append(("speed-up separable / per-pixel", f"{t_pix / t_sep:.0f}x", ">= 100x"))
    rows.append(("max abs diff separable vs per-pixel", f"{err:.1e}", "1e-12"))
    for o in (4, 9):
        d = rng.normal(size=(1_000_000, 3))
        t = timeit(lambda: sh.basis(d, o), repeat=3)
        rows.append((f"basis 1e6 dirs, order {o} (median of 3, incl. validation)", f"{t * 1e3:.0f} ms",
                     "< 2 s" if o == 9 else ""))
    R = sh.random_rotation(1)
    for o in (3, 9, 16):
        t = timeit(lambda: sh.rotation(R, o), repeat=101)
        rows.append((f"rotation(R, {o})", f"{t * 1e3:.3f} ms", "<= 1 ms" if o == 9 else ""))
    for o in (3, 9):
        sun = np.array([0.3, 0.2, 0.93])
        E = sh.irradiance(sh.basis(sun, o)[0])
        E3 = np.stack([E, E * 0.5, E * 2], -1)
        t = timeit(lambda: sh.dering(E3), repeat=5)
        rows.append((f"dering order {o}, 3 ringing channels", f"{t * 1e3:.1f} ms", ""))
    t = timeit(lambda: sh.hemisphere_directions(rng.normal(size=(1000, 3)), 256, 0), repeat=3)
    rows.append(("hemisphere_directions 1000 verts x 256 rays", f"{t * 1e3:.0f} ms", ""))

    print("| operation | time | target |")
    print("|---|---|---|")
    for r in rows:
        print(f"| {r[0]} | {r[1]} | {r[2]} |")


if __name__ == "__main__":
    main()

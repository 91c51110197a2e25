"""The glossy spheres' bars in tests/test_glossy.py (``BARS``), measured: each sphere's error against Cycles'
reference rendered at seeds 0..K-1 (about 3 minutes per Blender on 2 cores at K = 8).

    .venv/bpy-5.0.1/bin/python bench/bench_glossy_bars.py [--seeds 8] [--spheres "metal sunset,dielectric city"]

The PRT material renders the same at every seed (Cycles at 1 sample of an Emission, Eevee at 1 sample); only the
reference's noise moves the error. The bar is the mean over the seeds plus 3 standard deviations: the test, at
seed 0, passes on the code that was measured and fails when the error grows by more than the reference's noise.
Prints a table and the ``BARS`` entry for this Blender (rounded up to 0.01 points).
"""

import argparse
import math
import os
import sys

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, os.path.join(os.path.dirname(HERE), "tests"))

import harness  # noqa: E402

harness.ensure_addon()
import bpy  # noqa: E402
import numpy as np  # noqa: E402

import test_glossy as tg  # noqa: E402


class Bench(tg.SphereCase):
    def runTest(self):
        pass


def bar(values):
    v = np.asarray(values)
    return math.ceil(1e4 * (v.mean() + 3.0 * v.std(ddof=1))) / 1e4


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--seeds", type=int, default=8)
    ap.add_argument("--spheres", default=",".join(tg.SPHERES))
    args = ap.parse_args([a for a in sys.argv[1:] if a != "--"])
    b = Bench()
    Bench.setUpClass()
    print(f"Blender {bpy.app.version_string}, {args.seeds} reference seeds, {tg.RES}x{tg.RES} px")
    print("| sphere | part | seed 0 | mean | std | bar (mean + 3 std) |")
    print("|---|---|---|---|---|---|")
    entry = {}
    for name in args.spheres.split(","):
        b.setUp()
        _obj, errors = b.sphere_errors(name, seeds=range(args.seeds))
        entry[name] = {}
        for part, values in errors.items():
            v = np.asarray(values)
            entry[name][part] = bar(v)
            print(f"| {name} | {part} | {100 * v[0]:.2f}% | {100 * v.mean():.2f}% | {100 * v.std(ddof=1):.2f}% | "
                  f"{100 * entry[name][part]:.2f}% |", flush=True)
    print(f"BARS[{tuple(bpy.app.version[:2])}] = {entry}")


if __name__ == "__main__":
    main()

"""A big mesh's shadowed bake: time and peak traced memory per vertex, 40k to 1M vertices (about 2 minutes).

    .venv/bpy-5.0.1/bin/python bench/bench_scale.py [--sizes 200,400,1000]

A wavy n x n vertex grid (one mesh) under an image sky, order 3, 4 rays per vertex, Shadowed, stepped like the
modal operator; memory is what ``tracemalloc`` traces (numpy and Python allocations, not Blender's own).
``tests/test_robustness_scale.py`` checks the same bake at 40k and 160k vertices (under 2,000 bytes per vertex, and
linear); this runs the 1M-vertex size the tests leave out for time.
"""

import argparse
import os
import sys

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, os.path.join(os.path.dirname(HERE), "tests"))

import harness  # noqa: E402

harness.ensure_addon()
import test_robustness_scale as S  # noqa: E402


class Bench(S.ScaleCase):
    def runTest(self):
        pass


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--sizes", default="200,400,1000")
    args = ap.parse_args([a for a in sys.argv[1:] if a != "--"])
    Bench.setUpClass()
    b = Bench()
    for n in (int(x) for x in args.sizes.split(",")):
        b.setUp()
        b._big_bake(n, samples=4)           # prints vertices, seconds, steps, peak memory and bytes per vertex


if __name__ == "__main__":
    main()

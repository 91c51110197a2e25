"""CLI: python -m sh input.exr --order 3 [--json out.json] [--rotate-z DEG]

Projects an equirect EXR (Blender Environment Texture mapping) onto real SH (CS phase, index
l(l+1)+m) and prints or writes the coefficients.
"""

import argparse
import json
import sys

import numpy as np

from . import MAX_ORDER, project_equirect, read_exr, rotation, rotation_z

CONVENTION = ("real SH, Condon-Shortley phase (y_1^-1 = -0.488603 y, y_1^0 = 0.488603 z, "
              "y_1^1 = -0.488603 x), index l(l+1)+m, Z up, Blender equirect mapping; "
              "coefficients[i] = per-channel values (R, G, B[, A])")


def main(argv=None):
    p = argparse.ArgumentParser(prog="python -m sh", description=__doc__.splitlines()[0])
    p.add_argument("input", help="equirectangular .exr (row 0 = top = +Z)")
    p.add_argument("--order", type=int, default=3, help=f"number of bands, 1..{MAX_ORDER} (default 3)")
    p.add_argument("--json", metavar="OUT", help="write JSON instead of printing")
    p.add_argument("--rotate-z", type=float, default=0.0, metavar="DEG",
                   help="rotate the environment about +Z by DEG degrees (g(w) = f(R^T w))")
    a = p.parse_args(argv)
    try:
        px = read_exr(a.input)
        c = project_equirect(px[..., :3], a.order)
        if a.rotate_z:
            c = rotation(rotation_z(np.radians(a.rotate_z)), a.order) @ c
    except (ValueError, ImportError, OSError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    if a.json:
        doc = {"order": a.order, "convention": CONVENTION, "rotate_z_deg": a.rotate_z,
               "shape": [px.shape[0], px.shape[1]], "coefficients": c.tolist()}
        with open(a.json, "w", encoding="utf-8") as f:
            json.dump(doc, f, indent=1)
        return 0
    print(f"# order {a.order}; {CONVENTION}")
    print(f"{'i':>4} {'l':>3} {'m':>4} {'R':>14} {'G':>14} {'B':>14}")
    for l in range(a.order):
        for m in range(-l, l + 1):
            i = l * l + l + m
            print(f"{i:4d} {l:3d} {m:4d} " + " ".join(f"{v:14.7g}" for v in c[i]))
    return 0


if __name__ == "__main__":
    sys.exit(main())

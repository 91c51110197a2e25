"""Whole bakes of this code against another tree's (the code before #33), processes alternated in one run.

    python3.11 bench/bench_compare.py --old /path/to/old/tree [--old /another/tree ...] [--scenes scan,room,ground]
                                      [--repeats 2] [--new-variants auto] [--old-variants gn] [--taskset 0]

``--old``: a checkout of another commit (``git archive <commit> | tar -x -C DIR``), or several (``--old`` again:
``--old-variants`` then one per tree, comma-separated); this script copies ``bench_speed.py`` into each one's bench/
and runs, per scene and round, a process of each tree (the old ones first, in order), each printing its bakes' wall
and CPU seconds (``bench_speed``). The medians and the ratio of the first old tree to each other per scene are
printed at the end, with the load average of each run. ``--taskset 0``: every process on core 0 only.
"""

import argparse
import os
import re
import shutil
import statistics
import subprocess
import sys
from collections import defaultdict

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(HERE)
PY = sys.executable
LINE = re.compile(r"^\s+(\w+)\s+([\d.]+) s wall,\s+([\d.]+) s CPU, ([\d.]+) cores busy.*load average ([\d.]+)")


def run(tree, scene, variants, taskset, tag):
    cmd = [PY, os.path.join(tree, "bench", "bench_speed.py"), "--scenes", scene, "--variants", variants]
    if taskset is not None:
        cmd = ["taskset", "-c", taskset] + cmd
    out = subprocess.run(cmd, capture_output=True, text=True, cwd=tree).stdout
    rows = []
    for line in out.splitlines():
        m = LINE.match(line)
        if m:
            rows.append((m.group(1), float(m.group(2)), float(m.group(3)), float(m.group(5))))
            print(f"    {tag} {line.strip()}", flush=True)
    return rows


def main(argv):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--old", required=True, action="append")
    ap.add_argument("--scenes", default="scan,room,ground")
    ap.add_argument("--repeats", type=int, default=2)
    ap.add_argument("--new-variants", default="auto")
    ap.add_argument("--old-variants", default="gn")
    ap.add_argument("--taskset", default=None)
    args = ap.parse_args(argv)
    olds = args.old
    old_variants = args.old_variants.split(",") if len(olds) > 1 else [args.old_variants]
    old_variants += [old_variants[-1]] * (len(olds) - len(old_variants))
    trees = [(tree, v, "old" if len(olds) == 1 else f"old{i + 1}") for i, (tree, v) in enumerate(zip(olds, old_variants))]
    trees.append((ROOT, args.new_variants, "new"))
    for tree in olds:
        shutil.copy(os.path.join(HERE, "bench_speed.py"), os.path.join(tree, "bench", "bench_speed.py"))
    summary = []
    for scene in args.scenes.split(","):
        print(f"{scene}:", flush=True)
        times = defaultdict(list)
        for _ in range(args.repeats):
            for tree, variants, tag in trees:
                for v, wall, cpu, load in run(tree, scene, variants, args.taskset, tag):
                    times[f"{tag} {v}"].append((wall, cpu, load))
        med = {k: (statistics.median(w for w, _c, _l in x), statistics.median(c / w for w, c, _l in x),
                   statistics.median(l for _w, _c, l in x)) for k, x in times.items()}
        keys = list(med)
        print("  medians: " + "; ".join(f"{k} {w:.2f} s ({b:.2f} cores, load {lo:.1f})" for k, (w, b, lo) in med.items())
              + "".join(f"; {keys[0]} / {k} = {med[keys[0]][0] / med[k][0]:.2f}x" for k in keys[1:]), flush=True)
        summary.append((scene, med))
    print("summary:")
    for scene, med in summary:
        keys = list(med)
        print(f"  {scene}: " + ", ".join(f"{k} {w:.2f} s ({b:.2f} cores)" for k, (w, b, _l) in med.items())
              + "".join(f"; {keys[0]} / {k} {med[keys[0]][0] / med[k][0]:.2f}x" for k in keys[1:]))


if __name__ == "__main__":
    main(sys.argv[1:])

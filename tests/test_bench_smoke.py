"""Smoke test of the Cycles benchmark: ``bench/bench_cycles.py --quick`` runs and its errors are the known ones.

It runs in a subprocess (``sys.executable bench/bench_cycles.py --quick --out TMP``; inside a Blender binary, that
binary with ``--python``), with a fresh Cycles cache in the temporary folder so the Cycles path runs every time.
"""

import importlib.util
import json
import math
import os
import subprocess
import sys
import tempfile
import time
import unittest

import harness

BENCH = os.path.join(harness.ROOT, "bench", "bench_cycles.py")


# bench_cycles --quick, relative RMS against Cycles under sunset, per (scene, mode, order, samples), per Blender
# (the bake is deterministic and so is Cycles at its seed: each Blender's own values, measured).
QUICK_REL_RMS = {"5.0": {
    ("sphere", "UNSHADOWED", 2, 0): 0.1187, ("sphere", "UNSHADOWED", 3, 0): 0.0163,
    ("sphere", "SHADOWED", 2, 16): 0.1187, ("sphere", "SHADOWED", 2, 256): 0.1187,
    ("sphere", "SHADOWED", 3, 16): 0.0163, ("sphere", "SHADOWED", 3, 256): 0.0163,
    ("plane", "UNSHADOWED", 2, 0): 0.2579, ("plane", "UNSHADOWED", 3, 0): 0.1848,
    ("plane", "SHADOWED", 2, 16): 0.1438, ("plane", "SHADOWED", 2, 256): 0.1380,
    ("plane", "SHADOWED", 3, 16): 0.0655, ("plane", "SHADOWED", 3, 256): 0.0427,
    ("plane", "INTERREFLECTED", 2, 16): 0.1263, ("plane", "INTERREFLECTED", 2, 256): 0.1215,
    ("plane", "INTERREFLECTED", 3, 16): 0.0528, ("plane", "INTERREFLECTED", 3, 256): 0.0388,
}, "4.2": {
    ("sphere", "UNSHADOWED", 2, 0): 0.1191, ("sphere", "UNSHADOWED", 3, 0): 0.0164,
    ("sphere", "SHADOWED", 2, 16): 0.1191, ("sphere", "SHADOWED", 2, 256): 0.1191,
    ("sphere", "SHADOWED", 3, 16): 0.0164, ("sphere", "SHADOWED", 3, 256): 0.0164,
    ("plane", "UNSHADOWED", 2, 0): 0.2579, ("plane", "UNSHADOWED", 3, 0): 0.1848,
    ("plane", "SHADOWED", 2, 16): 0.1446, ("plane", "SHADOWED", 2, 256): 0.1378,
    ("plane", "SHADOWED", 3, 16): 0.0673, ("plane", "SHADOWED", 3, 256): 0.0428,
    ("plane", "INTERREFLECTED", 2, 16): 0.1258, ("plane", "INTERREFLECTED", 2, 256): 0.1217,
    ("plane", "INTERREFLECTED", 3, 16): 0.0547, ("plane", "INTERREFLECTED", 3, 256): 0.0393,
}}


class TestBenchCyclesQuick(unittest.TestCase):
    @classmethod
    def setUpClass(cls):
        cls.tmp = tempfile.TemporaryDirectory(prefix="prt_bench_")
        out = cls.tmp.name
        env = dict(os.environ)
        env.pop("BLENDER_USER_RESOURCES", None)     # the child sets up its own
        args = ["--quick", "--out", out, "--cache", os.path.join(out, "cache")]
        bpy = harness.import_bpy()
        cls.blender = "4.2" if tuple(bpy.app.version[:2]) < (5, 0) else "5.0"
        binary = bpy.app.binary_path
        if binary:      # inside a Blender binary (tests/run_blender.py): run the bench in another Blender
            cmd = [binary, "-b", "--factory-startup", "--python", BENCH, "--", *args]
        else:           # the bpy module: the same Python
            cmd = [sys.executable, BENCH, *args]
        t0 = time.perf_counter()
        cls.proc = subprocess.run(cmd, cwd=harness.ROOT, env=env, capture_output=True, text=True, timeout=600)
        cls.seconds = time.perf_counter() - t0
        cls.out = out
        cls.results = None
        path = os.path.join(out, "bench_cycles.json")
        if os.path.exists(path):
            with open(path) as f:
                cls.results = json.load(f)

    @classmethod
    def tearDownClass(cls):
        cls.tmp.cleanup()

    def setUp(self):
        if self.proc.returncode != 0:
            self.fail(f"bench_cycles.py --quick exited {self.proc.returncode}\n--- stdout\n{self.proc.stdout[-4000:]}"
                      f"\n--- stderr\n{self.proc.stderr[-4000:]}")
        self.assertIsNotNone(self.results, "no bench_cycles.json written")

    def grid(self, scene, mode):
        return [r for r in self.results["grid"] if r["scene"] == scene and r["mode"] == mode]

    def test_outputs_written(self):
        print(f"\nbench_cycles --quick: {self.seconds:.1f} s")
        md = os.path.join(self.out, "bench_cycles.md")
        self.assertTrue(os.path.exists(md))
        with open(md) as f:
            text = f.read()
        for needle in ("## Summary", "## Full grid", "## Relighting", "cores", self.results["machine"]["blender"]):
            self.assertIn(needle, text)
        if importlib.util.find_spec("matplotlib") is not None:
            png = os.path.join(self.out, "bench_cycles.png")
            self.assertTrue(os.path.exists(png))
            with open(png, "rb") as f:
                self.assertEqual(f.read(8), b"\x89PNG\r\n\x1a\n")

    def test_errors_are_the_known_ones(self):
        """Every grid row's relative RMS against Cycles (sunset) is its known value on this Blender, to 5% of it
        (the two Blenders' values differ by up to 4%: their Cycles, at the same seed), so a wrong conversion,
        transfer or error measure shows here. Speeds (rays/s, relighting against re-baking) are printed by the bench, not asserted."""
        r = self.results
        self.assertTrue(r["grid"] and r["floors"] and r["cycles"] and r["relight"])
        seen = set()
        for row in r["grid"]:
            key = (row["scene"], row["mode"], row["order"], row["samples"])
            seen.add(key)
            self.assertGreater(row["seconds"], 0)
            self.assertTrue(math.isfinite(row["peak_mb"]))
            known = QUICK_REL_RMS[self.blender][key]
            e = row["err"]["sunset"]
            self.assertAlmostEqual(e["rel_rms"], known, delta=0.05 * known + 0.001, msg=key)
            self.assertGreater(e["mae"], 0.5 * e["rel_rms"], key)
            self.assertLess(e["mae"], 1.5 * e["rel_rms"], key)
        self.assertEqual(seen, set(QUICK_REL_RMS[self.blender]))
        for c in r["cycles"]:
            self.assertLess(c["ref_noise"], 0.01, c)
            self.assertGreater(c["ref_noise"], 0.001, c)   # two seeds really differ
            errs = [p["rel_rms"] for p in c["curve"]]
            self.assertLess(errs[-1], errs[0] / 4, c)      # 16 spp against 1 spp: about 1/sqrt(16)
        for rl in r["relight"]:
            grid = next(x for x in self.grid(rl["scene"], rl["mode"])
                        if x["order"] == rl["order"] and x["samples"] == rl["samples"])
            self.assertAlmostEqual(rl["prt_err"], grid["err"][rl["hdri"]]["rel_rms"], delta=0.003, msg=rl)
            if rl["cycles_reached"]:
                self.assertLessEqual(rl["cycles_err"], rl["prt_err"], rl)

    def test_unshadowed_sphere_matches_cycles(self):
        row = next(x for x in self.grid("sphere", "UNSHADOWED") if x["order"] == 3)
        for h, e in row["err"].items():
            self.assertLess(e["rel_rms"], 0.05, h)

    def test_plane_error_decreases_with_samples(self):
        for mode in ("SHADOWED", "INTERREFLECTED"):
            rows = {x["samples"]: x for x in self.grid("plane", mode) if x["order"] == 3}
            for h in rows[16]["err"]:
                self.assertLess(rows[256]["err"][h]["rel_rms"], rows[16]["err"][h]["rel_rms"], (mode, h))
                # Shadows matter on the plane: shadowed transfer beats unshadowed.
            unsh = next(x for x in self.grid("plane", "UNSHADOWED") if x["order"] == 3)
            if mode == "SHADOWED":
                for h in unsh["err"]:
                    self.assertLess(rows[256]["err"][h]["rel_rms"], unsh["err"][h]["rel_rms"])

    def test_floor_below_sampled(self):
        for fl in self.results["floors"]:
            rows = [x for x in self.grid(fl["scene"], fl["mode"]) if x["order"] == fl["order"]]
            best = min(x["err"][fl["hdri"]]["rel_rms"] for x in rows)
            self.assertLessEqual(fl["rel_rms"], best * 1.05 + 1e-3, fl)


if __name__ == "__main__":
    unittest.main()

"""Smoke test of the Cycles benchmark: ``bench/bench_cycles.py --quick`` runs and its numbers are sane (~20-30 s).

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


class TestBenchCyclesQuick(unittest.TestCase):
    @classmethod
    def setUpClass(cls):
        cls.tmp = tempfile.TemporaryDirectory(prefix="prt_bench_")
        out = cls.tmp.name
        env = dict(os.environ)
        env.pop("BLENDER_USER_RESOURCES", None)     # the child sets up its own
        args = ["--quick", "--out", out, "--cache", os.path.join(out, "cache")]
        binary = harness.import_bpy().app.binary_path
        if binary:      # inside a Blender binary (tests/run_blender.py): run the bench in another Blender
            cmd = [binary, "-b", "--factory-startup", "--python", BENCH, "--", *args]
        else:           # the bpy module: the same Python
            cmd = [sys.executable, BENCH, *args]
        t0 = time.perf_counter()
        cls.proc = subprocess.run(cmd, cwd=harness.ROOT, env=env, capture_output=True, text=True, timeout=300)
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

    def test_numbers_are_sane(self):
        r = self.results
        self.assertTrue(r["grid"] and r["floors"] and r["cycles"] and r["relight"])
        for row in r["grid"]:
            self.assertGreater(row["seconds"], 0)
            self.assertTrue(math.isfinite(row["peak_mb"]))
            for e in row["err"].values():
                self.assertTrue(0 < e["rel_rms"] < 1.0 and 0 < e["mae"] < 1.0, row)
            if row["mode"] != "UNSHADOWED":
                self.assertGreater(row["rays_per_s"], 1e4, row)
        for c in r["cycles"]:
            self.assertLess(c["ref_noise"], 0.02, c)
            errs = [p["rel_rms"] for p in c["curve"]]
            self.assertLess(errs[-1], errs[0], c)          # more spp, less error
        for rl in r["relight"]:
            self.assertGreater(rl["prt_total_s"], 0)
            self.assertGreater(rl["ratio"], 1.0, rl)         # relighting by PRT is faster than re-baking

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

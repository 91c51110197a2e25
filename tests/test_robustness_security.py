"""Security hygiene: no permissions requested, no dynamic code, no drivers, and no files written behind the user's back."""

import ast
import os
import re
import tempfile
import unittest

import harness
import test_robustness_support as R

SHIPPED = ("__init__.py", "bake", "operators", "ui", "sh")   # what the built zip contains (tests/bench/tools excluded)


def shipped_sources():
    for entry in SHIPPED:
        path = os.path.join(harness.ROOT, entry)
        if os.path.isfile(path):
            yield path
            continue
        for dirpath, _dirs, files in os.walk(path):
            for f in files:
                if f.endswith(".py"):
                    yield os.path.join(dirpath, f)


class TestManifest(unittest.TestCase):
    def test_no_permissions(self):
        try:
            import tomllib
        except ImportError:                      # pragma: no cover - Python < 3.11
            self.skipTest("tomllib needs Python 3.11")
        with open(os.path.join(harness.ROOT, "blender_manifest.toml"), "rb") as f:
            manifest = tomllib.load(f)
        # The add-on needs no network, files outside the user's choice, clipboard, camera or microphone.
        self.assertNotIn("permissions", manifest)


class TestStaticCode(unittest.TestCase):
    def test_sources_found(self):
        self.assertGreater(len(list(shipped_sources())), 10)

    def test_no_eval_exec_compile(self):
        bad = []
        for path in shipped_sources():
            with open(path, encoding="utf-8") as f:
                tree = ast.parse(f.read(), path)
            for node in ast.walk(tree):
                if isinstance(node, ast.Call):
                    fn = node.func
                    name = fn.id if isinstance(fn, ast.Name) else None
                    if name in {"eval", "exec", "compile", "__import__"}:
                        bad.append(f"{os.path.relpath(path, harness.ROOT)}:{node.lineno}: {name}()")
                    if isinstance(fn, ast.Attribute) and fn.attr in {"eval", "exec"}:
                        bad.append(f"{os.path.relpath(path, harness.ROOT)}:{node.lineno}: .{fn.attr}()")
                    if isinstance(fn, ast.Attribute) and fn.attr == "compile" and not (
                            isinstance(fn.value, ast.Name) and fn.value.id == "re"):
                        bad.append(f"{os.path.relpath(path, harness.ROOT)}:{node.lineno}: .compile()")
        self.assertEqual(bad, [])

    def test_no_drivers_or_script_expressions(self):
        """The add-on animates with keyframes, and drives the lamps' values in the lighting group with Blender's
        *simple* expressions only (``nodes.drive_sun_values``: "e * c" products, evaluated without Python, so they
        run with Auto Run Python Scripts off; ``test_lamps`` checks every driver is simple): no other driver, and
        no Python expression runs."""
        pattern = re.compile(r"driver_add|\.drivers\b|\.expression\b|use_autoexec|register_module\(|"
                             r"\bsubprocess\b|os\.system|urllib|import socket|import requests|http\.client")
        drivers = re.compile(r"driver_add|\.drivers\b|\.expression\b")
        hits = []
        for path in shipped_sources():
            rel = os.path.relpath(path, harness.ROOT)
            with open(path, encoding="utf-8") as f:
                for i, line in enumerate(f, 1):
                    code = line.split("#", 1)[0]
                    m = pattern.search(code)
                    if m and not (rel == os.path.join("bake", "lighting", "nodes.py") and drivers.match(m.group(0))):
                        hits.append(f"{rel}:{i}: {line.strip()}")
        self.assertEqual(hits, [])

    def test_file_writes_are_only_temporary_renders(self):
        """Every open(..., 'w') / os.remove / write_still in the add-on is listed here, with why."""
        pattern = re.compile(r"open\([^)]*['\"][wa]|os\.remove|os\.rmdir|shutil\.|write_still|\.save\(|"
                             r"\.save_render\(|libraries\.write|wm\.save")
        hits = set()
        for path in shipped_sources():
            with open(path, encoding="utf-8") as f:
                for line in f:
                    m = pattern.search(line.split("#", 1)[0])
                    if m:
                        hits.add((os.path.relpath(path, harness.ROOT), m.group(0).split("(")[0]))
        # bake/lighting/world.py: the temporary world render (written, read back, deleted: test_render_world_* below);
        # sh/__main__.py: the command-line tool writes its JSON output only to the path given on its command line.
        allowed = {("bake/lighting/world.py", "write_still"), ("bake/lighting/world.py", "os.remove"), ("bake/lighting/world.py", "os.rmdir"),
                   ("sh/__main__.py", "open")}
        self.assertLessEqual(hits, allowed, f"unexpected file writes: {sorted(hits - allowed)}")


class TestNoFilesLeft(unittest.TestCase):
    @classmethod
    def setUpClass(cls):
        harness.ensure_addon()
        import bpy
        cls.bpy = bpy
        cls.world = harness.addon_module("bake.lighting.world")

    def setUp(self):
        self.scene = harness.reset()
        self.tmp = tempfile.mkdtemp(prefix="prt_robust_tmp_")
        self._old_tempdir = tempfile.tempdir
        tempfile.tempdir = self.tmp          # where render_world's mkdtemp goes: must stay empty
        self.cwd = os.getcwd()
        self.work = tempfile.mkdtemp(prefix="prt_robust_cwd_", dir=self._old_tempdir)
        os.chdir(self.work)

    def tearDown(self):
        os.chdir(self.cwd)
        tempfile.tempdir = self._old_tempdir
        for d in (self.tmp, self.work):
            for dirpath, dirs, files in os.walk(d, topdown=False):
                for f in files:
                    os.remove(os.path.join(dirpath, f))
                for x in dirs:
                    os.rmdir(os.path.join(dirpath, x))
            os.rmdir(d)

    def procedural_world(self):
        w = R.new_world("Procedural")
        tree = w.node_tree
        bg = tree.nodes["Background"]
        grad = tree.nodes.new('ShaderNodeTexGradient')
        tree.links.new(grad.outputs["Color"], bg.inputs["Color"])
        self.scene.world = w
        return w

    def assertNothingWritten(self):
        left = [os.path.join(dp, f) for d in (self.tmp, self.work) for dp, _d, fs in os.walk(d) for f in fs]
        left += [os.path.join(self.tmp, x) for x in os.listdir(self.tmp)]
        self.assertEqual(left, [])
        self.assertEqual(os.listdir(self.work), [])

    def test_render_world_leaves_no_files(self):
        """Every temporary folder render_world makes is gone afterwards (recorded here: other processes on the
        machine make prt_world_ folders in the system temp folder at the same time)."""
        self.procedural_world()
        made = []
        mkdtemp = tempfile.mkdtemp

        def recording(*a, **kw):
            made.append(mkdtemp(*a, **kw))
            return made[-1]
        tempfile.mkdtemp = recording
        self.addCleanup(setattr, tempfile, "mkdtemp", mkdtemp)
        px = self.world.render_world(self.scene, width=16, samples=1)
        self.assertEqual(px.shape, (8, 16, 3))
        self.assertNothingWritten()
        self.assertEqual([d for d in made if os.path.exists(d)], [])
        self.assertNotIn("PRT World Render", [s.name for s in self.bpy.data.scenes])
        self.assertFalse([i.name for i in self.bpy.data.images if "world" in i.name.lower()])

    def test_render_world_failure_leaves_no_files(self):
        self.procedural_world()
        orig = self.world.image_pixels

        def boom(*a, **kw):
            raise RuntimeError("injected failure after the render was written")
        self.world.image_pixels = boom
        try:
            with self.assertRaises(RuntimeError):
                self.world.render_world(self.scene, width=16, samples=1)
        finally:
            self.world.image_pixels = orig
        self.assertNothingWritten()
        self.assertEqual([s.name for s in self.bpy.data.scenes], [self.scene.name])
        self.assertEqual([c.name for c in self.bpy.data.cameras], [])

    def test_operators_write_no_files(self):
        """Every operator run in a scene with a procedural world: no file appears in the cwd or the temp dir."""
        self.procedural_world()
        self.scene.prt.render_resolution = 16
        self.scene.prt.render_samples = 1
        ob = R.ico("Sphere")
        R.select_only([ob])
        path = os.path.join(harness.tmp_path("robust_security_sky.exr"))
        R.write_hdri(path, R.sky_pixels())
        k = self.scene.prt.time_keys.add()
        k.frame, k.filepath = 1, path
        for op, kw in (("world_to_sh", dict(order=2)), ("bake_transfer", dict(order=2, samples=4)),
                       ("apply_lighting", {}), ("setup_shading", {}), ("keyframe_lighting", dict(frame=3)),
                       ("key_daytime", dict(order=2)), ("remove_shading", {}), ("clear_transfer", {}),
                       ("load_hdri", dict(filepath=path, order=2))):
            with self.subTest(op=op):
                out = R.run_op(op, **kw)
                self.assertEqual(out.status, 'FINISHED', out)
                self.assertNothingWritten()


if __name__ == "__main__":
    unittest.main()

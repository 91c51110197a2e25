"""The extension itself: manifest, registration, the built zip installed the way a user installs it, layout rules."""

import ast
import glob
import os
import shutil
import subprocess
import sys
import tempfile
import textwrap
import unittest
import zipfile

import harness

ROOT = harness.ROOT


class TestRegistration(unittest.TestCase):
    @classmethod
    def setUpClass(cls):
        cls.addon = harness.ensure_addon()
        import bpy
        cls.bpy = bpy

    def test_operators_under_prt(self):
        for name in ("world_to_sh", "load_hdri"):
            with self.subTest(op=name):
                self.assertTrue(hasattr(self.bpy.ops.prt, name), name)
                # get_rna_type raises for an operator that is not registered
                self.bpy.ops.prt.__getattr__(name).get_rna_type()

    def test_panels_in_prt_tab(self):
        panels = [c for c in self.bpy.types.Panel.__subclasses__() if c.__module__.startswith(harness.MODULE)]
        self.assertTrue(panels)
        for p in panels:
            with self.subTest(panel=p.__name__):
                self.assertEqual(p.bl_category, "PRT")
                self.assertEqual(p.bl_space_type, 'VIEW_3D')
                self.assertEqual(p.bl_region_type, 'UI')

    def test_scene_settings(self):
        scene = harness.reset()
        self.assertEqual(scene.prt.order, 3)
        self.assertEqual(tuple(scene.prt.env_rotation), (0.0, 0.0, 0.0))

    def test_unregister_register_roundtrip(self):
        import addon_utils
        addon_utils.disable(harness.MODULE, default_set=True)
        self.assertFalse(hasattr(self.bpy.types.Scene, "prt"))
        addon_utils.enable(harness.MODULE, default_set=True)
        self.assertTrue(hasattr(self.bpy.types.Scene, "prt"))
        self.assertTrue(hasattr(self.bpy.ops.prt, "world_to_sh"))


class TestManifestAndBuild(unittest.TestCase):
    def test_manifest_fields(self):
        try:
            import tomllib
        except ImportError:  # Blender's Python is 3.11: tomllib exists
            self.skipTest("no tomllib")
        with open(os.path.join(ROOT, "blender_manifest.toml"), "rb") as f:
            m = tomllib.load(f)
        self.assertEqual(m["id"], "prt_bake")
        self.assertEqual(m["name"], "PRT Bake")
        self.assertEqual(m["type"], "add-on")
        self.assertEqual(m["blender_version_min"], "4.2.0")
        self.assertTrue(any("GPL" in lic for lic in m["license"]))
        self.assertLessEqual(len(m["tagline"]), 64)
        self.assertNotIn("permissions", m, "the add-on uses no permission")
        for pat in ("/tests/", "/bench/", "/tools/", "/.ci/", "/docs/"):
            self.assertIn(pat, m["build"]["paths_exclude_pattern"])

    def test_build_validate_and_install_zip(self):
        """Build the zip, then install it in a fresh Blender (own user resources) as a user does."""
        out = tempfile.mkdtemp(prefix="prt_dist_")
        self.addCleanup(shutil.rmtree, out, True)
        build = subprocess.run([sys.executable, os.path.join(ROOT, "tools", "build.py"), "--output-dir", out],
                               capture_output=True, text=True, cwd=ROOT)
        self.assertEqual(build.returncode, 0, build.stdout + build.stderr)
        zip_path = build.stdout.strip().splitlines()[-1]
        names = zipfile.ZipFile(zip_path).namelist()
        self.assertIn("blender_manifest.toml", names)
        self.assertIn("__init__.py", names)
        self.assertIn("sh/__init__.py", names)
        self.assertFalse([n for n in names if n.startswith(("tests/", "bench/", "tools/", ".ci/", ".venv/", "docs/"))],
                         names)
        # The glTF viewer (docs/viewer.md): the page and its bundle (built by tools/build.py when npm is here), not
        # its sources, node_modules or source map.
        self.assertIn("viewer/index.html", names)
        if shutil.which("npm"):
            self.assertIn("viewer/dist/viewer.js", names)
        self.assertFalse([n for n in names if n.startswith(("viewer/node_modules/", "viewer/src/"))
                          or n.endswith(".map")], names)
        script = textwrap.dedent(f"""
            import bpy, sys
            r = bpy.ops.extensions.package_install_files(filepath={zip_path!r}, repo='user_default',
                                                         enable_on_install=True)
            assert r == {{'FINISHED'}}, r
            import addon_utils
            assert "bl_ext.user_default.prt_bake" in {{a.module for a in bpy.context.preferences.addons}}
            assert hasattr(bpy.ops.prt, "world_to_sh")
            bpy.ops.prt.world_to_sh.get_rna_type()
            print("INSTALLED-OK")
        """)
        user = tempfile.mkdtemp(prefix="prt_user_")
        self.addCleanup(shutil.rmtree, user, True)
        env = dict(os.environ, BLENDER_USER_RESOURCES=user)
        run = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, env=env)
        self.assertIn("INSTALLED-OK", run.stdout, run.stdout[-3000:] + run.stderr[-3000:])
        # The bundled Embree wheel of this platform (Linux x64 here) is installed beside the extensions.
        self.assertTrue([n for n in names if n.startswith("wheels/embreex-") and "manylinux" in n], names)
        site = glob.glob(os.path.join(user, "extensions", ".local", "lib", "python3.*", "site-packages", "embreex"))
        self.assertTrue(site and os.path.exists(os.path.join(site[0], "__init__.py")), site)


class TestLayout(unittest.TestCase):
    def test_sh_imports_without_bpy(self):
        code = ("import sys; sys.path.insert(0, sys.argv[1]); import sh; "
                "assert 'bpy' not in sys.modules and 'mathutils' not in sys.modules; print(sh.basis.__doc__ is not None)")
        run = subprocess.run([sys.executable, "-c", code, ROOT], capture_output=True, text=True)
        self.assertEqual(run.returncode, 0, run.stderr)

    def _imports(self, folder):
        for dirpath, _dirs, files in os.walk(os.path.join(ROOT, folder)):
            for f in files:
                if f.endswith(".py"):
                    path = os.path.join(dirpath, f)
                    tree = ast.parse(open(path).read(), path)
                    for node in ast.walk(tree):
                        if isinstance(node, ast.Import):
                            for a in node.names:
                                yield path, 0, a.name
                        elif isinstance(node, ast.ImportFrom):
                            yield path, node.level, node.module or ""

    def test_sh_is_pure_numpy(self):
        allowed = set(sys.stdlib_module_names) | {"numpy", "OpenEXR", "Imath"}
        for path, level, mod in self._imports("sh"):
            with self.subTest(path=os.path.relpath(path, ROOT), mod=mod):
                if level == 0:
                    self.assertIn(mod.split(".")[0], allowed)
                else:
                    self.assertEqual(level, 1, "sh/ must not import from outside sh/")

    def test_addon_uses_relative_imports(self):
        own = {"sh", "bake", "operators", "ui", "prt_bake"}
        for folder in ("bake", "operators", "ui"):
            for path, level, mod in self._imports(folder):
                if level == 0:
                    with self.subTest(path=os.path.relpath(path, ROOT), mod=mod):
                        self.assertNotIn(mod.split(".")[0], own)


if __name__ == "__main__":
    unittest.main()

"""Register the add-on from this checkout the way Blender does, for tests.

An extensions repository (module ``prt_dev``) points at a temporary folder holding a link named ``prt_bake`` to the
repository root, so the clone's folder name does not matter. ``BLENDER_USER_RESOURCES`` goes to a temporary folder
when bpy has not been imported yet (under a real Blender binary it is already set up; nothing is saved in background).

Works under pytest, under ``python -m unittest`` and inside a Blender binary (tests/run_blender.py).
"""

import importlib
import os
import shutil
import sys
import tempfile

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
TESTS = os.path.join(ROOT, "tests")
DATA = os.path.join(TESTS, "data")
ADDON_ID = "prt_bake"
REPO_MODULE = "prt_dev"
MODULE = f"bl_ext.{REPO_MODULE}.{ADDON_ID}"

for _p in (ROOT, TESTS):
    if _p not in sys.path:
        sys.path.insert(0, _p)

_TMP = None
_addon = None


def _tmpdir():
    global _TMP
    if _TMP is None:
        _TMP = tempfile.mkdtemp(prefix="prt_tests_")
        import atexit
        atexit.register(shutil.rmtree, _TMP, True)
    return _TMP


def tmp_path(name):
    """A path inside the session's temporary folder."""
    return os.path.join(_tmpdir(), name)


def import_bpy():
    if "bpy" not in sys.modules:
        res = os.path.join(_tmpdir(), "user_resources")
        os.makedirs(res, exist_ok=True)
        os.environ.setdefault("BLENDER_USER_RESOURCES", res)
    import bpy
    return bpy


def ensure_addon():
    """Register and enable the add-on once per process; return its top-level module."""
    global _addon
    if _addon is not None:
        return _addon
    bpy = import_bpy()
    import addon_utils

    repo_dir = os.path.join(_tmpdir(), "repo")
    os.makedirs(repo_dir, exist_ok=True)
    link = os.path.join(repo_dir, ADDON_ID)
    if not os.path.exists(link):
        os.symlink(ROOT, link)
    repos = bpy.context.preferences.extensions.repos
    if not any(r.module == REPO_MODULE for r in repos):
        repos.new(name=REPO_MODULE, module=REPO_MODULE, custom_directory=repo_dir, source='USER')

    def fail(ex):
        raise ex

    addon_utils.enable(MODULE, default_set=True, handle_error=fail)
    _addon = importlib.import_module(MODULE)
    return _addon


def addon_module(name):
    """A submodule of the registered add-on, e.g. addon_module('bake.lighting.world')."""
    ensure_addon()
    return importlib.import_module(f"{MODULE}.{name}")


def reset(automatic=False):
    """An empty scene, keeping the registered add-on (read_factory_settings would drop the repo).

    A new scene's settings are the automatic flow (Auto Order, Split Sun); the suite's tests are written against the
    fixed settings they pass, so unless ``automatic`` they start with Auto Order, Split Sun, Denoise and Auto Samples off, 256 samples
    and Target Vertices with light maps at Resolution, not a texel density (tests/test_defaults.py checks the automatic
    defaults themselves)."""
    bpy = import_bpy()
    bpy.ops.wm.read_homefile(use_empty=True)
    scene = bpy.context.scene
    if not automatic:
        scene.prt.auto_order = False
        scene.prt.split_sun = False
        scene.prt.bake_denoise = False
        scene.prt.bake_auto_samples = False
        scene.prt.bake_samples = 256      # the fixed samples the suite's thresholds were set with
        scene.prt.bake_target = 'VERTICES'
        scene.prt.bake_texel_density = 0.0
    return scene


class CapturedOutput:
    """The process's stdout and stderr (file descriptors 1 and 2, where Blender and Cycles log) into ``text`` while
    inside ``with`` (Python's own ``print`` goes there too)."""

    def __enter__(self):
        sys.stdout.flush()
        sys.stderr.flush()
        self._file = tempfile.TemporaryFile(mode="w+b")
        self._saved = [os.dup(1), os.dup(2)]
        os.dup2(self._file.fileno(), 1)
        os.dup2(self._file.fileno(), 2)
        return self

    def __exit__(self, *exc):
        sys.stdout.flush()
        sys.stderr.flush()
        for fd, saved in zip((1, 2), self._saved):
            os.dup2(saved, fd)
            os.close(saved)
        self._file.seek(0)
        self.text = self._file.read().decode(errors="replace")
        self._file.close()

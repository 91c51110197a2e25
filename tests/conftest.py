# Puts the repository root and tests/ on sys.path (pytest runs with --import-mode=importlib because the repository
# root is itself a package: the add-on's __init__.py).
import os
import sys

_here = os.path.dirname(os.path.abspath(__file__))
for _p in (os.path.dirname(_here), _here):
    if _p not in sys.path:
        sys.path.insert(0, _p)


# bpy 4.2 as a Python module crashes (SIGSEGV) while the interpreter shuts down after any glTF export, Blender's own
# exporter with no add-on involved: `import bpy; addon_utils.enable('io_scene_gltf2'); bpy.ops.export_scene.gltf(...)`
# and exit. Every test has run and pytest has printed its summary by then, but the crash turns the run's exit status
# into -11. So on Blender before 4.3, once the exporter was loaded, the session ends with os._exit and pytest's own
# status (after flushing the output and removing the tests' temporary folder). 5.0 exits cleanly.
_STATUS = {}


def pytest_sessionfinish(session, exitstatus):
    _STATUS["code"] = int(exitstatus)


def _exporter_crashes_at_exit():
    bpy = sys.modules.get("bpy")
    return bpy is not None and tuple(bpy.app.version) < (4, 3, 0) and "io_scene_gltf2" in sys.modules


def pytest_unconfigure(config):
    if "code" in _STATUS and _exporter_crashes_at_exit():
        harness = sys.modules.get("harness")
        if harness is not None and getattr(harness, "_TMP", None):
            import shutil
            shutil.rmtree(harness._TMP, True)
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(_STATUS["code"])

"""Run the test suite inside Blender's Python, or under plain Python with the bpy module.

    blender -b --factory-startup --python tests/run_blender.py [-- -k pattern]
    python tests/run_blender.py [-k pattern]

Uses pytest when it is importable, else unittest discovery (the tests are unittest.TestCase classes).
Exits non-zero when anything fails.
"""

import os
import sys
import unittest

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(HERE)
for p in (ROOT, HERE):
    if p not in sys.path:
        sys.path.insert(0, p)

import harness  # noqa: E402  (sets BLENDER_USER_RESOURCES before bpy is imported under plain Python)

harness.import_bpy()


def main():
    args = sys.argv[sys.argv.index("--") + 1:] if "--" in sys.argv else sys.argv[1:]
    try:
        import pytest
    except ImportError:
        pytest = None
    if pytest is not None:
        return int(pytest.main(["-c", os.path.join(HERE, "pytest.ini"), "--rootdir", HERE, HERE, *args]))
    pattern = None
    if "-k" in args:
        pattern = args[args.index("-k") + 1]
    suite = unittest.defaultTestLoader.discover(HERE, pattern="test_*.py", top_level_dir=HERE)
    if pattern:
        def keep(s):
            out = unittest.TestSuite()
            for t in s:
                if isinstance(t, unittest.TestSuite):
                    out.addTests(keep(t))
                elif pattern in t.id():
                    out.addTest(t)
            return out
        suite = keep(suite)
    result = unittest.TextTestRunner(verbosity=2).run(suite)
    return 0 if result.wasSuccessful() else 1


if __name__ == "__main__":
    code = main()
    sys.stdout.flush()
    # os._exit: Blender's own exit path would otherwise ignore the status of a --python script.
    os._exit(code)

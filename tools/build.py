"""Validate the extension source, build the zip a user installs, and validate the zip.

Run with a Python that has the bpy module (tools/dev.py build does), or inside Blender:
    python tools/build.py [--output-dir dist]
Blender's own equivalent: blender --command extension validate / build --source-dir . --output-dir dist
"""

import argparse
import glob
import importlib
import os
import sys

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def _cli(args):
    import bpy  # noqa: F401  (makes Blender's bundled add-ons importable)
    importlib.import_module("bl_pkg")
    from bl_pkg import bl_extension_cli
    code = bl_extension_cli.cli_extension_handler(list(args))
    sys.stdout.flush()
    return code


def validate(path):
    """Validate a source folder or a built zip; returns the command's exit code (0 = valid)."""
    return _cli(["validate", path])


def build(output_dir):
    """Validate the source, build the zip into output_dir, validate it; return the zip's path."""
    if validate(ROOT) != 0:
        raise SystemExit("extension validate failed on the source")
    os.makedirs(output_dir, exist_ok=True)
    for old in glob.glob(os.path.join(output_dir, "prt_bake-*.zip")):
        os.remove(old)
    if _cli(["build", "--source-dir", ROOT, "--output-dir", output_dir]) != 0:
        raise SystemExit("extension build failed")
    zips = glob.glob(os.path.join(output_dir, "prt_bake-*.zip"))
    if len(zips) != 1:
        raise SystemExit(f"expected one zip in {output_dir}, found {zips}")
    if validate(zips[0]) != 0:
        raise SystemExit("extension validate failed on the built zip")
    return zips[0]


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--output-dir", default=os.path.join(ROOT, "dist"))
    args = ap.parse_args([a for a in sys.argv[1:] if a != "--"] if "--" not in sys.argv
                         else sys.argv[sys.argv.index("--") + 1:])
    print(build(args.output_dir))


if __name__ == "__main__":
    main()

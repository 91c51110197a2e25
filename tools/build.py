"""Validate the extension source, build the zip a user installs, and validate the zip.

Run with a Python that has the bpy module (tools/dev.py build does), or inside Blender:
    python tools/build.py [--output-dir dist]
Blender's own equivalent: blender --command extension validate / build --source-dir . --output-dir dist
"""

import argparse
import glob
import hashlib
import importlib
import os
import subprocess
import sys

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
WHEEL_DIR = os.path.join(ROOT, "wheels")
# The wheels the manifest bundles (its ``wheels`` list): Embree's binding, unmodified from the package index, for the
# platforms it has wheels for at Blender 4.2-5.0's Python 3.11 (Linux x64, Windows x64, macOS arm64 >= 13; none for
# macOS x64, where the bake casts through Geometry Nodes). (pip platform, file name, sha256).
EMBREEX = "embreex==4.4.0.post1"
WHEELS = (
    ("manylinux_2_28_x86_64", "embreex-4.4.0.post1-cp311-cp311-manylinux_2_27_x86_64.manylinux_2_28_x86_64.whl",
     "2cd0f7d5c6342e6247e31f700761689cae7829454d8c6de0c41e62124a023e1f"),
    ("win_amd64", "embreex-4.4.0.post1-cp311-cp311-win_amd64.whl",
     "3df27becf6a12b59f5a469bc5271622e26387d52a15880edd29aa564246e7176"),
    ("macosx_13_0_arm64", "embreex-4.4.0.post1-cp311-cp311-macosx_13_0_arm64.whl",
     "3ed370224566681071f245bbc5104feebee1354097679ab69cb3a70c94633cb3"),
)


def _sha256(path):
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def fetch_wheels():
    """Download the bundled wheels into ./wheels (pip, from the package index; kept there, not in git) and check
    their hashes; returns their paths."""
    os.makedirs(WHEEL_DIR, exist_ok=True)
    paths = []
    for platform, name, digest in WHEELS:
        path = os.path.join(WHEEL_DIR, name)
        if not os.path.exists(path) or _sha256(path) != digest:
            subprocess.run([sys.executable, "-m", "pip", "download", "--disable-pip-version-check", "-q", "--no-deps",
                            "--only-binary=:all:", "--python-version", "3.11", "--platform", platform,
                            "-d", WHEEL_DIR, EMBREEX], check=True)
        if not os.path.exists(path) or _sha256(path) != digest:
            raise SystemExit(f"{name}: missing or not the pinned wheel (sha256 {digest})")
        paths.append(path)
    return paths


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


def build_viewer():
    """Build the glTF viewer's bundle (viewer/dist/viewer.js: npm ci + esbuild, tools/webviewer.py) so the zip ships
    the page; without Node.js and npm the zip is built without it, saying so."""
    sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
    import webviewer
    bundle, why = webviewer.build_bundle(quiet=True)
    if why:
        print(f"[build] warning: {why}: the zip will not hold the viewer's bundle", file=sys.stderr, flush=True)
    return bundle


def build(output_dir):
    """Fetch the wheels, build the viewer's bundle, validate the source, build the zip into output_dir, validate
    it; return the zip's path."""
    fetch_wheels()
    build_viewer()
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

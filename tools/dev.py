#!/usr/bin/env python3.11
"""One entry point for developers and CI. Creates its own virtual environments, then runs a job.

    python3.11 tools/dev.py demo            # the main job: build, bake and relight a scene (see README)
    python3.11 tools/dev.py test            # the whole suite on bpy 5.0.1, then on bpy 4.2 LTS
                                            # (--side-by-side: both at once)
    python3.11 tools/dev.py test --blender 5.0.1 -- -k world   # one Blender, extra pytest arguments
    python3.11 tools/dev.py bench [name]    # benchmarks under bench/ (prints numbers); `bench cycles` for the
                                            # long speed-against-error run against Cycles
    python3.11 tools/dev.py build           # validate, build dist/prt_bake-<version>.zip, validate the zip
    python3.11 tools/dev.py viewer FILE.glb # serve the glTF viewer (viewer/, docs/viewer.md) and FILE.glb locally
    python3.11 tools/dev.py mutants [NAME]  # one-line bugs the suite must catch (tools/mutants.py, docs/testing.md);
                                            # --list prints them; not in CI (about 3 minutes)

Virtual environments live in .venv/bpy-<version> (pinned bpy from PyPI, numpy, OpenEXR, and test-only packages),
created on first use and reused while the pins are unchanged.
"""

import argparse
import os
import subprocess
import sys
import threading
import time

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
BLENDERS = ("5.0.1", "4.2.23")          # Blender 5.0 and the newest 4.2 LTS on PyPI
RUNTIME = ["numpy==1.26.4", "OpenEXR==3.5.3",   # numpy 1.26.4 is what both Blenders bundle
           "embreex==4.4.0.post1"]               # the bake's ray engine (the extension bundles its wheels: tools/build.py)
TESTING = ["pytest==9.2.0", "scipy==1.17.1",     # scipy is a test-only oracle
           "matplotlib==3.10.8"]                 # the benchmark's plot (bench/bench_cycles.py)


def venv_python(version):
    return os.path.join(ROOT, ".venv", f"bpy-{version}", "bin", "python")


def ensure_venv(version):
    """Create (or update) .venv/bpy-<version> with the pinned packages; return its python."""
    if sys.version_info[:2] != (3, 11):
        raise SystemExit(f"the bpy {version} wheel needs Python 3.11; run this script with python3.11 "
                         f"(this is {sys.version.split()[0]})")
    env_dir = os.path.join(ROOT, ".venv", f"bpy-{version}")
    py = venv_python(version)
    pins = [f"bpy=={version}", *RUNTIME, *TESTING]
    stamp = os.path.join(env_dir, ".prt-pins")
    want = "\n".join(pins)
    if os.path.exists(py) and os.path.exists(stamp) and open(stamp).read() == want:
        return py
    print(f"[dev] setting up {env_dir} ({', '.join(pins)})", flush=True)
    if not os.path.exists(py):
        subprocess.run([sys.executable, "-m", "venv", env_dir], check=True)
    subprocess.run([py, "-m", "pip", "install", "--disable-pip-version-check", "-q", *pins], check=True)
    with open(stamp, "w") as f:
        f.write(want)
    return py


def run(py, args, **kw):
    print("[dev] $", os.path.relpath(py, ROOT), *args, flush=True)
    return subprocess.run([py, *args], cwd=ROOT, **kw).returncode


def cmd_test(opts, extra):
    """The suite on each Blender, one after the other; ``--side-by-side`` runs them at once, each into its own log
    printed when it ends. Not the default: on this 2-core machine the pair took 951 s (5.0.1), and 4.2.23 was a
    third through after 1,200 s, side by side, against about 470 s + 440 s one after the other, Eevee's software GL
    (Mesa llvmpipe) in two processes at once being many times slower than in one."""
    versions = BLENDERS if opts.blender == "all" else (opts.blender,)
    viewer_setup()
    pys = {v: ensure_venv(v) for v in versions}
    run(pys[versions[0]], ["-c", "import sys; sys.path.insert(0, 'tools'); import build; build.fetch_wheels()"])
    args = ["-m", "pytest", "-c", "tests/pytest.ini", "--rootdir", "tests", "tests", *extra]
    if not opts.side_by_side or len(versions) == 1:
        results = {}
        for v in versions:
            t0 = time.time()
            results[v] = (run(pys[v], args), time.time() - t0)
    else:
        results = _side_by_side(pys, args)
    print("\n[dev] test summary")
    for v, (code, secs) in results.items():
        print(f"[dev]   bpy {v}: {'passed' if code == 0 else f'FAILED (exit {code})'} in {secs:.0f} s")
    return 0 if all(c == 0 for c, _ in results.values()) else 1


def _side_by_side(pys, args):
    """Run ``args`` under every python of ``pys`` at once, each into its own log; print each log as its run ends.
    Returns {version: (exit code, seconds)}."""
    import tempfile
    logs = tempfile.mkdtemp(prefix="prt_test_logs_")
    procs, t0 = {}, time.time()
    for v, py in pys.items():
        path = os.path.join(logs, f"bpy-{v}.log")
        print(f"[dev] $ {os.path.relpath(py, ROOT)} {' '.join(args)}  > {path}", flush=True)
        procs[v] = (subprocess.Popen([py, *args], cwd=ROOT, stdout=open(path, "w"), stderr=subprocess.STDOUT), path)
    results, waiting = {}, dict(procs)
    while waiting:
        for v, (proc, path) in list(waiting.items()):
            if proc.poll() is None:
                continue
            results[v] = (proc.returncode, time.time() - t0)
            del waiting[v]
            print(f"\n[dev] ---- bpy {v}: exit {proc.returncode} after {results[v][1]:.0f} s; its log:", flush=True)
            with open(path) as f:
                sys.stdout.write(f.read())
            sys.stdout.flush()
        time.sleep(1.0)
    return {v: results[v] for v in pys}


def cmd_demo(opts, extra):
    py = ensure_venv(BLENDERS[0] if opts.blender == "all" else opts.blender)
    viewer_setup()
    return run(py, ["tools/demo.py", *extra])


LONG_BENCHES = ("bench_cycles", "bench_room", "bench_relight", "bench_glossy", "bench_glossy_bars", "bench_scale",
                "bench_scan", "bench_lobes", "bench_gltf")


def cmd_bench(opts, extra):
    py = ensure_venv(BLENDERS[0] if opts.blender == "all" else opts.blender)
    # The long runs against Cycles (bench_cycles ~20 minutes, bench_room and bench_relight a few) run only when
    # named: tools/dev.py bench cycles
    names = extra or sorted(f[:-3] for f in os.listdir(os.path.join(ROOT, "bench"))
                            if f.startswith("bench_") and f.endswith(".py") and f[:-3] not in LONG_BENCHES)
    code = 0
    for name in names:
        name = name if name.startswith("bench_") else f"bench_{name}"
        code |= run(py, [os.path.join("bench", name.removesuffix(".py") + ".py")])
    return code


def viewer_setup():
    """The viewer's bundle (npm ci + esbuild when needed) and Chromium (apt-get when missing and root), for the
    tests and the demo: missing pieces are reported here and the browser tests skip naming them."""
    sys.path.insert(0, os.path.join(ROOT, "tools"))
    import webviewer
    _bundle, why = webviewer.build_bundle()
    if why:
        print(f"[dev] viewer: {why}; the viewer's browser tests will skip", flush=True)
    _browser, why = webviewer.chromium()
    if why:
        print(f"[dev] viewer: {why}; the viewer's browser tests will skip", flush=True)


def cmd_viewer(opts, extra):
    sys.path.insert(0, os.path.join(ROOT, "tools"))
    import webviewer
    ap = argparse.ArgumentParser(prog="tools/dev.py viewer", description="serve the glTF viewer and a .glb locally")
    ap.add_argument("file", help="a .glb written by PRT Bake's glTF export")
    ap.add_argument("--port", type=int, default=8000)
    args = ap.parse_args(extra)
    if not os.path.isfile(args.file):
        raise SystemExit(f"no such file: {args.file}")
    _bundle, why = webviewer.build_bundle()
    if why:
        raise SystemExit(why)
    server, base = webviewer.serve([args.file], port=args.port)
    print(f"[dev] the viewer: {webviewer.page_url(base, args.file)}  (Ctrl+C stops)", flush=True)
    try:
        threading.Event().wait()
    except KeyboardInterrupt:
        server.shutdown()
    return 0


def cmd_build(opts, extra):
    py = ensure_venv(BLENDERS[0] if opts.blender == "all" else opts.blender)
    return run(py, ["tools/build.py", *extra])


def cmd_mutants(opts, extra):
    py = ensure_venv(BLENDERS[0])          # the mutants' tests run on bpy 5.0.1
    return run(py, ["tools/mutants.py", "--python", py, *extra])


def main():
    ap = argparse.ArgumentParser(description="PRT Bake developer commands (sets up its own virtual environments)")
    ap.add_argument("command", choices=("test", "demo", "bench", "build", "mutants", "setup", "viewer"))
    ap.add_argument("--blender", default="all", choices=("all", *BLENDERS),
                    help="which bpy version(s) to use (default: all for test, the newest otherwise)")
    ap.add_argument("--side-by-side", action="store_true",
                    help="test: run the Blenders' suites at once (slower here: Eevee's software GL)")
    args, extra = ap.parse_known_args()
    extra = [a for a in extra if a != "--"]
    if args.command == "setup":
        for v in (BLENDERS if args.blender == "all" else (args.blender,)):
            ensure_venv(v)
        return 0
    return {"test": cmd_test, "demo": cmd_demo, "bench": cmd_bench, "build": cmd_build,
            "mutants": cmd_mutants, "viewer": cmd_viewer}[args.command](args, extra)


if __name__ == "__main__":
    sys.exit(main())

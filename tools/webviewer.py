"""The glTF viewer's build and browser set-up (viewer/, docs/viewer.md): no bpy, the standard library only.

- :func:`build_bundle`: ``npm ci`` in viewer/ (three.js and esbuild pinned in viewer/package-lock.json) when its
  node_modules is missing or older than the lock file, then esbuild bundles viewer/src into viewer/dist/viewer.js
  when a source is newer than the bundle. Returns the bundle's path, or None with the reason when Node/npm is
  missing.
- :func:`chromium`: the browser the tests and the demo drive (Debian's ``chromium``), installing it with apt-get
  when missing and this process may (root, apt-get present); None and the reason otherwise.
- :func:`serve`: a local HTTP server for viewer/ and one .glb (``tools/dev.py viewer FILE.glb``).
"""

import functools
import http.server
import os
import shutil
import socketserver
import subprocess
import threading
import urllib.parse

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
VIEWER = os.path.join(ROOT, "viewer")
BUNDLE = os.path.join(VIEWER, "dist", "viewer.js")
CHROMIUM_PATHS = ("/usr/bin/chromium", "/usr/bin/chromium-browser", "/usr/bin/google-chrome")


def _newest(folder):
    t = 0.0
    for dirpath, _dirs, files in os.walk(folder):
        for f in files:
            t = max(t, os.path.getmtime(os.path.join(dirpath, f)))
    return t


def node_modules_ready():
    stamp = os.path.join(VIEWER, "node_modules", ".package-lock.json")
    return os.path.exists(stamp) and os.path.getmtime(stamp) >= os.path.getmtime(
        os.path.join(VIEWER, "package-lock.json"))


def build_bundle(quiet=False):
    """(path of viewer/dist/viewer.js, None) after building it when needed, or (None, reason)."""
    npm = shutil.which("npm")
    if npm is None or shutil.which("node") is None:
        return None, "Node.js and npm are not installed (the viewer's bundle needs them: apt-get install nodejs npm)"
    out = None if not quiet else subprocess.DEVNULL
    if not node_modules_ready():
        print("[viewer] npm ci (three.js, esbuild, playwright-core: viewer/package-lock.json)", flush=True)
        r = subprocess.run([npm, "ci", "--no-audit", "--no-fund"], cwd=VIEWER, stdout=out)
        if r.returncode != 0:
            return None, f"npm ci failed in {VIEWER} (exit {r.returncode})"
    if not os.path.exists(BUNDLE) or os.path.getmtime(BUNDLE) < max(
            _newest(os.path.join(VIEWER, "src")), os.path.getmtime(os.path.join(VIEWER, "package-lock.json"))):
        r = subprocess.run([npm, "run", "--silent", "build"], cwd=VIEWER, stdout=out)
        if r.returncode != 0 or not os.path.exists(BUNDLE):
            return None, f"the viewer's bundle failed to build (npm run build in {VIEWER}, exit {r.returncode})"
    return BUNDLE, None


def chromium(install=True):
    """(path of a Chromium binary, None) or (None, reason). Installs Debian's chromium with apt-get when missing,
    ``install`` and running as root with apt-get available."""
    for p in CHROMIUM_PATHS:
        if os.path.exists(p):
            return p, None
    apt = shutil.which("apt-get")
    if install and apt and hasattr(os, "geteuid") and os.geteuid() == 0:
        print("[viewer] apt-get install -y chromium (the viewer's browser tests)", flush=True)
        env = dict(os.environ, DEBIAN_FRONTEND="noninteractive")
        r = subprocess.run([apt, "install", "-y", "-q", "chromium"], env=env, stdout=subprocess.DEVNULL)
        if r.returncode != 0:
            subprocess.run([apt, "update", "-q"], env=env, stdout=subprocess.DEVNULL)
            subprocess.run([apt, "install", "-y", "-q", "chromium"], env=env, stdout=subprocess.DEVNULL)
        for p in CHROMIUM_PATHS:
            if os.path.exists(p):
                return p, None
    return None, ("Chromium is not installed (/usr/bin/chromium: apt-get install chromium, as root; "
                  "tools/dev.py test installs it when it can)")


class _Handler(http.server.SimpleHTTPRequestHandler):
    """viewer/ at /, the .glb files named at /files/<name>; quiet."""

    files = {}

    def translate_path(self, path):
        p = urllib.parse.urlparse(path).path
        if p.startswith("/files/"):
            name = urllib.parse.unquote(p[len("/files/"):])
            if name in self.files:
                return self.files[name]
            return os.path.join(VIEWER, "__missing__")
        return super().translate_path(path)

    def end_headers(self):
        self.send_header("Cache-Control", "no-store")
        super().end_headers()

    def log_message(self, *args):
        pass


def serve(files=(), port=0, directory=VIEWER):
    """Start serving viewer/ (or another build of it, ``directory``) and ``files`` (paths) on 127.0.0.1 in a
    thread; returns (server, base URL). Each file is at <base>/files/<its name>; stop with ``server.shutdown()``."""
    mapping = {os.path.basename(f): os.path.abspath(f) for f in files}
    handler = type("Handler", (_Handler,), {"files": mapping})
    handler = functools.partial(handler, directory=directory)
    server = socketserver.ThreadingTCPServer(("127.0.0.1", port), handler)
    server.daemon_threads = True
    threading.Thread(target=server.serve_forever, daemon=True).start()
    return server, f"http://127.0.0.1:{server.server_address[1]}"


def page_url(base, glb):
    return f"{base}/index.html?file=files/{urllib.parse.quote(os.path.basename(glb))}"


DRIVER = os.path.join(ROOT, "tests", "viewer_driver.mjs")


def drive(url, steps, browser, timeout=300, viewport=(1280, 800), settle=False):
    """Open ``url`` in headless ``browser`` (tests/viewer_driver.mjs, playwright-core) and run ``steps``; returns
    the driver's JSON ({"ready": load seconds, "results": [...], "console": [...]}); raises RuntimeError on a
    driver or page error."""
    import json
    job = dict(chromium=browser, url=url, steps=list(steps), viewport=list(viewport), settle=settle)
    r = subprocess.run([shutil.which("node") or "node", DRIVER, json.dumps(job)], capture_output=True, text=True,
                       timeout=timeout, cwd=ROOT)
    lines = [ln for ln in r.stdout.splitlines() if ln.startswith("{")]
    if r.returncode != 0 or not lines:
        raise RuntimeError(f"viewer driver failed (exit {r.returncode}): {r.stdout[-2000:]} {r.stderr[-2000:]}")
    out = json.loads(lines[-1])
    if out.get("error"):
        raise RuntimeError(f"viewer: {out['error']}\n" + "\n".join(out.get("console", [])[-20:]))
    return out


def ready():
    """(bundle, browser, None) when the viewer can run here, else (None, None, reason)."""
    bundle, why = build_bundle(quiet=True)
    if why:
        return None, None, why
    browser, why = chromium(install=False)
    if why:
        return None, None, why
    return bundle, browser, None


def screenshot(glb, png, size, frame=None, exposure=1.0, browser=None):
    """The viewer's picture of ``glb`` from its camera at ``size`` (w, h) (at ``frame`` of its daytime keys) into
    ``png``: (the driver's result: load seconds and frame time, None) or (None, why it could not run)."""
    if browser is None:
        _bundle, browser, why = ready()
        if why:
            return None, why
    server, base = serve([glb])
    try:
        steps = ([{"op": "frame", "frame": frame}] if frame is not None else []) + [
            {"op": "screenshot", "out": os.path.abspath(png)}, {"op": "benchmark", "frames": 30}]
        url = page_url(base, glb) + f"&w={size[0]}&h={size[1]}&exposure={exposure}&bare"
        return drive(url, steps, browser), None
    finally:
        server.shutdown()

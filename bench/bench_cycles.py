"""Speed against error: PRT transfer bakes against Cycles reference bakes.

    .venv/bpy-5.0.1/bin/python bench/bench_cycles.py            # full run, writes bench/results/
    .venv/bpy-5.0.1/bin/python bench/bench_cycles.py --quick    # CI smoke run (tiny scenes, few settings)
    options: --out DIR (default bench/results; --quick: bench/out/quick), --cache DIR (default bench/cache),
             --no-cache, --scenes a,b, --hdris a,b

What it measures, for each scene (bench/scenes.py) and bundled HDRI (tests/data/hdri):

- PRT: for each mode (UNSHADOWED, SHADOWED, INTERREFLECTED with 3 bounces), SH order and samples (rays per vertex),
  a real bake (``transfer.bake`` with its attribute write): wall time, rays/s, peak memory (growth of the process'
  peak resident set during the bake: VmHWM after the bake minus VmRSS before it, with the peak reset through
  /proc/self/clear_refs; tracemalloc peak where that is not available), and the per-vertex error of
  ``vertex_store.vertex_lighting(T, meta, lighting.scene_lighting(scene))`` (what prt.apply_lighting writes) against a
  Cycles reference. The bake does not depend on the HDRI: one bake is evaluated under every HDRI.
- Floor: the error of the ideal transfer at each order (a bake with many rays, truncated to each order), which
  separates SH truncation (plus what per-vertex transfer cannot represent) from sampling noise.
- The automatic flow (what the panel's defaults do), per HDRI and mode: Convert World with Auto Order and Split
  Sun, Bake Transfer with the automatic order, adaptive samples, Denoise (Target Vertices), Apply Lighting: its
  error, order, suns and bake time, a line of the summary and a star on the plot.
- Cycles reference: Diffuse bake without Color into a FLOAT_COLOR POINT attribute, pass_filter {'DIRECT'}
  (UNSHADOWED, SHADOWED) or {'DIRECT', 'INDIRECT'} (INTERREFLECTED; diffuse bounces = PRT bounces), no denoising,
  no adaptive sampling, no clamping. The mean of two bakes with different seeds; its noise (relative RMS of the
  mean's own error) is estimated as RMS(a - b) / 2 / RMS(ref). Cycles bakes one joined copy of the objects of interest
  (one bake session; Blender's bake costs ~1.2 s of setup per object, which joining avoids).
- Cycles' own speed against error: bakes at 1..256 spp (another seed) against the reference.
- Relighting: 24 lightings (the HDRI turned about Z in 15 degree steps through a world Mapping node). PRT:
  bpy.ops.prt.world_to_sh (conversion, storage, node-group update) + bpy.ops.prt.apply_lighting per lighting. Cycles:
  24 bakes at the smallest spp of its curve whose error is at most PRT's.

Error measures (over the evaluated vertices v of the objects of interest, RGB lighting x_v, reference r_v):
  rel RMS = sqrt(mean_v |x_v - r_v|^2) / sqrt(mean_v |r_v|^2)       (|.| = Euclidean norm over RGB)
  MAE rel = mean_{v,c} |x_vc - r_vc| / mean_{v,c} |r_vc|            (over vertices and channels)

Cycles results (arrays and times) are cached in --cache, keyed by the scene geometry, HDRI file, settings and
Blender version; PRT bakes are always run. Writes bench_cycles.md, bench_cycles.json and bench_cycles.png (plot
needs matplotlib; without it the PNG is skipped with a note).
"""

import argparse
import gc
import hashlib
import json
import math
import os
import platform
import sys
import time

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(HERE)
sys.path.insert(0, os.path.join(ROOT, "tests"))
sys.path.insert(0, HERE)

import harness  # noqa: E402
import test_bake_support as sup  # noqa: E402

harness.ensure_addon()
import bpy  # noqa: E402
import numpy as np  # noqa: E402

import scenes  # noqa: E402

TR = harness.addon_module("bake.transfer.engine")
VS = harness.addon_module("bake.store.vertex_store")
WO = harness.addon_module("bake.lighting.world")
LI = harness.addon_module("bake.lighting.lighting")

HDRI_DIR = os.path.join(harness.DATA, "hdri")
CACHE_VERSION = 3
BOUNCES = 3
REF_SEEDS = (1, 2)
CURVE_SEED = 7
RELIGHT_SEED = 11
TARGET = 0.02          # the error the summary asks for: the cheapest setting reaching it

FULL = dict(scenes=scenes.SCENES, hdris=("sunset", "sunrise"), orders=tuple(range(2, 9)),
            samples=(16, 64, 256, 1024), floor_samples=4096, ref_spp=1024, curve_spp=(1, 4, 16, 64, 256),
            relight=24, relight_hdris=("sunrise",), relight_scenes=scenes.SCENES)
QUICK = dict(scenes=("sphere", "plane"), hdris=("sunset",), orders=(2, 3), samples=(16, 256), floor_samples=1024,
             ref_spp=128, curve_spp=(1, 16), relight=4, relight_hdris=("sunset",), relight_scenes=("plane",))
# Modes baked per scene (a lone convex sphere has nothing to bounce from: INTERREFLECTED = SHADOWED = UNSHADOWED).
SCENE_MODES = {"sphere": ("UNSHADOWED", "SHADOWED")}
ALL_MODES = ("UNSHADOWED", "SHADOWED", "INTERREFLECTED")
RELIGHT_MODE = {"sphere": "UNSHADOWED", "plane": "SHADOWED", "cluttered": "SHADOWED", "cornell": "INTERREFLECTED"}
QUICK_MODES = {"sphere": ("UNSHADOWED", "SHADOWED"), "plane": ALL_MODES}


def passes_for(mode):
    return ("DIRECT", "INDIRECT") if mode == "INTERREFLECTED" else ("DIRECT",)


# ----------------------------------------------------------------------------------------------------------------
# Measures

def errors(x, ref):
    """(rel RMS, MAE rel) of (V, 3) lighting x against ref: see the module docstring."""
    d = x - ref
    rms = math.sqrt(float(np.mean(np.sum(d * d, axis=1)))) / math.sqrt(float(np.mean(np.sum(ref * ref, axis=1))))
    mae = float(np.mean(np.abs(d))) / float(np.mean(np.abs(ref)))
    return rms, mae


class PeakMemory:
    """Growth of the process' peak RSS over a block (MB), or the tracemalloc peak where VmHWM cannot be reset."""

    def __init__(self):
        self.mb = float("nan")
        self.how = "rss"

    @staticmethod
    def _status(key):
        with open("/proc/self/status") as f:
            for line in f:
                if line.startswith(key):
                    return int(line.split()[1]) / 1024.0
        raise KeyError(key)

    def __enter__(self):
        gc.collect()
        try:
            with open("/proc/self/clear_refs", "w") as f:
                f.write("5")
            self.rss0 = self._status("VmRSS:")
            if self._status("VmHWM:") > self.rss0 + 1.0:
                raise OSError("VmHWM not reset")
        except (OSError, KeyError):
            import tracemalloc
            self.how = "tracemalloc"
            tracemalloc.start()
        return self

    def __exit__(self, *exc):
        if self.how == "rss":
            self.mb = self._status("VmHWM:") - self.rss0
        else:
            import tracemalloc
            self.mb = tracemalloc.get_traced_memory()[1] / 2 ** 20
            tracemalloc.stop()


def machine():
    cpu = platform.processor() or "?"
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("model name"):
                    cpu = line.split(":", 1)[1].strip()
                    break
    except OSError:
        pass
    return dict(cpu=cpu, cores=os.cpu_count(), blender=bpy.app.version_string, python=platform.python_version(),
                numpy=np.__version__, platform=platform.platform(), date=time.strftime("%Y-%m-%d %H:%M"),
                load=os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan"))


# ----------------------------------------------------------------------------------------------------------------
# World

def hdri_path(name):
    return os.path.join(HDRI_DIR, f"{name}.exr")


def file_sha1(path):
    with open(path, "rb") as f:
        return hashlib.sha1(f.read()).hexdigest()


def make_world(name):
    """World: Environment Texture of the HDRI (setup_hdri_world) looked up through a Mapping node (rotation 0)."""
    world = WO.setup_hdri_world(hdri_path(name), name=f"bench {name}")
    tree = world.node_tree
    env = next(n for n in tree.nodes if n.bl_idname == 'ShaderNodeTexEnvironment')
    mp = tree.nodes.new('ShaderNodeMapping')
    mp.vector_type = 'POINT'
    tc = tree.nodes.new('ShaderNodeTexCoord')
    tree.links.new(tc.outputs["Generated"], mp.inputs["Vector"])
    tree.links.new(mp.outputs["Vector"], env.inputs["Vector"])
    return world


def set_rotation(world, angle):
    mp = next(n for n in world.node_tree.nodes if n.bl_idname == 'ShaderNodeMapping')
    mp.inputs["Rotation"].default_value = (0.0, 0.0, float(angle))


# ----------------------------------------------------------------------------------------------------------------
# Cycles

class CyclesBaker:
    """Cycles Diffuse vertex bakes of a joined copy of a scene's objects of interest, cached on disk."""

    def __init__(self, sc, cache_dir, use_cache=True):
        self.sc = sc
        self.cache_dir = cache_dir
        self.use_cache = use_cache
        self.hits = 0
        self.misses = 0
        self._geo_hash = self._geometry_hash()

    def _geometry_hash(self):
        bpy.context.view_layer.update()
        h = hashlib.sha1()
        for ob in self.sc.objects:
            me = ob.data
            co = np.empty(len(me.vertices) * 3, np.float32)
            me.vertices.foreach_get("co", co)
            h.update(np.asarray(ob.matrix_world, dtype=np.float64).round(9).tobytes())
            h.update(co.tobytes())
            # Faces in a canonical order (bmesh primitives do not order their faces the same in every run).
            faces = []
            for p in me.polygons:
                v = list(p.vertices)
                k = v.index(min(v))
                faces.append((*v[k:], *v[:k], -1, p.material_index))
            h.update(repr(sorted(faces)).encode())
            h.update(repr([tuple(round(c, 6) for c in m.diffuse_color) for m in me.materials]).encode())
        for m in self.sc.masks:
            h.update(np.packbits(m).tobytes())
        return h.hexdigest()

    def key(self, **kw):
        d = dict(v=CACHE_VERSION, geo=self._geo_hash, blender=bpy.app.version_string, bounces=BOUNCES, **kw)
        return hashlib.sha1(json.dumps(d, sort_keys=True).encode()).hexdigest()[:20]

    def _joined(self):
        """A temporary object: all objects of interest in world space, their materials, the originals hidden."""
        bpy.context.view_layer.update()
        verts, faces, mat_idx, mats = [], [], [], []
        off = 0
        for ob in self.sc.objects:
            me = ob.data
            M = np.array(ob.matrix_world, dtype=np.float64)
            co = np.empty(len(me.vertices) * 3, np.float32)
            me.vertices.foreach_get("co", co)
            co = co.reshape(-1, 3).astype(np.float64) @ M[:3, :3].T + M[:3, 3]
            verts.append(co)
            base = len(mats)
            mats.extend(me.materials)
            for p in me.polygons:
                faces.append([off + v for v in p.vertices])
                mat_idx.append(base + p.material_index)
            off += len(co)
        me = bpy.data.meshes.new("bench cycles joined")
        me.from_pydata(np.concatenate(verts).tolist(), [], faces)
        for m in mats:
            me.materials.append(m)
        me.polygons.foreach_set("material_index", mat_idx)
        me.polygons.foreach_set("use_smooth", [True] * len(me.polygons))
        me.update()
        ob = bpy.data.objects.new("bench cycles joined", me)
        bpy.context.scene.collection.objects.link(ob)
        bpy.context.view_layer.update()
        me.color_attributes.new("cycles_ref", 'FLOAT_COLOR', 'POINT')
        me.color_attributes.active_color = me.color_attributes["cycles_ref"]
        return ob

    def _setup(self, spp, seed):
        scene = bpy.context.scene
        sup.cycles_settings(scene, spp, seed, BOUNCES, no_clamp=True)
        scene.render.bake.use_selected_to_active = False

    def _run(self, jobs):
        """Bake each job (passes, spp, seed, angle, world) on one joined copy: list of ((V, 3) array, seconds)."""
        scene = bpy.context.scene
        vl = bpy.context.view_layer
        # The originals leave the scene meanwhile (hide_render does not keep them out of a bake).
        unlinked = [(o, list(o.users_collection)) for o in self.sc.objects]
        sel = [o.name for o in vl.objects if o.select_get()]
        active = vl.objects.active.name if vl.objects.active else None
        ob = self._joined()
        out = []
        try:
            for o, cols in unlinked:
                for c in cols:
                    c.objects.unlink(o)
            vl.update()
            for o in vl.objects:
                o.select_set(o == ob)
            vl.objects.active = ob
            me = ob.data
            for passes, spp, seed, angle, world in jobs:
                scene.world = world
                set_rotation(world, angle)
                self._setup(spp, seed)
                t0 = time.perf_counter()
                r = bpy.ops.object.bake(type='DIFFUSE', pass_filter=set(passes), target='VERTEX_COLORS')
                dt = time.perf_counter() - t0
                if r != {'FINISHED'}:
                    raise RuntimeError(f"Cycles bake failed: {r}")
                buf = np.empty(len(me.vertices) * 4, np.float32)
                me.color_attributes["cycles_ref"].data.foreach_get("color", buf)
                out.append((buf.reshape(-1, 4)[:, :3].astype(np.float64), dt))
        finally:
            me = ob.data
            bpy.data.objects.remove(ob)
            bpy.data.meshes.remove(me)
            for o, cols in unlinked:
                for c in cols:
                    if o.name not in c.objects:
                        c.objects.link(o)
            vl.update()
            for o in vl.objects:
                o.select_set(o.name in sel)
            vl.objects.active = vl.objects.get(active) if active else None
        return out

    def bake(self, world, hdri, passes, spp, seed, angle=0.0):
        """One bake (cached): ((V, 3) lighting of the objects of interest concatenated, seconds, from_cache)."""
        return self.bake_many(world, hdri, [(passes, spp, seed, angle)])[0]

    def bake_many(self, world, hdri, jobs):
        keys = [self.key(hdri=file_sha1(hdri_path(hdri)), passes=sorted(p), spp=int(s), seed=int(sd),
                         angle=round(float(a), 9)) for p, s, sd, a in jobs]
        res = [None] * len(jobs)
        todo = []
        for i, k in enumerate(keys):
            path = os.path.join(self.cache_dir, f"{k}.npz")
            if self.use_cache and os.path.exists(path):
                with np.load(path) as z:
                    res[i] = (z["rgb"].copy(), float(z["seconds"]), True)
                self.hits += 1
            else:
                todo.append(i)
        if todo:
            got = self._run([(jobs[i][0], jobs[i][1], jobs[i][2], jobs[i][3], world) for i in todo])
            for i, (rgb, dt) in zip(todo, got):
                res[i] = (rgb, dt, False)
                self.misses += 1
                if self.use_cache:
                    os.makedirs(self.cache_dir, exist_ok=True)
                    tmp = os.path.join(self.cache_dir, f"{keys[i]}.tmp.npz")
                    np.savez_compressed(tmp, rgb=rgb.astype(np.float32), seconds=dt)
                    os.replace(tmp, os.path.join(self.cache_dir, f"{keys[i]}.npz"))
        set_rotation(world, 0.0)
        return res


# ----------------------------------------------------------------------------------------------------------------
# PRT

def prt_lighting(sc, coeffs):
    """vertex_lighting of every object of interest's stored bake under coeffs: (V, 3) concatenated."""
    out = []
    for ob in sc.objects:
        T, meta = VS.read_transfer(ob.data)
        out.append(VS.vertex_lighting(T, meta, coeffs))
    return np.concatenate(out)


def prt_bake(sc, mode, order, samples):
    """A real bake (written to the meshes); returns (seconds, rays, peak MB, memory method)."""
    # Fixed samples (adaptive=False): the grid is speed against error per ray count; bench_auto compares adaptive.
    settings = TR.BakeSettings(order=order, samples=samples, mode=mode, bounces=BOUNCES, seed=0, adaptive=False)
    with PeakMemory() as mem:
        t0 = time.perf_counter()
        r = TR.bake(bpy.context.scene, sc.objects, settings)
        dt = time.perf_counter() - t0
    assert r.written
    return dt, r.rays, mem.mb, mem.how


def select(objects):
    vl = bpy.context.view_layer
    for o in vl.objects:
        o.select_set(o in objects)
    vl.objects.active = objects[0]


# ----------------------------------------------------------------------------------------------------------------
# The run

def log(msg):
    print(f"[bench_cycles {time.strftime('%H:%M:%S')}] {msg}", flush=True)


def run_scene(name, cfg, quick, cache_dir, use_cache, results):
    """One scene: Cycles' references and curves per HDRI, PRT's floors and grid, relighting, the automatic flow."""
    harness.reset()
    sc = scenes.build(name, quick)
    mask = np.concatenate(sc.masks)
    modes = (QUICK_MODES if quick else {}).get(name) or SCENE_MODES.get(name, ALL_MODES)
    log(f"scene {name}: {sc.description}; {sc.vertex_count} vertices in {len(sc.objects)} objects, "
        f"{sc.evaluated_count} evaluated; modes {', '.join(modes)}")
    results["scenes"][name] = dict(description=sc.description, vertices=sc.vertex_count,
                                   evaluated=sc.evaluated_count, objects=[o.name for o in sc.objects],
                                   modes=list(modes))
    cyc = CyclesBaker(sc, cache_dir, use_cache)
    worlds, coeffs, refs = cycles_references(sc, cyc, cfg, modes, mask, results)
    floor_rows(sc, cfg, modes, coeffs, refs, mask, results)
    grid_rows(sc, cfg, modes, coeffs, refs, mask, results)
    relights(sc, cyc, cfg, modes, worlds, refs, mask, results)
    auto_lines(sc, cfg, modes, worlds, refs, mask, results)      # it converts the world again: last
    return cyc


def cycles_references(sc, cyc, cfg, modes, mask, results):
    """Per HDRI: its world, its SH lighting at the highest order, and per pass set Cycles' reference (the mean of two
    seeds) and its time-against-error curve into results["cycles"]: (worlds, coeffs, {(hdri, passes): reference})."""
    worlds, coeffs, refs = {}, {}, {}
    max_order = max(cfg["orders"])
    for h in cfg["hdris"]:
        worlds[h] = make_world(h)
        bpy.context.scene.world = worlds[h]
        WO.convert_and_store(bpy.context.scene, max_order, force=True)
        coeffs[h] = LI.scene_lighting(bpy.context.scene).copy()
        for passes in sorted({passes_for(m) for m in modes}):
            refs[(h, passes)] = cycles_reference(sc, cyc, cfg, worlds[h], h, passes, mask, results)
    return worlds, coeffs, refs


def cycles_reference(sc, cyc, cfg, world, h, passes, mask, results):
    """Cycles' reference of one HDRI and pass set and its curve (into results["cycles"]): the reference."""
    t0 = time.perf_counter()
    jobs = [(passes, cfg["ref_spp"], s, 0.0) for s in REF_SEEDS]
    jobs += [(passes, spp, CURVE_SEED, 0.0) for spp in cfg["curve_spp"]]
    got = cyc.bake_many(world, h, jobs)
    (a, ta, _), (b, tb, _) = got[0], got[1]
    ref = 0.5 * (a + b)
    rm = ref[mask]
    noise = math.sqrt(float(np.mean(np.sum((a - b)[mask] ** 2, axis=1)))) / 2.0 / \
        math.sqrt(float(np.mean(np.sum(rm * rm, axis=1))))
    curve = []
    for (rgb, dt, cached), spp in zip(got[2:], cfg["curve_spp"]):
        e, m = errors(rgb[mask], rm)
        curve.append(dict(spp=spp, seconds=dt, rel_rms=e, mae=m, cached=cached))
    results["cycles"].append(dict(scene=sc.name, hdri=h, passes=list(passes), ref_spp=cfg["ref_spp"],
                                  ref_seeds=list(REF_SEEDS), ref_seconds=[ta, tb], ref_noise=noise, curve=curve))
    log(f"  Cycles {h} {'+'.join(passes)}: reference {cfg['ref_spp']} spp x 2 ({ta:.1f} + {tb:.1f} s"
        f"{', cached' if got[0][2] else ''}), noise {noise * 100:.2f} %; curve " +
        ", ".join(f"{c['spp']} spp {c['rel_rms'] * 100:.1f} % {c['seconds']:.1f} s" for c in curve) +
        f" [{time.perf_counter() - t0:.1f} s]")
    return ref


def floor_rows(sc, cfg, modes, coeffs, refs, mask, results):
    """Per mode one bake with many rays at the highest order, truncated to each order: into results["floors"]."""
    max_order = max(cfg["orders"])
    for mode in modes:
        samples = 0 if mode == 'UNSHADOWED' else cfg["floor_samples"]
        dt, rays, mb, _ = prt_bake(sc, mode, max_order, max(1, samples))
        for h in cfg["hdris"]:
            ref = refs[(h, passes_for(mode))][mask]
            for order in cfg["orders"]:
                x = prt_lighting(sc, coeffs[h][:order * order])[mask]
                e, m = errors(x, ref)
                results["floors"].append(dict(scene=sc.name, hdri=h, mode=mode, order=order, samples=samples,
                                              rel_rms=e, mae=m))
        log(f"  floor {mode}: order {max_order}, {samples} rays/vertex, {dt:.1f} s")


def grid_rows(sc, cfg, modes, coeffs, refs, mask, results):
    """Every mode, order and sample count: a bake, its time, rays, memory and error per HDRI into results["grid"]."""
    for mode in modes:
        t_mode = time.perf_counter()
        for order in cfg["orders"]:
            for samples in ((0,) if mode == 'UNSHADOWED' else cfg["samples"]):
                dt, rays, mb, how = prt_bake(sc, mode, order, max(1, samples))
                row = dict(scene=sc.name, mode=mode, order=order, samples=samples, seconds=dt, rays=rays,
                           rays_per_s=rays / dt if rays else 0.0, peak_mb=mb, memory=how, err={})
                for h in cfg["hdris"]:
                    x = prt_lighting(sc, coeffs[h])[mask]
                    e, m = errors(x, refs[(h, passes_for(mode))][mask])
                    row["err"][h] = dict(rel_rms=e, mae=m)
                results["grid"].append(row)
        log(f"  grid {mode}: {time.perf_counter() - t_mode:.1f} s")


def relights(sc, cyc, cfg, modes, worlds, refs, mask, results):
    """Relighting (:func:`relight`) of the configured scenes and HDRIs, at the grid's picked setting."""
    for h in cfg["relight_hdris"]:
        if h not in cfg["hdris"] or sc.name not in cfg["relight_scenes"]:
            continue
        mode = RELIGHT_MODE[sc.name] if RELIGHT_MODE[sc.name] in modes else modes[-1]
        pick = pick_setting(results, sc.name, h, mode)
        if pick is None:
            continue
        relight(sc, cyc, worlds[h], h, mode, pick, cfg, results, mask, refs[(h, passes_for(mode))])


def auto_lines(sc, cfg, modes, worlds, refs, mask, results):
    """The automatic flow (:func:`auto_flow`), one line per HDRI and mode but Unshadowed, into results["auto"]."""
    for h in cfg["hdris"]:
        for mode in modes:
            if mode == 'UNSHADOWED':
                continue
            row = auto_flow(sc, worlds[h], h, mode, mask, refs[(h, passes_for(mode))])
            results["auto"].append(row)
            log(f"  automatic {h} {mode}: order {row['order']}, {row['suns']} suns, "
                f"{row['rays_per_vertex']:.0f} rays/vertex, {row['seconds']:.2f} s, {pct(row['rel_rms'])} %")


def pick_setting(results, scene, hdri, mode):
    """The cheapest grid setting within TARGET, else the one with the lowest error."""
    rows = [r for r in results["grid"] if r["scene"] == scene and r["mode"] == mode]
    if not rows:
        return None
    ok = [r for r in rows if r["err"][hdri]["rel_rms"] <= TARGET]
    if ok:
        return min(ok, key=lambda r: r["seconds"])
    return min(rows, key=lambda r: r["err"][hdri]["rel_rms"])


def cycles_match(results, scene, hdri, passes, err):
    """(spp, seconds, rel_rms, reached) of the smallest curve spp whose error <= err (else the largest spp)."""
    c = next(c for c in results["cycles"] if c["scene"] == scene and c["hdri"] == hdri
             and tuple(c["passes"]) == tuple(passes))
    for p in c["curve"]:
        if p["rel_rms"] <= err:
            return p["spp"], p["seconds"], p["rel_rms"], True
    p = c["curve"][-1]
    return p["spp"], p["seconds"], p["rel_rms"], False


def relight(sc, cyc, world, hdri, mode, pick, cfg, results, mask, ref):
    scene = bpy.context.scene
    n = cfg["relight"]
    order, samples = pick["order"], pick["samples"]
    bake_s = prt_bake(sc, mode, order, max(1, samples))[0]
    scene.world = world
    select(sc.objects)
    angles = [2 * math.pi * (k + 0.5) / n for k in range(n)]   # never 0: every lighting is converted anew
    t_conv = t_apply = 0.0
    for a in angles:
        set_rotation(world, a)
        t0 = time.perf_counter()
        assert bpy.ops.prt.world_to_sh(order=order) == {'FINISHED'}
        t1 = time.perf_counter()
        assert bpy.ops.prt.apply_lighting() == {'FINISHED'}
        t_apply += time.perf_counter() - t1
        t_conv += t1 - t0
    set_rotation(world, 0.0)
    # Check: the last relight wrote prt_lighting = vertex_lighting under the rotated lighting (k = n-1).
    got = []
    for ob in sc.objects:
        buf = np.empty(len(ob.data.vertices) * 4, np.float32)
        ob.data.attributes[VS.LIGHTING_ATTR].data.foreach_get("color", buf)
        got.append(buf.reshape(-1, 4)[:, :3])
    assert np.all(np.isfinite(np.concatenate(got)))
    passes = passes_for(mode)
    err = pick["err"][hdri]["rel_rms"]
    spp, t_one, c_err, reached = cycles_match(results, sc.name, hdri, passes, err)
    t0 = time.perf_counter()
    got = cyc.bake_many(world, hdri, [(passes, spp, RELIGHT_SEED, a) for a in angles])
    wall = time.perf_counter() - t0
    t_cycles = sum(dt for _, dt, _ in got)
    cached = sum(1 for *_, c in got if c)
    prt_total = t_conv + t_apply
    results["relight"].append(dict(scene=sc.name, hdri=hdri, mode=mode, order=order, samples=samples,
                                   lightings=n, prt_err=err, prt_bake_s=bake_s, prt_convert_s=t_conv,
                                   prt_apply_s=t_apply, prt_total_s=prt_total, cycles_spp=spp,
                                   cycles_err=c_err, cycles_reached=reached, cycles_s=t_cycles,
                                   cycles_wall_s=wall, cycles_cached=cached, ratio=t_cycles / prt_total))
    log(f"  relight {hdri} {mode} order {order}/{samples}: PRT {n} lightings {prt_total:.2f} s (convert "
        f"{t_conv:.2f}, apply {t_apply:.2f}); Cycles {n} x {spp} spp {t_cycles:.1f} s"
        f"{f' ({cached} cached)' if cached else ''}: {t_cycles / prt_total:.0f}x")


def auto_flow(sc, world, hdri, mode, mask, ref):
    """The automatic flow a user gets from the panel's defaults: Convert World with Auto Order and Split Sun, then
    Bake Transfer with the automatic order (Cycles' shader limit, as the scene renders in Cycles), adaptive and
    automatic samples (128 rays per vertex at most for Shadowed with Denoise, 256 Interreflected), Denoise; Apply
    Lighting; one row of ``results["auto"]``. Target Vertices: the references are
    per vertex (the room bench measures light maps)."""
    scene = bpy.context.scene
    s = scene.prt
    s.auto_order, s.split_sun, s.bake_adaptive, s.bake_denoise, s.bake_auto_samples = True, True, True, True, True
    scene.render.engine = 'CYCLES'
    scene.world = world
    set_rotation(world, 0.0)
    select(sc.objects)
    t0 = time.perf_counter()
    assert bpy.ops.prt.world_to_sh() == {'FINISHED'}
    t1 = time.perf_counter()
    assert bpy.ops.prt.bake_transfer(order=0, mode=mode, bounces=BOUNCES, target='VERTICES') == {'FINISHED'}
    t2 = time.perf_counter()
    assert bpy.ops.prt.apply_lighting() == {'FINISHED'}
    got = []
    for ob in sc.objects:
        buf = np.empty(len(ob.data.vertices) * 4, np.float32)
        ob.data.attributes[VS.LIGHTING_ATTR].data.foreach_get("color", buf)
        got.append(buf.reshape(-1, 4)[:, :3].astype(np.float64))
    e, m = errors(np.concatenate(got)[mask], ref[mask])
    meta = sc.objects[0].data["prt"].to_dict()
    return dict(scene=sc.name, hdri=hdri, mode=mode, order=int(meta["order"]), suns=int(meta.get("suns", 0)),
                rays_per_vertex=float(meta.get("rays_per_vertex", 0.0)), convert_s=t1 - t0, seconds=t2 - t1,
                rel_rms=e, mae=m)


# ----------------------------------------------------------------------------------------------------------------
# Output

def pct(x):
    if x is None or not math.isfinite(x):
        return "-"
    return f"{x * 100:.1f}" if x >= 0.001 else f"{x * 100:.2f}"


def write_markdown(path, results, cfg, quick, runtime):
    """bench_cycles.md: how it was measured, the summary, relighting, Cycles' curves and the full grid."""
    L = []
    w = L.append
    _md_header(w, results, cfg, quick, runtime)
    _md_summary(w, results, cfg)
    if results["relight"]:
        _md_relight(w, results, cfg)
    _md_cycles(w, results, cfg)
    _md_grid(w, results, cfg)
    with open(path, "w") as f:
        f.write("\n".join(L))


def _md_header(w, results, cfg, quick, runtime):
    """The title, the machine and what the errors, the reference and PRT's numbers mean."""
    m = results["machine"]
    w(f"# PRT against Cycles: speed and error{' (quick mode)' if quick else ''}")
    w("")
    w(f"Generated by `bench/bench_cycles.py{' --quick' if quick else ''}` on {m['date']}: **{m['cpu']}**, "
      f"{m['cores']} cores, Blender {m['blender']} (bpy module), Python {m['python']}, numpy {m['numpy']}; "
      f"run time {runtime / 60:.1f} min (load average {m['load']:.2f} at the start; "
      f"{results['cache']['hits']} Cycles bakes from the cache, {results['cache']['misses']} run; a cached "
      "bake reports the time measured when it was run).")
    w("")
    w("- **Error** (over the evaluated vertices of the objects of interest; RGB lighting = (1/pi) int L V cos "
      "(+ bounced light), what `prt.apply_lighting` writes): **rel RMS** = sqrt(mean_v |x_v - r_v|^2) / "
      "sqrt(mean_v |r_v|^2) with |.| the RGB norm; **MAE** = mean_{v,c} |x - r| / mean_{v,c} |r|. In percent.")
    w(f"- **Reference**: Cycles Diffuse bake (no Color; Direct for unshadowed/shadowed, Direct+Indirect with "
      f"{BOUNCES} diffuse bounces for interreflected; no denoising, adaptive sampling or clamping), mean of two "
      f"{cfg['ref_spp']} spp bakes with seeds {REF_SEEDS}; **ref noise** = RMS(a - b) / 2 / RMS(ref), the "
      "reference's own relative RMS error. Every error below includes it (in quadrature).")
    w(f"- **PRT**: `transfer.bake` with fixed samples (the default ray backend, Geometry Nodes on every core; "
      f"INTERREFLECTED with {BOUNCES} bounces), bake time = wall time including the attribute write; **floor** = the error of a bake with "
      f"{cfg['floor_samples']} rays/vertex truncated to the order (SH truncation, what per-vertex transfer cannot "
      "hold, and the reference noise). **Cycles** uses every core; its times include ~1-2 s of fixed setup per "
      "bake (Cycles bakes one joined copy of the objects of interest). Memory = growth of the peak RSS during "
      "the bake.")
    w("- **Automatic flow**: what the panel's defaults do: Convert World with Auto Order (2 % budget) and Split Sun, "
      "Bake Transfer with the automatic order (capped at what Cycles shades), adaptive samples up to the default, "
      "Denoise, Target Vertices; the bake time excludes the conversion (printed in the log).")
    w("- Scenes: " + "; ".join(f"**{k}**: {v['description']}, {v['vertices']} vertices ({v['evaluated']} "
                                f"evaluated: {', '.join(v['objects'])})" for k, v in results["scenes"].items()))
    w("")


def _md_summary(w, results, cfg):
    """Per scene, HDRI and mode: floors, the lowest-error and the cheapest PRT setting, Cycles at that error."""
    w("## Summary: per scene, HDRI and mode")
    w("")
    w(f"Floor = best possible at that order. \"Cheapest <= {TARGET * 100:.0f} %\": the fastest bake in the grid "
      "whose rel RMS is at most 2 %. Cycles: the fewest spp of its curve reaching the same error as that PRT "
      "setting (or the lowest-error one), and its bake time. The automatic flow: the order it chose (and the suns "
      "it split from the HDRI), its error and bake time, and Cycles at that error.")
    w("")
    orders = cfg["orders"]
    show = sorted({o for o in (3, 5, max(orders)) if o in orders}) or list(orders)
    w("| scene | HDRI | mode | ref noise | floor " + " / ".join(f"o{o}" for o in show) +
      " | lowest error: order/samples, rel RMS, bake s | cheapest <= 2 %: order/samples, rel RMS, bake s | "
      "Cycles same error: spp, s | automatic flow: order (+ suns), rel RMS, bake s | Cycles same error: spp, s |")
    w("|---|---|---|---|---|---|---|---|---|---|")
    for name, sinfo in results["scenes"].items():
        for h in cfg["hdris"]:
            for mode in sinfo["modes"]:
                rows = [r for r in results["grid"] if r["scene"] == name and r["mode"] == mode]
                fl = {f["order"]: f["rel_rms"] for f in results["floors"] if f["scene"] == name and
                      f["hdri"] == h and f["mode"] == mode}
                cy = next(c for c in results["cycles"] if c["scene"] == name and c["hdri"] == h and
                          tuple(c["passes"]) == passes_for(mode))
                best = min(rows, key=lambda r: r["err"][h]["rel_rms"])
                ok = [r for r in rows if r["err"][h]["rel_rms"] <= TARGET]
                cheap = min(ok, key=lambda r: r["seconds"]) if ok else None
                target = cheap or best
                spp, ct, ce, reached = cycles_match(results, name, h, passes_for(mode), target["err"][h]["rel_rms"])

                def setting(r):
                    return (f"{r['order']}/{r['samples'] if r['samples'] else '-'}, {pct(r['err'][h]['rel_rms'])}, "
                            f"{r['seconds']:.2f}")
                w(f"| {name} | {h} | {mode.lower()} | {pct(cy['ref_noise'])} | " +
                  " / ".join(pct(fl.get(o)) for o in show) + f" | {setting(best)} | "
                  f"{setting(cheap) if cheap else 'not reached'} | "
                  f"{'' if reached else '> '}{spp}, {ct:.1f} | {_auto_cells(results, name, h, mode)} |")
    w("")


def _auto_cells(results, scene, hdri, mode):
    """The summary's two automatic-flow cells (``-`` where the mode has no automatic line)."""
    a = next((r for r in results["auto"] if r["scene"] == scene and r["hdri"] == hdri and r["mode"] == mode), None)
    if a is None:
        return "- | -"
    spp, ct, _ce, reached = cycles_match(results, scene, hdri, passes_for(mode), a["rel_rms"])
    suns = f" + {a['suns']} sun{'s' if a['suns'] > 1 else ''}" if a["suns"] else ""
    return (f"{a['order']}{suns}, {pct(a['rel_rms'])}, {a['seconds']:.2f} | "
            f"{'' if reached else '> '}{spp}, {ct:.1f}")


def _md_relight(w, results, cfg):
    """Relighting: PRT's cost per lighting against Cycles bakes at matched error."""
    w(f"## Relighting: {cfg['relight']} lightings (the HDRI turned about Z)")
    w("")
    w("PRT = `prt.world_to_sh` (projection, storage, node-group update) + `prt.apply_lighting` per lighting, "
      "after one bake (bake time separate). Cycles = one bake per lighting at the fewest spp of its curve "
      "reaching PRT's error (\">\" = not reached at the largest spp: Cycles' cost is then a lower bound).")
    w("")
    w("| scene | HDRI | mode | PRT setting | PRT rel RMS | PRT bake s (once) | PRT relight s (convert + apply) | "
      "Cycles spp (rel RMS) | Cycles s | Cycles / PRT relight |")
    w("|---|---|---|---|---|---|---|---|---|---|")
    for r in results["relight"]:
        w(f"| {r['scene']} | {r['hdri']} | {r['mode'].lower()} | {r['order']}/{r['samples'] or '-'} | "
          f"{pct(r['prt_err'])} | {r['prt_bake_s']:.2f} | {r['prt_total_s']:.3f} ({r['prt_convert_s']:.3f} + "
          f"{r['prt_apply_s']:.3f}) | {'' if r['cycles_reached'] else '> '}{r['cycles_spp']} "
          f"({pct(r['cycles_err'])}) | {r['cycles_s']:.1f}{' (cached)' if r['cycles_cached'] else ''} | "
          f"{r['ratio']:.0f}x |")
    w("")


def _md_cycles(w, results, cfg):
    """Cycles' time against error."""
    w("## Cycles: time against error")
    w("")
    spps = cfg["curve_spp"]
    w("| scene | HDRI | passes | ref noise | ref s (2 bakes) | " +
      " | ".join(f"{s} spp: rel RMS, s" for s in spps) + " |")
    w("|---|---|---|---|---|" + "---|" * len(spps))
    for c in results["cycles"]:
        w(f"| {c['scene']} | {c['hdri']} | {'+'.join(p.lower() for p in c['passes'])} | {pct(c['ref_noise'])} | "
          f"{sum(c['ref_seconds']):.1f} | " + " | ".join(f"{pct(p['rel_rms'])}, {p['seconds']:.1f}"
                                                    for p in c["curve"]) + " |")
    w("")


def _md_grid(w, results, cfg):
    """Every PRT bake of the grid."""
    w("## Full grid")
    w("")
    w("Bake time, rays/s and memory do not depend on the HDRI (one bake is evaluated under each). Errors in %: "
      "rel RMS (MAE), floor at the same order in the last columns.")
    w("")
    for name, sinfo in results["scenes"].items():
        for mode in sinfo["modes"]:
            w(f"### {name}, {mode.lower()}")
            w("")
            w("| order | samples | bake s | M rays/s | peak MB | " +
              " | ".join(f"{h}: rel RMS (MAE)" for h in cfg["hdris"]) + " | " +
              " | ".join(f"{h} floor" for h in cfg["hdris"]) + " |")
            w("|---|---|---|---|---|" + "---|" * (2 * len(cfg["hdris"])))
            for r in results["grid"]:
                if r["scene"] != name or r["mode"] != mode:
                    continue
                fl = [next(f["rel_rms"] for f in results["floors"] if f["scene"] == name and f["hdri"] == h and
                           f["mode"] == mode and f["order"] == r["order"]) for h in cfg["hdris"]]
                w(f"| {r['order']} | {r['samples'] or '-'} | {r['seconds']:.3f} | "
                  f"{r['rays_per_s'] / 1e6:.2f} | {r['peak_mb']:.0f} | " +
                  " | ".join(f"{pct(r['err'][h]['rel_rms'])} ({pct(r['err'][h]['mae'])})" for h in cfg["hdris"])
                  + " | " + " | ".join(pct(f) for f in fl) + " |")
            w("")


def write_plot(path, results, cfg):
    try:
        import matplotlib
        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        return "matplotlib is not installed: no plot"
    panels = []
    for name, sinfo in results["scenes"].items():
        for mode in ("SHADOWED", "INTERREFLECTED"):
            for h in cfg["hdris"]:
                panels.append((name, mode if mode in sinfo["modes"] else None, h))
    ncol = 2 * len(cfg["hdris"])
    nrow = -(-len(panels) // ncol)
    fig, axes = plt.subplots(nrow, ncol, figsize=(4.2 * ncol, 3.4 * nrow), squeeze=False)
    cmap = plt.get_cmap("viridis")
    orders = cfg["orders"]
    for ax, (name, mode, h) in zip(axes.ravel(), panels):
        if mode is None:
            ax.axis("off")
            ax.text(0.5, 0.5, f"{name}, interreflected:\nnot baked (nothing to bounce)", ha="center",
                    va="center", transform=ax.transAxes, fontsize=9)
            continue
        rows = [r for r in results["grid"] if r["scene"] == name and r["mode"] == mode]
        pts = []
        for i, o in enumerate(orders):
            rr = [r for r in rows if r["order"] == o]
            col = cmap(0.85 * i / max(1, len(orders) - 1))
            t = [r["seconds"] for r in rr]
            e = [r["err"][h]["rel_rms"] * 100 for r in rr]
            pts += list(zip(t, e))
            ax.plot(t, e, "o-", color=col, ms=3, lw=1.2, label=f"order {o}")
            fl = next(f["rel_rms"] for f in results["floors"] if f["scene"] == name and f["hdri"] == h and
                      f["mode"] == mode and f["order"] == o)
            ax.plot([max(t) * 1.3], [fl * 100], "_", color=col, ms=10, mew=2)
        pts.sort()
        front, best = [], float("inf")
        for t, e in pts:
            if e < best:
                front.append((t, e))
                best = e
        ax.plot(*zip(*front), "-", color="0.5", lw=4, alpha=0.35, zorder=0, label="PRT Pareto front")
        c = next(c for c in results["cycles"] if c["scene"] == name and c["hdri"] == h and
                 tuple(c["passes"]) == passes_for(mode))
        ct = [p["seconds"] for p in c["curve"]]
        ce = [p["rel_rms"] * 100 for p in c["curve"]]
        ax.plot(ct, ce, "s--", color="crimson", ms=4, lw=1.2,
                label=f"Cycles {cfg['curve_spp'][0]}..{cfg['curve_spp'][-1]} spp")
        for p, x, y in zip(c["curve"], ct, ce):
            ax.annotate(str(p["spp"]), (x, y), fontsize=6, color="crimson", xytext=(3, 2),
                        textcoords="offset points")
        a = next((r for r in results["auto"] if r["scene"] == name and r["hdri"] == h and r["mode"] == mode), None)
        if a is not None:
            ax.plot([a["seconds"]], [a["rel_rms"] * 100], "*", color="darkorange", ms=13, mec="k", mew=0.6,
                    zorder=5, label="automatic flow (defaults)")
        ax.axhline(c["ref_noise"] * 100, color="crimson", lw=0.6, ls=":")
        ax.axhline(TARGET * 100, color="k", lw=0.5, ls="--")
        ax.set_xscale("log")
        ax.set_yscale("log")
        ax.set_title(f"{name}, {mode.lower()}, {h}", fontsize=9)
        ax.set_xlabel("bake time [s]", fontsize=8)
        ax.set_ylabel("rel RMS error [%]", fontsize=8)
        ax.tick_params(labelsize=7)
        ax.grid(True, which="both", lw=0.3, alpha=0.5)
    for ax in axes.ravel()[len(panels):]:
        ax.axis("off")
    handles, labels = axes.ravel()[0].get_legend_handles_labels()
    m = results["machine"]
    fig.legend(handles, labels, loc="lower center", ncol=min(len(labels), 10), fontsize=8, frameon=False)
    samples = cfg["samples"]
    fig.suptitle(f"PRT bake vs Cycles bake: rel RMS error against bake time. PRT lines: {samples[0]}..{samples[-1]} "
                 f"rays/vertex per order, tick = floor ({cfg['floor_samples']} rays).\nCycles: red squares "
                 f"(spp labelled), dotted red = Cycles reference noise, dashed black = {TARGET * 100:.0f} %. "
                 f"{m['cpu']}, {m['cores']} cores, Blender {m['blender']}", fontsize=9)
    fig.tight_layout(rect=(0, 0.03, 1, 0.95))
    fig.savefig(path, dpi=80)
    plt.close(fig)
    return None


def main(argv):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--quick", action="store_true", help="CI smoke run: tiny scenes, few settings")
    ap.add_argument("--out", help="output folder (default bench/results; bench/out/quick with --quick)")
    ap.add_argument("--cache", default=os.path.join(HERE, "cache"), help="Cycles cache folder")
    ap.add_argument("--no-cache", action="store_true", help="neither read nor write the Cycles cache")
    ap.add_argument("--scenes", help="comma-separated subset of " + ",".join(scenes.SCENES))
    ap.add_argument("--hdris", help="comma-separated HDRI names (tests/data/hdri)")
    args = ap.parse_args(argv)
    cfg = dict(QUICK if args.quick else FULL)
    if args.out is None:
        args.out = os.path.join(HERE, "out", "quick") if args.quick else os.path.join(HERE, "results")
    if args.scenes:
        cfg["scenes"] = tuple(args.scenes.split(","))
    if args.hdris:
        cfg["hdris"] = tuple(args.hdris.split(","))
    os.makedirs(args.out, exist_ok=True)
    t0 = time.perf_counter()
    results = dict(machine=machine(), quick=args.quick, config={k: list(v) if isinstance(v, tuple) else v
                                                                for k, v in cfg.items()},
                   scenes={}, cycles=[], floors=[], grid=[], relight=[], auto=[], cache=dict(hits=0, misses=0))
    log(f"{'quick' if args.quick else 'full'} run on {results['machine']['cpu']}, {results['machine']['cores']} "
        f"cores, Blender {results['machine']['blender']}")
    bakers = [run_scene(name, cfg, args.quick, args.cache, not args.no_cache, results) for name in cfg["scenes"]]
    results["cache"] = dict(hits=sum(b.hits for b in bakers), misses=sum(b.misses for b in bakers))
    runtime = time.perf_counter() - t0
    results["runtime_s"] = runtime
    md = os.path.join(args.out, "bench_cycles.md")
    write_markdown(md, results, cfg, args.quick, runtime)
    with open(os.path.join(args.out, "bench_cycles.json"), "w") as f:
        json.dump(results, f, indent=1)
    note = write_plot(os.path.join(args.out, "bench_cycles.png"), results, cfg)
    log(f"wrote {md}, bench_cycles.json" + (f"; {note}" if note else ", bench_cycles.png") +
        f" in {runtime:.0f} s")
    return 0


if __name__ == "__main__":
    code = main(sys.argv[sys.argv.index("--") + 1:] if "--" in sys.argv else sys.argv[1:])
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(code)

"""The room through a day: the automatic flow's error against Cycles at every daytime key, and what it costs.

    .venv/bpy-5.0.1/bin/python bench/bench_room.py [--quick] [--samples N] [--cycles-samples N] [--out DIR]

The scene is ``bench/room.py`` (separate floor, walls and ceiling, a window, furniture on the floor, Principled
materials, a checker-textured floor; light only through the window). The flow is what a user gets with the
automatic settings: time keys of Sky Texture sun positions (``room.DAY``), Auto Order and Split Sun on, Key All,
then one Interreflected bake (adaptive samples, the automatic order, every key's sun with its own visibility), and
per key Apply Lighting at the key's frame (the lighting the PRT materials show there; the real materials stay on the
objects for the Cycles bakes).

The reference per key: a Cycles Diffuse bake, Direct + Indirect without Color (the stored lighting's semantics), of
every room object at once into a FLOAT_COLOR POINT attribute, the world the Sky Texture at that key's sun (the mean
of two seeds at --cycles-samples; its noise is RMS(a - b) / 2 / RMS(ref), per region). Errors are relative RMS over
vertices (|.| over RGB): the whole room, the floor, the floor away from the walls (more than 0.3 m), the floor's sun
patch (vertices whose Cycles direct lighting exceeds twice the floor's median), and per object. The walls, ceiling
and furniture are lit mostly by bounced light, which Cycles resolves slowly (one 128-sample bake is 14-21% off on the
walls): each error is printed as measured and, beside it, with the reference's own noise taken out
(sqrt(max(0, e^2 - noise^2)), the noise of the same region). The references are cached in bench/cache (keyed by
the room's geometry, the key, the samples and Blender's version): they are accuracy references; the Cycles time
printed is measured again in every run, at 128 samples (``TIMED_SPP``).

Prints a table and writes bench_room.md to --out (default bench/results; --quick: bench/out/quick).
"""

import argparse
import math
import os
import sys
import time

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(HERE)
sys.path.insert(0, os.path.join(ROOT, "tests"))
sys.path.insert(0, HERE)

import harness  # noqa: E402

harness.ensure_addon()
import bpy  # noqa: E402
import numpy as np  # noqa: E402

import room  # noqa: E402
import test_bake_support as sup  # noqa: E402

REF_ATTR = "bench_ref"
BOUNCES = 4             # as Cycles' default diffuse bounces (its bakes here use 4)
TIMED_SPP = 128         # the Cycles bake timed in every run (a user's one-lighting bake)


def log(msg):
    print(f"[bench_room {time.strftime('%H:%M:%S')}] {msg}", flush=True)


def rel_rms(x, ref):
    d = x - ref
    return math.sqrt(float(np.mean(np.sum(d * d, axis=1))) / float(np.mean(np.sum(ref * ref, axis=1))))


class Region:
    """An error measured against a noisy reference: ``err`` as measured, ``noise`` of the reference there, and
    ``net`` = sqrt(max(0, err^2 - noise^2)) (independent noise adds in quadrature)."""

    def __init__(self, x, ref, a, b):
        self.err = rel_rms(x, ref) if len(ref) else float("nan")
        self.noise = rel_rms(a, b) / 2.0 if len(ref) else float("nan")
        self.net = math.sqrt(max(0.0, self.err ** 2 - self.noise ** 2)) if len(ref) else float("nan")

    def __str__(self):
        return f"{100 * self.err:.1f}% ({100 * self.net:.1f}%)"


def reference(rm, key, spp):
    """The mean of two Cycles Direct+Indirect bakes of every room object at ``spp`` and the two bakes: cached."""
    import hashlib
    h = hashlib.sha1()
    for o in rm.objects:
        co = np.empty(len(o.data.vertices) * 3, np.float32)
        o.data.vertices.foreach_get("co", co)
        h.update(o.name.encode())
        h.update(co.tobytes())
        h.update(np.array(o.matrix_world, np.float32).tobytes())
    name = f"room_{key}_{spp}_{'.'.join(map(str, bpy.app.version))}_{h.hexdigest()[:12]}.npz"
    path = os.path.join(HERE, "cache", name)
    if os.path.exists(path):
        z = np.load(path)
        a, b = [z[f"a{i}"] for i in range(len(rm.objects))], [z[f"b{i}"] for i in range(len(rm.objects))]
    else:
        a, _ta = cycles_bake(rm.objects, ('DIRECT', 'INDIRECT'), spp, 1)
        b, _tb = cycles_bake(rm.objects, ('DIRECT', 'INDIRECT'), spp, 2)
        os.makedirs(os.path.dirname(path), exist_ok=True)
        np.savez(path, **{f"a{i}": x for i, x in enumerate(a)}, **{f"b{i}": x for i, x in enumerate(b)})
    return [(x + y) / 2 for x, y in zip(a, b)], a, b


def read_color(mesh, name):
    buf = np.empty(len(mesh.vertices) * 4, np.float32)
    mesh.attributes[name].data.foreach_get("color", buf)
    return buf.reshape(-1, 4)[:, :3].astype(np.float64)


def cycles_bake(objects, passes, spp, seed):
    """One Cycles Diffuse bake of every object into its REF_ATTR: ([(V, 3) per object], seconds)."""
    sup.cycles_settings(bpy.context.scene, spp, seed, BOUNCES, no_clamp=True)
    vl = bpy.context.view_layer
    for ob in objects:
        me = ob.data
        if me.color_attributes.get(REF_ATTR) is None:
            me.color_attributes.new(REF_ATTR, 'FLOAT_COLOR', 'POINT')
        me.color_attributes.active_color = me.color_attributes[REF_ATTR]
    for o in vl.objects:
        o.select_set(o in objects)
    vl.objects.active = objects[0]
    t0 = time.perf_counter()
    r = bpy.ops.object.bake(type='DIFFUSE', pass_filter=set(passes), target='VERTEX_COLORS')
    dt = time.perf_counter() - t0
    if r != {'FINISHED'}:
        raise RuntimeError(f"Cycles bake failed: {r}")
    return [read_color(o.data, REF_ATTR) for o in objects], dt


def prt_at(scene, objects, frame):
    """Apply Lighting to ``objects`` at ``frame``: [(V, 3) per object] and seconds."""
    scene.frame_set(frame)
    vl = bpy.context.view_layer
    for o in vl.objects:
        o.select_set(o in objects)
    t0 = time.perf_counter()
    bpy.ops.prt.apply_lighting()
    dt = time.perf_counter() - t0
    return [read_color(o.data, "prt_lighting") for o in objects], dt


def floor_masks(floor):
    co = np.empty(len(floor.data.vertices) * 3, np.float32)
    floor.data.vertices.foreach_get("co", co)
    co = co.reshape(-1, 3)
    away = (np.abs(co[:, 0]) < room.WIDTH / 2 - 0.3) & (np.abs(co[:, 1]) < room.DEPTH / 2 - 0.3)
    return away


def run(args):
    scene = harness.reset()
    rm = room.build(args.quick)
    room.sky_world(scene, *room.DAY[0][2:4])
    s = scene.prt
    s.auto_order, s.split_sun, s.bake_adaptive, s.bake_denoise = True, True, True, args.denoise
    scene.render.engine = 'CYCLES'              # the automatic order fits what Cycles shades
    for name, frame, elevation, rotation, strength in room.DAY:
        k = s.time_keys.add()
        k.name, k.frame, k.source = name, frame, 'SKY'
        k.sun_elevation, k.sun_rotation, k.strength = math.radians(elevation), math.radians(rotation), strength
    log(f"room: {len(rm.objects)} objects, {rm.vertex_count} vertices")
    t0 = time.perf_counter()
    bpy.ops.prt.key_daytime()
    t_keys = time.perf_counter() - t0
    vl = bpy.context.view_layer
    for o in vl.objects:
        o.select_set(o in rm.objects)
    vl.objects.active = rm.floor
    t0 = time.perf_counter()
    bpy.ops.prt.bake_transfer(order=0, samples=args.samples, mode='INTERREFLECTED', bounces=BOUNCES, adaptive=True)
    t_bake = time.perf_counter() - t0
    meta = rm.floor.data["prt"].to_dict()
    log(f"keyed {len(room.DAY)} keys in {t_keys:.1f} s; baked in {t_bake:.1f} s: order {meta['order']}, "
        f"{meta.get('suns', 0)} suns, {meta.get('rays_per_vertex', 0):.0f} rays per vertex")
    away = floor_masks(rm.floor)
    fi = rm.objects.index(rm.floor)
    rows = []
    for name, frame, elevation, rotation, strength in room.DAY:
        prt, t_apply = prt_at(scene, rm.objects, frame)
        room.sky_world(scene, elevation, rotation, strength)
        ref, a, b = reference(rm, name, args.cycles_samples)
        _x, t_cycles = cycles_bake(rm.objects, ('DIRECT', 'INDIRECT'), min(TIMED_SPP, args.cycles_samples), 3)
        direct, _t = cycles_bake([rm.floor], ('DIRECT',), max(16, args.cycles_samples // 4), 3)
        patch = direct[0].sum(axis=1) > 2.0 * np.median(direct[0].sum(axis=1))
        cat = np.concatenate
        fl = (prt[fi], ref[fi], a[fi], b[fi])
        row = dict(key=name, frame=frame, room=Region(cat(prt), cat(ref), cat(a), cat(b)), floor=Region(*fl),
                   away=Region(*(x[away] for x in fl)), patch=Region(*(x[patch] for x in fl)),
                   apply=t_apply, cycles=t_cycles,
                   objects={o.name: Region(*x) for o, *x in zip(rm.objects, prt, ref, a, b)})
        rows.append(row)
        log(f"{name}: room {row['room']}, floor {row['floor']}, away from walls {row['away']}, sun patch "
            f"{row['patch']} (measured, and without the reference's noise; Cycles {t_cycles:.1f} s at "
            f"{min(TIMED_SPP, args.cycles_samples)} samples)")
    return dict(rows=rows, keys=t_keys, bake=t_bake, meta=meta, vertices=rm.vertex_count, samples=args.samples,
                cycles_samples=args.cycles_samples, timed_spp=min(TIMED_SPP, args.cycles_samples))


def markdown(res):
    m = res["meta"]
    out = [f"Room ({res['vertices']} vertices), automatic flow: Key All {res['keys']:.1f} s, one interreflected bake "
           f"{res['bake']:.1f} s (order {m['order']}, {m.get('suns', 0)} split suns, up to {res['samples']} rays, "
           f"{m.get('rays_per_vertex', 0):.0f} per vertex); reference: Cycles Direct+Indirect at "
           f"{res['cycles_samples']} spp (mean of two seeds). Each cell: relative RMS as measured (and with the "
           "reference's own noise there taken out).", "",
           "| key | room | floor | floor away from walls | sun patch | reference noise (room / walls) | "
           f"Apply Lighting s | Cycles bake s ({res['timed_spp']} spp) |",
           "|---|---|---|---|---|---|---|---|"]
    for r in res["rows"]:
        walls = [v.noise for k, v in r["objects"].items() if "wall" in k.lower()]
        out.append(f"| {r['key']} (frame {r['frame']}) | {r['room']} | {r['floor']} | {r['away']} | {r['patch']} | "
                   f"{100 * r['room'].noise:.1f}% / {100 * min(walls):.0f}-{100 * max(walls):.0f}% | "
                   f"{r['apply']:.2f} | {r['cycles']:.1f} |")
    names = list(res["rows"][0]["objects"])
    out += ["", "Per object (rel RMS as measured, and without the reference's noise):", "",
            "| key | " + " | ".join(names) + " |", "|---" * (len(names) + 1) + "|"]
    for r in res["rows"]:
        out.append(f"| {r['key']} | " + " | ".join(str(r['objects'][n]) for n in names) + " |")
    return "\n".join(out) + "\n"


def main(argv):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--samples", type=int, default=256, help="rays per vertex at most (the panel's default)")
    ap.add_argument("--cycles-samples", type=int, default=1024)
    ap.add_argument("--out", default=None)
    ap.add_argument("--no-denoise", dest="denoise", action="store_false", help="bake without Denoise")
    args = ap.parse_args(argv)
    if args.quick:
        args.samples, args.cycles_samples = min(args.samples, 64), min(args.cycles_samples, 16)
    out = args.out or (os.path.join(HERE, "out", "quick") if args.quick else os.path.join(HERE, "results"))
    res = run(args)
    text = markdown(res)
    print("\n" + text)
    os.makedirs(out, exist_ok=True)
    with open(os.path.join(out, "bench_room.md"), "w") as f:
        f.write(text)


if __name__ == "__main__":
    main(sys.argv[1:])
    sys.stdout.flush()
    os._exit(0)

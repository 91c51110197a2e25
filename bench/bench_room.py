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
of two seeds; its noise is RMS(a - b) / 2 / RMS(ref)). Errors are relative RMS over vertices (|.| over RGB):
the whole room, the floor, the floor away from the walls (more than 0.3 m), and the floor's sun patch (vertices
whose Cycles direct lighting exceeds twice the floor's median).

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

REF_ATTR = "bench_ref"
BOUNCES = 4             # as Cycles' default diffuse bounces (its bakes here use 4)


def log(msg):
    print(f"[bench_room {time.strftime('%H:%M:%S')}] {msg}", flush=True)


def rel_rms(x, ref):
    d = x - ref
    return math.sqrt(float(np.mean(np.sum(d * d, axis=1))) / float(np.mean(np.sum(ref * ref, axis=1))))


def read_color(mesh, name):
    buf = np.empty(len(mesh.vertices) * 4, np.float32)
    mesh.attributes[name].data.foreach_get("color", buf)
    return buf.reshape(-1, 4)[:, :3].astype(np.float64)


def cycles_bake(objects, passes, spp, seed):
    """One Cycles Diffuse bake of every object into its REF_ATTR: ([(V, 3) per object], seconds)."""
    scene = bpy.context.scene
    scene.render.engine = 'CYCLES'
    c = scene.cycles
    c.device, c.samples, c.use_denoising, c.seed = 'CPU', int(spp), False, int(seed)
    c.use_adaptive_sampling = False
    c.sample_clamp_direct = c.sample_clamp_indirect = 0.0
    c.diffuse_bounces = BOUNCES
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
    s.auto_order, s.split_sun, s.bake_adaptive = True, True, True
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
        passes = ('DIRECT', 'INDIRECT')
        a, ta = cycles_bake(rm.objects, passes, args.cycles_samples, 1)
        b, tb = cycles_bake(rm.objects, passes, args.cycles_samples, 2)
        ref = [(x + y) / 2 for x, y in zip(a, b)]
        direct, _t = cycles_bake([rm.floor], ('DIRECT',), max(16, args.cycles_samples // 4), 3)
        patch = direct[0].sum(axis=1) > 2.0 * np.median(direct[0].sum(axis=1))
        cat = np.concatenate
        noise = rel_rms(cat(a), cat(b)) / 2.0
        row = dict(key=name, frame=frame, room=rel_rms(cat(prt), cat(ref)), floor=rel_rms(prt[fi], ref[fi]),
                   away=rel_rms(prt[fi][away], ref[fi][away]),
                   patch=rel_rms(prt[fi][patch], ref[fi][patch]) if patch.any() else float("nan"),
                   noise=noise, apply=t_apply, cycles=(ta + tb) / 2,
                   objects={o.name: rel_rms(x, r) for o, x, r in zip(rm.objects, prt, ref)})
        rows.append(row)
        log(f"{name}: room {100 * row['room']:.1f}%, floor {100 * row['floor']:.1f}%, away from walls "
            f"{100 * row['away']:.1f}%, sun patch {100 * row['patch']:.1f}% (Cycles noise {100 * noise:.1f}%, "
            f"{row['cycles']:.1f} s per bake)")
    return dict(rows=rows, keys=t_keys, bake=t_bake, meta=meta, vertices=rm.vertex_count, samples=args.samples,
                cycles_samples=args.cycles_samples)


def markdown(res):
    m = res["meta"]
    out = [f"Room ({res['vertices']} vertices), automatic flow: Key All {res['keys']:.1f} s, one interreflected bake "
           f"{res['bake']:.1f} s (order {m['order']}, {m.get('suns', 0)} split suns, up to {res['samples']} rays, "
           f"{m.get('rays_per_vertex', 0):.0f} per vertex); Cycles Direct+Indirect at {res['cycles_samples']} spp "
           "(mean of two seeds).", "",
           "| key | room | floor | floor away from walls | sun patch | Cycles noise | Apply Lighting s | Cycles bake s |",
           "|---|---|---|---|---|---|---|---|"]
    for r in res["rows"]:
        out.append(f"| {r['key']} (frame {r['frame']}) | {100 * r['room']:.1f}% | {100 * r['floor']:.1f}% | "
                   f"{100 * r['away']:.1f}% | {100 * r['patch']:.1f}% | {100 * r['noise']:.1f}% | {r['apply']:.2f} | "
                   f"{r['cycles']:.1f} |")
    names = list(res["rows"][0]["objects"])
    out += ["", "Per object (rel RMS):", "", "| key | " + " | ".join(names) + " |", "|---" * (len(names) + 1) + "|"]
    for r in res["rows"]:
        out.append(f"| {r['key']} | " + " | ".join(f"{100 * r['objects'][n]:.1f}%" for n in names) + " |")
    return "\n".join(out) + "\n"


def main(argv):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--samples", type=int, default=256)
    ap.add_argument("--cycles-samples", type=int, default=128)
    ap.add_argument("--out", default=None)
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

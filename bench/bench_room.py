"""The room through a day: the automatic flow's error against Cycles at every daytime key, and what it costs.

    .venv/bpy-5.0.1/bin/python bench/bench_room.py [--quick] [--samples N] [--cycles-samples N] [--texel-density D]
                                                   [--out DIR] [--timing [--exact]] [--patch-side N]

The scene is ``bench/room.py`` (separate floor, walls and ceiling, a window, furniture on the floor, Principled
materials, a checker-textured floor, a hand-made light-map UV map on every mesh; light only through the window). The
flow is what a user gets with the automatic settings: time keys of Sky Texture sun positions (``room.DAY``), Auto
Order and Split Sun on, Key All, then one Interreflected bake (adaptive samples, the automatic order, every key's sun
with its own visibility, Target Auto at the default Texels per Metre: light maps for the low-poly meshes, vertices
for the dense ball; the target per object is printed), and per key Apply Lighting at the key's frame (the lighting
the PRT materials show there; the real materials stay on the objects for the Cycles bakes).

The reference per key: a Cycles Diffuse bake, Direct + Indirect without Color (the stored lighting's semantics): of
the vertex objects at once into a FLOAT_COLOR POINT attribute, of each light-mapped object into a float image over
the same UV map at the same resolution (margin 0), the world the Sky Texture at that key's sun (the mean of two
seeds at --cycles-samples; its noise is RMS(a - b) / 2 / RMS(ref), per region). Errors are relative RMS (|.| over
RGB) over vertices and over the covered texels (texel centres inside an island, which is where Cycles bakes; texels
on surfaces in contact, under the furniture and behind the cabinet, left out: ``room.in_contact``): the whole room,
the floor, the floor away from the walls (more than 0.3 m), the floor's sun patch (where its Cycles direct lighting
exceeds twice its median), and per object. The walls, ceiling and furniture are lit mostly by bounced light, which
Cycles resolves slowly: each error is printed as measured and, beside it, with the reference's own noise taken out
(sqrt(max(0, e^2 - noise^2)), the noise of the same region). The references are cached in bench/cache (keyed by the
room's geometry, UVs, each object's target and resolution, the key, the samples and Blender's version): they are
accuracy references; the Cycles time printed is measured again in every run, at 128 samples (``TIMED_SPP``), with
that bake's own error against the reference at the first key and the samples its noise would need for PRT's error
there. The PRT bake uses Auto Samples (the panel's default) unless --samples is given.

Prints a table and writes bench_room.md to --out (default bench/results; --quick: bench/out/quick).

``--timing``: no references, only what the bake costs, in one run: the automatic flow's bake (light maps and the
ball's vertices; seconds, rays, rays/s), one Cycles bake of the same vertices and texels at 128 samples (one
lighting), and the same PRT bake with Target Vertices (every object per vertex); with ``--exact`` then the light-map
bake again with every bounce gathered per texel (``lightmap.PATCH_SIDE`` 0: the bake before patches).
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
REF_IMAGE = "bench_ref"
BOUNCES = 4             # PRT's bounces, as Cycles' default diffuse bounces (--bounces; -1: Auto Bounces)
CYCLES_BOUNCES = 4      # the references' diffuse bounces (--cycles-bounces; 16 or more: converged)
TIMED_SPP = 128         # the Cycles bake timed in every run (a user's one-lighting bake)
QUICK_DENSITY = 6.0     # --quick: texels per metre (a smoke run, not a measurement)
BLOCK = 4               # texels: light maps are compared per texel and per BLOCK x BLOCK block (noise averaged down)
EDGE_CHECK = 4          # the sun patch's border is compared at this many times the floor's light-map density
MIN_PATCH = 200         # fine texels inside a sun patch for its border to be compared

LM = harness.addon_module("bake.transfer.lightmap")
TS = harness.addon_module("bake.store.texel_store")
TX = harness.addon_module("bake.scene.texels")
IMAGES = harness.addon_module("bake.store.images")


def log(msg):
    print(f"[bench_room {time.strftime('%H:%M:%S')}] {msg}", flush=True)


def rel_rms(x, ref):
    d = x - ref
    return math.sqrt(float(np.mean(np.sum(d * d, axis=1))) / float(np.mean(np.sum(ref * ref, axis=1))))


class Region:
    """An error measured against a noisy reference: ``err`` as measured, ``noise`` of the reference there, and
    ``net`` = sqrt(max(0, err^2 - noise^2)) (independent noise adds in quadrature); ``ratio`` the mean PRT / Cycles
    (the bias: 1 = none); ``sq``: the summed squared error without the reference's noise (shares of a whole)."""

    def __init__(self, x, ref, a, b):
        self.sq = (max(0.0, float(np.sum((x - ref) ** 2)) - float(np.sum((a - b) ** 2)) / 4.0)
                   if len(ref) else 0.0)
        self.err = rel_rms(x, ref) if len(ref) else float("nan")
        self.noise = rel_rms(a, b) / 2.0 if len(ref) else float("nan")
        self.net = math.sqrt(max(0.0, self.err ** 2 - self.noise ** 2)) if len(ref) else float("nan")
        self.ratio = float(np.sum(x) / np.sum(ref)) if len(ref) else float("nan")

    def __str__(self):
        return f"{100 * self.err:.1f}% ({100 * self.net:.1f}%)"


class Store:
    """Where one object's lighting is compared: its vertices (``resolution`` 0) or the covered texels of its light
    map (``resolution`` R, ``uv_map``), ``positions`` (N, 3) of the compared points; ``pick(values)`` selects them from
    a per-vertex or per-texel array. Texels: centres inside an island, not in contact (``room.in_contact``)."""

    def __init__(self, ob, depsgraph):
        self.name = ob.name
        self.resolution, self.uv_map = 0, ""
        if TS.is_baked(ob.data):
            meta = TS.read_transfer(ob.data)[1]
            self.resolution, self.uv_map = int(meta["resolution"]), meta["uv_map"]
            ts = TX.texel_samples(ob, depsgraph, self.resolution, self.uv_map)
            keep = ~ts.border & ts.valid
            keep[keep] = ~room.in_contact(ob.name, ts.positions[keep])
            self.index, self.positions = ts.texels[keep], ts.positions[keep]
        else:
            co = np.empty(len(ob.data.vertices) * 3, np.float32)
            ob.data.vertices.foreach_get("co", co)
            M = np.array(ob.matrix_world, np.float64)
            self.index = np.arange(len(ob.data.vertices))
            self.positions = co.reshape(-1, 3).astype(np.float64) @ M[:3, :3].T + M[:3, 3]

    @property
    def label(self):
        return f"texels {self.resolution}x{self.resolution}" if self.resolution else "vertices"

    def pick(self, values):
        return values[self.index]

    def blocks(self, ok):
        """Block ids (of BLOCK x BLOCK texels) of the compared points kept by ``ok``; None for vertices."""
        if not self.resolution:
            return None
        i = self.index[ok]
        R, nb = self.resolution, -(-self.resolution // BLOCK)
        return (i // R // BLOCK) * nb + (i % R) // BLOCK


def block_means(values, ids):
    """The mean of ``values`` (N, 3) per block id (blocks with any point), (B, 3)."""
    uniq, inv = np.unique(ids, return_inverse=True)
    cnt = np.bincount(inv).astype(np.float64)
    return np.stack([np.bincount(inv, values[:, c]) / cnt for c in range(values.shape[1])], axis=1)


def geometry_key(rm, stores):
    """A hash of what the references depend on: every object's name, vertices, matrix, UVs, target, resolution."""
    import hashlib
    h = hashlib.sha1()
    for o, st in zip(rm.objects, stores):
        co = np.empty(len(o.data.vertices) * 3, np.float32)
        o.data.vertices.foreach_get("co", co)
        h.update(o.name.encode())
        h.update(co.tobytes())
        h.update(np.array(o.matrix_world, np.float32).tobytes())
        h.update(f"{st.resolution}:{st.uv_map}".encode())
        if st.resolution:
            uv = np.empty(len(o.data.loops) * 2, np.float32)
            o.data.uv_layers[st.uv_map].data.foreach_get("uv", uv)
            h.update(uv.tobytes())
    return h.hexdigest()[:12]


def reference(rm, stores, key, spp):
    """The mean of two Cycles Direct+Indirect bakes of every room object at ``spp`` and the two bakes, each a list of
    (vertices or R * R texels, 4) arrays (alpha 0: a texel Cycles did not bake): cached."""
    bounced = "" if CYCLES_BOUNCES == 4 else f"_{CYCLES_BOUNCES}b"
    name = f"room_{key}_{spp}{bounced}_{'.'.join(map(str, bpy.app.version))}_{geometry_key(rm, stores)}.npz"
    path = os.path.join(HERE, "cache", name)
    n = len(rm.objects)
    if os.path.exists(path):
        z = np.load(path)
        a, b = [z[f"a{i}"] for i in range(n)], [z[f"b{i}"] for i in range(n)]
    else:
        a, _ta = bake_all(rm.objects, stores, ('DIRECT', 'INDIRECT'), spp, 1)
        b, _tb = bake_all(rm.objects, stores, ('DIRECT', 'INDIRECT'), spp, 2)
        os.makedirs(os.path.dirname(path), exist_ok=True)
        np.savez(path, **{f"a{i}": x for i, x in enumerate(a)}, **{f"b{i}": x for i, x in enumerate(b)})
    return [(x + y) / 2 for x, y in zip(a, b)], a, b


def read_color(mesh, name):
    buf = np.empty(len(mesh.vertices) * 4, np.float32)
    mesh.attributes[name].data.foreach_get("color", buf)
    return buf.reshape(-1, 4).astype(np.float64)


def cycles_bake(objects, passes, spp, seed):
    """One Cycles Diffuse bake of every object into its REF_ATTR: ([(V, 4) per object], seconds)."""
    sup.cycles_settings(bpy.context.scene, spp, seed, CYCLES_BOUNCES, no_clamp=True)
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


def cycles_image_bake(ob, R, uv_map, passes, spp, seed):
    """One Cycles Diffuse bake of ``ob`` into an R x R float image over ``uv_map`` (margin 0; an Image Texture node
    active in each of its materials, removed after): ((R * R, 4) with alpha 0 where nothing was baked, seconds)."""
    sup.cycles_settings(bpy.context.scene, spp, seed, CYCLES_BOUNCES, no_clamp=True)
    return image_bake(ob, R, uv_map, type='DIFFUSE', pass_filter=set(passes))


def image_bake(ob, R, uv_map, **bake):
    """A Cycles bake (``bpy.ops.object.bake`` with ``bake``) of ``ob`` into an R x R float image over ``uv_map``
    (margin 0; an Image Texture node active in each of its materials, removed after): ((R * R, 4) with alpha 0
    where nothing was baked, seconds)."""
    img = bpy.data.images.new(REF_IMAGE, R, R, alpha=True, float_buffer=True, is_data=True)
    img.generated_color = (0.0, 0.0, 0.0, 0.0)
    layers = ob.data.uv_layers
    was_active = layers.active.name
    layers.active = layers[uv_map]
    added = []
    for mat in {slot.material for slot in ob.material_slots if slot.material is not None}:
        node = mat.node_tree.nodes.new('ShaderNodeTexImage')
        node.image = img
        mat.node_tree.nodes.active = node
        added.append((mat, node))
    vl = bpy.context.view_layer
    for o in vl.objects:
        o.select_set(o == ob)
    vl.objects.active = ob
    try:
        t0 = time.perf_counter()
        r = bpy.ops.object.bake(target='IMAGE_TEXTURES', margin=0, **bake)
        dt = time.perf_counter() - t0
        if r != {'FINISHED'}:
            raise RuntimeError(f"Cycles bake failed: {r}")
        px = np.empty(R * R * 4, np.float32)
        img.pixels.foreach_get(px)
    finally:
        for mat, node in added:
            mat.node_tree.nodes.remove(node)
        bpy.data.images.remove(img)
        layers.active = layers[was_active]
    return px.reshape(-1, 4).astype(np.float64), dt


def bake_all(objects, stores, passes, spp, seed):
    """Cycles bakes of every object to its store (the vertex objects in one bake, each light-mapped object in its
    own): ([(V or R * R, 4) per object], seconds)."""
    out, total = [None] * len(objects), 0.0
    vert = [i for i, st in enumerate(stores) if not st.resolution]
    if vert:
        vals, total = cycles_bake([objects[i] for i in vert], passes, spp, seed)
        for i, v in zip(vert, vals):
            out[i] = v
    for i, st in enumerate(stores):
        if st.resolution:
            out[i], dt = cycles_image_bake(objects[i], st.resolution, st.uv_map, passes, spp, seed)
            total += dt
    return out, total


def prt_at(scene, objects, stores, frame):
    """Apply Lighting to ``objects`` at ``frame``: [(V or R * R, 3) per object] and seconds."""
    scene.frame_set(frame)
    vl = bpy.context.view_layer
    for o in vl.objects:
        o.select_set(o in objects)
    t0 = time.perf_counter()
    bpy.ops.prt.apply_lighting()
    dt = time.perf_counter() - t0
    out = []
    for o, st in zip(objects, stores):
        if st.resolution:
            px = np.empty(st.resolution ** 2 * 4, np.float32)
            bpy.data.images[IMAGES.lighting_image_name(o.name)].pixels.foreach_get(px)
            out.append(px.reshape(-1, 4)[:, :3].astype(np.float64))
        else:
            out.append(read_color(o.data, "prt_lighting")[:, :3])
    return out, dt


def compared(prt, ref, a, b, st):
    """(prt, ref, a, b) at the store's compared points that both Cycles bakes covered (RGB)."""
    x = [st.pick(v) for v in (prt, ref, a, b)]
    ok = (x[2][:, 3] > 0) & (x[3][:, 3] > 0) if st.resolution else np.ones(len(x[0]), dtype=bool)
    return [v[ok, :3] for v in x], ok


def judged(values, ref, a, b, stores, key):
    """One bake's ``values`` (a list per object, as ``bake_all``'s) against the reference at ``key``: dict(key, room,
    objects) of Regions (the reference's noise taken out as for PRT's)."""
    parts = [compared(*x, st)[0] for *x, st in zip(values, ref, a, b, stores)]
    room_region = Region(*(np.concatenate([p[j] for p in parts]) for j in range(4)))
    return dict(key=key, room=room_region, objects={st.name: Region(*p) for st, p in zip(stores, parts)})


def prt_bake(rm, samples, **target):
    """The automatic flow's interreflected bake of the room (Target Auto unless ``target``), ``BOUNCES`` bounces:
    (seconds, the floor's metadata)."""
    vl = bpy.context.view_layer
    for o in vl.objects:
        o.select_set(o in rm.objects)
    vl.objects.active = rm.floor
    t0 = time.perf_counter()
    bpy.ops.prt.bake_transfer(order=0, samples=samples, mode='INTERREFLECTED', bounces=BOUNCES, adaptive=True,
                              **target)
    dt = time.perf_counter() - t0
    me = rm.floor.data
    return dt, (TS.read_transfer(me)[1] if TS.is_baked(me) else me["prt"].to_dict())


def emit_bake(ob, R, uv_map):
    """Cycles Emit bake of ``ob``'s (PRT) materials into an R x R float image over ``uv_map``: (R * R, 3)."""
    sup.cycles_settings(bpy.context.scene, 1, 1, 0)
    return image_bake(ob, R, uv_map, type='EMIT')[0][:, :3]


def grown(mask, n):
    """``mask`` (R, R) grown by ``n`` texels (8 neighbours)."""
    R = mask.shape[0]
    for _ in range(n):
        P = np.pad(mask, 1)
        mask = np.any([P[1 + dy:R + 1 + dy, 1 + dx:R + 1 + dx] for dy in (-1, 0, 1) for dx in (-1, 0, 1)], axis=0)
    return mask


def patch_mask(direct, compared, R):
    """(R, R) bool: the sun patch in a noisy direct-light bake (R * R,): above halfway between the compared texels'
    median and their 99th percentile, specks of noise taken out (an opening: shrunk, then grown by a texel)."""
    lo, hi = np.median(direct[compared]), np.percentile(direct[compared], 99)
    lit = ((direct > 0.5 * (lo + hi)) & compared).reshape(R, R)
    return grown(~grown(~lit, 1), 1) & lit


def sun_borders(scene, rm, st, spp, factor=EDGE_CHECK):
    """The floor's sun patch at ``factor`` times its light map's density, per key: the PRT material (Set Up, an Emit
    bake: albedo x lighting) against a Cycles Diffuse bake with Color (Direct + Indirect) at that density, over the
    fine texels inside the floor's islands and not in contact; the border band (within 2 light-map texels of the
    patch's edge in Cycles' direct light) against the patch's inside. [dict(key, border, inside: rel RMS)]."""
    R = st.resolution * factor
    dg = bpy.context.evaluated_depsgraph_get()
    ts = TX.texel_samples(rm.floor, dg, R, st.uv_map)
    keep = ~ts.border & ts.valid
    keep[keep] = ~room.in_contact(rm.floor.name, ts.positions[keep])
    compared = np.zeros(R * R, dtype=bool)
    compared[ts.texels[keep]] = True
    vl = bpy.context.view_layer
    for o in vl.objects:
        o.select_set(o == rm.floor)
    vl.objects.active = rm.floor
    bpy.ops.prt.setup_shading(glossy=False)
    ours = {}
    for name, frame, *_rest in room.DAY:
        scene.frame_set(frame)
        ours[name] = emit_bake(rm.floor, R, st.uv_map)
    bpy.ops.prt.remove_shading()
    rows = []
    for name, frame, elevation, rotation, strength in room.DAY:
        room.sky_world(scene, elevation, rotation, strength)
        ref = cycles_image_bake(rm.floor, R, st.uv_map, ('DIRECT', 'INDIRECT', 'COLOR'), spp, 1)[0][:, :3]
        direct = cycles_image_bake(rm.floor, R, st.uv_map, ('DIRECT',), max(16, spp // 4), 2)[0][:, :3].sum(axis=1)
        lit = patch_mask(direct, compared, R)
        edge = lit ^ grown(lit, 1)
        band = grown(edge, 2 * factor).ravel() & compared
        inside = lit.ravel() & ~band & compared
        if inside.sum() < MIN_PATCH:
            log(f"{name}: no sun patch on the floor ({int(lit.sum())} lit fine texels)")
            continue
        rows.append(dict(key=name, border=rel_rms(ours[name][band], ref[band]),
                         inside=rel_rms(ours[name][inside], ref[inside]), n=(int(band.sum()), int(inside.sum()))))
        log(f"{name}: the floor's sun-patch border at {factor}x its light map's density {100 * rows[-1]['border']:.1f}%, "
            f"its inside {100 * rows[-1]['inside']:.1f}% ({rows[-1]['n'][0]:,} and {rows[-1]['n'][1]:,} fine texels)")
    return rows


def timing(args):
    """``--timing``: the light-map bake, one Cycles bake of the same points at TIMED_SPP, the vertex bake."""
    scene, rm = setup(args)
    t0 = time.perf_counter()
    bpy.ops.prt.key_daytime()
    log(f"keyed {len(room.DAY)} keys in {time.perf_counter() - t0:.1f} s")
    t_tex, meta = prt_bake(rm, args.samples)
    dg = bpy.context.evaluated_depsgraph_get()
    stores = [Store(o, dg) for o in rm.objects]
    texels = sum(st.resolution ** 2 for st in stores)
    log(f"light-map bake (Target Auto, {', '.join(f'{st.name} {st.label}' for st in stores)}): {t_tex:.1f} s, "
        f"{meta['rays']:,} rays in the bake's {meta['seconds']:.1f} s ({meta['rays'] / meta['seconds'] / 1e6:.2f} M "
        f"rays/s), order {meta['order']}; load average {os.getloadavg()[0]:.1f}")
    _vals, t_cyc = bake_all(rm.objects, stores, ('DIRECT', 'INDIRECT'), TIMED_SPP, 3)
    log(f"Cycles bake of the same vertices and light maps ({texels:,} texels in the maps) at {TIMED_SPP} spp: {t_cyc:.1f} s; "
        f"load average {os.getloadavg()[0]:.1f}")
    t_vert, vmeta = prt_bake(rm, args.samples, target='VERTICES')
    log(f"vertex bake (Target Vertices, {rm.vertex_count} vertices): {t_vert:.1f} s, {vmeta['rays']:,} rays "
        f"({vmeta['rays'] / vmeta['seconds'] / 1e6:.2f} M rays/s); load average {os.getloadavg()[0]:.1f}")
    log(f"light maps / Cycles: {t_tex / t_cyc:.2f}x the time")
    if args.exact:
        LM.PATCH_SIDE = 0
        t_ex, emeta = prt_bake(rm, args.samples)
        log(f"light-map bake with every bounce per texel (lightmap.PATCH_SIDE 0, the bake before patches): {t_ex:.1f} "
            f"s, {emeta['rays']:,} rays; load average {os.getloadavg()[0]:.1f}")


def setup(args):
    """The room with the automatic flow's settings and the day's time keys (not keyed yet): (scene, room)."""
    scene = harness.reset(automatic=True)        # the panel's defaults: Target Auto, Texels per Metre
    rm = room.build(args.quick)
    room.sky_world(scene, *room.DAY[0][2:4])
    s = scene.prt
    s.bake_denoise = args.denoise
    if args.texel_density is not None:
        s.bake_texel_density = args.texel_density
    scene.render.engine = 'CYCLES'              # the automatic order fits what Cycles shades
    for name, frame, elevation, rotation, strength in room.DAY:
        k = s.time_keys.add()
        k.name, k.frame, k.source = name, frame, 'SKY'
        k.sun_elevation, k.sun_rotation, k.strength = math.radians(elevation), math.radians(rotation), strength
    log(f"room: {len(rm.objects)} objects, {rm.vertex_count} vertices; target {s.bake_target}, "
        f"{s.bake_texel_density:g} texels per metre")
    return scene, rm


def run(args):
    scene, rm = setup(args)
    t0 = time.perf_counter()
    bpy.ops.prt.key_daytime()
    t_keys = time.perf_counter() - t0
    t_bake, meta = prt_bake(rm, args.samples)
    dg = bpy.context.evaluated_depsgraph_get()
    stores = [Store(o, dg) for o in rm.objects]
    fi = rm.objects.index(rm.floor)
    log(f"keyed {len(room.DAY)} keys in {t_keys:.1f} s; baked in {t_bake:.1f} s: order {meta['order']}, "
        f"{meta.get('suns', 0)} suns; " + ", ".join(f"{st.name} {st.label}" for st in stores))
    rows, t_cycles = [], 0.0
    for name, frame, elevation, rotation, strength in room.DAY:
        prt, t_apply = prt_at(scene, rm.objects, stores, frame)
        room.sky_world(scene, elevation, rotation, strength)
        ref, a, b = reference(rm, stores, name, args.cycles_samples)
        parts = [compared(*x, st) for *x, st in zip(prt, ref, a, b, stores)]
        if not rows:                                                                    # timed once
            one, t_cycles = bake_all(rm.objects, stores, ('DIRECT', 'INDIRECT'), min(TIMED_SPP, args.cycles_samples), 3)
            timed = judged(one, ref, a, b, stores, name)
            log(f"one Cycles bake of the room at {min(TIMED_SPP, args.cycles_samples)} spp: {t_cycles:.1f} s, room "
                f"{timed['room']} at {name}; the PRT bake: {t_bake:.1f} s ({meta['rays']:,} rays, "
                f"{meta['rays'] / meta['seconds'] / 1e6:.2f} M rays/s over the bake); load average "
                f"{os.getloadavg()[0]:.1f}")
        fl, ok = parts[fi]
        direct = bake_all([rm.floor], [stores[fi]], ('DIRECT',), max(16, args.cycles_samples // 4), 3)[0][0]
        direct = stores[fi].pick(direct)[ok, :3].sum(axis=1)
        patch = direct > 2.0 * np.median(direct)
        pos = stores[fi].positions[ok]
        away = (np.abs(pos[:, 0]) < room.WIDTH / 2 - 0.3) & (np.abs(pos[:, 1]) < room.DEPTH / 2 - 0.3)
        cat = np.concatenate
        row = dict(key=name, frame=frame, room=Region(*(cat([p[0][j] for p in parts]) for j in range(4))),
                   floor=Region(*fl), away=Region(*(x[away] for x in fl)), patch=Region(*(x[patch] for x in fl)),
                   apply=t_apply,
                   objects={o.name: Region(*p[0]) for o, p in zip(rm.objects, parts)},
                   blocks={o.name: Region(*(block_means(x, st.blocks(p[1])) for x in p[0]))
                           for o, p, st in zip(rm.objects, parts, stores) if st.resolution})
        rows.append(row)
        log(f"{name}: room {row['room']}, floor {row['floor']}, away from walls {row['away']}, sun patch "
            f"{row['patch']} (measured, and without the reference's noise)")
    borders = sun_borders(scene, rm, stores[fi], max(16, args.cycles_samples // 4)) if stores[fi].resolution else []
    return dict(rows=rows, keys=t_keys, bake=t_bake, meta=meta, vertices=rm.vertex_count, samples=args.samples,
                borders=borders,
                cycles_samples=args.cycles_samples, timed_spp=min(TIMED_SPP, args.cycles_samples), cycles=t_cycles,
                timed=timed,
                stores={st.name: st for st in stores}, density=scene.prt.bake_texel_density)


def bounces_text(meta):
    """The bake's bounces in words (with Auto Bounces: the count it chose and what it estimated still to come)."""
    if meta.get("auto_bounces"):
        return f"{meta['bounces']} automatic bounces (light still to come {meta['bounce_remaining']:.2f}%)"
    return f"{meta['bounces']} bounces"


def samples_text(samples):
    """The PRT bake's samples in words (0: Auto Samples' counts)."""
    if samples:
        return f"up to {samples} rays"
    sc = harness.addon_module("bake.schema")
    return (f"Auto Samples: up to {sc.auto_samples('INTERREFLECTED', True)} rays per vertex, "
            f"{sc.auto_samples('INTERREFLECTED', True, texels=True)} per texel")


def timed_text(res):
    """The timed Cycles bake: its time, its error at its key against PRT's there, and the samples its noise
    (falling as 1 / sqrt(spp): it is unbiased) would need for PRT's error."""
    t, spp = res["timed"], res["timed_spp"]
    prt = next(r for r in res["rows"] if r["key"] == t["key"])["room"]
    text = (f"One Cycles bake of the room at {spp} spp (one lighting): {res['cycles']:.1f} s, against the reference "
            f"at {t['key']}: room {t['room']} (PRT's {prt}; per object in the last row of the per-object table)")
    if prt.net > 0 and t["room"].net > prt.net:
        need = spp * (t["room"].net / prt.net) ** 2
        text += (f"; for PRT's error there Cycles would need about {need:,.0f} spp, about "
                 f"{res['cycles'] * need / spp:,.0f} s")
    return text + "."


def markdown(res):
    m = res["meta"]
    stores = res["stores"]
    tex = [st for st in stores.values() if st.resolution]
    out = [f"Room ({res['vertices']} vertices; Target Auto at {res['density']:g} texels per metre: {len(tex)} light "
           f"maps, {sum(len(st.index) for st in tex):,} texels compared), automatic flow: Key All {res['keys']:.1f} s, "
           f"one interreflected bake {res['bake']:.1f} s (order {m['order']}, {bounces_text(m)}, {m.get('suns', 0)} "
           f"split suns, {samples_text(res['samples'])}); reference: Cycles Direct+Indirect at {res['cycles_samples']} "
           f"spp (mean of two seeds, {CYCLES_BOUNCES} diffuse bounces) to the same vertices and texels. Each cell: "
           f"relative RMS as measured (and with the reference's own noise there taken out). {timed_text(res)}", "",
           "| key | room | floor | floor away from walls | sun patch | reference noise (room / walls) | "
           "Apply Lighting s |",
           "|---|---|---|---|---|---|---|"]
    for r in res["rows"]:
        walls = [v.noise for k, v in r["objects"].items() if "wall" in k.lower()]
        out.append(f"| {r['key']} (frame {r['frame']}) | {r['room']} | {r['floor']} | {r['away']} | {r['patch']} | "
                   f"{100 * r['room'].noise:.1f}% / {100 * min(walls):.0f}-{100 * max(walls):.0f}% | "
                   f"{r['apply']:.2f} |")
    names = list(res["rows"][0]["objects"])
    out += ["", "Per object (rel RMS as measured, and without the reference's noise):", "",
            "| key | " + " | ".join(names) + " |", "|---" * (len(names) + 1) + "|",
            "| target | " + " | ".join(stores[n].label for n in names) + " |"]
    for r in res["rows"]:
        out.append(f"| {r['key']} | " + " | ".join(str(r['objects'][n]) for n in names) + " |")
    t = res["timed"]
    out.append(f"| one Cycles bake at {res['timed_spp']} spp, {t['key']} | " +
               " | ".join(str(t['objects'][n]) for n in names) + " |")
    out += ["", "Where the room's error is: each object's share of the room's squared error (without the reference's "
            "noise):", "", "| key | " + " | ".join(names) + " |", "|---" * (len(names) + 1) + "|"]
    for r in res["rows"]:
        total = sum(r['objects'][n].sq for n in names) or 1.0
        out.append(f"| {r['key']} | " + " | ".join(f"{100 * r['objects'][n].sq / total:.0f}%" for n in names) + " |")
    bn = list(res["rows"][0]["blocks"])
    out += ["", f"Light maps per {BLOCK} x {BLOCK}-texel block (the mean of the covered texels in each: both bakes' "
            f"noise averaged down about {BLOCK}x, what is left is bias and resolution):", "",
            "| key | " + " | ".join(bn) + " |", "|---" * (len(bn) + 1) + "|"]
    for r in res["rows"]:
        out.append(f"| {r['key']} | " + " | ".join(str(r['blocks'][n]) for n in bn) + " |")
    if res["borders"]:
        out += ["", f"The floor's sun patch at {EDGE_CHECK}x its light map's density (the PRT material's Emit bake "
                "against a Cycles Diffuse bake with Color at that density; one seed, its noise not taken out): the "
                "border band (2 light-map texels either side of the patch's edge) and the inside of the patch:", "",
                "| key | border | inside | border / inside |", "|---|---|---|---|"]
        for b in res["borders"]:
            out.append(f"| {b['key']} | {100 * b['border']:.1f}% | {100 * b['inside']:.1f}% | "
                       f"{b['border'] / max(b['inside'], 1e-9):.2f} |")
    out += ["", "Bias per object: mean PRT / mean Cycles (1.00: none), and the reference's noise:", "",
            "| key | " + " | ".join(names) + " |", "|---" * (len(names) + 1) + "|"]
    for r in res["rows"]:
        out.append(f"| {r['key']} | " + " | ".join(f"{r['objects'][n].ratio:.3f} ({100 * r['objects'][n].noise:.1f}%)"
                                                  for n in names) + " |")
    return "\n".join(out) + "\n"


def main(argv):
    global BOUNCES, CYCLES_BOUNCES
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--samples", type=int, default=0,
                    help="rays per vertex and texel at most (default 0: Auto Samples, the panel's default)")
    ap.add_argument("--cycles-samples", type=int, default=256,
                    help="samples of each of the two reference bakes (the texels are 16x the vertices' points)")
    ap.add_argument("--texel-density", type=float, default=None,
                    help="Texels per Metre (default: the panel's default)")
    ap.add_argument("--out", default=None)
    ap.add_argument("--no-denoise", dest="denoise", action="store_false", help="bake without Denoise")
    ap.add_argument("--timing", action="store_true", help="only time the bakes: light maps, Cycles, vertices")
    ap.add_argument("--exact", action="store_true", help="--timing: then the light maps with every bounce per texel")
    ap.add_argument("--bounces", type=int, default=BOUNCES, help="PRT's bounces (-1: Auto Bounces)")
    ap.add_argument("--cycles-bounces", type=int, default=CYCLES_BOUNCES, help="the references' diffuse bounces")
    ap.add_argument("--no-sun-edges", dest="sun_edges", action="store_false",
                    help="light maps without their sun edges (bake.transfer.sunedges.FACTOR 0: the bake before them)")
    ap.add_argument("--patch-side", type=int, default=None,
                    help="lightmap.PATCH_SIDE for the bake (0: every bounce per texel, the bake before patches)")
    args = ap.parse_args(argv)
    BOUNCES, CYCLES_BOUNCES = args.bounces, args.cycles_bounces
    if args.quick:
        args.samples, args.cycles_samples = min(args.samples or 64, 64), min(args.cycles_samples, 16)
        args.texel_density = QUICK_DENSITY if args.texel_density is None else args.texel_density
    if args.patch_side is not None:
        LM.PATCH_SIDE = args.patch_side
    if not args.sun_edges:
        harness.addon_module("bake.transfer.sunedges").FACTOR = 0
    if args.timing:
        return timing(args)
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

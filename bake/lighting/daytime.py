# SPDX-License-Identifier: GPL-3.0-or-later
"""Keyframed lighting: daytime relighting animations of the shared "PRT Lighting" node group.

Every SH coefficient of the group is keyed, with **linear** interpolation by default: interpolating SH
coefficients linearly is interpolating the lighting (and, by linearity of transfer, every vertex's shading) linearly
between the keys. Blender's default Bezier keys would ease in and out instead (still exact at the keys and at the
midpoint of two keys, not elsewhere).

Animation data differs between Blender versions: 4.2 has ``Action.fcurves``; 4.4+ has layered actions whose
F-curves live in a channelbag per slot (5.0 removed ``Action.fcurves``). :func:`fcurves` hides the difference.

``frame_set`` only evaluates a node group's animation while a material in the scene uses the group, so code that
needs the lighting at a frame evaluates the F-curves itself (:func:`lighting_at`).
"""

import os
import re

import numpy as np

from ... import sh
from ..errors import WorldError
from . import lighting, nodes, world

_PATH = re.compile(r'^nodes\["L(\d+)"\]\.inputs\[(\d)\]\.default_value$')
_SUN_PATH = re.compile(r'^nodes\["Sun(\d+)"\]\.inputs\[(\d)\]\.default_value$')


def fcurves(id_data):
    """The F-curves of an ID's action (4.2 legacy actions and 4.4+/5.0 layered actions alike)."""
    ad = getattr(id_data, "animation_data", None)
    if ad is None or ad.action is None:
        return []
    act = ad.action
    layers = getattr(act, "layers", None)
    if layers is not None and len(layers):
        slot = getattr(ad, "action_slot", None)
        out = []
        for layer in layers:
            for strip in layer.strips:
                cb = strip.channelbag(slot) if slot is not None else None
                if cb is not None:
                    out.extend(cb.fcurves)
        return out
    return list(getattr(act, "fcurves", ()))


def is_animated(group=None):
    group = group or _group()
    return group is not None and any(_PATH.match(fc.data_path) for fc in fcurves(group))


def _group():
    import bpy
    return bpy.data.node_groups.get(nodes.GROUP_NAME)


def keyframe(frame, coeffs, interpolation='LINEAR', sun_fluxes=None):
    """Set the group to ``coeffs`` (n*n, 3) (and the split suns' fluxes (suns, 3), when given) and key every
    coefficient (and sun) at ``frame``. Returns the number of keys."""
    group = lighting.push_to_group(np.asarray(coeffs, dtype=np.float64))
    if sun_fluxes is not None:
        nodes.set_sun_values(group, sun_fluxes)
    count = 0
    driven = nodes.driven_paths(group)
    for prefix in ("L", "Sun"):
        i = 0
        while (node := group.nodes.get(f"{prefix}{i}")) is not None:
            for c in range(3):
                if f'nodes["{node.name}"].inputs[{c}].default_value' not in driven:     # lamps drive their own
                    node.inputs[c].keyframe_insert("default_value", frame=frame)
                    count += 1
            i += 1
    for fc in fcurves(group):
        if _PATH.match(fc.data_path) or _SUN_PATH.match(fc.data_path):
            for kp in fc.keyframe_points:
                if abs(kp.co[0] - frame) < 1e-6:
                    kp.interpolation = interpolation
            fc.update()
    return count


def clear():
    """Remove every lighting keyframe of the group (its current values stay)."""
    group = _group()
    if group is None or group.animation_data is None:
        return 0
    n = len(fcurves(group))
    group.animation_data_clear()
    return n


def keyed_frames(group=None):
    group = group or _group()
    frames = set()
    for fc in fcurves(group) if group is not None else ():
        if _PATH.match(fc.data_path):
            frames.update(round(kp.co[0], 3) for kp in fc.keyframe_points)
    return sorted(frames)


def frame_order(keys):
    """The indices of the time keys in frame order (ties keep their list order): the order the list shows."""
    return sorted(range(len(keys)), key=lambda i: (keys[i].frame, i))


def swap_with_neighbour(keys, index, step):
    """Move key ``index`` one place earlier (step -1) or later (+1) in time by swapping its frame with the key next
    to it in frame order. Returns the neighbour's index, or None when the key is already the first/last."""
    order = frame_order(keys)
    pos = order.index(index) + step
    if not 0 <= pos < len(order):
        return None
    other = order[pos]
    a, b = keys[index], keys[other]
    if a.frame == b.frame:
        return other
    a.frame, b.frame = b.frame, a.frame
    return other


def current_lighting(scene, frame=None):
    """The lighting the materials show at ``frame`` (default: the scene's current frame), (k, 3) float64 or None.

    When the shared group is keyframed (daytime relighting), its F-curves are evaluated at the frame; otherwise this
    is ``lighting.scene_lighting``.
    """
    if is_animated():
        f = scene.frame_current + scene.frame_subframe if frame is None else frame
        return lighting_at(f)
    return lighting.scene_lighting(scene)


def lighting_at(frame, group=None):
    """The group's coefficients (count, 3) at ``frame``: F-curves evaluated where keyed, node values elsewhere."""
    group = group or _group()
    if group is None:
        return None
    values = nodes.group_values(group)
    for fc in fcurves(group):
        m = _PATH.match(fc.data_path)
        if m:
            i, c = int(m.group(1)), int(m.group(2))
            if i < len(values) and c < 3:
                values[i, c] = fc.evaluate(frame)
    return values


def suns_at(frame, count, group=None):
    """The split suns' RGB fluxes (count, 3) at ``frame``: F-curves evaluated where keyed, node values elsewhere."""
    group = group or _group()
    out = np.zeros((count, 3))
    if group is None:
        return out
    for s in range(count):
        node = group.nodes.get(f"Sun{s}")
        if node is not None:
            out[s] = [node.inputs[c].default_value for c in range(3)]
    for fc in fcurves(group):
        m = _SUN_PATH.match(fc.data_path)
        if m and int(m.group(1)) < count and int(m.group(2)) < 3:
            out[int(m.group(1)), int(m.group(2))] = fc.evaluate(frame)
    return out


def key_coefficients(scene, key, order, suns=None):
    """(order**2, 3) lighting for one time key: its HDRI projected, scaled and rotated (key Z, then the scene's).

    ``suns``: a list to split the key's dominant sun out into (see ``world.project_source``): appended as
    (direction rotated by the key's Z rotation but not the scene's, flux scaled by the key's strength but not the
    scene's, its disc), the form ``lighting.store`` keeps.
    """
    import bpy
    from mathutils import Matrix
    nodes.require_finite((key.strength, key.rotation_z), f"Time key '{key.name}': its Strength or Rotation")
    key_suns = [] if suns is not None else None
    if getattr(key, "source", 'HDRI') == 'SKY':
        coeffs, warnings = _sky_coefficients(scene, key, order, key_suns)
    else:
        path = bpy.path.abspath(key.filepath)
        if not key.filepath or not os.path.isfile(path):
            raise WorldError(f"Time key '{key.name}' (frame {key.frame}): HDRI file not found: "
                                   f"{key.filepath!r}")
        had = set(bpy.data.images)
        try:
            img = bpy.data.images.load(path, check_existing=True)
        except RuntimeError as ex:
            raise WorldError(f"Time key '{key.name}': cannot read {key.filepath!r}: {ex}") from None
        try:
            source = world.WorldSource('IMAGE', image=img, scale=np.full(3, float(key.strength)))
            coeffs, warnings = world.project_source(scene, source, order, suns=key_suns)
        finally:
            if img not in had:
                bpy.data.images.remove(img)     # loaded only to read its pixels: leave no image behind
    Rz = np.array(Matrix.Rotation(key.rotation_z, 3, 'Z'), dtype=np.float64)
    if key_suns:
        suns.extend((Rz @ d, np.asarray(f, dtype=np.float64), disc) for d, f, disc in key_suns)
    return lighting.to_scene(scene, coeffs, Rz), [f"time key '{key.name}': {w}" for w in warnings]


SKY_CACHE_ORDER = 16      # Sky keys are projected once at this order (auto.REFERENCE_ORDER) and truncated
SKY_CACHE_SIZE = 64
_SKY_CACHE = {}           # (sun elevation, rotation, strength, render width, samples) -> (coeffs, suns, warnings)


def _sky_coefficients(scene, key, order, suns=None):
    """SH of Blender's Sky Texture (its default physical model) at the key's sun position, with the sun disc as an
    exact directional term (bake.lighting.world's render path): split out into ``suns`` when given, else projected.

    One render per sky: the sky without its sun is projected at ``SKY_CACHE_ORDER`` (or ``order`` when higher; lower
    when the render has too few rows for it) and kept (``_SKY_CACHE``) with the measured sun, so Key All's order
    choice, its keys and a bake's automatic order (each asks for every key) render it once; lower orders are its
    truncation (the projection of each coefficient does not depend on the order)."""
    s = scene.prt
    cache_key = (float(key.sun_elevation), float(key.sun_rotation), float(key.strength), int(s.render_resolution),
                 int(s.render_samples))
    hit = _SKY_CACHE.get(cache_key)
    if hit is None or hit[0].shape[0] < order * order:
        rows = max(8, cache_key[3] // 2 * 2) // 2               # world.render_world's image height
        hit = _render_sky(scene, key, max(order, min(SKY_CACHE_ORDER, (rows + 1) // 2)))
        if len(_SKY_CACHE) >= SKY_CACHE_SIZE:
            _SKY_CACHE.pop(next(iter(_SKY_CACHE)))
        _SKY_CACHE[cache_key] = hit
    rest, sky_suns, warnings = hit
    coeffs = rest[:order * order].copy()
    if suns is not None:
        suns.extend((d.copy(), f.copy(), disc) for d, f, disc in sky_suns)
    else:
        for d, f, _disc in sky_suns:            # a directional term: the projection of f delta(w - d) is f y(d)
            coeffs += sh.basis(d, order)[0][:, None] * f[None, :]
    return coeffs, list(warnings)


def clear_sky_cache():
    _SKY_CACHE.clear()


def _render_sky(scene, key, order):
    """(coefficients without the sun (order**2, 3), [(sun direction, flux, disc)], warnings) of the key's Sky Texture,
    rendered in a temporary world; the scene's world is restored."""
    import bpy
    tmp = bpy.data.worlds.new(f"PRT Sky key {key.name}")
    old = scene.world
    try:
        if bpy.app.version < (5, 0, 0):
            tmp.use_nodes = True
        tree = tmp.node_tree
        sky = tree.nodes.new('ShaderNodeTexSky')
        sky.sun_elevation, sky.sun_rotation = key.sun_elevation, key.sun_rotation
        bg = tree.nodes["Background"]
        bg.inputs["Strength"].default_value = float(key.strength)
        tree.links.new(sky.outputs["Color"], bg.inputs["Color"])
        scene.world = tmp
        s = scene.prt
        found = []
        coeffs, warnings = world.project_source(scene, world.analyze(scene), order, s.render_resolution,
                                                s.render_samples, suns=found)
        return coeffs, found, warnings
    finally:
        scene.world = old
        bpy.data.worlds.remove(tmp)


def key_all(scene, order, interpolation='LINEAR', split_sun=None):
    """Convert every time key of the scene and keyframe the shared group (replacing earlier lighting keys); with
    ``split_sun`` (default: the scene's Split Sun) each key's dominant sun becomes an exact directional light.

    All keys are converted before anything is changed: a missing file changes nothing. Returns (keys, warnings).
    """
    keys = list(scene.prt.time_keys)
    if not keys:
        raise WorldError("There are no time keys: add some in the Daytime panel")
    frames = [k.frame for k in keys]
    if len(set(frames)) != len(frames):
        dup = sorted({f for f in frames if frames.count(f) > 1})
        raise WorldError(f"Several time keys share frame(s) {dup}: give each key its own frame")
    split = bool(scene.prt.split_sun if split_sun is None else split_sun)
    converted, warnings, all_suns = [], [], []
    for key in keys:
        key_suns = [] if split else None
        coeffs, w = key_coefficients(scene, key, order, key_suns)
        first = len(all_suns)
        all_suns.extend(key_suns or ())
        converted.append((key.frame, coeffs, range(first, len(all_suns))))
        warnings.extend(w)
    # The scene's split suns are exactly the keys' suns (none without Split Sun): each key's sun shines at its key
    # only, and linear keys fade one into the next, which is the linear interpolation of the whole lighting. The
    # bake gives every one of them its own visibility.
    lighting.store_suns(scene, all_suns)
    k = lighting.strength(scene)
    clear()
    for frame, coeffs, own in sorted(converted, key=lambda fc: fc[0]):
        fluxes = np.zeros((len(all_suns), 3))
        for j in own:
            fluxes[j] = all_suns[j][1] * k
        keyframe(frame, coeffs, interpolation, sun_fluxes=fluxes if all_suns or _has_sun_nodes() else None)
    # Show the lighting of the current frame in the node values too.
    group = _group()
    nodes.set_lighting_values(group, lighting_at(scene.frame_current, group))
    if all_suns:
        nodes.set_sun_values(group, suns_at(scene.frame_current, len(all_suns), group))
    if split:
        warnings.append(f"{len(all_suns)} key sun{'s' if len(all_suns) != 1 else ''} split out: bake again so each "
                        "gets its own shadow")
    return len(converted), warnings


def _has_sun_nodes():
    group = _group()
    return group is not None and group.nodes.get("Sun0") is not None

# SPDX-License-Identifier: GPL-3.0-or-later
"""Relighting baked objects on the CPU: per-vertex (or per-texel) lighting under the scene's current SH lighting,
written into the ``prt_lighting`` color attribute (or the light map's lighting image) (``prt.apply_lighting``), and
for bakes with sun gradients (relit glossy objects) the glossy fill's gradient under the suns' fluxes
(``vertex_store.write_fill``).

The lighting is the one the materials show at the frame (``daytime.current_lighting``: keyframed daytime lighting
when the group is animated). A bake and the lighting are combined over their common bands. A bake's split suns are
used when the scene's split suns match them (same count, directions within ``SUN_TOLERANCE_DEGREES``); their
fluxes are the keyed ones under daytime keys. Its local lamps' columns use the lamps' Color x Power now, when each
baked lamp is still where it was (``lamps.LocalLamp.key``). Every object is checked before anything is written: one refused
object writes nothing.
"""

import numpy as np

from .. import schema
from ..errors import BakeError, WorldError
from ..scene import lamps
from ..lighting import daytime, lighting
from ..store import texel_store, vertex_store
from . import stale

SUN_TOLERANCE_DEGREES = 0.5


class Relight:
    """What :func:`apply_lighting` did: ``done`` (object names written), ``warnings``, ``errors`` (refusals: then
    nothing was written)."""

    def __init__(self):
        self.done, self.warnings, self.errors = [], [], []


def sun_fluxes(scene, baked_dirs, tol_degrees=SUN_TOLERANCE_DEGREES):
    """The fluxes (suns, 3) of the scene's split suns and Sun lamps (``lighting.all_suns``) matching the baked sun
    directions, or None."""
    suns = lighting.all_suns(scene)
    if len(suns) != len(baked_dirs):
        return None
    out = []
    for d0, (d, f) in zip(baked_dirs, suns):
        if float(np.dot(d0, d / np.linalg.norm(d))) < np.cos(np.radians(tol_degrees)):
            return None
        out.append(f)
    out = np.array(out).reshape(-1, 3)
    if daytime.is_animated():
        # Daytime keys: each key's sun shines at its own key and fades to the next (keyframed fluxes); Sun lamps
        # keep their own Strength and Color (keyed or not) as the frame evaluated them.
        world = len(lighting.scene_suns(scene))
        out[:world] = daytime.suns_at(scene.frame_current + scene.frame_subframe, world)
    return out


def lamp_fluxes(scene, keys):
    """The Color x Power (lamps, 3) of the scene's local lamps matching the baked ``keys`` (``LocalLamp.key``:
    none moved, turned or resized), or None."""
    now = {}
    for lamp in lamps.local_lamps(scene):
        now.setdefault(lamp.key, []).append(lamp.flux)
    out = []
    for k in keys:
        if not now.get(k):
            return None
        out.append(now[k].pop(0))
    return np.array(out).reshape(-1, 3)


def _column_fluxes(scene, name, sun_dirs, keys, warnings):
    """The fluxes of a bake's light columns (split suns, then lamps); a part the scene no longer matches is zero,
    with a warning."""
    suns = sun_fluxes(scene, sun_dirs) if len(sun_dirs) else np.zeros((0, 3))
    if suns is None:
        warnings.append(f"'{name}': baked with {len(sun_dirs)} sun(s) the scene's lighting does not have (in those "
                        "directions): sun left out, bake again")
        suns = np.zeros((len(sun_dirs), 3))
    local = lamp_fluxes(scene, keys)
    if local is None:
        warnings.append(f"'{name}': baked with lamps that were moved, changed or removed since: their light is "
                        "left out, bake again")
        local = np.zeros((len(keys), 3))
    return np.concatenate([suns, local])


def _store(mesh):
    """The module that stores a mesh's bake: ``texel_store`` (texels) or ``vertex_store`` (vertices)."""
    return texel_store if texel_store.is_baked(mesh) else vertex_store


def _read(objects):
    """[(object, store, (transfer, meta, sun transfer, sun directions, emission or None, sun gradients or None))]
    of the objects (a vertex bake's from one read of its attributes), and the refusals."""
    todo, errors = [], []
    for ob in objects:
        me = ob.data
        store = _store(me)
        try:
            if store is vertex_store:
                parts = vertex_store.read_parts(me)
                edited = schema.edited_since_bake(ob.name, parts[1], len(me.vertices))
                if edited:
                    raise BakeError(edited)
            else:
                parts = (*store.read_transfer(me), *store.read_sun_transfer(me), None, None)
        except BakeError as ex:
            errors.append(str(ex))
            continue
        todo.append((ob, store, parts))
    return todo, errors


def apply_lighting(scene, objects, view_layer=None, check_stale=True):
    """Write every baked object's lighting under the scene's current lighting; returns a :class:`Relight`.
    ``check_stale``: warn about bakes out of date (False: the live relighting of relit materials, ``bake.shading.live``)."""
    out = Relight()
    try:
        coeffs = daytime.current_lighting(scene)
    except WorldError as ex:                 # a NaN Strength or Environment Rotation, named
        out.errors.append(str(ex))
        return out
    if coeffs is None:
        out.errors.append("The scene has no SH lighting: run Convert World first")
        return out
    todo, out.errors = _read(objects)
    if out.errors:
        return out
    order = int(round(coeffs.shape[0] ** 0.5))
    occluders = stale.occluder_signature(view_layer) if view_layer is not None else None
    for ob, store, (T, meta, sun_t, sun_dirs, emitted, grads) in todo:
        me = ob.data
        if int(meta["order"]) > order:       # a higher lighting order uses every band of the bake: no loss
            out.warnings.append(f"'{ob.name}': bake order {meta['order']}, lighting order {order}: using the "
                                f"common bands (convert the lighting at order {meta['order']} to use them all)")
        message = check_stale and stale.stale_message(ob.name, stale.stale_reasons(scene, ob, meta, occluders,
                                                                                   view_layer))
        if message:
            out.warnings.append(message)
        fluxes = _column_fluxes(scene, ob.name, sun_dirs, meta.get("lamps", []), out.warnings) if sun_t.shape[1] \
            else None
        rgb = vertex_store.vertex_lighting(T, meta, coeffs, sun_t, fluxes, emitted)
        if store is texel_store:
            texel_store.write_lighting(ob, meta, rgb)
        else:                       # a relit glossy object's sun gradients (bake.transfer.sungrad), summed
            vertex_store.write_fill(me, vertex_store.fill_values(grads, fluxes)
                                    if grads is not None and fluxes is not None else None)
            vertex_store.write_lighting(me, rgb)
        out.done.append(ob.name)
    return out


def refresh(scene, objects):
    """Relight ``objects`` now (Set Up's relit materials, ``bake.shading.live``), without the out-of-date checks; returns
    what went wrong as sentences."""
    out = apply_lighting(scene, objects, check_stale=False)
    return out.errors + out.warnings

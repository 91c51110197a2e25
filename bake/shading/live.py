# SPDX-License-Identifier: GPL-3.0-or-later
"""Live relighting of relit materials: the CPU's ``prt_lighting`` kept current while the lighting changes.

A vertex bake past PRT's share of Eevee's attributes (``schema.fits_attributes``) is shaded by Set Up from one
attribute, ``prt_lighting`` (``shading.RELIT``), that ``relight`` computes on the CPU (a dot product per vertex,
about 15 ms per 100k vertices at order 8 RGB). These handlers compute it again whenever what it depends on changes:
the lighting record, Strength, Environment Rotation, the split suns, the lamps (whose Strength and Color it also
pushes into the lighting group, for every PRT material), the frame of a daytime animation (keyed lighting) or the
bake itself. Each update compares a key of those inputs with the last one, so the depsgraph update
that writing the attribute causes does nothing.

Handlers: ``depsgraph_update_post`` (a property or the lighting changed), ``frame_change_pre`` (playback and
animation renders: the keyed lighting is read from its F-curves at the new frame, before the scene is evaluated) and
``render_pre``.
"""

import numpy as np

from ..scene import lamps
from ..lighting import daytime, lighting
from ..store import vertex_store
from . import material, relight

_last = {}            # scene name -> the key of the inputs the relit objects were last lit with
_lamps = {}           # scene name -> the Sun lamps' fluxes last pushed into the lighting group
_busy = []            # non-empty while an update runs (writing attributes re-enters the depsgraph handler)


def relit_objects(scene):
    """The scene's meshes with a relit PRT material and a vertex bake."""
    return [ob for ob in scene.objects if ob.type == 'MESH' and vertex_store.is_baked(ob.data) and
            any(material.is_relit(s.material) for s in ob.material_slots)]


def _key(scene, objects):
    """What the relit lighting depends on, as a hashable value."""
    coeffs = daytime.current_lighting(scene)
    suns = (lighting.all_suns(scene), lamps.local_fluxes(scene).tolist())
    frame = scene.frame_current + scene.frame_subframe if daytime.is_animated() else None
    bakes = tuple((ob.name, ob.data.name, repr(sorted(ob.data["prt"].to_dict().items()))) for ob in objects)
    return (None if coeffs is None else np.asarray(coeffs).tobytes(), repr(suns), frame, bakes)


def update_lamps(scene):
    """Push the lamps' Strength (Power) and Color into the lighting group's ``Sun<s>`` outputs when they changed (the
    materials read them there: Sun lamps, then Point, Spot and Area lamps); returns True when it did."""
    key = repr(([(n, f.tolist()) for n, _d, f, _disc in lamps.sun_lamps(scene)], lamps.local_fluxes(scene).tolist()))
    if _lamps.get(scene.name) == key or lighting.lighting_order(scene) == 0:
        return False
    _lamps[scene.name] = key
    lighting.refresh(scene)
    return True


def update(scene, force=False):
    """Relight the scene's relit objects when their inputs changed (``force``: always); returns the objects lit."""
    if _busy:
        return []
    try:
        _busy.append(True)
        update_lamps(scene)
    except Exception:                   # a damaged record or NaN rotation: the panels say what is wrong
        pass
    finally:
        _busy.clear()
    objects = relit_objects(scene)
    if not objects:
        _last.pop(scene.name, None)
        return []
    try:
        key = _key(scene, objects)
    except Exception:                   # a damaged record or NaN rotation: the panels say what is wrong
        return []
    if not force and _last.get(scene.name) == key:
        return []
    _busy.append(True)
    try:
        relight.refresh(scene, objects)
    finally:
        _busy.clear()
    _last[scene.name] = key
    return objects


def on_depsgraph_update(scene, _depsgraph=None):
    update(scene)


def on_frame_change(scene, _depsgraph=None):
    update(scene)


def on_render(scene, _depsgraph=None):
    update(scene)


_HANDLERS = (("depsgraph_update_post", on_depsgraph_update), ("frame_change_pre", on_frame_change),
             ("render_pre", on_render))


def register_handlers():
    """Install the live relighting handlers (once, however often it is called; kept across file loads)."""
    import bpy
    for name, fn in _HANDLERS:
        handlers = getattr(bpy.app.handlers, name)
        if fn not in handlers:
            handlers.append(bpy.app.handlers.persistent(fn))


def unregister_handlers():
    import bpy
    for name, fn in _HANDLERS:
        handlers = getattr(bpy.app.handlers, name)
        while fn in handlers:
            handlers.remove(fn)
    _last.clear()
    _lamps.clear()

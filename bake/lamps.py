# SPDX-License-Identifier: GPL-3.0-or-later
"""The scene's lamps as the bake sees them: Sun lamps are exact directional lights, like a sky's split sun.

A Sun lamp that Cycles would count for diffuse light (rendered: not hidden from render, its collection enabled;
Diffuse ray visibility on) joins the split suns after the world's (``lighting.all_suns``): its direction is the
lamp's +Z axis in world space (it shines along -Z), its RGB flux Color x Strength (Cycles' Strength of a Sun lamp is
its irradiance, W/m^2), its disc the lamp's Angle (angular radius Angle / 2, uniform: Cycles' sun lamp has no limb
darkening). So the bake casts its shadow rays over the disc (penumbra as Cycles renders it) on vertices and texels;
the flux is read live (the shared lighting group's ``Sun<s>`` outputs, pushed by ``bake.live`` when a lamp changes;
Apply Lighting reads the lamps), so Strength and Color (keyed or not) relight with no re-bake, while a turned
lamp no longer matches its baked direction: Apply Lighting and the bake's status say so (bake again).

Point, Spot and Area lamps, and lamp node trees, are not baked: :func:`unsupported` names them for a warning.
"""

import math

import numpy as np

from . import visibility

SUN_TYPE = 'SUN'


def _takes_part(ob, enabled):
    return ob.type == 'LIGHT' and ob.name in enabled and not ob.hide_render and visibility.reflects_light(ob)


def sun_lamps(scene, view_layer=None):
    """[(name, direction toward the sun (3,), RGB flux (3,), disc (angular radius, limb darkening 0))] of the
    render-visible Sun lamps with light, in name order."""
    view_layer = view_layer or scene.view_layers[0]
    enabled = visibility.render_enabled_objects(view_layer)
    out = []
    for ob in sorted(view_layer.objects, key=lambda o: o.name):
        if not _takes_part(ob, enabled) or ob.data.type != SUN_TYPE:
            continue
        flux = np.asarray(ob.data.color, dtype=np.float64)[:3] * float(ob.data.energy)
        if not np.all(np.isfinite(flux)) or not np.any(flux > 0):
            continue
        m = np.array(ob.matrix_world, dtype=np.float64)[:3, :3]
        d = m[:, 2] / max(np.linalg.norm(m[:, 2]), 1e-12)
        out.append((ob.name, d, flux, np.array([min(float(ob.data.angle) / 2, math.pi), 0.0])))
    return out


def unsupported(scene, view_layer=None):
    """The sentence naming the rendered lamps the bake leaves out (Point, Spot, Area; lamp node trees of Sun
    lamps, whose Strength is read as the lamp's), or None."""
    view_layer = view_layer or scene.view_layers[0]
    enabled = visibility.render_enabled_objects(view_layer)
    left, trees = [], []
    for ob in sorted(view_layer.objects, key=lambda o: o.name):
        if not _takes_part(ob, enabled):
            continue
        if ob.data.type != SUN_TYPE:
            left.append(f"'{ob.name}' ({ob.data.type.title()})")
        elif getattr(ob.data, "use_nodes", False):
            trees.append(f"'{ob.name}'")
    notes = []
    if left:
        notes.append(f"{', '.join(left)}: Point, Spot and Area lamps are not baked yet and add no light to PRT")
    if trees:
        notes.append(f"{', '.join(trees)}: the Sun lamp's node tree is left out (its Color x Strength is used)")
    return "; ".join(notes) or None

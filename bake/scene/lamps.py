# SPDX-License-Identifier: GPL-3.0-or-later
"""The scene's lamps as the bake sees them: Sun lamps are exact directional lights, like a sky's split sun.

A Sun lamp that Cycles would count for diffuse light (rendered: not hidden from render, its collection enabled;
Diffuse ray visibility on) joins the split suns after the world's (``lighting.all_suns``): its direction is the
lamp's +Z axis in world space (it shines along -Z), its RGB flux Color x Strength (x 2^Exposure; Cycles' Strength of a Sun
lamp is its irradiance, W/m^2), its disc the lamp's Angle (angular radius Angle / 2, uniform: Cycles' sun lamp has no limb
darkening). So the bake casts its shadow rays over the disc (penumbra as Cycles renders it) on vertices and texels;
the flux is read live (the shared lighting group's ``Sun<s>`` outputs, pushed by ``bake.shading.live`` when a lamp changes;
Apply Lighting reads the lamps), so Strength and Color (keyed or not) relight with no re-bake, while a turned
lamp no longer matches its baked direction: Apply Lighting and the bake's status say so (bake again).

Point, Spot and Area lamps (:func:`local_lamps`) are local lights: each gets one baked column of its own, the
lighting of a unit of its Color x Power (watts) with shadows (``bake.transfer.lamplight``: the geometry, as Cycles lights
it), after the suns' columns. The shading multiplies it by the lamp's Color x Power read live (the lighting group's
``Sun<s>`` outputs after the suns'), so Power and Color relight with no re-bake; moving, turning, resizing, adding
or removing one changes its :attr:`LocalLamp.key` and marks the bake out of date. A lamp node tree of one Emission
node multiplies Color x Power by its Color and Strength, as in Cycles; other node trees, blackbody temperature
colors, square spots and Area Spread are not modelled: :func:`unsupported` names them for a warning.
"""

import math
from dataclasses import dataclass

import numpy as np

from . import visibility

SUN_TYPE = 'SUN'
LOCAL_TYPES = ('POINT', 'SPOT', 'AREA')
ELLIPSES = ('DISK', 'ELLIPSE')


@dataclass(frozen=True, eq=False)
class LocalLamp:
    """A Point, Spot or Area lamp as Cycles lights it (``bake.transfer.lamplight`` evaluates it): ``name``, ``kind``,
    ``matrix`` (4, 4) world matrix (the lamp shines along its -Z), ``flux`` RGB Color x Power (W, x 2^Exposure),
    ``radius`` (Point and Spot: the Radius), ``sphere`` (Soft Falloff off: a sphere; on: a disc facing the
    receiver), ``spot`` (cos of half the Spot Size, Blend) or None, ``size`` (Area: width, height along the lamp's
    scaled X and Y), ``ellipse`` (Area: a Disk or Ellipse shape), ``normalize``
    (Cycles' Normalize: Power spread over the lamp's area; off: the radiance of a unit lamp), ``shadow`` (Cast
    Shadow)."""
    name: str
    kind: str
    matrix: np.ndarray
    flux: np.ndarray
    radius: float = 0.0
    sphere: bool = False
    spot: tuple = None
    size: tuple = (0.0, 0.0)
    ellipse: bool = False
    normalize: bool = True
    shadow: bool = True

    @property
    def position(self):
        return self.matrix[:3, 3]

    @property
    def key(self):
        """What the baked column depends on (everything but Color and Power; not the name: a rename changes
        nothing), as a string the metadata stores."""
        geo = np.round(self.matrix[:3, :4], 5).ravel().tolist()
        return repr((self.kind, geo, round(self.radius, 6), self.sphere, self.spot and
                     tuple(round(v, 6) for v in self.spot), tuple(round(v, 6) for v in self.size), self.ellipse,
                     self.normalize, self.shadow))


def emission_node(light):
    """The Emission node of a lamp's node tree when the tree is just that (Emission -> Light Output, its Color and
    Strength unlinked): Cycles multiplies the lamp's Color x Power by them; None without nodes or for any other
    tree (:func:`unsupported` names it)."""
    tree = light.node_tree if getattr(light, "use_nodes", False) else None
    out = next((n for n in tree.nodes if n.bl_idname == 'ShaderNodeOutputLight' and n.is_active_output), None) \
        if tree is not None else None
    links = out.inputs["Surface"].links if out is not None else ()
    em = links[0].from_node if links else None
    if em is None or em.bl_idname != 'ShaderNodeEmission' or em.mute or any(i.is_linked for i in em.inputs):
        return None
    return em


def _simple_tree(light):
    """True without nodes or with a tree :func:`emission_node` reads."""
    return not getattr(light, "use_nodes", False) or light.node_tree is None or emission_node(light) is not None


def _flux(light):
    """Color x Power x 2^Exposure (Blender 4.2 has no Exposure) x the tree's Emission Color x Strength, (3,)
    float64."""
    flux = (np.asarray(light.color, dtype=np.float64)[:3] * float(light.energy) *
            2.0 ** float(getattr(light, "exposure", 0.0)))
    em = emission_node(light)
    if em is not None:
        flux = flux * np.asarray(em.inputs["Color"].default_value, dtype=np.float64)[:3] * \
            float(em.inputs["Strength"].default_value)
    return flux


def _local(ob):
    light = ob.data
    common = dict(name=ob.name, kind=light.type, matrix=np.array(ob.matrix_world, dtype=np.float64),
                  flux=_flux(light), normalize=bool(getattr(light, "normalize", True)),
                  shadow=bool(getattr(light, "use_shadow", True)))
    if light.type == 'AREA':
        square = light.shape in ('SQUARE', 'DISK')
        h = light.size if square else light.size_y
        return LocalLamp(size=(float(light.size), float(h)), ellipse=light.shape in ELLIPSES, **common)
    spot = None
    if light.type == 'SPOT':
        spot = (math.cos(float(light.spot_size) / 2), float(light.spot_blend))
    return LocalLamp(radius=float(light.shadow_soft_size), sphere=not getattr(light, "use_soft_falloff", True),
                     spot=spot, **common)


def local_lamps(scene, view_layer=None):
    """[:class:`LocalLamp`] of the render-visible Point, Spot and Area lamps with Diffuse visibility, in name order
    (a lamp at Power 0 is kept: a keyed lamp that comes on later needs its column)."""
    view_layer = view_layer or scene.view_layers[0]
    enabled = visibility.render_enabled_objects(view_layer)
    out = []
    for ob in sorted(view_layer.objects, key=lambda o: o.name):
        if _takes_part(ob, enabled) and ob.data.type in LOCAL_TYPES:
            lamp = _local(ob)
            if np.all(np.isfinite(lamp.flux)) and np.all(np.isfinite(lamp.matrix)):
                out.append(lamp)
    return out


def lights(scene, view_layer=None):
    """The light datablocks of the baked lamps in column order: the Sun lamps (:func:`sun_lamps`), then the local
    lamps (:func:`local_lamps`); the lighting group's ``Sun<s>`` values after the world's suns follow them."""
    view_layer = view_layer or scene.view_layers[0]
    names = [n for n, _d, _f, _disc in sun_lamps(scene, view_layer)] + [lamp.name for lamp in
                                                                         local_lamps(scene, view_layer)]
    return [view_layer.objects[n].data for n in names]


def local_fluxes(scene, view_layer=None):
    """(lamps, 3) RGB Color x Power of :func:`local_lamps`."""
    return np.array([lamp.flux for lamp in local_lamps(scene, view_layer)]).reshape(-1, 3)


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
        flux = _flux(ob.data)
        if not np.all(np.isfinite(flux)) or not np.any(flux > 0):
            continue
        m = np.array(ob.matrix_world, dtype=np.float64)[:3, :3]
        d = m[:, 2] / max(np.linalg.norm(m[:, 2]), 1e-12)
        out.append((ob.name, d, flux, np.array([min(float(ob.data.angle) / 2, math.pi), 0.0])))
    return out


def unsupported(scene, view_layer=None):
    """The sentence naming what the bake leaves out of the rendered lamps (node trees other than one Emission node,
    whose Color x Strength is used instead; blackbody temperature, the Color is used; square spots, baked round; an Area lamp's Spread; Light Linking), or None."""
    view_layer = view_layer or scene.view_layers[0]
    enabled = visibility.render_enabled_objects(view_layer)
    trees, warm, square, narrow, linked = [], [], [], [], []
    for ob in sorted(view_layer.objects, key=lambda o: o.name):
        if not _takes_part(ob, enabled):
            continue
        light = ob.data
        if not _simple_tree(light):
            trees.append(f"'{ob.name}'")
        if getattr(light, "use_temperature", False):
            warm.append(f"'{ob.name}'")
        if light.type == 'SPOT' and light.use_square:
            square.append(f"'{ob.name}'")
        if light.type == 'AREA' and light.spread < math.pi - 1e-6:
            narrow.append(f"'{ob.name}'")
        link = getattr(ob, "light_linking", None)
        if link is not None and (link.receiver_collection is not None or link.blocker_collection is not None):
            linked.append(f"'{ob.name}'")
    notes = []
    if trees:
        notes.append(f"{', '.join(trees)}: the lamp's node tree is left out (its Color x Strength is used; a tree "
                     "of one Emission node is read)")
    if warm:
        notes.append(f"{', '.join(warm)}: the lamp's temperature is left out (its Color is used)")
    if square:
        notes.append(f"{', '.join(square)}: a square spot is baked as a round one")
    if narrow:
        notes.append(f"{', '.join(narrow)}: the Area lamp's Spread is baked as 180 degrees")
    if linked:
        notes.append(f"{', '.join(linked)}: the lamp's Light Linking is left out (it is baked lighting and shadowing "
                     "every object)")
    return "; ".join(notes) or None

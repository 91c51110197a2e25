# SPDX-License-Identifier: GPL-3.0-or-later
"""Automatic settings: model only what the scene needs.

Order
-----
The SH order is the lowest whose predicted truncation error of the **unshadowed irradiance** stays under an error
budget (a percentage, default 2%): ``sh.irradiance_truncation_error`` (Parseval with the clamped-cosine multipliers
A_l) on the lighting projected once at ``REFERENCE_ORDER`` (16), in **luminance** (relative RMS over all normals of
the luminance of the irradiance; ``sh.truncation`` documents the alternatives). A split sun is exact and is not
truncated: the error is then that of the remaining environment relative to the full lighting.

- ``world_to_sh(auto_order=True, error_budget=2.0)``: :func:`convert_auto` projects the world at order 16 (also
  with its dominant sun split out when ``split_sun``; the split is kept only when it lowers the error), picks the
  order, stores the truncated coefficients (and the suns) as the scene's lighting and the choice in
  ``scene["prt_auto"]`` (order, predicted error in %, budget, the band energies, ...).
- ``bake_transfer(order=0)`` (AUTO): :func:`bake_order` picks the order from the scene's lighting: the daytime time
  keys (each projected at 16, the worst key counts; keys whose suns were split out are judged like a split
  conversion, the rest of the sky relative to the whole lighting) when there are any, else the energies stored by an automatic
  conversion of the current lighting, else the stored coefficients themselves (they cannot tell about bands beyond
  their order, which the lighting does not have anyway); with no lighting at all order 3 and a warning. The choice
  never exceeds what the scene's render engine shows (``schema.renderer_max_order``: Eevee's attributes, Cycles'
  shader stack); when that limit binds, the choice says so and what error it costs.

The automatic mode's test (convex and isolated objects need no rays) is the engine's: ``transfer.convex``.
"""

import math
import time

import numpy as np

from ... import sh
from .. import schema
from ..scene import lamps
from . import daytime, lighting, world

REFERENCE_ORDER = 16
DEFAULT_BUDGET = schema.DEFAULT_BUDGET     # percent
FALLBACK_ORDER = 3
AUTO_KEY = schema.AUTO_KEY
CHANNELS = "luminance"


class AutoConversion:
    """What :func:`convert_auto` did: chosen ``order``, ``predicted`` error (fraction) at it, ``predicted_plain``
    (without the sun split), the ``suns`` kept [(direction, flux, disc)], ``warnings``, ``source`` and ``seconds``."""

    def __init__(self, **kw):
        self.__dict__.update(kw)


def _errors(rest, total, orders):
    return sh.irradiance_truncation_error(rest, orders, total=total, channels=CHANNELS)


STORE_MIN_ORDER = 8      # automatic conversions store the lighting with at least this many bands


def convert_auto(scene, budget=DEFAULT_BUDGET, split_sun=False, max_order=REFERENCE_ORDER, progress=None,
                 store=True, order=None):
    """Convert ``scene.world`` at the lowest order meeting ``budget`` (percent) and store it (see the module doc).

    With ``order`` given, that order is used (no choice; the split is kept when it lowers the error at that order)
    and the predicted error is reported for it.
    """
    t0 = time.perf_counter()
    order_was_chosen = order is None
    max_order = world.check_order(max_order)
    if order is not None:
        max_order = max(max_order, world.check_order(order))
    budget = float(budget)
    if not budget > 0:
        raise world.WorldError("The error budget must be above 0%")
    source = world.analyze(scene)
    settings = scene.prt
    rw, rs = int(settings.render_resolution), int(settings.render_samples)
    ref = max(REFERENCE_ORDER, max_order)
    plain, warnings = world.project_source(scene, source, ref, rw, rs, progress)
    orders = np.arange(1, max_order + 1)
    e_plain = _errors(plain, None, orders)
    coeffs, suns, errs = plain, [], e_plain
    if split_sun and source.kind != 'COLOR':
        found = []
        rest, _w = world.project_source(scene, source, ref, rw, rs, progress, suns=found)
        if found:
            total = rest + sum(sh.sun_coefficients(d, f, ref) for d, f, _disc in found)
            e_split = _errors(rest, total, orders)
            if order is not None:
                n_p = n_s = int(order) - 1
            else:
                n_p = int(np.argmax(np.r_[e_plain <= budget / 100.0, True]))
                n_s = int(np.argmax(np.r_[e_split <= budget / 100.0, True]))
            if n_s < n_p or (n_s == n_p and e_split[min(n_s, len(orders) - 1)] < 0.9 *
                             e_plain[min(n_p, len(orders) - 1)]):
                coeffs, suns, errs = rest, found, e_split
            else:
                warnings.append("no sun worth splitting out: its split would not lower the error")
        else:
            warnings.append("split sun: no sun found in the world")
    ok = np.flatnonzero(errs <= budget / 100.0)
    i = int(ok[0]) if ok.size else len(orders) - 1
    if order is not None:
        i, ok = int(order) - 1, np.ones(1)
    order = int(orders[i])
    if not ok.size:
        warnings.append(f"no order up to {max_order} meets the {budget:g}% budget: order {order} "
                        f"({100 * errs[i]:.2f}%)")
    total_coeffs = coeffs + sum(sh.sun_coefficients(d, f, ref) for d, f, _disc in suns) if suns else coeffs
    conv = AutoConversion(order=order, predicted=float(errs[i]), predicted_plain=float(e_plain[i]), suns=suns,
                          warnings=warnings, source=source, budget=budget,
                          coeffs=np.asarray(coeffs[:order * order], dtype=np.float64),
                          energy=sh.irradiance_band_energy(coeffs, CHANNELS),
                          total_energy=sh.irradiance_band_energy(total_coeffs, CHANNELS),
                          seconds=time.perf_counter() - t0)
    if store:
        key = world.input_hash(scene, source, ref, extra=("auto", budget, bool(suns), rw, rs))
        # A chosen order is what unshadowed irradiance needs; shadowed transfer may need more bands (the shadowed
        # AUTO bake raises its order from its own transfer), and lighting bands cost only node sockets: store at
        # least STORE_MIN_ORDER. An order the user gave is stored as given.
        keep = max(order, STORE_MIN_ORDER) if order_was_chosen else order
        lighting.store(scene, np.asarray(coeffs[:keep * keep], dtype=np.float64), source.describe(), key, suns=suns)
        scene[AUTO_KEY] = dict(order=order, automatic=order_was_chosen, predicted_error=100.0 * conv.predicted,
                               predicted_error_without_split=100.0 * conv.predicted_plain, budget=budget,
                               channels=CHANNELS, reference_order=ref, suns=len(suns),
                               energy=conv.energy.tolist(), total_energy=conv.total_energy.tolist(),
                               lighting_hash=key)
    return conv


def auto_info(scene):
    """The scene's ``prt_auto`` record as a dict when it describes the current lighting, else None."""
    meta = scene.get(AUTO_KEY)
    if meta is None or not hasattr(meta, "to_dict"):
        return None
    meta = meta.to_dict()
    if meta.get("lighting_hash") != scene.prt.lighting_hash or lighting.lighting_order(scene) == 0:
        return None
    return meta


def _error_curve(scene, max_order):
    """(errors (fraction) at orders 1..len, what they were based on, warnings) of the scene's lighting for an AUTO
    bake (see the module doc), or None when the scene has no lighting."""
    keys = list(scene.prt.time_keys)
    if keys and daytime.is_animated():
        worst, warnings, split = np.zeros(max_order), [], bool(lighting.raw_suns(scene))
        for key in keys:
            rest, total, w = _key_lighting(scene, key, split)
            worst = np.maximum(worst, _errors(rest, total, np.arange(1, max_order + 1)))
            warnings.extend(w)
        return worst, f"the worst of {len(keys)} daytime keys", warnings
    info = auto_info(scene)
    if info is not None:
        errs = sh.truncation_error_from_energy(np.asarray(info["energy"]), np.arange(1, max_order + 1),
                                               np.asarray(info["total_energy"]))
        return errs, "the scene's lighting (order-16 analysis)", []
    coeffs = lighting.scene_lighting(scene)
    if coeffs is None:
        return None
    stored = lighting.lighting_order(scene)
    return _errors(coeffs, None, np.arange(1, min(max_order, stored) + 1)), f"the scene's order-{stored} lighting", []


class OrderChoice:
    """What :func:`bake_order` chose: ``order``, ``predicted`` error there (fraction, None without lighting),
    ``basis``, ``warnings``; and when a renderer's limit bound the choice, ``wanted`` (the order the budget asked
    for, else equal to ``order``) and ``wanted_error`` (its predicted error)."""

    def __init__(self, order, predicted, basis, warnings=(), wanted=None, wanted_error=None):
        self.order, self.predicted, self.basis, self.warnings = int(order), predicted, basis, list(warnings)
        self.wanted = self.order if wanted is None else int(wanted)
        self.wanted_error = predicted if wanted is None else wanted_error

    @property
    def capped(self):
        return self.wanted > self.order


def bake_order(scene, budget=DEFAULT_BUDGET, max_order=REFERENCE_ORDER, cap=None):
    """The :class:`OrderChoice` of an AUTO bake: the lowest order whose predicted error meets ``budget`` (percent),
    at most ``cap`` (a renderer's limit, or None)."""
    curve = _error_curve(scene, max_order)
    if curve is None:
        return OrderChoice(FALLBACK_ORDER if cap is None else min(FALLBACK_ORDER, cap), None, "no lighting", [
            f"The scene has no SH lighting to choose the order from: baked order {FALLBACK_ORDER}. Convert the "
            "world first (Auto order) to let the bake choose"])
    errs, basis, warnings = curve
    ok = np.flatnonzero(errs <= float(budget) / 100.0)
    i = int(ok[0]) if ok.size else len(errs) - 1
    if cap is None or i + 1 <= cap:
        return OrderChoice(i + 1, float(errs[i]), basis, warnings)
    return OrderChoice(cap, float(errs[cap - 1]), basis, warnings, wanted=i + 1, wanted_error=float(errs[i]))


def _key_lighting(scene, key, split):
    """(SH at ``REFERENCE_ORDER`` as the shading sees it, the whole lighting when ``split`` (the SH plus the key's
    split suns as SH, for the error relative to it) else None, warnings) of one time key."""
    suns = [] if split else None
    rest, warnings = daytime.key_coefficients(scene, key, REFERENCE_ORDER, suns)
    if not suns:
        return rest, None, warnings
    R, k = lighting.rotation_matrix(scene), lighting.strength(scene)
    return rest, rest + sum(sh.sun_coefficients(R @ d, k * f, REFERENCE_ORDER) for d, f, _disc in suns), warnings


def key_order(scene, budget=DEFAULT_BUDGET, max_order=REFERENCE_ORDER, split=False):
    """The order Key All uses under Auto Order: the lowest meeting ``budget`` (percent) for the worst time key
    (each projected at ``REFERENCE_ORDER``; with ``split`` its sun split out, the error that of the rest relative to
    the whole lighting), stored with at least ``STORE_MIN_ORDER`` bands like an automatic conversion (shadowed
    bakes may need more bands than unshadowed light)."""
    keys = list(scene.prt.time_keys)
    if not keys:
        raise world.WorldError("There are no time keys: add some in the Daytime panel")
    if not float(budget) > 0:
        raise world.WorldError("The error budget must be above 0%")
    sets, totals = zip(*[_key_lighting(scene, key, split)[:2] for key in keys])
    n, _e = sh.choose_order(sets, float(budget) / 100.0, max_order=max_order, totals=totals, channels=CHANNELS)
    return max(int(n), STORE_MIN_ORDER)


def lighting_sets(scene, order):
    """The lightings a bake is judged under, at ``order``, as the shading sees them: [(SH (order**2, 3), the split
    suns' RGB fluxes (suns, 3) over ``lighting.all_suns``: the world's, then the Sun lamps' as they are)]. Each
    daytime key's keyed lighting (its own sun on, the other keys' off; bands beyond the keyed order are zero), or the
    scene's world re-projected with its split suns left out (they have their own exact term)."""
    keys = list(scene.prt.time_keys)
    ns = len(lighting.raw_suns(scene))
    lamp = np.array([f for _n, _d, f, _disc in lamps.sun_lamps(scene)]).reshape(-1, 3)
    if keys and daytime.is_animated():
        return [(lighting.fit(daytime.lighting_at(key.frame), order),
                 np.concatenate([daytime.suns_at(key.frame, ns), lamp])) for key in keys]
    if scene.world is None:
        return []
    suns = [] if ns else None
    coeffs, _w = world.project_source(scene, world.analyze(scene), order, scene.prt.render_resolution,
                                      scene.prt.render_samples, suns=suns)
    flux = np.array([f for _d, f in lighting.scene_suns(scene)]).reshape(ns, 3)
    return [(lighting.to_scene(scene, coeffs), np.concatenate([flux, lamp]))]


def fmt_percent(x):
    return "?" if x is None or not math.isfinite(x) else f"{100.0 * x:.2f}%"

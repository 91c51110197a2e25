# SPDX-License-Identifier: GPL-3.0-or-later
"""The bake plan: what a bake needs from the scene's lighting, read once before it starts.

:func:`build_plan` turns the scene and the :class:`~.settings.BakeSettings` into a :class:`BakePlan`: the order to
cast at (chosen under the error budget for an automatic order), the split suns, and for a shadow-aware automatic
order (SHADOWED, order 0) the lightings that judge it. An automatic order never exceeds what the scene's render
engine shows (``schema.renderer_max_order``); a fixed order above it gets a note. The engine
(``engine.bake_steps``) takes the plan and never reads the scene's lighting, world or daytime itself.
"""

import numpy as np

from .. import schema
from ..errors import BakeError
from ..schema import AUTO_ORDER, MAX_ORDER
from ..scene import lamps
from ..lighting import auto, daytime, lighting, world
from .settings import SHADOW_AWARE_ORDER


class BakePlan:
    """What :func:`build_plan` read:

    - ``order``: the SH order to cast at;
    - ``auto``: None for a fixed order, else dict(order, predicted (fraction or None), basis) and, when the order
      follows the shadows, ``lighting_order`` (the order the lighting alone needs); when the scene's render engine
      bound the choice, ``capped`` = dict(limit (the order it renders), by (what bounds it), wanted (the order the
      budget asked for), wanted_error (fraction));
    - ``suns``: [(unit direction (3,), RGB flux (3,))] to bake split (none when ``BakeSettings.sun`` is off);
      ``sun_discs`` (suns, 2): each sun's disc (angular radius, limb darkening; ``lighting.sun_discs``);
    - ``lamps``: the local lamps (``lamps.LocalLamp``) baked as a column each after the suns' (none when
      ``BakeSettings.sun`` is off); ``columns``: suns + lamps;
    - ``lightings``: [(SH (order**2, 3), fluxes (columns, 3) of ``suns`` then ``lamps``)] the lightings a shadow-aware order is
      judged under, as the shading sees them (None when not needed or unreadable, then ``lightings_error`` says
      why); ``stored_order``: the highest order the shading can use;
    - ``limit``: the highest order the scene's render engine shows for this mode and these suns (None: no known
      limit), ``limit_by``: what bounds it (for messages); ``notes``: for a fixed order above a renderer's limit,
      the sentences that say so (the operator reports them before the bake starts, the result repeats them);
    - ``warnings``: for the bake's result;
    - ``world_mis``: whether Cycles light-samples the world (``world.light_sampled``; what it keeps of the light
      from below a tilted normal's face, ``bake.transfer.lune``).
    """

    def __init__(self, order, auto=None, suns=(), lightings=None, lightings_error=None, stored_order=None,
                 warnings=(), limit=None, limit_by="", notes=(), sun_discs=None, lamps=(), world_mis=True):
        self.order = int(order)
        self.world_mis = bool(world_mis)
        self.auto = auto
        self.suns = list(suns)
        self.lamps = list(lamps)
        self.sun_discs = (np.zeros((len(self.suns), 2)) if sun_discs is None
                          else np.asarray(sun_discs, dtype=np.float64).reshape(-1, 2))
        self.lightings = lightings
        self.lightings_error = lightings_error
        self.stored_order = stored_order
        self.warnings = list(warnings)
        self.limit = limit
        self.limit_by = limit_by
        self.notes = list(notes)

    @property
    def sun_directions(self):
        return np.array([d for d, _ in self.suns], dtype=np.float64).reshape(len(self.suns), 3)

    @property
    def columns(self):
        return len(self.suns) + len(self.lamps)

    @property
    def shadow_aware(self):
        return self.auto is not None and "lighting_order" in self.auto


def build_plan(scene, settings):
    """The :class:`BakePlan` of a bake of ``scene`` with ``settings`` (validated). Raises BakeError when an
    automatic order cannot be chosen (a missing daytime HDRI). The lamps the bake leaves out are named in its
    warnings (``lamps.unsupported``)."""
    plan = _build_plan(scene, settings)
    note = lamps.unsupported(scene)
    if note:
        plan.warnings.append(note)
    return plan


def _build_plan(scene, settings):
    every = lighting.all_suns(scene) if settings.sun else []     # the world's split suns, then Sun lamps
    baked = [i for i, (d, _f) in enumerate(every) if np.linalg.norm(d) > 0]        # zero directions are not baked
    suns = [(np.asarray(every[i][0], float) / np.linalg.norm(every[i][0]), np.asarray(every[i][1], float))
            for i in baked]
    discs = lighting.all_sun_discs(scene)[baked] if baked else np.zeros((0, 2))
    local = lamps.local_lamps(scene) if settings.sun else []
    columns = len(suns) + len(local)
    engine = scene.render.engine
    channels = schema.mode_channels(settings.mode)
    limit = schema.renderer_max_order(engine, channels, columns)
    bound = dict(limit=limit, limit_by=schema.renderer_limit_name(engine), sun_discs=discs, lamps=local,
                 world_mis=world.light_sampled(scene))
    if settings.order != AUTO_ORDER:
        notes = schema.render_notes(engine, settings.order, channels, columns)
        cycles = schema.cycles_note(settings.order, channels, columns)      # the bake itself adds Eevee's note
        return BakePlan(settings.order, suns=suns, notes=notes, warnings=[cycles] if cycles else [], **bound)
    try:
        choice = auto.bake_order(scene, settings.error_budget, MAX_ORDER, cap=limit)
    except Exception as ex:                       # a missing daytime HDRI: tell the user
        raise BakeError(f"Automatic order: {ex}") from None
    order, warnings = choice.order, choice.warnings
    info = dict(order=order, predicted=choice.predicted, basis=choice.basis)
    if choice.capped:
        info["capped"] = dict(limit=limit, by=bound["limit_by"], wanted=choice.wanted,
                              wanted_error=choice.wanted_error)
    # The shadow-aware cast stays at SHADOW_AWARE_ORDER under a renderer's limit: the truncation error is measured
    # against that bake, and only the choice is capped (a capped reference would under-state the error).
    top = SHADOW_AWARE_ORDER
    if settings.mode == 'UNSHADOWED' or order >= top or (limit is not None and order >= limit):
        return BakePlan(order, auto=info, suns=suns, warnings=warnings, **bound)
    # Shadows (and the bounced light they shape) need more bands than the lighting alone predicts: bake at
    # SHADOW_AWARE_ORDER from the same rays, then keep the lowest order whose error against it (with the lighting)
    # is under the budget.
    info["lighting_order"] = order
    lightings, error = None, None
    try:
        fluxes = np.array([lamp.flux for lamp in local]).reshape(-1, 3)
        lightings = [(L, np.concatenate([F[baked].reshape(-1, 3), fluxes])) for L, F in auto.lighting_sets(scene, top)]
    except (world.WorldError, RuntimeError, ValueError) as ex:    # e.g. a world that cannot be read any more
        error = str(ex)
    animated = bool(scene.prt.time_keys) and daytime.is_animated()
    stored = SHADOW_AWARE_ORDER if animated else lighting.lighting_order(scene)
    return BakePlan(top, auto=info, suns=suns, lightings=lightings, lightings_error=error,
                    stored_order=stored, warnings=warnings, **bound)


def capped_message(info):
    """The sentence saying a renderer's limit bound an automatic order (``BakePlan.auto``), or None."""
    cap = (info or {}).get("capped")
    if not cap:
        return None
    pred = "" if info.get("predicted") is None else f", predicted error {100 * info['predicted']:.2f}%"
    if cap.get("wanted") is None:
        return f"automatic order capped at order {info['order']} by {cap['by']}{pred}"
    err = "" if cap.get("wanted_error") is None else f" for {100 * cap['wanted_error']:.2f}%"
    return (f"automatic order capped at order {info['order']} by {cap['by']}{pred} (the budget asked for order "
            f"{cap['wanted']}{err})")


def capped_meta(info):
    """The bake metadata recording that a renderer's limit bound the automatic order (empty when it did not):
    ``capped_by`` and, when known, ``wanted_order`` and ``wanted_error`` (percent)."""
    cap = (info or {}).get("capped")
    if not cap:
        return {}
    meta = dict(capped_by=cap["by"])
    if cap.get("wanted") is not None:
        meta["wanted_order"] = int(cap["wanted"])
    if cap.get("wanted_error") is not None:
        meta["wanted_error"] = 100.0 * float(cap["wanted_error"])
    return meta

# SPDX-License-Identifier: GPL-3.0-or-later
"""The bake plan: what a bake needs from the scene's lighting, read once before it starts.

:func:`build_plan` turns the scene and the :class:`~.settings.BakeSettings` into a :class:`BakePlan`: the order to
cast at (chosen under the error budget for an automatic order), the split suns, and for a shadow-aware automatic
order (SHADOWED, order 0) the lightings that judge it. The engine (``transfer.bake_steps``) takes the plan and never
reads the scene's lighting, world or daytime itself.
"""

import numpy as np

from . import auto, daytime, lighting, world
from .settings import AUTO_ORDER, MAX_ORDER, SHADOW_AWARE_ORDER, BakeError


class BakePlan:
    """What :func:`build_plan` read:

    - ``order``: the SH order to cast at;
    - ``auto``: None for a fixed order, else dict(order, predicted (fraction or None), basis) and, when the order
      follows the shadows, ``lighting_order`` (the order the lighting alone needs);
    - ``suns``: [(unit direction (3,), RGB flux (3,))] to bake split (empty without ``settings.sun``);
    - ``lightings``: [(order**2, 3)] the lightings a shadow-aware order is judged under (None when not needed or
      unreadable, then ``lightings_error`` says why); ``stored_order``: the highest order the shading can use;
    - ``warnings``: for the bake's result.
    """

    def __init__(self, order, auto=None, suns=(), lightings=None, lightings_error=None, stored_order=None,
                 warnings=()):
        self.order = int(order)
        self.auto = auto
        self.suns = list(suns)
        self.lightings = lightings
        self.lightings_error = lightings_error
        self.stored_order = stored_order
        self.warnings = list(warnings)

    @property
    def sun_directions(self):
        return np.array([d for d, _ in self.suns], dtype=np.float64).reshape(len(self.suns), 3)

    @property
    def shadow_aware(self):
        return self.auto is not None and "lighting_order" in self.auto


def build_plan(scene, settings):
    """The :class:`BakePlan` of a bake of ``scene`` with ``settings`` (validated). Raises BakeError when an
    automatic order cannot be chosen (a missing daytime HDRI)."""
    suns = [(np.asarray(d, float) / np.linalg.norm(d), np.asarray(f, float))
            for d, f in (lighting.scene_suns(scene) if settings.sun else []) if np.linalg.norm(d) > 0]
    if settings.order != AUTO_ORDER:
        return BakePlan(settings.order, suns=suns)
    try:
        order, predicted, basis, warnings = auto.bake_order(scene, settings.error_budget, MAX_ORDER)
    except Exception as ex:                       # a missing daytime HDRI: tell the user
        raise BakeError(f"Automatic order: {ex}") from None
    info = dict(order=order, predicted=predicted, basis=basis)
    if settings.mode != 'SHADOWED' or order >= SHADOW_AWARE_ORDER:
        return BakePlan(order, auto=info, suns=suns, warnings=warnings)
    # Shadows need more bands than the lighting alone predicts: bake at SHADOW_AWARE_ORDER from the same rays,
    # then keep the lowest order whose error against it (with the lighting) is under the budget.
    info["lighting_order"] = order
    lightings, error = None, None
    try:
        lightings = auto.lighting_sets(scene, SHADOW_AWARE_ORDER)
    except (world.WorldError, RuntimeError, ValueError) as ex:    # e.g. a world that cannot be read any more
        error = str(ex)
    animated = bool(scene.prt.time_keys) and daytime.is_animated()
    stored = SHADOW_AWARE_ORDER if animated else lighting.lighting_order(scene)
    return BakePlan(SHADOW_AWARE_ORDER, auto=info, suns=suns, lightings=lightings, lightings_error=error,
                    stored_order=stored, warnings=warnings)

# SPDX-License-Identifier: GPL-3.0-or-later
"""The scene's SH lighting: where it is stored, how it is read, and the shared node group it drives.

Storage (on the Scene, survives save/load): one versioned record ``scene["prt_lighting"]`` (:func:`record`):
- ``version`` (``RECORD_VERSION``), ``order`` n, ``raw``: the converted, *unrotated* RGB coefficients, flat
  (order**2 * 3) doubles, row-major (coefficient i, channel c) at ``3*i + c``;
- ``suns`` (split suns, below), ``source`` (where it came from) and ``hash`` (of the conversion's inputs: an
  unchanged world is not converted again). ``scene.prt.lighting_source`` / ``lighting_hash`` read them (read-only).
A damaged record counts as no lighting; files written before the record (the loose keys ``prt_lighting_raw``,
``prt_lighting_order``, ``prt_suns`` and the settings' ``lighting_source`` / ``lighting_hash``) are read as well.
- ``scene.prt.env_rotation`` (Euler XYZ) and ``scene.prt.strength`` are applied on read:
  lighting = strength * D(R) @ raw, with D = sh.rotation(R, order).

Semantics: the coefficients are of the radiance L(w) (not irradiance) in the add-on's SH convention; transfer vectors
(which already contain the clamped cosine and 1/pi) dot these to give lighting = (1/pi) int L V cos.

A NaN or infinite Strength or Environment Rotation (set by a script or a driver) raises WorldError naming it
wherever it is read; the node group's values are checked where they are written (``nodes.require_finite``).

Read it from Python with :func:`scene_lighting` -> (order**2, 3) float64 array. This module knows nothing of
keyframes: the lighting of an animated (daytime) group at a frame is ``daytime.current_lighting``.

Split suns (``world_to_sh(split_sun=True)``, see ``sh.sun``): the record's ``suns``, flat [dx, dy, dz, r, g, b] per
sun (unrotated direction, RGB flux), read rotated and scaled like the coefficients by :func:`scene_suns`, and
``sun_discs``, flat [radius, limb] per sun: the angular radius in radians of its disc and its limb darkening
coefficient (:func:`sun_discs`: the disc a bake casts its sun rays over; missing in older files: 0, a point sun).
They are replaced (or removed) by every :func:`store`. The full lighting is then SH + sum of flux * max(n.s, 0) V_s /
pi.
"""

import numpy as np

from ... import sh
from .. import schema
from ..scene import lamps
from . import nodes

require_finite = nodes.require_finite
RECORD_KEY = schema.LIGHTING_KEY
RECORD_VERSION = 1
RAW_KEY = schema.RAW_KEY          # before the record: read, never written
ORDER_KEY = schema.ORDER_KEY
SUNS_KEY = schema.SUNS_KEY


def _legacy_record(scene):
    settings = scene.get("prt")
    settings = settings.to_dict() if hasattr(settings, "to_dict") else {}
    rec = dict(order=scene.get(ORDER_KEY, 0), raw=scene.get(RAW_KEY, []), source=settings.get("lighting_source", ""),
               hash=settings.get("lighting_hash", ""))
    if scene.get(SUNS_KEY) is not None:
        rec["suns"] = scene[SUNS_KEY]
    return rec


def record(scene):
    """The scene's lighting record as a plain dict (order, raw, suns, source, hash), checked: a damaged one reads as
    no lighting (order 0). Never None."""
    rec = scene.get(RECORD_KEY)
    if rec is None:
        rec = _legacy_record(scene)
    elif hasattr(rec, "to_dict"):
        rec = rec.to_dict()
    else:
        rec = {}
    try:
        n = int(rec.get("order", 0))
        raw = np.asarray(rec.get("raw", []), dtype=np.float64).ravel()
        suns = np.asarray(rec.get("suns", []), dtype=np.float64).ravel()
        if n < 0 or raw.size != n * n * 3 or suns.size % 6 or not np.all(np.isfinite(raw)):
            raise ValueError
    except (TypeError, ValueError):
        n, raw, suns = 0, np.zeros(0), np.zeros(0)
    return dict(order=n, raw=raw, suns=suns, discs=_discs(rec.get("sun_discs", []), suns.size // 6),
                source=str(rec.get("source", "")), hash=str(rec.get("hash", "")))


def _discs(values, count):
    """(count, 2) sun discs (radius in radians, limb darkening) from a record's ``sun_discs``: zeros (point suns)
    when missing, damaged or of another count."""
    try:
        r = np.asarray(values, dtype=np.float64).ravel()
    except (TypeError, ValueError):
        r = np.zeros(0)
    ok = r.size == 2 * count and np.all(np.isfinite(r)) and np.all(r >= 0) and np.all(r[1::2] <= 1)
    return r.reshape(count, 2) if ok else np.zeros((count, 2))


def _write(scene, rec):
    out = dict(version=RECORD_VERSION, order=int(rec["order"]), source=str(rec["source"]), hash=str(rec["hash"]))
    if len(rec["raw"]):
        out["raw"] = [float(v) for v in rec["raw"]]
    if len(rec["suns"]):
        out["suns"] = [float(v) for v in rec["suns"]]
        out["sun_discs"] = [float(v) for v in np.ravel(rec["discs"])]
    scene[RECORD_KEY] = out
    for key in (RAW_KEY, ORDER_KEY, SUNS_KEY):
        if key in scene:
            del scene[key]


def lighting_order(scene):
    """The order of the stored lighting, or 0 when the scene has none."""
    return record(scene)["order"]


def lighting_source(scene):
    """Where the stored lighting came from (an image name, 'color', 'rendered'), or ''."""
    return record(scene)["source"]


def lighting_hash(scene):
    """The hash of the stored lighting's conversion inputs, or ''."""
    return record(scene)["hash"]


def raw_lighting(scene):
    """The stored, unrotated coefficients (order**2, 3), or None."""
    rec = record(scene)
    n = rec["order"]
    return rec["raw"].reshape(n * n, 3) if n else None


def rotation_matrix(scene):
    """The environment rotation of the scene as a 3x3 matrix; WorldError naming it when it is not finite."""
    nodes.require_finite(scene.prt.env_rotation[:], "The Environment Rotation")
    return np.array(scene.prt.env_rotation.to_matrix(), dtype=np.float64)


def strength(scene):
    """The lighting Strength of the scene; WorldError naming it when it is not finite."""
    return float(nodes.require_finite(scene.prt.strength, "The lighting Strength"))


def to_scene(scene, coeffs, pre_rotation=None):
    """Unrotated coefficients (k, 3) as the scene's materials see them: strength * D(env_rotation @ pre_rotation)
    @ coeffs (``pre_rotation``: a 3x3 rotation applied first, e.g. a time key's own). The one place the environment
    rotation and strength are applied. Raises WorldError naming a non-finite Strength or Environment Rotation."""
    coeffs = np.asarray(coeffs, dtype=np.float64)
    R = rotation_matrix(scene)
    if pre_rotation is not None:
        R = R @ np.asarray(pre_rotation, dtype=np.float64)
    if not np.allclose(R, np.eye(3), atol=1e-12):
        coeffs = sh.rotation(R, int(round(coeffs.shape[0] ** 0.5))) @ coeffs
    return coeffs * strength(scene)


def scene_lighting(scene):
    """The scene's current SH lighting: (order**2, 3) float64 = strength * D(env_rotation) @ raw, or None.

    This is what the shading and ``apply_lighting`` use (before any keyframed animation of the node group).
    """
    raw = raw_lighting(scene)
    return None if raw is None else to_scene(scene, raw)


def raw_suns(scene):
    """The stored, unrotated split suns: list of (direction (3,), flux (3,))."""
    a = record(scene)["suns"].reshape(-1, 6)
    return [(r[:3].copy(), r[3:].copy()) for r in a]


def scene_suns(scene):
    """The scene's split suns as the shading sees them: [(direction R @ d (3,), strength * flux (3,))]."""
    R = rotation_matrix(scene)
    k = strength(scene)
    return [(R @ d, f * k) for d, f in raw_suns(scene)]


def all_suns(scene):
    """The world's split suns (:func:`scene_suns`) followed by the scene's Sun lamps (``bake.scene.lamps``: not rotated or
    scaled with the environment): [(direction (3,), flux (3,))]. What bakes, Apply Lighting and the lighting group
    use."""
    return scene_suns(scene) + [(d, f) for _n, d, f, _disc in lamps.sun_lamps(scene)]


def all_fluxes(scene):
    """(columns, 3): the fluxes of :func:`all_suns`, then the local lamps' Color x Power (``lamps.local_lamps``):
    the lighting group's ``Sun<s>`` values, in the order bakes store their columns."""
    suns = np.array([f for _d, f in all_suns(scene)], dtype=np.float64).reshape(-1, 3)
    return np.concatenate([suns, lamps.local_fluxes(scene)])


def all_sun_discs(scene):
    """(suns, 2) discs aligned with :func:`all_suns`."""
    extra = [disc for _n, _d, _f, disc in lamps.sun_lamps(scene)]
    return np.concatenate([sun_discs(scene).reshape(-1, 2), np.array(extra).reshape(-1, 2)])


def sun_discs(scene):
    """(suns, 2): each split sun's disc, aligned with :func:`scene_suns`: its angular radius (radians; 0 a point)
    and limb darkening coefficient u (radiance 1 - u (1 - cos) over the disc, ``sh.disc_directions``)."""
    return record(scene)["discs"].copy()


def store(scene, coeffs, source, input_hash, suns=None):
    """Store converted (unrotated) lighting (and split suns: [(direction, flux[, disc])], or none; disc: (angular
    radius, limb darkening), see :func:`sun_discs`) on the scene and push it to the shared node group."""
    coeffs = np.asarray(coeffs, dtype=np.float64)
    if coeffs.ndim != 2 or coeffs.shape[1] != 3:
        raise ValueError(f"lighting must be (order**2, 3), got {coeffs.shape}")
    n = int(round(np.sqrt(coeffs.shape[0])))
    if n * n != coeffs.shape[0]:
        raise ValueError(f"{coeffs.shape[0]} coefficients is not a square number")
    if not np.all(np.isfinite(coeffs)):
        raise ValueError("lighting coefficients are not finite")
    nodes.check_lighting_group()     # refuse before writing anything on the scene
    rotation_matrix(scene), strength(scene)        # likewise: a NaN Strength or rotation names itself
    _write(scene, dict(order=n, raw=coeffs.ravel(), suns=_flat_suns(suns), discs=_flat_discs(suns), source=source,
                       hash=input_hash))
    refresh(scene)


def store_suns(scene, suns):
    """Replace the scene's split suns by ``suns`` ([(unrotated direction, flux[, disc])], may be empty);
    refuses (WorldError) before writing anything when the lighting group's name is taken."""
    nodes.check_lighting_group()
    rec = record(scene)
    rec["suns"], rec["discs"] = _flat_suns(suns), _flat_discs(suns)
    _write(scene, rec)


def _flat_suns(suns):
    if not suns:
        return np.zeros(0)
    return np.concatenate([np.r_[np.asarray(s[0], float), np.asarray(s[1], float)[:3]] for s in suns])


def _flat_discs(suns):
    """(suns, 2): each sun's disc (the third item of a sun: (radius, limb); a point sun without one)."""
    discs = [np.clip(np.asarray(s[2], dtype=np.float64), 0.0, [np.pi, 1.0]) if len(s) > 2 else np.zeros(2)
             for s in suns or ()]
    return np.array(discs).reshape(-1, 2)


def refresh(scene):
    """Push the scene's current lighting into the shared node group (creating it when missing), the lamps'
    ``Sun<s>`` values as drivers on their Power and Color (``nodes.drive_sun_values``). A non-finite
    Strength or Environment Rotation raises WorldError and leaves the group as it was."""
    coeffs = scene_lighting(scene)
    if coeffs is None:
        return None
    group = push_to_group(coeffs)
    nodes.set_environment_rotation(scene)
    fluxes = all_fluxes(scene)
    if len(fluxes) or group.nodes.get("Sun0") is not None:
        nodes.set_sun_values(group, fluxes)
        lights = lamps.lights(scene)
        emissions = [getattr(lamps.emission_node(light), "name", None) for light in lights]
        nodes.drive_sun_values(group, len(scene_suns(scene)), lights, emissions)
    return group


def push_to_group(coeffs):
    """Write (n*n, 3) coefficients into the shared "PRT Lighting" node group, growing it to the order."""
    group = nodes.lighting_group(coeffs.shape[0])
    nodes.set_lighting_values(group, coeffs)
    return group


def fit(coeffs, order):
    """Truncate or zero-pad (k, 3) coefficients to order**2 rows."""
    n2 = order * order
    coeffs = np.asarray(coeffs, dtype=np.float64)
    if coeffs.shape[0] >= n2:
        return coeffs[:n2]
    return np.vstack([coeffs, np.zeros((n2 - coeffs.shape[0], 3))])


# SPDX-License-Identifier: GPL-3.0-or-later
"""The scene's SH lighting: where it is stored, how it is read, and the shared node group it drives.

Storage (on the Scene, survives save/load):
- ``scene["prt_lighting_raw"]``: the converted, *unrotated* RGB coefficients, flat (order**2 * 3) doubles, row-major
  (coefficient i, channel c) at ``3*i + c``; ``scene["prt_lighting_order"]``: the order n.
- ``scene.prt.lighting_source`` and ``scene.prt.lighting_hash``: provenance, and the hash of the inputs.
- ``scene.prt.env_rotation`` (Euler XYZ) and ``scene.prt.strength`` are applied on read:
  lighting = strength * D(R) @ raw, with D = sh.rotation(R, order).

Semantics: the coefficients are of the radiance L(w) (not irradiance) in the add-on's SH convention; transfer vectors
(which already contain the clamped cosine and 1/pi) dot these to give lighting = (1/pi) int L V cos.

Read it from Python with :func:`scene_lighting` -> (order**2, 3) float64 array. This module knows nothing of
keyframes: the lighting of an animated (daytime) group at a frame is ``daytime.current_lighting``.

Split suns (``world_to_sh(split_sun=True)``, see ``sh.sun``): ``scene["prt_suns"]``, flat [dx, dy, dz, r, g, b] per
sun (unrotated direction, RGB flux), read rotated and scaled like the coefficients by :func:`scene_suns`. They are
replaced (or removed) by every :func:`store`. The full lighting is then SH + sum of flux * max(n.s, 0) V_s / pi.
"""

import numpy as np

from .. import sh
from . import nodes

MAX_ORDER = 16          # supported by the whole pipeline (the sh core itself goes far beyond)
GROUP_NAME = "PRT Lighting"
RAW_KEY = "prt_lighting_raw"
ORDER_KEY = "prt_lighting_order"
SUNS_KEY = "prt_suns"


def lighting_order(scene):
    """The order of the stored lighting, or 0 when the scene has none."""
    return int(scene.get(ORDER_KEY, 0))


def raw_lighting(scene):
    """The stored, unrotated coefficients (order**2, 3), or None."""
    n = lighting_order(scene)
    raw = scene.get(RAW_KEY)
    if not n or raw is None:
        return None
    arr = np.asarray(raw, dtype=np.float64)
    if arr.size != n * n * 3:
        return None
    return arr.reshape(n * n, 3)


def rotation_matrix(scene):
    """The environment rotation of the scene as a 3x3 matrix."""
    return np.array(scene.prt.env_rotation.to_matrix(), dtype=np.float64)


def scene_lighting(scene):
    """The scene's current SH lighting: (order**2, 3) float64 = strength * D(env_rotation) @ raw, or None.

    This is what the shading and ``apply_lighting`` use (before any keyframed animation of the node group).
    """
    raw = raw_lighting(scene)
    if raw is None:
        return None
    n = lighting_order(scene)
    R = rotation_matrix(scene)
    if not np.allclose(R, np.eye(3), atol=1e-12):
        raw = sh.rotation(R, n) @ raw
    return raw * float(scene.prt.strength)


def raw_suns(scene):
    """The stored, unrotated split suns: list of (direction (3,), flux (3,))."""
    flat = scene.get(SUNS_KEY)
    if flat is None:
        return []
    a = np.asarray(flat, dtype=np.float64).reshape(-1, 6)
    return [(r[:3].copy(), r[3:].copy()) for r in a]


def scene_suns(scene):
    """The scene's split suns as the shading sees them: [(direction R @ d (3,), strength * flux (3,))]."""
    R = rotation_matrix(scene)
    k = float(scene.prt.strength)
    return [(R @ d, f * k) for d, f in raw_suns(scene)]


def store(scene, coeffs, source, input_hash, suns=None):
    """Store converted (unrotated) lighting (and split suns: [(direction, flux)], or none) on the scene and push it
    to the shared node group."""
    coeffs = np.asarray(coeffs, dtype=np.float64)
    if coeffs.ndim != 2 or coeffs.shape[1] != 3:
        raise ValueError(f"lighting must be (order**2, 3), got {coeffs.shape}")
    n = int(round(np.sqrt(coeffs.shape[0])))
    if n * n != coeffs.shape[0]:
        raise ValueError(f"{coeffs.shape[0]} coefficients is not a square number")
    if not np.all(np.isfinite(coeffs)):
        raise ValueError("lighting coefficients are not finite")
    nodes.check_lighting_group()     # refuse before writing anything on the scene
    scene[RAW_KEY] = coeffs.ravel().tolist()
    scene[ORDER_KEY] = n
    store_suns(scene, suns)
    scene.prt.lighting_source = source
    scene.prt.lighting_hash = input_hash
    refresh(scene)


def store_suns(scene, suns):
    """Replace the scene's split suns by ``suns`` ([(unrotated direction, flux)], may be empty); refuses (WorldError)
    before writing anything when the lighting group's name is taken."""
    nodes.check_lighting_group()
    if suns:
        scene[SUNS_KEY] = np.concatenate([np.r_[np.asarray(d, float), np.asarray(f, float)[:3]]
                                          for d, f in suns]).tolist()
    elif SUNS_KEY in scene:
        del scene[SUNS_KEY]


def refresh(scene):
    """Push the scene's current lighting into the shared node group (creating it when missing)."""
    coeffs = scene_lighting(scene)
    if coeffs is None:
        return None
    group = push_to_group(coeffs)
    suns = scene_suns(scene)
    if suns or group.nodes.get("Sun0") is not None:
        nodes.set_sun_values(group, [f for _d, f in suns])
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


# SPDX-License-Identifier: GPL-3.0-or-later
"""Light from below a face's plane: what Cycles keeps of it, for shading normals tilted from their face.

A smooth or custom normal tilted by ``alpha`` from its face's geometric normal has a *lune* of its hemisphere below
the face's plane (a wedge between the two planes; its cosine-weighted share is (1 - cos alpha) / 2: 0.2% at 5
degrees, 21% at a smooth box's corner). Cycles treats that light in two ways (``kernel/closure/bsdf_diffuse.h``,
``scene/light.cpp``):

- its diffuse BSDF's own samples there count zero (``bsdf_diffuse_sample`` tests the geometric normal), so surfaces
  there bounce no light onto the point;
- its light samples of the world count, weighted by the power heuristic against the BSDF's pdf cos/pi. The world is
  light-sampled only when it varies over directions (a constant color disables the world's MIS): there none of the
  lune's light is kept. The share kept is taken with the world's light pdf uniform, 1/(4 pi):
  1 / (1 + (4 cos)^2), exact for a uniform image sky (an image world's pdf follows its luminance; the difference is
  a part of a lune).

The bake counts the dropped part of a lune as occluded: the lune is integrated here exactly (Gauss-Legendre in the
wedge's two angles, within 3e-4 of the lune's part at orders up to 8), and the rays only correct it where they
are occluded, so it adds no noise where nothing is there (a convex corner). Tilts under ``MIN_TILT`` are left out:
their lune is under 0.2% of the light (a constant world; 0.005% with its light sampling), and a smooth mesh's dense
triangles would pay for every corner.
"""

import numpy as np

from ... import sh

MIN_TILT = np.radians(5.0)         # lunes of smaller tilts are left out (5 degrees: 0.19% of the light at most)
_NODES = 6                         # Gauss-Legendre nodes across the wedge (psi); along it (beta): order + _NODES
_BLOCK = 2048                      # samples per block of the integration


def share(cos_n, world_mis):
    """The share Cycles keeps of the light from directions below the face (cosines ``cos_n`` to the shading
    normal): 0 without the world's light sampling, else the power heuristic's weight 1 / (1 + (4 cos)^2)."""
    c = np.asarray(cos_n, dtype=np.float64)
    if not world_mis:
        return np.zeros_like(c)
    r = 4.0 * c
    return 1.0 / (1.0 + r * r)


def below(d, face_normals):
    """(R,) the directions d (3, R) below their faces' planes (``face_normals`` (R, 3), unit, oriented like the
    shading normals)."""
    return np.einsum("jr,rj->r", d, face_normals) < 0


def tilt_cosines(normals, face_normals):
    """(S,) the cosine between each shading normal and its face normal (1 where the face is degenerate)."""
    c = np.einsum("ij,ij->i", normals, face_normals)
    return np.where(np.einsum("ij,ij->i", face_normals, face_normals) > 0, c, 1.0)


def dropped(normals, face_normals, order, world_mis):
    """(S, order^2) the SH transfer Cycles drops from each sample's whole lune: (1/pi) int_lune (1 - share) cos y dw,
    for unit shading ``normals`` (S, 3) and their faces' unit normals (S, 3) (zero rows where they agree)."""
    out = np.zeros((len(normals), order * order))
    for s in range(0, len(normals), _BLOCK):
        out[s:s + _BLOCK] = _dropped_block(normals[s:s + _BLOCK], face_normals[s:s + _BLOCK], order, world_mis)
    return out


def _dropped_block(n, g, order, world_mis):
    cos_a = np.clip(np.einsum("ij,ij->i", n, g), -1.0, 1.0)
    alpha = np.arccos(cos_a)
    t = g - cos_a[:, None] * n                                       # toward the face normal, in the tangent plane
    ln = np.linalg.norm(t, axis=1)
    ok = ln > 1e-9
    t = np.where(ok[:, None], t / np.where(ok, ln, 1.0)[:, None], 0.0)
    b = np.cross(n, t)
    xp, wp = np.polynomial.legendre.leggauss(_NODES)
    xb, wb = np.polynomial.legendre.leggauss(order + _NODES)
    psi = 0.5 * alpha[:, None] * (xp[None, :] + 1.0)                 # (S, P): from the face's plane up to N's horizon
    beta = 0.5 * np.pi * xb                                          # (B,)
    cb, sb = np.cos(beta), np.sin(beta)
    cp, sp = np.cos(psi), np.sin(psi)
    # The lune's direction (psi, beta) in the frame (t, b, n): (-cos b cos psi, sin b, cos b sin psi).
    lx = -cb[None, None, :] * cp[:, :, None]
    ly = np.broadcast_to(sb[None, None, :], lx.shape)
    lz = cb[None, None, :] * sp[:, :, None]
    d = lx[..., None] * t[:, None, None, :] + ly[..., None] * b[:, None, None, :] + lz[..., None] * n[:, None, None, :]
    cos_n = lz                                                       # (S, P, B)
    w = (1.0 - share(cos_n, world_mis)) * cos_n / np.pi * cb[None, None, :]           # the integrand and Jacobian
    w = w * (0.5 * alpha[:, None, None] * wp[None, :, None]) * (0.5 * np.pi * wb[None, None, :])
    w = np.where(ok[:, None, None], w, 0.0)
    Y = sh.basis(d.reshape(-1, 3), order, assume_unit=True).reshape(len(n), -1, order * order)
    return np.einsum("sk,skc->sc", w.reshape(len(n), -1), Y)

# SPDX-License-Identifier: GPL-3.0-or-later
"""Convex and isolated objects need no rays (the mesh half of the automatic settings; the order is ``lighting.auto``).

Mode
----
:func:`needs_no_rays`: an object that is convex (every vertex behind or on every face plane) and isolated (no
vertex of its own and no bounding-box corner of any other visible mesh in front of the tangent plane of any of its
vertices, so nothing can enter any of its hemispheres) has exactly the unshadowed transfer: with the bake's
``auto_mode`` such objects get it without casting rays. The test is conservative (bounding boxes, a tolerance).
"""

import numpy as np

CONVEX_BLOCK = 1 << 22        # plane tests per block of the convexity check (32 MB of float64)


def is_convex(positions, triangles, tri_normals, tol):
    """Every vertex on the back side of (or on) every face plane, within ``tol``; degenerate faces are ignored."""
    if len(triangles) == 0:
        return False
    ok = np.einsum("ij,ij->i", tri_normals, tri_normals) > 0.5
    if not ok.any():
        return False
    n = tri_normals[ok]
    p0 = positions[triangles[ok, 0]]
    off = np.einsum("ij,ij->i", n, p0)                 # plane: n.x = off
    # A concave mesh has many violations: a few spread-out vertices against every plane, then every vertex against a
    # few spread-out planes, find one at once; only a convex mesh pays the full test (in blocks of bounded memory).
    vs, fs = _spread(len(positions)), _spread(len(n))
    for P, nn, oo in ((positions[vs], n, off), (positions, n[fs], off[fs]), (positions, n, off)):
        block = max(1, CONVEX_BLOCK // len(nn))
        for s in range(0, len(P), block):
            if np.any(P[s:s + block] @ nn.T - oo[None, :] > tol):
                return False
    return True


def _spread(count, k=64):
    """``k`` indices spread evenly over ``range(count)`` (all of them when fewer)."""
    return np.unique(np.linspace(0, count - 1, min(count, k)).astype(np.int64))


def is_isolated(positions, normals, valid, other_corners, tol):
    """No point of ``other_corners`` (K, 3: bounding-box corners of every other visible mesh) in front of the tangent
    plane of any valid vertex: then no other geometry is in any of the object's hemispheres (boxes are convex)."""
    if len(other_corners) == 0:
        return True
    P, N = positions[valid], normals[valid]
    for s in range(0, len(P), 2048):
        d = (other_corners[None, :, :] - P[s:s + 2048, None, :])
        if np.any(np.einsum("vkj,vj->vk", d, N[s:s + 2048]) > tol):
            return False
    return True


def needs_no_rays(geo, index, tol_factor=1e-6):
    """True when object ``index`` of a SceneGeometry is convex and isolated (its shadowed transfer is unshadowed)."""
    arr = geo.objects[index]
    if not arr.valid.any():
        return True
    tol = tol_factor * max(geo.diagonal, 1e-12)
    t0, t1 = geo.triangle_offset[index], geo.triangle_offset[index + 1]
    if not is_convex(arr.positions, arr.triangles.astype(np.int64), geo.tri_normals[t0:t1], tol):
        return False
    # The vertex normals must point out of the convex hull too (flipped normals look inward: never skip those).
    centre = arr.positions.mean(axis=0)
    if np.any(np.einsum("ij,ij->i", arr.positions[arr.valid] - centre, arr.normals[arr.valid]) < -tol):
        return False
    corners = []
    for j, o in enumerate(geo.objects):
        if j == index or o.vertex_count == 0:
            continue
        lo, hi = o.positions.min(axis=0), o.positions.max(axis=0)
        corners.append(np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])]))
    corners = np.concatenate(corners) if corners else np.zeros((0, 3))
    return is_isolated(arr.positions, arr.normals, arr.valid, corners, tol)

# SPDX-License-Identifier: GPL-3.0-or-later
"""Ray directions: cosine-weighted, per-element randomized Sobol sequences, and the batches adaptive bakes cast.

Each stored element (a vertex) has its own scrambled Sobol sequence (:func:`object_scrambles`: a digital shift and an
azimuth rotation drawn from the element's index, so they do not depend on how the bake is chunked). Ray j of the
sequence is mapped into the frame of the element's sample that casts it (``pick``): the rays of an element are
split over its samples round-robin.
"""

import zlib

import numpy as np

from ... import sh

def hemisphere_directions(normals, n, seed, start=0):
    """The directions of ``sh.hemisphere_directions(normals, n, seed)`` computed in float32 (to ~1e-5), ~5x faster.

    Cosine-weighted Sobol points with a per-vertex digital shift and a per-vertex rotation about the normal
    (folded into the azimuth), mapped with the Shirley-Chiu concentric map and Duff et al. frames. (V, n, 3) float32:
    single precision is ample for visibility rays (unit length to 2e-7) and halves the work of the bake's hot path.
    With ``start``, only the points start..n-1 of the same per-vertex sequences: (V, n - start, 3).
    """
    F = sh.tangent_frames(normals).astype(np.float32)
    shifts, ang = vertex_scrambles(F.shape[0], seed)
    return np.moveaxis(sequence_directions(F, shifts, ang, start, n), 0, -1)


def vertex_scrambles(V, seed):
    """Per-vertex digital shifts (V, 2) uint32 and azimuth rotations (V,) float32 drawn from ``seed``."""
    rng = np.random.default_rng(seed)
    shifts = rng.integers(0, 2 ** 32, size=(V, 2), dtype=np.uint64).astype(np.uint32)
    ang = rng.uniform(0.0, 2.0 * np.pi, size=V).astype(np.float32)
    return shifts, ang


_TOP_BIT = np.uint32(0x80000000)


def split_directions(F, shifts, ang, first, k, start, end):
    """Rays start..end-1 of elements whose rays are split over their samples round-robin: ray j of element v goes
    to its sample ``first[v] + j % k[v]`` (frames ``F`` per sample) and is point ``j // k[v]`` of that sample's own
    Sobol sequence (the element's shift xor :func:`rank_shifts` of the sample's rank), so every sample's rays are a
    prefix of a (0, 2)-sequence: stratified. Returns (directions (3, V, L) float32, sample of each ray (V, L)).
    With one sample per element this is exactly :func:`sequence_directions`."""
    j = np.arange(start, end, dtype=np.int64)[None, :]
    kk = np.asarray(k, dtype=np.int64)[:, None]
    rank = j % kk
    pick = np.asarray(first, dtype=np.int64)[:, None] + rank
    sob = sh.sobol_2d_uint(end)[j // kk]                                     # (V, L, 2)
    table = rank_shifts(np.arange(int(kk.max()) if kk.size else 1))     # a sample's shift, by its rank
    sv = (shifts[:, None, :] ^ table[rank]) ^ _TOP_BIT
    return _directions(F[pick], sob ^ sv, ang, True), pick


def rank_shifts(rank):
    """Digital shifts (..., 2) uint32 of a sample's own sequence by its rank among its element's samples; rank 0
    (a lone sample) is not shifted."""
    r = np.asarray(rank, dtype=np.uint64)
    h = _splitmix64(np.uint64(0x5EED5A3B1E5), r)
    out = np.stack([(h >> np.uint64(32)).astype(np.uint32), (h & np.uint64(0xFFFFFFFF)).astype(np.uint32)], axis=-1)
    out[r == 0] = 0
    return out


def sequence_directions(F, shifts, ang, start, end):
    """Directions start..end-1 of each vertex's scrambled Sobol sequence (frames F), component-major:
    (3, V, end - start) float32, contiguous per component (what ``rays.cast`` turns into Python floats)."""
    sob = sh.sobol_2d_uint(end)[start:]
    bits = sob[None, :, :] ^ (shifts ^ _TOP_BIT)[:, None, :]
    return _directions(F, bits, ang, False)


def _directions(F, bits, ang, per_ray):
    """Cosine-weighted directions (3, V, L) float32 from top-bit-flipped shifted Sobol bits (V, L, 2) uint32, with
    frames F (V, 3, 3), or (V, L, 3, 3) per ray when ``per_ray``, rotated by the vertex's azimuth ``ang`` (V,).

    The shifted point u in [0, 1)^2 maps to 2u - 1 = (bits ^ 2^31 as int32) / 2^31 exactly; the per-vertex azimuth
    rotation is applied to the frame's tangents instead of to every direction."""
    f32 = np.float32
    V, L = bits.shape[:2]
    a = bits[:, :, 0].view(np.int32).astype(f32)
    a *= f32(2.0 ** -31)
    b = bits[:, :, 1].view(np.int32).astype(f32)
    b *= f32(2.0 ** -31)
    # Concentric map: r = the larger coordinate (signed), phi = pi/4 b/a or pi/2 - pi/4 a/b.
    first = np.abs(a) > np.abs(b)
    r = np.where(first, a, b)
    q = np.where(first, b, a)
    with np.errstate(divide="ignore", invalid="ignore"):
        q /= r
    q *= f32(np.pi / 4.0)
    phi = np.where(first, q, f32(np.pi / 2.0) - q)
    phi[r == 0] = 0.0                          # the centre (a = b = 0): 0/0
    x = np.cos(phi)
    x *= r
    y = np.sin(phi)
    y *= r
    z = r * r
    np.subtract(f32(1.0), z, out=z)
    np.maximum(z, f32(0.0), out=z)
    np.sqrt(z, out=z)
    if not per_ray:
        ca, sa = np.cos(ang)[:, None], np.sin(ang)[:, None]
        t = (ca * F[:, :, 0] + sa * F[:, :, 1])[:, :, None]       # the frame rotated by the vertex's azimuth
        bt = (ca * F[:, :, 1] - sa * F[:, :, 0])[:, :, None]
        nz = F[:, :, 2, None]
    else:
        ca, sa = np.cos(ang)[:, None, None], np.sin(ang)[:, None, None]
        t = np.moveaxis(ca * F[..., 0] + sa * F[..., 1], 2, 1)      # (V, 3, L)
        bt = np.moveaxis(ca * F[..., 1] - sa * F[..., 0], 2, 1)
        nz = np.moveaxis(F[..., 2], 2, 1)
    out = np.empty((3, V, L), f32)
    tmp = np.empty((V, L), f32)
    for j in range(3):
        o = out[j]
        np.multiply(x, t[:, j], out=o)
        np.multiply(y, bt[:, j], out=tmp)
        o += tmp
        np.multiply(z, nz[:, j], out=tmp)
        o += tmp
    return out


def batch_bounds(samples, first=None):
    """The Sobol index ranges an adaptive bake casts: [(0, first), (first, 2 first), (2 first, 4 first), ...,
    (.., samples)]. Every prefix ending at a power of two (times ``first``, a power of two) is a (0, m, 2)-net, so
    each vertex's rays stay stratified whenever it stops. ``first=None``: one batch (0, samples), the fixed bake."""
    samples = int(samples)
    if first is None or samples <= first:
        return [(0, samples)]
    out, a, b = [], 0, int(first)
    while b < samples:
        out.append((a, b))
        a, b = b, 2 * b
    out.append((a, samples))
    return out


_GAMMA = np.uint64(0x9E3779B97F4A7C15)


def _splitmix64(key, index):
    """SplitMix64 output ``index`` of the stream seeded by ``key`` (uint64 arrays, wrapping arithmetic)."""
    x = np.uint64(key) + (index + np.uint64(1)) * _GAMMA
    x = (x ^ (x >> np.uint64(30))) * np.uint64(0xBF58476D1CE4E5B9)
    x = (x ^ (x >> np.uint64(27))) * np.uint64(0x94D049BB133111EB)
    return x ^ (x >> np.uint64(31))


def object_scrambles(seed, name, start, count):
    """The scrambles (shifts (count, 2) uint32, azimuths (count,) float32 in [0, 2 pi)) of valid vertices
    start..start+count-1 of object ``name``: SplitMix64 values indexed by the vertex, seeded by (seed, name), so they
    do not depend on how the bake is chunked (fixed and adaptive bakes, any step size: the same rays per vertex)."""
    key = (int(seed) & 0xFFFFFFFF) << 32 | zlib.crc32(name.encode())
    i = np.arange(start, start + count, dtype=np.uint64) * np.uint64(2)
    h1 = _splitmix64(key, i)
    h2 = _splitmix64(key, i + np.uint64(1))
    shifts = np.stack([(h1 >> np.uint64(32)).astype(np.uint32), (h1 & np.uint64(0xFFFFFFFF)).astype(np.uint32)],
                      axis=1)
    ang = ((h2 >> np.uint64(40)).astype(np.float64) * (2.0 * np.pi / 2.0 ** 24)).astype(np.float32)
    return shifts, ang

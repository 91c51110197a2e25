"""Point sets and hemisphere samplers for transfer baking (numpy only).

* fibonacci_sphere: spherical Fibonacci points (equal-area, low discrepancy).
* sobol_2d: first two Sobol dimensions (van der Corput base 2 and the Pascal-matrix dimension),
  a (0, m, 2)-net in base 2 for every m when n = 2^m; random digital shifts (XOR) keep that.
* cosine_hemisphere: Shirley-Chiu concentric map + Malley's projection, pdf = cos(theta)/pi.
* tangent_frames: Duff et al. 2017 "Building an Orthonormal Basis, Revisited" (branch-free,
  robust at n = -z).
* hemisphere_directions: per-vertex randomized QMC cosine-weighted world directions.

Estimator for cosine-weighted samples w_k (pdf cos/pi):
integral f(w) max(n.w, 0) dw ~= (pi / n) sum_k f(w_k).
"""

import numpy as np

from ._util import unit_dirs

_GOLDEN = (1.0 + 5.0 ** 0.5) / 2.0


def _check_count(n, name="n"):
    if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or n < 1:
        raise ValueError(f"{name} must be a positive integer, got {n!r}")
    return int(n)


def _rng(rng_or_seed):
    if isinstance(rng_or_seed, np.random.Generator):
        return rng_or_seed
    return np.random.default_rng(rng_or_seed)


def random_rotation(rng_or_seed=None):
    """Uniformly random 3x3 proper rotation (from a normalized Gaussian quaternion)."""
    q = _rng(rng_or_seed).normal(size=4)
    q /= np.linalg.norm(q)
    w, x, y, z = q
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])


def fibonacci_sphere(n, rotation=None):
    """n spherical Fibonacci points (n, 3), unit length.

    z_k = 1 - (2k+1)/n, phi_k = 2 pi frac(k / golden ratio).  `rotation` may be a 3x3 matrix
    (points are returned as R @ p) or a seed / numpy Generator (a uniformly random rotation,
    for randomized QMC).  Equal weights 4 pi / n.
    """
    n = _check_count(n)
    k = np.arange(n, dtype=np.float64)
    z = 1.0 - (2.0 * k + 1.0) / n
    phi = 2.0 * np.pi * np.mod(k / _GOLDEN, 1.0)
    r = np.sqrt(np.maximum(0.0, 1.0 - z * z))
    p = np.stack([r * np.cos(phi), r * np.sin(phi), z], axis=-1)
    if rotation is not None:
        if isinstance(rotation, (int, np.integer, np.random.Generator)):
            R = random_rotation(rotation)
        else:
            R = np.asarray(rotation, dtype=np.float64)
            if R.shape != (3, 3):
                raise ValueError(f"rotation must be a 3x3 matrix or a seed/Generator, got shape {R.shape}")
        p = p @ R.T
    return p


def _sobol_matrices():
    v1 = np.array([1 << (31 - j) for j in range(32)], dtype=np.uint64)
    # dimension 2: primitive polynomial x + 1, m_j = (2 m_{j-1}) xor m_{j-1}, m_1 = 1
    m = [1]
    for _ in range(31):
        m.append((2 * m[-1]) ^ m[-1])
    v2 = np.array([mj << (31 - j) for j, mj in enumerate(m)], dtype=np.uint64)
    return v1.astype(np.uint32), v2.astype(np.uint32)


_V1, _V2 = _sobol_matrices()


def sobol_2d_uint(n):
    """First n points of the 2-D Sobol sequence as uint32 (n, 2) (value / 2^32 in [0, 1))."""
    n = _check_count(n)
    if n > 2 ** 32:
        raise ValueError(f"at most 2^32 Sobol points, got {n}")
    i = np.arange(n, dtype=np.uint64)
    out = np.zeros((n, 2), dtype=np.uint32)
    for j in range(int(n - 1).bit_length()):
        bit = ((i >> np.uint64(j)) & np.uint64(1)).astype(bool)
        out[bit, 0] ^= _V1[j]
        out[bit, 1] ^= _V2[j]
    return out


def sobol_2d(n, scramble=None):
    """First two Sobol dimensions in [0, 1): (n, 2), or (V, n, 2) with per-set shifts.

    Dimension 0 is the van der Corput sequence in base 2, dimension 1 the second Sobol
    dimension (generator = Pascal matrix mod 2).  The first 2^m points form a (0, m, 2)-net:
    each elementary interval [a/2^k, (a+1)/2^k) x [b/2^(m-k), (b+1)/2^(m-k)) holds one point.

    scramble: optional random digital shift (XOR of the 32-bit fixed-point value, which
    preserves the net property).  A uint32 scalar -> (n, 2) with that shift on both
    dimensions; shape (V,) -> (V, n, 2), one shift per set (both dimensions); shape (V, 2) ->
    (V, n, 2) with independent shifts per dimension (recommended).
    """
    pts = sobol_2d_uint(n)
    if scramble is None:
        return pts * (1.0 / 2.0 ** 32)
    s = np.asarray(scramble)
    if not np.issubdtype(s.dtype, np.integer):
        raise ValueError(f"scramble must be integer (uint32 digital shifts), got dtype {s.dtype}")
    if s.size and (s.min() < 0 or s.max() >= 2 ** 32):
        raise ValueError("scramble values must be in [0, 2^32)")
    s = s.astype(np.uint32)
    if s.ndim == 0:
        return (pts ^ s) * (1.0 / 2.0 ** 32)
    if s.ndim == 1:
        s = np.stack([s, s], axis=-1)
    if s.ndim != 2 or s.shape[1] != 2:
        raise ValueError(f"scramble must be a scalar, (V,) or (V, 2), got shape {s.shape}")
    return (pts[None, :, :] ^ s[:, None, :]) * (1.0 / 2.0 ** 32)


def cosine_hemisphere(u):
    """Map unit-square samples (..., 2) to cosine-weighted local directions (..., 3), z >= 0.

    Shirley-Chiu concentric square-to-disk map, then lift z = sqrt(1 - r^2) (Malley); the
    density is pdf(w) = cos(theta) / pi.  Stratification of the input is preserved.
    """
    u = np.asarray(u, dtype=np.float64)
    if u.shape[-1:] != (2,):
        raise ValueError(f"u must have shape (..., 2), got {u.shape}")
    a = 2.0 * u[..., 0] - 1.0
    b = 2.0 * u[..., 1] - 1.0
    first = np.abs(a) > np.abs(b)
    r = np.where(first, a, b)
    with np.errstate(divide="ignore", invalid="ignore"):
        phi = np.where(first, (np.pi / 4.0) * (b / a), np.pi / 2.0 - (np.pi / 4.0) * (a / b))
    phi = np.where((a == 0) & (b == 0), 0.0, phi)
    x = r * np.cos(phi)
    y = r * np.sin(phi)
    z = np.sqrt(np.maximum(0.0, 1.0 - x * x - y * y))
    return np.stack([x, y, z], axis=-1)


def tangent_frames(normals):
    """Orthonormal frames (N, 3, 3) with columns (t, b, n): world = F @ local.

    Duff et al. 2017 (revised Frisvad) construction, continuous-sign version that is exact
    at n = -z.  Normals are normalized; zero/non-finite rejected.  Right-handed: t x b = n.
    """
    n = unit_dirs(normals, "normals")
    x, y, z = n[:, 0], n[:, 1], n[:, 2]
    sign = np.copysign(1.0, z)
    a = -1.0 / (sign + z)
    b = x * y * a
    F = np.empty((n.shape[0], 3, 3))
    F[:, 0, 0] = 1.0 + sign * x * x * a
    F[:, 1, 0] = sign * b
    F[:, 2, 0] = -sign * x
    F[:, 0, 1] = b
    F[:, 1, 1] = sign + y * y * a
    F[:, 2, 1] = -y
    F[:, :, 2] = n
    return F


def hemisphere_directions(normals, n, rng_or_seed=None):
    """Cosine-weighted world directions (V, n, 3) around each normal, randomized per vertex.

    Each vertex gets the first n 2-D Sobol points with its own random digital shift (two
    independent uint32 XOR shifts) and a random rotation about its normal, mapped by
    cosine_hemisphere and tangent_frames.  pdf = cos/pi, so
    integral f max(n.w, 0) dw ~= (pi/n) sum_k f(w_k).  Deterministic for a given seed.
    Use a power of two n for the full net property.
    """
    n = _check_count(n)
    F = tangent_frames(normals)
    V = F.shape[0]
    rng = _rng(rng_or_seed)
    shifts = rng.integers(0, 2 ** 32, size=(V, 2), dtype=np.uint64).astype(np.uint32)
    local = cosine_hemisphere(sobol_2d(n, shifts))  # (V, n, 3)
    ang = rng.uniform(0.0, 2.0 * np.pi, size=V)
    c, s = np.cos(ang)[:, None], np.sin(ang)[:, None]
    lx = c * local[..., 0] - s * local[..., 1]
    ly = s * local[..., 0] + c * local[..., 1]
    local = np.stack([lx, ly, local[..., 2]], axis=-1)
    return np.einsum("vij,vkj->vki", F, local)


__all__ = ["fibonacci_sphere", "sobol_2d", "sobol_2d_uint", "cosine_hemisphere", "tangent_frames",
           "hemisphere_directions", "random_rotation"]

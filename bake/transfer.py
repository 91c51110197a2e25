# SPDX-License-Identifier: GPL-3.0-or-later
"""Transfer baking (Sloan, Kautz and Snyder 2002): per-vertex SH transfer vectors, stored in color attributes.

Semantics
---------
A transfer vector T (per vertex) dotted with the scene's SH *radiance* coefficients L (``lighting.scene_lighting``)
gives the vertex's lighting = (1/pi) int L(w) V(w) max(n.w, 0) dw (+ bounced light), what a Cycles Diffuse bake
without the Color pass returns. Shading = albedo * lighting.

Modes
-----
- ``UNSHADOWED``: analytic, no rays: T = sh.cosine_lobe(n) / pi.
- ``SHADOWED``: ray-cast visibility over cosine-weighted, per-vertex randomized Sobol directions w_k (pdf cos/pi,
  :func:`hemisphere_directions`). The plain estimator is T = (1/N) sum_k V_k y(w_k). The bake uses the unbiased
  control-variate form T = cosine_lobe(n)/pi - (1/N) sum_{k occluded} y(w_k): the unshadowed part is exact (an
  unoccluded vertex gets the analytic transfer, no noise); the sum over occluded rays is ``sh.row_sums`` (masked
  moments for order <= 3, the basis at the occluded rays above).
- ``INTERREFLECTED``: Sloan's multi-bounce transfer, RGB. Bounce 0 is the shadowed transfer T0 of every occluder
  vertex (unselected objects too; computed, not stored). Then ``bounces`` times
  T_b(p) = T0(p) + (1/N) sum_{k hits a front face} albedo(q_k) T_{b-1}(q_k),
  where q_k is the hit point, T_{b-1}(q_k) the barycentric interpolation of the hit triangle's vertex transfer and
  albedo the hit face's material color (``bake.albedo``). No cosine factor appears: the samples are
  cosine-distributed. A ray that hits the **back** of a face (the side its normals point away from) is occluded and
  gathers nothing: per-vertex transfer describes the front side only. Hard edges need split vertices (the transfer of
  a vertex shared by a floor and a wall is computed about their averaged normal).

Adaptive sampling (``BakeSettings.adaptive``, default): each vertex casts its Sobol sequence in batches
[0, 32), [32, 64), [64, 128), ... up to ``samples`` (prefixes of length 2^k are (0, k, 2)-nets, so stopping after
any batch keeps the stratification). A vertex stops when none of its first batch's rays hit anything (its transfer
is then exactly the analytic one) or when its estimate changed by less than ``tolerance`` x |cosine_lobe/pi| over
two consecutive batches; the estimate is then (1/N_v) over its own N_v rays (interreflection weights 1/N_v too).
With the same seed, a vertex that casts all ``samples`` rays gets exactly the fixed bake's transfer.

Split suns (``lighting.scene_suns``, ``BakeSettings.sun``): per vertex and sun one ray toward the sun gives
V_s; the stored sun transfer is V_s max(n.s, 0)/pi (plus its bounces, RGB, for INTERREFLECTED), so that
lighting += sun transfer x RGB flux.

Rays start at the vertex offset by ``BIAS_FACTOR`` x the scene's bounding-box diagonal along the normal, so tiny and
huge scenes bake the same; where another surface lies within that offset (an object resting on the ground), the
offset shrinks so rays never start beyond it (``rays.ray_origins``). Vertices with a zero normal get zero transfer (counted in the result's warnings).

Storage (layout ``flat4-v1``)
-----------------------------
Per vertex a flat vector of K values: K = n*n (scalar transfer, UNSHADOWED/SHADOWED) or K = 3*n*n (RGB transfer,
INTERREFLECTED, channel-major: all n*n red coefficients, then green, then blue; coefficient index i = l(l+1)+m).
With S split suns, ``channels`` values per sun follow (index K + channels*s + c), in the last attribute's padding
when it has room (order 3 scalar: 9 + 1 of 12 slots). It is split into chunks of four: FLOAT_COLOR POINT
attributes ``prt_t0``, ``prt_t1``, ... where attribute j holds values 4j..4j+3 as RGBA (the last one zero-padded). ``mesh["prt"]`` holds the metadata: order, mode, samples, bounces,
channels (1 or 3), count (attributes), layout, rays, seconds, version, vertex_count, adaptive, rays_per_vertex (mean
over the vertices that cast), no_rays (auto mode skipped it), suns, sun_directions (flat, world space at bake time),
and for an automatic order auto_order, error_budget, predicted_error (percent; -1 when unknown).

The work is the generator :func:`bake_steps`; results are written only after its last step (all or nothing).
"""

import math
import time
import zlib

import numpy as np

from .. import sh
from . import albedo
from . import mesh as meshdata
from . import rays as raycast

MODES = ('UNSHADOWED', 'SHADOWED', 'INTERREFLECTED')
MAX_ORDER = 16
AUTO_ORDER = 0                # BakeSettings.order: choose from the scene's lighting under the error budget
SHADOW_AWARE_ORDER = 8        # SHADOWED AUTO bakes at this order, then keeps the order its shadows need
FIRST_BATCH = 32              # adaptive sampling: rays of the first batch (then doubling)
DEFAULT_TOLERANCE = 0.02      # adaptive sampling: stop when |T_2N - T_N| < tolerance x |T_unshadowed| twice
LAYOUT = "flat4-v1"
VERSION = "0.1.0"
PREFIX = "prt_t"
META_KEY = "prt"
LIGHTING_ATTR = "prt_lighting"
BIAS_FACTOR = 1e-4
EEVEE_MAX_MESH_ATTRIBUTES = 14
CHUNK_RAYS = 1 << 16          # rays per step (a step takes ~0.07 s; 2^17 and 2^18 cast no faster, bench_bake)
ENTRY_CHUNK = 1 << 15         # gather entries processed at once in a bounce (memory bound)


class BakeError(Exception):
    """A bake that cannot run, with a message telling the user what to do. Nothing was changed."""


class BakeSettings:
    """What to bake.

    - ``order``: SH order, or ``AUTO_ORDER`` (0): the lowest order whose predicted irradiance truncation error for the
      scene's lighting (or the worst daytime key) is under ``error_budget`` percent (``bake.auto.bake_order``); for
      SHADOWED, the rays are cast once at ``SHADOW_AWARE_ORDER`` and the order is raised until the baked transfer's
      own truncation error (with the lighting, against the order-8 bake) is under the budget too.
    - ``samples``: rays per vertex (the maximum with ``adaptive``).
    - ``adaptive`` (default True): rays are cast in batches along each vertex's Sobol sequence (``first_batch``
      rays, then doubling up to ``samples``); a vertex stops when none of its first batch's rays hit anything (with
      the control variate its transfer is then exactly the analytic one) or when its transfer changed by less than
      ``tolerance`` x the norm of the unshadowed transfer between two batches. False: every vertex casts ``samples``.
    - ``auto_mode``: objects that are convex and isolated (``bake.auto.needs_no_rays``) get the unshadowed transfer
      without rays (it is exactly their shadowed and interreflected transfer).
    - ``sun``: also bake the visibility of the scene's split suns (``lighting.scene_suns``), one ray per vertex
      and sun, stored after the SH transfer (module docstring).
    - ``mode``, ``bounces`` (INTERREFLECTED), ``seed``, ``chunk_rays`` (rays per step).
    """

    def __init__(self, order=3, samples=256, mode='SHADOWED', bounces=2, seed=0, chunk_rays=CHUNK_RAYS,
                 adaptive=True, tolerance=DEFAULT_TOLERANCE, first_batch=FIRST_BATCH, error_budget=2.0,
                 auto_mode=False, sun=True):
        self.order = int(order)
        self.samples = int(samples)
        self.mode = str(mode)
        self.bounces = int(bounces)
        self.seed = int(seed)
        self.chunk_rays = int(chunk_rays)
        self.adaptive = bool(adaptive)
        self.tolerance = float(tolerance)
        self.first_batch = int(first_batch)
        self.error_budget = float(error_budget)
        self.auto_mode = bool(auto_mode)
        self.sun = bool(sun)

    def validate(self):
        if not (1 <= self.order <= MAX_ORDER or self.order == AUTO_ORDER):
            raise BakeError(f"Order {self.order} is out of range: use 1 to {MAX_ORDER} (or 0 for automatic)")
        if self.mode not in MODES:
            raise BakeError(f"Unknown mode {self.mode!r}: use one of {', '.join(MODES)}")
        if self.samples < 1 and self.mode != 'UNSHADOWED':
            raise BakeError("Samples must be at least 1")
        if self.bounces < 0:
            raise BakeError("Bounces must be 0 or more")
        if self.order == AUTO_ORDER and not self.error_budget > 0:
            raise BakeError("The error budget must be above 0%")
        if self.first_batch < 1 or self.first_batch & (self.first_batch - 1):
            raise BakeError("The first batch of an adaptive bake must be a power of two")
        return self

    @property
    def channels(self):
        return 3 if self.mode == 'INTERREFLECTED' else 1


def eevee_attribute_count(order, channels, suns=0):
    """Number of ``prt_t*`` attributes a bake needs, ceil(channels * order**2 / 4); Eevee allows 14 per material.

    ====== ============== ==========  ======================================
    order  scalar (1 ch)  RGB (3 ch)
    ====== ============== ==========  ======================================
    1      1              1
    2      1              3
    3      3              7
    4      4              12          RGB fits up to order 4
    5      7              19
    6      9              27
    7      13             37          scalar fits up to order 7
    8      16             48
    ====== ============== ==========  ======================================

    Beyond the limit the bake still works (Cycles, apply_lighting, export) but Eevee cannot shade it.
    With ``suns`` split suns, each adds ``channels`` values after the SH transfer (in the padding when it has room).
    """
    return -(-int(channels) * (int(order) ** 2 + int(suns)) // 4)


def eevee_fits(order, channels, suns=0):
    """True when the bake's attributes fit Eevee's limit of 14 mesh attributes per material."""
    return eevee_attribute_count(order, channels, suns) <= EEVEE_MAX_MESH_ATTRIBUTES


def attribute_names(count):
    return [f"{PREFIX}{j}" for j in range(count)]


def _is_transfer_attr(name):
    return name.startswith(PREFIX) and name[len(PREFIX):].isdigit()


# ----------------------------------------------------------------------------------------------------------------
# Sampling and ray casting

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


def sequence_directions(F, shifts, ang, start, end):
    """Directions start..end-1 of each vertex's scrambled Sobol sequence (frames F), component-major:
    (3, V, end - start) float32, contiguous per component (what ``rays.cast`` turns into Python floats).

    The shifted point u in [0, 1)^2 maps to 2u - 1 = (bits ^ 2^31 as int32) / 2^31 exactly; the per-vertex azimuth
    rotation is applied to the frame's tangents (V work) instead of to every direction."""
    f32 = np.float32
    sob = sh.sobol_2d_uint(end)[start:]
    V, L = F.shape[0], sob.shape[0]
    sv = shifts ^ _TOP_BIT
    a = (sob[None, :, 0] ^ sv[:, 0, None]).view(np.int32).astype(f32)
    a *= f32(2.0 ** -31)
    b = (sob[None, :, 1] ^ sv[:, 1, None]).view(np.int32).astype(f32)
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
    ca, sa = np.cos(ang)[:, None], np.sin(ang)[:, None]
    t = ca * F[:, :, 0] + sa * F[:, :, 1]        # the frame rotated by the vertex's azimuth
    bt = ca * F[:, :, 1] - sa * F[:, :, 0]
    out = np.empty((3, V, L), f32)
    tmp = np.empty((V, L), f32)
    for j in range(3):
        o = out[j]
        np.multiply(x, t[:, j, None], out=o)
        np.multiply(y, bt[:, j, None], out=tmp)
        o += tmp
        np.multiply(z, F[:, j, 2, None], out=tmp)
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


def _segment_sums(rows, values):
    """Sum the rows of ``values`` per run of equal (sorted) ``rows``: (unique rows, sums)."""
    starts = np.flatnonzero(np.concatenate(([True], rows[1:] != rows[:-1])))
    return rows[starts], np.add.reduceat(values, starts, axis=0)


def _barycentric(p, a, b, c):
    """Barycentric coordinates (H, 3) of points p in triangles (a, b, c), clamped to the triangle."""
    v0, v1, v2 = b - a, c - a, p - a
    d00 = np.einsum("ij,ij->i", v0, v0)
    d01 = np.einsum("ij,ij->i", v0, v1)
    d11 = np.einsum("ij,ij->i", v1, v1)
    d20 = np.einsum("ij,ij->i", v2, v0)
    d21 = np.einsum("ij,ij->i", v2, v1)
    den = d00 * d11 - d01 * d01
    den = np.where(np.abs(den) > 0, den, 1.0)
    v = (d11 * d20 - d01 * d21) / den
    w = (d00 * d21 - d01 * d20) / den
    bc = np.stack([1.0 - v - w, v, w], axis=1)
    bc = np.clip(bc, 0.0, 1.0)
    s = bc.sum(axis=1, keepdims=True)
    return np.where(s > 0, bc / np.where(s > 0, s, 1.0), 1.0 / 3.0)


# ----------------------------------------------------------------------------------------------------------------
# Results, storage

class ObjectResult:
    """The bake of one object: ``transfer`` (V, K) float32 (layout above) for its original mesh."""

    def __init__(self, name, mesh_name, transfer, zero_normals):
        self.name = name
        self.mesh_name = mesh_name
        self.transfer = transfer
        self.zero_normals = zero_normals


class BakeResult:
    """What :func:`bake_steps` returns: per-object results, rays cast, seconds, warnings, and whether written."""

    def __init__(self, settings):
        self.settings = settings
        self.objects = []
        self.rays = 0
        self.seconds = 0.0
        self.warnings = []
        self.written = False
        self.auto_order = None          # dict(order, predicted, basis) when the order was chosen automatically
        self.no_ray_objects = []        # objects baked without rays (auto_mode: convex and isolated)
        self.rays_per_vertex = 0.0      # mean transfer rays per ray-casting vertex
        self.sun_rays = 0
        self.sun_directions = np.zeros((0, 3))
        self.albedo = None              # bake.albedo.AlbedoReport of an interreflected bake

    @property
    def rays_per_second(self):
        return self.rays / self.seconds if self.seconds > 0 else 0.0


def read_meta(mesh):
    """The bake metadata of a mesh as a plain dict, or None when it has no (valid) bake."""
    meta = mesh.get(META_KEY)
    if meta is None or not hasattr(meta, "to_dict"):
        return None
    meta = meta.to_dict()
    if meta.get("layout") != LAYOUT:
        return None
    try:                     # a damaged (or hand-edited) bake counts as no bake: the user is told to bake again
        for key in ("order", "channels", "count", "vertex_count"):
            meta[key] = int(meta[key])
    except (KeyError, TypeError, ValueError):
        return None
    return meta


def is_baked(mesh):
    return read_meta(mesh) is not None


def read_transfer(mesh):
    """(transfer (V, K) float32, meta) of a baked mesh; K = channels * order**2. Raises BakeError."""
    meta = read_meta(mesh)
    if meta is None:
        raise BakeError(f"Mesh '{mesh.name}' has no PRT transfer: bake it first")
    buf, meta = _read_flat(mesh, meta)
    k = int(meta["channels"]) * int(meta["order"]) ** 2
    return buf[:, :k], meta


def read_sun_transfer(mesh):
    """(sun transfer (V, suns * channels) float32, sun directions (suns, 3)) of a baked mesh; (V, 0) without suns.

    Column ``channels * s + c``: V_s max(n.s, 0) / pi (+ its bounces, channel c, for INTERREFLECTED) of sun s.
    """
    meta = read_meta(mesh)
    if meta is None:
        raise BakeError(f"Mesh '{mesh.name}' has no PRT transfer: bake it first")
    ns = int(meta.get("suns", 0))
    dirs = np.asarray(meta.get("sun_directions", []), dtype=np.float64).reshape(ns, 3)
    if not ns:
        return np.zeros((len(mesh.vertices), 0), np.float32), dirs
    buf, meta = _read_flat(mesh, meta)
    ch = int(meta["channels"])
    k = ch * int(meta["order"]) ** 2
    return buf[:, k:k + ch * ns], dirs


def _read_flat(mesh, meta):
    nv = len(mesh.vertices)
    count = int(meta["count"])
    buf = np.empty((nv, 4 * count), dtype=np.float32)
    tmp = np.empty(nv * 4, dtype=np.float32)
    for j, name in enumerate(attribute_names(count)):
        attr = mesh.attributes.get(name)
        if attr is None or attr.domain != 'POINT' or attr.data_type != 'FLOAT_COLOR':
            raise BakeError(f"Mesh '{mesh.name}': transfer attribute {name!r} is missing: re-bake")
        attr.data.foreach_get("color", tmp)
        buf[:, 4 * j:4 * j + 4] = tmp.reshape(nv, 4)
    return buf, meta


def _snapshot(mesh):
    """Everything a bake may change on a mesh: the prt_t* attribute values and the metadata."""
    attrs = {}
    for name in [a.name for a in mesh.attributes if _is_transfer_attr(a.name)]:
        a = mesh.attributes[name]
        n = len(a.data)
        size = 4 if a.data_type in {'FLOAT_COLOR', 'BYTE_COLOR'} else None
        if size is None or a.domain != 'POINT':
            attrs[name] = (a.domain, a.data_type, None)
            continue
        buf = np.empty(n * 4, dtype=np.float32)
        a.data.foreach_get("color", buf)
        attrs[name] = (a.domain, a.data_type, buf)
    meta = mesh.get(META_KEY)
    return attrs, (meta.to_dict() if hasattr(meta, "to_dict") else meta)


def _restore(mesh, snap):
    attrs, meta = snap
    clear_transfer(mesh)
    for name, (domain, dtype, buf) in attrs.items():
        mesh.attributes.new(name, dtype, domain)
        if buf is not None:
            mesh.attributes[name].data.foreach_set("color", buf)
    if meta is not None:
        mesh[META_KEY] = meta


def clear_transfer(mesh):
    """Remove every prt_t* attribute and the metadata from a mesh; returns the number of attributes removed."""
    names = [a.name for a in mesh.attributes if _is_transfer_attr(a.name)]
    for name in names:
        mesh.attributes.remove(mesh.attributes[name])   # re-fetched by name each time
    if META_KEY in mesh:
        del mesh[META_KEY]
    return len(names)


def write_transfer(mesh, transfer, meta):
    """Replace the mesh's transfer by ``transfer`` (V, K) and ``meta`` (see the module docstring)."""
    transfer = np.asarray(transfer, dtype=np.float32)
    nv, k = transfer.shape
    if nv != len(mesh.vertices):
        raise BakeError(f"Mesh '{mesh.name}' has {len(mesh.vertices)} vertices, the bake {nv}: re-bake")
    count = -(-k // 4)
    padded = np.zeros((nv, 4 * count), dtype=np.float32)
    padded[:, :k] = transfer
    clear_transfer(mesh)
    for j, name in enumerate(attribute_names(count)):
        mesh.attributes.new(name, 'FLOAT_COLOR', 'POINT')
        mesh.attributes[name].data.foreach_set("color", np.ascontiguousarray(padded[:, 4 * j:4 * j + 4]).ravel())
    meta = dict(meta, count=count, layout=LAYOUT, version=VERSION, vertex_count=nv)
    mesh[META_KEY] = meta
    mesh.update()


# ----------------------------------------------------------------------------------------------------------------
# Lighting

def vertex_lighting(transfer, meta, coeffs, sun_transfer=None, sun_fluxes=None):
    """Per-vertex RGB lighting (V, 3) = transfer . coeffs (+ sum_s sun_transfer_s * flux_s); coeffs (m*m, 3).

    Uses the common bands min(order, m) (the SH basis is orthonormal, so truncating both sides is exact for the
    common part). Scalar transfer is applied per color channel; RGB transfer channel by channel. Split suns:
    ``sun_transfer`` (V, suns * channels) from :func:`read_sun_transfer` and ``sun_fluxes`` (suns, 3) RGB.
    """
    out = _sh_lighting(transfer, meta, coeffs)
    if sun_transfer is not None and sun_fluxes is not None and len(sun_fluxes):
        F = np.asarray(sun_fluxes, dtype=np.float64).reshape(-1, 3)
        ch = int(meta["channels"])
        St = np.asarray(sun_transfer, dtype=np.float64).reshape(len(out), len(F), ch)
        out = out + np.einsum("vsc,sc->vc", np.broadcast_to(St, (len(out), len(F), 3)) if ch == 1 else St, F)
    return out


def _sh_lighting(transfer, meta, coeffs):
    n = int(meta["order"])
    ch = int(meta["channels"])
    coeffs = np.asarray(coeffs, dtype=np.float64)
    m = int(round(math.sqrt(coeffs.shape[0])))
    k = min(n, m) ** 2
    T = np.asarray(transfer, dtype=np.float64)
    if ch == 1:
        return T[:, :k] @ coeffs[:k]
    T = T.reshape(len(T), 3, n * n)[:, :, :k]
    return np.einsum("vck,kc->vc", T, coeffs[:k])


def write_lighting(mesh, rgb):
    """Write (V, 3) lighting to the FLOAT_COLOR POINT attribute ``prt_lighting`` (alpha 1), replacing it."""
    nv = len(mesh.vertices)
    rgba = np.ones((nv, 4), dtype=np.float32)
    rgba[:, :3] = rgb
    old = mesh.attributes.get(LIGHTING_ATTR)
    if old is not None and (old.domain != 'POINT' or old.data_type != 'FLOAT_COLOR'):
        mesh.attributes.remove(old)
    if mesh.attributes.get(LIGHTING_ATTR) is None:
        mesh.attributes.new(LIGHTING_ATTR, 'FLOAT_COLOR', 'POINT')
    mesh.attributes[LIGHTING_ATTR].data.foreach_set("color", rgba.ravel())
    mesh.update()


# ----------------------------------------------------------------------------------------------------------------
# Checks

def check_receivers(objects, depsgraph=None):
    """Raise BakeError unless every object can be baked: a mesh object whose mesh is local and used by no other
    object. (Modifiers are checked when the scene is evaluated: ``mesh.modifiers.ModifierError``.)"""
    import bpy
    objects = list(objects)
    if not objects:
        raise BakeError("No mesh object selected: select the objects to bake")
    for ob in objects:
        if ob.type != 'MESH':
            raise BakeError(f"'{ob.name}' is not a mesh object")
        me = ob.data
        if me.library is not None or getattr(me, "override_library", None) is not None:
            raise BakeError(f"The mesh of '{ob.name}' is linked from a library: make it local to bake it")
        users = [o.name for o in bpy.data.objects if o.data == me and o != ob]
        if users:
            raise BakeError(f"'{ob.name}' shares its mesh '{me.name}' with {', '.join(sorted(users)[:3])}: each "
                            "needs its own transfer. Make it single user (Object > Relations > Make Single User)")


def scene_bias(diagonal):
    """Ray origin offset along the normal: BIAS_FACTOR x the scene's bounding-box diagonal."""
    return BIAS_FACTOR * float(diagonal)


# ----------------------------------------------------------------------------------------------------------------
# The bake

def _resolve(context_or_scene):
    import bpy
    if hasattr(context_or_scene, "view_layer") and hasattr(context_or_scene, "scene"):
        ctx = context_or_scene
        return ctx.scene, ctx.view_layer, ctx.evaluated_depsgraph_get()
    scene = context_or_scene
    if bpy.context.scene == scene:
        return scene, bpy.context.view_layer, bpy.context.evaluated_depsgraph_get()
    vl = scene.view_layers[0]
    dg = vl.depsgraph
    dg.update()
    return scene, vl, dg


def bake_steps(context_or_scene, objects, settings, write=True):
    """Bake transfer for ``objects`` (mesh objects); a generator of steps.

    Yields ``(fraction, message, rays)`` after each chunk of work (fraction in [0, 1], rays cast so far) and returns
    a :class:`BakeResult` (``StopIteration.value``; :func:`run` drives it to the end). Results are written to the
    original meshes only after the last step and only if ``write``: closing the generator early (cancel) or an
    exception leaves every mesh as it was. Raises BakeError for problems a user can fix.
    """
    import bpy
    from . import auto, lighting
    t_start = time.perf_counter()
    settings = BakeSettings(**vars(settings)) if isinstance(settings, BakeSettings) else BakeSettings(**settings)
    settings.validate()
    scene, view_layer, depsgraph = _resolve(context_or_scene)
    objects = list(objects)
    check_receivers(objects, depsgraph)
    result = BakeResult(settings)
    if settings.order == AUTO_ORDER:
        try:
            order, predicted, basis_of, warnings = auto.bake_order(scene, settings.error_budget, MAX_ORDER)
        except Exception as ex:                       # a missing daytime HDRI: tell the user
            raise BakeError(f"Automatic order: {ex}") from None
        result.warnings.extend(warnings)
        result.auto_order = dict(order=order, predicted=predicted, basis=basis_of)
        if settings.mode == 'SHADOWED' and order < SHADOW_AWARE_ORDER:
            # Shadows need more bands than the lighting alone predicts: bake at SHADOW_AWARE_ORDER from the same
            # rays, then keep the lowest order whose error against it (with the lighting) is under the budget.
            result.auto_order["lighting_order"] = order
            order = SHADOW_AWARE_ORDER
        settings.order = order
    order, S, nn = settings.order, settings.samples, settings.order ** 2
    receiver_names = [ob.name for ob in objects]
    suns = [(np.asarray(d, float) / np.linalg.norm(d), np.asarray(f, float)) for d, f in
            (lighting.scene_suns(scene) if settings.sun else []) if np.linalg.norm(d) > 0]
    ns = len(suns)
    sun_dirs = np.array([d for d, _ in suns]).reshape(ns, 3)
    result.sun_directions = sun_dirs

    try:
        if settings.mode == 'UNSHADOWED':
            geo = meshdata.scene_geometry(depsgraph, objects, receivers=receiver_names)
        else:
            occluders = meshdata.occluder_objects(view_layer, result.warnings)
            geo = meshdata.scene_geometry(depsgraph, objects + [o for o in occluders if o.name not in receiver_names],
                                          instances=True, receivers=receiver_names)
    except meshdata.modifiers.ModifierError as ex:
        raise BakeError(str(ex)) from None
    if settings.mode == 'INTERREFLECTED':
        measured = albedo.measure(geo, depsgraph)
        result.warnings.extend(measured.warnings)
        result.albedo = measured
        yield 0.0, measured.summary(), 0
    bias = scene_bias(geo.diagonal)
    yield 0.0, f"evaluated {len(geo.objects)} objects, {geo.vertex_count} vertices, {len(geo.triangles)} triangles", 0

    # Which vertices get rays (global index ranges): receivers, or every object for interreflection.
    if settings.mode == 'INTERREFLECTED':
        cast_objects = list(range(len(geo.objects)))
    else:
        cast_objects = [geo.index_of(n) for n in receiver_names]
    skip = set()
    if settings.auto_mode and settings.mode != 'UNSHADOWED':
        skip = {oi for oi in cast_objects if auto.needs_no_rays(geo, oi)}
        result.no_ray_objects = sorted(geo.objects[oi].name for oi in skip if geo.objects[oi].name in receiver_names)
        for name in result.no_ray_objects:
            result.warnings.append(f"'{name}' is convex and sees no other geometry: unshadowed transfer, no rays")
    need_hits = settings.mode == 'INTERREFLECTED'
    T0 = {}                      # object index -> (V, nn + ns) float64 bounce-0 transfer (SH, then suns)
    entries = []                 # interreflection gather entries per chunk: (rows, cols, w (E, 3))
    ray_vertices = sum(geo.objects[i].bake_rows(need_hits).size for i in cast_objects if i not in skip) \
        if settings.mode != 'UNSHADOWED' else 0
    rays = sun_rays = 0
    done_vertices = 0
    backend = None
    if (ray_vertices or ns) and settings.mode != 'UNSHADOWED':
        backend = raycast.make_backend(geo)
    try:
        bounds = batch_bounds(S, settings.first_batch if settings.adaptive else None)
        # Vertices per chunk: the first batch casts chunk_rays rays, so adaptive bakes cast in calls as big as fixed ones
        # (later, longer batches yield every chunk_rays rays). Results do not depend on it (object_scrambles).
        chunk_v = max(1, settings.chunk_rays // max(1, bounds[0][1] - bounds[0][0]))
        inv_pi = 1.0 / math.pi
        t_unshadowed = float(np.linalg.norm(sh.cosine_lobe(np.array([[0.0, 0.0, 1.0]]), order))) * inv_pi
        tol = settings.tolerance * t_unshadowed
        counts_all = []

        for oi in cast_objects:
            arr = geo.objects[oi]
            V = arr.vertex_count
            T = np.zeros((V, nn + ns))
            valid_idx = arr.bake_rows(need_hits)
            if valid_idx.size:
                T[valid_idx, :nn] = sh.cosine_lobe(arr.normals[valid_idx], order) * inv_pi
                if ns:
                    T[valid_idx, nn:] = np.maximum(arr.normals[valid_idx] @ sun_dirs.T, 0.0) * inv_pi
            if settings.mode != 'UNSHADOWED' and oi not in skip:
                voff = int(geo.vertex_offset[oi])
                for start in range(0, valid_idx.size, chunk_v):
                    vi = valid_idx[start:start + chunk_v]
                    m = vi.size
                    nrm = arr.normals[vi]
                    F = sh.tangent_frames(nrm).astype(np.float32)
                    shifts, ang = object_scrambles(settings.seed, arr.name, start, m)
                    origins = raycast.ray_origins(backend, geo, voff + vi, arr.positions[vi], nrm, bias)
                    occ = np.zeros((m, nn))              # sum of y(w) over occluded rays
                    cnt = np.zeros(m, dtype=np.int64)    # rays cast per vertex
                    prev = None
                    calm = np.zeros(m, dtype=bool)        # the last change was already below the tolerance
                    active = np.arange(m)
                    hit_recs = []
                    for bi, (a, b) in enumerate(bounds):
                        if not active.size:
                            break
                        dirs = sequence_directions(F[active], shifts[active], ang[active], a, b)
                        L = b - a
                        msg = f"{arr.name}: {min(start + chunk_v, valid_idx.size)}/{valid_idx.size} vertices"

                        def progress(r, _base=rays, _msg=msg):
                            frac = (done_vertices + m * (bi + 1) / len(bounds)) / max(1, ray_vertices)
                            return 0.95 * min(1.0, frac), _msg, _base + r

                        tri, dist = yield from raycast.cast_pieces(backend, origins[active], dirs, need_hits,
                                                                   settings.chunk_rays, progress)
                        rays += active.size * L
                        cnt[active] += L
                        hitmask = (tri >= 0).reshape(active.size, L)
                        nhits = np.count_nonzero(hitmask, axis=1) if len(bounds) > 1 else None
                        if hitmask.any():
                            occ[active] += sh.row_sums(dirs[0], dirs[1], dirs[2], hitmask, order)
                            if need_hits:
                                hit = np.flatnonzero(hitmask.ravel())
                                rows = active[hit // L]
                                hd = dirs.reshape(3, -1)[:, hit].T
                                hit_recs.append((rows, origins[rows], hd, tri[hit], dist[hit]))
                        if len(bounds) > 1:                       # adaptive: which vertices go on
                            est = occ[active] / cnt[active, None]
                            keep = np.ones(active.size, dtype=bool)
                            if bi == 0:
                                keep &= nhits > 0                       # every ray escaped: exact analytic transfer
                            elif prev is not None:
                                small = np.linalg.norm(est - prev, axis=1) < tol
                                keep &= ~(small & calm[active])      # two small changes in a row: converged
                                calm[active] = small
                            prev = est[keep]
                            active = active[keep]
                        yield 0.95 * min(1.0, (done_vertices + m * (bi + 1) / len(bounds)) / max(1, ray_vertices)), \
                            msg, rays
                    T[vi, :nn] -= occ / np.maximum(cnt, 1)[:, None]
                    counts_all.append(cnt)
                    done_vertices += m
                    if need_hits and hit_recs:
                        rows = np.concatenate([h[0] for h in hit_recs])
                        entries.append(_gather_entries(geo, voff + vi[rows], np.concatenate([h[1] for h in hit_recs]),
                                                       np.concatenate([h[2] for h in hit_recs]),
                                                       np.concatenate([h[3] for h in hit_recs]),
                                                       np.concatenate([h[4] for h in hit_recs]), cnt[rows]))
            if ns and settings.mode != 'UNSHADOWED' and oi not in skip and valid_idx.size:
                # Sun visibility: one ray per vertex and sun, toward the sun (vertices facing away get 0 anyway).
                for k in range(ns):
                    lit = valid_idx[arr.normals[valid_idx] @ sun_dirs[k] > 0]
                    if not lit.size:
                        continue
                    origins = raycast.ray_origins(backend, geo, int(geo.vertex_offset[oi]) + lit, arr.positions[lit],
                                                  arr.normals[lit], bias)
                    dirs = np.broadcast_to(sun_dirs[k].astype(np.float32)[:, None, None], (3, lit.size, 1))
                    tri, _ = backend.cast(origins, dirs)
                    T[lit[tri >= 0], nn + k] = 0.0
                    sun_rays += lit.size
                yield 0.95 * min(1.0, done_vertices / max(1, ray_vertices)), f"{arr.name}: sun visibility", rays
            T0[oi] = T
    finally:
        if backend is not None:
            backend.close()

    kk = nn + ns
    if settings.mode == 'INTERREFLECTED':
        Tall0 = np.zeros((geo.vertex_count, kk))
        for oi, T in T0.items():
            Tall0[geo.vertex_offset[oi]:geo.vertex_offset[oi + 1]] = T
        rows = np.concatenate([e[0] for e in entries]) if entries else np.zeros(0, np.int64)
        cols = np.concatenate([e[1] for e in entries]) if entries else np.zeros(0, np.int64)
        w = np.concatenate([e[2] for e in entries]) if entries else np.zeros((0, 3))
        del entries
        X = Tall0[:, None, :]
        for b in range(settings.bounces):
            G = np.zeros((geo.vertex_count, 3, kk))
            for s in range(0, len(rows), ENTRY_CHUNK):
                r, c, ww = rows[s:s + ENTRY_CHUNK], cols[s:s + ENTRY_CHUNK], w[s:s + ENTRY_CHUNK]
                u_rows, sums = _segment_sums(r, ww[:, :, None] * X[c])
                G[u_rows] += sums
            X = Tall0[:, None, :] + G
            yield 0.95 + 0.05 * (b + 1) / max(1, settings.bounces), f"bounce {b + 1}/{settings.bounces}", rays
        X = np.broadcast_to(X, (geo.vertex_count, 3, kk))
        final = {}
        for n in receiver_names:
            oi = geo.index_of(n)
            Xo = X[geo.vertex_offset[oi]:geo.vertex_offset[oi + 1]]
            final[oi] = np.concatenate([Xo[:, :, :nn].reshape(len(Xo), 3 * nn),
                                        Xo[:, :, nn:].transpose(0, 2, 1).reshape(len(Xo), 3 * ns)], axis=1)
    else:
        final = {geo.index_of(n): T0[geo.index_of(n)] for n in receiver_names}
    final = {oi: geo.objects[oi].original_values(T) for oi, T in final.items()}   # rows of the original vertices
    if settings.mode != 'INTERREFLECTED':
        if result.auto_order is not None and "lighting_order" in result.auto_order:
            order = _shadow_aware_order(scene, settings, result, final, receiver_names, geo, ns)
            nn = order * order

    result.rays = rays
    result.sun_rays = sun_rays
    cast_counts = np.concatenate(counts_all) if counts_all else np.zeros(0)
    result.rays_per_vertex = float(cast_counts.mean()) if cast_counts.size else 0.0
    for name in receiver_names:
        oi = geo.index_of(name)
        arr = geo.objects[oi]
        zero = arr.original_invalid()
        result.objects.append(ObjectResult(name, arr.mesh_name, np.asarray(final[oi], dtype=np.float32), zero))
        if arr.vertex_count == 0:
            result.warnings.append(f"'{name}': the mesh has no vertices: nothing to bake")
        elif zero:
            result.warnings.append(f"'{name}': {zero} vertices have no normal or a non-finite position (loose or "
                                   "degenerate): zero transfer")
    ch = settings.channels
    count = eevee_attribute_count(order, ch, ns)
    if count > EEVEE_MAX_MESH_ATTRIBUTES:
        result.warnings.append(
            f"Order {order} {'RGB' if ch == 3 else 'scalar'} transfer needs {count} attributes: more than Eevee's "
            f"{EEVEE_MAX_MESH_ATTRIBUTES} per material, so it will not shade in Eevee (Cycles and Apply Lighting "
            f"work). Eevee fits scalar up to order 7 and RGB up to order 4")
    result.seconds = time.perf_counter() - t_start
    if write:
        _commit(bpy, result)
    return result


def _shadow_aware_order(scene, settings, result, final, receiver_names, geo, ns):
    """Automatic order for SHADOWED bakes, from the baked (order SHADOW_AWARE_ORDER) transfer itself: the lowest
    n >= the lighting-based order with err(n) = RMS_v |sum_{i >= n^2} T_i L_i| / RMS_v |T . L| under the budget for
    every lighting (the scene's, or each daytime key), the order-SHADOW_AWARE_ORDER bake as the reference.
    Truncates ``final`` in place (the sun columns are kept) and sets ``settings.order``; returns the order."""
    from . import auto, daytime, lighting, world
    hi = settings.order
    n_hi = hi * hi
    try:
        sets = auto.lighting_sets(scene, hi)
    except (world.WorldError, RuntimeError, ValueError) as ex:    # e.g. a world that cannot be read any more
        result.warnings.append(f"Automatic order: could not check shadows ({ex}); kept order "
                               f"{result.auto_order['lighting_order']}")
        sets = None
    T = np.concatenate([final[geo.index_of(n)][:, :n_hi] for n in receiver_names]) if receiver_names else None
    n0 = int(result.auto_order["lighting_order"])
    chosen, predicted = n0, result.auto_order.get("predicted")
    stored = lighting.lighting_order(scene) if not (scene.prt.time_keys and daytime.is_animated()) else hi
    if sets and T is not None and len(T):
        budget = float(settings.error_budget) / 100.0
        # The split suns' exact terms belong to the lighting the error is relative to (single lighting only).
        sun_light = 0.0
        if ns and len(sets) == 1:
            Ts = np.concatenate([final[geo.index_of(n)][:, n_hi:n_hi + ns] for n in receiver_names])
            sun_light = Ts @ np.array([f for _d, f in lighting.scene_suns(scene)][:ns]).reshape(ns, 3)
        errors = {}
        for n in range(n0, hi + 1):
            worst = 0.0
            for L in sets:
                full = T @ L + sun_light
                tail = T[:, n * n:] @ L[n * n:]
                denom = float(np.sqrt(np.mean(np.sum(full * full, axis=1))))
                worst = max(worst, float(np.sqrt(np.mean(np.sum(tail * tail, axis=1)))) / denom if denom > 0 else 0.0)
            errors[n] = worst
        ok = [n for n in range(n0, hi + 1) if errors[n] <= budget]
        needed = ok[0] if ok else hi
        # The shading uses the bands the transfer and the lighting share: no more than the stored lighting's.
        chosen = max(n0, min(needed, stored))
        predicted = errors[chosen]
        if needed > chosen:
            result.warnings.append(f"Automatic order: the shadows need order {needed} for the "
                                   f"{settings.error_budget:.1f}% budget but the scene's lighting has order {stored}: "
                                   f"baked order {chosen} ({100 * predicted:.1f}%); convert the world at order "
                                   f"{needed} or more and bake again")
        elif not ok:
            result.warnings.append(f"Automatic order: even order {hi} leaves {100 * errors[hi]:.1f}% (against the "
                                   f"order-{hi} bake) above the {settings.error_budget:.1f}% budget: hard shadows; "
                                   "Split Sun helps with a strong sun")
    for n in receiver_names:
        oi = geo.index_of(n)
        final[oi] = np.concatenate([final[oi][:, :chosen * chosen], final[oi][:, n_hi:n_hi + ns]], axis=1)
    result.auto_order.update(order=chosen, predicted=predicted,
                             basis=result.auto_order["basis"] + f" and the shadowed transfer (order-{hi} bake)")
    settings.order = chosen
    return chosen


def _gather_entries(geo, rows, origins, dirs, tri, dist, S):
    """Interreflection gather entries for hit rays: (rows, cols, weights (E, 3)), deduplicated and sorted by row.

    Entry (p, q, w) means T_b(p) += w * T_{b-1}(q) (per channel): w = albedo(hit point) * barycentric(q) / S, where
    S is the number of rays vertex p cast (a scalar, or one value per hit for adaptive bakes).
    Back-face hits (ray along the face normal) gather nothing.
    """
    front = np.einsum("ij,ij->i", dirs, geo.tri_normals[tri]) < 0
    S = np.broadcast_to(np.asarray(S, dtype=np.float64), rows.shape)[front]
    rows, origins, dirs, tri, dist = rows[front], origins[front], dirs[front], tri[front], dist[front]
    if rows.size == 0:
        return np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros((0, 3))
    corners = geo.triangles[tri]                       # (H, 3) global vertex indices
    p = origins + dirs * dist[:, None]
    P = geo.positions
    bc = _barycentric(p, P[corners[:, 0]], P[corners[:, 1]], P[corners[:, 2]])
    hit_albedo = geo.hit_albedo(tri, bc)               # albedo at the hit point (per corner, interpolated)
    valid = geo.valid[corners]
    bc = np.where(valid, bc, 0.0)                      # vertices without a normal carry no transfer
    key = (np.repeat(rows, 3) * np.int64(geo.vertex_count) + corners.ravel())
    uniq, inv = np.unique(key, return_inverse=True)
    alb = np.repeat(hit_albedo, 3, axis=0) * (bc / S[:, None]).ravel()[:, None]
    w = np.stack([np.bincount(inv, alb[:, c], minlength=len(uniq)) for c in range(3)], axis=1)
    return uniq // geo.vertex_count, uniq % geo.vertex_count, w


def _commit(bpy, result):
    """Write every object's transfer, all or nothing (restores every mesh if any write fails)."""
    s = result.settings
    meshes = []
    for r in result.objects:
        me = bpy.data.meshes.get(r.mesh_name)
        ob = bpy.data.objects.get(r.name)
        if me is None or ob is None or ob.data != me:
            raise BakeError(f"'{r.name}' or its mesh changed during the bake: bake again")
        if len(me.vertices) != len(r.transfer):
            raise BakeError(f"The mesh of '{r.name}' was edited during the bake ({len(r.transfer)} -> "
                            f"{len(me.vertices)} vertices): bake again")
        meshes.append(me)
    snaps = [_snapshot(me) for me in meshes]
    done = []
    try:
        for me, r in zip(meshes, result.objects):
            done.append(me)
            meta = dict(order=s.order, mode=s.mode, samples=s.samples if s.mode != 'UNSHADOWED' else 0,
                        bounces=s.bounces if s.mode == 'INTERREFLECTED' else 0, channels=s.channels,
                        rays=int(result.rays), seconds=float(result.seconds),
                        adaptive=bool(s.adaptive and s.mode != 'UNSHADOWED'),
                        rays_per_vertex=float(result.rays_per_vertex),
                        no_rays=r.name in result.no_ray_objects,
                        suns=len(result.sun_directions), sun_directions=result.sun_directions.ravel().tolist())
            if result.auto_order is not None:
                meta.update(auto_order=True, error_budget=float(s.error_budget),
                            predicted_error=-1.0 if result.auto_order["predicted"] is None else
                            100.0 * float(result.auto_order["predicted"]))
            write_transfer(me, r.transfer, meta)
    except BaseException:
        for me, snap in zip(done, snaps):
            _restore(me, snap)
        raise
    result.written = True


def run(steps, progress=None):
    """Drive a step generator to the end; returns its value. ``progress(fraction, message, rays)`` per step."""
    while True:
        try:
            step = next(steps)
        except StopIteration as stop:
            return stop.value
        if progress is not None:
            progress(*step)


def bake(context_or_scene, objects, settings=None, progress=None, write=True):
    """Run :func:`bake_steps` to the end; returns the BakeResult."""
    return run(bake_steps(context_or_scene, objects, settings or BakeSettings(), write=write), progress)

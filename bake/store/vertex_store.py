# SPDX-License-Identifier: GPL-3.0-or-later
"""The vertex store: per-vertex SH transfer in color attributes and its metadata on the mesh (read, write,
snapshot, restore, clear), and the per-vertex lighting written from it.

The bake (``bake.transfer.engine``) computes the transfer; this module is the only one that knows how it is stored. The
light-map store (per texel, float images) is ``bake.store.images``.

Storage (layout ``flat4-v1``, ``domain`` POINT)
-----------------------------------------------
Per vertex (POINT domain: the mean over its corners, what Cycles' vertex bake stores) a flat vector of K values:
K = n*n (scalar transfer, UNSHADOWED/SHADOWED) or K = 3*n*n (RGB transfer, INTERREFLECTED, channel-major: all n*n
red coefficients, then green, then blue; coefficient index i = l(l+1)+m). With S split suns, ``channels`` values per
sun follow (index K + channels*s + c), in the last attribute's padding when it has room (order 3 scalar: 9 + 1 of
12 slots). An interreflected bake of a scene where something emits light (``bake.scene.albedo``) then adds the
emitted lighting's RGB, three values (``emission`` 1 in the metadata; :func:`read_emission`); a relit glossy
object's bake then its suns' gradients, ``sun_gradient_values`` per sun for ``sun_gradients`` suns
(``bake.transfer.sungrad``; :func:`read_parts`). It is split into
chunks of four: FLOAT_COLOR POINT attributes ``prt_t0``, ``prt_t1``, ... where
attribute j holds values 4j..4j+3 as RGBA (the last one zero-padded). ``mesh["prt"]`` holds the metadata: order,
mode, samples, bounces, channels (1 or 3), count (attributes), layout, domain ('POINT'; readers take a missing one
as POINT), sampling ('corners': each vertex the mean of its corner samples; missing: bakes sampled at the vertex),
rays, seconds, version, vertex_count, adaptive, rays_per_vertex (mean over the vertices that cast), no_rays (auto
mode skipped it), denoised (``bake.transfer.denoise`` filtered its vertex samples), suns, sun_directions (flat, world space at bake time),
auto_samples (1 when the samples were the mode's automatic count), for automatic bounces auto_bounces (1) and
bounce_remaining (percent: the light still to come where they stopped, ``bounce.Settle``), and for an automatic
order auto_order, error_budget, predicted_error (percent; -1 when unknown).
"""

import math

import numpy as np

from .. import schema
from ..errors import BakeError

LAYOUT = "flat4-v1"
VERSION = "0.1.0"
PREFIX = "prt_t"
META_KEY = "prt"
LIGHTING_ATTR = "prt_lighting"
FILL_ATTRS = ("prt_fill0", "prt_fill1", "prt_fill2")   # the relit glossy fill's gradient (write_fill)
EEVEE_MAX_MESH_ATTRIBUTES = schema.EEVEE_MAX_MESH_ATTRIBUTES


def eevee_attribute_count(order, channels, suns=0, emission=False):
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
    With ``suns`` split suns, each adds ``channels`` values after the SH transfer (in the padding when it has room);
    ``emission`` adds the emitted lighting's three values after those.
    """
    return schema.eevee_attribute_count(order, channels, suns, emission)


def eevee_fits(order, channels, suns=0):
    """True when the bake's attributes fit Eevee's limit of 14 mesh attributes per material."""
    return eevee_attribute_count(order, channels, suns) <= EEVEE_MAX_MESH_ATTRIBUTES


def attribute_names(count):
    return [f"{PREFIX}{j}" for j in range(count)]


def _is_transfer_attr(name):
    return name.startswith(PREFIX) and name[len(PREFIX):].isdigit()


def read_meta(mesh):
    """The bake metadata of a mesh as a plain dict, or None when it has no (valid) bake."""
    return schema.read_record(mesh, META_KEY, LAYOUT, ("order", "channels", "count", "vertex_count"))


def is_baked(mesh):
    return read_meta(mesh) is not None


def _baked_meta(mesh):
    meta = read_meta(mesh)
    if meta is None:
        raise BakeError(f"Mesh '{mesh.name}' has no PRT transfer: bake it first")
    return meta


def read_transfer(mesh):
    """(transfer (V, K) float32, meta) of a baked mesh; K = channels * order**2. Raises BakeError."""
    buf, meta = _read_flat(mesh, _baked_meta(mesh))
    return _transfer_of(buf, meta), meta


def read_sun_transfer(mesh):
    """(sun transfer (V, suns * channels) float32, sun directions (split suns, 3)) of a baked mesh; (V, 0) without
    suns.

    Column ``channels * s + c``: V_s max(n.s, 0) / pi (+ its bounces, channel c, for INTERREFLECTED) of sun s; the
    local lamps' columns (``meta["lamps"]``) follow the split suns' (they have no direction).
    """
    meta = _baked_meta(mesh)
    if not int(meta.get("suns", 0)):
        return np.zeros((len(mesh.vertices), 0), np.float32), _sun_directions(meta)
    return _suns_of(*_read_flat(mesh, meta))


def read_emission(mesh):
    """The emitted lighting (V, 3) float32 of a baked mesh (constant: emission does not depend on the environment),
    or None when nothing emitted light in its bake."""
    meta = read_meta(mesh)
    if meta is None or not int(meta.get("emission", 0)):
        return None
    return _emission_of(*_read_flat(mesh, meta))


def read_parts(mesh):
    """What relighting reads of a baked mesh, from one read of its attributes: (transfer, meta, sun transfer, sun
    directions, emission or None, the suns' gradients (V, suns, values) or None: b1 tangential, b1 . n, then the
    quadratic's five, ``bake.transfer.sungrad``), the first four as the readers above return them."""
    buf, meta = _read_flat(mesh, _baked_meta(mesh))
    return (_transfer_of(buf, meta), meta, *_suns_of(buf, meta), _emission_of(buf, meta),
            _gradients_of(mesh.name, buf, meta))


def _transfer_of(buf, meta):
    return buf[:, :int(meta["channels"]) * int(meta["order"]) ** 2]


def _sun_directions(meta):
    return np.asarray(meta.get("sun_directions", []), dtype=np.float64).reshape(-1, 3)     # lamps: no direction


def _suns_of(buf, meta):
    ch, k = int(meta["channels"]), int(meta["channels"]) * int(meta["order"]) ** 2
    return buf[:, k:k + ch * int(meta.get("suns", 0))], _sun_directions(meta)


def _emission_of(buf, meta):
    if not int(meta.get("emission", 0)):
        return None
    k = emission_offset(meta)
    return buf[:, k:k + 3]


def _gradients_of(name, buf, meta):
    suns = int(meta.get(schema.SUN_GRADIENTS_KEY, 0))
    if not suns:
        return None
    per = schema.sun_gradient_values(meta)
    k = emission_offset(meta) + (3 if int(meta.get("emission", 0)) else 0)
    if buf.shape[1] < k + per * suns:
        raise BakeError(f"Mesh '{name}': its sun gradients are missing: re-bake")
    return buf[:, k:k + per * suns].reshape(len(buf), suns, per)


def emission_offset(meta):
    """Index of the emitted lighting's R in a bake's flat vector: after the SH transfer and the split suns."""
    return int(meta["channels"]) * (int(meta["order"]) ** 2 + int(meta.get("suns", 0)))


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


def snapshot(mesh):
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


def restore(mesh, snap):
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

def vertex_lighting(transfer, meta, coeffs, sun_transfer=None, sun_fluxes=None, emission=None):
    """Per-vertex RGB lighting (V, 3) = transfer . coeffs (+ sum_s sun_transfer_s * flux_s) (+ ``emission`` (V, 3),
    the emitted lighting of :func:`read_emission`: added as it is); coeffs (m*m, 3).

    Uses the common bands min(order, m) (the SH basis is orthonormal, so truncating both sides is exact for the
    common part). Scalar transfer is applied per color channel; RGB transfer channel by channel. Split suns:
    ``sun_transfer`` (V, suns * channels) from :func:`read_sun_transfer` and ``sun_fluxes`` (suns, 3) RGB.
    Non-finite lighting (a NaN or infinite Strength or rotation) raises BakeError: no NaN is ever written.
    """
    if not np.all(np.isfinite(coeffs)) or (sun_fluxes is not None and not np.all(np.isfinite(sun_fluxes))):
        raise BakeError("The lighting is not finite: a NaN or infinite keyed value or sun flux (set by a script "
                        "or a driver?). Set finite values, then apply again")
    out = _sh_lighting(transfer, meta, coeffs)
    if sun_transfer is not None and sun_fluxes is not None and len(sun_fluxes):
        F = np.asarray(sun_fluxes, dtype=np.float64).reshape(-1, 3)
        ch = int(meta["channels"])
        St = np.asarray(sun_transfer, dtype=np.float64).reshape(len(out), len(F), ch)
        out = out + np.einsum("vsc,sc->vc", np.broadcast_to(St, (len(out), len(F), 3)) if ch == 1 else St, F)
    if emission is not None:
        out = out + np.asarray(emission, dtype=np.float64)
    with np.errstate(over="ignore"):
        overflow = not np.all(np.isfinite(out.astype(np.float32)))
    if overflow:
        raise BakeError("The lighting overflows: its Strength is too large for the stored colors. Set a smaller "
                        "Strength, then apply again")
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


def fill_values(gradients, fluxes):
    """(V, 12) float32: the relit glossy fill's gradient under the suns' ``fluxes`` (S, 3) from ``gradients``
    (V, S, 9 or 4) (:func:`read_parts`), four values per ``FILL_ATTRS`` attribute: (b1 tangential, b1 . n),
    (Q_xx, Q_yy, Q_xy, Q_xz), (the color, Q_yz). The gradient is the suns' sum weighted by each one's channel-mean
    flux, its color sum_s flux_s |g_s| / sum_s mean(flux_s) |g_s| (1 where no sun shines): the light map's fill
    colors each sun by its flux (``bake.shading.glossy``), which is the same for one sun or suns of one color."""
    F = np.asarray(fluxes, dtype=np.float64).reshape(-1, 3)[:gradients.shape[1]]
    g = np.asarray(gradients, dtype=np.float64)[:, :len(F)]
    g = np.pad(g, ((0, 0), (0, 0), (0, 9 - g.shape[2])))           # four values per sun: no quadratic part
    grey = F.mean(axis=1)
    size = np.linalg.norm(g, axis=2)                                   # (V, S)
    total = np.einsum("vsk,s->vk", g, grey)
    weight = size @ grey
    color = np.ones((len(g), 3))
    lit = weight > 0
    color[lit] = (size[lit] @ F) / weight[lit, None]
    out = np.concatenate([total[:, :8], color, total[:, 8:9]], axis=1)
    return out.astype(np.float32)


def write_fill(mesh, fill):
    """Write the relit glossy fill (V, 12) (:func:`fill_values`) into the FLOAT_COLOR POINT attributes
    ``FILL_ATTRS``, four values each; None removes them (a bake without gradients: nothing stale is read)."""
    for name in FILL_ATTRS:
        old = mesh.attributes.get(name)
        if old is not None and (fill is None or old.domain != 'POINT' or old.data_type != 'FLOAT_COLOR'):
            mesh.attributes.remove(old)
    if fill is None:
        return
    fill = np.asarray(fill, dtype=np.float32)
    for j, name in enumerate(FILL_ATTRS):
        if mesh.attributes.get(name) is None:
            mesh.attributes.new(name, 'FLOAT_COLOR', 'POINT')
        mesh.attributes[name].data.foreach_set("color", np.ascontiguousarray(fill[:, 4 * j:4 * j + 4]).ravel())

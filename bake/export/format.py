# SPDX-License-Identifier: GPL-3.0-or-later
"""The glTF format of a PRT bake (``PRTBAKE_transfer``, docs/gltf.md), in numpy only: no bpy.

- the quantisation of vertex transfer (:func:`quantise_u16`: per-component 16-bit codes, normalized UNSIGNED_SHORT)
  and of light-map tiles (the same codes split into a high-byte and a low-byte 8-bit image: :func:`split_u16`);
- the JSON of the root extension (:func:`root_extension`) and of a baked primitive (:func:`vertex_primitive`,
  :func:`texel_primitive`);
- the documented shading formula (:func:`shade`, the glossy layer :func:`shade_glossy`) and light-map lookup
  (:func:`tile_lookup`), the reference a viewer implements (the tests check them against the add-on's own shading);
- the EXT_lights_image_based fallback: L2 irradiance in glTF's frame without the Condon-Shortley phase
  (:func:`ibl_irradiance`), small RGBD cube faces (:func:`ibl_faces`).

Frames: every coefficient and direction of ``PRTBAKE_transfer`` stays in Blender's world frame (Z up); glTF's frame
(+Y up) maps a Blender direction (x, y, z) to (x, z, -y) (:data:`BLENDER_TO_GLTF`).
"""

import math

import numpy as np

from ... import sh
from ..store import png, vertex_store

NAME = "PRTBAKE_transfer"
IBL_NAME = "EXT_lights_image_based"
VERSION = 2                          # 2: a primitive's "glossy" (version 1 files have none and read the same)
ATTR_PREFIX = "_PRT_T"               # the glTF attributes: _PRT_T0, _PRT_T1, ...
MAX_ORDER = 8                        # the highest transfer order exported (what the add-on's materials shade)
U16 = 65535
IBL_FACE_SIZE = 16
# A Blender direction d is BLENDER_TO_GLTF @ d in glTF's frame (+Y up): (x, y, z) -> (x, z, -y); a proper rotation.
BLENDER_TO_GLTF = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]])


def attribute_names(count):
    return [f"{ATTR_PREFIX}{j}" for j in range(count)]


def gltf_direction(d):
    """A Blender-frame direction in glTF's frame (+Y up)."""
    return BLENDER_TO_GLTF @ np.asarray(d, dtype=np.float64)


def blender_direction(g):
    """A glTF-frame direction (+Y up) in Blender's frame: (x, y, z)_glTF -> (x, -z, y)."""
    return BLENDER_TO_GLTF.T @ np.asarray(g, dtype=np.float64)


# ----------------------------------------------------------------------------------------------------------------
# Quantisation

def quantise_u16(values):
    """(codes (N, C) uint16, scale (C,) float32, offset (C,) float32) of ``values`` (N, C): per column offset = the
    minimum, scale = max - min (0 for a constant column), code = round((v - offset) / scale * 65535). The decode
    :func:`dequantise_u16` is within scale / 131070 of every value."""
    v = np.asarray(values, dtype=np.float64)
    if not np.all(np.isfinite(v)):
        raise ValueError("transfer values are not finite")
    offset = v.min(axis=0) if len(v) else np.zeros(v.shape[1])
    scale = (v.max(axis=0) - offset) if len(v) else np.zeros(v.shape[1])
    offset32, scale32 = offset.astype(np.float32), scale.astype(np.float32)
    safe = np.where(scale32 > 0, scale32.astype(np.float64), 1.0)
    codes = np.rint((v - offset32) / safe * U16)
    return np.clip(codes, 0, U16).astype(np.uint16), scale32, offset32


def dequantise_u16(codes, scale, offset):
    """values = code / 65535 * scale + offset (float64), the documented decode."""
    return np.asarray(codes, dtype=np.float64) / U16 * np.asarray(scale, np.float64) + np.asarray(offset, np.float64)


def u16_error_bound(scale):
    """Half a step of :func:`quantise_u16`: the largest decode error per value."""
    return np.asarray(scale, dtype=np.float64) / (2 * U16)


def split_u16(codes):
    """(high bytes, low bytes) uint8 of uint16 ``codes``: code = 256 * high + low."""
    codes = np.asarray(codes, dtype=np.uint16)
    return (codes >> 8).astype(np.uint8), (codes & 0xFF).astype(np.uint8)


def join_u16(high, low):
    return np.asarray(high, dtype=np.uint16) * 256 + np.asarray(low, dtype=np.uint16)


def png_bytes(codes):
    """An 8-bit RGBA PNG of ``codes`` (h, w, 4) uint8, row 0 at the bottom (Blender's and the doc's "pixels")."""
    return png.encode(np.ascontiguousarray(codes, dtype=np.uint8))


# ----------------------------------------------------------------------------------------------------------------
# JSON

def _floats(a):
    return [float(x) for x in np.ravel(a)]


def root_extension(order, lighting, raw, strength, euler, matrix, suns, frame, yup=True, daytime=None):
    """The root ``extensions.PRTBAKE_transfer`` (docs/gltf.md). ``lighting``, ``raw``: (n*n, 3); ``suns``: dicts
    with direction, flux, disc_radius, limb; ``daytime``: None or dict(fps, keys=[dict(frame, lighting, sun_flux,
    interpolation)])."""
    out = {
        "version": VERSION, "yUp": bool(yup), "order": int(order), "frame": float(frame),
        "lighting": _floats(lighting), "raw": _floats(raw), "strength": float(strength),
        "envRotation": {"euler": _floats(euler), "matrix": _floats(matrix)},
        "suns": [{"direction": _floats(s["direction"]), "flux": _floats(s["flux"]),
                  "discRadius": float(s.get("disc_radius", 0.0)), "limbDarkening": float(s.get("limb", 0.0))}
                 for s in suns],
    }
    if daytime:
        fps = float(daytime["fps"])
        out["daytime"] = {"fps": fps, "keys": [
            {"frame": float(k["frame"]), "time": float(k["frame"]) / fps, "lighting": _floats(k["lighting"]),
             "sunFlux": [_floats(f) for f in np.reshape(k["sun_flux"], (-1, 3))],
             "interpolation": str(k.get("interpolation", "LINEAR"))} for k in daytime["keys"]]}
    return out


def _common(target, meta, columns, stale="", glossy=None):
    order, channels = int(meta["order"]), int(meta["channels"])
    emission = bool(int(meta.get("emission", 0)))
    values = channels * (order * order + len(columns)) + (3 if emission else 0)
    out = {"target": target, "mode": str(meta.get("mode", "")), "order": order, "channels": channels,
           "values": values, "columns": columns, "emission": emission, "stale": str(stale or "")}
    if glossy:
        out["glossy"] = glossy
    return out


def columns_json(world_suns, fluxes):
    """The ``columns`` of a bake: ``world_suns`` leading columns are the root's split suns 0.., the rest constant
    fluxes (Sun lamps, local lamps) from ``fluxes`` (columns, 3)."""
    F = np.asarray(fluxes, dtype=np.float64).reshape(-1, 3)
    return [{"sun": s} if s < world_suns else {"flux": _floats(F[s])} for s in range(len(F))]


def vertex_primitive(meta, columns, scale, offset, stale="", glossy=None):
    """A vertex bake's ``primitive.extensions.PRTBAKE_transfer``; ``scale``/``offset``: 4 per attribute;
    ``glossy``: the material's glossy part (``bake.shading.glossy_params.parameters``) or None."""
    out = _common("VERTICES", meta, columns, stale, glossy)
    count = len(np.ravel(scale)) // 4
    out["attributes"] = attribute_names(count)
    out["decode"] = {"scale": _floats(scale), "offset": _floats(offset)}
    return out


def texel_primitive(meta, columns, tex_coord, tiles, edges=None, stale="", glossy=None):
    """A light map's ``primitive.extensions.PRTBAKE_transfer``; ``tiles``: dicts (encoding, texture, textureLow,
    x, y, scale, offset) with textures as whatever the exporter resolves; ``edges``: dict(factor, resolution,
    tiles) or None."""
    out = _common("TEXELS", meta, columns, stale, glossy)
    out.update(texCoord=int(tex_coord), uvMap=str(meta.get("uv_map", "")), resolution=int(meta["resolution"]),
               tiles=tiles)
    if edges:
        out["edges"] = edges
    return out


# ----------------------------------------------------------------------------------------------------------------
# The documented shading (what a viewer computes)

def shade(t, ext, lighting, sun_flux=None, edges=None):
    """Per point RGB lighting (N, 3) of flat vectors ``t`` (N, >= K) by the doc's formula: ``ext`` the primitive's
    extension (order, channels, columns, emission), ``lighting`` flat or (k, 3) coefficients, ``sun_flux`` (root
    suns, 3) for the {"sun": i} columns, ``edges`` (N, columns) corrections added to each column's transfer."""
    t = np.asarray(t, dtype=np.float64)
    n, C = int(ext["order"]), int(ext["channels"])
    L = np.asarray(lighting, dtype=np.float64).reshape(-1, 3)
    k = min(n, int(round(math.sqrt(len(L))))) ** 2
    n2 = n * n
    if C == 1:
        out = t[:, :k] @ L[:k]
    else:
        out = np.stack([t[:, c * n2:c * n2 + k] @ L[:k, c] for c in range(3)], axis=1)
    sun_flux = np.zeros((0, 3)) if sun_flux is None else np.asarray(sun_flux, dtype=np.float64).reshape(-1, 3)
    for s, col in enumerate(ext["columns"]):
        F = sun_flux[col["sun"]] if "sun" in col else np.asarray(col["flux"], dtype=np.float64)
        T = t[:, C * n2 + C * s:C * n2 + C * s + C]
        if edges is not None:
            T = T + np.asarray(edges, dtype=np.float64)[:, s:s + 1]
        out = out + T * F[None, :]
    out = np.maximum(out, 0.0)
    if ext.get("emission"):
        e = C * (n2 + len(ext["columns"]))
        out = out + t[:, e:e + 3]
    return out


def _polyval(c, x):
    return np.polynomial.polynomial.polyval(x, np.asarray(c, dtype=np.float64))


def _mean_transfer(t, ext, i):
    """The channel mean of SH transfer coefficient i (N,)."""
    n2, C = int(ext["order"]) ** 2, int(ext["channels"])
    return t[:, i] if C == 1 else t[:, [i, n2 + i, 2 * n2 + i]].mean(axis=1)


def _mean_column(t, ext, s):
    n2, C = int(ext["order"]) ** 2, int(ext["channels"])
    return t[:, C * n2 + C * s:C * n2 + C * s + C].mean(axis=1)


def _lobe_dir(n, R, t):
    d = n + t[:, None] * (R - n)
    return d / np.linalg.norm(d, axis=1, keepdims=True)


def _occlusion(occ, t, ext, n, R, mu):
    """The specular occlusion (N,): the visible fraction of one zonal lobe about d = normalize(n + t(mu) (R - n))."""
    o = int(occ["order"])
    d = _lobe_dir(n, R, _polyval(occ["t"], mu))
    Y = sh.basis(d, o)
    A = sh.cosine_convolution_weights(o)
    c = np.clip(np.sum(n * d, axis=1), -1.0, 1.0)
    P = np.polynomial.legendre.legvander(c, o - 1)
    num = den = 0.0
    for l in range(o):
        g = 1.0 if l == 0 else _polyval(occ.get("g", [])[l - 1], mu)
        band = sum(_mean_transfer(t, ext, l * (l + 1) + m) * Y[:, l * (l + 1) + m] for m in range(-l, l + 1))
        num = num + g * band
        den = den + g * A[l] / math.pi * (2 * l + 1) / (4 * math.pi) * P[:, l]
    return np.clip(num / np.maximum(den, 1e-4), 0.0, 1.0)


def _radiance(gl, L, n, R, mu):
    """P (N, 3): the lobes' sum_j sum_l g_l^j(mu) sum_m L_lm y_lm(d_j), g_0^j = 1 / J, clamped at 0."""
    o, J = int(gl["order"]), len(gl["lobes"])
    out = np.zeros((len(n), 3))
    for lobe in gl["lobes"]:
        Y = sh.basis(_lobe_dir(n, R, _polyval(lobe["t"], mu)), o)
        for l in range(o):
            g = 1.0 / J if l == 0 else _polyval(lobe.get("g", [])[l - 1], mu)
            sl = slice(l * l, (l + 1) ** 2)
            out += g[..., None] * (Y[:, sl] @ L[sl]) if l else g * (Y[:, sl] @ L[sl])
    return np.maximum(out, 0.0)


def _f0(layer, base):
    return base if layer["f0"] == "baseColor" else np.broadcast_to(np.asarray(layer["f0"], np.float64), base.shape)


def _fms(layer, f0):
    fss = f0 + (1.0 - f0) * layer["sAvg"]
    return fss * layer["Eavg"] / (1.0 - fss * (1.0 - layer["Eavg"]))


def _smith_lambda(mu, a2):
    return 0.5 * (np.sqrt(1.0 + a2 * (1.0 / np.maximum(mu, 1e-4) ** 2 - 1.0)) - 1.0)


def _sun_visibility(sun, T, ndots):
    """V (N,) of a split sun from its column's channel-mean transfer T: pi T / n.s, less the bounced share."""
    v = np.clip(math.pi * T / np.maximum(ndots, 1e-3), 0.0, 1.0)
    b = float(sun.get("bounced", 0.0))
    return np.clip((v - b) / (1.0 - b), 0.0, 1.0) if b > 0.0 else v


def _highlight(gl, sun, flux, vis, ndots, n, v, mu, base):
    """A split sun's GGX highlight (N, 3): flux V F D G2 / (4 mu) (1 + Fms M(mu)) where n.s > 0."""
    a2 = float(gl["roughness"]) ** 4
    s = np.asarray(sun["direction"], np.float64)
    h = v + s
    h = h / np.linalg.norm(h, axis=1, keepdims=True)
    ch = np.sum(n * h, axis=1)
    vh = np.clip(np.sum(v * h, axis=1), 0.0, 1.0)
    D = a2 / math.pi / (ch * ch * (a2 - 1.0) + 1.0) ** 2
    lam = _smith_lambda(mu, a2) + _smith_lambda(np.maximum(ndots, 0.0), a2)
    spec = D / ((lam + 1.0) * 4.0 * mu) * vis * (ndots > 0.0)
    F = 0.0
    for layer in gl["layers"]:
        f0 = _f0(layer, base)
        fres = f0 + (1.0 - f0) * _polyval(layer["fresnel"], vh)[:, None]
        F = F + layer["weight"] * fres * (1.0 + _fms(layer, f0) * _polyval(layer["M"], mu)[:, None])
    return F * spec[:, None] * np.asarray(flux, np.float64)[None, :]


def _gradient_fill(gl, t, ext, F, n, R, mu):
    """The sun gradients' part of the surroundings' light (N, 3) (docs/gltf.md, "Glossy"): per column s its values
    b (b1 tangential, b1 . n, then the tangent-plane quadratic Q_xx, Q_yy, Q_xy, Q_xz, Q_yz) after the columns'
    (and the emission's) values, flux_s (g1 (b1t . d) + b1n (g1 d . n - 2/3) + q R^T Q R) about the occlusion
    lobe's direction d; ``summed`` (relit vertices): the same of the suns' sum under their fluxes, in its color
    (``vertex_store.fill_values``)."""
    sg = gl["sunGradients"]
    per = int(sg.get("values", 4))
    d = _lobe_dir(n, R, _polyval(gl["occlusion"]["t"], mu))
    g1 = _polyval(sg["g1"], mu)
    dn = g1 * np.sum(d * n, axis=1) - 2.0 / 3.0
    if "q" in sg:
        q = _polyval(sg["q"], mu)
        x, y, z = R[:, 0], R[:, 1], R[:, 2]
        A = np.stack([x * x - z * z, y * y - z * z, 2 * x * y, 2 * x * z, 2 * y * z], axis=1)   # R^T Q R per Q_..
    k0 = int(ext["channels"]) * (int(ext["order"]) ** 2 + len(ext["columns"])) + (3 if ext.get("emission") else 0)
    S = int(sg["columns"])
    b = t[:, k0:k0 + per * S].reshape(len(t), S, per)
    colors = np.broadcast_to(F[None, :S, :], (len(t), S, 3))
    if sg.get("summed"):            # relit vertices: one gradient, the suns' sum, and its color
        fill = vertex_store.fill_values(b, F[:S]).astype(np.float64)
        b, colors = np.concatenate([fill[:, :8], fill[:, 11:12]], axis=1)[:, None, :per], fill[:, None, 8:11]
    along = g1[:, None] * np.einsum("nsk,nk->ns", b[..., :3], d) + b[..., 3] * dn[:, None]
    if "q" in sg:
        along = along + q[:, None] * np.einsum("nsk,nk->ns", b[..., 4:9], A)
    return np.einsum("nsc,ns->nc", colors, along)


def shade_glossy(t, ext, lighting, fluxes, normals, views, base, diffuse_lighting):
    """The documented glossy layer (docs/gltf.md, "Glossy") of a primitive with ``ext["glossy"]``: (weight (N,),
    specular (N, 3)); the color is ``albedo * diffuse_lighting * weight + specular`` (+ the own emission).

    ``t`` (N, >= K) flat vectors, ``lighting`` (k, 3) coefficients (rotated, as shaded), ``fluxes`` (columns, 3) the
    columns' fluxes, ``normals`` and ``views`` (N, 3) unit vectors in Blender's frame (the view towards the camera),
    ``base`` (N, 3) the base color, ``diffuse_lighting`` (N, 3) what :func:`shade` returns."""
    gl = ext["glossy"]
    t = np.asarray(t, dtype=np.float64)
    n, v, base = (np.asarray(a, dtype=np.float64).reshape(-1, 3) for a in (normals, views, base))
    L = np.asarray(lighting, dtype=np.float64).reshape(-1, 3)
    F = np.asarray(fluxes, dtype=np.float64).reshape(-1, 3)
    nv = np.sum(n * v, axis=1)
    mu = np.clip(np.maximum(nv, gl["muMin"]), 0.0, 1.0)
    R = 2.0 * nv[:, None] * n - v
    P = _radiance(gl, L, n, R, mu)
    highlights, direct = np.zeros_like(P), np.zeros_like(P)
    for sun in gl.get("suns", []):          # the exporter leaves empty lists out
        s = int(sun["column"])
        ndots = n @ np.asarray(sun["direction"], np.float64)
        vis = _sun_visibility(sun, _mean_column(t, ext, s), ndots)
        direct += F[s][None, :] * (np.maximum(ndots, 0.0) * vis / math.pi)[:, None]
        highlights += _highlight(gl, sun, F[s], vis, ndots, n, v, mu, base)
    if "occlusion" in gl:
        occ = _occlusion(gl["occlusion"], t, ext, n, R, mu)[:, None]
        around = np.maximum(np.asarray(diffuse_lighting, np.float64) - direct, 0.0) if gl.get("fillOccluded") else 0.0
        if "sunGradients" in gl:
            around = np.maximum(around + _gradient_fill(gl, t, ext, F, n, R, mu), 0.0)
        P = P * occ + around * (1.0 - occ)
    spec, weight = highlights, np.zeros(len(n))
    for layer in gl["layers"]:
        f0 = _f0(layer, base)
        S = (f0 * _polyval(layer["A"], mu)[:, None] + _polyval(layer["B"], mu)[:, None]) * \
            (1.0 + _fms(layer, f0) * _polyval(layer["M"], mu)[:, None])
        spec = spec + layer["weight"] * S * P
        if layer["f0"] != "baseColor":
            weight = weight + layer["weight"] * np.clip(1.0 - S.max(axis=1), 0.0, 1.0)
    return weight, spec


def tile_lookup(pixels, x, y, R, uv):
    """The doc's light-map lookup: ``pixels`` (H, W, 4) decoded values, rows from the bottom; tile texel (0, 0) at
    pixel (x, y); ``uv`` (N, 2) in Blender's convention. Bilinear between the four texel centres around the UV
    clamped to [0.5 / R, 1 - 0.5 / R]. Returns (N, 4)."""
    uv = np.clip(np.asarray(uv, dtype=np.float64), 0.5 / R, 1 - 0.5 / R)
    t = uv * R - 0.5
    i0 = np.floor(t).astype(int)
    f = t - i0
    px = np.asarray(pixels, dtype=np.float64)

    def P(di, dj):
        return px[y + i0[:, 1] + dj, x + i0[:, 0] + di]
    fx, fy = f[:, :1], f[:, 1:]
    return (P(0, 0) * (1 - fx) + P(1, 0) * fx) * (1 - fy) + (P(0, 1) * (1 - fx) + P(1, 1) * fx) * fy


def interpolate_keys(keys, frame):
    """(lighting (k, 3), sun flux (S, 3)) at ``frame`` from the root's daytime keys (the doc's rule: LINEAR between
    keys, CONSTANT holds, clamped outside; BEZIER read as LINEAR)."""
    keys = sorted(keys, key=lambda k: k["frame"])
    L = [np.reshape(k["lighting"], (-1, 3)) for k in keys]
    S = [np.reshape(k["sunFlux"], (-1, 3)) for k in keys]
    if frame <= keys[0]["frame"]:
        return L[0], S[0]
    for i in range(len(keys) - 1):
        f0, f1 = keys[i]["frame"], keys[i + 1]["frame"]
        if f0 <= frame < f1:
            if keys[i]["interpolation"] == "CONSTANT":
                return L[i], S[i]
            w = (frame - f0) / (f1 - f0)
            return L[i] + w * (L[i + 1] - L[i]), S[i] + w * (S[i + 1] - S[i])
    return L[-1], S[-1]


# ----------------------------------------------------------------------------------------------------------------
# EXT_lights_image_based

IRRADIANCE_BANDS = (math.pi, 2 * math.pi / 3, math.pi / 4)


def ibl_irradiance(lighting):
    """9 x [r, g, b]: the L2 irradiance E = integral L max(n.w, 0) of ``lighting`` (k, 3) (Blender frame, the
    add-on's Condon-Shortley basis) in glTF's frame and the basis without the phase (EXT_lights_image_based)."""
    L = np.asarray(lighting, dtype=np.float64).reshape(-1, 3)
    c = np.zeros((9, 3))
    c[:min(9, len(L))] = L[:9]
    c = sh.rotation(BLENDER_TO_GLTF, 3) @ c
    c = sh.convert_phase(c)
    bands = np.array([IRRADIANCE_BANDS[0]] + [IRRADIANCE_BANDS[1]] * 3 + [IRRADIANCE_BANDS[2]] * 5)
    return c * bands[:, None]


def cube_directions(size):
    """[(size * size, 3) glTF-frame directions of face f] for +X, -X, +Y, -Y, +Z, -Z (OpenGL cube-map orientation),
    each face's rows from the top of the image."""
    s = (np.arange(size) + 0.5) / size * 2 - 1
    a, b = np.meshgrid(s, s)                # a: across (sc), b: down (tc)
    one = np.ones_like(a)
    faces = [(one, -b, -a), (-one, -b, a), (a, one, b), (a, -one, -b), (a, -b, one), (-a, -b, -one)]
    out = []
    for x, y, z in faces:
        d = np.stack([x, y, z], axis=-1).reshape(-1, 3)
        out.append(d / np.linalg.norm(d, axis=1, keepdims=True))
    return out


def rgbd(rgb):
    """(h*w, 4) uint8 RGBD codes of linear ``rgb`` (Babylon's: D = clamp(floor(255 / max) / 255, ., 1), rgb =
    gamma(c D) with gamma 1/2.2, alpha D; decoded linear(rgb) / D)."""
    c = np.maximum(np.asarray(rgb, dtype=np.float64), 0.0)
    m = np.maximum(c.max(axis=1), 1e-6)
    D = np.clip(np.floor(np.maximum(255.0 / m, 1.0)) / 255.0, 1 / 255, 1.0)
    g = np.clip(c * D[:, None], 0, 1) ** (1 / 2.2)
    return np.rint(np.concatenate([g, D[:, None]], axis=1) * 255).astype(np.uint8)


def ibl_faces(lighting, size=IBL_FACE_SIZE):
    """Six PNGs (bytes) of the radiance of ``lighting`` (Blender frame) on a cube in glTF's frame, RGBD coded."""
    L = np.asarray(lighting, dtype=np.float64).reshape(-1, 3)
    out = []
    for d in cube_directions(size):
        rad = np.maximum(sh.evaluate(L, (BLENDER_TO_GLTF.T @ d.T).T), 0.0)
        codes = rgbd(rad).reshape(size, size, 4)[::-1]           # rows from the top -> row 0 at the bottom
        out.append(png_bytes(codes))
    return out

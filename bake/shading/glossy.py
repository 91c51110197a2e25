# SPDX-License-Identifier: GPL-3.0-or-later
"""Glossy PRT shading: the Principled BSDF's specular lobe from the shared SH lighting, in the node tree.

Per pixel (v = Geometry Incoming, n = Geometry Normal, R = 2 (n.v) n - v, mu = n.v):

    color = metallic * S_metal P(R) occ
          + (1 - metallic) * (S_diel P(R) occ + (1 - max_rgb S_diel) * albedo * diffuse lighting)
          + per split sun: flux * pi * sun transfer * GGX f(v, s) (energy preserving)

(the diffuse term in the material's own Emission, the specular ones in a second Emission beside it: Cycles' SVM
stack, :func:`_two_emissions`), from a vertex bake's attributes or a light map's group outputs.

- P = sum_j sum_l g_l^j(mu) sum_m L_lm y_lm(d_j): the SH lighting ("PRT Lighting", shared, so rotation, a new HDRI
  and daytime keys relight the glossy part too) seen through one or two zonal lobes about d_j = normalize(n + t_j(mu)
  (R - n)) whose directions and band factors are fitted per view cosine to the oblique GGX lobe (``ggx.MultiLobe``;
  ``LOBE_BUDGET`` picks the count); the SH basis is evaluated in nodes once per lobe ("PRT SH Basis o<n>", shared).
- S(mu) = (f0 A(mu) + B(mu)) (1 + Fms M(mu)): the split-sum environment BRDF with Cycles' multiscatter energy
  preservation, A, B, M as degree-6 polynomials in mu (metals: Schlick with f0 = Base Color; dielectrics: the exact
  Fresnel of the IOR after Specular IOR Level, times Specular Tint). The diffuse part under the dielectric is
  attenuated by the layer's albedo as in Cycles.
- occ: specular occlusion from the baked shadowed transfer T: the lobe-weighted visible fraction about the lobe's
  mean direction (one zonal lobe, ``ggx.view_lobe``),
  sum_l g_l sum_m T_lm y_lm(d) / sum_l g_l (A_l / pi) (2l+1)/(4 pi) P_l(n.d), clamped to [0, 1]: exactly 1 where
  nothing is occluded (the bake's control variate makes T the analytic cosine there).
- Sharp lobes (``needs_image``: the HDRI's order-8 truncation error of P above ``ENV_BAR``) read P(R) from the HDRI
  prefiltered at their roughness instead (``bake.lighting.envmap``: one shared image group per roughness, 1 texture), with
  the same split-sum BRDF and specular occlusion; split suns are then not added (the image holds them).
  Converting new lighting from another HDRI refills those images in place (``refresh_images``); daytime keys do not.
- The specular occlusion reads at most order ``OCCLUSION_MAX_ORDER`` of the transfer (Cycles' SVM stack).
- The SH order of P is the lowest (up to ``LOBE_MAX_ORDER`` and the stored lighting order) whose predicted truncation error
  of P is under ``ORDER_BUDGET``; roughness below what that order holds (``sharpest_roughness``) is shaded as the nearest
  roughness it holds, with a message. Anisotropy, coat, sheen, transmission and subsurface are not modelled: each
  is reported and left out (nearest supported case).
"""

import functools
import math

import bpy
import numpy as np

from ... import sh
from ...sh import ggx
from ..lighting import envmap, lighting, nodes
from ..store import vertex_store
from . import treebuild

LOBE_MAX_ORDER = 10       # highest SH order evaluated in nodes, where the lighting holds it (100 coefficients)
ADVISED_ORDER = 8         # the lighting order messages advise (64 coefficients: ~470 nodes in the shared groups)
ORDER_BUDGET = 0.01       # relative RMS truncation error of P(R) that picks the order
SHARP_TAIL = 0.5          # lobes losing more than this (flat lighting spectrum) to truncation are widened
TAIL_NOTE = 0.05          # lighting with fewer than ADVISED_ORDER bands: say so when the lobe loses more than this
MU_MIN = 0.05             # view cosines below this use the value at MU_MIN (the fits cover [MU_MIN, 1])
POLY_DEGREE = 6
OCCLUSION_MAX_ORDER = 5   # specular occlusion reads at most this order of the shadowed transfer
RELIT_OCCLUSION_ORDER = 2  # ... and in the relit layout (shading.RELIT): 1 attribute scalar, 3 RGB
TEXEL_OCCLUSION_ORDER = 3  # ... and from a light map (its group's outputs): see texel_occlusion_order
ENV_BAR = 0.05            # SH truncation error of P(R) above which a sharp lobe reads a prefiltered image
ENV_MIN_ROUGHNESS = 0.1   # the prefiltered images resolve lobes down to this roughness; sharper is shaded as it
LOBE_BUDGET = 0.01        # weighted error of the zonal-lobe sum (ggx.MultiLobe.mean_error) that picks the count
FILL_OCCLUDED = True      # interreflected bakes: the occluded part of the lobe reflects the point's lighting
MAX_LOBES = 2             # zonal lobes per SH material (each evaluates the shared basis once more)
KEY = "prt_glossy"
VERSION = 1


class Plan:
    """What the glossy part of one material is: inputs read from its Principled BSDF and the chosen representation."""

    def __init__(self, bsdf, order, roughness, notes, env=None, lobes=1):
        self.bsdf = bsdf
        self.order = order
        self.roughness = roughness
        self.notes = notes
        self.env = env            # an envmap.Environment: P(R) from its prefiltered image instead of SH
        self.lobes = lobes        # zonal lobes summed for the SH path (ggx.MultiLobe)
        inp = bsdf.inputs
        self.metallic = float(np.clip(_value(inp, "Metallic", 0.0), 0.0, 1.0))
        self.ior = max(float(_value(inp, "IOR", 1.5)), 1.0 + 1e-4)
        self.level = max(float(_value(inp, "Specular IOR Level", 0.5)), 0.0)
        self.tint = np.array(_value(inp, "Specular Tint", (1.0, 1.0, 1.0, 1.0))[:3], dtype=np.float64)

    @property
    def key(self):
        lobes = "" if self.env is not None else f"x{self.lobes}"
        return f":g{self.order}{lobes}r{self.roughness:.3f}" + ("e" if self.env is not None else "")


def _value(inputs, name, default):
    sock = inputs.get(name)
    if sock is None:
        return default
    v = sock.default_value
    return tuple(v) if hasattr(v, "__len__") else v


def has_specular(bsdf):
    """True when a Principled BSDF reflects specularly (metallic, or a dielectric layer with nonzero F0)."""
    if bsdf is None or bsdf.bl_idname != 'ShaderNodeBsdfPrincipled':
        return False
    return _value(bsdf.inputs, "Metallic", 0.0) > 0.0 or _value(bsdf.inputs, "Specular IOR Level", 0.5) > 0.0


def _unsupported_notes(name, bsdf):
    inp = bsdf.inputs
    notes = []
    for label, sock in (("Anisotropic", "Anisotropic"), ("Coat", "Coat Weight"), ("Sheen", "Sheen Weight"),
                        ("Transmission", "Transmission Weight"), ("Subsurface", "Subsurface Weight")):
        s = inp.get(sock)
        if s is not None and (s.is_linked or float(s.default_value) > 0.0):
            notes.append(f"'{name}': {label} is not modelled by PRT glossy shading: shaded without it "
                         f"(isotropic, uncoated, opaque)")
    for sock in ("Metallic", "Roughness", "IOR", "Specular IOR Level", "Specular Tint"):
        s = inp.get(sock)
        if s is not None and s.is_linked:
            notes.append(f"'{name}': a node feeds {sock}; PRT glossy shading uses its value "
                         f"{_fmt(s.default_value)} everywhere")
    return notes


def _fmt(v):
    return ", ".join(f"{x:.3g}" for x in v) if hasattr(v, "__len__") else f"{v:.3g}"


def plan(name, bsdf, coeffs, env=None, suns=0):
    """The glossy plan for a material whose surface BSDF is ``bsdf`` under the lighting ``coeffs`` ((n*n, 3) or None).

    ``env`` (an ``envmap.Environment`` of the world's HDRI, or None): a lobe whose SH (order ``ADVISED_ORDER``, or
    the lighting's up to ``LOBE_MAX_ORDER`` where it holds more) loses more than ``ENV_BAR`` of its prefiltered radiance
    (predicted from the HDRI's order-24 projection) reads the HDRI prefiltered at its roughness instead; with split
    ``suns`` (a count; their exact highlights carry the sharp part) only lobes sharper than that order holds do.
    Returns (Plan or None, notes): None when there is no specular lobe."""
    if bsdf is not None and bsdf.bl_idname == 'ShaderNodeBsdfDiffuse':
        return None, []                    # diffuse is exactly what the PRT transfer shades
    if bsdf is None or bsdf.bl_idname != 'ShaderNodeBsdfPrincipled':
        kind = "no surface shader" if bsdf is None else f"a {bsdf.bl_label} node"
        return None, [f"'{name}' has {kind}, not a Principled BSDF: shaded diffuse only (no glossy part)"]
    if not has_specular(bsdf):
        return None, []
    notes = _unsupported_notes(name, bsdf)
    n_light = 0 if coeffs is None else int(round(math.sqrt(coeffs.shape[0])))
    order = ADVISED_ORDER if coeffs is None else max(1, min(LOBE_MAX_ORDER, n_light))
    r_in = float(np.clip(_value(bsdf.inputs, "Roughness", 0.5), 0.0, 1.0))
    if env is not None and needs_image(env, r_in, bool(suns), max(order, ADVISED_ORDER)):
        return _image_plan(name, bsdf, order, r_in, notes, env)
    r = sharpest_roughness(order)
    if r_in >= r:
        r = r_in
    else:
        notes.append(f"'{name}': Roughness {r_in:.2f} is sharper than order-{order} SH lighting holds: shaded as "
                     f"roughness {r:.2f}" + (f" (convert the world at order {ADVISED_ORDER} for down to "
                                            f"{sharpest_roughness(ADVISED_ORDER):.2f})"
                                            if order < ADVISED_ORDER else ""))
    if coeffs is not None:
        err = ggx.truncation_error(coeffs, r, range(1, order + 1))
        held = np.nonzero(err <= ORDER_BUDGET)[0]
        order = 1 + int(held[0]) if len(held) else order          # fewer bands may hold this lobe already
        missing = _lobe_tail(r, n_light)
        if n_light < ADVISED_ORDER and missing > TAIL_NOTE:
            notes.append(f"'{name}': the lighting has only {n_light} SH bands, too few for roughness {r:.2f} "
                         f"(up to {100 * missing:.0f}% of its reflection detail is lost): convert the world at "
                         f"order {ADVISED_ORDER}")
    r = round(r, 3)
    return Plan(bsdf, order, r, notes, lobes=ggx.lobe_count(r, order, LOBE_BUDGET, MAX_LOBES)), notes


def environment(scene):
    """The world's HDRI as an ``envmap.Environment`` when the scene's SH lighting was converted from it, else None."""
    env = envmap.environment(scene)
    return env if env is not None and env.name == lighting.lighting_source(scene) else None


def refresh_images(scene):
    """After new lighting: refill the prefiltered images the glossy materials read from the world's HDRI, in place.
    Returns a sentence for the operator's report ("" when no material reads one)."""
    found = envmap.groups()
    if not found:
        return ""
    n = f"{len(found)} prefiltered environment image{'s' if len(found) > 1 else ''}"
    env = environment(scene)
    if env is None:
        return (f"{n} of glossy materials still hold the previous HDRI (the new lighting is not an HDRI image): "
                f"run Set Up Shading again for those materials")
    for g in found:
        envmap.ensure_group(env, float(g[envmap.ROUGHNESS_KEY]), scene)
    return f"Refilled {n} of glossy materials from '{env.name}'"


def daytime_note():
    """What daytime keys leave out of glossy materials ("" when none reads a prefiltered image)."""
    n = len(envmap.groups())
    return "" if not n else (f"{n} prefiltered environment image{'s' if n > 1 else ''} of glossy materials hold one "
                             f"HDRI and do not follow the daytime keys (glossy materials shaded from SH do)")


def needs_image(env, roughness, split_suns=False, order=ADVISED_ORDER):
    """True when order-``order`` SH of ``env`` loses more than ``ENV_BAR`` of the lobe's prefiltered radiance
    (with split suns: when the lobe is sharper than order ``order`` holds at all)."""
    if split_suns:
        return roughness < sharpest_roughness(order)
    r = max(roughness, ENV_MIN_ROUGHNESS)
    return float(ggx.truncation_error(env.coeffs(), r, [order])[0]) > ENV_BAR


def _image_plan(name, bsdf, order, r_in, notes, env):
    r = max(r_in, ENV_MIN_ROUGHNESS)
    if r_in < r:
        notes.append(f"'{name}': Roughness {r_in:.2f} is sharper than the prefiltered environment resolves: "
                     f"shaded as roughness {r:.2f}")
    envmap.ensure_group(env, round(r, 3), bpy.context.scene)     # refreshed even where the material is reused
    return Plan(bsdf, order, round(r, 3), notes, env), notes


@functools.lru_cache(maxsize=None)
def sharpest_roughness(order):
    """The lowest roughness (0.01 steps) whose lobe keeps at least half its detail in ``order`` bands (flat
    lighting spectrum): sharper lobes are shaded as this one."""
    for r in np.round(np.arange(ggx.MIN_ROUGHNESS, 1.0001, 0.01), 2):
        if _lobe_tail(float(r), order) <= SHARP_TAIL:
            return float(r)
    return 1.0


def _lobe_tail(roughness, order):
    """Relative RMS of the lobe's bands >= order under flat (white-noise) lighting: what fewer bands lose."""
    g = ggx.lobe_band_factors(roughness, 16)
    w = g * g * (2 * np.arange(16) + 1)
    return float(np.sqrt(w[order:].sum() / w.sum()))


# ---------------------------------------------------------------------------------------------------------------
# Node helpers

def _link_or_set(links, sock, v):
    if isinstance(v, bpy.types.NodeSocket):
        links.new(v, sock)
    else:
        sock.default_value = v


def _math(tree, op, *args, clamp=False, loc=(0, 0), parent=None):
    n = treebuild.node(tree, 'ShaderNodeMath', loc, op, parent)
    if clamp:
        n.use_clamp = True
    for i, a in enumerate(args):
        _link_or_set(tree.links, n.inputs[i], a)
    return n.outputs[0]


def _vmath(tree, op, *args, loc=(0, 0), parent=None):
    n = treebuild.node(tree, 'ShaderNodeVectorMath', loc, op, parent)
    slots = [3] if op == 'SCALE' else []
    for i, a in enumerate(args):
        idx = slots[0] if (op == 'SCALE' and i == 1) else i
        if isinstance(a, (int, float)) and not isinstance(a, bool) and idx != 3:
            a = (float(a),) * 3
        elif isinstance(a, np.ndarray):
            a = tuple(float(x) for x in a)
        _link_or_set(tree.links, n.inputs[idx], a)
    return n.outputs["Value"] if op in {'DOT_PRODUCT', 'LENGTH', 'DISTANCE'} else n.outputs["Vector"]


def _poly(tree, x, coeffs, loc=(0, 0), parent=None):
    """Horner: sum_k coeffs[k] x^k as Math nodes (MULTIPLY_ADD: acc * x + c_k)."""
    c = [float(v) for v in coeffs]
    acc = c[-1]
    for k, ck in enumerate(reversed(c[:-1])):
        acc = _math(tree, 'MULTIPLY_ADD', x, acc, ck, loc=(loc[0] + 40 * k, loc[1]), parent=parent)
    return acc


def _group(name, inputs, outputs):
    g = bpy.data.node_groups.new(name, 'ShaderNodeTree')
    for n, t in inputs:
        g.interface.new_socket(n, in_out='INPUT', socket_type=t)
    for n, t in outputs:
        g.interface.new_socket(n, in_out='OUTPUT', socket_type=t)
    g[KEY] = VERSION
    return g, g.nodes.new('NodeGroupInput'), g.nodes.new('NodeGroupOutput')


def _shared_group(name, inputs, outputs):
    """(the current shared group ``name``, None, None), or (a new one, its input node, its output node)."""
    g = nodes.current_group(name, KEY, VERSION)
    return (g, None, None) if g is not None else _group(name, inputs, outputs)


# ---------------------------------------------------------------------------------------------------------------
# Shared groups

_MATH_OPS = {"mul": 'MULTIPLY', "scale": 'MULTIPLY', "sub": 'SUBTRACT', "add": 'ADD', "madd": 'MULTIPLY_ADD'}


def _basis_node(g, order, direction):
    """An instance of the shared basis group in ``g``, evaluated at the ``direction`` socket."""
    basis = g.nodes.new('ShaderNodeGroup')
    basis.node_tree = ensure_basis_group(order)
    basis.location = (-300, 0)
    g.links.new(direction, basis.inputs["Direction"])
    return basis


def basis_group_name(order):
    return f"PRT SH Basis o{order}"


def ensure_basis_group(order):
    """Shared group: Direction -> Y<i>, the real SH basis (CS phase) of order ``order`` (``ggx.basis_program``)."""
    name = basis_group_name(order)
    g, gin, gout = _shared_group(name, [("Direction", 'NodeSocketVector')],
                          [(f"Y{i}", 'NodeSocketFloat') for i in range(order * order)])
    if gin is None:
        return g
    sep = g.nodes.new('ShaderNodeSeparateXYZ')
    sep.location = (-400, 0)
    g.links.new(gin.outputs["Direction"], sep.inputs[0])
    ops, out = ggx.basis_program(order)
    vals = []
    for k, t in enumerate(ops):
        loc = (150 * (k // 40), -35 * (k % 40))
        kind = t[0]
        if kind == "in":
            vals.append(sep.outputs["XYZ".index(t[1].upper())])
        elif kind == "const":
            v = g.nodes.new('ShaderNodeValue')
            v.outputs[0].default_value = t[1]
            v.location, v.hide = loc, True
            vals.append(v.outputs[0])
        else:       # value numbers are ints, constants floats
            vals.append(_math(g, _MATH_OPS[kind], *[vals[a] if isinstance(a, int) else a for a in t[1:]], loc=loc))
    gout.location = (150 * (len(ops) // 40 + 1), 0)
    for i, k in enumerate(out):
        g.links.new(vals[k], gout.inputs[f"Y{i}"])
    treebuild.place(g)
    return g


def radiance_group_name(order):
    return f"PRT Glossy o{order}"


def ensure_radiance_group(order):
    """Shared group: Reflection, g1..g<n-1> -> Radiance = sum_l g_l sum_m L_lm y_lm(R) from "PRT Lighting"."""
    name = radiance_group_name(order)
    g, gin, gout = _shared_group(name, [("Reflection", 'NodeSocketVector')] +
                          [(f"g{l}", 'NodeSocketFloat') for l in range(1, order)],
                          [("Radiance", 'NodeSocketVector')])
    if gin is None:
        return g
    basis = _basis_node(g, order, gin.outputs["Reflection"])
    light = g.nodes.new('ShaderNodeGroup')
    light.node_tree = nodes.ensure_lighting_group(order * order)
    light.label = "SH Lighting (shared)"
    light.location = (-300, -400)
    total = None
    for l in range(order):
        acc = None
        for m in range(-l, l + 1):
            i = l * (l + 1) + m
            term = _vmath(g, 'SCALE', light.outputs[f"L{i}"], basis.outputs[f"Y{i}"], loc=(0, -30 * i))
            acc = term if acc is None else _vmath(g, 'ADD', acc, term, loc=(150, -30 * i))
        if l:
            acc = _vmath(g, 'SCALE', acc, gin.outputs[f"g{l}"], loc=(300, -30 * l * l))
        total = acc if total is None else _vmath(g, 'ADD', total, acc, loc=(450, -30 * l * l))
    gout.location = (650, 0)
    g.links.new(total, gout.inputs["Radiance"])
    treebuild.place(g)
    return g


def occlusion_order(order_t, cap=OCCLUSION_MAX_ORDER):
    """SH order of the specular occlusion for a transfer of order ``order_t`` (capped: visibility is smooth, and the
    uncapped order-9 RGB occlusion overflowed Cycles' SVM stack; the relit layout caps it lower, at
    ``RELIT_OCCLUSION_ORDER``, to stay in Eevee's attributes)."""
    return min(int(order_t), int(cap))


def texel_occlusion_order(order_t, channels, suns):
    """The specular occlusion's order read from a light map of this layout: ``TEXEL_OCCLUSION_ORDER``, and 1 for an
    order-8 RGB map with 4 or more suns. Measured on Blender 4.2.23 (the tighter of the two) beside an order-8 glossy
    lobe: order 5 ran out of Cycles' SVM stack with 3 suns, order 3 fits up to 3 suns at order 8 and with 4 at order
    7, and order 8 with 4 suns fits only order 1."""
    if int(order_t) >= 8 and int(channels) == 3 and int(suns) >= 4:
        return 1
    return occlusion_order(order_t, TEXEL_OCCLUSION_ORDER)


def occlusion_group_name(order, channels, order_t=None, inputs=False):
    if inputs:
        return f"PRT Specular Occlusion o{order} inputs"
    stride = "" if order_t in (None, order) else f" of o{order_t}"
    return f"PRT Specular Occlusion o{order}{stride} {'rgb' if channels == 3 else 'scalar'}"


def _legendre(tree, t, order, loc):
    """[P_0(t) .. P_{order-1}(t)] as sockets (P_0 = 1.0 as a number)."""
    p = [1.0, t]
    for l in range(2, order):
        a = _math(tree, 'MULTIPLY', t, p[-1], loc=(loc[0], loc[1] - 30 * l))
        b = _math(tree, 'MULTIPLY', p[-2], -(l - 1) / l, loc=(loc[0] + 150, loc[1] - 30 * l)) \
            if isinstance(p[-2], bpy.types.NodeSocket) else -(l - 1) / l * p[-2]
        p.append(_math(tree, 'MULTIPLY_ADD', a, (2 * l - 1) / l, b, loc=(loc[0] + 300, loc[1] - 30 * l)))
    return p[:order]


def ensure_occlusion_group(order, channels, order_t=None, inputs=False):
    """Shared group per occlusion order, transfer order ``order_t`` (default ``order``; the RGB channels are
    stored order_t**2 apart) and channels: Reflection, Normal, g1.. -> Occlusion (see the module docstring). The
    transfer is read from the ``prt_t<j>`` attributes, or with ``inputs`` from inputs T0.. (the channel means of
    the first ``order``**2 values: a light map's, :func:`value_output`)."""
    order_t = order if order_t is None else int(order_t)
    name = occlusion_group_name(order, channels, order_t, inputs)
    extra = [(value_output(i), 'NodeSocketFloat') for i in range(order * order)] if inputs else []
    g, gin, gout = _shared_group(name, [("Reflection", 'NodeSocketVector'), ("Normal", 'NodeSocketVector')] +
                                 [(f"g{l}", 'NodeSocketFloat') for l in range(1, order)] + extra,
                                 [("Occlusion", 'NodeSocketFloat')])
    if gin is None:
        return g
    if inputs:
        channels, order_t = 1, order
    n2 = order_t * order_t
    basis = _basis_node(g, order, gin.outputs["Reflection"])
    flat = [gin.outputs[value_output(i)] for i in range(n2)] if inputs else \
        _transfer_values(g, channels * n2, loc=(-700, 0))
    A = sh.cosine_convolution_weights(order)
    t = _vmath(g, 'DOT_PRODUCT', gin.outputs["Normal"], gin.outputs["Reflection"], loc=(-300, -600))
    P = _legendre(g, t, order, loc=(0, -600))
    num = den = None
    for l in range(order):
        acc = None
        for m in range(-l, l + 1):
            i = l * (l + 1) + m
            T = flat[i] if channels == 1 else _math(g, 'MULTIPLY', _math(
                g, 'ADD', _math(g, 'ADD', flat[i], flat[n2 + i]), flat[2 * n2 + i]), 1.0 / 3.0)
            acc = _math(g, 'MULTIPLY', T, basis.outputs[f"Y{i}"], loc=(0, -30 * i)) if acc is None else \
                _math(g, 'MULTIPLY_ADD', T, basis.outputs[f"Y{i}"], acc, loc=(0, -30 * i))
        c = float(_band_weight(A, l))
        d = _math(g, 'MULTIPLY', P[l], c, loc=(450, -600 - 30 * l)) if l else c * P[0]
        if l:
            acc = _math(g, 'MULTIPLY', acc, gin.outputs[f"g{l}"], loc=(150, -30 * l * l))
            d = _math(g, 'MULTIPLY', d, gin.outputs[f"g{l}"], loc=(600, -600 - 30 * l))
        num = acc if num is None else _math(g, 'ADD', num, acc, loc=(300, -30 * l * l))
        den = d if den is None else _math(g, 'ADD', den, d, loc=(750, -600 - 30 * l))
    den = _math(g, 'MAXIMUM', den, 1e-4, loc=(900, -600)) if isinstance(den, bpy.types.NodeSocket) else max(den, 1e-4)
    occ = _math(g, 'DIVIDE', num, den, clamp=True, loc=(1050, 0))
    gout.location = (1200, 0)
    g.links.new(occ, gout.inputs["Occlusion"])
    treebuild.place(g)
    return g


def _band_weight(A, l):
    """(A_l / pi) (2l+1) / (4 pi): sum_m of the cosine transfer's band l times y_lm(R) is this times P_l(n.R)."""
    return A[l] / math.pi * (2 * l + 1) / (4 * math.pi)


def value_output(i):
    """A light map's transfer group output (``shading.build_transfer_group`` with ``glossy``): the channel mean of
    flat transfer value i. Vertex bakes' values are read from their attributes instead."""
    return f"T{i}"


def gradient_output(s):
    """A light map's transfer group output: split sun s's gradient (``bake.transfer.sungrad``), a vector."""
    return f"Sun{s} Gradient"


def sun_output(s):
    """A light map's transfer group output: split sun s's transfer, channel mean, its edge correction included."""
    return f"Sun{s} Transfer"


def _transfer_values(tree, count, loc):
    """Sockets of the flat transfer values 0..count-1 read from the prt_t<j> attributes."""
    flat = []
    for j in range((count + 3) // 4):
        a = tree.nodes.new('ShaderNodeAttribute')
        a.attribute_type = 'GEOMETRY'
        a.attribute_name = f"{vertex_store.PREFIX}{j}"
        a.location = (loc[0], loc[1] - 200 * j)
        sep = tree.nodes.new('ShaderNodeSeparateXYZ')
        sep.location = (loc[0] + 200, loc[1] - 200 * j)
        tree.links.new(a.outputs["Vector"], sep.inputs[0])
        flat.extend([sep.outputs[0], sep.outputs[1], sep.outputs[2], a.outputs["Alpha"]])
    return flat[:count]


# ---------------------------------------------------------------------------------------------------------------
# The material part

FRAME_NAME = "PRT Glossy"
GLOSSY_EMISSION = "PRT Glossy Emission"


def build(tree, plan_, transfer_node, emission, base_color, meta, occlusion_max=OCCLUSION_MAX_ORDER, relit=False):
    """Add the glossy part to a PRT material: the full Principled shading (see the module docstring) as two
    Emission closures, the diffuse under the layers in ``emission`` and the specular layers beside it
    (:func:`_two_emissions`).

    ``transfer_node`` is the material's "PRT Transfer" group node (its Color output is albedo * diffuse lighting; a
    light map's group also outputs its transfer's first bands and each sun's transfer: :func:`value_output`,
    :func:`sun_output`), ``base_color`` a socket or an RGBA default, ``meta`` the bake metadata (order, channels,
    mode); ``relit``: the relit layout (its suns' gradients from the CPU's attributes, :func:`_relit_gradient_fill`)."""
    frame = tree.nodes.new('NodeFrame')
    frame.name = FRAME_NAME
    frame.label = (f"PRT glossy: prefiltered environment image" if plan_.env is not None else
                   f"PRT glossy: order-{plan_.order} SH, {_lobes_text(plan_.lobes)}") + \
        f", roughness {plan_.roughness:.2f}"
    x0, y0 = transfer_node.location.x, transfer_node.location.y - 300

    def at(dx, dy):
        return (x0 + dx, y0 + dy)

    geo = tree.nodes.new('ShaderNodeNewGeometry')
    geo.parent, geo.location = frame, at(-600, 0)
    N, V = geo.outputs["Normal"], geo.outputs["Incoming"]
    R = _vmath(tree, 'SCALE', _vmath(tree, 'REFLECT', V, N, loc=at(-400, 0), parent=frame), -1.0,
               loc=at(-250, 0), parent=frame)
    mu = _math(tree, 'MAXIMUM', _vmath(tree, 'DOT_PRODUCT', N, V, loc=at(-400, -40), parent=frame), MU_MIN,
               clamp=True, loc=at(-250, -40), parent=frame)
    order_t, channels = int(meta["order"]), int(meta["channels"])
    if plan_.env is not None:      # the prefiltered image, looked up at R (the split sum's lobe about R)
        rad = tree.nodes.new('ShaderNodeGroup')
        rad.name, rad.parent, rad.location = "PRT Glossy Radiance", frame, at(-100, 0)
        rad.node_tree = envmap.ensure_group(plan_.env, plan_.roughness, bpy.context.scene)
        tree.links.new(R, rad.inputs["Direction"])
        P = rad.outputs["Radiance"]
    else:
        P = _sh_radiance(tree, plan_, N, R, mu, at, frame)
    P = _vmath(tree, 'MAXIMUM', P, 0.0, loc=at(100, 0), parent=frame)
    texels = transfer_node.outputs.get(value_output(0)) is not None      # a light map's group (shading)
    source = transfer_node if texels else None
    fill = FILL_OCCLUDED and meta.get("mode") == 'INTERREFLECTED'
    suns = np.asarray(meta.get("sun_directions", []), dtype=np.float64).reshape(-1, 3)[:int(meta.get("suns", 0))]
    first = len(lighting.raw_suns(bpy.context.scene)) if plan_.env is not None else 0
    bounced = meta.get("sun_bounced") if texels else None           # a light map's material is its own
    highlights, direct = [], None
    for s, direction in enumerate(suns):
        if s < first and not fill:
            continue               # the world's split suns are in the HDRI's prefiltered image; Sun lamps are not
        k = channels * order_t * order_t + channels * s
        value = transfer_node.outputs[sun_output(s)] if texels else \
            _flat_value(tree, k, channels, at(-600, -900 - 200 * s), frame)
        vis, mu_l = _sun_visibility(tree, N, direction, s, value, at, frame,
                                    float(bounced[s]) if bounced is not None and s < len(bounced) else 0.0)
        if fill:
            d = _sun_direct(tree, vis, mu_l, s, at, frame)
            direct = d if direct is None else _vmath(tree, 'ADD', direct, d, loc=at(150, -900 - 200 * s),
                                                     parent=frame)
        if s >= first:
            highlights.append(_sun_highlight(tree, plan_, (N, V, mu), direction, s, vis, mu_l, base_color, at,
                                             frame))
    if meta.get("mode") != 'UNSHADOWED':
        occ, d, polys = _occlusion(tree, plan_, order_t, channels, N, R, mu, at, frame, occlusion_max, source)
        if fill:
            around = transfer_node.outputs["Lighting"]
            if direct is not None:
                around = _vmath(tree, 'MAXIMUM', _vmath(tree, 'SUBTRACT', around, direct, loc=at(150, -60),
                                                        parent=frame), 0.0, loc=at(200, -60), parent=frame)
            grad = _gradient_fill(tree, transfer_node, N, d, R, mu, polys, at, frame)
            if grad is None and relit and len(suns):
                grad = _relit_gradient_fill(tree, N, d, R, mu, polys, at, frame)
            if grad is not None:
                around = _vmath(tree, 'MAXIMUM', _vmath(tree, 'ADD', around, grad, loc=at(150, -100),
                                                        parent=frame), 0.0, loc=at(200, -100), parent=frame)
            P = _fill_occluded(tree, P, occ, around, at, frame)
        else:
            P = _vmath(tree, 'SCALE', P, occ, loc=at(250, 0), parent=frame)
    color, weight = _layers(tree, plan_, mu, P, base_color, at, frame)
    for i, hl in enumerate(highlights):
        color = _vmath(tree, 'ADD', color, hl, loc=at(2300, -900 - 200 * i), parent=frame)
    _two_emissions(tree, emission, transfer_node.outputs["Color"], weight, color, at, frame)
    return frame


def _two_emissions(tree, emission, diffuse, weight, specular, at, frame):
    """``emission`` shades the diffuse under the specular layers (``diffuse`` x ``weight``), a second Emission the
    specular layers, summed by an Add Shader where ``emission`` fed the output. Two closures, not one color: Cycles
    compiles each closure's nodes apart (the nodes both read first), so the transfer's dot product and the glossy
    lobes do not hold Cycles' SVM stack (255 floats) at once; in one Emission color an order-8 RGB light map with
    any glossy part ran out of it (measured)."""
    tree.links.new(_vmath(tree, 'SCALE', diffuse, weight, loc=at(2300, -300), parent=frame), emission.inputs["Color"])
    em = tree.nodes.new('ShaderNodeEmission')
    em.name, em.label, em.parent, em.location = GLOSSY_EMISSION, "PRT glossy layers", frame, at(2500, -500)
    em.inputs["Strength"].default_value = 1.0
    tree.links.new(specular, em.inputs["Color"])
    add = tree.nodes.new('ShaderNodeAddShader')
    add.name, add.parent, add.location = "PRT Glossy Add", frame, at(2700, -300)
    for link in list(emission.outputs["Emission"].links):
        tree.links.new(add.outputs["Shader"], link.to_socket)
    tree.links.new(emission.outputs["Emission"], add.inputs[0])
    tree.links.new(em.outputs["Emission"], add.inputs[1])


def _direction(tree, N, R, t, loc, frame):
    """normalize(n + t (R - n)) with t a socket."""
    x, y = loc
    return _vmath(tree, 'NORMALIZE', _vmath(tree, 'MULTIPLY_ADD', _vmath(tree, 'SUBTRACT', R, N, loc=(x, y),
                                                                         parent=frame), t, N, loc=(x + 100, y),
                                           parent=frame), loc=(x + 200, y), parent=frame)


def _sh_radiance(tree, plan_, N, R, mu, at, frame):
    """P = sum_j sum_l g_l^j(mu) sum_m L_lm y_lm(d_j): ``plan_.lobes`` instances of the shared radiance group, each at
    its direction d_j = normalize(n + t_j(mu) (R - n)) (``ggx.MultiLobe``; g_0^j = 1/J, so each instance gets
    J g_l^j and its output is scaled by 1/J)."""
    ml = ggx.multi_lobe(plan_.roughness, plan_.order, plan_.lobes)
    J = ml.count
    P = None
    for j in range(J):
        y = 200 + 400 * j
        d = _direction(tree, N, R, _poly(tree, mu, ml.t_poly[j], loc=at(-400, y), parent=frame), at(-250, y), frame)
        rad = tree.nodes.new('ShaderNodeGroup')
        rad.name = "PRT Glossy Radiance" + (f" {j + 1}" if j else "")
        rad.parent, rad.location = frame, at(-100, y)
        rad.node_tree = ensure_radiance_group(plan_.order)
        tree.links.new(d, rad.inputs["Reflection"])
        for l in range(1, plan_.order):
            g = _poly(tree, mu, J * ml.g_poly[j, l], loc=at(-400, y + 40 + 40 * l), parent=frame)
            tree.links.new(g, rad.inputs[f"g{l}"])
        term = rad.outputs["Radiance"] if J == 1 else \
            _vmath(tree, 'SCALE', rad.outputs["Radiance"], 1.0 / J, loc=at(0, y), parent=frame)
        P = term if P is None else _vmath(tree, 'ADD', P, term, loc=at(50, y), parent=frame)
    return P


def _fill_occluded(tree, P, occ, lighting, at, frame):
    """P occ + lighting (1 - occ): the lobe's occluded part reflects the surfaces around instead of nothing, at the
    mean radiance that reaches the point from them: its ``lighting`` ((1/pi) int L V cos with the bounces) less the
    split suns' direct light (:func:`_sun_direct`). An interreflected bake's only: a shadowed one has no bounced
    light in its lighting."""
    mix = tree.nodes.new('ShaderNodeMix')
    mix.data_type, mix.parent, mix.location, mix.hide = 'VECTOR', frame, at(250, 0), True
    mix.label = "occluded: the surroundings' light"
    tree.links.new(occ, mix.inputs["Factor"])
    tree.links.new(lighting, mix.inputs[4])                  # A (vector): where the lobe is occluded
    tree.links.new(P, mix.inputs[5])                         # B (vector): where it sees the distant lighting
    return mix.outputs[1]


def _occlusion(tree, plan_, order_t, channels, N, R, mu, at, frame, cap=OCCLUSION_MAX_ORDER, source=None):
    """The specular occlusion socket: one zonal lobe about the mean direction (``ggx.view_lobe``); ``source``: a
    light map's transfer node, whose outputs hold the transfer (:func:`value_output`)."""
    order_o = occlusion_order(order_t, cap)
    polys = ggx.view_lobe(plan_.roughness, max(order_o, 2)).polynomials(POLY_DEGREE, MU_MIN)
    d = _direction(tree, N, R, _poly(tree, mu, polys["t"], loc=at(-400, -200), parent=frame), at(-250, -200), frame)
    occ = tree.nodes.new('ShaderNodeGroup')
    occ.node_tree = ensure_occlusion_group(order_o, channels, order_t, inputs=source is not None)
    occ.name, occ.parent, occ.location = "PRT Specular Occlusion", frame, at(-100, -200)
    for i in range(order_o * order_o if source is not None else 0):
        tree.links.new(source.outputs[value_output(i)], occ.inputs[value_output(i)])
    tree.links.new(d, occ.inputs["Reflection"])
    tree.links.new(N, occ.inputs["Normal"])
    for l in range(1, order_o):
        tree.links.new(_poly(tree, mu, polys[f"g{l}"], loc=at(-400, -240 - 40 * l), parent=frame), occ.inputs[f"g{l}"])
    return occ.outputs["Occlusion"], d, polys


def _gradient_fill(tree, transfer_node, N, d, R, mu, polys, at, frame):
    """sum_s flux_s (g1 (b1t_s . d) + b1n_s (g1 d . n - 2/3) + q R^T Q_s R): the directional part of the
    surroundings' light about the lobe's direction d (band factor g1) and mirror direction R (tangential spread q),
    ``polys`` the view lobe's polynomials in mu, from a light map's sun gradients (``bake.transfer.sungrad``: its
    group's "Sun<s> Gradient", "... N" and, in bakes with the quadratic part, "... Q" and "... QB" outputs; the fit
    is the channel mean, the column's RGB flux gives it its color); None without gradients (no nodes made)."""
    if transfer_node.outputs.get(gradient_output(0)) is None:       # vertex bakes, light maps without suns
        return None
    lobe = _lobe_terms(tree, N, d, R, mu, polys, at, frame,
                       transfer_node.outputs.get(gradient_output(0) + " Q") is not None)
    total, s = None, 0
    while transfer_node.outputs.get(gradient_output(s)) is not None:
        y = -1900 - 120 * s
        out = transfer_node.outputs
        name = gradient_output(s)
        along = _along(tree, lobe, out[name], out[name + " N"], out.get(name + " Q"), out.get(name + " QB"), at,
                       frame, y)
        term = _vmath(tree, 'SCALE', _sun_flux(tree, s, at, frame), along, loc=at(800, y), parent=frame)
        term.node.label = f"sun {s}: its bounced light's gradient along the lobe"
        total = term if total is None else _vmath(tree, 'ADD', total, term, loc=at(900, y), parent=frame)
        s += 1
    return total


def _relit_gradient_fill(tree, N, d, R, mu, polys, at, frame):
    """The relit layout's :func:`_gradient_fill`: the suns' gradients summed by the CPU under their fluxes
    (``vertex_store.fill_values``) read from the ``FILL_ATTRS`` attributes: (b1t, b1n), (Q_xx, Q_yy, Q_xy, Q_xz),
    (color, Q_yz); zero where a mesh has none (a bake without gradients)."""
    a = []
    for j, name in enumerate(vertex_store.FILL_ATTRS):
        node = tree.nodes.new('ShaderNodeAttribute')
        node.attribute_type, node.attribute_name = 'GEOMETRY', name
        node.parent, node.location, node.hide = frame, at(500, -1900 - 40 * j), True
        a.append(node)
    qb = treebuild.node(tree, 'ShaderNodeCombineXYZ', at(600, -2020), parent=frame)
    tree.links.new(a[1].outputs["Alpha"], qb.inputs[0])
    tree.links.new(a[2].outputs["Alpha"], qb.inputs[1])
    lobe = _lobe_terms(tree, N, d, R, mu, polys, at, frame, True)
    along = _along(tree, lobe, a[0].outputs["Vector"], a[0].outputs["Alpha"], a[1].outputs["Vector"],
                   qb.outputs[0], at, frame, -1900)
    term = _vmath(tree, 'SCALE', a[2].outputs["Vector"], along, loc=at(800, -1900), parent=frame)
    term.node.label = "the suns' bounced light's gradient along the lobe (relit on the CPU)"
    return term


def _lobe_terms(tree, N, d, R, mu, polys, at, frame, quadratic):
    """(g1, g1 d . n - 2/3, the quadratic's (A, B, q) or None): what every gradient's :func:`_along` reads."""
    g1 = _poly(tree, mu, polys["g1"], loc=at(500, -1860), parent=frame)
    dn = _math(tree, 'MULTIPLY_ADD', _vmath(tree, 'DOT_PRODUCT', d, N, loc=at(500, -1820), parent=frame), g1,
               -2.0 / 3.0, loc=at(600, -1820), parent=frame)
    return g1, dn, d, (_quad_terms(tree, R, mu, polys["q"], at, frame) if quadratic else None)


def _along(tree, lobe, grad, grad_n, q, qb, at, frame, y):
    """g1 (b1t . d) + b1n (g1 d . n - 2/3) + q (Q . A + QB . B) of one gradient (sockets; ``q`` None: linear)."""
    g1, dn, d, quad = lobe
    along = _math(tree, 'MULTIPLY', _vmath(tree, 'DOT_PRODUCT', grad, d, loc=at(600, y), parent=frame), g1,
                  loc=at(700, y - 40), parent=frame)
    along = _math(tree, 'MULTIPLY_ADD', grad_n, dn, along, loc=at(750, y - 40), parent=frame)
    if quad is not None and q is not None:
        a, b, spread = quad
        form = _math(tree, 'ADD', _vmath(tree, 'DOT_PRODUCT', q, a, loc=at(600, y - 80), parent=frame),
                     _vmath(tree, 'DOT_PRODUCT', qb, b, loc=at(600, y - 120), parent=frame), loc=at(700, y - 80),
                     parent=frame)
        along = _math(tree, 'MULTIPLY_ADD', form, spread, along, loc=at(750, y - 80), parent=frame)
    return along


def _quad_terms(tree, R, mu, q_poly, at, frame):
    """(A, B, q) with R^T Q R = Q_xx A_x + Q_yy A_y + Q_xy A_z + Q_xz B_x + Q_yz B_y for a traceless Q (Q_zz =
    -Q_xx - Q_yy): A = (Rx^2 - Rz^2, Ry^2 - Rz^2, 2 Rx Ry), B = (2 Rx Rz, 2 Ry Rz, 0); q the lobe's tangential
    spread over 1 - mu^2 (``sh.ggx.ViewLobe``)."""
    x, y = at(500, -1760)
    sep = treebuild.node(tree, 'ShaderNodeSeparateXYZ', (x, y), parent=frame)
    tree.links.new(R, sep.inputs[0])
    rx, ry, rz = sep.outputs[0], sep.outputs[1], sep.outputs[2]
    sq = _vmath(tree, 'MULTIPLY', R, R, loc=(x + 100, y), parent=frame)
    zz = _math(tree, 'MULTIPLY', rz, rz, loc=(x + 100, y - 40), parent=frame)
    a = _vmath(tree, 'SUBTRACT', sq, zz, loc=(x + 200, y), parent=frame)          # (x^2 - z^2, y^2 - z^2, 0)
    xy2 = _math(tree, 'MULTIPLY', _math(tree, 'MULTIPLY', rx, ry, loc=(x + 100, y - 80), parent=frame), 2.0,
                loc=(x + 200, y - 80), parent=frame)
    ca = treebuild.node(tree, 'ShaderNodeCombineXYZ', (x + 200, y - 120), parent=frame)
    tree.links.new(xy2, ca.inputs[2])
    a = _vmath(tree, 'ADD', a, ca.outputs[0], loc=(x + 300, y), parent=frame)
    b = _vmath(tree, 'SCALE', R, _math(tree, 'MULTIPLY', rz, 2.0, loc=(x + 100, y - 160), parent=frame),
               loc=(x + 200, y - 160), parent=frame)                              # (2 x z, 2 y z, 2 z^2): B_z unread
    q = _poly(tree, mu, q_poly, loc=(x, y - 200), parent=frame)
    return a, b, q


def _flat_value(tree, k, channels, loc, frame):
    """Flat transfer value k (channels = 3: the mean of k, k+1, k+2) read from its prt_t<j> attributes."""
    vals = []
    for kk in range(k, k + channels):
        a = tree.nodes.new('ShaderNodeAttribute')
        a.attribute_type, a.attribute_name = 'GEOMETRY', f"{vertex_store.PREFIX}{kk // 4}"
        a.parent, a.location, a.hide = frame, loc, True
        if kk % 4 == 3:
            vals.append(a.outputs["Alpha"])
            continue
        sep = tree.nodes.new('ShaderNodeSeparateXYZ')
        sep.parent, sep.location, sep.hide = frame, (loc[0] + 150, loc[1]), True
        tree.links.new(a.outputs["Vector"], sep.inputs[0])
        vals.append(sep.outputs[kk % 4])
    if channels == 1:
        return vals[0]
    return _math(tree, 'MULTIPLY', _math(tree, 'ADD', _math(tree, 'ADD', vals[0], vals[1], loc=loc, parent=frame),
                                         vals[2], loc=loc, parent=frame), 1.0 / 3.0, loc=loc, parent=frame)


def _smith_lambda(tree, mu, a2, loc, frame):
    """Lambda(mu) = (sqrt(1 + alpha^2 (1/mu^2 - 1)) - 1) / 2."""
    inv2 = _math(tree, 'POWER', _math(tree, 'MAXIMUM', mu, 1e-4, loc=loc, parent=frame), -2.0, loc=loc, parent=frame)
    root = _math(tree, 'SQRT', _math(tree, 'MULTIPLY_ADD', inv2, a2, 1.0 - a2, loc=loc, parent=frame), loc=loc,
                 parent=frame)
    return _math(tree, 'MULTIPLY_ADD', root, 0.5, -0.5, loc=loc, parent=frame)


def _sun_visibility(tree, N, direction, s, sun_transfer, at, frame, bounced=0.0):
    """(V, n.s) sockets of split sun s: V = pi * sun transfer / (n.s) clamped to [0, 1]; with ``bounced`` b (an
    interreflected light map's ``sun_bounced``: the sun's bounced share of its column where it shines) V = (that -
    b) / (1 - b) clamped: 1 where the sun shines, 0 in its shadow, where the column holds only the bounced light."""
    y = -900 - 200 * s
    sdir = tuple(float(c) for c in direction / np.linalg.norm(direction))
    mu_l = _vmath(tree, 'DOT_PRODUCT', N, sdir, loc=at(-200, y - 80), parent=frame)
    vis = _math(tree, 'DIVIDE', _math(tree, 'MULTIPLY', sun_transfer, math.pi, loc=at(300, y - 160), parent=frame),
                _math(tree, 'MAXIMUM', mu_l, 1e-3, loc=at(300, y - 200), parent=frame), clamp=True,
                loc=at(400, y - 160), parent=frame)
    if bounced > 0.0:
        vis = _math(tree, 'MULTIPLY_ADD', vis, 1.0 / (1.0 - bounced), -bounced / (1.0 - bounced), clamp=True,
                    loc=at(450, y - 160), parent=frame)
        vis.node.label = f"sun {s}: bounced share {bounced:.2f} out"
    return vis, mu_l


SUN_LIGHT_NODE = "PRT Sun Light"


def _sun_flux(tree, s, at, frame):
    """Split sun s's RGB flux: an output of the one shared lighting group node the glossy part reads its suns from
    (one instance: Eevee keeps every instance's values in the shader's uniform block, 64 KB, and one per sun and use
    overflowed it at order 8 with 4 suns)."""
    light = tree.nodes.get(SUN_LIGHT_NODE)
    if light is None:
        light = tree.nodes.new('ShaderNodeGroup')
        light.node_tree = bpy.data.node_groups[nodes.GROUP_NAME]
        light.name, light.label = SUN_LIGHT_NODE, "SH Lighting (shared): the suns' flux"
        light.parent, light.location, light.hide = frame, at(700, -800), True
    return light.outputs[f"Sun{s}"]


def _sun_direct(tree, vis, mu_l, s, at, frame):
    """Split sun s's direct lighting, flux * V * max(n.s, 0) / pi (a vector socket)."""
    y = -900 - 200 * s
    k = _math(tree, 'MULTIPLY', _math(tree, 'MAXIMUM', mu_l, 0.0, loc=at(500, y - 240), parent=frame), vis,
              loc=at(600, y - 240), parent=frame)
    return _vmath(tree, 'SCALE', _sun_flux(tree, s, at, frame),
                  _math(tree, 'MULTIPLY', k, 1.0 / math.pi, loc=at(700, y - 280), parent=frame),
                  loc=at(800, y - 240), parent=frame)


def _sun_highlight(tree, plan_, geom, direction, s, vis, mu_l, base_color, at, frame):
    """Split sun s: flux * V * F D G2 / (4 mu_v) * (1 + Fms M(mu)), V and n.s of :func:`_sun_visibility`."""
    N, V, mu = geom
    y = -900 - 200 * s
    sdir = tuple(float(c) for c in direction / np.linalg.norm(direction))
    a2 = plan_.roughness ** 4
    H = _vmath(tree, 'NORMALIZE', _vmath(tree, 'ADD', V, sdir, loc=at(-400, y), parent=frame), loc=at(-300, y),
               parent=frame)
    ch = _vmath(tree, 'DOT_PRODUCT', N, H, loc=at(-200, y), parent=frame)
    vh = _math(tree, 'MAXIMUM', _vmath(tree, 'DOT_PRODUCT', V, H, loc=at(-200, y - 40), parent=frame), 0.0,
               clamp=True, loc=at(-100, y - 40), parent=frame)
    den = _math(tree, 'MULTIPLY_ADD', _math(tree, 'MULTIPLY', ch, ch, loc=at(0, y), parent=frame), a2 - 1.0, 1.0,
                loc=at(100, y), parent=frame)
    D = _math(tree, 'DIVIDE', a2 / math.pi, _math(tree, 'MULTIPLY', den, den, loc=at(200, y), parent=frame),
              loc=at(300, y), parent=frame)
    lam = _math(tree, 'ADD', _smith_lambda(tree, mu, a2, at(0, y - 80), frame),
                _smith_lambda(tree, _math(tree, 'MAXIMUM', mu_l, 0.0, loc=at(0, y - 120), parent=frame), a2,
                              at(0, y - 120), frame), loc=at(200, y - 80), parent=frame)
    spec = _math(tree, 'DIVIDE', D, _math(tree, 'MULTIPLY', _math(tree, 'ADD', lam, 1.0, loc=at(300, y - 80),
                                                                   parent=frame), _math(tree, 'MULTIPLY', mu, 4.0,
                                                                                        loc=at(300, y - 120),
                                                                                        parent=frame),
                                                  loc=at(400, y - 80), parent=frame), loc=at(500, y), parent=frame)
    lit = _math(tree, 'MULTIPLY', _math(tree, 'MULTIPLY', spec, vis, loc=at(600, y), parent=frame),
                _math(tree, 'GREATER_THAN', mu_l, 0.0, loc=at(500, y - 200), parent=frame), loc=at(700, y), parent=frame)
    F = _fresnel_mix(tree, plan_, vh, mu, base_color, at, y, frame)
    out = _vmath(tree, 'MULTIPLY', _vmath(tree, 'SCALE', F, lit, loc=at(1000, y), parent=frame),
                 _sun_flux(tree, s, at, frame), loc=at(1100, y), parent=frame)
    out.node.label = f"sun {s} highlight"
    return out


def _fresnel_mix(tree, plan_, vh, mu, base_color, at, y, frame):
    """metallic * F_metal(v.h) ms_metal(mu) + (1 - metallic) * F_diel(v.h) ms_diel(mu), vector."""
    out = None
    for weight, shape, f0 in _lobes(plan_, base_color):
        fit = ggx.env_brdf(plan_.roughness, shape)
        s_val = _poly(tree, vh, fresnel_polynomial(shape), loc=at(800, y - 40), parent=frame)
        one_minus = (1.0 - f0) if not isinstance(f0, bpy.types.NodeSocket) else \
            _vmath(tree, 'SUBTRACT', 1.0, f0, loc=at(800, y - 80), parent=frame)
        F = _vmath(tree, 'MULTIPLY_ADD', one_minus, s_val, f0, loc=at(900, y - 40), parent=frame)
        ms = _vmath(tree, 'MULTIPLY_ADD', _fms(tree, fit, f0, at, y, frame),
                    _poly(tree, mu, fit.polynomials(POLY_DEGREE, MU_MIN)["M"], loc=at(800, y - 120), parent=frame),
                    1.0, loc=at(900, y - 120), parent=frame)
        term = _vmath(tree, 'SCALE', _vmath(tree, 'MULTIPLY', F, ms, loc=at(950, y - 40), parent=frame), weight,
                      loc=at(1000, y - 40), parent=frame)
        out = term if out is None else _vmath(tree, 'ADD', out, term, loc=at(1050, y - 40), parent=frame)
    return out


FRESNEL_DEGREE = 8        # the Fresnel shape s(v.h) of the split suns' highlights, a polynomial of this degree


def fresnel_polynomial(shape):
    """Power-series coefficients (lowest first) of the Fresnel shape s(c) on [0, 1] (``ggx.fresnel_shape``)."""
    c = np.linspace(0.0, 1.0, 201)
    return np.polynomial.polynomial.polyfit(c, ggx.fresnel_shape(c, shape), FRESNEL_DEGREE)


def layers(plan_):
    """[(weight, Fresnel shape, f0)] of the metal and dielectric specular layers; f0 None: the Base Color (metal)."""
    out = []
    if plan_.metallic > 0.0:
        out.append((plan_.metallic, "schlick", None))
    if plan_.metallic < 1.0:
        f0, eta = ggx.principled_f0(plan_.ior, plan_.level)
        out.append((1.0 - plan_.metallic, round(float(eta), 6), np.clip(f0 * plan_.tint, 0.0, 1.0)))
    return out


def _lobes(plan_, base_color):
    """:func:`layers` with the metal's f0 the Base Color (an RGB array or a socket)."""
    base = base_color if isinstance(base_color, bpy.types.NodeSocket) else np.array(base_color[:3], float)
    return [(w, shape, base if f0 is None else f0) for w, shape, f0 in layers(plan_)]


def _fms(tree, fit, f0, at, y, frame):
    """Fms = Fss E_avg / (1 - Fss (1 - E_avg)) with Fss = f0 + (1 - f0) s_avg: an RGB array or a vector socket."""
    if not isinstance(f0, bpy.types.NodeSocket):
        return fit.fms(f0)
    fss = _vmath(tree, 'MULTIPLY_ADD', f0, 1.0 - fit.s_avg, fit.s_avg, loc=at(300, y - 120), parent=frame)
    return _vmath(tree, 'DIVIDE', _vmath(tree, 'SCALE', fss, fit.E_avg, loc=at(450, y - 120), parent=frame),
                  _vmath(tree, 'MULTIPLY_ADD', fss, -(1.0 - fit.E_avg), 1.0, loc=at(450, y - 160), parent=frame),
                  loc=at(600, y - 120), parent=frame)


def _albedo_nodes(tree, fit, f0, mu, at, dy, frame):
    """S(mu) = (f0 A + B)(1 + Fms M) as a vector socket; f0 an RGB array (constant) or a color socket."""
    p = fit.polynomials(POLY_DEGREE, MU_MIN)
    A = _poly(tree, mu, p["A"], loc=at(0, dy), parent=frame)
    B = _poly(tree, mu, p["B"], loc=at(0, dy - 40), parent=frame)
    M = _poly(tree, mu, p["M"], loc=at(0, dy - 80), parent=frame)
    fms = _fms(tree, fit, f0, at, dy, frame)
    single = _vmath(tree, 'MULTIPLY_ADD', f0, A, B, loc=at(300, dy), parent=frame)
    multi = _vmath(tree, 'MULTIPLY_ADD', fms, M, 1.0, loc=at(750, dy - 80), parent=frame)
    return _vmath(tree, 'MULTIPLY', single, multi, loc=at(900, dy), parent=frame)


def _layers(tree, plan_, mu, P, base_color, at, frame):
    """(the specular layers metallic * S_metal P + (1 - metallic) S_diel P, the weight of the diffuse under them
    (1 - metallic) (1 - max S_diel): a socket or a number)."""
    m = plan_.metallic
    out, weight = None, 0.0
    if m > 0.0:
        f0 = base_color if isinstance(base_color, bpy.types.NodeSocket) else np.array(base_color[:3], float)
        s_metal = _albedo_nodes(tree, ggx.env_brdf(plan_.roughness, "schlick"), f0, mu, at, -400, frame)
        out = _vmath(tree, 'SCALE', _vmath(tree, 'MULTIPLY', s_metal, P, loc=at(1050, -400), parent=frame), m,
                     loc=at(1200, -400), parent=frame)
    if m < 1.0:
        f0, eta = ggx.principled_f0(plan_.ior, plan_.level)
        f0 = np.clip(f0 * plan_.tint, 0.0, 1.0)
        s_diel = _albedo_nodes(tree, ggx.env_brdf(plan_.roughness, round(float(eta), 6)), f0, mu, at, -700, frame)
        sep = tree.nodes.new('ShaderNodeSeparateXYZ')
        sep.parent, sep.location, sep.hide = frame, at(1050, -760), True
        tree.links.new(s_diel, sep.inputs[0])
        smax = _math(tree, 'MAXIMUM', _math(tree, 'MAXIMUM', sep.outputs[0], sep.outputs[1], loc=at(1200, -760),
                                            parent=frame), sep.outputs[2], loc=at(1350, -760), parent=frame)
        w = _math(tree, 'SUBTRACT', 1.0, smax, clamp=True, loc=at(1500, -760), parent=frame)
        weight = _math(tree, 'MULTIPLY', w, 1.0 - m, loc=at(1650, -760), parent=frame) if m > 0.0 else w
        d = _vmath(tree, 'MULTIPLY', s_diel, P, loc=at(1800, -700), parent=frame)
        d = _vmath(tree, 'SCALE', d, 1.0 - m, loc=at(1950, -700), parent=frame) if m > 0.0 else d
        out = d if out is None else _vmath(tree, 'ADD', out, d, loc=at(2100, -500), parent=frame)
    return out, weight


def cost(order, order_t, channels, mode):
    """Nodes in the shared groups a glossy material of this SH order and transfer layout evaluates."""
    names = [basis_group_name(order), radiance_group_name(order)]
    if mode != 'UNSHADOWED':
        order_o = occlusion_order(order_t)
        names += [basis_group_name(order_o), occlusion_group_name(order_o, channels, order_t)]
    return sum(len(g.nodes) for g in map(bpy.data.node_groups.get, names) if g is not None)


def summary(objects):
    """What the glossy PRT materials of ``objects`` cost, for the operator's report ("" when there are none)."""
    mats = {s.material for o in objects for s in o.material_slots
            if s.material is not None and s.material.node_tree is not None
            and s.material.node_tree.nodes.get(FRAME_NAME) is not None}
    if not mats:
        return ""
    parts = []
    for mat in sorted(mats, key=lambda m: m.name):
        frame = mat.node_tree.nodes[FRAME_NAME]
        own = sum(1 for n in mat.node_tree.nodes if n.parent == frame)
        groups = {n.node_tree.name for n in mat.node_tree.nodes if n.bl_idname == 'ShaderNodeGroup' and n.parent == frame
                  and n.node_tree is not None}
        shared = sum(_group_size(bpy.data.node_groups[g]) for g in groups)
        textures = sum(1 for g in groups if g.startswith("PRT Environment"))
        lobes = sum(1 for n in mat.node_tree.nodes if n.parent == frame and n.name.startswith("PRT Glossy Radiance"))
        parts.append(f"'{mat.name}' {own} nodes + {shared} in shared groups, "
                     + (f"{textures} texture{'s' if textures > 1 else ''}" if textures else
                        f"{_lobes_text(lobes)} (the SH basis evaluated {lobes}x), no textures"))
    return "; glossy: " + ", ".join(parts)


def _lobes_text(count):
    return f"{count} zonal lobe{'s' if count != 1 else ''}"


def _group_size(group):
    return len(group.nodes) + sum(_group_size(n.node_tree) for n in group.nodes
                                  if n.bl_idname == 'ShaderNodeGroup' and n.node_tree is not None)

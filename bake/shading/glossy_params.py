# SPDX-License-Identifier: GPL-3.0-or-later
"""The glossy part of a Set Up PRT material as numbers (docs/gltf.md, "Glossy"): what a viewer needs to shade it
without fitting anything, from the same code that builds the nodes (``glossy``, ``sh.ggx``).

- :func:`material_plan`: the ``glossy.Plan`` a PRT copy was built with, read back from its layout key and its
  original's Principled BSDF (None for a material without a glossy part);
- :func:`parameters`: the plan's polynomials and constants as a plain dict (the JSON of ``format.glossy_json``).

A plan that reads the HDRI prefiltered (``Plan.env``) is exported as the SH path would shade it: at the sharpest
roughness the lighting's order holds (``glossy.sharpest_roughness``) with its fitted lobes, every split sun's
highlight added (``"approximated"`` says so); a viewer has the SH lighting, not the image.
"""

import re

import numpy as np

from ...sh import ggx
from ..schema import MATERIAL_LAYOUT_KEY, SUN_GRADIENT_VALUES, SUN_GRADIENTS_KEY, sun_gradient_values
from ..scene import materials
from . import glossy

_KEY = re.compile(r":g(\d+)(?:x(\d+))?r([0-9.]+)(e?)$")


def material_plan(prt_material):
    """(``glossy.Plan`` or None, approximated roughness or None) of a PRT copy, from its layout key."""
    layout = str(prt_material.get(MATERIAL_LAYOUT_KEY, "")) if prt_material is not None else ""
    m = _KEY.search(layout)
    original = materials.user_material(prt_material) if prt_material is not None else None
    if m is None or original is None or original.node_tree is None:
        return None, None
    bsdf = materials.surface_shader(original)
    if not glossy.has_specular(bsdf):
        return None, None
    order, lobes, roughness, image = int(m.group(1)), int(m.group(2) or 1), float(m.group(3)), bool(m.group(4))
    if not image:
        return glossy.Plan(bsdf, order, roughness, [], lobes=lobes), None
    r = round(max(roughness, glossy.sharpest_roughness(order)), 3)
    count = ggx.lobe_count(r, order, glossy.LOBE_BUDGET, glossy.MAX_LOBES)
    return glossy.Plan(bsdf, order, r, [], lobes=count), roughness


def occlusion_order(kind, meta, relit=False):
    """The specular occlusion's order the material reads for this bake layout (as ``material.ensure_prt_material``)."""
    order, channels, suns = int(meta["order"]), int(meta["channels"]), int(meta.get("suns", 0))
    if relit:
        return glossy.occlusion_order(order, glossy.RELIT_OCCLUSION_ORDER)
    if kind == 'TEXELS':
        return glossy.texel_occlusion_order(order, channels, suns)
    return glossy.occlusion_order(order, glossy.OCCLUSION_MAX_ORDER)


def _floats(a):
    return [float(x) for x in np.ravel(a)]


def parameters(plan, kind, meta, relit=False, approximated=None):
    """The glossy part of ``plan`` over a bake (``kind`` 'VERTICES' / 'TEXELS', its ``meta``) as a dict."""
    ml = ggx.multi_lobe(plan.roughness, plan.order, plan.lobes)
    out = {"roughness": plan.roughness, "order": plan.order, "muMin": glossy.MU_MIN, "metallic": plan.metallic,
           "layers": [], "lobes": []}
    if approximated is not None:
        out["approximated"] = {"roughness": float(approximated), "reason": "prefiltered environment image"}
    for weight, shape, f0 in glossy.layers(plan):
        fit = ggx.env_brdf(plan.roughness, shape)
        p = fit.polynomials(glossy.POLY_DEGREE, glossy.MU_MIN)
        out["layers"].append({"weight": float(weight), "f0": "baseColor" if f0 is None else _floats(f0),
                              "A": _floats(p["A"]), "B": _floats(p["B"]), "M": _floats(p["M"]),
                              "Eavg": float(fit.E_avg), "sAvg": float(fit.s_avg),
                              "fresnel": _floats(glossy.fresnel_polynomial(shape))})
    for j in range(ml.count):
        out["lobes"].append({"t": _floats(ml.t_poly[j]), "g": [_floats(ml.g_poly[j, l]) for l in range(1, ml.order)]})
    mode = str(meta.get("mode", ""))
    if mode != 'UNSHADOWED':
        order_o = occlusion_order(kind, meta, relit)
        polys = ggx.view_lobe(plan.roughness, max(order_o, 2)).polynomials(glossy.POLY_DEGREE, glossy.MU_MIN)
        out["occlusion"] = {"order": order_o, "t": _floats(polys["t"]),
                            "g": [_floats(polys[f"g{l}"]) for l in range(1, order_o)]}
        out["fillOccluded"] = bool(glossy.FILL_OCCLUDED and mode == 'INTERREFLECTED')
        grads = int(meta.get(SUN_GRADIENTS_KEY, 0)) if (kind == 'TEXELS' or relit) and out["fillOccluded"] else 0
        if grads:               # bake.transfer.sungrad: per column its values after the columns' (and emission's)
            per = sun_gradient_values(meta)
            out["sunGradients"] = {"columns": grads, "values": per, "g1": _floats(polys["g1"])}
            if kind != 'TEXELS':          # relit vertices: summed under the fluxes first (vertex_store.fill_values)
                out["sunGradients"]["summed"] = True
            if per >= SUN_GRADIENT_VALUES:
                out["sunGradients"]["q"] = _floats(polys["q"])
    dirs = np.asarray(meta.get("sun_directions", []), dtype=np.float64).reshape(-1, 3)[:int(meta.get("suns", 0))]
    bounced = meta.get("sun_bounced") if kind == 'TEXELS' else None
    out["suns"] = [{"column": s, "direction": _floats(d / np.linalg.norm(d)),
                    "bounced": float(bounced[s]) if bounced is not None and s < len(bounced) else 0.0}
                   for s, d in enumerate(dirs)]
    return out

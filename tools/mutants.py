#!/usr/bin/env python3
"""Mutation checks: named one-line bugs in bake/ and sh/ that a user would see, and the tests that must catch them.

    python3.11 tools/dev.py mutants                 # every mutant (about 3 minutes on 2 idle cores)
    python3.11 tools/dev.py mutants margin-zero     # the named ones
    python3.11 tools/dev.py mutants --list          # the list, without running anything
    python3.11 tools/dev.py mutants --baseline      # the mutants' tests without a mutant (they must pass)
    python3.11 tools/dev.py mutants --markdown      # end with the table of docs/testing.md

Each mutant names a file, the exact original text (it must occur exactly once in that file: the tool stops when it
does not, so the list is kept honest as the code moves), its replacement, and the test files (with an optional
``-k`` expression) expected to fail with it. For each one the repository is copied into a temporary folder (the
working tree is never changed), the mutant applied there, and its tests run there (``pytest -x`` with a timeout).
The tool prints a table: mutant, tests, caught / survived, seconds, the first failing test; it exits 1 when a mutant survives or an
original text is not found exactly once. docs/testing.md holds the last table and what each mutant breaks.

Not run in CI (see docs/testing.md); ``--python`` picks the interpreter (tools/dev.py passes its bpy 5.0.1 venv).
"""

import argparse
import dataclasses
import os
import re
import shutil
import subprocess
import sys
import tempfile
import time

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
TIMEOUT = 900                    # seconds per mutant's tests
SKIP = {".git", ".venv", "dist", "prt_demo", "__pycache__", ".pytest_cache"}
SKIP_UNDER = {"bench": {"out", "cache"}, "viewer": {"node_modules"}}   # viewer/dist: "dist" above


@dataclasses.dataclass(frozen=True)
class Mutant:
    name: str
    file: str            # relative to the repository root
    original: str        # must occur exactly once in the file
    replacement: str
    breaks: str          # what a user would see
    tests: tuple         # test files, relative to the repository root
    k: str = ""          # optional pytest -k expression


def M(name, file, original, replacement, breaks, tests, k=""):
    return Mutant(name, file, original, replacement, breaks, tuple(tests.split()), k)


LM, DN = "tests/test_lightmap.py", "tests/test_denoise.py"

MUTANTS = [
    # --- the audit's five (issue #32) ---
    M("margin-zero", "bake/scene/texels.py", "DEFAULT_MARGIN = 8 ", "DEFAULT_MARGIN = 0 ",
      "light maps have no dilated margin: bilinear lookups and mip maps at island borders read black", LM,
      "Dilation or margin or MipSeam"),
    M("atlas-flip-v", "bake/store/images.py", "tile = padded[:, 4 * j:4 * j + 4].reshape(R, R, 4)",
      "tile = padded[:, 4 * j:4 * j + 4].reshape(R, R, 4)[::-1]",
      "light-map rows written upside down in V: shadows on the wrong side of the object", LM,
      "TexelShadingTest or Storage"),
    M("glossy-no-fresnel", "bake/shading/glossy.py", "single = _vmath(tree, 'MULTIPLY_ADD', f0, A, B,",
      "single = _vmath(tree, 'MULTIPLY_ADD', 1.0, A, B,",
      "the glossy environment lobe without Fresnel (f0 = 1): dielectrics reflect like mirrors",
      "tests/test_glossy.py", "TestSphere"),
    M("denoise-plain-average", "bake/transfer/denoise.py",
      "np.where(s2 > 0, np.exp(-d2 / np.maximum(2.0 * kappa * s2, 1e-300)), 0.0)", "np.where(s2 > 0, 1.0, 0.0)",
      "the denoiser averages across real edges (no range weight): shadow edges blur", DN),
    M("vertex-normal-not-corner", "bake/transfer/points.py", "nrm = np.where(smooth[:, None], arr.normals[v], cn)",
      "nrm = arr.normals[v]",
      "flat-shaded and sharp-edged meshes shaded with smooth vertex normals", "tests/test_junctions.py"),
    # --- SH core (sh/) ---
    M("sh-sign-y1-1", "sh/basis.py", "np.multiply(y, -_K1, out=out[:, 1])", "np.multiply(y, _K1, out=out[:, 1])",
      "a flipped SH sign (y_1^-1): light from +Y arrives from -Y at orders <= 3", "tests/test_sh_basis.py"),
    M("sh-condon-shortley-dropped", "sh/basis.py", "qmm[m] = -np.sqrt((2.0 * m + 1.0) / (2.0 * m)) * qmm[m - 1]",
      "qmm[m] = np.sqrt((2.0 * m + 1.0) / (2.0 * m)) * qmm[m - 1]",
      "the Condon-Shortley phase dropped at orders > 3: odd-m coefficients change sign, lighting from the wrong side",
      "tests/test_sh_basis.py"),
    M("irradiance-band1", "sh/irradiance.py", "A[1] = 2.0 * np.pi / 3.0", "A[1] = np.pi / 3.0",
      "the cosine lobe's band 1 halved: directional light flattened", "tests/test_sh_irradiance.py"),
    M("equirect-u-flipped", "sh/projection.py", "phi = np.pi * (1.0 - 2.0 * u)\n    m = np.arange(1, order)",
      "phi = np.pi * (2.0 * u - 1.0)\n    m = np.arange(1, order)",
      "an HDRI projected mirrored left-right (u = 0.5 + atan2/2pi): the sun from the wrong side",
      "tests/test_sh_projection.py"),
    M("equirect-v-flipped", "sh/projection.py", "v = 0.5 + np.arcsin(", "v = 0.5 - np.arcsin(",
      "directions looked up upside down in an equirect map", "tests/test_sh_projection.py"),
    # --- world and lighting ---
    M("world-rows-not-flipped", "bake/lighting/world.py", "    px = px[::-1]\n", "    px = px\n",
      "an HDRI read with Blender's bottom row as the top: sky below, ground above", "tests/test_world.py",
      "openexr or AgainstCycles"),
    M("env-rotation-inverted", "bake/lighting/lighting.py", "coeffs = sh.rotation(R, int(round(",
      "coeffs = sh.rotation(R.T, int(round(", "the Environment Rotation turns the lighting the other way",
      "tests/test_world.py", "rotation"),
    M("strength-twice", "bake/lighting/lighting.py", "return coeffs * strength(scene)", "return coeffs * strength(scene) ** 2",
      "the lighting Strength applied twice", "tests/test_composition.py", "strength"),
    M("split-sun-not-rotated", "bake/lighting/lighting.py", "return [(R @ d, f * k) for d, f in raw_suns(scene)]",
      "return [(d, f * k) for d, f in raw_suns(scene)]",
      "a split sun stays put when the Environment Rotation turns the sky", "tests/test_composition.py",
      "sun"),
    M("sun-lamp-disc-ignored", "bake/scene/lamps.py", "np.array([min(float(ob.data.angle) / 2, math.pi), 0.0])",
      "np.array([0.0, 0.0])", "a Sun lamp's Angle ignored: hard shadows where Cycles has a penumbra",
      "tests/test_lamps.py", "TestSunLamp"),
    M("lamp-power-twice", "bake/scene/lamps.py",
      "flux = (np.asarray(light.color, dtype=np.float64)[:3] * float(light.energy) *",
      "flux = (np.asarray(light.color, dtype=np.float64)[:3] * float(light.energy) ** 2 *",
      "a lamp's Strength / Power applied twice", "tests/test_lamps.py", "TestSunLamp"),
    M("point-lamp-inverse-distance", "bake/transfer/lamplight.py",
      "return L * np.maximum(cos, 0.0) / (math.pi * np.maximum(d, 1e-30) ** 2)",
      "return L * np.maximum(cos, 0.0) / (math.pi * np.maximum(d, 1e-30))",
      "a point lamp falls off as 1/d, not 1/d^2", "tests/test_lamps.py", "geometry_matches_cycles"),
    M("spot-blend-ignored", "bake/transfer/lamplight.py", "return _smoothstep((z - cos_half) / ((1 - cos_half) * blend))",
      "return (z > cos_half).astype(np.float64)", "a spot's Blend ignored: a hard-edged cone",
      "tests/test_lamps.py", "geometry_matches_cycles"),
    M("corner-normals-like-positions", "bake/transfer/points.py", "Nm = np.linalg.inv(A).T", "Nm = A",
      "corner normals of a non-uniformly scaled object transformed like positions: its shading tilts",
      "tests/test_bake_transfer.py", "cosine_lobe"),
    # --- transfer estimation and bounces ---
    M("sun-missing-inv-pi", "bake/transfer/estimate.py", "return np.maximum(nrm @ sun_dirs.T, 0.0) * INV_PI",
      "return np.maximum(nrm @ sun_dirs.T, 0.0)", "a missing 1/pi on suns: sunlit surfaces pi times too bright",
      "tests/test_lamps.py", "sun_lamps_against_cycles"),
    M("glossy-bounce-no-filter-glossy", "bake/transfer/glossy_bounce.py",
      "self.min_alpha = max(ROUGHNESS_FLOOR ** 2, blur_alpha(filter_glossy))",
      "self.min_alpha = ROUGHNESS_FLOOR ** 2",
      "Cycles' Filter Glossy ignored: a glossy floor's sun reflection too sharp, the wall beside it too bright",
      "tests/test_glossy_bounce.py", "vertices_against_cycles"),
    M("glossy-bounce-sun-diffuse", "bake/transfer/engine.py",
      "gather = _reflecting(gather, glossy_bounce.reflection(geo, plan.sun_directions, _filter_glossy(scene)))",
      "gather = gather", "a glossy layer bounces the sun diffusely: the wall beside a sunlit glossy floor too dark",
      "tests/test_glossy_bounce.py", "vertices_against_cycles or light_maps"),
    M("glossy-sun-lamps-dropped", "bake/shading/glossy.py",
      "first = len(lighting.raw_suns(bpy.context.scene)) if plan_.env is not None else 0",
      "first = len(suns) if plan_.env is not None else 0",
      "Sun lamps lose their highlight where the glossy part reads the HDRI prefiltered",
      "tests/test_glossy_lightmap.py", "sun_lamp_highlight"),
    M("sun-bounced-share-kept", "bake/transfer/engine.py",
      "bounced = final[:, 3 * nn + 3 * s:3 * nn + 3 * s + 3].mean(axis=1) - direct",
      "bounced = final[:, 3 * nn + 3 * s:3 * nn + 3 * s + 3].mean(axis=1)",
      "the sun's direct light counted as bounced: the highlight's visibility cut where the sun shines",
      "tests/test_glossy_bounce.py", "sun_bounced_share"),
    M("glossy-occluded-lobe-dark", "bake/shading/glossy.py",
      "            P = _fill_occluded(tree, P, occ, around, at, frame)",
      "            P = _vmath(tree, 'SCALE', P, occ, loc=at(250, 0), parent=frame)",
      "a glossy layer's occluded lobe reflects nothing: a glossy wall at grazing view misses the floor it mirrors",
      "tests/test_glossy_lightmap.py", "occluded_lobe"),
    M("ray-origins-inside", "bake/transfer/raycast.py", "starts = positions + bias * normals",
      "starts = positions - bias * normals", "rays start below the surface: every object shadows itself",
      "tests/test_bake_transfer.py", "isolated_sphere or resting"),
    M("adaptive-never-stops", "bake/transfer/estimate.py", "    return active[keep], est[keep]\n", "    return active, est\n",
      "adaptive sampling never stops early: every vertex casts every ray (slow bakes)", "tests/test_auto.py",
      "first_batch or adaptive or fewer_rays"),
    M("adaptive-stops-at-once", "bake/transfer/estimate.py", "small = np.linalg.norm(est - prev, axis=1) < job.tolerance",
      "small = np.linalg.norm(est - prev, axis=1) >= 0.0",
      "adaptive sampling stops every vertex after three batches: noisy shadows", "tests/test_auto.py",
      "first_batch or adaptive or fewer_rays"),
    M("bounce-skipped", "bake/transfer/bounce.py", "for b in range(first, bounces):", "for b in range(first + 1, bounces):",
      "one bounce of interreflection fewer than asked (none at 1 bounce)", LM, "PatchBounce"),
    M("auto-bounces-stop-at-once", "bake/transfer/bounce.py",
      "return not self._tail.size or float((self._tail * self._ratio ** ahead).max()) < self.budget",
      "return True", "Auto Bounces stops after the first bounce: interreflected rooms too dark",
      "tests/test_auto_bounces.py"),
    M("transfer-rgb-swapped", "bake/store/vertex_store.py", 'return np.einsum("vck,kc->vc", T, coeffs[:k])',
      'return np.einsum("vck,kc->vc", T[:, ::-1], coeffs[:k])',
      "RGB transfer applied to the wrong channels: red bleeding turns blue", "tests/test_bake_cycles.py", "cornell"),
    M("lighting-store-rgb-swapped", "bake/store/vertex_store.py", "    rgba[:, :3] = rgb\n", "    rgba[:, :3] = rgb[:, ::-1]\n",
      "the per-vertex lighting attribute stored as BGR: a blue sky renders orange", "tests/test_shading.py",
      "Renders or relit"),
    # --- light maps ---
    M("texel-row-col-swapped", "bake/scene/texels.py", "    key = row * R + col\n", "    key = col * R + row\n",
      "a wrong UV row: light-map texels hold the surface at the transposed UV", LM, "Rasterizer"),
    M("texel-positions-misplaced", "bake/scene/texels.py", 'positions = np.einsum("nk,nkj->nj", bc, tri_p[tri])',
      'positions = np.einsum("nk,nkj->nj", bc[:, ::-1], tri_p[tri])',
      "light-map texels baked at the wrong point of their triangle: shadows mirrored within each face", DN,
      "LightMapBakes"),
    M("sun-edge-correction-sign", "bake/transfer/sunedges.py", "D = Ff - bilinear(direct, R, fine, F)",
      "D = bilinear(direct, R, fine, F) - Ff", "the sun-edge correction subtracted: shadow borders twice as jagged",
      "tests/test_sun_edges.py"),
    M("daytime-keys-not-linear", "bake/lighting/daytime.py", "                    kp.interpolation = interpolation\n",
      "                    pass\n", "daytime keys left Bezier: the lighting between keys is not what was asked",
      "tests/test_shading.py", "Daytime"),
    M("envmap-rows-not-flipped", "bake/lighting/envmap.py", "rgba[..., :3] = out[::-1]", "rgba[..., :3] = out",
      "the prefiltered glossy environment image written upside down: reflections of the ground in the sky",
      "tests/test_glossy.py", "TestPrefiltered"),
    M("world-strength-ignored", "bake/lighting/world.py", "scale=np.full(3, strength))", "scale=np.ones(3))",
      "an HDRI world's Background Strength ignored", "tests/test_world.py", "strength"),
    M("hit-albedo-white", "bake/transfer/bounce.py", "hit_albedo, glossy = geo.hit_albedo(tri, bc), None",
      "hit_albedo, glossy = np.ones((len(tri), 3)), None", "bounced light ignores the surfaces' colour: no colour bleeding, rooms "
      "too bright", "tests/test_bake_cycles.py", "cornell"),
    M("area-lamp-two-sided", "bake/transfer/lamplight.py", "front = np.einsum(\"nj,j->n\", -to, _area_axes(lamp)[3]) > 0",
      "front = np.ones(len(P), dtype=bool)", "an Area lamp lights what is behind it", "tests/test_lamps.py",
      "geometry_matches_cycles"),
    M("glossy-sun-no-fresnel", "bake/shading/glossy.py", "F = _vmath(tree, 'MULTIPLY_ADD', one_minus, s_val, f0,",
      "F = _vmath(tree, 'MULTIPLY_ADD', one_minus, 1.0, f0,",
      "a sun's glossy highlight without Fresnel (F = 1): dielectric ones 25 times too bright, metals lose their tint",
      "tests/test_glossy.py",
      "SplitSun or Stack"),
    M("lighting-image-flipped", "bake/store/images.py", "    rgba[:, :3] = rgb\n",
      "    rgba[:, :3] = rgb.reshape(R, R, 3)[::-1].reshape(-1, 3)\n",
      "Apply Lighting's light-map image written upside down in V", LM, "TexelShadingTest"),
    M("byte-tiles-decoded-without-offset", "bake/store/images.py",
      "return unit * np.asarray(scale, dtype=np.float32) + np.asarray(offset, dtype=np.float32)",
      "return unit * np.asarray(scale, dtype=np.float32)",
      "the 8-bit light-map tiles (SH bands 2+) read back without their offset: Apply Lighting too bright", LM,
      "EightBit"),
    M("stale-move-never-fires", "bake/shading/stale.py", 'reasons.append("moved")', "pass",
      "a moved object's bake is not marked out of date", "tests/test_sidebar.py", "stale"),
    # --- glossy light maps and own emission (#35, #32) ---
    M("glossy-ior-low", "bake/shading/glossy.py", 'self.ior = max(float(_value(inp, "IOR", 1.5)), 1.0 + 1e-4)',
      'self.ior = max(float(_value(inp, "IOR", 1.5)) - 0.1, 1.0 + 1e-4)',
      "a dielectric's IOR read 0.1 low: its reflection a third dimmer head-on (F0 0.028 for 0.04)",
      "tests/test_glossy.py", "default_dielectric"),
    M("lune-kept", "bake/transfer/estimate.py", "        lobe = lobe - _lune_part(acc, lune_T)", "        lobe = lobe",
      "the light from below a tilted normal's face counted whole: a smooth low-poly box's corners 17% too bright",
      "tests/test_junctions.py", "tilted_45 or constant_world"),
    M("lune-world-always-sampled", "bake/transfer/planning.py", "world_mis=world.light_sampled(scene))",
      "world_mis=True)", "a constant-color world taken as light-sampled: smooth corners keep light Cycles drops",
      "tests/test_junctions.py", "constant_world"),
    M("glossy-fresnel-no-grazing-rise", "bake/shading/glossy.py", "single = _vmath(tree, 'MULTIPLY_ADD', f0, A, B,",
      "single = _vmath(tree, 'MULTIPLY_ADD', f0, A, 0.0,",
      "the glossy lobe's Fresnel without its rise at grazing angles (the split sum's B term): dull rims",
      "tests/test_glossy.py", "default_dielectric"),
    M("texel-glossy-sun-unshadowed", "bake/shading/glossy.py",
      "value = transfer_node.outputs[sun_output(s)] if texels else", "value = 1.0 if texels else",
      "a light map's glossy sun highlight ignores the sun's shadow: it shines in the shade",
      "tests/test_glossy_lightmap.py", "against_cycles"),
    M("glossy-diffuse-not-attenuated", "bake/shading/glossy.py",
      "tree.links.new(_vmath(tree, 'SCALE', diffuse, weight, loc=at(2300, -300), parent=frame), emission.inputs[\"Color\"])",
      "tree.links.new(diffuse, emission.inputs[\"Color\"])",
      "the diffuse under a glossy layer keeps all its light: glossy materials too bright by their specular albedo",
      "tests/test_glossy_lightmap.py tests/test_glossy.py", "against_cycles or TestSphere"),
    M("own-emission-strength-unlinked", "bake/shading/material.py",
      "        tree.links.new(ssrc, scale.inputs[\"Scale\"])", "        pass",
      "an emitter's linked Emission Strength ignored in its PRT material (the socket's own value used)",
      "tests/test_content.py", "emitted_lighting"),
    # --- glTF export (#36) ---
    M("gltf-u16-bytes-swapped", "bake/export/format.py",
      "return (codes >> 8).astype(np.uint8), (codes & 0xFF).astype(np.uint8)",
      "return (codes & 0xFF).astype(np.uint8), (codes >> 8).astype(np.uint8)",
      "an exported light map's 16-bit tiles decode to noise in a viewer (high and low bytes swapped)",
      "tests/test_gltf.py", "light_map or u16"),
    M("gltf-tile-gutter-dropped", "bake/export/collect.py", "x=x0 + g, y=y0 + g,", "x=x0 + g, y=y0,",
      "an exported light map's tiles looked up 4 texels off in V: shadows shifted in a viewer",
      "tests/test_gltf.py", "light_map"),
    M("gltf-ibl-phase-kept", "bake/export/format.py", "    c = sh.convert_phase(c)", "    pass",
      "the EXT_lights_image_based fallback lit from the mirrored side (Condon-Shortley signs left in)",
      "tests/test_gltf.py", "vertex"),
    M("gltf-suns-constant", "bake/export/format.py",
      'return [{"sun": s} if s < world_suns else {"flux": _floats(F[s])} for s in range(len(F))]',
      'return [{"flux": _floats(F[s])} for s in range(len(F))]',
      "an exported bake's split suns frozen at the export's flux: daytime keys and Strength no longer move them",
      "tests/test_gltf.py", "vertex"),
    # --- the glossy layer in the glTF export and the viewer (#36) ---
    M("gltf-glossy-dropped", "bake/export/collect.py",
      "return glossy_params.parameters(plan, kind, meta, relit, approximated)", "return None",
      "the glTF export leaves the glossy layer out: a viewer shows glossy materials diffuse",
      "tests/test_viewer_glossy.py"),
    M("viewer-glossy-view-along-normal", "viewer/src/glossy.js",
      "vec3 V = normalize(gToBlender * (cameraPosition - vPosW));", "vec3 V = normalize(gToBlender * vNormalW);",
      "the viewer's glossy layer seen along the normal: no grazing Fresnel, highlights and reflections in the wrong "
      "place", "tests/test_viewer_glossy.py", "viewer"),
    M("viewer-glossy-view-reversed", "viewer/src/glossy.js",
      "vec3 V = normalize(gToBlender * (cameraPosition - vPosW));", "vec3 V = normalize(gToBlender * (vPosW - cameraPosition));",
      "the viewer's glossy view vector points away from the camera: the glossy layer reflects the ground",
      "tests/test_viewer_glossy.py", "viewer"),
    M("viewer-glossy-table-rotation-reversed", "viewer/src/glossy.js",
      "d = vec3(gRot.x * d.x + gRot.y * d.y, gRot.x * d.y - gRot.y * d.x, d.z);",
      "d = vec3(gRot.x * d.x - gRot.y * d.y, gRot.x * d.y + gRot.y * d.x, d.z);",
      "the viewer's lobe tables read turned the wrong way by the rotation slider: reflections turn against the "
      "diffuse lighting", "tests/test_viewer_glossy.py", "tables_match"),
    M("sun-gradient-normal-part-dropped", "bake/transfer/sungrad.py",
      "    out[..., 3] = NORMAL_FACTOR * (along - 2.0 / 3.0 * m0)", "    out[..., 3] = 0.0",
      "a light map's sun gradients without their normal part: a wall at a grazing view misses the light that "
      "arrives along it", "tests/test_sun_gradients.py", ""),
    M("sun-moments-columns-shifted", "bake/transfer/sungrad.py",
      "            m[to, first + s] += np.add.reduceat(", "            m[to, s] += np.add.reduceat(",
      "the sun gradients' moments split over threads by sun write each thread's suns from the first: the bake "
      "depends on the thread count", "tests/test_sun_gradients.py", "threads_by_part"),
    M("sun-moments-shared-rows-by-part", "bake/transfer/sungrad.py",
      "            if np.any((seen >= 0) & (seen != j)):", "            if False:",
      "the sun moments run by part even where a row's entries lie in two parts (two threads add to one row)",
      "tests/test_sun_gradients.py", "threads_by_part"),
    M("sun-moments-block-offset", "bake/transfer/sungrad.py",
      "at, to = feats[e0:e1], B[e0:e1], starts[c0:c1] - e0, rows[c0:c1]",
      "at, to = feats[e0:e1], B[e0:e1], starts[c0:c1], rows[c0:c1]",
      "the sun moments' blocks of entries cut their runs at the whole part's offsets, not the block's",
      "tests/test_sun_gradients.py", "threads_by_part"),
    M("texel-gather-not-nearest", "bake/transfer/lightmap.py",
      "        if not NEAREST:\n            return self._around(tri, uv, R, False)",
      "        if True:\n            return self._around(tri, uv, R, False)",
      "the light maps' bounce gathers read the four texels around a hit, not its nearest (4x the entries)",
      "tests/test_lightmap.py", "entries_per_hit"),
    M("texel-gather-fallback-bilinear", "bake/transfer/lightmap.py",
      "            wts[wts < top[:, None]] = 0.0", "            pass",
      "a hit whose own texel has no sample reads the four around it bilinearly, not the nearest that has one",
      "tests/test_lightmap.py", "nearest_texel"),
    M("tuned-numpy-huge-pages", "bake/transfer/parallel.py",
      "            _HELD[2] = huge(False) if huge is not None else None",
      "            _HELD[2] = huge(True) if huge is not None else None",
      "the bake's large numpy arrays get transparent huge pages (each first write zeroes 2 MB: 1.06x slower here)",
      "tests/test_parallel.py", "tuned_numpy"),
    M("tuned-numpy-blas-threads", "bake/transfer/parallel.py",
      "                blas[0](1)\n", "                pass\n",
      "numpy's OpenBLAS keeps its worker threads during a bake (they spin beside the bake's own threads)",
      "tests/test_parallel.py", "tuned_numpy"),
    M("tuned-numpy-malloc-during", "bake/transfer/parallel.py",
      "                _mallopt(libc, DURING)\n", "                pass\n",
      "glibc's malloc gives the bake's large freed arrays back at once (each new one faults in fresh pages)",
      "tests/test_parallel.py", "freed_memory"),
    M("tuned-numpy-malloc-after", "bake/transfer/parallel.py",
      "                    _mallopt(libc, AFTER)\n", "                    pass\n",
      "glibc's malloc keeps the bake's thresholds after it (freed memory never given back, 256 MB kept)",
      "tests/test_parallel.py", "freed_memory"),
    M("order-tails-not-reversed", "bake/transfer/engine.py",
      "        tails[..., :bands] = np.cumsum(part[..., ::-1], axis=2)[..., ::-1]",
      "        tails[..., :bands] = np.cumsum(part, axis=2)",
      "Auto Order's truncation error sums the bands below the order, not those from it on",
      "tests/test_auto.py", "band_tails"),
    M("dense-system-block-offset", "bake/transfer/bounce.py",
      "            a, n = b * DENSE_BLOCK, min(DENSE_BLOCK, U - b * DENSE_BLOCK)",
      "            a, n = b * DENSE_BLOCK, DENSE_BLOCK",
      "the dense patches' system sums its last block of node rows as if it were full (rows past U)",
      "tests/test_lightmap.py", "dense_system_per_entry"),
    M("sun-gradient-shader-sign", "bake/shading/glossy.py",
      "    return g1, dn, d, (_quad_terms(", "    return g1, dn, N, (_quad_terms(",
      "the glossy fill reads the sun gradient along the normal, not the lobe: a wall mirrors the wrong side of the "
      "room", "tests/test_glossy_lightmap.py", "occluded_lobe"),
    M("sun-gradient-quadratic-dropped", "bake/transfer/sungrad.py",
      "    Q = QUAD_FACTOR * t", "    Q = 0.0 * t",
      "a light map's sun gradients without their tangent-plane quadratic: a grazing lobe sees the sunlit patch "
      "smeared", "tests/test_sun_gradients.py", ""),
    M("sun-gradient-shader-quadratic-dropped", "bake/shading/glossy.py",
      "along = _math(tree, 'MULTIPLY_ADD', form, spread, along,",
      "along = _math(tree, 'MULTIPLY_ADD', form, 0.0, along,",
      "the glossy fill leaves the sun gradients' quadratic out: a wall at a grazing view mirrors the room's smeared "
      "light", "tests/test_glossy_lightmap.py", "occluded_lobe"),
    M("viewer-sun-gradient-quadratic-dropped", "viewer/src/glossy.js",
      "const quadTerm = (s) => (g.sunGradients.q ?", "const quadTerm = (s) => (false ?",
      "the viewer's glossy fill leaves the sun gradients' quadratic out (Blender's material keeps it)",
      "tests/test_viewer_glossy.py", "GradientWall"),
    M("relit-fill-packed-wrong", "bake/store/vertex_store.py",
      "out = np.concatenate([total[:, :8], color, total[:, 8:9]], axis=1)",
      "out = np.concatenate([total, color], axis=1)",
      "a relit glossy object's summed sun gradients written in another order than its material reads them: the "
      "quadratic read as the color", "tests/test_glossy_lightmap.py", "relit_vertices"),
    M("relit-gradients-not-kept", "bake/transfer/engine.py",
      "        if kind != VERTEX or not sungrad.VERTICES:", "        if True:",
      "relit glossy objects keep no sun gradients: a ball's rim mirrors the surroundings' mean light, not the "
      "sunlit floor", "tests/test_glossy_lightmap.py", "relit_vertices"),
    M("viewer-relit-fill-dropped", "viewer/src/glossy.js",
      "const fill = g.sunGradients && g.sunGradients.summed && g.fillOccluded ?", "const fill = false ?",
      "the viewer leaves a relit glossy object's summed sun gradients out (Blender's material reads them)",
      "tests/test_viewer_glossy.py", "GradientWallRelit"),
    M("denoise-pieces-overlap", "bake/transfer/denoise.py",
      "            local, wd = starts[i0:i1] - s, w[edge[s:e]].astype(np.float32)",
      "            local, wd = starts[i0:i1] - s, w[edge[s:e] - (s > 0)].astype(np.float32)",
      "the denoise filter's pieces in threads weigh their pairs with the previous pair's edge weights",
      "tests/test_denoise.py", "pieces_change_nothing"),
    M("order-errors-piece-rows", "bake/transfer/engine.py",
      "_row_squares(T[a:b], L, _row_slice(sun_light, a, b), ns)",
      "_row_squares(T[a:b], L, _row_slice(sun_light, 0, b - a), ns)",
      "Auto Order's truncation errors in pieces of rows add every piece to the first rows' sun light",
      "tests/test_auto.py", "order_errors_in_threads"),
    M("raster-chunk-triangle-ids", "bake/scene/texels.py",
      "    t, col, row, _ = _candidates(P[start:stop], R, np.arange(start, stop), reach)",
      "    t, col, row, _ = _candidates(P[start:stop], R, np.arange(stop - start), reach)",
      "the rasterizer's chunks number their triangles from 0, not from the chunk's first (texels point at the "
      "wrong triangles)", "tests/test_lightmap.py", "chunks_and_threads"),
    M("nearest-range-rows-unmapped", "bake/scene/geometry.py",
      "    return [[(loc, nrm, int(rows[i]), d) for loc, nrm, i, d in hits]",
      "    return [[(loc, nrm, int(i), d) for loc, nrm, i, d in hits]",
      "the small tree's range queries answer with its own triangle numbers, not the scene's rows (contact "
      "origins judged against the wrong objects)", "tests/test_rays.py", "small_tree"),
    M("nearest-range-box-low-only", "bake/scene/geometry.py",
      "            out.append(s + np.flatnonzero(np.all((corners.max(axis=1) >= lo) & (corners.min(axis=1) <= hi), "
      "axis=1)))",
      "            out.append(s + np.flatnonzero(np.all(corners.max(axis=1) >= lo, axis=1)))",
      "the small tree of a range query takes every triangle above the points' box (none of the scene's "
      "triangles left out: the whole tree's cost)", "tests/test_rays.py", "small_tree"),
    M("corner-pieces-overlap", "bake/transfer/points.py",
      "        picks = [np.flatnonzero((corners[1] >= a) & (corners[1] < b)) for a, b in ranges]",
      "        picks = [np.flatnonzero((corners[1] >= a) & (corners[1] <= b)) for a, b in ranges]",
      "the corner samples made by ranges of vertices give each range's last vertex's corners to the next range too",
      "tests/test_parallel.py", "corner_samples"),
    M("auto-bounces-one-judge", "bake/transfer/engine.py",
      "            owner[_rows(geo, key, bases, T0)] = i\n", "            owner[_rows(geo, key, bases, T0)] = 0\n",
      "Auto Bounces judges every receiver's rows together: a dim room beside a sunlit ground stops after a few "
      "bounces", "tests/test_auto_bounces.py", "judged_by_its_own_light"),
    M("auto-bounces-rms-over-all", "bake/transfer/bounce.py",
      "        if owner is None:\n            return np.sqrt(np.mean(np.square(Y), axis=0))[None]",
      "        if True:\n            return np.sqrt(np.mean(np.square(Y), axis=0))[None]",
      "the bounces' stop takes the RMS over every row whatever the receivers (the sunlit floor hides the walls' "
      "light still to come)", "tests/test_auto_bounces.py", "own_light"),
    M("texture-mapping-unflagged", "bake/shading/material.py",
      "    _unit_mapping(tex)\n", "\n",
      "light-map lookups keep an identity texture mapping not flagged as one: Eevee transforms every lookup's "
      "coordinate (a 6.5x slower compile, the same pixels)", "tests/test_eevee.py", "lookups_not_transformed"),
]


def check(mutant, root=ROOT):
    """The file's text with the mutant applied; raises SystemExit unless its original text occurs exactly once."""
    path = os.path.join(root, mutant.file)
    with open(path, encoding="utf-8") as f:
        text = f.read()
    n = text.count(mutant.original)
    if n != 1:
        raise SystemExit(f"mutant {mutant.name}: the original text occurs {n} times in {mutant.file} "
                         f"(must be exactly once): {mutant.original!r}")
    return text.replace(mutant.original, mutant.replacement)


def _ignore(src, names):
    rel = os.path.relpath(src, ROOT)
    skip = SKIP | SKIP_UNDER.get(rel, set())
    return [n for n in names if n in skip or n.endswith(".pyc")]


def copy_repo(dst):
    """The repository's files (no .git, virtual environments or outputs) copied to ``dst``."""
    shutil.copytree(ROOT, dst, ignore=_ignore, symlinks=True)
    return dst


@dataclasses.dataclass
class Outcome:
    caught: bool         # a test failed (or the tests could not be collected)
    seconds: float
    summary: str         # pytest's last line
    failed: str = ""     # the first failing test (path::Class::test, subtest in brackets)


def _first_failure(lines):
    """The first failing test's id (path::Class::test) in pytest's short summary (``-ra``: "FAILED id - message",
    "SUBFAILED(params) id - message"), or ""."""
    for ln in lines:
        if ln.startswith(("FAILED", "SUBFAILED", "ERROR")):
            found = re.search(r"(\S+\.py(?:::\S+)?)", ln)
            if found:
                return found.group(1)
    return ""


def run_one(mutant, python, timeout=TIMEOUT, verbose=False, baseline=False):
    """The :class:`Outcome` of one mutant's tests, the mutant applied in a temporary copy of the repository
    (``baseline``: the tests run on the unchanged copy; they must pass)."""
    with tempfile.TemporaryDirectory(prefix=f"prt_mutant_{mutant.name}_") as tmp:
        repo = copy_repo(os.path.join(tmp, "repo"))
        mutated = check(mutant, repo)
        if not baseline:
            with open(os.path.join(repo, mutant.file), "w", encoding="utf-8") as f:
                f.write(mutated)
        cmd = [python, "-m", "pytest", "-c", "tests/pytest.ini", "--rootdir", "tests", "-x", "-q",
               *mutant.tests, *(["-k", mutant.k] if mutant.k else [])]
        t0 = time.time()
        try:
            res = subprocess.run(cmd, cwd=repo, capture_output=True, text=True, timeout=timeout)
        except subprocess.TimeoutExpired:
            return Outcome(False, time.time() - t0, f"timeout after {timeout} s")
        secs = time.time() - t0
    lines = [ln for ln in res.stdout.splitlines() if ln.strip()]
    if verbose:
        print(res.stdout[-4000:], res.stderr[-2000:], sep="\n")
    last = lines[-1] if lines else res.stderr.strip()[-200:]
    # pytest: 1 a test failed, 2 collection failed (both caught); 0 all passed, 5 nothing selected (survived)
    return Outcome(res.returncode in (1, 2), secs, last.strip("= "), _first_failure(lines))


def _tests_label(m):
    files = " ".join(os.path.basename(t) for t in m.tests)
    return f"{files} -k '{m.k}'" if m.k else files


def print_markdown(rows):
    """The run's table in Markdown: mutant (file), what it breaks, caught by (or SURVIVED), seconds."""
    print("\n| mutant | file | what it breaks | caught by | s |\n|---|---|---|---|---|")
    for m, out in rows:
        by = f"`{out.failed or _tests_label(m)}`" if out.caught else f"**SURVIVED** `{_tests_label(m)}`"
        print(f"| `{m.name}` | `{m.file}` | {m.breaks} | {by} | {out.seconds:.0f} |")


def print_list(mutants):
    for m in mutants:
        print(f"{m.name}\n    {m.file}: {m.original!r}\n      -> {m.replacement!r}\n    breaks: {m.breaks}\n"
              f"    tests: {_tests_label(m)}")


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("names", nargs="*", help="mutants to run (default: all)")
    ap.add_argument("--list", action="store_true", help="print the mutants and check their texts; run nothing")
    ap.add_argument("--python", default=sys.executable, help="the interpreter with bpy that runs the tests")
    ap.add_argument("--timeout", type=int, default=TIMEOUT, help="seconds per mutant")
    ap.add_argument("--baseline", action="store_true",
                    help="run each mutant's tests without the mutant (they must all pass)")
    ap.add_argument("--markdown", action="store_true",
                    help="end with the table in Markdown (mutant, what it breaks, caught by), as in docs/testing.md")
    ap.add_argument("-v", "--verbose", action="store_true", help="print each run's pytest output")
    args = ap.parse_args(argv)
    names = {m.name for m in MUTANTS}
    if len(names) != len(MUTANTS):
        raise SystemExit("two mutants share a name")
    unknown = set(args.names) - names
    if unknown:
        raise SystemExit(f"unknown mutants: {', '.join(sorted(unknown))}")
    chosen = [m for m in MUTANTS if not args.names or m.name in args.names]
    for m in chosen:
        check(m)
    if args.list:
        print_list(chosen)
        return 0
    return run_all(chosen, args) if not args.baseline else run_baseline(chosen, args)


def run_all(chosen, args):
    """Run each mutant; print the table and return 1 when one survives."""
    rows = []
    print(f"{'mutant':28} {'tests':58} {'result':9} {'s':>5}", flush=True)
    for m in chosen:
        out = run_one(m, args.python, args.timeout, args.verbose)
        rows.append((m, out))
        print(f"{m.name:28} {_tests_label(m):58} {'caught' if out.caught else 'SURVIVED':9} {out.seconds:5.0f}  "
              f"{out.failed or out.summary}", flush=True)
    survived = [m.name for m, out in rows if not out.caught]
    print(f"\n{len(rows) - len(survived)} of {len(rows)} caught" +
          (f"; survived: {', '.join(survived)}" if survived else ""))
    if args.markdown:
        print_markdown(rows)
    return 1 if survived else 0


def run_baseline(chosen, args):
    """Run each distinct test selection of the mutants once without a mutant; return 1 when one fails."""
    seen, failed = {}, []
    for m in chosen:
        key = (m.tests, m.k)
        if key in seen:
            continue
        out = run_one(m, args.python, args.timeout, args.verbose, baseline=True)
        seen[key] = out.caught
        print(f"{_tests_label(m):58} {'FAILS' if out.caught else 'passes':7} {out.seconds:5.0f}  "
              f"{out.failed or out.summary}", flush=True)
        if out.caught:
            failed.append(_tests_label(m))
    print(f"\n{len(seen) - len(failed)} of {len(seen)} test selections pass without a mutant")
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())

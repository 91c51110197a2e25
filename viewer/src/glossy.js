// The glossy layer of a PRT material (docs/gltf.md, "Glossy"): the file's fitted parameters, shaded per pixel as
// the add-on's nodes do (bake/shading/glossy.py; numpy reference bake/export/format.py shade_glossy). Nothing is
// fitted here: the polynomials come from the file.
//
// Per pixel, in Blender's frame: v towards the camera, mu = clamp(max(n.v, muMin), 0, 1), R = 2 (n.v) n - v;
//   P = max(sum_j sum_l g_l^j(mu) sum_m L_lm y_lm(d_j), 0), d_j = normalize(n + t_j(mu) (R - n)), g_0^j = 1/J;
//   the specular occlusion occ from the transfer's channel means (one zonal lobe); P occ (+ the surroundings'
//   light x (1 - occ) for interreflected bakes); the layers' split-sum albedo S(mu) x P; each split sun's GGX
//   highlight x its baked visibility; the diffuse under the dielectric layer x (1 - max S).
// Vertex bakes only: the occlusion's coefficients and the suns' transfer (channel means) are vertex attributes the
// rasteriser interpolates, as Blender interpolates the transfer attributes.
import * as THREE from 'three';

export const glossyShared = { on: { value: 1 } };

const DEG = 7;          // the env BRDF, lobe and occlusion polynomials: degree 6
const FDEG = 9;         // the Fresnel shape of the suns' highlights: degree 8

// GLTF (x, y, z) -> Blender (x, -z, y) with "yUp"; column-major for THREE.Matrix3.set (row-major arguments).
function toBlender(yUp) {
  const m = new THREE.Matrix3();
  if (yUp) m.set(1, 0, 0, 0, 0, -1, 0, 1, 0); else m.identity();
  return m;
}

// Clamped-cosine band weights (A_l / pi) (2l+1) / (4 pi) (sh.cosine_convolution_weights).
function bandWeights(n) {
  const A = new Array(n).fill(0);
  A[0] = Math.PI;
  if (n > 1) A[1] = 2 * Math.PI / 3;
  if (n > 2) A[2] = Math.PI / 4;
  for (let l = 2; l < n - 2; l += 2) A[l + 2] = -A[l] * (l - 1) / (l + 4);
  return A.map((a, l) => a / Math.PI * (2 * l + 1) / (4 * Math.PI));
}

const f = (x) => { const s = Number(x).toPrecision(9); return /[.eE]/.test(s) ? s : `${s}.0`; };

// One vertex-baked primitive's glossy part: the occlusion's coefficients and the suns' transfer (channel means) as
// vertex attributes on its geometry, interpolated by the rasteriser.
export function glossyVertex(t, geometry, yUp) {
  const g = t.glossy;
  const { values, K, nn, channels: C, count } = t;
  const mean = (v, i) => (C === 1 ? values[v * K + i] : (values[v * K + i] + values[v * K + nn + i] + values[v * K + 2 * nn + i]) / 3);
  const meanCol = (v, s) => (C === 1 ? values[v * K + nn + s] : (values[v * K + 3 * nn + 3 * s] + values[v * K + 3 * nn + 3 * s + 1] + values[v * K + 3 * nn + 3 * s + 2]) / 3);
  const occ = g.occlusion ? g.occlusion.order : 0, o2 = occ * occ;
  const suns = g.suns || [];
  const packed = (n, get, name) => {
    const names = [];
    for (let a = 0; 4 * a < n; a++) {
      const arr = new Float32Array(count * 4);
      for (let v = 0; v < count; v++) for (let k = 0; k < 4 && 4 * a + k < n; k++) arr[4 * v + k] = get(v, 4 * a + k);
      geometry.setAttribute(`${name}${a}`, new THREE.BufferAttribute(arr, 4));
      names.push(`${name}${a}`);
    }
    return names;
  };
  const attrs = [...packed(o2, mean, 'prtOcc'), ...packed(suns.length, (v, k) => meanCol(v, suns[k].column), 'prtSunT')];
  return glossyPart(g, yUp, {
    vertDecl: attrs.map((a) => `attribute vec4 ${a};\nvarying vec4 v_${a};`).join('\n'),
    vertMain: attrs.map((a) => `v_${a} = ${a};`).join(' '),
    fragDecl: attrs.map((a) => `varying vec4 v_${a};`).join('\n'),
    occ: (i) => `v_prtOcc${i >> 2}.${'xyzw'[i & 3]}`,
    sun: (k) => `v_prtSunT${k >> 2}.${'xyzw'[k & 3]}`,
    uniforms: {},
  });
}

// A light map's glossy part: ``occ(i)`` and ``sun(k)`` are GLSL expressions of the channel means at the pixel
// (the material's four-lookup interpolation of textures decoded once, docs/gltf.md "The lookup").
export function glossyTexel(g, yUp, occ, sun, uniforms, fragDecl) {
  return glossyPart(g, yUp, { vertDecl: '', vertMain: '', fragDecl, occ, sun, uniforms });
}

// The material's part: uniforms, GLSL and what relighting updates. ``src``: where the transfer's channel means come
// from (vertDecl, vertMain, fragDecl, occ(i), sun(k) expressions, uniforms).
function glossyPart(g, yUp, src) {
  const occ = g.occlusion ? g.occlusion.order : 0, o2 = occ * occ;
  const suns = g.suns || [];
  // Every polynomial in one vec4 array; offsets into it.
  const poly = [];
  const put = (c, n) => { const o = poly.length; for (let k = 0; k < n; k++) poly.push(c[k] ?? 0); return o; };
  const lobes = g.lobes.map((lobe) => ({ t: put(lobe.t, DEG), g: lobe.g.map((c) => put(c, DEG)) }));
  const layers = g.layers.map((ly) => ({ A: put(ly.A, DEG), B: put(ly.B, DEG), M: put(ly.M, DEG), F: put(ly.fresnel, FDEG),
    w: ly.weight, base: ly.f0 === 'baseColor', f0: ly.f0 === 'baseColor' ? [0, 0, 0] : ly.f0, Eavg: ly.Eavg, sAvg: ly.sAvg }));
  const occP = g.occlusion ? { t: put(g.occlusion.t, DEG), g: g.occlusion.g.map((c) => put(c, DEG)) } : null;
  while (poly.length % 4) poly.push(0);
  const n = g.order, J = lobes.length, S = suns.length;
  const uniforms = {
    gOn: glossyShared.on,
    gToBlender: { value: toBlender(yUp) },
    gL: { value: Array.from({ length: n * n }, () => new THREE.Vector3()) },
    gPoly: { value: Array.from({ length: poly.length / 4 }, (_, i) => new THREE.Vector4(...poly.slice(4 * i, 4 * i + 4))) },
    gSunDir: { value: suns.map((s) => new THREE.Vector3(...s.direction)) },
    gSunFlux: { value: suns.map(() => new THREE.Vector3()) },
    ...src.uniforms,
  };
  const maxN = Math.max(n, occ, 1);
  const vert = {
    decl: `${src.vertDecl}\nvarying vec3 vNormalW;\nvarying vec3 vPosW;`,
    main: `${src.vertMain} vNormalW = transpose(inverse(mat3(modelMatrix))) * normal; vPosW = (modelMatrix * vec4(position, 1.0)).xyz;`,
  };
  const P = (o, x) => `pv(${o}, ${x})`;
  const layerS = (ly, k) => `vec3 f0_${k} = ${ly.base ? 'base' : `vec3(${ly.f0.map(f).join(', ')})`};\n` +
    `  vec3 fss_${k} = f0_${k} + (1.0 - f0_${k}) * ${f(ly.sAvg)};\n` +
    `  vec3 fms_${k} = fss_${k} * ${f(ly.Eavg)} / (1.0 - fss_${k} * ${f(1 - ly.Eavg)});\n` +
    `  float M_${k} = ${P(ly.M, 'mu')};\n`;
  const frag = {
    decl: `${src.fragDecl}
varying vec3 vNormalW;
varying vec3 vPosW;
uniform float gOn;
uniform mat3 gToBlender;
uniform vec3 gL[${n * n}];
uniform vec4 gPoly[${poly.length / 4}];
${S ? `uniform vec3 gSunDir[${S}];\nuniform vec3 gSunFlux[${S}];` : ''}
float Ysh[${maxN * maxN}];
float gp(int i) { return gPoly[i >> 2][i & 3]; }
float pv(int o, float x) { float a = gp(o + 6); for (int k = 5; k >= 0; k--) a = a * x + gp(o + k); return a; }
float pv8(int o, float x) { float a = gp(o + 8); for (int k = 7; k >= 0; k--) a = a * x + gp(o + k); return a; }
// The real SH basis with the Condon-Shortley phase (sh/basis.py) up to order N at unit d, into Ysh.
void shEval(vec3 d, int N) {
  float pmm = 0.28209479177387814, cm = 1.0, sm = 0.0;
  for (int m = 0; m < ${maxN}; m++) {
    if (m >= N) break;
    if (m > 0) { pmm *= -sqrt(float(2 * m + 1) / float(2 * m)); float c2 = cm * d.x - sm * d.y; sm = cm * d.y + sm * d.x; cm = c2; }
    float p2 = 0.0, p1 = 0.0;
    for (int l = m; l < ${maxN}; l++) {
      if (l >= N) break;
      float p, fl = float(l), fm = float(m);
      if (l == m) p = pmm;
      else if (l == m + 1) p = sqrt(float(2 * m + 3)) * d.z * pmm;
      else p = sqrt((4.0 * fl * fl - 1.0) / (fl * fl - fm * fm)) * (d.z * p1 - sqrt(((fl - 1.0) * (fl - 1.0) - fm * fm) / (4.0 * (fl - 1.0) * (fl - 1.0) - 1.0)) * p2);
      p2 = p1; p1 = p;
      int i = l * (l + 1);
      if (m == 0) Ysh[i] = p; else { Ysh[i + m] = 1.4142135623730951 * p * cm; Ysh[i - m] = 1.4142135623730951 * p * sm; }
    }
  }
}
float smithLambda(float c, float a2) { return 0.5 * (sqrt(1.0 + a2 * (1.0 / (max(c, 1e-4) * max(c, 1e-4)) - 1.0)) - 1.0); }
`,
    // In main: base (RGB), lit (unclamped diffuse lighting), emit; writes color.
    main: `
  vec3 N = normalize(gToBlender * vNormalW);
  vec3 V = normalize(gToBlender * (cameraPosition - vPosW));
  float nv = dot(N, V);
  float mu = clamp(max(nv, ${f(g.muMin)}), 0.0, 1.0);
  vec3 R = 2.0 * nv * N - V;
  vec3 Pg = vec3(0.0);
${lobes.map((lb) => `  { vec3 d = normalize(N + ${P(lb.t, 'mu')} * (R - N)); shEval(d, ${n});
    Pg += ${f(1 / J)} * gL[0] * Ysh[0];
${lb.g.map((o, l) => `    { float gl = ${P(o, 'mu')}; vec3 s = vec3(0.0); for (int i = ${(l + 1) * (l + 1)}; i < ${(l + 2) * (l + 2)}; i++) s += gL[i] * Ysh[i]; Pg += gl * s; }`).join('\n')}
  }`).join('\n')}
  Pg = max(Pg, vec3(0.0));
  vec3 diffuseLit = max(lit, vec3(0.0)) + emit;
  vec3 direct = vec3(0.0), highlights = vec3(0.0);
  float a2 = ${f(g.roughness ** 4)};
${layers.map(layerS).join('')}
${suns.map((s, k) => `  { float T = ${src.sun(k)}; vec3 sd = gSunDir[${k}];
    float nd = dot(N, sd);
    float vis = clamp(${f(Math.PI)} * T / max(nd, 1e-3), 0.0, 1.0);
    ${s.bounced > 0 ? `vis = clamp((vis - ${f(s.bounced)}) / ${f(1 - s.bounced)}, 0.0, 1.0);` : ''}
    direct += gSunFlux[${k}] * (max(nd, 0.0) * vis / ${f(Math.PI)});
    vec3 Hh = normalize(V + sd);
    float ch = dot(N, Hh), vh = clamp(dot(V, Hh), 0.0, 1.0);
    float den = ch * ch * (a2 - 1.0) + 1.0;
    float D = a2 / ${f(Math.PI)} / (den * den);
    float lam = smithLambda(mu, a2) + smithLambda(max(nd, 0.0), a2);
    float spec = D / ((lam + 1.0) * 4.0 * mu) * vis * (nd > 0.0 ? 1.0 : 0.0);
    vec3 F = vec3(0.0);
${layers.map((ly, j) => `    F += ${f(ly.w)} * (f0_${j} + (1.0 - f0_${j}) * pv8(${ly.F}, vh)) * (1.0 + fms_${j} * M_${j});`).join('\n')}
    highlights += F * spec * gSunFlux[${k}]; }`).join('\n')}
${occP ? `  { vec3 d = normalize(N + ${P(occP.t, 'mu')} * (R - N)); shEval(d, ${occ});
    float T[${o2}];
${Array.from({ length: o2 }, (_, i) => `    T[${i}] = ${src.occ(i)};`).join('\n')}
    float c = clamp(dot(N, d), -1.0, 1.0);
    float Pl[${occ}]; Pl[0] = 1.0; ${occ > 1 ? 'Pl[1] = c;' : ''}
    for (int l = 2; l < ${occ}; l++) Pl[l] = (float(2 * l - 1) * c * Pl[l - 1] - float(l - 1) * Pl[l - 2]) / float(l);
    float num = T[0] * Ysh[0], dn = ${f(bandWeights(occ)[0])};
${Array.from({ length: occ - 1 }, (_, k) => { const l = k + 1; return `    { float gl = ${P(occP.g[k], 'mu')}; float s = 0.0; for (int i = ${l * l}; i < ${(l + 1) * (l + 1)}; i++) s += T[i] * Ysh[i]; num += gl * s; dn += gl * ${f(bandWeights(occ)[l])} * Pl[${l}]; }`; }).join('\n')}
    float o = clamp(num / max(dn, 1e-4), 0.0, 1.0);
    Pg = ${g.fillOccluded ? 'Pg * o + max(diffuseLit - direct, vec3(0.0)) * (1.0 - o)' : 'Pg * o'}; }` : ''}
  vec3 specular = highlights;
  float weight = 0.0;
${layers.map((ly, j) => `  { vec3 S = (f0_${j} * ${P(ly.A, 'mu')} + ${P(ly.B, 'mu')}) * (1.0 + fms_${j} * M_${j});
    specular += ${f(ly.w)} * S * Pg;
    ${ly.base ? '' : `weight += ${f(ly.w)} * clamp(1.0 - max(S.r, max(S.g, S.b)), 0.0, 1.0);`} }`).join('\n')}
  if (gOn != 0.0) color = base * diffuseLit * weight + specular;
`,
  };
  return {
    uniforms, vert, frag,
    relight(L, F) {       // the current lighting (flat n_L*n_L*3) and the columns' fluxes (flat)
      uniforms.gL.value.forEach((v, i) => v.set(L[3 * i] || 0, L[3 * i + 1] || 0, L[3 * i + 2] || 0));
      suns.forEach((s, k) => uniforms.gSunFlux.value[k].set(F[3 * s.column] || 0, F[3 * s.column + 1] || 0, F[3 * s.column + 2] || 0));
    },
  };
}

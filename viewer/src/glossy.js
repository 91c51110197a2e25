// The glossy layer of a PRT material (docs/gltf.md, "Glossy"): the file's fitted parameters, shaded per pixel as
// the add-on's nodes do (bake/shading/glossy.py; numpy reference bake/export/format.py shade_glossy). Nothing is
// fitted here: the polynomials come from the file.
//
// Per pixel, in Blender's frame: v towards the camera, mu = clamp(max(n.v, muMin), 0, 1), R = 2 (n.v) n - v;
//   P = max(sum_j sum_l g_l^j(mu) sum_m L_lm y_lm(d_j), 0), d_j = normalize(n + t_j(mu) (R - n)), g_0^j = 1/J;
//   the specular occlusion occ from the transfer's channel means (one zonal lobe); P occ (+ the surroundings'
//   light x (1 - occ) for interreflected bakes); the layers' split-sum albedo S(mu) x P; each split sun's GGX
//   highlight x its baked visibility; the diffuse under the dielectric layer x (1 - max S).
// The transfer's channel means it reads (the occlusion's coefficients, the suns' columns): vertex attributes the
// rasteriser interpolates (vertex bakes, as Blender interpolates the transfer attributes), or per-texel float
// textures read with the light map's lookup (glossyTexel, made by shading.js' TexelPrim).
import * as THREE from 'three';

// The glossy layer on or off for every material that has one: a compile-time define (GLOSSY), so that off costs
// nothing (a branch on a uniform still ran the whole part in software WebGL).
export const glossyShared = {
  on: true,
  materials: new Set(),
  set(on) {
    this.on = !!on;
    for (const m of this.materials) {
      if (this.on) m.defines.GLOSSY = ''; else delete m.defines.GLOSSY;
      m.needsUpdate = true;
    }
  },
};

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

const range = (a, b) => Array.from({ length: Math.max(b - a, 0) }, (_, i) => a + i);

// sum_k c[k] x^k (lowest first) as a GLSL expression with the coefficients as literals (Horner).
function horner(c, x) {
  let e = f(c[c.length - 1] ?? 0);
  for (let k = c.length - 2; k >= 0; k--) e = `${e} * ${x} + ${f(c[k])}`.replace(/^/, '(') + ')';
  return e;
}

// GLSL declaring float <name>_i, i < n*n: the real SH basis with the Condon-Shortley phase (sh/basis.py) at the
// unit vector <d>, unrolled: the associated Legendre recurrence in z with its constants, cos / sin (m phi) sin^m
// as the real and imaginary parts of (x + i y)^m.
function shCode(n, d, name) {
  const out = [];
  let kmm = 0.28209479177387814;
  for (let m = 0; m < n; m++) {
    if (m > 0) {
      kmm *= -Math.sqrt((2 * m + 1) / (2 * m));
      out.push(m === 1 ? `float ${name}c1 = ${d}.x, ${name}s1 = ${d}.y;`
        : `float ${name}c${m} = ${name}c${m - 1} * ${d}.x - ${name}s${m - 1} * ${d}.y, ${name}s${m} = ${name}c${m - 1} * ${d}.y + ${name}s${m - 1} * ${d}.x;`);
    }
    for (let l = m; l < n; l++) {
      const p = `${name}p${l}_${m}`;
      if (l === m) out.push(`float ${p} = ${f(kmm)};`);
      else if (l === m + 1) out.push(`float ${p} = ${f(Math.sqrt(2 * m + 3) * kmm)} * ${d}.z;`);
      else {
        const a = Math.sqrt((4 * l * l - 1) / (l * l - m * m));
        const b = Math.sqrt(((l - 1) ** 2 - m * m) / (4 * (l - 1) ** 2 - 1));
        out.push(`float ${p} = ${f(a)} * ${d}.z * ${name}p${l - 1}_${m} - ${f(a * b)} * ${name}p${l - 2}_${m};`);
      }
      const i = l * (l + 1);
      if (m === 0) out.push(`float ${name}_${i} = ${p};`);
      else out.push(`float ${name}_${i + m} = ${f(Math.SQRT2)} * ${p} * ${name}c${m}; float ${name}_${i - m} = ${f(Math.SQRT2)} * ${p} * ${name}s${m};`);
    }
  }
  return out.map((x) => `    ${x}`).join('\n');
}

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
// from (vertDecl, vertMain, fragDecl, occ(i), sun(k) expressions, uniforms). The program is straight-line code
// with the file's numbers as literals (Horner polynomials, the SH basis unrolled): software WebGL runs arrays with
// computed indices many times slower.
function glossyPart(g, yUp, src) {
  const occ = g.occlusion ? g.occlusion.order : 0;
  const suns = g.suns || [];
  const n = g.order, J = g.lobes.length, S = suns.length;
  const uniforms = {
    gToBlender: { value: toBlender(yUp) },
    gL: { value: Array.from({ length: n * n }, () => new THREE.Vector3()) },
    gSunDir: { value: suns.map((s) => new THREE.Vector3(...s.direction)) },
    gSunFlux: { value: suns.map(() => new THREE.Vector3()) },
    ...src.uniforms,
  };
  const vert = {
    decl: `${src.vertDecl}\nvarying vec3 vNormalW;\nvarying vec3 vPosW;`,
    main: `${src.vertMain} vNormalW = transpose(inverse(mat3(modelMatrix))) * normal; vPosW = (modelMatrix * vec4(position, 1.0)).xyz;`,
  };
  const layers = g.layers.map((ly) => ({ ...ly, base: ly.f0 === 'baseColor' }));
  const layerS = (ly, k) => `  vec3 f0_${k} = ${ly.base ? 'base' : `vec3(${ly.f0.map(f).join(', ')})`};
  vec3 fss_${k} = f0_${k} + (1.0 - f0_${k}) * ${f(ly.sAvg)};
  vec3 fms_${k} = fss_${k} * ${f(ly.Eavg)} / (1.0 - fss_${k} * ${f(1 - ly.Eavg)});
  float M_${k} = ${horner(ly.M, 'mu')};\n`;
  const lobe = (lb, j) => `  { vec3 d = normalize(N + (${horner(lb.t, 'mu')}) * (R - N));
${shCode(n, 'd', `y${j}`)}
    Pg += ${f(1 / J)} * gL[0] * y${j}_0;
${lb.g.map((c, k) => { const l = k + 1; return `    Pg += (${horner(c, 'mu')}) * (${range(l * l, (l + 1) * (l + 1)).map((i) => `gL[${i}] * y${j}_${i}`).join(' + ')});`; }).join('\n')}
  }`;
  const sun = (s, k) => `  { float T = ${src.sun(k)}; vec3 sd = gSunDir[${k}];
    float nd = dot(N, sd);
    float vis = clamp(${f(Math.PI)} * T / max(nd, 1e-3), 0.0, 1.0);
    ${s.bounced > 0 ? `vis = clamp((vis - ${f(s.bounced)}) / ${f(1 - s.bounced)}, 0.0, 1.0);` : ''}
    direct += gSunFlux[${k}] * (max(nd, 0.0) * vis / ${f(Math.PI)});
    vec3 Hh = normalize(V + sd);
    float ch = dot(N, Hh), vh = clamp(dot(V, Hh), 0.0, 1.0);
    float den = ch * ch * (a2 - 1.0) + 1.0;
    float D = a2 / ${f(Math.PI)} / (den * den);
    float lam = lamV + smithLambda(max(nd, 0.0), a2);
    float spec = D / ((lam + 1.0) * 4.0 * mu) * vis * (nd > 0.0 ? 1.0 : 0.0);
    vec3 F = vec3(0.0);
${layers.map((ly, j) => `    F += ${f(ly.weight)} * (f0_${j} + (1.0 - f0_${j}) * (${horner(ly.fresnel, 'vh')})) * (1.0 + fms_${j} * M_${j});`).join('\n')}
    highlights += F * spec * gSunFlux[${k}]; }`;
  const w = bandWeights(occ);
  const occlusion = () => `  { vec3 d = normalize(N + (${horner(g.occlusion.t, 'mu')}) * (R - N));
${shCode(occ, 'd', 'yo')}
    float c = clamp(dot(N, d), -1.0, 1.0);
    float P0 = 1.0${occ > 1 ? ', P1 = c' : ''};
${range(2, occ).map((l) => `    float P${l} = (${f(2 * l - 1)} * c * P${l - 1} - ${f(l - 1)} * P${l - 2}) / ${f(l)};`).join('\n')}
    float num = (${src.occ(0)}) * yo_0, dn = ${f(w[0])};
${g.occlusion.g.map((cf, k) => { const l = k + 1; return `    { float gl = ${horner(cf, 'mu')}; num += gl * (${range(l * l, (l + 1) * (l + 1)).map((i) => `(${src.occ(i)}) * yo_${i}`).join(' + ')}); dn += gl * ${f(w[l])} * P${l}; }`; }).join('\n')}
    float o = clamp(num / max(dn, 1e-4), 0.0, 1.0);
    Pg = ${g.fillOccluded ? 'Pg * o + max(diffuseLit - direct, vec3(0.0)) * (1.0 - o)' : 'Pg * o'}; }`;
  const frag = {
    decl: `${src.fragDecl}
varying vec3 vNormalW;
varying vec3 vPosW;
uniform mat3 gToBlender;
uniform vec3 gL[${n * n}];
${S ? `uniform vec3 gSunDir[${S}];\nuniform vec3 gSunFlux[${S}];` : ''}
float smithLambda(float c, float a2) { return 0.5 * (sqrt(1.0 + a2 * (1.0 / (max(c, 1e-4) * max(c, 1e-4)) - 1.0)) - 1.0); }
`,
    // In main: base (RGB), lit (unclamped diffuse lighting), emit; replaces color.
    main: `  {
  vec3 N = normalize(gToBlender * vNormalW);
  vec3 V = normalize(gToBlender * (cameraPosition - vPosW));
  float nv = dot(N, V);
  float mu = clamp(max(nv, ${f(g.muMin)}), 0.0, 1.0);
  vec3 R = 2.0 * nv * N - V;
  vec3 Pg = vec3(0.0);
${g.lobes.map(lobe).join('\n')}
  Pg = max(Pg, vec3(0.0));
  vec3 diffuseLit = max(lit, vec3(0.0)) + emit;
  vec3 direct = vec3(0.0), highlights = vec3(0.0);
  float a2 = ${f(g.roughness ** 4)};
  float lamV = smithLambda(mu, a2);
${layers.map(layerS).join('')}
${suns.map(sun).join('\n')}
${g.occlusion ? occlusion() : ''}
  vec3 specular = highlights;
  float weight = 0.0;
${layers.map((ly, j) => `  { vec3 S = (f0_${j} * (${horner(ly.A, 'mu')}) + (${horner(ly.B, 'mu')})) * (1.0 + fms_${j} * M_${j});
    specular += ${f(ly.weight)} * S * Pg;
    ${ly.base ? '' : `weight += ${f(ly.weight)} * clamp(1.0 - max(S.r, max(S.g, S.b)), 0.0, 1.0);`} }`).join('\n')}
  color = base * diffuseLit * weight + specular;
  }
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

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

// The glossy layer on or off for every material that has one, and how its lobes are shaded: compile-time defines
// (GLOSSY, GLOSSY_EXACT), so that off costs nothing (a branch on a uniform still ran the whole part in software
// WebGL). ``exact``: the lobes' SH evaluated per pixel (the reference); otherwise (the default) read from the lobe
// tables (LobeTable below), rebuilt when the lighting changes.
export const glossyShared = {
  on: true,
  exact: false,
  materials: new Set(),
  tables: new Map(),                 // one per distinct (order, muMin, lobes): materials with the same fit share it
  renderer: null,
  rot: { value: new THREE.Vector2(1, 0) },       // (cos, sin) of the viewer's rotation: the tables hold the unrotated lighting
  mix: { value: new THREE.Vector2(1, 0) },       // the weights of the tables of the two daytime keys bracketing the frame
  turn: 0,                                       // test hook: an extra turn (radians) of the table lookups only
  invalidate() { for (const t of this.tables.values()) t.stale = true; },   // every table rebuilt at its next use
  // A new file: its materials and tables only (another file's table of the same fit holds another lighting).
  reset() {
    for (const t of this.tables.values()) t.targets.forEach((target) => target.dispose());
    this.tables.clear();
    this.materials.clear();
  },
  set(on, exact = this.exact) {
    this.on = !!on;
    this.exact = !!exact;
    for (const m of this.materials) {
      if (this.on) m.defines.GLOSSY = ''; else delete m.defines.GLOSSY;
      if (this.exact) m.defines.GLOSSY_EXACT = ''; else delete m.defines.GLOSSY_EXACT;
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

// The lobe tables: per distinct fit (order, muMin, lobes), P_j(d, mu) = L_0 y_0(d) / J + sum_{l>=1} g_l^j(mu)
// sum_m L_lm y_lm(d), the lobe-filtered radiance without the final clamp, for the unrotated lighting, in a float
// texture: for each lobe j (rows) and each of K view cosines mu_k = muMin + (k / (K - 1))^2 (1 - muMin) (columns:
// denser at grazing views, where the lobes' band factors and directions change fastest) an
// octahedral map of the directions d (Blender's frame), D x D texels plus a one-texel border holding the texels
// across the octahedral map's folded edges (so the GPU's bilinear filtering is continuous there). Per pixel: d
// turned back by the viewer's rotation (a rotation of the lighting about Z is one of the directions), two bilinear
// reads (the slices either side of the pixel's mu) mixed linearly; between two daytime keys the tables of both keys
// (the lighting is linear in them) mixed. A table is made in one GPU pass per lighting that is not a rotation of
// another: each daytime key's (kept; all made right after the first frame, prewarmGlossyTables) and a dropped
// HDRI's; so moving the rotation or the time of day makes none.
export const TABLE = { D: 64, K: 8 };

const OCT_DECODE = `vec3 gOctDecode(vec2 p) {
  if (abs(p.x) > 1.0) p = vec2(sign(p.x) * 2.0 - p.x, -p.y);      // the border: across the folded edges
  if (abs(p.y) > 1.0) p = vec2(-p.x, sign(p.y) * 2.0 - p.y);
  vec3 d = vec3(p, 1.0 - abs(p.x) - abs(p.y));
  if (d.z < 0.0) d.xy = (1.0 - abs(d.yx)) * vec2(d.x >= 0.0 ? 1.0 : -1.0, d.y >= 0.0 ? 1.0 : -1.0);
  return normalize(d);
}`;

class LobeTable {
  constructor(g) {
    this.g = g;
    this.n = g.order; this.J = g.lobes.length;
    this.D = TABLE.D; this.K = TABLE.K; this.TS = this.D + 2;
    this.width = this.TS * this.K; this.height = this.TS * this.J;
    this.uniforms = { gTabA: { value: null }, gTabB: { value: null } };
    this.targets = new Map();        // lighting id -> its table (each daytime key's kept; one other: a dropped HDRI)
    this.scene = null;
  }

  // GLSL for the materials: gLobe(table, d, slice k0, weight f, lobe j) (d unit, Blender's frame, unrotated).
  lookupCode() {
    const { D, K, TS } = this;
    return `#ifdef GLOSSY_FETCH
vec3 gBilinear(sampler2D T, vec2 xy) {     // xy in texels; the four texels' float values weighted in float
  vec2 p = xy - 0.5, i0 = floor(p), w = p - i0;
  ivec2 a = ivec2(i0);
  return mix(mix(texelFetch(T, a, 0).rgb, texelFetch(T, a + ivec2(1, 0), 0).rgb, w.x),
             mix(texelFetch(T, a + ivec2(0, 1), 0).rgb, texelFetch(T, a + ivec2(1, 1), 0).rgb, w.x), w.y);
}
#endif
vec3 gLobe(sampler2D T, vec3 d, float k0, float fk, float row) {
  d /= abs(d.x) + abs(d.y) + abs(d.z);
  vec2 p = d.z >= 0.0 ? d.xy : (1.0 - abs(d.yx)) * vec2(d.x >= 0.0 ? 1.0 : -1.0, d.y >= 0.0 ? 1.0 : -1.0);
  vec2 xy = vec2(k0, row) * ${f(TS)} + 1.0 + (p * 0.5 + 0.5) * ${f(D)};
#ifdef GLOSSY_FETCH
  return mix(gBilinear(T, xy), gBilinear(T, xy + vec2(${f(TS)}, 0.0)), fk);
#else
  vec2 uv = xy * vec2(${f(1 / this.width)}, ${f(1 / this.height)});
  return mix(texture(T, uv).rgb, texture(T, uv + vec2(${f(TS / this.width)}, 0.0)).rgb, fk);
#endif
}
// The slice pair for mu: k0 in [0, K - 2], fk the weight of k0 + 1.
vec2 gSlice(float mu) {
  float s = sqrt(clamp((mu - ${f(this.g.muMin)}) * ${f(1 / (1 - this.g.muMin))}, 0.0, 1.0)) * ${f(K - 1)};
  float k0 = min(floor(s), ${f(K - 2)});
  return vec2(k0, s - k0);
}`;
  }

  buildCode() {
    const { n, J, D, K, TS, g } = this;
    const lobe = (lb, j) => `  if (row ${j === J - 1 ? '>' : '<'} ${f(j === J - 1 ? j - 0.5 : j + 0.5)}) {
    P = ${f(1 / J)} * gL[0] * y_0;
${lb.g.map((c, k) => { const l = k + 1; return `    P += (${horner(c, 'mu')}) * (${range(l * l, (l + 1) * (l + 1)).map((i) => `gL[${i}] * y_${i}`).join(' + ')});`; }).join('\n')}
  }`;
    return `uniform vec3 gL[${n * n}];
${OCT_DECODE}
void main() {
  vec2 c = gl_FragCoord.xy;
  float k = floor(c.x / ${f(TS)}), row = floor(c.y / ${f(TS)});
  vec3 d = gOctDecode((c - vec2(k, row) * ${f(TS)} - 1.0) * ${f(2 / D)} - 1.0);
  float q = k * ${f(1 / (K - 1))};
  float mu = ${f(g.muMin)} + q * q * ${f(1 - g.muMin)};
${shCode(n, 'd', 'y')}
  vec3 P = vec3(0.0);
${(J === 1 ? [`  {\n    P = gL[0] * y_0;\n${g.lobes[0].g.map((c, k) => { const l = k + 1; return `    P += (${horner(c, 'mu')}) * (${range(l * l, (l + 1) * (l + 1)).map((i) => `gL[${i}] * y_${i}`).join(' + ')});`; }).join('\n')}\n  }`]
    : g.lobes.map(lobe)).join('\n')}
  gl_FragColor = vec4(P, 1.0);
}`;
  }

  setup(renderer) {
    this.type = renderer.extensions.has('OES_texture_float_linear') ? THREE.FloatType : THREE.HalfFloatType;
    this.L = { value: Array.from({ length: this.n * this.n }, () => new THREE.Vector3()) };
    const mat = new THREE.ShaderMaterial({ uniforms: { gL: this.L },
      vertexShader: 'void main() { gl_Position = vec4(position.xy, 0.0, 1.0); }',
      fragmentShader: this.buildCode(), depthTest: false, depthWrite: false });
    this.scene = new THREE.Scene();
    const m = new THREE.Mesh(new THREE.PlaneGeometry(2, 2), mat);
    m.frustumCulled = false;
    this.scene.add(m);
    this.camera = new THREE.OrthographicCamera(-1, 1, 1, -1, 0, 1);
  }

  // The table of the lighting ``id`` (its unrotated coefficients from coeffs()), built by one pass when missing:
  // [texture, whether it was built now].
  table(renderer, id, coeffs) {
    if (this.stale) { this.targets.forEach((t) => t.dispose()); this.targets.clear(); this.stale = false; }
    let t = this.targets.get(id);
    if (t) return [t.texture, false];
    if (!this.scene) this.setup(renderer);
    if (!id.startsWith('key')) {                       // keep the keys' tables, drop an older HDRI's
      for (const [k, old] of this.targets) if (!k.startsWith('key')) { old.dispose(); this.targets.delete(k); }
    }
    t = new THREE.WebGLRenderTarget(this.width, this.height, { type: this.type, format: THREE.RGBAFormat,
      minFilter: THREE.LinearFilter, magFilter: THREE.LinearFilter, depthBuffer: false, generateMipmaps: false });
    const L = coeffs();
    this.L.value.forEach((v, i) => v.set(L[3 * i] || 0, L[3 * i + 1] || 0, L[3 * i + 2] || 0));
    const prev = renderer.getRenderTarget();
    renderer.setRenderTarget(t);
    renderer.render(this.scene, this.camera);
    renderer.setRenderTarget(prev);
    this.targets.set(id, t);
    return [t.texture, true];
  }
}

// After the first frame (window.prt.settled): every daytime key's tables, so that moving the time of day never
// waits for one.
export function prewarmGlossyTables(renderer, lighting) {
  if (glossyShared.exact || !glossyShared.on || lighting.override) return;
  for (const t of glossyShared.tables.values()) {
    lighting.keys.forEach((key, i) => { if (lighting.keys.length > 1) t.table(renderer, `key${i}`, () => key.coeffs); });
  }
}

function lobeTable(g) {
  const key = JSON.stringify([g.order, g.muMin, g.lobes]);
  if (!glossyShared.tables.has(key)) glossyShared.tables.set(key, new LobeTable(g));
  return glossyShared.tables.get(key);
}

// Before the materials draw with a new lighting: the tables of the unrotated lighting (both daytime keys around the
// frame, or the one lighting), the keys' weights and the rotation. Returns the number of tables rebuilt.
export function updateGlossyTables(renderer, lighting) {
  const a = lighting.rotation + glossyShared.turn;
  glossyShared.rot.value.set(Math.cos(a), Math.sin(a));
  if (!glossyShared.tables.size || glossyShared.exact || !glossyShared.on) return 0;
  const br = lighting.bracket();
  let built = 0;
  let sources;
  if (br) {
    const keys = lighting.keys;
    sources = [[`key${br.i}`, () => keys[br.i].coeffs], [`key${br.i + 1}`, () => keys[br.i + 1].coeffs]];
    glossyShared.mix.value.set(1 - br.t, br.t);
  } else {
    const id = lighting.override ? `hdri${lighting.overrideVersion}` : 'base';     // without two keys: constant
    sources = [[id, () => lighting.unrotated().coeffs]];
    glossyShared.mix.value.set(1, 0);
  }
  for (const t of glossyShared.tables.values()) {
    const [a, builtA] = t.table(renderer, ...sources[0]);
    t.uniforms.gTabA.value = t.uniforms.gTabB.value = a;
    built += builtA;
    // The second key's table once it has weight (at a key the first alone).
    if (sources.length > 1 && glossyShared.mix.value.y !== 0) {
      const [b, builtB] = t.table(renderer, ...sources[1]);
      t.uniforms.gTabB.value = b;
      built += builtB;
    }
  }
  return built;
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
  // A relit bake's suns' gradients, summed under the fluxes on each relight (vertexFill) as the add-on does.
  const fill = g.sunGradients && g.sunGradients.summed && g.fillOccluded ? [0, 1, 2].map((a) => {
    const attr = new THREE.BufferAttribute(new Float32Array(count * 4), 4);
    attr.setUsage(THREE.DynamicDrawUsage);
    geometry.setAttribute(`prtFill${a}`, attr);
    attrs.push(`prtFill${a}`);
    return attr;
  }) : null;
  const part = glossyPart(g, yUp, {
    vertDecl: attrs.map((a) => `attribute vec4 ${a};\nvarying vec4 v_${a};`).join('\n'),
    vertMain: attrs.map((a) => `v_${a} = ${a};`).join(' '),
    fragDecl: attrs.map((a) => `varying vec4 v_${a};`).join('\n'),
    occ: (i) => `v_prtOcc${i >> 2}.${'xyzw'[i & 3]}`,
    sun: (k) => `v_prtSunT${k >> 2}.${'xyzw'[k & 3]}`,
    gradSum: fill ? { value: (c) => (c < 8 ? `v_prtFill${c >> 2}.${'xyzw'[c & 3]}` : 'v_prtFill2.w'),
      color: 'v_prtFill2.xyz' } : null,
    uniforms: {},
  });
  if (fill) {
    const relight = part.relight;
    part.relight = (L, F) => { vertexFill(t, F, fill); relight(L, F); };
  }
  return part;
}

// The relit glossy fill's gradient of every vertex under the columns' fluxes F (bake/store/vertex_store.py
// fill_values): the suns' gradients summed by their channel-mean flux, and the color of that sum.
function vertexFill(t, F, attrs) {
  const sg = t.glossy.sunGradients;
  const S = sg.columns, per = sg.values || 4;
  const k0 = t.channels * (t.nn + t.suns) + (t.emission ? 3 : 0);
  const [a0, a1, a2] = attrs.map((a) => a.array);
  const tot = new Float64Array(9);
  for (let v = 0; v < t.count; v++) {
    tot.fill(0);
    let weight = 0, cr = 0, cg = 0, cb = 0;
    for (let s = 0; s < S; s++) {
      const grey = (F[3 * s] + F[3 * s + 1] + F[3 * s + 2]) / 3;
      let size = 0;
      for (let k = 0; k < per; k++) {
        const b = t.values[v * t.K + k0 + per * s + k];
        tot[k] += b * grey; size += b * b;
      }
      size = Math.sqrt(size);
      weight += size * grey; cr += size * F[3 * s]; cg += size * F[3 * s + 1]; cb += size * F[3 * s + 2];
    }
    const c = weight > 0 ? [cr / weight, cg / weight, cb / weight] : [1, 1, 1];
    a0.set([tot[0], tot[1], tot[2], tot[3]], 4 * v);
    a1.set([tot[4], tot[5], tot[6], tot[7]], 4 * v);
    a2.set([c[0], c[1], c[2], tot[8]], 4 * v);
  }
  attrs.forEach((a) => { a.needsUpdate = true; });
}

// A light map's glossy part: ``occ(i)`` and ``sun(k)`` are GLSL expressions of the channel means at the pixel
// (the material's four-lookup interpolation of textures decoded once, docs/gltf.md "The lookup").
export function glossyTexel(g, yUp, occ, sun, uniforms, fragDecl, grad) {
  return glossyPart(g, yUp, { vertDecl: '', vertMain: '', fragDecl, occ, sun, uniforms, grad });
}

// The material's part: uniforms, GLSL and what relighting updates. ``src``: where the transfer's channel means come
// from (vertDecl, vertMain, fragDecl, occ(i), sun(k) expressions, uniforms). The program is straight-line code
// with the file's numbers as literals (Horner polynomials, the SH basis unrolled): software WebGL runs arrays with
// computed indices many times slower.
function glossyPart(g, yUp, src) {
  const occ = g.occlusion ? g.occlusion.order : 0;
  const suns = g.suns || [];
  const n = g.order, J = g.lobes.length, S = suns.length;
  const table = lobeTable(g);
  const uniforms = {
    ...table.uniforms, gRot: glossyShared.rot, gMix: glossyShared.mix,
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
  // The table's lobes (the default): the direction, turned back by the viewer's rotation, and two or four reads.
  const fastLobe = (lb, j) => `  { vec3 d = normalize(N + (${horner(lb.t, 'mu')}) * (R - N));
    d = vec3(gRot.x * d.x + gRot.y * d.y, gRot.x * d.y - gRot.y * d.x, d.z);
    Pg += gMix.x * gLobe(gTabA, d, gk.x, gk.y, ${f(j)});
    if (gMix.y != 0.0) Pg += gMix.y * gLobe(gTabB, d, gk.x, gk.y, ${f(j)}); }`;
  // The exact lobes (?glossy=exact): the SH basis at each lobe's direction, per pixel.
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
    vec3 around = max(diffuseLit - direct, vec3(0.0));
${gradients()}
    Pg = ${g.fillOccluded ? 'Pg * o + around * (1.0 - o)' : 'Pg * o'}; }`;
  // A light map's sun gradients (docs/gltf.md "Glossy"): the surroundings' light about the occlusion lobe's d.
  const gradients = () => {
    // Relit vertices (src.gradSum): one gradient, the suns' sum, in its own color; light maps: one per sun.
    const G = g.sunGradients && src.gradSum ? 1 : g.sunGradients && src.grad ? g.sunGradients.columns : 0;
    if (!G || !g.fillOccluded) return '';
    const v = src.gradSum ? (s, c) => src.gradSum.value(c) : (s, c) => src.grad(s, c);
    const flux = (s) => (src.gradSum ? src.gradSum.color : `gSunFlux[${s}]`);
    // With the tangent-plane quadratic (values 4..8: Q_xx, Q_yy, Q_xy, Q_xz, Q_yz): + q R^T Q R.
    const quad = g.sunGradients.q ? `    float q = ${horner(g.sunGradients.q, 'mu')};
      vec3 qa = vec3(R.x * R.x - R.z * R.z, R.y * R.y - R.z * R.z, 2.0 * R.x * R.y); vec2 qb = 2.0 * R.z * R.xy;\n` : '';
    const quadTerm = (s) => (g.sunGradients.q ? ` + q * (dot(vec3(${v(s, 4)}, ${v(s, 5)}, ${v(s, 6)}), qa) + dot(vec2(${v(s, 7)}, ${v(s, 8)}), qb))` : '');
    return `    { float g1 = ${horner(g.sunGradients.g1, 'mu')}; float gn = g1 * dot(d, N) - ${f(2 / 3)}; vec3 add = vec3(0.0);
${quad}${range(0, G).map((s) => `      add += ${flux(s)} * (g1 * dot(vec3(${v(s, 0)}, ${v(s, 1)}, ${v(s, 2)}), d) + (${v(s, 3)}) * gn${quadTerm(s)});`).join('\n')}
      around = max(around + add, vec3(0.0)); }`;
  };
  const frag = {
    decl: `${src.fragDecl}
varying vec3 vNormalW;
varying vec3 vPosW;
uniform mat3 gToBlender;
uniform vec3 gL[${n * n}];
uniform sampler2D gTabA;
uniform sampler2D gTabB;
uniform vec2 gRot;
uniform vec2 gMix;
${table.lookupCode()}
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
#ifdef GLOSSY_EXACT
${g.lobes.map(lobe).join('\n')}
#else
  vec2 gk = gSlice(mu);
${g.lobes.map(fastLobe).join('\n')}
#endif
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

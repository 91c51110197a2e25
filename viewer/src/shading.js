// The PRT materials in three.js: albedo * (max(transfer . L + suns, 0) + emitted) + own emission, as the add-on's
// "PRT Transfer" groups compute it (bake/shading/material.py), output linear -> sRGB.
//
// Vertex bakes: the lighting per vertex (the dot product, unclamped) is computed on the CPU whenever the lighting
// changes (the add-on's "relit" layout does the same) into a vec3 attribute; the rasteriser interpolates it as
// Blender interpolates the attributes (the dot product is linear, so interpolating either is the same), the
// fragment shader clamps at 0. Light maps: the lighting per texel is computed on the GPU into a float render target
// of the light map's size whenever the lighting changes; the fragment shader reads it with four Closest lookups
// interpolated bilinearly, as the add-on's Eevee output reads the atlases (docs/design.md, "Light maps").
import * as THREE from 'three';
import { columnFluxes } from './lighting.js';
import { loadImage } from './format.js';
import { glossyShared, glossyTexel, glossyVertex, prewarmGlossyTables, updateGlossyTables } from './glossy.js';

const VERT = /* glsl */ `
attribute vec3 prtLit;
attribute vec3 prtEmit;
varying vec3 vLit;
varying vec3 vEmit;
varying vec2 vUv;
varying vec2 vLmUv;
varying vec3 vColor;
//GLOSSY_VDECL
void main() {
  vLit = vec3(0.0); vEmit = vec3(0.0); vColor = vec3(1.0);
#ifdef USE_COLOR
  vColor = color.rgb;          // COLOR_0 (linear): part of the albedo in glTF
#endif
#ifdef VERTEX_BAKE
  vLit = prtLit; vEmit = prtEmit;
#endif
#ifdef USE_MAP
  vUv = (mapTransform * vec3(MAP_UV, 1.0)).xy;
#endif
#ifdef LIGHT_MAP
  vLmUv = LM_UV;
#endif
  gl_Position = projectionMatrix * modelViewMatrix * vec4(position, 1.0);
  //GLOSSY_VMAIN
}`;

const FRAG = /* glsl */ `
varying vec3 vLit;
varying vec3 vEmit;
varying vec2 vUv;
varying vec2 vLmUv;
varying vec3 vColor;
uniform vec3 albedo;
uniform float exposure;
uniform vec3 ownEmission;
#ifdef USE_MAP
uniform sampler2D map;
#endif
//GLOSSY_DECL
#ifdef LIGHT_MAP
uniform sampler2D lightTex;   // RGBA32F: the lighting per texel (unclamped); texel (i, j) = tile texel (i, j)
uniform sampler2D lightTexB;  // between two daytime keys: each key's lighting, blended with lightMix
uniform vec2 lightMix;
uniform vec2 lightSize;
#ifdef EDGES
uniform vec2 edgeSize;        // the sun-edge corrections (decoded once, 4 columns per texture) at F x the resolution
uniform vec3 edgeF[EDGES];    // their columns' fluxes
//EDGE_SAMPLERS
#endif
#ifdef LM_EMISSION
uniform sampler2D emitTex;
#endif
// Four nearest lookups interpolated (docs/gltf.md, "The lookup"), uv in Blender's convention.
vec4 bilerp4(sampler2D t, vec2 R, vec2 uv) {
#ifdef HW_BILINEAR
  // The float targets' own bilinear filtering between the same four texel centres (OES_texture_float_linear).
  return texture(t, clamp(uv, 0.5 / R, 1.0 - 0.5 / R));
#endif
  vec2 p = clamp(uv, 0.5 / R, 1.0 - 0.5 / R) * R - 0.5;
  vec2 i0 = floor(p), f = p - i0;
  ivec2 a = ivec2(i0), b = ivec2(min(i0 + 1.0, R - 1.0));
  vec4 c00 = texelFetch(t, ivec2(a.x, a.y), 0), c10 = texelFetch(t, ivec2(b.x, a.y), 0);
  vec4 c01 = texelFetch(t, ivec2(a.x, b.y), 0), c11 = texelFetch(t, ivec2(b.x, b.y), 0);
  return mix(mix(c00, c10, f.x), mix(c01, c11, f.x), f.y);
}
vec3 bilerp(sampler2D t, vec2 R, vec2 uv) { return bilerp4(t, R, uv).rgb; }
#endif
void main() {
  vec3 lit = vLit;
  vec3 emit = vEmit;
#ifdef LIGHT_MAP
  vec2 uv = vec2(vLmUv.x, 1.0 - vLmUv.y);    // glTF's v runs down, Blender's up
  lit = lightMix.x * bilerp(lightTex, lightSize, uv);
  if (lightMix.y != 0.0) lit += lightMix.y * bilerp(lightTexB, lightSize, uv);
#ifdef EDGES
  //EDGE_SUM
#endif
#ifdef LM_EMISSION
  emit = bilerp(emitTex, lightSize, uv);
#endif
#endif
  vec3 base = albedo * vColor;
#ifdef USE_MAP
  base *= texture(map, vUv).rgb;
#endif
  vec3 color = base * (max(lit, vec3(0.0)) + emit);
  //GLOSSY_MAIN
  gl_FragColor = vec4((color + ownEmission) * exposure, 1.0);
  #include <colorspace_fragment>
}`;

const UV_NAMES = ['uv', 'uv1', 'uv2', 'uv3'];

export const shared = { exposure: { value: 1 }, defaultMaterials: new Set() };

function prtMaterial(source, defines, extraUniforms = {}, edgeTiles = 0, glossy = null) {
  // A primitive without a material: the add-on's albedo 0.8 (Blender's default), not glTF's 1.0 (docs/gltf.md).
  const color = source?.color && !shared.defaultMaterials.has(source) ? source.color.clone()
    : new THREE.Color(0.8, 0.8, 0.8);
  const map = source?.map || null;
  const emission = source?.emissive ? source.emissive.clone().multiplyScalar(source.emissiveIntensity ?? 1)
    : new THREE.Color(0, 0, 0);
  const d = { ...defines };
  if (map) {
    d.USE_MAP = '';
    d.MAP_UV = UV_NAMES[map.channel || 0];
    if (map.channel) d[`USE_UV${map.channel}`] = '';
  }
  const mat = new THREE.ShaderMaterial({
    defines: d,
    uniforms: {
      albedo: { value: new THREE.Vector3(color.r, color.g, color.b) },
      ownEmission: { value: new THREE.Vector3(emission.r, emission.g, emission.b) },
      exposure: shared.exposure,
      map: { value: map },
      mapTransform: { value: map ? map.matrix : new THREE.Matrix3() },
      ...extraUniforms,
      ...(glossy ? glossy.uniforms : {}),
    },
    vertexShader: (map ? 'uniform mat3 mapTransform;\n' : '') + VERT.replace('//GLOSSY_VDECL', glossy ? glossy.vert.decl : '')
      .replace('//GLOSSY_VMAIN', glossy ? glossy.vert.main : ''),
    fragmentShader: FRAG.replace('//GLOSSY_DECL', glossy ? glossy.frag.decl : '')
      .replace('//GLOSSY_MAIN', glossy ? `#ifdef GLOSSY\n${glossy.frag.main}\n#endif` : '').replace('//EDGE_SAMPLERS', Array.from({ length: edgeTiles }, (_, j) =>
      `uniform sampler2D edgeTex${j};`).join('\n')).replace('//EDGE_SUM', Array.from({ length: edgeTiles }, (_, j) =>
      `{ vec4 d = bilerp4(edgeTex${j}, edgeSize, uv); ` + [0, 1, 2, 3].filter((k) => 4 * j + k < +defines.EDGES)
        .map((k) => `lit += d.${'xyzw'[k]} * edgeF[${4 * j + k}];`).join(' ') + ' }').join('\n')),
    side: source?.side ?? THREE.FrontSide,
    vertexColors: !!source?.vertexColors,
  });
  if (map) map.updateMatrix();
  if (glossy) {
    if (glossyShared.on) mat.defines.GLOSSY = '';
    if (glossyShared.exact) mat.defines.GLOSSY_EXACT = '';
    if (glossyShared.fetch) mat.defines.GLOSSY_FETCH = '';
    glossyShared.materials.add(mat);
  }
  mat.name = `${source?.name || 'material'} PRT`;
  return mat;
}

// One vertex-baked primitive: transfer (V x K float), channels 1 or 3, nn = order^2, suns, emission (3 values).
class VertexPrim {
  constructor(mesh, t) {
    this.mesh = mesh; this.t = t;
    const V = t.count;
    const g = mesh.geometry;
    this.lit = new THREE.BufferAttribute(new Float32Array(V * 3), 3);
    this.lit.setUsage(THREE.DynamicDrawUsage);
    const emit = new Float32Array(V * 3);
    if (t.emission) {
      const off = t.channels * t.nn + t.channels * t.suns;
      for (let v = 0; v < V; v++) for (let c = 0; c < 3; c++) emit[v * 3 + c] = t.values[v * t.K + off + c];
    }
    g.setAttribute('prtLit', this.lit);
    g.setAttribute('prtEmit', new THREE.BufferAttribute(emit, 3));
    // The glossy layer (docs/gltf.md, "Glossy"): its parameters from the file, shaded per pixel.
    this.glossy = t.glossy ? glossyVertex(t, g, t.yUp) : null;
    mesh.material = prtMaterial(mesh.material, { VERTEX_BAKE: '' }, {}, 0, this.glossy);
  }

  relight(lighting) {       // (current lighting)
    const { values, K, nn, channels, suns, count } = this.t;
    const L = lighting.coeffs, F = columnFluxes(this.t.columns, lighting.fluxes);
    const nc = Math.min(nn, L.length / 3);        // the common bands
    const out = this.lit.array;
    for (let v = 0; v < count; v++) {
      const o = v * K;
      let r = 0, g = 0, b = 0;
      if (channels === 1) {
        for (let i = 0; i < nc; i++) { const x = values[o + i]; r += x * L[3 * i]; g += x * L[3 * i + 1]; b += x * L[3 * i + 2]; }
        for (let s = 0; s < suns; s++) { const x = values[o + nn + s]; r += x * F[3 * s]; g += x * F[3 * s + 1]; b += x * F[3 * s + 2]; }
      } else {
        for (let i = 0; i < nc; i++) { r += values[o + i] * L[3 * i]; g += values[o + nn + i] * L[3 * i + 1]; b += values[o + 2 * nn + i] * L[3 * i + 2]; }
        const so = o + 3 * nn;
        for (let s = 0; s < suns; s++) { r += values[so + 3 * s] * F[3 * s]; g += values[so + 3 * s + 1] * F[3 * s + 1]; b += values[so + 3 * s + 2] * F[3 * s + 2]; }
      }
      out[3 * v] = r; out[3 * v + 1] = g; out[3 * v + 2] = b;
    }
    this.lit.needsUpdate = true;
    if (this.glossy) this.glossy.relight(L, F);
  }
}

export async function makeShading(renderer, gltf, ext, options = {}) {
  const prims = [];
  glossyShared.reset();
  shared.exposure.value = options.exposure ?? 1;
  gltf.scene.traverse((o) => {
    if (o.isMesh && o.material && !gltf.parser.associations.has(o.material)) shared.defaultMaterials.add(o.material);
  });
  const plain = [];
  for (const item of ext.primitives) {
    if (item.kind === 'vertex') prims.push(new VertexPrim(item.mesh, item));
    else if (item.kind === 'texel') prims.push(await TexelPrim.create(renderer, gltf.parser, item, options));
  }
  // Objects without PRT data: flat albedo under the lighting's band 0 (the average lighting), no shadows.
  const withPrt = new Set(ext.primitives.map((p) => p.mesh));
  gltf.scene.traverse((o) => {
    if (o.isMesh && !withPrt.has(o)) {
      o.material = prtMaterial(o.material, { VERTEX_BAKE: '' });
      const V = o.geometry.attributes.position.count;
      o.geometry.setAttribute('prtLit', new THREE.BufferAttribute(new Float32Array(V * 3), 3));
      o.geometry.setAttribute('prtEmit', new THREE.BufferAttribute(new Float32Array(V * 3), 3));
      plain.push(o);
    }
  });
  let version = -1, lastRotation = null;
  return {
    prims,
    update(lighting) {
      if (lighting.version === version) return false;
      version = lighting.version;
      const cur = lighting.current();
      const coeffs = cur.coeffs;
      const bracket = lighting.bracket();
      const rotationChanged = lastRotation !== null && lighting.rotation !== lastRotation;
      lastRotation = lighting.rotation;
      for (const p of prims) p.relight(p instanceof TexelPrim ? lighting : cur, cur, bracket, rotationChanged);
      // The glossy lobe tables (glossy.js), rebuilt only when the unrotated lighting changed: after the primitives,
      // whose first relighting makes the light maps' materials (and registers their tables).
      this.tablesBuilt = updateGlossyTables(renderer, lighting);
      // Unshadowed average: (1/pi) int L cos over the upper hemisphere of a flat patch ~ L_0 * y_0 (the ambient).
      for (const o of plain) {
        const a = o.geometry.attributes.prtLit;
        const k = 0.282095;
        for (let v = 0; v < a.count; v++) a.setXYZ(v, coeffs[0] * k, coeffs[1] * k, coeffs[2] * k);
        a.needsUpdate = true;
      }
      return true;
    },
    prewarm(lighting) {
      for (const p of prims) if (p.prepareRotation) p.prepareRotation(lighting);
      prewarmGlossyTables(renderer, lighting);
    },
    report() {
      return prims.map((p) => ({ name: p.mesh.name, kind: p.t.kind, order: p.t.order, channels: p.t.channels,
        suns: p.t.suns, count: p.t.count ?? p.t.resolution })).concat(plain.map((o) => ({ name: o.name, kind: 'plain' })));
    },
    summary() {
      const v = prims.filter((p) => p.t.kind === 'vertex').length, t = prims.length - v;
      return `${v} vertex-baked, ${t} light-mapped, ${plain.length} without PRT data`;
    },
  };
}

// A light-mapped primitive (docs/gltf.md, "Light maps"): the tiles' PNGs as data textures; relighting renders the
// lighting per texel (decode + dot product, unrolled per value) into a float target of R x R (or blends two keys'
// targets, or sums the texel's Z harmonics under a rotation: TexelPrim.relight); the sun-edge corrections are
// decoded once at F*R x F*R and the material multiplies them by their columns' fluxes; it reads both with the
// four-lookup interpolation.
class TexelPrim {
  static async create(renderer, parser, t, options) {
    const ids = new Set();
    for (const tile of [...t.tiles, ...(t.edges ? t.edges.tiles : [])]) {
      ids.add(tile.texture);
      if (tile.textureLow !== undefined) ids.add(tile.textureLow);
    }
    const textures = new Map();
    for (const id of ids) {
      const bmp = await loadImage(parser, id);
      const tex = new THREE.Texture(bmp);
      tex.flipY = false; tex.premultiplyAlpha = false; tex.colorSpace = THREE.NoColorSpace;
      tex.minFilter = tex.magFilter = THREE.NearestFilter; tex.generateMipmaps = false;
      tex.wrapS = tex.wrapT = THREE.ClampToEdgeWrapping;
      tex.needsUpdate = true;
      textures.set(id, { tex, height: bmp.height });
    }
    return new TexelPrim(renderer, t, textures, options);
  }

  constructor(renderer, t, textures, options = {}) {
    this.renderer = renderer; this.t = t; this.mesh = t.mesh;
    const R = t.resolution;
    const linear = options.filter !== 'fetch' && renderer.extensions.has('OES_texture_float_linear');
    const filter = linear ? THREE.LinearFilter : THREE.NearestFilter;
    const target = (n) => new THREE.WebGLRenderTarget(n, n, { type: THREE.FloatType, format: THREE.RGBAFormat,
      minFilter: filter, magFilter: filter, depthBuffer: false, generateMipmaps: false });
    this.camera = new THREE.OrthographicCamera(-1, 1, 1, -1, 0, 1);
    const texIds = [...textures.keys()];
    const samplerOf = (id) => `tex${texIds.indexOf(id)}`;
    const texUniforms = {};
    texIds.forEach((id, k) => { texUniforms[`tex${k}`] = { value: textures.get(id).tex }; });
    // value of tile `tile` at this texel: pixel (x + i, y + j), py from the bottom -> texelFetch row H-1-py. The
    // tiles' pixels, scales and offsets are uniforms, so light maps of one layout share their shader programs
    // (compiled once, not once per object).
    const where = new Map();
    const arrays = (tiles, name) => {
      tiles.forEach((tile, j) => where.set(tile, { name, j }));
      texUniforms[`${name}XY`] = { value: tiles.map((tl) => new THREE.Vector2(tl.x,
        textures.get(tl.texture).height - 1 - tl.y)) };
      texUniforms[`${name}Scale`] = { value: tiles.map((tl) => new THREE.Vector4(...tl.scale)) };
      texUniforms[`${name}Offset`] = { value: tiles.map((tl) => new THREE.Vector4(...tl.offset)) };
      return `uniform vec2 ${name}XY[${tiles.length}];\nuniform vec4 ${name}Scale[${tiles.length}];\n` +
        `uniform vec4 ${name}Offset[${tiles.length}];\n`;
    };
    const samplers = texIds.map((id, k) => `uniform sampler2D tex${k};`).join('\n') + '\n';
    const decls = samplers + arrays(t.tiles, 'tile');     // the lighting passes: the tiles only
    const edgeDecls = t.edges && t.edges.tiles.length ? samplers + arrays(t.edges.tiles, 'edge') : '';
    this.decls = decls;
    const fetch = (tile, v) => {
      const { name, j } = where.get(tile);
      const at = `ivec2(${name}XY[${j}]) + ivec2(ij.x, -ij.y)`;
      const sc = `${name}Scale[${j}]`, of = `${name}Offset[${j}]`;
      if (tile.encoding === 'U16') {
        return `vec4 ${v} = (floor(texelFetch(${samplerOf(tile.texture)}, ${at}, 0) * 255.0 + 0.5) * 256.0 + ` +
          `floor(texelFetch(${samplerOf(tile.textureLow)}, ${at}, 0) * 255.0 + 0.5)) / 65535.0 * ${sc} + ${of};`;
      }
      return `vec4 ${v} = floor(texelFetch(${samplerOf(tile.texture)}, ${at}, 0) * 255.0 + 0.5) / 255.0 * ${sc} + ${of};`;
    };
    const { nn, channels: C, suns: S, K } = t;
    this.nnL = 0;   // set at the first relight (the lighting's order)
    const quad = (fragment, uniforms) => {
      const mat = new THREE.ShaderMaterial({ uniforms,
        vertexShader: 'void main() { gl_Position = vec4(position.xy, 0.0, 1.0); }',
        fragmentShader: fragment, depthTest: false, depthWrite: false });
      const scene = new THREE.Scene();
      const m = new THREE.Mesh(new THREE.PlaneGeometry(2, 2), mat);
      m.frustumCulled = false;
      scene.add(m);
      return { scene, mat };
    };
    const comp = 'xyzw';
    this.build = (nnL) => {
      const nc = Math.min(nn, nnL);
      // The coarse lighting and (with emission) the emitted lighting per texel.
      const body = [], emitBody = [];
      t.tiles.forEach((tile, j) => {
        body.push(fetch(tile, `t${j}`));
        for (let k = 0; k < 4; k++) {
          const q = 4 * j + k, v = `t${j}.${comp[k]}`;
          if (q < C * nn) {
            const c = Math.floor(q / nn), i = q % nn;
            if (i >= nc) continue;
            body.push(C === 1 ? `lit += ${v} * L[${i}];` : `lit.${'xyz'[c]} += ${v} * L[${i}].${'xyz'[c]};`);
          } else if (q < C * (nn + S)) {
            const s = Math.floor((q - C * nn) / C), c = (q - C * nn) % C;
            body.push(C === 1 ? `lit += ${v} * F[${s}];` : `lit.${'xyz'[c]} += ${v} * F[${s}].${'xyz'[c]};`);
          } else if (t.emission && q < C * (nn + S) + 3) {
            emitBody.push(`lit.${'xyz'[q - C * (nn + S)]} += ${v};`);
          }
        }
      });
      const head = `${decls}\nuniform vec3 L[${Math.max(nc, 1)}];\nuniform vec3 F[${Math.max(S, 1)}];\n`;
      const fetches = (lines) => lines.filter((l) => l.startsWith('vec4'));
      const sums = (lines) => lines.filter((l) => !l.startsWith('vec4'));
      const main = (lines) => `${head}void main() {\n ivec2 ij = ivec2(gl_FragCoord.xy);\n vec3 lit = vec3(0.0);\n` +
        `${fetches(lines).join('\n')}\n${sums(lines).join('\n')}\n gl_FragColor = vec4(lit, 1.0);\n}`;
      const uniforms = { ...texUniforms, L: { value: Array.from({ length: Math.max(nc, 1) }, () => new THREE.Vector3()) },
        F: { value: Array.from({ length: Math.max(S, 1) }, () => new THREE.Vector3()) } };
      this.coarse = quad(main(body), uniforms);
      this.coarse.target = target(R);
      this.keyTargets = [target(R), target(R)];
      this.keyIds = [null, null];
      this.buildHarmonics(nc, quad, uniforms, fetch);
      const defines = { LIGHT_MAP: '', LM_UV: UV_NAMES[t.texCoord] };
      if (linear) defines.HW_BILINEAR = '';
      if (t.texCoord) defines[`USE_UV${t.texCoord}`] = '';
      const extra = { lightTex: { value: this.coarse.target.texture }, lightTexB: { value: this.coarse.target.texture },
        lightMix: { value: new THREE.Vector2(1, 0) }, lightSize: { value: new THREE.Vector2(R, R) } };
      this.extra = extra;
      if (t.emission && emitBody.length) {
        const e = quad(main([...fetches(body), ...emitBody]), uniforms);
        e.target = target(R);
        this.renderTo(e);
        defines.LM_EMISSION = '';
        extra.emitTex = { value: e.target.texture };
      }
      let edgeTiles = 0;
      if (t.edges && t.edges.tiles.length && S) {
        // Edge corrections: column s is tile s // 4, channel s % 4, at F*R. They do not depend on the lighting:
        // decoded once into float textures; the material multiplies them by the columns' fluxes.
        edgeTiles = t.edges.tiles.length;
        this.edgePasses = t.edges.tiles.map((tile, j) => {
          const pass = quad(`${edgeDecls}\nvoid main() {\n ivec2 ij = ivec2(gl_FragCoord.xy);\n ${fetch(tile, 'd')}\n` +
            ' gl_FragColor = d;\n}', texUniforms);
          pass.target = target(t.edges.resolution);
          this.renderTo(pass);
          extra[`edgeTex${j}`] = { value: pass.target.texture };
          return pass;
        });
        defines.EDGES = String(S);
        extra.edgeSize = { value: new THREE.Vector2(t.edges.resolution, t.edges.resolution) };
        extra.edgeF = uniforms.F;
      }
      this.uniforms = uniforms;
      this.glossy = t.glossy ? this.buildGlossy(quad, target, fetch, texUniforms, extra, edgeTiles > 0) : null;
      this.mesh.material = prtMaterial(this.source, defines, extra, edgeTiles, this.glossy);
    };
    this.source = t.mesh.material;
  }

  // The glossy layer's channel means per texel (docs/gltf.md, "Glossy"): the occlusion's coefficients and the glossy
  // suns' column transfer, decoded once into float targets (4 values each: they do not depend on the lighting);
  // the material reads them with the four-lookup interpolation, the suns' edge corrections added.
  buildGlossy(quad, target, fetch, texUniforms, extra, edges) {
    const t = this.t, g = t.glossy, { nn, channels: C } = t, R = t.resolution;
    const occ = g.occlusion ? g.occlusion.order : 0;
    const ref = (q) => `t${q >> 2}.${'xyzw'[q & 3]}`;
    const mean = (qs) => (qs.length === 1 ? ref(qs[0]) : `(${qs.map(ref).join(' + ')}) / ${qs.length}.0`);
    const chans = (first, stride) => Array.from({ length: C }, (_, c) => first + c * stride);
    const values = [];
    for (let i = 0; i < occ * occ; i++) values.push(C === 1 ? [i] : chans(i, nn));
    for (const sun of g.suns) values.push(C === 1 ? [nn + sun.column] : chans(3 * nn + 3 * sun.column, 1));
    const G = g.sunGradients ? g.sunGradients.columns : 0;      // per sun its values after the columns' values
    const per = g.sunGradients ? g.sunGradients.values || 4 : 0;
    for (let s = 0; s < G; s++) for (let c = 0; c < per; c++) values.push([C * (nn + t.suns) + per * s + c]);
    const names = [];
    for (let a = 0; 4 * a < values.length; a++) {
      const group = values.slice(4 * a, 4 * a + 4);
      const tiles = [...new Set(group.flat().map((q) => q >> 2))].sort((x, y) => x - y);
      const comps = [0, 1, 2, 3].map((k) => (k < group.length ? mean(group[k]) : '0.0'));
      const pass = quad(`${this.decls}\nvoid main() {\n ivec2 ij = ivec2(gl_FragCoord.xy);\n` +
        `${tiles.map((j) => fetch(t.tiles[j], `t${j}`)).join('\n')}\n gl_FragColor = vec4(${comps.join(', ')});\n}`,
      texUniforms);
      pass.target = target(R);
      this.renderTo(pass);
      names.push(`gTex${a}`);
      extra[`gTex${a}`] = { value: pass.target.texture };
    }
    const at = (k) => `gv${k >> 2}.${'xyzw'[k & 3]}`;
    const fragDecl = names.map((nm) => `uniform sampler2D ${nm};`).join('\n');
    // Each sampler read once per pixel into gv<a> by the part's first statement (its expressions read those).
    const reads = names.map((nm, a) => `vec4 gv${a} = bilerp4(${nm}, lightSize, uv);`).join(' ');
    const occExpr = (i) => at(i);
    const sunExpr = (k) => at(occ * occ + k) + (edges ? ` + bilerp4(edgeTex${g.suns[k].column >> 2}, edgeSize, uv).` +
      'xyzw'[g.suns[k].column & 3] : '');
    const gradExpr = (s, c) => at(occ * occ + g.suns.length + per * s + c);
    const part = glossyTexel(g, t.yUp, occExpr, sunExpr, {}, fragDecl, gradExpr);
    part.frag.main = `  ${reads}\n${part.frag.main}`;
    return part;
  }

  renderTo(pass, target = pass.target) {
    const r = this.renderer, prev = r.getRenderTarget();
    r.setRenderTarget(target);
    r.render(pass.scene, this.camera);
    r.setRenderTarget(prev);
  }

  // Rotation about Z acts on each band's pair (m, -m) alone (docs/gltf.md), so a texel's lighting under the
  // rotation a is H0 + sum_m cos(m a) P_m + sin(m a) Q_m, with H0 (the m = 0 terms and the columns), P_m and Q_m
  // dot products of the transfer with the unrotated lighting. They are computed once per lighting (2n-1 passes
  // over the texels, each reading only its coefficients); moving the rotation then costs one pass of 2n-1 reads.
  buildHarmonics(nc, quad, uniforms, fetch) {
    const t = this.t, R = t.resolution, { nn, channels: C, suns: S } = t;
    const n = Math.round(Math.sqrt(nc)), slots = 2 * n - 1;
    const maxTex = this.renderer.capabilities.maxTextures || 16;
    this.harmonics = null;
    if (slots > maxTex || n < 1) return;
    const comp = 'xyzw';
    const ref = (q) => `t${q >> 2}.${comp[q & 3]}`;
    const idx = (c, i) => (C === 1 ? i : c * nn + i);
    const passes = [];
    for (let m = 0; m < n; m++) {
      for (const part of m === 0 ? ['H'] : ['P', 'Q']) {
        const used = new Set(), sums = [];
        const T = (c, i) => { const q = idx(c, i); used.add(q >> 2); return ref(q); };
        const chans = C === 1 ? [null] : [0, 1, 2];
        for (const c of chans) {
          const cc = c === null ? 0 : c, dst = c === null ? 'lit' : `lit.${'xyz'[c]}`, sw = c === null ? '' : `.${'xyz'[c]}`;
          for (let l = m; l < n; l++) {
            const ip = l * l + l + m, im = l * l + l - m;
            if (part === 'H') sums.push(`${dst} += ${T(cc, ip)} * L[${ip}]${sw};`);
            else if (part === 'P') sums.push(`${dst} += ${T(cc, ip)} * L[${ip}]${sw} + ${T(cc, im)} * L[${im}]${sw};`);
            else sums.push(`${dst} += ${T(cc, im)} * L[${ip}]${sw} - ${T(cc, ip)} * L[${im}]${sw};`);
          }
          if (part === 'H') {
            for (let s = 0; s < S; s++) {
              const q = C === 1 ? nn + s : 3 * nn + 3 * s + cc;
              used.add(q >> 2);
              sums.push(`${dst} += ${ref(q)} * F[${s}]${sw};`);
            }
          }
        }
        const fetches = [...used].sort((a, b) => a - b).map((j) => fetch(t.tiles[j], `t${j}`));
        const head = `${this.decls}\nuniform vec3 L[${Math.max(nc, 1)}];\nuniform vec3 F[${Math.max(S, 1)}];\n`;
        const pass = quad(`${head}void main() {\n ivec2 ij = ivec2(gl_FragCoord.xy);\n vec3 lit = vec3(0.0);\n` +
          `${fetches.join('\n')}\n${sums.join('\n')}\n gl_FragColor = vec4(lit, 1.0);\n}`, uniforms);
        pass.target = new THREE.WebGLRenderTarget(R, R, { type: THREE.FloatType, format: THREE.RGBAFormat,
          minFilter: THREE.NearestFilter, magFilter: THREE.NearestFilter, depthBuffer: false, generateMipmaps: false });
        passes.push(pass);
      }
    }
    const hu = { cs: { value: new Array(n).fill(0) }, sn: { value: new Array(n).fill(0) } };
    passes.forEach((p, k) => { hu[`h${k}`] = { value: p.target.texture }; });
    const terms = [];
    for (let m = 1; m < n; m++) {
      terms.push(`lit += cs[${m}] * texelFetch(h${2 * m - 1}, ij, 0).rgb + sn[${m}] * texelFetch(h${2 * m}, ij, 0).rgb;`);
    }
    const rotate = quad(`${passes.map((_, k) => `uniform sampler2D h${k};`).join('\n')}\nuniform float cs[${n}];\n` +
      `uniform float sn[${n}];\nvoid main() {\n ivec2 ij = ivec2(gl_FragCoord.xy);\n vec3 lit = texelFetch(h0, ij, 0).rgb;\n` +
      `${terms.join('\n')}\n gl_FragColor = vec4(lit, 1.0);\n}`, hu);
    this.harmonics = { passes, rotate, uniforms: hu, n, id: null };
  }

  // The Z harmonics of the current unrotated lighting (compiles their programs the first time): what moving the
  // rotation reads. Called after the load so that the first drag does not wait for it.
  prepareRotation(lighting) {
    const h = this.harmonics, id = lighting.unrotatedId();
    if (!h || h.id === id) return;
    const u = lighting.unrotated();
    this.setLighting(u.coeffs, columnFluxes(this.t.columns, u.fluxes));
    for (const p of h.passes) this.renderTo(p);
    h.id = id;
    // The rotation pass once too (its program), at the current rotation, into the coarse target: the same lighting
    // as the coarse pass gives (and between keys the material reads the keys' targets, not this one).
    for (let m = 0; m < h.n; m++) {
      h.uniforms.cs.value[m] = Math.cos(m * lighting.rotation);
      h.uniforms.sn.value[m] = Math.sin(m * lighting.rotation);
    }
    this.renderTo(h.rotate, this.coarse.target);
    h.compiled = true;
    const cur = lighting.current();            // the uniforms back to the current lighting (the edges read F)
    const F = columnFluxes(this.t.columns, cur.fluxes);
    this.uniforms.F.value.forEach((v, s) => v.set(F[3 * s] || 0, F[3 * s + 1] || 0, F[3 * s + 2] || 0));
  }

  setLighting(L, F) {
    this.uniforms.L.value.forEach((v, i) => v.set(L[3 * i] || 0, L[3 * i + 1] || 0, L[3 * i + 2] || 0));
    this.uniforms.F.value.forEach((v, s) => v.set(F[3 * s] || 0, F[3 * s + 1] || 0, F[3 * s + 2] || 0));
  }

  // The lighting per texel. Between two daytime keys at an unchanged rotation the texels hold each key's lighting
  // (computed once per pair of keys and rotation) and the material blends them: moving the time of day costs no
  // pass. Otherwise one pass computes the current lighting.
  relight(lighting, current, bracket, rotationChanged) {
    const nnL = current.coeffs.length / 3;
    if (nnL !== this.nnL) { this.nnL = nnL; this.build(nnL); this.keyIds = [null, null]; }
    const cols = this.t.columns;
    const ex = this.extra;
    if (bracket && !rotationChanged) {
      const ids = [`${bracket.id}a`, `${bracket.id}b`];
      [bracket.a, bracket.b].forEach((get, k) => {
        if (this.keyIds[k] === ids[k]) return;
        const key = get();
        this.setLighting(key.coeffs, columnFluxes(cols, key.fluxes));
        this.renderTo(this.coarse, this.keyTargets[k]);
        this.keyIds[k] = ids[k];
      });
      ex.lightTex.value = this.keyTargets[0].texture;
      ex.lightTexB.value = this.keyTargets[1].texture;
      ex.lightMix.value.set(1 - bracket.t, bracket.t);
    } else if (rotationChanged && this.harmonics) {
      const h = this.harmonics;
      this.prepareRotation(lighting);
      for (let m = 0; m < h.n; m++) {
        h.uniforms.cs.value[m] = Math.cos(m * lighting.rotation);
        h.uniforms.sn.value[m] = Math.sin(m * lighting.rotation);
      }
      this.renderTo(h.rotate, this.coarse.target);
      ex.lightTex.value = ex.lightTexB.value = this.coarse.target.texture;
      ex.lightMix.value.set(1, 0);
    } else {
      this.setLighting(current.coeffs, columnFluxes(cols, current.fluxes));
      this.renderTo(this.coarse);
      ex.lightTex.value = ex.lightTexB.value = this.coarse.target.texture;
      ex.lightMix.value.set(1, 0);
    }
    // The edge corrections' fluxes: the current ones (uniforms F, read by the material).
    const F = columnFluxes(cols, current.fluxes);
    this.uniforms.F.value.forEach((v, s) => v.set(F[3 * s] || 0, F[3 * s + 1] || 0, F[3 * s + 2] || 0));
    if (this.glossy) this.glossy.relight(current.coeffs, F);
  }
}

function f(x) {
  const s = Number(x).toPrecision(9);
  return /[.eE]/.test(s) ? s : `${s}.0`;
}

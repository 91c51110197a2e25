// The lighting as the PRT materials see it (docs/gltf.md, "Root"): SH coefficients (n*n x 3, Blender frame) and the
// world's split suns' fluxes, at a frame of the daytime keys, then the viewer's own environment rotation about
// Blender's +Z on top (the slider; 0 = the file's lighting as exported).
import { rotateZ } from './sh.js';

export class Lighting {
  // order; coeffs: the file's "lighting" (strength and envRotation applied); fluxes: its suns' fluxes (flat RGB);
  // keys: [{frame, coeffs, fluxes, interpolation}] sorted; frame: the export's frame; strength: the file's.
  constructor({ order, coeffs, fluxes = [], keys = [], frame = 0, strength = 1 }) {
    this.order = order;
    this.base = Float64Array.from(coeffs);
    this.baseFluxes = Float64Array.from(fluxes);
    this.keys = keys;
    this.frame = frame;
    this.exportFrame = frame;
    this.strength = strength;
    this.rotation = 0;                 // radians about Blender +Z, the viewer's own
    this.override = null;              // a dropped HDRI's coefficients (unrotated, strength 1)
    this.version = 0;
  }

  setFrame(f) { this.frame = f; this.version++; }
  setRotation(rad) { this.rotation = rad; this.version++; }
  setOverride(coeffs) {
    this.override = coeffs ? Float64Array.from(coeffs) : null;
    this.version++;
    this.overrideVersion = (this.overrideVersion || 0) + 1;
  }

  // The lighting before the viewer's rotation, and a name for it (what changes it: the frame, a dropped HDRI).
  unrotatedId() { return this.override ? `hdri${this.overrideVersion}` : `frame${this.frame}`; }
  unrotated() {
    if (this.override) {
      return { coeffs: Float64Array.from(this.override, (v) => v * this.strength),
        fluxes: new Float64Array(this.baseFluxes.length) };
    }
    return this.atFrame();
  }

  // The file's lighting at the current frame: {coeffs, fluxes} (daytime keys interpolated as the doc says).
  atFrame() {
    const k = this.keys;
    if (!k.length) return { coeffs: this.base, fluxes: this.baseFluxes };
    const f = this.frame;
    if (f <= k[0].frame) return k[0];
    if (f >= k[k.length - 1].frame) return k[k.length - 1];
    let i = 0;
    while (k[i + 1].frame <= f) i++;
    const a = k[i], b = k[i + 1];
    if (a.interpolation === 'CONSTANT') return a;
    let t = (f - a.frame) / (b.frame - a.frame);
    // BEZIER: Blender's auto-clamped ease, exact at the keys and the midpoint; here the symmetric ease
    // (exact where both keys' handles are flat: extreme values), documented in docs/viewer.md.
    if (a.interpolation === 'BEZIER') t = t * t * (3 - 2 * t);
    const mix = (x, y) => Float64Array.from(x, (v, j) => v + (y[j] - v) * t);
    return { coeffs: mix(a.coeffs, b.coeffs), fluxes: mix(a.fluxes, b.fluxes) };
  }

  // The two keys the current frame lies between and the weight of the second: {a, b, t, id} with a and b
  // {coeffs, fluxes} as the materials read them (rotated), id naming the pair; null without keys or with a dropped
  // HDRI. lighting = (1 - t) a + t b exactly (the interpolation is linear in the coefficients and the fluxes).
  bracket() {
    const k = this.keys;
    if (this.override || k.length < 2) return null;
    const f = Math.min(Math.max(this.frame, k[0].frame), k[k.length - 1].frame);
    let i = 0;
    while (i < k.length - 2 && k[i + 1].frame <= f) i++;
    const a = k[i], b = k[i + 1];
    let t = (f - a.frame) / (b.frame - a.frame);
    if (a.interpolation === 'CONSTANT') t = f >= b.frame ? 1 : 0;
    else if (a.interpolation === 'BEZIER') t = t * t * (3 - 2 * t);
    const rot = (key) => ({ coeffs: this.rotation ? rotateZ(key.coeffs, this.order, this.rotation) : key.coeffs,
      fluxes: key.fluxes });
    return { i, t, id: `${i}@${this.rotation}`, a: () => rot(a), b: () => rot(b) };
  }

  // {coeffs (n*n*3), fluxes (world suns * 3)} as the materials read them.
  current() {
    let coeffs, fluxes;
    if (this.override) {
      // A dropped HDRI replaces the world: its SH at the file's strength, no split suns (the sun is in the SH).
      coeffs = Float64Array.from(this.override, (v) => v * this.strength);
      fluxes = new Float64Array(this.baseFluxes.length);
    } else {
      ({ coeffs, fluxes } = this.atFrame());
    }
    return { coeffs: this.rotation ? rotateZ(coeffs, this.order, this.rotation) : Float64Array.from(coeffs),
      fluxes: Float64Array.from(fluxes) };
  }
}

// A primitive's column fluxes (S x 3, flat) from its "columns": {"sun": k} the world's sun k, {"flux": f} constant.
export function columnFluxes(columns, sunFluxes) {
  const F = new Float64Array(columns.length * 3);
  columns.forEach((col, s) => {
    for (let c = 0; c < 3; c++) F[3 * s + c] = col.sun !== undefined ? (sunFluxes[3 * col.sun + c] || 0) : col.flux[c];
  });
  return F;
}

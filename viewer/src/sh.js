// Real spherical harmonics in the add-on's conventions (the numpy package sh/ is the reference):
// order n = bands 0..n-1 = n*n coefficients, index l(l+1)+m; Condon-Shortley phase
// (y_1^-1 = -0.488603 y, y_1^0 = 0.488603 z, y_1^1 = -0.488603 x); Blender directions, Z up.
// Equirect maps as Blender's Environment Texture: u = 0.5 - atan2(y, x)/(2 pi), v = 0.5 + asin(z)/pi.

// Fejer's first-rule weights for nodes cos(theta_j), theta_j = (j + 0.5) pi / H (sum 2): sh.fejer1_weights.
export function fejerWeights(H) {
  const w = new Float64Array(H);
  for (let j = 0; j < H; j++) {
    const t = (j + 0.5) * Math.PI / H;
    let s = 0;
    for (let k = 1; k <= (H >> 1); k++) s += Math.cos(2 * k * t) / (4 * k * k - 1);
    w[j] = (2 / H) * (1 - 2 * s);
  }
  return w;
}

// Normalised associated Legendre P[l][m](cos theta) with sin^m and the CS phase (sh.legendre_rows) for one theta:
// y_l^0 = P[l,0], y_l^m = sqrt2 P[l,m] cos(m phi), y_l^-m = sqrt2 P[l,m] sin(m phi). Flat, P[l * n + m].
export function legendre(theta, n) {
  const z = Math.cos(theta), st = Math.sin(theta);
  const P = new Float64Array(n * n);
  P[0] = 1 / Math.sqrt(4 * Math.PI);
  for (let m = 1; m < n; m++) P[m * n + m] = -Math.sqrt((2 * m + 1) / (2 * m)) * st * P[(m - 1) * n + m - 1];
  for (let m = 0; m < n - 1; m++) P[(m + 1) * n + m] = Math.sqrt(2 * m + 3) * z * P[m * n + m];
  for (let l = 2; l < n; l++) {
    for (let m = 0; m < l - 1; m++) {
      const a = Math.sqrt((4 * l * l - 1) / (l * l - m * m));
      const b = Math.sqrt(((l - 1) ** 2 - m * m) / (4 * (l - 1) ** 2 - 1));
      P[l * n + m] = a * (z * P[(l - 1) * n + m] - b * P[(l - 2) * n + m]);
    }
  }
  return P;
}

// SH coefficients (n*n x 3, flat [i * 3 + c]) of an equirect RGB(A) float image, exactly as sh.project_equirect:
// pixel centres, Fejer weights in cos(theta) times 2 pi / W in phi (total solid angle 4 pi).
// data: Float32Array (or any array) of width * height * channels; topRowFirst: row 0 is the top (+Z) of the map.
export function projectEquirect(data, width, height, channels, n, topRowFirst = true) {
  const H = height, W = width;
  const fw = fejerWeights(H);
  const dphi = 2 * Math.PI / W;
  const cosm = new Float64Array(W * n), sinm = new Float64Array(W * n);
  for (let i = 0; i < W; i++) {
    const phi = Math.PI * (1 - 2 * (i + 0.5) / W);
    for (let m = 0; m < n; m++) { cosm[i * n + m] = Math.cos(m * phi); sinm[i * n + m] = Math.sin(m * phi); }
  }
  const out = new Float64Array(n * n * 3);
  const momC = new Float64Array(n * 3), momS = new Float64Array(n * 3);
  for (let j = 0; j < H; j++) {
    const row = topRowFirst ? j : H - 1 - j;
    momC.fill(0); momS.fill(0);
    for (let i = 0; i < W; i++) {
      const p = (row * W + i) * channels;
      const r = data[p], g = data[p + 1], b = data[p + 2];
      for (let m = 0; m < n; m++) {
        const c = cosm[i * n + m], s = sinm[i * n + m];
        momC[m * 3] += c * r; momC[m * 3 + 1] += c * g; momC[m * 3 + 2] += c * b;
        momS[m * 3] += s * r; momS[m * 3 + 1] += s * g; momS[m * 3 + 2] += s * b;
      }
    }
    const P = legendre((j + 0.5) * Math.PI / H, n);
    const wj = fw[j] * dphi;
    for (let l = 0; l < n; l++) {
      for (let m = -l; m <= l; m++) {
        const k = Math.abs(m);
        const f = wj * P[l * n + k] * (m === 0 ? 1 : Math.SQRT2);
        const mom = m >= 0 ? momC : momS;
        const idx = (l * l + l + m) * 3;
        out[idx] += f * mom[k * 3]; out[idx + 1] += f * mom[k * 3 + 1]; out[idx + 2] += f * mom[k * 3 + 2];
      }
    }
  }
  return out;
}

// Rotate lighting coefficients (n*n x 3, flat) about Blender's Z by `angle` radians: the lighting from direction w
// moves to Rz(angle) w (sh.rotation(Rz, n) @ coeffs; the add-on's Environment Rotation Z).
export function rotateZ(coeffs, n, angle, out = new Float64Array(coeffs.length)) {
  for (let l = 0; l < n; l++) {
    const base = l * l + l;
    for (let c = 0; c < 3; c++) out[base * 3 + c] = coeffs[base * 3 + c];
    for (let m = 1; m <= l; m++) {
      const cm = Math.cos(m * angle), sm = Math.sin(m * angle);
      for (let c = 0; c < 3; c++) {
        const a = coeffs[(base + m) * 3 + c], b = coeffs[(base - m) * 3 + c];
        out[(base + m) * 3 + c] = a * cm - b * sm;
        out[(base - m) * 3 + c] = a * sm + b * cm;
      }
    }
  }
  return out;
}

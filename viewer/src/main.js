// PRT Bake's viewer: loads a .glb with the PRTBAKE_transfer extension (docs/gltf.md) and shades it as the add-on's
// PRT materials do (docs/viewer.md). Hooks for tests and scripts on window.prt.
import * as THREE from 'three';
import { GLTFLoader } from 'three/examples/jsm/loaders/GLTFLoader.js';
import { OrbitControls } from 'three/examples/jsm/controls/OrbitControls.js';
import { EXRLoader } from 'three/examples/jsm/loaders/EXRLoader.js';
import { HDRLoader } from 'three/examples/jsm/loaders/HDRLoader.js';
import { projectEquirect } from './sh.js';
import { Lighting } from './lighting.js';
import { readExtension } from './format.js';
import { makeShading } from './shading.js';
import { glossyShared, TABLE } from './glossy.js';

const params = new URLSearchParams(location.search);
const statusEl = document.getElementById('status');
const status = (s) => { statusEl.textContent = s; };
if (params.has('bare')) document.body.classList.add('bare');
if (params.get('glossy') === '0') glossyShared.on = false;      // ?glossy=0: the glossy layer off
if (params.get('filter') === 'fetch') glossyShared.fetch = true;   // the lobe tables read with four texelFetch too
if (params.get('glossy') === 'exact') glossyShared.exact = true;   // ?glossy=exact: the lobes' SH per pixel (no tables)
if (params.has('glossyTable')) {                                  // ?glossyTable=D,K: the lobe tables' size
  const [D, K] = params.get('glossyTable').split(',').map(Number);
  if (D >= 2) TABLE.D = D;
  if (K >= 2) TABLE.K = K;
}

let resolveReady, rejectReady, resolveSettled;
const settled = new Promise((res) => { resolveSettled = res; });
const ready = new Promise((res, rej) => { resolveReady = res; rejectReady = rej; });
ready.catch(() => {});

const renderer = new THREE.WebGLRenderer({ antialias: params.get('aa') !== '0', preserveDrawingBuffer: true,
  powerPreference: 'high-performance' });
renderer.outputColorSpace = THREE.SRGBColorSpace;   // linear -> sRGB, no tone mapping: Blender's "Standard" view
renderer.toneMapping = THREE.NoToneMapping;
renderer.setPixelRatio(params.has('w') ? 1 : window.devicePixelRatio);
renderer.setClearColor(0x000000, params.has('transparent') ? 0 : 1);
document.getElementById('view').appendChild(renderer.domElement);

const state = { scene: null, camera: null, lighting: null, shading: null, info: {}, frameTimes: [] };

function size() {
  const aspect = state.aspect || 16 / 9;
  let w, h;
  if (params.has('w')) {
    w = +params.get('w');
    h = params.has('h') ? +params.get('h') : Math.round(w / aspect);
  } else {
    w = window.innerWidth; h = Math.round(w / aspect);
    if (h > window.innerHeight) { h = window.innerHeight; w = Math.round(h * aspect); }
  }
  renderer.setSize(w, h, true);
  if (state.camera && state.camera.isPerspectiveCamera) {
    state.camera.aspect = w / h;
    state.camera.updateProjectionMatrix();
  } else if (state.camera && state.camera.isOrthographicCamera) {
    const cam = state.camera, a = w / h, hh = (cam.top - cam.bottom) / 2;
    cam.left = -hh * a; cam.right = hh * a; cam.updateProjectionMatrix();
  }
}
window.addEventListener('resize', () => { size(); requestRender(); });

let pending = false;
function requestRender() {
  if (pending) return;
  pending = true;
  requestAnimationFrame(() => { pending = false; draw(); });
}

// One frame: relight (when the lighting changed) and render. Returns its CPU time in ms.
function draw() {
  if (!state.scene) return 0;
  const a = performance.now();
  state.shading.update(state.lighting);
  renderer.render(state.scene, state.camera);
  const dt = performance.now() - a;
  state.frameTimes.push(dt);
  if (state.frameTimes.length > 240) state.frameTimes.shift();
  return dt;
}

// Draw and wait for the GPU (one pixel read back), for measuring.
function drawSync() {
  const a = performance.now();
  draw();
  const gl = renderer.getContext();
  const px = new Uint8Array(4);
  gl.readPixels(0, 0, 1, 1, gl.RGBA, gl.UNSIGNED_BYTE, px);
  return performance.now() - a;
}

async function load(url, t0) {
  status(`loading ${url}`);
  const loader = new GLTFLoader();
  const gltf = await loader.loadAsync(url);
  const ext = readExtension(gltf);
  const scene = gltf.scene;
  // The camera: the file's first (the demo's), else a view of the whole scene.
  let camera = gltf.cameras && gltf.cameras[0];
  if (camera) {
    const def = gltf.parser.json.cameras[0];
    state.aspect = def.perspective?.aspectRatio || (def.orthographic ? def.orthographic.xmag / def.orthographic.ymag : null);
    camera.updateMatrixWorld(true);
  } else {
    const box = new THREE.Box3().setFromObject(scene);
    const c = box.getCenter(new THREE.Vector3()), r = box.getSize(new THREE.Vector3()).length() / 2 || 1;
    camera = new THREE.PerspectiveCamera(40, 16 / 9, r / 100, r * 100);
    camera.position.copy(c).add(new THREE.Vector3(r * 1.2, r * 0.8, r * 1.8));
    camera.lookAt(c);
    scene.add(camera);
  }
  state.camera = camera;
  state.scene = scene;
  // Orbit controls (drag, wheel) about a point ahead of the camera at the scene's centre's depth; the file's view
  // stays the one the page opens with (and the tests see: they never drag).
  if (!params.has('bare')) {
    const box = new THREE.Box3().setFromObject(scene);
    const pos = camera.getWorldPosition(new THREE.Vector3());
    const ahead = camera.getWorldDirection(new THREE.Vector3());
    const depth = Math.max(box.getCenter(new THREE.Vector3()).sub(pos).dot(ahead), 0.5);
    if (camera.parent && camera.parent !== scene) {           // detach from its node, keeping its world pose
      scene.attach(camera);
    }
    const controls = new OrbitControls(camera, renderer.domElement);
    controls.target.copy(pos).addScaledVector(ahead, depth);
    controls.update();
    controls.addEventListener('change', requestRender);
  }
  state.lighting = new Lighting(ext.lighting);
  state.shading = await makeShading(renderer, gltf, ext, { filter: params.get('filter'),
    exposure: params.has('exposure') ? +params.get('exposure') : 1 });   // a linear factor before the sRGB encoding
  state.info = { ...ext.info, objects: state.shading.report() };
  size();
  setupControls();
  drawSync();                      // the first frame, on screen (GPU finished)
  // Since the navigation started: the page, the bundle, the .glb, decoding, shaders and the first frame.
  const seconds = (performance.now() - t0) / 1000;
  state.loadSeconds = seconds;
  status(`${url.split('/').pop()}: ${state.shading.summary()}\nloaded in ${seconds.toFixed(2)} s`);
  return seconds;
}

function setupControls() {
  const glossy = document.getElementById('glossy');
  glossy.checked = glossyShared.on;
  glossy.onchange = () => api.setGlossy(glossy.checked);
  const rot = document.getElementById('rotation'), rotv = document.getElementById('rotation-value');
  rot.oninput = () => { rotv.textContent = rot.value; api.setRotation(+rot.value); };
  const L = state.lighting, time = document.getElementById('time'), timev = document.getElementById('time-value');
  const play = document.getElementById('play');
  if (L.keys.length > 1) {
    time.disabled = play.disabled = false;
    time.min = L.keys[0].frame; time.max = L.keys[L.keys.length - 1].frame; time.value = L.frame;
    const label = () => {
      const k = L.keys.find((k) => Math.abs(k.frame - L.frame) < 1e-6);
      timev.textContent = `frame ${(+L.frame).toFixed(1)}${k && k.name ? ` (${k.name})` : ''}`;
    };
    label();
    time.oninput = () => { api.setFrame(+time.value); label(); };
    let playing = false, last = 0;
    const tick = (t) => {
      if (!playing) return;
      const dt = last ? (t - last) / 1000 : 0; last = t;
      let f = L.frame + dt * (state.info.fps || 24);
      if (f > +time.max) f = +time.min;
      time.value = f; api.setFrame(f); label();
      requestAnimationFrame(tick);
    };
    play.onclick = () => { playing = !playing; last = 0; play.textContent = playing ? 'Pause' : 'Play';
      if (playing) requestAnimationFrame(tick); };
  }
}

// An HDRI (equirect .hdr or .exr) projected to SH at the file's order, exactly as sh.project_equirect.
async function projectHDRI(source, name = 'HDRI', order = state.lighting?.order || 3) {
  const lower = name.toLowerCase();
  const loader = lower.endsWith('.exr') ? new EXRLoader().setDataType(THREE.FloatType)
    : new HDRLoader().setDataType(THREE.FloatType);
  const buffer = source instanceof ArrayBuffer ? source : await (await fetch(source)).arrayBuffer();
  const tex = loader.parse(buffer);
  const { width, height, data } = tex;
  const channels = data.length / (width * height);
  // EXRLoader gives the bottom row first (flipY false); HDRLoader the top row first.
  const coeffs = projectEquirect(data, width, height, channels, order, !lower.endsWith('.exr'));
  return { coeffs, width, height };
}

async function useHDRI(source, name) {
  const t = performance.now();
  const { coeffs, width, height } = await projectHDRI(source, name);
  state.lighting.setOverride(coeffs);
  requestRender();
  status(`${name} (${width}x${height}) projected to order ${state.lighting.order} in ` +
    `${((performance.now() - t) / 1000).toFixed(2)} s; the split suns are off`);
  return Array.from(coeffs);
}

const drop = document.getElementById('drop');
for (const el of [document.body, drop]) {
  el.addEventListener('dragover', (e) => { e.preventDefault(); drop.classList.add('over'); });
  el.addEventListener('dragleave', () => drop.classList.remove('over'));
}
document.body.addEventListener('drop', async (e) => {
  e.preventDefault();
  drop.classList.remove('over');
  const file = e.dataTransfer.files[0];
  if (!file) return;
  if (/\.glb$/i.test(file.name)) { start(URL.createObjectURL(file)); return; }   // another .glb: open it
  try { await useHDRI(await file.arrayBuffer(), file.name); } catch (err) { status(`${file.name}: ${err.message}`); }
});
document.getElementById('open').addEventListener('change', async (e) => {
  const file = e.target.files[0];
  if (file) start(URL.createObjectURL(file));
});

// After a change of the glossy layer's mode: the next frame relights (and makes the lobe tables it now reads).
function relit() {
  if (state.lighting) state.lighting.version++;
  requestRender();
}

const api = {
  ready,
  settled,              // after the load: the rotation's programs and harmonics prepared (seconds since navigation)
  THREE,
  setRotation(deg) { state.lighting.setRotation(deg * Math.PI / 180); requestRender(); },
  setFrame(f) { state.lighting.setFrame(f); requestRender(); },
  setGlossy(on) { glossyShared.set(on); relit(); },
  // The glossy lobes exact (the SH per pixel) or from the tables (the default).
  setGlossyExact(exact) { glossyShared.set(glossyShared.on, exact); relit(); },
  // Test hook: turn the lobe tables' lookups alone by `deg` about Z (a wrong table; 0 restores).
  setGlossyTurn(deg) { glossyShared.turn = deg * Math.PI / 180; relit(); },
  render() { return drawSync(); },
  frameTimeMs() {
    const t = [...state.frameTimes].sort((a, b) => a - b);
    return t.length ? t[t.length >> 1] : null;
  },
  // Relight and render `frames` frames, the rotation (or with `daytime` the frame, across the keys) moving each
  // frame; the median and all times (ms, the GPU waited for).
  // ``rebuild``: the glossy lobe tables rebuilt every frame too (what any other change of the lighting costs).
  benchmark(frames = 120, daytime = false, drawOnly = false, rebuild = false) {
    const L = state.lighting, times = [];
    const r0 = L.rotation, f0 = L.frame;
    const k = L.keys, fa = k.length ? k[0].frame : 0, fb = k.length ? k[k.length - 1].frame : 1;
    for (let i = 0; i < frames; i++) {
      if (drawOnly) { /* the same lighting: no relighting */ } else if (daytime) L.setFrame(fa + (fb - fa) * (i + 1) / frames);
      else L.setRotation(r0 + (i + 1) * 0.05);
      if (rebuild) { glossyShared.invalidate(); L.version++; }
      times.push(drawSync());
    }
    L.setRotation(r0); L.setFrame(f0);
    drawSync();
    const s = [...times].sort((a, b) => a - b);
    return { median: s[s.length >> 1], mean: times.reduce((a, b) => a + b, 0) / times.length, times };
  },
  projectHDRI: async (url, order) => Array.from((await projectHDRI(url, url, order)).coeffs),
  useHDRI: (url) => useHDRI(url, url),
  lighting: () => { const c = state.lighting.current(); return { coeffs: Array.from(c.coeffs), fluxes: Array.from(c.fluxes) }; },
  info: () => ({ ...state.info, glossyTables: glossyShared.tables.size, loadSeconds: state.loadSeconds, width: renderer.domElement.width,
    height: renderer.domElement.height, prewarmed: !!state.prewarmed, programs: renderer.info.programs ? renderer.info.programs.length : null }),
  // The canvas as RGBA8 (sRGB, row 0 at the top), base64: what a screenshot shows.
  pixels() {
    drawSync();
    const gl = renderer.getContext(), w = gl.drawingBufferWidth, h = gl.drawingBufferHeight;
    const px = new Uint8Array(w * h * 4);
    gl.readPixels(0, 0, w, h, gl.RGBA, gl.UNSIGNED_BYTE, px);
    const flipped = new Uint8Array(px.length), row = w * 4;
    for (let y = 0; y < h; y++) flipped.set(px.subarray((h - 1 - y) * row, (h - y) * row), y * row);
    let s = '';
    for (let i = 0; i < flipped.length; i += 0x8000) s += String.fromCharCode.apply(null, flipped.subarray(i, i + 0x8000));
    return { width: w, height: h, rgba: btoa(s) };
  },
};
window.prt = api;

async function start(url, t0 = performance.now()) {
  try {
    const seconds = await load(url, t0);
    resolveReady(seconds);
    // After the first frame: what moving the rotation needs (programs, harmonics), so the first drag is smooth.
    setTimeout(() => {
      state.shading.prewarm(state.lighting);
      drawSync();                                // and waits for the GPU
      state.prewarmed = true;
      resolveSettled(performance.now() / 1000);
    }, 0);
  } catch (err) {
    console.error(err);
    status(`could not load ${url}: ${err.message}`);
    rejectReady(err);
  }
}

const file = params.get('file');
if (file) start(file, 0); else status('open a .glb (?file=URL, the button above, or tools/dev.py viewer FILE.glb)');

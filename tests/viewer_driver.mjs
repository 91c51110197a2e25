// Drives the viewer (viewer/index.html) in headless Chromium with playwright-core (viewer/node_modules), for
// tests/test_viewer.py, bench/bench_viewer.py and tools/demo.py.
//   node tests/viewer_driver.mjs '{"chromium": "/usr/bin/chromium", "url": "http://...", "steps": [...]}'
// Steps: {"op": "rotation", "deg": 90} | {"op": "frame", "frame": 12} | {"op": "pixels", "out": "a.rgba"}
// (raw RGBA8, row 0 at the top) | {"op": "screenshot", "out": "a.png"} | {"op": "benchmark", "frames": 120} |
// {"op": "project", "url": "...", "order": 8} | {"op": "hdri", "url": "..."} | {"op": "info"} | {"op": "lighting"} |
// {"op": "glossy", "on": false} (the glossy layer off or on) | {"op": "glossyExact", "on": true} (its lobes' SH
// per pixel, not the tables) | {"op": "glossyTurn", "deg": 90} (test hook: the tables read turned).
// Prints one JSON line: {"ready": load seconds, "results": [...], "console": [...]}.
import { createRequire } from 'node:module';
import { writeFileSync } from 'node:fs';
import { fileURLToPath } from 'node:url';
import path from 'node:path';

const here = path.dirname(fileURLToPath(import.meta.url));
const require = createRequire(path.join(here, '..', 'viewer', 'package.json'));
const { chromium } = require('playwright-core');

const job = JSON.parse(process.argv[2]);
const browser = await chromium.launch({ executablePath: job.chromium, headless: true,
  args: ['--use-angle=swiftshader', '--enable-unsafe-swiftshader', '--ignore-gpu-blocklist'] });
const out = { results: [], console: [] };
try {
  const page = await browser.newPage({ viewport: { width: job.viewport?.[0] || 1280, height: job.viewport?.[1] || 800 } });
  page.on('console', (m) => out.console.push(`${m.type()}: ${m.text()}`));
  page.on('pageerror', (e) => out.console.push(`pageerror: ${e.message}`));
  const t0 = Date.now();
  await page.goto(job.url);
  if (job.url.includes('file=')) {
    out.ready = await page.evaluate(() => window.prt.ready);
    out.wall = (Date.now() - t0) / 1000;
    if (job.settle) out.settled = await page.evaluate(() => window.prt.settled);
  } else {
    await page.waitForFunction(() => window.prt !== undefined);
  }
  for (const s of job.steps || []) {
    if (s.op === 'rotation') out.results.push(await page.evaluate((d) => { window.prt.setRotation(d); return window.prt.render(); }, s.deg));
    else if (s.op === 'glossy') out.results.push(await page.evaluate((on) => { window.prt.setGlossy(on); return window.prt.render(); }, s.on));
    else if (s.op === 'glossyExact') out.results.push(await page.evaluate((on) => { window.prt.setGlossyExact(on); return window.prt.render(); }, s.on));
    else if (s.op === 'glossyTurn') out.results.push(await page.evaluate((d) => { window.prt.setGlossyTurn(d); return window.prt.render(); }, s.deg));
    else if (s.op === 'frame') out.results.push(await page.evaluate((f) => { window.prt.setFrame(f); return window.prt.render(); }, s.frame));
    else if (s.op === 'pixels') {
      const p = await page.evaluate(() => window.prt.pixels());
      writeFileSync(s.out, Buffer.from(p.rgba, 'base64'));
      out.results.push({ width: p.width, height: p.height });
    } else if (s.op === 'screenshot') {
      await page.evaluate(() => window.prt.render());
      await page.locator('canvas').screenshot({ path: s.out });
      out.results.push(s.out);
    } else if (s.op === 'benchmark') out.results.push(await page.evaluate(([n, d, o, r]) => window.prt.benchmark(n, d, o, r), [s.frames || 120, !!s.daytime, !!s.drawOnly, !!s.rebuild]));
    else if (s.op === 'project') out.results.push(await page.evaluate(([u, o]) => window.prt.projectHDRI(u, o), [s.url, s.order]));
    else if (s.op === 'hdri') out.results.push(await page.evaluate((u) => window.prt.useHDRI(u), s.url));
    else if (s.op === 'info') out.results.push(await page.evaluate(() => window.prt.info()));
    else if (s.op === 'lighting') out.results.push(await page.evaluate(() => window.prt.lighting()));
    else throw new Error(`unknown step ${JSON.stringify(s)}`);
  }
} catch (err) {
  out.error = String(err && err.stack || err);
} finally {
  await browser.close();
}
console.log(JSON.stringify(out));

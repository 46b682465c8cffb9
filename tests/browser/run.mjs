// Headless-browser test of the dashboard (web/) served by a running `shoal serve`.
//
//   SHOAL_URL=http://127.0.0.1:8090 node tests/browser/run.mjs
//
// .ci/browser.sh installs Chromium and playwright-core, starts the server and runs this.
// Screenshots go to target/browser/ (SHOAL_SCREENSHOTS overrides). Prints `N passed, M failed`.
import { chromium } from 'playwright-core';
import { mkdirSync } from 'node:fs';
import { dirname, join, resolve } from 'node:path';
import { fileURLToPath } from 'node:url';

const BASE = process.env.SHOAL_URL ?? 'http://127.0.0.1:8090';
const ROOT = resolve(dirname(fileURLToPath(import.meta.url)), '..', '..');
const SHOTS = process.env.SHOAL_SCREENSHOTS ?? join(ROOT, 'target', 'browser');
const CHROMIUM = process.env.CHROMIUM ?? '/usr/bin/chromium';
mkdirSync(SHOTS, { recursive: true });

let passed = 0;
let failed = 0;
async function check(name, fn) {
  const t0 = Date.now();
  try {
    const info = await fn();
    passed++;
    console.log(`ok   ${name} (${Date.now() - t0} ms)${info ? ': ' + info : ''}`);
  } catch (e) {
    failed++;
    console.log(`FAIL ${name}: ${e?.message ?? e}`);
  }
}
function assert(cond, msg) { if (!cond) throw new Error(msg); }

const browser = await chromium.launch({
  executablePath: CHROMIUM,
  args: ['--headless=new', '--no-sandbox', '--disable-gpu', '--enable-unsafe-swiftshader',
    '--use-angle=swiftshader', '--disable-background-networking', '--disable-component-update',
    '--disable-sync', '--no-first-run'],
});
const context = await browser.newContext({ viewport: { width: 1280, height: 720 } });
const page = await context.newPage();
const consoleErrors = [];
// The deliberate invalid document's 422 is logged by Chromium as a failed resource: expected.
const expected = (text) => /status of 422/.test(text) && expected422-- > 0;
let expected422 = 1;
page.on('console', (m) => { if (m.type() === 'error' && !expected(m.text())) consoleErrors.push(m.text()); });
page.on('pageerror', (e) => consoleErrors.push(String(e)));
page.on('requestfailed', (r) => {
  // The WebSocket and downloads may be cut short on purpose; anything else is an error.
  if (!r.url().includes('/stream')) consoleErrors.push(`request failed: ${r.url()}`);
});

const framesSoFar = () => page.evaluate(() => window.__shoal.state.frames);
const chartLengths = () => page.evaluate(() => window.__shoal.chartDefs().map((d) => ({
  id: d.id,
  n: d.u.data[0].length,
  // finite points in each series (uPlot's own data: what it draws)
  finite: d.u.data.slice(1).map((s) => s.filter((v) => v != null && Number.isFinite(v)).length),
})));

try {
  await check('GET / serves the dashboard with its assets', async () => {
    const res = await page.goto(BASE + '/', { waitUntil: 'load' });
    assert(res.status() === 200, `status ${res.status()}`);
    assert(res.headers()['content-type'].startsWith('text/html'), res.headers()['content-type']);
    const js = await page.request.get(BASE + '/web/app.js');
    assert(js.status() === 200 && js.headers()['content-type'].startsWith('text/javascript'),
      `app.js: ${js.status()} ${js.headers()['content-type']}`);
    const missing = await page.request.get(BASE + '/web/no-such-file.js');
    assert(missing.status() === 404, `missing file: ${missing.status()}`);
    await page.waitForFunction(() => window.__shoal !== undefined, null, { timeout: 10000 });
  });

  await check('the preset dropdown lists presets and loads paper-no-obstacles', async () => {
    await page.waitForSelector('#preset option[value="paper-no-obstacles"]', { state: 'attached', timeout: 10000 });
    await page.selectOption('#preset', 'paper-fig1');
    await page.waitForFunction(() => document.getElementById('scenario').value.includes('"paper-fig1"'));
    await page.selectOption('#preset', 'paper-no-obstacles');
    await page.waitForFunction(() => document.getElementById('scenario').value.includes('"paper-no-obstacles"'));
    const doc = JSON.parse(await page.inputValue('#scenario'));
    assert(doc.name === 'paper-no-obstacles', `name ${doc.name}`);
  });

  await check('an invalid scenario (dt_s = -1) shows the error path dt_s', async () => {
    const original = await page.inputValue('#scenario');
    const bad = JSON.parse(original);
    bad.dt_s = -1;
    await page.fill('#scenario', JSON.stringify(bad, null, 2));
    await page.click('#validate');
    await page.waitForSelector('#errors .error-path', { timeout: 10000 });
    const paths = await page.$$eval('#errors .error-path', (xs) => xs.map((x) => x.textContent));
    assert(paths.includes('dt_s'), `paths shown: ${JSON.stringify(paths)}`);
    assert(await page.getAttribute('#scenario', 'aria-invalid') === 'true', 'editor not marked invalid');
    await page.screenshot({ path: join(SHOTS, 'invalid.png') });
    await page.fill('#scenario', original);
    await page.click('#validate');
    await page.waitForSelector('#errors.ok', { timeout: 10000 });
  });

  await check('every input is labelled and the controls are keyboard-reachable', async () => {
    const unlabelled = await page.$$eval('input, select, textarea', (xs) => xs
      .filter((x) => !(x.labels && x.labels.length) && !x.getAttribute('aria-label'))
      .map((x) => x.id || x.outerHTML.slice(0, 60)));
    assert(unlabelled.length === 0, `unlabelled: ${unlabelled}`);
    await page.focus('#preset');
    const seen = new Set();
    for (let i = 0; i < 12; i++) {
      await page.keyboard.press('Tab');
      seen.add(await page.evaluate(() => document.activeElement?.id));
    }
    for (const id of ['scenario', 'pace', 'every', 'validate', 'start']) {
      assert(seen.has(id), `Tab never reached #${id} (saw ${[...seen]})`);
    }
  });

  await check('Start streams frames into the 3D view and every chart, incrementally', async () => {
    await page.fill('#pace', '10'); // 300 s at 10x real time: 30 s, long enough to watch it grow
    await page.focus('#start');
    await page.keyboard.press('Enter'); // keyboard-operated start
    await page.waitForFunction(() => window.__shoal.state.frames >= 20, null, { timeout: 20000 });
    await page.waitForTimeout(300);
    const a = await chartLengths();
    for (const c of a) {
      assert(c.n > 0, `${c.id} has no points`);
      c.finite.forEach((k, i) => assert(k > 0, `${c.id} series ${i + 1} has no finite value`));
    }
    assert(a.length === 6, `${a.length} charts`);
    await page.waitForTimeout(1500);
    const b = await chartLengths();
    b.forEach((c, i) => assert(c.n > a[i].n, `${c.id} did not grow (${a[i].n} -> ${c.n})`));
    const grew = `points ${a[0].n} -> ${b[0].n} in every chart`;
    const text = await page.textContent('#progress');
    assert(/t = [\d.]+ \/ 300\.0 s/.test(text), `progress: ${text}`);
    assert(await page.isEnabled('#cancel'), 'cancel disabled while running');
    return grew;
  });

  await check('the 3D canvas has non-blank pixels in the vehicles\' colours', async () => {
    await page.waitForTimeout(500);
    const stats = await page.evaluate(() => {
      const src = window.__shoal.view.canvas;
      const c = document.createElement('canvas');
      c.width = src.width; c.height = src.height;
      const g = c.getContext('2d');
      g.drawImage(src, 0, 0);
      const px = g.getImageData(0, 0, c.width, c.height).data;
      const bg = [0x0d, 0x1b, 0x26];
      const v0 = [0x00, 0x72, 0xb2];
      const v1 = [0xd5, 0x5e, 0x00];
      let nonBg = 0, c0 = 0, c1 = 0;
      const near = (i, col, tol) => Math.abs(px[i] - col[0]) + Math.abs(px[i + 1] - col[1]) + Math.abs(px[i + 2] - col[2]) < tol;
      for (let i = 0; i < px.length; i += 4) {
        if (!near(i, bg, 24)) nonBg++;
        if (near(i, v0, 60)) c0++;
        if (near(i, v1, 60)) c1++;
      }
      return { w: c.width, h: c.height, nonBg, c0, c1 };
    });
    assert(stats.w > 300 && stats.h > 200, `canvas ${stats.w}x${stats.h}`);
    assert(stats.nonBg > 500, `only ${stats.nonBg} non-background pixels`);
    assert(stats.c0 > 5 && stats.c1 > 5, `vehicle colours: ${stats.c0}, ${stats.c1} pixels`);
    await page.evaluate(() => { document.querySelector('aside').scrollTop = 0; });
    await page.screenshot({ path: join(SHOTS, 'dashboard.png') });
    await page.locator('#view').screenshot({ path: join(SHOTS, 'view.png') });
    return `${stats.w}x${stats.h}, ${stats.nonBg} non-background pixels, ${stats.c0}/${stats.c1} in vehicles 0/1's colours`;
  });

  await check('Cancel ends the session as cancelled; the CSV link downloads the trajectory', async () => {
    await page.click('#cancel');
    await page.waitForFunction(() => window.__shoal.state.ended, null, { timeout: 15000 });
    const status = await page.evaluate(() => window.__shoal.state.status);
    assert(status.startsWith('cancelled'), `status ${status}`);
    const href = await page.getAttribute('#csv', 'href');
    assert(/\/api\/v1\/sessions\/[0-9a-f-]+\/trajectory\?format=csv$/.test(href), `href ${href}`);
    const csv = await page.request.get(BASE + href);
    assert(csv.status() === 200, `csv ${csv.status()}`);
    const body = await csv.text();
    assert(body.split('\n').length > 10, `csv has ${body.split('\n').length} lines`);
  });

  await check('the sessions list reopens an ended session (replay over the WebSocket)', async () => {
    await page.click('#refresh');
    const btn = page.locator('#sessions li button', { hasText: 'Replay' }).first();
    await btn.waitFor({ timeout: 10000 });
    await page.evaluate(() => { window.__shoal.state.frames = 0; });
    await btn.focus();
    await page.keyboard.press('Enter');
    await page.waitForFunction(() => window.__shoal.state.ended && window.__shoal.state.frames > 10,
      null, { timeout: 20000 });
    const a = await chartLengths();
    assert(a.every((c) => c.n > 10), `replayed chart lengths ${a.map((c) => c.n)}`);
  });

  await check('no console errors', async () => {
    assert(consoleErrors.length === 0, consoleErrors.join(' | '));
  });
} finally {
  await browser.close();
}

console.log(`${passed} passed, ${failed} failed`);
process.exit(failed === 0 ? 0 : 1);

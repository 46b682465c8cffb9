// Headless-browser test of the dashboard (web/) served by a running `shoal serve`.
//
//   SHOAL_URL=http://127.0.0.1:8090 node tests/browser/run.mjs
//
// .ci/browser.sh installs Chromium and playwright-core, starts the server and runs this.
// Screenshots go to target/browser/ (SHOAL_SCREENSHOTS overrides). Prints `N passed, M failed`.
import { chromium } from 'playwright-core';
import { mkdirSync, readFileSync } from 'node:fs';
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

const chartLengths = () => page.evaluate(() => window.__shoal.chartDefs().filter((d) => !d.hidden).map((d) => ({
  id: d.id,
  n: d.u.data[0].length,
  // finite points in each series (uPlot's own data: what it draws)
  finite: d.u.data.slice(1).map((s) => s.filter((v) => v != null && Number.isFinite(v)).length),
  labels: d.u.series.slice(1).map((s) => s.label),
})));
const PNG_SIGNATURE = '89504e470d0a1a0a';

/** Pixels of the 3D canvas: not background, and in vehicles 0 and 1's colours. */
const viewPixels = () => page.evaluate(() => {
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

/** POSTs a preset (edited by `patch`) as a session from the test; returns its id. */
async function postPreset(name, patch) {
  const doc = await (await page.request.get(`${BASE}/api/v1/presets/${name}`)).json();
  patch(doc);
  const r = await page.request.post(`${BASE}/api/v1/sessions`, { data: doc });
  assert(r.status() === 201, `POST ${name}: ${r.status()} ${await r.text()}`);
  return (await r.json()).id;
}

async function waitEnded(id, timeoutMs = 60000) {
  const t0 = Date.now();
  for (;;) {
    const s = await (await page.request.get(`${BASE}/api/v1/sessions/${id}`)).json();
    if (['completed', 'cancelled', 'failed'].includes(s.status)) return s;
    assert(Date.now() - t0 < timeoutMs, `session ${id} still ${s.status}`);
    await page.waitForTimeout(200);
  }
}

/** Clicks a PNG button and returns the downloaded file's bytes (saved into SHOTS as `name`). */
async function downloadPng(selector, name) {
  const [dl] = await Promise.all([page.waitForEvent('download', { timeout: 15000 }), page.click(selector)]);
  const path = join(SHOTS, name);
  await dl.saveAs(path);
  const bytes = readFileSync(path);
  assert(bytes.subarray(0, 8).toString('hex') === PNG_SIGNATURE, `${name}: not a PNG (${bytes.subarray(0, 8).toString('hex')})`);
  assert(/\.png$/.test(dl.suggestedFilename()), `file name ${dl.suggestedFilename()}`);
  return { bytes, filename: dl.suggestedFilename(), width: bytes.readUInt32BE(16), height: bytes.readUInt32BE(20) };
}
const compareIds = [];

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
    // Figs. 2-4 (3 charts each), V2, the stern, rudder and thrust commands; the clearance
    // chart is hidden: paper-no-obstacles has no obstacles.
    assert(a.length === 13, `${a.length} charts shown: ${a.map((c) => c.id)}`);
    assert(await page.isHidden('#c-clear-fig'), 'the clearance chart is shown without obstacles');
    await page.waitForTimeout(1500);
    const b = await chartLengths();
    b.forEach((c, i) => assert(c.n > a[i].n, `${c.id} did not grow (${a[i].n} -> ${c.n})`));
    const grew = `points ${a[0].n} -> ${b[0].n} in every chart`;
    const text = await page.textContent('#progress');
    assert(/t = [\d.]+ \/ 300\.0 s/.test(text), `progress: ${text}`);
    assert(await page.isEnabled('#cancel'), 'cancel disabled while running');
    return grew;
  });

  await check('Fig. 4 plots the body-axis u, θ, ψ from the state against u_ld, θ_ld, ψ_ld', async () => {
    const r = await page.evaluate(() => {
      const DEG = 180 / Math.PI;
      const defs = window.__shoal.chartDefs();
      const last = (id, label) => {
        const d = defs.find((x) => x.id === id);
        const k = d.u.series.findIndex((s) => s.label === label);
        if (k < 1) throw new Error(`${id} has no series ${label}`);
        const a = d.u.data[k];
        return a[a.length - 1];
      };
      const v = window.__shoal.state.run.lastFrame.vehicles[0];
      return {
        u: [last('c-u', 'u 0'), v.velocity_mps[0]], u_l: [last('c-speed', 'u_l 0'), v.u_l_mps],
        u_ld: [last('c-u', 'u_ld 0'), v.leader.u_mps],
        theta: [last('c-theta-b', 'θ 0'), v.attitude_rad[1] * DEG], theta_l: v.theta_l_rad * DEG,
        theta_ld: [last('c-theta-b', 'θ_ld 0'), v.leader.theta_rad * DEG],
        psi: [last('c-psi-b', 'ψ 0'), v.attitude_rad[2] * DEG], psi_ld: last('c-psi-b', 'ψ_ld 0'),
      };
    });
    const eq = ([a, b], what) => assert(Math.abs(a - b) < 1e-9, `${what}: chart ${a}, frame ${b}`);
    eq(r.u, 'u (body surge)');
    eq(r.u_ld, 'u_ld');
    eq(r.theta, 'θ (pitch)');
    eq(r.theta_ld, 'θ_ld');
    eq(r.u_l, 'u_l of Fig. 3');
    assert(r.u[0] !== r.u_l[0] && r.theta[0] !== r.theta_l, 'Fig. 4 shows the same values as Fig. 3');
    // ψ: the vehicle's own yaw, shifted by whole turns to the turn nearest ψ_ld.
    const turns = (r.psi[0] - r.psi[1]) / 360;
    assert(Math.abs(turns - Math.round(turns)) < 1e-9, `ψ ${r.psi[0]} is not the yaw ${r.psi[1]} + k·360`);
    assert(Math.abs(r.psi[0] - r.psi_ld) <= 180, `ψ ${r.psi[0]} is not within 180° of ψ_ld ${r.psi_ld}`);
    return `vehicle 0: u ${r.u[0].toFixed(3)} (u_l ${r.u_l[0].toFixed(3)}), θ ${r.theta[0].toFixed(2)}° (θ_l ${r.theta_l.toFixed(2)}°), u_ld ${r.u_ld[0]}`;
  });

  await check('the 3D canvas has non-blank pixels in the vehicles\' colours', async () => {
    await page.waitForTimeout(500);
    const stats = await viewPixels();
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

  await check('compare mode overlays two finished runs on the same axes and in the 3D view', async () => {
    // paper-fig1 (the potential too weak: the vehicles pass through their obstacles) against
    // paper-fig1-avoid, 150 s each: past the obstacles and into the helix.
    for (const name of ['paper-fig1', 'paper-fig1-avoid']) {
      compareIds.push(await postPreset(name, (d) => { d.duration_s = 150; d.realtime_factor = null; }));
    }
    for (const id of compareIds) await waitEnded(id);
    await page.click('#refresh');
    await page.waitForSelector(`#cmp-b option[value="${compareIds[1]}"]`, { state: 'attached', timeout: 10000 });
    await page.selectOption('#cmp-a', compareIds[0]);
    await page.selectOption('#cmp-b', compareIds[1]);
    await page.focus('#compare');
    await page.keyboard.press('Enter'); // keyboard-operated
    await page.waitForFunction(() => window.__shoal.state.mode === 'compare', null, { timeout: 30000 });
    await page.waitForTimeout(500);
    const charts = await chartLengths();
    assert(charts.length === 14, `${charts.length} charts shown`);
    const series = { 'c-speed': 2, 'c-u': 2, 'c-v2': 2 }; // (vehicle, reference) pairs
    for (const c of charts) {
      const a = c.labels.filter((l) => l.startsWith('A ')).length;
      const b = c.labels.filter((l) => l.startsWith('B ')).length;
      const per = c.id in series || /-l$|-b$/.test(c.id) ? 2 : 1;
      assert(a === 4 * per && b === 4 * per, `${c.id}: ${a} series of run A, ${b} of run B (want ${4 * per} each)`);
      c.finite.forEach((k, i) => assert(k > 1000, `${c.id} ${c.labels[i]}: ${k} finite points`));
    }
    assert(charts[0].n === 1501, `x axis of ${charts[0].n} samples (150 s at 10 Hz: 1501)`);
    const legend = await page.textContent('#chart-legend');
    for (const id of compareIds) assert(legend.includes(id.slice(0, 8)), `legend "${legend}" does not name ${id.slice(0, 8)}`);
    assert(legend.includes('paper-fig1-avoid'), `legend: ${legend}`);
    const info = await page.evaluate(() => window.__shoal.view.info());
    // per run and vehicle: its path and its leader's path; run B's dashed
    assert(info.paths === 16 && info.dashed === 8, `3D: ${info.paths} paths, ${info.dashed} dashed`);
    assert(info.obstacles === 3, `3D: ${info.obstacles} obstacles`);
    await page.waitForTimeout(300);
    const px = await viewPixels();
    assert(px.nonBg > 500 && px.c0 > 5 && px.c1 > 5, `3D pixels: ${JSON.stringify(px)}`);
    await page.evaluate(() => { document.querySelector('aside').scrollTop = 0; document.querySelector('main').scrollTop = 0; });
    await page.screenshot({ path: join(SHOTS, 'compare.png') });
    // All the figures at once, for a person to look at.
    await page.setViewportSize({ width: 1280, height: 1900 });
    await page.waitForTimeout(700);
    await page.screenshot({ path: join(SHOTS, 'compare-full.png') });
    await page.setViewportSize({ width: 1280, height: 720 });
    await page.waitForTimeout(300);
    return `${charts.length} charts × (A, B) series, ${charts[0].n} samples; 3D ${info.paths} paths (${info.dashed} dashed), ${px.nonBg} non-background pixels`;
  });

  await check('the clearance chart shows each run\'s minimum clearance (A passes through, B keeps clear)', async () => {
    assert(!(await page.isHidden('#c-clear-fig')), 'the clearance chart is hidden');
    const m = await page.evaluate(() => {
      const d = window.__shoal.chartDefs().find((x) => x.id === 'c-clear');
      const min = (tag) => Math.min(...d.u.series.map((s, k) => (k > 0 && s.label.startsWith(tag + ' ')
        ? Math.min(...d.u.data[k].filter((v) => v != null)) : Infinity)));
      return { a: min('A'), b: min('B'), yMin: d.u.scales.y.min };
    });
    assert(m.a < 0, `run A's minimum clearance ${m.a} m (paper-fig1 at γ_γ = 0.015 passes through)`);
    assert(m.b > 0.5, `run B's minimum clearance ${m.b} m (paper-fig1-avoid keeps 0.5 m)`);
    assert(m.yMin <= m.a, `the y axis starts at ${m.yMin}, above A's minimum ${m.a}`);
    return `min clearance A ${m.a.toFixed(2)} m, B ${m.b.toFixed(2)} m`;
  });

  await check('actuator charts shade the saturated intervals (grey band, a strip per vehicle)', async () => {
    const r = await page.evaluate(() => {
      const d = window.__shoal.chartDefs().find((x) => x.id === 'c-stern');
      const [a, b] = window.__shoal.runs();
      const u = d.u;
      // Hide the lines, so that only what the band hook painted is left.
      const shown = u.series.map((x) => x.show);
      u.batch(() => { for (let k = 1; k < u.series.length; k++) u.setSeries(k, { show: false }); });
      const g = u.ctx;
      const { top, height } = u.bbox;
      let best = null;
      a.intervals('stern').forEach((l, i) => l.forEach(([t0, t1]) => { if (!best || t1 - t0 > best.t1 - best.t0) best = { i, t0, t1 }; }));
      if (!best) return { none: true };
      const x = Math.round(u.valToPos((best.t0 + best.t1) / 2, 'x', true));
      const pr = window.devicePixelRatio || 1;
      const lane = Math.max(2 * pr, Math.min(4 * pr, height / (4 * a.n)));
      const strip = Array.from(g.getImageData(x, Math.round(top + (best.i + 0.5) * lane), 1, 1).data.slice(0, 3));
      // A column through the band against one where neither run is saturated.
      const free = (t) => [a, b].every((r) => r.intervals('stern').every((l) => l.every(([t0, t1]) => t < t0 || t > t1)));
      let tFree = 149;
      while (tFree > 0 && !free(tFree)) tFree -= 1;
      const shaded = (xc) => {
        const col = g.getImageData(xc, Math.round(top + 0.3 * height), 1, Math.round(0.4 * height)).data;
        let k = 0;
        for (let j = 0; j < col.length; j += 4) if (col[j + 3] > 12) k++; // painted (the canvas is transparent)
        return k / (col.length / 4);
      };
      const xFree = Math.round(u.valToPos(tFree, 'x', true));
      const band = shaded(x), clear = shaded(xFree);
      u.batch(() => { for (let k = 1; k < u.series.length; k++) u.setSeries(k, { show: shown[k] }); });
      return { best, strip, band, clear, tFree,
        counts: [a, b].map((r) => r.intervals('stern').reduce((s, l) => s + l.length, 0)) };
    });
    assert(!r.none, 'run A has no stern-plane saturation');
    const want = [[0x00, 0x72, 0xb2], [0xd5, 0x5e, 0x00], [0x00, 0x9e, 0x73], [0xcc, 0x79, 0xa7]][r.best.i];
    const dist = r.strip.reduce((s, v, k) => s + Math.abs(v - want[k]), 0);
    assert(dist < 40, `strip pixel ${r.strip} is not vehicle ${r.best.i}'s colour ${want}`);
    assert(r.band > 0.6, `only ${(100 * r.band).toFixed(0)} % of the column through a saturated interval is shaded`);
    assert(r.clear < 0.2, `${(100 * r.clear).toFixed(0)} % of the column at t = ${r.tFree} s (not saturated) is shaded`);
    return `stern saturated intervals A ${r.counts[0]}, B ${r.counts[1]}; shaded ${(100 * r.band).toFixed(0)} % vs ${(100 * r.clear).toFixed(0)} %`;
  });

  await check('each chart and the 3D view export as PNG (title, plot, legend)', async () => {
    const stern = await downloadPng('#c-stern-fig button.png', 'export-stern.png');
    assert(stern.width >= 800 && stern.height > 360, `chart PNG ${stern.width}x${stern.height}`);
    const fig3 = await downloadPng('#c-psi-l-fig button.png', 'export-psi-l.png');
    const view3d = await downloadPng('#png', 'export-3d.png');
    assert(view3d.width > 300 && view3d.height > 200, `3D PNG ${view3d.width}x${view3d.height}`);
    return `${stern.filename} ${stern.width}x${stern.height}, ${fig3.filename}, ${view3d.filename} ${view3d.width}x${view3d.height}`;
  });

  await check('a session reopened after a reload draws its obstacles, sonar and name from GET /scenario', async () => {
    const id = await postPreset('paper-fig1', (d) => {
      d.name = 'reopen-check';
      d.duration_s = 60;
      d.realtime_factor = null;
      d.sonar = { range_m: 35, azimuth_deg: 45, elevation_deg: 15 };
    });
    await waitEnded(id);
    await page.reload({ waitUntil: 'load' });
    await page.waitForFunction(() => window.__shoal !== undefined, null, { timeout: 10000 });
    await page.click('#refresh');
    const btn = page.locator(`#sessions li button[aria-label="Replay reopen-check session ${id.slice(0, 8)}"]`);
    await btn.waitFor({ timeout: 10000 });
    await btn.click();
    await page.waitForFunction(() => window.__shoal.state.ended && window.__shoal.state.frames > 100, null, { timeout: 20000 });
    const info = await page.evaluate(() => window.__shoal.view.info());
    assert(info.obstacles === 3, `${info.obstacles} obstacles drawn`);
    assert(info.sonar?.range_m === 35 && info.sonar.azimuth_deg === 45 && info.sonar.elevation_deg === 15,
      `sonar drawn with ${JSON.stringify(info.sonar)}`);
    assert(!(await page.isHidden('#c-clear-fig')), 'no clearance chart');
    const text = await page.textContent('#progress');
    assert(text.startsWith('reopen-check'), `progress: ${text}`);
    await page.check('#sonar');
    await page.waitForTimeout(300);
    await page.locator('#view').screenshot({ path: join(SHOTS, 'reopened-sonar.png') });
    await page.uncheck('#sonar');
    return `3 obstacles, sonar ${JSON.stringify(info.sonar)}`;
  });

  await check('16 vehicles at 10 Hz for 10 minutes: incremental, decimated, cheap per frame', async () => {
    const doc = await (await page.request.get(`${BASE}/api/v1/presets/paper-no-obstacles`)).json();
    const vehicles = [], leaders = [];
    for (let k = 0; k < 4; k++) {
      doc.vehicles.forEach((v) => { const c = structuredClone(v); c.initial.position_m[1] += 60 * k; vehicles.push(c); });
      doc.structure.leaders_m.forEach((p) => leaders.push([p[0], p[1] + 60 * k, p[2]]));
    }
    Object.assign(doc, { name: 'sixteen', vehicles, duration_s: 600, record_every_s: 0.1 });
    doc.structure.leaders_m = leaders;
    await page.fill('#scenario', JSON.stringify(doc, null, 2));
    await page.fill('#pace', '30'); // 300 frames/s: every frame reaches the page (no gap)
    await page.fill('#every', '1');
    await page.evaluate(() => Object.assign(window.__shoal.state.perf, { frames: 0, frameMs: 0, draws: 0, drawMs: 0, drawMax: 0, renders: 0, renderMs: 0 }));
    const t0 = Date.now();
    await page.click('#start');
    await page.waitForFunction(() => window.__shoal.state.run?.name === 'sixteen' && window.__shoal.state.ended,
      null, { timeout: 180000, polling: 500 });
    const wall = (Date.now() - t0) / 1000;
    await page.waitForTimeout(500);
    const r = await page.evaluate(() => ({ perf: window.__shoal.state.perf, frames: window.__shoal.state.frames,
      t: window.__shoal.state.lastFrame.t_s, n: window.__shoal.state.run.n, status: window.__shoal.state.status,
      lens: window.__shoal.chartDefs().filter((d) => d.u).map((d) => d.u.data[0].length) }));
    assert(r.n === 16 && r.t === 600, `${r.n} vehicles, last frame at ${r.t} s (${r.status})`);
    assert(r.frames === 6001, `${r.frames} of 6001 frames reached the page (it fell behind)`);
    assert(r.lens.every((n) => n > 500 && n <= 2000), `chart lengths ${r.lens}`);
    const perFrame = r.perf.frameMs / r.perf.frames;
    const perDraw = r.perf.drawMs / Math.max(1, r.perf.draws);
    assert(perFrame < 2, `${perFrame.toFixed(2)} ms of main thread per 16-vehicle frame`);
    assert(perDraw < 100, `${perDraw.toFixed(1)} ms per chart redraw`);
    await page.screenshot({ path: join(SHOTS, 'sixteen.png') });
    return `${r.frames} frames in ${wall.toFixed(1)} s, ` +
      `${perFrame.toFixed(2)} ms/frame, redraw ${perDraw.toFixed(1)} ms mean / ${r.perf.drawMax.toFixed(0)} ms max over ${r.perf.draws}, ` +
      `3D ${(r.perf.renderMs / Math.max(1, r.perf.renders)).toFixed(0)} ms × ${r.perf.renders}; ${r.lens[0]} samples per series`;
  });

  await check('no console errors', async () => {
    assert(consoleErrors.length === 0, consoleErrors.join(' | '));
  });
} finally {
  await browser.close();
}

console.log(`${passed} passed, ${failed} failed`);
process.exit(failed === 0 ? 0 : 1);

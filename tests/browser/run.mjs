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
import { createRequire } from 'node:module';

const BASE = process.env.SHOAL_URL ?? 'http://127.0.0.1:8090';
const ROOT = resolve(dirname(fileURLToPath(import.meta.url)), '..', '..');
const SHOTS = process.env.SHOAL_SCREENSHOTS ?? join(ROOT, 'target', 'browser');
const CHROMIUM = process.env.CHROMIUM ?? '/usr/bin/chromium';
mkdirSync(SHOTS, { recursive: true });
// A WebSocket client for the test's own controller: Node ≥ 22's global one, or before that the
// `ws` that playwright-core bundles (the same browser-style API; no further dependency).
const NodeWebSocket = globalThis.WebSocket ?? createRequire(import.meta.url)('playwright-core/lib/utilsBundle').ws;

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
// The deliberate invalid documents' 422s (a scenario, a sweep) are logged by Chromium as failed
// resources: expected.
const expected = (text) => /status of 422/.test(text) && expected422-- > 0;
let expected422 = 2;
page.on('console', (m) => { if (m.type() === 'error' && !expected(m.text())) consoleErrors.push(m.text()); });
page.on('pageerror', (e) => consoleErrors.push(String(e)));
page.on('requestfailed', (r) => {
  // The WebSocket and downloads may be cut short on purpose, and a reload aborts the page's
  // own fetches in flight (net::ERR_ABORTED: no answer was lost); anything else is an error.
  const aborted = r.failure()?.errorText === 'net::ERR_ABORTED';
  if (!r.url().includes('/stream') && !aborted) {
    consoleErrors.push(`request failed: ${r.url()} (${r.failure()?.errorText})`);
  }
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

/**
 * An external controller, from Node: attaches to `url` (a session's `/control`), answers each
 * `observation` with `answer(obs)`, and resolves once the server sent `end` and closed, with
 * the observations' steps, the `end` message and any `error`s. Rejects after `timeoutMs`.
 */
function runController(url, answer, timeoutMs = 60000) {
  return new Promise((resolveRun, rejectRun) => {
    const seen = { hello: null, steps: [], end: null, errors: [] };
    const ws = new NodeWebSocket(url);
    const timer = setTimeout(() => { ws.close(); rejectRun(new Error(`controller: no end within ${timeoutMs} ms (${seen.steps.length} observations)`)); }, timeoutMs);
    ws.onmessage = (ev) => {
      const m = JSON.parse(String(ev.data));
      if (m.type === 'hello') seen.hello = m;
      else if (m.type === 'observation') {
        seen.steps.push(m.step);
        const reply = answer(m);
        if (reply) ws.send(JSON.stringify(reply));
      }
      else if (m.type === 'error') seen.errors.push(m);
      else if (m.type === 'end') seen.end = m;
    };
    ws.onerror = (ev) => { clearTimeout(timer); rejectRun(new Error(`controller socket: ${ev?.message ?? ev?.error?.message ?? 'error'}`)); };
    ws.onclose = (ev) => {
      clearTimeout(timer);
      if (seen.end) resolveRun(seen);
      else rejectRun(new Error(`controller: closed (${ev.code}) before end, after ${seen.steps.length} observations`));
    };
  });
}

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
    await page.evaluate(() => { window.__shoal.state.frames = 0; window.__shoal.state.hello = null; });
    // The list is rebuilt whenever a refresh answers (a session's end triggers one): a button
    // focused just before it was replaced takes no key. Press again until a stream opens.
    for (let attempt = 0; ; attempt++) {
      await btn.press('Enter'); // keyboard-operated
      const opened = await page.waitForFunction(() => window.__shoal.state.hello !== null, null,
        { timeout: 3000 }).then(() => true, () => false);
      if (opened) break;
      assert(attempt < 3, 'pressing Replay opened no stream');
    }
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
      // (and away from the event markers, full-height lines too)
      const free = (t) => [a, b].every((r) => r.intervals('stern').every((l) => l.every(([t0, t1]) => t < t0 || t > t1)) &&
        r.events.every((e) => Math.abs(e.t - t) > 1));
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

  await check('an external session shows "waiting for controller" and its URL; a controller from Node fills the Controller log; it completes', async () => {
    await page.fill('#pace', '');
    await page.fill('#every', '1');
    await page.selectOption('#preset', 'remus-turn');
    await page.waitForFunction(() => document.getElementById('scenario').value.includes('"remus-turn"'));
    const doc = JSON.parse(await page.inputValue('#scenario'));
    Object.assign(doc, { name: 'external-check', duration_s: 5 });
    doc.control = { kind: 'external', level: 'actuators', period_s: 0.1, timeout_s: 30 };
    await page.fill('#scenario', JSON.stringify(doc, null, 2));
    const before = await page.evaluate(() => window.__shoal.state.id);
    await page.click('#start');
    // The session waits at step 0 for its controller: the page says so, with the URL.
    await page.waitForFunction((b) => {
      const sh = window.__shoal;
      return sh.state.id && sh.state.id !== b && sh.state.hello && sh.controlStatus === 'waiting for controller';
    }, before, { timeout: 20000 });
    const id = await page.evaluate(() => window.__shoal.state.id);
    assert(await page.isVisible('#control-status'), 'the control status is hidden');
    assert((await page.textContent('#control-text')).trim() === 'waiting for controller', `status line: ${await page.textContent('#control-text')}`);
    const url = (await page.textContent('#control-url')).trim();
    assert(url === `${BASE.replace(/^http/, 'ws')}/api/v1/sessions/${id}/control`, `controller URL shown: ${url}`);
    assert(await page.isVisible('#control-url') && await page.isVisible('#control-copy'), 'the URL or its Copy button is hidden');
    assert(await page.isVisible('#ctl-panel'), 'the Controller log panel is hidden for an external session');
    assert((await page.evaluate(() => window.__shoal.controllerLog.length)) === 0, 'log entries before any controller');
    // The sessions list says it too (its line is updated by the session's poll).
    await page.waitForFunction((i) => document.querySelector(`#sessions li[data-id="${i}"] .ctl`)?.textContent === 'waiting for controller',
      id, { timeout: 15000 });
    const waiting = await (await page.request.get(`${BASE}/api/v1/sessions/${id}`)).json();
    assert(waiting.status === 'running' && waiting.control?.attached === false && waiting.control.waiting === true,
      `REST view while waiting: ${waiting.status} ${JSON.stringify(waiting.control)}`);
    await page.screenshot({ path: join(SHOTS, 'external-waiting.png') });

    // A controller attaches at the URL the page shows.
    const ctl = await runController(url, (obs) => ({
      type: 'command', step: obs.step, vehicles: [{ thrust_n: 3.86, stern_rad: 0, rudder_rad: 0 }],
      log: { note: 'hello from the test', step: obs.step },
    }));
    assert(ctl.hello?.session === id && ctl.hello.level === 'actuators', `hello ${JSON.stringify(ctl.hello)?.slice(0, 120)}`);
    assert(ctl.errors.length === 0, `errors: ${JSON.stringify(ctl.errors)}`);
    assert(ctl.end.status === 'completed', `controller's end: ${JSON.stringify(ctl.end)}`);
    // One observation per control period, every 10 steps from step 0 (the last one at the end,
    // t = 5 s, for the final state's command).
    const n = ctl.steps.length;
    assert(n >= 50 && ctl.steps.every((k, i) => k === 10 * i), `observations at steps ${ctl.steps.slice(0, 4)}… (${n})`);
    await page.waitForFunction((k) => {
      const sh = window.__shoal;
      return sh.state.ended && sh.controllerLog.length === k && document.querySelectorAll('#ctl-log li').length === k;
    }, n, { timeout: 20000 });
    const r = await page.evaluate(() => ({
      status: window.__shoal.state.status, control: window.__shoal.controlStatus,
      log: window.__shoal.controllerLog.map((e) => ({ step: e.step, t_s: e.t_s, kind: e.kind, log: e.log })),
      items: [...document.querySelectorAll('#ctl-log li')].map((li) => li.textContent),
      count: document.getElementById('ctl-count').textContent,
      statusHidden: document.getElementById('control-status').hidden,
    }));
    assert(r.status === 'completed', `session ${r.status}`);
    assert(r.control === '' && r.statusHidden, `control status after the end: "${r.control}"`);
    const want = [...ctl.steps].reverse(); // newest on top
    assert(r.log.map((e) => e.step).join() === want.join(), `log steps ${r.log.map((e) => e.step).slice(0, 5)}…, want ${want.slice(0, 5)}…`);
    assert(r.log.every((e) => e.kind === 'log' && e.log.note === 'hello from the test' && e.log.step === e.step), 'log objects differ from what the controller sent');
    const last = ctl.steps.at(-1);
    assert(Math.abs(r.log[0].t_s - last * 0.01) < 1e-9, `newest entry at t = ${r.log[0].t_s} s, step ${last}`);
    assert(r.items[0] === `t=${(last * 0.01).toFixed(2)} s: {"note":"hello from the test","step":${last}}`, `first line: ${r.items[0]}`);
    assert(r.items.at(-1) === 't=0.00 s: {"note":"hello from the test","step":0}', `last line: ${r.items.at(-1)}`);
    assert(r.count === `(${n})`, `count: ${r.count}`);
    await page.evaluate(() => { document.querySelector('aside').scrollTop = 0; document.querySelector('main').scrollTop = 0; });
    await page.screenshot({ path: join(SHOTS, 'external.png') });
    return `session ${id.slice(0, 8)}: waited for its controller; ${n} observations answered; ${r.log.length} log lines, newest "${r.items[0]}"`;
  });

  await check('command_held (on_timeout hold, a silent controller) shows once per step, not per vehicle; the status words', async () => {
    const id = await postPreset('paper-no-obstacles', (d) => {
      d.name = 'held-check';
      d.duration_s = 2;
      d.realtime_factor = null;
      // attach_timeout_s (default 60 s) bounds the wait for the first controller to attach;
      // timeout_s each command after (2 s: three holds).
      d.control = { kind: 'external', level: 'actuators', period_s: 0.5, timeout_s: 2, on_timeout: 'hold' };
    });
    // A controller that answers step 0 and then says nothing (but stays attached): every later
    // command is held, for each of the 4 vehicles (3 holds of 2 s).
    const url = `${BASE.replace(/^http/, 'ws')}/api/v1/sessions/${id}/control`;
    const zero = { thrust_n: 3, stern_rad: 0, rudder_rad: 0 };
    const ctl = await runController(url, (obs) => (obs.step === 0
      ? { type: 'command', step: 0, vehicles: [zero, zero, zero, zero], log: { note: 'first and last' } }
      : null));
    const info = await waitEnded(id, 60000);
    assert(info.status === 'completed', `held-check ${info.status} (${info.reason})`);
    const cmds = (await (await page.request.get(`${BASE}/api/v1/sessions/${id}/commands`)).text()).trim().split('\n').map((l) => JSON.parse(l));
    const heldSteps = cmds.filter((c) => c.held).map((c) => c.step);
    assert(heldSteps.length >= 3 && ctl.steps.length === cmds.length, `command log: ${heldSteps.length} held steps of ${cmds.length}; ${ctl.steps.length} observations`);
    await page.click('#refresh');
    const btn = page.locator(`#sessions li button[aria-label="Replay held-check session ${id.slice(0, 8)}"]`);
    await btn.waitFor({ timeout: 10000 });
    await btn.click();
    await page.waitForFunction((i) => window.__shoal.state.id === i && window.__shoal.state.ended &&
      window.__shoal.controllerLog.length > 0 && document.querySelectorAll('#ctl-log li').length === window.__shoal.controllerLog.length,
    id, { timeout: 20000 });
    const r = await page.evaluate(() => ({
      log: window.__shoal.controllerLog.map((e) => ({ step: e.step, kind: e.kind })),
      first: document.querySelector('#ctl-log li')?.textContent,
      n: window.__shoal.state.run.n,
    }));
    assert(r.n === 4, `${r.n} vehicles`);
    const want = [...heldSteps].reverse().map((step) => `held@${step}`).concat('log@0');
    const got = r.log.map((e) => `${e.kind}@${e.step}`);
    assert(got.join() === want.join(), `lines ${got}; want ${want} (the command log's held steps ${heldSteps})`);
    assert(r.first === `t=${(heldSteps.at(-1) * 0.01).toFixed(2)} s: command held (timeout)`, `newest line: ${r.first}`);
    // The status words for each state of the link (the REST view's `control`).
    const words = await page.evaluate(async () => {
      const { controlStatus } = await import('/web/control.js');
      const v = (status, control) => controlStatus({ id: 'x', status, control })?.text ?? null;
      return [
        v('running', { attached: false, waiting: true, step: 0, replay: false }),
        v('running', { attached: true, waiting: true, step: 30, replay: false }),
        v('running', { attached: true, waiting: false, step: null, replay: false }),
        v('running', { attached: false, waiting: false, step: null, replay: true }),
        v('completed', { attached: false, waiting: false, step: null, replay: false }),
        v('running', undefined),
      ];
    });
    const wantWords = ['waiting for controller', 'controller thinking (step 30)', 'controller attached', 'replaying command log', null, null];
    assert(JSON.stringify(words) === JSON.stringify(wantWords), `status words ${JSON.stringify(words)}`);
    return `${heldSteps.length} held steps × 4 vehicles → ${heldSteps.length} held lines + 1 log line; newest "${r.first}"`;
  });

  // ------------------------------------------------------------ the operator panel

  const op = {}; // the operator session: its id, the commands GET /operator-commands lists
  await check('the operator panel: Recall and Add obstacle on a paced formation session are accepted and listed by GET /operator-commands', async () => {
    await page.selectOption('#preset', 'paper-no-obstacles');
    await page.waitForFunction(() => document.getElementById('scenario').value.includes('"paper-no-obstacles"'));
    const doc = JSON.parse(await page.inputValue('#scenario'));
    Object.assign(doc, { name: 'operator-check', duration_s: 90 });
    await page.fill('#scenario', JSON.stringify(doc, null, 2));
    await page.fill('#pace', '6'); // 90 s at 6× real time: 15 s to press the buttons in
    await page.fill('#every', '1');
    const before = await page.evaluate(() => window.__shoal.state.id);
    await page.click('#start');
    await page.waitForFunction((b) => {
      const st = window.__shoal.state;
      return st.id && st.id !== b && st.frames > 20 && !document.getElementById('op-fields').disabled;
    }, before, { timeout: 20000 });
    op.id = await page.evaluate(() => window.__shoal.state.id);
    assert(await page.isVisible('#op-panel'), 'the operator panel is hidden');
    const recall = await page.$$eval('#op-recall button', (bs) => bs.map((b) => ({ text: b.textContent, col: getComputedStyle(b).borderLeftColor })));
    assert(recall.map((b) => b.text).join() === 'Recall 0,Recall 1,Recall 2,Recall 3', `recall buttons ${recall.map((b) => b.text)}`);
    assert(recall[1].col === 'rgb(213, 94, 0)', `Recall 1 in ${recall[1].col}, not vehicle 1's colour`);
    const reason = (await page.textContent('#op-reason')).trim();
    assert(reason === '', `reason shown while enabled: ${reason}`);
    const reply = async (what) => {
      await page.waitForFunction((w) => {
        const r = document.getElementById('op-reply');
        return r.dataset.state === 'error' || (r.dataset.state === 'accepted' && r.textContent.includes(w));
      }, what, { timeout: 10000 });
      const r = await page.evaluate(() => ({ state: document.getElementById('op-reply').dataset.state, text: document.getElementById('op-reply').textContent }));
      assert(r.state === 'accepted', `${what}: ${r.text}`);
      assert(/accepted \(#\d+\), applied at step \d+, t = [\d.]+ s/.test(r.text), `reply: ${r.text}`);
      return r.text;
    };
    await page.click('#op-recall button[data-vehicle="1"]');
    const r1 = await reply('recall vehicle 1');
    // The obstacle's centre is prefilled ahead of the formation (north: ψ_ld = 0 at first).
    const f = await page.evaluate(() => {
      const v = (id) => Number(document.getElementById(id).value);
      const ls = window.__shoal.state.lastFrame.vehicles.map((x) => x.leader_m);
      return { x: v('op-ox'), y: v('op-oy'), z: v('op-oz'), r: v('op-or'), cx: ls.reduce((s, p) => s + p[0], 0) / ls.length };
    });
    assert(f.r === 5 && f.x > f.cx + 30 && f.x < f.cx + 50, `obstacle prefilled at (${f.x}, ${f.y}, ${f.z}) r ${f.r}; leaders' centroid x ${f.cx}`);
    await page.click('#op-add');
    const r2 = await reply('add obstacle');
    const cmds = await (await page.request.get(`${BASE}/api/v1/sessions/${op.id}/operator-commands`)).json();
    assert(Array.isArray(cmds) && cmds.length === 2, `GET /operator-commands: ${JSON.stringify(cmds)}`);
    assert(cmds[0].command.type === 'recall' && cmds[0].command.vehicle === 1, `first command ${JSON.stringify(cmds[0])}`);
    // What the page sent (the prefilled centre follows the formation until edited).
    const sent = await page.evaluate(() => window.__shoal.operator.replies.map((x) => x.command));
    const sphere = cmds[1].command.obstacle?.sphere;
    assert(cmds[1].command.type === 'add_obstacle' && sphere?.radius_m === 5 &&
      JSON.stringify(sphere.center_m) === JSON.stringify(sent[1].obstacle.sphere.center_m),
    `second command ${JSON.stringify(cmds[1])} (sent ${JSON.stringify(sent[1])})`);
    assert(cmds.every((c, i) => c.seq === i && Number.isInteger(c.step) && Number.isFinite(c.t_s)), `seq/step/t_s ${JSON.stringify(cmds)}`);
    // Applied: the stream's operator event draws the sphere, and the clearance chart appears.
    await page.waitForFunction(() => window.__shoal.view.info().obstacles === 1, null, { timeout: 10000 });
    await page.waitForSelector('#c-clear-fig:not([hidden])', { state: 'attached', timeout: 5000 });
    return `session ${op.id.slice(0, 8)}: "${r1}"; "${r2}"`;
  });

  await check('the operator panel shows a refused command\'s path (at_s in the past); Remove takes the added obstacle out of the 3D view', async () => {
    expected422 += 1; // the deliberate 422, logged by Chromium as a failed resource
    await page.fill('#op-at', '0');
    await page.click('#op-recall button[data-vehicle="2"]');
    await page.waitForFunction(() => document.getElementById('op-reply').dataset.state === 'error', null, { timeout: 10000 });
    const paths = await page.$$eval('#op-reply .error-path', (xs) => xs.map((x) => x.textContent));
    assert(paths.includes('at_s'), `paths shown: ${JSON.stringify(paths)} (${await page.textContent('#op-reply')})`);
    assert(await page.getAttribute('#op-at', 'aria-invalid') === 'true', 'the at field is not marked invalid');
    const refused = (await page.textContent('#op-reply')).replace(/\s+/g, ' ');
    await page.fill('#op-at', '');
    const k = await page.evaluate(() => window.__shoal.events().find((e) => e.command?.type === 'add_obstacle').obstacle);
    assert(await page.inputValue('#op-rm') === String(k), `remove list at ${await page.inputValue('#op-rm')}, the added obstacle is ${k}`);
    await page.click('#op-remove');
    await page.waitForFunction(() => window.__shoal.view.info().obstacles === 0, null, { timeout: 10000 });
    assert(await page.getAttribute('#op-at', 'aria-invalid') === null, 'the at field is still marked invalid');
    const cmds = await (await page.request.get(`${BASE}/api/v1/sessions/${op.id}/operator-commands`)).json();
    assert(cmds.map((c) => c.command.type).join() === 'recall,add_obstacle,remove_obstacle', `commands ${cmds.map((c) => c.command.type)}`);
    assert(cmds[2].command.obstacle === k, `removed ${cmds[2].command.obstacle}, added ${k}`);
    op.cmds = cmds;
    await page.waitForTimeout(800); // the charts' next redraws
    await page.evaluate(() => { document.querySelector('aside').scrollTop = 0; document.querySelector('main').scrollTop = 0; });
    await page.screenshot({ path: join(SHOTS, 'operator.png') });
    return `refused: "${refused.slice(0, 100)}"; obstacle ${k} removed`;
  });

  await check('operator events mark the charts\' time axes at their times; the panel is greyed once the session has ended', async () => {
    await page.waitForFunction((i) => window.__shoal.state.id === i && window.__shoal.state.ended, op.id, { timeout: 60000, polling: 250 });
    await page.waitForTimeout(400);
    const r = await page.evaluate(() => ({
      events: window.__shoal.events().map((e) => ({ kind: e.kind, t: e.t, step: e.step, seq: e.seq, label: e.label })),
      range: { ...document.getElementById('c-range').dataset },
      thrust: { ...document.getElementById('c-thrust').dataset },
      applied: document.getElementById('op-applied').dataset.count,
      disabled: document.getElementById('op-fields').disabled,
      reason: document.getElementById('op-reason').textContent,
      status: window.__shoal.state.status,
      legend: document.getElementById('chart-legend').textContent,
    }));
    assert(r.status === 'completed', `session ${r.status}`);
    const ops = r.events.filter((e) => e.kind === 'operator');
    assert(ops.length === 3, `${ops.length} operator events: ${JSON.stringify(ops)}`);
    ops.forEach((e, i) => {
      const c = op.cmds[i];
      assert(e.seq === c.seq && e.step === c.step && Math.abs(e.t - c.t_s) < 1e-9, `event ${JSON.stringify(e)} vs command ${JSON.stringify(c)}`);
    });
    assert(ops[0].label === 'recall 1', `label ${ops[0].label}`);
    assert(r.range.operatorMarkers === '3' && r.thrust.operatorMarkers === '3', `operator markers drawn: r_e−c ${r.range.operatorMarkers}, thrust ${r.thrust.operatorMarkers}`);
    assert(Number(r.range.markers) === r.events.length, `${r.range.markers} markers on r_e−c, ${r.events.length} events`);
    assert(r.applied === '3', `applied count ${r.applied}`);
    assert(r.disabled && r.reason.includes('completed'), `panel after the end: disabled ${r.disabled}, "${r.reason}"`);
    assert(r.legend.includes('operator command'), `chart legend: ${r.legend}`);
    // The tooltip: the cursor over the recall's marker names it.
    const title = await page.evaluate((t) => {
      const d = window.__shoal.chartDefs().find((x) => x.id === 'c-range');
      d.u.setCursor({ left: d.u.valToPos(t, 'x'), top: 20 });
      const title = d.u.over.title;
      d.u.setCursor({ left: -10, top: -10 }); // the cursor off the plot again (the screenshot)
      return title;
    }, ops[0].t);
    assert(title.includes('operator: recall vehicle 1'), `tooltip "${title}"`);
    await page.evaluate(() => { document.querySelector('aside').scrollTop = 0; document.querySelector('main').scrollTop = 0; });
    await page.screenshot({ path: join(SHOTS, 'operator-ended.png') });
    const others = [...new Set(r.events.filter((e) => e.kind !== 'operator').map((e) => e.kind))];
    return `${r.events.length} markers (${ops.length} operator${others.length ? '; also ' + others.join(', ') : ''}); tooltip "${title}"`;
  });

  await check('a replayed operator session shows its operator markers again; a session not under formation control greys the panel', async () => {
    await page.click('#refresh');
    const btn = page.locator(`#sessions li button[aria-label="Replay operator-check session ${op.id.slice(0, 8)}"]`);
    await btn.waitFor({ timeout: 10000 });
    await page.evaluate(() => { window.__shoal.state.frames = 0; });
    await btn.click();
    await page.waitForFunction((i) => window.__shoal.state.id === i && window.__shoal.state.ended && window.__shoal.state.frames > 100, op.id, { timeout: 20000 });
    await page.waitForTimeout(400);
    const replay = await page.evaluate(() => ({
      ops: window.__shoal.events().filter((e) => e.kind === 'operator').length,
      markers: document.getElementById('c-range').dataset.operatorMarkers,
      obstacles: window.__shoal.view.info().obstacles,
      disabled: document.getElementById('op-fields').disabled,
    }));
    assert(replay.ops === 3 && replay.markers === '3', `replay: ${JSON.stringify(replay)}`);
    assert(replay.obstacles === 0 && replay.disabled, `replay: ${JSON.stringify(replay)}`);
    // An open-loop session, paced so that it still runs while watched.
    const id = await postPreset('remus-turn', (d) => { d.name = 'open-loop-check'; d.duration_s = 60; d.realtime_factor = 2; });
    await page.click('#refresh');
    const watch = page.locator(`#sessions li button[aria-label="Watch open-loop-check session ${id.slice(0, 8)}"]`);
    await watch.waitFor({ timeout: 10000 });
    await watch.click();
    await page.waitForFunction((i) => window.__shoal.state.id === i && window.__shoal.state.hello && window.__shoal.state.frames > 2, id, { timeout: 20000 });
    const r = await page.evaluate(() => ({
      shown: !document.getElementById('op-panel').hidden,
      disabled: document.getElementById('op-fields').disabled,
      formsHidden: document.getElementById('op-fields').hidden,
      reason: document.getElementById('op-reason').textContent,
    }));
    assert(r.shown && r.disabled && r.formsHidden && /formation control/.test(r.reason) && r.reason.includes('open_loop'), `open loop: ${JSON.stringify(r)}`);
    await page.click('#cancel');
    await waitEnded(id, 15000);
    return `replay: ${replay.ops} operator markers; open loop: "${r.reason}"`;
  });

  // ------------------------------------------------------------ the sweep view

  const sweepApi = async (path) => {
    const r = await page.request.get(`${BASE}/api/v1/sweeps${path}`);
    assert(r.ok(), `GET /sweeps${path}: ${r.status()} ${await r.text()}`);
    return r.json();
  };
  const sweep = {}; // the small sweep: its id, its rows from GET /results
  const SMALL = {
    name: 'browser-2x2', base: 'paper-fig1',
    vary: [
      { path: 'duration_s', values: [20] },
      { path: 'control.gains.k_R', values: [1, 3] },
      { path: 'control.gains.k_u', values: [200, 800] },
      { path: 'vehicles[*].initial.position_m[0]', normal: { mean: 0, std: 2 }, offset: true },
    ],
    samples: 2, seed: 7,
  };

  await check('a bad sweep document shows the error path vary[0].path', async () => {
    await page.click('#tab-sweeps');
    await page.waitForSelector('#sweeps-panel:not([hidden])', { timeout: 5000 });
    assert(await page.isHidden('#live-panel'), 'the live view is still shown');
    const example = JSON.parse(await page.inputValue('#sweep-doc'));
    assert(example.base === 'paper-fig1' && example.vary.length === 4, `example ${JSON.stringify(example)}`);
    await page.fill('#sweep-doc', JSON.stringify({ base: 'paper-fig1', vary: [{ path: 'name', values: [1] }] }));
    await page.click('#sweep-submit');
    await page.waitForSelector('#sweep-errors .error-path', { timeout: 10000 });
    const paths = await page.$$eval('#sweep-errors .error-path', (xs) => xs.map((x) => x.textContent));
    assert(paths.includes('vary[0].path'), `paths shown: ${JSON.stringify(paths)}`);
    assert(await page.getAttribute('#sweep-doc', 'aria-invalid') === 'true', 'editor not marked invalid');
    const text = await page.textContent('#sweep-errors');
    return text.replace(/\s+/g, ' ').slice(0, 120);
  });

  await check('a 2×2 grid × 2 samples sweep from the editor completes; its table equals GET /results', async () => {
    await page.fill('#sweep-doc', JSON.stringify(SMALL, null, 2));
    await page.click('#sweep-submit');
    await page.waitForSelector('#sweep-errors.ok', { timeout: 10000 });
    await page.waitForFunction(() => {
      const s = window.__shoal.sweeps.state;
      return s.info?.name === 'browser-2x2' && s.info.status === 'completed' && s.rows.length === 8 && !s.polling;
    }, null, { timeout: 60000, polling: 200 });
    sweep.id = await page.evaluate(() => window.__shoal.sweeps.state.id);
    const info = await sweepApi(`/${sweep.id}`);
    assert(info.total === 8 && info.done === 8 && info.grid_points === 4 && info.samples === 2, `info ${JSON.stringify(info)}`);
    const res = await sweepApi(`/${sweep.id}/results?format=json&since=0&limit=100`);
    assert(res.rows.length === 8 && res.status === 'completed', `results: ${res.rows.length} rows, ${res.status}`);
    sweep.rows = new Map(res.rows.map((r) => [r.variant, r]));
    sweep.info = info;
    const table = await page.$$eval('#sweep-rows tbody tr', (trs) => trs.map((tr) => ({
      variant: Number(tr.dataset.variant),
      cells: [...tr.cells].map((td) => ({ key: td.dataset.key, v: td.dataset.v ?? null, text: td.textContent })),
    })));
    assert(table.length === 8, `${table.length} rows in the table`);
    assert(table.map((r) => r.variant).join() === '0,1,2,3,4,5,6,7', `order ${table.map((r) => r.variant)}`);
    let compared = 0;
    for (const tr of table) {
      const row = sweep.rows.get(tr.variant);
      assert(row, `variant ${tr.variant} is not in /results`);
      for (const c of tr.cells) {
        if (c.key.startsWith('v:')) {
          const want = row.values[c.key.slice(2)];
          assert(Number(c.v) === want, `variant ${tr.variant} ${c.key}: table ${c.v}, JSON ${want}`);
          compared++;
        } else if (c.key.startsWith('m:')) {
          const want = row.metrics[c.key.slice(2)];
          assert(want === null ? c.v === null && c.text === '–' : Number(c.v) === want,
            `variant ${tr.variant} ${c.key}: table ${c.v} (${c.text}), JSON ${want}`);
          compared++;
        } else if (c.key === 'status') {
          assert(c.text === row.status, `variant ${tr.variant} status ${c.text}, JSON ${row.status}`);
        }
      }
    }
    const cols = table[0].cells.filter((c) => c.key.startsWith('v:')).map((c) => c.key.slice(2));
    assert(cols.join() === info.columns.join(), `value columns ${cols}, sweep ${info.columns}`);
    // Sorting by a metric, then back.
    const metric = 'max_abs_final_range_error_m';
    await page.click(`#sweep-rows th[data-key="m:${metric}"] button`);
    const sorted = await page.$$eval(`#sweep-rows tbody td[data-key="m:${metric}"]`, (tds) => tds.map((td) => Number(td.dataset.v)));
    assert(sorted.every((v, i) => i === 0 || sorted[i - 1] <= v), `not ascending: ${sorted}`);
    assert(await page.getAttribute(`#sweep-rows th[data-key="m:${metric}"]`, 'aria-sort') === 'ascending', 'aria-sort');
    await page.click('#sweep-rows th[data-key="variant"] button');
    const statuses = [...sweep.rows.values()].map((r) => r.status);
    return `${table.length} rows, ${compared} cells equal to the JSON; statuses ${[...new Set(statuses)]}; sorted by ${metric}`;
  });

  await check('the sweep\'s scatter has 8 finite points at the rows\' values; the CSV link downloads all rows', async () => {
    await page.selectOption('#sweep-sc-column', 'control.gains.k_R');
    await page.selectOption('#sweep-sc-metric', 'max_abs_final_range_error_m');
    const sc = await page.evaluate(() => {
      const u = window.__shoal.sweeps.scatter();
      const pts = [];
      for (let k = 1; k < u.data.length; k++) {
        u.data[k].forEach((y, i) => { if (y != null && Number.isFinite(y) && Number.isFinite(u.data[0][i])) pts.push([u.data[0][i], y, k]); });
      }
      return { pts, paths: u.series.slice(1).map((s) => s.points.show && typeof s.paths === 'function'), w: u.width, h: u.height };
    });
    assert(sc.pts.length === 8, `${sc.pts.length} finite points`);
    const want = [...sweep.rows.values()].map((r) => `${r.values['control.gains.k_R']}|${r.metrics.max_abs_final_range_error_m}`).sort();
    const got = sc.pts.map(([x, y]) => `${x}|${y}`).sort();
    assert(want.join() === got.join(), `points ${got} vs rows ${want}`);
    const href = await page.getAttribute('#sweep-csv', 'href');
    assert(href === `/api/v1/sweeps/${sweep.id}/results?format=csv`, `href ${href}`);
    const csv = await (await page.request.get(BASE + href)).text();
    const lines = csv.trim().split('\n');
    const header = ['variant', ...sweep.info.columns, 'status', ...sweep.info.metrics, 'reason'].join(',');
    assert(lines.length === 9 && lines[0] === header, `CSV: ${lines.length} lines, header ${lines[0].slice(0, 80)}`);
    return `${sc.pts.length} points on ${sc.w}x${sc.h}; CSV ${lines.length} lines`;
  });

  await check('the heatmap draws 4 cells, each the mean over samples from /aggregate, in distinct colours', async () => {
    const agg = await sweepApi(`/${sweep.id}/aggregate`);
    assert(agg.grid.length === 4, `${agg.grid.length} grid points in /aggregate`);
    // A metric whose mean differs at every grid point (at 20 s several do not depend on k_R).
    const means = (m) => agg.grid.map((g) => g.aggregate.metrics.find((x) => x.metric === m)?.mean);
    const distinct = sweep.info.metrics.filter((m) => { const v = means(m); return v.every(Number.isFinite) && new Set(v).size === 4; });
    const metric = ['v0_converged_s', 'v0_v2_rate_per_s'].find((m) => distinct.includes(m)) ?? distinct[0];
    assert(metric, 'no metric differs between the 4 grid points');
    await page.selectOption('#sweep-hm-metric', metric);
    await page.selectOption('#sweep-hm-x', 'control.gains.k_R');
    await page.selectOption('#sweep-hm-y', 'control.gains.k_u');
    await page.selectOption('#sweep-sc-metric', metric); // for the screenshot
    const h = await page.evaluate(() => {
      const heat = window.__shoal.sweeps.heat();
      const c = document.getElementById('sweep-heat');
      const g = c.getContext('2d');
      const pr = c.width / c.clientWidth;
      const px = heat.cells.map((cell) => {
        const [x, y] = cell.rect;
        return Array.from(g.getImageData(Math.round((x + 5) * pr), Math.round((y + 5) * pr), 1, 1).data.slice(0, 3));
      });
      return { cells: heat.cells.map(({ x, y, value, colour }) => ({ x, y, value, colour })), px, xs: heat.xs, ys: heat.ys };
    });
    assert(h.cells.length === 4 && h.xs.join() === '1,3' && h.ys.join() === '200,800', `cells ${JSON.stringify(h.cells)}`);
    for (const cell of h.cells) {
      const g = agg.grid.find((p) => p.values.some(([c, v]) => c === 'control.gains.k_R' && v === cell.x) &&
        p.values.some(([c, v]) => c === 'control.gains.k_u' && v === cell.y));
      const mean = g.aggregate.metrics.find((m) => m.metric === metric).mean;
      assert(Math.abs(cell.value - mean) <= 1e-12 * Math.max(1, Math.abs(mean)), `cell (${cell.x}, ${cell.y}): ${cell.value}, /aggregate ${mean}`);
    }
    const keys = h.px.map((p) => p.join(','));
    assert(new Set(keys).size === 4, `${new Set(keys).size} distinct cell colours: ${keys.join(' | ')}`);
    h.px.forEach((p, i) => {
      const m = /rgb\((\d+),(\d+),(\d+)\)/.exec(h.cells[i].colour).slice(1).map(Number);
      assert(p.every((v, k) => Math.abs(v - m[k]) <= 2), `cell ${i} pixel ${p}, colour ${h.cells[i].colour}`);
    });
    await page.evaluate(() => { document.querySelector('#sweeps-panel main').scrollTop = 0; });
    await page.screenshot({ path: join(SHOTS, 'sweeps.png') });
    await page.setViewportSize({ width: 1280, height: 1400 });
    await page.waitForTimeout(500);
    await page.screenshot({ path: join(SHOTS, 'sweeps-full.png') });
    await page.setViewportSize({ width: 1280, height: 720 });
    await page.waitForTimeout(300);
    return `${metric}: ` + h.cells.map((c) => `(${c.x}, ${c.y}) ${c.value.toFixed(3)}`).join(', ');
  });

  await check('clicking a row opens that variant as a session, in the live view, with its values', async () => {
    const k = 5;
    const row = sweep.rows.get(k);
    const before = await page.evaluate(() => window.__shoal.state.id);
    await page.click(`#sweep-rows tbody tr[data-variant="${k}"] td[data-key="status"]`);
    await page.waitForFunction((b) => window.__shoal.state.id && window.__shoal.state.id !== b && window.__shoal.state.frames > 10,
      before, { timeout: 20000 });
    assert(await page.isVisible('#live-panel') && await page.isHidden('#sweeps-panel'), 'the live view is not shown');
    const id = await page.evaluate(() => window.__shoal.state.id);
    const doc = await (await page.request.get(`${BASE}/api/v1/sessions/${id}/scenario`)).json();
    const variant = await sweepApi(`/${sweep.id}/variants/${k}`);
    const base = await (await page.request.get(`${BASE}/api/v1/presets/paper-fig1`)).json();
    const v = row.values;
    assert(doc.duration_s === 20 && v.duration_s === 20, `duration_s ${doc.duration_s}`);
    assert(doc.control.gains.k_R === v['control.gains.k_R'] && doc.control.gains.k_u === v['control.gains.k_u'],
      `gains k_R ${doc.control.gains.k_R} k_u ${doc.control.gains.k_u}, row ${JSON.stringify(v)}`);
    doc.vehicles.forEach((veh, i) => {
      const off = v[`vehicles[${i}].initial.position_m[0]`];
      assert(Number.isFinite(off), `no column for vehicle ${i}: ${Object.keys(v)}`);
      const want = base.vehicles[i].initial.position_m[0] + off;
      assert(Math.abs(veh.initial.position_m[0] - want) < 1e-9, `vehicle ${i} x ${veh.initial.position_m[0]}, base + offset ${want}`);
      assert(veh.initial.position_m[0] === variant.vehicles[i].initial.position_m[0], `vehicle ${i}: session and /variants/${k} differ`);
    });
    return `session ${id.slice(0, 8)}: k_R ${doc.control.gains.k_R}, k_u ${doc.control.gains.k_u}, x0 ${doc.vehicles.map((x) => x.initial.position_m[0].toFixed(3))}`;
  });

  await check('clicking a point of the scatter opens its variant as a session', async () => {
    await page.click('#tab-sweeps');
    await page.waitForFunction(() => window.__shoal.sweeps.scatter()?.width > 0, null, { timeout: 5000 });
    const p = await page.evaluate(() => {
      const u = window.__shoal.sweeps.scatter();
      const pt = window.__shoal.sweeps.state.scatterPts.at(-1);
      const r = u.over.getBoundingClientRect();
      return { x: r.left + u.valToPos(pt.x, 'x'), y: r.top + u.valToPos(pt.py, 'y'), variant: pt.row.variant };
    });
    const before = await page.evaluate(() => window.__shoal.state.id);
    await page.mouse.click(p.x, p.y);
    await page.waitForFunction((b) => window.__shoal.state.id && window.__shoal.state.id !== b, before, { timeout: 20000 });
    assert(await page.isVisible('#live-panel'), 'the live view is not shown');
    const id = await page.evaluate(() => window.__shoal.state.id);
    const doc = await (await page.request.get(`${BASE}/api/v1/sessions/${id}/scenario`)).json();
    const variant = await sweepApi(`/${sweep.id}/variants/${p.variant}`);
    assert(JSON.stringify(doc.control.gains) === JSON.stringify(variant.control.gains) &&
      doc.vehicles.every((v, i) => v.initial.position_m[0] === variant.vehicles[i].initial.position_m[0]),
    `session ${id.slice(0, 8)} is not variant ${p.variant}`);
    return `variant ${p.variant} → session ${id.slice(0, 8)}`;
  });

  await check('a longer sweep\'s rows arrive while it runs (results?since=); Cancel ends it cancelled; Delete removes it', async () => {
    await page.click('#tab-sweeps');
    // 800 runs of the 300 s scenario: tens of seconds of work on 2 workers even on a fast
    // machine, so the sweep is still running when it is cancelled (80 ended within ~2 s).
    const long = { name: 'browser-long', base: 'paper-fig1',
      vary: [{ path: 'duration_s', values: [300] }, { path: 'control.gains.k_R', values: [0.5, 1, 1.5, 2, 2.5, 3, 3.5, 4] }],
      samples: 100, seed: 3 };
    await page.fill('#sweep-doc', JSON.stringify(long, null, 2));
    await page.click('#sweep-submit');
    await page.waitForFunction(() => window.__shoal.sweeps.state.info?.name === 'browser-long', null, { timeout: 10000 });
    const id = await page.evaluate(() => window.__shoal.sweeps.state.id);
    // The table grows poll by poll: at least two different non-zero row counts before the end.
    const seen = new Set();
    const t0 = Date.now();
    while (seen.size < 2 && Date.now() - t0 < 60000) {
      const n = await page.evaluate(() => window.__shoal.sweeps.state.rows.length);
      if (n > 0) seen.add(n);
      await page.waitForTimeout(150);
    }
    assert(seen.size >= 2, `row counts seen while running: ${[...seen]}`);
    const running = await page.evaluate(() => ({ status: window.__shoal.sweeps.state.info.status, bar: document.getElementById('sweep-bar').value }));
    assert(running.status === 'running' && running.bar > 0, `while running: ${JSON.stringify(running)}`);
    await page.click('#sweep-cancel');
    await page.waitForFunction(() => window.__shoal.sweeps.state.info?.status === 'cancelled' && !window.__shoal.sweeps.state.polling,
      null, { timeout: 30000 });
    const info = await sweepApi(`/${id}`);
    assert(info.status === 'cancelled', `status ${info.status}`);
    assert(info.done > 0 && info.done < info.total, `done ${info.done} of ${info.total}`);
    // Every finished row reached the page once, as in GET /results.
    const res = await sweepApi(`/${id}/results?format=json&since=0&limit=1000`);
    const mine = await page.evaluate(() => window.__shoal.sweeps.state.rows.map((r) => r.variant));
    assert(mine.length === info.done && new Set(mine).size === mine.length, `${mine.length} rows on the page (${new Set(mine).size} distinct), done ${info.done}`);
    assert(mine.join() === res.rows.map((r) => r.variant).join(), 'the page\'s rows are not those of /results, in completion order');
    const pager = await page.textContent('#sweep-pager');
    assert(pager.includes(`of ${info.done} (${info.total} variants)`), `pager: ${pager}`);
    const li = page.locator(`#sweep-list li[data-id="${id}"]`);
    await page.waitForFunction((i) => document.querySelector(`#sweep-list li[data-id="${i}"] .st`)?.textContent === 'cancelled', id, { timeout: 5000 });
    await li.locator('button', { hasText: 'Delete' }).click();
    await page.waitForFunction((i) => !document.querySelector(`#sweep-list li[data-id="${i}"]`), id, { timeout: 5000 });
    const gone = await page.request.get(`${BASE}/api/v1/sweeps/${id}`);
    assert(gone.status() === 404, `GET after DELETE: ${gone.status()}`);
    assert(await page.isHidden('#sweep-detail'), 'the deleted sweep is still shown');
    return `row counts seen while running ${[...seen].join(', ')}; cancelled after ${info.done} of ${info.total} variants`;
  });

  await check('no console errors', async () => {
    assert(consoleErrors.length === 0, consoleErrors.join(' | '));
  });
} finally {
  await browser.close();
}

console.log(`${passed} passed, ${failed} failed`);
process.exit(failed === 0 ? 0 : 1);

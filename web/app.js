// Shoal dashboard: talks only to the public REST + WebSocket API (api/README.md).
// app.js wires the page; run.js holds a run's series, charts.js the uPlot charts (Figs. 2–4,
// V₂, clearance, actuators), view3d.js the three.js view (Fig. 1), sweeps.js the sweep view,
// control.js the external controller's status and log, operator.js the operator panel.
import { Run, loadRun } from './run.js';
import { ChartSet, MARKERS, buildLayout, colour, composeCanvas, downloadCanvas } from './charts.js';
import { createView, ned } from './view3d.js';
import { initSweeps } from './sweeps.js';
import { showProblem as renderProblem } from './problem.js';
import { sessionEnded } from './status.js';
import { ControllerLog, controlStatus, controlUrl, isExternal } from './control.js';
import { OperatorPanel } from './operator.js';

const API = '/api/v1';

const $ = (id) => document.getElementById(id);
const el = {
  status: $('status'), preset: $('preset'), presetDesc: $('preset-desc'), scenario: $('scenario'),
  pace: $('pace'), every: $('every'), validate: $('validate'), start: $('start'), errors: $('errors'),
  progress: $('progress'), bar: $('progress-bar'), pause: $('pause'), resume: $('resume'),
  cancel: $('cancel'), csv: $('csv'), refresh: $('refresh'), sessions: $('sessions'),
  view: $('view'), legend: $('legend'), follow: $('follow'), sonar: $('sonar'), fit: $('fit'), png: $('png'),
  cmpA: $('cmp-a'), cmpB: $('cmp-b'), compare: $('compare'), compareExit: $('compare-exit'),
  charts: $('charts'), chartLegend: $('chart-legend'), token: $('token'),
  tabLive: $('tab-live'), tabSweeps: $('tab-sweeps'), livePanel: $('live-panel'), sweepsPanel: $('sweeps-panel'),
  controlStatus: $('control-status'), controlText: $('control-text'), controlAttach: $('control-attach'),
  controlUrl: $('control-url'), controlCopy: $('control-copy'),
  ctlPanel: $('ctl-panel'), ctlLog: $('ctl-log'), ctlCount: $('ctl-count'),
};
// The operator panel's elements: ids `op-…` in index.html.
const opEl = Object.fromEntries(['panel', 'reason', 'fields', 'recall', 'at', 'ox', 'oy', 'oz', 'or', 'ahead', 'add', 'rm',
  'remove', 'nv', 'nx', 'ny', 'nz', 'node', 'mu', 'mp', 'my', 'mr', 'motion', 'reply', 'applied'].map((k) => [k, $(`op-${k}`)]));

// ---------------------------------------------------------------- REST helpers

// With `serve --auth-tokens`, the page sends the token typed in the header's field (kept in
// localStorage) as `Authorization: Bearer`; streams get a single-use ticket instead.
const TOKEN_KEY = 'shoal-token';
let token = localStorage.getItem(TOKEN_KEY) ?? '';

const authHeaders = (h = {}) => (token ? { ...h, authorization: `Bearer ${token}` } : h);

async function api(path, opts = {}) {
  const res = await fetch(API + path, {
    ...opts,
    headers: authHeaders(opts.body ? { 'content-type': 'application/json' } : {}),
  });
  if (res.status === 401) setStatus('This server needs a token: enter yours in the Token field.');
  const text = await res.text();
  let body = null;
  try { body = text ? JSON.parse(text) : null; } catch { body = { detail: text }; }
  return { ok: res.ok, status: res.status, body };
}

function setStatus(text) { el.status.textContent = text; }

/** The stream's URL; with a token, with a ticket from POST /stream-tickets (a browser's
 *  WebSocket cannot send headers). */
async function streamUrl(id, query) {
  const proto = location.protocol === 'https:' ? 'wss:' : 'ws:';
  let url = `${proto}//${location.host}${API}/sessions/${id}/stream?${query}`;
  if (token) {
    const r = await api('/stream-tickets', { method: 'POST' });
    if (r.ok) url += `&ticket=${encodeURIComponent(r.body.ticket)}`;
  }
  return url;
}

el.token.value = token;
el.token.addEventListener('change', () => {
  token = el.token.value.trim();
  if (token) localStorage.setItem(TOKEN_KEY, token); else localStorage.removeItem(TOKEN_KEY);
  loadPresets().then(ready);
  refreshSessions();
  if (!el.sweepsPanel.hidden) sweeps.refreshList();
});

// Downloads (`<a download>`) cannot send the token: fetch them with it instead.
document.addEventListener('click', async (ev) => {
  const a = ev.target.closest?.('a[download]');
  if (!token || !a || !a.getAttribute('href')?.startsWith(API)) return;
  ev.preventDefault();
  const res = await fetch(a.getAttribute('href'), { headers: authHeaders() });
  if (!res.ok) { setStatus(`download: ${res.status}`); return; }
  const url = URL.createObjectURL(await res.blob());
  const tmp = document.createElement('a');
  tmp.href = url;
  tmp.download = a.getAttribute('download') || 'download';
  tmp.click();
  setTimeout(() => URL.revokeObjectURL(url), 1000);
});

function showProblem(problem, status) {
  renderProblem(el.errors, el.scenario, problem, status);
}

function showOk(text) {
  el.errors.className = 'errors ok';
  el.errors.textContent = text;
  el.scenario.removeAttribute('aria-invalid');
}

function clearErrors() {
  el.errors.className = 'errors';
  el.errors.replaceChildren();
  el.scenario.removeAttribute('aria-invalid');
}

/** The editor's document, with the pace override applied; null (and errors shown) if not JSON. */
function scenarioFromEditor() {
  let doc;
  try {
    doc = JSON.parse(el.scenario.value);
  } catch (e) {
    showProblem({ detail: 'the editor does not hold JSON: ' + e.message }, 'not JSON');
    return null;
  }
  const pace = el.pace.value.trim();
  if (pace !== '' && doc && typeof doc === 'object' && !Array.isArray(doc)) {
    doc.realtime_factor = Number(pace);
  }
  return doc;
}

// ---------------------------------------------------------------- presets

let presets = [];

async function loadPresets() {
  const r = await api('/presets');
  if (!r.ok) { if (r.status !== 401) setStatus('Could not list presets'); return false; }
  presets = r.body.presets;
  el.preset.replaceChildren();
  for (const p of presets) {
    const o = document.createElement('option');
    o.value = p.name;
    o.textContent = p.name;
    el.preset.append(o);
  }
  const initial = presets.find((p) => p.name === 'paper-no-obstacles') ?? presets[0];
  if (initial) {
    el.preset.value = initial.name;
    await loadPreset(initial.name);
  }
}

async function loadPreset(name) {
  const p = presets.find((x) => x.name === name);
  el.presetDesc.textContent = p?.description ?? '';
  const r = await api('/presets/' + encodeURIComponent(name));
  if (!r.ok) { showProblem(r.body, r.status); return; }
  el.scenario.value = JSON.stringify(r.body, null, 2);
  clearErrors();
}

// ---------------------------------------------------------------- view, charts, legends

const view = createView(el.view, { follow: () => el.follow.checked });
buildLayout(el.charts, (id) => exportChart(id));

const state = {
  ws: null, id: null, hello: null, frames: 0, lastFrame: null, ended: false, dirty: false,
  status: null, summary: null, mode: 'live', run: null, runs: [], scenarios: new Map(),
  rtf: null, pace: [],
  // External control: whether the session is under it, its link as last polled
  // (`control` of GET /sessions/{id}), and what the status line says.
  external: false, control: null, controlText: '',
  // Main-thread time spent by the page (ms): frame handling, chart redraws, 3D renders.
  perf: { frames: 0, frameMs: 0, draws: 0, drawMs: 0, drawMax: 0, renders: 0, renderMs: 0 },
};
let charts = new ChartSet(el.charts, [new Run({ name: '', n: 0 })], { live: true });
const ctlLog = new ControllerLog({ panel: el.ctlPanel, list: el.ctlLog, count: el.ctlCount, max: 200 });
const operator = new OperatorPanel({ el: opEl, api });
window.__shoal = {
  state, view, charts: () => charts, chartDefs: () => charts.defs, runs: () => state.runs, operator,
  /** The marker events (Run.events) of the runs shown. */
  events: () => state.runs.flatMap((r) => r.events),
};
Object.defineProperties(window.__shoal, {
  /** The Controller log's entries, newest first (at most 200). */
  controllerLog: { get: () => ctlLog.entries },
  /** The control status line's text ('' when none is shown). */
  controlStatus: { get: () => state.controlText },
});

// ---------------------------------------------------------------- tabs: live view, sweeps

function showTab(name) {
  const live = name === 'live';
  el.livePanel.hidden = !live;
  el.sweepsPanel.hidden = live;
  for (const [tab, on] of [[el.tabLive, live], [el.tabSweeps, !live]]) {
    tab.setAttribute('aria-selected', String(on));
    tab.tabIndex = on ? 0 : -1;
  }
  sweeps.setVisible(!live);
}

const sweeps = initSweeps({
  api,
  setStatus,
  // A sweep's variant, started as a session: watched in the live view like any other.
  openSession: async (id) => {
    showTab('live');
    await openStream(id, await scenarioOf(id));
    refreshSessions();
  },
});
window.__shoal.sweeps = sweeps;
window.__shoal.showTab = showTab;
el.tabLive.addEventListener('click', () => showTab('live'));
el.tabSweeps.addEventListener('click', () => showTab('sweeps'));
for (const tab of [el.tabLive, el.tabSweeps]) {
  tab.addEventListener('keydown', (ev) => {
    if (ev.key !== 'ArrowLeft' && ev.key !== 'ArrowRight') return;
    const other = tab === el.tabLive ? el.tabSweeps : el.tabLive;
    showTab(other === el.tabLive ? 'live' : 'sweeps');
    other.focus();
  });
}

function swatch(text, col, cls = '') {
  const s = document.createElement('span');
  const i = document.createElement('i');
  i.className = cls;
  if (col) i.style.background = col;
  s.append(i, document.createTextNode(text));
  return s;
}

/** A chart legend's key for an event marker: a thin vertical line. */
function markKey(text, col) {
  const s = swatch(text, col, 'mark');
  s.title = 'a vertical line on the time axes; hover it on a chart for what happened';
  return s;
}

function lineKey(text, cls) {
  const s = document.createElement('span');
  const i = document.createElement('i');
  i.className = `line ${cls}`;
  s.append(i, document.createTextNode(text));
  return s;
}

function legends(runs) {
  const n = Math.max(0, ...runs.map((r) => r.n));
  el.legend.replaceChildren();
  el.chartLegend.replaceChildren();
  for (let i = 0; i < n; i++) {
    el.legend.append(swatch(`vehicle ${i}`, colour(i)));
    el.chartLegend.append(swatch(`vehicle ${i}`, colour(i)));
  }
  if (!n) return;
  const formation = runs.some((r) => r.hasFormation);
  if (runs.length > 1) {
    el.legend.append(lineKey(runs[0].label, 'solid'), lineKey(runs[1].label, 'dashed'));
    el.chartLegend.append(lineKey(runs[0].label, 'solid'), lineKey(runs[1].label, 'dashed'));
    if (formation) el.chartLegend.append(lineKey('reference (leader)', 'dotted'));
    el.chartLegend.append(swatch('saturated: A grey, B hatched', 'rgba(0,0,0,0.15)'));
  } else {
    el.chartLegend.append(lineKey('vehicle', 'solid'));
    if (formation) el.chartLegend.append(lineKey('reference (leader)', 'dashed'));
    el.chartLegend.append(swatch('saturated', 'rgba(0,0,0,0.15)'));
  }
  const kinds = new Set(runs.flatMap((r) => r.events.map((e) => e.kind)));
  for (const [kind, [col, , , text]] of Object.entries(MARKERS)) {
    if (text && (kinds.has(kind) || (kind === 'surfaced' && kinds.has('rejoined')))) el.chartLegend.append(markKey(text, col));
  }
  state.markerKinds = kinds;
  if (formation) el.legend.append(lineKey('leaders (virtual structure)', 'solid grey'));
  if (runs.some((r) => r.hasObstacles)) el.legend.append(swatch('obstacle (orange: seen by sonar)', '#8899aa'));
}

function setCharts(runs, live) {
  charts.destroy();
  charts = new ChartSet(el.charts, runs, { live });
  legends(runs);
  view.setSonar(el.sonar.checked);
}

async function exportChart(id) {
  const c = await charts.composePng(id);
  if (!c) return;
  const name = state.runs.map((r) => r.name).join('-vs-') || 'shoal';
  await downloadCanvas(c, `${name}-${id.replace(/^c-/, '')}.png`);
}

async function export3d() {
  view.render(true);
  const runs = state.runs;
  const items = [];
  const n = Math.max(0, ...runs.map((r) => r.n));
  for (let i = 0; i < n; i++) items.push({ text: `vehicle ${i}`, colour: colour(i), swatch: true });
  runs.forEach((r, ri) => items.push({ text: r.label, colour: '#333', dash: ri ? [6, 4] : [], width: 1.5 }));
  if (runs.some((r) => r.hasFormation)) items.push({ text: 'leaders (virtual structure)', colour: '#8a96a3', width: 1.5 });
  if (runs.some((r) => r.hasObstacles)) items.push({ text: 'obstacle (orange: seen by sonar)', colour: '#8899aa', swatch: true });
  const title = `Fig. 1 — paths in 3D (NED; grid: surface, 20 m squares)${runs.length ? ': ' + runs.map((r) => r.name).join(' vs ') : ''}`;
  const c = composeCanvas(view.canvas, title, items, null);
  await downloadCanvas(c, `${runs.map((r) => r.name).join('-vs-') || 'shoal'}-3d.png`);
}

// ---------------------------------------------------------------- the live stream

function setControls(live) {
  el.pause.disabled = !live;
  el.resume.disabled = !live;
  el.cancel.disabled = !live;
}

function updateProgress() {
  if (state.mode === 'compare') return;
  const h = state.hello;
  if (!h) return;
  const total = h.n_steps * h.dt_s;
  const t = state.lastFrame ? state.lastFrame.t_s : 0;
  const frac = total > 0 ? t / total : 1;
  el.bar.value = frac;
  const rtf = state.rtf && !state.ended ? `, ${state.rtf.toFixed(state.rtf < 10 ? 1 : 0)}× real time` : '';
  el.progress.textContent = `${h.scenario}: t = ${t.toFixed(1)} / ${total.toFixed(1)} s ` +
    `(${(100 * frac).toFixed(0)} %), ${state.frames} frames${rtf}` + (state.status ? ` — ${state.status}` : '');
}

/** Simulated seconds per wall second over the last ~2 s of frames (live sessions only). */
function trackPace(t) {
  const now = performance.now();
  const p = state.pace;
  p.push([now, t]);
  while (p.length > 2 && now - p[0][0] > 2000) p.shift();
  if (p.length > 1 && now - p[0][0] > 300) state.rtf = (t - p[0][1]) / ((now - p[0][0]) / 1000);
}

async function scenarioOf(id) {
  if (state.scenarios.has(id)) return state.scenarios.get(id);
  const r = await api(`/sessions/${id}/scenario`);
  const doc = r.ok ? r.body : null;
  if (doc) state.scenarios.set(id, doc);
  return doc;
}

// ---------------------------------------------------------------- external control

/** Shows the controller link's status of the watched session (`info`: its REST view). */
function showControl(info) {
  const st = info && info.id === state.id ? controlStatus(info) : null;
  state.control = info?.control ?? null;
  // A session under external control whose REST view lacks `control` (an older server).
  const fallback = !st && info && state.external && !sessionEnded(info.status) && !info.control
    ? { text: 'external controller', needsUrl: true } : null;
  const shown = st ?? fallback;
  state.controlText = shown?.text ?? '';
  el.controlStatus.hidden = !shown;
  el.controlText.textContent = shown?.text ?? '';
  el.controlAttach.hidden = !shown?.needsUrl;
  if (shown?.needsUrl) {
    el.controlUrl.textContent = controlUrl(info.id);
    // With `serve --auth-tokens` the controller authenticates as any client does.
    el.controlUrl.title = token ? 'send your token as Authorization: Bearer …' : '';
  }
  updateSessionRow(info);
}

let controlTimer = null;

/** Polls the watched session's REST view for its controller link while it runs, every 2 s
 *  (as the sweeps list is polled). */
function watchControl(id) {
  clearInterval(controlTimer);
  controlTimer = null;
  if (!state.external) return;
  const tick = async () => {
    if (state.id !== id || state.ended) { clearInterval(controlTimer); controlTimer = null; return; }
    const r = await api(`/sessions/${id}`);
    if (!r.ok || state.id !== id || state.ended) return;
    showControl(r.body);
    if (sessionEnded(r.body.status)) { clearInterval(controlTimer); controlTimer = null; }
  };
  tick();
  controlTimer = setInterval(tick, 2000);
}

function stopControl() {
  clearInterval(controlTimer);
  controlTimer = null;
  showControl(null);
}

el.controlCopy.addEventListener('click', async () => {
  const text = el.controlUrl.textContent;
  try {
    await navigator.clipboard.writeText(text);
    el.controlCopy.textContent = 'Copied';
  } catch {
    // No clipboard (an insecure context): select the URL for Ctrl+C.
    getSelection().selectAllChildren(el.controlUrl);
    el.controlCopy.textContent = 'Selected';
  }
  setTimeout(() => { el.controlCopy.textContent = 'Copy'; }, 1500);
});

function closeStream() {
  if (state.ws) { state.ws.onclose = null; state.ws.onmessage = null; state.ws.close(); state.ws = null; }
}

async function openStream(id, scenario) {
  closeStream();
  leaveCompareUi();
  Object.assign(state, {
    id, hello: null, frames: 0, lastFrame: null, ended: false, status: 'connecting', summary: null,
    run: null, runs: [], rtf: null, pace: [], mode: 'live', external: isExternal(scenario),
  });
  stopControl();
  ctlLog.clear(state.external);
  operator.reset(null);
  const every = Math.max(1, Math.floor(Number(el.every.value) || 1));
  const url = await streamUrl(id, `every=${every}`);
  if (state.id !== id || state.ws) return; // another stream was opened meanwhile
  const ws = new WebSocket(url);
  state.ws = ws;
  el.csv.href = `${API}/sessions/${id}/trajectory?format=csv`;
  el.csv.setAttribute('download', `${scenario?.name ?? 'session'}-${id.slice(0, 8)}.csv`);
  el.csv.classList.remove('disabled');
  el.csv.removeAttribute('aria-disabled');
  el.csv.removeAttribute('tabindex');
  let live = false;
  ws.onmessage = (ev) => {
    if (typeof ev.data !== 'string') return;
    const msg = JSON.parse(ev.data);
    switch (msg.type) {
      case 'hello': {
        state.hello = msg;
        state.status = msg.status;
        live = !sessionEnded(msg.status);
        const run = new Run({ id, name: msg.scenario, n: msg.n_vehicles, scenario });
        state.run = run;
        state.runs = [run];
        const maxPoints = Math.ceil(msg.n_steps / Math.max(1, msg.decimation)) + 4;
        view.reset(msg.n_vehicles, Math.min(maxPoints, 200000), scenario);
        setCharts([run], true);
        setControls(live);
        operator.reset({ id, n: msg.n_vehicles, scenario, run, status: msg.status });
        setStatus(`Streaming ${msg.scenario} (${id.slice(0, 8)})`);
        updateProgress(); // an external session may wait for its controller before any frame
        if (live) watchControl(id);
        break;
      }
      case 'frame': {
        const t0 = performance.now();
        state.frames++;
        state.lastFrame = msg;
        if (state.status === 'queued') state.status = 'running';
        state.run.push(msg);
        view.addFrame(msg);
        if (live) trackPace(msg.t_s);
        state.dirty = true;
        state.perf.frames++;
        state.perf.frameMs += performance.now() - t0;
        break;
      }
      case 'event':
        ctlLog.push(msg); // controller_log, command_held (drawn from loop())
        if (state.run?.pushEvent(msg)) markerEvent(msg); // drawn with the charts
        break;
      case 'gap':
        setStatus(`Skipped ${msg.skipped_frames} frames (the page fell behind)`);
        break;
      case 'summary':
        state.summary = msg.summary;
        state.run?.setLambda(msg.summary?.lambda_per_s);
        state.dirty = true;
        break;
      case 'end':
        state.ended = true;
        state.status = msg.status + (msg.reason ? ` (${msg.reason})` : '');
        state.run?.finish();
        if (el.follow.checked) view.fitAll(); // the whole run, as in the paper's Fig. 1
        setControls(false);
        stopControl();
        operator.setStatus(msg.status);
        setStatus(`Session ${id.slice(0, 8)} ${state.status}`);
        state.dirty = true;
        state.forceDraw = true;
        refreshSessions();
        break;
      case 'ack':
        if (msg.action === 'pause') state.status = 'paused';
        if (msg.action === 'resume') state.status = 'running';
        state.dirty = true;
        break;
      case 'error':
        setStatus(`${msg.action}: ${msg.detail}`);
        break;
      default:
        break;
    }
  };
  ws.onclose = () => {
    if (!state.ended) { setStatus('Stream closed'); setControls(false); stopControl(); operator.setStatus(null, { closed: true }); }
  };
}

/** A marker event of the live run (Run.pushEvent kept it): the charts redraw with it; an
 *  operator's obstacle appears in (or leaves) the 3D view; a new kind gets a legend key. */
function markerEvent(msg) {
  state.dirty = true;
  if (msg.kind === 'operator') {
    const c = msg.command;
    if (c?.type === 'add_obstacle' && msg.obstacle != null) {
      view.addObstacle(msg.obstacle, c.obstacle);
      // The first obstacle of a run without any: the clearance chart appears.
      if (charts.defs.find((d) => d.id === 'c-clear')?.hidden) { setCharts(state.runs, true); state.forceDraw = true; }
    } else if (c?.type === 'remove_obstacle') {
      view.removeObstacle(c.obstacle);
    }
    operator.applied(msg);
  }
  if (!state.markerKinds?.has(msg.kind)) legends(state.runs);
}

function loop() {
  const p = state.perf;
  let t0 = performance.now();
  if (state.dirty && charts.update(!!state.forceDraw)) {
    state.dirty = false;
    state.forceDraw = false;
    updateProgress();
    if (state.mode === 'live') operator.tick(state.lastFrame); // at the charts' pace
    const dt = performance.now() - t0;
    p.draws++;
    p.drawMs += dt;
    p.drawMax = Math.max(p.drawMax, dt);
  }
  ctlLog.render(!!state.ended);
  t0 = performance.now();
  if (view.render()) {
    p.renders++;
    p.renderMs += performance.now() - t0;
  }
  requestAnimationFrame(loop);
}

// ---------------------------------------------------------------- compare mode

function leaveCompareUi() {
  el.compareExit.disabled = true;
  if (state.mode === 'compare') el.follow.checked = true;
}

async function compare(idA, idB) {
  if (!idA || !idB) { setStatus('Compare: pick two finished runs'); return; }
  closeStream();
  stopControl();
  ctlLog.clear();
  operator.reset(null);
  setControls(false);
  el.compare.disabled = true;
  setStatus('Loading the two runs…');
  try {
    const [a, b] = await Promise.all([loadRun(api, idA, 'A', streamUrl), loadRun(api, idB, 'B', streamUrl)]);
    Object.assign(state, { mode: 'compare', runs: [a, b], run: null, hello: null, id: null });
    el.follow.checked = false;
    setCharts([a, b], false);
    charts.update(true);
    view.showRuns([a, b]);
    el.compareExit.disabled = false;
    el.bar.value = 1;
    el.progress.textContent = `Comparing ${a.label} (solid) with ${b.label} (dashed)`;
    setStatus(`Comparing ${a.name} and ${b.name}`);
  } catch (e) {
    setStatus(`Compare failed: ${e.message}`);
  } finally {
    el.compare.disabled = false;
  }
}

function exitCompare() {
  leaveCompareUi();
  Object.assign(state, { mode: 'live', runs: [], run: null });
  setCharts([new Run({ name: '', n: 0 })], true);
  view.reset(0, 1, null);
  view.fitAt(ned([45, 15, 15]));
  el.progress.textContent = 'No session.';
  el.bar.value = 0;
  setStatus('Ready: pick a preset or edit the scenario, then Start.');
}

function fillCompareSelects(list) {
  const ended = list.filter((s) => sessionEnded(s.status) && s.progress?.frames_recorded > 0);
  for (const [sel, pick] of [[el.cmpA, 1], [el.cmpB, 0]]) {
    const keep = sel.value;
    sel.replaceChildren();
    if (!ended.length) {
      const o = document.createElement('option');
      o.value = '';
      o.textContent = '(no finished run)';
      sel.append(o);
      continue;
    }
    for (const s of ended) {
      const o = document.createElement('option');
      o.value = s.id;
      o.textContent = `${s.scenario} · ${s.id.slice(0, 8)} (${s.status})`;
      sel.append(o);
    }
    sel.value = ended.some((s) => s.id === keep) ? keep : ended[Math.min(pick, ended.length - 1)].id;
  }
}

// ---------------------------------------------------------------- sessions list

async function refreshSessions() {
  // The API lists oldest first: ask for the total, then for the newest page.
  const head = await api('/sessions?limit=1');
  if (!head.ok) return;
  const total = head.body.total ?? 0;
  const r = await api(`/sessions?limit=50&offset=${Math.max(0, total - 50)}`);
  if (!r.ok) return;
  const list = [...r.body.sessions].sort((a, b) => b.created_at_unix_s - a.created_at_unix_s);
  fillCompareSelects(list);
  el.sessions.replaceChildren();
  for (const s of list.slice(0, 20)) {
    const li = document.createElement('li');
    li.dataset.id = s.id;
    const st = document.createElement('span');
    st.className = 'st';
    st.textContent = s.status;
    const name = document.createElement('span');
    name.textContent = `${s.scenario} · ${s.id.slice(0, 8)}`;
    name.title = s.id;
    const open = document.createElement('button');
    open.type = 'button';
    open.className = 'small';
    open.textContent = sessionEnded(s.status) ? 'Replay' : 'Watch';
    open.setAttribute('aria-label', `${open.textContent} ${s.scenario} session ${s.id.slice(0, 8)}`);
    open.addEventListener('click', async () => openStream(s.id, await scenarioOf(s.id)));
    const csv = document.createElement('a');
    csv.href = `${API}/sessions/${s.id}/trajectory?format=csv`;
    csv.textContent = 'CSV';
    csv.setAttribute('download', `${s.scenario}-${s.id.slice(0, 8)}.csv`);
    csv.setAttribute('aria-label', `CSV of ${s.scenario} session ${s.id.slice(0, 8)}`);
    li.append(st, name, open, csv);
    el.sessions.append(li);
    updateSessionRow(s);
  }
  if (!list.length) {
    const li = document.createElement('li');
    li.textContent = 'No sessions yet.';
    el.sessions.append(li);
  }
}

/** The controller link's status on a session's line of the list (from its REST view). */
function updateSessionRow(info) {
  if (!info) return;
  const li = [...el.sessions.children].find((x) => x.dataset.id === info.id);
  if (!li) return;
  const st = controlStatus(info);
  let line = li.querySelector('.ctl');
  if (!st) { line?.remove(); return; }
  if (!line) {
    line = document.createElement('span');
    line.className = 'ctl';
    li.append(line);
  }
  line.textContent = st.text;
  line.title = st.needsUrl ? `${st.text}: ${controlUrl(info.id)}` : st.text;
  if (!sessionEnded(info.status)) li.querySelector('.st').textContent = info.status;
}

// ---------------------------------------------------------------- actions

el.preset.addEventListener('change', () => loadPreset(el.preset.value));

el.validate.addEventListener('click', async () => {
  const doc = scenarioFromEditor();
  if (doc === null) return;
  const r = await api('/scenarios/validate', { method: 'POST', body: JSON.stringify(doc) });
  if (r.ok) showOk(`Valid: ${r.body.name ?? doc.name ?? 'scenario'}.`);
  else showProblem(r.body, r.status);
});

el.start.addEventListener('click', async () => {
  const doc = scenarioFromEditor();
  if (doc === null) return;
  el.start.disabled = true;
  try {
    const r = await api('/sessions', { method: 'POST', body: JSON.stringify(doc) });
    if (!r.ok) { showProblem(r.body, r.status); return; }
    clearErrors();
    state.scenarios.set(r.body.id, doc);
    openStream(r.body.id, doc);
    refreshSessions();
  } finally {
    el.start.disabled = false;
  }
});

const control = (action) => async () => {
  if (!state.id) return;
  if (action === 'cancel') {
    const r = await api(`/sessions/${state.id}/cancel`, { method: 'POST' });
    if (!r.ok) setStatus(`cancel: ${r.body?.detail ?? r.status}`);
  } else if (state.ws?.readyState === WebSocket.OPEN) {
    state.ws.send(JSON.stringify({ type: action }));
  }
};
el.pause.addEventListener('click', control('pause'));
el.resume.addEventListener('click', control('resume'));
el.cancel.addEventListener('click', control('cancel'));
el.refresh.addEventListener('click', refreshSessions);
el.fit.addEventListener('click', () => view.fit());
el.png.addEventListener('click', export3d);
el.sonar.addEventListener('change', () => view.setSonar(el.sonar.checked));
el.compare.addEventListener('click', () => compare(el.cmpA.value, el.cmpB.value));
el.compareExit.addEventListener('click', exitCompare);

view.fitAt(ned([45, 15, 15])); // where the paper presets start
requestAnimationFrame(loop);
const ready = (ok) => { if (ok !== false) setStatus('Ready: pick a preset or edit the scenario, then Start.'); };
loadPresets().then(ready);
refreshSessions();
setInterval(() => { if (!state.ws || state.ended) refreshSessions(); }, 10000);

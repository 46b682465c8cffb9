// Shoal dashboard: talks only to the public REST + WebSocket API (api/README.md).
import * as THREE from 'three';
import { OrbitControls } from 'three/addons/controls/OrbitControls.js';
import uPlot from './vendor/uplot/uPlot.esm.js';

const API = '/api/v1';
// Okabe–Ito, reordered so that the first colours read well on white and on the dark 3D view.
const PALETTE = ['#0072B2', '#D55E00', '#009E73', '#CC79A7', '#E69F00', '#56B4E9', '#F0E442', '#999999'];
const colour = (i) => PALETTE[i % PALETTE.length];
const DEG = 180 / Math.PI;
const DEFAULT_LAMBDA = 1.7;
const CHART_H = 150;

const $ = (id) => document.getElementById(id);
const el = {
  status: $('status'), preset: $('preset'), presetDesc: $('preset-desc'), scenario: $('scenario'),
  pace: $('pace'), every: $('every'), validate: $('validate'), start: $('start'), errors: $('errors'),
  progress: $('progress'), bar: $('progress-bar'), pause: $('pause'), resume: $('resume'),
  cancel: $('cancel'), csv: $('csv'), refresh: $('refresh'), sessions: $('sessions'),
  view: $('view'), legend: $('legend'), follow: $('follow'), fit: $('fit'), png: $('png'),
};

// ---------------------------------------------------------------- REST helpers

async function api(path, opts = {}) {
  const res = await fetch(API + path, {
    ...opts,
    headers: opts.body ? { 'content-type': 'application/json' } : undefined,
  });
  const text = await res.text();
  let body = null;
  try { body = text ? JSON.parse(text) : null; } catch { body = { detail: text }; }
  return { ok: res.ok, status: res.status, body };
}

function setStatus(text) { el.status.textContent = text; }

function showProblem(problem, status) {
  el.errors.className = 'errors';
  el.errors.replaceChildren();
  const head = document.createElement('p');
  head.style.margin = '0';
  head.textContent = `${status}: ${problem?.detail ?? problem?.title ?? 'request failed'}`;
  el.errors.append(head);
  const errs = problem?.errors ?? [];
  if (errs.length) {
    const ul = document.createElement('ul');
    ul.className = 'error-list';
    for (const e of errs) {
      const li = document.createElement('li');
      const code = document.createElement('code');
      code.className = 'error-path';
      code.textContent = e.path || '(document)';
      li.append(code, document.createTextNode(': ' + e.message));
      ul.append(li);
    }
    el.errors.append(ul);
  }
  el.scenario.setAttribute('aria-invalid', 'true');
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
  if (!r.ok) { setStatus('Could not list presets'); return; }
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

// ---------------------------------------------------------------- 3D view (NED → display)

// NED (north, east, down) → three.js (x, y, z) = (north, −down, east): a proper rotation
// (right-handed to right-handed), so "up" on screen is −z_NED and the picture is not mirrored.
const ned = (p) => new THREE.Vector3(p[0], -p[2], p[1]);

const view = (() => {
  const renderer = new THREE.WebGLRenderer({ antialias: true, preserveDrawingBuffer: true });
  renderer.setPixelRatio(Math.min(window.devicePixelRatio, 2));
  el.view.append(renderer.domElement);
  const scene = new THREE.Scene();
  scene.background = new THREE.Color('#0d1b26');
  const camera = new THREE.PerspectiveCamera(50, 2, 0.5, 20000);
  camera.position.set(-80, 90, 160);
  const controls = new OrbitControls(camera, renderer.domElement);
  controls.target.set(60, -10, 20);
  controls.enableDamping = false;
  controls.listenToKeyEvents(el.view);
  scene.add(new THREE.AmbientLight(0xffffff, 0.6));
  const sun = new THREE.DirectionalLight(0xffffff, 1.2);
  sun.position.set(100, 300, 50);
  scene.add(sun);

  // The sea surface (z_NED = 0) as a grid, and the N / E / Down axes.
  const grid = new THREE.GridHelper(2000, 100, 0x4a6a80, 0x2a4656);
  scene.add(grid);
  const axes = new THREE.Group();
  const axis = (dir, col, text) => {
    const len = 25;
    const g = new THREE.BufferGeometry().setFromPoints([new THREE.Vector3(), dir.clone().multiplyScalar(len)]);
    axes.add(new THREE.Line(g, new THREE.LineBasicMaterial({ color: col })));
    const s = label(text, col);
    s.position.copy(dir.clone().multiplyScalar(len + 5));
    axes.add(s);
  };
  axis(ned([1, 0, 0]), '#ffffff', 'N');
  axis(ned([0, 1, 0]), '#ffffff', 'E');
  axis(ned([0, 0, 1]), '#ffffff', 'Down');
  scene.add(axes);

  let dynamic = new THREE.Group();
  scene.add(dynamic);
  let vehicles = [];
  let structure = null;
  let followed = null;

  function label(text, col) {
    const c = document.createElement('canvas');
    c.width = 128; c.height = 64;
    const g = c.getContext('2d');
    g.font = 'bold 40px sans-serif';
    g.fillStyle = col;
    g.textAlign = 'center';
    g.textBaseline = 'middle';
    g.fillText(text, 64, 32);
    const tex = new THREE.CanvasTexture(c);
    const s = new THREE.Sprite(new THREE.SpriteMaterial({ map: tex, depthTest: false }));
    s.scale.set(16, 8, 1);
    return s;
  }

  function reset(n, maxPoints, obstacles) {
    scene.remove(dynamic);
    dynamic.traverse((o) => { o.geometry?.dispose(); o.material?.dispose?.(); });
    dynamic = new THREE.Group();
    scene.add(dynamic);
    vehicles = [];
    followed = null;
    for (let i = 0; i < n; i++) {
      const col = new THREE.Color(colour(i));
      const positions = new Float32Array(maxPoints * 3);
      const geom = new THREE.BufferGeometry();
      geom.setAttribute('position', new THREE.BufferAttribute(positions, 3));
      geom.setDrawRange(0, 0);
      const path = new THREE.Line(geom, new THREE.LineBasicMaterial({ color: col }));
      path.frustumCulled = false;
      const body = new THREE.Mesh(new THREE.ConeGeometry(1.6, 6, 12), new THREE.MeshStandardMaterial({ color: col }));
      body.visible = false;
      const leader = new THREE.Mesh(new THREE.OctahedronGeometry(2.2),
        new THREE.MeshBasicMaterial({ color: col, wireframe: true }));
      leader.visible = false;
      dynamic.add(path, body, leader);
      vehicles.push({ path, positions, count: 0, max: maxPoints, body, leader });
    }
    const sg = new THREE.BufferGeometry();
    sg.setAttribute('position', new THREE.BufferAttribute(new Float32Array(n * n * 6), 3));
    structure = new THREE.LineSegments(sg, new THREE.LineBasicMaterial({ color: 0xbbbbbb, transparent: true, opacity: 0.5 }));
    structure.frustumCulled = false;
    structure.visible = false;
    dynamic.add(structure);
    for (const ob of obstacles ?? []) {
      const s = ob.sphere;
      if (!s) continue;
      const m = new THREE.Mesh(new THREE.SphereGeometry(s.radius_m, 24, 16),
        new THREE.MeshStandardMaterial({ color: 0x8899aa, transparent: true, opacity: 0.55 }));
      m.position.copy(ned(s.center_m));
      dynamic.add(m);
    }
  }

  const up = new THREE.Vector3(0, 1, 0);
  function addFrame(frame) {
    const leaders = [];
    frame.vehicles.forEach((v, i) => {
      const w = vehicles[i];
      if (!w) return;
      const p = ned(v.position_m);
      if (w.count >= w.max) { // out of room: keep every other point
        for (let k = 0; k < w.max / 2; k++) {
          w.positions.copyWithin(k * 3, k * 6, k * 6 + 3);
        }
        w.count = Math.floor(w.max / 2);
      }
      w.positions.set([p.x, p.y, p.z], w.count * 3);
      w.count++;
      w.path.geometry.setDrawRange(0, w.count);
      w.path.geometry.attributes.position.needsUpdate = true;
      const [, theta, psi] = v.attitude_rad;
      const fwd = ned([Math.cos(psi) * Math.cos(theta), Math.sin(psi) * Math.cos(theta), -Math.sin(theta)]);
      w.body.position.copy(p);
      w.body.quaternion.setFromUnitVectors(up, fwd.normalize());
      w.body.visible = true;
      if (v.leader_m) {
        w.leader.position.copy(ned(v.leader_m));
        w.leader.visible = true;
        leaders.push(w.leader.position);
      }
    });
    if (leaders.length > 1) {
      const a = structure.geometry.attributes.position;
      let k = 0;
      for (let i = 0; i < leaders.length; i++) {
        for (let j = i + 1; j < leaders.length; j++) {
          a.setXYZ(k++, leaders[i].x, leaders[i].y, leaders[i].z);
          a.setXYZ(k++, leaders[j].x, leaders[j].y, leaders[j].z);
        }
      }
      structure.geometry.setDrawRange(0, k);
      a.needsUpdate = true;
      structure.visible = true;
    }
    const centre = new THREE.Vector3();
    const pts = leaders.length ? leaders : vehicles.filter((w) => w.body.visible).map((w) => w.body.position);
    pts.forEach((q) => centre.add(q));
    if (pts.length) centre.divideScalar(pts.length);
    if (el.follow.checked && pts.length) {
      if (followed) {
        const d = centre.clone().sub(followed);
        camera.position.add(d);
        controls.target.add(d);
      } else {
        fit(centre);
      }
    }
    followed = centre;
    // The N / E / Down triad sits beside the formation, so it stays in view.
    if (pts.length) axes.position.set(centre.x - 40, centre.y, centre.z - 40);
  }

  function fit(centre) {
    const c = centre ?? followed ?? new THREE.Vector3();
    controls.target.copy(c);
    camera.position.set(c.x - 70, c.y + 110, c.z + 100);
    controls.update();
  }

  function resize() {
    const w = el.view.clientWidth, h = el.view.clientHeight;
    renderer.setSize(w, h, false);
    renderer.domElement.style.width = '100%';
    renderer.domElement.style.height = '100%';
    camera.aspect = w / Math.max(h, 1);
    camera.updateProjectionMatrix();
  }
  new ResizeObserver(resize).observe(el.view);
  resize();

  function render() {
    controls.update();
    renderer.render(scene, camera);
  }
  return { reset, addFrame, render, fit, canvas: renderer.domElement };
})();

// ---------------------------------------------------------------- charts (uPlot)

const charts = {};
let chartDefs = [];

function makeChart(id, series, opts = {}) {
  const host = $(id);
  host.replaceChildren();
  const width = Math.max(host.clientWidth, 280);
  const u = new uPlot({
    width, height: CHART_H,
    scales: { x: { time: false }, ...(opts.scales ?? {}) },
    axes: [{ label: 't (s)', size: 30, labelSize: 14 }, { size: 50, ...(opts.yAxis ?? {}) }],
    legend: { show: true, live: false },
    cursor: { drag: { x: true, y: false } },
    series: [{ label: 't' }, ...series],
  }, [[], ...series.map(() => [])], host);
  charts[id] = u;
  return u;
}

function setupCharts(n) {
  const per = (label, extra = {}) => Array.from({ length: n }, (_, i) => ({
    label: `${label}${i}`, stroke: colour(i), width: 1.5, spanGaps: true, ...extra,
  }));
  for (const d of chartDefs) d.u?.destroy();
  const dashed = { dash: [5, 4] };
  const ticks = (u, vals) => vals.map((v) => {
    if (v == null) return '';
    const e = Math.round(Math.log10(v));
    return Math.abs(Math.log10(v) - e) < 1e-6 ? (e >= -2 && e <= 3 ? String(10 ** e) : `1e${e}`) : '';
  });
  chartDefs = [
    { id: 'c-range', series: per('v'), values: (v) => [v.errors?.range_error_m ?? null] },
    { id: 'c-theta', series: per('v'), values: (v) => [v.errors ? v.errors.theta_le_rad * DEG : null] },
    { id: 'c-psi', series: per('v'), values: (v) => [v.errors ? v.errors.psi_le_rad * DEG : null] },
    {
      id: 'c-speed', interleave: true,
      series: Array.from({ length: n }, (_, i) => [
        { label: `u_l ${i}`, stroke: colour(i), width: 1.5, spanGaps: true },
        { label: `leader ${i}`, stroke: colour(i), width: 1, spanGaps: true, ...dashed },
      ]).flat(),
      values: (v) => [v.u_l_mps ?? null, v.leader?.u_mps ?? null],
    },
    {
      id: 'c-v2', interleave: true, log: true,
      series: Array.from({ length: n }, (_, i) => [
        { label: `V2 ${i}`, stroke: colour(i), width: 1.5, spanGaps: true },
        { label: `bound ${i}`, stroke: colour(i), width: 1, spanGaps: true, ...dashed },
      ]).flat(),
      values: null, // filled in `pushFrame` (the bound needs V2(0))
    },
    {
      id: 'c-act', interleave: true,
      series: Array.from({ length: n }, (_, i) => [
        { label: `stern ${i}`, stroke: colour(i), width: 1.5 },
        { label: `rudder ${i}`, stroke: colour(i), width: 1, ...dashed },
      ]).flat(),
      values: (v) => [v.actuators.stern_rad * DEG, v.actuators.rudder_rad * DEG],
    },
  ];
  for (const d of chartDefs) {
    const opts = {};
    if (d.log) {
      opts.scales = {
        y: {
          distr: 3,
          range: (u, min, max) => {
            const lo = v2Min > 0 && Number.isFinite(v2Min) ? v2Min : (min > 0 ? min : 1e-6);
            const hi = Math.max(max > 0 ? max : 1, lo * 10);
            return [10 ** Math.floor(Math.log10(lo / 2)), 10 ** Math.ceil(Math.log10(hi))];
          },
        },
      };
      opts.yAxis = { values: ticks, grid: { stroke: 'rgba(0,0,0,0.05)', width: 1 }, ticks: { show: false } };
    }
    d.u = makeChart(d.id, d.series, opts);
    d.data = [[], ...d.series.map(() => [])];
  }
}

let v2Min = Infinity;
let v2At0 = null;
let lambda = DEFAULT_LAMBDA;

function pushFrame(frame) {
  const t = frame.t_s;
  for (const d of chartDefs) {
    d.data[0].push(t);
    let k = 1;
    frame.vehicles.forEach((v, i) => {
      let vals;
      if (d.id === 'c-v2') {
        const v2 = v.errors?.v2;
        if (v2At0 === null) v2At0 = [];
        if (v2At0[i] === undefined && v2 != null) v2At0[i] = { v2, t };
        const b = v2At0[i] ? v2At0[i].v2 * Math.exp(-lambda * (t - v2At0[i].t)) : null;
        if (v2 != null && v2 > 0) v2Min = Math.min(v2Min, v2);
        vals = [v2 != null && v2 > 0 ? v2 : null, b != null && b > 0 ? b : null];
      } else {
        vals = d.values(v);
      }
      for (const x of vals) d.data[k++].push(x);
    });
  }
}

/** After λ changes (the summary gives it), recompute the bound series. */
function recomputeBound() {
  const d = chartDefs.find((c) => c.id === 'c-v2');
  if (!d || !v2At0) return;
  const ts = d.data[0];
  v2At0.forEach((s, i) => {
    if (!s) return;
    const arr = d.data[2 + 2 * i];
    for (let j = 0; j < ts.length; j++) {
      const b = s.v2 * Math.exp(-lambda * (ts[j] - s.t));
      arr[j] = b > 0 ? b : null;
    }
  });
}

function flushCharts() {
  for (const d of chartDefs) d.u.setData(d.data, true);
}

new ResizeObserver(() => {
  for (const d of chartDefs) {
    const host = $(d.id);
    if (host.clientWidth > 0) d.u.setSize({ width: host.clientWidth, height: CHART_H });
  }
}).observe(document.querySelector('.charts'));

// ---------------------------------------------------------------- the stream

const state = { ws: null, id: null, hello: null, frames: 0, lastFrame: null, ended: false, dirty: false, scenarios: new Map() };
window.__shoal = { state, charts, chartDefs: () => chartDefs, view };

function legend(n) {
  el.legend.replaceChildren();
  for (let i = 0; i < n; i++) {
    const s = document.createElement('span');
    const sw = document.createElement('i');
    sw.style.background = colour(i);
    s.append(sw, document.createTextNode(`vehicle ${i}`));
    el.legend.append(s);
  }
  const l = document.createElement('span');
  l.textContent = '◇ leaders (virtual structure)';
  el.legend.append(l);
}

function setControls(live) {
  el.pause.disabled = !live;
  el.resume.disabled = !live;
  el.cancel.disabled = !live;
}

function updateProgress() {
  const h = state.hello;
  if (!h) return;
  const total = h.n_steps * h.dt_s;
  const t = state.lastFrame ? state.lastFrame.t_s : 0;
  const frac = total > 0 ? t / total : 1;
  el.bar.value = frac;
  el.progress.textContent = `${h.scenario}: t = ${t.toFixed(1)} / ${total.toFixed(1)} s ` +
    `(${(100 * frac).toFixed(0)} %), ${state.frames} frames` + (state.status ? ` — ${state.status}` : '');
}

function openStream(id, scenario) {
  if (state.ws) { state.ws.onclose = null; state.ws.onmessage = null; state.ws.close(); }
  Object.assign(state, { id, hello: null, frames: 0, lastFrame: null, ended: false, status: 'connecting' });
  v2Min = Infinity; v2At0 = null; lambda = DEFAULT_LAMBDA;
  const every = Math.max(1, Math.floor(Number(el.every.value) || 1));
  const proto = location.protocol === 'https:' ? 'wss:' : 'ws:';
  const ws = new WebSocket(`${proto}//${location.host}${API}/sessions/${id}/stream?every=${every}`);
  state.ws = ws;
  el.csv.href = `${API}/sessions/${id}/trajectory?format=csv`;
  el.csv.setAttribute('download', `${scenario?.name ?? 'session'}-${id.slice(0, 8)}.csv`);
  el.csv.classList.remove('disabled');
  el.csv.removeAttribute('aria-disabled');
  el.csv.removeAttribute('tabindex');
  ws.onmessage = (ev) => {
    if (typeof ev.data !== 'string') return;
    const msg = JSON.parse(ev.data);
    switch (msg.type) {
      case 'hello': {
        state.hello = msg;
        state.status = msg.status;
        const maxPoints = Math.ceil(msg.n_steps / Math.max(1, msg.decimation)) + 4;
        view.reset(msg.n_vehicles, Math.min(maxPoints, 200000), scenario?.obstacles);
        setupCharts(msg.n_vehicles);
        legend(msg.n_vehicles);
        setControls(!['completed', 'cancelled', 'failed'].includes(msg.status));
        setStatus(`Streaming ${msg.scenario} (${id.slice(0, 8)})`);
        break;
      }
      case 'frame':
        state.frames++;
        state.lastFrame = msg;
        if (state.status === 'queued') state.status = 'running';
        pushFrame(msg);
        view.addFrame(msg);
        state.dirty = true;
        break;
      case 'gap':
        setStatus(`Skipped ${msg.skipped_frames} frames (the page fell behind)`);
        break;
      case 'summary':
        if (msg.summary?.lambda_per_s) {
          lambda = msg.summary.lambda_per_s;
          recomputeBound();
          state.dirty = true;
        }
        state.summary = msg.summary;
        break;
      case 'end':
        state.ended = true;
        state.status = msg.status + (msg.reason ? ` (${msg.reason})` : '');
        setControls(false);
        setStatus(`Session ${id.slice(0, 8)} ${state.status}`);
        state.dirty = true;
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
    if (!state.ended) { setStatus('Stream closed'); setControls(false); }
  };
}

function loop() {
  if (state.dirty) {
    state.dirty = false;
    flushCharts();
    updateProgress();
  }
  view.render();
  requestAnimationFrame(loop);
}

// ---------------------------------------------------------------- sessions list

async function refreshSessions() {
  const r = await api('/sessions?limit=20');
  if (!r.ok) return;
  el.sessions.replaceChildren();
  const list = [...r.body.sessions].sort((a, b) => b.created_at_unix_s - a.created_at_unix_s);
  for (const s of list) {
    const li = document.createElement('li');
    const st = document.createElement('span');
    st.className = 'st';
    st.textContent = s.status;
    const name = document.createElement('span');
    name.textContent = `${s.scenario} · ${s.id.slice(0, 8)}`;
    name.title = s.id;
    const open = document.createElement('button');
    open.type = 'button';
    open.className = 'small';
    open.textContent = s.status === 'running' || s.status === 'queued' ? 'Watch' : 'Replay';
    open.setAttribute('aria-label', `${open.textContent} ${s.scenario} session ${s.id.slice(0, 8)}`);
    open.addEventListener('click', () => openStream(s.id, state.scenarios.get(s.id)));
    const csv = document.createElement('a');
    csv.href = `${API}/sessions/${s.id}/trajectory?format=csv`;
    csv.textContent = 'CSV';
    csv.setAttribute('download', `${s.scenario}-${s.id.slice(0, 8)}.csv`);
    csv.setAttribute('aria-label', `CSV of ${s.scenario} session ${s.id.slice(0, 8)}`);
    li.append(st, name, open, csv);
    el.sessions.append(li);
  }
  if (!list.length) {
    const li = document.createElement('li');
    li.textContent = 'No sessions yet.';
    el.sessions.append(li);
  }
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
el.png.addEventListener('click', () => {
  view.render();
  const a = document.createElement('a');
  a.href = view.canvas.toDataURL('image/png');
  a.download = `${state.hello?.scenario ?? 'shoal'}-3d.png`;
  a.click();
});

setupCharts(0);
view.fit(ned([45, 15, 15])); // where the paper presets start
requestAnimationFrame(loop);
loadPresets().then(() => setStatus('Ready: pick a preset or edit the scenario, then Start.'));
refreshSessions();
setInterval(() => { if (!state.ws || state.ended) refreshSessions(); }, 10000);

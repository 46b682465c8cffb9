// A run's time series as the charts and the 3D view use them: frames in (JSON `frame`
// messages, or binary SHF1 frames decoded to the same shape), per-vehicle arrays out,
// decimated when long, plus the actuator-saturation intervals from every frame.

export const DEG = 180 / Math.PI;
/** Samples kept per series; reaching it halves the series (every other sample). */
export const MAX_SAMPLES = 2000;
export const ACTUATORS = ['thrust', 'stern', 'rudder'];

const TWO_PI = 2 * Math.PI;
const wrapPi = (a) => a - TWO_PI * Math.round(a / TWO_PI);
/** ψ in degrees, shifted by whole turns to the turn nearest the leader's ψ_ld (plots only). */
const psiNear = (psi, v) => (v.leader ? v.leader.psi_rad + wrapPi(psi - v.leader.psi_rad) : psi) * DEG;
const num = (x) => (x == null || !Number.isFinite(x) ? null : x);

/** Per-vehicle quantities: key → [value of one vehicle in one frame, reducer over a window]. */
export const QUANTITIES = {
  range: [(v) => num(v.errors?.range_error_m), 'sample'],
  theta_le: [(v) => (v.errors ? v.errors.theta_le_rad * DEG : null), 'sample'],
  psi_le: [(v) => (v.errors ? v.errors.psi_le_rad * DEG : null), 'sample'],
  u_l: [(v) => num(v.u_l_mps), 'sample'],
  theta_l: [(v) => (v.theta_l_rad != null ? v.theta_l_rad * DEG : null), 'sample'],
  psi_l: [(v) => (v.psi_l_rad != null ? psiNear(v.psi_l_rad, v) : null), 'sample'],
  u: [(v) => v.velocity_mps[0], 'sample'],
  theta: [(v) => v.attitude_rad[1] * DEG, 'sample'],
  psi: [(v) => psiNear(v.attitude_rad[2], v), 'sample'],
  u_ld: [(v) => num(v.leader?.u_mps), 'sample'],
  theta_ld: [(v) => (v.leader ? v.leader.theta_rad * DEG : null), 'sample'],
  psi_ld: [(v) => (v.leader ? v.leader.psi_rad * DEG : null), 'sample'],
  v2: [(v) => (v.errors && v.errors.v2 > 0 ? v.errors.v2 : null), 'sample'],
  thrust: [(v) => v.actuators.thrust_n, 'sample'],
  stern: [(v) => v.actuators.stern_rad * DEG, 'sample'],
  rudder: [(v) => v.actuators.rudder_rad * DEG, 'sample'],
  // The smallest clearance of a window is kept, so decimation never hides a near miss.
  clearance: [(v) => num(v.clearance_m), 'min'],
  px: [(v) => v.position_m[0], 'sample'],
  py: [(v) => v.position_m[1], 'sample'],
  pz: [(v) => v.position_m[2], 'sample'],
  lx: [(v) => (v.leader_m ? v.leader_m[0] : null), 'sample'],
  ly: [(v) => (v.leader_m ? v.leader_m[1] : null), 'sample'],
  lz: [(v) => (v.leader_m ? v.leader_m[2] : null), 'sample'],
};
const KEYS = Object.keys(QUANTITIES);
/** Shown modulo 360° near ψ_ld: a sample that jumps by more than 180° (the error passed ±180°)
 * is left out, so that the line breaks there instead of drawing a vertical stroke. */
export const WRAPPED = ['psi', 'psi_l'];
const MIN_KEYS = KEYS.filter((k) => QUANTITIES[k][1] === 'min');

/** Stream events kept as markers on the charts' time axes (`Run.pushEvent`). */
export const MARKER_KINDS = new Set(['operator', 'trapped', 'surfaced', 'rejoined', 'collision_start', 'obstacle_detected']);
/** Markers kept per run; operator commands are kept beyond it (there are few of them). */
const MAX_EVENTS = 1000;

const fmt = (x, d = 1) => (Number.isFinite(x) ? x.toFixed(d) : '?');
const vec = (p) => `(${(p ?? []).map((x) => fmt(x)).join(', ')})`;

/** An obstacle entry of a document in a few words: "sphere r = 5.0 m at (1.0, 2.0, 3.0)". */
export function obstacleText(ob) {
  if (ob?.sphere) return `sphere r = ${fmt(ob.sphere.radius_m)} m at ${vec(ob.sphere.center_m)}`;
  if (ob?.cylinder) return `cylinder r = ${fmt(ob.cylinder.radius_m)} m at ${vec(ob.cylinder.center_m)}`;
  if (ob?.box) return `box ${vec(ob.box.min_m)}–${vec(ob.box.max_m)}`;
  return 'obstacle';
}

/** What an operator command (as the API echoes it) does: [short label, sentence]. */
export function commandText(c, obstacle) {
  switch (c?.type) {
    case 'recall': return [`recall ${c.vehicle}`, `recall vehicle ${c.vehicle}`];
    case 'set_node': return [`node ${c.vehicle}`, `vehicle ${c.vehicle}'s node offset → ${vec(c.offset_m)} m`];
    case 'append_motion': {
      const yaw = c.yaw_deg == null ? 'course kept' : `ψ = ${fmt(c.yaw_deg)}°`;
      return ['motion', `motion: u = ${fmt(c.speed_mps)} m/s, θ = ${fmt(c.pitch_deg ?? 0)}°, ${yaw}, ψ̇ = ${fmt(c.yaw_rate_dps ?? 0, 2)}°/s`];
    }
    case 'add_obstacle': {
      const k = obstacle != null ? ` ${obstacle}` : '';
      return [`+obstacle${k}`, `add obstacle${k}: ${obstacleText(c.obstacle)}`];
    }
    case 'remove_obstacle': return [`−obstacle ${c.obstacle}`, `remove obstacle ${c.obstacle}`];
    default: return [String(c?.type ?? 'command'), JSON.stringify(c)];
  }
}

/** A marker event's short label ('' for none: sonar detections are many) and its tooltip. */
function describeEvent(msg) {
  const v = msg.vehicle;
  const at = `t = ${fmt(msg.t_s, 2)} s: `;
  switch (msg.kind) {
    case 'operator': {
      const [label, text] = commandText(msg.command, msg.obstacle);
      return [label, `${at}operator: ${text}`];
    }
    case 'trapped': return [`trapped ${v}`, `${at}vehicle ${v} trapped`];
    case 'surfaced': return [`surfaced ${v}`, `${at}vehicle ${v} surfaced`];
    case 'rejoined': return [`rejoined ${v}`, `${at}vehicle ${v} rejoined its node`];
    case 'collision_start': {
      const ob = msg.obstacle != null ? ` obstacle ${msg.obstacle}` : ' an obstacle';
      return [`contact ${v}`, `${at}vehicle ${v} touches${ob}`];
    }
    case 'obstacle_detected': return ['', `${at}vehicle ${v} detects obstacle ${msg.obstacle}`];
    default: return [msg.kind, `${at}${msg.kind}`];
  }
}

export class Run {
  /**
   * @param {object} o  id, name (scenario name), n (vehicles), scenario (the document, may be
   *   null), tag ('' live, 'A' / 'B' in compare mode)
   */
  constructor({ id, name, n, scenario, tag = '' }) {
    Object.assign(this, { id, name, n, scenario: scenario ?? null, tag });
    this.t = [];
    this.data = {};
    for (const k of KEYS) this.data[k] = Array.from({ length: n }, () => []);
    this.bound = Array.from({ length: n }, () => []); // V2(0)·e^(−λt)
    this.prevWrapped = {};
    for (const k of WRAPPED) this.prevWrapped[k] = new Array(n).fill(null);
    this.v2At0 = new Array(n).fill(null);
    this.v2Min = Infinity;
    this.lambda = 1.7;
    this.stride = 1; // frames per sample
    this.win = 0; // frames in the current window
    this.acc = {}; // min reducers of the window
    this.pending = null; // the window's last frame
    this.frames = 0;
    this.tFirst = null;
    this.tLast = 0;
    this.lastFrame = null;
    // sat[act][i]: closed intervals [t0, t1]; open[act][i]: start of an open interval or null
    this.sat = {};
    this.open = {};
    for (const a of ACTUATORS) {
      this.sat[a] = Array.from({ length: n }, () => []);
      this.open[a] = new Array(n).fill(null);
    }
    this.summary = null;
    this.status = null;
    // Marker events (MARKER_KINDS), in step order: {t, step, kind, vehicle, label, text, ...}.
    this.events = [];
    this.obstaclesAdded = 0;
  }

  get hasFormation() {
    if (this.scenario?.control) return this.scenario.control.kind === 'formation';
    return this.lastFrame ? this.lastFrame.vehicles.some((v) => v.errors) : true;
  }

  get hasObstacles() {
    if (this.obstaclesAdded > 0) return true;
    if (this.scenario) return (this.scenario.obstacles ?? []).length > 0;
    return this.data.clearance.some((s) => s.some((x) => x != null));
  }

  /** Keeps a stream `event` message if it is one of MARKER_KINDS; true if kept. */
  pushEvent(msg) {
    if (!MARKER_KINDS.has(msg.kind)) return false;
    if (this.events.length >= MAX_EVENTS && msg.kind !== 'operator') return false;
    const [label, text] = describeEvent(msg);
    this.events.push({
      t: msg.t_s, step: msg.step, kind: msg.kind, vehicle: msg.vehicle, label, text,
      seq: msg.seq, command: msg.command, obstacle: msg.obstacle,
    });
    if (msg.kind === 'operator' && msg.command?.type === 'add_obstacle') this.obstaclesAdded++;
    return true;
  }

  /** The obstacles in the world after the operator's commands so far: [[index, entry], ...]
   *  (the document's, numbered from 0, then each added one at the index it was given). */
  obstacleList() {
    const m = new Map((this.scenario?.obstacles ?? []).map((ob, k) => [k, ob]));
    for (const e of this.events) {
      if (e.kind !== 'operator') continue;
      if (e.command?.type === 'add_obstacle' && e.obstacle != null) m.set(e.obstacle, e.command.obstacle);
      else if (e.command?.type === 'remove_obstacle') m.delete(e.command.obstacle);
    }
    return [...m];
  }

  /** Human label: "A: paper-fig1 · 1a2b3c4d (path_tracking)". */
  get label() {
    const mode = this.scenario?.control?.mode;
    const id = this.id ? ` · ${this.id.slice(0, 8)}` : '';
    return `${this.tag ? this.tag + ': ' : ''}${this.name}${id}${mode ? ` (${mode.replace('_', ' ')})` : ''}`;
  }

  push(frame) {
    const t = frame.t_s;
    if (this.tFirst === null) this.tFirst = t;
    this.frames++;
    this.tLast = t;
    this.lastFrame = frame;
    const vs = frame.vehicles;
    for (let i = 0; i < this.n && i < vs.length; i++) {
      const s = vs[i].actuators.saturated;
      for (const a of ACTUATORS) {
        const o = this.open[a];
        if (s[a] && o[i] === null) o[i] = t;
        else if (!s[a] && o[i] !== null) { this.sat[a][i].push([o[i], t]); o[i] = null; }
      }
    }
    if (this.win === 0) for (const k of MIN_KEYS) this.acc[k] = new Array(this.n).fill(null);
    for (const k of MIN_KEYS) {
      const f = QUANTITIES[k][0];
      const a = this.acc[k];
      for (let i = 0; i < this.n && i < vs.length; i++) {
        const x = f(vs[i]);
        if (x != null && (a[i] === null || x < a[i])) a[i] = x;
      }
    }
    this.win++;
    this.pending = frame;
    if (this.win >= this.stride) this.emit();
  }

  emit() {
    const f = this.pending;
    if (!f) return;
    this.t.push(f.t_s);
    const vs = f.vehicles;
    for (const k of KEYS) {
      const [get, red] = QUANTITIES[k];
      const d = this.data[k];
      const prev = this.prevWrapped[k];
      for (let i = 0; i < this.n; i++) {
        const v = vs[i];
        let x = !v ? null : red === 'min' ? this.acc[k][i] : get(v);
        if (prev && x != null) {
          const p = prev[i];
          prev[i] = x;
          if (p != null && Math.abs(x - p) > 180) x = null;
        }
        d[i].push(x);
      }
    }
    const v2 = this.data.v2;
    const last = this.t.length - 1;
    for (let i = 0; i < this.n; i++) {
      const x = v2[i][last];
      if (x != null) {
        if (this.v2At0[i] === null) this.v2At0[i] = { v2: x, t: f.t_s };
        if (x < this.v2Min) this.v2Min = x;
      }
      this.bound[i].push(this.boundAt(i, f.t_s));
    }
    this.win = 0;
    this.pending = null;
    if (this.t.length >= MAX_SAMPLES) this.compact();
  }

  boundAt(i, t) {
    const s = this.v2At0[i];
    if (!s) return null;
    const b = s.v2 * Math.exp(-this.lambda * (t - s.t));
    return b > 0 ? b : null;
  }

  /** Keeps the first sample (the initial state), then one of each following pair: the later;
   * the smaller for min reducers; a break (null) of a wrapped angle survives. */
  compact() {
    const half = (arr, how) => {
      const len = arr.length;
      let k = 1;
      for (let j = 2; j < len; j += 2, k++) {
        const a = arr[j - 1], b = arr[j];
        if (how === 'min') arr[k] = a != null && (b == null || a < b) ? a : b;
        else if (how === 'wrapped') arr[k] = a == null ? null : b;
        else arr[k] = b;
      }
      if (len > 1 && len % 2 === 0) arr[k++] = arr[len - 1];
      arr.length = Math.min(k, len);
    };
    half(this.t);
    for (const k of KEYS) {
      const how = WRAPPED.includes(k) ? 'wrapped' : QUANTITIES[k][1];
      for (const s of this.data[k]) half(s, how);
    }
    for (const s of this.bound) half(s);
    this.stride *= 2;
  }

  setLambda(lambda) {
    if (!(lambda > 0) || lambda === this.lambda) return;
    this.lambda = lambda;
    for (let i = 0; i < this.n; i++) {
      const b = this.bound[i];
      for (let j = 0; j < this.t.length; j++) b[j] = this.boundAt(i, this.t[j]);
    }
  }

  /** The run has ended: emit the last frame, close open saturation intervals. */
  finish() {
    if (this.pending) this.emit();
    for (const a of ACTUATORS) {
      this.open[a].forEach((t0, i) => {
        if (t0 !== null) { this.sat[a][i].push([t0, this.tLast]); this.open[a][i] = null; }
      });
    }
  }

  /** Saturation intervals of one actuator per vehicle, an open one drawn up to the newest frame. */
  intervals(act) {
    return this.sat[act].map((list, i) => {
      const o = this.open[act][i];
      return o === null ? list : [...list, [o, this.tLast]];
    });
  }
}

/** Union of intervals [[t0, t1], ...] (sorted, merged). */
export function union(lists) {
  const all = lists.flat().sort((a, b) => a[0] - b[0]);
  const out = [];
  for (const [a, b] of all) {
    const last = out[out.length - 1];
    if (last && a <= last[1]) last[1] = Math.max(last[1], b);
    else out.push([a, b]);
  }
  return out;
}

// ------------------------------------------------------------------ binary frames (SHF1 v1)

/** A binary frame (api/README.md) as the same object a JSON `frame` message parses to. */
export function decodeBinaryFrame(buf) {
  const dv = new DataView(buf);
  if (buf.byteLength < 24 || dv.getUint32(0, false) !== 0x53484631 || dv.getUint16(4, true) !== 1) {
    throw new Error('not a version-1 SHF1 frame');
  }
  const n = dv.getUint16(6, true);
  if (buf.byteLength !== 24 + 148 * n) throw new Error('SHF1 frame of the wrong length');
  const vehicles = new Array(n);
  for (let i = 0; i < n; i++) {
    const o = 24 + 148 * i;
    const fl = dv.getUint32(o, true);
    const f = (k) => dv.getFloat32(o + 4 + 4 * k, true);
    const v = {
      position_m: [f(0), f(1), f(2)],
      attitude_rad: [f(3), f(4), f(5)],
      velocity_mps: [f(6), f(7), f(8)],
      rates_radps: [f(9), f(10), f(11)],
      leader_m: null,
      errors: null,
      actuators: {
        thrust_n: f(12), stern_rad: f(13), rudder_rad: f(14),
        saturated: { thrust: (fl & 1) !== 0, stern: (fl & 2) !== 0, rudder: (fl & 4) !== 0 },
      },
    };
    if (fl & 8) {
      v.leader_m = [f(15), f(16), f(17)];
      v.leader = { u_mps: f(18), theta_rad: f(19), psi_rad: f(20) };
      v.u_l_mps = f(21);
      v.theta_l_rad = f(22);
      v.psi_l_rad = f(23);
      v.u_d_mps = f(24);
      v.errors = {
        r_e_m: f(25), range_error_m: f(26), u_le_mps: f(27), theta_le_rad: f(28),
        psi_le_rad: f(29), e_q_radps: f(30), e_r_radps: f(31), v2: f(32),
      };
      const c = f(33);
      v.clearance_m = Number.isFinite(c) ? c : null;
      const lo = dv.getUint32(o + 140, true), hi = dv.getUint32(o + 144, true);
      const detected = [];
      for (let k = 0; k < 32; k++) if ((lo >>> k) & 1) detected.push(k);
      for (let k = 0; k < 32; k++) if ((hi >>> k) & 1) detected.push(32 + k);
      v.detected = detected;
      v.u_d_clamped = (fl & 16) !== 0;
      v.trapped = (fl & 32) !== 0;
    }
    vehicles[i] = v;
  }
  return {
    type: 'frame', step: Number(dv.getBigUint64(8, true)), t_s: dv.getFloat64(16, true), vehicles,
  };
}

/**
 * Loads an ended session into a Run: GET /sessions/{id} and /scenario, then its stream
 * replayed with binary frames, every k-th recorded frame so that at most ~MAX_SAMPLES arrive.
 * `streamUrl(id, query)` gives the stream's URL (with a ticket when the page has a token).
 */
export async function loadRun(api, id, tag, streamUrl) {
  const info = await api(`/sessions/${id}`);
  if (!info.ok) throw new Error(`session ${id.slice(0, 8)}: ${info.body?.detail ?? info.status}`);
  const s = info.body;
  const doc = await api(`/sessions/${id}/scenario`);
  const run = new Run({ id, name: s.scenario, n: s.n_vehicles, scenario: doc.ok ? doc.body : null, tag });
  run.status = s.status;
  if (s.summary?.lambda_per_s) run.lambda = s.summary.lambda_per_s;
  const every = Math.max(1, Math.ceil((s.progress?.frames_recorded ?? 0) / MAX_SAMPLES));
  const url = await streamUrl(id, `encoding=binary&every=${every}`);
  await new Promise((resolve, reject) => {
    const ws = new WebSocket(url);
    ws.binaryType = 'arraybuffer';
    let ended = false;
    ws.onmessage = (ev) => {
      if (typeof ev.data !== 'string') { run.push(decodeBinaryFrame(ev.data)); return; }
      const msg = JSON.parse(ev.data);
      if (msg.type === 'summary') {
        run.summary = msg.summary;
        if (msg.summary?.lambda_per_s) run.setLambda(msg.summary.lambda_per_s);
      } else if (msg.type === 'end') {
        ended = true;
        run.status = msg.status;
        run.finish();
        resolve();
      } else if (msg.type === 'frame') {
        run.push(msg);
      } else if (msg.type === 'event') {
        run.pushEvent(msg); // markers on the compared charts
      }
    };
    ws.onerror = () => { if (!ended) reject(new Error(`stream of ${id.slice(0, 8)} failed`)); };
    ws.onclose = () => { if (!ended) reject(new Error(`stream of ${id.slice(0, 8)} closed early`)); };
  });
  return run;
}

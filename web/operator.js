// The operator panel (live sessions under formation control): recall a vehicle, add or remove
// an obstacle, move a vehicle's node, append a motion segment, now or at a given time, over
// `POST /api/v1/sessions/{id}/commands`. The reply (accepted at step / t, or the problem's
// paths) is shown under the forms; what the session applied arrives later as `operator`
// events in the stream (app.js hands them to `applied`).
import { colour } from './charts.js';
import { commandText, obstacleText } from './run.js';
import { showProblem } from './problem.js';
import { sessionEnded } from './status.js';

const AHEAD_M = 40; // the suggested obstacle: this far ahead of the formation's centroid
const RADIUS_M = 5;

const round1 = (x) => Math.round(x * 10) / 10;

/** `s` as a number, or undefined when the field is empty. NaN when not a number. */
function numberOf(input) {
  const s = input.value.trim();
  return s === '' ? undefined : Number(s);
}

/** The structure's reference point (the centroid of `leaders_m`) and each node's offset from it. */
function nodeOffsets(doc) {
  const ls = doc?.structure?.leaders_m ?? [];
  if (!ls.length) return [];
  const c = [0, 1, 2].map((k) => ls.reduce((s, p) => s + p[k], 0) / ls.length);
  return ls.map((p) => p.map((x, k) => round1(x - c[k])));
}

/** The point AHEAD_M along the leaders' course from their centroid (else the vehicles'). */
export function aheadOf(frame, distance = AHEAD_M) {
  const vs = frame?.vehicles ?? [];
  const pts = vs.map((v) => v.leader_m ?? v.position_m).filter(Boolean);
  if (!pts.length) return null;
  const c = [0, 1, 2].map((k) => pts.reduce((s, p) => s + p[k], 0) / pts.length);
  const l = vs.find((v) => v.leader)?.leader;
  const theta = l ? l.theta_rad : vs[0].attitude_rad[1];
  const psi = l ? l.psi_rad : vs[0].attitude_rad[2];
  const d = [Math.cos(theta) * Math.cos(psi), Math.cos(theta) * Math.sin(psi), -Math.sin(theta)];
  return c.map((x, k) => round1(x + distance * d[k]));
}

export class OperatorPanel {
  /**
   * @param {object} o  `el`: the panel's elements (index.html, ids `op-…`); `api`: the page's
   *   REST helper (the token and all)
   */
  constructor({ el, api }) {
    Object.assign(this, { el, api });
    this.replies = []; // [{command, status, body}], oldest first (for tests)
    this.touched = false; // the obstacle's fields were edited: stop following the formation
    this.reset(null);
    el.add.addEventListener('click', () => this.send(this.obstacleCommand()));
    el.remove.addEventListener('click', () => this.send({ type: 'remove_obstacle', obstacle: Number(el.rm.value) }));
    el.node.addEventListener('click', () => this.send(this.nodeCommand()));
    el.motion.addEventListener('click', () => this.send(this.motionCommand()));
    el.ahead.addEventListener('click', () => { this.touched = false; this.suggest(this.lastFrame, true); });
    for (const i of [el.ox, el.oy, el.oz, el.or]) i.addEventListener('input', () => { this.touched = true; });
    el.nv.addEventListener('change', () => this.fillNode());
  }

  /**
   * A new session is watched (`s`: {id, n, scenario, run, status}), or none (null): the Recall
   * buttons, the forms' suggestions, the obstacle list; the panel shown in the live view.
   */
  reset(s) {
    const { el } = this;
    Object.assign(this, {
      id: s?.id ?? null, n: s?.n ?? 0, scenario: s?.scenario ?? null, run: s?.run ?? null,
      status: s?.status ?? null, closed: false, lastFrame: null, touched: false,
      offsets: nodeOffsets(s?.scenario), appliedCount: 0, ended: false,
    });
    el.panel.hidden = !s;
    el.reply.className = 'errors';
    el.reply.replaceChildren();
    delete el.reply.dataset.state;
    el.applied.textContent = '';
    el.applied.dataset.count = '0';
    const buttons = [];
    const options = [];
    for (let i = 0; i < this.n; i++) {
      const b = document.createElement('button');
      b.type = 'button';
      b.className = 'small recall';
      b.dataset.vehicle = String(i);
      b.style.borderLeftColor = colour(i);
      b.textContent = `Recall ${i}`;
      b.title = `Recall vehicle ${i}: it leaves the formation and surfaces`;
      b.addEventListener('click', () => this.send({ type: 'recall', vehicle: i }));
      buttons.push(b);
      const o = document.createElement('option');
      o.value = String(i);
      o.textContent = String(i);
      options.push(o);
    }
    el.recall.replaceChildren(...buttons);
    el.nv.replaceChildren(...options);
    this.fillNode();
    const seg = s?.scenario?.structure?.motion?.at(-1);
    el.mu.value = seg?.speed_mps ?? 1.5;
    el.mp.value = 0;
    el.my.value = '';
    el.mr.value = 0;
    el.at.value = '';
    el.or.value = RADIUS_M;
    for (const i of [el.ox, el.oy, el.oz]) i.value = '';
    this.obstacles();
    this.update();
  }

  /** Whether commands can be sent, else why not (one line). */
  reason() {
    if (!this.id) return 'No session.';
    if (this.ended || sessionEnded(this.status)) {
      return `Session ${sessionEnded(this.status) ? this.status : 'ended'}: operator commands need a running session.`;
    }
    if (this.closed) return 'Stream closed: reopen the session to send commands.';
    if (!this.formation()) {
      const kind = this.scenario?.control?.kind;
      return `Not under formation control, and no virtual structure (control.kind ${kind ? `"${kind}"` : 'unknown'}): no operator commands.`;
    }
    return '';
  }

  /** Whether the session takes operator commands: formation control, or external / autopilot
   *  control with a structure (whose observer holds the leaders and obstacles). */
  formation() {
    const kind = this.scenario?.control?.kind;
    if (!kind) return !!this.run?.hasFormation;
    return kind === 'formation' || (['external', 'autopilot'].includes(kind) && !!this.scenario?.structure);
  }

  /** Whether a recall applies: only the formation controller's vehicles can be taken over. */
  recalls() {
    const kind = this.scenario?.control?.kind;
    return !kind || kind === 'formation';
  }

  /** Greys the forms (a disabled fieldset) with the reason, or enables them. A session never
   *  under formation control keeps the reason line only: the forms mean nothing there. */
  update() {
    const why = this.reason();
    this.el.fields.disabled = !!why;
    this.el.fields.hidden = !!this.id && !this.formation();
    this.el.panel.classList.toggle('off', !!why);
    this.el.reason.textContent = why;
    this.el.remove.disabled = !!why || !this.el.rm.options.length || this.el.rm.options[0].value === '';
    for (const b of this.el.recall.querySelectorAll('button')) {
      b.disabled = !this.recalls();
      if (!this.recalls()) b.title = 'Recall needs formation control: this session\'s controller commands the vehicles';
    }
  }

  /** The session's status changed (hello, end, the stream closed early). */
  setStatus(status, { closed = false } = {}) {
    if (status) this.status = status;
    this.closed = closed;
    this.update();
  }

  /** A frame arrived (called at the charts' pace, not per frame): the obstacle suggestion. */
  tick(frame) {
    this.lastFrame = frame;
    this.suggest(frame, false);
  }

  /** Fills the obstacle's centre ahead of the formation, unless the user edited it. */
  suggest(frame, force) {
    if (!frame || (this.touched && !force)) return;
    const p = aheadOf(frame);
    if (!p) return;
    const { el } = this;
    [el.ox.value, el.oy.value, el.oz.value] = p;
    if (force && !(Number(el.or.value) > 0)) el.or.value = RADIUS_M;
  }

  fillNode() {
    const o = this.offsets[Number(this.el.nv.value)] ?? [0, 0, 0];
    [this.el.nx.value, this.el.ny.value, this.el.nz.value] = o;
  }

  /** The remove list: the obstacles now in the world (the document's and the added ones). */
  obstacles() {
    const { el } = this;
    const keep = el.rm.value;
    const own = (this.scenario?.obstacles ?? []).length;
    const list = this.run?.obstacleList() ?? [];
    const options = list.map(([k, ob]) => {
      const o = document.createElement('option');
      o.value = String(k);
      o.textContent = `${k}: ${obstacleText(ob)}${k >= own ? ' (added)' : ''}`;
      return o;
    });
    if (!options.length) {
      const o = document.createElement('option');
      o.value = '';
      o.textContent = '(none)';
      options.push(o);
    }
    el.rm.replaceChildren(...options);
    // The newest added obstacle is the likeliest to be taken out again.
    el.rm.value = list.some(([k]) => String(k) === keep) ? keep : options.at(-1).value;
    this.update();
  }

  /** An `operator` event of the watched session (already kept by its Run). */
  applied(msg) {
    this.appliedCount++;
    const [, text] = commandText(msg.command, msg.obstacle);
    this.el.applied.textContent = `Applied: ${this.appliedCount} — the last at t = ${msg.t_s.toFixed(2)} s: ${text}`;
    this.el.applied.dataset.count = String(this.appliedCount);
    const c = msg.command;
    if (c?.type === 'set_node' && Array.isArray(c.offset_m)) {
      this.offsets[c.vehicle] = c.offset_m.slice();
      if (Number(this.el.nv.value) === c.vehicle) this.fillNode();
    }
    if (c?.type === 'add_obstacle' || c?.type === 'remove_obstacle') this.obstacles();
  }

  obstacleCommand() {
    const { el } = this;
    return { type: 'add_obstacle', obstacle: { sphere: { center_m: [numberOf(el.ox), numberOf(el.oy), numberOf(el.oz)], radius_m: numberOf(el.or) } } };
  }

  nodeCommand() {
    const { el } = this;
    return { type: 'set_node', vehicle: Number(el.nv.value), offset_m: [numberOf(el.nx), numberOf(el.ny), numberOf(el.nz)] };
  }

  motionCommand() {
    const { el } = this;
    const c = { type: 'append_motion', speed_mps: numberOf(el.mu), pitch_deg: numberOf(el.mp) };
    // Absent: the course is kept, no turn rate.
    const yaw = numberOf(el.my), rate = numberOf(el.mr);
    if (yaw !== undefined) c.yaw_deg = yaw;
    if (rate !== undefined) c.yaw_rate_dps = rate;
    if (c.pitch_deg === undefined) delete c.pitch_deg;
    return c;
  }

  /** The inputs a problem's path points at (to mark them invalid). */
  inputFor(path, type) {
    const { el } = this;
    const p = String(path ?? '');
    if (p === 'at_s') return el.at;
    if (type === 'add_obstacle') {
      if (/radius/.test(p)) return el.or;
      const m = /center_m\[(\d)\]/.exec(p);
      return m ? [el.ox, el.oy, el.oz][Number(m[1])] : el.ox;
    }
    if (type === 'remove_obstacle') return el.rm;
    if (type === 'set_node') {
      const m = /offset_m\[(\d)\]/.exec(p);
      return m ? [el.nx, el.ny, el.nz][Number(m[1])] : p === 'vehicle' ? el.nv : el.nx;
    }
    if (type === 'append_motion') {
      return { speed_mps: el.mu, pitch_deg: el.mp, yaw_deg: el.my, yaw_rate_dps: el.mr }[p] ?? el.mu;
    }
    return null;
  }

  /** Fields left empty or not numbers, as problem+json `errors` (nothing is sent then). */
  static missing(c) {
    const errs = [];
    const need = (path, x) => { if (!Number.isFinite(x)) errs.push({ path, message: 'a number is needed' }); };
    if (c.type === 'add_obstacle') {
      c.obstacle.sphere.center_m.forEach((x, k) => need(`obstacle.sphere.center_m[${k}]`, x));
      need('obstacle.sphere.radius_m', c.obstacle.sphere.radius_m);
    } else if (c.type === 'set_node') {
      c.offset_m.forEach((x, k) => need(`offset_m[${k}]`, x));
    } else if (c.type === 'append_motion') {
      need('speed_mps', c.speed_mps);
      for (const k of ['pitch_deg', 'yaw_deg', 'yaw_rate_dps']) if (k in c) need(k, c[k]);
    } else if (c.type === 'remove_obstacle') {
      need('obstacle', c.obstacle);
    }
    if ('at_s' in c) need('at_s', c.at_s);
    return errs;
  }

  /** POSTs one command (with the "at t" field's time, if any) and shows the reply. */
  async send(command) {
    const { el } = this;
    if (!this.id || this.reason()) return;
    const at = numberOf(el.at);
    const body = at === undefined ? command : { ...command, at_s: at };
    for (const i of el.fields.querySelectorAll('[aria-invalid]')) i.removeAttribute('aria-invalid');
    const local = OperatorPanel.missing(body);
    if (local.length) {
      this.showError(body, { title: 'not sent', errors: local }, 'not sent');
      return;
    }
    const id = this.id;
    el.reply.className = 'errors ok';
    el.reply.textContent = `${commandText(body).at(1)}: sending…`;
    el.reply.dataset.state = 'sending';
    const r = await this.api(`/sessions/${id}/commands`, { method: 'POST', body: JSON.stringify(body) });
    if (id !== this.id) return; // another session is watched now
    this.replies.push({ command: body, status: r.status, body: r.body });
    if (r.ok) {
      const b = r.body ?? {};
      const [, text] = commandText(b.command ?? body, b.obstacle);
      el.reply.className = 'errors ok';
      el.reply.textContent = `${text}: accepted (#${b.seq}), applied at step ${b.step}, t = ${Number(b.t_s).toFixed(2)} s`;
      el.reply.dataset.state = 'accepted';
    } else {
      this.showError(body, r.body, r.status);
      if (r.status === 409) { this.ended = true; this.update(); } // it ended meanwhile
    }
  }

  showError(command, problem, status) {
    const { el } = this;
    const first = problem?.errors?.[0]?.path;
    showProblem(el.reply, this.inputFor(first, command.type), problem, status);
    el.reply.dataset.state = 'error';
    // The reply names the command it answers.
    const head = el.reply.firstChild;
    if (head) head.textContent = `${commandText(command).at(1)} — ${head.textContent}`;
  }
}

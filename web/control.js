// External controllers (a scenario with `control.kind = "external"`, api/README.md): the
// controller link's status as the REST view reports it (`control` of GET /sessions/{id}), the
// URL a controller attaches to, and the Controller log panel (the stream's `controller_log`
// and `command_held` events).
import { sessionEnded } from './status.js';

/** Whether a scenario document is under external control. */
export function isExternal(doc) { return doc?.control?.kind === 'external'; }

/** The WebSocket URL a controller attaches to (same host and scheme as the page). */
export function controlUrl(id, loc = location) {
  const proto = loc.protocol === 'https:' ? 'wss:' : 'ws:';
  return `${proto}//${loc.host}/api/v1/sessions/${id}/control`;
}

/**
 * What the controller link is doing, in words, from a session's REST view (`status` and
 * `control`: `{attached, waiting, step, replay}`); null when there is nothing to say (not
 * under external control, or ended). `needsUrl`: a controller may attach now.
 */
export function controlStatus(info) {
  const c = info?.control;
  if (!info || sessionEnded(info.status)) return null;
  if (!c) return null;
  if (c.replay) return { text: 'replaying command log', needsUrl: false };
  if (info.status === 'queued') return { text: 'queued: a controller can attach once it runs', needsUrl: true };
  if (!c.attached) return { text: 'waiting for controller', needsUrl: true };
  if (c.waiting) {
    return { text: c.step == null ? 'controller thinking' : `controller thinking (step ${c.step})`, needsUrl: false };
  }
  return { text: 'controller attached', needsUrl: false };
}

/** `s` cut to `max` characters, with an ellipsis. */
function clip(s, max) { return s.length > max ? s.slice(0, max - 1) + '…' : s; }

const WIDTH = 160; // characters of a log object shown on its line (the whole of it in the tooltip)

/**
 * The Controller log panel: the last `max` `controller_log` events (and one line per step of
 * `command_held`, whatever the number of vehicles), newest first. The entries are kept in
 * `entries` (newest first, at most `max`) and drawn at most every 250 ms from the page's
 * animation loop (`render`), so that a replay of thousands of events costs one redraw.
 */
export class ControllerLog {
  constructor({ panel, list, count, max = 200 }) {
    Object.assign(this, { panel, list, count, max });
    this.entries = [];
    this.clear();
  }

  /** Empties the log; `show`: whether the panel is shown (a session under external control). */
  clear(show = false) {
    this.entries.length = 0;
    this.total = 0;
    this.heldStep = null;
    this.dirty = true;
    this.lastDraw = -Infinity;
    this.panel.hidden = !show;
  }

  show() { this.panel.hidden = false; }

  /** Takes one stream `event` message; true if it is one of the panel's. */
  push(msg) {
    let entry;
    if (msg.kind === 'controller_log') {
      const json = JSON.stringify(msg.log ?? null);
      entry = { kind: 'log', step: msg.step, t_s: msg.t_s, log: msg.log, json, text: `t=${fmtT(msg.t_s)} s: ${clip(json, WIDTH)}` };
    } else if (msg.kind === 'command_held') {
      if (this.heldStep === msg.step) return true; // one line per step, not per vehicle
      this.heldStep = msg.step;
      entry = { kind: 'held', step: msg.step, t_s: msg.t_s, text: `t=${fmtT(msg.t_s)} s: command held (timeout)` };
    } else {
      return false;
    }
    this.total++;
    this.entries.unshift(entry);
    if (this.entries.length > this.max) this.entries.length = this.max;
    this.panel.hidden = false;
    this.dirty = true;
    return true;
  }

  /** Redraws the list if it changed (at most every 250 ms unless `force`). */
  render(force = false) {
    if (!this.dirty) return false;
    const now = performance.now();
    if (!force && now - this.lastDraw < 250) return false;
    this.lastDraw = now;
    this.dirty = false;
    const items = this.entries.map((e) => {
      const li = document.createElement('li');
      li.className = e.kind;
      li.dataset.step = String(e.step);
      li.textContent = e.text;
      if (e.json && e.json.length > WIDTH) li.title = e.json;
      return li;
    });
    this.list.replaceChildren(...items);
    const n = this.entries.length;
    this.count.textContent = !this.total ? '(none yet)'
      : this.total > n ? `(last ${n} of ${this.total})` : `(${n})`;
    return true;
  }
}

function fmtT(t) { return Number.isFinite(t) ? t.toFixed(2) : String(t); }

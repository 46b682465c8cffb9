// The charts (uPlot): the paper's Figs. 2–4, V₂ against its bound, clearance to obstacles,
// actuator commands with the saturated intervals shaded. One run (live or replayed), or two
// (compare mode: run A solid, run B dashed, on the same axes). PNG export of any chart.
import uPlot from './vendor/uplot/uPlot.esm.js';
import { WRAPPED, union } from './run.js';

// Okabe–Ito, reordered so that the first colours read well on white and on the dark 3D view.
export const PALETTE = ['#0072B2', '#D55E00', '#009E73', '#CC79A7', '#E69F00', '#56B4E9', '#F0E442', '#999999'];
export const colour = (i) => PALETTE[i % PALETTE.length];
const CHART_H = 150;
/** Line styles: [dash, width] for a run's own lines and for references. */
const STYLE = {
  main: [[[], 1.5], [[6, 4], 1.5]], // run A / live: solid; run B: dashed
  ref: [[[5, 4], 1], [[1.5, 3], 1.25]], // live: dashed; compare: dotted (both runs)
};
export const REDRAW_MS = 250;
/** Event markers (Run.events) by kind: [colour, width, dash] and the legend's words. */
export const MARKERS = {
  operator: ['#6a3d9a', 1.5, [], 'operator command'],
  trapped: ['#b3261e', 1.25, [], 'trapped'],
  collision_start: ['#b3261e', 1, [3, 2], 'contact'],
  surfaced: ['#00785a', 1.25, [], 'surfaced / rejoined'],
  rejoined: ['#00785a', 1.25, [], null],
  obstacle_detected: ['rgba(230,159,0,0.6)', 1, [2, 3], 'obstacle detected'],
};
const LABEL_ROWS = 3; // labels are stacked this deep at the top of a chart, then left out
const EXPORT_W = 800, EXPORT_H = 360;

/**
 * The figures: each a row of charts. `series`: quantities per vehicle (`ref`: a reference
 * drawn thinner and dashed/dotted); `needs`: hidden unless some run has formation control
 * or obstacles; `bands`: the actuator whose saturated intervals are shaded.
 */
export const FIGURES = [
  {
    id: 'fig2', title: 'Fig. 2 — path-following errors', needs: 'formation',
    charts: [
      { id: 'c-range', title: 'r_e − c (m)', caption: 'r<sub>e</sub> − c (m)', series: [{ q: 'range', label: 'r_e−c' }] },
      { id: 'c-theta', title: 'θ_le (deg)', caption: 'θ<sub>le</sub> (deg)', series: [{ q: 'theta_le', label: 'θ_le' }] },
      { id: 'c-psi', title: 'ψ_le (deg)', caption: 'ψ<sub>le</sub> (deg)', series: [{ q: 'psi_le', label: 'ψ_le' }] },
    ],
  },
  {
    id: 'fig3', title: 'Fig. 3 — (u_l, θ_l, ψ_l) → (u_ld, θ_ld, ψ_ld)', needs: 'formation',
    charts: [
      { id: 'c-speed', title: 'u_l vs u_ld (m/s)', caption: 'u<sub>l</sub> vs u<sub>ld</sub> (m/s)', series: [{ q: 'u_l', label: 'u_l' }, { q: 'u_ld', label: 'u_ld', ref: true }] },
      { id: 'c-theta-l', title: 'θ_l vs θ_ld (deg)', caption: 'θ<sub>l</sub> vs θ<sub>ld</sub> (deg)', series: [{ q: 'theta_l', label: 'θ_l' }, { q: 'theta_ld', label: 'θ_ld', ref: true }] },
      { id: 'c-psi-l', title: 'ψ_l vs ψ_ld (deg)', caption: 'ψ<sub>l</sub> vs ψ<sub>ld</sub> (deg)', series: [{ q: 'psi_l', label: 'ψ_l' }, { q: 'psi_ld', label: 'ψ_ld', ref: true }] },
    ],
  },
  {
    id: 'fig4', title: 'Fig. 4 — body (u, θ, ψ) → (u_ld, θ_ld, ψ_ld)',
    charts: [
      { id: 'c-u', title: 'u vs u_ld (m/s)', caption: 'surge u vs u<sub>ld</sub> (m/s)', series: [{ q: 'u', label: 'u' }, { q: 'u_ld', label: 'u_ld', ref: true }] },
      { id: 'c-theta-b', title: 'θ vs θ_ld (deg)', caption: 'pitch θ vs θ<sub>ld</sub> (deg)', series: [{ q: 'theta', label: 'θ' }, { q: 'theta_ld', label: 'θ_ld', ref: true }] },
      { id: 'c-psi-b', title: 'ψ vs ψ_ld (deg)', caption: 'yaw ψ vs ψ<sub>ld</sub> (deg)', series: [{ q: 'psi', label: 'ψ' }, { q: 'psi_ld', label: 'ψ_ld', ref: true }] },
    ],
  },
  {
    id: 'conv', title: 'Convergence and obstacles',
    charts: [
      { id: 'c-v2', title: 'V₂ (log) and bound V₂(0)·e^(−λt)', caption: 'V<sub>2</sub> (log) and bound V<sub>2</sub>(0)·e<sup>−λt</sup>', needs: 'formation', log: true,
        series: [{ q: 'v2', label: 'V2' }, { q: 'bound', label: 'bound', ref: true }] },
      { id: 'c-clear', title: 'Min clearance to obstacles (m)', caption: 'Min clearance to obstacles (m; axis ≤ 30 m)', needs: 'obstacles', clearance: true,
        series: [{ q: 'clearance', label: 'clearance' }] },
    ],
  },
  {
    id: 'act', title: 'Actuator commands (shaded: saturated)',
    charts: [
      { id: 'c-stern', title: 'Stern plane δs (deg)', caption: 'Stern plane δ<sub>s</sub> (deg)', bands: 'stern', series: [{ q: 'stern', label: 'δs' }] },
      { id: 'c-rudder', title: 'Rudder δr (deg)', caption: 'Rudder δ<sub>r</sub> (deg)', bands: 'rudder', series: [{ q: 'rudder', label: 'δr' }] },
      { id: 'c-thrust', title: 'Thrust (N)', caption: 'Thrust (N)', bands: 'thrust', series: [{ q: 'thrust', label: 'X' }] },
    ],
  },
];

const ALL = FIGURES.flatMap((f) => f.charts.map((c) => ({ ...c, fig: f, needs: c.needs ?? f.needs })));

/** Builds the figure and chart elements inside `host` once (captions, PNG buttons). */
export function buildLayout(host, onPng) {
  host.replaceChildren();
  for (const f of FIGURES) {
    const sec = document.createElement('section');
    sec.className = 'fig';
    sec.id = f.id;
    sec.setAttribute('aria-labelledby', `${f.id}-h`);
    const h = document.createElement('h3');
    h.id = `${f.id}-h`;
    h.textContent = f.title;
    const grid = document.createElement('div');
    grid.className = 'fig-charts';
    for (const c of f.charts) {
      const fig = document.createElement('figure');
      fig.id = `${c.id}-fig`;
      const cap = document.createElement('figcaption');
      const span = document.createElement('span');
      span.innerHTML = c.caption;
      const b = document.createElement('button');
      b.type = 'button';
      b.className = 'small png';
      b.textContent = 'PNG';
      b.setAttribute('aria-label', `Save the chart “${c.title}” as PNG`);
      b.addEventListener('click', () => onPng(c.id));
      cap.append(span, b);
      const div = document.createElement('div');
      div.className = 'chart';
      div.id = c.id;
      fig.append(cap, div);
      grid.append(fig);
    }
    sec.append(h, grid);
    host.append(sec);
  }
}

const hatches = new WeakMap();
function hatch(ctx) {
  if (hatches.has(ctx)) return hatches.get(ctx);
  const c = document.createElement('canvas');
  c.width = c.height = 8;
  const g = c.getContext('2d');
  g.strokeStyle = 'rgba(0,0,0,0.28)';
  g.lineWidth = 1.5;
  g.beginPath();
  g.moveTo(0, 8); g.lineTo(8, 0);
  g.moveTo(-2, 2); g.lineTo(2, -2);
  g.moveTo(6, 10); g.lineTo(10, 6);
  g.stroke();
  const p = ctx.createPattern(c, 'repeat');
  hatches.set(ctx, p);
  return p;
}

/**
 * The chart set for some runs. `runs[0]` is live (growing) when `live`; in compare mode both
 * runs are complete and their time axes are merged once.
 */
export class ChartSet {
  constructor(host, runs, { live }) {
    this.host = host;
    this.runs = runs;
    this.live = live;
    this.defs = [];
    this.visible = new Set();
    this.dirty = new Set();
    this.lastDraw = 0;
    this.marks = new WeakMap(); // uPlot → [[x (CSS px in the plot), event], ...] drawn last
    this.io = new IntersectionObserver((entries) => {
      for (const e of entries) {
        const id = e.target.id;
        if (e.isIntersecting) { this.visible.add(id); if (this.dirty.has(id)) this.redraw(id); } else this.visible.delete(id);
      }
    });
    const compare = runs.length > 1;
    const has = { formation: runs.some((r) => r.hasFormation), obstacles: runs.some((r) => r.hasObstacles) };
    for (const f of FIGURES) {
      const shown = f.charts.some((c) => !(c.needs ?? f.needs) || has[c.needs ?? f.needs]);
      document.getElementById(f.id).hidden = !shown;
    }
    const x = compare ? mergeTimes(runs.map((r) => r.t)) : null;
    // Runs recorded at different instants leave holes in the merged time axis, to be spanned.
    const holes = compare && runs.some((r) => r.t.length !== x.length);
    for (const spec of ALL) {
      const hidden = !!spec.needs && !has[spec.needs];
      document.getElementById(`${spec.id}-fig`).hidden = hidden;
      const series = [];
      const sources = []; // [run index, quantity, vehicle]
      runs.forEach((run, ri) => {
        for (let i = 0; i < run.n; i++) {
          for (const s of spec.series) {
            const [dash, width] = STYLE[s.ref ? 'ref' : 'main'][s.ref ? (compare ? 1 : 0) : ri];
            series.push({
              label: `${run.tag ? run.tag + ' ' : ''}${s.label} ${i}`,
              stroke: colour(i), width, dash, points: { show: false },
              // Wrapped angles break where they wrap (unless there are holes to span).
              spanGaps: holes || !WRAPPED.includes(s.q),
            });
            sources.push([ri, s.q, i]);
          }
        }
      });
      const def = { id: spec.id, spec, hidden, series, sources, u: null, data: null };
      def.data = compare ? this.mergedData(x, sources) : this.liveData(sources);
      if (!hidden) def.u = this.make(def);
      this.defs.push(def);
      this.io.observe(document.getElementById(spec.id));
    }
    this.ro = new ResizeObserver(() => this.resize());
    this.ro.observe(host);
  }

  src(run, q, i) { return q === 'bound' ? run.bound[i] : run.data[q][i]; }

  liveData(sources) {
    const run = this.runs[0];
    return [run.t, ...sources.map(([, q, i]) => this.src(run, q, i))];
  }

  mergedData(x, sources) {
    const maps = this.runs.map((r) => {
      const idx = new Int32Array(r.t.length);
      let k = 0;
      r.t.forEach((t, j) => { while (x[k] < t) k++; idx[j] = k; });
      return idx;
    });
    return [x, ...sources.map(([ri, q, i]) => {
      const out = new Array(x.length).fill(null);
      const a = this.src(this.runs[ri], q, i);
      const idx = maps[ri];
      for (let j = 0; j < a.length; j++) out[idx[j]] = a[j];
      return out;
    })];
  }

  make(def) {
    const host = document.getElementById(def.id);
    host.replaceChildren();
    const { spec } = def;
    const opts = {
      width: Math.max(host.clientWidth, 280), height: CHART_H,
      scales: { x: { time: false } },
      axes: [{ label: 't (s)', size: 30, labelSize: 14 }, { size: axisSize, space: 20 }],
      legend: { show: false },
      cursor: { drag: { x: true, y: false }, sync: { key: 'shoal' } },
      series: [{ label: 't' }, ...def.series],
      // Event markers are drawn with the chart (each redraw), never per frame.
      hooks: { draw: [(u) => this.drawMarkers(u)], setCursor: [(u) => this.markerTitle(u)] },
    };
    if (spec.log) {
      opts.scales.y = {
        distr: 3,
        range: (u, min, max) => {
          const m = Math.min(...this.runs.map((r) => r.v2Min));
          const lo = m > 0 && Number.isFinite(m) ? m : (min > 0 ? min : 1e-6);
          const hi = Math.max(max > 0 ? max : 1, lo * 10);
          return [10 ** Math.floor(Math.log10(lo / 2)), 10 ** Math.ceil(Math.log10(hi))];
        },
      };
      opts.axes[1] = {
        size: axisSize, space: 20, grid: { stroke: 'rgba(0,0,0,0.05)', width: 1 }, ticks: { show: false },
        // A label on every k-th decade, at most about one per 22 px.
        values: (u, vals) => {
          const decades = vals.filter((v) => v != null && Math.abs(Math.log10(v) - Math.round(Math.log10(v))) < 1e-6);
          const k = Math.max(1, Math.ceil(decades.length / Math.max(2, u.bbox.height / (uPlot.pxRatio || 1) / 22)));
          return vals.map((v) => {
            if (v == null) return '';
            const e = Math.round(Math.log10(v));
            if (Math.abs(Math.log10(v) - e) > 1e-6 || e % k !== 0) return '';
            return e >= -2 && e <= 3 ? String(10 ** e) : `1e${e}`;
          });
        },
      };
    }
    if (spec.clearance) {
      opts.scales.y = {
        range: (u, min, max) => {
          const lo = Math.min(min ?? 0, 0) - 0.5;
          const hi = Math.min(Math.max(max ?? 1, 1), 30);
          return [lo, hi + 0.5];
        },
      };
      opts.hooks.drawClear = [(u) => {
        const y = u.valToPos(0, 'y', true);
        const { left, width } = u.bbox;
        const g = u.ctx;
        g.save();
        g.strokeStyle = '#b3261e';
        g.lineWidth = 1;
        g.setLineDash([4, 3]);
        g.beginPath(); g.moveTo(left, y); g.lineTo(left + width, y); g.stroke();
        g.restore();
      }];
    }
    if (spec.bands) opts.hooks.drawClear = [(u) => this.drawBands(u, spec.bands)];
    def.opts = opts;
    return new uPlot(opts, def.data, host);
  }

  /** Saturated intervals: run A's union filled grey (run B's hatched), full height; then a
   * strip per vehicle in its colour (run A's along the top, run B's along the bottom). */
  drawBands(u, act) {
    const g = u.ctx;
    const { left, top, width, height } = u.bbox;
    const pr = uPlot.pxRatio || 1;
    g.save();
    g.beginPath(); g.rect(left, top, width, height); g.clip();
    const xs = (t) => u.valToPos(t, 'x', true);
    const per = this.runs.map((run) => run.intervals(act));
    per.forEach((lists, ri) => {
      g.fillStyle = ri === 0 ? 'rgba(0,0,0,0.09)' : hatch(g);
      for (const [a, b] of union(lists)) {
        const x0 = xs(a), x1 = xs(b);
        g.fillRect(x0, top, Math.max(pr, x1 - x0), height);
      }
    });
    this.runs.forEach((run, ri) => {
      const lane = Math.max(2 * pr, Math.min(4 * pr, height / (4 * Math.max(run.n, 1))));
      per[ri].forEach((list, i) => {
        g.fillStyle = colour(i);
        const y = ri === 0 ? top + i * lane : top + height - (i + 1) * lane;
        for (const [a, b] of list) {
          const x0 = xs(a), x1 = xs(b);
          g.fillRect(x0, y, Math.max(pr, x1 - x0), lane);
        }
      });
    });
    g.restore();
  }

  /** The runs' marker events as thin vertical lines, each labelled at the top (in up to
   *  LABEL_ROWS rows; a label that finds no room is left out, its line stays). The host gets
   *  `data-markers` and `data-operator-markers`: how many are drawn (for tests). */
  drawMarkers(u) {
    const { min, max } = u.scales.x;
    const g = u.ctx;
    const { left, top, width, height } = u.bbox;
    const pr = uPlot.pxRatio || 1;
    const shown = [];
    let ops = 0;
    const rowEnd = new Array(LABEL_ROWS).fill(-Infinity);
    const rowH = 11 * pr;
    g.save();
    g.beginPath(); g.rect(left, top, width, height); g.clip();
    g.font = `${10 * pr}px system-ui, sans-serif`;
    g.textAlign = 'left'; // uPlot leaves its axes' alignment on the context
    g.textBaseline = 'top';
    const labels = []; // drawn after every line, so that no line crosses a label
    this.runs.forEach((run, ri) => {
      for (const e of run.events) {
        if (!(e.t >= min && e.t <= max)) continue;
        const [col, w, dash] = MARKERS[e.kind];
        const x = Math.round(u.valToPos(e.t, 'x', true)) + 0.5;
        g.strokeStyle = col;
        g.lineWidth = w * pr;
        g.setLineDash((ri ? [6, 3] : dash).map((d) => d * pr)); // run B's dashed, as its lines
        g.beginPath(); g.moveTo(x, top); g.lineTo(x, top + height); g.stroke();
        shown.push([u.valToPos(e.t, 'x'), e]);
        if (e.kind === 'operator') ops++;
        if (e.label) labels.push([x, col, run.tag ? `${run.tag} ${e.label}` : e.label]);
      }
    });
    labels.sort((a, b) => a[0] - b[0]); // two runs' events interleave
    for (const [x, col, text] of labels) {
      const tw = g.measureText(text).width + 4 * pr;
      // Right of the line; left of it near the right edge.
      const tx = x + tw + 2 * pr > left + width ? x - tw - 1 * pr : x + 1 * pr;
      const r = rowEnd.findIndex((end) => end < tx);
      if (r < 0) continue;
      const ty = top + 1 * pr + r * rowH;
      g.fillStyle = 'rgba(255,255,255,0.88)';
      g.fillRect(tx, ty, tw, rowH - pr);
      g.fillStyle = col;
      g.fillText(text, tx + 2 * pr, ty + 0.5 * pr);
      rowEnd[r] = Math.max(x, tx + tw);
    }
    g.restore();
    this.marks.set(u, shown);
    const host = u.root.parentElement;
    if (host) {
      host.dataset.markers = String(shown.length);
      host.dataset.operatorMarkers = String(ops);
    }
  }

  /** The plot's tooltip: the marker under the cursor (within 4 px), if any. */
  markerTitle(u) {
    const l = u.cursor.left;
    let best = null, bd = 4;
    for (const [x, e] of this.marks.get(u) ?? []) {
      const d = Math.abs(x - l);
      if (d <= bd) { bd = d; best = e; }
    }
    const title = best ? best.text : '';
    if (u.over.title !== title) u.over.title = title;
  }

  /** New frames arrived (live): redraw visible charts, at most every REDRAW_MS. */
  update(force = false) {
    const now = performance.now();
    if (!force && now - this.lastDraw < REDRAW_MS) return false;
    this.lastDraw = now;
    for (const d of this.defs) {
      if (!d.u) continue;
      if (force || this.visible.has(d.id)) this.redraw(d.id);
      else this.dirty.add(d.id);
    }
    return true;
  }

  redraw(id) {
    const d = this.defs.find((x) => x.id === id);
    if (!d?.u) return;
    this.dirty.delete(id);
    d.u.batch(() => d.u.setData(d.data, true)); // drawn now, not in a microtask
  }

  resize() {
    for (const d of this.defs) {
      if (!d.u) continue;
      const host = document.getElementById(d.id);
      if (host.clientWidth > 0 && host.clientWidth !== d.u.width) d.u.setSize({ width: host.clientWidth, height: CHART_H });
    }
  }

  destroy() {
    this.io.disconnect();
    this.ro.disconnect();
    for (const d of this.defs) d.u?.destroy();
    this.defs = [];
  }

  /** Legend entries for one chart: vehicles, then the line styles. */
  legendItems(id) {
    const d = this.defs.find((x) => x.id === id);
    const n = Math.max(...this.runs.map((r) => r.n));
    const items = [];
    for (let i = 0; i < n; i++) items.push({ text: `vehicle ${i}`, colour: colour(i), swatch: true });
    const compare = this.runs.length > 1;
    const main = d.spec.series.filter((s) => !s.ref).map((s) => s.label).join(', ');
    const ref = d.spec.series.filter((s) => s.ref).map((s) => s.label).join(', ');
    this.runs.forEach((r, ri) => {
      const [dash, width] = STYLE.main[ri];
      items.push({ text: `${main}: ${compare ? r.label : r.name}`, colour: '#333', dash, width });
    });
    if (ref) {
      const [dash, width] = STYLE.ref[compare ? 1 : 0];
      items.push({ text: `${ref} (reference)`, colour: '#333', dash, width });
    }
    for (const [kind, [col, width, dash, text]] of Object.entries(MARKERS)) {
      const kinds = kind === 'surfaced' ? ['surfaced', 'rejoined'] : [kind];
      if (text && this.runs.some((r) => r.events.some((e) => kinds.includes(e.kind)))) {
        items.push({ text: `${text} (marker)`, colour: col, dash, width });
      }
    }
    if (d.spec.bands) {
      items.push({ text: compare ? 'saturated: grey = A, hatched = B; strips: which vehicle' : 'saturated (shaded); strips: which vehicle', colour: 'rgba(0,0,0,0.15)', swatch: true });
    }
    return items;
  }

  /** The chart as a PNG-ready canvas: title, the plot (drawn again off screen at
   * EXPORT_W × EXPORT_H, so that the title and legend fit), the legend. */
  async composePng(id) {
    const d = this.defs.find((x) => x.id === id);
    if (!d?.u) return null;
    const host = document.createElement('div');
    host.style.cssText = `position: absolute; left: -20000px; top: 0; width: ${EXPORT_W}px;`;
    document.body.append(host);
    const u = new uPlot({ ...d.opts, width: EXPORT_W, height: EXPORT_H, cursor: { show: false } }, d.data, host);
    await new Promise((r) => setTimeout(r, 0)); // uPlot draws in a microtask
    const c = composeCanvas(u.ctx.canvas, `${d.spec.fig.title}: ${d.spec.title}`, this.legendItems(id));
    u.destroy();
    host.remove();
    return c;
  }
}

/** Width of a y axis: room for its longest tick label. */
function axisSize(u, values, axisIdx, cycleNum) {
  const ax = u.axes[axisIdx];
  if (cycleNum > 1) return ax._size; // settled
  const longest = (values ?? []).reduce((m, v) => Math.max(m, String(v).length), 0);
  return Math.max(36, Math.ceil(longest * 7.2) + 16);
}

/** Sorted union of sorted time arrays. */
function mergeTimes(ts) {
  const all = ts.flat().sort((a, b) => a - b);
  const out = [];
  for (const t of all) if (out.length === 0 || t !== out[out.length - 1]) out.push(t);
  return out;
}

/** Draws `src` below a title and above a legend, on a background, into a new canvas. */
export function composeCanvas(src, title, items, background) {
  const pr = Math.max(1, Math.round(src.width / Math.max(1, src.clientWidth || src.width)));
  const W = src.width;
  const pad = 8 * pr;
  const font = `${12 * pr}px system-ui, sans-serif`;
  const probe = document.createElement('canvas').getContext('2d');
  probe.font = font;
  // Lay the legend out in rows.
  const rows = [[]];
  let x = pad;
  for (const it of items) {
    const w = 28 * pr + probe.measureText(it.text).width + 14 * pr;
    if (x + w > W - pad && rows[rows.length - 1].length) { rows.push([]); x = pad; }
    rows[rows.length - 1].push({ ...it, x });
    x += w;
  }
  const titleH = 26 * pr, rowH = 18 * pr;
  const H = titleH + src.height + pad + rows.length * rowH + pad;
  const c = document.createElement('canvas');
  c.width = W; c.height = H;
  const g = c.getContext('2d');
  g.fillStyle = '#ffffff';
  g.fillRect(0, 0, W, H);
  g.fillStyle = '#1a1a1a';
  g.font = `bold ${14 * pr}px system-ui, sans-serif`;
  g.textBaseline = 'middle';
  g.fillText(title, pad, titleH / 2);
  if (background) { g.fillStyle = background; g.fillRect(0, titleH, W, src.height); }
  g.drawImage(src, 0, titleH);
  g.font = font;
  rows.forEach((row, r) => {
    const y = titleH + src.height + pad + r * rowH + rowH / 2;
    for (const it of row) {
      if (it.swatch) {
        g.fillStyle = it.colour;
        g.fillRect(it.x, y - 6 * pr, 12 * pr, 12 * pr);
      } else {
        g.strokeStyle = it.colour;
        g.lineWidth = (it.width ?? 1.5) * pr;
        g.setLineDash((it.dash ?? []).map((v) => v * pr));
        g.beginPath(); g.moveTo(it.x, y); g.lineTo(it.x + 24 * pr, y); g.stroke();
        g.setLineDash([]);
      }
      g.fillStyle = '#1a1a1a';
      g.fillText(it.text, it.x + (it.swatch ? 16 : 28) * pr, y);
    }
  });
  return c;
}

/** Saves a canvas as a PNG download. */
export function downloadCanvas(canvas, filename) {
  return new Promise((resolve) => {
    canvas.toBlob((blob) => {
      const url = URL.createObjectURL(blob);
      const a = document.createElement('a');
      a.href = url;
      a.download = filename;
      document.body.append(a);
      a.click();
      a.remove();
      setTimeout(() => URL.revokeObjectURL(url), 30000);
      resolve();
    }, 'image/png');
  });
}

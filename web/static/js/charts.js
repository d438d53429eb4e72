// uPlot charts: the live telemetry charts (trajectory time on x, fixed or minimum ranges, units on
// the axes, phase shading, the halt instant and warnings on the chart they concern) and the
// safety report's charts.
/* global uPlot */

import { fmtNum } from "./format.js";
import { poseKeysIn, poseLabel } from "./vocabulary.js";

/** One colour per link; red is kept for limits and alarms. */
export const LINK_COLOURS = ["#1f5fa8", "#b35300", "#2e7d32", "#7b2d8b", "#5d4037", "#00798a"];
const POS_COLOURS = ["#1f5fa8", "#b35300", "#2e7d32"];
const ANG_COLOURS = ["#7b2d8b", "#5d4037", "#00798a"];
const LIMIT = "#8c1d18";          // limit lines (dark red, dashed)
const AXIS_FONT = "14px system-ui, sans-serif";
const LABEL_FONT = "600 14px system-ui, sans-serif";
const SHADE = {                   // phase shading behind the curves
  initial_test: "rgba(110, 118, 130, 0.16)", homing: "rgba(110, 118, 130, 0.16)",
  parking: "rgba(110, 118, 130, 0.16)", moving: "rgba(110, 118, 130, 0.16)",
  halted: "rgba(179, 38, 30, 0.13)",
};

function linkSeries(prefix, label, extra = {}) {
  return [1, 2, 3, 4, 5, 6].map((i) => ({
    key: `${prefix}${i}`, label: `${label}${i}`, stroke: LINK_COLOURS[i - 1], width: 1.5, ...extra,
  }));
}

function fmt(decimals) {
  return (u, v) => (v == null ? "—" : v.toFixed(decimals));
}

/** A y range that is at least [lo, hi] and grows to hold the data. */
function atLeast(lo, hi) {
  return (u, min, max) => {
    const a = Number.isFinite(min) ? Math.min(min, lo()) : lo();
    const b = Number.isFinite(max) ? Math.max(max, hi()) : hi();
    const pad = (b - a) * 0.04;
    return [a - pad, b + pad];
  };
}

/** Specs of the live charts. limits(): the configuration's limits, read at draw time. */
function liveSpecs(limits) {
  const L = limits;
  return {
    "chart-xi": {
      series: [...linkSeries("xi", "ξ"), ...linkSeries("r", "r", { dash: [5, 4], width: 1 })],
      digits: 3, unit: "ξ, r (cm)",
      range: atLeast(() => -0.04 * L().stroke, () => 1.04 * L().stroke),
      lines: () => [{ y: 0, label: "retracted" }, { y: L().stroke, label: "full stroke" }],
    },
    "chart-u": {
      series: linkSeries("u", "u"), digits: 3, unit: "u (V)",
      range: atLeast(() => -1.15 * L().uMax, () => 1.15 * L().uMax),
      lines: () => [{ y: L().uMax, label: "+u_max" }, { y: -L().uMax, label: "−u_max" }],
      bands: () => [[L().uMax, Infinity], [-Infinity, -L().uMax]],
      satMarks: true,
    },
    "chart-cond": {
      series: [
        { key: "cond", label: "cond(D)", stroke: "#1d2330", width: 1.5 },
        { key: "cond_halt", label: "halt threshold", stroke: LIMIT, width: 2, dash: [8, 4] },
        {
          key: "warn_cond", label: "rising fast", stroke: "#8a5a00", width: 0,
          points: { show: true, size: 9, fill: "#e0a000", stroke: "#8a5a00" }, paths: () => null,
        },
      ],
      digits: 1, unit: "cond(D)", logY: true, legend: true,
      range: (u, min, max) => {
        const halt = L().condHalt ?? 1000;
        const lo = Math.min(Number.isFinite(min) && min > 0 ? min : 100, 50);
        const hi = Math.max(Number.isFinite(max) ? max : 0, halt * 1.6);
        return [lo, hi];
      },
    },
    "chart-err": {
      series: linkSeries("err", "e"), digits: 3, unit: "r − ξ (cm)",
      range: atLeast(() => -0.5, () => 0.5),
    },
    "chart-pose-err": {
      series: poseKeysIn("cm").map((k, j) => ({ key: `pe_${k}`, label: `${k} (cm)`, stroke: POS_COLOURS[j], width: 1.5 })),
      digits: 3, unit: "error (cm)", legend: true, range: atLeast(() => -0.5, () => 0.5),
    },
    "chart-ang-err": {
      series: poseKeysIn("deg").map((k, j) => ({ key: `pe_${k}`, label: `${poseLabel(k)} (deg)`, stroke: ANG_COLOURS[j], width: 1.5 })),
      digits: 3, unit: "error (deg)", legend: true, range: atLeast(() => -0.5, () => 0.5),
    },
    "chart-k": {
      series: linkSeries("k", "k"), digits: 3, unit: "k (V/cm)",
      range: atLeast(() => 0, () => 2 * (L().kStar ?? 1.8)),
    },
    "chart-f": {
      series: linkSeries("f", "f"), digits: 2, unit: "f (kgf)",
      range: atLeast(() => -100, () => 20),
    },
    "chart-loop": {
      series: [
        { key: "period_ms", label: "period (ms)", stroke: "#1f5fa8", width: 1.5 },
        { key: "jitter_ms_p99", label: "jitter p99 (ms)", stroke: "#b35300", width: 1.5 },
      ],
      digits: 3, unit: "ms", legend: true,
      range: atLeast(() => 0, () => 2 * (L().periodMs ?? 10)),
    },
  };
}

function widthOf(node) {
  return Math.max(200, Math.floor(node.clientWidth || 400));
}

function makePlot(node, opts, data, height) {
  const plot = new uPlot({ width: widthOf(node), height, ...opts }, data, node);
  let lastWidth = widthOf(node);
  const ro = new ResizeObserver(() => {
    const w = widthOf(node);
    if (w !== lastWidth) { lastWidth = w; plot.setSize({ width: w, height: plot.height }); }
  });
  ro.observe(node);
  return plot;
}

function xAxis(label) {
  return { label, font: AXIS_FONT, labelFont: LABEL_FONT, labelSize: 22, size: 40, space: 60,
    values: (u, splits) => splits.map((v) => (v == null ? "" : +v.toFixed(1))) };
}

function yAxis(label) {
  return { label, font: AXIS_FONT, labelFont: LABEL_FONT, labelSize: 22, size: 58,
    values: (u, vals) => vals.map((v) => (v == null ? "" : +v.toPrecision(4))) };
}

/** Shade the phases behind the curves and mark the halt instant (canvas pixels). */
function drawPhases(u, states) {
  if (!states || !states.length) return;
  const xs = u.data[0];
  const { ctx } = u;
  const { top, height, left, width } = u.bbox;
  ctx.save();
  ctx.beginPath();
  ctx.rect(left, top, width, height);
  ctx.clip();
  let i = 0;
  while (i < states.length) {
    let j = i;
    while (j + 1 < states.length && states[j + 1] === states[i]) j++;
    const fill = SHADE[states[i]];
    if (fill) {
      const x0 = u.valToPos(xs[i], "x", true);
      const x1 = u.valToPos(xs[Math.min(j + 1, xs.length - 1)], "x", true);
      ctx.fillStyle = fill;
      ctx.fillRect(x0, top, Math.max(1, x1 - x0), height);
    }
    i = j + 1;
  }
  ctx.restore();
}

function drawHaltMarks(u, states) {
  if (!states || states.length < 2) return;
  const xs = u.data[0];
  const { ctx } = u;
  const { top, height } = u.bbox;
  const dpr = devicePixelRatio || 1;
  for (let i = 1; i < states.length; i++) {
    if (states[i] === "halted" && states[i - 1] !== "halted") {
      const x = u.valToPos(xs[i], "x", true);
      ctx.save();
      ctx.strokeStyle = LIMIT;
      ctx.lineWidth = 2 * dpr;
      ctx.beginPath();
      ctx.moveTo(x, top);
      ctx.lineTo(x, top + height);
      ctx.stroke();
      ctx.fillStyle = LIMIT;
      ctx.font = `700 ${13 * dpr}px system-ui, sans-serif`;
      ctx.fillText(`HALT t=${fmtNum(xs[i - 1], 2)} s`, x + 4 * dpr, top + 14 * dpr);
      ctx.restore();
    }
  }
}

function drawLimits(u, spec) {
  const { ctx } = u;
  const { top, height, left, width } = u.bbox;
  const dpr = devicePixelRatio || 1;
  ctx.save();
  ctx.beginPath();
  ctx.rect(left, top, width, height);
  ctx.clip();
  for (const [a, b] of spec.bands ? spec.bands() : []) {
    const y0 = u.valToPos(Math.min(b, u.scales.y.max), "y", true);
    const y1 = u.valToPos(Math.max(a, u.scales.y.min), "y", true);
    ctx.fillStyle = "rgba(224, 160, 0, 0.16)";
    ctx.fillRect(left, Math.min(y0, y1), width, Math.abs(y1 - y0));
  }
  for (const line of spec.lines ? spec.lines() : []) {
    if (!Number.isFinite(line.y)) continue;
    const y = u.valToPos(line.y, "y", true);
    ctx.strokeStyle = LIMIT;
    ctx.lineWidth = 1.5 * dpr;
    ctx.setLineDash([6 * dpr, 4 * dpr]);
    ctx.beginPath();
    ctx.moveTo(left, y);
    ctx.lineTo(left + width, y);
    ctx.stroke();
  }
  ctx.restore();
}

function drawSatMarks(u, marks) {
  if (!marks) return;
  const xs = u.data[0];
  const { ctx } = u;
  const { top } = u.bbox;
  const dpr = devicePixelRatio || 1;
  ctx.save();
  for (let i = 0; i < marks.length; i++) {
    if (!marks[i]) continue;
    const x = u.valToPos(xs[i], "x", true);
    ctx.fillStyle = "#a86a00";
    ctx.fillRect(x - 1 * dpr, top, 2 * dpr, 8 * dpr);
  }
  ctx.restore();
}

export class LiveCharts {
  /** buffer: a RollingBuffer; windowS: the x range shown, s; limits(): {stroke, uMax, condHalt, kStar, periodMs}. */
  constructor(buffer, windowS, limits) {
    this.buffer = buffer;
    this.windowS = windowS;
    this.plots = {};
    this.specs = liveSpecs(limits);
    this.drawnVersion = -1;
    this.redraws = 0;
    this.latestX = 0;
    this.states = [];
    this.sat = [];
    this.height = 180;
    this.drawMs = new Array(100).fill(null);   // the last redraws' durations, ms (ring)
    this.drawn = {};            // per chart: the buffer version it shows
    this.visible = {};          // per chart: on screen (a chart scrolled away is not redrawn)
    const seen = new IntersectionObserver((entries) => {
      for (const e of entries) this.visible[e.target.id] = e.isIntersecting;
    });
    for (const [id, spec] of Object.entries(this.specs)) {
      const node = document.getElementById(id);
      const opts = {
        // The six links share one colour key above the charts; other charts keep their legend.
        legend: { show: false },   // the colour keys are in the titles and above the charts
        cursor: { drag: { x: false, y: false } },
        scales: {
          x: { time: false, range: () => [this.latestX - this.windowS, this.latestX + 0.2] },
          y: spec.logY ? { distr: 3, log: 10, range: spec.range } : { range: spec.range },
        },
        axes: [xAxis("t (s)"), yAxis(spec.unit)],
        series: [{ label: "t (s)" }, ...spec.series.map((s) => ({ value: fmt(spec.digits), ...s }))],
        hooks: {
          drawClear: [(u) => { drawPhases(u, this.states); drawLimits(u, spec); }],
          draw: [(u) => { drawHaltMarks(u, this.states); if (spec.satMarks) drawSatMarks(u, this.sat); }],
        },
      };
      this.plots[id] = makePlot(node, opts, this._data(spec), this.height);
      this.visible[id] = true;
      seen.observe(node);
    }
  }

  _data(spec) {
    const b = this.buffer;
    return [b.x, ...spec.series.map((s) => b.cols[s.key])];
  }

  /** Plot height (px) for every live chart: the layout fits it to the window. */
  setHeight(h) {
    if (h === this.height) return;
    this.height = h;
    for (const plot of Object.values(this.plots)) plot.setSize({ width: plot.width, height: h });
  }

  /**
   * Redraw the charts on screen that do not show the buffer's latest frames (or all, with force);
   * a chart scrolled out of view is redrawn when it comes back. Cheap when nothing changed.
   */
  redraw(force = false) {
    const b = this.buffer;
    const stale = Object.keys(this.specs).filter((id) => force || (this.visible[id] && this.drawn[id] !== b.version));
    if (!stale.length) return false;
    this.drawnVersion = b.version;
    this.latestX = b.latestX;
    this.states = b.states.slice();
    this.sat = b.cols.warn_sat.slice();
    const t0 = performance.now();
    for (const id of stale) {
      // uPlot keeps the arrays by reference; hand it copies of the window so the buffer may grow.
      const data = this._data(this.specs[id]).map((a) => a.slice());
      this.plots[id].setData(data);
      this.drawn[id] = b.version;
    }
    this.redraws++;
    // uPlot draws in a microtask after setData: one queued now runs after the drawing.
    const slot = this.redraws % this.drawMs.length;
    queueMicrotask(() => { this.drawMs[slot] = performance.now() - t0; });
    return true;
  }

  /** Points currently held by the xi chart (for tests and the frame counter). */
  points() {
    const d = this.plots["chart-xi"].data;
    return d && d[0] ? d[0].length : 0;
  }
}

const REPORT_HEIGHT = 170;    // px, of a safety report chart
const VIOLATION_SHADE = "rgba(179, 38, 30, 0.22)";

/** Which report chart shades a violation of each kind. */
const VIOLATION_CHART = { cond: "cond", length: "length", load_margin: "margin", speed: "speed", valve: "speed" };

/** One value per link from each sample's array `key` (null where missing), optionally mapped. */
function perLink(samples, key, map = (v) => v) {
  return [0, 1, 2, 3, 4, 5].map((i) => samples.map((s) => {
    const v = Array.isArray(s[key]) ? s[key][i] : null;
    return Number.isFinite(v) ? map(v, s, i) : null;
  }));
}

/** The speed asked as a share of the speed available, %, at one sample and link (null: none available). */
function speedUse(v, s, i) {
  const cap = Array.isArray(s.speed_limits) ? s.speed_limits[i] : null;
  return Number.isFinite(cap) && cap > 0 ? (100 * v) / cap : null;
}

/** Shade the [t_start, t_end] of each violation (at least 3 px wide) behind the curves. */
function drawViolations(u, spans) {
  if (!spans.length) return;
  const { ctx } = u;
  const { top, height, left, width } = u.bbox;
  const dpr = devicePixelRatio || 1;
  ctx.save();
  ctx.beginPath();
  ctx.rect(left, top, width, height);
  ctx.clip();
  ctx.fillStyle = VIOLATION_SHADE;
  for (const [a, b] of spans) {
    const x0 = u.valToPos(a, "x", true);
    const x1 = u.valToPos(b, "x", true);
    const w = Math.max(3 * dpr, x1 - x0);
    ctx.fillRect(Math.min(x0, (x0 + x1 - w) / 2), top, w, height);
  }
  ctx.restore();
}

/** The safety report's charts along the trajectory's time, each with its limits (dashed) and the
 *  violations of its kind shaded: cond(D) with the halt threshold, the link lengths against the
 *  stroke, the smaller load margin per link against 0 kgf, and the speed asked as a share of the
 *  speed the valve delivers (100 %: the speed rule's limit, speed_margin included). */
export class SafetyCharts {
  /** nodes: {cond, length, margin, speed}, the charts' elements. */
  constructor(nodes) {
    this.nodes = nodes;
    this.plots = {};
    this.spans = { cond: [], length: [], margin: [], speed: [] };
  }

  /** The cond(D) chart (its points are the samples drawn). */
  get cond() { return this.plots.cond ?? null; }

  show(report, limits) {
    const samples = Array.isArray(report.samples) ? report.samples : [];
    const t = samples.map((s) => s.t);
    for (const k of Object.keys(this.spans)) this.spans[k] = [];
    for (const v of Array.isArray(report.violations) ? report.violations : []) {
      const chart = VIOLATION_CHART[v.kind];
      const a = Number.isFinite(v.t_start) ? v.t_start : v.t;
      const b = Number.isFinite(v.t_end) ? v.t_end : v.t;
      if (chart && Number.isFinite(a) && Number.isFinite(b)) this.spans[chart].push([a, b]);
    }
    const flat = (value) => samples.map(() => value);
    const lo = limits && Number.isFinite(limits.min) ? limits.min : null;
    const hi = limits && Number.isFinite(limits.max) ? limits.max : null;
    const links = (prefix, digits) => LINK_COLOURS.map((c, i) => ({ label: `${prefix}${i + 1}`, stroke: c, width: 1.5, value: fmt(digits) }));
    const dashed = (label, digits) => ({ label, stroke: LIMIT, width: 1.5, dash: [6, 4], value: fmt(digits) });
    const charts = {
      cond: {
        data: [t, samples.map((s) => (Number.isFinite(s.cond) ? s.cond : null)), flat(report.cond_halt)],
        axis: "cond(D)", log: true,
        series: [{ label: "cond(D)", stroke: "#1d2330", width: 1.5, value: fmt(1) }, { ...dashed("halt threshold", 0), width: 2, dash: [8, 4] }],
      },
      length: {
        data: [t, ...perLink(samples, "lengths"), flat(lo), flat(hi)],
        axis: "l (cm)", series: [...links("l", 2), dashed("min", 2), dashed("max", 2)],
      },
      margin: {
        data: [t, ...perLink(samples, "margins"), flat(0)],
        axis: "margin (kgf)", series: [...links("m", 1), dashed("0 kgf", 0)],
      },
      speed: {
        data: [t, ...perLink(samples, "speeds", speedUse), flat(100)],
        axis: "use (%)", series: [...links("v", 1), dashed("100 %", 0)],
      },
    };
    for (const [key, c] of Object.entries(charts)) {
      if (this.plots[key]) { this.plots[key].setData(c.data); continue; }
      this.plots[key] = makePlot(this.nodes[key], {
        scales: { x: { time: false }, y: c.log ? { distr: 3, log: 10 } : {} },
        axes: [xAxis("t (s)"), yAxis(c.axis)],
        series: [{ label: "t (s)", value: fmt(3) }, ...c.series],
        legend: { live: false },
        hooks: { drawClear: [(u) => drawViolations(u, this.spans[key])] },
      }, c.data, REPORT_HEIGHT);
    }
  }

  /** The shaded intervals of each chart, s (for tests). */
  shaded() {
    return Object.fromEntries(Object.entries(this.spans).map(([k, v]) => [k, v.map((s) => s.slice())]));
  }
}

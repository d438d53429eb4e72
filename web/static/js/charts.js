// uPlot charts: the live telemetry charts (rolling window) and the safety report's charts.
/* global uPlot */

export const LINK_COLOURS = ["#1f77b4", "#ff7f0e", "#2ca02c", "#d62728", "#9467bd", "#8c564b"];
const POSE_COLOURS = ["#1f77b4", "#ff7f0e", "#2ca02c", "#9467bd", "#8c564b", "#e377c2"];
const POSE_LABELS = ["x (cm)", "y (cm)", "z (cm)", "α (deg)", "β (deg)", "γ (deg)"];
const POSE_KEYS = ["x", "y", "z", "alpha", "beta", "gamma"];

function linkSeries(prefix, label, extra = {}) {
  return [1, 2, 3, 4, 5, 6].map((i) => ({
    key: `${prefix}${i}`, label: `${label}${i}`, stroke: LINK_COLOURS[i - 1], width: 1.5, ...extra,
  }));
}

/** Local wall-clock time hh:mm:ss of t (s since the epoch), one line under the live charts. */
function clockTime(t) {
  return t == null ? "" : new Date(t * 1000).toTimeString().slice(0, 8);
}

function fmt(decimals) {
  return (u, v) => (v == null ? "—" : v.toFixed(decimals));
}

/** Specs of the live charts: element id -> {series: [{key, label, stroke, ...}], y scale options}. */
function liveSpecs() {
  return {
    "chart-xi": {
      series: [...linkSeries("xi", "ξ"), ...linkSeries("r", "r", { dash: [5, 4], width: 1 })],
      digits: 3,
    },
    "chart-err": { series: linkSeries("err", "e"), digits: 3 },
    "chart-pose-err": {
      series: POSE_KEYS.map((k, j) => ({ key: `pe_${k}`, label: POSE_LABELS[j], stroke: POSE_COLOURS[j], width: 1.5 })),
      digits: 3,
      legend: true,
    },
    "chart-k": { series: linkSeries("k", "k"), digits: 3 },
    "chart-f": { series: linkSeries("f", "f"), digits: 2 },
    "chart-u": { series: linkSeries("u", "u"), digits: 3 },
    "chart-cond": {
      series: [
        { key: "cond", label: "cond(D)", stroke: "#333", width: 1.5 },
        { key: "cond_halt", label: "halt threshold", stroke: "#d0021b", width: 2, dash: [8, 4] },
        {
          key: "warn", label: "warning", stroke: "#e69500", width: 0,
          points: { show: true, size: 8, fill: "#e69500", stroke: "#e69500" }, paths: () => null,
        },
      ],
      digits: 1,
      logY: true,
      legend: true,
    },
    "chart-loop": {
      series: [
        { key: "period_ms", label: "period (ms)", stroke: "#1f77b4", width: 1.5 },
        { key: "jitter_ms_p99", label: "jitter p99 (ms)", stroke: "#d62728", width: 1.5 },
      ],
      digits: 3,
      legend: true,
    },
  };
}

const LIVE_HEIGHT = 170;      // px, plotting area and axes of a live chart
const REPORT_HEIGHT = 150;    // px, of a safety report chart

function widthOf(el) {
  return Math.max(200, Math.floor(el.clientWidth || 400));
}

function makePlot(el, opts, data, height) {
  const plot = new uPlot({ width: widthOf(el), height, ...opts }, data, el);
  let lastWidth = widthOf(el);
  const ro = new ResizeObserver(() => {
    const w = widthOf(el);
    if (w !== lastWidth) { lastWidth = w; plot.setSize({ width: w, height }); }
  });
  ro.observe(el);
  return plot;
}

export class LiveCharts {
  /** buffer: a RollingBuffer; windowS: the x range shown, s. */
  constructor(buffer, windowS) {
    this.buffer = buffer;
    this.windowS = windowS;
    this.plots = {};
    this.specs = liveSpecs();
    this.drawnVersion = -1;
    this.redraws = 0;
    this.latestX = Date.now() / 1000;
    for (const [id, spec] of Object.entries(this.specs)) {
      const el = document.getElementById(id);
      const opts = {
        // The six links share one colour key above the charts; other charts keep their legend.
        legend: { show: !!spec.legend, live: false },
        cursor: { drag: { x: false, y: false } },
        scales: {
          x: { time: true, range: () => [this.latestX - this.windowS, this.latestX] },
          y: spec.logY ? { distr: 3, log: 10 } : { auto: true },
        },
        axes: [
          { space: 70, values: (u, splits) => splits.map(clockTime) },
          { size: 56, values: (u, vals) => vals.map((v) => (v == null ? "" : +v.toPrecision(4))) },
        ],
        series: [{ label: "time" }, ...spec.series.map((s) => ({ value: fmt(spec.digits), ...s }))],
      };
      this.plots[id] = makePlot(el, opts, this._data(spec), LIVE_HEIGHT);
    }
  }

  _data(spec) {
    const b = this.buffer;
    return [b.x, ...spec.series.map((s) => b.cols[s.key])];
  }

  /** Redraw when new frames arrived since the last draw; cheap otherwise. */
  redraw() {
    const b = this.buffer;
    if (b.version === this.drawnVersion) return false;
    this.drawnVersion = b.version;
    if (b.x.length) this.latestX = b.x[b.x.length - 1];
    for (const [id, spec] of Object.entries(this.specs)) {
      // uPlot keeps the arrays by reference; hand it copies of the window so the buffer may grow.
      const data = this._data(spec).map((a) => a.slice());
      this.plots[id].setData(data);
    }
    this.redraws++;
    return true;
  }

  /** Points currently held by the xi chart (for tests and the frame counter). */
  points() {
    const d = this.plots["chart-xi"].data;
    return d && d[0] ? d[0].length : 0;
  }
}

/** The safety report charts: cond(D) over trajectory time with the threshold, link lengths with limits. */
export class SafetyCharts {
  constructor(condEl, lengthEl) {
    this.condEl = condEl;
    this.lengthEl = lengthEl;
    this.cond = null;
    this.length = null;
  }

  show(report, limits) {
    const samples = Array.isArray(report.samples) ? report.samples : [];
    const t = samples.map((s) => s.t);
    const cond = samples.map((s) => (Number.isFinite(s.cond) ? s.cond : null));
    const halt = samples.map(() => report.cond_halt);
    const condData = [t, cond, halt];
    if (!this.cond) {
      this.cond = makePlot(this.condEl, {
        scales: { x: { time: false }, y: { distr: 3, log: 10 } },
        axes: [{ label: "t (s)" }, { size: 56 }],
        series: [
          { label: "t (s)", value: fmt(3) },
          { label: "cond(D)", stroke: "#333", width: 1.5, value: fmt(1) },
          { label: "halt threshold", stroke: "#d0021b", width: 2, dash: [8, 4], value: fmt(0) },
        ],
        legend: { live: false },
      }, condData, REPORT_HEIGHT);
    } else {
      this.cond.setData(condData);
    }

    const lengthData = [t];
    for (let i = 0; i < 6; i++) {
      lengthData.push(samples.map((s) => (Array.isArray(s.lengths) && Number.isFinite(s.lengths[i]) ? s.lengths[i] : null)));
    }
    const lo = limits && Number.isFinite(limits.min) ? limits.min : null;
    const hi = limits && Number.isFinite(limits.max) ? limits.max : null;
    lengthData.push(samples.map(() => lo), samples.map(() => hi));
    if (!this.length) {
      this.length = makePlot(this.lengthEl, {
        scales: { x: { time: false } },
        axes: [{ label: "t (s)" }, { size: 56 }],
        series: [
          { label: "t (s)", value: fmt(3) },
          ...LINK_COLOURS.map((c, i) => ({ label: `l${i + 1}`, stroke: c, width: 1.5, value: fmt(2) })),
          { label: "min", stroke: "#d0021b", width: 1.5, dash: [6, 4], value: fmt(2) },
          { label: "max", stroke: "#d0021b", width: 1.5, dash: [6, 4], value: fmt(2) },
        ],
        legend: { live: false },
      }, lengthData, REPORT_HEIGHT);
    } else {
      this.length.setData(lengthData);
    }
  }
}

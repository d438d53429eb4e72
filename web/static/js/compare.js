// The comparison of runs: two to six runs ticked in the history → one panel with their records side
// by side and four overlays against trajectory time (GET /api/runs/compare): the link spread, one
// link's error r − ξ, its static force and its valve command as sent. One colour per run. The
// address "#compare=a,b" opens the same comparison on its own (to keep, or open beside the console).
/* global uPlot */

import { request } from "./api.js";
import { $, el, fmtDateTime, fmtNum, MISSING, showMsg } from "./format.js";
import { controllerText, feedforwardText, payloadDetail, payloadText } from "./history.js";

export const MAX_COMPARE = 6;
/** One colour per compared run (not the links' colours: here a colour is a run). */
export const RUN_COLOURS = ["#1f5fa8", "#c2410c", "#2e7d32", "#7b2d8b", "#00798a", "#5d4037"];
const POINTS = 500;
const AXIS_FONT = "14px system-ui, sans-serif";
const LABEL_FONT = "600 14px system-ui, sans-serif";

/** The rows of the metadata table: [label, run → text]. */
export const META_ROWS = [
  ["trajectory", (r) => r.trajectory_name ?? r.trajectory_id ?? MISSING],
  ["status", (r) => `${r.status ?? MISSING}${r.halt_reason ? ` — ${r.halt_reason}` : ""}`],
  ["started", (r) => fmtDateTime(r.created)],
  ["controller", (r) => controllerText(r)],
  ["feedforward", (r) => feedforwardText(r)],
  ["payload", (r) => payloadText(r)],
  ["payload masses", (r) => payloadDetail(r)],
  ["cond(D) halt threshold", (r) => fmtNum(r.thresholds?.cond_halt, 0)],
  ["calibration", (r) => (r.calibration_id ?? "none")],
  ["spread max (cm)", (r) => fmtNum(r.metrics?.spread_max_cm, 4)],
  ["max link error (cm)", (r) => fmtNum(r.metrics?.max_link_error_cm, 3)],
  ["cond(D) max", (r) => fmtNum(r.metrics?.cond_max, 1)],
  ["trajectory sha256", (r) => (r.trajectory_sha256 ? r.trajectory_sha256.slice(0, 12) : MISSING)],
  ["configuration sha256", (r) => (r.config_sha256 ? r.config_sha256.slice(0, 12) : MISSING)],
  ["software", (r) => r.software_version ?? MISSING],
];

/** Several runs' samples on one x axis: the sorted union of their times, each run's values at its
 *  own times and null elsewhere (uPlot joins across the gaps). A sample without a finite time is
 *  left out (it has no place on the axis). pick(series) → values. */
export function alignSeries(runs, pick) {
  const finite = (t) => typeof t === "number" && Number.isFinite(t);
  const xs = [...new Set(runs.flatMap((r) => r.series.t_s.filter(finite)))].sort((a, b) => a - b);
  const at = new Map(xs.map((t, i) => [t, i]));
  const columns = runs.map((r) => {
    const ys = new Array(xs.length).fill(null);
    const values = pick(r.series) ?? [];
    r.series.t_s.forEach((t, k) => {
      const v = values[k];
      if (finite(t)) ys[at.get(t)] = finite(v) ? v : null;
    });
    return ys;
  });
  return [xs, ...columns];
}

function plotOptions(title, unit, runs, width) {
  return {
    title, width, height: 220,
    scales: { x: { time: false } },
    axes: [
      { label: "trajectory time (s)", font: AXIS_FONT, labelFont: LABEL_FONT, labelSize: 22, size: 40 },
      { label: unit, font: AXIS_FONT, labelFont: LABEL_FONT, labelSize: 22, size: 62,
        values: (u, vals) => vals.map((v) => (v == null ? "" : +v.toPrecision(4))) },
    ],
    series: [{ label: "t (s)", value: (u, v) => (v == null ? MISSING : v.toFixed(2)) },
      ...runs.map((r, i) => ({ label: `run ${r.run.id}`, stroke: RUN_COLOURS[i % RUN_COLOURS.length], width: 1.5,
        spanGaps: true, value: (u, v) => (v == null ? MISSING : v.toFixed(4)) }))],
  };
}

/** What the charts cannot show: the runs without a sample of their running phase (halted or
 *  interrupted before it), in words; "" when every run has some. */
export function missingNote(runs) {
  const none = runs.filter((r) => !r.series.t_s.length).map((r) => `run ${r.run.id} (${r.run.status ?? MISSING})`);
  if (!none.length) return "";
  return `Nothing to draw for ${none.join(", ")}: ${none.length === 1 ? "it" : "they"} never reached the running phase; `
    + "only the records are compared.";
}

/** The runs a page address asks to compare: "#compare=a,b" → ["a", "b"]; null for any other
 *  address (the server judges the ids themselves). */
export function idsInAddress(hash) {
  const m = /^#compare=(.+)$/.exec(hash ?? "");
  if (!m) return null;
  let text;
  try { text = decodeURIComponent(m[1]); } catch { return null; }
  return text.split(",").map((id) => id.trim()).filter(Boolean);
}

/** The address of a comparison's page: this console's page with "#compare=a,b". */
export function comparisonAddress(ids) {
  return `${location.origin}${location.pathname}#compare=${ids.map(encodeURIComponent).join(",")}`;
}

export class CompareView {
  constructor() {
    this.plots = [];
    this.data = null;
  }

  wire(ticked) {
    this.ticked = ticked;
    $("runs-compare").addEventListener("click", () => this.open([...ticked]));
    $("compare-close").addEventListener("click", () => this.close());
    $("compare-link").addEventListener("change", () => { if (this.data) this.draw(this.data); });
    const ids = idsInAddress(location.hash);
    if (ids) this.open(ids);
  }

  /** The compare button follows the ticks: enabled for 2 to 6 runs. */
  updateButton() {
    const n = this.ticked.size;
    const btn = $("runs-compare");
    btn.disabled = n < 2 || n > MAX_COMPARE;
    btn.textContent = n ? `compare ticked (${n})` : "compare ticked";
    btn.title = n > MAX_COMPARE ? `at most ${MAX_COMPARE} runs at once: untick ${n - MAX_COMPARE}` : "tick two to six runs, then compare them on one page";
  }

  async open(ids) {
    const panel = $("compare");
    panel.hidden = false;
    showMsg("compare-msg", `Loading ${ids.length} runs…`, true);
    try {
      const res = await request("GET", `/api/runs/compare?ids=${ids.map(encodeURIComponent).join(",")}&points=${POINTS}`, { timeoutMs: 20000 });
      this.data = res.runs;
      $("compare-address").href = comparisonAddress(ids);
      this.draw(res.runs);
      const note = missingNote(res.runs);
      if (note) showMsg("compare-msg", note, false);
      else $("compare-msg").textContent = "";
      panel.scrollIntoView({ block: "start" });
    } catch (exc) {
      showMsg("compare-msg", `Comparison refused (${exc.status || "no answer"}): ${exc.message}`, false);
    }
  }

  close() {
    $("compare").hidden = true;
    if (idsInAddress(location.hash)) history.replaceState(null, "", `${location.pathname}${location.search}`);
    for (const p of this.plots) p.destroy();
    this.plots = [];
    this.data = null;
  }

  draw(runs) {
    $("compare-title").textContent = `— ${runs.length} runs against trajectory time`;
    this.drawMeta(runs);
    for (const p of this.plots) p.destroy();
    this.plots = [];
    const link = Number($("compare-link").value) - 1;
    const charts = [
      ["compare-spread", "link spread (max ξ − min ξ)", "spread (cm)", (s) => s.spread_cm],
      ["compare-error", `link ${link + 1} error r − ξ`, `e${link + 1} (cm)`, (s) => s.error_cm[link]],
      ["compare-force", `link ${link + 1} static force`, `f${link + 1} (kgf)`, (s) => s.f_kgf[link]],
      ["compare-valve", `link ${link + 1} valve command (as sent)`, `u${link + 1} (V)`, (s) => s.u_V[link]],
    ];
    for (const [id, title, unit, pick] of charts) {
      const node = $(id);
      node.replaceChildren();
      const width = Math.max(300, Math.floor(node.clientWidth || 440));
      const data = alignSeries(runs, pick);
      const plot = new uPlot(plotOptions(title, unit, runs, width), data, node);
      node.dataset.series = String(runs.length);
      node.dataset.points = String(plot.data[0].length);
      // How many samples of each run the chart holds (a run whose series is empty draws nothing).
      node.dataset.drawn = data.slice(1).map((ys) => ys.filter((v) => v != null).length).join(",");
      this.plots.push(plot);
    }
  }

  drawMeta(runs) {
    const table = $("compare-meta");
    table.querySelector("thead").replaceChildren(el("tr", {}, el("th", { class: "left", text: "" }),
      ...runs.map((r, i) => el("th", { class: "left", "data-run": String(r.run.id) },
        el("span", { style: `color:${RUN_COLOURS[i % RUN_COLOURS.length]}`, text: "■ " }), `run ${r.run.id}`))));
    table.querySelector("tbody").replaceChildren(...META_ROWS.map(([label, text]) => el("tr", { "data-field": label },
      el("th", { class: "left", text: label }),
      ...runs.map((r) => el("td", { class: "left", text: String(text(r.run)) })))));
  }
}

// The calibration panel (docs/API.md "Calibrations"): start the standard excitation (its safety
// summary, or the check's violations when it is refused), follow its status, then per link the
// measured and predicted link speed of the held-out data, the parameter table with the 95 %
// intervals (undetermined values marked) and the fit % per link; activate / deactivate.

/* global uPlot */
import { getToken, request } from "./api.js";
import { el, fmtDateTime } from "./format.js";

const POLL_MS = 1000;
const ACTIVE = ["exciting", "identifying"];
/** The rows of the parameter table: document name → label (unit). */
const LINK_ROWS = [
  ["c_w_push", "c⁺ push valve constant (cm⁴ s⁻¹ V⁻¹ kgf^-½)", 2],
  ["c_w_pull", "c⁻ pull valve constant (cm⁴ s⁻¹ V⁻¹ kgf^-½)", 2],
  ["coulomb_friction_kgf", "F_c Coulomb friction (kgf)", 1],
  ["viscous_friction_kgf_s_cm", "b viscous friction (kgf per cm/s)", 2],
  ["deadband_v", "d deadband (V)", 3],
  ["null_offset_v", "u0 null offset (V)", 3],
];
const SHARED_ROWS = [["p_s_kgf_cm2", "p_s supply pressure (kgf/cm²)", 2], ["valve_lag_s", "T_v spool lag (s)", 4]];

function estimateText(est, digits) {
  if (!est) return "—";
  const [lo, hi] = est.ci95 ?? [];
  const range = Number.isFinite(lo) && Number.isFinite(hi) ? ` [${lo.toFixed(digits)}, ${hi.toFixed(digits)}]` : " [unbounded]";
  return `${est.value.toFixed(digits)}${range}${est.determined === false ? " undetermined" : ""}`;
}

function estimateCell(est, digits) {
  return el("td", { class: est?.determined === false ? "undetermined" : "", text: estimateText(est, digits),
    title: est?.determined === false ? "the data does not determine this value: reported, never used" : "" });
}

/** Start a calibration; its answer, or {error, items} with the refusal's error items (the check's violations). */
async function post(body) {
  const headers = { "Content-Type": "application/json" };
  const token = getToken();
  if (token) headers.Authorization = `Bearer ${token}`;
  let resp;
  try {
    resp = await fetch("/api/calibrations", { method: "POST", headers, body: JSON.stringify(body), cache: "no-store" });
  } catch (exc) {
    return { status: 0, error: `server unreachable: ${exc.message || exc}`, items: [] };
  }
  let data = null;
  try { data = await resp.json(); } catch { /* not JSON */ }
  if (resp.ok) return data;
  const message = data?.message ?? (typeof data?.detail === "string" ? data.detail : `${resp.status} ${resp.statusText}`);
  return { status: resp.status, error: message, items: Array.isArray(data?.errors) ? data.errors : [] };
}

export class CalibrationPanel {
  /** root: the calibration section; onAuthError(exc): a 401 seen here. */
  constructor(root, { onAuthError } = {}) {
    this.root = root;
    this.onAuthError = onAuthError ?? (() => {});
    this.msg = root.querySelector("[data-testid=cal-msg]");
    this.report = root.querySelector("[data-testid=cal-report]");
    this.status = root.querySelector("[data-testid=cal-status]");
    this.table = root.querySelector("[data-testid=cal-params] tbody");
    this.plots = root.querySelector("[data-testid=cal-plots]");
    this.spreads = root.querySelector("[data-testid=cal-spreads]");
    this.list = root.querySelector("[data-testid=cal-list]");
    this.current = null;       // the record shown
    this.pollTimer = null;
    this.charts = [];
    root.querySelector("[data-testid=cal-start]").addEventListener("click", () => this.start());
    root.querySelector("[data-testid=cal-activate]").addEventListener("click", () => this.activate());
    root.querySelector("[data-testid=cal-deactivate]").addEventListener("click", () => this.deactivate());
    this.list.addEventListener("change", () => this.show(this.list.value));
  }

  showMsg(text, ok) {
    this.msg.textContent = text;
    this.msg.className = `msg ${ok ? "ok" : "bad"}`;
  }

  async start() {
    const res = await post({ excitation: "standard" });
    this.report.replaceChildren();
    if (res.error) {
      if (res.status === 401) this.onAuthError({ status: 401 });
      this.showMsg(`Excitation refused (${res.status || "no answer"}): ${res.error}`, false);
      for (const it of res.items) {
        const where = [it.kind, it.link != null ? `link ${it.link}` : null, it.t != null ? `t = ${it.t} s` : null];
        this.report.append(el("li", { text: `${where.filter(Boolean).join(", ")}: ${it.message}` }));
      }
      return;
    }
    this.showMsg(`Calibration ${res.id} ${res.status}: the platform runs the standard excitation (HALT stops it).`, true);
    await this.refresh(res.id);
  }

  async action(method, path, done) {
    try {
      await request(method, path, { auth: true });
      this.showMsg(done, true);
    } catch (exc) {
      this.onAuthError(exc);
      this.showMsg(`${method} ${path} refused (${exc.status || "no answer"}): ${exc.message}`, false);
    }
  }

  activate() {
    if (this.current?.status === "done") {
      return this.action("POST", `/api/calibrations/${this.current.id}/activate`, `Calibration ${this.current.id} active.`);
    }
    this.showMsg("Only a finished calibration (done) can be activated.", false);
    return null;
  }

  deactivate() { return this.action("DELETE", "/api/calibrations/active", "Nominal values (Table 1) in use again."); }

  /** The list of calibrations; `select`: show this one (default: the newest). */
  async refresh(select) {
    let records = [];
    try { records = await request("GET", "/api/calibrations", { auth: true, timeoutMs: 5000 }); } catch { return; }
    const chosen = select ?? this.list.value ?? records[0]?.id;
    this.list.replaceChildren(...records.map((r) => el("option", { value: r.id,
      text: `${r.id} · ${r.status} · ${fmtDateTime(r.created)}` })));
    if (records.some((r) => r.id === chosen)) this.list.value = chosen;
    else if (records.length) this.list.value = records[0].id;
    if (this.list.value) await this.show(this.list.value);
  }

  async show(id) {
    clearTimeout(this.pollTimer);
    let record;
    try { record = await request("GET", `/api/calibrations/${id}`, { auth: true, timeoutMs: 5000 }); } catch { return; }
    const same = this.current?.id === record.id && this.current?.status === record.status;
    this.current = record;
    if (same && !ACTIVE.includes(record.status)) return;     // a finished record does not change: keep its plots
    const ex = record.excitation;
    const safety = ex ? ` · excitation at scale ${ex.scale}, ${ex.duration_s} s, cond(D) max ${ex.cond_max?.toFixed?.(0) ?? "—"}, `
      + `${ex.violation_count} violation(s)` : "";
    this.status.textContent = `${record.id}: ${record.status}${record.reason ? ` — ${record.reason}` : ""}${safety}`;
    this.status.dataset.status = record.status;
    this.renderTable(record);
    this.renderSpreads(record);
    this.renderPlots(record);
    if (ACTIVE.includes(record.status)) this.pollTimer = setTimeout(() => this.show(id), POLL_MS);
  }

  renderTable(record) {
    const p = record.parameters;
    if (!p) { this.table.replaceChildren(); return; }
    const rows = LINK_ROWS.map(([name, label, digits]) => el("tr", { "data-param": name },
      el("th", { class: "left", text: label }), ...p.links.map((link) => estimateCell(link[name], digits))));
    for (const [name, label, digits] of SHARED_ROWS) {
      const cell = estimateCell(p[name], digits);
      cell.colSpan = 6;
      rows.push(el("tr", { "data-param": name }, el("th", { class: "left", text: label }), cell));
    }
    const fit = record.fit?.fit_pct ?? [];
    rows.push(el("tr", { "data-param": "fit_pct", title: record.fit?.validation ?? "" },
      el("th", { class: "left", text: "validation fit (%)" }),
      ...fit.map((v) => el("td", { class: v >= 85 ? "" : "undetermined", text: v.toFixed(1) }))));
    this.table.replaceChildren(...rows);
  }

  /** Experiment 1's spread before (constant gain, nominal computed-force gain) and after (the
   *  calibrated gain), on the calibrated simulator. */
  renderSpreads(record) {
    const sp = record.spreads;
    if (!sp) { this.spreads.replaceChildren(); return; }
    if (sp.error) { this.spreads.replaceChildren(el("span", { class: "undetermined", text: sp.error })); return; }
    const cell = (name) => {
      const v = sp[`${name}_cm`];
      return el("td", { "data-run": name, text: Number.isFinite(v) ? v.toFixed(3) : `halted: ${sp[`${name}_halted`] ?? "—"}` });
    };
    this.spreads.replaceChildren(el("table", { class: "grid values" },
      el("thead", {}, el("tr", {}, el("th", { class: "left", text: `Experiment 1 spread (cm), ${sp.plant}` }),
        el("th", { text: "constant gain k*" }), el("th", { text: "computed-force, nominal" }),
        el("th", { text: "computed-force, calibrated" }))),
      el("tbody", {}, el("tr", {}, el("th", { class: "left", text: "max over t of (max ξ − min ξ)" }),
        cell("constant"), cell("nominal"), cell("calibrated")))));
  }

  renderPlots(record) {
    for (const chart of this.charts) chart.destroy();
    this.charts = [];
    this.plots.replaceChildren();
    const s = record.series;
    if (!s || !s.t?.length || typeof uPlot === "undefined") return;
    for (let i = 0; i < 6; i += 1) {
      const box = el("div", { class: "cal-plot", "data-link": String(i + 1) });
      this.plots.append(box);
      const data = [s.t, s.measured.map((row) => row[i]), s.predicted.map((row) => row[i])];
      const fit = record.fit?.fit_pct?.[i];
      this.charts.push(new uPlot({
        title: `link ${i + 1}: link speed (cm/s), fit ${Number.isFinite(fit) ? fit.toFixed(1) : "—"} %`,
        width: 400, height: 170, scales: { x: { time: false } },
        series: [{ label: "t (s)" }, { label: "measured", stroke: "#1f6fb2" }, { label: "predicted", stroke: "#d9822b" }],
        axes: [{ label: "t (s)" }, { label: "cm/s" }],
      }, data, box));
    }
  }
}

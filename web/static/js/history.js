// The run history: one row per run with a box to tick it for the comparison, the trajectory's name,
// the controller with its parameter, feedforward and calibration, the payload it ran with, the metrics of the
// running phase ("—" when the run never reached it), the log (csv, its metadata, MCAP), and a
// re-run button that loads the run's trajectory and controller into the run strip (the operator
// then presses Run).

import { el, fmtDateTime, fmtNum, MISSING } from "./format.js";
import { poseKeysIn, poseLabel } from "./vocabulary.js";

/** The metrics an operator compares between runs, as short labelled items (units in the label). */
function metricItems(m) {
  if (!m || typeof m !== "object") return [];
  // A run halted before its running phase has no tracking metrics: its zeros mean "not measured".
  if (m.cycles_running === 0) return ["not measured: the run ended before its running phase"];
  const items = [];
  const add = (label, value) => { if (value != null && value !== MISSING) items.push(`${label} ${value}`); };
  add("spread (cm)", fmtNum(m.spread_max_cm, 4));
  add("max link error (cm)", fmtNum(m.max_link_error_cm, 3));
  const e = m.max_abs_error;
  if (e && typeof e === "object") {
    const cm = poseKeysIn("cm"), deg = poseKeysIn("deg");
    add(`max |e| ${cm.join(", ")} (cm)`, cm.map((k) => fmtNum(e[k], 3)).join(", "));
    add(`${deg.map(poseLabel).join(", ")} (deg)`, deg.map((k) => fmtNum(e[k], 3)).join(", "));
  }
  add("cond max", fmtNum(m.cond_max, 1));
  if (Number.isFinite(m.cycles_running)) add("running cycles", String(m.cycles_running));
  if (Number.isFinite(m.saturated_cycles)) add("saturated cycles", String(m.saturated_cycles));
  if (Number.isFinite(m.warnings)) add("warnings", String(m.warnings));
  return items;
}

export function controllerText(run) {
  if (run.controller === "constant") return `constant, k = ${run.gain != null ? `${run.gain} V/cm` : MISSING}`;
  if (run.controller === "computed_force") {
    const source = run.tau_source === "default" ? " (default of (49))" : run.tau_source === "given" ? " (given)" : "";
    return `computed force, τ = ${run.tau != null ? `${(+run.tau).toFixed(4)} s` : MISSING}${source}`;
  }
  return run.controller ?? MISSING;
}

export function feedforwardText(run) {
  return `feedforward ${run.feedforward ? "on" : "off"}`;
}

/** A payload in words: "150.0 kgf (1 mass)", "none (bare platform)". masses: [{weight_kgf,
 *  position_cm}]; totalKgf: the server's total when it gave one. */
export function payloadSummary(masses, totalKgf) {
  if (!masses.length) return "none (bare platform)";
  const total = Number.isFinite(totalKgf) ? totalKgf : masses.reduce((a, m) => a + (+m.weight_kgf || 0), 0);
  return `${fmtNum(total, 1)} kgf (${masses.length} mass${masses.length === 1 ? "" : "es"})`;
}

/** The payload a run ran with, in words ("—" when the run's record has none). */
export function payloadText(run) {
  const masses = run?.payload?.masses;
  return Array.isArray(masses) ? payloadSummary(masses, run.payload_kgf) : MISSING;
}

/** Point masses in full, for a tooltip: "150 kgf at (30, 0, 0) cm in {P}; …". */
export function massesDetail(masses) {
  if (!masses.length) return "none (bare platform)";
  return masses.map((m) => `${fmtNum(m.weight_kgf, 1)} kgf at (${(m.position_cm ?? []).map((v) => fmtNum(v, 1)).join(", ")}) cm in {P}`).join("; ");
}

/** The payload a run ran with in full, for a tooltip. */
export function payloadDetail(run) {
  const masses = run?.payload?.masses;
  return Array.isArray(masses) ? massesDetail(masses) : MISSING;
}

/** The calibration a run ran with: "no calibration", or "calibration ID". */
export function calibrationText(run) {
  return run.calibration_id ? `calibration ${run.calibration_id}` : "no calibration";
}

/** The run's files (log.csv, its metadata, MCAP) and the re-run button, one above the other. */
function actions(run, onRerun) {
  const id = encodeURIComponent(run.id);
  const rerun = el("button", { class: "small-btn", "data-rerun": String(run.id), text: "re-run…",
    title: "load this run's trajectory and controller into the run strip, checked with the payload it ran with" });
  rerun.addEventListener("click", () => onRerun(run));
  return el("td", { class: "left logs" },
    el("a", { href: `/api/runs/${id}/log.csv`, download: `run-${run.id}.csv`, text: "log.csv" }),
    el("a", { href: `/api/runs/${id}/log.json`, download: `run-${run.id}.json`, text: "log.json",
      title: "log.csv's metadata: the run's record and each column's unit" }),
    el("a", { href: `/api/runs/${id}/export?format=mcap`, download: `run-${run.id}.mcap`, text: "MCAP",
      title: "the run as MCAP (Foxglove)" }),
    rerun);
}

/** names: Map trajectory id → name; onRerun(run): load it for a new run; ticked: Set of run ids
 *  ticked for the comparison (kept across refreshes); onTick(): a box changed. */
export function renderRuns(tbody, runs, names, onRerun, ticked = new Set(), onTick = () => {}) {
  // Unchanged runs keep their rows: no churn every poll, and a button being clicked stays in place.
  const key = JSON.stringify([runs, runs.map((r) => names.get(r.trajectory_id) ?? null)]);
  if (tbody.dataset.key === key) return;
  tbody.dataset.key = key;
  tbody.replaceChildren();
  for (const run of runs) {
    const metrics = el("td", { class: "metrics left" });
    const items = metricItems(run.metrics);
    if (items.length) for (const item of items) metrics.append(el("span", { text: item }));
    else metrics.textContent = MISSING;
    const name = names.get(run.trajectory_id) ?? run.trajectory_name;
    const tick = el("input", { type: "checkbox", "data-compare": String(run.id), "aria-label": `compare run ${run.id}` });
    tick.checked = ticked.has(run.id);
    tick.addEventListener("change", () => {
      if (tick.checked) ticked.add(run.id); else ticked.delete(run.id);
      onTick();
    });
    const status = `${run.status ?? MISSING}${run.halt_reason ? ` — ${run.halt_reason}` : ""}`;
    const controller = el("td", { class: "left" }, el("div", { text: controllerText(run) }),
      el("div", { class: "hint", text: feedforwardText(run) }),
      el("div", { class: "hint", "data-calibration": "", text: calibrationText(run) }));
    tbody.append(el("tr", { "data-run": String(run.id), "data-status": String(run.status ?? "") },
      el("td", {}, tick),
      el("td", { class: "left", text: String(run.id) }),
      el("td", { class: `left status-${run.status}`, text: status }),
      controller,
      el("td", { class: "left", "data-payload": "", text: payloadText(run), title: payloadDetail(run) }),
      el("td", { class: "left", text: name ?? `${run.trajectory_id ?? MISSING} (name unknown)`, title: String(run.trajectory_id ?? "") }),
      el("td", { class: "left", text: fmtDateTime(run.created) }),
      metrics, actions(run, onRerun)));
  }
}

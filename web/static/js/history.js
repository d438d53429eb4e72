// The run history: one row per run with the trajectory's name, the controller, the metrics of
// the running phase ("—" when the run never reached it), the log, and a re-run button that loads
// the run's trajectory and controller into the run strip (the operator then presses Run).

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

function controllerText(run) {
  if (run.controller === "constant") return `constant, k = ${run.gain != null ? `${run.gain} V/cm` : MISSING}`;
  if (run.controller === "computed_force") return `computed force, τ = ${run.tau != null ? `${(+run.tau).toFixed(4)} s` : MISSING}`;
  return run.controller ?? MISSING;
}

/** names: Map trajectory id → name; onRerun(run): load it for a new run. */
export function renderRuns(tbody, runs, names, onRerun) {
  tbody.replaceChildren();
  for (const run of runs) {
    const metrics = el("td", { class: "metrics left" });
    const items = metricItems(run.metrics);
    if (items.length) for (const item of items) metrics.append(el("span", { text: item }));
    else metrics.textContent = MISSING;
    const id = encodeURIComponent(run.id);
    const log = el("td", {}, el("a", { href: `/api/runs/${id}/log.csv`, download: `run-${run.id}.csv`, text: "log.csv" }));
    const name = names.get(run.trajectory_id);
    const rerun = el("button", { class: "small-btn", "data-rerun": String(run.id), text: "re-run…",
      title: "load this run's trajectory and controller into the run strip" });
    rerun.addEventListener("click", () => onRerun(run));
    const status = `${run.status ?? MISSING}${run.halt_reason ? ` — ${run.halt_reason}` : ""}`;
    tbody.append(el("tr", { "data-run": String(run.id), "data-status": String(run.status ?? "") },
      el("td", { class: "left", text: String(run.id) }),
      el("td", { class: `left status-${run.status}`, text: status }),
      el("td", { class: "left", text: controllerText(run) }),
      el("td", { class: "left", text: name ?? `${run.trajectory_id ?? MISSING} (name unknown)`, title: String(run.trajectory_id ?? "") }),
      el("td", { class: "left", text: fmtDateTime(run.created) }),
      metrics, log, el("td", {}, rerun)));
  }
}

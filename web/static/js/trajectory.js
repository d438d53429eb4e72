// The trajectory in the run strip: a preset (uploaded once, then its stored copy is reused), a
// stored trajectory, or a file; its safety report; remembered across reloads (this browser).

import { request } from "./api.js";
import { $, el, fmtDateTime, fmtNum, showMsg } from "./format.js";
import { app, handleAuthError, hasToken, updateControls } from "./session.js";

const CURRENT_KEY = "stewart-console.trajectory";   // id of the trajectory in the run strip
const PRESETS = new Set(["experiment1", "experiment2"]);

let report = null;                 // SafetyReportView
let renderTau = () => {};

export function initTrajectory({ reportView, renderTauDefault }) {
  report = reportView;
  renderTau = renderTauDefault;
}

export function setTrajectory(tr) {
  app.trajectory = tr;
  report.show(tr?.check ?? null, tr?.name ?? null);
  try {
    if (tr?.id) localStorage.setItem(CURRENT_KEY, tr.id);
  } catch { /* this page only */ }
  const select = $("preset-select");
  if (tr?.id && [...select.options].some((o) => o.value === `id:${tr.id}`) && !PRESETS.has(select.value)) select.value = `id:${tr.id}`;
  renderTau();
  updateControls();
}

/** GET /api/trajectories into the picker ("Stored on this console"), newest first. */
export async function refreshTrajectories() {
  try {
    const list = await request("GET", "/api/trajectories", { timeoutMs: 5000 });
    app.trajectories = Array.isArray(list) ? list.slice().sort((a, b) => (b.created ?? 0) - (a.created ?? 0)) : [];
  } catch { return; }
  const group = $("stored-group");
  const select = $("preset-select");
  const keep = select.value;
  group.replaceChildren(...app.trajectories.map((t) => el("option", {
    value: `id:${t.id}`,
    text: `${t.name} · ${fmtNum(t.duration, 1)} s · ${t.check_ok ? "passed" : "FAILED"} · ${fmtDateTime(t.created)}`,
  })));
  if ([...select.options].some((o) => o.value === keep)) select.value = keep;
}

/** Names of the stored trajectories by id (the run history shows names). */
export function trajectoryNames() {
  return new Map(app.trajectories.map((t) => [t.id, t.name]));
}

async function submitTrajectory(body, name, doc, query = "") {
  $("traj-error").hidden = true;
  showMsg("traj-msg", `Uploading ${name} and checking it…`, true);
  try {
    const res = await request("POST", `/api/trajectories${query}`, { body, auth: true, timeoutMs: 60000 });
    setTrajectory({ id: res.id, name: res.check?.trajectory ?? name, doc, check: res.check, default_tau_s: res.default_tau_s });
    showMsg("traj-msg", `Stored as ${res.id}: ${res.check?.ok ? "check passed" : "check FAILED"}.`, !!res.check?.ok);
    refreshTrajectories();
  } catch (exc) {
    handleAuthError(exc);
    setTrajectory(null);
    showMsg("traj-msg", `Refused (${exc.status || "no answer"}): nothing stored.`, false);
    const box = $("traj-error");
    box.textContent = exc.message;
    box.hidden = false;
  }
}

/** A stored trajectory into the run strip, re-checked with the payload and threshold in force. */
export async function loadStored(id, { quiet = false } = {}) {
  $("traj-error").hidden = true;
  try {
    const rec = await request("GET", `/api/trajectories/${encodeURIComponent(id)}`, { timeoutMs: 10000 });
    setTrajectory({ id: rec.id ?? id, name: rec.name, doc: rec.document ?? null, check: rec.check, default_tau_s: rec.default_tau_s });
    if (!quiet) showMsg("traj-msg", `${rec.name} (${rec.id ?? id}) loaded from the console; checking it again…`, true);
    await recheck();
    return true;
  } catch (exc) {
    if (!quiet) showMsg("traj-msg", `Could not load ${id}: ${exc.message}`, false);
    return false;
  }
}

/** The picker's choice: a preset reuses its newest stored copy, else it is uploaded once. */
async function pick() {
  const value = $("preset-select").value;
  if (!value) { showMsg("traj-msg", "Choose a trajectory first.", false); return; }
  if (value.startsWith("id:")) { await loadStored(value.slice(3)); return; }
  const stored = app.trajectories.find((t) => t.name === value);
  if (stored && await loadStored(stored.id)) return;
  const doc = { preset: value };
  await submitTrajectory(doc, value, doc);
}

export function wireTrajectory() {
  $("preset-submit").addEventListener("click", pick);
  $("preset-select").addEventListener("change", () => {
    if ($("preset-select").value && (hasToken() || $("preset-select").value.startsWith("id:"))) pick();
  });
  $("file-input").addEventListener("change", async () => {
    const file = $("file-input").files[0];
    if (!file) return;
    const text = await file.text();
    const first = text.trimStart()[0];
    const isJson = first === "{" || first === "[" || /\.json$/i.test(file.name);
    let doc = null;
    if (isJson) { try { doc = JSON.parse(text); } catch { doc = null; } }
    $("preset-select").value = "";
    // A CSV has no name of its own: give it the file's.
    const query = isJson ? "" : `?name=${encodeURIComponent(file.name.replace(/\.csv$/i, "").slice(0, 200))}`;
    await submitTrajectory({ text, type: isJson ? "application/json" : "text/csv" }, file.name, doc, query);
    $("file-input").value = "";
  });
}

/** After a reload: the trajectory that was in the run strip, if the console still has it. */
export async function restoreTrajectory() {
  let id = null;
  try { id = localStorage.getItem(CURRENT_KEY); } catch { id = null; }
  if (id && !app.trajectory) await loadStored(id, { quiet: true });
}

/** Re-check the current trajectory after the payload or the threshold changed. */
export async function recheck() {
  const tr = app.trajectory;
  if (!tr) return;
  let doc = tr.doc;
  try {
    if (!doc) {
      const stored = await request("GET", `/api/trajectories/${encodeURIComponent(tr.id)}`);
      doc = stored?.document ?? null;
    }
    if (!doc) return;
    const check = await request("POST", "/api/safety/check", { body: { trajectory: doc }, auth: true, timeoutMs: 60000 });
    if (app.trajectory !== tr) return;
    tr.check = check;
    report.show(check, tr.name);
    try {  // the default τ depends on the payload's weight
      const stored = await request("GET", `/api/trajectories/${encodeURIComponent(tr.id)}`);
      if (app.trajectory === tr) tr.default_tau_s = stored?.default_tau_s;
    } catch { /* keep the previous default */ }
    renderTau();
    updateControls();
    showMsg("traj-msg", `Checked ${tr.name} with the payload and threshold in force: ${check.ok ? "passed" : "FAILED"}.`, !!check.ok);
  } catch (exc) {
    handleAuthError(exc);
    showMsg("traj-msg", `Re-check failed: ${exc.message}`, false);
  }
}

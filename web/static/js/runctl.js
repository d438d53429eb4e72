// The Run button and the controller inputs, guarded in the page as on the server: a constant
// gain outside [0.1 k*, 5 k*] or a τ below two control periods is refused here with the range,
// and nothing is sent. The server refuses too and its message is shown verbatim.

import { request } from "./api.js";
import { $, fmtNum, fmtPlain, showMsg } from "./format.js";
import { app, handleAuthError, updateControls } from "./session.js";
import { loadStored } from "./trajectory.js";

export const GAIN_MIN_FACTOR = 0.1;   // of k*
export const GAIN_MAX_FACTOR = 5;     // of k*

/** The sane range of the constant gain, V/cm: [0.1 k*, 5 k*]. */
export function gainRange(cfg) {
  const k = cfg?.control?.k_star;
  if (!Number.isFinite(k)) return null;
  return { min: +(GAIN_MIN_FACTOR * k).toFixed(6), max: +(GAIN_MAX_FACTOR * k).toFixed(6), kStar: k };
}

/** null when the gain is acceptable, else the message naming the range. */
export function gainError(k, cfg) {
  const r = gainRange(cfg);
  if (!Number.isFinite(k)) return "Enter the constant gain k in V/cm (k* is the calibrated value).";
  if (!r) return null;
  if (k < r.min || k > r.max) {
    return `Gain ${fmtPlain(k)} V/cm refused: the constant gain must be between ${fmtPlain(r.min)} and ${fmtPlain(r.max)} V/cm `
      + `(0.1 k* to 5 k*, k* = ${fmtPlain(r.kStar)} V/cm). Nothing was sent.`;
  }
  return null;
}

/** null when τ is acceptable (empty: the default of (49)), else the message. */
export function tauError(tau, cfg) {
  if (tau == null) return null;
  const rate = cfg?.control?.rate_hz;
  const min = Number.isFinite(rate) ? 2 / rate : 0;
  if (!Number.isFinite(tau) || tau <= min || tau > 100) {
    return `τ ${fmtPlain(tau)} s refused: it must be above two control periods (${fmtNum(min, 3)} s) and at most 100 s; `
      + "leave it empty for the default of (49). Nothing was sent.";
  }
  return null;
}

function controller() {
  return document.querySelector("input[name=controller]:checked").value;
}

export function wireRun() {
  const gain = $("gain-input");
  gain.addEventListener("input", () => {
    const err = gainError(gain.valueAsNumber, app.cfg);
    gain.classList.toggle("invalid", !!err && controller() === "constant");
    gain.setAttribute("aria-invalid", String(!!err));
  });
  $("run-btn").addEventListener("click", async () => {
    const tr = app.trajectory;
    if (!tr) return;
    const ctl = controller();
    const body = { trajectory_id: tr.id, controller: ctl };
    if (ctl === "constant") {
      const k = gain.valueAsNumber;
      const err = gainError(k, app.cfg);
      if (err) { showMsg("run-msg", err, false); gain.focus(); return; }
      body.gain = k;
    } else {
      const raw = $("tau-input").value.trim();
      const tau = raw === "" ? null : $("tau-input").valueAsNumber;
      const err = tauError(raw === "" ? null : (Number.isFinite(tau) ? tau : NaN), app.cfg);
      if (err) { showMsg("run-msg", err, false); $("tau-input").focus(); return; }
      if (tau != null) body.tau = tau;
    }
    $("run-btn").disabled = true;
    window.scrollTo({ top: 0 });   // the live panels in view when motion starts
    try {
      const res = await request("POST", "/api/runs", { body, auth: true });
      showMsg("run-msg", `Run ${res.id} started (${ctl === "constant" ? `constant, k = ${fmtPlain(body.gain)} V/cm` : "computed force"}).`, true);
      app.runId = res.id;
      app.runTrajectory = { ...tr, runId: res.id };   // the whole check, even if a frame of the run came first
      if (ctl === "computed_force") showRunTau(res.id, body.tau === undefined);
      document.dispatchEvent(new CustomEvent("run:started", { detail: { id: res.id } }));
    } catch (exc) {
      handleAuthError(exc);
      showMsg("run-msg", `Run refused (${exc.status || "no answer"}): ${exc.message}`, false);
    } finally {
      updateControls();
    }
  });
}

/** The τ a computed-force run uses, as the server recorded it (the default of (49) when none was given). */
async function showRunTau(runId, isDefault) {
  try {
    const run = await request("GET", `/api/runs/${encodeURIComponent(runId)}`);
    if (Number.isFinite(run?.tau)) {
      showMsg("run-msg", `Run ${runId} started (computed force), τ = ${run.tau.toFixed(4)} s`
        + `${isDefault ? ", the default of (49) computed by the server" : ""}.`, true);
    }
  } catch { /* the message without τ stays */ }
}

/** A run of the history into the run strip: its trajectory, controller and gain or τ. */
export async function loadForRerun(run) {
  window.scrollTo({ top: 0 });
  $("rerun-note").hidden = true;
  const ok = await loadStored(run.trajectory_id);
  if (!ok) { showMsg("run-msg", `Re-run: trajectory ${run.trajectory_id} is no longer stored.`, false); return; }
  const ctl = run.controller === "computed_force" ? "computed_force" : "constant";
  document.querySelector(`input[name=controller][value=${ctl}]`).checked = true;
  if (ctl === "constant" && Number.isFinite(run.gain)) $("gain-input").value = String(run.gain);
  if (ctl === "computed_force") $("tau-input").value = Number.isFinite(run.tau) ? String(run.tau) : "";
  showMsg("run-msg", `Loaded run ${run.id} for a re-run: check the report, then press Run.`, true);
  updateControls();
  $("run-btn").focus();
  await showRecheck(run);
}

/** The re-run's verdict with the payload and threshold the run ran with, and what changed since. */
async function showRecheck(run) {
  let res;
  try {
    res = await request("GET", `/api/runs/${encodeURIComponent(run.id)}/recheck`, { timeoutMs: 20000 });
  } catch (exc) {
    $("rerun-text").textContent = `Re-run of run ${run.id}: it could not be checked with the payload it ran with `
      + `(${exc.status || "no answer"}: ${exc.message}). Check the report above, then press Run.`;
    $("rerun-note").hidden = false;
    $("rerun-note").dataset.recheck = "error";
    return;
  }
  const check = res.check ?? {};
  const kgf = Number.isFinite(check.payload_kgf) ? `${fmtNum(check.payload_kgf, 1)} kgf` : "its payload";
  const count = Number.isInteger(check.violation_count) ? check.violation_count : (check.violations ?? []).length;
  const verdict = check.ok ? "PASS" : `FAIL — ${count} violation${count === 1 ? "" : "s"}`;
  const changes = Array.isArray(res.changes) ? res.changes : [];
  const since = changes.length ? `Changed since: ${changes.map((c) => c.message).join("; ")}. `
    + "A run started now is checked with what is in force (the report above)." : "Nothing changed since: same payload, thresholds and configuration.";
  showMsg("run-msg", `Loaded run ${run.id} for a re-run: ${verdict} with the payload it ran with.`, !!check.ok);
  const node = $("rerun-note");
  $("rerun-text").textContent = `Re-run of run ${run.id}: with the payload it ran with (${kgf}) and its threshold, `
    + `its check is ${verdict}. ${since}`;
  node.hidden = false;
  node.classList.toggle("bad", !check.ok);
  node.dataset.rerun = String(run.id);
  node.dataset.recheck = check.ok ? "pass" : "fail";
  node.dataset.changes = changes.map((c) => c.what).join(",");
}

/** The re-run note's dismiss button (wired once). */
export function wireRerunNote() {
  $("rerun-dismiss").addEventListener("click", () => { $("rerun-note").hidden = true; });
}

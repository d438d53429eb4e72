// The secondary panels that change what the next check and run use: the payload editor and the
// on-line thresholds. Lowering the halt threshold below the running trajectory's worst cond(D)
// asks first, saying when the platform would halt; only then is {"force": true} sent (the
// server refuses such a change with 409 without it).

import { ApiError, request } from "./api.js";
import { confirmDialog } from "./dialog.js";
import { $, el, fmtNum, fmtPlain, showMsg } from "./format.js";
import { massesDetail, payloadSummary } from "./history.js";
import { haltTimeFor } from "./report.js";
import { app, handleAuthError, hasToken } from "./session.js";
import { DRIVEN_STATES } from "./states.js";
import { recheck } from "./trajectory.js";

// ---------------------------------------------------------------- payload editor

function payloadRow(mass) {
  const input = (value, step, label) => el("input", { type: "number", step, value: String(value ?? 0), "aria-label": label });
  const pos = mass?.position_cm ?? [0, 0, 0];
  const remove = el("button", { class: "small-btn", title: "remove this mass", text: "✕" });
  const row = el("tr", {},
    el("td", {}, input(mass?.weight_kgf ?? 0, "1", "weight, kgf")),
    el("td", {}, input(pos[0], "0.001", "x, cm")), el("td", {}, input(pos[1], "0.001", "y, cm")),
    el("td", {}, input(pos[2], "0.001", "z, cm")), el("td", {}, remove));
  remove.addEventListener("click", () => row.remove());
  return row;
}

function setPayloadRows(masses) {
  $("payload-table").querySelector("tbody").replaceChildren(...masses.map(payloadRow));
}

function readPayloadRows() {
  const masses = [];
  for (const row of $("payload-table").querySelectorAll("tbody tr")) {
    const v = [...row.querySelectorAll("input")].map((i) => i.valueAsNumber);
    masses.push({ weight_kgf: v[0], position_cm: [v[1], v[2], v[3]] });
  }
  return masses;
}

function describePayload(p) {
  const masses = p?.masses ?? [];
  if (!masses.length) return "In force: the bare platform (no payload).";
  return "In force: " + masses.map((m) => `${m.weight_kgf} kgf at [${m.position_cm.map((c) => (+c).toFixed(3)).join(", ")}] cm`).join("; ");
}

/** P_1 in {P}, eq. (3): R_P [cos λ_1, sin λ_1, 0] with λ_1 = π/3 − θ_P/2, eq. (2). cm. */
function platformJoint1() {
  const g = app.cfg?.geometry;
  if (!g) return null;
  const lambda1 = Math.PI / 3 - g.theta_p_rad / 2;
  return [g.platform_radius_cm * Math.cos(lambda1), g.platform_radius_cm * Math.sin(lambda1), 0];
}

/** The payload in force, in the payload panel and on the live screen's run strip. */
function showPayloadInForce(p) {
  const masses = Array.isArray(p?.masses) ? p.masses : [];
  $("payload-inforce").textContent = describePayload(p);
  const live = $("payload-live");
  live.textContent = `Payload: ${payloadSummary(masses, p?.total_weight_kgf)}`;
  live.title = `The payload in force, which the check and the next run use: ${massesDetail(masses)}. Change it in the payload panel.`;
  live.dataset.kgf = String(Number.isFinite(p?.total_weight_kgf) ? p.total_weight_kgf : "");
  live.classList.remove("unknown");
}

export async function loadPayload() {
  try {
    const p = await request("GET", "/api/payload");
    showPayloadInForce(p);
    setPayloadRows(p?.masses ?? []);
  } catch (exc) {
    $("payload-inforce").textContent = `Payload unavailable: ${exc.message}`;
    markPayloadUnknown();
  }
}

function markPayloadUnknown() {
  const live = $("payload-live");
  live.textContent = "Payload: unknown";
  live.title = "The payload in force could not be read from the console; the next poll tries again.";
  live.classList.add("unknown");
}

/** The payload in force as another operator may have changed it (the editor's rows are left alone). */
export async function refreshPayload() {
  try {
    showPayloadInForce(await request("GET", "/api/payload", { timeoutMs: 2000 }));
  } catch { markPayloadUnknown(); }
}

async function applyPayload(label) {
  const body = { masses: readPayloadRows() };
  try {
    const res = await request("PUT", "/api/payload", { body, auth: true });
    showPayloadInForce(res?.masses ? res : body);
    showMsg("payload-msg", `${label} applied.`, true);
    document.dispatchEvent(new CustomEvent("payload:changed"));
    recheck();
  } catch (exc) {
    handleAuthError(exc);
    showMsg("payload-msg", `Payload refused (${exc.status || "no answer"}): ${exc.message}`, false);
  }
}

/** The three standard payloads: one click puts them in the editor and in force (with the token). */
function presetPayload(masses, label) {
  setPayloadRows(masses);
  if (hasToken()) applyPayload(label);
  else showMsg("payload-msg", `${label} is in the editor; applying it needs the operator token.`, false);
}

export function wirePayload() {
  $("payload-add").addEventListener("click", () => {
    $("payload-table").querySelector("tbody").append(payloadRow({ weight_kgf: 0, position_cm: [0, 0, 0] }));
  });
  $("payload-bare").addEventListener("click", () => presetPayload([], "Bare platform"));
  $("payload-balanced").addEventListener("click",
    () => presetPayload([{ weight_kgf: 150, position_cm: [0, 0, 0] }], "Balanced payload (150 kgf at O_P)"));
  $("payload-unbalanced").addEventListener("click", () => {
    const p1 = platformJoint1();
    if (!p1) { showMsg("payload-msg", "Configuration not loaded yet: P₁ unknown.", false); return; }
    presetPayload([{ weight_kgf: 150, position_cm: p1.map((c) => Math.round(c * 1000) / 1000) }],
      "The paper's unbalanced payload (150 kgf at P₁)");
  });
  $("payload-apply").addEventListener("click", () => applyPayload("Payload"));
}

// ---------------------------------------------------------------- thresholds

function showThresholds(t) {
  $("cond-halt-input").value = String(t.cond_halt);
  $("cond-rate-input").value = String(t.cond_rate_warn);
}

export async function loadThresholds() {
  try {
    app.thresholds = await request("GET", "/api/safety/threshold");
    showThresholds(app.thresholds);
  } catch (exc) {
    showMsg("threshold-msg", `Thresholds unavailable: ${exc.message}`, false);
  }
}

/** Another operator may change the thresholds: follow them (the inputs only while not being edited). */
export async function refreshThresholds() {
  try {
    const t = await request("GET", "/api/safety/threshold", { timeoutMs: 2000 });
    app.thresholds = t;
    const active = document.activeElement;
    if (active !== $("cond-halt-input") && active !== $("cond-rate-input") && !$("confirm-dialog").open) showThresholds(t);
  } catch { /* the next poll tries again */ }
}

/** The page's own guard: null when the values are acceptable, else the message. */
export function thresholdError(condHalt, rate) {
  if (!Number.isFinite(condHalt) || condHalt <= 1) return `Halt threshold ${fmtPlain(condHalt)} refused: it must be a number above 1 (cond(D) is ≥ 1 by definition).`;
  if (!Number.isFinite(rate) || rate <= 0) return `Warning rate ${fmtPlain(rate)} refused: it must be a number above 0 (per second).`;
  return null;
}

/** When lowering the threshold mid-run would halt the running trajectory: null, or {tHalt, inS, worst}. */
export function haltForecast(condHalt) {
  const check = app.runTrajectory?.check;
  if (!DRIVEN_STATES.has(app.state) || !check || !Number.isFinite(check.cond_max)) return null;
  const tNow = Number.isFinite(app.trajT) ? app.trajT : 0;
  const condNow = app.lastFrame?.cond;
  if (Number.isFinite(condNow) && condNow > condHalt) return { tHalt: tNow, inS: 0, now: true, worst: check.cond_max, tWorst: check.t_cond_max, condNow };
  if (check.cond_max <= condHalt) return null;
  const tHalt = haltTimeFor(check, condHalt, Math.max(tNow, 0));
  if (tHalt == null) return null;   // the worst is already behind
  return { tHalt, inS: tHalt - tNow, now: false, worst: check.cond_max, tWorst: check.t_cond_max, condNow };
}

async function putThresholds(body) {
  try {
    return await request("PUT", "/api/safety/threshold", { body, auth: true });
  } catch (exc) {
    // A console that does not know "force" yet refuses the unknown field (422 naming it): the
    // operator has confirmed, so the change is sent as that console accepts it.
    const forceUnknown = exc instanceof ApiError && exc.status === 422 && body.force && /force/.test(JSON.stringify(exc.detail ?? exc.message));
    if (!forceUnknown) throw exc;
    const { force, ...plain } = body;
    return request("PUT", "/api/safety/threshold", { body: plain, auth: true });
  }
}

export function wireThresholds() {
  $("threshold-apply").addEventListener("click", async () => {
    const body = { cond_halt: $("cond-halt-input").valueAsNumber, cond_rate_warn: $("cond-rate-input").valueAsNumber };
    const err = thresholdError(body.cond_halt, body.cond_rate_warn);
    if (err) { showMsg("threshold-msg", `${err} Nothing was sent.`, false); return; }
    const forecast = haltForecast(body.cond_halt);
    if (forecast) {
      const name = app.runTrajectory?.name ?? "the running trajectory";
      const when = forecast.now
        ? `cond(D) is ${fmtNum(forecast.condNow, 1)} now: the platform would halt AT ONCE, mid-motion.`
        : `The platform would halt at t ≈ ${fmtNum(forecast.tHalt, 2)} s, in about ${fmtNum(forecast.inS, 1)} s from now, mid-motion.`;
      const ok = await confirmDialog({
        title: "Lower the halt threshold during the run?",
        body: [el("p", { text: `${name} reaches cond(D) = ${fmtNum(forecast.worst, 1)} at t = ${fmtNum(forecast.tWorst, 2)} s; the new threshold is ${fmtPlain(body.cond_halt)}.` }),
          el("p", { class: "strong", text: when })],
        ok: "Apply, and accept the halt", testid: "threshold-confirm",
      });
      if (!ok) { showMsg("threshold-msg", "Not applied: the threshold in force is unchanged.", true); showThresholds(app.thresholds ?? body); return; }
      body.force = true;
    }
    try {
      app.thresholds = await putThresholds(body);
      showThresholds({ cond_halt: app.thresholds.cond_halt ?? body.cond_halt, cond_rate_warn: app.thresholds.cond_rate_warn ?? body.cond_rate_warn });
      showMsg("threshold-msg", "Thresholds applied: the loop uses them from its next cycle.", true);
      recheck();
    } catch (exc) {
      handleAuthError(exc);
      showMsg("threshold-msg", `Thresholds refused (${exc.status || "no answer"}): ${exc.message}`, false);
    }
  });
}

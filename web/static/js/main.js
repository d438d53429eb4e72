// Operator dashboard: wires the REST API, the telemetry websocket, the charts and the controls.
// The emergency halt itself is halt.js's (loaded first, no dependency); this module follows it.

import { request, getToken, setToken, ApiError } from "./api.js";
import { RollingBuffer, TelemetrySocket } from "./telemetry.js";
import { LiveCharts, SafetyCharts, LINK_COLOURS } from "./charts.js";
import { LinksTable, updatePoseTable, renderViolations, renderRuns, fmtNum, el } from "./panels.js";
import { ExperimentsPanel } from "./experiments.js";

const WINDOW_S = 12;          // rolling window of the live charts, s
const CHART_FPS = 30;         // chart redraw rate, Hz (telemetry arrives at >= 20 Hz)
const TABLE_HZ = 10;          // link table refresh rate, Hz
const STATE_POLL_MS = 500;    // GET /api/state while the websocket is down
const HALT_LATCH_MS = 1000;   // after a confirmed halt, ignore stale non-halted frames this long

const STATE_LABELS = {
  idle: "IDLE", initial_test: "INITIAL TEST", homing: "HOMING", running: "RUNNING",
  done: "DONE", halted: "HALTED", halting: "HALTING…", unknown: "NO CONNECTION",
};
const RUNNABLE_STATES = new Set(["idle", "done"]);

const $ = (id) => document.getElementById(id);

const app = {
  cfg: null,
  state: "unknown",
  haltReason: null,
  mode: null,
  runId: null,
  trajT: null,
  thresholds: null,
  trajectory: null,      // {id, name, doc (null for CSV), check}
  lastFrame: null,
  frames: 0,
  haltPending: null,     // the halt timing record awaiting confirmation
  haltLatchUntil: 0,
  tokenRejected: false,
  runs: [],
};

// ---------------------------------------------------------------- state banner and HALT

function renderBanner() {
  const shown = app.haltPending && app.state !== "halted" ? "halting" : app.state;
  const banner = $("banner");
  banner.dataset.state = shown;
  $("state-label").textContent = STATE_LABELS[shown] ?? shown.toUpperCase();
  $("state-reason").textContent = app.state === "halted" ? `— ${app.haltReason || "reason not given"}` : "";
  $("state-mode").textContent = app.mode ? `mode: ${app.mode}` : "";
  $("state-run").textContent = app.runId ? `run: ${app.runId}` : "";
  $("state-t").textContent = Number.isFinite(app.trajT) ? `t = ${app.trajT.toFixed(2)} s` : "";
  $("reset-area").hidden = app.state !== "halted";
  if (app.state !== "halted") $("reset-confirm").hidden = true;
}

function setState(state, haltReason, source) {
  if (source === "frame" && state !== "halted" && performance.now() < app.haltLatchUntil) return;
  const changed = state !== app.state || haltReason !== app.haltReason;
  app.state = state;
  app.haltReason = state === "halted" ? haltReason ?? app.haltReason : null;
  if (state === "halted" && app.haltPending) {
    app.haltPending.t_banner = performance.now();
    app.haltPending.confirmed_by = source;
    app.haltPending = null;
  }
  renderBanner();
  if (changed) {
    updateControls();
    if (state === "done" || state === "halted" || state === "running") refreshRuns();
  }
}

function wireHalt() {
  // The click, the Esc key and the POST are halt.js's (it loads first and needs nothing else);
  // here the banner follows them and the websocket carries the halt too.
  window.stewartHalt.sendWs = () => (telemetry ? telemetry.send({ type: "halt" }) : false);
  document.addEventListener("halt:request", (ev) => {
    if (app.state !== "halted") app.haltPending = ev.detail.record;
    renderBanner();
  });
  document.addEventListener("halt:result", (ev) => {
    const res = ev.detail.response;
    app.haltLatchUntil = performance.now() + HALT_LATCH_MS;
    if (app.haltPending !== ev.detail.record && app.state !== "halted") app.haltPending = ev.detail.record;
    setState(res?.state ?? "halted", res?.halt_reason ?? app.haltReason ?? "operator halt", "post");
    showMsg("reset-msg", "", true);
  });
  document.addEventListener("halt:error", (ev) => {
    if (app.haltPending === ev.detail.record) app.haltPending = null;
    renderBanner();
    showMsg("reset-msg", `HALT NOT CONFIRMED by the server: ${ev.detail.error}. Press HALT again; use the hardware stop.`, false);
    $("banner").dataset.state = "halting";
    $("state-label").textContent = "HALT NOT CONFIRMED";
  });
  $("reset-btn").addEventListener("click", () => { $("reset-confirm").hidden = false; });
  $("reset-no").addEventListener("click", () => { $("reset-confirm").hidden = true; });
  $("reset-yes").addEventListener("click", async () => {
    $("reset-confirm").hidden = true;
    try {
      const res = await request("POST", "/api/halt/reset", { auth: true });
      app.haltLatchUntil = 0;
      setState(res?.state ?? "idle", null, "reset");
      showMsg("reset-msg", "", true);
    } catch (exc) {
      handleAuthError(exc);
      showMsg("reset-msg", `Reset refused: ${exc.message}`, false);
    }
  });
}

// ---------------------------------------------------------------- token

function hasToken() { return !!getToken(); }

function renderToken() {
  const token = hasToken();
  const st = $("token-state");
  if (token && !app.tokenRejected) {
    st.textContent = "Control enabled (token kept in this browser)";
    st.className = "rw";
  } else if (token) {
    st.textContent = "Token rejected by the server (401): enter the right one";
    st.className = "bad";
  } else {
    st.textContent = "Read-only: enter the operator token to control the platform";
    st.className = "ro";
  }
  $("token-form").hidden = token && !app.tokenRejected;
  $("token-forget").hidden = !token;
  updateControls();
}

function handleAuthError(exc) {
  if (exc instanceof ApiError && exc.status === 401) {
    app.tokenRejected = true;
    renderToken();
  }
}

function wireToken() {
  $("token-form").addEventListener("submit", (ev) => {
    ev.preventDefault();
    const value = $("token-input").value.trim();
    if (!value) return;
    setToken(value);
    $("token-input").value = "";
    app.tokenRejected = false;
    renderToken();
  });
  if (!hasToken()) $("token-input").focus();   // asked once; Esc still halts from the field
  $("token-forget").addEventListener("click", () => {
    setToken("");
    app.tokenRejected = false;
    renderToken();
  });
  renderToken();
}

/** Enable what the token and the state allow; a disabled control says why in its tooltip. */
function updateControls() {
  const token = hasToken();
  const needs = "needs the operator token (read-only without it)";
  for (const node of [...document.querySelectorAll("[data-needs-token]"), $("file-input")]) {
    if (node.dataset.title === undefined) node.dataset.title = node.title;   // its own tooltip
    node.disabled = !token;
    node.title = token ? node.dataset.title : needs;
  }

  const run = $("run-btn");
  let why = "";
  if (!token) why = needs;
  else if (!app.trajectory) why = "upload a trajectory first";
  else if (!app.trajectory.check?.ok) why = "the trajectory failed its safety check";
  else if (!RUNNABLE_STATES.has(app.state)) why = `the console is ${app.state.replace("_", " ")}`;
  run.disabled = !!why;
  run.title = why || `run trajectory ${app.trajectory.id}`;
  run.textContent = app.trajectory && !why ? `Run ${app.trajectory.name}` : "Run";
  experiments?.updateButtons();
}

function showMsg(id, text, ok) {
  const node = $(id);
  node.textContent = text;
  node.className = `msg ${ok ? "ok" : "bad"}`;
}

// ---------------------------------------------------------------- trajectory and safety report

let safetyCharts;
function showReport(check) {
  const summary = $("safety-summary");
  const tbody = $("violations").querySelector("tbody");
  if (!check) {
    summary.textContent = "No trajectory checked yet.";
    summary.className = "summary";
    delete summary.dataset.ok;
    renderViolations(tbody, []);
    return;
  }
  const listed = check.violations?.length ?? 0;
  const total = Number.isInteger(check.violation_count) ? check.violation_count : listed;
  const kinds = {};
  for (const v of check.violations ?? []) kinds[v.kind] = (kinds[v.kind] ?? 0) + 1;
  const periods = check.checked_periods ?? check.samples?.length ?? 0;
  const condText = `cond(D) max ${fmtNum(check.cond_max, 1)} at t = ${fmtNum(check.t_cond_max, 2)} s`
    + ` (halt threshold ${fmtNum(check.cond_halt, 0)}); ${periods} control periods checked`
    + (Number.isFinite(check.duration) ? ` over ${fmtNum(check.duration, 2)} s` : "");
  if (check.ok) {
    summary.textContent = `PASS — ${condText}; no violation.`;
    summary.className = "summary ok";
  } else {
    const kindText = Object.entries(kinds).map(([k, c]) => `${k} × ${c}`).join(", ");
    const cut = total > listed ? `; the first ${listed} are listed, ${total - listed} more not sent by the server` : "";
    summary.textContent = `FAIL — ${total} violation${total === 1 ? "" : "s"} (${kindText}${cut}); ${condText}.`;
    summary.className = "summary bad";
  }
  summary.dataset.ok = String(!!check.ok);
  const links = app.cfg?.links;
  safetyCharts.show(check, links ? { min: links.min_length_cm, max: links.max_length_cm } : null);
  renderViolations(tbody, check.violations);
}

/** The default τ of (49), computed by the server for the current trajectory and payload. */
function renderTauDefault() {
  const kStar = app.cfg?.control?.k_star;
  const tau = app.trajectory?.default_tau_s;
  $("tau-default").textContent = Number.isFinite(tau)
    ? `Empty τ: the default from (49), ${tau.toFixed(4)} s (k* = ${kStar ?? "k*"} V/cm, balanced force at the trajectory's middle z).`
    : "Empty τ: the server computes the default from (49) with k* = "
      + `${kStar ?? "k*"} V/cm and the balanced force at the trajectory's middle z.`;
}

function setTrajectory(tr) {
  app.trajectory = tr;
  showReport(tr?.check ?? null);
  renderTauDefault();
  updateControls();
}

async function submitTrajectory(body, name, doc, query = "") {
  $("traj-error").hidden = true;
  showMsg("traj-msg", `Uploading ${name} and checking it…`, true);
  try {
    const res = await request("POST", `/api/trajectories${query}`, { body, auth: true, timeoutMs: 60000 });
    setTrajectory({ id: res.id, name, doc, check: res.check, default_tau_s: res.default_tau_s });
    showMsg("traj-msg", `Stored as ${res.id}: ${res.check?.ok ? "check passed" : "check FAILED"}.`, !!res.check?.ok);
  } catch (exc) {
    handleAuthError(exc);
    setTrajectory(null);
    showMsg("traj-msg", `Refused (${exc.status || "no answer"}): nothing stored.`, false);
    const box = $("traj-error");
    box.textContent = exc.message;
    box.hidden = false;
  }
}

function wireTrajectory() {
  $("preset-submit").addEventListener("click", () => {
    const preset = $("preset-select").value;
    if (!preset) { showMsg("traj-msg", "Choose a preset first.", false); return; }
    const doc = { preset };
    submitTrajectory(doc, preset, doc);
  });
  $("preset-select").addEventListener("change", () => {
    if ($("preset-select").value && hasToken()) $("preset-submit").click();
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

/** Re-check the current trajectory after the payload or the threshold changed. */
async function recheck() {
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
    showReport(check);
    try {  // the default τ depends on the payload's weight
      const stored = await request("GET", `/api/trajectories/${encodeURIComponent(tr.id)}`);
      if (app.trajectory === tr) tr.default_tau_s = stored?.default_tau_s;
    } catch { /* keep the previous default */ }
    renderTauDefault();
    updateControls();
    showMsg("traj-msg", `Re-checked ${tr.name} with the payload and threshold in force: ${check.ok ? "passed" : "FAILED"}.`, !!check.ok);
  } catch (exc) {
    handleAuthError(exc);
    showMsg("traj-msg", `Re-check failed: ${exc.message}`, false);
  }
}

// ---------------------------------------------------------------- run controls

function wireRun() {
  $("run-btn").addEventListener("click", async () => {
    const tr = app.trajectory;
    if (!tr) return;
    const controller = document.querySelector("input[name=controller]:checked").value;
    const body = { trajectory_id: tr.id, controller };
    if (controller === "constant") {
      const k = $("gain-input").valueAsNumber;
      if (Number.isFinite(k)) body.gain = k;
    } else {
      const tau = $("tau-input").valueAsNumber;
      if (Number.isFinite(tau)) body.tau = tau;
    }
    $("run-btn").disabled = true;
    try {
      const res = await request("POST", "/api/runs", { body, auth: true });
      showMsg("run-msg", `Run ${res.id} started (${controller}).`, true);
      app.runId = res.id;
      renderBanner();
      refreshRuns();
      if (controller === "computed_force") showRunTau(res.id, body.tau === undefined);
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

// ---------------------------------------------------------------- payload editor

function payloadRow(mass) {
  const input = (value, step) => el("input", { type: "number", step, value: String(value ?? 0) });
  const pos = mass?.position_cm ?? [0, 0, 0];
  const remove = el("button", { class: "small-btn", title: "remove this mass", text: "✕" });
  const row = el("tr", {},
    el("td", {}, input(mass?.weight_kgf ?? 0, "1")),
    el("td", {}, input(pos[0], "0.001")), el("td", {}, input(pos[1], "0.001")), el("td", {}, input(pos[2], "0.001")),
    el("td", {}, remove));
  remove.addEventListener("click", () => row.remove());
  return row;
}

function setPayloadRows(masses) {
  const tbody = $("payload-table").querySelector("tbody");
  tbody.replaceChildren(...masses.map(payloadRow));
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

async function loadPayload() {
  try {
    const p = await request("GET", "/api/payload");
    $("payload-inforce").textContent = describePayload(p);
    setPayloadRows(p?.masses ?? []);
  } catch (exc) {
    $("payload-inforce").textContent = `Payload unavailable: ${exc.message}`;
  }
}

async function applyPayload(label) {
  const body = { masses: readPayloadRows() };
  try {
    const res = await request("PUT", "/api/payload", { body, auth: true });
    $("payload-inforce").textContent = describePayload(res?.masses ? res : body);
    showMsg("payload-msg", `${label} applied.`, true);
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

function wirePayload() {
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

async function loadThresholds() {
  try {
    app.thresholds = await request("GET", "/api/safety/threshold");
    $("cond-halt-input").value = String(app.thresholds.cond_halt);
    $("cond-rate-input").value = String(app.thresholds.cond_rate_warn);
  } catch (exc) {
    showMsg("threshold-msg", `Thresholds unavailable: ${exc.message}`, false);
  }
}

/** Another operator may change the thresholds: follow them (the inputs only while not being edited). */
async function refreshThresholds() {
  try {
    const t = await request("GET", "/api/safety/threshold", { timeoutMs: 2000 });
    app.thresholds = t;
    const active = document.activeElement;
    if (active !== $("cond-halt-input") && active !== $("cond-rate-input")) {
      $("cond-halt-input").value = String(t.cond_halt);
      $("cond-rate-input").value = String(t.cond_rate_warn);
    }
  } catch { /* the next poll tries again */ }
}

function wireThresholds() {
  $("threshold-apply").addEventListener("click", async () => {
    const body = { cond_halt: $("cond-halt-input").valueAsNumber, cond_rate_warn: $("cond-rate-input").valueAsNumber };
    try {
      app.thresholds = await request("PUT", "/api/safety/threshold", { body, auth: true });
      $("cond-halt-input").value = String(app.thresholds.cond_halt ?? body.cond_halt);
      $("cond-rate-input").value = String(app.thresholds.cond_rate_warn ?? body.cond_rate_warn);
      showMsg("threshold-msg", "Thresholds applied: the loop uses them from its next cycle.", true);
      recheck();
    } catch (exc) {
      handleAuthError(exc);
      showMsg("threshold-msg", `Thresholds refused (${exc.status || "no answer"}): ${exc.message}`, false);
    }
  });
}

// ---------------------------------------------------------------- 3D view, run history, state

const VIEWER_KEY = "stewart-console.viewer";   // "on" | "off": the operator's choice, kept
let viewerUrl = null;

/** The WebGL renderer's name when it is a software one (no GPU), else null. */
function softwareRenderer() {
  try {
    const gl = document.createElement("canvas").getContext("webgl");
    if (!gl) return "no WebGL";
    const info = gl.getExtension("WEBGL_debug_renderer_info");
    const name = String(gl.getParameter(info ? info.UNMASKED_RENDERER_WEBGL : gl.RENDERER));
    gl.getExtension("WEBGL_lose_context")?.loseContext();
    return /swiftshader|llvmpipe|softpipe|software rasterizer|basic render/i.test(name) ? name : null;
  } catch {
    return null;
  }
}

/**
 * The viser view shown (an iframe) or paused (no iframe: nothing rendered, nothing sent to it).
 * Default: shown, except where the browser renders 3D on the CPU. There a same-site iframe's
 * rendering shares this page's thread and the machine's cores, and was measured to delay the
 * HALT confirmation from ~20 ms to ~250 ms on a 2-core machine: paused until asked for.
 */
function renderViewer() {
  const box = $("viewer-box");
  const toggle = $("viewer-toggle");
  if (!viewerUrl) return;
  let choice = null;
  try { choice = localStorage.getItem(VIEWER_KEY); } catch { /* no storage: defaults */ }
  const software = choice ? null : softwareRenderer();
  const show = choice ? choice === "on" : !software;
  toggle.hidden = false;
  $("viewer-link").hidden = false;
  $("viewer-link").href = viewerUrl;
  if (show) {
    if (!box.querySelector("iframe")) {
      box.replaceChildren(el("iframe", { src: viewerUrl, title: "viser 3D view", "data-testid": "viewer-iframe" }));
    }
    toggle.textContent = "pause";
    toggle.title = "stop rendering the 3D view (frees the CPU on a machine without a GPU)";
  } else {
    const why = software
      ? `Paused: this browser renders 3D on the CPU (${software}), which would slow the whole console.`
      : "Paused.";
    box.replaceChildren(el("div", { class: "hint", id: "viewer-msg", "data-testid": "viewer-msg", text: `${why} Press “show” to display it.` }));
    toggle.textContent = "show";
    toggle.title = "display the 3D view here";
  }
  box.dataset.shown = String(show);
}

async function loadViewer() {
  $("viewer-toggle").addEventListener("click", () => {
    const shown = $("viewer-box").dataset.shown === "true";
    try { localStorage.setItem(VIEWER_KEY, shown ? "off" : "on"); } catch { /* this page only */ }
    renderViewer();
  });
  try {
    const v = await request("GET", "/api/viewer");
    if (v && typeof v.url === "string") {
      viewerUrl = v.url;
      renderViewer();
    } else {
      $("viewer-msg").textContent = "The 3D view is not running on this console.";
    }
  } catch (exc) {
    $("viewer-msg").textContent = `3D view unavailable: ${exc.message}`;
  }
}

let experiments = null;   // the "Experiments" part of the run history (experiments.js)

let runsInFlight = false;
async function refreshRuns() {
  if (runsInFlight) return;
  runsInFlight = true;
  try {
    const res = await request("GET", "/api/runs");
    app.runs = Array.isArray(res) ? res : [];
    renderRuns($("runs-table").querySelector("tbody"), app.runs);
  } catch { /* the next refresh tries again */ } finally {
    runsInFlight = false;
  }
}

async function pollState() {
  try {
    const s = await request("GET", "/api/state", { timeoutMs: 2000 });
    app.mode = s.mode ?? app.mode;
    if (!telemetry?.open) {
      app.runId = s.run_id ?? null;
      setState(s.state, s.halt_reason, "poll");
    }
    renderBanner();
  } catch {
    if (!telemetry?.open) setState("unknown", null, "poll");
  }
}

// ---------------------------------------------------------------- telemetry

const buffer = new RollingBuffer(WINDOW_S);
let charts;
let linksTable;
let telemetry = null;
let lastTableUpdate = 0;
let rateWindow = { t0: performance.now(), n: 0, hz: null };

function onFrame(frame, tRecv) {
  app.frames++;
  app.lastFrame = frame;
  buffer.push(tRecv, frame, app.thresholds?.cond_halt ?? null);
  app.trajT = frame.t;
  if (frame.run_id) app.runId = frame.run_id;   // the last run stays shown after it ends
  if (typeof frame.state === "string") setState(frame.state, frame.halt_reason ?? null, "frame");
  rateWindow.n++;
  const now = performance.now();
  if (now - lastTableUpdate >= 1000 / TABLE_HZ) {
    lastTableUpdate = now;
    linksTable.update(frame);
    updatePoseTable(frame);
    renderBanner();
    const warnings = Array.isArray(frame.warnings) ? frame.warnings : [];
    $("warnings").textContent = warnings.length ? `⚠ ${warnings.join("; ")}` : "";
    const loop = frame.loop ?? {};
    $("overruns").textContent = `overruns: ${loop.overruns ?? "—"}`;
    if (now - rateWindow.t0 >= 1000) {
      rateWindow = { t0: now, n: 0, hz: (rateWindow.n * 1000) / (now - rateWindow.t0) };
    }
    $("frame-counter").textContent = `${app.frames} frames, ${rateWindow.hz == null ? "…" : rateWindow.hz.toFixed(0)} Hz`;
    $("frame-counter").dataset.frames = String(app.frames);
  }
}

function onTelemetryStatus(open) {
  $("telemetry-status").textContent = open ? "telemetry: live" : "telemetry: disconnected";
  if (!open) pollState();
}

function drawLoop() {
  let last = 0;
  const tick = (t) => {
    if (t - last >= 1000 / CHART_FPS - 2) {
      last = t;
      charts.redraw();
    }
    requestAnimationFrame(tick);
  };
  requestAnimationFrame(tick);
}

// ---------------------------------------------------------------- start

async function loadConfig() {
  try {
    app.cfg = await request("GET", "/api/config");
    linksTable.cfg = app.cfg;
    const k = app.cfg?.control?.k_star;
    if (Number.isFinite(k) && !$("gain-input").value) $("gain-input").value = String(k);
  } catch (exc) {
    showMsg("run-msg", `Configuration unavailable: ${exc.message}`, false);
  }
  renderTauDefault();
}

function start() {
  wireHalt();
  wireToken();
  $("window-s").textContent = String(WINDOW_S);
  $("link-key").replaceChildren(
    ...LINK_COLOURS.map((c, i) => { const s = el("span", { text: `link ${i + 1}` }); s.style.setProperty("--c", c); return s; }),
    el("span", { class: "dashed", text: "reference r_i (dashed)" }));
  linksTable = new LinksTable($("links-table").querySelector("tbody"));
  charts = new LiveCharts(buffer, WINDOW_S);
  safetyCharts = new SafetyCharts($("safety-cond-chart"), $("safety-length-chart"));
  telemetry = new TelemetrySocket(onFrame, onTelemetryStatus);
  $("telemetry-status").textContent = "telemetry: connecting";
  wireTrajectory();
  wireRun();
  wirePayload();
  wireThresholds();
  $("runs-refresh").addEventListener("click", refreshRuns);
  experiments = new ExperimentsPanel($("experiments"), { onAuthError: handleAuthError, onChange: updateControls });
  renderBanner();
  updateControls();
  loadConfig();
  loadThresholds();
  loadPayload();
  loadViewer();
  refreshRuns();
  experiments.refresh();
  pollState();
  setInterval(() => { if (!telemetry.open) pollState(); }, STATE_POLL_MS);
  setInterval(() => { if (telemetry.open) pollState(); }, 5000);
  setInterval(refreshThresholds, 5000);
  setInterval(refreshRuns, 5000);
  setInterval(() => experiments.refresh(), 5000);
  drawLoop();
}

// For the browser tests and for an operator's console: read-only views of what the page holds.
window.dashboard = {
  get state() { return app.state; },
  get haltReason() { return app.haltReason; },
  get frames() { return app.frames; },
  get lastFrame() { return app.lastFrame; },
  get haltTimings() { return window.stewartHalt.timings.map((r) => ({ ...r })); },
  get trajectory() { return app.trajectory ? { id: app.trajectory.id, ok: !!app.trajectory.check?.ok } : null; },
  get experiments() { return experiments ? experiments.experiments.map((e) => ({ id: e.id, status: e.status })) : []; },
  chartPoints: () => (charts ? charts.points() : 0),
  chartRedraws: () => (charts ? charts.redraws : 0),
  safetyChartPoints: () => (safetyCharts?.cond?.data?.[0]?.length ?? 0),
  halt: () => window.stewartHalt.halt("script"),
};

start();

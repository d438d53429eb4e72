// Operator dashboard: wiring of the modules. The emergency halt itself is halt.js's (loaded
// first, no dependency); here the banner, the alarms and the websocket follow it.
//   session.js  what the page knows, controls enabled  | banner.js   state word, badge, stale
//   alarms.js   latched alarms and the journal         | telemetry.js buffer and websocket
//   charts.js   live and report charts                 | links.js    link and pose tables
//   report.js   safety report                          | trajectory.js, runctl.js, setup.js
//   history.js  run history, sessions.js the sessions  | experiments.js, viewer.js, dialog.js
//   modes.js    park, engage, move, stream              | format.js   every number, time and age
//   workspace.js the workspace map

import { coalesced, request } from "./api.js";
import { Alarms, explainReason } from "./alarms.js";
import { isStale, renderBanner, renderStale } from "./banner.js";
import { LINK_COLOURS, LiveCharts, SafetyCharts } from "./charts.js";
import { confirmDialog } from "./dialog.js";
import { CalibrationPanel } from "./calibration.js";
import { ExperimentsPanel } from "./experiments.js";
import { $, el, fmtPlain, setText, showMsg } from "./format.js";
import { renderRuns } from "./history.js";
import { CompareView } from "./compare.js";
import { renderSessions } from "./sessions.js";
import { LinksTable, updatePoseTable } from "./links.js";
import { SafetyReportView } from "./report.js";
import { loadForRerun, wireRerunNote, wireRun } from "./runctl.js";
import { app, handleAuthError, loadSession, onControls, renderControl, updateControls, wireControl, wireToken } from "./session.js";
import { loadPayload, loadThresholds, refreshPayload, refreshThresholds, wirePayload, wireThresholds } from "./setup.js";
import { renderEnvelope, renderStreamFormat, updateMotion, wireModes } from "./modes.js";
import { MODE_STATES, RUN_STATES } from "./states.js";
import { classifyWarnings, RollingBuffer, TelemetrySocket } from "./telemetry.js";
import { initTrajectory, refreshTrajectories, restoreTrajectory, trajectoryNames, wireTrajectory } from "./trajectory.js";
import { adoptVocabulary } from "./vocabulary.js";
import { refreshArm, renderArm, wireArming } from "./arming.js";
import { loadViewer } from "./viewer.js";
import { WorkspaceMapView } from "./workspace.js";

const WINDOW_S = 15;          // x range of the live charts, s
const CHART_HZ = 10;          // chart redraw rate, Hz, fixed (telemetry arrives at >= 20 Hz; each redraw draws them all)
const TABLE_HZ = 10;          // link table refresh rate, Hz
const STATE_POLL_MS = 500;    // GET /api/state while the websocket is down
const HALT_LATCH_MS = 1000;   // after a confirmed halt, ignore stale non-halted frames this long
const RESET_WATCH_MS = 3000;  // a halt this soon after a reset: the fault is still there, said at the Reset button
const WATCH_MS = 200;         // connection watchdog period, ms
const HALT_RETRY_MS = 1000;   // an unconfirmed HALT is sent again this often until confirmed or acknowledged

const alarms = new Alarms({ onChange: () => renderBanner(alarms) });
let telemetry = null;
let experiments = null;
let charts = null;
let linksTable = null;
let safetyCharts = null;
let buffer = null;              // built once the vocabulary is adopted (its pose columns)
let workspace = null;

// ---------------------------------------------------------------- state and halt alarms

/** The trajectory time now if a run is in progress (or was when the data stopped), else null. */
function runT() {
  return app.lastFrame && RUN_STATES.has(app.lastFrame.state) ? app.lastFrame.t : null;
}

/** Halts and faults are the server's alarms (alarms.js): ask for them again. */
function refreshHaltAlarms() {
  alarms.refreshServer();
}

/** prevFrameState: the state the console was last seen in by a frame (the halt's context). */
function setState(state, haltReason, source, prevFrameState = null) {
  if (source === "frame" && state !== "halted" && performance.now() < app.haltLatchUntil) return;
  const prev = app.state;
  const changed = state !== app.state || haltReason !== app.haltReason;
  if (state === "halted" && prev !== "halted") {
    app.haltT = RUN_STATES.has(prev) || RUN_STATES.has(prevFrameState) ? app.lastTrackT : null;
    app.haltMode = [prev, prevFrameState].find((s) => MODE_STATES.has(s)) ?? null;
  }
  app.state = state;
  app.haltReason = state === "halted" ? haltReason ?? app.haltReason : null;
  if (state === "halted" && prev !== "halted" && app.resetAt && Date.now() - app.resetAt < RESET_WATCH_MS) {
    haltedAgain((Date.now() - app.resetAt) / 1000, app.haltReason);
  }
  if (state === "halted" && app.haltPending) {
    app.haltPending.t_banner = performance.now();
    app.haltPending.confirmed_by = source;
    app.haltPending = null;
  }
  if (state === "halted" && source !== "post" && app.haltReason) {
    if (changed && source !== "frame") refreshHaltAlarms();   // frames carry alarms_rev instead
    alarms.resolve("halt_unconfirmed", `the console confirmed the halt (${source})`);
  }
  if (state !== "halted" && state !== "unknown" && prev === "halted" && source !== "frame") refreshHaltAlarms();
  if (changed || source !== "frame") renderBanner(alarms);
  if (changed) {
    updateControls();
    if (state === "done" || state === "halted" || state === "running") { refreshRuns(); alarms.refreshJournal(); }
  }
}

/** A reset the console answered by halting again at once: say so and why where Reset was pressed. */
function haltedAgain(afterS, reason) {
  app.resetAt = 0;
  const w = explainReason(reason);
  showMsg("reset-msg", `Halted again ${afterS.toFixed(1)} s after the reset: the fault is still there.`, false);
  $("reset-msg").title = `${w.cause}${w.values ? ` (${w.values})` : ""}. ${w.next}`;
  $("reset-msg").dataset.reason = reason ?? "";
}

let haltRetryTimer = null;
function wireHalt() {
  window.stewartHalt.sendWs = () => (telemetry ? telemetry.send({ type: "halt" }) : false);
  document.addEventListener("halt:request", (ev) => {
    if (app.state !== "halted" || isStale()) app.haltPending = ev.detail.record;
    renderBanner(alarms);
  });
  document.addEventListener("halt:result", (ev) => {
    const res = ev.detail.response;
    app.haltLatchUntil = performance.now() + HALT_LATCH_MS;
    if (app.haltPending !== ev.detail.record && app.state !== "halted") app.haltPending = ev.detail.record;
    setState(res?.state ?? "halted", res?.halt_reason ?? app.haltReason ?? null, "post");
    const via = ev.detail.record.via === "halt port" ? "POST /api/halt on the halt port" : "POST /api/halt";
    alarms.resolve("halt_unconfirmed", `the console confirmed the halt (${via})`);
    clearTimeout(haltRetryTimer);
    showMsg("reset-msg", "", true);
  });
  document.addEventListener("halt:error", (ev) => {
    if (app.haltPending === ev.detail.record) app.haltPending = null;
    alarms.raise({
      kind: "halt_unconfirmed", key: "halt_unconfirmed",
      cause: "HALT NOT CONFIRMED — USE THE HARDWARE E-STOP", values: `the console did not answer: ${ev.detail.error}`,
      next: "Press the hardware emergency stop now. The page keeps sending HALT; acknowledge once the platform is safe.",
      t: runT(),
    });
    renderBanner(alarms);
    clearTimeout(haltRetryTimer);
    haltRetryTimer = setTimeout(() => { if (alarms.open("halt_unconfirmed")) window.stewartHalt.halt("retry"); }, HALT_RETRY_MS);
  });
  $("halt-unconfirmed-ack").addEventListener("click", () => {
    const a = alarms.open("halt_unconfirmed");
    if (a) alarms.ack(a.id);
    clearTimeout(haltRetryTimer);
  });
  $("reset-btn").addEventListener("click", async () => {
    const body = [el("p", { text: "The console returns to idle; the valves stay closed until a new run starts. The alarm stays in the alarm list." })];
    const cond = app.lastFrame?.cond;
    const halt = app.lastFrame?.cond_halt ?? app.thresholds?.cond_halt;
    if (Number.isFinite(cond) && Number.isFinite(halt) && cond > halt) {
      body.push(el("p", { class: "strong", text: `cond(D) is ${cond.toFixed(1)} at the pose where the platform stands, above the halt `
        + `threshold ${fmtPlain(halt)}: the console will halt again at once. Raise the threshold first (On-line safety thresholds).` }));
    }
    const ok = await confirmDialog({ title: "Clear the latched halt?", body, ok: "Yes, reset", testid: "reset-yes" });
    if (!ok) return;
    try {
      const res = await request("POST", "/api/halt/reset", { auth: true });
      app.haltLatchUntil = 0;
      app.resetAt = Date.now();
      app.resetCycle = Number.isInteger(res?.cycle) ? res.cycle : null;
      showMsg("reset-msg", "", true);
      $("reset-msg").title = "";
      if (res?.state === "halted") haltedAgain(0, res.halt_reason ?? app.haltReason);
      else setState(res?.state ?? "idle", null, "reset");
    } catch (exc) {
      handleAuthError(exc);
      showMsg("reset-msg", `Reset refused: ${exc.message}`, false);
    }
  });
}

// ---------------------------------------------------------------- connection

let connectionLostAt = 0;
function watchConnection() {
  const stale = renderStale();
  if (stale && app.lastFrameAt && !connectionLostAt) {
    connectionLostAt = Date.now();
    const age = (Date.now() - app.lastFrameAt) / 1000;
    alarms.raise({
      kind: "connection", key: `connection:${app.lastFrameAt}`,
      cause: "Connection to the console lost: the platform's state is unknown",
      values: `telemetry stopped at ${new Date(app.lastFrameAt).toTimeString().slice(0, 8)}${age >= 0.95 ? ` (${age.toFixed(1)} s without a frame)` : ""}, last state ${String(app.lastFrame?.state ?? "?").toUpperCase()}`,
      next: "If the platform may be moving, use the hardware E-stop. Check the console server and the network.",
      t: runT(),
    });
  } else if (!stale) {
    connectionLostAt = 0;
    alarms.clear("connection", `telemetry back at ${new Date().toTimeString().slice(0, 8)}`);
  }
  if (stale) renderBanner(alarms);
}

async function pollState() {
  try {
    const s = await request("GET", "/api/state", { timeoutMs: 2000 });
    if (!telemetry?.open) {
      request("GET", "/api/control", { timeoutMs: 2000 }).then((c) => renderControl(c?.holder ?? null)).catch(() => {});
    }
    app.mode = s.mode ?? app.mode;
    if (!telemetry?.open) {
      app.runId = s.run_id ?? null;
      setState(s.state, s.halt_reason, "poll");
    }
    renderBanner(alarms);
  } catch {
    if (!telemetry?.open) setState("unknown", null, "poll");
  }
}

// ---------------------------------------------------------------- telemetry

let lastTableUpdate = 0;
let rateWindow = { t0: performance.now(), n: 0, hz: null };

/** The check of the running trajectory, for the phase words and the threshold guard. */
async function resolveRunTrajectory(runId) {
  if (!runId || app.runTrajectory?.runId === runId) return;
  if (app.runTrajectory && !app.runTrajectory.runId) { app.runTrajectory.runId = runId; return; }
  app.runTrajectory = { runId, pending: true };
  try {
    const run = await request("GET", `/api/runs/${encodeURIComponent(runId)}`);
    const rec = await request("GET", `/api/trajectories/${encodeURIComponent(run.trajectory_id)}`);
    // The page that started the run may have set its own record meanwhile (the upload's whole
    // check, every sample): that one is kept; the stored report holds only a few samples.
    if (app.runTrajectory?.pending && app.runTrajectory.runId === runId) {
      app.runTrajectory = { runId, id: rec.id ?? run.trajectory_id, name: rec.name, check: rec.check };
    }
  } catch { if (app.runTrajectory?.pending && app.runTrajectory.runId === runId) app.runTrajectory = null; }
}

function onFrame(frame, tRecv) {
  const prevFrameState = app.lastFrame?.state ?? null;
  app.frames++;
  app.lastFrame = frame;
  app.lastFrameAt = tRecv * 1000;
  buffer.push(tRecv, frame, app.thresholds?.cond_halt ?? null);
  app.trajT = frame.t;
  if (RUN_STATES.has(frame.state)) {
    app.lastTrackT = frame.t;
    resolveRunTrajectory(frame.run_id);
  }
  if (frame.run_id) app.runId = frame.run_id;   // the last run stays shown after it ends
  if (Number.isFinite(frame.cond_halt) && app.thresholds) app.thresholds.cond_halt = frame.cond_halt;
  // A frame the websocket still carried from before the reset shows the halt it cleared: not a new one
  // (a frame of the reset's own cycle may follow it: one frame later the state is shown all the same).
  const predatesReset = app.resetCycle !== null && Number.isInteger(frame.cycle) && frame.cycle <= app.resetCycle;
  if (!predatesReset) app.resetCycle = null;
  if (typeof frame.state === "string" && !predatesReset) setState(frame.state, frame.halt_reason ?? null, "frame", prevFrameState);
  if (frame.alarms_rev !== undefined) alarms.refreshServer(frame.alarms_rev);
  if (frame.control !== app.control && frame.control !== undefined) { renderControl(frame.control); refreshArm(); }
  rateWindow.n++;
  const now = performance.now();
  if (now - lastTableUpdate >= 1000 / TABLE_HZ) {
    lastTableUpdate = now;
    linksTable.update(frame);
    updatePoseTable(frame);
    updateMotion(frame);
    renderBanner(alarms);
    renderStale();
    const w = classifyWarnings(frame.warnings);
    const parts = [...w.other, ...w.cond];
    if (w.sat.length) parts.push(`valve saturated: link ${[...new Set(w.sat)].join(", ")}`);
    setText("warnings", parts.length ? `⚠ ${parts.join("; ")}` : "");
    const loop = frame.loop ?? {};
    setText("overruns", `overruns since start: ${loop.overruns ?? "—"}`);
    if (now - rateWindow.t0 >= 1000) {
      rateWindow = { t0: now, n: 0, hz: (rateWindow.n * 1000) / (now - rateWindow.t0) };
    }
    $("frame-counter").textContent = `${app.frames} frames, ${rateWindow.hz == null ? "…" : rateWindow.hz.toFixed(0)} Hz`;
    $("frame-counter").dataset.frames = String(app.frames);
  }
}

function onTelemetryStatus(open) {
  app.telemetryOpen = open;
  watchConnection();
  if (!open) pollState();
}

/**
 * The charts at a fixed rate: one animation frame asked for per tick, none while the tab is
 * hidden or nothing new came (no 60 Hz frame loop kept running for nothing).
 */
function drawLoop() {
  let asked = false;
  setInterval(() => {
    if (asked || document.hidden) return;
    asked = true;
    requestAnimationFrame(() => { asked = false; charts.redraw(); workspace?.tick(); });
  }, 1000 / CHART_HZ);
}

/** Fit the live charts' height to the window: two rows of charts under the run strip. */
function fitCharts() {
  const grid = $("charts-primary");
  const top = grid.getBoundingClientRect().top + window.scrollY;
  const perRow = (window.innerHeight - top - 12) / 2;
  const h = Math.max(140, Math.min(300, Math.floor(perRow - 30)));
  charts.setHeight(h);
}

// ---------------------------------------------------------------- history and configuration

const compareView = new CompareView();
const ticked = new Set();   // runs ticked in the history for the comparison
const refreshRuns = coalesced(async function refreshRuns() {
  try {
    const res = await request("GET", "/api/runs");
    app.runs = Array.isArray(res) ? res : [];
    const names = trajectoryNames();
    if (app.runs.some((r) => !names.has(r.trajectory_id))) await refreshTrajectories();
    renderRuns($("runs-table").querySelector("tbody"), app.runs, trajectoryNames(), loadForRerun, ticked,
      () => compareView.updateButton());
  } catch { /* the next refresh tries again */ }
});

const refreshSessions = coalesced(async function refreshSessions() {
  try {
    const res = await request("GET", "/api/sessions");
    renderSessions($("sessions-table").querySelector("tbody"), Array.isArray(res) ? res : []);
  } catch { /* the next refresh tries again */ }
});

function renderTauDefault() {
  const kStar = app.cfg?.control?.k_star;
  const tau = app.trajectory?.default_tau_s;
  $("tau-default").textContent = Number.isFinite(tau)
    ? `Empty τ: the default from (49), ${tau.toFixed(4)} s (k* = ${kStar ?? "k*"} V/cm, balanced force at the trajectory's middle z).`
    : `Empty τ: the server computes the default from (49) with k* = ${kStar ?? "k*"} V/cm.`;
}

async function loadConfig() {
  try {
    app.cfg = await request("GET", "/api/config");
    linksTable.cfg = app.cfg;
    reportView.cfg = app.cfg;
    app.mode = app.cfg?.console?.mode ?? app.mode;
    const k = app.cfg?.control?.k_star;
    if (Number.isFinite(k) && !$("gain-input").value) $("gain-input").value = String(k);
    if (Number.isFinite(k)) {
      $("gain-input").title = `constant gain k, V/cm: ${fmtPlain(0.1 * k)} to ${fmtPlain(5 * k)} (0.1 k* to 5 k*; k* = ${k})`;
    }
    if (app.trajectory) reportView.show(app.trajectory.check, app.trajectory.name);
    renderEnvelope();
    renderStreamFormat();
  } catch (exc) {
    showMsg("run-msg", `Configuration unavailable: ${exc.message}`, false);
  }
  renderTauDefault();
  renderBanner(alarms);
}

/** The loop's limits for the chart scales (read at every draw). */
function chartLimits() {
  const c = app.cfg;
  return {
    stroke: c ? c.links.max_length_cm - c.links.retracted_length_cm : 50,
    uMax: c?.actuator?.u_max_v ?? 10,
    condHalt: app.lastFrame?.cond_halt ?? app.thresholds?.cond_halt ?? c?.safety?.cond_halt ?? 1000,
    kStar: c?.control?.k_star ?? 1.8,
    periodMs: c ? 1000 / c.control.rate_hz : 10,
  };
}

// ---------------------------------------------------------------- start

let reportView = null;

const VOCABULARY_RETRY_MS = 1000;

/** GET /api/config's vocabulary (the names of states, controllers, pose fields); retried until it comes. */
async function loadVocabulary() {
  for (;;) {
    try {
      const cfg = await request("GET", "/api/config");
      if (cfg?.vocabulary) return cfg.vocabulary;
    } catch { /* the console is not answering yet: try again */ }
    await new Promise((resolve) => setTimeout(resolve, VOCABULARY_RETRY_MS));
  }
}

async function start() {
  wireHalt();       // the HALT button (halt.js) needs nothing else: wired before anything is waited for
  wireToken();
  alarms.onAuthError = handleAuthError;
  alarms.onServer = (items) => {
    // The halt in force: its trajectory time is the server's (also for a page opened after it).
    const current = items.find((a) => a.active && a.raw === app.haltReason);
    if (current && current.t != null && app.state === "halted" && app.haltT !== current.t) {
      app.haltT = current.t;
      renderBanner(alarms);
    }
  };
  wireControl((holder) => confirmDialog({ title: `Take control from ${holder}?`,
    body: [el("p", { text: `${holder} is in control. As an engineer you may take it over; ${holder} can no longer move the platform. This is journaled.` })],
    ok: "Yes, take control", testid: "control-force-yes" }));
  wireArming();
  loadSession().then(renderArm);
  adoptVocabulary(await loadVocabulary());
  buffer = new RollingBuffer(WINDOW_S);
  $("window-s").textContent = String(WINDOW_S);
  $("link-key").replaceChildren(
    ...LINK_COLOURS.map((c, i) => { const s = el("span", { text: `link ${i + 1}` }); s.style.setProperty("--c", c); return s; }),
    el("span", { class: "dashed", text: "reference r_i (dashed)" }),
    el("span", { class: "limit", text: "limit (dashed)" }));
  linksTable = new LinksTable($("links-table").querySelector("tbody"));
  charts = new LiveCharts(buffer, WINDOW_S, chartLimits);
  safetyCharts = new SafetyCharts({ cond: $("safety-cond-chart"), length: $("safety-length-chart"),
    margin: $("safety-margin-chart"), speed: $("safety-speed-chart") });
  reportView = new SafetyReportView(safetyCharts);
  initTrajectory({ reportView, renderTauDefault });
  telemetry = new TelemetrySocket(onFrame, onTelemetryStatus);
  $("telemetry-status").textContent = "telemetry: connecting";
  wireTrajectory();
  wireRun();
  compareView.wire(ticked);
  wireRerunNote();
  wirePayload();
  wireThresholds();
  wireModes();
  $("runs-refresh").addEventListener("click", refreshRuns);
  $("sessions-refresh").addEventListener("click", refreshSessions);
  experiments = new ExperimentsPanel($("experiments"), { onAuthError: handleAuthError, onChange: updateControls });
  onControls(() => experiments?.updateButtons());
  document.addEventListener("run:started", () => { refreshRuns(); renderBanner(alarms); });
  renderBanner(alarms);
  updateControls();
  loadConfig();
  loadThresholds();
  loadPayload();
  loadViewer();
  workspace = new WorkspaceMapView($("ws-canvas"));
  workspace.fetch();
  refreshTrajectories().then(() => { refreshRuns(); restoreTrajectory(); });
  experiments.refresh();
  const calibration = new CalibrationPanel($("calibration"), { onAuthError: handleAuthError });
  calibration.refresh();
  setInterval(() => calibration.refresh(), 5000);
  alarms.refreshJournal();
  alarms.refreshServer();
  pollState();
  setInterval(() => { if (!telemetry.open) pollState(); }, STATE_POLL_MS);
  setInterval(() => { if (telemetry.open) pollState(); }, 5000);
  setInterval(watchConnection, WATCH_MS);
  setInterval(refreshThresholds, 5000);
  setInterval(refreshPayload, 5000);
  setInterval(refreshRuns, 5000);
  refreshSessions();
  setInterval(refreshSessions, 5000);
  setInterval(() => alarms.refreshJournal(), 5000);
  setInterval(() => experiments.refresh(), 5000);
  fitCharts();
  window.addEventListener("resize", fitCharts);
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
  get alarms() { return alarms.items.map((a) => ({ ...a })); },
  get stale() { return isStale(); },
  chartPoints: () => (charts ? charts.points() : 0),
  chartRedraws: () => (charts ? charts.redraws : 0),
  chartDrawMs: () => (charts ? charts.drawMs.filter((v) => v != null) : []),
  chartsShown: () => (charts ? Object.values(charts.visible).filter(Boolean).length : 0),
  safetyChartPoints: () => (safetyCharts?.cond?.data?.[0]?.length ?? 0),
  safetyShaded: () => (safetyCharts ? safetyCharts.shaded() : null),
  get workspace() { return workspace ? workspace.info() : null; },
  workspacePixel: (a, b) => (workspace ? workspace.pixelOf(a, b) : null),
  halt: () => window.stewartHalt.halt("script"),
};

start();

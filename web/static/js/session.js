// What the page knows of the console, shared by the modules: the configuration, the state, the
// trajectory in the run strip, the token. And the one place that enables or disables controls.

import { ApiError, getToken, request, setToken } from "./api.js";
import { $, fmtAge } from "./format.js";
import { RUNNABLE_STATES, stateWords } from "./states.js";

export const app = {
  cfg: null,
  state: "unknown",
  haltReason: null,
  mode: null,
  runId: null,
  trajT: null,
  thresholds: null,
  trajectory: null,      // {id, name, doc (null for CSV), check, default_tau_s}
  runTrajectory: null,   // the trajectory of the run in progress (its check), when known
  lastFrame: null,
  lastFrameAt: 0,        // Date.now() of the last frame, ms
  lastTrackT: null,      // trajectory time of the last frame of an active run
  haltT: null,           // trajectory time when the console halted (null: not during a run)
  haltMode: null,        // the operating mode the console halted in (parking, moving, holding, streaming) or null
  frames: 0,
  haltPending: null,     // the halt timing record awaiting confirmation
  haltLatchUntil: 0,
  resetCycle: null,      // the loop's cycle count at the last reset: a frame of it or an earlier one may predate it
  tokenRejected: false,
  telemetryOpen: false,  // the telemetry websocket is open
  runs: [],
  trajectories: [],      // GET /api/trajectories
  session: null,         // GET /api/session: {user, role, named_users, loopback_only, single_user}
  control: undefined,    // the user in control (null: nobody; undefined: not known yet)
};

export const STALE_MS = 1000;   // no telemetry frame for this long: the values are stale

/** Whether what the page shows is not live: no frame for STALE_MS, or the websocket closed. */
export function isStale() {
  return !app.lastFrameAt || Date.now() - app.lastFrameAt > STALE_MS || !app.telemetryOpen;
}

/** Why a motion command waits while the data is stale ("" when live): "no data for 3.2 s". */
export function staleWhy() {
  if (!isStale()) return "";
  if (!app.lastFrameAt) return "no data from the console yet";
  return `no data for ${fmtAge((Date.now() - app.lastFrameAt) / 1000)}`;
}

const controlHooks = [];
/** Called after every updateControls() (the experiments' buttons). */
export function onControls(fn) { controlHooks.push(fn); }

export function hasToken() { return !!getToken(); }

export function handleAuthError(exc) {
  if (exc instanceof ApiError && exc.status === 401) {
    app.tokenRejected = true;
    renderToken();
  }
}

/** Who the token names (GET /api/session), then the token's state and the control element again. */
export async function loadSession() {
  try {
    app.session = await request("GET", "/api/session", { auth: true, timeoutMs: 4000 });
  } catch {
    return;
  }
  if (hasToken() && app.session && app.session.user == null) app.tokenRejected = true;
  renderToken();
  renderControl(app.control);
}

/** The header's control element: who is in control, and Take / Release for this user. */
export function renderControl(holder) {
  app.control = holder;
  const node = $("control-holder");
  const me = app.session?.user ?? null;
  const mine = holder != null && holder === me;
  const text = holder === undefined ? "Control: ?" : holder == null ? "Control: nobody" : mine ? `Control: you (${holder})` : `Control: ${holder}`;
  if (node.textContent !== text) node.textContent = text;
  node.dataset.holder = holder ?? "";
  node.dataset.mine = String(mine);
  node.title = holder == null
    ? "nobody is in control: the first motion command of an operator takes control for them"
    : `${holder} is in control: only they may move the platform or change its settings (anyone may halt)`;
  const btn = $("control-btn");
  const may = !!me && app.session?.role !== "observer" && hasToken() && !app.tokenRejected;
  btn.hidden = !may || holder === undefined;
  btn.textContent = mine ? "release" : "take";
  btn.dataset.action = mine ? "release" : "take";
  // Hand-over: by the holder, or by an engineer whoever holds control.
  $("handover-btn").hidden = btn.hidden || !(mine || app.session?.role === "engineer");
}

export function wireControl(confirm) {
  $("control-btn").addEventListener("click", async () => {
    const btn = $("control-btn");
    const action = btn.dataset.action;
    let body = {};
    if (action === "take" && app.control && app.session?.role === "engineer") {
      const ok = await confirm(app.control);
      if (!ok) return;
      body = { force: true };
    }
    try {
      const res = await request("POST", `/api/control/${action}`, { auth: true, body });
      renderControl(res?.holder ?? null);
      $("control-holder").title = "";
    } catch (exc) {
      handleAuthError(exc);
      $("control-holder").title = `${action === "take" ? "Take" : "Release"} refused: ${exc.message}`;
      $("control-holder").dataset.refused = exc.message;
    }
  });
}

function authModeText() {
  const s = app.session;
  if (!s) return "";
  if (s.single_user) {
    return s.loopback_only ? "Single-user bench (loopback)" : "One token for all";
  }
  return "";
}

function authModeTitle() {
  const s = app.session;
  if (!s) return "";
  if (s.single_user) {
    return s.loopback_only
      ? "No named users: one console token, an engineer's, for everything; the console listens on this machine only. For a team, issue a token per person: stewart-console users add NAME --role ROLE"
      : "No named users: everyone who has the console token is the same engineer. Issue a token per person: stewart-console users add NAME --role ROLE";
  }
  return `${s.named_users} named users`;
}

export function renderToken() {
  const token = hasToken();
  const st = $("token-state");
  if (token && !app.tokenRejected) {
    // The user and role, or, with one console token for everything, that this is a single-user bench.
    const who = app.session?.user ? `${app.session.user} (${app.session.role})` : null;
    st.textContent = app.session?.single_user ? authModeText() : who ?? "Control enabled";
    st.title = `${who ? `signed in as ${who}; ` : ""}the token is kept in this browser. ${authModeTitle()}`;
    st.className = "rw";
  } else if (token) {
    st.textContent = "Token rejected (401): enter the right one";
    st.className = "bad";
  } else {
    st.textContent = "Read-only: enter the operator token";
    st.className = "ro";
  }
  $("token-form").hidden = token && !app.tokenRejected;
  $("token-forget").hidden = !token;
  updateControls();
}

export function wireToken() {
  $("token-form").addEventListener("submit", (ev) => {
    ev.preventDefault();
    const value = $("token-input").value.trim();
    if (!value) return;
    setToken(value);
    $("token-input").value = "";
    app.tokenRejected = false;
    renderToken();
    loadSession();
  });
  $("token-forget").addEventListener("click", () => {
    setToken("");
    app.tokenRejected = false;
    renderToken();
    loadSession();
  });
  renderToken();
}

/** Enable what the token and the state allow; a disabled control says why in its tooltip. */
export function updateControls() {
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
  else if (!app.trajectory) why = "choose or upload a trajectory first";
  else if (!app.trajectory.check?.ok) why = "the trajectory failed its safety check";
  else if (!RUNNABLE_STATES.has(app.state)) why = `the console is ${stateWords(app.state)}`;
  else if (isStale()) why = "not live (no telemetry for over 1 s): a run starts only on live data";
  run.disabled = !!why;
  run.title = why || `run trajectory ${app.trajectory.name} (${app.trajectory.id})`;
  run.textContent = app.trajectory && !why ? `Run ${app.trajectory.name}` : "Run";
  for (const fn of controlHooks) fn();
}

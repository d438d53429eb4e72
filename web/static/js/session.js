// What the page knows of the console, shared by the modules: the configuration, the state, the
// trajectory in the run strip, the token. And the one place that enables or disables controls.

import { ApiError, getToken, setToken } from "./api.js";
import { $ } from "./format.js";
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
  tokenRejected: false,
  telemetryOpen: false,  // the telemetry websocket is open
  runs: [],
  trajectories: [],      // GET /api/trajectories
};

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

export function renderToken() {
  const token = hasToken();
  const st = $("token-state");
  if (token && !app.tokenRejected) {
    st.textContent = "Control enabled";
    st.title = "the operator token is kept in this browser";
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
  });
  $("token-forget").addEventListener("click", () => {
    setToken("");
    app.tokenRejected = false;
    renderToken();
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
  run.disabled = !!why;
  run.title = why || `run trajectory ${app.trajectory.name} (${app.trajectory.id})`;
  run.textContent = app.trajectory && !why ? `Run ${app.trajectory.name}` : "Run";
  for (const fn of controlHooks) fn();
}

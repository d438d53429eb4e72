// The state banner: the state word (≥ 48 px) with its phase in words, the SIMULATOR / LIVE
// HARDWARE badge, the loudest display of an unconfirmed HALT, and the marking of stale data
// (every live value greyed with its age when the telemetry stops).

import { explainReason } from "./alarms.js";
import { $, el, fmtAge, fmtClock, fmtNum, setData, setText } from "./format.js";
import { homingDuration } from "./report.js";
import { app, isStale, STALE_MS, staleWhy, updateControls } from "./session.js";
import { phaseWords, RUN_STATES, STATE_LABELS, stateWords } from "./states.js";

export { isStale, STALE_MS };

/** The trajectory of the run in progress: its name, duration and check (for the phase words). */
function runContext() {
  const tr = app.runTrajectory ?? null;
  const check = tr?.check ?? null;
  return {
    name: tr?.name ?? null,
    duration: Number.isFinite(check?.duration) ? check.duration : null,
    homingS: app.state === "initial_test" && check ? homingDuration(check, app.lastFrame?.xi, app.cfg) : null,
  };
}

export function renderBanner(alarms) {
  const pending = app.haltPending && app.state !== "halted";
  const shown = pending ? "halting" : app.state;
  const banner = $("banner");
  setData(banner, "state", shown);
  setText("state-label", STATE_LABELS[shown] ?? String(shown).toUpperCase());
  const ctx = { ...runContext(), t: app.trajT, motion: app.lastFrame?.motion ?? null, motionCfg: app.cfg?.motion ?? null };
  if (shown === "halted") ctx.cause = explainReason(app.haltReason).cause;
  let phase = phaseWords(shown, ctx);
  // Not live: greyed, the age first (it is what the operator must read), then what was last seen.
  const stale = isStale() && shown !== "halting";
  setData(banner, "stale", String(stale));
  if (stale && app.lastFrame) {
    const last = shown === "unknown" ? stateWords(app.lastFrame.state).toUpperCase() : phase || stateWords(shown);
    phase = `${staleWhy()} — last known: ${last}`;
  }
  setText("state-phase", phase ? `— ${phase}` : "");
  setText("state-reason", app.state === "halted" ? `— ${app.haltReason || "reason not given"}` : "");
  setText("state-run", app.runId ? `run ${app.runId}` : "");
  const t = app.state === "halted" ? app.haltT : RUN_STATES.has(app.state) ? app.trajT : null;
  setText("state-t", Number.isFinite(t) ? `t = ${fmtNum(t, 2)} s${app.state === "halted" ? " at the halt" : ""}` : "");
  if ($("reset-area").hidden !== (app.state !== "halted")) $("reset-area").hidden = app.state !== "halted";

  const badge = $("mode-badge");
  const mode = app.mode ?? app.cfg?.console?.mode ?? null;
  const plant = mode === "simulator" ? app.cfg?.console?.plant ?? "" : "";
  if (badge.dataset.mode !== (mode ?? "unknown") || badge.dataset.plant !== plant) {
    badge.dataset.mode = mode ?? "unknown";
    badge.dataset.plant = plant;
    badge.replaceChildren(mode === "hardware" ? "LIVE HARDWARE" : mode === "simulator" ? "SIMULATOR" : "MODE UNKNOWN");
    if (plant) badge.append(el("small", { text: `${plant} plant` }));
    badge.title = mode === "hardware" ? "the real platform moves" : mode === "simulator" ? "no real platform moves: the embedded simulator" : "";
  }

  const unconfirmed = alarms?.open("halt_unconfirmed");
  const box = $("halt-unconfirmed");
  if (box.hidden !== !unconfirmed) box.hidden = !unconfirmed;
  setData(banner, "alarm", unconfirmed ? "halt-unconfirmed" : "");
  if (unconfirmed) {
    setText("halt-unconfirmed-detail", `HALT pressed at ${fmtClock(unconfirmed.time)}; the console did not confirm it `
      + `(${unconfirmed.values}). The page keeps sending it.`);
  }
}

/** Grey every live value and say its age while the telemetry is not live. */
export function renderStale() {
  const stale = isStale();
  if (document.body.classList.contains("stale") !== stale) {
    document.body.classList.toggle("stale", stale);
    updateControls();   // the motion commands wait for live data (HALT never does)
  }
  const age = app.lastFrameAt ? (Date.now() - app.lastFrameAt) / 1000 : null;
  const text = stale ? (age == null ? "no data yet" : `NOT LIVE — values ${fmtAge(age)} old (at ${fmtClock(app.lastFrameAt / 1000)})`) : "";
  setText("links-age", text);
  setData("links-age", "stale", String(stale));
  setText("telemetry-status", app.telemetryOpen ? (stale ? `telemetry: no frame for ${fmtAge(age)}` : "telemetry: live")
    : `telemetry: disconnected${age != null ? `, last frame ${fmtAge(age)} ago` : ""}`);
  const charts = document.querySelector(".charts-area");
  setData(charts, "stale", String(stale));
  setData(charts, "age", text);
  return stale;
}
